"""Synthetic table-top scenes with ground truth, rendered by real ray casting.

Used by the tests and the benchmarks: every scene is a list of triangle meshes
(open3d ``TriangleMesh``) with object ids 0..K-1 plus a table, rendered into a
depth image / point cloud with ``open3d.t.geometry.RaycastingScene`` (Embree) from
a pinhole camera modelled on a RealSense D415, or sampled over every face for a
complete cloud. Every point carries the id of the object it came from (-1: table).

Frames and units:

- world frame = robot base frame: metres, z up; the table top is the plane
  z = ``table_height`` (0.0 by default, so the world frame is then also a table
  frame as the pipeline defines it: support plane at z = 0, z up).
- every primitive's own frame has its origin at the centre of the face it
  stands on (the bottom point for a sphere), z along its axis, so a pose with
  translation (x, y, table_height) and a rotation about z stands it on the table.
- camera frame: OpenCV optical convention, z forward, x right, y down.
  Poses are named ``T_<to>_<from>``: ``T_world_camera`` maps camera-frame points
  to the world frame.

Everything random takes a seed (or a ``np.random.Generator``); nothing touches a
global RNG, so a scene and its renders are deterministic for a given seed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import open3d as o3d
from numpy.typing import ArrayLike

TABLE_LABEL = -1
DEFAULT_TABLE_SIZE = (1.2, 0.8, 0.02)  # x, y, thickness (m)
DEFAULT_CENTER_XY = (0.6, 0.0)  # table centre, in front of the robot base (m)

# Default viewpoint: above and in front of the scene centre (on the robot's side,
# looking forward and down), 0.65 m away, 50 degrees below the horizontal, turned
# 20 degrees about z so that no box face is seen exactly edge-on.
DEFAULT_CAMERA_DISTANCE = 0.65
DEFAULT_CAMERA_ELEVATION_DEG = 50.0
DEFAULT_CAMERA_AZIMUTH_DEG = 20.0


# --------------------------------------------------------------------------- camera


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels; no distortion (the D415 depth stream is rectified).

    Open3D casts each pixel's ray through its centre: pixel (column i, row j)
    looks along ((i + 0.5 - cx) / fx, (j + 0.5 - cy) / fy, 1) in the camera frame,
    so a camera-frame point (x, y, z) lands at continuous image coordinates
    (u, v) = (fx x / z + cx, fy y / z + cy), i.e. in pixel (floor(u), floor(v)).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def project(self, points_camera: np.ndarray) -> np.ndarray:
        """(N, 3) camera-frame points (z > 0) -> (N, 2) continuous (u, v) image coordinates."""
        points_camera = np.atleast_2d(np.asarray(points_camera, dtype=np.float64))
        z = points_camera[:, 2]
        return np.stack(
            [self.fx * points_camera[:, 0] / z + self.cx, self.fy * points_camera[:, 1] / z + self.cy], axis=1
        )


# Nominal RealSense D415 intrinsics at 640x480: fx = fy = 616 px, principal point
# at the image centre (320, 240); a 54.9 x 42.6 degree field of view. These are
# the figures commonly reported for a D415 at 640x480 with depth aligned to the
# colour stream (whose vertical FOV is the datasheet's 42.5 degrees). A real
# unit's factory calibration differs by a few pixels; pass your own
# ``Intrinsics`` to match one.
D415_640X480 = Intrinsics(width=640, height=480, fx=616.0, fy=616.0, cx=320.0, cy=240.0)


def camera_pose_looking_at(eye: ArrayLike, target: ArrayLike, up: ArrayLike = (0.0, 0.0, 1.0)) -> np.ndarray:
    """T_world_camera (4x4) of a camera at ``eye`` looking at ``target`` (world frame, m).

    OpenCV optical frame: z forward (eye -> target), x right, y down in the image,
    with the world ``up`` direction appearing upwards in the image.
    """
    eye = np.asarray(eye, dtype=np.float64)
    forward = np.asarray(target, dtype=np.float64) - eye
    norm = np.linalg.norm(forward)
    if norm < 1e-9:
        raise ValueError("eye and target coincide")
    z_axis = forward / norm
    x_axis = np.cross(z_axis, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x_axis) < 1e-9:
        raise ValueError("viewing direction is parallel to up")
    x_axis /= np.linalg.norm(x_axis)
    y_axis = np.cross(z_axis, x_axis)
    T_world_camera = np.eye(4)
    T_world_camera[:3, 0], T_world_camera[:3, 1], T_world_camera[:3, 2] = x_axis, y_axis, z_axis
    T_world_camera[:3, 3] = eye
    return T_world_camera


# --------------------------------------------------------------------------- primitives


def pose(translation: ArrayLike = (0.0, 0.0, 0.0), yaw: float = 0.0, rotation: ArrayLike | None = None) -> np.ndarray:
    """4x4 pose from a translation (m) and either a yaw about z (rad) or a 3x3 ``rotation``."""
    T = np.eye(4)
    if rotation is None:
        c, s = np.cos(yaw), np.sin(yaw)
        rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    T[:3, :3] = rotation
    T[:3, 3] = translation
    return T


def _finish(mesh: o3d.geometry.TriangleMesh, T_world_object: np.ndarray) -> o3d.geometry.TriangleMesh:
    mesh.transform(np.asarray(T_world_object, dtype=np.float64))
    mesh.compute_triangle_normals()
    mesh.compute_vertex_normals()
    return mesh


def make_box(size: tuple[float, float, float], T_world_object: np.ndarray | None = None) -> o3d.geometry.TriangleMesh:
    """Box of edge lengths ``size`` (x, y, z in m); own frame at the bottom-face centre."""
    sx, sy, sz = size
    mesh = o3d.geometry.TriangleMesh.create_box(sx, sy, sz)
    mesh.translate((-sx / 2, -sy / 2, 0.0))
    return _finish(mesh, np.eye(4) if T_world_object is None else T_world_object)


def make_cylinder(
    radius: float, height: float, T_world_object: np.ndarray | None = None, resolution: int = 48
) -> o3d.geometry.TriangleMesh:
    """Closed cylinder along its z axis; own frame at the bottom-disc centre."""
    mesh = o3d.geometry.TriangleMesh.create_cylinder(radius=radius, height=height, resolution=resolution, split=1)
    mesh.translate((0.0, 0.0, height / 2))
    return _finish(mesh, np.eye(4) if T_world_object is None else T_world_object)


def make_sphere(
    radius: float, T_world_object: np.ndarray | None = None, resolution: int = 24
) -> o3d.geometry.TriangleMesh:
    """Sphere; own frame at its lowest point (so it rests on z = 0)."""
    mesh = o3d.geometry.TriangleMesh.create_sphere(radius=radius, resolution=resolution)
    mesh.translate((0.0, 0.0, radius))
    return _finish(mesh, np.eye(4) if T_world_object is None else T_world_object)


def make_pyramid(base: float, height: float, T_world_object: np.ndarray | None = None) -> o3d.geometry.TriangleMesh:
    """Square pyramid (base edge ``base``, apex ``height`` above it); own frame at the base centre."""
    h = base / 2
    vertices = np.array([[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0], [0.0, 0.0, height]])
    # Counter-clockwise seen from outside, so the triangle normals point outwards.
    triangles = np.array([[0, 2, 1], [0, 3, 2], [0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]], dtype=np.int32)
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vertices), o3d.utility.Vector3iVector(triangles))
    return _finish(mesh, np.eye(4) if T_world_object is None else T_world_object)


def make_peanut(
    radius: float, separation: float, T_world_object: np.ndarray | None = None, resolution: int = 24
) -> o3d.geometry.TriangleMesh:
    """Two spheres of ``radius`` whose centres are ``separation`` apart along x, as one
    mesh: a concave object (a waist between two lobes) when ``separation`` < 2 x
    ``radius``. Own frame at the lowest point between the lobes. The spheres' surfaces
    inside each other are kept (no boolean union): a view never sees them."""
    mesh = o3d.geometry.TriangleMesh()
    for x in (-separation / 2, separation / 2):
        lobe = o3d.geometry.TriangleMesh.create_sphere(radius=radius, resolution=resolution)
        lobe.translate((x, 0.0, radius))
        mesh += lobe
    return _finish(mesh, np.eye(4) if T_world_object is None else T_world_object)


# --------------------------------------------------------------------------- scenes


@dataclass
class SyntheticObject:
    """One object: ``id`` (0..K-1 within its scene), a name, its primitive ``kind``
    ("box", "cylinder", "sphere", "pyramid", "peanut"), its dimensions (m, as the ``make_*``
    function takes them), its pose and its mesh in the world frame."""

    id: int
    name: str
    kind: str
    dims: dict[str, float]
    T_world_object: np.ndarray
    mesh: o3d.geometry.TriangleMesh


@dataclass
class SyntheticScene:
    """Objects with ids 0..K-1 standing on a table whose top is at ``table_height``.

    The ray-casting scene is built on first render and cached: build a new scene
    rather than editing ``objects`` or their meshes afterwards."""

    name: str
    objects: list[SyntheticObject]
    table: o3d.geometry.TriangleMesh
    table_height: float = 0.0
    center: np.ndarray = field(
        default_factory=lambda: np.array([*DEFAULT_CENTER_XY, 0.0])
    )  # scene centre on the table top

    @property
    def names(self) -> list[str]:
        return [obj.name for obj in self.objects]

    @property
    def kinds(self) -> list[str]:
        return [obj.kind for obj in self.objects]

    @property
    def meshes(self) -> list[o3d.geometry.TriangleMesh]:
        return [obj.mesh for obj in self.objects]

    def default_camera_pose(self) -> np.ndarray:
        """T_world_camera of the default viewpoint (see the module constants)."""
        return camera_pose_looking_at(default_eye(self.center), self.center)

    @cached_property
    def _raycasting(self) -> tuple[o3d.t.geometry.RaycastingScene, np.ndarray]:
        """The Embree scene and a lookup from geometry id to label (object id, -1 table)."""
        rc_scene = o3d.t.geometry.RaycastingScene()
        geometry_labels: dict[int, int] = {}
        for label, mesh in [(TABLE_LABEL, self.table)] + [(obj.id, obj.mesh) for obj in self.objects]:
            geometry_id = rc_scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
            geometry_labels[int(geometry_id)] = label
        lookup = np.full(max(geometry_labels) + 1, TABLE_LABEL, dtype=np.int64)
        for geometry_id, label in geometry_labels.items():
            lookup[geometry_id] = label
        return rc_scene, lookup


def default_eye(
    center: np.ndarray,
    distance: float = DEFAULT_CAMERA_DISTANCE,
    elevation_deg: float = DEFAULT_CAMERA_ELEVATION_DEG,
    azimuth_deg: float = DEFAULT_CAMERA_AZIMUTH_DEG,
) -> np.ndarray:
    """Camera position ``distance`` m from ``center``, on the robot's side (-x), raised
    ``elevation_deg`` above the horizontal and turned ``azimuth_deg`` about z (towards -y)."""
    el, az = np.radians(elevation_deg), np.radians(azimuth_deg)
    direction = np.array([-np.cos(el) * np.cos(az), -np.cos(el) * np.sin(az), np.sin(el)])
    return np.asarray(center, dtype=np.float64) + distance * direction


def _table(
    table_height: float, center_xy: tuple[float, float], size: tuple[float, float, float] = DEFAULT_TABLE_SIZE
) -> o3d.geometry.TriangleMesh:
    sx, sy, thickness = size
    return make_box((sx, sy, thickness), pose((center_xy[0], center_xy[1], table_height - thickness)))


def _scene(
    name: str,
    specs: list[tuple[str, str, dict[str, float], np.ndarray]],
    table_height: float,
    center_xy: tuple[float, float],
) -> SyntheticScene:
    """Build a scene from (name, kind, dims, T_table_object) with poses relative to the
    table-top centre (so z = 0 is the table top)."""
    T_world_table = pose((center_xy[0], center_xy[1], table_height))
    builders = {
        "box": lambda d, T: make_box((d["x"], d["y"], d["z"]), T),
        "cylinder": lambda d, T: make_cylinder(d["radius"], d["height"], T),
        "sphere": lambda d, T: make_sphere(d["radius"], T),
        "pyramid": lambda d, T: make_pyramid(d["base"], d["height"], T),
        "peanut": lambda d, T: make_peanut(d["radius"], d["separation"], T),
    }
    objects = []
    for object_id, (obj_name, kind, dims, T_table_object) in enumerate(specs):
        T_world_object = T_world_table @ T_table_object
        objects.append(
            SyntheticObject(object_id, obj_name, kind, dict(dims), T_world_object, builders[kind](dims, T_world_object))
        )
    return SyntheticScene(
        name,
        objects,
        _table(table_height, center_xy),
        table_height,
        np.array([center_xy[0], center_xy[1], table_height]),
    )


def single_box(
    size: tuple[float, float, float] = (0.04, 0.1, 0.06),
    yaw: float = 0.0,
    table_height: float = 0.0,
    center_xy: tuple[float, float] = DEFAULT_CENTER_XY,
) -> SyntheticScene:
    """One box (x, y, z edges in m) standing at the table centre."""
    return _scene(
        "single_box",
        [("box", "box", {"x": size[0], "y": size[1], "z": size[2]}, pose(yaw=yaw))],
        table_height,
        center_xy,
    )


def single_sphere(
    radius: float = 0.025, table_height: float = 0.0, center_xy: tuple[float, float] = DEFAULT_CENTER_XY
) -> SyntheticScene:
    """One sphere resting on the table centre."""
    return _scene("single_sphere", [("sphere", "sphere", {"radius": radius}, pose())], table_height, center_xy)


def peanut(
    radius: float = 0.028,
    separation: float = 0.030,
    table_height: float = 0.0,
    center_xy: tuple[float, float] = DEFAULT_CENTER_XY,
) -> SyntheticScene:
    """One concave object: two overlapping spheres (``make_peanut``) lying along the
    camera's line of sight at the table centre."""
    dims = {"radius": radius, "separation": separation}
    return _scene("peanut", [("peanut", "peanut", dims, pose())], table_height, center_xy)


