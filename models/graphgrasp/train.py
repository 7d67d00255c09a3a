"""Train GraphGrasp on labelled scenes (``models.graphgrasp.dataset``), evaluate on held-out families.

    python -m models.graphgrasp.train --train data/graphgrasp/train.npz --test data/graphgrasp/held_out.npz \\
        --out runs/graphgrasp/NAME [--epochs E] [--config-json '{"num_points": 2048}'] [--batch-size 2] \\
        [--lr 0.001] [--seed 0] [--threads 1] [--no-resume] [--export DIR] [--ship VERSION]

Adam (lr 1e-3, GraspNet-baseline's: the paper gives none), the paper's loss and weights
(``loss.graphgrasp_loss``, ``LossWeights``: γ = 0.5, 0.2, 0.2, 0.2, 0.2, 0.3), the pose heads
at every object-graph node (``pose_at_all_nodes``: the top K of an untrained score are
arbitrary points). ``--train`` must be a training-family file and ``--test`` a held-out one
(their ``split``), with the network's label fields (N, views, angle and depth bins, H_S, gripper).

Writes to ``--out``: ``checkpoint.pt`` every epoch (a rerun resumes from it: the same
configs, more epochs allowed) and ``log.json`` (configs, both files' summaries, and per
epoch: the mean loss terms, the held-out metrics, seconds and CPU seconds). Held-out metrics
(``evaluate``): the loss terms; object-mask accuracy and IoU (logit > 0 against the
segmentation's mask); at the points where a grasp was executed, the AUC of the served grasp
score (``GraphGraspInference``'s: S at the object-graph nodes, 0 elsewhere) for telling the
successes from the failures, and per scene whether the executed point it scores highest
succeeded (``top1_executed_success``) against the executed success rate (what a random
choice among them gets).

``--export DIR``: the ONNX and card (``export.export_graphgrasp``), every output's parity
enforced, exactly on random clouds and by the tie-aware rule on held-out scenes (``export``),
the held-out metrics, the training's provenance and onnxruntime's latency at ``--latency-sizes``
(the network's N and the paper's 15,000) added to the card, and MODEL_CARD.md. ``--ship VERSION``
does the same into ``models/graphgrasp/VERSION``, the only way anything is written there; a run
that already has its epochs is exported from its checkpoint without training.

A scene file of more points than the network's N trains it on N of each scene's points drawn
afresh every epoch (``SceneSet.subset``; the held-out metrics on one fixed draw).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from client.sim.simulation import CellConfig
from models.graphgrasp.dataset import SceneParams, command_line, hop_levels, network_config, read_meta
from models.graphgrasp.export import (
    EXACT_BUT_TIES,
    TIE_AWARE,
    check_output_parity,
    example_inputs,
    export_graphgrasp,
    latency_by_points,
)
from models.graphgrasp.loss import SCORE_LABELS, GraphGraspLabels, LossWeights, graphgrasp_loss
from models.graphgrasp.network import GraphGrasp, GraphGraspConfig, parameter_count
from models.grasp_success.fit import auc
from models.onnx_export import write_card
from models.pointnet_grasp.dataset import git_commit
from models.pointnet_grasp.train import seed_everything
from service.runtime.onnx_model import CARD_FILE, MODEL_FILE

SHIPPED_DIRECTORY = Path(__file__).resolve().parent / "v1"  # written only by --ship
PAPER_POINTS = 15_000  # the paper's N (Sec. 4.2), where the card times the network too
LABEL_ARRAYS = (
    "object_mask",
    "grasp_score",
    "score_valid",
    "hop_level",
    "view",
    "angle",
    "depth",
    "width",
    "pose_valid",
    "executed",
    "success",
)


@dataclass(frozen=True)
class TrainConfig:
    epochs: int = 30
    batch_size: int = 2  # scenes a step
    lr: float = 1e-3  # Adam; GraspNet-baseline's rate (the paper gives none)
    seed: int = 0
    eval_batch_size: int = 4
    score_labels: str = "multi_metric"  # loss.SCORE_LABELS: "graspable" is Table 3's row without E


@dataclass(frozen=True)
class SceneSet:
    """A dataset file's points (S, N, 3) and the label arrays the loss and the metrics use."""

    path: Path
    points: np.ndarray
    arrays: dict[str, np.ndarray]
    meta: dict[str, Any]
    num_points: int  # the network's N: a scene of more points gives a random N of them a batch
    max_hop_level: int

    def __len__(self) -> int:
        return len(self.points)

    @property
    def params(self) -> SceneParams:
        return SceneParams.from_dict(self.meta["params"])

    def subset(self, rows: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Points (B, N, 3) and label arrays of scenes ``rows``: all their points, or, where the
        scenes hold more than the network's N, N of them drawn from ``rng`` (Sec. 3.3's random
        downsampling, a new draw each epoch), with S_h recomputed over the points drawn."""
        stored = self.points.shape[1]
        if stored == self.num_points:
            return self.points[rows], {k: v[rows] for k, v in self.arrays.items()}
        take = np.stack([np.sort(rng.choice(stored, self.num_points, replace=False)) for _ in rows])
        picked = rows[:, None], take
        arrays = {k: v[picked] for k, v in self.arrays.items()}
        arrays["hop_level"] = np.stack(
            [hop_levels(s, v, self.max_hop_level) for s, v in zip(arrays["grasp_score"], arrays["score_valid"])]
        )
        return self.points[picked], arrays

    def batch(
        self, rows: np.ndarray, rng: np.random.Generator
    ) -> tuple[torch.Tensor, GraphGraspLabels, dict[str, np.ndarray]]:
        """Points (B, N, 3), the loss's labels and the label arrays of scenes ``rows`` (``subset``)."""
        points, arrays = self.subset(rows, rng)
        a = {k: torch.from_numpy(v) for k, v in arrays.items()}
        return torch.from_numpy(points), labels_of(a), arrays


