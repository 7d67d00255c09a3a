"""client/sim/ground_truth.py: shape classes and segment-to-body matching.

The matching tests use a hand-built labelled cloud (two boxes' top faces and a
table, on a 2 mm raw grid, voxelised at 5 mm like the service), so every
expected count is known; one test runs the real chain (PyBullet stacked scene,
the service's own segmentation in-process) and checks its invariants.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from client.sim import families, segmentation_bench
from client.sim.assets import PROCEDURAL, ObjectSpec, object_set
from client.sim.ground_truth import (
    SHAPE_CLASSES,
    match_scene,
    match_segments,
    nearest_body,
    segment_observation,
    shape_class_of,
)
from client.sim.simulation import BaxterCell, CellConfig
from service.pipeline.filtering import voxel_downsample

TABLE, A, B = 1, 5, 7


def _grid(x0: float, x1: float, y0: float, y1: float, z: float, step: float = 0.002) -> np.ndarray:
    xs, ys = np.meshgrid(np.arange(x0, x1, step), np.arange(y0, y1, step), indexing="ij")
    return np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)])


@pytest.fixture(scope="module")
def labelled():
    """Raw observation: table at z = 0, body A's top at z = 0.05 over x in [0, 0.04),
    body B's top at z = 0.03 over x in [0.05, 0.09); reference = 5 mm voxel grid."""
    parts = [
        (_grid(-0.05, 0.15, -0.05, 0.05, 0.0), TABLE),
        (_grid(0.0, 0.04, -0.02, 0.02, 0.05), A),
        (_grid(0.05, 0.09, -0.02, 0.02, 0.03), B),
    ]
    points = np.vstack([p for p, _ in parts])
    ids = np.concatenate([np.full(len(p), b) for p, b in parts])
    reference = voxel_downsample(points, 0.005)
    reference = reference[reference[:, 2] > 0.01]  # the segmenter's points: above the table
    labels = nearest_body(reference, points, ids)
    return points, ids, reference, labels


def test_shape_classes_of_every_built_in_kind() -> None:
    assert SHAPE_CLASSES == ("cube", "cylinder", "pyramid", "other")
    expected = {"box": "cube", "cylinder": "cylinder", "pyramid": "pyramid", "mesh": "other", "urdf": "other"}
    for spec in object_set("all"):
        assert shape_class_of(spec) == expected[spec.kind], spec.name
    assert {shape_class_of(s) for s in PROCEDURAL} == {"cube", "cylinder", "pyramid"}
    assert shape_class_of(ObjectSpec("procedural/plank", "box", dims=(0.01, 0.2, 0.02))) == "cube"  # any aspect ratio


def test_nearest_body_labels_voxel_centroids_with_their_own_body(labelled) -> None:
    _, _, reference, labels = labelled
    assert set(np.unique(labels)) == {A, B}
    assert np.all(labels[reference[:, 2] > 0.04] == A) and np.all(labels[reference[:, 2] < 0.04] == B)


def test_perfect_segmentation(labelled) -> None:
    points, ids, reference, labels = labelled
    segments = [reference[labels == A], reference[labels == B]]
    match = match_segments(points, ids, segments, reference, [A, B])
    assert [s.majority_body for s in match.segments] == [A, B]
    assert all(s.purity == 1.0 and s.completeness == 1.0 and s.iou == 1.0 and not s.merged for s in match.segments)
    assert [b.best_segment for b in match.bodies] == [0, 1]
    assert match.merged == 0 and match.split == 0 and match.mean_iou == 1.0


def test_merged_segment(labelled) -> None:
    points, ids, reference, labels = labelled
    match = match_segments(points, ids, [reference], reference, [A, B])
    n_a, n_b = int((labels == A).sum()), int((labels == B).sum())
    seg = match.segments[0]
    assert seg.merged and match.merged == 1 and match.split == 0
    assert seg.body_points == {A: n_a, B: n_b}
    major = A if n_a >= n_b else B
    assert seg.majority_body == major
    assert seg.purity == pytest.approx(max(n_a, n_b) / (n_a + n_b))
    assert seg.completeness == 1.0
    assert seg.iou == pytest.approx(max(n_a, n_b) / (n_a + n_b))  # |s ∩ b| = |b|, |s ∪ b| = |s|


