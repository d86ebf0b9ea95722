"""Pictures of a recorded flight's rerun view, without a display.

rerun's own viewer runs headless (``rerun --headless``; where there is no GPU, Mesa's
software Vulkan driver: ``apt-get install mesa-vulkan-drivers libvulkan1``) with the
recording open; for each chosen mission time :class:`rerun.experimental.ViewerClient`
moves the time cursor and saves a screenshot of the whole window. The picture is what a
person sees opening the recording: the blueprint of :mod:`.view`, at that time.

``python tools/render_view.py`` is the command line (:func:`main`): a recording, a flight
log (converted first, as ``swooper-rt replay --rerun-save`` does) or ``--fly`` (a fresh
lockstep HIL mission on the current code) to ``view-<moment>.png`` files.

Moments by name (:func:`moment_times`): ``approach`` (the middle of APPROACH),
``grasp`` (the last tick of GRASP: the grasp detected), ``carry`` (the middle of LIFT:
the object on its way to the terminal point), ``end`` (the last tick); a number is a
mission time in seconds.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from swooper_rt.telemetry.view import TIMELINE

MOMENTS = ("approach", "grasp", "carry", "end")
DEFAULT_SIZE = (1600, 1000)
START_TIMEOUT_S = 60.0
"""Longest wait for the viewer to start and load the recording."""
SETTLE_S = 1.0
"""Wait after moving the time cursor before the screenshot (frames in flight)."""
NOTICES_S = 8.0
"""The viewer's start-up notices (software rasterizer, adapter) are gone this long after
it starts: no screenshot before."""


class ViewerUnavailable(RuntimeError):
    """The headless viewer cannot run on this machine (no executable, no graphics adapter)."""


def viewer_executable() -> str:
    """The viewer binary of the installed rerun-sdk (``rerun_cli/rerun``: the ``rerun``
    script would run it as a child of its own), else ``rerun`` on the PATH."""
    try:
        import rerun_cli

        binary = Path(rerun_cli.__file__).with_name("rerun")
        if binary.is_file():
            return str(binary)
    except ImportError:
        pass
    found = shutil.which("rerun")
    if found is None:
        raise ViewerUnavailable("no rerun executable (pip install rerun-sdk)")
    return found


def phase_spans(rrd: str | Path) -> list[tuple[str, float, float]]:
    """``(phase, start, end)`` (s, mission time) of each stretch of a phase in a recording
    saved by :class:`~swooper_rt.telemetry.rerun_sink.RerunScene`; the last ends at the
    recording's last tick."""
    import pyarrow as pa
    from rerun.chunk import RrdReader

    changes: list[tuple[float, str]] = []
    end = 0.0
    for chunk in RrdReader(str(rrd)).stream().to_chunks():
        if chunk.is_static:
            continue
        rb = chunk.to_record_batch()
        if TIMELINE not in rb.schema.names:
            continue
        ts = rb.column(TIMELINE).cast(pa.int64()).to_numpy(zero_copy_only=False) / 1e9
        if len(ts):
            end = max(end, float(np.max(ts)))
        if chunk.entity_path == "/phase":
            states = rb.column("StateChange:state").to_pylist()
            changes += [(float(t), s[0]) for t, s in zip(ts, states, strict=True) if s]
    changes.sort()
    return [
        (phase, t0, changes[i + 1][0] if i + 1 < len(changes) else end)
        for i, (t0, phase) in enumerate(changes)
    ]