def labels_of(a: dict[str, torch.Tensor]) -> GraphGraspLabels:
    """The loss's labels from a batch's label arrays."""
    return GraphGraspLabels(
        object_mask=a["object_mask"].float(),
        object_valid=torch.ones_like(a["object_mask"]),  # the segmentation labels every point
        grasp_score=a["grasp_score"].float(),
        hop_level=a["hop_level"].float(),
        score_valid=a["score_valid"],
        view=a["view"],
        angle=a["angle"],
        depth=a["depth"],
        width=a["width"].float(),
        pose_valid=a["pose_valid"],
    )


def load_scenes(path: Path, config: GraphGraspConfig, split: str) -> SceneSet:
    """A dataset file whose split is ``split`` and whose labels fit ``config`` (ValueError naming what does not)."""
    meta = read_meta(path)
    if meta["split"] != split:
        raise ValueError(f"{path}: a {meta['split']!r} file (families {meta['families']}), need {split!r}")
    mismatches = SceneParams.from_dict(meta["params"]).mismatches(config)
    if mismatches:
        raise ValueError(f"{path}: labels made for another network config: {'; '.join(mismatches)}")
    with np.load(path) as data:
        points = data["points"].astype(np.float32)
        arrays = {k: data[k] for k in LABEL_ARRAYS}
    return SceneSet(Path(path), points, arrays, meta, config.num_points, config.max_hop_level)


def _batches(rows: np.ndarray, size: int) -> list[np.ndarray]:
    return [rows[i : i + size] for i in range(0, len(rows), size)]


def _atomic(path: Path, write: Callable[[Path], object]) -> None:
    """Write through a temporary file and rename, so an interrupted run leaves the old file whole."""
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def _write_json(obj: Any, path: Path) -> None:
    _atomic(path, lambda tmp: tmp.write_text(json.dumps(obj, indent=2) + "\n"))


