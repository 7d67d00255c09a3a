"""GraphGrasp (models/graphgrasp): each module's shapes, the sparse adjacency against
the dense one, permutation equivariance, the loss (finite, masked, decreasing in a
tiny training run on synthetic boxes) and the ONNX export's parity, output by
output. Real torch and onnxruntime, a small config (N = 256) so the file runs in
seconds on one core."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from models.graphgrasp.export import (
    EXACT,
    EXACT_BUT_TIES,
    OUTPUT_NAMES,
    TIE_AWARE,
    GraphGraspInference,
    OutputOf,
    check_output_parity,
    compare_outputs,
    example_inputs,
    export_graphgrasp,
    measure_output_parity,
)
from models.graphgrasp.loss import GraphGraspLabels, LossWeights, graphgrasp_loss, masked_mean
from models.graphgrasp.network import (
    GraphAdjacency,
    GraphGrasp,
    GraphGraspConfig,
    approach_views,
    dense_adjacency,
    gather_points,
    knn,
    paper_scale_config,
    parameter_count,
)
from models.onnx_export import PARITY_TOLERANCE, ParityError
from service.core.gripper import BAXTER_ELECTRIC
from service.runtime.onnx_model import CARD_FILE, MODEL_FILE
from service.scenes import synthetic

# knn_chunk 100 does not divide 256: the shorter last block is exercised too.
SMALL = GraphGraspConfig(
    num_points=256,
    neighbors=16,
    knn_chunk=100,
    point_mlp=(16, 32),
    hop_dim=32,
    global_mlp=(32,),
    position_mlp=(16,),
    edge_mlp=(64,),
    attention_heads=2,
    head_dim=16,
    object_mlp=(64,),
    object_nodes=128,
    gcn_widths=(64, 64, 64),
    head_hidden=32,
    grasp_nodes=16,
    num_views=60,
)


# permutation checks: sums over the points run in another order, so not bit-equal
ATOL, RTOL = 2e-5, 1e-4


@pytest.fixture(autouse=True)
def one_thread() -> None:
    torch.set_num_threads(1)


def small_net(seed: int = 0, **changes: Any) -> GraphGrasp:
    torch.manual_seed(seed)
    return GraphGrasp(replace(SMALL, **changes)).eval()


def random_points(batch: int, seed: int = 0, n: int = SMALL.num_points) -> torch.Tensor:
    return torch.from_numpy(np.random.default_rng(seed).uniform(0.0, 0.3, (batch, n, 3)).astype(np.float32))


def camera_like_points(n: int = 2048) -> np.ndarray:
    """(1, n, 3) float32: a rendered D415 view of the standard scene, the 30 x 30 cm about the
    table centre, n points drawn at random (the network's input as the dataset draws it)."""
    scene = synthetic.standard_scene(seed=0)
    points = synthetic.render_point_cloud(scene).points_world
    centre = np.array([*synthetic.DEFAULT_CENTER_XY, 0.0])
    local = points - centre
    inside = local[(np.abs(local[:, 0]) <= 0.15) & (np.abs(local[:, 1]) <= 0.15) & (local[:, 2] > -0.03)]
    drawn = np.random.default_rng(0).choice(len(inside), n, replace=False)
    return inside[drawn][None].astype(np.float32)


def test_knn_is_the_brute_force_nearest_others() -> None:
    points = random_points(2, seed=1)
    index = knn(points, 8, chunk=100).numpy()
    p = points.numpy().astype(np.float64)
    distances = ((p[:, :, None, :] - p[:, None, :, :]) ** 2).sum(-1)
    distances[:, np.arange(256), np.arange(256)] = np.inf
    np.testing.assert_array_equal(index, np.argsort(distances, axis=-1, kind="stable")[:, :, :8])


def test_sparse_adjacency_powers_equal_the_dense_symmetric_normalised_ones() -> None:
    points = random_points(2, seed=2)
    dense = dense_adjacency(points, 8)
    torch.testing.assert_close(dense, dense.transpose(1, 2))  # symmetric
    assert torch.linalg.eigvalsh(dense.double()).abs().max() <= 1.0 + 1e-6  # normalised: a hop never grows
    # every pair a candidate: the neighbour lists are the dense matrix exactly
    graph = GraphAdjacency.from_points(points, 8, chunk=64, candidates=255)
    x = torch.randn(2, 256, 5)
    sparse_x, dense_x = x, x
    for _ in range(3):  # Â^h F for h = 1, 2, 3 without forming Â^h
        sparse_x, dense_x = graph.propagate(sparse_x), dense @ dense_x
        torch.testing.assert_close(sparse_x, dense_x, atol=1e-5, rtol=1e-5)
    # the 2k nearest as candidates (the network's): A^T's edges beyond them are the only loss
    default = GraphAdjacency.from_points(points, 8, chunk=64)
    assert default.candidates.shape == (2, 256, 16) and default.index.shape == (2, 256, 8)
    dense_edges = int((dense > 0).sum()) - 2 * 256
    kept = int((default.weight > 0).sum())
    assert kept <= dense_edges and kept >= 0.97 * dense_edges, (kept, dense_edges)


def test_the_adjacency_keeps_nearly_every_edge_of_a_camera_view() -> None:
    """On a real view of the cell (a table-top pile, the 2,048 points the network sees), the
    default lists keep every edge of the symmetric graph but a few: the loss is bounded."""
    points = torch.from_numpy(camera_like_points())
    dense = dense_adjacency(points, 32)
    graph = GraphAdjacency.from_points(points, 32, chunk=1024)
    dense_edges = int((dense > 0).sum()) - points.shape[1]
    kept = int((graph.weight > 0).sum())
    assert kept >= 0.99 * dense_edges, (kept, dense_edges)


def test_module_output_shapes_and_ranges() -> None:
    net = small_net()
    b, n, cfg = 2, SMALL.num_points, SMALL
    points = random_points(b)
    graph = GraphAdjacency.from_points(points, cfg.neighbors, cfg.knn_chunk)
    assert graph.index.shape == (b, n, cfg.neighbors) and graph.inv_sqrt_degree.shape == (b, n, 1)
    with torch.no_grad():
        scene = net.scene(points, None, graph)
        assert scene.features.shape == (b, n, cfg.scene_dim) and scene.global_feature.shape == (b, cfg.hop_dim)
        obj = net.object(scene.features)
        assert obj.features.shape == (b, n, cfg.scene_dim) and obj.object_logits.shape == (b, n)
        assert obj.attention_map.shape == (b, cfg.head_dim, cfg.head_dim)
        out = net(points)
    m, k = cfg.object_nodes, cfg.grasp_nodes
    assert out.object_index.shape == (b, m) and out.node_grasp_score.shape == (b, m)
    assert out.node_hop_level.shape == (b, m) and out.grasp_index.shape == (b, k)
    assert torch.equal(out.pose_index, out.grasp_index)
    assert out.pose.view_logits.shape == (b, k, cfg.num_views)
    assert out.pose.angle_logits.shape == (b, k, cfg.num_angles)
    assert out.pose.depth_logits.shape == (b, k, len(cfg.depths)) and out.pose.width.shape == (b, k)
    assert bool(((out.node_grasp_score >= 0) & (out.node_grasp_score <= 1)).all())
    assert bool(((out.node_hop_level >= 0) & (out.node_hop_level <= cfg.max_hop_level)).all())
    width = out.pose.width
    assert bool(((width >= BAXTER_ELECTRIC.min_width) & (width <= BAXTER_ELECTRIC.max_width)).all())
    # the object-graph nodes are the M highest object logits; the grasp nodes are among them, highest S first
    top = torch.topk(out.object_logits, m, dim=1).indices
    assert torch.equal(out.object_index, top)
    node_of_grasp = (out.grasp_index[:, :, None] == out.object_index[:, None, :]).float().argmax(-1)
    chosen = torch.gather(out.node_grasp_score, 1, node_of_grasp)
    assert bool((chosen[:, :-1] >= chosen[:, 1:]).all()) and bool((chosen[:, -1:] >= out.node_grasp_score).any())
    with torch.no_grad():
        everywhere = net(points, pose_at_all_nodes=True)
    assert torch.equal(everywhere.pose_index, everywhere.object_index)
    assert everywhere.pose.view_logits.shape == (b, m, cfg.num_views)

    with_normals = small_net(use_normals=True)
    normals = torch.nn.functional.normalize(torch.randn(b, n, 3), dim=-1)
    with torch.no_grad():
        assert with_normals(points, normals).object_logits.shape == (b, n)
    with pytest.raises(ValueError, match="normals"):
        with_normals(points)
    with pytest.raises(ValueError, match="num_points"):
        net(random_points(1, n=200))


def test_permuting_the_points_permutes_the_outputs() -> None:
    """Per-point outputs follow the permutation, the chosen nodes are the same points,
    and the pooled outputs (F_gl, the attention map α, the top-K pose outputs) do not change.

    A_rand, the one random piece, is no exception: it connects feature channels (it is
    d x d x d), not points, so it commutes with any reordering of the points. What would
    break equivariance is the paper's random connection of *points* in Sec. 3.3's initial
    graph; the kNN graph here has none. Sums over the points are taken in another order,
    hence a tolerance rather than equality."""
    net = small_net()
    points = random_points(2, seed=3)
    perm = torch.from_numpy(np.random.default_rng(4).permutation(SMALL.num_points))
    with torch.no_grad():
        a, b = net(points), net(points[:, perm])
        served_a, served_b = GraphGraspInference(net)(points), GraphGraspInference(net)(points[:, perm])
    torch.testing.assert_close(b.object_logits, a.object_logits[:, perm], atol=ATOL, rtol=RTOL)
    assert torch.equal(perm[b.object_index], a.object_index)  # the same points, in the same order
    assert torch.equal(perm[b.grasp_index], a.grasp_index)
    torch.testing.assert_close(b.node_grasp_score, a.node_grasp_score, atol=ATOL, rtol=RTOL)
    torch.testing.assert_close(b.node_hop_level, a.node_hop_level, atol=ATOL, rtol=RTOL)
    for name in ("view_logits", "angle_logits", "depth_logits", "width"):
        torch.testing.assert_close(getattr(b.pose, name), getattr(a.pose, name), atol=ATOL, rtol=RTOL)
    torch.testing.assert_close(b.global_feature, a.global_feature, atol=ATOL, rtol=RTOL)
    torch.testing.assert_close(b.attention_map, a.attention_map, atol=ATOL, rtol=RTOL)
    for i, name in enumerate(OUTPUT_NAMES):
        if name in ("object_probability", "grasp_score", "hop_level"):  # per input point
            torch.testing.assert_close(served_b[i], served_a[i][:, perm], atol=ATOL, rtol=RTOL)
        elif name == "grasp_index":
            assert torch.equal(perm[served_b[i]], served_a[i])
        else:  # per grasp node, in score order
            torch.testing.assert_close(served_b[i], served_a[i], atol=ATOL, rtol=RTOL)


def test_random_adjacency_is_a_fixed_seeded_buffer() -> None:
    first, second = small_net(seed=0), small_net(seed=1)  # different initial weights
    assert torch.equal(first.object.random_adjacency, second.object.random_adjacency)  # same config, same A_rand
    other = small_net(random_adjacency_seed=1)
    assert not torch.equal(first.object.random_adjacency, other.object.random_adjacency)
    assert "object.random_adjacency" in first.state_dict()  # a checkpoint carries it
    values = torch.unique(first.object.random_adjacency)
    assert len(values) == 2 and float(values[0]) == 0.0  # a 0/1 graph, scaled
    assert parameter_count(first) == sum(p.numel() for p in first.parameters())  # a buffer, not a weight


def test_parameter_counts_are_the_documented_ones() -> None:
    # the numbers the network docstring states (the paper's model: 3.2 M)
    assert parameter_count(GraphGrasp()) == 239_872
    assert parameter_count(GraphGrasp(paper_scale_config())) == 913_600


ABLATIONS = ({"local_global": False}, {"graph_transformer": False}, {"local_global": False, "graph_transformer": False})


@pytest.mark.parametrize("switches", ABLATIONS, ids=lambda c: ",".join(f"no_{k}" for k in c))
def test_ablated_networks_keep_the_outputs_equivariance_and_export_parity(
    switches: dict[str, bool], tmp_path: Path
) -> None:
    """Table 3's variants: the same outputs (the pooled piece they drop is None), still equivariant
    to a permutation of the points, fewer weights, and an ONNX graph with every output in parity."""
    net = small_net(**switches)
    assert parameter_count(net) < parameter_count(small_net())
    points = random_points(2, seed=3)
    perm = torch.from_numpy(np.random.default_rng(4).permutation(SMALL.num_points))
    with torch.no_grad():
        a, b = net(points), net(points[:, perm])
    assert (a.global_feature is None) == (not switches.get("local_global", True))
    assert (a.attention_map is None) == (not switches.get("graph_transformer", True))
    assert a.node_grasp_score.shape == (2, SMALL.object_nodes) and a.grasp_index.shape == (2, SMALL.grasp_nodes)
    torch.testing.assert_close(b.object_logits, a.object_logits[:, perm], atol=ATOL, rtol=RTOL)
    assert torch.equal(perm[b.object_index], a.object_index)
    torch.testing.assert_close(b.node_grasp_score, a.node_grasp_score, atol=ATOL, rtol=RTOL)

    export_graphgrasp(net, tmp_path / "ablated", version="test")
    card = json.loads((tmp_path / "ablated" / CARD_FILE).read_text())
    assert GraphGraspConfig.from_dict(card["network"]) == GraphGraspConfig.from_dict(SMALL.to_dict() | switches)
    # random clouds, which tie no kNN distance, under the rule the export enforces on them
    feed = {"points": random_points(3, seed=9).numpy()}
    assert not check_output_parity(net, tmp_path / "ablated", feed, batch_sizes=(1, 3), rule=EXACT_BUT_TIES).failures


def test_a_config_without_the_switches_is_the_full_network_and_the_ablations_are_smaller() -> None:
    # a card written before the switches existed (the shipped v1's) reads as the full network
    assert GraphGraspConfig.from_dict({k: v for k, v in SMALL.to_dict().items() if k not in ABLATIONS[2]}) == SMALL
    assert parameter_count(GraphGrasp(GraphGraspConfig(local_global=False))) == 206_848
    assert parameter_count(GraphGrasp(GraphGraspConfig(graph_transformer=False))) == 215_104


def test_approach_views_are_unit_and_spread() -> None:
    views = approach_views(300)
    np.testing.assert_allclose(np.linalg.norm(views, axis=1), 1.0, atol=1e-12)
    assert np.abs(views.mean(axis=0)).max() < 0.01  # the lattice covers the sphere evenly


def box_scene(rng: np.random.Generator, cfg: GraphGraspConfig) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """A table plane with one or two boxes on it (m) and labels by a fixed rule: box
    points are objects; a top-face point scores by its nearness to the face's centre,
    a side point 0.2; the hop level is the paper's floor((S - S_min) / (S_max - S_min) H_S);
    the pose labels (top faces only, some left out) approach from above and close across
    the box's short side."""
    n = cfg.num_points
    views = approach_views(cfg.num_views)
    points = np.zeros((n, 3))
    labels = {
        "object_mask": np.zeros(n),
        "grasp_score": np.zeros(n),
        "view": np.zeros(n, dtype=np.int64),
        "angle": np.zeros(n, dtype=np.int64),
        "depth": np.ones(n, dtype=np.int64),
        "width": np.zeros(n),
        "pose_valid": np.zeros(n, dtype=bool),
    }
    boxes = int(rng.integers(1, 3))
    on_boxes = n // 2
    background = n - on_boxes
    points[:background, :2] = rng.uniform(-0.15, 0.15, (background, 2))
    points[:background, 2] = rng.normal(0.0, 0.001, background)
    start = background
    for b in range(boxes):
        count = on_boxes // boxes if b < boxes - 1 else n - start
        size = rng.uniform([0.03, 0.02, 0.03], [0.06, 0.04, 0.08])
        centre = np.array([-0.07 + 0.14 * b, rng.uniform(-0.05, 0.05)])
        yaw = rng.uniform(0.0, np.pi)
        top = rng.random(count) < 0.6
        local = rng.uniform(-0.5, 0.5, (count, 3)) * size
        local[top, 2] = size[2] / 2
        side = ~top
        axis = rng.integers(0, 2, side.sum())
        sign = rng.choice([-0.5, 0.5], side.sum())
        local[np.flatnonzero(side), axis] = sign * size[axis]
        rotation = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
        block = slice(start, start + count)
        points[block, :2] = local[:, :2] @ rotation.T + centre
        points[block, 2] = local[:, 2] + size[2] / 2
        labels["object_mask"][block] = 1.0
        nearness = 1.0 - np.linalg.norm(local[:, :2] / size[:2], axis=1) / np.sqrt(0.5)
        labels["grasp_score"][block] = np.where(top, np.clip(nearness, 0.0, 1.0), 0.2)
        labels["view"][block] = int(np.argmax(views[:, 2]))  # the view above: approach straight down
        closing = (yaw + np.pi / 2) % np.pi if size[1] < size[0] else yaw % np.pi  # across the short side
        labels["angle"][block] = int(closing / np.pi * cfg.num_angles) % cfg.num_angles
        labels["width"][block] = np.clip(size[:2].min() + 0.005, cfg.min_width, cfg.max_width)
        labels["pose_valid"][block] = top & (rng.random(count) < 0.8)
        start += count
    s = labels["grasp_score"]
    labels["hop_level"] = np.floor((s - s.min()) / (s.max() - s.min()) * cfg.max_hop_level)
    return points, labels


def box_batch(scenes: int, seed: int, cfg: GraphGraspConfig) -> tuple[torch.Tensor, GraphGraspLabels]:
    rng = np.random.default_rng(seed)
    made = [box_scene(rng, cfg) for _ in range(scenes)]
    points = torch.from_numpy(np.stack([p for p, _ in made]).astype(np.float32))

    def stacked(key: str, dtype: torch.dtype) -> torch.Tensor:
        return torch.from_numpy(np.stack([labels[key] for _, labels in made])).to(dtype)

    every = torch.ones(points.shape[:2], dtype=torch.bool)
    return points, GraphGraspLabels(
        object_mask=stacked("object_mask", torch.float32),
        object_valid=every,
        grasp_score=stacked("grasp_score", torch.float32),
        hop_level=stacked("hop_level", torch.float32),
        score_valid=every,
        view=stacked("view", torch.int64),
        angle=stacked("angle", torch.int64),
        depth=stacked("depth", torch.int64),
        width=stacked("width", torch.float32),
        pose_valid=stacked("pose_valid", torch.bool),
    )


def test_the_loss_is_finite_and_falls_in_a_tiny_training_run() -> None:
    net = small_net(seed=0).train()
    points, labels = box_batch(3, seed=5, cfg=SMALL)
    optimiser = torch.optim.Adam(net.parameters(), lr=3e-3)
    history = []
    for _ in range(40):
        terms = graphgrasp_loss(net(points, pose_at_all_nodes=True), labels, SMALL)
        optimiser.zero_grad()
        terms.total.backward()
        optimiser.step()
        history.append(terms.as_floats())
    assert all(np.isfinite(list(h.values())).all() for h in history)
    first, last = history[0], history[-1]
    assert last["total"] < 0.3 * first["total"], [round(h["total"], 3) for h in history]
    # the object head, the score heads and a pose head each learn their rule
    assert last["mask"] < 0.3 * first["mask"] and last["grasp"] < 0.6 * first["grasp"]
    assert last["view"] < 0.1 * first["view"]
    weights = LossWeights()
    expected = (
        weights.mask * last["mask"]
        + weights.grasp * last["grasp"]
        + weights.level * last["level"]
        + weights.width * last["width"]
        + weights.angle * (last["angle"] + last["depth"])
        + weights.view * last["view"]
    )
    assert last["total"] == pytest.approx(expected, rel=1e-5)


def test_graspable_labels_train_s_as_a_classifier_without_the_hop_level() -> None:
    """Table 3's row without E: S learns by cross-entropy whether a point's best grasp is a
    positive (the pose label), and the hop level is not trained."""
    net = small_net(seed=0).train()
    points, labels = box_batch(3, seed=5, cfg=SMALL)
    # a rule of the geometry alone (the centres of the top faces), not box_batch's pose labels, a
    # random 80% of the tops, which no network can learn beyond their rate
    labels = replace(labels, pose_valid=labels.grasp_score > 0.5)
    optimiser = torch.optim.Adam(net.parameters(), lr=3e-3)
    history = []
    for _ in range(60):
        terms = graphgrasp_loss(net(points, pose_at_all_nodes=True), labels, SMALL, score_labels="graspable")
        optimiser.zero_grad()
        terms.total.backward()
        optimiser.step()
        history.append(terms.as_floats())
    assert all(h["level"] == 0.0 for h in history)
    late = np.mean([h["grasp"] for h in history[-10:]])
    assert late < 0.93 * history[0]["grasp"], [round(h["grasp"], 3) for h in history]
    out = net(points, pose_at_all_nodes=True)
    graspable = torch.gather(labels.pose_valid, 1, out.object_index)
    expected = torch.nn.functional.binary_cross_entropy(out.node_grasp_score, graspable.float())
    got = graphgrasp_loss(out, labels, SMALL, score_labels="graspable").grasp
    torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)  # every node labelled in box_batch
    with pytest.raises(ValueError, match="score_labels"):
        graphgrasp_loss(out, labels, SMALL, score_labels="graspness")


