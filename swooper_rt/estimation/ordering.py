"""The order in which one tick's mocap and IMU samples reach the estimator (pure)."""

from __future__ import annotations

import math


def time_order(t_a: list[float], t_b: list[float]) -> list[int]:
    """Merge order of two sample lists by time, as positions in ``a + b`` (``k < len(a)``
    is ``a[k]``, else ``b[k - len(a)]``): ties to ``a``, each list's own order kept for
    equal times (a stable sort of both by ``(t, list)``). Each list is normally already in
    time order: then a linear merge."""
    n_a, n_b = len(t_a), len(t_b)
    if not (_ascending(t_a) and _ascending(t_b)):
        keyed = [(t, k) for k, t in enumerate(t_a)]
        keyed.extend((t, n_a + k) for k, t in enumerate(t_b))
        keyed.sort()
        return [k for _, k in keyed]
    out: list[int] = []
    i = j = 0
    while i < n_a or j < n_b:
        if j >= n_b or (i < n_a and t_a[i] <= t_b[j]):
            out.append(i)
            i += 1
        else:
            out.append(n_a + j)
            j += 1
    return out


def _ascending(ts: list[float]) -> bool:
    return all(ts[k] >= ts[k - 1] for k in range(1, len(ts)))


def time_key(t: object) -> float:
    """Sort key of a sample time; malformed times sort last (the estimator rejects them)."""
    if type(t) is float:
        return t if -math.inf < t < math.inf else math.inf
    try:
        f = float(t)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return math.inf
    return f if math.isfinite(f) else math.inf
