"""The PointNet grasp network with a success head, trained on executed trials, and
measured on a held-out object family against the analytic score.

    python -m models.pointnet_grasp.train_success --train data/grasp_trials/train.npz \\
        --test data/grasp_trials/held_out.npz --out runs/success_head [--epochs 30] \\
        [--input completed|observed] [--class-weight 1.0]

The network is the paper's (``network.PointNetGrasp``: both T-Nets, A_c after
layer II, the 5-class head) with a second head on the same FC layers
(``PointNetConfig.success_head``): the logit that the executed grasp held. The
loss is cross-entropy on the paper's mu-class from the full mesh (the trial's
``mu_class``) times ``--class-weight``, plus binary cross-entropy on the executed
outcome, plus the feature T-Net's orthogonality term.

The input is the closing-region crop the service can build at run time:
``--input completed`` (default) is the observed points plus the inferred hidden
sides (``crop_completed``), ``observed`` the observed points only (what the
shipped network sees).

Split: the training families' objects 4:1 into fit and validation by a hash of
their name (``models.grasp_success.fit.validation_objects``); the held-out family
is only evaluated. Reported, on the held-out family, over the trials the analytic
test keeps on objects that fit the opening (the set the analytic calibration is
measured on), with the analytic score beside it:

- success head: AUC, Brier, ECE, and a reliability diagram (``reliability.png``);
- class head: accuracy against the mesh mu-class;
- top-1: per view, the executed outcome of the trial each scorer ranks first
  among that view's trials (the views' trials are the analytic top grasp plus
  random candidates, so this compares orderings of the same executed grasps).

Writes ``summary.json``, ``summary.md`` and ``reliability.png`` to ``--out``. This is
an experiment, not a shipped model: nothing here is exported.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from models.grasp_success.fit import auc, calibration_metrics, reliability_plot, validation_objects
from models.pointnet_grasp.network import PointNetConfig, PointNetGrasp, count_parameters, orthogonality_loss
from models.pointnet_grasp.train import seed_everything
from models.pointnet_grasp.trials import fits_opening


@dataclass(frozen=True)
class SuccessTrainConfig:
    epochs: int = 30
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-4
    class_weight: float = 1.0  # the mu-class term's weight beside the success term
    input: str = "completed"  # "completed" | "observed"
    seed: int = 0


@dataclass(frozen=True)
class TrialSet:
    crops: np.ndarray
    success: np.ndarray
    mu_class: np.ndarray
    analytic_score: np.ndarray
    analytic_kept: np.ndarray  # force closure on the partial cloud, on an object that fits
    view: np.ndarray  # (object, view) key per trial
    object_index: np.ndarray
    object_names: np.ndarray

    @classmethod
    def load(cls, path: Path, crop: str) -> TrialSet:
        with np.load(path) as d:
            fits = fits_opening(d)
            return cls(
                crops=d[f"crop_{crop}"].astype(np.float32),
                success=d["success"].astype(bool),
                mu_class=d["mu_class"].astype(np.int64),
                analytic_score=d["analytic_score"].astype(np.float32),
                analytic_kept=(d["analytic_class"] > 0) & fits,
                view=d["object_index"] * 1000 + d["view_index"],
                object_index=d["object_index"],
                object_names=d["object_names"],
            )


@torch.no_grad()
def predict(net: PointNetGrasp, crops: np.ndarray, batch: int = 512) -> tuple[np.ndarray, np.ndarray]:
    """(p_success (M,), class probabilities (M, 5)) in eval mode."""
    net.eval()
    p, classes = [], []
    for i in range(0, len(crops), batch):
        logits, success, _ = net.forward_with_success(torch.from_numpy(crops[i : i + batch]))
        p.append(torch.sigmoid(success).numpy())
        classes.append(torch.softmax(logits, dim=1).numpy())
    return np.concatenate(p), np.concatenate(classes)


def top1_success(scores: np.ndarray, success: np.ndarray, view: np.ndarray) -> tuple[float, int]:
    """Mean executed success of each view's highest-scored trial, and the number of views."""
    chosen = [success[rows][np.argmax(scores[rows])] for rows in (np.flatnonzero(view == v) for v in np.unique(view))]
    return (float(np.mean(chosen)) if chosen else float("nan")), len(chosen)


