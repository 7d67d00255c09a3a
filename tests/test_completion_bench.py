"""client/sim/completion_bench.py: the inferred hidden sides against the true surface.

The measure itself on hand-made points around known solids, then the real chain (a
PyBullet view, the service's own segmentation and completion, the object's mesh where
the cell put it) on a few of the stacked scenes' tops, whose kinds say what to expect:
a box's walls are its sides, a square pyramid's stand off its sloped faces.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from client.sim import completion_bench, families
from client.sim.completion_bench import NEAR, against_mesh


def _box_side_points(x: float, half_y: float, height: float, step: float = 0.002) -> np.ndarray:
    ys, zs = np.meshgrid(np.arange(-half_y, half_y, step), np.arange(step, height, step))
    return np.column_stack([np.full(ys.size, x), ys.ravel(), zs.ravel()])


def test_walls_on_a_boxs_hidden_side_are_on_its_surface_and_cover_it() -> None:
    box = trimesh.creation.box(extents=(0.04, 0.04, 0.06))
    box.apply_translation([0.0, 0.0, 0.03])  # standing on z = 0
    seen = _box_side_points(-0.02, 0.02, 0.06)  # the face towards the camera, -x
    walls = _box_side_points(0.02, 0.02, 0.06)  # the hidden +x face, exactly
    normals = np.tile([1.0, 0.0, 0.0], (len(walls), 1))
    rng = np.random.default_rng(0)
    distances, signed, error, hidden, covered = against_mesh(seen, walls, normals, box, 0.0, rng)
    assert distances.max() < 1e-6 and np.abs(signed).max() < 1e-6 and error.max() < 0.5
    # its top and three sides are hidden (88 cm2; the face on the table is left out); the
    # walls cover one side, 24 cm2 of it
    assert 0.2 < covered / hidden < 0.35
    # the same walls 5 mm further out stand off the surface, outside the solid
    distances, signed, _, _, covered_off = against_mesh(seen, walls + [0.005, 0.0, 0.0], normals, box, 0.0, rng)
    assert np.median(distances) == pytest.approx(0.005, abs=1e-4) and (signed > NEAR).all() and covered_off == 0


def test_vertical_walls_at_a_pyramids_foot_get_its_slope_as_the_normals_error() -> None:
    slope = np.degrees(np.arctan(0.02 / 0.04))  # base 4 cm, 4 cm tall: the faces 26.6 deg off the vertical
    pyramid = trimesh.creation.cone(radius=0.02 * np.sqrt(2), height=0.04, sections=4)
    walls = np.column_stack([np.full(5, 0.019), np.linspace(-0.004, 0.004, 5), np.full(5, 0.002)])
    # the walls' normals as completion gives them: horizontal, across the face
    spun = trimesh.transformations.rotation_matrix(np.pi / 4, [0, 0, 1])  # faces square to x and y
    pyramid.apply_transform(spun)
    normals = np.tile([1.0, 0.0, 0.0], (len(walls), 1))
    _, _, error, _, _ = against_mesh(np.zeros((0, 3)), walls, normals, pyramid, 0.0, np.random.default_rng(0))
    assert error == pytest.approx(np.full(5, slope), abs=0.5)


def test_the_bench_measures_a_boxs_walls_as_exact_and_a_pyramids_as_tilted(tmp_path) -> None:
    # stack_top 0-2 are boxes, 3-5 square pyramids (families' fixed objects)
    tops = families.family_objects(("stack_top",))[:6]
    assert [s.kind for s in tops] == ["box"] * 3 + ["pyramid"] * 3
    args = ["--families", "stack_top", "--objects-per-family", "6", "--out", str(tmp_path), "--quiet"]
    assert completion_bench.main(args) == 0
    report = json.loads((tmp_path / "completion.json").read_text())
    kinds = {s.name: s.kind for s in tops}
    views = report["views"]
    skipped = sum(n for by_family in report["views_skipped"].values() for n in by_family.values())
    assert len(views) + skipped == 6 and len(views) >= 4
    boxes = [v for v in views if kinds[v["object"]] == "box"]
    pyramids = [v for v in views if kinds[v["object"]] == "pyramid"]
    assert boxes and pyramids
    assert all(v["normal_error_median_deg"] < 5.0 and v["distance_median_mm"] < 1.5 for v in boxes)
    assert all(v["normal_error_median_deg"] > 10.0 for v in pyramids)
    family = report["families"]["stack_top"]
    assert family["views"] == len(views) and family["inferred_points"] == sum(v["inferred"] for v in views)
    assert 0.0 < family["hidden_covered"] < 1.0
    by_kind = report["kinds"]
    assert set(by_kind) == {"box", "pyramid", "all"}
    assert by_kind["pyramid"]["normal_error_median_deg"] > 10.0 > 5.0 > by_kind["box"]["normal_error_median_deg"]
    text = (tmp_path / "completion.md").read_text()
    assert "| stack_top |" in text and "| pyramid |" in text
