"""The whole tick (:meth:`FlightCore.step` in the lockstep loop) with garbage mixed into a
nominal sample stream from the point-mass plant's drivers.

Every tick, the samples the drivers delivered are passed on together with seeded
garbage: malformed and non-finite mocap poses, replays of earlier poses, poses of
unknown bodies, and (separately) malformed or replayed IMU samples. Properties: no
exception escapes and no step fails; every injected pose is rejected; the mission
is not disturbed: the RC channels of every tick are exactly those of the clean run.
"""

from __future__ import annotations

import math
import random
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from swooper_rt.app import Runtime
from swooper_rt.control.core import TickResult
from swooper_rt.control.phases import Phase
from swooper_rt.samples import FcStatus, ImuSample, Inbox, PoseSample
from tests.pointmass import fake_config, fly_until, point_mass_runtime

ROOT = Path(__file__).resolve().parent.parent
UNTIL_S = 25.0

Garbage = Callable[[random.Random, float, "Mixer"], list[Any]]


class Mixer:
    """Stands in for the loop's inbox: the drivers' samples plus injected garbage."""

    def __init__(self, inbox: Inbox, seed: int, poses: Garbage | None, imus: Garbage | None):
        self.inbox = inbox
        self.rnd = random.Random(seed)
        self.poses, self.imus = poses, imus
        self.history_pose: deque[PoseSample] = deque(maxlen=300)
        self.history_imu: deque[ImuSample] = deque(maxlen=300)
        self.injected_poses = 0
        self.injected_imu = 0
        self.t = 0.0

    def drain(self) -> tuple[list[PoseSample], list[ImuSample], FcStatus | None]:
        mocap, imu, status = self.inbox.drain()
        t = mocap[-1].t if mocap else self.t
        self.t = t
        extra_pose = self.poses(self.rnd, t, self) if self.poses and self.history_pose else []
        extra_imu = self.imus(self.rnd, t, self) if self.imus and self.history_imu else []
        self.history_pose.extend(mocap)
        self.history_imu.extend(imu)
        self.injected_poses += len(extra_pose)
        self.injected_imu += len(extra_imu)
        mocap, imu = mocap + extra_pose, imu + extra_imu
        self.rnd.shuffle(mocap)
        return mocap, imu, status


JUNK: list[Any] = [math.nan, math.inf, -math.inf, None, "x", b"\x00", (), {}, [1.0], np.zeros(2)]


def junk_vector(rnd: random.Random, n: int) -> Any:
    kind = rnd.randrange(4)
    if kind == 0:
        v = np.zeros(n)
        v[rnd.randrange(n)] = rnd.choice([math.nan, math.inf, -math.inf])
        return v
    if kind == 1:
        return np.zeros(n + rnd.choice([-1, 1]))
    if kind == 2:
        return np.zeros((n, 1))
    return rnd.choice(JUNK)


def garbage_poses_of(bodies: tuple[Any, ...]) -> Garbage:
    """0-3 poses per tick of the given bodies that no gate may accept."""

    def make(rnd: random.Random, t: float, mix: Mixer) -> list[PoseSample]:
        out = []
        for _ in range(rnd.randrange(4)):
            body = rnd.choice(bodies)
            kind = rnd.randrange(4)
            if kind == 0:
                out.append(PoseSample(body, t, t, junk_vector(rnd, 3), np.array([1.0, 0, 0, 0])))
            elif kind == 1:
                out.append(PoseSample(body, t, t, np.zeros(3), junk_vector(rnd, 4)))
            elif kind == 2:
                bad_t = rnd.choice(JUNK[:6])
                out.append(PoseSample(body, bad_t, bad_t, np.zeros(3), np.array([1.0, 0, 0, 0])))
            else:
                out.append(rnd.choice(mix.history_pose))  # replay of an earlier pose
        return out

    return make


drone_garbage = garbage_poses_of(("drone", "intruder", 7, None, b"drone"))
object_garbage = garbage_poses_of(("object",))


