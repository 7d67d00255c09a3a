"""``BaxterCell``: a table, a D415 and Baxter (or its gripper alone) in PyBullet.

The cell owns one ``pybullet_utils.bullet_client.BulletClient`` (DIRECT with the
tiny renderer by default, the GUI when asked and a display exists), so several
cells can live in one process and nothing touches PyBullet's global connection.

Frames (all ``T_<to>_<from>``, ``service.core.transform.Transform``):

- ``world`` = Baxter's ``base`` frame (the URDF root, x forward, z up). The table
  top is the plane z = ``table_top_z``; the floating gripper lives in the same
  world, so both modes see the same scene from the same camera.
- ``camera``: the D415's optical frame, ``T_world_camera`` looking at the scene
  centre from the robot's side (``service.scenes.synthetic.default_eye``).
- ``grasp``: graspd's grasp frame (x = approach, y = closing, origin between the
  fingertips); ``gripperbase``: the URDF's gripper base link (z = approach);
  ``T_gripperbase_grasp`` in ``client.sim.assets``.

A grasp is executed as in the papers' and VGN's experiments: open, go to the
pre-grasp 5 cm back along the approach (``T_grasp_pregrasp``), approach, close
with the URDF's finger effort, lift 15 cm, carry 30 cm sideways. Success: after
the carry some object is still between the fingers, i.e. within 5 mm of a link
of each finger and touching neither the table nor the floor.

Floating-gripper mode: the gripper URDF cut out of Baxter's
(``assets.floating_gripper_urdf``) is a free body held by a fixed constraint to
the world whose pose is moved each step (``changeConstraint``), like VGN's
simulated hand: no arm, no IK. A pre-grasp pose in contact with anything is a
``collision`` failure (nothing is executed). Arm mode: the whole Baxter on a fixed
base; the arm nearer the grasp (then the other) is solved by PyBullet's IK for the
pre-grasp and the grasp; a pose IK cannot reach within 1 cm / 5 degrees is an
``unreachable`` outcome, counted separately.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import pybullet
import pybullet_data
from pybullet_utils import bullet_client
from scipy.spatial.transform import Rotation

from client.sim import assets
from client.sim.assets import ObjectSpec, T_gripperbase_grasp
from client.sim.camera import D415Camera, Frame
from client.sim.kinematics import PoseError, pose_error
from service.core.transform import Transform
from service.scenes import synthetic

GripperMode = Literal["floating", "arm"]
SceneKind = Literal["single", "pile", "packed", "stacked"]
SCENES: tuple[str, ...] = ("single", "pile", "packed", "stacked")

TIME_STEP = 1.0 / 240.0
PREGRASP_DISTANCE = 0.05  # m back along the approach
LIFT_HEIGHT = 0.15  # m
CARRY_DISTANCE = 0.30  # m sideways (the paper's criterion)
HOLD_DISTANCE = 0.005  # m: a finger link this close to an object touches it
DISTURBED_DISTANCE = 0.02  # m: an object that moved more than this was disturbed
T_grasp_pregrasp = Transform(translation=np.array([-PREGRASP_DISTANCE, 0.0, 0.0]))
T_FLIP = Transform(Rotation.from_euler("x", np.pi))  # half a turn about the approach (grasp x)

ARM_JOINTS = ("s0", "s1", "e0", "e1", "w0", "w1", "w2")
# Arms out to the sides, hands up: out of the camera's view and off the table.
HOME = {"left": (0.9, -0.9, 0.0, 1.9, 0.0, 0.6, 0.0), "right": (-0.9, -0.9, 0.0, 1.9, 0.0, 0.6, 0.0)}


@dataclass(frozen=True)
class CellConfig:
    """Cell layout, m and rad. ``objects_per_scene``: for pile / packed / stacked."""

    gripper: GripperMode = "floating"
    gui: bool = False
    table_center_xy: tuple[float, float] = (0.65, 0.0)  # inside Baxter's top-down reach (x <= 0.8 m at the table)
    table_top_z: float = -0.15
    table_size: tuple[float, float, float] = (0.6, 1.0, 0.05)
    scene_radius: float = 0.12  # objects are placed within this of the centre
    camera_distance: float = 0.65
    camera_elevation_deg: float = 55.0
    camera_azimuth_deg: float = 20.0
    depth_noise_std: float = 0.0
    objects_per_scene: int = 5
    finger_friction: float = assets.FINGER_FRICTION
    object_friction: float = assets.OBJECT_FRICTION
    cache_dir: Path = assets.DEFAULT_CACHE_DIR

    @property
    def center(self) -> np.ndarray:
        return np.array([*self.table_center_xy, self.table_top_z])

    @property
    def workspace(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) world-frame box around the table top that clients crop to (m):
        the table's extent and 35 cm above it, 3 cm below (the plane needs the table)."""
        return self.center + [-0.3, -0.35, -0.03], self.center + [0.3, 0.35, 0.35]


@dataclass
class PlacedObject:
    body: int
    spec: ObjectSpec


@dataclass
class Observation:
    """What the planner gets: world-frame points (N, 3) float32, their body ids (for
    bookkeeping only, never sent), the camera pose and the RGB frame."""

    points: np.ndarray
    body_ids: np.ndarray
    T_world_camera: Transform
    frame: Frame