def test_missing_labels_contribute_nothing() -> None:
    net = small_net(seed=0)
    points, labels = box_batch(2, seed=6, cfg=SMALL)
    with torch.no_grad():
        out = net(points, pose_at_all_nodes=True)
    rng = torch.Generator().manual_seed(0)
    hidden = torch.rand(points.shape[:2], generator=rng) < 0.5

    def masked(clean: GraphGraspLabels, garbage: bool) -> GraphGraspLabels:
        """Half the labels marked missing; with ``garbage`` their values become NaN or invalid classes."""

        def f(x: torch.Tensor) -> torch.Tensor:
            return torch.where(hidden, torch.full_like(x, float("nan")), x) if garbage else x

        def c(x: torch.Tensor) -> torch.Tensor:
            return torch.where(hidden, torch.full_like(x, 9999), x) if garbage else x

        return GraphGraspLabels(
            object_mask=f(clean.object_mask),
            object_valid=clean.object_valid & ~hidden,
            grasp_score=f(clean.grasp_score),
            hop_level=f(clean.hop_level),
            score_valid=clean.score_valid & ~hidden,
            view=c(clean.view),
            angle=c(clean.angle) - 10000 * hidden.long() if garbage else clean.angle,  # negative classes too
            depth=c(clean.depth),
            width=f(clean.width),
            pose_valid=clean.pose_valid & ~hidden,
        )

    plain = graphgrasp_loss(out, masked(labels, garbage=False), SMALL).as_floats()
    spoiled = graphgrasp_loss(out, masked(labels, garbage=True), SMALL).as_floats()
    assert plain == pytest.approx(spoiled, rel=1e-6) and np.isfinite(list(spoiled.values())).all()
    full = graphgrasp_loss(out, labels, SMALL).as_floats()
    assert full["mask"] != pytest.approx(plain["mask"])  # the mask did take points out

    nothing = torch.zeros(points.shape[:2], dtype=torch.bool)
    unlabelled = replace(labels, object_valid=nothing, score_valid=nothing, pose_valid=nothing)
    live = small_net(seed=0).train()
    terms = graphgrasp_loss(live(points), unlabelled, SMALL)
    assert float(terms.total.detach()) == 0.0
    terms.total.backward()  # no labels: a zero loss, and gradients that are zero, not NaN
    assert all(p.grad is None or bool(torch.isfinite(p.grad).all()) for p in live.parameters())
    assert float(masked_mean(torch.ones(3), torch.zeros(3, dtype=torch.bool))) == 0.0


