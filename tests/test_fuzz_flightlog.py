"""Fuzzing of the flight-log reader behind ``swooper-rt replay LOG``.

A short policy-flown lockstep HIL mission is recorded once; seeded mutations of its
``meta.json`` (keys deleted or retyped, JSON broken or truncated), of its chunk archives
(bytes flipped, truncated, arrays dropped, reshaped or retyped) and of ``summary.json``
are replayed. Property: ``swooper-rt replay`` returns 0, 1 or 2 and never raises; a 2
comes with a ``swooper-rt replay:`` message. ``SWOOPER_FUZZ_EXAMPLES`` sets the
mutations per kind (default 12).

Any exception out of the reader fails the test, naming the runtime function that raised.
"""

from __future__ import annotations

import copy
import io
import itertools
import json
import math
import os
import random
import shutil
import traceback
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from swooper_rt.cli import main as cli_main
from swooper_rt.control.contract import ActionScaling
from swooper_rt.control.policy import save_policy

EXAMPLES = int(os.environ.get("SWOOPER_FUZZ_EXAMPLES", "12"))
WRONG: list[Any] = ["x", 5, -1, None, True, [], {}, [1, 2], {"a": 1}, 1e300, math.inf]


@pytest.fixture(scope="module")
def flown(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("fuzzlog")
    rnd = np.random.default_rng(3)
    sizes = [17, 16, 16, 5]
    ws = [rnd.normal(0, 0.3, (o, i)) for i, o in itertools.pairwise(sizes)]
    bs = [rnd.normal(0, 0.1, o) for o in sizes[1:]]
    policy = save_policy(d / "p.npz", ws, bs, ActionScaling(), {"tool": "fuzz"})
    log = d / "log"
    cli_main(["--hil", "--controller", "policy", "--policy", str(policy), "--log", str(log)])
    assert cli_main(["replay", str(log)]) == 0, "the unmutated log replays"
    return log


def raised_in(exc: BaseException) -> str:
    """The innermost swooper_rt function on the traceback of ``exc``."""
    frames = [
        f
        for f in traceback.extract_tb(exc.__traceback__)
        if "swooper_rt" in f.filename and not f.name.startswith("<")
    ]
    return frames[-1].name if frames else ""


def replay(log: Path, capsys: pytest.CaptureFixture[str]) -> int:
    """Exit code of ``swooper-rt replay LOG``; any exception fails the test."""
    try:
        code = cli_main(["replay", str(log)])
    except Exception as exc:
        where = raised_in(exc)
        pytest.fail(f"replay raised {type(exc).__name__} in {where}: {exc}")
    err = capsys.readouterr().err
    assert code in (0, 1, 2)
    if code == 2:
        assert "swooper-rt replay:" in err
    return code


def fresh_copy(flown: Path, tmp_path: Path, k: int) -> Path:
    dst = tmp_path / f"log{k}"
    shutil.copytree(flown, dst)
    return dst


def mutate_json(tree: Any, rnd: random.Random) -> Any:
    """``tree`` with one entry, 1-3 levels deep, deleted or given a wrong value."""
    tree = copy.deepcopy(tree)
    parent: Any = None
    key: Any = None
    node = tree
    for _ in range(rnd.randint(1, 3)):
        keys = list(node) if isinstance(node, dict) else list(range(len(node)))
        if not keys:
            break
        parent, key = node, rnd.choice(keys)
        node = parent[key]
        if not isinstance(node, dict | list) or rnd.random() < 0.4:
            break
    if parent is None:
        return rnd.choice(WRONG)
    if isinstance(parent, dict) and rnd.random() < 0.3:
        del parent[key]
    else:
        parent[key] = copy.deepcopy(rnd.choice(WRONG))
    return tree


def test_mutated_meta_json_replays_or_is_refused(flown: Path, tmp_path: Path, capsys) -> None:
    meta = json.loads((flown / "meta.json").read_text())
    text = (flown / "meta.json").read_text()
    rnd = random.Random(31)
    codes = []
    for k in range(2 * EXAMPLES):
        log = fresh_copy(flown, tmp_path, k)
        if k % 3 == 2:
            (log / "meta.json").write_text(text[: rnd.randrange(len(text))])
        else:
            (log / "meta.json").write_text(json.dumps(mutate_json(meta, rnd)))
        codes.append(replay(log, capsys))
        shutil.rmtree(log)
    assert 2 in codes


def rewrite_chunk(path: Path, rnd: random.Random) -> None:
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: np.array(z[k]) for k in z.files}
    name = rnd.choice(sorted(arrays))
    kind = rnd.choice(["drop", "short", "dtype", "scalar", "2d"])
    v = arrays[name]
    if kind == "drop":
        del arrays[name]
    elif kind == "short":
        arrays[name] = v[: max(0, len(v) - rnd.randint(1, 3))] if v.ndim else v
    elif kind == "dtype":
        arrays[name] = v.astype("U3") if v.dtype.kind != "U" else np.zeros(v.shape)
    elif kind == "scalar":
        arrays[name] = np.array(1.0)
    else:
        arrays[name] = np.zeros((2, 2, 2))
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    path.write_bytes(buf.getvalue())


