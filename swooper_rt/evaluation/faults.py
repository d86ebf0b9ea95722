"""Fault injection for lockstep HIL missions, and the fault-campaign file format.

A :class:`FaultSpec` says what goes wrong, when, for how long, and which end
states of the mission are acceptable. :class:`FaultInjector` is a ``setup``
hook of :func:`~swooper_rt.hil.runner.run_mission`: it installs its wrappers
before the run and, as a telemetry sink, watches the ticks: the fault starts
``delay_s`` after the mission first enters ``phase`` (``START``: the first
tick) and ends ``duration_s`` later (``null``: never). What it did is kept in
:attr:`FaultInjector.log` (twin time, s).

Kinds (each acts only at the boundary the real fault would hit):

- ``mocap_dropout``: the mocap system delivers nothing for ``body``
  (``drone``, ``object``, ``both``); ``object`` from ``START`` = object missing.
- ``imu_stall``: the FC driver delivers no IMU samples.
- ``fc_link_loss``: the FC driver delivers no IMU samples and reports
  ``FcStatus(link_ok=False)`` (RC frames still reach the FC: a full radio
  loss is Betaflight's own failsafe, which the twin does not model).
- ``nan_action`` / ``nan_observation``: the pilot returns NaN / is handed an
  observation of NaN.
- ``geofence_shrink``: the supervisor's geofence shrinks so that the drone is
  ``margin_m`` outside it (x max moves behind the drone).
- ``kill``: operator kill (``OperatorCommand(Command.KILL)``).
- ``object_knocked_over``: the object is tipped onto its side.
- ``servo_stuck_open``: the gripper ignores every command and stays open.
- ``overrun_burst``: every tick is reported as a loop overrun.

End states (:func:`end_state`): ``finished`` (object carried to the terminal point,
drone disarmed on the ground; the runner's ``landed`` flag is not required), ``landed``
(controlled landing without finishing), ``descended`` (blind descent, then
disarm), ``disarmed`` (killed), ``grounded`` (never took off), ``airborne``
(still flying at the mission time limit), ``crashed`` (impact above the crash
speed without a kill).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from swooper_rt.config import ConfigError, convert, read_yaml, rng
from swooper_rt.control.commands import Command, OperatorCommand
from swooper_rt.control.core import TickResult
from swooper_rt.control.phases import Phase
from swooper_rt.control.pilots import Pilot, PilotInput
from swooper_rt.hil.scenario import DropoutWindow, Scenario, find_scenario, load_scenario
from swooper_rt.samples import FcStatus, ImuSample, Inbox, StateEstimate

FaultKind = Literal[
    "mocap_dropout",
    "imu_stall",
    "fc_link_loss",
    "nan_action",
    "nan_observation",
    "geofence_shrink",
    "kill",
    "object_knocked_over",
    "servo_stuck_open",
    "overrun_burst",
]
END_STATES = ("finished", "landed", "descended", "disarmed", "grounded", "airborne", "crashed")
TRIGGER_PHASES = ("START", *(p.value for p in Phase))
PERMANENT_S = 1e6


@dataclass(frozen=True)
class FaultSpec:
    """One fault of a campaign (see module docstring)."""

    kind: FaultKind = "mocap_dropout"
    name: str = ""
    phase: str = "START"
    """Mission phase whose first tick starts the delay, or ``START``."""
    delay_s: float = rng(0.0, 0.0, 600.0)
    duration_s: float | None = rng(None, 0.0, 600.0)
    """How long the fault lasts (s); null = until the end of the mission."""
    body: Literal["drone", "object", "both"] = "both"
    """For ``mocap_dropout``."""
    margin_m: float = rng(0.2, 0.0, 10.0)
    """For ``geofence_shrink``."""
    expected: list[str] = field(default_factory=lambda: ["finished"])
    """Acceptable end states."""
    expected_classical: list[str] | None = None
    """Acceptable end states with the classical pilot, when they differ (null: ``expected``)."""
    rides_out: bool = False
    """The ladder is to ride this fault out: the mission then ends as it would have without
    it, so a missed grasp and the autopilot's landing (``landed`` with the ladder at NOMINAL
    throughout) is as expected too; a pilot's miss is not a failure to handle the fault."""

    @property
    def label(self) -> str:
        if self.name:
            return self.name
        dur = "perm" if self.duration_s is None else f"{self.duration_s:g}s"
        return f"{self.kind}_{dur}_{self.phase}"

    def expected_for(self, controller: str) -> list[str]:
        if controller == "classical" and self.expected_classical is not None:
            return list(self.expected_classical)
        return list(self.expected)

    def as_expected(self, controller: str, state: str, max_level: str) -> bool:
        """Whether a trial in which the fault happened ended acceptably: in an expected end
        state, or, for a fault to ride out, landed after a miss without any escalation."""
        if state in self.expected_for(controller):
            return True
        return self.rides_out and state == "landed" and max_level == "NOMINAL"