def moment_times(spans: Sequence[tuple[str, float, float]], names: Sequence[str]) -> list[float]:
    """Mission times (s) of named moments (module docstring) or numbers, in order."""
    end = max((e for _, _, e in spans), default=0.0)

    def first(phase: str) -> tuple[float, float]:
        for p, a, b in spans:
            if p == phase:
                return a, b
        raise ValueError(f"the flight has no {phase} phase")

    out = []
    for name in names:
        if name == "approach":
            a, b = first("APPROACH")
            out.append((a + b) / 2)
        elif name == "grasp":
            a, b = first("GRASP")
            out.append(max(a, b - 1 / 30))
        elif name == "carry":
            a, b = first("LIFT")
            out.append((a + b) / 2)
        elif name == "end":
            out.append(end)
        else:
            try:
                out.append(float(name))
            except ValueError:
                raise ValueError(
                    f"moment {name!r}: a mission time in s or one of {', '.join(MOMENTS)}"
                ) from None
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def headless_viewer(
    rrd: str | Path | None = None, size: tuple[int, int] = DEFAULT_SIZE
) -> Iterator:
    """A headless viewer showing ``rrd`` (None: waiting for a live stream on
    ``client.url``); yields a connected ``ViewerClient`` once it is up and the recording
    loaded; stops the viewer at the end. :class:`ViewerUnavailable` if it cannot start here."""
    from rerun.experimental import ViewerClient

    port = _free_port()
    env = {**os.environ, "WGPU_BACKEND": "vulkan"}
    with tempfile.TemporaryFile() as out:
        proc = subprocess.Popen(
            [viewer_executable(), "--headless", "--bind", "127.0.0.1", "--port", str(port),
             "--window-size", f"{size[0]}x{size[1]}", *([str(rrd)] if rrd is not None else [])],
            stdout=out, stderr=subprocess.STDOUT, env=env, start_new_session=True,
        )  # fmt: skip
        try:
            yield _connect(ViewerClient, port, proc, out, loaded=rrd is not None)
        finally:
            _stop(proc)


def _stop(proc: subprocess.Popen) -> None:
    """Stop the viewer and anything it started (its own process group)."""
    for sig, wait_s in ((signal.SIGTERM, 10.0), (signal.SIGKILL, 5.0)):
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)
        try:
            proc.wait(wait_s)
            return
        except subprocess.TimeoutExpired:
            continue


def _connect(client_cls, port: int, proc: subprocess.Popen, out, loaded: bool) -> object:
    deadline = time.monotonic() + START_TIMEOUT_S
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    while True:
        if proc.poll() is not None:
            out.seek(0)
            tail = out.read().decode(errors="replace").strip().splitlines()[-3:]
            raise ViewerUnavailable(
                f"the headless viewer exited ({proc.returncode}): " + " | ".join(tail)
            )
        if time.monotonic() > deadline:
            raise ViewerUnavailable(f"the headless viewer did not load within {START_TIMEOUT_S} s")
        try:
            client = client_cls.connect(url)
            state = client.get_state()
            if not loaded or (state.recordings and not state.loading and state.views):
                return client
        except Exception:
            pass
        time.sleep(0.5)


def render(
    rrd: str | Path,
    shots: Sequence[tuple[float, str | Path]],
    size: tuple[int, int] = DEFAULT_SIZE,
    notices_s: float = NOTICES_S,
) -> list[Path]:
    """Save one PNG of the view per ``(mission time s, path)``; returns the paths. The first
    is taken no earlier than ``notices_s`` after the viewer started (its notices gone)."""
    saved = []
    started = time.monotonic()
    with headless_viewer(rrd, size) as client:
        time.sleep(max(0.0, started + notices_s - time.monotonic()))
        for t, path in shots:
            path = Path(path)
            path.parent.mkdir(parents=True, exist_ok=True)
            client.set_time(TIMELINE, duration=float(t), play_state="paused")
            time.sleep(SETTLE_S)
            _screenshot(client, path)
            saved.append(path)
    return saved


def _screenshot(client, path: Path, attempts: int = 3) -> None:
    """Save a screenshot; a software-rendered frame on a busy machine can take longer than
    the client's 15 s deadline, so it is asked again."""
    for attempt in range(1, attempts + 1):
        try:
            client.save_screenshot(str(path))
            return
        except Exception as exc:  # the client raises a bare RuntimeError on its deadline
            if attempt == attempts:
                raise RuntimeError(f"screenshot {path.name}: {exc}") from exc


