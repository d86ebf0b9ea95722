"""Small-vector helpers on Python floats for the control tick.

A NumPy call on a 3-vector costs a few microseconds of overhead, more than the
arithmetic; these take arrays (via ``tolist``) or sequences. Norms give the same
Euclidean value as NumPy (NaN in, NaN out).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def as_floats(values: object, n: int) -> tuple[float, ...] | None:
    """``values`` as a tuple of ``n`` Python floats, or None if it is not that shape or
    type. A tuple of ``n`` floats (what the drivers deliver) comes back as it is."""
    # the common types first: naming np.ndarray is a module attribute lookup
    if type(values) is tuple:
        out: object = values
    elif type(values) is list:
        out = tuple(values)
    elif type(values) is np.ndarray:
        out = _listed(values.tolist())  # a 0-d array lists as a scalar
    else:
        try:
            tolist = getattr(values, "tolist", None)
            out = _listed(tolist() if tolist is not None else list(values))  # type: ignore[call-overload]
        except TypeError:
            return None
    if not isinstance(out, tuple) or len(out) != n:
        return None
    for x in out:
        if type(x) is not float:
            break
    else:
        return out
    try:
        return tuple([float(x) for x in out])
    except (TypeError, ValueError):
        return None


def _listed(x: object) -> tuple[object, ...] | None:
    """A list's items as a tuple; None for anything else."""
    return tuple(x) if isinstance(x, list) else None


def clamp(v: float, lo: float, hi: float) -> float:
    """``v`` limited to [lo, hi] (NaN stays NaN)."""
    return lo if v < lo else hi if v > hi else v


def vec3(v: Sequence[float] | np.ndarray) -> tuple[float, float, float]:
    """The three components of ``v`` (a sequence or an array) as a tuple of floats."""
    if (type(v) is list or type(v) is tuple) and len(v) == 3:
        x, y, z = v[0], v[1], v[2]
        if type(x) is float and type(y) is float and type(z) is float:
            return (x, y, z)
    if type(v) is np.ndarray:
        v = v.tolist()
    if len(v) != 3:
        raise ValueError(f"expected a 3-vector, got {len(v)} values")
    x, y, z = v
    return (float(x), float(y), float(z))


def quat4(q: Sequence[float] | np.ndarray) -> tuple[float, float, float, float]:
    """The four components ``(w, x, y, z)`` of ``q`` as a tuple of floats."""
    if (type(q) is list or type(q) is tuple) and len(q) == 4:
        w, x, y, z = q[0], q[1], q[2], q[3]
        if type(w) is float and type(x) is float and type(y) is float and type(z) is float:
            return (w, x, y, z)
    if type(q) is np.ndarray:
        q = q.tolist()
    if len(q) != 4:
        raise ValueError(f"expected 4 quaternion components, got {len(q)}")
    w, x, y, z = q
    return (float(w), float(x), float(y), float(z))


def norm3(v: np.ndarray | Sequence[float]) -> float:
    """Euclidean norm of a 3-vector."""
    x, y, z = vec3(v)
    return math.sqrt(x * x + y * y + z * z)


def dist3(a: np.ndarray | Sequence[float], b: np.ndarray | Sequence[float]) -> float:
    """Euclidean distance between two 3-vectors."""
    ax, ay, az = vec3(a)
    bx, by, bz = vec3(b)
    dx, dy, dz = ax - bx, ay - by, az - bz
    return math.sqrt(dx * dx + dy * dy + dz * dz)


def dist2(a: np.ndarray | Sequence[float], b: np.ndarray | Sequence[float]) -> float:
    """Euclidean distance between the first two components (x, y) of two vectors."""
    dx, dy = float(a[0]) - float(b[0]), float(a[1]) - float(b[1])
    return math.sqrt(dx * dx + dy * dy)
