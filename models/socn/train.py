"""Train SOCN and its baselines on the SOCN dataset; one table on the test split.

    OMP_NUM_THREADS=1 nice -n 10 .venv/bin/python -m models.socn.train --data data/socn/full.npz --out runs/socn

Models (``MODELS``): ``socn`` (PointConvSSN + TransformerSSN, the paper's),
``socn_no_volume`` (the same without the visible-volume term: the ablation),
``pointconv`` (PointConv, no V, its own max-pool classifier: the paper's baseline)
and ``pointnet`` (on the normalised points). All: cross-entropy, Adam (lr 1e-3,
cosine decay to 0; the paper names no optimiser for SOCN, Adam is PointConv's),
batch 32, a random rotation about z per sample as augmentation (the inputs are
rotated after preprocessing, which is exact: every preprocessing step but the
grid of V commutes with a turn about the vertical through the mean), seeded.
The test split (scenes i % 5 == 4, held-out objects only there) is used once, at
the end, on the last epoch's weights; the curve's validation accuracy is on 1/8
of the TRAINING scenes, held back from training. Single thread
(``torch.set_num_threads(1)``), so the times in the log are one core's.

Writes ``OUT/<model>/checkpoint.pt`` (each epoch; config + weights), ``log.json``,
``OUT/results.json`` / ``results.md`` (accuracy, per-class recall, parameters,
train time, SOCN's confusion matrix) and ``OUT/curves.png``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from matplotlib.figure import Figure
from torch import nn
from tqdm import tqdm

from models.socn.network import SOCN, PointNet, PointNetConfig, SOCNConfig, parameter_count
from service.pipeline.shape_classes import INPUT_NAMES, SHAPE_CLASSES, ClassifierInputParams, normalised_sample

MODELS: dict[str, str] = {
    "socn": "SOCN: PointConvSSN (with V) + TransformerSSN",
    "socn_no_volume": "PointConv without V + TransformerSSN (ablation)",
    "pointconv": "PointConv (no V), max-pool classifier",
    "pointnet": "PointNet (shared MLP, max pool)",
}
VAL_FRACTION_OF_TRAIN_SCENES = 1 / 8


def build(name: str) -> SOCN | PointNet:
    if name == "socn":
        return SOCN(SOCNConfig())
    if name == "socn_no_volume":
        return SOCN(SOCNConfig(use_volume=False))
    if name == "pointconv":
        return SOCN(SOCNConfig(use_volume=False, head="pool"))
    if name == "pointnet":
        return PointNet(PointNetConfig())
    raise ValueError(f"unknown model {name!r}; one of {sorted(MODELS)}")


def input_names(name: str) -> tuple[str, ...]:
    return ("points",) if name == "pointnet" else INPUT_NAMES


def load(path: Path) -> dict[str, np.ndarray]:
    """The dataset, plus ``points_sampled`` (S, N, 3) for PointNet (the same draw as
    the classifier's preprocessing) and the train / val / test masks."""
    data = dict(np.load(path, allow_pickle=False))
    params = ClassifierInputParams()
    points, offsets = data["points"], data["offsets"]
    data["points_sampled"] = np.stack(
        [normalised_sample(points[a:b], params) for a, b in zip(offsets[:-1], offsets[1:])]
    ).astype(np.float32)
    train_scenes = np.unique(data["scene"][data["split"] == "train"])
    val_scenes = np.random.default_rng(0).choice(
        train_scenes, max(1, int(len(train_scenes) * VAL_FRACTION_OF_TRAIN_SCENES)), replace=False
    )
    data["is_val"] = np.isin(data["scene"], val_scenes) & (data["split"] == "train")
    data["is_train"] = (data["split"] == "train") & ~data["is_val"]
    data["is_test"] = data["split"] == "test"
    return data


def tensors(data: dict[str, np.ndarray], name: str, mask: np.ndarray) -> list[torch.Tensor]:
    keys = ("points_sampled",) if name == "pointnet" else INPUT_NAMES
    return [torch.from_numpy(np.ascontiguousarray(data[k][mask], dtype=np.float32)) for k in keys]


def rotate_z(inputs: list[torch.Tensor], name: str, generator: torch.Generator) -> list[torch.Tensor]:
    """A random turn about z per sample on the coordinate inputs (exact, see the docstring)."""
    B = inputs[0].shape[0]
    angle = torch.rand(B, generator=generator) * 2 * torch.pi
    c, s = torch.cos(angle), torch.sin(angle)
    R = torch.zeros(B, 3, 3)
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0

    def turn(x: torch.Tensor) -> torch.Tensor:
        shape = x.shape
        return torch.bmm(x.reshape(B, -1, 3), R.transpose(1, 2)).reshape(shape)

    if name == "pointnet":
        return [turn(inputs[0])]
    return [turn(inputs[0]), turn(inputs[1]), inputs[2], inputs[3]]


@torch.no_grad()
def predict(net: nn.Module, inputs: list[torch.Tensor], batch: int = 256) -> np.ndarray:
    net.eval()
    out = [torch.softmax(net(*[x[i : i + batch] for x in inputs]), dim=-1) for i in range(0, len(inputs[0]), batch)]
    return torch.cat(out).numpy() if out else np.zeros((0, len(SHAPE_CLASSES)))


def metrics(labels: np.ndarray, probabilities: np.ndarray) -> dict:
    predicted = probabilities.argmax(axis=1)
    k = len(SHAPE_CLASSES)
    confusion = np.zeros((k, k), dtype=np.int64)
    np.add.at(confusion, (labels, predicted), 1)
    recall = {
        c: (float(confusion[i, i] / confusion[i].sum()) if confusion[i].sum() else float("nan"))
        for i, c in enumerate(SHAPE_CLASSES)
    }
    return {
        "accuracy": float((predicted == labels).mean()) if len(labels) else float("nan"),
        "recall": recall,
        "confusion": confusion.tolist(),
        "count": int(len(labels)),
    }


def train_one(name: str, data: dict[str, np.ndarray], out: Path, epochs: int, batch: int, lr: float, seed: int) -> dict:
    torch.manual_seed(seed)
    generator = torch.Generator().manual_seed(seed)
    net = build(name)
    train_x, val_x, test_x = (tensors(data, name, data[m]) for m in ("is_train", "is_val", "is_test"))
    train_y = torch.from_numpy(data["labels"][data["is_train"]])
    optimizer = torch.optim.Adam(net.parameters(), lr=lr)
    steps_per_epoch = (len(train_y) + batch - 1) // batch
    scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=epochs * steps_per_epoch)
    loss_fn = nn.CrossEntropyLoss()
    (out / name).mkdir(parents=True, exist_ok=True)
    log: dict[str, Any] = {"model": name, "description": MODELS[name], "parameters": parameter_count(net), "epochs": []}
    start = time.perf_counter()
    for epoch in tqdm(range(epochs), desc=name, unit="epoch"):
        net.train()
        order = torch.randperm(len(train_y), generator=generator)
        total, correct, loss_sum = 0, 0, 0.0
        for i in range(0, len(order), batch):
            idx = order[i : i + batch]
            x = rotate_z([t[idx] for t in train_x], name, generator)
            logits = net(*x)
            loss = loss_fn(logits, train_y[idx])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            scheduler.step()
            loss_sum += loss.item() * len(idx)
            correct += int((logits.argmax(1) == train_y[idx]).sum())
            total += len(idx)
        val = metrics(data["labels"][data["is_val"]], predict(net, val_x))
        log["epochs"].append(
            {
                "epoch": epoch + 1,
                "loss": loss_sum / total,
                "train_accuracy": correct / total,
                "val_accuracy": val["accuracy"],
                "s": time.perf_counter() - start,
            }
        )
        config = asdict(net.config)
        torch.save(
            {"model": name, "config": config, "state_dict": net.state_dict(), "epoch": epoch + 1},
            out / name / "checkpoint.pt",
        )
    log["train_s"] = time.perf_counter() - start
    log["test"] = metrics(data["labels"][data["is_test"]], predict(net, test_x))
    (out / name / "log.json").write_text(json.dumps(log, indent=2) + "\n")
    return log