def compact_png(path: str | Path) -> None:
    """Rewrite a screenshot with a 256-colour palette (the viewer's flat colours survive;
    a quarter of the bytes)."""
    from PIL import Image

    with Image.open(path) as im:
        q = im.convert("RGB").quantize(
            colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE
        )
    q.save(path, optimize=True)


def fly(out_dir: Path, seed: int, scenario: str, controller: str | None) -> Path:
    """Fly one lockstep HIL mission with ``--rerun-save``; returns the recording's path."""
    from swooper_rt.cli import main as cli_main

    rrd = out_dir / "flight.rrd"
    argv = ["--hil", "--seed", str(seed), "--scenario", scenario, "--rerun-save", str(rrd)]
    if controller:
        argv += ["--controller", controller]
    if cli_main(argv) != 0:
        raise RuntimeError("the HIL mission failed; its view would not show a grasp")
    return rrd


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected WIDTHxHEIGHT, e.g. 1600x1000"
        ) from None
    if not (320 <= w <= 7680 and 240 <= h <= 4320):
        raise argparse.ArgumentTypeError(f"{text!r}: 320x240 .. 7680x4320")
    return w, h


def main(argv: Sequence[str] | None = None) -> int:
    """Render the view of a flight at chosen moments; exit 0, 2 on bad input, 3 when the
    headless viewer cannot run on this machine."""
    ap = argparse.ArgumentParser(
        prog="render_view.py", description="Pictures of a flight's rerun view (headless)."
    )
    ap.add_argument("flight", nargs="?", help="a .rrd recording or a flight log directory")
    ap.add_argument("--fly", action="store_true", help="fly a lockstep HIL mission first")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scenario", default="default")
    ap.add_argument("--controller", choices=("policy", "classical"))
    ap.add_argument(
        "--at", action="append", metavar="MOMENT",
        help=f"a mission time in s or one of {', '.join(MOMENTS)} (repeatable; default all four)",
    )  # fmt: skip
    ap.add_argument("--out", default=".", help="directory for view-<moment>.png")
    ap.add_argument("--size", type=_size, default=DEFAULT_SIZE, help="window, e.g. 1600x1000")
    ap.add_argument("--exact", action="store_true", help="keep full-colour screenshots")
    ap.add_argument(
        "--notices-s", type=float, default=NOTICES_S, help=argparse.SUPPRESS
    )  # tests: pictures with the viewer's start-up notices are fine
    args = ap.parse_args(argv)
    if bool(args.flight) == args.fly:
        ap.error("give a flight (.rrd or log directory) or --fly")
    out = Path(args.out)
    names = args.at or list(MOMENTS)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            rrd = _recording(args, Path(tmp))
            shots = list(zip(moment_times(phase_spans(rrd), names), names, strict=True))
            paths = render(
                rrd, [(t, out / f"view-{n}.png") for t, n in shots], args.size, args.notices_s
            )
    except ViewerUnavailable as exc:
        print(f"render_view: {exc}", file=sys.stderr)
        return 3
    except (ValueError, RuntimeError, OSError) as exc:
        print(f"render_view: {exc}", file=sys.stderr)
        return 2
    for (t, _), path in zip(shots, paths, strict=True):
        if not args.exact:
            compact_png(path)
        print(f"{path}  (mission time {t:.2f} s)")
    return 0


def _recording(args: argparse.Namespace, tmp: Path) -> Path:
    if args.fly:
        return fly(tmp, args.seed, args.scenario, args.controller)
    flight = Path(args.flight)
    if flight.is_dir():
        from swooper_rt.telemetry.recorder import read_log
        from swooper_rt.telemetry.replay import log_to_rrd

        rrd = tmp / "flight.rrd"
        log_to_rrd(read_log(flight), rrd)
        return rrd
    if not flight.is_file():
        raise ValueError(f"{flight}: no such recording or flight log")
    return flight
