"""swooper-rt: the onboard runtime of the Swooper aerial-grasping drone.

One build: the package is pure Python (docs/performance.md gives the tick's budget and what
it measures). A checkout that an earlier version compiled may still hold C extensions of
some modules beside their sources; Python would import those instead of the source, so
importing the package refuses that tree with the files to remove.
"""

from __future__ import annotations

import importlib.machinery
from pathlib import Path

__version__ = "0.1.0"

_HERE = Path(__file__).resolve().parent


def stale_extensions(package: Path = _HERE) -> list[Path]:
    """Compiled extension modules under ``package`` that sit beside a ``.py`` of the same
    module (left by an earlier compiled build): Python would import them, not the source."""
    suffixes = tuple(importlib.machinery.EXTENSION_SUFFIXES)
    return [
        path
        for path in sorted(package.rglob("*"))
        if path.name.endswith(suffixes) and path.with_name(path.name.split(".")[0] + ".py").exists()
    ]


_stale = stale_extensions()
if _stale:
    _names = ", ".join(str(p.relative_to(_HERE.parent)) for p in _stale[:3])
    raise ImportError(
        f"swooper_rt: {len(_stale)} compiled module(s) from an earlier build would shadow "
        f"their sources ({_names}{', ...' if len(_stale) > 3 else ''}); remove them "
        f"(find {_HERE} -name '*.so' -delete) and reinstall"
    )
