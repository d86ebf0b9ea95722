"""``swooper-rt``: the daemon, its checks and tools.

    swooper-rt [--config FILE]            run the drone daemon (hardware drivers)
    swooper-rt --hil [options]            fly one lockstep HIL mission on the embedded twin
    swooper-rt check [--config FILE]      validate config and policy, touch no hardware
    swooper-rt fc info --port URL         ask a Betaflight FC what swooper-rt needs to know
    swooper-rt replay LOG [--policy F]    re-run a flight log through its policy, bit for bit
    swooper-rt eval [options]             Monte-Carlo HIL evaluation, fault campaigns

Exit codes: 0 ok / mission success / stopped by SIGTERM or SIGINT after landing, 1 mission
failed, 2 bad config, bad policy, bad option or unreachable hardware (one line; nothing
moved).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn

from swooper_rt import __version__
from swooper_rt.cliargs import seed_value
from swooper_rt.config import Config, ConfigError, default_config_path, find_config, load_config

if TYPE_CHECKING:
    from swooper_rt.telemetry.worker import BackgroundSink

log = logging.getLogger("swooper_rt")

_SYSLOG = {
    logging.DEBUG: 7,
    logging.INFO: 6,
    logging.WARNING: 4,
    logging.ERROR: 3,
    logging.CRITICAL: 2,
}


class _JournalFormatter(logging.Formatter):
    """``<priority>logger: message`` so journald files each line at its level."""

    def format(self, record: logging.LogRecord) -> str:
        prio = _SYSLOG.get(record.levelno, 6)
        return f"<{prio}>{record.name}: {super().format(record)}"


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (exit 2): what is wrong, and where the
    usage is, instead of the whole usage block first."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


OPTIONAL_MODULES = {
    "pybullet": "hil",
    "betaflight": "sitl",
    "torch": "train",
    "stable_baselines3": "train",
    "gymnasium": "train",
    "motioncapture": "ground",
    "matplotlib": "eval",
    "tqdm": "eval",
    "ray": "sweep",
}
"""Modules of the optional extras (pyproject.toml) -> the extra that installs them."""


def setup_logging(verbose: int = 0) -> None:
    handler = logging.StreamHandler(sys.stderr)
    if os.environ.get("JOURNAL_STREAM") or os.environ.get("INVOCATION_ID"):
        handler.setFormatter(_JournalFormatter("%(message)s"))
    else:
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    level = logging.DEBUG if verbose > 1 else logging.INFO if verbose == 1 else logging.WARNING
    root.setLevel(level)


def _load(path: str | None, hil: bool = False) -> Config:
    return load_config(find_config(path) if path else default_config_path(hil))


def cmd_check(args: argparse.Namespace) -> int:
    """Validate the config (and its policy) without touching hardware."""
    from swooper_rt.app import choose_pilot, policy_path

    cfg = _load(args.config)
    print(f"config ok: {cfg.source}")
    if cfg.control.controller == "policy":
        choice = choose_pilot(cfg)
        if choice.error:
            print(f"policy refused: {choice.error}", file=sys.stderr)
            return 2
        assert choice.policy is not None
        print(
            f"policy ok: {policy_path(cfg)} (policy_sha256 {choice.policy.sha256}: weights, "
            "scaling, frame, layout, rate; self-test passed)"
        )
    else:
        print(f"controller: {cfg.control.controller} (no policy needed)")
    if cfg.ground.enabled and getattr(args, "deployment", False):
        from swooper_rt.ground.server import resolve_security

        resolve_security(cfg.ground, Path(cfg.source).parent, Path(cfg.source).name)
        print("ground link ok: keys readable, CURVE configured for non-loopback binds")
    elif cfg.ground.enabled:
        print("ground link: keys not checked (add --deployment on the drone)")
    if getattr(args, "check_scenario", None):
        from swooper_rt.hil.scenario import find_scenario, load_scenarios

        for sc in load_scenarios(find_scenario(args.check_scenario)):
            sc.check(cfg.mission, cfg.safety)
            print(f"scenario ok: {sc.name} (floor, geofence, reach)")
    if cfg.drivers.fc.kind == "twin" or (args.config and "hil" in Path(args.config).name):
        from swooper_rt.hil.airframe import load_airframe

        af = load_airframe(cfg.resolve(cfg.hil.airframe))
        print(f"airframe ok: {cfg.hil.airframe} ({af.mass_kg:.3f} kg)")
    return 0


def cmd_fc(args: argparse.Namespace) -> int:
    from swooper_rt import fcinfo

    return fcinfo.run(args.port, args.json, args.timeout, args.baudrate)


def cmd_daemon(args: argparse.Namespace) -> int:
    from swooper_rt.app import run_daemon
    from swooper_rt.clock import run_realtime
    from swooper_rt.drivers.base import DriverError

    cfg = _load(args.config)
    try:
        return run_realtime(run_daemon(cfg))
    except DriverError as exc:
        log.error("%s", exc)
        print(f"swooper-rt: {exc}", file=sys.stderr)
        return 2


def cmd_replay(args: argparse.Namespace) -> int:
    from swooper_rt.files import output_file_problem
    from swooper_rt.telemetry.replay import replay_main

    if args.rerun_save and (why := output_file_problem(args.rerun_save)):
        raise ConfigError("--rerun-save", "", why)

    return replay_main(args)


def cmd_hil(args: argparse.Namespace) -> int:
    """``swooper-rt --hil``: exit 0 success, 1 failed mission, 2 bad input."""
    from swooper_rt.hil.world import PybulletMissing

    try:
        return _fly_hil(args)
    except PybulletMissing as exc:
        print(f"swooper-rt: {exc}", file=sys.stderr)
        return 2


def _fly_hil(args: argparse.Namespace) -> int:
    """One ``--hil`` mission as the arguments say: exit 0 success, 1 failed mission."""
    from swooper_rt.app import choose_pilot
    from swooper_rt.hil.runner import run_mission
    from swooper_rt.hil.scenario import find_scenario, load_scenario
    from swooper_rt.hil.scoring import summary_text
    from swooper_rt.hil.world import require_pybullet

    require_pybullet()  # here, not in the twin's own process (--wire) or after the checks
    cfg = _load(args.config, hil=True)
    scenario = load_scenario(find_scenario(args.scenario))
    scenario.check(cfg.mission, cfg.safety)  # before any process starts (--wire, --fc sitl)
    controller = args.controller or cfg.control.controller
    if controller == "policy" or args.policy:
        choice = choose_pilot(cfg, controller, args.policy)
        if choice.error:  # a policy that would refuse to arm: say so, fly nothing
            print(f"swooper-rt: policy refused: {choice.error}", file=sys.stderr)
            return 2
    wire, sitl = getattr(args, "wire", False), getattr(args, "fc", "twin") == "sitl"
    sinks = telemetry_sinks(args, cfg, realtime=args.realtime or wire or sitl)
    try:
        if wire:
            from swooper_rt.hil.wire import run_wire_mission

            result = run_wire_mission(
                cfg, scenario, args.seed, args.controller, args.policy, sinks=sinks
            )
        elif sitl:
            from swooper_rt.hil.sitl_bridge import run_sitl_mission

            result = run_sitl_mission(
                cfg, scenario, args.seed, args.controller, args.policy, sinks=sinks
            )
        else:
            result = run_mission(
                cfg, scenario, args.seed, args.controller, args.policy, args.realtime, args.gui,
                sinks=sinks, ground=getattr(args, "ground", False),
            )  # fmt: skip
    finally:
        for s in sinks:
            s.close()
    if args.json:
        print(json.dumps(result.to_json()))
    else:
        print(summary_text(result))
    return 0 if result.success or result.stopped_safely else 1


def telemetry_sinks(
    args: argparse.Namespace, cfg: Config, realtime: bool | None = None
) -> list[BackgroundSink]:
    """Telemetry and recorder sinks asked for on the command line (none by default), on
    one shared timeline.

    Lockstep runs have no deadline to protect, so their queues hold the whole
    mission (nothing is dropped); realtime runs (``realtime``, else ``args.realtime``) use
    the configured sizes.
    """
    sinks: list[BackgroundSink] = []
    tcfg = cfg.telemetry
    if not (getattr(args, "realtime", False) if realtime is None else realtime):
        whole = int(cfg.hil.max_mission_s * cfg.control.rate_hz) + 64
        tcfg = dataclasses.replace(
            tcfg,
            queue_size=max(tcfg.queue_size, whole),
            log_queue_size=max(tcfg.log_queue_size, whole),
        )
    from swooper_rt.app import with_controller

    cfg = dataclasses.replace(with_controller(cfg, args.controller), telemetry=tcfg)
    from swooper_rt.files import output_dir_problem, output_file_problem

    # outputs are checked before anything is built: a bad path is an error, not a traceback
    if args.rerun_save and (why := output_file_problem(args.rerun_save)):
        raise ConfigError("--rerun-save", "", why)
    log_dir = getattr(args, "log", None)
    if log_dir and (why := output_dir_problem(log_dir)):
        raise ConfigError("--log", "", why)
    if log_dir and (Path(log_dir) / "meta.json").exists():
        raise ConfigError("--log", "", f"{log_dir} already holds a flight log: choose a new one")
    from swooper_rt.telemetry.snapshot import MissionTimeline

    timeline = MissionTimeline()  # the live view and the log carry the same times
    wants_rerun = args.rerun or args.rerun_connect or args.rerun_save
    if wants_rerun:
        from swooper_rt.telemetry.rerun_sink import RerunSink

        sinks.append(RerunSink.from_args(args, cfg, timeline))
    if getattr(args, "log", None):
        from swooper_rt.app import policy_path
        from swooper_rt.telemetry.recorder import FlightRecorder

        uses_policy = cfg.control.controller == "policy" or args.policy
        policy = policy_path(cfg, args.policy) if uses_policy else None
        sinks.append(FlightRecorder.open_dir(args.log, cfg, policy_file=policy, timeline=timeline))
    return sinks


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(
        prog="swooper-rt",
        description="Swooper onboard runtime: the drone daemon, HIL missions and tools.",
    )
    p.add_argument("--version", action="version", version=f"swooper-rt {__version__}")
    p.add_argument(
        "--config", help="config file (default: config/drone.yaml, or hil.yaml with --hil)"
    )
    p.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv: debug)")
    hil = p.add_argument_group("HIL (with --hil)")
    hil.add_argument("--hil", action="store_true", help="fly one mission on the embedded twin")
    hil.add_argument(
        "--scenario", default="default", help="scenario file or name (config/scenarios)"
    )
    hil.add_argument(
        "--seed", type=seed_value, default=0, help="random seed of the twin (default 0)"
    )
    hil.add_argument("--controller", choices=("policy", "classical"), help="pilot for the grasp")
    hil.add_argument("--policy", help="policy file (.npz) for --controller policy")
    hil.add_argument("--realtime", action="store_true", help="run at wall-clock speed")
    hil.add_argument("--gui", action="store_true", help="pybullet GUI")
    hil.add_argument(
        "--ground",
        action="store_true",
        help="realtime, autopilot off: fly it with swooper-ctl over the ground link",
    )
    hil.add_argument("--json", action="store_true", help="print one JSON object with the result")
    hil.add_argument("--wire", action="store_true", help="wire-level HIL: twin in its own process")
    hil.add_argument("--fc", choices=("twin", "sitl"), default="twin", help="simulated FC or SITL")
    hil.add_argument("--log", help="flight-recorder directory")
    hil.add_argument("--rerun", action="store_true", help="spawn a rerun viewer")
    hil.add_argument("--rerun-connect", metavar="URL", help="stream to a rerun viewer")
    hil.add_argument("--rerun-save", metavar="FILE", help="save a rerun recording (.rrd)")
    sub = p.add_subparsers(dest="command", metavar="{check,fc,replay}")
    c = sub.add_parser("check", help="validate config and policy without touching hardware")
    c.add_argument("--config", dest="config", default=argparse.SUPPRESS)
    c.add_argument(
        "--deployment",
        action="store_true",
        help="also check deployment files (ground-link keys), as the systemd unit does",
    )
    c.add_argument(
        "--scenario",
        dest="check_scenario",
        help="also check a scenario (or set) against the config: floor, geofence, reach",
    )
    c.set_defaults(func=cmd_check)
    fc = sub.add_parser("fc", help="flight-controller tools")
    fcsub = fc.add_subparsers(dest="fc_command", required=True)
    info = fcsub.add_parser("info", help="print what the FC reports and whether it is configured")
    info.add_argument("--port", required=True, help="serial device or socket://host:port")
    info.add_argument("--baudrate", type=int, default=115200)
    info.add_argument("--timeout", type=float, default=3.0)
    info.add_argument("--json", action="store_true", help="one JSON object on stdout")
    info.set_defaults(func=cmd_fc)
    rp = sub.add_parser("replay", help="re-run a flight log through its policy, bit for bit")
    rp.add_argument("log", help="flight-recorder directory (--log DIR of the flight)")
    rp.add_argument("--policy", help="policy file to replay with instead of the recorded one")
    rp.add_argument("--rerun-save", metavar="FILE", help="also convert the log to a .rrd")
    rp.set_defaults(func=cmd_replay)
    from swooper_rt.evaluation.cli import add_eval_parser

    add_eval_parser(sub)
    from swooper_rt.training.cli import add_train_parser

    add_train_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging(args.verbose)
    try:
        if getattr(args, "func", None) is not None:
            return int(args.func(args))
        if args.hil:
            return cmd_hil(args)
        return cmd_daemon(args)
    except ConfigError as exc:
        print(f"swooper-rt: config error: {exc}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as exc:
        extra = OPTIONAL_MODULES.get((exc.name or "").split(".")[0])
        if extra is None:
            raise
        print(
            f"swooper-rt: this needs {exc.name}, which is not installed: "
            f"pip install 'swooper-rt[{extra}]'",
            file=sys.stderr,
        )
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
