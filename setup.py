"""Build hook: compile the control tick's modules with mypyc when it can (docs/performance.md).

Everything else about the package is in pyproject.toml. The modules in ``COMPILED`` are the
ones ``FlightCore.step`` runs every 30 Hz tick; mypyc turns their type-annotated Python into
a C extension (same source, same behaviour, 4-5x faster tick). The build falls back to the
pure-Python package when mypyc or a C compiler is missing, or when ``SWOOPER_RT_PURE=1`` is
set at install time; ``swooper-rt check`` says which one runs. ``SWOOPER_RT_REQUIRE_COMPILED=1``
(CI) makes a failing mypyc an install error instead.

The build also writes ``swooper_rt/_compiled.json`` (the compiled modules and the sha256 of
the source each was compiled from): at import, ``swooper_rt`` loads the pure-Python modules
instead when a source file no longer matches (an edited checkout of an editable install).
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from pathlib import Path

from setuptools import setup

ROOT = Path(__file__).resolve().parent
GROUP = "swooper_rt_tick"
"""mypyc group name: the shared library is the top-level module ``swooper_rt_tick__mypyc``."""
COMPILED = (
    "swooper_rt/vecmath.py",
    "swooper_rt/estimates.py",
    "swooper_rt/samples.py",
    "swooper_rt/estimation/estimator.py",
    "swooper_rt/estimation/gates.py",
    "swooper_rt/estimation/kalman.py",
    "swooper_rt/estimation/rotations.py",
    "swooper_rt/control/contract.py",
    "swooper_rt/control/core.py",
    "swooper_rt/control/fallback.py",
    "swooper_rt/control/mission.py",
    "swooper_rt/control/ote.py",
    "swooper_rt/control/pilots.py",
    "swooper_rt/control/rates.py",
    "swooper_rt/control/rc.py",
    "swooper_rt/control/safety.py",
    "swooper_rt/control/throttle.py",
)
MANIFEST = ROOT / "swooper_rt" / "_compiled.json"


def _module_name(path: str) -> str:
    return path.removesuffix(".py").replace("/", ".")


def write_manifest() -> None:
    """Record what is compiled and from which source (read by ``swooper_rt/__init__.py``)."""
    modules = {
        _module_name(p): hashlib.sha256((ROOT / p).read_bytes()).hexdigest() for p in COMPILED
    }
    MANIFEST.write_text(json.dumps({"group": GROUP, "modules": modules}, indent=1) + "\n")


def compiled_extensions() -> list:
    """The mypyc extensions, or none (pure-Python build) with the reason on stderr."""
    if os.environ.get("SWOOPER_RT_PURE", "") not in ("", "0"):
        print("swooper-rt: SWOOPER_RT_PURE set: pure-Python build", file=sys.stderr)
        MANIFEST.unlink(missing_ok=True)
        return []
    try:
        from mypyc.build import mypycify
    except ImportError as e:
        print(f"swooper-rt: mypyc not available ({e}): pure-Python build", file=sys.stderr)
        MANIFEST.unlink(missing_ok=True)
        return []
    cwd = os.getcwd()
    os.chdir(ROOT)
    try:
        args = ["--follow-imports=silent", "--ignore-missing-imports", *COMPILED]
        exts = mypycify(args, opt_level="3", group_name=GROUP)
    except (Exception, SystemExit) as e:  # mypyc exits on a type error in the sources
        if os.environ.get("SWOOPER_RT_REQUIRE_COMPILED", "") not in ("", "0"):
            raise
        print(f"swooper-rt: mypyc failed ({e!r}): pure-Python build", file=sys.stderr)
        MANIFEST.unlink(missing_ok=True)
        return []
    finally:
        os.chdir(cwd)
    for ext in exts:
        ext.optional = True  # no C compiler: install the pure-Python package
    write_manifest()
    return exts


setup(ext_modules=compiled_extensions())
