"""A picture of a plan: the cloud and its top grasps as gripper outlines, coloured by score.

``render_plan(path, points, response)`` writes a PNG of two panels side by side, with a
colour bar for the grasps' ``score`` on the right:

- the camera's view: a pinhole projection from the request's camera pose
  (T_frame_camera, OpenCV optical axes: z forward, x right, y down), or, without one,
  from a default viewpoint above and in front of the scene (on the -x side, where the
  robot stands, ``DEFAULT_VIEW_ELEVATION_DEG`` up, as the synthetic scenes' camera);
- from above: an orthographic view down the support plane's normal (the cloud frame's
  z when the plan found no plane), with the objects' ids at their centroids.

Each grasp is drawn as the wire-frame of the gripper's collision boxes (two fingers and
the palm, ``GripperGeometry.collision_boxes`` at the grasp's opening) placed at its
pose, so what is drawn is the volume the planner checked for collisions. The cloud is
grey, so the colours belong to the grasps alone; the best grasp is drawn last (on top).

matplotlib renders with its Agg backend (``Figure`` + ``FigureCanvasAgg``: no display,
no pyplot state). It comes with the ``sim`` extra; the server image has none, and this
module still imports there (``graspd serve`` shares the console script): rendering
then raises ``RuntimeError`` saying what to install.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from service.core.gripper import GripperGeometry
from service.core.transform import Transform
from service.serving.formats import GraspPoses, vec3

try:
    from matplotlib import colormaps
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.cm import ScalarMappable
    from matplotlib.collections import LineCollection
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure
except ModuleNotFoundError as exc:  # the serving image: only --show needs matplotlib
    MATPLOTLIB_MISSING: str | None = f"--show needs matplotlib ({exc}); install graspd with the sim extra"
else:
    MATPLOTLIB_MISSING = None

# Figure layout, fixed so that a reader of the PNG (a test, a person) knows where each panel is:
# rectangles (left, bottom, width, height) in figure fractions, bottom-left origin.
FIGURE_SIZE_IN = (12.0, 6.0)
DPI = 100
IMAGE_SIZE_PX = (int(FIGURE_SIZE_IN[0] * DPI), int(FIGURE_SIZE_IN[1] * DPI))  # (width, height)
PANEL_RECTS: dict[str, tuple[float, float, float, float]] = {
    "camera": (0.02, 0.05, 0.44, 0.83),
    "top": (0.50, 0.08, 0.38, 0.80),
}
COLORBAR_RECT = (0.92, 0.15, 0.015, 0.66)

COLORMAP = "viridis"  # no grey in it, so grasp pixels never look like cloud pixels
# The cloud in greys by height above the support plane: the table light, the tops of objects dark.
CLOUD_GREY_RANGE = (0.78, 0.25)
FINGER_LINE_WIDTH = 1.8
PALM_LINE_WIDTH = 0.8  # thinner: the palm is the biggest box and would hide the fingers
MAX_CLOUD_POINTS = 40_000  # drawn; a bigger cloud is thinned evenly (the picture cannot show more)
DEFAULT_SHOW_GRASPS = 10
DEFAULT_VIEW_ELEVATION_DEG = 50.0
# Default viewpoint distance from the scene centre, in multiples of the cloud's radius (its
# 90th-percentile distance from the centre): far enough to see it all, near enough for perspective.
DEFAULT_VIEW_DISTANCE = 2.5
NEAR_PLANE_M = 0.01  # points closer to the camera than this (or behind it) are not drawn

# Corner indices of the 12 edges of a box whose 8 corners are ordered by the bits (x, y, z) of 0..7.
BOX_EDGES = np.array([(a, b) for a in range(8) for b in range(8) if a < b and bin(a ^ b).count("1") == 1])


def box_corners(lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """(8, 3) corners of an axis-aligned box, corner i taking x, y, z from ``upper`` where bit 0, 1, 2 of i is set."""
    bits = (np.arange(8)[:, None] >> np.arange(3)) & 1
    return np.where(bits == 1, upper, lower)


def gripper_segments(grasps: GraspPoses, gripper: GripperGeometry) -> np.ndarray:
    """(N, 36, 2, 3) line segments in the cloud frame: the 12 edges of each of the gripper's 3 collision boxes."""
    segments = np.zeros((len(grasps), 3 * len(BOX_EDGES), 2, 3))
    for i in range(len(grasps)):
        boxes = gripper.collision_boxes(float(grasps.width[i]))
        in_grasp = np.concatenate([box_corners(lower, upper)[BOX_EDGES] for lower, upper in boxes])
        segments[i] = in_grasp @ grasps.rotation[i].T + grasps.position[i]
    return segments