def train(train_path: Path, test_path: Path, out: Path, cfg: SuccessTrainConfig) -> dict[str, Any]:
    start = time.perf_counter()
    seed_everything(cfg.seed)
    torch.set_num_threads(1)
    data = TrialSet.load(train_path, cfg.input)
    test = TrialSet.load(test_path, cfg.input)
    is_validation = np.isin(data.object_index, validation_objects(data.object_names))
    fit_rows = np.flatnonzero(~is_validation)
    net = PointNetGrasp(PointNetConfig(success_head=True))
    optimizer = torch.optim.Adam(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    class_loss, success_loss = nn.CrossEntropyLoss(), nn.BCEWithLogitsLoss()
    crops = torch.from_numpy(data.crops)
    success = torch.from_numpy(data.success.astype(np.float32))
    labels = torch.from_numpy(data.mu_class - 1)
    rng = np.random.default_rng(cfg.seed)
    history = []
    for epoch in range(1, cfg.epochs + 1):
        net.train()
        order = rng.permutation(fit_rows)
        total = 0.0
        for i in range(0, len(order) - 1, cfg.batch_size):  # a last batch of 1 would break BatchNorm
            rows = torch.from_numpy(order[i : i + cfg.batch_size])
            if len(rows) < 2:
                continue
            logits, success_logit, transform = net.forward_with_success(crops[rows])
            loss = cfg.class_weight * class_loss(logits, labels[rows]) + success_loss(success_logit, success[rows])
            if transform is not None:
                loss = loss + net.config.feature_transform_reg * orthogonality_loss(transform)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += loss.item() * len(rows)
        p_val, _ = predict(net, data.crops[is_validation])
        history.append(
            {
                "epoch": epoch,
                "train_loss": total / max(len(order), 1),
                "validation_auc": auc(p_val, data.success[is_validation]),
            }
        )
    p_test, classes_test = predict(net, test.crops)
    kept = test.analytic_kept
    summary: dict[str, Any] = {
        "config": cfg.__dict__,
        "parameters": count_parameters(net),
        "fit_trials": int(len(fit_rows)),
        "validation_trials": int(is_validation.sum()),
        "test_trials": int(len(test.success)),
        "held_out_kept_trials": int(kept.sum()),
        "success_head": calibration_metrics(p_test[kept], test.success[kept]),
        "analytic_score_auc": auc(test.analytic_score[kept], test.success[kept]),
        "class_accuracy": float((classes_test.argmax(axis=1) + 1 == test.mu_class).mean()),
        "top1_success_head": top1_success(p_test[kept], test.success[kept], test.view[kept]),
        "top1_analytic": top1_success(test.analytic_score[kept], test.success[kept], test.view[kept]),
        "history": history,
        "seconds": round(time.perf_counter() - start, 1),
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "summary.md").write_text(summary_markdown(summary, train_path, test_path))
    reliability_plot(
        out / "reliability.png",
        {"success head": (p_test[kept], test.success[kept])},
        f"held-out family, success head ({cfg.input} crops)",
    )
    return summary


def summary_markdown(s: dict[str, Any], train_path: Path, test_path: Path) -> str:
    h = s["success_head"]
    return "\n".join(
        [
            f"# Success head on executed trials ({s['config']['input']} crops)",
            "",
            f"`python -m models.pointnet_grasp.train_success --train {train_path} --test {test_path} "
            f"--epochs {s['config']['epochs']} --input {s['config']['input']} "
            f"--class-weight {s['config']['class_weight']}`; {s['parameters']} parameters; "
            f"{s['fit_trials']} fit / {s['validation_trials']} validation trials; {s['seconds']:.0f} s.",
            "",
            f"Held-out family, {s['held_out_kept_trials']} trials the analytic test keeps on objects that fit:",
            "",
            "| | AUC | Brier | ECE | top-1 success (views) |",
            "|---|---:|---:|---:|---:|",
            f"| success head | {h['auc']:.3f} | {h['brier']:.3f} | {h['ece']:.3f} | "
            f"{s['top1_success_head'][0]:.1%} ({s['top1_success_head'][1]}) |",
            f"| analytic score | {s['analytic_score_auc']:.3f} | - | - | "
            f"{s['top1_analytic'][0]:.1%} ({s['top1_analytic'][1]}) |",
            "",
            f"Class head accuracy against the mesh mu-class, all held-out trials: {s['class_accuracy']:.1%}.",
            "",
        ]
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m models.pointnet_grasp.train_success",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    d = SuccessTrainConfig()
    parser.add_argument("--train", type=Path, required=True, help="trials of the training families (.npz)")
    parser.add_argument("--test", type=Path, required=True, help="trials of the held-out family (.npz)")
    parser.add_argument("--out", type=Path, required=True, help="folder for summary.json / .md and reliability.png")
    parser.add_argument("--epochs", type=int, default=d.epochs)
    parser.add_argument("--input", choices=("completed", "observed"), default=d.input, help="which crop the net sees")
    parser.add_argument("--class-weight", type=float, default=d.class_weight, help="weight of the mu-class loss")
    parser.add_argument("--seed", type=int, default=d.seed)
    args = parser.parse_args(argv)
    cfg = SuccessTrainConfig(epochs=args.epochs, input=args.input, class_weight=args.class_weight, seed=args.seed)
    summary = train(args.train, args.test, args.out, cfg)
    print((args.out / "summary.md").read_text())
    print(f"validation AUC by epoch: {[round(h['validation_auc'], 3) for h in summary['history']]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