@dataclass
class GraspOutcome:
    """``outcome``: success | slipped (lifted nothing or dropped it) | collision
    (pre-grasp in contact) | unreachable (IK, arm mode). A slip with nothing in
    ``closed_on`` closed on air: a miss."""

    outcome: str
    held: list[int] = field(default_factory=list)
    target: int | None = None
    sim_s: float = 0.0
    arm: str | None = None
    closed_on: list[int] = field(default_factory=list)  # objects between both fingers right after closing
    execution: ArmExecution | None = None  # arm mode, once an arm was chosen

    @property
    def success(self) -> bool:
        return self.outcome == "success"


@dataclass
class ArmExecution:
    """How the arm carried out a grasp (arm mode). ``pose_error``: the grasp frame the
    hand reached (forward kinematics of the simulated joints, right before closing)
    against the planned one, None when it never got there; ``ik_residual``: the IK
    solution's own miss at the grasp; ``limit_margin_rad``: that solution's smallest
    distance of a joint from its limit; ``arm_contacts``: bodies other than the target
    that links of the arm (shoulder to wrist, the gripper not included) touched during
    the attempt."""

    ik_residual: PoseError
    limit_margin_rad: float
    pose_error: PoseError | None = None
    arm_contacts: set[int] = field(default_factory=set)


@dataclass
class ContactWatch:
    """The bodies that some of a body's links touch, recorded every physics step while
    the watch is the cell's ``watch``."""

    body: int
    links: frozenset[int]
    touched: set[int] = field(default_factory=set)

    def record(self, p: bullet_client.BulletClient) -> None:
        self.touched.update(c[2] for c in p.getContactPoints(bodyA=self.body) if c[3] in self.links)


def _has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


