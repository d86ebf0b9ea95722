"""swooper-rt replay: a policy-flown HIL log verifies bit for bit; a tampered one fails at the
first altered tick; a changed policy file is refused; the log converts to a rerun recording."""

from __future__ import annotations

import itertools
import shutil

import numpy as np
import pytest
from rerun.chunk import RrdReader

from swooper_rt.cli import main as cli_main
from swooper_rt.control.contract import ActionScaling
from swooper_rt.control.policy import save_policy
from swooper_rt.telemetry.recorder import read_log
from swooper_rt.telemetry.replay import policy_for, replay_log


def random_policy(path, seed: int):
    rng = np.random.default_rng(seed)
    sizes = [17, 64, 64, 5]
    w = [rng.normal(0, 0.3, (o, i)) for i, o in itertools.pairwise(sizes)]
    b = [rng.normal(0, 0.1, o) for o in sizes[1:]]
    prov = {"tool": "test", "commit": "none", "seed": seed, "steps": 0, "wall_time_s": 0.0}
    return save_policy(path, w, b, ActionScaling(), prov)


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    d = tmp_path_factory.mktemp("replay")
    policy = random_policy(d / "p.npz", 0)
    log = d / "log"
    cli_main(["--hil", "--controller", "policy", "--policy", str(policy), "--log", str(log)])
    flight = read_log(log)
    assert np.sum(flight.ticks["pilot"] == "policy") >= 5
    return d, policy, log


def test_hil_log_replays_bit_for_bit(flown, capsys):
    _, _, log = flown
    assert cli_main(["replay", str(log)]) == 0
    out = capsys.readouterr().out
    assert "OK" in out and "policy ticks checked" in out
    flight = read_log(log)
    r = replay_log(flight, policy_for(flight))
    n_policy = int(np.sum(flight.ticks["pilot"] == "policy"))
    assert r.ok and r.checked == n_policy
    assert sum(r.skipped.values()) == len(flight) - n_policy


def tamper(src, dst, bits: int = 1):
    """Copy a log and flip the lowest mantissa bit(s) of one policy tick's recorded raw action."""
    shutil.copytree(src, dst)
    flight = read_log(dst)
    row = int(np.flatnonzero(flight.ticks["pilot"] == "policy")[2])
    tick = int(flight.ticks["tick"][row])
    for chunk in sorted(dst.glob("chunk-*.npz")):
        with np.load(chunk) as z:
            arrays = {k: z[k] for k in z.files}
        hit = np.flatnonzero(arrays["tick"] == tick)
        if hit.size:
            raw = arrays["raw_action"]
            raw[hit[0], 1] = (raw[hit[0], 1].view(np.int64) ^ bits).view(np.float64)
            with chunk.open("wb") as fh:
                np.savez(fh, **arrays)
    return tick


def test_tampered_log_reports_the_first_mismatching_tick(flown, tmp_path, capsys):
    _, _, log = flown
    tick = tamper(log, tmp_path / "bad")
    assert cli_main(["replay", str(tmp_path / "bad")]) == 1
    out = capsys.readouterr().out
    assert "MISMATCH" in out and f"first mismatch: tick {tick} " in out and "raw_action" in out


def test_other_policy_does_not_replay(flown, tmp_path, capsys):
    _, _, log = flown
    other = random_policy(tmp_path / "other.npz", 1)
    assert cli_main(["replay", str(log), "--policy", str(other)]) == 1
    assert "first mismatch" in capsys.readouterr().out


def test_changed_policy_file_is_refused(flown, tmp_path, capsys):
    _d, policy, log = flown
    moved = tmp_path / "log"
    shutil.copytree(log, moved)
    backup = policy.read_bytes()
    try:
        random_policy(policy, 2)
        assert cli_main(["replay", str(moved)]) == 2
        assert "differs from the recorded" in capsys.readouterr().err
    finally:
        policy.write_bytes(backup)


def test_log_converts_to_rerun_recording(flown, tmp_path, capsys):
    _, _, log = flown
    rrd = tmp_path / "replay.rrd"
    assert cli_main(["replay", str(log), "--rerun-save", str(rrd)]) == 0
    rows = sum(
        c.num_rows for c in RrdReader(rrd).stream().to_chunks() if c.entity_path == "/world/drone"
    )
    assert rows == int(np.sum(read_log(log).ticks["estimate_valid"] > 0))  # the drone once seen
