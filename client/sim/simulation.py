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
base. Motions are planned on a kinematic copy of the robot (``client.sim.kinematics``:
IK iterated to convergence from the current joints and a few fixed seeds): for each jaw
orientation (as planned, then turned half a turn about the approach) and each arm (the
one on the grasp's side first), the pre-grasp, the approach's 1 cm waypoints and a
waypoint 15 cm above the pre-grasp must be reached within ``ArmHand.REACH_TOL``, the
joint-space path there must keep clear of every object and the table, and the arm
(shoulder to wrist) must not touch another object on the approach. The motion is then
executed under joint position control, each segment held until the joints are still;
right before closing, the grasp frame reached is checked against the plan, and an
attempt further off than ``ArmHand.EXECUTE_TOL`` backs off (``off_pose``). A grasp
with no such motion is ``unreachable`` (``plan_reach`` says why per orientation and arm).
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pybullet
import pybullet_data
from pybullet_utils import bullet_client
from scipy.spatial.transform import Rotation

from client.sim import assets, gui
from client.sim.assets import ObjectKind, ObjectSpec, T_gripperbase_grasp
from client.sim.camera import D415Camera, Frame
from client.sim.kinematics import ARM_JOINTS, ARMS, Arm, ArmKinematics, IKSolution, PoseError, pose_error
from service.core.transform import Transform
from service.pipeline.jaw_check import APPROACH_DISTANCE
from service.scenes import synthetic

GripperMode = Literal["floating", "arm"]
SceneKind = Literal["single", "pile", "packed", "stacked", "on_base"]
SCENES: tuple[str, ...] = ("single", "pile", "packed", "stacked", "on_base")

TIME_STEP = 1.0 / 240.0
# m back along the approach: where the service's collision check sweeps the hand in from
PREGRASP_DISTANCE = APPROACH_DISTANCE
LIFT_HEIGHT = 0.15  # m
CARRY_DISTANCE = 0.30  # m sideways (the paper's criterion)
HOLD_DISTANCE = 0.005  # m: a finger link this close to an object touches it
DISTURBED_DISTANCE = 0.02  # m: an object that moved more than this was disturbed
STILL_SPEED = 2e-3  # m/s: an object slower than this (and spinning slower than STILL_SPIN) is still
STILL_SPIN = 0.1  # rad/s: a 4 cm ball rolling at 2 mm/s
STEADY_S = 0.5  # s the scene gets to come to rest after rolling objects were stopped
T_grasp_pregrasp = Transform(translation=np.array([-PREGRASP_DISTANCE, 0.0, 0.0]))
T_FLIP = Transform(Rotation.from_euler("x", np.pi))  # half a turn about the approach (grasp x)

# Arms out to the sides, hands up: out of the camera's view and off the table.
# The reach limit the simulated Baxter asks graspd for (options.sampling, base frame), from
# `python -m client.sim.reach_map` (client/sim/README.md, "Reach limit"): approaches tilted
# towards +x (the hand coming from the robot's side) are reachable at every tilt measured,
# those pointing back at the robot fall to 40% at 30 degrees; the cone about an axis tilted
# 30 degrees towards +x, 45 degrees wide, keeps straight down and the directions the arms
# reach. Straight down is reachable over the table up to x = 0.85 m and nowhere at 0.95 m,
# hence the box (the table is x 0.35-0.95, y -0.5-0.5, top at z = -0.15).
BAXTER_REACH: dict[str, Any] = {
    "approach_axis": [0.5, 0.0, -0.8660254],
    "max_approach_angle_deg": 45.0,
    "reachable_box": {"lower": [0.3, -0.5, -0.18], "upper": [0.82, 0.5, 0.2]},
}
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
    color_noise_std: float = 0.0  # per RGB channel, [0, 1] units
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
    bookkeeping only, never sent), the camera pose and the RGB frame, and the points'
    (N, 3) uint8 colours."""

    points: np.ndarray
    body_ids: np.ndarray
    T_world_camera: Transform
    frame: Frame
    rgb: np.ndarray | None = None


@dataclass
class GraspOutcome:
    """``outcome``: success | slipped (lifted nothing or dropped it) | collision
    (pre-grasp in contact) | unreachable (arm mode: no arm has a motion to it that
    IK reaches and that clears the scene) | off_pose (arm mode: the hand got to the
    grasp further than ``ArmHand.EXECUTE_TOL`` from it and backed off without closing).
    A slip with nothing in ``closed_on`` closed on air: a miss."""

    outcome: str
    held: list[int] = field(default_factory=list)
    target: int | None = None
    sim_s: float = 0.0
    arm: str | None = None
    closed_on: list[int] = field(default_factory=list)  # objects between both fingers right after closing
    # how far the target's centre of mass moved from the start of the attempt (as observed) to the closing, m
    target_moved_m: float | None = None
    execution: ArmExecution | None = None  # arm mode, once an arm was chosen
    # every object's position when the fingers began to close (or the approach ended), for
    # telling what the approach moved from what the grasp moved (client.sim.falls)
    positions_at_close: dict[int, np.ndarray] | None = None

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


def _moved(positions: Mapping[int, np.ndarray], body: int | None, start: np.ndarray | None) -> float | None:
    """How far ``body`` is in ``positions`` from ``start``, m (None: no body or no start)."""
    now = positions.get(body) if body is not None else None
    return float(np.linalg.norm(now - start)) if now is not None and start is not None else None


def _has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def stack_base_spec(rng: np.random.Generator, index: int) -> ObjectSpec:
    """A stacked scene's base box ``procedural/stack_base_{index}``: 3.5-5 x 5-8 cm, 6-9 cm tall."""
    dims = (rng.uniform(0.035, 0.05), rng.uniform(0.05, 0.08), rng.uniform(0.06, 0.09))
    return ObjectSpec(
        f"procedural/stack_base_{index}",
        "box",
        dims=tuple(float(d) for d in dims),
        color=(*rng.uniform(0.2, 0.9, 3), 1.0),
    )


