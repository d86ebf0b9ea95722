"""The flight recorder: every tick to disk, off the control path, crash-safe.

A log is a directory::

    meta.json            written at start: format, versions, config snapshot, policy hashes
    chunk-000000.npz     one chunk per ``flush_s`` of wall time (default 0.5 s)
    chunk-000001.npz     ...
    summary.json         written at a clean close: ticks, drops, chunks

Each chunk is a plain ``numpy.savez`` archive written to a temporary name,
fsync'ed and renamed, so a chunk on disk is always complete: after
``kill -9`` only the ticks not yet flushed (at most ``flush_s`` plus one
write) are lost and every file still reads. Arrays in a chunk (n ticks, m
mocap samples, k IMU samples, e events, r reasons):

- per tick: ``tick`` (int64, counts every tick offered, so dropped ticks
  leave gaps), every field of :data:`~swooper_rt.telemetry.snapshot.FIELDS`
  under its own name (``(n,)`` or ``(n, width)`` float64), ``channels``
  (``(n, 16)`` uint16 µs, zero-padded), ``phase`` and ``pilot`` (str);
- raw mocap: ``mocap_tick``, ``mocap_body`` (str), ``mocap_t``,
  ``mocap_t_source``, ``mocap_position`` (m, 3), ``mocap_quaternion``
  (w, x, y, z), ``mocap_quality``, ``mocap_seq``;
- raw IMU: ``imu_tick``, ``imu_t``, ``imu_gyro`` (rad/s FLU), ``imu_accel``
  (m/s^2 FLU);
- ``event_tick`` / ``event_text`` and ``reason_tick`` / ``reason_text``
  (safety reasons).

:func:`read_log` concatenates the chunks into a :class:`FlightLog`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import platform
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from swooper_rt import __version__
from swooper_rt.config import Config
from swooper_rt.files import FileRefused, load_npz, read_text
from swooper_rt.telemetry.snapshot import FIELDS, INDEX, ROW_WIDTH, MissionTimeline, TickSnapshot
from swooper_rt.telemetry.worker import BackgroundSink

log = logging.getLogger("swooper_rt.recorder")

FORMAT = "swooper-flight-log"
FORMAT_VERSION = 2
"""2: every tick carries ``mission_t`` and ``wall_time`` (telemetry/snapshot.py)."""
MAX_CHANNELS = 16
CHUNK_GLOB = "chunk-*.npz"
TICK_KEYS = ("tick", *(n for n, _ in FIELDS), "channels", "phase", "pilot")
MOCAP_KEYS = (
    "mocap_tick",
    "mocap_body",
    "mocap_t",
    "mocap_t_source",
    "mocap_position",
    "mocap_quaternion",
    "mocap_quality",
    "mocap_seq",
)
IMU_KEYS = ("imu_tick", "imu_t", "imu_gyro", "imu_accel")
TEXT_KEYS = ("event_tick", "event_text", "reason_tick", "reason_text")


class LogError(ValueError):
    """A flight log that cannot be opened or read."""


def _jsonable(value: Any) -> Any:
    if isinstance(value, tuple | list):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def policy_record(policy_file: str | None) -> dict[str, Any] | None:
    """Path, file sha256 and behaviour digest (``policy_sha256``) of the policy flown (None
    when no policy)."""
    if not policy_file:
        return None
    path = Path(policy_file).resolve()
    rec: dict[str, Any] = {"path": str(path)}
    try:
        rec["file_sha256"] = file_sha256(path)
        from swooper_rt.control.policy import load_policy

        rec["policy_sha256"] = load_policy(path).sha256
    except Exception as exc:
        rec["error"] = str(exc)
    return rec


def build_meta(cfg: Config, controller: str, policy_file: str | None, flush_s: float) -> dict:
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "created_unix": time.time(),
        "swooper_rt_version": __version__,
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "platform": platform.platform(),
        "config_source": cfg.source,
        "config": _jsonable(dataclasses.asdict(cfg)),
        "controller": controller,
        "policy": policy_record(policy_file),
        "fields": [[n, w] for n, w in FIELDS],
        "flush_s": flush_s,
    }


def _write_atomic(path: Path, write) -> None:
    """Write via ``write(fh)`` to a temporary file, fsync, rename, fsync the directory."""
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("wb") as fh:
        write(fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    dfd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)


def _write_json(path: Path, obj: dict) -> None:
    _write_atomic(path, lambda fh: fh.write(json.dumps(obj, indent=1).encode()))


def chunk_arrays(snaps: list[TickSnapshot]) -> dict[str, np.ndarray]:
    """The arrays of one chunk (see the module docstring) for these snapshots."""
    rows = np.stack([s.row for s in snaps])
    out: dict[str, np.ndarray] = {"tick": np.array([s.tick for s in snaps], dtype=np.int64)}
    for name, _ in FIELDS:
        out[name] = rows[:, INDEX[name]]
    channels = np.zeros((len(snaps), MAX_CHANNELS), dtype=np.uint16)
    for i, s in enumerate(snaps):
        ch = s.channels[:MAX_CHANNELS]
        channels[i, : len(ch)] = ch
    out["channels"] = channels
    out["phase"] = np.array([s.phase for s in snaps], dtype=str)
    out["pilot"] = np.array([s.pilot for s in snaps], dtype=str)
    mocap = [(s.tick, p) for s in snaps for p in s.mocap]
    out["mocap_tick"] = np.array([k for k, _ in mocap], dtype=np.int64)
    out["mocap_body"] = np.array([p.body for _, p in mocap], dtype=str)
    out["mocap_t"] = np.array([p.t for _, p in mocap], dtype=np.float64)
    out["mocap_t_source"] = np.array([p.t_source for _, p in mocap], dtype=np.float64)
    out["mocap_position"] = np.array([p.position for _, p in mocap], dtype=np.float64).reshape(
        -1, 3
    )
    out["mocap_quaternion"] = np.array([p.quaternion for _, p in mocap], dtype=np.float64).reshape(
        -1, 4
    )
    out["mocap_quality"] = np.array([p.quality for _, p in mocap], dtype=np.float64)
    out["mocap_seq"] = np.array([p.seq for _, p in mocap], dtype=np.int64)
    imu = [(s.tick, m) for s in snaps for m in s.imu]
    out["imu_tick"] = np.array([k for k, _ in imu], dtype=np.int64)
    out["imu_t"] = np.array([m.t for _, m in imu], dtype=np.float64)
    out["imu_gyro"] = np.array([m.gyro for _, m in imu], dtype=np.float64).reshape(-1, 3)
    out["imu_accel"] = np.array([m.accel for _, m in imu], dtype=np.float64).reshape(-1, 3)
    for key, attr in (("event", "events"), ("reason", "reasons")):
        items = [(s.tick, text) for s in snaps for text in getattr(s, attr)]
        out[f"{key}_tick"] = np.array([k for k, _ in items], dtype=np.int64)
        out[f"{key}_text"] = np.array([t for _, t in items], dtype=str)
    return out


class FlightRecorder(BackgroundSink):
    """A tick sink writing a flight log directory (module docstring). ``close()`` at the end."""

    name = "recorder"

    def __init__(
        self,
        path: str | Path,
        meta: dict,
        queue_size: int = 4096,
        flush_s: float = 0.5,
        max_rows: int = 3000,
        timeline: MissionTimeline | None = None,
    ) -> None:
        self.path = Path(path)
        if (self.path / "meta.json").exists():
            raise LogError(f"{self.path}: already holds a flight log; choose a new directory")
        self.path.mkdir(parents=True, exist_ok=True)
        _write_json(self.path / "meta.json", meta)
        self.flush_s = flush_s
        self.max_rows = max_rows
        self.chunks = 0
        self.written = 0
        self._buffer: list[TickSnapshot] = []
        self._last_flush = time.monotonic()
        super().__init__(queue_size, idle_s=min(flush_s / 2, 0.25), timeline=timeline)

    @classmethod
    def open_dir(
        cls,
        path: str | Path,
        cfg: Config,
        controller: str | None = None,
        policy_file: str | None = None,
        timeline: MissionTimeline | None = None,
    ) -> FlightRecorder:
        """A recorder into ``path`` (created) with the config and policy hashes in meta.json;
        ``timeline``: the run's telemetry times when other sinks share them."""
        tcfg = cfg.telemetry
        controller = controller or cfg.control.controller
        meta = build_meta(cfg, controller, policy_file, tcfg.log_flush_s)
        return cls(path, meta, tcfg.log_queue_size, tcfg.log_flush_s, timeline=timeline)

    def consume(self, snap: TickSnapshot) -> None:
        self._buffer.append(snap)
        if len(self._buffer) >= self.max_rows:
            self._flush()

    def idle(self, now: float) -> None:
        if self._buffer and now - self._last_flush >= self.flush_s:
            self._flush()

    def finish(self) -> None:
        self._flush()
        c = self.counters
        _write_json(
            self.path / "summary.json",
            {
                "ticks_offered": c.offered,
                "ticks_written": self.written,
                "ticks_dropped": c.dropped,
                "writer_errors": c.errors,
                "chunks": self.chunks,
                "closed_unix": time.time(),
            },
        )

    def _flush(self) -> None:
        self._last_flush = time.monotonic()
        if not self._buffer:
            return
        snaps, self._buffer = self._buffer, []
        arrays = chunk_arrays(snaps)
        name = self.path / f"chunk-{self.chunks:06d}.npz"
        _write_atomic(name, lambda fh: np.savez(fh, **arrays))
        self.chunks += 1
        self.written += len(snaps)


