"""A stand-in for the SITL binary: serves MSP on TCP 5761 the way a booting firmware does.

For the tests of what happens around the firmware (boot retries, stall detection, the host
lock, the rig's recovery); the firmware itself is tested in tests/test_sitl_*.py. The
behaviour comes from ``standin.json`` in the working directory (the SITL's state dir):

- ``stalled_boots``: boots (counted in the file ``boots``) whose PID loop never runs,
- ``pid_loop_after_s``: seconds after start before a healthy boot reports its PID loop,
- ``reply_delay_s``: delay before each MSP reply (a firmware starved of the CPU).

It answers API_VERSION, STATUS, SET_MODE_RANGE, EEPROM_WRITE and MODE_RANGES (what
``SitlProcess.start`` and ``provision`` ask).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

SCRIPT = """
import json, pathlib, socket, time
from swooper_rt.betaflight import msp
from swooper_rt.betaflight.msp import ApiVersion, Cmd, ModeRange, Status

t_start = time.monotonic()
cfg = json.loads(pathlib.Path("standin.json").read_text())
boots = pathlib.Path("boots")
boot = int(boots.read_text()) + 1 if boots.exists() else 1
boots.write_text(str(boot))
stalled = boot <= cfg.get("stalled_boots", 0)
ranges = [ModeRange(0, 0, 0, 0)]
srv = socket.create_server(("127.0.0.1", 5761))


def status():
    healthy = not stalled and time.monotonic() - t_start >= cfg.get("pid_loop_after_s", 0.0)
    s = Status(125 if healthy else 0, 0, 35, 0, 0, 0, None, None, 29, 512, 0, None, None)
    return msp.encode_status(s, extended=False)


while True:
    conn, _ = srv.accept()
    parser = msp.MspParser()
    while data := conn.recv(512):
        for frame in parser.feed(data):
            time.sleep(cfg.get("reply_delay_s", 0.0))
            if frame.cmd == Cmd.SET_MODE_RANGE:
                ranges[0] = ModeRange(*frame.payload[1:5])
            reply = {
                Cmd.API_VERSION: lambda: msp.encode_api_version(ApiVersion(0, 1, 47)),
                Cmd.STATUS: status,
                Cmd.SET_MODE_RANGE: lambda: b"",
                Cmd.EEPROM_WRITE: lambda: b"",
                Cmd.MODE_RANGES: lambda: msp.encode_mode_ranges(ranges),
            }[frame.cmd]()
            conn.sendall(msp.encode(frame.cmd, reply, direction=">"))
    conn.close()
"""


def standin_firmware(
    directory: Path,
    stalled_boots: int = 0,
    pid_loop_after_s: float = 0.0,
    reply_delay_s: float = 0.0,
) -> tuple[Path, Path]:
    """(binary, state dir) of a stand-in firmware set up as described in the module doc."""
    binary = directory / "sitl-standin"
    binary.write_text(f"#!{sys.executable}\n{SCRIPT}")
    binary.chmod(0o755)
    state = directory / "state"
    state.mkdir(exist_ok=True)
    (state / "standin.json").write_text(
        json.dumps(
            {
                "stalled_boots": stalled_boots,
                "pid_loop_after_s": pid_loop_after_s,
                "reply_delay_s": reply_delay_s,
            }
        )
    )
    return binary, state