class BaxterCell:
    def __init__(self, config: CellConfig = CellConfig(), objects: Sequence[ObjectSpec] | None = None) -> None:
        self.config = config
        self.objects_pool: tuple[ObjectSpec, ...] = tuple(objects) if objects is not None else assets.object_set("all")
        self.gui = bool(config.gui and _has_display())
        self.p = bullet_client.BulletClient(connection_mode=pybullet.GUI if self.gui else pybullet.DIRECT)
        self.p.setAdditionalSearchPath(pybullet_data.getDataPath())
        self.p.setGravity(0.0, 0.0, -9.81)
        self.p.setTimeStep(TIME_STEP)
        self.p.setPhysicsEngineParameter(numSolverIterations=80)
        self._shape_cache: dict[ObjectSpec, tuple[int, int, float, list[float]]] = {}
        self.placed: list[PlacedObject] = []
        self.sim_steps = 0
        self.watch: ContactWatch | None = None

        half = np.asarray(config.table_size) / 2
        center = config.center
        self.floor = self.p.loadURDF("plane.urdf", basePosition=[0.0, 0.0, -0.93])
        table_col = self.p.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half.tolist())
        table_vis = self.p.createVisualShape(
            pybullet.GEOM_BOX, halfExtents=half.tolist(), rgbaColor=[0.55, 0.45, 0.35, 1.0]
        )
        self.table = self.p.createMultiBody(
            0.0, table_col, table_vis, basePosition=[center[0], center[1], center[2] - half[2]]
        )
        self.p.changeDynamics(self.table, -1, lateralFriction=config.object_friction)

        eye = synthetic.default_eye(
            center, config.camera_distance, config.camera_elevation_deg, config.camera_azimuth_deg
        )
        self.camera = D415Camera(synthetic.camera_pose_looking_at(eye, center), noise_std=config.depth_noise_std)
        self.hand: FloatingHand | ArmHand = FloatingHand(self) if config.gripper == "floating" else ArmHand(self)

    # ------------------------------------------------------------------ bookkeeping

    def close(self) -> None:
        with contextlib.suppress(Exception):  # already gone
            self.p.disconnect()

    def __enter__(self) -> BaxterCell:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.p.stepSimulation()
            if self.watch is not None:
                self.watch.record(self.p)
        self.sim_steps += n
        if self.gui:
            time.sleep(TIME_STEP * n * 0.25)

    def object_bodies(self) -> list[int]:
        return [o.body for o in self.placed]

    def spec_of(self, body: int) -> ObjectSpec | None:
        return next((o.spec for o in self.placed if o.body == body), None)

    def positions(self) -> dict[int, np.ndarray]:
        return {o.body: np.asarray(self.p.getBasePositionAndOrientation(o.body)[0]) for o in self.placed}

    def remove(self, body: int) -> None:
        self.p.removeBody(body)
        self.placed = [o for o in self.placed if o.body != body]

    def clear(self) -> None:
        for o in list(self.placed):
            self.remove(o.body)

    def settle(self, max_s: float = 2.0, min_s: float = 0.2) -> None:
        """Step until every object is still (or ``max_s`` simulated seconds)."""
        for i in range(int(max_s / TIME_STEP / 10)):
            self.step(10)
            if i * 10 * TIME_STEP < min_s:
                continue
            speeds = [np.linalg.norm(self.p.getBaseVelocity(b)[0]) for b in self.object_bodies()]
            if not speeds or max(speeds) < 2e-3:
                return

    def on_table(self, body: int) -> bool:
        """Centre of mass above the table top (not fallen off) and within its outline.
        (PyBullet's AABBs of rotated hulls are loose by centimetres: not used here.)"""
        (x, y, z), _ = self.p.getBasePositionAndOrientation(body)
        half = np.asarray(self.config.table_size[:2]) / 2
        cx, cy = self.config.table_center_xy
        return z > self.config.table_top_z and abs(x - cx) < half[0] and abs(y - cy) < half[1]

    def remove_fallen(self) -> list[int]:
        fallen = [b for b in self.object_bodies() if not self.on_table(b)]
        for body in fallen:
            self.remove(body)
        return fallen

    # ------------------------------------------------------------------ objects

    def _shapes(self, spec: ObjectSpec) -> tuple[int, int, float, list[float]]:
        """(collision shape, visual shape, mass, centre of mass in the body frame) for
        mesh and procedural specs, made once per spec."""
        if spec in self._shape_cache:
            return self._shape_cache[spec]
        color = list(spec.color)
        com = [0.0, 0.0, 0.0]
        if spec.kind == "mesh":
            if spec.path is None:
                raise ValueError(f"{spec.name}: a mesh object needs a path")
            visual, collision, volume, centre = assets.convex_decomposition(spec.path, self.config.cache_dir)
            scale = [spec.scale] * 3
            com = (centre * spec.scale).tolist()
            col = self.p.createCollisionShape(pybullet.GEOM_MESH, fileName=str(collision), meshScale=scale)
            vis = self.p.createVisualShape(pybullet.GEOM_MESH, fileName=str(visual), meshScale=scale, rgbaColor=color)
            mass = assets.mass_for(volume * spec.scale**3)
        elif spec.kind == "box":
            half = [d / 2 for d in spec.dims]
            col = self.p.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half)
            vis = self.p.createVisualShape(pybullet.GEOM_BOX, halfExtents=half, rgbaColor=color)
            mass = assets.mass_for(assets.shape_volume(spec))
        elif spec.kind == "cylinder":
            radius, height = spec.dims
            col = self.p.createCollisionShape(pybullet.GEOM_CYLINDER, radius=radius, height=height)
            vis = self.p.createVisualShape(pybullet.GEOM_CYLINDER, radius=radius, length=height, rgbaColor=color)
            mass = assets.mass_for(assets.shape_volume(spec))
        elif spec.kind == "pyramid":
            vertices, indices = assets.pyramid_mesh(*spec.dims)
            centroid_z = spec.dims[1] / 4  # the body frame at the centroid; shapes offset to match
            shifted = [[x, y, z - centroid_z] for x, y, z in vertices]
            col = self.p.createCollisionShape(pybullet.GEOM_MESH, vertices=shifted)
            vis = self.p.createVisualShape(pybullet.GEOM_MESH, vertices=shifted, indices=indices, rgbaColor=color)
            mass = assets.mass_for(assets.shape_volume(spec))
        else:
            raise ValueError(f"no shapes for kind {spec.kind!r}")
        self._shape_cache[spec] = (col, vis, mass, com)
        return col, vis, mass, com

    def spawn(
        self,
        spec: ObjectSpec,
        position: Sequence[float] | np.ndarray,
        orientation_xyzw: Sequence[float] | np.ndarray,
        *,
        bottom_z: float | None = None,
    ) -> int:
        """Create ``spec`` at a pose; with ``bottom_z`` the body is shifted up or down
        so that its lowest point is there (m, world z)."""
        if spec.kind == "urdf":
            body = self.p.loadURDF(
                spec.path, basePosition=list(position), baseOrientation=list(orientation_xyzw), globalScaling=spec.scale
            )
        else:
            col, vis, mass, com = self._shapes(spec)
            body = self.p.createMultiBody(
                mass,
                col,
                vis,
                basePosition=list(position),
                baseOrientation=list(orientation_xyzw),
                baseInertialFramePosition=com,
            )
        self.p.changeDynamics(
            body, -1, lateralFriction=self.config.object_friction, rollingFriction=1e-4, spinningFriction=1e-3
        )
        if bottom_z is not None:
            lower, _ = self.p.getAABB(body)
            current, orientation = self.p.getBasePositionAndOrientation(body)  # the centre of mass
            shifted = np.asarray(current, float) + [0.0, 0.0, bottom_z - lower[2]]
            self.p.resetBasePositionAndOrientation(body, shifted.tolist(), orientation)
        self.placed.append(PlacedObject(body, spec))
        return body

    def _aabb_free(self, body: int, margin: float = 0.004) -> bool:
        lower, upper = (np.asarray(v) for v in self.p.getAABB(body))
        for other in self.object_bodies():
            if other == body:
                continue
            lo, hi = (np.asarray(v) for v in self.p.getAABB(other))
            if np.all(lower[:2] - margin < hi[:2]) and np.all(lo[:2] < upper[:2] + margin):
                return False
        return True

    # ------------------------------------------------------------------ scenes

    def reset_scene(
        self,
        kind: SceneKind,
        rng: np.random.Generator,
        pool: Sequence[ObjectSpec] | None = None,
        *,
        index: int | None = None,
    ) -> list[PlacedObject]:
        """Clear the table and build a scene; reproducible for a given ``rng`` state.
        ``index``: for ``single``, take object ``index % len(pool)`` (every object in
        turn, as the papers' single-object trials do) instead of a random one."""
        self.clear()
        self.hand.park()
        pool = tuple(pool) if pool is not None else self.objects_pool
        n = self.config.objects_per_scene
        if kind == "single":
            self._single(pool, rng, index)
        elif kind == "pile":
            self._pile(pool, rng, n)
        elif kind == "packed":
            self._packed(pool, rng, n)
        elif kind == "stacked":
            self._stacked(rng, n)
        else:
            raise ValueError(f"scene must be one of {SCENES}, got {kind!r}")
        self.settle(max_s=3.0)
        self.remove_fallen()
        return list(self.placed)

    def _xy(self, rng: np.random.Generator, radius: float) -> np.ndarray:
        r, a = radius * np.sqrt(rng.uniform()), rng.uniform(0, 2 * np.pi)
        return np.asarray(self.config.table_center_xy) + r * np.array([np.cos(a), np.sin(a)])

    def _single(self, pool: Sequence[ObjectSpec], rng: np.random.Generator, index: int | None = None) -> None:
        spec = pool[index % len(pool)] if index is not None else pool[int(rng.integers(len(pool)))]
        quat = Rotation.random(random_state=rng).as_quat()
        self.spawn(
            spec, [*self._xy(rng, self.config.scene_radius * 0.7), 0.2], quat, bottom_z=self.config.table_top_z + 0.03
        )

    def _pile(self, pool: Sequence[ObjectSpec], rng: np.random.Generator, n: int) -> None:
        top = self.config.table_top_z
        for i in range(n):
            spec = pool[int(rng.integers(len(pool)))]
            xy = np.asarray(self.config.table_center_xy) + np.clip(rng.normal(0.0, 0.035, 2), -0.07, 0.07)
            self.spawn(spec, [*xy, 0.3], Rotation.random(random_state=rng).as_quat(), bottom_z=top + 0.05 + 0.04 * i)
            self.step(int(0.25 / TIME_STEP))

    def _packed(self, pool: Sequence[ObjectSpec], rng: np.random.Generator, n: int) -> None:
        top, tries = self.config.table_top_z, 0
        while len(self.placed) < n and tries < 20 * n:
            tries += 1
            spec = pool[int(rng.integers(len(pool)))]
            quat = Rotation.from_euler("z", rng.uniform(0, 2 * np.pi)).as_quat()
            xy = np.asarray(self.config.table_center_xy) + rng.uniform(-0.09, 0.09, 2)
            body = self.spawn(spec, [*xy, 0.3], quat, bottom_z=top + 0.002)
            if not self._aabb_free(body):
                self.remove(body)

    def _stacked(self, rng: np.random.Generator, n: int) -> None:
        """Base boxes on the table, smaller boxes / cylinders / pyramids on top, and
        a long box or cylinder leaning against a base box; procedural sizes."""
        top = self.config.table_top_z
        n_base = 2 if n <= 5 else 3
        bases: list[tuple[int, np.ndarray, float, float]] = []  # body, xy, height, yaw
        for i in range(n_base):
            dims = (rng.uniform(0.035, 0.05), rng.uniform(0.05, 0.08), rng.uniform(0.06, 0.09))
            spec = ObjectSpec(
                f"procedural/stack_base_{i}",
                "box",
                dims=tuple(float(d) for d in dims),
                color=(*rng.uniform(0.2, 0.9, 3), 1.0),
            )
            yaw = float(rng.uniform(-0.4, 0.4))
            angle = 2 * np.pi * i / n_base + rng.uniform(-0.3, 0.3)
            xy = np.asarray(self.config.table_center_xy) + 0.07 * np.array([np.cos(angle), np.sin(angle)])
            body = self.spawn(spec, [*xy, 0.3], Rotation.from_euler("z", yaw).as_quat(), bottom_z=top + 0.001)
            bases.append((body, xy, dims[2], yaw))
        remaining = n - n_base
        if remaining > 0:  # the leaning one, against the first base box's +x face
            body0, xy0, h0, yaw0 = bases[0]
            length, tilt = float(rng.uniform(0.08, 0.1)), float(rng.uniform(0.35, 0.55))
            if rng.uniform() < 0.5:
                spec = ObjectSpec(
                    "procedural/lean_box", "box", dims=(0.03, 0.035, length), color=(*rng.uniform(0.2, 0.9, 3), 1.0)
                )
                half_x = 0.015
            else:
                spec = ObjectSpec(
                    "procedural/lean_cylinder", "cylinder", dims=(0.016, length), color=(*rng.uniform(0.2, 0.9, 3), 1.0)
                )
                half_x = 0.016
            face_dist = self.p.getAABB(body0)[1][0] - xy0[0]
            # Centre so that its upper end rests on the face; tilted about y towards the box (-x).
            centre_x = xy0[0] + face_dist + half_x / np.cos(tilt) + length / 2 * np.sin(tilt) + 0.004
            quat = Rotation.from_euler("y", -tilt).as_quat()
            self.spawn(spec, [centre_x, xy0[1], 0.3], quat, bottom_z=top + 0.001)
            remaining -= 1
        k = 0
        while remaining > 0:  # on top of the bases, in turn
            body, xy, height, yaw = bases[k % n_base]
            kind = ("box", "cylinder", "pyramid")[int(rng.integers(3))]
            color = (*rng.uniform(0.2, 0.9, 3), 1.0)
            if kind == "box":
                spec = ObjectSpec(
                    f"procedural/stack_top_{k}",
                    "box",
                    dims=(
                        float(rng.uniform(0.03, 0.045)),
                        float(rng.uniform(0.03, 0.05)),
                        float(rng.uniform(0.025, 0.045)),
                    ),
                    color=color,
                )
            elif kind == "cylinder":
                spec = ObjectSpec(
                    f"procedural/stack_top_{k}",
                    "cylinder",
                    dims=(float(rng.uniform(0.015, 0.022)), float(rng.uniform(0.03, 0.05))),
                    color=color,
                )
            else:
                spec = ObjectSpec(
                    f"procedural/stack_top_{k}",
                    "pyramid",
                    dims=(float(rng.uniform(0.035, 0.045)), float(rng.uniform(0.03, 0.05))),
                    color=color,
                )
            support_top = self.p.getAABB(body)[1][2]
            self.spawn(
                spec,
                [*(xy + rng.uniform(-0.005, 0.005, 2)), 0.4],
                Rotation.from_euler("z", yaw + rng.uniform(-0.3, 0.3)).as_quat(),
                bottom_z=support_top + 0.002,
            )
            remaining -= 1
            k += 1

    # ------------------------------------------------------------------ perception

    def observe(self, rng: np.random.Generator) -> Observation:
        self.hand.park()
        frame = self.camera.capture(self.p, rng)
        points, body_ids = frame.point_cloud(exclude_bodies=self.hand.bodies())
        return Observation(
            points=points, body_ids=body_ids, T_world_camera=Transform.from_matrix(frame.T_world_camera), frame=frame
        )

    # ------------------------------------------------------------------ grasping

    def held_bodies(self) -> list[int]:
        """Objects within HOLD_DISTANCE of both fingers and touching neither table nor floor."""
        return [
            obj
            for obj in self.object_bodies()
            if self.fingers_touch(obj)
            and not (self.p.getContactPoints(obj, self.table) or self.p.getContactPoints(obj, self.floor))
        ]

    def fingers_touch(self, obj: int) -> bool:
        """Both fingers within HOLD_DISTANCE of ``obj`` (it is between the jaws)."""
        body, left_links, right_links = self.hand.finger_links()
        return all(
            any(self.p.getClosestPoints(body, obj, HOLD_DISTANCE, linkIndexA=link) for link in links)
            for links in (left_links, right_links)
        )

    def attempt(self, T_world_grasp: Transform, target: int | None = None) -> GraspOutcome:
        """Pre-grasp, approach, close, lift, carry, and judge; the scene is left as it
        is then (the hand closed, what it holds still held): ``execute`` clears up,
        trial labelling (``models.pointnet_grasp.trials``) restores a saved state instead."""
        start_steps = self.sim_steps
        to_base = T_gripperbase_grasp.inverse()
        arm = None
        execution = None
        if isinstance(self.hand, ArmHand):
            # The jaws are symmetric: the grasp turned half a turn about its approach is the same grasp.
            for T_candidate in (T_world_grasp, T_world_grasp * T_FLIP):
                arm = self.hand.choose_arm((T_candidate * T_grasp_pregrasp) * to_base, T_candidate * to_base)
                if arm is not None:
                    T_world_grasp = T_candidate
                    break
            else:
                return GraspOutcome("unreachable", target=target)
            execution = self.hand.execution(T_world_grasp * to_base)
            self.watch = ContactWatch(self.hand.body, self.hand.arm_links())
        try:
            T_world_pregrasp = T_world_grasp * T_grasp_pregrasp
            self.hand.open()
            if not self.hand.go_to(T_world_pregrasp * to_base):
                outcome = "unreachable" if arm is not None else "collision"
                return GraspOutcome(
                    outcome,
                    target=target,
                    sim_s=(self.sim_steps - start_steps) * TIME_STEP,
                    arm=arm,
                    execution=execution,
                )
            self.hand.move_linear(T_world_grasp * to_base, speed=0.05)
            if execution is not None and isinstance(self.hand, ArmHand):
                execution.pose_error = pose_error(self.hand.reached() * T_gripperbase_grasp, T_world_grasp)
            self.hand.close()
            return self._lift_and_judge(T_world_grasp, target, arm, start_steps, execution)
        finally:
            if self.watch is not None and execution is not None:
                execution.arm_contacts = self.watch.touched - {target, self.table, self.floor}
            self.watch = None

    def _lift_and_judge(
        self,
        T_world_grasp: Transform,
        target: int | None,
        arm: str | None,
        start_steps: int,
        execution: ArmExecution | None,
    ) -> GraspOutcome:
        """Lift and carry what the closed hand holds, and judge."""
        to_base = T_gripperbase_grasp.inverse()
        closed_on = [b for b in self.object_bodies() if self.fingers_touch(b)]
        T_world_lifted = Transform(translation=np.array([0.0, 0.0, LIFT_HEIGHT])) * T_world_grasp
        self.hand.move_linear(T_world_lifted * to_base, speed=0.15)
        side = 1.0 if self.hand.carry_sign(T_world_grasp) > 0 else -1.0
        T_world_carried = Transform(translation=np.array([0.0, side * CARRY_DISTANCE, 0.0])) * T_world_lifted
        self.hand.move_linear(T_world_carried * to_base, speed=0.2)
        self.step(int(0.25 / TIME_STEP))
        held = self.held_bodies()
        return GraspOutcome(
            "success" if held else "slipped",
            held=held,
            target=target,
            sim_s=(self.sim_steps - start_steps) * TIME_STEP,
            arm=arm,
            closed_on=closed_on,
            execution=execution,
        )

    def execute(self, T_world_grasp: Transform, target: int | None = None) -> GraspOutcome:
        """``attempt``, then open, drop the held objects out of the scene and let the
        rest settle. Does not remove fallen objects."""
        start_steps = self.sim_steps
        outcome = self.attempt(T_world_grasp, target)
        if outcome.outcome in ("collision", "unreachable"):
            return outcome
        for body in outcome.held:
            self.remove(body)
        self.hand.open()
        self.hand.park()
        self.settle(max_s=1.0, min_s=0.1)
        outcome.sim_s = (self.sim_steps - start_steps) * TIME_STEP
        return outcome


