"""Stage-level known answers: transforms, gripper geometry, filters, plane,
force closure, metrics, NMS, option validation."""

from __future__ import annotations

import importlib.metadata
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import ConvexHull, cKDTree
from scipy.spatial.transform import Rotation
from shapely.geometry import MultiPoint, Polygon

from service.core.arrays import column_bounds, cross_rows, distances_from, in_box, row_dots, row_norms
from service.core.errors import InvalidArgument
from service.core.grasp import GraspBatch
from service.core.gripper import BAXTER_ELECTRIC, baxter_geometry_from_urdf, gripper_preset
from service.core.params import FilterParams, PlanOptions, ScoreParams, SegmentParams, Workspace
from service.core.transform import Transform
from service.pipeline import completion, filtering, objects, support_plane
from service.pipeline.filtering import drop_non_finite, mean_distance_outliers, voxel_downsample
from service.pipeline.run import plan
from service.pipeline.scoring import force_closure_mu, quality_class, rank_grasps, rotation_distance
from service.pipeline.support_plane import find_support_plane


def test_array_helpers_are_numpys_reductions() -> None:
    points = np.random.default_rng(0).normal(size=(5000, 3))
    lo, hi = column_bounds(points)
    np.testing.assert_array_equal(lo, points.min(axis=0))
    np.testing.assert_array_equal(hi, points.max(axis=0))
    box = (np.array([-1.0, -0.5, 0.0]), np.array([1.0, 0.5, 2.0]))
    np.testing.assert_array_equal(in_box(points, *box), ((points >= box[0]) & (points <= box[1])).all(axis=1))
    origin = np.array([0.3, -1.2, 2.5])
    np.testing.assert_array_equal(distances_from(points, origin), np.linalg.norm(points - origin, axis=1))
    # the column forms are numpy's reductions and cross product to the bit, at any scale
    for scale in (1e-3, 1.0, 1e3):
        a, b = points * scale, np.random.default_rng(1).normal(size=(5000, 3))
        np.testing.assert_array_equal(row_dots(a, b), (a * b).sum(axis=1))
        np.testing.assert_array_equal(row_dots(a, origin), (a * origin).sum(axis=1))
        np.testing.assert_array_equal(row_norms(a), np.linalg.norm(a, axis=1))
        pairs = a[:4000].reshape(-1, 2, 3)
        np.testing.assert_array_equal(row_norms(pairs), np.linalg.norm(pairs, axis=2))
        np.testing.assert_array_equal(cross_rows(a, b), np.cross(a, b))
        np.testing.assert_array_equal(cross_rows(a, origin), np.cross(a, origin))


def test_the_compiled_hull_has_qhulls_corners_and_the_same_rectangles() -> None:
    rng = np.random.default_rng(3)
    for trial in range(300):
        n = int(rng.integers(3, 400))
        xy = rng.normal(size=(n, 2)) * rng.uniform(0.001, 0.1, 2) + rng.uniform(-1.0, 1.0, 2)
        if trial % 3 == 1:
            xy = np.round(xy, 3)  # a grid: duplicates and collinear runs on the hull
        if trial % 3 == 2:
            xy[: n // 2, 1] = xy[:, 1].min()  # a flat side of many collinear points
        corners = ConvexHull(xy).vertices
        ours = objects.hull_vertices(xy)
        assert {tuple(c) for c in xy[ours]} == {tuple(c) for c in xy[corners]}  # a duplicate may be either copy
        assert Polygon(xy[ours]).exterior.is_ccw
        xyz = np.column_stack([xy, np.zeros(n)])
        np.testing.assert_array_equal(
            np.asarray(objects.top_view_rectangle(xyz).exterior.coords),
            np.asarray(MultiPoint(xy[corners]).minimum_rotated_rectangle.exterior.coords),
        )
    assert len(objects.hull_vertices(np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]))) == 0  # collinear


def test_transform_algebra() -> None:
    T_a_b = Transform(Rotation.from_euler("xyz", [0.1, -0.4, 1.2]), [0.3, -0.2, 0.5])
    T_b_c = Transform(Rotation.from_euler("z", 0.7), [0.0, 1.0, 0.0])
    point_c = np.array([0.2, 0.1, -0.3])
    assert np.allclose((T_a_b * T_b_c).apply(point_c), T_a_b.apply(T_b_c.apply(point_c)))
    assert np.allclose((T_a_b * T_a_b.inverse()).as_matrix(), np.eye(4), atol=1e-12)
    assert np.allclose(Transform.from_matrix(T_a_b.as_matrix()).quat_xyzw(), T_a_b.quat_xyzw())


