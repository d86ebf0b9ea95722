"""``swooper-rt replay LOG``: re-run a flight log's observations through its policy.

For every tick flown by the policy (``pilot == "policy"``) the recorded
observation goes through the policy again; the raw output must equal the
recorded raw action bit for bit, and its clipped value the recorded applied
action. Ticks flown by anything else (classical pilot, fallback, blind
descent, disarmed) did not use the policy: they are skipped and counted.

The policy is the one named in ``meta.json`` (its weights sha256 must match
the recorded one) unless ``--policy FILE`` overrides it.
``--rerun-save FILE.rrd`` also converts the log into a rerun recording.

Nothing lost goes unsaid: every missing or damaged chunk is listed, with the ticks
lost (by range), and every intact chunk is still replayed.

Exit codes: 0 every tick is there and every policy tick matches; 1 a mismatch (the first
is printed) or data lost (missing or damaged chunks, missing ticks, a log not closed
cleanly); 2 the log or the policy cannot be used.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import numpy as np

from swooper_rt.config import Config, ConfigError, convert
from swooper_rt.control.contract import clip_action
from swooper_rt.control.policy import Policy, PolicyError, load_policy
from swooper_rt.telemetry.recorder import FlightLog, LogError, read_log


@dataclass(frozen=True)
class Mismatch:
    """The first tick whose replayed action differs from the recorded one."""

    index: int  # row in the log
    tick: int  # tick counter of the flight
    t: float  # s, mission time
    what: str  # "raw_action" or "action"
    recorded: list[float]
    replayed: list[float]


@dataclass
class ReplayResult:
    ticks: int
    checked: int
    skipped: dict[str, int] = field(default_factory=dict)
    """Ticks not flown by the policy, by pilot name."""
    gaps: int = 0
    """Ticks missing from the log (dropped by the recorder, or in a lost chunk)."""
    mismatch: Mismatch | None = None

    @property
    def ok(self) -> bool:
        """No replayed tick differed (see :func:`lost_text` for what was not there)."""
        return self.mismatch is None


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and a.tobytes() == b.tobytes()


def replay_log(flight: FlightLog, policy: Callable[[np.ndarray], np.ndarray]) -> ReplayResult:
    """Check every policy tick of ``flight`` against ``policy`` (module docstring)."""
    ticks = flight.ticks
    pilots = ticks["pilot"]
    obs, raw, applied = ticks["observation"], ticks["raw_action"], ticks["action"]
    k = ticks["tick"]
    gaps = sum(b - a + 1 for a, b in flight.lost_ticks())
    result = ReplayResult(len(flight), 0, gaps=gaps)
    skipped: Counter[str] = Counter()
    for i in range(len(flight)):
        if pilots[i] != "policy":
            skipped[str(pilots[i])] += 1
            continue
        out = np.asarray(policy(np.ascontiguousarray(obs[i])), dtype=np.float64)
        result.checked += 1
        for what, replayed, recorded in (
            ("raw_action", out, raw[i]),
            ("action", clip_action(out), applied[i]),
        ):
            if not _same_bits(np.asarray(replayed, dtype=np.float64), recorded):
                result.mismatch = Mismatch(
                    i,
                    int(k[i]),
                    float(ticks["t"][i]),
                    what,
                    [float(v) for v in recorded],
                    [float(v) for v in replayed],
                )
                result.skipped = dict(skipped)
                return result
    result.skipped = dict(skipped)
    return result


def policy_for(flight: FlightLog, override: str | None = None) -> Policy:
    """The policy to replay with: ``override``, else the recorded one with its hash checked."""
    if override:
        return load_policy(override)
    rec = flight.meta.get("policy")
    if not isinstance(rec, dict) or not isinstance(rec.get("path"), str) or not rec["path"]:
        raise LogError(f"{flight.path}: no policy recorded (flown without one); use --policy")
    policy = load_policy(rec["path"])
    want = rec.get("policy_sha256") or rec.get("weights_sha256")
    if isinstance(want, str) and want and policy.sha256 != want:
        raise LogError(
            f"{rec['path']}: policy sha256 {policy.sha256[:12]} differs from the recorded"
            f" {want[:12]}; the file changed since the flight (use --policy to force one)"
        )
    return policy


def config_of(flight: FlightLog) -> Config:
    """The flight's config from meta.json (defaults if it no longer validates)."""
    raw = dict(flight.meta.get("config") or {})
    source = raw.pop("source", "")
    try:
        cfg = convert(raw, Config, "meta.json", "")
    except ConfigError:
        return Config()
    return dataclasses.replace(cfg, source=source) if source else cfg


