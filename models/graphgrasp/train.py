"""Train GraphGrasp on labelled scenes (``models.graphgrasp.dataset``), evaluate on held-out families.

    python -m models.graphgrasp.train --train data/graphgrasp/train.npz --test data/graphgrasp/held_out.npz \\
        --out runs/graphgrasp/NAME [--epochs E] [--config-json '{"num_points": 2048}'] [--batch-size 2] \\
        [--lr 0.001] [--seed 0] [--threads 1] [--no-resume] [--export DIR]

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
the held-out metrics and the training's provenance added to the card. Nothing is written under
``models/graphgrasp/v1``.
"""

from __future__ import annotations

import json
import os
import shlex
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from client.sim.simulation import CellConfig
from models.graphgrasp.dataset import SceneParams, command_line, network_config, read_meta
from models.graphgrasp.export import EXACT, TIE_AWARE, check_output_parity, example_inputs, export_graphgrasp
from models.graphgrasp.loss import GraphGraspLabels, LossWeights, graphgrasp_loss
from models.graphgrasp.network import GraphGrasp, GraphGraspConfig, parameter_count
from models.grasp_success.fit import auc
from models.onnx_export import write_card
from models.pointnet_grasp.dataset import git_commit
from models.pointnet_grasp.train import seed_everything
from service.runtime.onnx_model import CARD_FILE

SHIPPED_DIRECTORY = Path(__file__).resolve().parent / "v1"  # no model is shipped from a training run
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


