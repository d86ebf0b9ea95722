"""Plausibility gates for mocap and IMU samples (pure functions and tiny trackers).

Every gate returns ``None`` for a sample it passes, or the name of the reason it
rejects it; the estimator counts rejections under these names.
"""

from __future__ import annotations

import math
from typing import Final

from swooper_rt.vecmath import as_floats  # noqa: F401 -- the gates' form check

MALFORMED: Final = "malformed"
NON_FINITE: Final = "non_finite"
ZERO_QUATERNION: Final = "zero_quaternion"
NON_UNIT_QUATERNION: Final = "non_unit_quaternion"
OUT_OF_ORDER: Final = "out_of_order"
DUPLICATE: Final = "duplicate"
POSITION_JUMP: Final = "position_jump"
SPEED: Final = "speed"
GYRO_RANGE: Final = "gyro_range"
ACCEL_RANGE: Final = "accel_range"

POSE_REASONS: Final = (
    MALFORMED,
    NON_FINITE,
    ZERO_QUATERNION,
    NON_UNIT_QUATERNION,
    OUT_OF_ORDER,
    DUPLICATE,
    POSITION_JUMP,
    SPEED,
)
IMU_REASONS: Final = (MALFORMED, NON_FINITE, OUT_OF_ORDER, GYRO_RANGE, ACCEL_RANGE)

NOISE_ALLOWANCE_SIGMAS: Final = 3.0 * math.sqrt(2.0)
"""Distance between two noisy fixes (in position-noise sigmas) not charged to motion."""


def quaternion_gate(
    q: tuple[float, ...] | list[float], tolerance: float
) -> tuple[str | None, tuple[float, ...]]:
    """Reject a zero quaternion or one whose norm differs from 1 by more than ``tolerance``;
    a passing one comes back canonical: unit, ``(w, x, y, z)`` with ``w >= 0``."""
    w, x, y, z = q
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if norm < 1e-6:
        return ZERO_QUATERNION, (w, x, y, z)
    if abs(norm - 1.0) > tolerance:
        return NON_UNIT_QUATERNION, (w, x, y, z)
    inv = -1.0 / norm if w < 0.0 else 1.0 / norm
    return None, (w * inv, x * inv, y * inv, z * inv)


def order_gate(t_source: float, last_t_source: float) -> str | None:
    """Reject a source timestamp (s) equal to (duplicate) or older than the last accepted one.

    ``last_t_source`` is ``-inf`` before the first accepted sample.
    """
    if t_source > last_t_source:
        return None
    return DUPLICATE if t_source == last_t_source else OUT_OF_ORDER


def distance(a: tuple[float, ...] | list[float], b: tuple[float, ...] | list[float]) -> float:
    """Euclidean distance between two 3-vectors."""
    dx, dy, dz = a[0] - b[0], a[1] - b[1], a[2] - b[2]
    return math.sqrt(dx * dx + dy * dy + dz * dz)


def implied_speed(dist_m: float, dt_s: float, position_noise_m: float) -> float:
    """Speed (m/s) implied by moving ``dist_m`` in ``dt_s``, after discounting fix noise.

    Two fixes with per-axis noise ``sigma`` differ by up to about
    ``3 * sqrt(2) * sigma`` with no motion at all; that much is not charged.
    """
    moved = dist_m - NOISE_ALLOWANCE_SIGMAS * position_noise_m
    if moved <= 0.0:
        return 0.0
    if dt_s <= 0.0:
        return math.inf
    return moved / dt_s


def range_gate(values: tuple[float, ...], limit: float, reason: str) -> str | None:
    """Reject when any component's magnitude exceeds ``limit``."""
    for x in values:
        if x > limit or x < -limit:
            return reason
    return None


class ConsistencyTracker:
    """Counts consecutive rejected poses that agree with each other.

    A run of rejections whose source timestamps increase and whose positions
    move plausibly from one to the next (within ``max_jump_m`` and
    ``max_speed_mps``) is a body that really is somewhere else (moved on the
    ground, mocap restarted with a new time base): after ``needed`` of them the
    estimator re-initialises instead of locking out forever.
    """

    __slots__ = (
        "count",
        "last_pos",
        "last_t_source",
        "max_jump_m",
        "max_speed_mps",
        "needed",
        "noise",
    )

    def __init__(self, needed: int, max_jump_m: float, max_speed_mps: float, noise_m: float):
        self.needed = needed
        self.max_jump_m = max_jump_m
        self.max_speed_mps = max_speed_mps
        self.noise = noise_m
        self.count = 0
        self.last_pos: tuple[float, ...] | None = None
        self.last_t_source = 0.0

    def clear(self) -> None:
        """Forget the current run (called on every accepted pose)."""
        self.count = 0
        self.last_pos = None

    def observe(self, position: tuple[float, ...], t_source: float) -> bool:
        """Record one rejected pose; True when the run is long enough to re-initialise."""
        last = self.last_pos
        if last is not None and t_source > self.last_t_source:
            d = distance(position, last)
            dt = t_source - self.last_t_source
            consistent = (
                d <= self.max_jump_m and implied_speed(d, dt, self.noise) <= self.max_speed_mps
            )
        else:
            consistent = False
        self.count = self.count + 1 if consistent else 1
        self.last_pos = position
        self.last_t_source = t_source
        return self.count >= self.needed


class RateMonitor:
    """Sample rate (Hz) over a sliding window of accepted samples.

    The window is selected on the runtime clock ``t`` (so silence empties it);
    intervals are measured on the source clock ``t_source`` (no transport
    jitter). A gap since the last sample longer than the mean interval counts
    as elapsed time, so the rate falls as soon as samples stop coming.
    """

    __slots__ = ("_cap", "_head", "_t", "_ts", "window_s")

    def __init__(self, window_s: float, max_rate_hz: float):
        self.window_s = window_s
        self._cap = int(window_s * max_rate_hz * 2.0) + 16
        """Samples kept at most (a source faster than twice the maximum rate fills it)."""
        # runtime and source times, oldest first; the window starts at index _head
        self._t: list[float] = []
        self._ts: list[float] = []
        self._head = 0

    def clear(self) -> None:
        """Drop all samples (new time base)."""
        self._t = []
        self._ts = []
        self._head = 0

    def push(self, t: float, t_source: float) -> None:
        """Record an accepted sample at runtime time ``t`` and source time ``t_source`` (s)."""
        times = self._t
        times.append(t)
        self._ts.append(t_source)
        horizon = t - self.window_s
        head, n = self._head, len(times)
        while head < n and times[head] < horizon:
            head += 1
        head = max(head, n - self._cap)
        if head >= self._cap:  # drop what left the window, now and then
            del times[:head]
            del self._ts[:head]
            head = 0
        self._head = head

    def rate(self, t: float) -> float:
        """Samples per second at runtime time ``t`` (0 with fewer than two samples in window)."""
        horizon = t - self.window_s
        times = self._t
        first = self._head
        n = len(times)
        while first < n and times[first] < horizon:
            first += 1
        intervals = n - 1 - first
        if intervals < 1:
            return 0.0
        t_last, ts_last = times[-1], self._ts[-1]
        span = ts_last - self._ts[first]
        if span <= 0.0:
            return 0.0
        gap = (t - t_last) - span / intervals
        return intervals / (span + gap) if gap > 0.0 else intervals / span