def test_split_body_and_partial_iou(labelled) -> None:
    points, ids, reference, labels = labelled
    a = reference[labels == A]
    left, right = a[a[:, 0] < 0.012], a[a[:, 0] >= 0.012]  # about 30 % / 70 % of A
    match = match_segments(points, ids, [left, right, reference[labels == B]], reference, [A, B])
    body_a = next(b for b in match.bodies if b.body == A)
    assert body_a.split and body_a.covering_segments == (0, 1) and match.split == 1 and match.merged == 0
    assert body_a.best_segment == 1
    assert body_a.iou == pytest.approx(len(right) / len(a)) and body_a.completeness == pytest.approx(
        len(right) / len(a)
    )
    # a sliver under 20 % of the body is not a split
    sliver, rest = a[a[:, 0] < 0.004], a[a[:, 0] >= 0.004]
    assert len(sliver) < 0.2 * len(a)
    assert match_segments(points, ids, [sliver, rest], reference, [A, B]).split == 0


def test_table_points_lower_purity_and_unseen_bodies(labelled) -> None:
    points, ids, reference, labels = labelled
    table_bits = voxel_downsample(points[ids == TABLE], 0.005)[:40]
    a = reference[labels == A]
    segment = np.vstack([a, table_bits])
    match = match_segments(points, ids, [segment], np.vstack([reference, table_bits]), [A, B, 99])
    seg = match.segments[0]
    assert seg.majority_body == A and seg.purity == pytest.approx(len(a) / len(segment))
    assert seg.iou == pytest.approx(len(a) / len(segment))
    assert match.unseen_bodies == (99,)
    assert {b.body for b in match.bodies} == {A, B}
    assert next(b for b in match.bodies if b.body == B).best_segment == -1
    # a segment of table points only has no majority body
    only_table = match_segments(points, ids, [table_bits], np.vstack([reference, table_bits]), [A, B]).segments[0]
    assert only_table.majority_body == -1 and only_table.purity == 0.0


def test_real_stacked_scene_through_the_service_segmentation() -> None:
    with BaxterCell(CellConfig(objects_per_scene=4)) as cell:
        rng = np.random.default_rng(3)
        cell.reset_scene("stacked", rng)
        obs = cell.observe(rng)
        scene = segment_observation(obs, cell.config)
        match = match_scene(obs, scene, cell.object_bodies())
    assert len(match.segments) == len(scene.objects) >= 2
    assert sum(len(b.covering_segments) >= 1 for b in match.bodies) >= 2
    for seg in match.segments:
        assert 0.0 <= seg.purity <= 1.0 and 0.0 <= seg.iou <= seg.purity + 1e-9
    assert sum(b.points for b in match.bodies) <= len(scene.object_points)
    assert match.mean_iou > 0.5


def test_the_segmentation_bench_measures_geometry_colour_and_dbscan(tmp_path) -> None:
    assert segmentation_bench.main(["--scenes", "1", "--objects", "4", "--out", str(tmp_path), "--quiet"]) == 0
    report = json.loads((tmp_path / "segmentation.json").read_text())
    assert list(report["summary"]) == segmentation_bench.DEFAULT_METHODS
    assert "| convexity+colour |" in (tmp_path / "segmentation.md").read_text()


def test_the_segmentation_bench_counts_split_objects_by_family_in_the_sim_benchs_scenes(tmp_path) -> None:
    """Single scenes of a family: scene i is the sim bench's round i (object i of the pool)."""
    args = ["--scene", "single", "--family", "superquadric", "--scenes", "2", "--out", str(tmp_path), "--quiet"]
    args += ["--min-points", "12"]
    methods = ["convexity", "convexity without step", "convexity+colour without normals"]
    assert segmentation_bench.main([*args, "--methods", ",".join(methods)]) == 0
    report = json.loads((tmp_path / "segmentation.json").read_text())
    assert report["settings"]["scene"] == "single" and list(report["summary"]) == methods
    assert report["settings"]["min_points"] == 12
    pool = families.family_objects(("superquadric",))
    for i, scene in enumerate(report["scenes"]):
        assert scene["placed"] == 1
        for method in methods:
            assert {b["name"] for b in scene["methods"][method]["bodies"]} <= {pool[i].name}
    family = report["summary"]["convexity"]["by_family"]["superquadric"]
    assert family["seen"] == 2 and 0 <= family["split"] <= family["seen"]
    assert "| convexity without step |" in (tmp_path / "segmentation.md").read_text()
    with pytest.raises(SystemExit, match="--methods: unknown"):
        segmentation_bench.main([*args, "--methods", "convexity,watershed"])
    with pytest.raises(SystemExit, match="--family and --object-set are for"):
        segmentation_bench.main(["--family", "blob", "--scenes", "1", "--out", str(tmp_path)])