def plot(logs: list[dict[str, Any]], path: Path) -> None:
    """Training loss and validation accuracy per epoch, one line per model (PNG;
    ``Figure`` directly, so no GUI backend is involved)."""
    fig = Figure(figsize=(10, 4))
    a, b = fig.subplots(1, 2)
    for log in logs:
        e = [x["epoch"] for x in log["epochs"]]
        a.plot(e, [x["loss"] for x in log["epochs"]], label=log["model"])
        b.plot(e, [x["val_accuracy"] for x in log["epochs"]], label=log["model"])
    a.set(xlabel="epoch", ylabel="train loss", title="training loss")
    b.set(xlabel="epoch", ylabel="accuracy", title="validation accuracy (1/8 of the training scenes)")
    b.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def report(logs: list[dict[str, Any]], out: Path, settings: dict[str, Any]) -> str:
    lines = [
        "| model | test accuracy | "
        + " | ".join(f"recall {c}" for c in SHAPE_CLASSES)
        + " | parameters | train time (s) |",
        "|---|---|" + "---|" * len(SHAPE_CLASSES) + "---|---|",
    ]
    for log in logs:
        t = log["test"]
        lines.append(
            f"| {log['model']} ({log['description']}) | {t['accuracy']:.3f} | "
            + " | ".join(f"{t['recall'][c]:.3f}" for c in SHAPE_CLASSES)
            + f" | {log['parameters']} | {log['train_s']:.0f} |"
        )
    socn = next((log for log in logs if log["model"] == "socn"), None)
    if socn is not None:
        lines += [
            "",
            f"SOCN confusion matrix on the test split ({socn['test']['count']} segments; "
            "rows = true, columns = predicted):",
            "",
            "| true \\ predicted | " + " | ".join(SHAPE_CLASSES) + " |",
            "|---|" + "---|" * len(SHAPE_CLASSES),
        ]
        for c, row in zip(SHAPE_CLASSES, socn["test"]["confusion"], strict=True):
            lines.append(f"| {c} | " + " | ".join(str(v) for v in row) + " |")
    lines += ["", f"Settings: {json.dumps(settings)}"]
    text = "\n".join(lines) + "\n"
    (out / "results.md").write_text(text)
    return text


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m models.socn.train", description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, default=Path("data/socn/full.npz"))
    parser.add_argument("--out", type=Path, default=Path("runs/socn"))
    parser.add_argument("--models", default=",".join(MODELS))
    parser.add_argument("--epochs", type=int, default=40)
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    data = load(args.data)
    names = [n.strip() for n in args.models.split(",") if n.strip()]
    settings = {
        "data": str(args.data),
        "epochs": args.epochs,
        "batch": args.batch,
        "lr": args.lr,
        "seed": args.seed,
        "train": int(data["is_train"].sum()),
        "val": int(data["is_val"].sum()),
        "test": int(data["is_test"].sum()),
        "machine": f"{platform.node()} {platform.machine()} cpus={os.cpu_count()}, torch threads 1",
    }
    args.out.mkdir(parents=True, exist_ok=True)
    logs = []
    for name in names:
        logs.append(train_one(name, data, args.out, args.epochs, args.batch, args.lr, args.seed))
        (args.out / "results.json").write_text(
            json.dumps(
                {
                    "settings": settings,
                    "models": {
                        log["model"]: {k: log[k] for k in ("description", "parameters", "train_s", "test")}
                        # the last epoch's, on the training scenes held back: what picks a model, never the test split
                        | {"val_accuracy": log["epochs"][-1]["val_accuracy"] if log["epochs"] else float("nan")}
                        for log in logs
                    },
                },
                indent=2,
            )
            + "\n"
        )
    plot(logs, args.out / "curves.png")
    print(report(logs, args.out, settings))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
