"""The segmentation's colour cue (``segment.color_distance``; clouds with rgb).

Two boxes of the same size side by side, flush (coplanar tops and fronts), which the
geometry alone cannot tell apart (LCCP's stated limit): with colours that differ they
are two objects, without colour, with one colour for both, or with the cue switched
off, one. One colour everywhere plans exactly as no colour (the coloured voxel grid
keeps the same points), so the cue costs geometry nothing. Shading (the same colour
darker on faces turned from the light) does not part an object. End to end the same over
REST and gRPC, with and without rgb on the wire.
"""

from __future__ import annotations

import numpy as np
import pytest

from client.graspd_client import pose_from_transform
from service.core.params import FilterParams, PlanOptions, SegmentParams
from service.core.transform import Transform
from service.pipeline.filtering import filter_cloud
from service.pipeline.run import plan
from service.scenes import synthetic

PALETTE = {synthetic.TABLE_LABEL: (128, 128, 128), 0: (200, 30, 30), 1: (30, 30, 200)}
# Small enough for the suite's server limit of 20,000 points.
SMALL = synthetic.Intrinsics(width=160, height=120, fx=154.0, fy=154.0, cx=80.0, cy=60.0)


def _flush_boxes(intrinsics: synthetic.Intrinsics = synthetic.D415_640X480) -> synthetic.RenderedCloud:
    scene = synthetic.two_boxes_touching(size_a=(0.05, 0.06, 0.05), size_b=(0.05, 0.06, 0.05), recess=0.0)
    return synthetic.render_point_cloud(scene, intrinsics=intrinsics)


def _colors(view: synthetic.RenderedCloud) -> np.ndarray:
    return np.array([PALETTE[int(label)] for label in view.labels], dtype=np.uint8)


@pytest.fixture(scope="module")
def view() -> synthetic.RenderedCloud:
    return _flush_boxes()


def test_colour_parts_two_flush_boxes_that_geometry_joins(view) -> None:
    options = PlanOptions(camera_pose=Transform.from_matrix(view.T_world_camera))
    geometry = plan(view.points_world, options)
    colour = plan(view.points_world, options, rgb=_colors(view))
    off = plan(view.points_world, PlanOptions(camera_pose=options.camera_pose, segment=SegmentParams(color_distance=0)))
    assert len(geometry.objects) == 1 and len(off.objects) == 1
    assert len(colour.objects) == 2
    # each part is one box: its centroid within a box's half width of that box's true centre
    truth = [view.points_world[view.labels == label].mean(axis=0) for label in (0, 1)]
    for obj in colour.objects:
        assert min(np.linalg.norm(obj.centroid[:2] - t[:2]) for t in truth) < 0.015, obj.centroid
    assert set(colour.grasps.object_ids.tolist()) == {o.id for o in colour.objects}


def test_one_colour_everywhere_plans_exactly_as_no_colour(view) -> None:
    options = PlanOptions(camera_pose=Transform.from_matrix(view.T_world_camera))
    grey = np.full((len(view.points_world), 3), 120, dtype=np.uint8)
    plain, coloured = plan(view.points_world, options), plan(view.points_world, options, rgb=grey)
    np.testing.assert_array_equal(plain.grasps.array, coloured.grasps.array)
    filtered = filter_cloud(view.points_world.astype(float), FilterParams(), _colors(view))
    np.testing.assert_array_equal(filtered.points, filter_cloud(view.points_world.astype(float), FilterParams()).points)
    assert filtered.colors is not None and filtered.colors.shape == filtered.points.shape


def test_rgb_on_both_transports_parts_the_boxes(rest_client, grpc_client) -> None:
    small = _flush_boxes(SMALL)
    pose = pose_from_transform(small.T_world_camera)
    for client in (rest_client, grpc_client):
        without = client.plan(small.points_world, camera_pose=pose)
        with_rgb = client.plan(small.points_world, camera_pose=pose, rgb=_colors(small))
        assert (len(without["objects"]), len(with_rgb["objects"])) == (1, 2), client


def test_shading_does_not_part_one_colour_but_hue_does(view) -> None:
    """Faces lit differently (tops bright, sides at 55%, as a renderer or a room's light
    shades them) are one colour to the cue: its chromaticity. Their hue still parts the boxes
    under sensor-like noise (2% a channel)."""
    options = PlanOptions(camera_pose=Transform.from_matrix(view.T_world_camera))
    z = view.points_world[:, 2]
    tops = np.zeros(len(z), dtype=bool)
    for label in (0, 1):
        mine = view.labels == label
        tops[mine] = z[mine] > z[mine].max() - 0.003
    light = np.where(tops, 1.0, 0.55)[:, None]
    noise = np.random.default_rng(0).normal(0.0, 0.02 * 255, (len(z), 3))

    def shaded(colours: np.ndarray) -> np.ndarray:
        return np.clip(np.round(colours * light + noise), 0, 255).astype(np.uint8)

    one_red = np.full((len(z), 3), PALETTE[0], dtype=np.float64)
    raw_rgb_distance = np.linalg.norm(np.subtract(PALETTE[0], np.multiply(PALETTE[0], 0.55)) / 255)
    assert raw_rgb_distance > 2 * SegmentParams().color_distance  # what comparing raw RGB would cut at
    assert len(plan(view.points_world, options, rgb=shaded(one_red)).objects) == 1
    two_hues = _colors(view).astype(np.float64)
    assert len(plan(view.points_world, options, rgb=shaded(two_hues)).objects) == 2
