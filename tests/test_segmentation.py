"""Instance segmentation on synthetic scenes, prepared the way the pipeline prepares a cloud.

Every cloud goes through the pipeline's own steps: 5 mm voxel grid, points less
than ``min_height`` above the table dropped (the synthetic world frame, table top
at z = 0 and z up, is a table frame already), the paper's outlier rule, then
normals from ``service.pipeline.normals.estimate_normals``. Ground truth for a voxel
centroid is the label of the nearest raw point.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import replace
from typing import cast

import numpy as np
import pytest
from scipy.spatial import cKDTree

from service.core.errors import InvalidArgument
from service.core.params import FilterParams, SegmentMethod, SegmentParams
from service.pipeline.filtering import remove_outliers, voxel_downsample
from service.pipeline.normals import estimate_normals
from service.pipeline.segmentation import body_labels, filter_segments, meeting_depth, segment_instances
from service.scenes import synthetic

PARAMS = SegmentParams()
DBSCAN = replace(PARAMS, method="dbscan")
MIN_SCORE = 0.9

CONTACT_SCENES: dict[str, Callable[[], synthetic.SyntheticScene]] = {
    "two_boxes_touching": synthetic.two_boxes_touching,
    "box_on_box": synthetic.box_on_box,
    "cylinder_leaning_on_box": synthetic.cylinder_leaning_on_box,
}


def _prepare(
    points: np.ndarray, labels: np.ndarray, camera_position: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points, normals, ground-truth labels) as ``plan()`` hands them to segmentation."""
    points = np.asarray(points, dtype=np.float64)
    down = voxel_downsample(points, FilterParams().voxel_size)
    truth = labels[cKDTree(points).query(down)[1]]
    above = down[:, 2] > PARAMS.min_height
    down, truth = down[above], truth[above]
    keep = remove_outliers(down, FilterParams())
    down, truth = down[keep], truth[keep]
    normals = estimate_normals(down, PARAMS.normal_radius, camera_position)
    return down, normals, truth