@dataclass(frozen=True)
class SceneScores:
    """One held-out scene's grasp scores where its labels can judge them."""

    executed_score: np.ndarray  # S at the points an executed grasp touched
    executed_success: np.ndarray  # bool, whether that grasp held
    node_score: np.ndarray  # S at the object-graph nodes on labelled object points
    node_graspable: np.ndarray  # bool, whether the point's best grasp is a positive


def ranking_metrics(scenes: Sequence[SceneScores]) -> dict[str, Any]:
    """How well S ranks, over ``scenes``: the AUC at the executed points (successes against
    failures), per scene whether its top executed point held, and the AUC over the labelled
    object nodes (graspable or not). An AUC without both classes is None."""

    def joined(field: str, dtype: type) -> np.ndarray:
        return np.concatenate([np.zeros(0, dtype), *(getattr(s, field) for s in scenes)])

    executed_score, executed_success = joined("executed_score", float), joined("executed_success", bool)
    node_score, node_graspable = joined("node_score", float), joined("node_graspable", bool)
    top1 = [bool(s.executed_success[np.argmax(s.executed_score)]) for s in scenes if len(s.executed_score)]
    score_auc = auc(executed_score, executed_success)
    graspable_auc = auc(node_score, node_graspable)
    return {
        "executed_points": len(executed_score),
        "executed_success_rate": float(executed_success.mean()) if len(executed_success) else None,
        "score_auc_executed": None if np.isnan(score_auc) else score_auc,
        "graspable_node_points": len(node_score),
        "score_auc_graspable": None if np.isnan(graspable_auc) else graspable_auc,
        "top1_executed_success": float(np.mean(top1)) if top1 else None,
        "scenes_with_executed_points": len(top1),
    }


@torch.no_grad()
def evaluate(
    net: GraphGrasp,
    data: SceneSet,
    batch_size: int = 4,
    score_labels: str = "multi_metric",
    per_scene: list[SceneScores] | None = None,
) -> dict[str, Any]:
    """Held-out metrics (the module docstring's): loss terms, mask accuracy / IoU, and
    ``ranking_metrics``; ``per_scene``, when given, receives each scene's ``SceneScores`` in
    the file's order (for intervals by resampling scenes)."""
    net.eval()
    terms: dict[str, float] = {}
    correct = intersection = union = points_seen = 0
    scenes: list[SceneScores] = []
    draw = np.random.default_rng(0)  # the same points of every scene at every epoch
    for rows in _batches(np.arange(len(data)), batch_size):
        points, labels, arrays = data.batch(rows, draw)
        out = net(points, pose_at_all_nodes=True)
        for name, value in graphgrasp_loss(out, labels, net.config, score_labels=score_labels).as_floats().items():
            terms[name] = terms.get(name, 0.0) + value * len(rows)
        predicted = out.object_logits > 0
        truth = labels.object_mask > 0.5
        correct += int((predicted == truth).sum())
        points_seen += truth.numel()
        intersection += int((predicted & truth).sum())
        union += int((predicted | truth).sum())
        # S per input point as GraphGraspInference serves it: at the object-graph nodes, 0 elsewhere
        grasp_score = torch.zeros_like(out.object_logits).scatter(1, out.object_index, out.node_grasp_score).numpy()
        nodes = out.object_index.numpy()
        # the object points among the nodes with a label: does S tell those with a positive grasp?
        labelled = np.take_along_axis(arrays["score_valid"] & arrays["object_mask"], nodes, axis=1)
        graspable = np.take_along_axis(arrays["pose_valid"], nodes, axis=1)
        node_score = out.node_grasp_score.numpy()
        for scene in range(len(rows)):
            where = np.flatnonzero(arrays["executed"][scene])
            scenes.append(
                SceneScores(
                    executed_score=grasp_score[scene, where],
                    executed_success=arrays["success"][scene, where],
                    node_score=node_score[scene][labelled[scene]],
                    node_graspable=graspable[scene][labelled[scene]],
                )
            )
    if per_scene is not None:
        per_scene.extend(scenes)
    return {
        "loss": {k: v / len(data) for k, v in terms.items()},
        "mask_accuracy": correct / points_seen,
        "mask_iou": intersection / union if union else None,
        **ranking_metrics(scenes),
        "scenes": len(data),
    }


