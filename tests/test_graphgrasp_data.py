"""GraphGrasp's scenes and trainer (models/graphgrasp/dataset.py, train.py): a tiny dataset in the
real PyBullet cell with real executed trials (shapes, label ranges, the masks against ray casts of
the cell, resumption and determinism), the label rules on hand-made grasps, and a tiny real torch
training run that checkpoints, resumes to the same weights as an uninterrupted run, and exports
with every output's parity. A small network (N = 256) so the file runs in well under a minute."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from test_graphgrasp import SMALL  # the network tests' small config (N = 256)

from client.sim import families
from client.sim.simulation import BaxterCell, CellConfig
from models.graphgrasp import ablation
from models.graphgrasp import dataset as ds
from models.graphgrasp.network import approach_views
from models.graphgrasp.train import (
    SHIPPED_DIRECTORY,
    SceneScores,
    TrainConfig,
    export,
    load_checkpoint,
    load_scenes,
    train,
    with_grasp_nodes,
)
from models.onnx_export import PARITY_TOLERANCE
from models.pointnet_grasp.trials import OUTCOMES
from service.core.grasp import GraspBatch
from service.core.gripper import BAXTER_ELECTRIC
from service.core.params import METRIC_NAMES
from service.runtime.onnx_model import CARD_FILE

# convex hulls need no V-HACD (a cold mesh cache stays fast); 2 objects, 3 trials a scene
PARAMS = ds.SceneParams.from_config(SMALL, objects_per_scene=(2, 2), trials_per_scene=3, seed=3)
TRAIN_FAMILIES = ("convex_hull",)


def to_world(T_table_world: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 3) table-frame points in the world frame."""
    T = np.linalg.inv(T_table_world.astype(np.float64))
    return points.astype(np.float64) @ T[:3, :3].T + T[:3, 3]


@pytest.fixture(autouse=True)
def one_thread() -> None:
    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("graphgrasp")
    train_summary = ds.generate(root / "train.npz", TRAIN_FAMILIES, 2, PARAMS, quiet=True)
    test_summary = ds.generate(root / "held_out.npz", families.HELD_OUT_FAMILIES, 1, PARAMS, quiet=True)
    return {"root": root, "train": train_summary, "test": test_summary}


def test_shapes_label_ranges_and_rules_hold_in_a_real_scene(files: dict[str, Any]) -> None:
    summary = files["train"]
    assert summary["split"] == "train" and summary["scenes"] == 2 and summary["shards_made"] == 2
    assert summary["trials"] == sum(summary["outcomes"].values()) and summary["scenes_per_cpu_s"] > 0
    assert files["test"]["split"] == "held_out" and files["test"]["families"] == ["blob"]
    with np.load(files["root"] / "train.npz") as data:
        d = {k: data[k] for k in data.files}
    s, n = 2, SMALL.num_points
    assert d["points"].shape == (s, n, 3) and d["points"].dtype == np.float32
    for key in ("object_mask", "grasp_score", "score_valid", "hop_level", "view", "angle", "depth", "width"):
        assert d[key].shape == (s, n), key
    assert d["approach"].shape == (s, n, 3) and d["T_world_camera"].shape == (s, 4, 4)
    meta = json.loads(str(d["meta"]))
    assert meta["git_commit"] and meta["params"]["num_points"] == n
    lower, upper = (np.asarray(meta["network_box"][k]) for k in ("lower", "upper"))
    world = np.stack([to_world(T, p) for T, p in zip(d["T_table_world"], d["points"])])
    assert ((world >= lower - 1e-5) & (world <= upper + 1e-5)).all()  # drawn from the box
    assert (np.abs(d["points"][~d["object_mask"]][:, 2]) < 0.003).all()  # table frame: the table at z = 0

    mask, valid = d["object_mask"], d["score_valid"]
    assert mask.any(axis=1).all() and (~mask).any(axis=1).all()  # both kinds in every scene
    assert ((d["grasp_score"] >= 0) & (d["grasp_score"] <= 1)).all()
    assert (d["grasp_score"][~mask] == 0).all() and valid[~mask].all()  # background: S = 0, labelled
    assert (valid & mask).any()  # some object points carry a candidate's score
    level = d["hop_level"]
    assert ((level >= 0) & (level <= SMALL.max_hop_level) & (level == np.round(level))).all()
    assert (level[~valid] == 0).all()
    for scene in range(s):  # Sec. 3.5's S_h, recomputed
        score, v = d["grasp_score"][scene], valid[scene]
        expected = np.floor((score[v] - score[v].min()) / (score[v].max() - score[v].min()) * SMALL.max_hop_level)
        np.testing.assert_array_equal(level[scene][v], expected)

    pose = d["pose_valid"]
    assert pose.any() and not (pose & ~(valid & mask)).any()
    assert (d["view"][pose] < SMALL.num_views).all() and (d["angle"][pose] < SMALL.num_angles).all()
    assert (d["depth"][pose] < len(SMALL.depths)).all()
    assert ((d["width"][pose] >= BAXTER_ELECTRIC.min_width) & (d["width"][pose] <= BAXTER_ELECTRIC.max_width)).all()
    np.testing.assert_allclose(np.linalg.norm(d["approach"][pose], axis=1), 1.0, atol=1e-5)

    # executed points: on objects, scored by their outcome, posed only where they held
    executed = d["executed"]
    assert not (executed & ~mask).any() and not (d["success"] & ~executed).any()
    np.testing.assert_array_equal(d["grasp_score"][executed], d["success"][executed].astype(np.float32))
    assert (pose[executed] == d["success"][executed]).all()
    trial_points, trial_scene = d["trial_points"], d["trial_scene"]
    assert len(trial_points) == summary["trials"] and ((d["trial_outcome"] >= 0) & (d["trial_outcome"] < 4)).all()
    for (a, b), scene, outcome in zip(trial_points, trial_scene, d["trial_outcome"]):
        for point in (a, b):
            if point >= 0:
                assert executed[scene, point]
                assert d["success"][scene, point] >= (outcome == OUTCOMES.index("success"))


