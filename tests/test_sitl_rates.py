"""The rate curves and the encoder's whole-µs choice against Betaflight 4.6's own rate code.

The firmware reports the curve's output per axis with ``debug_mode = ANGLERATE``
(``DEBUG_SET(DEBUG_ANGLERATE, axis, angleRate)`` in ``processRcCommand``: before the rate
limit, truncated to an int16) over MSP_DEBUG. Each profile is set with the CLI and the
firmware restarted; then RC frames go in over MSP_SET_RAW_RC and the reported rates are
compared with :mod:`swooper_rt.betaflight.rates` at the same channel values, and the
encoder's choice for a command is compared with its two neighbours as the firmware rates
them. Profiles cover the corners where rounding the stick picks the wrong µs (the rate
limit, the super-factor floor) and rc_rate 0. Needs the ``sitl`` extra.
"""

from __future__ import annotations

import dataclasses
import math
import struct
import time
from collections.abc import Iterator

import numpy as np
import pytest

from swooper_rt.betaflight import msp
from swooper_rt.betaflight.msp import Cmd
from swooper_rt.betaflight.rates import stick_from_us
from swooper_rt.betaflight.rc import BF_SETPOINT_SIGN_FROM_FLU, RcEncoder, channel_indices
from swooper_rt.betaflight.sitl import MspClient, SitlRig, cli_apply, find_sitl_binary
from swooper_rt.config import FcDriverConfig, RateProfileConfig

pytestmark = [
    pytest.mark.sitl,
    pytest.mark.skipif(find_sitl_binary() is None, reason="Betaflight SITL not installed"),
]

PROFILES = {
    # the case on roll: QUICK 1/50/45, limit 1869; the super-factor floor on pitch;
    # rc_rate 0 (a flat curve, where the firmware divides by zero: see quick_rate_dps)
    "QUICK": RateProfileConfig(
        rates_type="QUICK",
        rc_rate=(1, 1, 0),
        expo=(50, 0, 0),
        super_rate=(45, 70, 70),
        rate_limit=(1869, 1998, 1998),
    ),
    # the denominator's 0.01 floor and the rate limit; expo with the incremental boost;
    # rc_rate 0 (a flat curve)
    "BETAFLIGHT": RateProfileConfig(
        rates_type="BETAFLIGHT",
        rc_rate=(100, 250, 0),
        expo=(0, 20, 0),
        super_rate=(100, 70, 50),
        rate_limit=(1998, 1500, 1998),
    ),
    # rc_rate 0 (only the stick movement term); the default; expo and a low limit
    "ACTUAL": RateProfileConfig(
        rates_type="ACTUAL",
        rc_rate=(0, 7, 10),
        expo=(0, 0, 50),
        super_rate=(67, 67, 80),
        rate_limit=(1998, 1998, 700),
    ),
}
FC = FcDriverConfig()
CHANNELS = channel_indices(FC.channel_map)  # roll, pitch, yaw, throttle
SWEEP_US = sorted(
    {*range(1000, 1013), *range(1494, 1507), *range(1988, 2001), *range(1025, 1990, 35)}
)


class Firmware:
    """Channel values in, the firmware's curve outputs (deg/s, per Betaflight axis) out."""

    def __init__(self, client: MspClient) -> None:
        self.c = client

    def angle_rates(self, roll_us: int, pitch_us: int, yaw_us: int) -> tuple[int, int, int]:
        frame = [1500] * FC.n_channels
        frame[CHANNELS[0]], frame[CHANNELS[1]], frame[CHANNELS[2]] = roll_us, pitch_us, yaw_us
        frame[CHANNELS[3]], frame[FC.arm_channel] = 1000, FC.disarm_us
        deadline = time.monotonic() + 2.0
        while True:
            self.c.request(Cmd.SET_RAW_RC, msp.encode_set_raw_rc(frame))
            rc = msp.decode_rc(self.c.request(Cmd.RC).payload)
            if rc[:3] == (roll_us, pitch_us, yaw_us):  # the firmware's R, P, Y
                break
            assert time.monotonic() < deadline, f"RC {rc[:4]} never became {frame[:4]}"
        time.sleep(0.005)  # the next PID loop runs processRcCommand on it
        payload = self.c.request(Cmd.DEBUG).payload
        values = struct.unpack_from("<3h", payload)
        return values[0], values[1], values[2]