def load_checkpoint(path: Path) -> tuple[GraphGrasp, dict[str, Any]]:
    """The network (eval mode) and the whole checkpoint dict."""
    state = torch.load(path, map_location="cpu", weights_only=False)
    net = GraphGrasp(GraphGraspConfig.from_dict(state["net_config"]))
    net.load_state_dict(state["model"])
    return net.eval(), state


def train(
    train_path: Path,
    test_path: Path,
    out: Path,
    net_config: GraphGraspConfig | None = None,
    train_config: TrainConfig | None = None,
    *,
    resume: bool = True,
    progress: bool = True,
    command: str | None = None,
) -> tuple[GraphGrasp, dict[str, Any]]:
    """Train, evaluating on the held-out file after every epoch; (the network, the log's dict)."""
    net_config = net_config or GraphGraspConfig()
    cfg = train_config or TrainConfig()
    if cfg.score_labels not in SCORE_LABELS:
        raise ValueError(f"score_labels: {cfg.score_labels!r}, not one of {SCORE_LABELS}")
    weights = LossWeights()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if net_config.use_normals:
        raise ValueError("use_normals: the scenes carry no normals (models.graphgrasp.dataset writes points only)")
    train_data = load_scenes(train_path, net_config, "train")
    test_data = load_scenes(test_path, net_config, "held_out")
    seed_everything(cfg.seed)
    net = GraphGrasp(net_config)
    optimizer = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    history: list[dict[str, Any]] = []
    checkpoint_path = out / "checkpoint.pt"
    start_epoch = 1
    trained_at = git_commit()  # the commit of the last epoch trained (a resumed run's own, if none is now)
    if resume and checkpoint_path.exists():
        state = torch.load(checkpoint_path, map_location="cpu", weights_only=False)
        # More epochs may continue a run; anything else would mix two trainings.
        same = state["net_config"] == net_config.to_dict() and state["train_config"] == asdict(cfg) | {
            "epochs": state["train_config"]["epochs"]
        }
        if not same:
            raise ValueError(f"{checkpoint_path} was made with other settings; use another --out or --no-resume")
        net.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        history = state["history"]
        start_epoch = state["epoch"] + 1
        torch.set_rng_state(state["torch_rng"])
        if start_epoch > cfg.epochs:
            trained_at = state["git_commit"]
    log: dict[str, Any] = {
        "command": command,
        "git_commit": git_commit(),
        "trained_git_commit": trained_at,
        "net_config": net_config.to_dict(),
        "train_config": asdict(cfg),
        "loss_weights": asdict(weights),
        "parameters": parameter_count(net),
        "torch_threads": torch.get_num_threads(),
        "data": {
            "train": {"path": str(train_path), **train_data.meta},
            "test": {"path": str(test_path), **test_data.meta},
        },
        "resumed_at_epoch": start_epoch if start_epoch > 1 else None,
        "history": history,
    }
    bar = tqdm(total=cfg.epochs, initial=start_epoch - 1, desc=out.name, unit="epoch", disable=not progress)
    for epoch in range(start_epoch, cfg.epochs + 1):
        net.train()
        # Per-epoch generator from (seed, epoch): a resumed run shuffles as an uninterrupted one.
        order = np.random.default_rng((cfg.seed, epoch)).permutation(len(train_data))
        draw = np.random.default_rng((cfg.seed, epoch, 1))  # the points each scene gives this epoch
        started, started_cpu = time.perf_counter(), time.process_time()
        sums: dict[str, float] = {}
        for rows in _batches(order, cfg.batch_size):
            points, labels, _ = train_data.batch(rows, draw)
            terms = graphgrasp_loss(
                net(points, pose_at_all_nodes=True), labels, net_config, weights, score_labels=cfg.score_labels
            )
            optimizer.zero_grad(set_to_none=True)
            terms.total.backward()
            optimizer.step()
            for name, value in terms.as_floats().items():
                sums[name] = sums.get(name, 0.0) + value * len(rows)
        train_seconds, train_cpu_seconds = time.perf_counter() - started, time.process_time() - started_cpu
        held_out = evaluate(net, test_data, cfg.eval_batch_size, cfg.score_labels)
        history.append(
            {
                "epoch": epoch,
                "train_loss": {k: v / len(train_data) for k, v in sums.items()},
                "held_out": held_out,
                "train_seconds": train_seconds,
                "train_cpu_seconds": train_cpu_seconds,
                "eval_seconds": time.perf_counter() - started - train_seconds,
            }
        )
        bar.update()
        bar.set_postfix(loss=f"{sums['total'] / len(train_data):.3f}", iou=held_out["mask_iou"])
        state = {
            "model": net.state_dict(),
            "optimizer": optimizer.state_dict(),
            "epoch": epoch,
            "history": history,
            "net_config": net_config.to_dict(),
            "train_config": asdict(cfg),
            "torch_rng": torch.get_rng_state(),
            "command": command,
            "git_commit": log["git_commit"],
        }
        _atomic(checkpoint_path, partial(torch.save, state))
        _write_json(log, out / "log.json")
    bar.close()
    if not history:
        raise ValueError(f"{out}: no epoch trained (epochs {cfg.epochs})")
    log["held_out"] = history[-1]["held_out"]
    _write_json(log, out / "log.json")
    return net.eval(), log


