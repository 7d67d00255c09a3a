"""``graspd plan CLOUD --show plan.png`` against the real server on loopback: the picture has both
panels, and the grasps are drawn in them (pixels of the grasps' colours), so a blank plot fails."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from loopback import TEST_MAX_POINTS, Server
from matplotlib.image import imread

from client import plan_cli, show
from client.formats import plan_gripper
from client.graspd_client import RestClient
from service.core.transform import Transform
from service.scenes import synthetic

# The standard scene seen by a quarter-resolution D415 (160x120): under the test server's point limit.
VIEW = synthetic.Intrinsics(width=160, height=120, fx=154.0, fy=154.0, cx=80.0, cy=60.0)
# A pixel "has a grasp's colour" when every channel is this close to one of them; and it is no grey
# (the cloud's colours), whose channels are all equal.
COLOUR_TOLERANCE = 0.05
MIN_CHROMA = 0.08
# Enough such pixels that a few stray ones (a legend, antialiasing) cannot pass for a drawn grasp.
MIN_GRASP_PIXELS = 200
CLI_TIMEOUT_S = 180


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """The standard scene saved as .npy (base frame), and the camera pose it was seen from."""
    rendered = synthetic.render_point_cloud(synthetic.standard_scene(0), intrinsics=VIEW)
    assert len(rendered.points_world) < TEST_MAX_POINTS
    path = tmp_path_factory.mktemp("scene") / "standard_0.npy"
    np.save(path, rendered.points_world)
    T = Transform.from_matrix(rendered.T_world_camera)
    return path, {"position": T.translation.tolist(), "orientation": T.quat_xyzw().tolist()}


def grasp_pixels(image: np.ndarray, colours: np.ndarray, box: tuple[int, int, int, int]) -> int:
    """How many pixels in ``box`` (left, top, right, bottom) have one of ``colours``."""
    left, top, right, bottom = box
    rgb = image[top:bottom, left:right, :3].reshape(-1, 1, 3)
    near = (np.abs(rgb - colours[None, :, :]).max(axis=2) <= COLOUR_TOLERANCE).any(axis=1)
    chroma = rgb[:, 0].max(axis=1) - rgb[:, 0].min(axis=1)
    return int(np.count_nonzero(near & (chroma >= MIN_CHROMA)))


def check_picture(png: Path, response: dict[str, Any], top: int) -> None:
    assert png.exists()
    image = imread(png)
    width, height = show.IMAGE_SIZE_PX
    assert image.shape[:2] == (height, width)
    colours = show.shown_colours(response, top)
    assert len(colours) == min(top, len(response["grasps"])) > 0
    boxes = show.panel_boxes_px()
    for panel in ("camera", "top"):
        found = grasp_pixels(image, colours, boxes[panel])
        assert found >= MIN_GRASP_PIXELS, f"{panel} panel: {found} pixels of the grasps' colours"


def test_plan_show_draws_the_grasps_from_the_camera_and_from_above(
    server: Server, scene: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    cloud, camera_pose = scene
    png, saved = tmp_path / "plan.png", tmp_path / "plan.json"
    command = [sys.executable, "-m", "client.cli", "plan", str(cloud), "--server", server.grpc_target]
    command += ["--camera-pose", json.dumps(camera_pose), "--show", str(png), "--show-grasps", "8"]
    command += ["--json", str(saved), "--top", "3"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=CLI_TIMEOUT_S)
    assert done.returncode == 0, done.stderr
    assert f"saved {png}" in " ".join(done.stdout.split())
    check_picture(png, json.loads(saved.read_text()), top=8)


def test_show_without_a_camera_pose_uses_the_default_view(
    server: Server, scene: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    cloud, _ = scene
    points = np.load(cloud)
    with RestClient(server.http_url, timeout=60.0) as client:
        response = client.plan(points)
    png = show.render_plan(tmp_path / "default.png", points, response, plan_gripper(response))
    check_picture(png, response, top=show.DEFAULT_SHOW_GRASPS)


def test_show_grasps_must_be_positive(scene: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    cloud, _ = scene
    assert plan_cli.main([str(cloud), "--show", str(tmp_path / "x.png"), "--show-grasps", "0"]) == 2
    assert not (tmp_path / "x.png").exists()