def support_plane(response: Mapping[str, Any]) -> tuple[np.ndarray, float]:
    """(unit normal pointing up, offset d) of the plan's support plane n . p + d = 0; the frame's
    z = 0 plane when the plan has none."""
    plane = response.get("support_plane") or {}
    normal = np.array([float(plane.get(k, 0.0)) for k in "abc"])
    norm = float(np.linalg.norm(normal))
    if norm < 1e-9:
        return np.array([0.0, 0.0, 1.0]), 0.0
    return normal / norm, float(plane.get("d", 0.0)) / norm


def cloud_greys(points: np.ndarray, up: np.ndarray, offset: float) -> np.ndarray:
    """(N, 3) grey RGB per point by its height above the plane, up to the cloud's 98th-percentile height."""
    height = points @ up + offset
    top = max(float(np.percentile(height, 98)) if len(height) else 0.0, 1e-3)
    light, dark = CLOUD_GREY_RANGE
    grey = light + (dark - light) * np.clip(height / top, 0.0, 1.0)
    return np.repeat(grey[:, None], 3, axis=1)


def horizontal_axes(up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit axes across ``up``: the frame's x laid flat (its y if x is nearly vertical), then up × that."""
    for axis in (np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])):
        flat = axis - np.dot(axis, up) * up
        if np.linalg.norm(flat) > 0.1:
            right = flat / np.linalg.norm(flat)
            return right, np.cross(up, right)
    raise AssertionError("x and y cannot both be nearly parallel to a unit vector")


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> Transform:
    """T_frame_camera of a camera at ``eye`` looking at ``target``, OpenCV optical axes, image 'up' along ``up``."""
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return Transform.from_matrix(_matrix(np.column_stack([right, down, forward]), eye))


def default_camera(points: np.ndarray, up: np.ndarray) -> Transform:
    """A viewpoint above and in front of the scene (the -x side), looking at its centre."""
    centre = np.median(points, axis=0)
    radius = float(np.percentile(np.linalg.norm(points - centre, axis=1), 90)) if len(points) else 0.5
    front, _ = horizontal_axes(up)
    elevation = np.radians(DEFAULT_VIEW_ELEVATION_DEG)
    direction = -np.cos(elevation) * front + np.sin(elevation) * up
    return look_at(centre + DEFAULT_VIEW_DISTANCE * max(radius, 0.05) * direction, centre, up)


def camera_transform(camera_pose: Mapping[str, Any]) -> Transform:
    """A ``Pose`` dict (position [x, y, z] or {"x", ...}; orientation [x, y, z, w] or {...}, unset =
    identity) as a ``Transform``."""
    position = camera_pose.get("position") or {}
    orientation = camera_pose.get("orientation")
    xyz = vec3(position) if isinstance(position, Mapping) else tuple(float(v) for v in position)
    if orientation is None or (isinstance(orientation, Mapping) and not orientation):
        return Transform(translation=xyz)
    if isinstance(orientation, Mapping):
        quat = [float(orientation.get(k, 0.0)) for k in ("x", "y", "z", "w")]
    else:
        quat = [float(v) for v in orientation]
    if len(quat) != 4 or np.linalg.norm(quat) < 1e-9:
        raise ValueError(f"camera_pose.orientation: expected a unit quaternion [x, y, z, w], got {orientation}")
    return Transform.from_quat_xyzw(quat, xyz)


