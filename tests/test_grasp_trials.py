"""Object families, executed-trial labels and the benchmark's statistics.

The trial run is tiny (one object, one view, two trials) but real: the Baxter
cell's physics executes each grasp the service's own sampler proposed."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from client.sim import assets, families
from client.sim.benchmark import RoundResult, split_by_width, wilson_ci95
from client.sim.simulation import STACK_TOP_KINDS, BaxterCell, CellConfig
from models.grasp_success import fit
from models.pointnet_grasp import train_success, trials
from service.core.gripper import BAXTER_ELECTRIC
from service.pipeline.success_features import FEATURE_NAMES, features_from
from service.runtime.success import load_calibration, p_success


def test_families_are_deterministic_disjoint_and_keep_the_held_out_objects_out() -> None:
    first = families.procedural_mesh("blob", 3)
    again = families.procedural_mesh("blob", 3)
    assert np.array_equal(first.vertices, again.vertices) and first.is_watertight
    assert not np.array_equal(families.procedural_mesh("blob", 4).vertices, first.vertices)
    assert set(families.UNTRAINED_FAMILIES).isdisjoint(families.TRAIN_FAMILIES)
    assert set(families.HELD_OUT_FAMILIES) <= set(families.UNTRAINED_FAMILIES)
    assert set(families.UNTRAINED_FAMILIES) | set(families.TRAIN_FAMILIES) | set(families.SCENE_FAMILIES) == set(
        families.FAMILIES
    )
    assert not set(families.SCENE_FAMILIES) & set(families.TRAIN_FAMILIES)
    # The procedural meshes are written once to the sim cache, as V-HACD's pieces are.
    names = [s.name for s in families.family_objects(families.FAMILIES)]
    assert len(names) == len(set(names))
    assert {families.family_of(n) for n in names} == set(families.FAMILIES)
    # The built-in held-out objects are in no family, under any name or scale.
    held_out_blobs = {f"family/random_urdf/{int(n.rsplit('/', 1)[1]):04d}" for n in assets.HELD_OUT if "urdfs" in n}
    held_out_ycb = {"family/ycb/" + n.split("/", 1)[1] for n in assets.HELD_OUT if n.startswith("ycb/")}
    assert held_out_blobs and held_out_ycb and not (held_out_blobs | held_out_ycb) & set(names)
    # The limit family sits at the opening: narrowest width 4.5-6.5 cm.
    widths = [assets.narrowest_width(s) for s in families.family_objects(["limit_width"])[:10]]
    assert min(widths) >= 0.045 - 1e-3 and max(widths) <= 0.065 + 1e-3
    # The tapered family's sides lean 8-40 degrees off the vertical, its bottom flat and
    # every object narrow enough somewhere for the opening.
    for index in range(20):
        mesh = families.procedural_mesh("tapered", index)
        assert mesh.is_watertight
        sides = np.abs(mesh.face_normals[:, 2]) < 0.99  # neither the bottom nor a cut top
        off_vertical = np.degrees(np.arcsin(np.abs(mesh.face_normals[sides, 2])))
        lo, hi = families.TAPER_SLOPES_DEG
        assert off_vertical.min() >= lo - 0.5 and off_vertical.max() <= hi + 0.5
        assert mesh.extents[2] <= 0.07 + 1e-9 and min(mesh.extents[:2]) < assets.MAX_WIDTH
    with pytest.raises(SystemExit, match="unknown"):
        families.parse_families("blob,teapots")
    assert families.parse_families("held_out") == families.HELD_OUT_FAMILIES
    # The mallets are heavy at one end: the head outweighs the handle, so the centre of mass
    # sits towards it, away from the handle's middle where a grasp across the handle lands.
    mallet = families.procedural_mesh("mallet", 0)
    assert mallet.is_watertight and families.family_objects(["mallet"])
    assert mallet.center_mass[0] > 0.02 and all(
        assets.object_mass(s) >= 0.1 for s in families.family_objects(["mallet"])[:5]
    )


def test_a_tiny_executed_trial_run_labels_every_trial_and_resumes(tmp_path) -> None:
    out = tmp_path / "trials.npz"
    params = trials.TrialParams(views=1, trials_per_view=3, seed=1)
    summary = trials.generate(out, ("convex_hull",), params, per_family=1, cache_dir=tmp_path / "cache", quiet=True)
    data = np.load(out)
    m = len(data["success"])
    assert summary["trials"] == m and 1 <= m <= 3
    assert data["crop_observed"].shape == (m, 256, 3) and data["crop_completed"].shape == (m, 256, 3)
    assert np.array_equal(data["success"], data["outcome"] == trials.OUTCOMES.index("success"))
    assert set(data["outcome"]) <= set(range(len(trials.OUTCOMES)))
    assert set(data["mu_class"]) <= {1, 2, 3, 4, 5}
    assert data["analytic_top"].sum() <= 1 and data["analytic_top"][0] == (data["analytic_class"][0] > 0)
    assert np.all(np.isfinite(data["learned_score"]))  # the shipped network scored every trial
    # The success model's features are the service's, rebuilt from the raw pieces stored beside them.
    rebuilt = features_from(
        data["metrics"],
        data["rotation"],
        data["position"],
        data["width"],
        data["object_top"],
        BAXTER_ELECTRIC.max_width,
        data["tapers"],
        data["object_volume"],
        data["object_centroid"],
        pad_fills=data["pad_fills"],
        object_bottoms=data["object_bottom"],
    )
    assert data["features"].shape == (m, len(FEATURE_NAMES)) and np.allclose(rebuilt, data["features"], atol=1e-6)
    assert np.allclose(data["features"][:, FEATURE_NAMES.index("approach_down")], data["approach_z"], atol=1e-6)
    assert data["class_probabilities"].shape == (m, 5) and (data["observed_count"] >= 0).all()
    assert data["object_family"].tolist() == ["convex_hull"] and 0.0 < data["narrowest_width"][0] < 0.2
    # the mass the cell gave the object, from its convex pieces' volume
    (spec,) = trials.choose_objects(("convex_hull",), 1, tmp_path / "cache")
    assert data["object_mass"][0] == pytest.approx(assets.object_mass(spec, tmp_path / "cache"), rel=1e-6)
    assert assets.MASS_RANGE[0] <= data["object_mass"][0] <= assets.MASS_RANGE[1]
    meta = json.loads(str(data["meta"]))
    assert meta["trials"] == m and meta["trials_per_cpu_s"] > 0
    assert sum(meta["outcomes"].values()) == m
    assert "trials per CPU-second" in (tmp_path / "trials.npz.summary.md").read_text()
    # where the fingertips close: every trial in exactly one cell, the heights the features' own
    assert sum(c["trials"] for r in meta["by_foot"] for c in r["bins"]) == m
    assert sum(c["held"] for r in meta["by_foot"] for c in r["bins"]) == int(data["success"].sum())
    above_bottom = data["features"][:, FEATURE_NAMES.index("above_bottom")]
    assert np.allclose(above_bottom, data["position"][:, 2] - data["object_bottom"], atol=1e-6)
    # Resumable: the object's shard is reused, not executed again.
    (shard,) = (tmp_path / "trials.work").glob("*/*.npz")
    stamp = shard.stat().st_mtime_ns
    trials.generate(out, ("convex_hull",), params, per_family=1, cache_dir=tmp_path / "cache", quiet=True)
    assert shard.stat().st_mtime_ns == stamp
    assert np.array_equal(np.load(out)["success"], data["success"])


def test_trials_on_a_base_box_execute_grasps_on_the_object_not_the_base(tmp_path) -> None:
    # The trials made before there was a choice of scene keep their shards' hash.
    assert trials.TrialParams().digest() == trials.TrialParams(scene="single").digest()
    assert trials.TrialParams(scene="on_base").digest() != trials.TrialParams().digest()
    params = trials.TrialParams(views=2, trials_per_view=3, seed=0, scene="on_base")
    out = tmp_path / "on_base.npz"
    summary = trials.generate(out, ("tapered",), params, per_family=2, cache_dir=tmp_path / "cache", quiet=True)
    data = np.load(out)
    m = len(data["success"])
    assert summary["trials"] == m and m >= 1
    # Every grasp is on the object resting on the base: centred over the base's top (the base
    # boxes stand 6-9 cm tall), never on the base's sides near the table.
    assert (data["position"][:, 2] > 0.06).all()
    assert (data["features"][:, FEATURE_NAMES.index("height")] > 0.06).all()
    # The cell's scene: the object touches the base and not the table, or the view is skipped.
    with BaxterCell(CellConfig(cache_dir=tmp_path / "cache")) as cell:
        (spec,) = trials.choose_objects(("tapered",), 1, tmp_path / "cache")
        placed = cell.reset_scene("on_base", np.random.default_rng(3), [spec], index=0)
        assert [o.spec.name for o in placed] == ["procedural/stack_base_0", spec.name]
        base, body = (o.body for o in placed)
        assert cell.resting_on(body, base) == (cell.p.getAABB(body)[0][2] > cell.p.getAABB(base)[1][2] - 0.01)
        assert not cell.resting_on(base, body)  # the base stands on the table
        # The stacked scenes' tops as a family: put on the base upright, as those scenes do.
        tops = families.family_objects(["stack_top"])
        assert {s.kind for s in tops} == set(STACK_TOP_KINDS) and tops[0].name == "family/stack_top/0000"
        for spec in tops[:3]:
            placed = cell.reset_scene("on_base", np.random.default_rng(4), [spec], index=0)
            base, body = (o.body for o in placed)
            up = Rotation.from_quat(cell.p.getBasePositionAndOrientation(body)[1]).apply([0.0, 0.0, 1.0])
            assert up[2] > 0.99 and cell.resting_on(body, base), spec


def test_wilson_interval_matches_its_formula() -> None:
    for k, n in ((7, 10), (0, 25), (100, 100), (41, 57)):
        p, z = k / n, 1.959963984540054
        centre = (p + z * z / (2 * n)) / (1 + z * z / n)
        half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
        low, high = wilson_ci95(k, n)
        assert low == pytest.approx(max(0.0, centre - half), abs=1e-9)
        assert high == pytest.approx(min(1.0, centre + half), abs=1e-9)
    assert all(math.isnan(v) for v in wilson_ci95(0, 0))


def test_the_width_split_counts_fitting_objects_and_failed_rounds_on_wide_ones() -> None:
    def attempt(obj: str, success: bool) -> dict:
        outcome = "success" if success else "slipped"
        return {"outcome": outcome, "success": success, "object": obj, "held": [obj] if success else []}

    rounds = [
        RoundResult("p", 0, "single", 1, ["narrow"], rows=[attempt("narrow", False), attempt("narrow", True)]),
        RoundResult("p", 1, "single", 1, ["wide"], rows=[attempt("wide", False)]),
        RoundResult("p", 2, "single", 1, ["wide"], rows=[]),  # declined: no attempt
    ]
    split = split_by_width(rounds, {"narrow": 0.03, "wide": 0.08}, BAXTER_ELECTRIC.max_width)
    assert split["fits"]["attempts"] == 2 and split["fits"]["successes"] == 1
    assert split["fits"]["objects_placed"] == 1 and split["fits"]["objects_cleared"] == 1
    assert split["wider"]["rounds"] == 2 and split["wider"]["rounds_with_a_failed_attempt"] == 1
    assert split["wider"]["failed_round_rate"] == 0.5
    # an on_base scene's base box has no width (it is not the pool's): in neither split
    with_base = [RoundResult("p", 3, "on_base", 2, ["base", "wide"], rows=[attempt("base", False)])]
    on_base = split_by_width(rounds + with_base, {"narrow": 0.03, "wide": 0.08}, BAXTER_ELECTRIC.max_width)
    assert on_base["fits"] == split["fits"] and on_base["wider"]["attempts"] == split["wider"]["attempts"]
    assert on_base["wider"]["rounds"] == 3 and on_base["wider"]["rounds_with_a_failed_attempt"] == 1
    # no width_from_above recorded (objects without a mesh): no attempt is split by pose
    assert split["fits_by_pose"]["from_above"]["attempts"] == split["fits_by_pose"]["tilted_only"]["attempts"] == 0

    # the same attempts in poses that fit level jaws (3 cm) or only a tilted closing (7 cm)
    for row, from_above in zip(rounds[0].rows, (0.07, 0.03), strict=True):
        row["width_from_above"] = from_above
    by_pose = split_by_width(rounds, {"narrow": 0.03, "wide": 0.08}, BAXTER_ELECTRIC.max_width)["fits_by_pose"]
    assert (by_pose["from_above"]["attempts"], by_pose["from_above"]["successes"]) == (1, 1)
    assert (by_pose["tilted_only"]["attempts"], by_pose["tilted_only"]["successes"]) == (1, 0)

    # the failed attempt's plan cut the target in two, the successful one saw it whole
    for row, segments in zip(rounds[0].rows, (2, 1), strict=True):
        row["target_segments"] = segments
    by_segments = split_by_width(rounds, {"narrow": 0.03, "wide": 0.08}, BAXTER_ELECTRIC.max_width)["fits_by_segments"]
    assert (by_segments["whole"]["attempts"], by_segments["whole"]["successes"]) == (1, 1)
    assert (by_segments["in_pieces"]["attempts"], by_segments["in_pieces"]["successes"]) == (1, 0)


def test_the_hardest_objects_are_the_fitting_ones_that_fail_most_with_their_grasps_medians() -> None:
    # four objects: two that fit with enough trials (4 of 16 held, 18 of 20), one with too few
    # trials and one wider than the opening; the held grasps of the first sit lower and open wider
    counts, held = (16, 20, 10, 16), (4, 18, 0, 0)
    index = np.concatenate([np.full(n, k) for k, n in enumerate(counts)])
    success = np.concatenate([np.arange(n) < h for n, h in zip(counts, held, strict=True)])
    width = np.where(success, 0.04, 0.03)
    position = np.zeros((len(index), 3))
    position[:, 2] = np.where(success, 0.002, 0.01)
    data = {
        "object_index": index,
        "success": success,
        "width": width,
        "position": position,
        "approach_z": np.where(success, 1.0, 0.9),
        "narrowest_width": np.array([0.02, 0.03, 0.02, 0.08]),
    }
    rows = trials.hardest_objects(data, ["scissors", "spoon", "few", "wide"])
    assert [r["object"] for r in rows] == ["scissors", "spoon"]
    assert rows[0]["trials"] == 16 and rows[0]["success"] == pytest.approx(0.25)
    assert rows[0]["width"] == {"held": pytest.approx(0.04), "failed": pytest.approx(0.03)}
    assert rows[0]["height"] == {"held": pytest.approx(0.002), "failed": pytest.approx(0.01)}
    assert rows[0]["approach_z"]["failed"] == pytest.approx(0.9)


def test_the_pad_fill_split_counts_each_force_closure_trial_once() -> None:
    # 10 force-closure trials on thin contacts (fill 0.1, 2 held), 10 on full ones (fill 1.0,
    # the last bin's closed edge, 9 held) and 5 the analytic test rejected (left out)
    fill = np.concatenate([np.full(10, 0.1), np.full(10, 1.0), np.full(5, 0.5)])
    data = {
        "pad_fills": np.column_stack([fill, fill]),
        "analytic_class": np.concatenate([np.full(20, 3), np.zeros(5, int)]),
        "success": np.concatenate([np.arange(10) < 2, np.arange(10) < 9, np.ones(5, bool)]),
    }
    table = trials.by_pad_fill(data)
    for rows in table.values():
        assert [r["trials"] for r in rows] == [10, 0, 0, 10]
        assert rows[0]["success"] == pytest.approx(0.2) and rows[-1]["success"] == pytest.approx(0.9)
    assert trials.by_pad_fill({k: v for k, v in data.items() if k != "pad_fills"}) == {}


def test_a_random_urdf_weighs_its_volume_in_the_cell_and_another_urdf_its_file(tmp_path) -> None:
    # The random URDF blobs' files all say 0.1 kg whatever their size: the cell weighs them
    # by volume, as every other object, at the scale they are loaded at (8x the volume at 2x
    # the scale), with inertia to match; a URDF of somebody else's keeps its declared mass.
    spec = families.family_objects(["random_urdf"])[3]
    solid = assets.object_trimesh(spec)
    assert assets.is_random_urdf(spec)
    assert assets.object_mass(spec) == pytest.approx(assets.mass_for(abs(solid.volume)), rel=1e-6)
    larger = dataclasses.replace(spec, scale=2 * spec.scale)
    assert assets.object_mass(larger) == pytest.approx(assets.mass_for(8 * abs(solid.volume)), rel=1e-6)
    cell = BaxterCell(CellConfig(cache_dir=tmp_path / "cache"), objects=[spec, larger])
    try:
        for s in (spec, larger):
            body = cell.spawn(s, [0.65, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])
            mass, _, inertia = cell.p.getDynamicsInfo(body, -1)[:3]
            assert mass == pytest.approx(assets.object_mass(s))
            # A body inside a sphere of radius R turns no more sluggishly than m R^2 about
            # any axis; the file's inertia_scaling of 3 would make it (the shape's inertia x 3).
            radius = solid.bounding_sphere.primitive.radius * s.scale / spec.scale
            assert math.sqrt(max(inertia) / mass) <= radius
    finally:
        cell.close()
    own, source = tmp_path / "own.urdf", Path(str(spec.path))
    own.write_text(
        source.read_text().replace('value="0.1"', 'value="0.35"').replace('filename="', f'filename="{source.parent}/')
    )
    mine = assets.ObjectSpec("folder/own", "urdf", path=str(own))
    assert not assets.is_random_urdf(mine) and assets.object_mass(mine) == pytest.approx(0.35)


def test_the_full_surface_of_a_procedural_object_is_where_the_cell_puts_its_body(tmp_path) -> None:
    # The trials' mesh labels cast the closing line against this surface in the body's pose:
    # a pyramid's body sits around its centroid, a quarter of its height above its base.
    with BaxterCell(CellConfig(cache_dir=tmp_path / "cache")) as cell:
        specs = families.family_objects(["stack_top"])[:9]
        assert "pyramid" in {s.kind for s in specs}
        for spec in specs:
            # upright: PyBullet's box round a turned hull is looser than the hull
            body = cell.spawn(spec, [0.65, 0.0, 0.3], [0.0, 0.0, 0.0, 1.0])
            solid = cell.link_pose(body).apply(np.asarray(assets.object_trimesh(spec).vertices))
            lower, upper = (np.asarray(corner) for corner in cell.p.getAABB(body))
            assert solid[:, 2].min() == pytest.approx(lower[2], abs=3e-3), spec
            assert solid[:, 2].max() == pytest.approx(upper[2], abs=3e-3), spec


def test_narrowest_width_and_width_from_above_of_a_box_by_its_pose() -> None:
    """A 4 x 6 x 3 cm box: 3 cm narrowest in any direction; lying flat, level jaws span 4 cm;
    stood on its 4 x 3 face, 3 cm; the convex-hull width is exact where the oriented box's is."""
    box = trimesh.creation.box(extents=(0.04, 0.06, 0.03))
    assert assets.mesh_narrowest_width(box) == pytest.approx(0.03, abs=1e-9)
    hull = box.convex_hull.vertices
    assert assets.width_from_above(hull, [0, 0, 0, 1]) == pytest.approx(0.04, abs=1e-9)
    standing = Rotation.from_euler("x", 90, degrees=True).as_quat()  # y (6 cm) turns vertical
    assert assets.width_from_above(hull, standing) == pytest.approx(0.03, abs=1e-9)
    yawed = Rotation.from_euler("z", 30, degrees=True).as_quat()  # yaw changes nothing
    assert assets.width_from_above(hull, yawed) == pytest.approx(0.04, abs=1e-9)
    # a sphere-like blob: the hull's minimum width is below the oriented box's smallest side
    blob = trimesh.creation.icosphere(subdivisions=3, radius=0.03)
    blob.apply_scale((1.0, 0.9, 0.8))
    assert assets.mesh_narrowest_width(blob) <= float(np.min(blob.bounding_box_oriented.primitive.extents)) + 1e-9
    assert assets.mesh_narrowest_width(blob) == pytest.approx(0.048, abs=5e-4)


