"""The pybullet world of the twin: ground, table, object, and the drone with its gripper.

World frame z up (the mocap frame), body FLU. The drone is one multibody: a
base (body box + two landing skids, mass and inertia from the airframe) and two
finger links on prismatic joints along body y, position-driven with a force
limit. A grasp is made robust by attaching the object with a fixed constraint
once both fingers touch it from opposite sides (:meth:`World.attach_object`;
the decision lives in :mod:`swooper_rt.hil.events`), see bullet3 #2101.

Forces: each motor's thrust is applied at its rotor position along body z,
rotor drag as a torque about body z, linear drag at the centre of mass, all in
the base's link frame; pybullet clears them after every step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from swooper_rt.frames import GRAVITY
from swooper_rt.hil.airframe import MOTOR_POS_SIGNS, Airframe
from swooper_rt.hil.objects import ObjectSpec

try:
    import pybullet as p
except ImportError:  # pragma: no cover - exercised only without the 'hil' extra
    p = None

FINGER_LEFT = 0
FINGER_RIGHT = 1
BASE = -1


class PybulletMissing(RuntimeError):
    """pybullet is not installed (extra 'hil')."""


def require_pybullet() -> None:
    """Raise :class:`PybulletMissing` when pybullet cannot be imported."""
    if p is None:
        raise PybulletMissing("the HIL twin needs pybullet: pip install 'swooper-rt[hil]'")


@dataclass(frozen=True)
class Layout:
    """Where things stand at t = 0 (world frame, m and rad)."""

    drone_xy: tuple[float, float]
    drone_yaw: float
    object_position: tuple[float, float, float]
    """Object centre."""
    object_yaw: float
    table_size_xy: tuple[float, float] = (0.4, 0.4)

    def table_top_z(self, obj: ObjectSpec) -> float:
        return self.object_position[2] - obj.height_m / 2.0


def yaw_quat_xyzw(yaw: float) -> tuple[float, float, float, float]:
    """pybullet (x, y, z, w) quaternion of a rotation by ``yaw`` about world z."""
    return (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


class World:
    """One pybullet client holding the scene; thin, with no policy about events."""

    def __init__(
        self,
        airframe: Airframe,
        obj: ObjectSpec,
        layout: Layout,
        physics_hz: float,
        *,
        mass_factor: float = 1.0,
        gui: bool = False,
        visuals: bool | None = None,
    ) -> None:
        """``gui`` opens pybullet's viewer; ``visuals`` (default: as ``gui``) builds the
        coloured visual shapes."""
        require_pybullet()
        self.airframe = airframe
        self.obj_spec = obj
        self.layout = layout
        self.dt = 1.0 / physics_hz
        self.gui = gui
        self.visuals = gui if visuals is None else visuals
        self.cid = p.connect(p.GUI if gui else p.DIRECT)
        self._closed = False
        c = self.cid
        p.resetSimulation(physicsClientId=c)
        p.setGravity(0.0, 0.0, -GRAVITY, physicsClientId=c)
        p.setTimeStep(self.dt, physicsClientId=c)
        self.ground = p.createMultiBody(
            0.0, p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c), physicsClientId=c
        )
        self.table = self._make_table()
        self.obj = self._make_object()
        self.drone = self._make_drone(mass_factor)
        self._motor_pos = [
            (sx * airframe.motor_offset_m, sy * airframe.motor_offset_m, 0.0)
            for sx, sy in MOTOR_POS_SIGNS
        ]
        self._constraint: int | None = None
        self._finger_target = -1.0
        self._hold_opening = 0.0

    # ------------------------------------------------------------------ building

    def _visual(self, shape: int, color: tuple[float, ...], **kw: Any) -> int:
        if not self.visuals:
            return -1
        return p.createVisualShape(shape, rgbaColor=color, physicsClientId=self.cid, **kw)

    def _make_table(self) -> int:
        lay, c = self.layout, self.cid
        top = lay.table_top_z(self.obj_spec)
        if top <= 0.0:
            return -1
        half = (lay.table_size_xy[0] / 2.0, lay.table_size_xy[1] / 2.0, top / 2.0)
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
        vis = self._visual(p.GEOM_BOX, (0.6, 0.45, 0.3, 1.0), halfExtents=half)
        x, y, _ = lay.object_position
        return p.createMultiBody(
            0.0, col, vis, (x, y, top / 2.0), yaw_quat_xyzw(lay.object_yaw), physicsClientId=c
        )

    def _make_object(self) -> int:
        o, c = self.obj_spec, self.cid
        if o.shape == "box":
            half = tuple(s / 2.0 for s in o.size_m)
            col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
            vis = self._visual(p.GEOM_BOX, (0.9, 0.8, 0.1, 1.0), halfExtents=half)
        else:
            r, h = o.size_m[0] / 2.0, o.size_m[2]
            col = p.createCollisionShape(p.GEOM_CYLINDER, radius=r, height=h, physicsClientId=c)
            vis = self._visual(p.GEOM_CYLINDER, (0.9, 0.9, 0.9, 1.0), radius=r, length=h)
        body = p.createMultiBody(
            o.mass_kg,
            col,
            vis,
            self.layout.object_position,
            yaw_quat_xyzw(self.layout.object_yaw),
            physicsClientId=c,
        )
        p.changeDynamics(
            body, BASE, lateralFriction=o.friction, linearDamping=0.0, angularDamping=0.0,
            physicsClientId=c,
        )  # fmt: skip
        return body

    def _base_inertia(self, mass_factor: float) -> tuple[float, float, float]:
        """Base inertia so that base + finger point masses give the airframe's inertia."""
        a, g = self.airframe, self.airframe.gripper
        z = g.mount_offset_m + g.finger_length_m / 2.0
        y = g.max_opening_m / 4.0
        m2 = 2.0 * g.finger_mass_kg
        ix, iy, iz = (mass_factor * i for i in a.inertia_kgm2)
        floor = 0.05
        return (
            max(ix - m2 * (y * y + z * z), floor * ix),
            max(iy - m2 * z * z, floor * iy),
            max(iz - m2 * y * y, floor * iz),
        )

    def _make_drone(self, mass_factor: float) -> int:
        a, g, c = self.airframe, self.airframe.gripper, self.cid
        bx, by, bz = a.body_size_m
        skid_h = a.skid_depth_m - bz / 2.0
        skid_half = (bx / 2.0, 0.004, skid_h / 2.0)
        skid_z = -(bz / 2.0 + skid_h / 2.0)
        halves = [(bx / 2.0, by / 2.0, bz / 2.0), skid_half, skid_half]
        offsets = [(0.0, 0.0, 0.0), (0.0, a.skid_spacing_m / 2.0, skid_z)]
        offsets.append((0.0, -a.skid_spacing_m / 2.0, skid_z))
        base_col = p.createCollisionShapeArray(
            [p.GEOM_BOX] * 3, halfExtents=halves, collisionFramePositions=offsets,
            physicsClientId=c,
        )  # fmt: skip
        base_vis = -1
        if self.visuals:
            base_vis = p.createVisualShapeArray(
                [p.GEOM_BOX] * 3, halfExtents=halves, visualFramePositions=offsets,
                rgbaColors=[(0.2, 0.2, 0.25, 1.0)] * 3, physicsClientId=c,
            )  # fmt: skip
        t = g.finger_thickness_m
        f_half = (g.finger_width_m / 2.0, t / 2.0, g.finger_length_m / 2.0)
        f_col = p.createCollisionShape(p.GEOM_BOX, halfExtents=f_half, physicsClientId=c)
        f_vis = self._visual(p.GEOM_BOX, (0.1, 0.5, 0.9, 1.0), halfExtents=f_half)
        fz = -(g.mount_offset_m + g.finger_length_m / 2.0)
        base_mass = mass_factor * a.mass_kg - 2.0 * g.finger_mass_kg
        x0, y0 = self.layout.drone_xy
        drone = p.createMultiBody(
            baseMass=base_mass,
            baseCollisionShapeIndex=base_col,
            baseVisualShapeIndex=base_vis,
            basePosition=(x0, y0, a.skid_depth_m),
            baseOrientation=yaw_quat_xyzw(self.layout.drone_yaw),
            linkMasses=[g.finger_mass_kg] * 2,
            linkCollisionShapeIndices=[f_col, f_col],
            linkVisualShapeIndices=[f_vis, f_vis],
            linkPositions=[(0.0, t / 2.0, fz), (0.0, -t / 2.0, fz)],
            linkOrientations=[(0, 0, 0, 1)] * 2,
            linkInertialFramePositions=[(0, 0, 0)] * 2,
            linkInertialFrameOrientations=[(0, 0, 0, 1)] * 2,
            linkParentIndices=[0, 0],
            linkJointTypes=[p.JOINT_PRISMATIC] * 2,
            linkJointAxis=[(0, 1, 0), (0, -1, 0)],
            physicsClientId=c,
        )
        p.changeDynamics(
            drone, BASE, mass=base_mass, localInertiaDiagonal=self._base_inertia(mass_factor),
            linearDamping=0.0, angularDamping=0.0, lateralFriction=0.8, physicsClientId=c,
        )  # fmt: skip
        for link in (FINGER_LEFT, FINGER_RIGHT):
            p.changeDynamics(
                drone, link, lateralFriction=g.friction, linearDamping=0.0, angularDamping=0.0,
                jointDamping=0.0, physicsClientId=c,
            )  # fmt: skip
        return drone

    # ------------------------------------------------------------------ stepping

    def apply_and_step(
        self, thrusts: np.ndarray, yaw_torque: float, drag_body: tuple[float, float, float]
    ) -> None:
        """Apply motor thrusts (N, motors 1..4), rotor yaw torque (N m) and drag (N, body)
        for one step, then advance the physics by ``dt``."""
        d, c, frame = self.drone, self.cid, p.LINK_FRAME
        for i, pos in enumerate(self._motor_pos):
            p.applyExternalForce(
                d, BASE, (0.0, 0.0, float(thrusts[i])), pos, frame, physicsClientId=c
            )
        p.applyExternalTorque(d, BASE, (0.0, 0.0, yaw_torque), frame, physicsClientId=c)
        p.applyExternalForce(d, BASE, drag_body, (0.0, 0.0, 0.0), frame, physicsClientId=c)
        p.stepSimulation(physicsClientId=c)

    def drone_state(self) -> tuple[tuple, tuple, tuple, tuple]:
        """(position, quaternion xyzw, linear velocity, angular velocity), world frame."""
        pos, orn = p.getBasePositionAndOrientation(self.drone, physicsClientId=self.cid)
        vel, omega = p.getBaseVelocity(self.drone, physicsClientId=self.cid)
        return pos, orn, vel, omega

    def object_pose(self) -> tuple[tuple, tuple]:
        """(position, quaternion xyzw) of the object, world frame."""
        return p.getBasePositionAndOrientation(self.obj, physicsClientId=self.cid)

    def set_drone_pose(
        self, position: tuple[float, float, float], quat_xyzw: tuple[float, ...]
    ) -> None:
        """Teleport the drone (zero velocity); for scripted tests and resets."""
        p.resetBasePositionAndOrientation(self.drone, position, quat_xyzw, physicsClientId=self.cid)
        p.resetBaseVelocity(self.drone, (0, 0, 0), (0, 0, 0), physicsClientId=self.cid)

    # ------------------------------------------------------------------ gripper

    def set_finger_opening(self, opening_m: float) -> None:
        """Drive both fingers to a total opening between their inner faces (m)."""
        floor = self._hold_opening if self._constraint is not None else 0.0
        q = max(floor, opening_m) / 2.0
        if q == self._finger_target:
            return
        self._finger_target = q
        f = self.airframe.gripper.grip_force_n
        p.setJointMotorControlArray(
            self.drone, [FINGER_LEFT, FINGER_RIGHT], p.POSITION_CONTROL,
            targetPositions=[q, q], forces=[f, f], positionGains=[0.5, 0.5],
            physicsClientId=self.cid,
        )  # fmt: skip

    def finger_opening(self) -> float:
        """Measured opening between the fingers' inner faces (m)."""
        s = p.getJointStates(self.drone, [FINGER_LEFT, FINGER_RIGHT], physicsClientId=self.cid)
        return s[0][0] + s[1][0]

    def reset_finger_opening(self, opening_m: float) -> None:
        """Place the fingers at an opening instantly (scene setup)."""
        q = max(0.0, opening_m) / 2.0
        for link in (FINGER_LEFT, FINGER_RIGHT):
            p.resetJointState(self.drone, link, q, 0.0, physicsClientId=self.cid)
        self.set_finger_opening(opening_m)

    # ------------------------------------------------------------------ contacts

    def drone_contacts(self) -> list[tuple]:
        """pybullet contact points with the drone as body A (linkA, bodyB, normalOnB, ...)."""
        return p.getContactPoints(bodyA=self.drone, physicsClientId=self.cid)

    @property
    def object_attached(self) -> bool:
        return self._constraint is not None

    def attach_object(self) -> None:
        """Hold the object rigidly in its current pose relative to the drone base; the
        fingers stay at their current opening (they cannot close through it)."""
        if self._constraint is not None:
            return
        c = self.cid
        dp, dq = p.getBasePositionAndOrientation(self.drone, physicsClientId=c)
        op, oq = p.getBasePositionAndOrientation(self.obj, physicsClientId=c)
        ip, iq = p.invertTransform(dp, dq)
        rp, rq = p.multiplyTransforms(ip, iq, op, oq)
        self._constraint = p.createConstraint(
            self.drone, BASE, self.obj, BASE, p.JOINT_FIXED, (0, 0, 0), rp, (0, 0, 0), rq,
            (0, 0, 0, 1), physicsClientId=c,
        )  # fmt: skip
        p.changeConstraint(self._constraint, maxForce=50.0, physicsClientId=c)
        self._hold_opening = self.finger_opening()
        for link in (BASE, FINGER_LEFT, FINGER_RIGHT):
            p.setCollisionFilterPair(self.drone, self.obj, link, BASE, 0, physicsClientId=c)

    def release_object(self) -> None:
        """Drop the object (remove the grasp constraint, restore collisions)."""
        if self._constraint is None:
            return
        c = self.cid
        p.removeConstraint(self._constraint, physicsClientId=c)
        self._constraint = None
        for link in (BASE, FINGER_LEFT, FINGER_RIGHT):
            p.setCollisionFilterPair(self.drone, self.obj, link, BASE, 1, physicsClientId=c)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            p.disconnect(physicsClientId=self.cid)
