"""``swooper-rt fc info``: what a Betaflight FC is, how it is set up, whether swooper-rt can fly it.

Usage: ``python -m swooper_rt.fcinfo --port socket://127.0.0.1:5761 [--json]``.
Exit code 0 when it could talk to the FC (whatever the verdict), 2 with a
one-line error on stderr when it could not.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from typing import Any

from swooper_rt.betaflight import msp
from swooper_rt.betaflight.link import BetaflightLink, acc_to_m_s2, gyro_to_rad_s
from swooper_rt.betaflight.msp import BoxId, Cmd
from swooper_rt.betaflight.setup import setup_problems
from swooper_rt.betaflight.sitl import SITL_ACC_1G_LSB
from swooper_rt.config import FcDriverConfig
from swooper_rt.drivers.base import DriverError

AXES = ("roll", "pitch", "yaw")
BOX_NAMES = {int(b): b.name for b in BoxId}


def detect_receiver(info: dict[str, Any]) -> str:
    """The receiver setup: ``msp`` (feature RX_MSP), ``msp_override`` (MSP OVERRIDE mode
    with a real receiver) or ``other``."""
    if "RX_MSP" in info["features"]:
        return "msp"
    if info["override_box_index"] is not None:
        return "msp_override"
    return "other"


async def gather(port: str, timeout_s: float, baudrate: int) -> dict[str, Any]:
    """Talk to the FC and return the report (the ``--json`` object)."""
    probe_cfg = FcDriverConfig(
        port=port,
        baudrate=baudrate,
        request_timeout_s=max(0.005, min(0.5, timeout_s / 6)),
        retries=2,
    )
    link = BetaflightLink(probe_cfg)
    await link.open()
    try:
        info = await link.identify()
        receiver = detect_receiver(info)
        acc_1g = SITL_ACC_1G_LSB if info["board"] == "SITL" else probe_cfg.acc_1g_lsb
        judged = FcDriverConfig(
            port=port,
            receiver="msp_override" if receiver == "msp_override" else "msp",
            acc_1g_lsb=acc_1g,
        )
        problems = setup_problems(info, judged)
        if receiver == "other":
            problems.insert(0, "no MSP receiver: enable feature RX_MSP or the MSP OVERRIDE mode")
        raw = msp.decode_raw_imu((await link.request(Cmd.RAW_IMU)).payload)
    finally:
        await link.close()
    t = info["rc_tuning"]
    return {
        "port": port,
        "api_version": info["api_version"],
        "variant": info["variant"],
        "board": info["board"],
        "features": list(info["features"]),
        "receiver": receiver,
        "rates": {
            "type": t.rates_type,
            "axes": list(AXES),
            "rc_rate": list(t.rc_rate),
            "expo": list(t.expo),
            "super_rate": list(t.super_rate),
            "rate_limit": list(t.rate_limit),
            "thr_mid": t.thr_mid,
            "thr_expo": t.thr_expo,
            "thr_hover": t.thr_hover,
        },
        "box_ids": list(info["box_ids"]),
        "boxes": {
            name: info["box_ids"].index(pid)
            for pid, name in BOX_NAMES.items()
            if pid in info["box_ids"]
        },
        "mode_ranges": [
            {
                "box": BOX_NAMES.get(r.permanent_id, str(r.permanent_id)),
                "aux": r.aux_index + 1,
                "us": [r.start_us, r.end_us],
            }
            for r in info["mode_ranges"]
            if r.start_step < r.end_step
        ],
        "armed": info["armed"],
        "arming_disable_flags": list(info["arming_disable_flags"]),
        "imu": {
            "gyro_rad_s": [
                round(float(v), 5) for v in gyro_to_rad_s(raw.gyro, probe_cfg.gyro_lsb_per_dps)
            ],
            "acc_m_s2": [round(float(v), 4) for v in acc_to_m_s2(raw.acc, acc_1g)],
            "acc_1g_lsb": acc_1g,
        },
        "verdict": {"ok": not problems, "problems": problems},
    }


def _triple(v: list) -> str:
    return "/".join(str(x) for x in v)


def format_text(r: dict[str, Any]) -> str:
    """The human-readable report."""
    rates = r["rates"]
    lines = [
        f"FC           {r['variant']} on board {r['board']}, MSP API {r['api_version']}",
        f"features     {' '.join(r['features']) or '-'}",
        f"receiver     {r['receiver']}",
        f"rates        {rates['type']} (roll/pitch/yaw): rc_rate {_triple(rates['rc_rate'])}, "
        f"expo {_triple(rates['expo'])}, super_rate {_triple(rates['super_rate'])}, "
        f"rate_limit {_triple(rates['rate_limit'])}",
        f"throttle     mid {rates['thr_mid']}, expo {rates['thr_expo']}, "
        f"hover {rates['thr_hover']}",
        "boxes        " + " ".join(f"{name}@{i}" for name, i in r["boxes"].items()),
        "mode ranges  "
        + (
            ", ".join(
                f"{m['box']} on AUX{m['aux']} {m['us'][0]}..{m['us'][1]} us"
                for m in r["mode_ranges"]
            )
            or "none"
        ),
        f"armed        {'yes' if r['armed'] else 'no'}",
        "arming off   " + (" ".join(r["arming_disable_flags"]) or "no flag set (can arm)"),
        f"imu          gyro {r['imu']['gyro_rad_s']} rad/s (body FLU), "
        f"acc {r['imu']['acc_m_s2']} m/s^2 (1 g = {r['imu']['acc_1g_lsb']:g} LSB)",
    ]
    v = r["verdict"]
    if v["ok"]:
        lines.append(f"verdict      OK: configured for swooper-rt (receiver {r['receiver']})")
    else:
        lines.append("verdict      NOT READY for swooper-rt:")
        lines += [f"  - {p}" for p in v["problems"]]
    return "\n".join(lines)


BAUDRATES = (9600, 2_000_000)
"""Baud rates accepted (the config's ``drivers.fc.baudrate`` range)."""
MAX_TIMEOUT_S = 600.0


def usage_problem(port: str, timeout_s: float, baudrate: int) -> str | None:
    """Why these options cannot work, before anything is opened, or None."""
    if port.startswith("loop://"):
        return "loop:// has no file descriptor for the event loop: use a device or socket://"
    if not BAUDRATES[0] <= baudrate <= BAUDRATES[1]:
        return f"--baudrate must be in {BAUDRATES[0]}..{BAUDRATES[1]}, got {baudrate}"
    if not 0.1 <= timeout_s <= MAX_TIMEOUT_S:  # also false for NaN
        return f"--timeout must be 0.1 to {MAX_TIMEOUT_S:g} s, got {timeout_s}"
    return None


def run(port: str, as_json: bool, timeout_s: float = 3.0, baudrate: int = 115200) -> int:
    """Print the FC report (text or one JSON object); 0 when the FC answered, 2 when not
    (one line on stderr: unreachable, silent, or answering what Betaflight would not)."""
    problem = usage_problem(port, timeout_s, baudrate)
    if problem is not None:
        print(f"swooper-rt fc info: {problem}", file=sys.stderr)
        return 2
    try:
        report = asyncio.run(asyncio.wait_for(gather(port, timeout_s, baudrate), timeout_s))
    except (DriverError, TimeoutError, OSError) as e:
        reason = str(e) or "timed out"
        print(f"swooper-rt fc info: cannot talk to the FC on {port}: {reason}", file=sys.stderr)
        return 2
    except (msp.MspDecodeError, ValueError, KeyError, IndexError) as e:
        print(f"swooper-rt fc info: the FC on {port} answered malformed data: {e}", file=sys.stderr)
        return 2
    print(json.dumps(report) if as_json else format_text(report))
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="swooper-rt fc info", description=__doc__.splitlines()[0])
    ap.add_argument("--port", required=True, help="serial device or socket://host:port")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--timeout", type=float, default=3.0, help="overall timeout, s")
    ap.add_argument("--baudrate", type=int, default=115200)
    args = ap.parse_args(argv)
    return run(args.port, args.json, args.timeout, args.baudrate)


if __name__ == "__main__":
    sys.exit(main())