def test_masks_are_the_segmentation_buffer_and_match_ray_casts() -> None:
    """One scene on a cell of the test's own: each point's object is the one a ray from the camera
    to it hits first (PyBullet's ray test, independent of the renderer), and the background is
    the table."""
    with BaxterCell(CellConfig(), objects=()) as cell:
        by_family = {f: families.family_objects([f]) for f in TRAIN_FAMILIES}
        labels = ds.scene_labels(cell, by_family, PARAMS, np.random.default_rng([5, 0]))
        assert labels is not None
        objects = cell.object_bodies()
        assert labels["scene_object_names"] == ",".join(o.spec.name for o in cell.placed)
        np.testing.assert_array_equal(labels["object_mask"], labels["instance"] >= 0)
        assert (labels["instance"] < len(objects)).all() and (~labels["object_mask"]).any()
        camera = labels["T_world_camera"][:3, 3].astype(np.float64)
        points = to_world(labels["T_table_world"], labels["points"])
        beyond = camera + (points - camera) * 1.01  # just past the surface the pixel saw
        hits = [h[0] for h in cell.p.rayTestBatch([camera.tolist()] * len(points), beyond.tolist())]
        hit_instance = np.asarray([objects.index(h) if h in objects else -1 for h in hits])
        # the renderer draws visual meshes, the ray test hits collision shapes: a few edge pixels differ
        assert (hit_instance == labels["instance"]).mean() > 0.97
        on_object = labels["object_mask"]
        assert (hit_instance[on_object] == labels["instance"][on_object]).mean() > 0.9
        table_z = cell.config.table_top_z
        assert np.abs(points[~on_object, 2] - table_z).max() < 0.003  # background here is the table top
        assert (points[on_object, 2] > table_z + 0.001).all()
        # the table frame is the service's support plane: within a few mm of the true table
        assert np.abs(labels["points"][~on_object, 2]).max() < 0.003


def test_a_second_run_reuses_the_shards_and_a_fresh_one_is_identical(files: dict[str, Any], tmp_path: Path) -> None:
    root = files["root"]
    work = root / "train.work" / PARAMS.digest(TRAIN_FAMILIES)
    shards = sorted(work.glob("scene_*.npz"))
    assert len(shards) == 2
    before = {p: p.stat().st_mtime_ns for p in shards}
    with np.load(root / "train.npz") as data:
        first = {k: data[k] for k in data.files if k != "meta"}
    again = ds.generate(root / "train.npz", TRAIN_FAMILIES, 2, PARAMS, quiet=True)
    assert again["shards_made"] == 0 and again["shards_reused"] == 2
    assert {p: p.stat().st_mtime_ns for p in shards} == before
    # made afresh, by this process's cell after other scenes: the same arrays
    ds.generate(tmp_path / "again.npz", TRAIN_FAMILIES, 2, PARAMS, quiet=True)
    with np.load(tmp_path / "again.npz") as data:
        for key, value in first.items():
            np.testing.assert_array_equal(data[key], value, err_msg=key)
    other = ds.generate(tmp_path / "other.npz", TRAIN_FAMILIES, 1, replace(PARAMS, trials_per_scene=1), quiet=True)
    assert other["shards_made"] == 1  # other parameters, another shard folder


