"""Train the PointNet grasp-quality classifier.

    python -m models.pointnet_grasp.train --data data/grasp_quality/full.npz \
        --out runs/pointnet_grasp/NAME [--config '{"attention": "n"}'] [--epochs 200]

Cross-entropy + 0.001 ||I - A A^T||_F^2 (feature T-Net), Adam, lr 0.005 decayed
by 0.9 every 30 epochs (the paper's Formula 16), train/test = the dataset's
object split (4:1 by object). Writes to ``--out``: ``checkpoint.pt`` (every
epoch; a rerun resumes from it), ``log.json`` (configs, data summary, per-epoch
loss / accuracies / lr / seconds), ``curves.png`` and, at the end,
``summary.json`` (held-out accuracy, per-class recall, confusion matrix, params,
train time). Seeded: the same command gives the same numbers on the same machine.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shlex
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.nn import functional as F
from tqdm import tqdm

from models.pointnet_grasp.data import GraspQualityData, load_dataset
from models.pointnet_grasp.metrics import classification_report
from models.pointnet_grasp.network import (
    PointNetConfig,
    PointNetGrasp,
    count_parameters,
    orthogonality_loss,
)
from models.pointnet_grasp.plots import plot_curves


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation. Defaults are the paper's Sec. 5.2 values (batch size: PointNet's)."""

    epochs: int = 200
    batch_size: int = 32
    lr: float = 0.005  # alpha_0
    lr_step_epochs: int = 30  # Formula 16's step
    lr_gamma: float = 0.9  # Formula 16's gamma
    seed: int = 0
    max_train_samples: int | None = None  # a fixed seeded subset of the training split (CPU budget); None = all
    eval_batch_size: int = 512
    eval_every: int = 1  # epochs between held-out evaluations (the last epoch always): the ablation saves CPU with it