def test_onnx_export_parity_output_by_output(tmp_path: Path) -> None:
    net = small_net(seed=0)
    model = export_graphgrasp(net, tmp_path / "graphgrasp", version="test")
    assert {p.name for p in (tmp_path / "graphgrasp").iterdir()} == {MODEL_FILE, CARD_FILE}
    card = json.loads((tmp_path / "graphgrasp" / CARD_FILE).read_text())
    assert card["name"] == "graphgrasp" and list(card["inputs"]) == ["points"]
    assert list(card["outputs"]) == list(OUTPUT_NAMES) and card["inputs"]["points"] == [-1, SMALL.num_points, 3]
    assert len(card["preprocessing"]["views"]) == SMALL.num_views and card["parameters"] == parameter_count(net)
    assert card["preprocessing"]["max_width"] == BAXTER_ELECTRIC.max_width
    assert GraphGraspConfig.from_dict(card["network"]) == SMALL

    points, _ = box_batch(3, seed=7, cfg=SMALL)
    feed = {"points": points.numpy()}
    # batch 1 and 3: neither is the traced batch of 2, so the batch axis is really dynamic
    report = check_output_parity(net, tmp_path / "graphgrasp", feed, batch_sizes=(1, 3), rule=EXACT)
    assert [o.name for o in report.outputs] == list(OUTPUT_NAMES) and not report.failures
    assert max(o.max_difference for o in report.outputs) <= PARITY_TOLERANCE
    assert report["grasp_index"].overlap == 1.0 and report["grasp_index"].fraction_over_tolerance == 0.0
    assert json.loads(json.dumps(report.as_dict()))["rule"]["same_order"] is True  # card-ready

    with torch.no_grad():
        expected = GraphGraspInference(net)(points)
    np.testing.assert_allclose(model.run(feed), expected[0].numpy(), atol=PARITY_TOLERANCE)  # first: object_probability
    widths = OutputOf(tmp_path / "graphgrasp", "width").run(feed)
    assert widths.shape == (3, SMALL.grasp_nodes)
    assert ((widths >= BAXTER_ELECTRIC.min_width - 1e-6) & (widths <= BAXTER_ELECTRIC.max_width + 1e-6)).all()
    grasp_points = OutputOf(tmp_path / "graphgrasp", "grasp_points").run(feed)
    index = OutputOf(tmp_path / "graphgrasp", "grasp_index").run(feed)
    np.testing.assert_array_equal(grasp_points, gather_points(points, torch.from_numpy(index)).numpy())