# --------------------------------------------------------------------------- reading


@dataclass
class FlightLog:
    """A flight log read back: per-tick columns, raw samples and texts (numpy arrays)."""

    path: Path
    meta: dict[str, Any]
    ticks: dict[str, np.ndarray]
    mocap: dict[str, np.ndarray]
    imu: dict[str, np.ndarray]
    text: dict[str, np.ndarray]
    summary: dict[str, Any] | None = None
    bad_chunks: list[str] = field(default_factory=list)
    """Damaged chunks (``name: why``) and ``summary.json`` when unreadable."""
    missing_chunks: list[str] = field(default_factory=list)
    """Chunk files the numbering (and ``summary.json``'s count) says should be there."""

    def __len__(self) -> int:
        return int(self.ticks["tick"].shape[0])

    def lost_ticks(self) -> list[tuple[int, int]]:
        """Ranges ``(first, last)`` of tick numbers not in the log (dropped by the recorder,
        or in a missing or damaged chunk). Ticks count from 0; the end is known from
        ``summary.json`` (a log whose recorder was killed can only show gaps before its
        last tick)."""
        k = np.unique(self.ticks["tick"].astype(np.int64))
        end = len(k) and int(k[-1]) + 1
        if self.summary is not None and isinstance(self.summary.get("ticks_offered"), int):
            end = max(end, int(self.summary["ticks_offered"]))
        out: list[tuple[int, int]] = []
        expect = 0
        for t in k.tolist():
            if t > expect:
                out.append((expect, t - 1))
            expect = t + 1
        if end > expect:
            out.append((expect, end - 1))
        return out

    @property
    def intact(self) -> bool:
        """Nothing is missing: every chunk read, every tick present, closed cleanly."""
        return self.complete and not (self.bad_chunks or self.missing_chunks or self.lost_ticks())

    @property
    def complete(self) -> bool:
        """True when the recorder was closed cleanly (``summary.json`` present)."""
        return self.summary is not None

    def rows(self) -> np.ndarray:
        """All ticks as rows ``(n, ROW_WIDTH)`` in the FIELDS layout."""
        if len(self) == 0:
            return np.empty((0, ROW_WIDTH))
        return np.concatenate([self.ticks[n].reshape(len(self), -1) for n, _ in FIELDS], axis=1)

    def snapshots(self) -> Iterator[TickSnapshot]:
        """The ticks again as :class:`TickSnapshot` (samples omitted), for rerun conversion."""
        rows = self.rows()
        ev: dict[int, list[str]] = {}
        for k, text in zip(self.text["event_tick"], self.text["event_text"], strict=True):
            ev.setdefault(int(k), []).append(str(text))
        rs: dict[int, list[str]] = {}
        for k, text in zip(self.text["reason_tick"], self.text["reason_text"], strict=True):
            rs.setdefault(int(k), []).append(str(text))
        for i in range(len(self)):
            k = int(self.ticks["tick"][i])
            yield TickSnapshot(
                k,
                rows[i],
                tuple(int(c) for c in self.ticks["channels"][i]),
                str(self.ticks["phase"][i]),
                str(self.ticks["pilot"][i]),
                tuple(rs.get(k, ())),
                tuple(ev.get(k, ())),
                (),
                (),
            )