@dataclass(frozen=True)
class Campaign:
    """A fault-campaign file: the scenario every case flies, and the faults."""

    scenario: Scenario
    faults: list[FaultSpec]
    trials: int = 20
    source: str = ""


def _check_spec(spec: FaultSpec, file: str, key: str) -> None:
    if spec.phase not in TRIGGER_PHASES:
        raise ConfigError(file, f"{key}.phase", f"expected one of {', '.join(TRIGGER_PHASES)}")
    for i, s in enumerate(spec.expected + (spec.expected_classical or [])):
        if s not in END_STATES:
            raise ConfigError(file, f"{key}.expected[{i}]", f"unknown end state {s!r}")
    if not spec.expected:
        raise ConfigError(file, f"{key}.expected", "expected a non-empty list of end states")


def fault_specs_from_raw(raw: Any, file: str, key: str) -> list[FaultSpec]:
    """Fault entries of a campaign; an entry with ``phases: [...]`` expands to one per phase and
    ``durations_s: [...]`` to one per duration (null = permanent)."""
    if not isinstance(raw, dict):
        raise ConfigError(file, key, "expected a mapping")
    raw = dict(raw)
    phases = raw.pop("phases", None)
    durations = raw.pop("durations_s", None)
    variants = [raw]
    if phases is not None:
        if not isinstance(phases, list) or not phases:
            raise ConfigError(file, f"{key}.phases", "expected a non-empty list of phases")
        variants = [{**v, "phase": p} for v in variants for p in phases]
    if durations is not None:
        if not isinstance(durations, list) or not durations:
            raise ConfigError(file, f"{key}.durations_s", "expected a non-empty list")
        variants = [{**v, "duration_s": d} for v in variants for d in durations]
    out = []
    for v in variants:
        spec = convert(v, FaultSpec, file, key)
        _check_spec(spec, file, key)
        out.append(spec)
    return out


def load_campaign(path: str | Path) -> Campaign:
    """Read a campaign file: ``scenario`` (file or name), ``trials``, ``faults: [...]``."""
    path = Path(path)
    file = path.name
    raw = read_yaml(path, file)
    extra = sorted(set(raw) - {"scenario", "trials", "faults", "name", "description"})
    if extra:
        raise ConfigError(file, extra[0], "unknown key in a fault campaign")
    if "faults" not in raw:
        raise ConfigError(file, "faults", "missing: a campaign lists its faults")
    name = raw.get("scenario", "default")
    if not isinstance(name, str):
        raise ConfigError(file, "scenario", "expected a scenario file or name")
    local = path.parent / name
    scenario = load_scenario(local if local.is_file() else find_scenario(name))
    trials = raw.get("trials", 20)
    if not isinstance(trials, int) or isinstance(trials, bool) or trials < 1:
        raise ConfigError(file, "trials", "expected a positive integer")
    items = raw["faults"]
    if not isinstance(items, list) or not items:
        raise ConfigError(file, "faults", "expected a non-empty list")
    faults: list[FaultSpec] = []
    for i, item in enumerate(items):
        faults += fault_specs_from_raw(item, file, f"faults[{i}]")
    return Campaign(scenario, faults, trials, str(path.resolve()))