def two_spheres_touching(
    radius: float = 0.028, table_height: float = 0.0, center_xy: tuple[float, float] = DEFAULT_CENTER_XY
) -> SyntheticScene:
    """Two spheres of ``radius`` side by side along x, touching at one point: two convex
    objects that meet at a deep groove."""
    specs = [
        (f"sphere_{k}", "sphere", {"radius": radius}, pose((x, 0.0, 0.0))) for k, x in enumerate((-radius, radius))
    ]
    return _scene("two_spheres_touching", specs, table_height, center_xy)


def two_boxes_touching(
    size_a: tuple[float, float, float] = (0.05, 0.06, 0.09),
    size_b: tuple[float, float, float] = (0.05, 0.06, 0.05),
    recess: float = 0.025,
    table_height: float = 0.0,
    center_xy: tuple[float, float] = DEFAULT_CENTER_XY,
) -> SyntheticScene:
    """Two boxes side by side along y, in contact over a whole face: the taller box
    ``a`` at +y, box ``b`` at -y, set back by ``recess`` m along +x (away from the
    default camera), so that every place they meet is a concave crease seen from
    the default viewpoint (a's side above b's top, a's side beside b's front)."""
    ya, yb = size_a[1] / 2, -size_b[1] / 2
    specs = [
        ("box_a", "box", {"x": size_a[0], "y": size_a[1], "z": size_a[2]}, pose((0.0, ya, 0.0))),
        (
            "box_b",
            "box",
            {"x": size_b[0], "y": size_b[1], "z": size_b[2]},
            pose(((size_b[0] - size_a[0]) / 2 + recess, yb, 0.0)),
        ),
    ]
    return _scene("two_boxes_touching", specs, table_height, center_xy)