def _concat(parts: list[dict[str, np.ndarray]], keys: tuple[str, ...]) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for key in keys:
        arrays = [p[key] for p in parts if key in p]
        out[key] = np.concatenate(arrays) if arrays else np.empty(0)
    return out


TEXT_ARRAYS = frozenset({"phase", "pilot", "mocap_body", "event_text", "reason_text"})
CHUNK_GROUPS = (
    TICK_KEYS,
    MOCAP_KEYS,
    IMU_KEYS,
    ("event_tick", "event_text"),
    ("reason_tick", "reason_text"),
)
"""Arrays that are rows of one table: within a chunk they must have the same length."""


ROW_SHAPES: dict[str, tuple[int, ...]] = {
    **{n: (() if w == 1 else (w,)) for n, w in FIELDS},
    "channels": (MAX_CHANNELS,),
    "mocap_position": (3,),
    "mocap_quaternion": (4,),
    "imu_gyro": (3,),
    "imu_accel": (3,),
}
"""Row shape (``shape[1:]``) of each array of a chunk; every other array is 1-d."""
MAX_CHUNK_BYTES = 64 * 1024 * 1024
"""Largest chunk file, and largest inflated array in it (bytes); a 3000-tick chunk is ~5 MB."""
MAX_JSON_BYTES = 8 * 1024 * 1024
"""Largest ``meta.json`` / ``summary.json`` read (bytes)."""


