"""Pure gate functions of swooper_rt.estimation.gates."""

from __future__ import annotations

import math

import pytest

from swooper_rt.estimation import gates


def test_quaternion_gate_rejects_zero_and_non_unit_and_canonicalises_the_rest() -> None:
    assert gates.quaternion_gate([0.0, 0.0, 0.0, 0.0], 0.05)[0] == gates.ZERO_QUATERNION
    assert gates.quaternion_gate([1.2, 0.0, 0.0, 0.0], 0.05)[0] == gates.NON_UNIT_QUATERNION
    reason, q = gates.quaternion_gate([-0.99, 0.0, 0.1, 0.0], 0.05)
    assert reason is None
    assert q[0] > 0 and q[2] < 0  # same rotation, scalar part made positive
    assert math.sqrt(sum(c * c for c in q)) == pytest.approx(1.0, abs=1e-15)


def test_order_gate_and_implied_speed() -> None:
    assert gates.order_gate(1.0, -math.inf) is None
    assert gates.order_gate(1.0, 1.0) == gates.DUPLICATE
    assert gates.order_gate(0.5, 1.0) == gates.OUT_OF_ORDER
    noise = 0.001
    assert gates.implied_speed(3.0 * math.sqrt(2.0) * noise, 0.01, noise) == 0.0
    assert gates.implied_speed(0.1, 0.01, noise) == pytest.approx(
        (0.1 - 3.0 * math.sqrt(2.0) * noise) / 0.01
    )
    assert gates.implied_speed(0.1, 0.0, noise) == math.inf