def test_baxter_preset_matches_the_urdf() -> None:
    files = importlib.metadata.files("example-robot-data") or []
    urdf = next(Path(f.locate()) for f in files if str(f).endswith("baxter_description/urdf/baxter.urdf"))
    assert baxter_geometry_from_urdf(urdf) == BAXTER_ELECTRIC
    # two prismatic fingers of 0 to 0.020833 m each open the jaws by 2 x 0.020833
    assert BAXTER_ELECTRIC.max_width - BAXTER_ELECTRIC.min_width == pytest.approx(2 * 0.020833, abs=1e-6)


def test_unknown_gripper_names_the_field() -> None:
    with pytest.raises(InvalidArgument, match="gripper.preset"):
        gripper_preset("robotiq_3f")


def test_outlier_rule_drops_isolated_and_far_points() -> None:
    rng = np.random.default_rng(0)
    grid = np.stack(np.meshgrid(np.arange(20), np.arange(20), [0]), axis=-1).reshape(-1, 3) * 0.005
    stray = np.array([[0.05, 0.05, 0.05], [0.3, 0.3, 0.0]])  # above the patch; far away
    points = np.vstack([grid + rng.normal(0, 1e-4, grid.shape), stray])
    keep = mean_distance_outliers(points, radius=0.015, max_mean_distance=0.011, min_neighbors=4)
    assert keep[: len(grid)].mean() > 0.98
    assert not keep[len(grid) :].any()


def test_outlier_neighbours_are_a_k_d_tree_querys() -> None:
    """Each point's nearest distances within the radius, as cKDTree.query(k=33,
    distance_upper_bound=radius) returns them (itself dropped), bit for bit: on points
    closer together than 32 per radius, with duplicates, and on a cloud of 10."""
    rng = np.random.default_rng(2)
    dense = rng.uniform(0.0, 0.05, (1500, 3))
    for points in (dense, np.vstack([dense, dense[:100]]), dense[:10]):
        k = min(filtering.OUTLIER_NEIGHBOURS, len(points) - 1)
        ours = filtering._nearest_within(points, cKDTree(points).query_pairs(0.015, output_type="ndarray"), 0.015, k)
        theirs, _ = cKDTree(points).query(points, k=k + 1, distance_upper_bound=0.015)
        np.testing.assert_array_equal(ours, theirs[:, 1:])
        if len(points) > 1000:
            assert np.isfinite(ours).all(axis=1).any() and np.isinf(ours).any()  # full rows and short ones


def test_ransac_support_counts_are_the_whole_array_forms() -> None:
    # every hypothesis's inlier count on the scoring subset, against the (S, H) product's
    # form (BLAS's product: the same bits where it chains fused multiply-adds, which the
    # plans' fingerprints check); points placed on and about the band's edge
    rng = np.random.default_rng(4)
    for _ in range(10):
        subset = rng.normal(size=(1024, 3)) * rng.uniform(0.01, 1.0, 3) + rng.uniform(-1.0, 1.0, 3)
        normals = rng.normal(size=(300, 3))
        normals /= row_norms(normals)[:, None]
        offsets = -row_dots(normals, subset[rng.integers(0, 1024, 300)]) + rng.choice([0.0, 0.006, -0.006], 300)
        whole = (np.abs(subset @ normals.T + offsets) <= 0.006).sum(axis=0)
        counts = support_plane._support_counts(subset, normals, offsets, 0.006)
        assert whole.max() > whole.min()
        np.testing.assert_array_equal(counts, whole)