class FloatingHand:
    """The Baxter gripper alone, moved by a fixed constraint (see the module docstring)."""

    PARK = Transform(translation=np.array([0.0, 0.0, 1.5]))

    def __init__(self, cell: BaxterCell) -> None:
        self.cell = cell
        p = cell.p
        self.body = p.loadURDF(
            str(assets.floating_gripper_urdf(cell.config.cache_dir)), basePosition=self.PARK.translation.tolist()
        )
        joints = {p.getJointInfo(self.body, j)[1].decode(): j for j in range(p.getNumJoints(self.body))}
        links = {p.getJointInfo(self.body, j)[12].decode(): j for j in range(p.getNumJoints(self.body))}
        self.left_joint, self.right_joint = joints["l_gripper_l_finger_joint"], joints["l_gripper_r_finger_joint"]
        self.left_links = (links["l_gripper_l_finger"], links["l_gripper_l_finger_tip"])
        self.right_links = (links["l_gripper_r_finger"], links["l_gripper_r_finger_tip"])
        for link in (-1, *self.left_links, *self.right_links):
            p.changeDynamics(self.body, link, lateralFriction=cell.config.finger_friction, spinningFriction=1e-3)
        self.constraint = p.createConstraint(
            self.body, -1, -1, -1, pybullet.JOINT_FIXED, [0, 0, 0], [0, 0, 0], self.PARK.translation.tolist()
        )
        self.pose = self.PARK

    def bodies(self) -> tuple[int, ...]:
        return (self.body,)

    def finger_links(self) -> tuple[int, tuple[int, ...], tuple[int, ...]]:
        return self.body, self.left_links, self.right_links

    def _hold(self, T_world_gripperbase: Transform, max_force: float = 300.0) -> None:
        self.cell.p.changeConstraint(
            self.constraint,
            T_world_gripperbase.translation.tolist(),
            T_world_gripperbase.quat_xyzw().tolist(),
            maxForce=max_force,
        )
        self.pose = T_world_gripperbase

    def _fingers(self, q: float, *, reset: bool = False) -> None:
        p = self.cell.p
        for joint, sign in ((self.left_joint, 1.0), (self.right_joint, -1.0)):
            if reset:
                p.resetJointState(self.body, joint, sign * q)
            p.setJointMotorControl2(
                self.body,
                joint,
                pybullet.POSITION_CONTROL,
                targetPosition=sign * q,
                force=assets.FINGER_EFFORT,
                maxVelocity=0.1,
            )

    def park(self) -> None:
        self.teleport(self.PARK)

    def teleport(self, T_world_gripperbase: Transform) -> None:
        self.cell.p.resetBasePositionAndOrientation(
            self.body, T_world_gripperbase.translation.tolist(), T_world_gripperbase.quat_xyzw().tolist()
        )
        self.cell.p.resetBaseVelocity(self.body, [0, 0, 0], [0, 0, 0])
        self._hold(T_world_gripperbase)

    def open(self) -> None:
        self._fingers(assets.FINGER_TRAVEL, reset=self.pose is self.PARK)
        if self.pose is not self.PARK:
            self.cell.step(int(0.3 / TIME_STEP))

    def go_to(self, T_world_gripperbase: Transform) -> bool:
        """Teleport to the pre-grasp; False (and park) when it is in contact with anything."""
        self.teleport(T_world_gripperbase)
        self._fingers(assets.FINGER_TRAVEL, reset=True)
        self.cell.p.performCollisionDetection()
        if self.cell.p.getContactPoints(bodyA=self.body):
            self.park()
            return False
        return True

    def move_linear(self, T_world_target: Transform, speed: float) -> None:
        start = self.pose
        distance = float(np.linalg.norm(T_world_target.translation - start.translation))
        n = max(1, int(distance / speed / TIME_STEP))
        for i in range(1, n + 1):
            t = i / n
            self._hold(Transform(T_world_target.rotation, (1 - t) * start.translation + t * T_world_target.translation))
            self.cell.step()
        self.cell.step(int(0.1 / TIME_STEP))

    def close(self) -> None:
        self._fingers(0.0)
        self.cell.step(int(0.5 / TIME_STEP))

    def carry_sign(self, T_world_grasp: Transform) -> float:
        """Carry towards the table centre line (and past it)."""
        return -np.sign(T_world_grasp.translation[1] - self.cell.config.table_center_xy[1]) or 1.0