def _batch(rows: list[tuple[float, int, int]]) -> GraspBatch:
    """Grasps (score, quality class, point of both contacts), approaching straight down and
    closing along world y, contacts at the listed points of a 4-point row along x."""
    n = len(rows)
    points = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.02, 0.0, 0.0], [0.03, 0.0, 0.0]])
    rotation = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # columns: approach -z, closing y
    contacts = np.stack([np.stack([points[p], points[p]]) for _, _, p in rows])
    batch = GraspBatch.from_parts(
        positions=contacts.mean(axis=1),
        rotations=np.repeat(rotation[None], n, axis=0),
        widths=np.full(n, 0.09),  # wider than the Baxter opening: the label is clipped
        depths=np.full(n, 0.022),
        object_ids=np.zeros(n),
        contacts=contacts,
    )
    return batch.with_scores(
        scores=np.array([r[0] for r in rows]),
        mu_min=np.full(n, 0.5),
        quality_classes=np.array([r[1] for r in rows]),
        metrics=np.zeros((n, len(METRIC_NAMES))),
    )


def test_label_rules_on_hand_made_grasps() -> None:
    points = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.02, 0.0, 0.0], [0.03, 0.0, 0.0]])
    mask = np.array([True, True, True, False])
    # point 0: an executed failure and a better analytic grasp -> the outcome, 0, no pose
    # point 1: two analytic grasps -> the better S; not force closure -> no pose
    # point 2: an executed success -> 1, posed from it; point 3: background
    candidates = _batch([(0.3, 2, 0), (0.9, 5, 0), (0.4, 3, 1), (0.7, 0, 1), (0.2, 0, 2)])
    executed = np.array([True, False, False, False, True])
    success = np.array([False, False, False, False, True])
    touched = ds.assign_contacts(points, mask, candidates.contacts, radius=0.004)
    np.testing.assert_array_equal(touched, [[0, 0], [0, 0], [1, 1], [1, 1], [2, 2]])
    assert (ds.assign_contacts(points, mask, candidates.contacts + [0.0, 0.0, 0.005], 0.004) == -1).all()

    def labels_at(radius: float) -> dict[str, np.ndarray]:
        near = ds.points_near_contacts(points, mask, candidates.contacts, radius)
        return ds.point_labels(mask, near, touched, candidates, executed, success, PARAMS)

    labels = labels_at(0.004)  # each contact reaches its own point only
    np.testing.assert_allclose(labels["grasp_score"], [0.0, 0.7, 1.0, 0.0])
    np.testing.assert_array_equal(labels["score_valid"], [True, True, True, True])
    np.testing.assert_allclose(labels["analytic_score"], [0.9, 0.7, 0.2, np.nan])
    np.testing.assert_array_equal(labels["executed"], [True, False, True, False])
    np.testing.assert_array_equal(labels["success"], [False, False, True, False])
    # point 1's label-setting grasp (S 0.7) is not force closure: no pose, though its S counts
    np.testing.assert_array_equal(labels["pose_valid"], [False, False, True, False])
    np.testing.assert_array_equal(labels["hop_level"], [0, 7, 10, 0])  # floor((S - 0) / (1 - 0) * 10)
    views = approach_views(SMALL.num_views)
    assert labels["view"][2] == int(np.argmax(views[:, 2]))  # straight down: the view nearest +z
    assert labels["depth"][2] == 1  # 22 mm: the 2 cm bin
    assert labels["width"][2] == pytest.approx(BAXTER_ELECTRIC.max_width)

    # 12 mm: every grasp reaches the neighbouring points too. Point 1 (touched by no trial) takes
    # its best grasp, point 2's executed success (1, posed); the touched points keep their outcomes.
    wide = labels_at(0.012)
    np.testing.assert_allclose(wide["grasp_score"], [0.0, 1.0, 1.0, 0.0])
    np.testing.assert_array_equal(wide["executed"], [True, False, True, False])
    np.testing.assert_array_equal(wide["pose_valid"], [False, True, True, False])
    np.testing.assert_allclose(wide["analytic_score"], [0.9, 0.9, 0.7, np.nan])

    # no candidate on an object point: unlabelled, and the background alone sets S_h
    nothing = (np.zeros(0, np.int64), np.zeros(0, np.int64))
    none = np.zeros(0, bool)
    empty = ds.point_labels(mask, nothing, np.zeros((0, 2), np.int64), GraspBatch(), none, none, PARAMS)
    np.testing.assert_array_equal(empty["score_valid"], ~mask)
    assert not empty["pose_valid"].any() and (empty["hop_level"] == 0).all()

    # an object no candidate reaches (points 2-3, 5 cm off) is S = 0 and labelled; one some
    # candidate reaches (points 0-1) keeps its unreached points unlabelled
    instance = np.array([0, 0, 1, 1, -1])
    spread = np.array([[0.0, 0.0, 0.0], [0.02, 0.0, 0.0], [0.1, 0.0, 0.0], [0.11, 0.0, 0.0], [0.3, 0.0, 0.0]])
    ungraspable = ds.objects_without_candidates(spread, instance, candidates[:1])
    np.testing.assert_array_equal(ungraspable, [False, False, True, True, False])
    assert ds.objects_without_candidates(spread, instance, GraspBatch()).tolist() == [True] * 4 + [False]
    mask5 = instance >= 0
    none5 = (np.zeros(0, np.int64), np.zeros(0, np.int64))
    unreached = ds.point_labels(mask5, none5, np.zeros((0, 2), np.int64), GraspBatch(), none, none, PARAMS, ungraspable)
    np.testing.assert_array_equal(unreached["score_valid"], [False, False, True, True, True])
    np.testing.assert_array_equal(unreached["ungraspable"], ungraspable)
    assert (unreached["grasp_score"] == 0).all()