def box_on_box(
    lower: tuple[float, float, float] = (0.12, 0.1, 0.06),
    upper: tuple[float, float, float] = (0.05, 0.05, 0.04),
    offset_xy: tuple[float, float] = (0.0, 0.01),
    yaw_upper: float = np.radians(15.0),
    table_height: float = 0.0,
    center_xy: tuple[float, float] = DEFAULT_CENTER_XY,
) -> SyntheticScene:
    """A smaller box resting on a larger one (turned by ``yaw_upper``, shifted by ``offset_xy``)."""
    specs = [
        ("lower_box", "box", {"x": lower[0], "y": lower[1], "z": lower[2]}, pose()),
        (
            "upper_box",
            "box",
            {"x": upper[0], "y": upper[1], "z": upper[2]},
            pose((offset_xy[0], offset_xy[1], lower[2]), yaw=yaw_upper),
        ),
    ]
    return _scene("box_on_box", specs, table_height, center_xy)


def cylinder_leaning_on_box(
    box_size: tuple[float, float, float] = (0.06, 0.12, 0.12),
    radius: float = 0.025,
    height: float = 0.12,
    tilt_deg: float = 35.0,
    table_height: float = 0.0,
    center_xy: tuple[float, float] = DEFAULT_CENTER_XY,
) -> SyntheticScene:
    """A box, and in front of it (towards -x, the default camera's side) a cylinder
    tilted ``tilt_deg`` from vertical towards +x, its bottom rim on the table and
    its top rim touching the box's -x face (a single-point contact each)."""
    theta = np.radians(tilt_deg)
    c, s = np.cos(theta), np.sin(theta)
    rotation = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])  # about y: axis z -> (sin, 0, cos)
    face_x = -box_size[0] / 2
    # Lowest point of the bottom rim: base centre + radius * (cos, 0, -sin) -> on the table.
    # Highest-x point of the top rim: base centre + height * (sin, 0, cos) + radius * (cos, 0, -sin) -> on the face.
    base = np.array([face_x - height * s - radius * c, 0.0, radius * s])
    specs = [
        ("box", "box", {"x": box_size[0], "y": box_size[1], "z": box_size[2]}, pose()),
        ("cylinder", "cylinder", {"radius": radius, "height": height}, pose(base, rotation=rotation)),
    ]
    if height * c >= box_size[2]:
        raise ValueError(f"cylinder top rim (z = {height * c:.3f} m) would clear the box (height {box_size[2]} m)")
    return _scene("cylinder_leaning_on_box", specs, table_height, center_xy)


