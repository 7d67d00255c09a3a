"""The PyBullet GUI's view of the cell, and the planned grasp drawn in it.

Only ``BaxterCell`` in GUI mode calls the set-up (``hide_panels`` while it loads,
``aim_camera`` once it is built); DIRECT mode never gets here.

The grasp is drawn as debug lines in the world frame: the outline of the gripper's
collision boxes (``service.core.gripper``, Baxter's electric gripper: the finger on
-y, the finger on +y, the palm; grasp frame x = approach, y = closing, origin
between the fingertips) at the grasp's width, and the approach as an arrow that
ends between the fingertips. A ``GraspDrawing`` replaces its previous grasp.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet
from pybullet_utils import bullet_client

from service.core.gripper import BAXTER_ELECTRIC, GripperGeometry
from service.core.transform import Transform

GRASP_RGB = (0.0, 1.0, 0.0)  # the gripper outline: a green found nowhere else in the cell
APPROACH_RGB = (1.0, 0.0, 1.0)
LINE_WIDTH = 3.0  # pixels
APPROACH_LENGTH = 0.25  # m: the arrow starts this far back along the approach, well behind the palm
ARROW_HEAD = 0.03  # m

# The panels PyBullet's GUI opens with: the explorer and parameter sidebars, and the
# previews of the synthetic camera's RGB, depth and segmentation images (each one more
# render pass on a software GL).
PANELS = (
    pybullet.COV_ENABLE_GUI,
    pybullet.COV_ENABLE_RGB_BUFFER_PREVIEW,
    pybullet.COV_ENABLE_DEPTH_BUFFER_PREVIEW,
    pybullet.COV_ENABLE_SEGMENTATION_MARK_PREVIEW,
)

# A box's 12 edges as pairs of corner indices, corner i = (x, y, z) bits of i (0: lower, 1: upper).
BOX_EDGES = tuple((i, i | bit) for i in range(8) for bit in (1, 2, 4) if not i & bit)


@dataclass(frozen=True)
class CameraView:
    """The GUI camera about its target: m and degrees. Yaw 90 looks from +x towards the
    robot (at the origin, facing +x), so the arms reach into the view from its far side;
    at this distance and pitch the 1 m x 0.6 m table fills most of the 4:3 window, with
    a margin for the lift and the carry."""

    distance: float = 0.46
    yaw_deg: float = 90.0
    pitch_deg: float = -68.0


def hide_panels(p: bullet_client.BulletClient) -> None:
    """Hide the GUI's panels, drop shadows (a second render pass per frame) and stop
    rendering until ``aim_camera``: with rendering on, loading Baxter is several times
    slower on a software GL."""
    for flag in PANELS:
        p.configureDebugVisualizer(flag, 0)
    p.configureDebugVisualizer(pybullet.COV_ENABLE_SHADOWS, 0)
    p.configureDebugVisualizer(pybullet.COV_ENABLE_RENDERING, 0)


def aim_camera(p: bullet_client.BulletClient, target: np.ndarray, view: CameraView = CameraView()) -> None:
    """Point the GUI camera at ``target`` (world, m) and render again."""
    p.resetDebugVisualizerCamera(view.distance, view.yaw_deg, view.pitch_deg, [float(v) for v in target])
    p.configureDebugVisualizer(pybullet.COV_ENABLE_RENDERING, 1)


def box_segments(lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """The 12 edges of the axis-aligned box ``lower``-``upper``: (12, 2, 3)."""
    bits = np.arange(8)[:, None] >> np.arange(3) & 1
    corners = np.where(bits == 1, upper, lower)
    return np.array([[corners[a], corners[b]] for a, b in BOX_EDGES])


def gripper_segments(width: float, gripper: GripperGeometry = BAXTER_ELECTRIC) -> np.ndarray:
    """The edges of the gripper's fingers and palm at opening ``width`` (m), grasp frame: (36, 2, 3)."""
    return np.concatenate([box_segments(lower, upper) for lower, upper in gripper.collision_boxes(width)])


def approach_segments(length: float = APPROACH_LENGTH, head: float = ARROW_HEAD) -> np.ndarray:
    """An arrow along +x (the approach) from ``-length`` to the origin, its head in the
    x-y (closing) plane, grasp frame: (3, 2, 3)."""
    tip = np.zeros(3)
    return np.array(
        [
            [[-length, 0.0, 0.0], tip],
            [[-head, -head / 2, 0.0], tip],
            [[-head, head / 2, 0.0], tip],
        ]
    )


class GraspDrawing:
    """The grasp drawn in a GUI client's view; drawing the next one replaces the lines
    of the last (``replaceItemUniqueId``, no flicker and half the calls of remove + add)."""

    def __init__(self, p: bullet_client.BulletClient, gripper: GripperGeometry = BAXTER_ELECTRIC) -> None:
        self.p = p
        self.gripper = gripper
        self.items: list[int] = []

    def draw(self, T_world_grasp: Transform, width: float) -> None:
        """Draw the gripper at ``T_world_grasp`` opened to ``width`` (m; the gripper's
        full opening when the planner gave none) and its approach."""
        width = width if width > 0 else self.gripper.max_width
        outline, approach = gripper_segments(width, self.gripper), approach_segments()
        segments = np.concatenate([outline, approach])
        colors = [GRASP_RGB] * len(outline) + [APPROACH_RGB] * len(approach)
        world = T_world_grasp.apply(segments.reshape(-1, 3)).reshape(segments.shape)
        if len(self.items) != len(world):
            self.clear()
        previous = self.items or [-1] * len(world)
        self.items = [
            self.p.addUserDebugLine(
                a.tolist(), b.tolist(), lineColorRGB=color, lineWidth=LINE_WIDTH, replaceItemUniqueId=item
            )
            for (a, b), color, item in zip(world, colors, previous)
        ]

    def clear(self) -> None:
        for item in self.items:
            self.p.removeUserDebugItem(item)
        self.items = []