def serving_crop(train_path: Path, meta: dict[str, Any]) -> dict[str, float]:
    """The training crop in the table frame, as serving draws the network's points
    (``service.pipeline.grasp_proposal``): the world box about the cell's table centre
    (``dataset.network_box``) becomes |x - center_x|, |y - center_y| <= half_extent_xy and
    z in [z_min, z_max], where (center_x, center_y) is where the table centre lay in the
    table frame, on average over the training scenes (the table frame's origin lies under
    the view's centroid, a few cm from it), and z is measured from the table top."""
    half = meta["params"].get("crop_half_extent")
    if half is None:
        raise ValueError(f"{train_path}: scenes drawn from the whole workspace have no crop serving can repeat")
    lower, upper = (np.asarray(meta["network_box"][k], dtype=float) for k in ("lower", "upper"))
    center_world = np.array([*(lower[:2] + upper[:2]) / 2, CellConfig().table_top_z, 1.0])
    with np.load(train_path) as data:
        T_table_world = data["T_table_world"].astype(np.float64)
    center_table = (T_table_world @ center_world)[:, :2].mean(axis=0)
    return {
        "center_x": float(center_table[0]),
        "center_y": float(center_table[1]),
        "half_extent_xy": float(half),
        "z_min": float(lower[2] - CellConfig().table_top_z),
        "z_max": float(upper[2] - CellConfig().table_top_z),
    }


