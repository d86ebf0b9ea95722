"""Float 3-vector helpers agree with NumPy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swooper_rt.vecmath import dist2, dist3, norm3


def test_norms_and_distances_match_numpy() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        a, b = rng.normal(0, 5, 3), rng.normal(0, 5, 3)
        assert norm3(a) == pytest.approx(float(np.linalg.norm(a)), rel=1e-15)
        assert dist3(a, b) == pytest.approx(float(np.linalg.norm(a - b)), rel=1e-14)
        assert dist3(list(a), tuple(b)) == dist3(a, b)
        assert dist2(a, b[:2]) == pytest.approx(float(np.linalg.norm(a[:2] - b[:2])), rel=1e-14)


def test_nan_propagates_and_wrong_length_is_an_error() -> None:
    assert math.isnan(norm3(np.array([0.0, math.nan, 1.0])))
    assert math.isnan(dist3(np.zeros(3), [0.0, math.nan, 0.0]))
    assert dist3(np.zeros(3), [math.inf, -math.inf, 0.0]) == math.inf
    with pytest.raises(ValueError, match="3-vector"):
        norm3(np.zeros(4))


def test_as_floats_gives_float_tuples_and_refuses_what_is_not_a_vector() -> None:
    from swooper_rt.vecmath import as_floats

    t = (1.0, 2.0, 3.0)
    assert as_floats(t, 3) is t  # what the drivers deliver passes without a copy
    assert as_floats([1.0, 2, 3], 3) == (1.0, 2.0, 3.0)
    got = as_floats(np.array([0.5, 1.5, 2.5]), 3)
    assert got == (0.5, 1.5, 2.5) and all(type(x) is float for x in got)
    assert as_floats((1.0, 2.0), 3) is None
    assert as_floats(np.array(1.0), 3) is None  # 0-d: a scalar, not a vector
    assert as_floats(("a", 1.0, 2.0), 3) is None
    assert as_floats(None, 3) is None
    assert as_floats(range(3), 3) == (0.0, 1.0, 2.0)
