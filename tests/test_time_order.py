"""core.time_order: the tick's merge of mocap and IMU samples by time."""

from __future__ import annotations

import math

from hypothesis import given
from hypothesis import strategies as st

from swooper_rt.estimation.ordering import time_order

times = st.lists(st.sampled_from([0.0, 0.01, 0.02, 0.03, math.inf]), max_size=12)


def _stable_sort(t_a: list[float], t_b: list[float]) -> list[int]:
    """Positions in ``t_a + t_b``, stably sorted by time (ties: ``t_a`` first)."""
    both = t_a + t_b
    return sorted(range(len(both)), key=lambda k: (both[k], k >= len(t_a)))


def test_hand_computed_merge_puts_mocap_first_on_ties() -> None:
    # positions in a + b: a[0], b[0], a[1], b[1], b[2]
    assert time_order([0.0, 0.02], [0.01, 0.02, 0.03]) == [0, 2, 1, 3, 4]
    assert time_order([], []) == []
    assert time_order([0.03, 0.01], []) == [1, 0]  # out of order: sorted
    assert time_order([0.02], [0.03, 0.01]) == [2, 0, 1]


@given(times, times)
def test_equals_a_stable_sort_by_time_then_source(t_a: list[float], t_b: list[float]) -> None:
    assert time_order(t_a, t_b) == _stable_sort(t_a, t_b)


@given(times, times)
def test_ordered_inputs_merge_the_same_as_a_sort(t_a: list[float], t_b: list[float]) -> None:
    t_a, t_b = sorted(t_a), sorted(t_b)
    assert time_order(t_a, t_b) == _stable_sort(t_a, t_b)