def export(
    net: GraphGrasp,
    directory: Path,
    test_path: Path,
    log: dict[str, Any],
    version: str,
    *,
    latency_sizes: Sequence[int] | None = None,
    ship: bool = False,
) -> dict[str, Any]:
    """The ONNX + card of ``net`` in ``directory``, the card extended with the held-out metrics,
    the training's provenance and the parity. Returns the card.

    Parity is enforced (``check_output_parity``) twice: ``EXACT_BUT_TIES`` on random clouds
    (``export.example_inputs``, batches of 1 and 3: neither is the traced 2), where no kNN
    distance ties, so the conversion alone must give every output within ``PARITY_TOLERANCE``
    and the same K points but those whose grasp scores tie within it (a trained network scores
    a random cloud ~0 nearly everywhere); ``TIE_AWARE`` on up to three held-out scenes, whose
    camera raster ties kNN distances, so that a swapped neighbour (~1e-4 on a probability)
    and top-K rows reordered among near-tied scores are allowed, within the rule's bounds
    (``export``'s docstring). Both reports go on the card, with onnxruntime's latency at each
    N of ``latency_sizes`` (default: the network's own), and MODEL_CARD.md beside it.
    ``ship``: the one way to write under ``models/graphgrasp/`` (``--ship``)."""
    directory = Path(directory).resolve()
    shipped = directory.parent == SHIPPED_DIRECTORY.parent or SHIPPED_DIRECTORY.parent in directory.parents
    if shipped and not ship:
        raise ValueError(f"--export {directory}: a training run does not write the shipped {SHIPPED_DIRECTORY}")
    export_graphgrasp(net, directory, version=version)
    random_clouds = {"points": example_inputs(net, batch=3, seed=1)[0].numpy()}
    exact = check_output_parity(net, directory, random_clouds, batch_sizes=(1, 3), rule=EXACT_BUT_TIES)
    test_data = load_scenes(test_path, net.config, "held_out")
    scenes = {"points": test_data.subset(np.arange(min(3, len(test_data))), np.random.default_rng(0))[0]}
    # every output comes from one run a batch, so two batch sizes cost two forward passes each side
    held_out = check_output_parity(net, directory, scenes, batch_sizes=(1, len(scenes["points"])), rule=TIE_AWARE)
    card = json.loads((directory / CARD_FILE).read_text())
    test_meta = log["data"]["test"]
    card["preprocessing"]["network_box"] = test_meta["network_box"]  # the crop the points were drawn from
    card["preprocessing"]["crop"] = serving_crop(Path(log["data"]["train"]["path"]), log["data"]["train"])
    card["metrics"] = {"held_out": log["held_out"], "held_out_families": test_meta["families"]}
    card["trained"] = {
        "epochs": len(log["history"]),
        "train_config": log["train_config"],
        "loss_weights": log["loss_weights"],
        "net_config": log["net_config"],  # as trained (an export may keep another K of grasp nodes)
        "train_scenes": log["data"]["train"]["scenes"],
        # the points a training scene stores: more than the network's N gives a fresh draw of N each epoch
        "train_points_per_scene": log["data"]["train"]["params"]["num_points"],
        "train_families": log["data"]["train"]["families"],
        "held_out_scenes": test_meta["scenes"],
        "command": log["command"],
        "git_commit": log.get("trained_git_commit", log["git_commit"]),
    }
    card["parity"] = {"random_clouds": exact.as_dict(), "held_out_scenes": held_out.as_dict()}
    card["onnx_bytes"] = (directory / MODEL_FILE).stat().st_size
    with tempfile.TemporaryDirectory() as scratch:
        card["latency_ms"] = latency_by_points(net, latency_sizes or (net.config.num_points,), Path(scratch))
    write_card(directory, card)
    (directory / "MODEL_CARD.md").write_text(model_card_markdown(card))
    return card


def with_grasp_nodes(net: GraphGrasp, grasp_nodes: int) -> GraphGrasp:
    """``net`` with another K (Eq. 4's Top): the same weights, since nothing learnt depends on K
    (the pose heads train at every object-graph node, ``pose_at_all_nodes``)."""
    copy = GraphGrasp(replace(net.config, grasp_nodes=grasp_nodes))
    copy.load_state_dict(net.state_dict())
    return copy.eval()