def git_commit() -> str:
    """HEAD, and whether this package had uncommitted changes (for the model card's provenance)."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--", "models/pointnet_grasp"], capture_output=True, text=True
        ).stdout.strip()
        return head + (" (models/pointnet_grasp had uncommitted changes)" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def _batches(rows: np.ndarray, size: int) -> list[np.ndarray]:
    return [rows[i : i + size] for i in range(0, len(rows), size)]


@torch.no_grad()
def predict(net: PointNetGrasp, points: np.ndarray, batch_size: int = 512) -> tuple[np.ndarray, np.ndarray]:
    """Eval mode: (class probabilities (M, 5), predicted classes 1..5 (M,)) for crops (M, N, 3)."""
    net.eval()
    out = [
        torch.softmax(net(torch.from_numpy(np.ascontiguousarray(points[b])))[0], dim=1).numpy()
        for b in _batches(np.arange(len(points)), batch_size)
    ]
    probabilities = np.concatenate(out) if out else np.zeros((0, net.config.num_classes), np.float32)
    return probabilities, probabilities.argmax(axis=1) + 1


def evaluate(net: PointNetGrasp, data: GraspQualityData, rows: np.ndarray, batch_size: int = 512) -> dict[str, Any]:
    """Held-out metrics on ``rows``: accuracy, per-class recall, confusion matrix, CE loss."""
    probabilities, pred = predict(net, data.points[rows], batch_size)
    true = data.label[rows]
    report = classification_report(true, pred, data.hard_negative[rows])
    p = np.clip(probabilities[np.arange(len(rows)), true - 1], 1e-12, 1.0)
    report["loss"] = float(-np.log(p).mean()) if len(rows) else None
    return report


def _train_rows(data: GraspQualityData, cfg: TrainConfig) -> np.ndarray:
    rows = data.train
    if cfg.max_train_samples is not None and cfg.max_train_samples < len(rows):
        rows = np.sort(np.random.default_rng(cfg.seed).choice(rows, cfg.max_train_samples, replace=False))
    return rows


def _save_atomic(obj: Any, path: Path) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def _write_json(obj: Any, path: Path) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2))
    os.replace(tmp, path)


def load_checkpoint(path: Path) -> tuple[PointNetGrasp, dict[str, Any]]:
    """The network (eval mode) and the whole checkpoint dict from ``checkpoint.pt``."""
    state = torch.load(path, map_location="cpu", weights_only=False)
    net = PointNetGrasp(PointNetConfig.from_dict(state["net_config"]))
    net.load_state_dict(state["model"])
    net.eval()
    return net, state


def train(
    data: GraspQualityData | Path,
    out: Path,
    net_config: PointNetConfig | None = None,
    train_config: TrainConfig | None = None,
    *,
    resume: bool = True,
    progress: bool = True,
    command: str | None = None,
    init_from: Path | None = None,
) -> dict[str, Any]:
    """Train, evaluating on the held-out objects after every epoch; returns (and writes) ``summary.json``'s dict.

    ``init_from``: a checkpoint of the same architecture whose weights this run starts
    from (a second stage with its own optimiser and learning rate, e.g. a lower one).
    ``net_config`` / ``train_config`` default to ``PointNetConfig()`` / ``TrainConfig()``.
    """
    net_config = net_config or PointNetConfig()
    train_config = train_config or TrainConfig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if not isinstance(data, GraspQualityData):
        data = load_dataset(Path(data))
    cfg = train_config
    if net_config.num_points != data.num_points:
        raise ValueError(
            f"num_points {net_config.num_points} is not the dataset's {data.num_points} (use point_stride to thin)"
        )
    seed_everything(cfg.seed)
    net = PointNetGrasp(net_config)
    optimizer = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=cfg.lr_step_epochs, gamma=cfg.lr_gamma)
    history: list[dict[str, Any]] = []
    checkpoint_path = out / "checkpoint.pt"
    start_epoch = 1
    if resume and checkpoint_path.exists():
        state = torch.load(checkpoint_path, map_location="cpu", weights_only=False)
        # More epochs and another evaluation interval may continue a run; anything else would mix two trainings.
        free = {"epochs": cfg.epochs, "eval_every": cfg.eval_every}
        same = state["net_config"] == net_config.to_dict() and {
            **asdict(TrainConfig()),
            **state["train_config"],
            **free,
        } == asdict(cfg)
        if not same:
            raise ValueError(f"{checkpoint_path} was made with other settings; use another --out or --no-resume")
        net.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        history = state["history"]
        start_epoch = state["epoch"] + 1
        torch.set_rng_state(state["torch_rng"])
    stage = None
    if init_from is not None:
        earlier = torch.load(init_from, map_location="cpu", weights_only=False)
        if earlier["net_config"] != net_config.to_dict():
            raise ValueError(f"{init_from} has another architecture")
        stage = {
            "path": str(init_from),
            "epochs": earlier["epoch"],
            "command": earlier.get("command"),
            "train_config": earlier["train_config"],
            "init_from": earlier.get("init_from"),
        }
        if start_epoch == 1:
            net.load_state_dict(earlier["model"])
    rows = _train_rows(data, cfg)
    if len(rows) < 2 or len(data.test) == 0:
        raise ValueError(f"need training and test samples; have {len(rows)} train, {len(data.test)} test")
    log = {
        "command": command,
        "git_commit": git_commit(),
        "init_from": stage,
        "net_config": net_config.to_dict(),
        "train_config": asdict(cfg),
        "parameters": count_parameters(net),
        "train_samples_used": len(rows),
        "data": data.summary(),
        "torch_threads": torch.get_num_threads(),
        "history": history,
    }
    epochs = tqdm(
        range(start_epoch, cfg.epochs + 1),
        desc=out.name,
        disable=not progress,
        initial=start_epoch - 1,
        total=cfg.epochs,
    )
    last_plot = time.perf_counter()
    for epoch in epochs:
        net.train()
        # Per-epoch generator from (seed, epoch): a resumed run shuffles as an uninterrupted one.
        rng = np.random.default_rng((cfg.seed, epoch))
        order = rng.permutation(rows)
        started, started_cpu = time.perf_counter(), time.process_time()
        total_loss = total_reg = 0.0
        correct = seen = 0
        for batch in _batches(order, cfg.batch_size):
            if len(batch) < 2:  # BatchNorm needs two samples in training mode
                continue
            x = torch.from_numpy(data.points[batch])
            y = torch.from_numpy(data.label[batch] - 1)
            logits, transform = net(x)
            loss = F.cross_entropy(logits, y)
            reg = (
                orthogonality_loss(transform)
                if transform is not None and net_config.feature_transform_reg > 0
                else None
            )
            total = loss + net_config.feature_transform_reg * reg if reg is not None else loss
            optimizer.zero_grad(set_to_none=True)
            total.backward()
            optimizer.step()
            total_loss += total.item() * len(batch)
            total_reg += reg.item() * len(batch) if reg is not None else 0.0
            correct += int((logits.argmax(1) == y).sum())
            seen += len(batch)
        lr = optimizer.param_groups[0]["lr"]
        scheduler.step()
        train_seconds = time.perf_counter() - started
        # This process's CPU time: what other processes' load does not inflate.
        train_cpu_seconds = time.process_time() - started_cpu
        test = (
            evaluate(net, data, data.test, cfg.eval_batch_size)
            if epoch % cfg.eval_every == 0 or epoch == cfg.epochs
            else {"loss": None, "accuracy": None}
        )
        history.append(
            {
                "epoch": epoch,
                "lr": lr,
                "train_loss": total_loss / seen,
                "train_reg": total_reg / seen,
                "train_accuracy": correct / seen,
                "test_loss": test["loss"],
                "test_accuracy": test["accuracy"],
                "train_seconds": train_seconds,
                "train_cpu_seconds": train_cpu_seconds,
                "eval_seconds": time.perf_counter() - started - train_seconds,
            }
        )
        epochs.set_postfix(
            loss=f"{total_loss / seen:.3f}",
            train=f"{correct / seen:.3f}",
            test=test["accuracy"] and f"{test['accuracy']:.3f}",
        )
        _save_atomic(
            {
                "model": net.state_dict(),
                "optimizer": optimizer.state_dict(),
                "scheduler": scheduler.state_dict(),
                "epoch": epoch,
                "history": history,
                "net_config": net_config.to_dict(),
                "train_config": asdict(cfg),
                "torch_rng": torch.get_rng_state(),
                "data": data.summary(),
                "command": command,
                "git_commit": log["git_commit"],
                "init_from": stage,
            },
            checkpoint_path,
        )
        _write_json(log, out / "log.json")
        # matplotlib costs ~0.5 s: at most once a minute, and after the last epoch.
        if time.perf_counter() - last_plot > 60 or epoch == cfg.epochs:
            plot_curves(history, out / "curves.png", title=out.name)
            last_plot = time.perf_counter()
    test = evaluate(net, data, data.test, cfg.eval_batch_size)  # the final model, also when resumed past the last epoch
    summary = {
        "name": out.name,
        "command": command,
        "net_config": net_config.to_dict(),
        "train_config": asdict(cfg),
        "parameters": count_parameters(net),
        "epochs": len(history),
        "train_samples_used": len(rows),
        "train_seconds": sum(h["train_seconds"] for h in history),
        "train_cpu_seconds": sum(h["train_cpu_seconds"] for h in history),
        "final_train_accuracy": history[-1]["train_accuracy"] if history else None,
        "test": test,
        "data": data.summary(),
    }
    _write_json(log, out / "log.json")
    _write_json(summary, out / "summary.json")
    return summary


def parse_config(text: str | None) -> dict[str, Any]:
    """``--config``: inline JSON (an object) or a path to a JSON file. Inline text is told by
    its brace, not by asking the file system: a long JSON string is no file name (``os.stat``
    raises on it)."""
    if not text:
        return {}
    return dict(json.loads(text if text.lstrip().startswith("{") else Path(text).read_text()))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, required=True, help="dataset .npz")
    parser.add_argument("--out", type=Path, required=True, help="run folder (checkpoint, logs, plots)")
    parser.add_argument("--config", help="PointNetConfig overrides: JSON text or a JSON file")
    parser.add_argument("--epochs", type=int, default=TrainConfig.epochs)
    parser.add_argument("--batch-size", type=int, default=TrainConfig.batch_size)
    parser.add_argument("--lr", type=float, default=TrainConfig.lr)
    parser.add_argument("--lr-step-epochs", type=int, default=TrainConfig.lr_step_epochs)
    parser.add_argument("--lr-gamma", type=float, default=TrainConfig.lr_gamma)
    parser.add_argument("--seed", type=int, default=TrainConfig.seed)
    parser.add_argument("--max-train-samples", type=int, default=None)
    parser.add_argument(
        "--eval-every", type=int, default=1, help="epochs between held-out evaluations (the last always)"
    )
    parser.add_argument("--threads", type=int, default=1, help="torch threads (the shipped model: 1)")
    parser.add_argument(
        "--init-from",
        type=Path,
        default=None,
        help="start from this checkpoint's weights (same architecture), new optimiser",
    )
    parser.add_argument("--no-resume", action="store_true", help="start afresh even if --out has a checkpoint")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    net_config = PointNetConfig.from_dict({**PointNetConfig().to_dict(), **parse_config(args.config)})
    train_config = TrainConfig(
        epochs=args.epochs,
        batch_size=args.batch_size,
        lr=args.lr,
        lr_step_epochs=args.lr_step_epochs,
        lr_gamma=args.lr_gamma,
        seed=args.seed,
        max_train_samples=args.max_train_samples,
        eval_every=args.eval_every,
    )
    command = "python -m models.pointnet_grasp.train " + shlex.join(sys.argv[1:] if argv is None else argv)
    summary = train(
        args.data,
        args.out,
        net_config,
        train_config,
        resume=not args.no_resume,
        command=command,
        init_from=args.init_from,
    )
    test = summary["test"]
    print(
        json.dumps(
            {
                "held_out_accuracy": test["accuracy"],
                "per_class_recall": test["per_class_recall"],
                "train_seconds": round(summary["train_seconds"], 1),
                "train_cpu_seconds": round(summary["train_cpu_seconds"], 1),
                "parameters": summary["parameters"],
            },
            indent=2,
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
