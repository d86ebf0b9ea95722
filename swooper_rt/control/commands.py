"""Operator commands and the one table of which phase each one acts in.

A command comes from the ground link or from the HIL autopilot. :data:`RULES` says, per
command, the phases it acts in, the phases where it is already done (accepted, nothing to
do) and the replies; everywhere else it is refused. :class:`~swooper_rt.control.mission.Mission`
checks a command against the table when it arrives and again when it applies it on the
next tick (the phase may have moved in between).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Final

from swooper_rt.control.phases import FLYING_PHASES, Phase


class Command(StrEnum):
    ARM = "arm"
    DISARM = "disarm"
    TAKEOFF = "takeoff"
    GRASP = "grasp"
    """Optional target: the object's position (m, world) and yaw (rad) instead of mocap's."""
    LAND = "land"
    ABORT = "abort"
    KILL = "kill"


@dataclass(frozen=True, slots=True)
class OperatorCommand:
    kind: Command
    target: tuple[float, float, float, float] | None = None
    """For :attr:`Command.GRASP`: object position override (m, world) and yaw (rad)."""

    def __post_init__(self) -> None:
        if not isinstance(self.kind, Command):
            raise TypeError(f"an operator command is a Command, not {self.kind!r}")


@dataclass(frozen=True, slots=True)
class CommandReply:
    accepted: bool
    reason: str
    phase: str


@dataclass(frozen=True, slots=True)
class CommandRule:
    """Where one command acts. Reply texts may name ``{phase}``."""

    acts_in: frozenset[Phase]
    done_in: frozenset[Phase]
    """Accepted without effect (a command with a target is never already done)."""
    accepted: str
    done: str
    refused: str


ALL_PHASES: Final = frozenset(Phase)

RULES: Final[dict[Command, CommandRule]] = {
    Command.ARM: CommandRule(
        frozenset({Phase.IDLE, Phase.DISARMED}), frozenset({Phase.ARMED}),
        "arming", "already armed", "cannot arm in {phase}",
    ),
    Command.DISARM: CommandRule(
        frozenset({Phase.ARMED}), frozenset({Phase.IDLE, Phase.DISARMED}),
        "disarming", "already disarmed",
        "refusing to disarm in flight ({phase}); use land or kill",
    ),
    Command.TAKEOFF: CommandRule(
        frozenset({Phase.ARMED}), frozenset({Phase.TAKEOFF, Phase.HOVER}),
        "taking off", "already {phase}", "takeoff needs ARMED, phase is {phase}",
    ),
    Command.GRASP: CommandRule(
        frozenset({Phase.HOVER}), frozenset({Phase.APPROACH, Phase.GRASP}),
        "grasp requested", "already {phase}", "grasp needs HOVER, phase is {phase}",
    ),
    Command.LAND: CommandRule(
        FLYING_PHASES - {Phase.LAND}, frozenset({Phase.LAND}),
        "landing", "already landing", "not flying ({phase})",
    ),
    Command.ABORT: CommandRule(
        FLYING_PHASES - {Phase.LAND, Phase.ABORT}, frozenset({Phase.ABORT}),
        "aborting", "already aborting", "nothing to abort in {phase}",
    ),
    Command.KILL: CommandRule(ALL_PHASES, frozenset(), "kill: disarm now", "", ""),
}  # fmt: skip


def acts_in(cmd: OperatorCommand, phase: Phase) -> bool:
    """Whether ``cmd`` takes effect in ``phase``."""
    return phase in RULES[cmd.kind].acts_in


def table_reply(cmd: OperatorCommand, phase: Phase) -> tuple[bool, str]:
    """(accepted, reason) by the table alone; a command that acts in ``phase`` may still be
    refused by its own preconditions (the mission's to check)."""
    rule = RULES[cmd.kind]
    if phase in rule.acts_in:
        return True, rule.accepted
    if phase in rule.done_in and cmd.target is None:
        return True, rule.done.format(phase=phase.value)
    return False, rule.refused.format(phase=phase.value)


def finite_target(cmd: OperatorCommand) -> bool:
    """Whether the command has no target or a finite one."""
    return cmd.target is None or all(math.isfinite(v) for v in cmd.target)