def model_card_markdown(card: dict[str, Any]) -> str:
    """MODEL_CARD.md: the card's figures for a reader (model.json is what the server reads)."""
    cfg, held, trained = card["network"], card["metrics"]["held_out"], card["trained"]

    def pct(v: float | None) -> str:
        return "-" if v is None else f"{100 * v:.1f}%"

    def num(v: float | None) -> str:
        return "-" if v is None else f"{v:.3f}"

    latency = "\n".join(
        f"| {t['num_points']} | {t['object_nodes']} | {t['grasp_nodes']} | {t['threads']} | "
        f"{t['median_ms']:.1f} | {t['p90_ms']:.1f} |"
        for t in card["latency_ms"].values()
    )
    crop = json.dumps(card["preprocessing"]["crop"])
    trained_k = trained.get("net_config", cfg)["grasp_nodes"]
    dropped = [
        label
        for label, kept in (
            ("the local-global embedding", cfg.get("local_global", True)),
            ("the graph transformer", cfg.get("graph_transformer", True)),
            ("the multi-metric labels", trained["train_config"].get("score_labels", "multi_metric") == "multi_metric"),
        )
        if not kept
    ]
    stored_points = trained.get("train_points_per_scene")
    stored = (
        f"; each training pile stores {stored_points} and every epoch draws {cfg['num_points']} of them afresh"
        if stored_points and stored_points > cfg["num_points"]
        else ""
    )
    ablated = f"\nAn ablation (Table 3): without {' and '.join(dropped)}." if dropped else ""
    held_row = " | ".join(
        [
            pct(held["mask_accuracy"]),
            num(held["mask_iou"]),
            str(held["executed_points"]),
            pct(held["executed_success_rate"]),
            num(held["score_auc_executed"]),
            pct(held["top1_executed_success"]),
            str(held["scenes_with_executed_points"]),
        ]
    )
    held_row = f"| {held_row} |"
    parity = card["parity"]
    worst = max(o["max_difference"] for o in parity["random_clouds"]["outputs"].values())
    return f"""# GraphGrasp `{card["name"]}/{card["version"]}`: grasp proposal (the GraphGrasp paper, Sec. 3.3-3.6)

Task `{card["task"]}`: per point of a table-top view, object vs background and a grasp score S
in [0, 1]; at its {cfg["grasp_nodes"]} grasp nodes an approach view ({cfg["num_views"]}), in-plane
angle ({cfg["num_angles"]} bins), depth ({len(cfg["depths"])} bins) and opening. Served by
`service/pipeline/grasp_proposal.py` (`sample.proposal_weight`, `sample.candidates = "graph"`).

## Data
- Training: {trained["train_scenes"]} piles of the families {", ".join(trained["train_families"])}
  (`models/graphgrasp/dataset.py`: PyBullet's segmentation buffer for the masks, the service's own
  candidates valued by executed trials where one ran and by the paper's multi-metric S elsewhere).
- Held out: {trained["held_out_scenes"]} piles of the family {", ".join(card["metrics"]["held_out_families"])},
  which no training scene holds.
- Input: {cfg["num_points"]} points drawn at random from the crop (table frame) `{crop}`{stored}.

## Network
{card["parameters"]:,} parameters (the paper: {card["paper_parameters"]:,}); k = {cfg["neighbors"]},
{cfg["hops"]} hops, {cfg["object_nodes"]} object-graph nodes, {cfg["grasp_nodes"]} grasp nodes;
{card["onnx_bytes"] / 1e6:.2f} MB of ONNX.
Grasp nodes as trained: {trained_k} (K is the served graph's choice: the pose heads train at
every object node). Trained {trained["epochs"]} epochs: `{trained["command"]}`
(commit {trained["git_commit"]}).{ablated}

## Held-out family (after the last epoch)
| mask accuracy | mask IoU | executed points | their success rate | AUC of S on them | top-1 executed success | scenes |
|---:|---:|---:|---:|---:|---:|---:|
{held_row}

Top-1: per scene, whether the executed point the network scores highest held, against the
executed success rate (what a random choice among them gets).

## Latency (onnxruntime, one cloud, uniform points; the machine that exported it)
| N | object nodes | grasp nodes | threads | median ms | p90 ms |
|---:|---:|---:|---:|---:|---:|
{latency}

## Parity (torch against onnxruntime)
Random clouds, exact rule: largest difference {worst:.1e}. Held-out scenes, the tie-aware rule:
{"passed" if not parity["held_out_scenes"]["failures"] else "FAILED"}.
"""