def project_camera(points: np.ndarray, T_frame_camera: Transform) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points -> (plot coordinates (N, 2): x/z right, -y/z up; depth z (N,); in front of the near plane (N,))."""
    in_camera = T_frame_camera.inverse().apply(np.asarray(points, dtype=np.float64).reshape(-1, 3))
    z = in_camera[:, 2]
    safe = np.where(z > NEAR_PLANE_M, z, 1.0)
    return np.column_stack([in_camera[:, 0] / safe, -in_camera[:, 1] / safe]), z, z > NEAR_PLANE_M


def project_top(points: np.ndarray, right: np.ndarray, forward: np.ndarray) -> np.ndarray:
    """Points -> (N, 2) coordinates along the two horizontal axes (m)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return np.column_stack([points @ right, points @ forward])


def _matrix(rotation: np.ndarray, position: np.ndarray) -> np.ndarray:
    matrix = np.eye(4)
    matrix[:3, :3] = rotation
    matrix[:3, 3] = position
    return matrix


def _thinned(points: np.ndarray) -> np.ndarray:
    step = max(1, int(np.ceil(len(points) / MAX_CLOUD_POINTS)))
    return points[::step]


def _axis_name(axis: np.ndarray) -> str:
    """'x', '-y', ... when ``axis`` is a frame axis, else 'along the table'."""
    index = int(np.argmax(np.abs(axis)))
    if abs(axis[index]) < 0.999:
        return "along the table"
    return ("" if axis[index] > 0 else "-") + "xyz"[index]


def score_norm(scores: np.ndarray) -> Normalize:
    """The colour scale: the shown grasps' score range (widened a little when they are all equal)."""
    if len(scores) == 0:
        return Normalize(0.0, 1.0)
    low, high = float(np.min(scores)), float(np.max(scores))
    if high - low < 1e-6:
        low, high = low - 0.01, high + 0.01
    return Normalize(low, high)