# --------------------------------------------------------------------------- wrappers


class FaultInbox(Inbox):
    """An :class:`Inbox` that can withhold IMU samples and report the FC link as down."""

    def __init__(self, limit: int = 512) -> None:
        super().__init__(limit)
        self.stall_imu = False
        self.link_down = False
        self.withheld_imu = 0

    def put_imu(self, sample: ImuSample) -> None:
        if self.stall_imu or self.link_down:
            self.withheld_imu += 1
            return
        super().put_imu(sample)

    def put_fc_status(self, status: FcStatus) -> None:
        if self.link_down:
            status = dataclasses.replace(status, link_ok=False)
        super().put_fc_status(status)


class FaultyPilot:
    """Wraps a pilot; while active returns NaN actions, or hands it a NaN observation."""

    def __init__(self, inner: Pilot, mode: Literal["action", "observation"]) -> None:
        self.inner = inner
        self.name = inner.name
        self.mode = mode
        self.active = False
        self.corrupted = 0

    def reset(self, t: float, est: StateEstimate, last_thrust: float) -> None:
        self.inner.reset(t, est, last_thrust)

    def act(self, inp: PilotInput) -> np.ndarray:
        if not self.active:
            return self.inner.act(inp)
        self.corrupted += 1
        if self.mode == "action":
            out = np.array(self.inner.act(inp), dtype=float)
            out[:] = np.nan
            return out
        nan_obs = np.full_like(np.asarray(inp.observation, dtype=float), np.nan)
        return self.inner.act(dataclasses.replace(inp, observation=nan_obs))


class StuckGripper:
    """Wraps a gripper driver; while stuck every command is ignored and the servo stays open."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.stuck = False
        self.ignored = 0

    def command(self, width: float, t: float) -> None:
        if self.stuck:
            self.ignored += 1
            self.inner.command(1.0, t)
            return
        self.inner.command(width, t)

    @property
    def width(self) -> float:
        return self.inner.width

    def failsafe(self) -> None:
        if not self.stuck:
            self.inner.failsafe()

    def close(self) -> None:
        self.inner.close()


def tip_object(twin: Any, angle_rad: float = math.pi / 2) -> None:
    """Tip the twin's object about its world x axis by ``angle_rad`` (knocked over)."""
    import pybullet as p

    w = twin.world
    pos, orn = w.object_pose()
    s, c = math.sin(angle_rad / 2), math.cos(angle_rad / 2)
    tip = (s, 0.0, 0.0, c)
    _, new_orn = p.multiplyTransforms((0, 0, 0), tip, (0, 0, 0), orn)
    lift = 0.5 * max(twin.scenario.obj.size_m)
    p.resetBasePositionAndOrientation(
        w.obj, (pos[0], pos[1], pos[2] + lift), new_orn, physicsClientId=w.cid
    )
    p.resetBaseVelocity(w.obj, (0, 0, 0), (0, 0, 0), physicsClientId=w.cid)


# --------------------------------------------------------------------------- injector