def log_to_rrd(flight: FlightLog, path: str | Path) -> int:
    """Write the log as a rerun recording; returns the number of ticks written."""
    from swooper_rt.telemetry.rerun_sink import RerunScene, open_stream

    rec = open_stream(save=str(path))
    scene = RerunScene(rec, config_of(flight))
    scene.setup()
    n = 0
    for snap in flight.snapshots():
        scene.log(snap)
        n += 1
    scene.close()
    rec.flush(timeout_sec=30.0)
    rec.disconnect()
    return n


def _ranges(ranges: list[tuple[int, int]], limit: int = 8) -> str:
    text = ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in ranges[:limit])
    return text + (f" and {len(ranges) - limit} more" if len(ranges) > limit else "")


def lost_text(flight: FlightLog) -> list[str]:
    """One line per kind of data the log lacks; empty when it is intact."""
    lines = [f"  missing chunk {name}" for name in flight.missing_chunks]
    lines += [f"  damaged chunk {text}" for text in flight.bad_chunks]
    lost = flight.lost_ticks()
    if lost:
        n = sum(b - a + 1 for a, b in lost)
        dropped = (flight.summary or {}).get("ticks_dropped", 0)
        why = f", {dropped} dropped by the recorder" if dropped else ""
        lines.append(f"  {n} ticks lost{why}: ticks {_ranges(lost)}")
    if not flight.complete:
        lines.append(
            "  log not closed cleanly (the recorder was killed): ticks after the last chunk "
            "are unknown"
        )
    return lines


def summary_text(flight: FlightLog, r: ReplayResult) -> str:
    skipped = ", ".join(f"{n} {p}" for p, n in sorted(r.skipped.items())) or "none"
    lost = lost_text(flight)
    verdict = "MISMATCH" if not r.ok else "DATA LOST" if lost else "OK"
    lines = [
        f"swooper-rt replay {flight.path}: {verdict}",
        f"  {r.ticks} ticks, {r.checked} policy ticks checked, skipped: {skipped}",
        *lost,
    ]
    if r.mismatch is not None:
        m = r.mismatch
        lines.append(
            f"  first mismatch: tick {m.tick} (row {m.index}, t={m.t:.4f} s) {m.what}\n"
            f"    recorded {m.recorded}\n    replayed {m.replayed}"
        )
    return "\n".join(lines)


def replay_main(args: argparse.Namespace, out: TextIO | None = None) -> int:
    """Entry of ``swooper-rt replay`` (exit codes in the module docstring)."""
    out = out or sys.stdout
    try:
        flight = read_log(args.log)
        if getattr(args, "rerun_save", None):
            n = log_to_rrd(flight, args.rerun_save)
            print(f"rerun recording: {args.rerun_save} ({n} ticks)", file=out)
        uses_policy = bool(np.any(flight.ticks["pilot"] == "policy"))
        if not uses_policy and not getattr(args, "policy", None):
            r = replay_log(flight, _NoPolicy())
        else:
            r = replay_log(flight, policy_for(flight, getattr(args, "policy", None)))
    except (LogError, PolicyError, OSError) as exc:
        print(f"swooper-rt replay: {exc}", file=sys.stderr)
        return 2
    print(summary_text(flight, r), file=out)
    return 0 if r.ok and not lost_text(flight) else 1


class _NoPolicy:
    """Stands in when no tick was flown by a policy: it is never called."""

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        raise LogError("no policy ticks to replay")