def test_inplane_angles_invert_graspnets_frame_and_the_split_is_by_family() -> None:
    rng = np.random.default_rng(0)
    approaches = rng.normal(size=(50, 3))
    approaches /= np.linalg.norm(approaches, axis=1, keepdims=True)
    approaches[0] = [0.0, 0.0, -1.0]  # vertical: the reference axis falls back to y
    angles = rng.uniform(0.0, np.pi, 50)
    y0, z0 = ds.view_frame(approaches)
    np.testing.assert_allclose((y0 * approaches).sum(1), 0.0, atol=1e-12)
    closings = np.cos(angles)[:, None] * y0 + np.sin(angles)[:, None] * z0
    np.testing.assert_allclose(ds.inplane_angles(approaches, closings), angles, atol=1e-9)
    np.testing.assert_allclose(ds.inplane_angles(approaches, -closings), angles, atol=1e-9)  # jaws symmetric
    assert ds.split_of(("blob",)) == "held_out" and ds.split_of(("ycb", "superquadric")) == "train"
    with pytest.raises(ValueError, match="mixes held-out"):
        ds.split_of(("blob", "ycb"))


def test_scenes_of_more_points_give_the_network_a_random_n_of_them(files: dict[str, Any]) -> None:
    fewer = replace(SMALL, num_points=128, object_nodes=64, grasp_nodes=16)
    data = load_scenes(files["root"] / "train.npz", fewer, "train")
    with pytest.raises(ValueError, match="num_points"):  # fewer points than the network takes: refused
        load_scenes(files["root"] / "train.npz", replace(SMALL, num_points=512, object_nodes=256), "train")
    rows = np.arange(len(data))
    points, labels, arrays = data.batch(rows, np.random.default_rng(0))
    assert points.shape == (len(rows), 128, 3) and labels.grasp_score.shape == (len(rows), 128)
    for row in rows:  # each drawn point is one of the scene's, with its own labels
        stored = data.points[row]
        where = [int(np.flatnonzero((stored == p).all(axis=1))[0]) for p in points[row].numpy()]
        assert len(set(where)) == 128
        np.testing.assert_array_equal(arrays["grasp_score"][row], data.arrays["grasp_score"][row][where])
        score, valid = arrays["grasp_score"][row], arrays["score_valid"][row]
        np.testing.assert_array_equal(arrays["hop_level"][row], ds.hop_levels(score, valid, SMALL.max_hop_level))
    again, _, _ = data.batch(rows, np.random.default_rng(0))
    other, _, _ = data.batch(rows, np.random.default_rng(1))
    assert torch.equal(again, points) and not torch.equal(other, points)  # the generator decides


