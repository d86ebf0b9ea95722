"""Fuzzing of the estimator's inputs: malformed, non-finite, huge, replayed, out-of-order
and duplicate mocap poses and IMU samples, with random contents, shapes and types.

Properties for every sample: ``add_mocap`` / ``add_imu`` never raise; exactly one
outcome counter (accepted, rejected by reason, unknown body) goes up; a rejected
sample leaves ``estimate(t)`` and ``object_estimate(t)`` exactly as they were; and
a nominal stream with garbage mixed in ends in exactly the state of the nominal
stream alone. Hypothesis, derandomised; ``SWOOPER_FUZZ_EXAMPLES`` sets the number
of examples (default 60).
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swooper_rt.config import EstimationConfig
from swooper_rt.estimation.estimator import Estimator
from swooper_rt.samples import ImuSample, PoseSample

EXAMPLES = int(os.environ.get("SWOOPER_FUZZ_EXAMPLES", "60"))
FUZZ = settings(
    max_examples=EXAMPLES,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
DT = 1 / 150
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])
OUTCOME_PREFIXES = ("drone.accepted", "drone.rejected.", "object.accepted", "object.rejected.")

# ------------------------------------------------------------------ strategies

ZERO_D_VALUES = [np.array(1.0), np.float64(1.0), np.array(math.nan)]

odd_floats = st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e300, 1e308, 0.0, -0.0])
any_float = st.one_of(st.floats(allow_nan=True, allow_infinity=True), odd_floats)
scalar_junk = st.one_of(
    any_float,
    st.integers(min_value=-(10**30), max_value=10**30),
    st.none(),
    st.text(max_size=5),
    st.booleans(),
    st.binary(max_size=4),
)


def arrays_of(n: int) -> st.SearchStrategy[Any]:
    """Vectors that are mostly of the right length ``n`` but of any type, shape and content."""
    good_len = st.lists(any_float, min_size=n, max_size=n)
    return st.one_of(
        good_len.map(lambda v: np.array(v, dtype=float)),
        good_len.map(tuple),
        good_len,
        st.lists(any_float, min_size=0, max_size=n + 3).map(np.array),
        good_len.map(lambda v: np.array(v, dtype=float).reshape(n, 1)),
        good_len.map(lambda v: np.array(v, dtype=float).reshape(1, n)),
        st.lists(st.integers(-5, 5), min_size=n, max_size=n).map(np.array),
        st.lists(scalar_junk, min_size=n, max_size=n),
        st.lists(st.complex_numbers(max_magnitude=2), min_size=n, max_size=n).map(np.array),
        st.just(np.zeros((n, n))),
        st.sampled_from(ZERO_D_VALUES),
        st.just(np.array(["1.0"] * n)),
        scalar_junk,
        st.dictionaries(st.text(max_size=2), st.floats(), max_size=n),
    )


def unit_quat_or_junk() -> st.SearchStrategy[Any]:
    unit = st.lists(st.floats(-1, 1), min_size=4, max_size=4).map(
        lambda v: np.array(v) / n if (n := float(np.linalg.norm(v))) > 1e-3 else LEVEL
    )
    return st.one_of(unit, arrays_of(4))


bodies = st.one_of(
    st.sampled_from(["drone", "box", "other", "", "DRONE"]),
    scalar_junk,
    st.just(np.array(["drone"])),
    st.just(["drone"]),
)


@st.composite
def garbage_pose(draw: st.DrawFn, t_now: float) -> PoseSample:
    t = draw(st.one_of(st.floats(t_now - 1, t_now + 0.02), scalar_junk))
    ts = draw(st.one_of(st.floats(t_now + 999, t_now + 1000.02), scalar_junk))
    pos = draw(st.one_of(arrays_of(3), st.just(np.array([0.0, 0.0, 1.0]))))
    return PoseSample(draw(bodies), t, ts, pos, draw(unit_quat_or_junk()), draw(scalar_junk))


@st.composite
def garbage_imu(draw: st.DrawFn, t_now: float) -> ImuSample:
    t = draw(st.one_of(st.floats(t_now - 1, t_now + 0.02), scalar_junk))
    return ImuSample(t, draw(arrays_of(3)), draw(arrays_of(3)))


@st.composite
def malformed_pose(draw: st.DrawFn, t_now: float) -> PoseSample:
    """A pose the gates must reject whatever the filter state: broken form or non-finite."""
    body = draw(st.sampled_from(["drone", "box"]))
    bad = draw(st.sampled_from(["position", "quaternion", "t", "t_source"]))
    junk = draw(
        st.one_of(
            st.sampled_from([math.nan, math.inf, -math.inf, None, "x", b"", (1.0,), [], {}]),
            st.just(np.zeros((2, 2))),
        )
    )
    fields: dict[str, Any] = {
        "position": np.array([0.0, 0.0, 1.0]),
        "quaternion": LEVEL.copy(),
        "t": t_now,
        "t_source": t_now + 1000.0,
    }
    if bad in ("position", "quaternion"):
        n = 3 if bad == "position" else 4
        shape_bad = draw(st.sampled_from(["nan", "short", "long", "junk"]))
        v = fields[bad].copy()
        if shape_bad == "nan":
            v[draw(st.integers(0, n - 1))] = draw(st.sampled_from([math.nan, math.inf, -math.inf]))
        elif shape_bad == "short":
            v = v[:-1]
        elif shape_bad == "long":
            v = np.append(v, 0.0)
        else:
            v = junk
        fields[bad] = v
    else:
        fields[bad] = junk if not isinstance(junk, np.ndarray) else math.nan
    return PoseSample(
        body, fields["t"], fields["t_source"], fields["position"], fields["quaternion"]
    )


@st.composite
def malformed_imu(draw: st.DrawFn, t_now: float) -> ImuSample:
    bad = draw(st.sampled_from(["gyro", "accel", "t"]))
    fields: dict[str, Any] = {
        "t": t_now,
        "gyro": np.zeros(3),
        "accel": np.array([0.0, 0.0, 9.81]),
    }
    if bad == "t":
        fields["t"] = draw(st.sampled_from([math.nan, math.inf, None, "now", [t_now]]))
    else:
        fields[bad] = draw(
            st.sampled_from(
                [
                    np.array([math.nan, 0.0, 0.0]),
                    np.array([0.0, math.inf, 0.0]),
                    np.zeros(2),
                    np.zeros(4),
                    np.zeros((3, 1)),
                    None,
                    "abc",
                    [0.0, "x", 1.0],
                ]
            )
        )
    return ImuSample(fields["t"], fields["gyro"], fields["accel"])


# ------------------------------------------------------------------ found bugs

ZERO_D = [np.array(1.0), np.float64(1.0)]
"""Found by this fuzzer (``len()`` of a 0-d ``tolist()``), fixed in gates.as_floats."""


@pytest.mark.parametrize("value", ZERO_D, ids=["0d-array", "numpy-scalar"])
@pytest.mark.parametrize("field", ["gyro", "accel", "position", "quaternion"])
def test_zero_dimensional_vectors_are_malformed(field: str, value: Any) -> None:
    est = hovering(10)
    if field in ("gyro", "accel"):
        kw = {"gyro": np.zeros(3), "accel": np.array([0.0, 0.0, 9.81]), field: value}
        assert not est.add_imu(ImuSample(1.0, kw["gyro"], kw["accel"]))
        assert est.stats["imu.rejected.malformed"] == 1
    else:
        kw = {"position": np.zeros(3), "quaternion": LEVEL, field: value}
        assert not est.add_mocap(PoseSample("drone", 1.0, 1001.0, kw["position"], kw["quaternion"]))
        assert est.stats["drone.rejected.malformed"] == 1


# ------------------------------------------------------------------ helpers


def hovering(n: int = 150) -> Estimator:
    """An estimator after ``n`` nominal drone poses, IMU samples and object poses."""
    est = Estimator(EstimationConfig(), "drone", "box")
    for k in range(n):
        feed_nominal(est, k)
    return est


def nominal_pose(k: int) -> PoseSample:
    t = k * DT
    p = np.array([0.01 * math.sin(t), 0.0, 1.0 + 0.005 * math.cos(3 * t)])
    return PoseSample("drone", t, t + 1000.0, p, LEVEL.copy())


def nominal_imu(k: int) -> ImuSample:
    return ImuSample(k * DT + 0.001, np.array([0.0, 0.01, 0.0]), np.array([0.0, 0.0, 9.81]))


def nominal_object(k: int) -> PoseSample:
    t = k * DT
    return PoseSample("box", t, t + 1000.0, np.array([0.9, 0.0, 0.6]), LEVEL.copy())


def feed_nominal(est: Estimator, k: int) -> None:
    assert est.add_mocap(nominal_pose(k))
    assert est.add_imu(nominal_imu(k))
    if k % 3 == 0:
        assert est.add_mocap(nominal_object(k))


def outcomes(est: Estimator) -> int:
    """Number of mocap samples counted by outcome (each sample exactly once)."""
    s = est.stats
    return sum(v for k, v in s.items() if k.startswith(OUTCOME_PREFIXES)) + s["unknown_body"]


def imu_outcomes(est: Estimator) -> int:
    return sum(v for k, v in est.stats.items() if k.startswith("imu."))


def snapshot(est: Estimator, t: float) -> list[Any]:
    """Everything the estimator reports at ``t`` (drone and object), as plain values."""
    e, o = est.estimate(t), est.object_estimate(t)
    out: list[Any] = []
    for x, names in ((e, STATE_FIELDS), (o, OBJECT_FIELDS)):
        for name in names:
            v = getattr(x, name)
            out.append(np.asarray(v).tolist() if isinstance(v, np.ndarray) else v)
    return out


STATE_FIELDS = (
    "t", "position", "velocity", "quaternion", "euler", "omega", "accel", "mocap_age",
    "imu_age", "mocap_rate_hz", "valid",
)  # fmt: skip
OBJECT_FIELDS = ("t", "position", "quaternion", "yaw", "tilt", "age", "valid")


def same(a: list[Any], b: list[Any]) -> bool:
    """Equal value by value, NaN equal to NaN."""

    def eq(x: Any, y: Any) -> bool:
        if isinstance(x, list) or isinstance(y, list):
            return bool(np.array_equal(np.array(x), np.array(y), equal_nan=True))
        if isinstance(x, float) and isinstance(y, float):
            return x == y or (math.isnan(x) and math.isnan(y))
        return bool(x == y)

    return len(a) == len(b) and all(eq(x, y) for x, y in zip(a, b, strict=True))


T_NOW = 150 * DT
T_PROBE = T_NOW + 0.01

# ------------------------------------------------------------------ tests


@FUZZ
@given(samples=st.lists(garbage_pose(T_NOW), min_size=1, max_size=8))
def test_random_poses_never_raise_count_once_and_rejections_change_nothing(samples) -> None:
    est = hovering()
    for s in samples:
        before, n_before = snapshot(est, T_PROBE), outcomes(est)
        accepted = est.add_mocap(s)
        assert outcomes(est) == n_before + 1, f"{s} not counted exactly once"
        if not accepted:
            assert same(snapshot(est, T_PROBE), before), f"rejected {s} changed the estimate"


@FUZZ
@given(samples=st.lists(garbage_imu(T_NOW), min_size=1, max_size=8))
def test_random_imu_never_raises_counts_once_and_rejections_change_nothing(samples) -> None:
    est = hovering()
    for s in samples:
        before, n_before = snapshot(est, T_PROBE), imu_outcomes(est)
        accepted = est.add_imu(s)
        assert imu_outcomes(est) == n_before + 1
        if not accepted:
            assert same(snapshot(est, T_PROBE), before), f"rejected {s} changed the estimate"
        else:
            assert math.isfinite(sum(est.estimate(T_PROBE).omega))


@FUZZ
@given(data=st.data())
def test_replayed_out_of_order_and_duplicate_poses_are_rejected_without_trace(data) -> None:
    est = hovering()
    k = data.draw(st.integers(0, 149), label="replayed index")
    kind = data.draw(st.sampled_from(["replay", "duplicate", "out_of_order", "object_replay"]))
    last = nominal_pose(149)
    if kind == "replay":
        s = nominal_pose(k)
    elif kind == "duplicate":
        s = PoseSample("drone", last.t, last.t_source, last.position + 0.003, LEVEL.copy())
    elif kind == "out_of_order":
        dt = data.draw(st.floats(1e-6, 1.0))
        s = PoseSample("drone", last.t + 0.001, last.t_source - dt, last.position, LEVEL.copy())
    else:
        s = nominal_object(3 * (k // 3))
    before = snapshot(est, T_PROBE)
    stats_before = est.stats
    assert not est.add_mocap(s)
    assert same(snapshot(est, T_PROBE), before)
    body = "object" if kind == "object_replay" else "drone"
    reasons = ("duplicate", "out_of_order")
    assert (
        sum(
            est.stats[f"{body}.rejected.{r}"] - stats_before[f"{body}.rejected.{r}"]
            for r in reasons
        )
        == 1
    )


@FUZZ
@given(data=st.data())
def test_replayed_imu_samples_are_rejected_without_trace(data) -> None:
    est = hovering()
    k = data.draw(st.integers(0, 148))
    before = snapshot(est, T_PROBE)
    assert not est.add_imu(nominal_imu(k))
    assert same(snapshot(est, T_PROBE), before)
    assert est.stats["imu.rejected.out_of_order"] == 1


@FUZZ
@given(data=st.data())
def test_nominal_stream_with_malformed_samples_mixed_in_ends_in_the_nominal_state(data) -> None:
    n = 300
    clean, dirty = (
        Estimator(EstimationConfig(), "drone", "box"),
        Estimator(EstimationConfig(), "drone", "box"),
    )
    injected = 0
    for k in range(n):
        feed_nominal(clean, k)
        feed_nominal(dirty, k)
        if k > 5 and data.draw(st.integers(0, 9), label="inject?") == 0:
            t = k * DT
            for _ in range(data.draw(st.integers(1, 3))):
                if data.draw(st.booleans()):
                    assert not dirty.add_mocap(data.draw(malformed_pose(t)))
                else:
                    assert not dirty.add_imu(data.draw(malformed_imu(t)))
                injected += 1
    t_end = n * DT
    assert same(snapshot(dirty, t_end), snapshot(clean, t_end))
    rejected = sum(v for key, v in dirty.stats.items() if ".rejected." in key)
    assert rejected == injected
    assert dirty.stats["drone.accepted"] == clean.stats["drone.accepted"] == n