def grid_cloud(spacing: float, jitter: float = 0.0, seed: int = 0) -> np.ndarray:
    """(1, 256, 3) a 16 x 16 grid on a plane (m), a camera raster's tied distances; ``jitter``
    the standard deviation of a normal offset per coordinate."""
    i, j = np.meshgrid(np.arange(16), np.arange(16), indexing="ij")
    grid = np.stack([i.ravel() * spacing, j.ravel() * spacing, np.zeros(256)], axis=-1) + [0.013, 0.021, 0.0]
    grid += np.random.default_rng(seed).normal(0.0, jitter, grid.shape)
    return grid[None].astype(np.float32)


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The tests' network (seed 0) and one with other weights (seed 1), exported once."""
    root = tmp_path_factory.mktemp("graphgrasp_parity")
    for seed in (0, 1):
        export_graphgrasp(small_net(seed=seed), root / f"seed{seed}", version="test")
    return {"same": root / "seed0", "other": root / "seed1"}


def test_tie_aware_parity_on_random_clouds_and_ties(exported: dict[str, Path]) -> None:
    net = small_net(seed=0)
    clouds = {"points": example_inputs(net, batch=3, seed=1)[0].numpy()}
    for rule in (EXACT, TIE_AWARE):  # where nothing ties the tie-aware rule has nothing to allow
        report = check_output_parity(net, exported["same"], clouds, batch_sizes=(1, 3), rule=rule)
        assert report["object_probability"].max_difference <= PARITY_TOLERANCE
        assert report["grasp_index"].overlap == 1.0 and report["grasp_index"].near_ties == 0

    # An exact grid: nearly every point's k-th neighbour ties, and torch and onnxruntime break
    # exact ties by their own TopK policy, not by rounding. Every value stays within the
    # swap bound, but far more points than the swap fraction differ: the rule's stated limit.
    exact = measure_output_parity(net, exported["same"], {"points": grid_cloud(1 / 128)}, batch_sizes=(1,))
    assert exact["object_probability"].max_difference <= TIE_AWARE.swap_bound
    assert exact["object_probability"].fraction_over_tolerance > 0.1
    assert any(f.startswith("output 'object_probability': swap fraction") for f in exact.failures)
    with pytest.raises(ParityError, match="'object_probability': swap fraction"):
        check_output_parity(net, exported["same"], {"points": grid_cloud(1 / 128)}, batch_sizes=(1,))