@pytest.fixture(scope="module")
def debug_angle_rate(sitl_rig: SitlRig) -> SitlRig:
    """The module's SITL with ``debug_mode = ANGLERATE`` (a CLI setting: saved, restarted)."""
    cli_apply(sitl_rig.url, ["set debug_mode = ANGLERATE"])
    sitl_rig.restart()
    return sitl_rig


@pytest.fixture(params=list(PROFILES))
def firmware(
    debug_angle_rate: SitlRig, request: pytest.FixtureRequest
) -> Iterator[tuple[RateProfileConfig, Firmware]]:
    """The firmware flying one profile, set over MSP_SET_RC_TUNING (the CLI refuses rc_rate
    0, which the firmware itself accepts) and read back."""
    profile = PROFILES[request.param]
    with MspClient(debug_angle_rate.ensure_running().url) as c:
        current = msp.decode_rc_tuning(c.request(Cmd.RC_TUNING).payload)
        wanted = {k: getattr(profile, k) for k in current.rate_profile_fields()}
        c.request(Cmd.SET_RC_TUNING, msp.encode_rc_tuning(dataclasses.replace(current, **wanted)))
        tuning = msp.decode_rc_tuning(c.request(Cmd.RC_TUNING).payload)
        assert RateProfileConfig(**tuning.rate_profile_fields()) == profile
        yield profile, Firmware(c)


def ours(profile: RateProfileConfig, axis: int, us: int) -> float:
    """The curve's output (deg/s, before the limit) the project computes for a channel."""
    enc = RcEncoder(profile, FC)
    sign = -1.0 if axis == 2 and profile.yaw_reversed else 1.0
    deadband = profile.yaw_deadband_us if axis == 2 else profile.deadband_us
    return enc.axes[axis].curve_dps(sign * stick_from_us(us, deadband))


def test_forward_curves_agree_with_the_firmware_at_every_sampled_us(
    firmware: tuple[RateProfileConfig, Firmware],
) -> None:
    profile, fw = firmware
    worst = 0.0
    for us in SWEEP_US:
        got = fw.angle_rates(us, us, us)
        for axis in range(3):
            expected = ours(profile, axis, us)
            # int16 truncation of a float32: one count either side of ours, truncated
            assert abs(got[axis] - math.trunc(expected)) <= 1, (axis, us, got[axis], expected)
            worst = max(worst, abs(got[axis] - expected))
    assert worst < 2.0


def test_the_encoder_sends_the_us_the_firmware_rates_nearest(
    firmware: tuple[RateProfileConfig, Firmware],
) -> None:
    """For commands near each curve's corners: no neighbour of the chosen µs gives a
    firmware rate (after its limit) nearer the command, beyond the int16 truncation."""
    profile, fw = firmware
    enc = RcEncoder(profile, FC)
    limits = [float(v) for v in profile.rate_limit]
    for fraction in (-1.0, -0.985, -0.93, -0.5, 0.07, 0.5, 0.93, 0.985, 0.999):
        commands_dps = [fraction * enc.axes[a].max_rate_dps for a in range(3)]
        rates_flu = np.radians([commands_dps[a] * BF_SETPOINT_SIGN_FROM_FLU[a] for a in range(3)])
        frame = enc.encode(0.3, rates_flu, armed=True)
        chosen = [frame[CHANNELS[a]] for a in range(3)]
        readings = {
            d: fw.angle_rates(*(min(2000, max(1000, u + d)) for u in chosen)) for d in (-1, 0, 1)
        }
        for axis in range(3):
            command = commands_dps[axis]
            miss = {
                d: abs(max(-limits[axis], min(limits[axis], readings[d][axis])) - command)
                for d in readings
            }
            assert miss[0] <= min(miss[-1], miss[1]) + 1.0, (
                axis, fraction, command, chosen[axis], {d: readings[d][axis] for d in readings}
            )  # fmt: skip