def render_plan(
    path: Path,
    points: np.ndarray,
    response: Mapping[str, Any],
    gripper: GripperGeometry,
    *,
    camera_pose: Mapping[str, Any] | None = None,
    top: int = DEFAULT_SHOW_GRASPS,
    title: str | None = None,
) -> Path:
    """Write the picture of ``response`` (its ``top`` best grasps) over ``points`` (N, 3, the cloud frame) to ``path``.

    ``gripper`` is the geometry planned with (``client.formats.plan_gripper``);
    ``camera_pose`` the request's T_frame_camera (a ``Pose`` dict), None for the default view.
    """
    if MATPLOTLIB_MISSING is not None:
        raise RuntimeError(MATPLOTLIB_MISSING)
    if top < 1:
        raise ValueError(f"top: must be >= 1, got {top}")
    points = _thinned(np.asarray(points, dtype=np.float64).reshape(-1, 3))
    grasps_all = GraspPoses.from_response(response)
    grasps = grasps_all.first(top)
    shown = len(grasps)
    segments = gripper_segments(grasps, gripper)[::-1]  # the best last, on top
    norm = score_norm(grasps.score)
    cmap = colormaps[COLORMAP]
    colours = np.repeat(cmap(norm(grasps.score[::-1])), segments.shape[1], axis=0)
    # gripper_segments lists each grasp's finger edges first, then the palm's 12.
    palm = np.tile(np.arange(segments.shape[1]) >= 2 * len(BOX_EDGES), len(segments))
    widths = np.where(palm, PALM_LINE_WIDTH, FINGER_LINE_WIDTH)
    flat_segments = segments.reshape(-1, 2, 3)
    up, offset = support_plane(response)
    greys = cloud_greys(points, up, offset)
    right, forward = horizontal_axes(up)
    from_pose = camera_pose is not None
    T_frame_camera = camera_transform(camera_pose) if camera_pose is not None else default_camera(points, up)

    figure = Figure(figsize=FIGURE_SIZE_IN, dpi=DPI, facecolor="white")
    FigureCanvasAgg(figure)
    camera_ax = figure.add_axes(PANEL_RECTS["camera"])
    uv, depth, visible = project_camera(points, T_frame_camera)
    far_first = np.flatnonzero(visible)[np.argsort(-depth[visible])]  # the near points cover the far ones
    camera_ax.scatter(uv[far_first, 0], uv[far_first, 1], s=1.5, c=greys[far_first], linewidths=0, rasterized=True)
    seg_uv, _, seg_visible = project_camera(flat_segments.reshape(-1, 3), T_frame_camera)
    keep = seg_visible.reshape(-1, 2).all(axis=1)
    camera_ax.add_collection(
        LineCollection(list(seg_uv.reshape(-1, 2, 2)[keep]), colors=colours[keep], linewidths=widths[keep])
    )
    camera_ax.set_aspect("equal", adjustable="datalim")
    camera_ax.autoscale_view()
    camera_ax.set_xticks([])
    camera_ax.set_yticks([])
    camera_ax.set_title("camera view" if from_pose else "default view (above, in front)")

    top_ax = figure.add_axes(PANEL_RECTS["top"])
    low_first = np.argsort(points @ up)  # the tops cover what is below them
    cloud_xy = project_top(points, right, forward)[low_first]
    top_ax.scatter(cloud_xy[:, 0], cloud_xy[:, 1], s=1.5, c=greys[low_first], linewidths=0, rasterized=True)
    seg_xy = project_top(flat_segments.reshape(-1, 3), right, forward).reshape(-1, 2, 2)
    top_ax.add_collection(LineCollection(list(seg_xy), colors=colours, linewidths=widths))
    for obj in response.get("objects") or []:
        centre = np.asarray(vec3(obj.get("centroid")))
        top_ax.annotate(
            str(obj.get("id", 0)),
            project_top(centre, right, forward)[0],
            fontsize=9,
            ha="center",
            va="center",
            bbox={"boxstyle": "round,pad=0.15", "facecolor": "white", "edgecolor": "none", "alpha": 0.75},
        )
    top_ax.set_aspect("equal", adjustable="datalim")
    top_ax.autoscale_view()
    top_ax.set_xlabel(f"{_axis_name(right)} (m)")
    top_ax.set_ylabel(f"{_axis_name(forward)} (m)")
    top_ax.set_title("from above")

    colorbar_ax = figure.add_axes(COLORBAR_RECT)
    figure.colorbar(ScalarMappable(norm=norm, cmap=cmap), cax=colorbar_ax, label="grasp score")
    frame = response.get("frame", "base")
    figure.suptitle(title or f"best {shown} of {len(grasps_all)} grasps, frame {frame!r}", fontsize=12)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=DPI, format="png")
    return path


def shown_colours(response: Mapping[str, Any], top: int = DEFAULT_SHOW_GRASPS) -> np.ndarray:
    """(K, 3) RGB in [0, 1] of the grasps ``render_plan`` draws for ``response``: what to look for in the PNG."""
    if MATPLOTLIB_MISSING is not None:
        raise RuntimeError(MATPLOTLIB_MISSING)
    scores = GraspPoses.from_response(response).score[:top]
    return np.asarray(colormaps[COLORMAP](score_norm(scores)(scores)))[:, :3]


def panel_boxes_px() -> dict[str, tuple[int, int, int, int]]:
    """Each panel's (and the colour bar's) pixel box in the PNG: (left, top, right, bottom), top-left origin."""
    width, height = IMAGE_SIZE_PX
    rects: Sequence[tuple[str, tuple[float, float, float, float]]] = [*PANEL_RECTS.items(), ("colorbar", COLORBAR_RECT)]
    return {
        name: (
            int(left * width),
            int((1 - bottom - h) * height),
            int((left + w) * width),
            int((1 - bottom) * height),
        )
        for name, (left, bottom, w, h) in rects
    }