def test_parity_fails_against_a_network_with_other_weights(exported: dict[str, Path]) -> None:
    points, _ = box_batch(1, seed=7, cfg=SMALL)
    with pytest.raises(ParityError, match="output 'object_probability': swap"):
        check_output_parity(small_net(seed=0), exported["other"], {"points": points.numpy()}, batch_sizes=(1,))


def hand_made_outputs() -> dict[str, np.ndarray]:
    """One cloud of N = 8 points, M = 4 object nodes (0-3), K = 3 grasp rows, highest S first."""
    rng = np.random.default_rng(0)
    points = rng.uniform(0.0, 0.3, (1, 8, 3)).astype(np.float32)
    score = np.array([[0.9, 0.8, 0.7, 0.2, 0, 0, 0, 0]], dtype=np.float32)
    index = np.array([[0, 1, 2]])
    return {
        "object_probability": np.array([[0.9, 0.8, 0.7, 0.6, 0.3, 0.2, 0.1, 0.05]], dtype=np.float32),
        "grasp_score": score,
        "hop_level": 10 * score,
        "grasp_index": index,
        "grasp_points": points[:, index[0]],
        "view_probabilities": rng.dirichlet(np.ones(5), (1, 3)).astype(np.float32),
        "angle_probabilities": rng.dirichlet(np.ones(4), (1, 3)).astype(np.float32),
        "depth_probabilities": rng.dirichlet(np.ones(2), (1, 3)).astype(np.float32),
        "width": np.array([[0.02, 0.03, 0.04]], dtype=np.float32),
    }