class FaultInjector:
    """The ``setup`` hook that injects one :class:`FaultSpec` (see module docstring)."""

    def __init__(self, spec: FaultSpec) -> None:
        self.spec = spec
        self.log: list[str] = []
        self.t_start: float | None = None
        self.t_end: float | None = None
        self.started = False
        self.stopped = False
        self._due: float | None = None
        self._rt: Any = None
        self._twin: Any = None
        self._inbox: FaultInbox | None = None
        self._pilot: FaultyPilot | None = None
        self._gripper: StuckGripper | None = None

    def __call__(self, rt: Any, twin: Any) -> None:
        self._rt, self._twin = rt, twin
        kind = self.spec.kind
        if kind in ("imu_stall", "fc_link_loss"):
            self._inbox = FaultInbox(rt.inbox.limit)
            rt.inbox = self._inbox
            rt.loop.inbox = self._inbox
        elif kind in ("nan_action", "nan_observation") and rt.core.pilot is not None:
            mode = "action" if kind == "nan_action" else "observation"
            self._pilot = FaultyPilot(rt.core.pilot, mode)
            rt.core.pilot = self._pilot
        elif kind == "servo_stuck_open":
            self._gripper = StuckGripper(rt.loop.gripper)
            rt.loop.gripper = self._gripper
            rt.gripper = self._gripper
        rt.loop.sinks.append(self.on_tick)

    def on_tick(self, r: TickResult) -> None:
        spec = self.spec
        if self._due is None and (spec.phase == "START" or r.phase.value == spec.phase):
            self._due = r.t + spec.delay_s
        if self._due is not None and not self.started and r.t >= self._due - 1e-9:
            self.started = True
            self.t_start = r.t
            if spec.duration_s is not None:
                self.t_end = r.t + spec.duration_s
            self.log.append(f"{r.t:7.3f} fault {spec.kind} starts in {r.phase.value}")
            self._start(r)
        if (
            self.started
            and not self.stopped
            and self.t_end is not None
            and r.t >= self.t_end - 1e-9
        ):
            self.stopped = True
            self.log.append(f"{r.t:7.3f} fault {spec.kind} ends")
            self._stop()

    def _start(self, r: TickResult) -> None:
        spec, rt, twin = self.spec, self._rt, self._twin
        kind = spec.kind
        if kind == "mocap_dropout":
            end = PERMANENT_S if self.t_end is None else self.t_end
            window = DropoutWindow(spec.body, r.t, end)
            twin.mocap.dropouts = (*twin.mocap.dropouts, window)
        elif kind == "imu_stall" and self._inbox is not None:
            self._inbox.stall_imu = True
        elif kind == "fc_link_loss" and self._inbox is not None:
            self._inbox.link_down = True
        elif self._pilot is not None:
            self._pilot.active = True
        elif kind == "geofence_shrink":
            g = rt.cfg.safety.geofence
            x = float(r.estimate.position[0])
            new_max = (x - spec.margin_m, *g.max[1:])
            new_min = (min(g.min[0], new_max[0] - 1.0), *g.min[1:])
            rt.core.set_geofence(dataclasses.replace(g, min=new_min, max=new_max))
        elif kind == "kill":
            rt.core.command(OperatorCommand(Command.KILL), r.t)
        elif kind == "object_knocked_over":
            tip_object(twin)
        elif self._gripper is not None:
            self._gripper.stuck = True
        elif kind == "overrun_burst":
            rt.loop.inject_overrun = True

    def _stop(self) -> None:
        kind, rt = self.spec.kind, self._rt
        if self._inbox is not None:
            self._inbox.stall_imu = self._inbox.link_down = False
        if self._pilot is not None:
            self._pilot.active = False
        if self._gripper is not None:
            self._gripper.stuck = False
        if kind == "overrun_burst":
            rt.loop.inject_overrun = False


# --------------------------------------------------------------------------- scoring


def _any(events: Sequence[str], text: str) -> bool:
    return any(text in e for e in events)


def end_state(result: dict[str, Any], killed: bool = False) -> str:
    """The end state (see module docstring) of a ``MissionResult.to_json()`` dict; ``killed``:
    an operator kill was injected (its impact is not a crash)."""
    events = result.get("events", [])
    if result["crashed"] and not killed:
        return "crashed"
    if not _any(events, "twin takeoff"):
        return "grounded"
    if killed:
        return "disarmed"
    if result["final_phase"] != "DISARMED":
        return "airborne"
    if result["success"] or (result["grasped"] and result["carried_to_terminal"]):
        return "finished"
    if _any(events, "-> BLIND_DESCENT"):
        return "descended"
    return "landed"