def test_mutated_chunks_replay_or_are_refused(flown: Path, tmp_path: Path, capsys) -> None:
    rnd = random.Random(32)
    for k in range(2 * EXAMPLES):
        log = fresh_copy(flown, tmp_path, k)
        chunks = sorted(log.glob("chunk-*.npz"))
        assert chunks
        chunk = rnd.choice(chunks)
        if k % 2 == 0:
            data = bytearray(chunk.read_bytes())
            if rnd.random() < 0.5:
                data = data[: rnd.randrange(len(data))]
            else:
                for _ in range(rnd.randint(1, 4)):
                    data[rnd.randrange(len(data))] = rnd.randrange(256)
            chunk.write_bytes(bytes(data))
        else:
            rewrite_chunk(chunk, rnd)
        replay(log, capsys)
        shutil.rmtree(log)


def test_garbage_summary_json_is_survived(flown: Path, tmp_path: Path, capsys) -> None:
    for k, text in enumerate(["", "{", "[1, 2]", "null", '{"ticks": "many"}', "\x00\x01"]):
        log = fresh_copy(flown, tmp_path, k)
        (log / "summary.json").write_text(text)
        # a summary that does not read means the end of the flight cannot be vouched for
        assert replay(log, capsys) in (0, 1, 2)
        shutil.rmtree(log)


BAD_META: dict[str, Any] = {
    "format_version list": {"format_version": [1]},
    "format_version text": {"format_version": "x"},
    "fields number": {"fields": 5},
    "policy number": {"policy": 5},
}


@pytest.mark.parametrize("change", BAD_META.values(), ids=BAD_META.keys())
def test_ill_typed_meta_entry_is_exit_2(flown: Path, tmp_path: Path, capsys, change) -> None:
    log = fresh_copy(flown, tmp_path, 0)
    meta = json.loads((log / "meta.json").read_text())
    (log / "meta.json").write_text(json.dumps({**meta, **change}))
    assert replay(log, capsys) == 2


@pytest.mark.parametrize("kind", ["scalar", "short"])
def test_chunk_with_inconsistent_arrays_is_skipped_or_exit_2(
    flown: Path, tmp_path: Path, capsys, kind: str
) -> None:
    log = fresh_copy(flown, tmp_path, 0)
    chunk = sorted(log.glob("chunk-*.npz"))[0]
    with np.load(chunk, allow_pickle=False) as z:
        arrays = {k: np.array(z[k]) for k in z.files}
    name = "pilot" if kind == "short" else "t"
    arrays[name] = arrays[name][:1] if kind == "short" else np.array(1.0)
    np.savez(chunk, **arrays)
    assert replay(log, capsys) in (0, 1, 2)