STACK_TOP_KINDS: tuple[ObjectKind, ...] = ("box", "cylinder", "pyramid")


def stack_top_spec(rng: np.random.Generator, index: int) -> ObjectSpec:
    """What a stacked scene puts on a base, ``procedural/stack_top_{index}``: a box 2.5-4.5 cm
    tall, a cylinder or a square pyramid, each about as wide as a base's short side."""
    kind = STACK_TOP_KINDS[int(rng.integers(3))]
    color = (*rng.uniform(0.2, 0.9, 3), 1.0)
    ranges = {
        "box": ((0.03, 0.045), (0.03, 0.05), (0.025, 0.045)),  # x, y, height
        "cylinder": ((0.015, 0.022), (0.03, 0.05)),  # radius, height
        "pyramid": ((0.035, 0.045), (0.03, 0.05)),  # base side, height
    }[kind]
    dims = tuple(float(rng.uniform(low, high)) for low, high in ranges)
    return ObjectSpec(f"procedural/stack_top_{index}", kind, dims=dims, color=color)


class BaxterCell:
    def __init__(self, config: CellConfig = CellConfig(), objects: Sequence[ObjectSpec] | None = None) -> None:
        self.config = config
        self.objects_pool: tuple[ObjectSpec, ...] = tuple(objects) if objects is not None else assets.object_set("all")
        self.gui = bool(config.gui and _has_display())
        self.p = bullet_client.BulletClient(connection_mode=pybullet.GUI if self.gui else pybullet.DIRECT)
        if self.gui:
            gui.hide_panels(self.p)
        self.p.setAdditionalSearchPath(pybullet_data.getDataPath())
        self.p.setGravity(0.0, 0.0, -9.81)
        self.p.setTimeStep(TIME_STEP)
        self.p.setPhysicsEngineParameter(numSolverIterations=80)
        self._shape_cache: dict[ObjectSpec, tuple[int, int, float, list[float]]] = {}
        self.placed: list[PlacedObject] = []
        self.sim_steps = 0
        self.steadied = 0  # objects ``settle(steady=True)`` stopped, over the cell's life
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
        self.camera = D415Camera(
            synthetic.camera_pose_looking_at(eye, center),
            noise_std=config.depth_noise_std,
            color_noise_std=config.color_noise_std,
        )
        self.hand: FloatingHand | ArmHand = FloatingHand(self) if config.gripper == "floating" else ArmHand(self)
        self.grasp_drawing = gui.GraspDrawing(self.p)
        if self.gui:
            gui.aim_camera(self.p, center)

    # ------------------------------------------------------------------ bookkeeping

    def close(self) -> None:
        if isinstance(self.hand, ArmHand):
            self.hand.close_kinematics()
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

    def draw_grasp(self, T_world_grasp: Transform, width: float) -> None:
        """In the GUI, the gripper at ``T_world_grasp`` (grasp frame, world) opened to
        ``width`` (m) and its approach, replacing the last grasp drawn; nothing without it."""
        if self.gui:
            self.grasp_drawing.draw(T_world_grasp, width)

    def object_bodies(self) -> list[int]:
        return [o.body for o in self.placed]

    def spec_of(self, body: int) -> ObjectSpec | None:
        return next((o.spec for o in self.placed if o.body == body), None)

    def link_pose(self, body: int) -> Transform:
        """The body's link frame in the world, where its mesh (``assets.object_trimesh``)
        lies: PyBullet reports the inertial frame, offset to the centre of mass."""
        position, orientation = self.p.getBasePositionAndOrientation(body)
        local_position, local_orientation = self.p.getDynamicsInfo(body, -1)[3:5]
        T_world_inertial = Transform(Rotation.from_quat(orientation), np.asarray(position))
        T_link_inertial = Transform(Rotation.from_quat(local_orientation), np.asarray(local_position))
        return T_world_inertial * T_link_inertial.inverse()

    def positions(self) -> dict[int, np.ndarray]:
        return {o.body: np.asarray(self.p.getBasePositionAndOrientation(o.body)[0]) for o in self.placed}

    def remove(self, body: int) -> None:
        self.p.removeBody(body)
        self.placed = [o for o in self.placed if o.body != body]

    def clear(self) -> None:
        for o in list(self.placed):
            self.remove(o.body)

    def moving(self) -> list[int]:
        """The objects faster than ``STILL_SPEED`` or spinning faster than ``STILL_SPIN``."""
        moving = []
        for body in self.object_bodies():
            linear, angular = self.p.getBaseVelocity(body)
            if np.linalg.norm(linear) >= STILL_SPEED or np.linalg.norm(angular) >= STILL_SPIN:
                moving.append(body)
        return moving

    def settle(self, max_s: float = 2.0, min_s: float = 0.2, *, steady: bool = False) -> None:
        """Step until every object is still (or ``max_s`` simulated seconds). With ``steady``,
        objects still moving then are stopped (velocities zeroed, as a person steadies a
        rolling object before the next trial; counted in ``steadied``) and the scene gets
        ``STEADY_S`` more to come to rest: a ball dropped by a failed grasp can roll for
        seconds on the table's low rolling friction, and a robot observing it plans on a
        scene that is gone by the time it closes (the arm closes ~3 s after observing,
        the floating gripper ~1 s)."""
        for i in range(int(max_s / TIME_STEP / 10)):
            self.step(10)
            if i * 10 * TIME_STEP >= min_s and not self.moving():
                return
        if not steady:
            return
        for body in self.moving():
            self.p.resetBaseVelocity(body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
            self.steadied += 1
        self.settle(STEADY_S, min_s=0.0)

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
            visual, collision, _, centre = assets.convex_decomposition(spec.path, self.config.cache_dir)
            scale = [spec.scale] * 3
            com = (centre * spec.scale).tolist()
            col = self.p.createCollisionShape(pybullet.GEOM_MESH, fileName=str(collision), meshScale=scale)
            vis = self.p.createVisualShape(pybullet.GEOM_MESH, fileName=str(visual), meshScale=scale, rgbaColor=color)
        elif spec.kind == "box":
            half = [d / 2 for d in spec.dims]
            col = self.p.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half)
            vis = self.p.createVisualShape(pybullet.GEOM_BOX, halfExtents=half, rgbaColor=color)
        elif spec.kind == "cylinder":
            radius, height = spec.dims
            col = self.p.createCollisionShape(pybullet.GEOM_CYLINDER, radius=radius, height=height)
            vis = self.p.createVisualShape(pybullet.GEOM_CYLINDER, radius=radius, length=height, rgbaColor=color)
        elif spec.kind == "pyramid":
            vertices, indices = assets.pyramid_mesh(*spec.dims)
            centroid_z = spec.dims[1] / 4  # the body frame at the centroid (assets.object_trimesh's too)
            shifted = [[x, y, z - centroid_z] for x, y, z in vertices]
            col = self.p.createCollisionShape(pybullet.GEOM_MESH, vertices=shifted)
            vis = self.p.createVisualShape(pybullet.GEOM_MESH, vertices=shifted, indices=indices, rgbaColor=color)
        else:
            raise ValueError(f"no shapes for kind {spec.kind!r}")
        mass = assets.object_mass(spec, self.config.cache_dir)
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
            self._weigh_urdf(body, spec)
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

    def _weigh_urdf(self, body: int, spec: ObjectSpec) -> None:
        """Give a URDF body the mass ``assets.object_mass`` says where that is not its file's,
        with the inertia PyBullet computed from its shape scaled to match and the file's own
        ``inertia_scaling`` taken out (no other object turns that sluggishly)."""
        mass = assets.object_mass(spec, self.config.cache_dir)
        file_mass, _, inertia = self.p.getDynamicsInfo(body, -1)[:3]
        if file_mass <= 0 or mass == file_mass:
            return
        factor = mass / file_mass / assets.urdf_inertia_scaling(spec)
        self.p.changeDynamics(body, -1, mass=mass, localInertiaDiagonal=[factor * i for i in inertia])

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
        elif kind == "on_base":
            self._on_base(pool, rng, index)
        else:
            raise ValueError(f"scene must be one of {SCENES}, got {kind!r}")
        self.settle(max_s=3.0, steady=True)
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

    def _on_base(self, pool: Sequence[ObjectSpec], rng: np.random.Generator, index: int | None = None) -> None:
        """One object resting on another: a stacked scene's base box (``stack_base_spec``)
        on the table and a pool object (``index`` as in ``_single``) dropped on its top in
        a random pose from 5 mm above it, or, a box, cylinder or pyramid, put on it upright
        (``place_on``) as the stacked scenes put their tops. One wider than the top may fall
        off onto the table; ``resting_on`` tells."""
        base_spec = stack_base_spec(rng, 0)
        yaw = float(rng.uniform(-0.4, 0.4))
        xy = self._xy(rng, self.config.scene_radius * 0.4)
        base = self.spawn(
            base_spec, [*xy, 0.3], Rotation.from_euler("z", yaw).as_quat(), bottom_z=self.config.table_top_z + 0.001
        )
        spec = pool[index % len(pool)] if index is not None else pool[int(rng.integers(len(pool)))]
        if spec.kind in STACK_TOP_KINDS:  # a stacked scene's kind of top: upright, as those scenes place it
            self.place_on(spec, base, xy, yaw, rng)
            return
        support_top = self.p.getAABB(base)[1][2]
        self.spawn(
            spec,
            [*(np.asarray(xy) + rng.uniform(-0.005, 0.005, 2)), support_top + 0.1],
            Rotation.random(random_state=rng).as_quat(),
            bottom_z=support_top + 0.005,
        )

    def resting_on(self, body: int, support: int) -> bool:
        """``body`` touches ``support`` and neither the table nor the floor: it rests on it alone."""
        return bool(self.p.getContactPoints(body, support)) and not (
            self.p.getContactPoints(body, self.table) or self.p.getContactPoints(body, self.floor)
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
            spec = stack_base_spec(rng, i)
            dims = spec.dims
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
            self.place_on(stack_top_spec(rng, k), body, xy, yaw, rng)
            remaining -= 1
            k += 1

    def place_on(self, spec: ObjectSpec, support: int, xy: np.ndarray, yaw: float, rng: np.random.Generator) -> int:
        """Spawn ``spec`` resting on the body ``support``, within 5 mm of ``xy`` and 0.3 rad
        of ``yaw``: a stacked scene's top on its base."""
        support_top = self.p.getAABB(support)[1][2]
        return self.spawn(
            spec,
            [*(xy + rng.uniform(-0.005, 0.005, 2)), 0.4],
            Rotation.from_euler("z", yaw + rng.uniform(-0.3, 0.3)).as_quat(),
            bottom_z=support_top + 0.002,
        )

    # ------------------------------------------------------------------ perception

    def observe(self, rng: np.random.Generator) -> Observation:
        self.hand.park()
        frame = self.camera.capture(self.p, rng)
        points, body_ids = frame.point_cloud(exclude_bodies=self.hand.bodies())
        return Observation(
            points=points,
            body_ids=body_ids,
            T_world_camera=Transform.from_matrix(frame.T_world_camera),
            frame=frame,
            rgb=frame.point_colors(exclude_bodies=self.hand.bodies()),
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

    def plan_reach(self, T_world_grasp: Transform, target: int | None = None) -> ReachPlan:
        """Arm mode: how the arm would execute the grasp (``ArmHand.plan``): its path to the
        pre-grasp clear of every object and the table, the arm proper clear of all but
        ``target`` on the approach."""
        if not isinstance(self.hand, ArmHand):
            raise TypeError("plan_reach: the floating gripper has no arm to plan for")
        objects = self.object_bodies()
        return self.hand.plan(T_world_grasp, [*objects, self.table], [b for b in objects if b != target] + [self.table])

    def attempt(self, T_world_grasp: Transform, target: int | None = None, reach: Reach | None = None) -> GraspOutcome:
        """Pre-grasp, approach, close, lift, carry, and judge; the scene is left as it
        is then (the hand closed, what it holds still held): ``execute`` clears up,
        trial labelling (``models.pointnet_grasp.trials``) restores a saved state instead.
        Arm mode: ``reach`` is the motion ``plan_reach`` found (planned here when None)."""
        start_steps = self.sim_steps
        start_position = self._position(target)
        if isinstance(self.hand, ArmHand):
            return self._attempt_with_arm(self.hand, T_world_grasp, target, reach, start_steps, start_position)
        to_base = T_gripperbase_grasp.inverse()
        T_world_pregrasp = T_world_grasp * T_grasp_pregrasp
        self.hand.open()
        if not self.hand.go_to(T_world_pregrasp * to_base):
            return GraspOutcome(
                "collision",
                target=target,
                sim_s=(self.sim_steps - start_steps) * TIME_STEP,
                positions_at_close=self.positions(),
            )
        self.hand.move_linear(T_world_grasp * to_base, speed=0.05)
        at_close = self.positions()
        self.hand.close()
        outcome = self._lift_and_judge(T_world_grasp, target, None, start_steps, None)
        outcome.target_moved_m, outcome.positions_at_close = _moved(at_close, target, start_position), at_close
        return outcome

    def attempt_each(self, T_world_grasps: Sequence[Transform], targets: Sequence[int | None]) -> list[GraspOutcome]:
        """``attempt`` each grasp on its target from the scene as it is now, which is
        restored (and the hand parked) after each: executed trials of several grasps on
        one scene, each from the same start."""
        state = self.p.saveState()
        outcomes = []
        try:
            for T_world_grasp, target in zip(T_world_grasps, targets, strict=True):
                outcomes.append(self.attempt(T_world_grasp, target=target))
                self.p.restoreState(stateId=state)
                self.hand.park()
        finally:
            self.p.removeState(state)
        return outcomes

    def _position(self, body: int | None) -> np.ndarray | None:
        return np.asarray(self.p.getBasePositionAndOrientation(body)[0]) if body is not None else None

    def _attempt_with_arm(
        self,
        hand: ArmHand,
        T_world_grasp: Transform,
        target: int | None,
        reach: Reach | None,
        start_steps: int,
        start_position: np.ndarray | None,
    ) -> GraspOutcome:
        if reach is None:
            reach = self.plan_reach(T_world_grasp, target).reach
            if reach is None:
                return GraspOutcome("unreachable", target=target)
        execution = ArmExecution(reach.ik.residual, reach.ik.limit_margin_rad)
        watch = self.watch = ContactWatch(hand.body, hand.arm_links(reach.arm))
        hand.arm = reach.arm  # before opening: the fingers opened are the chosen arm's
        try:
            hand.open()
            hand.go_to(reach)
            hand.approach(reach, speed=0.05)
            execution.pose_error = pose_error(hand.reached() * T_gripperbase_grasp, reach.T_world_grasp)
            at_close = self.positions()
            moved = _moved(at_close, target, start_position)
            if not execution.pose_error.within(hand.EXECUTE_TOL):
                # Closing off the planned pose would test another grasp than the one planned.
                hand.retreat(reach, speed=0.05)
                return GraspOutcome(
                    "off_pose",
                    target=target,
                    sim_s=(self.sim_steps - start_steps) * TIME_STEP,
                    arm=reach.arm,
                    execution=execution,
                    target_moved_m=moved,
                    positions_at_close=at_close,
                )
            hand.close()
            outcome = self._lift_and_judge(reach.T_world_grasp, target, reach.arm, start_steps, execution)
            outcome.target_moved_m, outcome.positions_at_close = moved, at_close
            return outcome
        finally:
            execution.arm_contacts = watch.touched - {target, self.table, self.floor}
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

    def execute(self, T_world_grasp: Transform, target: int | None = None, reach: Reach | None = None) -> GraspOutcome:
        """``attempt``, then open, drop the held objects out of the scene and let the
        rest settle. Does not remove fallen objects."""
        start_steps = self.sim_steps
        outcome = self.attempt(T_world_grasp, target, reach)
        if outcome.outcome in ("collision", "unreachable"):
            return outcome
        for body in outcome.held:
            self.remove(body)
        self.hand.open()
        self.hand.park()
        self.settle(max_s=2.0, min_s=0.1, steady=True)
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


@dataclass(frozen=True)
class Reach:
    """How the arm will execute one grasp: the arm, the grasp as executed (the planned one
    or its half-turn twin about the approach), and the joint path (rad, ``ARM_JOINTS``
    order): above the pre-grasp (None: straight to it), the pre-grasp, then the approach's
    waypoints, 1 cm apart along the straight line, the last at the grasp, whose IK
    solution is ``ik``."""

    arm: Arm
    T_world_grasp: Transform
    q_above: np.ndarray | None
    q_pregrasp: np.ndarray
    approach: tuple[np.ndarray, ...]
    ik: IKSolution


@dataclass(frozen=True)
class ReachPlan:
    """What planning the arm's motion to one grasp found: a ``Reach``, or None and why
    each (jaw orientation, arm) pair tried failed: ``ik`` (the pre-grasp or a waypoint of
    the approach out of reach) or ``collision`` (the arm's path would touch another
    object or the table)."""

    reach: Reach | None
    failures: tuple[str, ...] = ()

    @property
    def tries(self) -> int:
        """(jaw orientation, arm) pairs solved."""
        return len(self.failures) + (self.reach is not None)


class ArmHand:
    """Baxter's arms on a fixed base. Motions are planned on a kinematic copy of the robot
    (``client.sim.kinematics``) and executed under joint position control: joint-space
    lines to the pre-grasp (through a waypoint 15 cm above it), straight Cartesian lines
    (joint waypoints 1 cm apart) for the approach, lift and carry, each followed by
    holding the last target until the joints are still."""

    # An IK solution reaches a pose when it is this close; what the controller then
    # achieves is checked against EXECUTE_TOL before the hand closes.
    REACH_TOL = PoseError(0.001, np.deg2rad(0.5))
    EXECUTE_TOL = PoseError(0.005, np.deg2rad(3.0))
    TRANSIT_CLEARANCE = 0.005  # m: the arm's path to the pre-grasp keeps this far from objects and the table
    CONTROL_STEPS = 4  # physics steps per joint-target update (60 Hz)
    WAYPOINT = 0.01  # m between the waypoints of a Cartesian line
    MAX_JUMP = 0.25  # rad: a larger change of a joint between two waypoints 1 cm apart is not a straight line
    FORCE = 150.0  # N m per arm joint

    def __init__(self, cell: BaxterCell) -> None:
        self.cell = cell
        p = cell.p
        urdf = assets.baxter_urdf(cell.config.cache_dir)
        self.body = p.loadURDF(str(urdf), useFixedBase=True)
        self.kinematics = ArmKinematics(urdf)
        info = [p.getJointInfo(self.body, j) for j in range(p.getNumJoints(self.body))]
        self.joint_index = {i[1].decode(): i[0] for i in info}
        self.link_index = {i[12].decode(): i[0] for i in info}
        self.arm: Arm = "left"
        self.command = np.asarray(HOME["left"], float)  # the chosen arm's joint targets
        for prefix, arm in (("l", "left"), ("r", "right")):
            # The floating gripper's contact dynamics, so that both modes hold an object alike.
            for link in (
                f"{arm}_gripper_base_link",
                f"{prefix}_gripper_l_finger",
                f"{prefix}_gripper_l_finger_tip",
                f"{prefix}_gripper_r_finger",
                f"{prefix}_gripper_r_finger_tip",
            ):
                p.changeDynamics(
                    self.body, self.link_index[link], lateralFriction=cell.config.finger_friction, spinningFriction=1e-3
                )
        parent = {j: i[16] for j, i in enumerate(info)}
        self._arm_links = {arm: self._below(parent, f"{arm}_arm_mount", f"{arm}_gripper_base_link") for arm in ARMS}
        self._gripper_links = {arm: self._below(parent, f"{arm}_gripper_base_link") for arm in ARMS}
        self.park()

    def _below(self, parent: dict[int, int], top: str, cut: str | None = None) -> frozenset[int]:
        """The links below link ``top`` (itself too unless it is a mount), less those below ``cut``."""

        def under(link: int, ancestor: int) -> bool:
            while link != -1:
                if link == ancestor:
                    return True
                link = parent[link]
            return False

        root = self.link_index[top]
        links = {j for j in parent if under(j, root) and not (top.endswith("_mount") and j == root)}
        if cut is not None:
            links = {j for j in links if not under(j, self.link_index[cut])}
        return frozenset(links)

    def close_kinematics(self) -> None:
        self.kinematics.close()

    def bodies(self) -> tuple[int, ...]:
        return (self.body,)

    def _prefix(self, arm: str | None = None) -> str:
        return "l" if (arm or self.arm) == "left" else "r"

    def arm_joints(self, arm: str | None = None) -> list[int]:
        arm = arm or self.arm
        return [self.joint_index[f"{arm}_{j}"] for j in ARM_JOINTS]

    def arm_links(self, arm: Arm | None = None) -> frozenset[int]:
        """The links of ``arm`` from the shoulder to the wrist (the gripper's not included)."""
        return self._arm_links[arm or self.arm]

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

    def joints_now(self, arm: str | None = None) -> np.ndarray:
        return np.array([s[0] for s in self.cell.p.getJointStates(self.body, self.arm_joints(arm))])

    def reached(self, arm: str | None = None) -> Transform:
        """T_world_gripperbase of ``arm`` (default: the chosen one) at its simulated joints now."""
        state = self.cell.p.getLinkState(self.body, self.ee_link(arm), computeForwardKinematics=True)
        return Transform.from_quat_xyzw(state[5], state[4])

    def park(self) -> None:
        p = self.cell.p
        for arm, q in HOME.items():
            for joint, value in zip(self.arm_joints(arm), q):
                p.resetJointState(self.body, joint, value)
                p.setJointMotorControl2(
                    self.body, joint, pybullet.POSITION_CONTROL, targetPosition=value, force=self.FORCE
                )
        self.command = np.asarray(HOME[self.arm], float)

    # ------------------------------------------------------------------ planning

    def _seeds(self, arm: Arm) -> tuple[np.ndarray, ...]:
        """IK seeds: the joints now, home, and elbow-up poses with the wrist either way round."""
        mirror = 1.0 if arm == "left" else -1.0
        return tuple(
            np.asarray(q, float)
            for q in (
                self.joints_now(arm),
                HOME[arm],
                (0.0, -0.5, 0.0, 1.2, 0.0, 0.9, 0.0),
                (mirror * 0.5, -0.6, 0.0, 1.4, 0.0, 0.8, 2.5),
                (mirror * 0.5, -0.6, 0.0, 1.4, 0.0, 0.8, -2.5),
            )
        )

    def line(self, arm: Arm, q_start: np.ndarray, T_world_target: Transform) -> list[IKSolution]:
        """IK along the straight line from the hand's pose at ``q_start`` to ``T_world_target``
        (gripper base frames), one solution per ``WAYPOINT``, each seeded with the last."""
        T_start = self.kinematics.fk(arm, q_start)
        distance = float(np.linalg.norm(T_world_target.translation - T_start.translation))
        n = max(1, int(np.ceil(distance / self.WAYPOINT)))
        solutions, q = [], q_start
        for i in range(1, n + 1):
            t = i / n
            T = Transform(T_world_target.rotation, (1 - t) * T_start.translation + t * T_world_target.translation)
            solution = self.kinematics.solve(arm, T, (q,), max_iterations=50)
            solutions.append(solution)
            q = solution.q
        return solutions

    def plan(self, T_world_grasp: Transform, obstacles: Sequence[int], others: Sequence[int]) -> ReachPlan:
        """A ``Reach`` for the grasp (grasp frame, world): each jaw orientation (as planned,
        then turned half a turn about the approach: the jaws are symmetric), each arm (the
        one on the grasp's side first). ``obstacles``: what the path to the pre-grasp must
        clear (every object and the table); ``others``: what the arm proper must not touch
        on the approach (objects other than the target, and the table)."""
        to_base = T_gripperbase_grasp.inverse()
        arms: tuple[Arm, Arm] = ("left", "right") if T_world_grasp.translation[1] >= 0 else ("right", "left")
        failures: list[str] = []
        for T_candidate in (T_world_grasp, T_world_grasp * T_FLIP):
            for arm in arms:
                found = self._plan_one(arm, T_candidate, to_base, obstacles, others)
                if isinstance(found, Reach):
                    return ReachPlan(found, tuple(failures))
                failures.append(found)
        return ReachPlan(None, tuple(failures))

    def _plan_one(
        self, arm: Arm, T_world_grasp: Transform, to_base: Transform, obstacles: Sequence[int], others: Sequence[int]
    ) -> Reach | str:
        T_pregrasp = (T_world_grasp * T_grasp_pregrasp) * to_base
        pregrasp = self.kinematics.solve(arm, T_pregrasp, self._seeds(arm))
        if not pregrasp.converged(self.REACH_TOL):
            return "ik"
        approach = self.line(arm, pregrasp.q, T_world_grasp * to_base)
        path = [pregrasp.q] + [s.q for s in approach]
        if not all(s.converged(self.REACH_TOL) for s in approach) or any(
            np.max(np.abs(b - a)) > self.MAX_JUMP for a, b in zip(path, path[1:])
        ):
            return "ik"
        above = self.kinematics.solve(
            arm, Transform(T_pregrasp.rotation, T_pregrasp.translation + [0.0, 0.0, 0.15]), (pregrasp.q,)
        )
        q_above = above.q if above.converged(self.REACH_TOL) else None
        transit = [q for q in (self.joints_now(arm), q_above, pregrasp.q) if q is not None]
        links = self._arm_links[arm] | self._gripper_links[arm]
        if self._touches(arm, _densify(transit), links, obstacles, self.TRANSIT_CLEARANCE) or self._touches(
            arm, path, self._arm_links[arm], others, 0.0
        ):
            return "collision"
        return Reach(arm, T_world_grasp, q_above, pregrasp.q, tuple(s.q for s in approach), approach[-1])

    def _touches(
        self, arm: Arm, path: Sequence[np.ndarray], links: frozenset[int], bodies: Sequence[int], clearance: float
    ) -> bool:
        """Whether ``links`` come within ``clearance`` (m) of ``bodies`` at any of the arm's
        joint values in ``path``. The simulated arm is set to each and put back as it was
        (it is parked and still while grasps are planned); nothing is stepped."""
        p = self.cell.p
        joints = self.arm_joints(arm)
        saved = p.getJointStates(self.body, joints)
        try:
            for q in path:
                for joint, value in zip(joints, q):
                    p.resetJointState(self.body, joint, float(value))
                for body in bodies:
                    if any(c[3] in links for c in p.getClosestPoints(self.body, body, clearance)):
                        return True
            return False
        finally:
            for joint, state in zip(joints, saved):
                p.resetJointState(self.body, joint, state[0], state[1])

    # ------------------------------------------------------------------ motion

    def _command(self, q: np.ndarray) -> None:
        self.command = np.asarray(q, float)
        joints = self.arm_joints()
        self.cell.p.setJointMotorControlArray(
            self.body, joints, pybullet.POSITION_CONTROL, targetPositions=list(self.command), forces=[self.FORCE] * 7
        )

    def _follow(self, path: Sequence[np.ndarray], seconds: Sequence[float]) -> None:
        """Joint targets along ``path`` (linear between its points, from the current
        command), ``seconds[i]`` to reach point i, a new target every ``CONTROL_STEPS``."""
        start = self.command
        for q, duration in zip(path, seconds, strict=True):
            ticks = max(1, int(np.ceil(duration / (self.CONTROL_STEPS * TIME_STEP))))
            for i in range(1, ticks + 1):
                self._command(start + (q - start) * (i / ticks))
                self.cell.step(self.CONTROL_STEPS)
            start = np.asarray(q, float)

    def settle(self, max_s: float = 1.0, tol: float = 1e-3, still: float = 0.01) -> None:
        """Hold the command until every joint of the arm is within ``tol`` rad of it and
        slower than ``still`` rad/s (or ``max_s``)."""
        p = self.cell.p
        joints = self.arm_joints()
        for _ in range(int(max_s / (self.CONTROL_STEPS * TIME_STEP))):
            self.cell.step(self.CONTROL_STEPS)
            states = p.getJointStates(self.body, joints)
            q = np.array([s[0] for s in states])
            dq = np.array([s[1] for s in states])
            if np.max(np.abs(q - self.command)) < tol and np.max(np.abs(dq)) < still:
                return

    def go_to(self, reach: Reach) -> None:
        """To the pre-grasp (joint-space lines through the waypoint above it), settled."""
        self.arm = reach.arm
        self.command = self.joints_now()
        targets = [q for q in (reach.q_above, reach.q_pregrasp) if q is not None]
        previous = [self.command, *targets[:-1]]
        # Each joint-space line as fast as the slowest joint for its share allows (the URDF's velocity limits).
        speeds = self.kinematics.max_velocity[self.arm]
        self._follow(targets, [float(np.max(np.abs(b - a) / speeds)) for a, b in zip(previous, targets)])
        self.settle()

    def approach(self, reach: Reach, speed: float) -> None:
        """Along the planned approach to the grasp at ``speed`` m/s, settled there."""
        self._follow(reach.approach, [self.WAYPOINT / speed] * len(reach.approach))
        self.settle()

    def retreat(self, reach: Reach, speed: float) -> None:
        """Back along the approach to the pre-grasp."""
        back = [*reversed(reach.approach[:-1]), reach.q_pregrasp]
        self._follow(back, [self.WAYPOINT / speed] * len(back))

    def move_linear(self, T_world_target: Transform, speed: float) -> None:
        """A straight line of the hand (gripper base frame) from where its command puts it,
        at about ``speed`` m/s. Where a waypoint's IK does not converge its closest
        solution is taken: the hand is already holding something, stopping would drop it."""
        path = [s.q for s in self.line(self.arm, self.command, T_world_target)]
        self._follow(path, [self.WAYPOINT / speed] * len(path))
        self.settle(max_s=0.25)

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

    def carry_sign(self, T_world_grasp: Transform) -> float:
        """Carry towards the arm's own side (its workspace)."""
        return 1.0 if self.arm == "left" else -1.0


def _densify(path: Sequence[np.ndarray], step: float = 0.05) -> list[np.ndarray]:
    """``path``'s joint-space lines sampled at most ``step`` rad apart in any joint."""
    dense = [path[0]]
    for a, b in zip(path, path[1:]):
        n = max(1, int(np.ceil(np.max(np.abs(b - a)) / step)))
        dense += [a + (b - a) * (i / n) for i in range(1, n + 1)]
    return dense