def standard_scene(
    seed: int = 0,
    area: tuple[float, float] = (0.5, 0.4),
    min_gap: float = 0.03,
    table_height: float = 0.0,
    center_xy: tuple[float, float] = DEFAULT_CENTER_XY,
) -> SyntheticScene:
    """Six separate graspable objects (2 boxes, 2 cylinders, a sphere, a pyramid) at
    random positions and yaws in an ``area`` (x, y in m) around the table centre,
    footprints at least ``min_gap`` m apart. Each has a side between 0.02 and
    0.05 m across, inside the 0.016-0.057 m opening of the Baxter gripper."""
    rng = np.random.default_rng(seed)
    specs: list[tuple[str, str, dict[str, float], float]] = []  # + footprint radius
    for i in range(2):
        dims = {"x": rng.uniform(0.025, 0.05), "y": rng.uniform(0.05, 0.09), "z": rng.uniform(0.04, 0.09)}
        specs.append((f"box_{i}", "box", dims, 0.5 * np.hypot(dims["x"], dims["y"])))
    for i in range(2):
        dims = {"radius": rng.uniform(0.015, 0.025), "height": rng.uniform(0.06, 0.12)}
        specs.append((f"cylinder_{i}", "cylinder", dims, dims["radius"]))
    sphere = {"radius": rng.uniform(0.02, 0.025)}
    specs.append(("sphere", "sphere", sphere, sphere["radius"]))
    pyramid = {"base": rng.uniform(0.04, 0.05), "height": rng.uniform(0.04, 0.06)}
    specs.append(("pyramid", "pyramid", pyramid, pyramid["base"] / np.sqrt(2)))

    placed: list[tuple[str, str, dict[str, float], np.ndarray]] = []
    centres: list[np.ndarray] = []
    radii: list[float] = []
    for obj_name, kind, dims, footprint in specs:
        for _ in range(10000):
            xy = rng.uniform(-0.5, 0.5, size=2) * (np.asarray(area) - 2 * footprint)
            if all(np.linalg.norm(xy - other) >= footprint + r + min_gap for other, r in zip(centres, radii)):
                break
        else:  # pragma: no cover - the area is far from full
            raise RuntimeError(f"could not place {obj_name} without overlap")
        centres.append(xy)
        radii.append(footprint)
        placed.append((obj_name, kind, dims, pose((xy[0], xy[1], 0.0), yaw=rng.uniform(0, np.pi))))
    return _scene(f"standard_scene_{seed}", placed, table_height, center_xy)


