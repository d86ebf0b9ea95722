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