def _chunk_problem(arrays: dict[str, np.ndarray]) -> str | None:
    """Why one chunk's arrays cannot be read as rows of the log, or None. Shapes are
    checked against the format (:data:`ROW_SHAPES`), not against other chunks, so one
    bad chunk cannot make the good ones look wrong."""
    for group in CHUNK_GROUPS:
        lengths = set()
        for key in group:
            if key not in arrays:
                return f"array {key!r} missing"
            a = arrays[key]
            if a.ndim == 0:
                return f"array {key!r} is a scalar"
            want_kind = "U" if key in TEXT_ARRAYS else "biuf"
            if a.dtype.kind not in want_kind:
                return f"array {key!r} has dtype {a.dtype}"
            if a.shape[1:] != ROW_SHAPES.get(key, ()):
                return f"array {key!r} rows are {a.shape[1:]}, expected {ROW_SHAPES.get(key, ())}"
            lengths.add(a.shape[0])
        if len(lengths) > 1:
            return f"arrays {group[0]!r}.. have different lengths {sorted(lengths)}"
    return None


def _meta_problem(meta: Any) -> str | None:
    """Why ``meta.json``'s content is not this version's header, or None."""
    if not isinstance(meta, dict):
        return f"meta.json holds a {type(meta).__name__}, not an object"
    if meta.get("format") != FORMAT:
        return f"meta.json format is {meta.get('format')!r}, not {FORMAT!r}"
    version = meta.get("format_version", 0)
    if isinstance(version, bool) or not isinstance(version, int):
        return f"meta.json format_version: expected an integer, got {version!r}"
    if version > FORMAT_VERSION:
        return f"format version {version} is newer than this reader"
    if version < FORMAT_VERSION:
        return f"format version {version} is older than this reader's {FORMAT_VERSION}"
    fields = meta.get("fields", [])
    if not isinstance(fields, list) or not all(isinstance(f, list) for f in fields):
        return "meta.json fields: expected a list of [name, width]"
    if fields != [[n, w] for n, w in FIELDS]:
        return "field layout differs from this version's"
    for key in ("policy", "config"):
        if meta.get(key) is not None and not isinstance(meta[key], dict):
            return f"meta.json {key}: expected an object, got {type(meta[key]).__name__}"
    return None


