"""Baxter's arm kinematics on a model of its own: forward kinematics, the Jacobian and
inverse kinematics iterated to convergence, without touching the simulated robot.

The cell's Baxter is a dynamic body: setting its joints to evaluate a candidate (what
PyBullet's IK needs for a seed, and what forward kinematics of a candidate needs)
would teleport it, and whatever it holds. ``ArmKinematics`` loads the same URDF into a
DIRECT client of its own (fixed base at the origin, so its world frame is the cell's
``world`` = Baxter's ``base``), where nothing else lives and nothing is stepped.

IK is damped least squares on the 6-D pose error (position in m, rotation vector in
rad, both in the world frame) over one arm's seven joints, from each seed in turn
until one converges: joints are clamped to their limits (a joint pushed against a
limit leaves the step, which is solved again without it) and the step's null space
pulls towards a rest pose (by default the seed: the solution stays near the joints the
arm has). Units: m, rad; joint values in ``ARM_JOINTS`` order.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import pybullet
from pybullet_utils import bullet_client

from service.core.transform import Transform

Arm = Literal["left", "right"]
ARMS: tuple[Arm, Arm] = ("left", "right")
ARM_JOINTS = ("s0", "s1", "e0", "e1", "w0", "w1", "w2")
LIMIT_EPS = 1e-4  # rad: solutions stay this far inside the joint limits
STALL_ITERATIONS = 20  # a descent that has not cut its error by 10% in this many iterations stops


@dataclass(frozen=True)
class PoseError:
    """How far one pose is from another: the distance of the origins (m) and the angle of
    the relative rotation (rad)."""

    position_m: float
    angle_rad: float

    @property
    def position_mm(self) -> float:
        return self.position_m * 1e3

    @property
    def angle_deg(self) -> float:
        return float(np.rad2deg(self.angle_rad))

    def within(self, tolerance: PoseError) -> bool:
        return self.position_m <= tolerance.position_m and self.angle_rad <= tolerance.angle_rad


def pose_error(T_reached: Transform, T_target: Transform) -> PoseError:
    """``T_reached`` against ``T_target`` (both in one frame)."""
    position = float(np.linalg.norm(T_reached.translation - T_target.translation))
    angle = float((T_reached.rotation.inv() * T_target.rotation).magnitude())
    return PoseError(position, angle)


@dataclass(frozen=True)
class IKSolution:
    """Joint values of one arm (rad, ``ARM_JOINTS`` order), the pose they reach against
    the target (``residual``), the iterations spent over all seeds tried, and the
    smallest distance of a joint from its nearer limit (rad)."""

    q: np.ndarray
    residual: PoseError
    iterations: int
    limit_margin_rad: float

    def converged(self, tolerance: PoseError) -> bool:
        return self.residual.within(tolerance)


# Convergence of the iteration: far tighter than any tolerance the cell applies, so that
# what the arm misses by is the controller's doing, not the solver's.
CONVERGED = PoseError(1e-4, np.deg2rad(0.02))


class ArmKinematics:
    """One kinematic Baxter (its own DIRECT client); ``end_link`` names the link whose
    frame is solved for (per arm: ``{arm}_{end_link}``)."""

    def __init__(self, urdf: Path, end_link: str = "gripper_base_link") -> None:
        self.p = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
        self.body = self.p.loadURDF(str(urdf), useFixedBase=True)
        info = [self.p.getJointInfo(self.body, j) for j in range(self.p.getNumJoints(self.body))]
        joint_index = {i[1].decode(): i[0] for i in info}
        link_index = {i[12].decode(): i[0] for i in info}
        self.movable = [i[0] for i in info if i[2] != pybullet.JOINT_FIXED]
        self.joints = {arm: [joint_index[f"{arm}_{j}"] for j in ARM_JOINTS] for arm in ARMS}
        self.columns = {arm: [self.movable.index(j) for j in self.joints[arm]] for arm in ARMS}
        self.end_link = {arm: link_index[f"{arm}_{end_link}"] for arm in ARMS}
        self.lower = {arm: np.array([info[j][8] for j in self.joints[arm]]) for arm in ARMS}
        self.upper = {arm: np.array([info[j][9] for j in self.joints[arm]]) for arm in ARMS}
        self.max_velocity = {arm: np.array([info[j][11] for j in self.joints[arm]]) for arm in ARMS}  # rad/s
        self._q_all = np.zeros(len(self.movable))

    def close(self) -> None:
        with contextlib.suppress(Exception):  # already gone
            self.p.disconnect()

    def limit_margin(self, arm: Arm, q: np.ndarray) -> float:
        """The smallest distance of a joint from its nearer limit, rad."""
        return float(np.min(np.minimum(q - self.lower[arm], self.upper[arm] - q)))

    def fk(self, arm: Arm, q: Sequence[float] | np.ndarray) -> Transform:
        """T_world_end of ``arm`` at joint values ``q``."""
        for joint, value in zip(self.joints[arm], q, strict=True):
            self.p.resetJointState(self.body, joint, float(value))
        self._q_all[self.columns[arm]] = q
        state = self.p.getLinkState(self.body, self.end_link[arm], computeForwardKinematics=True)
        return Transform.from_quat_xyzw(state[5], state[4])

    def jacobian(self, arm: Arm) -> np.ndarray:
        """(6, 7): the end link's linear then angular velocity (world frame) per joint
        velocity, at the joints ``fk`` last set."""
        zeros = [0.0] * len(self.movable)
        linear, angular = self.p.calculateJacobian(
            self.body, self.end_link[arm], [0.0, 0.0, 0.0], self._q_all.tolist(), zeros, zeros
        )
        return np.vstack([np.asarray(linear), np.asarray(angular)])[:, self.columns[arm]]

    def solve(
        self,
        arm: Arm,
        T_world_end: Transform,
        seeds: Iterable[Sequence[float] | np.ndarray],
        *,
        rest: np.ndarray | None = None,
        max_iterations: int = 200,
    ) -> IKSolution:
        """The first seed's descent that converges (``CONVERGED``), else the one that got
        closest; ``rest``: the null-space target (default: each seed)."""
        best: IKSolution | None = None
        spent = 0
        for seed in seeds:
            q, residual, iterations = self._descend(arm, T_world_end, np.asarray(seed, float), rest, max_iterations)
            spent += iterations
            if best is None or (residual.position_m + 0.1 * residual.angle_rad) < (
                best.residual.position_m + 0.1 * best.residual.angle_rad
            ):
                best = IKSolution(q, residual, spent, self.limit_margin(arm, q))
            if residual.within(CONVERGED):
                break
        if best is None:
            raise ValueError("solve: no seed given")
        return IKSolution(best.q, best.residual, spent, best.limit_margin_rad)

    def _descend(
        self, arm: Arm, T_target: Transform, seed: np.ndarray, rest: np.ndarray | None, max_iterations: int
    ) -> tuple[np.ndarray, PoseError, int]:
        lower, upper = self.lower[arm] + LIMIT_EPS, self.upper[arm] - LIMIT_EPS
        q = np.clip(seed, lower, upper)
        rest = q.copy() if rest is None else np.clip(rest, lower, upper)
        best, since_best = np.inf, 0
        iteration = 0
        while True:
            T = self.fk(arm, q)
            error = np.concatenate(
                [T_target.translation - T.translation, (T_target.rotation * T.rotation.inv()).as_rotvec()]
            )
            residual = PoseError(float(np.linalg.norm(error[:3])), float(np.linalg.norm(error[3:])))
            norm = float(np.linalg.norm(error))
            best, since_best = (norm, 0) if norm < 0.9 * best else (best, since_best + 1)
            # Stop at convergence, at the budget, or when a descent stalls (a joint limit
            # or a pose out of reach): the next seed is a better use of the iterations.
            if residual.within(CONVERGED) or iteration == max_iterations or since_best >= STALL_ITERATIONS:
                return q, residual, iteration
            iteration += 1
            # Levenberg-Marquardt damping: large far away (short, safe steps), vanishing at the target.
            damping = min(1e-2, norm**2)
            q = np.clip(q + self._step(arm, q, error, rest, lower, upper, damping), lower, upper)

    def _step(
        self,
        arm: Arm,
        q: np.ndarray,
        error: np.ndarray,
        rest: np.ndarray,
        lower: np.ndarray,
        upper: np.ndarray,
        damping: float,
    ) -> np.ndarray:
        """One damped least-squares step towards ``error`` (6,), with the null space pulled
        towards ``rest``; joints the step would push past a limit are left out of it."""
        J = self.jacobian(arm)
        free = np.ones(len(q), bool)
        step = np.zeros(len(q))
        while free.any():
            Jf = J[:, free]
            inverse = Jf.T @ np.linalg.inv(Jf @ Jf.T + damping * np.eye(6))
            # The null-space pull towards the rest pose uses the exact projector, so it
            # cannot leave a residual in the task.
            null = np.eye(int(free.sum())) - np.linalg.pinv(Jf) @ Jf
            step = np.zeros(len(q))
            step[free] = inverse @ error + null @ (0.1 * (rest - q)[free])
            blocked = free & (((q + step) < lower) | ((q + step) > upper))
            if not blocked.any():
                break
            free &= ~blocked
        largest = float(np.max(np.abs(step)))
        return step * (0.5 / largest) if largest > 0.5 else step  # rad: long steps overshoot on a curved path