def test_tiny_training_checkpoints_resumes_and_exports_with_parity(files: dict[str, Any], tmp_path: Path) -> None:
    root = files["root"]
    train_path, test_path = root / "train.npz", root / "held_out.npz"
    with pytest.raises(ValueError, match="'held_out' file"):
        load_scenes(test_path, SMALL, "train")  # the held-out families never train
    with pytest.raises(ValueError, match="num_points"):
        load_scenes(train_path, replace(SMALL, num_points=512, object_nodes=256), "train")

    one = TrainConfig(epochs=1, batch_size=2, lr=3e-3)
    _, log = train(train_path, test_path, tmp_path / "run", SMALL, one, progress=False)
    assert (tmp_path / "run" / "checkpoint.pt").exists() and len(log["history"]) == 1
    on_disk = json.loads((tmp_path / "run" / "log.json").read_text())
    epoch = on_disk["history"][0]
    assert set(epoch["train_loss"]) == {"total", "mask", "grasp", "level", "width", "angle", "depth", "view"}
    assert np.isfinite(list(epoch["train_loss"].values())).all() and epoch["train_seconds"] > 0
    held_out = epoch["held_out"]
    assert 0.0 <= held_out["mask_accuracy"] <= 1.0 and held_out["scenes"] == 1
    assert on_disk["loss_weights"]["mask"] == 0.5 and on_disk["data"]["test"]["split"] == "held_out"

    resumed, log = train(train_path, test_path, tmp_path / "run", SMALL, replace(one, epochs=2), progress=False)
    assert log["resumed_at_epoch"] == 2 and [h["epoch"] for h in log["history"]] == [1, 2]
    straight, _ = train(train_path, test_path, tmp_path / "straight", SMALL, replace(one, epochs=2), progress=False)
    for name, value in straight.state_dict().items():  # a resumed run is the uninterrupted one
        torch.testing.assert_close(resumed.state_dict()[name], value, rtol=0, atol=0, msg=name)
    with pytest.raises(ValueError, match="other settings"):
        train(train_path, test_path, tmp_path / "run", SMALL, replace(one, lr=1e-3), progress=False)

    net, state = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    assert state["epoch"] == 2
    card = export(net, tmp_path / "onnx", test_path, log, version="test")
    # both enforced (export raises otherwise): exactly on random clouds, tie-aware on the held-out scenes
    exact, held_out = card["parity"]["random_clouds"], card["parity"]["held_out_scenes"]
    assert exact["rule"]["tie_margin"] == PARITY_TOLERANCE and not exact["failures"] and not held_out["failures"]
    assert max(o["max_difference"] for o in exact["outputs"].values()) <= PARITY_TOLERANCE
    assert exact["outputs"]["grasp_index"]["overlap"] >= exact["rule"]["min_overlap"]
    assert set(held_out["outputs"]) == set(exact["outputs"]) and held_out["outputs"]["grasp_index"]["overlap"] >= 0.95
    on_card = json.loads((tmp_path / "onnx" / CARD_FILE).read_text())
    assert on_card["metrics"]["held_out"] == log["held_out"] and on_card["trained"]["epochs"] == 2
    assert on_card["metrics"]["held_out_families"] == ["blob"] and "network_box" in on_card["preprocessing"]
    assert on_card["latency_ms"]["256"]["median_ms"] > 0 and on_card["onnx_bytes"] > 0
    markdown = (tmp_path / "onnx" / "MODEL_CARD.md").read_text()
    assert "| 256 |" in markdown and "blob" in markdown and "Trained 2 epochs" in markdown
    crop = on_card["preprocessing"]["crop"]
    assert crop["half_extent_xy"] == PARAMS.crop_half_extent and crop["z_min"] < 0 < crop["z_max"]
    # another K of grasp nodes: the same weights, the card says both
    fewer = with_grasp_nodes(net, 8)
    assert fewer.config.grasp_nodes == 8 and torch.equal(
        fewer.state_dict()["pose.view.weight"], net.state_dict()["pose.view.weight"]
    )
    card_k = export(fewer, tmp_path / "onnx_k8", test_path, log, version="test")
    assert card_k["network"]["grasp_nodes"] == 8 and card_k["trained"]["net_config"]["grasp_nodes"] == SMALL.grasp_nodes
    with pytest.raises(ValueError, match="shipped"):
        export(net, SHIPPED_DIRECTORY / "sub", test_path, log, version="test")
    with pytest.raises(ValueError, match="shipped"):
        export(net, SHIPPED_DIRECTORY.parent / "v9", test_path, log, version="test")
    assert not SHIPPED_DIRECTORY.exists() or not (SHIPPED_DIRECTORY / "sub").exists()