def read_log(path: str | Path) -> FlightLog:
    """Read a flight log directory; unreadable or inconsistent chunks are skipped and
    listed in ``bad_chunks``."""
    path = Path(path)
    if not path.is_dir():
        raise LogError(f"{path}: not a flight log directory")
    try:
        meta = json.loads(read_text(path / "meta.json", MAX_JSON_BYTES, "meta.json"))
    except (FileRefused, ValueError) as exc:
        raise LogError(f"{path}: not a flight log ({exc})") from None
    if (problem := _meta_problem(meta)) is not None:
        raise LogError(f"{path}: {problem}")
    parts: list[dict[str, np.ndarray]] = []
    bad: list[str] = []
    numbers: set[int] = set()
    for chunk in sorted(path.glob(CHUNK_GLOB)):
        number = chunk.name[len("chunk-") : -len(".npz")]
        if number.isdigit():
            numbers.add(int(number))
        try:
            arrays = load_npz(chunk, MAX_CHUNK_BYTES, MAX_CHUNK_BYTES, 4 * MAX_CHUNK_BYTES)
            problem = _chunk_problem(arrays)
        except FileRefused as exc:
            problem = str(exc).split(": ", 1)[-1]
        except Exception as exc:
            problem = str(exc) or type(exc).__name__
        if problem is not None:
            bad.append(f"{chunk.name}: {problem}")
            log.warning("flight log %s: chunk %s unreadable: %s", path, chunk.name, problem)
            continue
        parts.append(arrays)
    summary = None
    if (path / "summary.json").exists():
        try:
            summary = json.loads(read_text(path / "summary.json", MAX_JSON_BYTES, "summary"))
            if not isinstance(summary, dict):
                raise ValueError("not an object")
        except (FileRefused, ValueError) as exc:
            summary = None
            bad.append(f"summary.json unreadable ({exc})")
    count = summary.get("chunks") if summary is not None else None
    n_expected = max([*numbers, -1]) + 1
    if isinstance(count, int) and not isinstance(count, bool):
        n_expected = max(n_expected, count)
    missing = [f"chunk-{i:06d}.npz" for i in range(n_expected) if i not in numbers]
    if not parts:
        empty = {k: np.empty(0) for k in TICK_KEYS}
        empty["tick"] = np.empty(0, dtype=np.int64)
        empty["channels"] = np.empty((0, MAX_CHANNELS), dtype=np.uint16)
        text = _concat([], TEXT_KEYS)
        return FlightLog(path, meta, empty, {}, {}, text, summary, bad, missing)
    return FlightLog(
        path,
        meta,
        _concat(parts, TICK_KEYS),
        _concat(parts, MOCAP_KEYS),
        _concat(parts, IMU_KEYS),
        _concat(parts, TEXT_KEYS),
        summary,
        bad,
        missing,
    )