class ArmHand:
    """Baxter's arms on a fixed base; IK by PyBullet (damped least squares)."""

    POS_TOL, ANGLE_TOL = 0.01, np.deg2rad(5.0)

    def __init__(self, cell: BaxterCell) -> None:
        self.cell = cell
        p = cell.p
        self.body = p.loadURDF(str(assets.baxter_urdf(cell.config.cache_dir)), useFixedBase=True)
        info = [p.getJointInfo(self.body, j) for j in range(p.getNumJoints(self.body))]
        self.joint_index = {i[1].decode(): i[0] for i in info}
        self.link_index = {i[12].decode(): i[0] for i in info}
        self.movable = [i[0] for i in info if i[2] != pybullet.JOINT_FIXED]
        self.lower = [info[j][8] for j in self.movable]
        self.upper = [info[j][9] for j in self.movable]
        self.arm: str = "left"
        for prefix in ("l", "r"):
            for link in (
                f"{prefix}_gripper_l_finger",
                f"{prefix}_gripper_l_finger_tip",
                f"{prefix}_gripper_r_finger",
                f"{prefix}_gripper_r_finger_tip",
            ):
                p.changeDynamics(self.body, self.link_index[link], lateralFriction=cell.config.finger_friction)
        self.park()

    def bodies(self) -> tuple[int, ...]:
        return (self.body,)

    def _prefix(self, arm: str | None = None) -> str:
        return "l" if (arm or self.arm) == "left" else "r"

    def arm_joints(self, arm: str | None = None) -> list[int]:
        arm = arm or self.arm
        return [self.joint_index[f"{arm}_{j}"] for j in ARM_JOINTS]

    def ee_link(self, arm: str | None = None) -> int:
        return self.link_index[f"{arm or self.arm}_gripper_base_link"]

    def finger_links(self) -> tuple[int, tuple[int, ...], tuple[int, ...]]:
        x = self._prefix()
        li = self.link_index
        return (
            self.body,
            (li[f"{x}_gripper_l_finger"], li[f"{x}_gripper_l_finger_tip"]),
            (li[f"{x}_gripper_r_finger"], li[f"{x}_gripper_r_finger_tip"]),
        )

    def park(self) -> None:
        p = self.cell.p
        for arm, q in HOME.items():
            for joint, value in zip(self.arm_joints(arm), q):
                p.resetJointState(self.body, joint, value)
                p.setJointMotorControl2(self.body, joint, pybullet.POSITION_CONTROL, targetPosition=value, force=200.0)

    def _ik(self, T_world_gripperbase: Transform, arm: str) -> np.ndarray | None:
        """Joint values of ``arm`` reaching the pose within tolerance, or None."""
        return self._ik_with_residual(T_world_gripperbase, arm)[0]

    def _ik_with_residual(self, T_world_gripperbase: Transform, arm: str) -> tuple[np.ndarray | None, PoseError]:
        """``_ik``'s solution and the pose error of the last seed it tried (the one it took,
        when it found one)."""
        p = self.cell.p
        joints = self.arm_joints(arm)
        saved = [p.getJointState(self.body, j)[0] for j in joints]
        rest = [p.getJointState(self.body, j)[0] for j in self.movable]
        solution = None
        mirror = 1.0 if arm == "left" else -1.0
        seeds = (
            saved,
            HOME[arm],
            (0.0, -0.5, 0.0, 1.2, 0.0, 0.9, 0.0),
            (mirror * 0.5, -0.6, 0.0, 1.4, 0.0, 0.8, 2.5),
            (mirror * 0.5, -0.6, 0.0, 1.4, 0.0, 0.8, -2.5),
        )
        joint_ranges = [hi - lo for lo, hi in zip(self.lower, self.upper)]
        residual = PoseError(np.inf, np.inf)
        for seed in seeds:
            for joint, value in zip(joints, seed):
                p.resetJointState(self.body, joint, value)
            q = p.calculateInverseKinematics(
                self.body,
                self.ee_link(arm),
                T_world_gripperbase.translation.tolist(),
                T_world_gripperbase.quat_xyzw().tolist(),
                lowerLimits=self.lower,
                upperLimits=self.upper,
                jointRanges=joint_ranges,
                restPoses=rest,
                maxNumIterations=200,
                residualThreshold=1e-5,
            )
            q_arm = np.array([q[self.movable.index(j)] for j in joints])
            for joint, value in zip(joints, q_arm):
                p.resetJointState(self.body, joint, value)
            residual = pose_error(self.reached(arm), T_world_gripperbase)
            if residual.position_m < self.POS_TOL and residual.angle_rad < self.ANGLE_TOL:
                solution = q_arm
                break
        for joint, value in zip(joints, saved):
            p.resetJointState(self.body, joint, value)
        return solution, residual

    def reached(self, arm: str | None = None) -> Transform:
        """T_world_gripperbase of ``arm`` (default: the chosen one) at its joints now."""
        state = self.cell.p.getLinkState(self.body, self.ee_link(arm), computeForwardKinematics=True)
        return Transform.from_quat_xyzw(state[5], state[4])

    def arm_links(self, arm: str | None = None) -> frozenset[int]:
        """The links of ``arm`` from the shoulder to the wrist: those below its mount,
        less the gripper's."""
        arm = arm or self.arm
        p = self.cell.p
        parent = {j: p.getJointInfo(self.body, j)[16] for j in range(p.getNumJoints(self.body))}

        def below(link: int, ancestor: int) -> bool:
            while link != -1:
                if link == ancestor:
                    return True
                link = parent[link]
            return False

        mount, gripper = self.link_index[f"{arm}_arm_mount"], self.ee_link(arm)
        return frozenset(j for j in parent if j != mount and below(j, mount) and not below(j, gripper))

    def execution(self, T_world_gripperbase: Transform) -> ArmExecution:
        """The chosen arm's IK solution at the grasp, as an ``ArmExecution`` to fill in."""
        q, residual = self._ik_with_residual(T_world_gripperbase, self.arm)
        lower = np.array([self.lower[self.movable.index(j)] for j in self.arm_joints()])
        upper = np.array([self.upper[self.movable.index(j)] for j in self.arm_joints()])
        margin = float(np.min(np.minimum(q - lower, upper - q))) if q is not None else float("nan")
        return ArmExecution(residual, margin)

    def choose_arm(self, *poses: Transform) -> str | None:
        """The arm on the grasp's side first; None when neither reaches every pose."""
        y = poses[-1].translation[1]
        for arm in ("left", "right") if y >= 0 else ("right", "left"):
            if all(self._ik(T, arm) is not None for T in poses):
                self.arm = arm
                return arm
        return None

    def _fingers(self, q: float) -> None:
        x = self._prefix()
        for joint, sign in ((f"{x}_gripper_l_finger_joint", 1.0), (f"{x}_gripper_r_finger_joint", -1.0)):
            self.cell.p.setJointMotorControl2(
                self.body,
                self.joint_index[joint],
                pybullet.POSITION_CONTROL,
                targetPosition=sign * q,
                force=assets.FINGER_EFFORT,
                maxVelocity=0.1,
            )

    def open(self) -> None:
        self._fingers(assets.FINGER_TRAVEL)
        self.cell.step(int(0.2 / TIME_STEP))

    def close(self) -> None:
        self._fingers(0.0)
        self.cell.step(int(0.5 / TIME_STEP))

    def _drive(self, q_arm: np.ndarray, max_s: float = 1.5, tol: float = 0.01) -> None:
        p = self.cell.p
        joints = self.arm_joints()
        p.setJointMotorControlArray(
            self.body, joints, pybullet.POSITION_CONTROL, targetPositions=list(q_arm), forces=[150.0] * len(joints)
        )
        for _ in range(int(max_s / TIME_STEP / 4)):
            self.cell.step(4)
            current = np.array([s[0] for s in p.getJointStates(self.body, joints)])
            if np.max(np.abs(current - q_arm)) < tol:
                return

    def go_to(self, T_world_gripperbase: Transform) -> bool:
        q = self._ik(T_world_gripperbase, self.arm)
        if q is None:
            return False
        # Through a raised waypoint above the pre-grasp, so the hand comes down onto the scene.
        above = Transform(T_world_gripperbase.rotation, T_world_gripperbase.translation + [0.0, 0.0, 0.15])
        q_above = self._ik(above, self.arm)
        if q_above is not None:
            self._drive(q_above, max_s=3.0, tol=0.03)
        self._drive(q, max_s=2.0)
        return True

    def _ik_from_current(self, T_world_gripperbase: Transform) -> np.ndarray:
        """IK seeded with the arm's current joints, without touching the simulated state
        (for waypoints while moving; the reach check is ``_ik``)."""
        p = self.cell.p
        joints = self.arm_joints()
        current = [p.getJointState(self.body, j)[0] for j in self.movable]
        q = p.calculateInverseKinematics(
            self.body,
            self.ee_link(),
            T_world_gripperbase.translation.tolist(),
            T_world_gripperbase.quat_xyzw().tolist(),
            lowerLimits=self.lower,
            upperLimits=self.upper,
            jointRanges=[hi - lo for lo, hi in zip(self.lower, self.upper)],
            restPoses=current,
            currentPositions=current,
            maxNumIterations=100,
            residualThreshold=1e-5,
        )
        return np.array([q[self.movable.index(j)] for j in joints])

    def move_linear(self, T_world_target: Transform, speed: float) -> None:
        """Straight line of the hand in 1 cm waypoints, each driven at about ``speed`` m/s."""
        p = self.cell.p
        state = p.getLinkState(self.body, self.ee_link(), computeForwardKinematics=True)
        start = np.asarray(state[4])
        distance = float(np.linalg.norm(T_world_target.translation - start))
        n = max(1, int(distance / 0.01))
        for i in range(1, n + 1):
            t = i / n
            waypoint = Transform(T_world_target.rotation, (1 - t) * start + t * T_world_target.translation)
            self._drive(self._ik_from_current(waypoint), max_s=max(distance / n / speed, 0.05), tol=0.003)
        self.cell.step(int(0.1 / TIME_STEP))

    def carry_sign(self, T_world_grasp: Transform) -> float:
        """Carry towards the arm's own side (its workspace)."""
        return 1.0 if self.arm == "left" else -1.0