def test_top_k_rows_are_matched_by_point_index() -> None:
    ours = hand_made_outputs()
    theirs = {k: v.copy() for k, v in ours.items()}
    for name in OUTPUT_NAMES[3:]:  # rows 0 and 2 swapped in every top-K output: the same grasps
        theirs[name][0, [0, 2]] = theirs[name][0, [2, 0]]
    report = compare_outputs(ours, theirs, object_nodes=4)
    assert not report.failures and report["grasp_index"].overlap == 1.0
    assert report["grasp_index"].fraction_over_tolerance == pytest.approx(2 / 3)  # two rows moved
    assert report["width"].max_difference == 0.0 and report["grasp_points"].max_difference == 0.0
    assert compare_outputs(ours, theirs, object_nodes=4, rule=EXACT).failures == (
        "output 'grasp_index': same order: 66.7% of a cloud's rows hold another index",
    )

    def fails(changed: dict[str, np.ndarray], wanted: str) -> None:
        failures = compare_outputs(ours, changed, object_nodes=4).failures
        assert failures and failures[0].startswith(wanted), failures

    wider = {k: v.copy() for k, v in theirs.items()}
    wider["width"][0, 0] += 1e-3  # the row now at 0 is point 2's: matched by index, it differs
    fails(wider, "output 'width': tolerance")
    moved = {k: v.copy() for k, v in theirs.items()}
    moved["grasp_points"][0, 1] += 1e-6
    fails(moved, "output 'grasp_points': same points")
    other = {k: v.copy() for k, v in theirs.items()}
    other["grasp_index"][0, 2] = 3  # point 3 for point 0: its S (0.2) is no near-tie of our K-th (0.7)
    failures = compare_outputs(ours, other, object_nodes=4).failures
    assert failures[0].startswith("output 'grasp_index': K-th tie: point 3 of cloud 0")
    assert any(f.startswith("output 'grasp_index': overlap: a cloud's two top 3 share 66.7%") for f in failures)
    swapped = {k: v.copy() for k, v in theirs.items()}
    swapped["object_probability"][0, 5] += 2e-4  # 1 of 8 points over the tolerance, within the bound
    fails(swapped, "output 'object_probability': swap fraction: 12.50%")
    far = {k: v.copy() for k, v in theirs.items()}
    far["hop_level"][0, 1] += 0.01
    failures = compare_outputs(ours, far, object_nodes=4).failures
    assert failures[1] == "output 'hop_level': swap bound: a point differs by 0.01 (allowed 0.001)"
    # point 0 left out of one side's object graph although its probability is 0.3 above the cut (0.6)
    outside = {k: v.copy() for k, v in theirs.items()}
    outside["grasp_score"][0, 0] = outside["hop_level"][0, 0] = 0.0
    failures = compare_outputs(ours, outside, object_nodes=4).failures
    assert any(f.startswith("output 'grasp_score': object-node tie: point 0 of cloud 0") for f in failures)
