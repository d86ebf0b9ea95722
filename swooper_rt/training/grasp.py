"""Geometric gripper/object model of the training environment (the twin has the contacts).

Body frame FLU, SI. The two fingers hang under the body (top at
``-mount_offset``, length ``finger_length``), close along body y, inner faces
at ``+-opening/2``, extent ``finger_width`` along x, ``finger_thickness``
along y. The object is a box (centre, yaw, half extents) standing upright.

Grasp rule (the twin's two-sided-contact rule, geometrically): while the
fingers close and the object is not held, the fingers touch both sides of
the object once the opening has shrunk to the object's width across them;
it is a grasp if at that moment the object's centre lies between the inner
faces and the fingers overlap it along x and z. A closing finger that meets
an object whose centre is between the faces pushes it towards the middle
(as the twin's finger slides the light object on its table). A finger, the
body or a skid intersecting the object otherwise knocks it over. A held
object is released when the fingers open past the opening they closed on it
at by :data:`~swooper_rt.hil.objects.RELEASE_MARGIN_M` (as in the twin).

Objects are upright boxes; a cylinder (``ObjectSpec.shape``) is its bounding
box with a yaw-independent extent (its radius) in the body's x and y.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swooper_rt.hil.airframe import Airframe
from swooper_rt.hil.objects import RELEASE_MARGIN_M, ObjectSpec

CONTACT_MARGIN_M = 0.002
MIN_OVERLAP_M = 0.005


@dataclass(frozen=True)
class GripperBoxes:
    """Geometry of fingers, body and skids in the body frame (m)."""

    finger_top: float
    finger_bottom: float
    finger_half_x: float
    finger_thickness: float
    max_opening: float
    body_half: tuple[float, float, float]
    skid_half: tuple[float, float, float]
    skid_y: float
    skid_z: float
    skid_bottom: float

    @classmethod
    def from_airframe(cls, a: Airframe) -> GripperBoxes:
        g = a.gripper
        bx, by, bz = a.body_size_m
        skid_h = a.skid_depth_m - bz / 2.0
        return cls(
            finger_top=-g.mount_offset_m,
            finger_bottom=-(g.mount_offset_m + g.finger_length_m),
            finger_half_x=g.finger_width_m / 2.0,
            finger_thickness=g.finger_thickness_m,
            max_opening=g.max_opening_m,
            body_half=(bx / 2.0, by / 2.0, bz / 2.0),
            skid_half=(bx / 2.0, 0.004, skid_h / 2.0),
            skid_y=a.skid_spacing_m / 2.0,
            skid_z=-(bz / 2.0 + skid_h / 2.0),
            skid_bottom=-a.skid_depth_m,
        )


@dataclass(frozen=True)
class ObjectShapes:
    """Per-episode objects of N environments: half extents (N, 3) m (object frame: x along
    the approach, y across the fingers, z up), mass (N,) kg and whether each is round
    (a cylinder: its extent in the body's x and y is its radius at any yaw)."""

    half: np.ndarray
    mass_kg: np.ndarray
    round_: np.ndarray

    @classmethod
    def of(cls, specs: list[ObjectSpec], kind: np.ndarray) -> ObjectShapes:
        """The objects ``specs[kind[i]]`` for each environment i."""
        half = np.array([object_half_extents(o) for o in specs])[kind]
        mass = np.array([o.mass_kg for o in specs])[kind]
        round_ = np.array([o.shape == "cylinder" for o in specs])[kind]
        return cls(half, mass, round_)


def object_extent_in_body(
    half: np.ndarray, rel_yaw: np.ndarray, round_: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Half extents (N,) along body x, y, z of upright boxes with half extents ``half``
    ((N, 3) or (3,), m) at yaw ``rel_yaw`` (N,) rad relative to the body; where ``round_``
    (N,) is true the object is a cylinder and its x and y extents are its radius."""
    h = np.broadcast_to(np.asarray(half, dtype=float), (len(rel_yaw), 3))
    hx, hy, hz = h[:, 0], h[:, 1], h[:, 2]
    c, s = np.abs(np.cos(rel_yaw)), np.abs(np.sin(rel_yaw))
    ex, ey = c * hx + s * hy, s * hx + c * hy
    if round_ is not None:
        ex, ey = np.where(round_, hx, ex), np.where(round_, hy, ey)
    return ex, ey, hz


def _overlap(c: np.ndarray, h: np.ndarray | float, lo: float, hi: float) -> np.ndarray:
    """Whether the interval ``c +- h`` overlaps [lo, hi] by more than MIN_OVERLAP_M."""
    return (np.minimum(c + h, hi) - np.maximum(c - h, lo)) > MIN_OVERLAP_M


def _box_hit(rel: np.ndarray, ex, ey, ez, centre: tuple[float, float, float], half) -> np.ndarray:
    return (
        (np.abs(rel[:, 0] - centre[0]) < ex + half[0])
        & (np.abs(rel[:, 1] - centre[1]) < ey + half[1])
        & (np.abs(rel[:, 2] - centre[2]) < ez + half[2])
    )


def grasp_and_hits(
    geo: GripperBoxes,
    rel: np.ndarray,
    rel_yaw: np.ndarray,
    half: np.ndarray | tuple[float, float, float],
    opening: np.ndarray,
    closing: np.ndarray,
    round_: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(grasped, knocked, push_y) for objects at ``rel`` (N, 3), body frame m, with
    relative yaw ``rel_yaw`` (N,), half extents ``half`` ((N, 3) or (3,) m), finger
    ``opening`` (N,) m, ``closing`` (N,) bool, round objects ``round_`` (N,) bool;
    ``push_y`` (N,) is the body-y displacement (m) a closing finger gives the object."""
    ex, ey, ez = object_extent_in_body(np.asarray(half, dtype=float), rel_yaw, round_)
    x, y, z = rel[:, 0], rel[:, 1], rel[:, 2]
    along_x = _overlap(x, ex, -geo.finger_half_x, geo.finger_half_x)
    along_z = _overlap(z, ez, geo.finger_bottom, geo.finger_top)
    inner = opening / 2.0
    between = np.abs(y) < inner
    squeezing = closing & between & along_x & along_z
    excess = np.abs(y) + ey - inner
    push_y = np.where(squeezing & (excess > 0.0), -np.sign(y) * np.maximum(excess, 0.0), 0.0)
    y = y + push_y
    reaches = opening <= 2.0 * ey + CONTACT_MARGIN_M
    grasped = squeezing & reaches & (np.abs(y) < inner + CONTACT_MARGIN_M)
    t = geo.finger_thickness
    in_left = (y + ey > inner) & (y - ey < inner + t)
    in_right = (y - ey < -inner) & (y + ey > -inner - t)
    finger_hit = (in_left | in_right) & along_x & along_z & ~grasped
    finger_hit &= ~(closing & between)
    body_hit = _box_hit(rel, ex, ey, ez, (0.0, 0.0, 0.0), geo.body_half)
    skid_hit = _box_hit(rel, ex, ey, ez, (0.0, geo.skid_y, geo.skid_z), geo.skid_half)
    skid_hit |= _box_hit(rel, ex, ey, ez, (0.0, -geo.skid_y, geo.skid_z), geo.skid_half)
    return grasped, finger_hit | body_hit | skid_hit, push_y


def released(held: np.ndarray, opening: np.ndarray, hold_opening: np.ndarray) -> np.ndarray:
    """Which held objects (``held`` (N,) bool) the fingers let go of: the ``opening`` (N,)
    m is past the opening they closed on the object at (``hold_opening`` (N,) m) by more
    than :data:`~swooper_rt.hil.objects.RELEASE_MARGIN_M`."""
    return held & (opening > hold_opening + RELEASE_MARGIN_M)


def object_half_extents(obj: ObjectSpec) -> tuple[float, float, float]:
    """Half extents (m) of an object's bounding box (a cylinder's diameter on x and y)."""
    sx, sy, sz = obj.size_m
    if obj.shape == "cylinder":
        sy = sx
    return sx / 2.0, sy / 2.0, sz / 2.0