def test_up_is_where_the_objects_over_the_table_are_not_the_floor_past_its_edge() -> None:
    # A small box on the table and, in the crop too, more of the floor past the table's edge
    # than of the box: most non-plane points lie below, but none of them under the table.
    rng = np.random.default_rng(0)
    table = np.column_stack([rng.uniform(-0.3, 0.3, 4000), rng.uniform(-0.3, 0.3, 4000), np.zeros(4000)])
    box = np.column_stack([rng.uniform(-0.01, 0.01, 60), rng.uniform(-0.01, 0.01, 60), rng.uniform(0.01, 0.02, 60)])
    floor = np.column_stack([rng.uniform(0.32, 0.4, 300), rng.uniform(-0.3, 0.3, 300), np.full(300, -0.2)])
    for flip in (1.0, -1.0):  # upside down too: "up" follows the box, with or without a camera
        points = np.vstack([table, box, floor]) * np.array([1.0, 1.0, flip])
        for camera in (None, np.array([-0.5, 0.0, 0.6 * flip])):
            support = find_support_plane(points, SegmentParams(), np.random.default_rng(0), camera_position=camera)
            assert support.plane[2] == pytest.approx(flip, abs=1e-3)
            assert support.T_table_cloud.apply(points[4000:4060])[:, 2].min() > 0.005


def test_support_plane_normal_points_at_the_objects() -> None:
    rng = np.random.default_rng(0)
    table = np.column_stack([rng.uniform(-0.3, 0.3, 4000), rng.uniform(-0.3, 0.3, 4000), np.zeros(4000)])
    box = np.column_stack([rng.uniform(-0.03, 0.03, 500), rng.uniform(-0.03, 0.03, 500), rng.uniform(0.01, 0.08, 500)])
    for flip in (1.0, -1.0):  # the same scene upside down: "up" follows the objects
        points = np.vstack([table, box]) * np.array([1.0, 1.0, flip])
        support = find_support_plane(points, SegmentParams(), np.random.default_rng(0))
        assert support.plane[2] == pytest.approx(flip, abs=1e-3)
        heights = support.T_table_cloud.apply(points[-500:])[:, 2]
        assert heights.min() > 0.005


def test_force_closure_known_angles() -> None:
    closing = np.array([[0.0, 1.0, 0.0]] * 3)
    tilt = np.radians(20.0)
    normals = np.array(
        [
            [[0, -1, 0], [0, 1, 0]],  # perfectly antipodal: mu = 0
            [[0, -np.cos(tilt), np.sin(tilt)], [0, 1, 0]],  # one face tilted 20 degrees
            [[0, 1, 0], [0, 1, 0]],  # finger 1 pushes against the back of its face
        ],
        dtype=float,
    )
    mu = force_closure_mu(closing, normals)
    assert mu[0] == pytest.approx(0.0, abs=1e-9)
    assert mu[1] == pytest.approx(np.tan(tilt))
    assert np.isinf(mu[2])


def test_quality_classes_are_five_equal_bins_of_the_grid() -> None:
    # grid 0.1 .. 1.0: mu 0.1, 0.2 -> class 5; 0.9, 1.0 -> class 1; beyond -> 0
    assert quality_class(np.arange(11), 10).tolist() == [5, 5, 4, 4, 3, 3, 2, 2, 1, 1, 0]


def test_rotation_distance_treats_swapped_jaws_as_the_same_grasp() -> None:
    R = Rotation.from_euler("xyz", [0.3, 0.2, -0.5]).as_matrix()
    swapped = R @ np.diag([1.0, -1.0, -1.0])
    turned = R @ Rotation.from_euler("x", 0.5).as_matrix()
    d = rotation_distance(R, np.stack([R, swapped, turned]))
    assert d[0] == pytest.approx(0.0, abs=1e-6) and d[1] == pytest.approx(0.0, abs=1e-6)
    assert d[2] == pytest.approx(0.5, abs=1e-6)


def _batch(positions, rotations, scores, object_ids, classes) -> GraspBatch:
    n = len(positions)
    batch = GraspBatch.from_parts(
        positions=np.asarray(positions, float),
        rotations=np.asarray(rotations, float),
        widths=np.full(n, 0.04),
        depths=np.full(n, 0.02),
        object_ids=np.asarray(object_ids),
        contacts=np.zeros((n, 2, 3)),
    )
    return batch.with_scores(
        scores=np.asarray(scores, float),
        mu_min=np.full(n, 0.1),
        quality_classes=np.asarray(classes),
        metrics=np.zeros((n, 5)),
    )


