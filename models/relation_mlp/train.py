"""Train the relation MLP, test it, export ONNX + card.

    OMP_NUM_THREADS=1 nice -n 10 .venv/bin/python -m models.relation_mlp.train \\
        --data data/relation_mlp/dataset.npz --run runs/relation_mlp --export models/relation_mlp/v1

Split: the dataset's scenes 4:1 (train / test), a permutation seeded by ``--seed``;
every pair of a scene goes where its scene goes. Both orders of every pair are
used (the swapped order has n_a <-> n_b, h_a <-> h_b, gamma_a <-> gamma_b and the
label UD <-> DU, LS <-> SL), in training and in the test.

Training: SGD with momentum (the paper's choice; lr ``--lr`` 0.05, momentum 0.9,
batch 64, ``--epochs`` 80, lr x 0.1 for the last 20 %), NLL on the log-softmax
(Eq. 18), class weights (N / (5 n_c))^0.5 because NR outnumbers the rest
(reported per-class recall shows what that buys). Resumable: a checkpoint per
epoch in ``--run``; ``--fresh`` starts over.

Test (what serving does, ``service.pipeline.relations.predict_relations``): each test pair
is scored in both orders, the (b, a) answer swapped back and averaged; accuracy,
the 5 x 5 confusion matrix (rows = truth, both orders of every pair, so it is
mirror-symmetric) and per-class recall, on all test pairs and per source
(``service`` = the service's segments, ``oracle`` = ground-truth segments).

Export (``models.onnx_export``, shared by all models): ``model.onnx``
(torch.onnx.export, dynamo=False, opset 17, dynamic batch, softmax inside, one
file, the ONNX checker), ``model.json``, ``MODEL_CARD.md``; the ONNX output, run
by the server's loader, is checked against torch (max |difference| <= 1e-4) on
the test features at batch 1 and 42.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from models.onnx_export import OPSET, check_parity, export_and_load, time_calls, write_card
from models.relation_mlp.network import HIDDEN, Probabilities, RelationMLP
from service.pipeline.relations import FEATURE_NAMES, FEATURE_SIZE, GATE_DISTANCE, SWAPPED
from service.pipeline.relations import RELATION_CLASSES as CLASSES

LATENCY_PAIRS = 42  # one plan's relation batch: 7 objects, 21 pairs, both orders


def swap_pairs(X: np.ndarray) -> np.ndarray:
    """The same pairs' features in the other order (see the module docstring; the
    labels swap with ``SWAPPED``)."""
    return X[:, [3, 4, 5, 0, 1, 2, 7, 6, 9, 8]]


def split_scenes(scene: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Boolean (train, test) masks over the rows: scenes 4:1 by a seeded permutation."""
    ids = np.unique(scene)
    perm = np.random.default_rng(seed).permutation(ids)
    test_ids = perm[: max(1, len(ids) // 5)]
    test = np.isin(scene, test_ids)
    return ~test, test


def symmetric_predict(probabilities_of: Callable[[np.ndarray], np.ndarray], X: np.ndarray) -> np.ndarray:
    """Serving's prediction: average of (a, b) and the swapped-back (b, a)."""
    return 0.5 * (probabilities_of(X) + probabilities_of(swap_pairs(X))[:, SWAPPED])


def confusion(y_true: np.ndarray, y_pred: np.ndarray, k: int = len(CLASSES)) -> np.ndarray:
    m = np.zeros((k, k), dtype=np.int64)
    np.add.at(m, (y_true, y_pred), 1)
    return m


def evaluate(probabilities_of: Callable[[np.ndarray], np.ndarray], X: np.ndarray, y: np.ndarray) -> dict[str, Any]:
    """Both orders of every pair, each predicted symmetrically."""
    Xb, yb = np.concatenate([X, swap_pairs(X)]), np.concatenate([y, SWAPPED[y]])
    pred = symmetric_predict(probabilities_of, Xb).argmax(axis=1) if len(Xb) else np.zeros(0, dtype=np.int64)
    m = confusion(yb, pred)
    recall = {c: (float(m[k, k] / m[k].sum()) if m[k].sum() else None) for k, c in enumerate(CLASSES)}
    return {
        "pairs": int(len(y)),
        "accuracy": float((pred == yb).mean()) if len(yb) else None,
        "confusion": m.tolist(),
        "recall": recall,
    }


def train(args: argparse.Namespace) -> dict[str, Any]:
    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    data = np.load(args.data)
    X, y, scene, source = (
        data["features"].astype(np.float32),
        data["labels"].astype(np.int64),
        data["scene"],
        data["source"],
    )
    train_mask, test_mask = split_scenes(scene, args.seed)
    Xtr, ytr = (
        np.concatenate([X[train_mask], swap_pairs(X[train_mask])]),
        np.concatenate([y[train_mask], SWAPPED[y[train_mask]]]),
    )
    counts = np.bincount(ytr, minlength=len(CLASSES)).astype(np.float64)
    weights = np.sqrt(len(ytr) / (len(CLASSES) * np.maximum(counts, 1)))

    net = RelationMLP()
    net.mean.copy_(torch.from_numpy(Xtr.mean(axis=0)))
    net.std.copy_(torch.from_numpy(np.maximum(Xtr.std(axis=0), 1e-3)))
    optimizer = torch.optim.SGD(net.parameters(), lr=args.lr, momentum=args.momentum)
    scheduler = torch.optim.lr_scheduler.MultiStepLR(optimizer, milestones=[int(0.8 * args.epochs)], gamma=0.1)
    loss_fn = nn.NLLLoss(weight=torch.tensor(weights, dtype=torch.float32))
    run = Path(args.run)
    run.mkdir(parents=True, exist_ok=True)
    ckpt = run / "checkpoint.pt"
    start_epoch, history = 0, []
    if ckpt.exists() and not args.fresh:
        state = torch.load(ckpt, weights_only=False)
        net.load_state_dict(state["net"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        start_epoch, history = state["epoch"], state["history"]
    Xt, yt = torch.from_numpy(Xtr), torch.from_numpy(ytr)
    generator = torch.Generator().manual_seed(args.seed)
    t0 = time.perf_counter()
    bar = tqdm(
        range(start_epoch, args.epochs),
        desc="relation_mlp",
        unit="epoch",
        disable=args.quiet,
        initial=start_epoch,
        total=args.epochs,
    )
    for epoch in bar:
        net.train()
        order = torch.randperm(len(Xt), generator=generator)
        total = 0.0
        for i in range(0, len(order), args.batch):
            idx = order[i : i + args.batch]
            optimizer.zero_grad()
            loss = loss_fn(net(Xt[idx]), yt[idx])
            loss.backward()
            optimizer.step()
            total += loss.item() * len(idx)
        scheduler.step()
        history.append(total / len(Xt))
        bar.set_postfix_str(f"loss {history[-1]:.4f}")
        torch.save(
            {
                "net": net.state_dict(),
                "optimizer": optimizer.state_dict(),
                "scheduler": scheduler.state_dict(),
                "epoch": epoch + 1,
                "history": history,
            },
            ckpt,
        )
    train_s = time.perf_counter() - t0
    net.eval()

    def torch_probabilities(A: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return torch.exp(net(torch.from_numpy(np.ascontiguousarray(A, dtype=np.float32)))).numpy()

    metrics = {
        "test": evaluate(torch_probabilities, X[test_mask], y[test_mask]),
        "test_service_segments": evaluate(
            torch_probabilities, X[test_mask & (source == "service")], y[test_mask & (source == "service")]
        ),
        "test_oracle_segments": evaluate(
            torch_probabilities, X[test_mask & (source == "oracle")], y[test_mask & (source == "oracle")]
        ),
        "train": evaluate(torch_probabilities, X[train_mask], y[train_mask]),
        "train_pairs_per_class_both_orders": {c: int(n) for c, n in zip(CLASSES, counts)},
        "class_weights": {c: float(w) for c, w in zip(CLASSES, weights)},
        "scenes": {"train": int(len(np.unique(scene[train_mask]))), "test": int(len(np.unique(scene[test_mask])))},
        "loss_history": history,
        "train_s_this_run": train_s,
    }
    (run / "metrics.json").write_text(json.dumps(metrics, indent=2))
    if args.export:
        metrics["export"] = export(net, X[test_mask], Path(args.export), metrics, args)
        (run / "metrics.json").write_text(json.dumps(metrics, indent=2))
    return metrics


def export(
    net: RelationMLP, X_test: np.ndarray, out: Path, metrics: dict[str, Any], args: argparse.Namespace
) -> dict[str, Any]:
    """``model.onnx`` + ``model.json`` + ``MODEL_CARD.md`` in ``out`` through
    ``models.onnx_export``; parity on the test features, latency on one plan's pairs."""
    graph = Probabilities(net).eval()
    example = torch.from_numpy(X_test[:4] if len(X_test) >= 4 else np.zeros((4, FEATURE_SIZE), np.float32))
    card: dict[str, Any] = {
        "name": "relation_mlp",
        "version": out.name,
        "task": "relation",
        "inputs": {"features": [-1, FEATURE_SIZE]},
        "outputs": {"probabilities": [-1, len(CLASSES)]},
        "classes": list(CLASSES),
        "feature_names": list(FEATURE_NAMES),
        "preprocessing": {
            "features": "service.pipeline.relations.pair_features (raw; standardisation is inside the graph)",
            "gate_distance_m": GATE_DISTANCE,
        },
    }
    model = export_and_load(graph, (example,), out, card)
    parity = check_parity(graph, model, {"features": X_test}, batch_sizes=(1, LATENCY_PAIRS))
    # One plan's worth: 7 objects, 21 pairs, both orders.
    batch = np.ascontiguousarray(np.resize(np.concatenate([X_test, swap_pairs(X_test)]), (LATENCY_PAIRS, FEATURE_SIZE)))
    timing = time_calls(partial(model.run, {"features": batch}), runs=200, warmup=20)
    latency = {"batch": LATENCY_PAIRS, "median_ms": timing.median_ms, "p90_ms": timing.p90_ms, "threads": 1}
    test = metrics["test"]
    card |= {
        "metrics": {
            "test_accuracy": test["accuracy"],
            "test_accuracy_service_segments": metrics["test_service_segments"]["accuracy"],
            "test_accuracy_oracle_segments": metrics["test_oracle_segments"]["accuracy"],
            "test_recall": test["recall"],
            "test_confusion": test["confusion"],
            "test_pairs": test["pairs"],
            "onnx_parity_max_abs": parity,
            "latency": latency,
        },
        "parameters": int(sum(p.numel() for p in net.layers.parameters())),
        "trained": args.command,
    }
    write_card(out, card)
    onnx_bytes = (out / "model.onnx").stat().st_size
    (out / "MODEL_CARD.md").write_text(model_card(card, metrics, args, onnx_bytes))
    return {"parity_max_abs": parity, "latency": latency, "onnx_bytes": onnx_bytes}


def _confusion_md(m: list[list[int]]) -> list[str]:
    lines = ["| truth \\ predicted | " + " | ".join(CLASSES) + " | recall |", "|---|" + "---:|" * (len(CLASSES) + 1)]
    for k, row in enumerate(m):
        total = sum(row)
        lines.append(
            f"| {CLASSES[k]} | " + " | ".join(str(v) for v in row) + f" | {row[k] / total:.1%} |"
            if total
            else f"| {CLASSES[k]} | " + " | ".join(str(v) for v in row) + " | - |"
        )
    return lines


def model_card(card: dict[str, Any], metrics: dict[str, Any], args: argparse.Namespace, onnx_bytes: int) -> str:
    summary_path = Path(args.data).with_name("summary.json")
    data_summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    lat = card["metrics"]["latency"]
    normal_error = data_summary.get("top_normal_error_deg", {})
    weights = {k: round(v, 2) for k, v in metrics["class_weights"].items()}
    service, oracle = metrics["test_service_segments"], metrics["test_oracle_segments"]
    lines = [
        f"# relation_mlp {card['version']}: the stacked-objects paper's relation exploration network",
        "",
        "Classifies an ordered pair of segmented objects (a, b) as UD (a supports b), DU (b supports a), "
        "LS (a leans against b), SL (b leans against a) or NR (no relation), from the paper's Sec. 4.1 "
        "features u = (n_a, n_b, h_a, h_b, gamma_a, gamma_b) (`service.pipeline.relations.pair_features`). "
        "Serving (`service.pipeline.relations.predict_relations`) asks only about pairs whose top-view rectangles "
        "are within 2 cm, in both orders, and averages.",
        "",
        "## Network",
        "",
        f"{FEATURE_SIZE} -> {HIDDEN} -> {HIDDEN} -> {len(CLASSES)}, ReLU, softmax (Eq. 17) inside the graph; the input "
        f"is standardised inside the graph with the training set's mean / std. {card['parameters']} parameters; "
        f"`model.onnx` {onnx_bytes} bytes (opset {OPSET}, dynamic batch axis).",
        "",
        "## Data",
        "",
        f"`{data_summary.get('command', 'python -m models.relation_mlp.dataset')}` "
        "(see `models/relation_mlp/dataset.py`): "
        f"simulated Baxter-cell scenes {data_summary.get('scenes')}, seed {data_summary.get('seed')}; "
        "pair features from the service's own segmentation of the D415 view (`source = service`) and from "
        "the simulator's ground-truth segmentation of the same points (`source = oracle`); labels from PyBullet "
        "contact normals / forces and body tilt (`client/sim/relations_truth.py`).",
        "",
        f"Pairs (one order) per class: {data_summary.get('pairs_per_class')}; by scene kind and source: "
        f"{data_summary.get('pairs_per_class_by_kind_and_source')}.",
        f"Segmentation: {data_summary.get('matched_bodies')} of {data_summary.get('bodies')} bodies matched to a "
        f"segment of purity >= 0.8; {data_summary.get('merged_segments')} merged segments. Top-surface normal "
        "(`service.pipeline.relations.top_surface_normal`) vs the simulated body's top face, over "
        f"{normal_error.get('boxes_and_cylinders')} matched boxes and cylinders: "
        f"median {normal_error.get('median') or float('nan'):.1f} deg, "
        f"p90 {normal_error.get('p90') or float('nan'):.1f} deg. "
        f"Generation: {data_summary.get('wall_s_this_run', float('nan')):.0f} s wall on {data_summary.get('machine')}.",
        "",
        "Labels (`client/sim/relations_truth.py`): contact points within 1 mm and a total normal force of at least "
        "1 mN, else NR; the force-weighted contact normal within 30 deg of vertical is a support (UD / DU by its "
        "direction); otherwise the body tilted by at least 8 deg out of a resting pose leans on the other (LS / SL), "
        "else NR.",
        "",
        "## Training",
        "",
        f"`{card['trained']}`",
        "",
        f"Scenes split 4:1 by a seeded permutation ({metrics['scenes']['train']} train / "
        f"{metrics['scenes']['test']} test scenes), both orders of every pair; SGD lr {args.lr}, momentum "
        f"{args.momentum}, batch {args.batch}, {args.epochs} epochs (lr x 0.1 for the last 20 %), NLL on log-softmax "
        f"with class weights {weights}; torch CPU, 1 thread, {metrics['train_s_this_run']:.1f} s.",
        "",
        "## Test",
        "",
        "Both orders of every test pair, each predicted as serving does (symmetrised), so the matrix is "
        "mirror-symmetric.",
        "",
        f"- all test pairs ({metrics['test']['pairs']}): accuracy **{metrics['test']['accuracy']:.1%}**",
        f"- service segments ({service['pairs']}): {service['accuracy']:.1%}"
        if service["pairs"]
        else "- service segments: none",
        f"- oracle segments ({oracle['pairs']}): {oracle['accuracy']:.1%}"
        if oracle["pairs"]
        else "- oracle segments: none",
        f"- train: {metrics['train']['accuracy']:.1%}",
        "",
        "All test pairs:",
        "",
        *_confusion_md(metrics["test"]["confusion"]),
        "",
        "Service segments only:",
        "",
        *_confusion_md(service["confusion"]),
        "",
        "## Serving",
        "",
        f"ONNX vs torch max |difference| {card['metrics']['onnx_parity_max_abs']:.1e}; onnxruntime CPU, 1 thread, "
        f"batch {lat['batch']} (7 objects, every pair both orders): median {lat['median_ms']:.3f} ms, "
        f"p90 {lat['p90_ms']:.3f} ms (machine {os.uname().nodename}, {os.cpu_count()} CPUs, "
        f"load average {os.getloadavg()[0]:.2f}).",
        "",
        "## Limits",
        "",
        "- Simulated procedural boxes, cylinders and pyramids only, one camera pose; no real-sensor data.",
        "- The features carry no distance between the objects (the paper's u); the 2 cm gate stands in for it.",
        "- A pair the segmentation merged into one segment is one object to this model: no relation can be found "
        "inside it.",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=Path("data/relation_mlp/dataset.npz"))
    parser.add_argument("--run", type=Path, default=Path("runs/relation_mlp"))
    parser.add_argument(
        "--export", type=Path, default=None, help="model directory to write (e.g. models/relation_mlp/v1)"
    )
    parser.add_argument("--epochs", type=int, default=80)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--lr", type=float, default=0.05)
    parser.add_argument("--momentum", type=float, default=0.9)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fresh", action="store_true", help="ignore an existing checkpoint")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    args.command = "python -m models.relation_mlp.train " + " ".join(argv if argv is not None else sys.argv[1:])
    metrics = train(args)
    print(json.dumps({k: metrics[k] for k in ("test", "test_service_segments", "test_oracle_segments")}, indent=2))
    if "export" in metrics:
        print(json.dumps(metrics["export"], indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
