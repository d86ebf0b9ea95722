"""Contact-based ground truth of a twin run: the events an evaluation scores.

Each event is ``(t, kind, details)`` (:class:`Event`, a NamedTuple). Kinds:

- ``takeoff``: the drone left the ground.
- ``touch``: a finger started touching the object (details: part, speed_mps).
- ``grasp``: both fingers touch the object from opposite sides; the twin
  attaches it (details: speed_mps = drone speed, drone and object positions).
- ``release``: the gripper opened and let the attached object go.
- ``hit``: the drone body or a finger started touching the table, or the body
  touched the object (details: part, other, speed_mps = drone speed just before).
- ``touchdown`` / ``landed``: ground contact at or below the crash speed; landed
  once the drone has rested there (speed < 0.05 m/s) for 0.5 s.
- ``crash``: ground contact above the crash speed (reported once; later ground
  contacts of a crashed drone are not events), or leaving the geofence
  above it (details: where, speed_mps). A slow geofence exit is ``geofence``.
- ``object_knocked_over`` / ``object_fell``: the unheld object tilted beyond
  the limit, or its centre dropped below the table top.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

from swooper_rt.hil.world import BASE, FINGER_LEFT, FINGER_RIGHT

PART_NAMES = {BASE: "body", FINGER_LEFT: "finger_left", FINGER_RIGHT: "finger_right"}
AIRBORNE_CLEARANCE_M = 0.10
"""Height above rest that counts as airborne (bounces below it are not take-offs)."""
REST_SPEED_MPS = 0.05
REST_TIME_S = 0.5
SIDE_COS = 0.5
"""A finger touches from its inner side when the contact normal is within 60 deg of body y."""


class Event(NamedTuple):
    t: float
    kind: str
    details: dict[str, Any]


def finger_touches(
    contacts: Sequence[tuple], obj_id: int, y_axis_world: Sequence[float]
) -> tuple[bool, bool]:
    """(left, right): whether each finger touches the object with its inner face.

    ``contacts`` are pybullet contact points with the drone as body A; their
    normal (index 7) points from the object towards the finger, so the left
    finger's inner-face contact has a normal along +body y, the right's along -y.
    """
    left = right = False
    yx, yy, yz = y_axis_world
    for c in contacts:
        if c[2] != obj_id:
            continue
        n = c[7]
        d = n[0] * yx + n[1] * yy + n[2] * yz
        if c[3] == FINGER_LEFT and d > SIDE_COS:
            left = True
        elif c[3] == FINGER_RIGHT and d < -SIDE_COS:
            right = True
    return left, right


class EventMonitor:
    """Turns contacts and states, fed step by step, into :class:`Event` s."""

    def __init__(
        self,
        *,
        ground_id: int,
        table_id: int,
        obj_id: int,
        geofence_min: Sequence[float],
        geofence_max: Sequence[float],
        crash_speed_mps: float,
        knocked_over_deg: float,
        table_top_z: float,
        rest_height_m: float,
    ) -> None:
        self.events: list[Event] = []
        self._names = {ground_id: "ground", table_id: "table", obj_id: "object"}
        self._ground, self._obj = ground_id, obj_id
        self._gmin, self._gmax = tuple(geofence_min), tuple(geofence_max)
        self._crash = crash_speed_mps
        self._cos_knocked = math.cos(math.radians(knocked_over_deg))
        self._table_top = table_top_z
        self._rest_height = rest_height_m
        self._active: set[tuple[int, int]] = set()
        self.on_ground = True
        self.airborne = False
        self._landed_reported = True
        self._rest_since: float | None = None
        self._outside = False
        self._ground_crash = False
        self._knocked = False
        self._fell = False

    def add(self, t: float, kind: str, **details: Any) -> None:
        self.events.append(Event(t, kind, details))

    @property
    def crashed(self) -> bool:
        return any(e.kind == "crash" for e in self.events)

    def contacts(self, t: float, contacts: Sequence[tuple], speed_before: float) -> None:
        """Feed the drone's contact points (or ``()`` when not queried) at time ``t``."""
        now: set[tuple[int, int]] = set()
        for c in contacts:
            other = c[2]
            if other in self._names:
                now.add((c[3], other))
        for link, other in sorted(now - self._active):
            self._contact_began(t, link, other, speed_before)
        self._active = now
        self.on_ground = any(other == self._ground for _, other in now)

    def _contact_began(self, t: float, link: int, other: int, speed: float) -> None:
        part, name = PART_NAMES.get(link, f"link{link}"), self._names[other]
        speed = round(speed, 4)
        if other == self._ground:
            if any(o == self._ground for _, o in self._active) or self._ground_crash:
                return
            if speed > self._crash:
                self._ground_crash = True
                self.airborne = False
                self.add(t, "crash", where="ground", part=part, speed_mps=speed)
            elif self.airborne:
                self.add(t, "touchdown", part=part, speed_mps=speed)
                self.airborne = False
                self._landed_reported = False
        elif other == self._obj and link != BASE:
            self.add(t, "touch", part=part, speed_mps=speed)
        else:
            self.add(t, "hit", part=part, other=name, speed_mps=speed)

    def state(self, t: float, position: Sequence[float], speed: float) -> None:
        """Feed the drone's position (m, world) and speed (m/s) after a step."""
        if (
            not self.on_ground
            and not self.airborne
            and position[2] > self._rest_height + AIRBORNE_CLEARANCE_M
        ):
            self.airborne = True
            self._rest_since = None
            self.add(t, "takeoff")
        if self.on_ground and not self._landed_reported:
            if speed < REST_SPEED_MPS:
                self._rest_since = t if self._rest_since is None else self._rest_since
                if t - self._rest_since >= REST_TIME_S:
                    self._landed_reported = True
                    self.add(t, "landed", position=[round(float(v), 4) for v in position])
            else:
                self._rest_since = None
        outside = any(
            v < lo or v > hi for v, lo, hi in zip(position, self._gmin, self._gmax, strict=True)
        )
        if outside and not self._outside:
            pos = [round(float(v), 4) for v in position]
            if speed > self._crash:
                self.add(t, "crash", where="geofence", position=pos, speed_mps=round(speed, 4))
            else:
                self.add(t, "geofence", position=pos, speed_mps=round(speed, 4))
        self._outside = outside

    def object_state(self, t: float, z: float, cos_tilt: float, attached: bool) -> None:
        """Feed the object's centre height (m) and cos of its tilt; ignored while held."""
        if attached:
            return
        if not self._knocked and cos_tilt < self._cos_knocked:
            self._knocked = True
            self.add(t, "object_knocked_over", tilt_deg=round(math.degrees(math.acos(cos_tilt)), 2))
        if not self._fell and z < self._table_top:
            self._fell = True
            self.add(t, "object_fell", z_m=round(z, 4))