def test_nms_and_top_k() -> None:
    identity = np.eye(3)
    tilted = Rotation.from_euler("x", np.radians(60)).as_matrix()
    batch = _batch(
        positions=[[0, 0, 0], [0.005, 0, 0], [0.005, 0, 0], [0.2, 0, 0], [0.3, 0, 0], [0.4, 0, 0]],
        rotations=[identity, identity, tilted, identity, identity, identity],
        scores=[0.9, 0.95, 0.5, 0.7, 0.6, 0.99],
        object_ids=[0, 0, 0, 0, 0, 1],
        classes=[5, 5, 5, 5, 5, 0],  # the best-scored one is not force closure
    )
    ranked = rank_grasps(batch, ScoreParams(nms_distance=0.02, nms_angle_deg=30, grasps_per_object=3, max_grasps=10))
    # 0.99 dropped (class 0); 0.9 suppressed by the nearby 0.95; the 60-degree one survives
    assert ranked.scores.tolist() == [0.95, 0.7, 0.6]
    ranked = rank_grasps(batch, ScoreParams(grasps_per_object=1, max_grasps=10))
    assert ranked.scores.tolist() == [0.95]


def _greedy_nms_reference(batch: GraspBatch, params: ScoreParams) -> list[float]:
    """The plain greedy loop: each candidate, best first, against every grasp kept so far."""
    order = batch[batch.quality_classes > 0].sort_by_score()
    kept: list[int] = []
    per_object: dict[int, int] = {}
    limit = np.radians(params.nms_angle_deg)
    for i in range(len(order)):
        obj = int(order.object_ids[i])
        if per_object.get(obj, 0) >= params.grasps_per_object:
            continue
        near = [k for k in kept if np.linalg.norm(order.positions[k] - order.positions[i]) < params.nms_distance]
        if near and (rotation_distance(order.rotation_matrices[i], order.rotation_matrices[near]) < limit).any():
            continue
        kept.append(i)
        per_object[obj] = per_object.get(obj, 0) + 1
    return order.scores[kept][: params.max_grasps].tolist()


@pytest.mark.parametrize("seed", range(5))
def test_nms_keeps_what_the_plain_greedy_loop_keeps(seed: int) -> None:
    """Clusters of near-duplicate grasps over three objects: the vectorised NMS keeps the same
    grasps, in the same order, as checking each candidate against every kept one."""
    rng = np.random.default_rng(seed)
    n = 400
    centres = rng.uniform(-0.05, 0.05, (12, 3))
    positions = centres[rng.integers(0, 12, n)] + rng.normal(0.0, 0.01, (n, 3))
    rotations = Rotation.from_rotvec(rng.normal(0.0, 0.6, (n, 3))).as_matrix()
    batch = _batch(positions, rotations, rng.uniform(0, 1, n), rng.integers(0, 3, n), rng.integers(0, 6, n))
    for params in (
        ScoreParams(),
        ScoreParams(grasps_per_object=2, max_grasps=5),
        ScoreParams(nms_distance=0.05, nms_angle_deg=90, grasps_per_object=50, max_grasps=50),
    ):
        assert rank_grasps(batch, params).scores.tolist() == _greedy_nms_reference(batch, params)


def test_batch_transform_round_trip() -> None:
    batch = _batch([[0.1, 0.2, 0.3]], [Rotation.from_euler("z", 0.4).as_matrix()], [0.5], [0], [5])
    T = Transform(Rotation.from_euler("xyz", [0.2, 0.1, 0.3]), [1.0, 2.0, 3.0])
    there = batch.transformed(T.rotation.as_matrix(), T.translation)
    back = there.transformed(T.inverse().rotation.as_matrix(), T.inverse().translation)
    assert np.allclose(back.array, batch.array)
    assert np.allclose(there.positions[0], T.apply(batch.positions[0]))


@pytest.mark.parametrize(
    "options, field",
    [
        (PlanOptions(filter=FilterParams(voxel_size=-0.01)), "filter.voxel_size"),
        (PlanOptions(filter=FilterParams(workspace=Workspace((0, 0, 0), (1, -1, 1)))), "filter.workspace"),
        (PlanOptions(score=ScoreParams(friction_grid=(0.2, 0.1))), "score.friction_grid"),
        (PlanOptions(score=ScoreParams(weights=(1.0, 0.0, 0.0, 0.0, -1.0))), "score.weights"),
        (PlanOptions(score=ScoreParams(max_grasps=0)), "score.max_grasps"),
        (PlanOptions(segment=SegmentParams(method="kmeans")), "segment.method"),  # type: ignore[arg-type]
    ],
)
def test_option_validation_names_the_field(options: PlanOptions, field: str) -> None:
    with pytest.raises(InvalidArgument) as error:
        options.validate()
    assert error.value.field == field