def add_training_arguments(parser: argparse.ArgumentParser) -> None:
    """The network and optimiser options every training command here takes (``TrainConfig``'s defaults)."""
    d = TrainConfig()
    parser.add_argument("--config-json", help="GraphGraspConfig overrides: JSON text or a JSON file")
    parser.add_argument("--epochs", type=int, default=d.epochs)
    parser.add_argument("--batch-size", type=int, default=d.batch_size, help="scenes a step")
    parser.add_argument("--lr", type=float, default=d.lr)
    parser.add_argument("--seed", type=int, default=d.seed)
    parser.add_argument("--threads", type=int, default=1, help="torch threads")


def main(argv: list[str] | None = None) -> int:
    parser = command_line("python -m models.graphgrasp.train", __doc__)
    d = TrainConfig()
    parser.add_argument("--train", type=Path, required=True, help="training-family scenes (.npz)")
    parser.add_argument("--test", type=Path, required=True, help="held-out-family scenes (.npz)")
    parser.add_argument("--out", type=Path, required=True, help="run folder (checkpoint, log.json)")
    add_training_arguments(parser)
    parser.add_argument(
        "--score-labels",
        choices=SCORE_LABELS,
        default=d.score_labels,
        help="what S learns: the paper's multi-metric score, or graspable or not (Table 3's row without E)",
    )
    parser.add_argument("--no-resume", action="store_true", help="start afresh even if --out has a checkpoint")
    parser.add_argument("--export", type=Path, default=None, help="write the ONNX + card here after training")
    parser.add_argument(
        "--ship",
        metavar="VERSION",
        default=None,
        help="after training (or from the run's checkpoint, if it has its epochs), write models/graphgrasp/VERSION",
    )
    parser.add_argument(
        "--grasp-nodes",
        type=int,
        default=None,
        help="K, the grasp nodes the exported graph gives poses at (default: the run's); training "
        "supervises the pose heads at every object node, so K is the served graph's choice",
    )
    parser.add_argument(
        "--latency-sizes",
        default=f"{GraphGraspConfig.num_points},{PAPER_POINTS}",
        help="N at which the export times onnxruntime (comma-separated; the network's own and the paper's)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    net_config = network_config(args.config_json)
    train_config = TrainConfig(
        epochs=args.epochs, batch_size=args.batch_size, lr=args.lr, seed=args.seed, score_labels=args.score_labels
    )
    command = "python -m models.graphgrasp.train " + shlex.join(sys.argv[1:] if argv is None else argv)
    net, log = train(
        args.train,
        args.test,
        args.out,
        net_config,
        train_config,
        resume=not args.no_resume,
        progress=not args.quiet,
        command=command,
    )
    report: dict[str, Any] = {"held_out": log["held_out"], "epochs": len(log["history"])}
    sizes = tuple(int(n) for n in args.latency_sizes.split(",") if n.strip())
    if args.grasp_nodes is not None:
        net = with_grasp_nodes(net, args.grasp_nodes)
    if args.export is not None:
        card = export(net, args.export, args.test, log, version=args.out.name, latency_sizes=sizes)
        report["export"] = {"directory": str(args.export), "parity": card["parity"]}
    if args.ship is not None:
        directory = SHIPPED_DIRECTORY.parent / args.ship
        card = export(net, directory, args.test, log, version=args.ship, latency_sizes=sizes, ship=True)
        report["shipped"] = {"directory": str(directory), "latency_ms": card["latency_ms"]}
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
