"""core.time_order: the tick's merge of mocap and IMU samples by time."""

from __future__ import annotations

import math

from hypothesis import given
from hypothesis import strategies as st

from swooper_rt.control.core import time_order

times = st.lists(st.sampled_from([0.0, 0.01, 0.02, 0.03, math.inf]), max_size=12)


def _stable_sort(t_a: list[float], t_b: list[float]) -> list[tuple[bool, int]]:
    tagged = [(t, False, k) for k, t in enumerate(t_a)] + [(t, True, k) for k, t in enumerate(t_b)]
    return [(b, k) for _, b, k in sorted(tagged, key=lambda x: (x[0], x[1]))]


def test_hand_computed_merge_puts_mocap_first_on_ties() -> None:
    assert time_order([0.0, 0.02], [0.01, 0.02, 0.03]) == [
        (False, 0), (True, 0), (False, 1), (True, 1), (True, 2),
    ]  # fmt: skip
    assert time_order([], []) == []
    assert time_order([0.03, 0.01], []) == [(False, 1), (False, 0)]  # out of order: sorted


@given(times, times)
def test_equals_a_stable_sort_by_time_then_source(t_a: list[float], t_b: list[float]) -> None:
    assert time_order(t_a, t_b) == _stable_sort(t_a, t_b)


@given(times, times)
def test_ordered_inputs_merge_the_same_as_a_sort(t_a: list[float], t_b: list[float]) -> None:
    t_a, t_b = sorted(t_a), sorted(t_b)
    assert time_order(t_a, t_b) == _stable_sort(t_a, t_b)