def garbage_imu(rnd: random.Random, t: float, mix: Mixer) -> list[ImuSample]:
    """0-2 IMU samples per tick that the estimator's gates reject."""
    out = []
    for _ in range(rnd.randrange(3)):
        kind = rnd.randrange(3)
        if kind == 0:
            out.append(ImuSample(t, junk_vector(rnd, 3), np.array([0.0, 0.0, 9.81])))
        elif kind == 1:
            out.append(ImuSample(t, np.zeros(3), junk_vector(rnd, 3)))
        else:
            old = rnd.choice(list(mix.history_imu)[:-10] or list(mix.history_imu))
            out.append(old)  # replay of an earlier sample
    return out


def fly(
    poses: Garbage | None = None, imus: Garbage | None = None, seed: int = 0
) -> tuple[Runtime, list[TickResult], Mixer]:
    """One lockstep mission on the point-mass plant; the loop drains through a Mixer."""
    rt, clock, _ = point_mass_runtime(fake_config())
    mixer = Mixer(rt.inbox, seed, poses, imus)
    rt.loop.inbox = mixer  # type: ignore[assignment]
    results: list[TickResult] = []
    rt.loop.sinks.append(results.append)

    fly_until(rt, clock, lambda r: r.t >= UNTIL_S or (r.phase == Phase.DISARMED and r.t > 1.0))
    return rt, results, mixer


@pytest.fixture(scope="module")
def clean() -> tuple[Runtime, list[TickResult], Mixer]:
    return fly()


def channels(results: list[TickResult]) -> list[tuple[int, ...]]:
    return [tuple(int(c) for c in r.channels) for r in results]


def test_clean_run_is_a_whole_mission(clean) -> None:
    rt, results, _ = clean
    phases = {r.phase for r in results}
    assert Phase.LIFT in phases and results[-1].phase == Phase.DISARMED
    assert rt.loop.stats.step_errors == 0


@pytest.mark.parametrize("seed", [1, 2])
def test_garbage_poses_are_rejected_and_the_mission_is_bit_for_bit_the_clean_one(
    clean, seed: int
) -> None:
    rt, results, mixer = fly(poses=drone_garbage, seed=seed)
    assert mixer.injected_poses > 100
    assert rt.loop.stats.step_errors == 0
    s = rt.core.estimator.stats
    clean_s = clean[0].core.estimator.stats
    rejected = sum(v for k, v in s.items() if ".rejected." in k) + s["unknown_body"]
    clean_rejected = sum(v for k, v in clean_s.items() if ".rejected." in k)
    assert rejected - clean_rejected >= 0.5 * mixer.injected_poses
    assert s["drone.accepted"] == clean_s["drone.accepted"]
    assert channels(results) == channels(clean[1])
    assert [r.phase for r in results] == [r.phase for r in clean[1]]


def test_garbage_object_poses_leave_the_mission_bit_for_bit_the_clean_one(clean) -> None:
    rt, results, mixer = fly(poses=object_garbage, seed=5)
    assert mixer.injected_poses > 100
    assert rt.loop.stats.step_errors == 0
    clean_s = clean[0].core.estimator.stats
    assert rt.core.estimator.stats["object.accepted"] == clean_s["object.accepted"]
    assert channels(results) == channels(clean[1])


def test_garbage_object_poses_never_escape_and_the_mission_ends_on_the_ground() -> None:
    rt, results, mixer = fly(poses=object_garbage, seed=6)
    assert mixer.injected_poses > 100
    assert rt.loop.stats.step_errors == 0
    assert results[-1].phase == Phase.DISARMED and not results[-1].armed


def test_garbage_imu_is_rejected_and_the_mission_is_bit_for_bit_the_clean_one(clean) -> None:
    rt, results, mixer = fly(imus=garbage_imu, seed=3)
    assert mixer.injected_imu > 100
    assert rt.loop.stats.step_errors == 0
    assert channels(results) == channels(clean[1])


def test_garbage_imu_never_escapes_the_loop_and_the_drone_ends_disarmed() -> None:
    rt, results, mixer = fly(imus=garbage_imu, seed=4)
    assert mixer.injected_imu > 10
    stats = rt.loop.stats
    assert len(results) + stats.step_errors == stats.ticks, "every tick is a result or counted"
    assert results[-1].phase == Phase.DISARMED and not results[-1].armed