def single_view(
    scene: synthetic.SyntheticScene, noise_std: float = 0.0, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One D415 view from the default camera; normals turned towards the camera."""
    cloud = synthetic.render_point_cloud(scene, noise_std=noise_std, rng=np.random.default_rng(seed))
    return _prepare(cloud.points_world, cloud.labels, cloud.camera_position)


def full_surface(
    scene: synthetic.SyntheticScene, true_orientation: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every face but the ones in contact (which no sensor sees), 3 mm sampling.

    With no camera, ``estimate_normals`` orients by a table-top heuristic that
    turns the underside of a tilted cylinder inwards; segmentation needs outward
    normals, so by default each estimated normal is turned to agree with the
    mesh's true outward normal (its direction is still the estimate's)."""
    points, labels, true_normals = synthetic.sample_surface(
        scene, spacing=0.003, return_normals=True, contact_distance=0.001
    )
    down, normals, truth = _prepare(points, labels, None)
    if true_orientation:
        reference = true_normals[cKDTree(points).query(down)[1]]
        normals = np.where(((normals * reference).sum(axis=1) < 0)[:, None], -normals, normals)
    return down, normals, truth


def instance_scores(truth: np.ndarray, predicted: np.ndarray) -> tuple[int, float, float]:
    """(instances, min completeness, min purity).

    completeness: for each true object, the share of its points in its main
    segment (points labelled -1 count against it); purity: for each segment, the
    share of its points from its main object."""
    objects = np.unique(truth[truth >= 0])
    segments = np.unique(predicted[predicted >= 0])
    completeness = []
    for obj in objects:
        mine = predicted[truth == obj]
        mine = mine[mine >= 0]
        completeness.append(np.bincount(mine).max() / (truth == obj).sum() if len(mine) else 0.0)
    purity = []
    for seg in segments:
        theirs = truth[predicted == seg]
        theirs = theirs[theirs >= 0]
        purity.append(np.bincount(theirs).max() / (predicted == seg).sum() if len(theirs) else 0.0)
    return len(segments), float(min(completeness, default=0.0)), float(min(purity, default=0.0))


# --------------------------------------------------------------------------- touching objects


@pytest.mark.parametrize("name", sorted(CONTACT_SCENES))
@pytest.mark.parametrize("cloud", ["single_view", "full_surface"])
def test_convexity_separates_touching_objects(name: str, cloud: str) -> None:
    scene = CONTACT_SCENES[name]()
    points, normals, truth = single_view(scene) if cloud == "single_view" else full_surface(scene)
    labels = segment_instances(points, normals, PARAMS)
    count, completeness, purity = instance_scores(truth, labels)
    print(
        f"\n{name} {cloud} convexity: {count} instances, completeness {completeness:.3f}, "
        f"purity {purity:.3f} ({len(points)} points)"
    )
    assert count == len(scene.objects)
    assert completeness >= MIN_SCORE
    assert purity >= MIN_SCORE


@pytest.mark.parametrize("name", sorted(CONTACT_SCENES))
@pytest.mark.parametrize("cloud", ["single_view", "full_surface"])
def test_dbscan_merges_touching_objects(name: str, cloud: str) -> None:
    scene = CONTACT_SCENES[name]()
    points, normals, truth = single_view(scene) if cloud == "single_view" else full_surface(scene)
    labels = segment_instances(points, normals, DBSCAN)
    count, completeness, purity = instance_scores(truth, labels)
    print(f"\n{name} {cloud} dbscan: {count} instances, completeness {completeness:.3f}, purity {purity:.3f}")
    assert count < len(scene.objects)


@pytest.mark.parametrize("name", sorted(CONTACT_SCENES))
@pytest.mark.parametrize("seed", [0, 1])
def test_convexity_with_depth_noise(name: str, seed: int) -> None:
    """1 mm gaussian depth noise, about a D415's at 0.65 m."""
    scene = CONTACT_SCENES[name]()
    points, normals, truth = single_view(scene, noise_std=0.001, seed=seed)
    count, completeness, purity = instance_scores(truth, segment_instances(points, normals, PARAMS))
    assert count == len(scene.objects)
    assert min(completeness, purity) >= MIN_SCORE


@pytest.mark.parametrize("name", ["two_boxes_touching", "box_on_box"])
def test_convexity_full_surface_with_heuristic_orientation(name: str) -> None:
    """Boxes need no help: ``estimate_normals``' own no-camera orientation is enough."""
    scene = CONTACT_SCENES[name]()
    points, normals, truth = full_surface(scene, true_orientation=False)
    count, completeness, purity = instance_scores(truth, segment_instances(points, normals, PARAMS))
    assert count == len(scene.objects)
    assert min(completeness, purity) >= MIN_SCORE


def test_contact_scene_variants() -> None:
    """Other heights, sizes, offsets and tilts of the same three contacts."""
    scenes = [
        synthetic.two_boxes_touching(size_b=(0.05, 0.06, 0.07)),
        synthetic.two_boxes_touching(size_a=(0.06, 0.08, 0.10), size_b=(0.04, 0.05, 0.04), recess=0.035),
        synthetic.box_on_box(offset_xy=(0.0, 0.0), yaw_upper=0.0),
        synthetic.box_on_box(offset_xy=(0.02, -0.01), yaw_upper=0.5),
        synthetic.cylinder_leaning_on_box(tilt_deg=30.0),
        synthetic.cylinder_leaning_on_box(tilt_deg=40.0, radius=0.02),
    ]
    for scene in scenes:
        for points, normals, truth in (single_view(scene), full_surface(scene)):
            count, completeness, purity = instance_scores(truth, segment_instances(points, normals, PARAMS))
            assert count == len(scene.objects), scene.name
            assert min(completeness, purity) >= MIN_SCORE, (scene.name, completeness, purity)


# --------------------------------------------------------------------------- concave objects

NO_MERGE = replace(PARAMS, merge_concave_depth=0.0)


@pytest.mark.parametrize("noise", [0.0, 0.001])
def test_a_concave_object_is_kept_whole(noise: float) -> None:
    """Two overlapping spheres (a waist 4.4 mm under the lobes' hull) meet at a crease
    whose normals are 65 degrees apart: the convexity test cuts the object there, and
    the concave-piece merge puts it back together."""
    points, normals, truth = single_view(synthetic.peanut(), noise_std=noise)
    assert instance_scores(truth, segment_instances(points, normals, NO_MERGE))[0] == 2
    count, completeness, purity = instance_scores(truth, segment_instances(points, normals, PARAMS))
    assert count == 1
    assert completeness >= 0.99 and purity == 1.0


def test_a_concave_object_deeper_than_the_merge_depth_stays_in_pieces() -> None:
    """Lobes further apart: a 6.6 mm waist is more than the depth the merge forgives
    (``merge_concave_depth``), so the pieces stay apart, and a deeper setting joins them."""
    points, normals, truth = single_view(synthetic.peanut(separation=0.036))
    assert instance_scores(truth, segment_instances(points, normals, PARAMS))[0] == 2
    deeper = replace(PARAMS, merge_concave_depth=0.01)
    assert instance_scores(truth, segment_instances(points, normals, deeper))[0] == 1


@pytest.mark.parametrize("name", ["two_spheres_touching", *sorted(CONTACT_SCENES)])
@pytest.mark.parametrize("noise", [0.0, 0.002])
def test_touching_convex_objects_are_not_merged_as_pieces(name: str, noise: float) -> None:
    """Two objects meet at a deep groove or a step, which the merge leaves alone."""
    scene = getattr(synthetic, name)()
    points, normals, truth = single_view(scene, noise_std=noise)
    count, completeness, purity = instance_scores(truth, segment_instances(points, normals, PARAMS))
    assert count == len(scene.objects)
    assert min(completeness, purity) >= MIN_SCORE


def test_pieces_deeper_than_the_merge_are_one_body() -> None:
    """The deeper peanut stays two segments (above) but is one rigid body at the body depth:
    what the success model weighs; each piece its own body with the grouping off."""
    points, normals, _ = single_view(synthetic.peanut(separation=0.036))
    labels = segment_instances(points, normals, PARAMS)
    assert labels.max() == 1
    assert body_labels(points, normals, labels, PARAMS).tolist() == [0, 0]
    assert body_labels(points, normals, labels, replace(PARAMS, body_depth=0.0)).tolist() == [0, 1]
    # the painted lobes are two objects by colour, two bodies too
    center_x = synthetic.peanut(separation=0.036).objects[0].T_world_object[0, 3]
    two = np.where((points[:, 0] < center_x)[:, None], [0.8, 0.1, 0.1], [0.1, 0.1, 0.8])
    painted = segment_instances(points, normals, PARAMS, colors=two)
    assert body_labels(points, normals, painted, PARAMS, colors=two).tolist() == [0, 1]


@pytest.mark.parametrize("name", sorted(CONTACT_SCENES))
def test_objects_touching_at_a_step_are_separate_bodies(name: str) -> None:
    """A box beside or on another, a cylinder leaning on one: their meeting lies deeper
    under the pair's hull than the body depth, so each stays its own body."""
    scene = CONTACT_SCENES[name]()
    points, normals, _ = single_view(scene)
    labels = segment_instances(points, normals, PARAMS)
    assert len(set(body_labels(points, normals, labels, PARAMS).tolist())) == len(scene.objects)


def test_pieces_of_different_colours_are_not_merged() -> None:
    """The peanut's lobes painted red and blue are two objects by colour, whatever the
    shape says; one colour keeps it whole."""
    points, normals, truth = single_view(synthetic.peanut())
    center_x = synthetic.peanut().objects[0].T_world_object[0, 3]
    two = np.where((points[:, 0] < center_x)[:, None], [0.8, 0.1, 0.1], [0.1, 0.1, 0.8])
    assert segment_instances(points, normals, PARAMS, colors=two).max() == 1
    one = np.tile([0.8, 0.1, 0.1], (len(points), 1))
    assert segment_instances(points, normals, PARAMS, colors=one).max() == 0


def test_meeting_depth_is_the_dent_under_the_hull() -> None:
    """Points on a sphere lie on their hull (depth 0); the bottom of a V-groove seen from
    its open side lies under the hull's top, though on the flanks' facets behind it; a
    flat patch has no hull (inf)."""
    rng = np.random.default_rng(0)
    sphere = rng.normal(size=(400, 3))
    sphere /= np.linalg.norm(sphere, axis=1, keepdims=True)
    assert meeting_depth(0.03 * sphere, 0.03 * sphere[:40], sphere[:40]) < 1e-9
    x, y = np.meshgrid(np.linspace(-0.03, 0.03, 31), np.linspace(0.0, 0.02, 11))
    groove = np.stack([x.ravel(), y.ravel(), 0.5 * np.abs(x.ravel())], axis=1)  # flanks rise 1.5 cm
    bottom = groove[np.abs(groove[:, 0]) < 1e-9]
    up = np.tile([0.0, 0.0, 1.0], (len(bottom), 1))
    assert meeting_depth(groove, bottom, up) == pytest.approx(0.015)
    flat = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    assert meeting_depth(flat, flat[:5], up[:5]) == float("inf")


# --------------------------------------------------------------------------- objects apart


@pytest.mark.parametrize("method", ["convexity", "dbscan"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_standard_scene_six_instances(method: str, seed: int) -> None:
    scene = synthetic.standard_scene(seed=seed)
    points, normals, truth = single_view(scene)
    labels = segment_instances(points, normals, replace(PARAMS, method=cast(SegmentMethod, method)))
    count, completeness, purity = instance_scores(truth, labels)
    assert count == 6
    assert completeness >= 0.98 and purity >= 0.98


@pytest.mark.parametrize("name", ["single_box", "single_sphere"])
def test_single_convex_object_is_one_instance(name: str) -> None:
    scene = getattr(synthetic, name)()
    for points, normals, _ in (single_view(scene), full_surface(scene)):
        labels = segment_instances(points, normals, PARAMS)
        assert labels.max() == 0
        assert (labels == 0).mean() > 0.99


def _timed(
    points: np.ndarray, normals: np.ndarray, params: SegmentParams, repeats: int = 3
) -> tuple[np.ndarray, float]:
    segment_instances(points, normals, params)
    start = time.perf_counter()
    for _ in range(repeats):
        labels = segment_instances(points, normals, params)
    return labels, (time.perf_counter() - start) / repeats


def test_segmentation_time_on_the_standard_scene() -> None:
    scene = synthetic.standard_scene(seed=0)
    cloud = synthetic.render_point_cloud(scene)
    points_world = cloud.points_world.astype(np.float64)
    lines = []
    for voxel_size in (0.005, 0.0025):
        points = voxel_downsample(points_world, voxel_size)
        points = points[points[:, 2] > PARAMS.min_height]
        normals = estimate_normals(points, PARAMS.normal_radius, cloud.camera_position)
        for params in (PARAMS, DBSCAN):
            labels, elapsed = _timed(points, normals, params)
            assert labels.max() + 1 == 6
            assert elapsed < 1.0  # generous; a few ms to a few tens of ms here
            lines.append(
                f"{params.method} {len(points)} points (voxel {voxel_size * 1e3:.1f} mm): {elapsed * 1e3:.1f} ms"
            )
    print("\n" + "\n".join(lines))


def test_thirty_objects_at_pipeline_density() -> None:
    """Five standard scenes side by side, each seen by its own camera, 5 mm voxels:
    ~8k points and 30 objects, all found by both methods."""
    parts = [
        single_view(synthetic.standard_scene(seed=k, center_xy=(0.6 + 0.7 * (k % 3), 0.6 * (k // 3)))) for k in range(5)
    ]
    points = np.concatenate([p[0] for p in parts])
    normals = np.concatenate([p[1] for p in parts])
    truth = np.concatenate([np.where(p[2] >= 0, p[2] + 10 * k, -1) for k, p in enumerate(parts)])
    for params in (PARAMS, DBSCAN):
        labels, elapsed = _timed(points, normals, params)
        count, completeness, purity = instance_scores(truth, labels)
        print(f"\n{params.method}: {len(points)} points, {count} instances, {elapsed * 1e3:.1f} ms")
        assert count == 30
        assert min(completeness, purity) >= 0.98
        assert elapsed < 2.0


# --------------------------------------------------------------------------- interface, filters


def test_interface_dtypes_and_empty_input() -> None:
    empty = segment_instances(np.zeros((0, 3)), np.zeros((0, 3)), PARAMS)
    assert empty.shape == (0,) and empty.dtype == np.int64
    points, normals, _ = single_view(synthetic.two_boxes_touching())
    for params in (PARAMS, DBSCAN):
        labels = segment_instances(points, normals, params)
        assert labels.shape == (len(points),) and labels.dtype == np.int64
        kept = np.unique(labels[labels >= 0])
        np.testing.assert_array_equal(kept, np.arange(len(kept)))  # renumbered 0..K-1


def test_filter_segments_keeps_by_height_and_size() -> None:
    params = replace(PARAMS, min_points=30, max_mean_height=0.2)
    rng = np.random.default_rng(0)

    def blob(count: int, height: float) -> np.ndarray:
        return np.column_stack([rng.uniform(0, 0.05, count), rng.uniform(0, 0.05, count), np.full(count, height)])

    points = np.concatenate([blob(31, 0.05), blob(30, 0.05), blob(100, 0.25), blob(50, 0.1), blob(5, 0.05)])
    labels = np.concatenate([np.full(31, 7), np.full(30, 3), np.full(100, 4), np.full(50, 9), np.full(5, -1)])
    out = filter_segments(points, labels, params)
    assert out.dtype == np.int64
    # 3: exactly min_points -> dropped ("more than min_points" is kept); 4: too high; -1 stays -1.
    expected = np.concatenate([np.full(31, 0), np.full(30, -1), np.full(100, -1), np.full(50, 1), np.full(5, -1)])
    np.testing.assert_array_equal(out, expected)
    np.testing.assert_array_equal(filter_segments(points, np.full(len(points), -1), params), np.full(len(points), -1))


def test_height_filter_drops_the_stacked_box() -> None:
    """Algorithm 1's height rule on a real segmentation: with segments required to
    have a mean height under 0.065 m, the upper box of a box on a box (mean
    height ~0.09 m) goes and the lower one (~0.045 m) stays."""
    scene = synthetic.box_on_box()
    points, normals, truth = single_view(scene)
    labels = segment_instances(points, normals, replace(PARAMS, max_mean_height=0.065))
    assert labels.max() == 0
    kept = truth[labels == 0]
    assert np.bincount(kept[kept >= 0]).argmax() == 0  # the lower box (id 0) stays
    assert (labels[truth == 1] == -1).mean() > 0.9


def test_step_tolerance_is_validated() -> None:
    with pytest.raises(InvalidArgument, match="step_tolerance"):
        replace(PARAMS, step_tolerance=0.0).validate()
    PARAMS.validate()