# --------------------------------------------------------------------------- rendering


@dataclass(frozen=True)
class RenderedCloud:
    """One view's cloud: points in the camera frame and the world frame (float32, m),
    per-point ``labels`` (object id, -1 table), the ``pixels`` (row, column) they came
    from, the ``depth`` image (H, W) float32 m with 0 where nothing was hit, and
    ``T_world_camera``."""

    points_camera: np.ndarray
    points_world: np.ndarray
    labels: np.ndarray
    pixels: np.ndarray
    depth: np.ndarray
    T_world_camera: np.ndarray

    @property
    def camera_position(self) -> np.ndarray:
        return self.T_world_camera[:3, 3].copy()


def _cast(scene: SyntheticScene, T_world_camera: np.ndarray, intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) depth (z in the camera frame, inf where nothing is hit) and (H, W) labels."""
    rc_scene, lookup = scene._raycasting
    T_camera_world = np.linalg.inv(np.asarray(T_world_camera, dtype=np.float64))
    rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
        intrinsic_matrix=o3d.core.Tensor.from_numpy(np.ascontiguousarray(intrinsics.matrix)),
        extrinsic_matrix=o3d.core.Tensor.from_numpy(np.ascontiguousarray(T_camera_world)),
        width_px=intrinsics.width,
        height_px=intrinsics.height,
    )
    hits = rc_scene.cast_rays(rays)
    # create_rays_pinhole's directions have unit z in the camera frame, so t_hit is the depth.
    depth = hits["t_hit"].numpy()
    geometry_ids = hits["geometry_ids"].numpy().astype(np.int64)
    miss = geometry_ids >= len(lookup)  # RaycastingScene.INVALID_ID
    labels = lookup[np.where(miss, 0, geometry_ids)]
    labels[miss] = TABLE_LABEL
    depth[miss] = np.inf
    return depth, labels


def render_depth(
    scene: SyntheticScene,
    T_world_camera: np.ndarray,
    intrinsics: Intrinsics = D415_640X480,
    noise_std: float = 0.0,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """(H, W) float32 depth image in metres (z along the optical axis), 0 where no
    surface is hit; optional gaussian depth noise of ``noise_std`` m (needs ``rng``
    or uses ``default_rng(0)``, never the global RNG)."""
    depth, _ = _cast(scene, T_world_camera, intrinsics)
    return _finish_depth(depth, noise_std, rng)


def _finish_depth(depth: np.ndarray, noise_std: float, rng: np.random.Generator | None) -> np.ndarray:
    hit = np.isfinite(depth)
    if noise_std > 0:
        rng = rng if rng is not None else np.random.default_rng(0)
        depth = depth.copy()
        depth[hit] += rng.normal(0.0, noise_std, size=int(hit.sum())).astype(depth.dtype)
        hit &= depth > 0
    return np.where(hit, depth, 0.0).astype(np.float32)


def render_point_cloud(
    scene: SyntheticScene,
    T_world_camera: np.ndarray | None = None,
    intrinsics: Intrinsics = D415_640X480,
    noise_std: float = 0.0,
    rng: np.random.Generator | None = None,
) -> RenderedCloud:
    """Render one view (default: ``scene.default_camera_pose()``) into a labelled cloud.

    Depth noise, if any, moves points along their pixel's ray, as a depth camera's does.
    """
    if T_world_camera is None:
        T_world_camera = scene.default_camera_pose()
    T_world_camera = np.asarray(T_world_camera, dtype=np.float64)
    depth_inf, label_image = _cast(scene, T_world_camera, intrinsics)
    depth = _finish_depth(depth_inf, noise_std, rng)
    flat = np.flatnonzero(depth.ravel() > 0)
    rows, cols = np.divmod(flat, intrinsics.width)
    z = depth.ravel()[flat]
    x_over_z = ((np.arange(intrinsics.width, dtype=np.float32) + 0.5 - intrinsics.cx) / intrinsics.fx)[cols]
    y_over_z = ((np.arange(intrinsics.height, dtype=np.float32) + 0.5 - intrinsics.cy) / intrinsics.fy)[rows]
    points_camera = np.stack([x_over_z * z, y_over_z * z, z], axis=1)
    R, t = T_world_camera[:3, :3].astype(np.float32), T_world_camera[:3, 3].astype(np.float32)
    points_world = points_camera @ R.T + t
    return RenderedCloud(
        points_camera=points_camera,
        points_world=points_world,
        labels=label_image.ravel()[flat],
        pixels=np.stack([rows, cols], axis=1).astype(np.int64),
        depth=depth,
        T_world_camera=T_world_camera,
    )


def sample_surface(
    scene: SyntheticScene,
    spacing: float = 0.003,
    seed: int = 0,
    include_table: bool = True,
    return_normals: bool = False,
    contact_distance: float = 0.0,
) -> tuple[np.ndarray, ...]:
    """A complete cloud over every face (hidden ones too): points drawn uniformly by
    area, about one per ``spacing``^2 m^2, from each mesh. Returns (points (N, 3)
    float64 world frame, labels (N,) int64, object id or -1 for the table), plus the
    (N, 3) outward face normals when ``return_normals``.

    With ``contact_distance`` > 0, points closer than that (m) to another mesh
    (object or table) are dropped: the faces in contact (a box's bottom on the
    table, the shared face of two touching boxes), which no sensor can see."""
    rng = np.random.default_rng(seed)
    meshes = [(obj.id, obj.mesh) for obj in scene.objects]
    if include_table:
        meshes.append((TABLE_LABEL, scene.table))
    all_points, all_labels, all_normals = [], [], []
    for label, mesh in meshes:
        vertices = np.asarray(mesh.vertices)
        triangles = np.asarray(mesh.triangles)
        a, b, c = vertices[triangles[:, 0]], vertices[triangles[:, 1]], vertices[triangles[:, 2]]
        cross = np.cross(b - a, c - a)
        areas = 0.5 * np.linalg.norm(cross, axis=1)
        count = max(1, int(round(areas.sum() / spacing**2)))
        chosen = rng.choice(len(triangles), size=count, p=areas / areas.sum())
        r1, r2 = rng.random(count), rng.random(count)
        flip = r1 + r2 > 1
        r1[flip], r2[flip] = 1 - r1[flip], 1 - r2[flip]
        points = a[chosen] + r1[:, None] * (b[chosen] - a[chosen]) + r2[:, None] * (c[chosen] - a[chosen])
        all_points.append(points)
        all_labels.append(np.full(count, label, dtype=np.int64))
        all_normals.append(cross[chosen] / np.linalg.norm(cross[chosen], axis=1, keepdims=True))
    points, labels, normals = np.concatenate(all_points), np.concatenate(all_labels), np.concatenate(all_normals)
    if contact_distance > 0:
        keep = np.ones(len(points), dtype=bool)
        for label, mesh in [(TABLE_LABEL, scene.table)] + [(obj.id, obj.mesh) for obj in scene.objects]:
            rc_scene = o3d.t.geometry.RaycastingScene()
            rc_scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
            others = labels != label
            distance = rc_scene.compute_distance(o3d.core.Tensor.from_numpy(points[others].astype(np.float32))).numpy()
            keep[np.flatnonzero(others)[distance < contact_distance]] = False
        points, labels, normals = points[keep], labels[keep], normals[keep]
    if return_normals:
        return points, labels, normals
    return points, labels


__all__ = [
    "D415_640X480",
    "TABLE_LABEL",
    "Intrinsics",
    "RenderedCloud",
    "SyntheticObject",
    "SyntheticScene",
    "box_on_box",
    "camera_pose_looking_at",
    "cylinder_leaning_on_box",
    "default_eye",
    "make_box",
    "make_cylinder",
    "make_pyramid",
    "make_sphere",
    "pose",
    "render_depth",
    "render_point_cloud",
    "sample_surface",
    "single_box",
    "single_sphere",
    "standard_scene",
    "two_boxes_touching",
]
