"""swooper-rt: the onboard runtime of the Swooper aerial-grasping drone.

The control tick's modules may be compiled by mypyc at install time (``setup.py``). This
module decides, before any of them is imported, whether the compiled ones are used:
``COMPILED`` says which runs and ``COMPILED_WHY`` why.
"""

from __future__ import annotations

import hashlib
import importlib.abc
import importlib.util
import json
import os
import sys
from pathlib import Path

__version__ = "0.1.0"

_HERE = Path(__file__).resolve().parent
_MANIFEST = _HERE / "_compiled.json"


def _source(module: str, root: Path = _HERE.parent) -> Path:
    return root.joinpath(*module.split(".")).with_suffix(".py")


def compiled_status(
    manifest_path: Path = _MANIFEST, root: Path = _HERE.parent, env: dict | None = None
) -> tuple[bool, str, list[str]]:
    """(use the compiled modules, why, the modules to import from source when not).

    The last is every module the manifest names plus any with an extension left beside
    its ``.py`` (an earlier build), so that no stale extension loads. Compiled only when
    ``manifest_path`` (written by ``setup.py``) is readable, the source of every compiled
    module under ``root`` still has the sha256 it was compiled from, ``SWOOPER_RT_PURE``
    is unset (or 0) in ``env`` and the shared library is importable.
    """
    env = os.environ if env is None else env
    try:
        manifest = json.loads(manifest_path.read_text())
        modules: dict[str, str] = manifest["modules"]
        group = manifest["group"]
    except FileNotFoundError:
        return False, "pure Python (not compiled at install)", _extension_modules(root)
    except (OSError, ValueError, KeyError, TypeError) as e:
        why = f"pure Python ({manifest_path.name} unreadable: {e})"
        return False, why, _extension_modules(root)
    names = sorted(set(modules) | set(_extension_modules(root)))
    if env.get("SWOOPER_RT_PURE", "") not in ("", "0"):
        return False, "pure Python (SWOOPER_RT_PURE is set)", names
    for name, sha in modules.items():
        try:
            now = hashlib.sha256(_source(name, root).read_bytes()).hexdigest()
        except OSError:
            now = ""
        if now != sha:
            why = f"pure Python ({name} changed since it was compiled: pip install -e . again)"
            return False, why, names
    if importlib.util.find_spec(f"{group}__mypyc") is None:
        return False, "pure Python (the compiled library is missing: the C build failed)", names
    return True, f"compiled with mypyc ({len(names)} modules)", names


def _extension_modules(root: Path) -> list[str]:
    """Modules under ``root/swooper_rt`` that have both a compiled extension and a ``.py``."""
    names = []
    for ext in (root / "swooper_rt").rglob("*.so"):
        source = ext.with_name(ext.name.split(".", 1)[0] + ".py")
        if source.exists():
            names.append(".".join(source.relative_to(root).with_suffix("").parts))
    return sorted(names)


class _SourceFinder(importlib.abc.MetaPathFinder):
    """Imports the named modules from their ``.py`` files, past any compiled extension."""

    def __init__(self, names: list[str]) -> None:
        self.names = set(names)

    def find_spec(self, fullname, path=None, target=None):  # type: ignore[no-untyped-def]
        if fullname not in self.names:
            return None
        return importlib.util.spec_from_file_location(fullname, _source(fullname))


COMPILED, COMPILED_WHY, _names = compiled_status()
if not COMPILED and _names:
    sys.meta_path.insert(0, _SourceFinder(_names))