def test_the_ablation_trains_each_variant_alike_and_tabulates_them(files: dict[str, Any], tmp_path: Path) -> None:
    """``models.graphgrasp.ablation``'s own command on the tiny scenes: the four variants of
    Table 3 trained into their folders with the same epochs and seed, then a second call over
    all of them only reads what they left (no epoch trained again) and writes the table."""
    root = files["root"]
    common = [
        "--train", str(root / "train.npz"), "--test", str(root / "held_out.npz"), "--out", str(tmp_path),
        "--config-json", json.dumps(SMALL.to_dict()), "--epochs", "1", "--lr", "3e-3", "--quiet", "--tail", "2",
    ]  # fmt: skip
    assert ablation.main([*common, "--variants", "no_multi_metric"]) == 0
    trained = json.loads((tmp_path / "no_multi_metric" / "log.json").read_text())
    assert trained["train_config"]["score_labels"] == "graspable" and trained["history"][0]["train_loss"]["level"] == 0
    assert ablation.main(common) == 0
    again = json.loads((tmp_path / "no_multi_metric" / "log.json").read_text())
    assert again["history"] == trained["history"]  # resumed, not retrained
    table = json.loads((tmp_path / "ablation.json").read_text())
    rows = {r["variant"]: r for r in table["rows"]}
    assert list(rows) == list(ablation.VARIANTS)
    assert (rows["full"]["L"], rows["full"]["G"], rows["full"]["E"]) == (True, True, True)
    assert not rows["no_local_global"]["L"] and not rows["no_graph_transformer"]["G"]
    assert not rows["no_multi_metric"]["E"]
    logs = {name: json.loads((tmp_path / name / "log.json").read_text()) for name in rows}
    assert logs["no_local_global"]["net_config"]["local_global"] is False
    assert logs["no_graph_transformer"]["net_config"]["graph_transformer"] is False
    assert {log["train_config"]["seed"] for log in logs.values()} == {0}
    assert rows["full"]["parameters"] > rows["no_local_global"]["parameters"]
    for row in rows.values():
        assert row["epochs"] == 1 and row["tail_epochs"] == 1 and row["score_auc_executed_tail_sd"] is None
        # an untrained network's nodes may miss every labelled object point of the one held-out scene
        assert isinstance(row["held_out"]["graspable_node_points"], int)
    assert any(row["held_out"]["graspable_node_points"] > 0 for row in rows.values())
    for name, row in rows.items():
        assert row["intervals"]["rounds"] == 1000
        assert (row["intervals"]["top1_executed_success_minus_full_ci"] is None) == (name == "full")
    markdown = (tmp_path / "ablation.md").read_text()
    assert sum(line.startswith("|") for line in markdown.splitlines()) == 2 + len(rows)
    assert "no_graph_transformer" in markdown
    with pytest.raises(SystemExit):
        ablation.main([*common, "--variants", "no_such_thing"])


def test_scene_bootstrap_intervals_and_paired_differences() -> None:
    """A ranker that orders every scene's points right against one that orders them at random:
    the paired difference's interval excludes 0, a variant equal to full differs by exactly 0."""
    rng = np.random.default_rng(0)
    perfect, noisy = [], []
    for _ in range(40):
        success = rng.random(12) < 0.5
        graspable = rng.random(30) < 0.4
        perfect.append(
            SceneScores(success + 0.1 * rng.random(12), success, graspable + 0.1 * rng.random(30), graspable)
        )
        noisy.append(SceneScores(rng.random(12), success, rng.random(30), graspable))
    intervals = ablation.scene_bootstrap({"full": perfect, "no_graph_transformer": noisy, "same": perfect}, 200)
    assert (
        intervals["full"]["score_auc_executed_ci"][0] > 0.99
        and intervals["full"]["score_auc_executed_minus_full_ci"] is None
    )
    low, high = intervals["no_graph_transformer"]["score_auc_graspable_minus_full_ci"]
    assert high < 0 and 0.3 < -low < 0.7  # about the gap between an AUC of 1 and one of 0.5
    assert intervals["same"]["top1_executed_success_minus_full_ci"] == [0.0, 0.0]
    with pytest.raises(ValueError, match="same held-out scenes"):
        ablation.scene_bootstrap({"full": perfect, "other": noisy[:10]}, 10)