@dataclass(frozen=True)
class SceneSet:
    """A dataset file's points (S, N, 3) and the label arrays the loss and the metrics use."""

    path: Path
    points: np.ndarray
    arrays: dict[str, np.ndarray]
    meta: dict[str, Any]

    def __len__(self) -> int:
        return len(self.points)

    @property
    def params(self) -> SceneParams:
        return SceneParams.from_dict(self.meta["params"])

    def batch(self, rows: np.ndarray) -> tuple[torch.Tensor, GraphGraspLabels]:
        """Points (B, N, 3) and the loss's labels of scenes ``rows``."""
        a = {k: torch.from_numpy(v[rows]) for k, v in self.arrays.items()}
        return torch.from_numpy(self.points[rows]), GraphGraspLabels(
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
    return SceneSet(Path(path), points, arrays, meta)


def _batches(rows: np.ndarray, size: int) -> list[np.ndarray]:
    return [rows[i : i + size] for i in range(0, len(rows), size)]


def _atomic(path: Path, write: Callable[[Path], object]) -> None:
    """Write through a temporary file and rename, so an interrupted run leaves the old file whole."""
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def _write_json(obj: Any, path: Path) -> None:
    _atomic(path, lambda tmp: tmp.write_text(json.dumps(obj, indent=2) + "\n"))


@torch.no_grad()
def evaluate(net: GraphGrasp, data: SceneSet, batch_size: int = 4) -> dict[str, Any]:
    """Held-out metrics (the module docstring's): loss terms, mask accuracy / IoU, executed-point ranking."""
    net.eval()
    terms: dict[str, float] = {}
    correct = intersection = union = 0
    scores, successes, top1 = [], [], []
    for rows in _batches(np.arange(len(data)), batch_size):
        points, labels = data.batch(rows)
        out = net(points, pose_at_all_nodes=True)
        for name, value in graphgrasp_loss(out, labels, net.config).as_floats().items():
            terms[name] = terms.get(name, 0.0) + value * len(rows)
        predicted = out.object_logits > 0
        truth = labels.object_mask > 0.5
        correct += int((predicted == truth).sum())
        intersection += int((predicted & truth).sum())
        union += int((predicted | truth).sum())
        # S per input point as GraphGraspInference serves it: at the object-graph nodes, 0 elsewhere
        grasp_score = torch.zeros_like(out.object_logits).scatter(1, out.object_index, out.node_grasp_score).numpy()
        executed, success = data.arrays["executed"][rows], data.arrays["success"][rows]
        for scene in range(len(rows)):
            where = np.flatnonzero(executed[scene])
            scores.append(grasp_score[scene, where])
            successes.append(success[scene, where])
            if len(where):
                top1.append(bool(success[scene, where[np.argmax(grasp_score[scene, where])]]))
    executed_scores, executed_success = np.concatenate(scores), np.concatenate(successes)
    score_auc = auc(executed_scores, executed_success)  # NaN without both a success and a failure
    return {
        "loss": {k: v / len(data) for k, v in terms.items()},
        "mask_accuracy": correct / data.points[..., 0].size,
        "mask_iou": intersection / union if union else None,
        "executed_points": len(executed_scores),
        "executed_success_rate": float(executed_success.mean()) if len(executed_success) else None,
        "score_auc_executed": None if np.isnan(score_auc) else score_auc,
        "top1_executed_success": float(np.mean(top1)) if top1 else None,
        "scenes_with_executed_points": len(top1),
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
    log: dict[str, Any] = {
        "command": command,
        "git_commit": git_commit(),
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
        started, started_cpu = time.perf_counter(), time.process_time()
        sums: dict[str, float] = {}
        for rows in _batches(order, cfg.batch_size):
            points, labels = train_data.batch(rows)
            terms = graphgrasp_loss(net(points, pose_at_all_nodes=True), labels, net_config, weights)
            optimizer.zero_grad(set_to_none=True)
            terms.total.backward()
            optimizer.step()
            for name, value in terms.as_floats().items():
                sums[name] = sums.get(name, 0.0) + value * len(rows)
        train_seconds, train_cpu_seconds = time.perf_counter() - started, time.process_time() - started_cpu
        held_out = evaluate(net, test_data, cfg.eval_batch_size)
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


def export(net: GraphGrasp, directory: Path, test_path: Path, log: dict[str, Any], version: str) -> dict[str, Any]:
    """The ONNX + card of ``net`` in ``directory``, the card extended with the held-out metrics,
    the training's provenance and the parity. Returns the card.

    Parity is enforced (``check_output_parity``) twice: ``EXACT`` on random clouds
    (``export.example_inputs``, batches of 1 and 3: neither is the traced 2), where nothing
    ties, so the conversion alone must give every output within ``PARITY_TOLERANCE`` and the
    same K points in the same order; ``TIE_AWARE`` on up to three held-out scenes, whose
    camera raster ties kNN distances, so that a swapped neighbour (~1e-4 on a probability)
    and top-K rows reordered among near-tied scores are allowed, within the rule's bounds
    (``export``'s docstring). Both reports go on the card."""
    directory = Path(directory).resolve()
    if directory == SHIPPED_DIRECTORY or SHIPPED_DIRECTORY in directory.parents:
        raise ValueError(f"--export {directory}: a training run does not write the shipped {SHIPPED_DIRECTORY}")
    export_graphgrasp(net, directory, version=version)
    random_clouds = {"points": example_inputs(net, batch=3, seed=1)[0].numpy()}
    exact = check_output_parity(net, directory, random_clouds, batch_sizes=(1, 3), rule=EXACT)
    with np.load(test_path) as data:
        scenes = {"points": data["points"][:3].astype(np.float32)}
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
        "train_scenes": log["data"]["train"]["scenes"],
        "train_families": log["data"]["train"]["families"],
        "held_out_scenes": test_meta["scenes"],
        "command": log["command"],
        "git_commit": log["git_commit"],
    }
    card["parity"] = {"random_clouds": exact.as_dict(), "held_out_scenes": held_out.as_dict()}
    write_card(directory, card)
    return card


def main(argv: list[str] | None = None) -> int:
    parser = command_line("python -m models.graphgrasp.train", __doc__)
    d = TrainConfig()
    parser.add_argument("--train", type=Path, required=True, help="training-family scenes (.npz)")
    parser.add_argument("--test", type=Path, required=True, help="held-out-family scenes (.npz)")
    parser.add_argument("--out", type=Path, required=True, help="run folder (checkpoint, log.json)")
    parser.add_argument("--config-json", help="GraphGraspConfig overrides: JSON text or a JSON file")
    parser.add_argument("--epochs", type=int, default=d.epochs)
    parser.add_argument("--batch-size", type=int, default=d.batch_size, help="scenes a step")
    parser.add_argument("--lr", type=float, default=d.lr)
    parser.add_argument("--seed", type=int, default=d.seed)
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--no-resume", action="store_true", help="start afresh even if --out has a checkpoint")
    parser.add_argument("--export", type=Path, default=None, help="write the ONNX + card here after training")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    net_config = network_config(args.config_json)
    train_config = TrainConfig(epochs=args.epochs, batch_size=args.batch_size, lr=args.lr, seed=args.seed)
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
    if args.export is not None:
        card = export(net, args.export, args.test, log, version=args.out.name)
        report["export"] = {"directory": str(args.export), "parity": card["parity"]}
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
