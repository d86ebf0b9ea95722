"""The package is one pure-Python build: a tree that still holds compiled modules of an
earlier build beside their sources is refused at import, with the files to remove."""

from __future__ import annotations

import importlib.machinery
import shutil
import subprocess
import sys
from pathlib import Path

import swooper_rt
from swooper_rt import stale_extensions

SUFFIX = importlib.machinery.EXTENSION_SUFFIXES[0]


def test_an_extension_beside_its_source_is_stale(tmp_path: Path) -> None:
    (tmp_path / "control").mkdir()
    (tmp_path / "control" / "core.py").write_text("")
    (tmp_path / "control" / f"core{SUFFIX}").write_bytes(b"")
    (tmp_path / f"lonely{SUFFIX}").write_bytes(b"")  # no source beside it: not ours to judge
    (tmp_path / "plain.py").write_text("")
    assert stale_extensions(tmp_path) == [tmp_path / "control" / f"core{SUFFIX}"]


def test_the_installed_package_has_no_stale_extension() -> None:
    assert stale_extensions() == []


def test_importing_a_tree_with_a_stale_extension_fails_clearly(tmp_path: Path) -> None:
    pkg = tmp_path / "swooper_rt"
    pkg.mkdir()
    shutil.copy(Path(swooper_rt.__file__), pkg / "__init__.py")
    (pkg / "vecmath.py").write_text("")
    (pkg / f"vecmath{SUFFIX}").write_bytes(b"")
    out = subprocess.run(
        [sys.executable, "-c", "import swooper_rt"],
        cwd=tmp_path, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode != 0
    assert "ImportError" in out.stderr and f"swooper_rt/vecmath{SUFFIX}" in out.stderr
    assert "-delete" in out.stderr
