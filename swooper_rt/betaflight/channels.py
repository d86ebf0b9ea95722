"""RC channel values (µs) as Betaflight reads them: the range, the centre, the one clamp.

``rx/rx.c``: a pulse outside ``rx_min_usec..rx_max_usec`` (885..2115 by default) is
invalid, and an invalid flight channel marks the whole frame bad (the FC holds, then fails
safe). ``fc/rc.c``: sticks are read around ``midrc`` (1500) over +-500 µs, throttle over
``PWM_RANGE`` 1000..2000.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Final

RC_MID_US: Final = 1500
RC_HALF_RANGE_US: Final = 500
PWM_RANGE_MIN_US: Final = 1000
PWM_RANGE_MAX_US: Final = 2000
PWM_RANGE_US: Final = PWM_RANGE_MAX_US - PWM_RANGE_MIN_US
RC_VALID_MIN_US: Final = 885
RC_VALID_MAX_US: Final = 2115
MAX_RC_CHANNELS: Final = 18
"""Channels MSP_SET_RAW_RC carries at most."""


def clamp_channel_us(us: int) -> int:
    """A channel value clamped to Betaflight's valid range 885..2115 µs."""
    return min(max(int(us), RC_VALID_MIN_US), RC_VALID_MAX_US)


def frame_valid(channels_us: Sequence[float]) -> bool:
    """Whether every channel lies in Betaflight's valid range 885..2115 µs."""
    return all(RC_VALID_MIN_US <= c <= RC_VALID_MAX_US for c in channels_us)