def _synthetic_trials(path, rng: np.random.Generator, n_objects: int, family: str) -> None:
    """A trials file whose success rate rises with the analytic score (p = score)."""
    per_object = 40
    n = n_objects * per_object
    score = rng.uniform(0, 1, n).astype(np.float32)
    success = rng.uniform(0, 1, n) < score
    crops = rng.normal(0, 0.3, (n, 256, 3)).astype(np.float32)
    crops[success, :, 1] *= 0.3  # something for the network to find: successes are narrower crops
    np.savez(
        path,
        crop_completed=crops,
        crop_observed=crops,
        mu_class=rng.integers(1, 6, n),
        view_index=np.tile(np.repeat(np.arange(4), per_object // 4), n_objects),
        success=success,
        analytic_class=np.where(rng.uniform(0, 1, n) < 0.9, 3, 0),
        analytic_score=score,
        learned_score=(5 * score).astype(np.float32),
        combined_score=score,
        analytic_top=np.tile(np.r_[True, np.zeros(per_object - 1, bool)], n_objects),
        object_index=np.repeat(np.arange(n_objects), per_object),
        object_names=np.array([f"family/{family}/{i:04d}" for i in range(n_objects)]),
        object_family=np.array([family] * n_objects),
        narrowest_width=np.full(n_objects, 0.03, np.float32),
    )


def test_the_fitted_calibration_is_monotone_and_the_server_reads_it_as_fitted(tmp_path) -> None:
    rng = np.random.default_rng(3)
    _synthetic_trials(tmp_path / "train.npz", rng, 40, "convex_hull")
    _synthetic_trials(tmp_path / "test.npz", rng, 10, "blob")
    report = fit.fit(tmp_path / "train.npz", tmp_path / "test.npz", tmp_path / "v1")
    calibration = load_calibration(tmp_path / "v1" / "calibration.json")  # the server's own loader
    scores = np.linspace(0, 1, 101)
    for scorer in ("analytic", "learned", "combined"):
        knots = json.loads((tmp_path / "v1" / "calibration.json").read_text())["scorers"][scorer]
        scale = 5 if scorer == "learned" else 1  # the learned score is an expected class, 0-5
        served = p_success(calibration, scores * scale, scorer)
        assert np.allclose(served, fit.apply((knots["score"], knots["p_success"]), scores * scale), atol=1e-6)
        assert np.all(np.diff(served) >= 0)
        # p = score by construction: the fit recovers it to within the noise of 1,600 trials.
        assert np.abs(served[10:91] - scores[10:91]).max() < 0.2
        assert report["scorers"][scorer]["held_out_family"]["auc"] > 0.7
    assert 0.0 <= calibration.default_min_p_success <= 1.0
    assert (tmp_path / "v1" / "reliability.png").stat().st_size > 0
    assert "held out family" in (tmp_path / "v1" / "MODEL_CARD.md").read_text()


def test_the_success_head_trains_on_trials_and_is_measured_against_the_analytic_score(tmp_path) -> None:
    rng = np.random.default_rng(4)
    _synthetic_trials(tmp_path / "train.npz", rng, 10, "convex_hull")
    _synthetic_trials(tmp_path / "test.npz", rng, 4, "blob")
    config = train_success.SuccessTrainConfig(epochs=2, batch_size=32)
    summary = train_success.train(tmp_path / "train.npz", tmp_path / "test.npz", tmp_path / "run", config)
    assert [h["epoch"] for h in summary["history"]] == [1, 2]
    assert 0.0 <= summary["success_head"]["auc"] <= 1.0 and summary["top1_analytic"][1] > 0
    assert summary["held_out_kept_trials"] > 0 and 0.0 <= summary["class_accuracy"] <= 1.0
    assert (tmp_path / "run" / "reliability.png").stat().st_size > 0
    assert "| success head |" in (tmp_path / "run" / "summary.md").read_text()