def test_degenerate_clouds_get_clear_errors_or_empty_plans() -> None:
    rng = np.random.default_rng(0)
    table = np.column_stack([rng.uniform(-0.3, 0.3, 3000), rng.uniform(-0.3, 0.3, 3000), np.zeros(3000)])
    empty_table = plan(table)  # a valid scene with nothing on it
    assert len(empty_table.objects) == 0 and len(empty_table.grasps) == 0
    line = np.column_stack([np.linspace(0, 1, 100), np.zeros(100), np.zeros(100)])
    with pytest.raises(InvalidArgument, match="no support plane"):
        plan(line)
    with pytest.raises(InvalidArgument, match="need at least 3"):
        plan(np.zeros((50, 3)))
    with pytest.raises(InvalidArgument, match=r"shape \(10, 2\)"):
        plan(np.zeros((10, 2)))


def test_voxel_size_floor() -> None:
    FilterParams(voxel_size=0.0).validate()  # no downsampling is allowed
    FilterParams(voxel_size=0.001).validate()
    with pytest.raises(InvalidArgument, match=r"filter.voxel_size: must be 0 \(no downsampling\) or in \[0.001, 0.1\]"):
        FilterParams(voxel_size=1e-6).validate()


def test_filter_drops_non_finite_rows_and_refuses_a_cloud_too_wide_to_voxelise() -> None:
    rng = np.random.default_rng(1)
    points = rng.uniform(-0.2, 0.2, (1000, 3))
    assert drop_non_finite(points) is points  # nothing to drop: no copy
    bad = points.copy()
    bad[[3, 500], [0, 2]] = [np.nan, np.inf]
    bad[700] = [np.inf, -np.inf, 0.0]
    np.testing.assert_array_equal(drop_non_finite(bad), np.delete(points, [3, 500, 700], axis=0))
    # one stray point 2e7 m away: more voxels than Open3D's int32 index holds at 5 mm
    far = np.vstack([points, [[2e7, 0.0, 0.0]]])
    with pytest.raises(InvalidArgument, match=r"cloud.points: the cloud spans 2e\+07 m, more than a 0.005 m voxel"):
        voxel_downsample(far, 0.005)
    # a cloud whose |coordinates| are large but whose extent is not is still downsampled
    shifted = points + 6e6
    assert 0 < len(voxel_downsample(shifted, 0.005)) <= len(points)


def test_completion_helpers_match_their_loops() -> None:
    counts = np.array([3, 1, 0, 4])
    expected = np.concatenate([np.arange(n) for n in counts])
    np.testing.assert_array_equal(completion._counts_up(counts), expected)
    # the highest point within a radius in xy: what a k-d tree's ball query finds
    rng = np.random.default_rng(4)
    points = rng.uniform(0.0, 0.1, (400, 3))
    query = rng.uniform(-0.02, 0.12, (150, 2))
    near = cKDTree(points[:, :2]).query_ball_point(query, r=0.0125)
    expected_top = [points[idx, 2].max() if idx else np.nan for idx in near]
    assert any(not idx for idx in near) and any(idx for idx in near)
    by_x = np.ascontiguousarray(points[np.argsort(points[:, 0])])  # as complete_hidden_sides hands them over
    np.testing.assert_array_equal(completion._highest_within(query, by_x, 0.0125), expected_top)
    # a point closer than the wall spacing: what a k-d tree's nearest query with that upper
    # bound finds, at the bound too (lattice points exactly one spacing apart are not closer)
    spacing = 0.005
    lattice = np.stack(np.meshgrid(*[np.arange(8) * spacing] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    cloud = np.vstack([points, lattice[rng.random(len(lattice)) < 0.5]])
    walls = np.vstack([rng.uniform(-0.02, 0.12, (300, 3)), lattice + [spacing, 0.0, 0.0], lattice + 1e-4])
    distance, _ = cKDTree(cloud).query(walls, k=1, distance_upper_bound=spacing)
    expected_close = np.isfinite(distance)
    assert expected_close.any() and not expected_close.all()
    by_x = np.ascontiguousarray(cloud[np.argsort(cloud[:, 0], kind="stable")])
    np.testing.assert_array_equal(completion._any_closer(walls, by_x, spacing), expected_close)
