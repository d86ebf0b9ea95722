"""The grasp task's objects on their tables, N episodes at once (world frame, SI).

Which object each episode draws (:class:`~swooper_rt.training.grasp.ObjectShapes`),
where it stands, and what the gripper does to it each physics step: a held object
follows the body; fingers that open past their holding opening let it go (back on its
table if it is still there, else dropped and lost); free objects are pushed by a
closing finger, grasped or knocked over (:func:`~swooper_rt.training.grasp.grasp_and_hits`).
"""

from __future__ import annotations

import numpy as np

from swooper_rt.hil.objects import ObjectSpec
from swooper_rt.training.dynamics import RigidBodies
from swooper_rt.training.grasp import GripperBoxes, ObjectShapes, grasp_and_hits, released

ON_TABLE_M = 0.02
"""A released object within this height (m) of where it stood, over its table, is still on it."""


class GraspScene:
    """N objects and their tables (see module doc)."""

    def __init__(
        self,
        objects: list[ObjectSpec],
        geo: GripperBoxes,
        table_size_m: tuple[float, float],
        n: int,
    ) -> None:
        self.objects = objects
        """The objects an episode draws from."""
        self.geo = geo
        self.table_half = np.asarray(table_size_m) / 2.0
        z3 = lambda: np.zeros((n, 3))  # noqa: E731
        self.kind = np.zeros(n, dtype=np.int64)
        """Index into :attr:`objects` of each episode's object."""
        self.shapes = ObjectShapes.of(objects, self.kind)
        self.pos, self.yaw = z3(), np.zeros(n)
        self.init = z3()
        """Where each object stood at the start (m): its table's centre, under it."""
        self.rel = z3()
        """A held object's position in the body frame (m)."""
        self.table_top = np.zeros(n)
        self.attached = np.zeros(n, dtype=bool)
        self.hold_opening = np.zeros(n)
        """Finger opening (m) at which the fingers closed on the held object."""
        self.knocked = np.zeros(n, dtype=bool)
        self.dropped = np.zeros(n, dtype=bool)
        """The object was released away from its table (it cannot be grasped again)."""
        self.grasp_speed = np.full(n, np.nan)
        """The drone's speed (m/s) when the fingers closed on the object (NaN: not yet)."""

    def place(self, idx: np.ndarray, kind: np.ndarray, pos: np.ndarray, yaw: np.ndarray) -> None:
        """New episodes ``idx``: object ``kind`` (k,) standing at ``pos`` (k, 3) m with
        ``yaw`` (k,) rad on a table whose top is under it, nothing held."""
        self.kind[idx] = kind
        self.shapes = ObjectShapes.of(self.objects, self.kind)
        self.pos[idx], self.init[idx], self.yaw[idx] = pos, pos, yaw
        self.table_top[idx] = pos[:, 2] - self.shapes.half[idx, 2]
        self.clear(idx)

    def remove(self, idx: np.ndarray) -> None:
        """Episodes ``idx`` have no object (the fly task): far below the floor."""
        self.pos[idx] = [0.0, 0.0, -10.0]
        self.table_top[idx] = -10.0
        self.clear(idx)

    def clear(self, idx: np.ndarray) -> None:
        self.attached[idx] = self.knocked[idx] = self.dropped[idx] = False
        self.grasp_speed[idx] = np.nan

    def held_mass(self) -> np.ndarray:
        """Mass (N,) kg each drone carries."""
        return np.where(self.attached, self.shapes.mass_kg, 0.0)

    def step(self, body: RigidBodies, width: np.ndarray, prev_width: np.ndarray) -> np.ndarray:
        """One physics step of the gripper (normalised ``width`` now and before, N) against
        the objects; returns the objects (N,) bool knocked over in it."""
        b = body
        held = self.attached
        self.pos = np.where(held[:, None], b.p + np.einsum("nij,nj->ni", b.r, self.rel), self.pos)
        opening = self.geo.max_opening * (width + 1.0) / 2.0
        let_go = released(held, opening, self.hold_opening)
        if let_go.any():
            self.release(let_go)
        free = ~self.attached & ~self.knocked & ~self.dropped
        if not free.any():
            return np.zeros(len(width), dtype=bool)
        rel = np.einsum("nji,nj->ni", b.r, self.pos - b.p)
        yaw = np.arctan2(b.r[:, 1, 0], b.r[:, 0, 0])
        closing = width < prev_width
        grasped, hit, push = grasp_and_hits(
            self.geo, rel, self.yaw - yaw, self.shapes.half, opening, closing, self.shapes.round_
        )
        push = np.where(free, push, 0.0)
        self.pos = self.pos + b.r[:, :, 1] * push[:, None]
        self.pos[:, 2] = np.where(free, self.init[:, 2], self.pos[:, 2])
        rel[:, 1] += push
        new = free & grasped
        if new.any():
            self.attached |= new
            self.hold_opening = np.where(new, opening, self.hold_opening)
            self.rel = np.where(new[:, None], rel, self.rel)
            speed = np.linalg.norm(b.v, axis=1)
            self.grasp_speed = np.where(new, speed, self.grasp_speed)
        knock = free & hit & ~new
        self.knocked |= knock
        return knock

    def release(self, idx: np.ndarray) -> None:
        """The fingers let go of the objects ``idx`` (N,) bool: an object still standing on
        its table (within :data:`ON_TABLE_M` of its place's height, over the table) stays
        there and can be grasped again; one released anywhere else falls and is lost."""
        self.attached &= ~idx
        on = self.over_table(self.pos) & (np.abs(self.pos[:, 2] - self.init[:, 2]) < ON_TABLE_M)
        self.pos[:, 2] = np.where(idx & on, self.init[:, 2], self.pos[:, 2])
        self.dropped |= idx & ~on

    def over_table(self, p: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Whether the points ``p`` (N, 3) m are over each episode's table (plus ``margin`` m)."""
        return np.all(np.abs(p[:, :2] - self.init[:, :2]) < self.table_half + margin, axis=1)
