"""Export a trained PointNet grasp-quality checkpoint to ONNX + its cards.

    python -m models.pointnet_grasp.export --checkpoint runs/pointnet_grasp/NAME/checkpoint.pt \
        --out models/pointnet_grasp/v1 [--data data/grasp_quality/full.npz]

Writes ``model.onnx`` (one file, opset 17, dynamic batch axis, softmax inside:
the output is probabilities), ``model.json`` (the card ``service.runtime.onnx_model``
reads), ``confusion.png`` and ``MODEL_CARD.md``, through ``models.onnx_export``
(the exporter all models share: the ONNX checker, no external weights, the
server's loader). Checks, and fails on, a torch-vs-onnxruntime max abs difference
above 1e-4 on random crops (batch 1, 7, 64) and, with ``--data``, on the held-out
crops; measures onnxruntime latency at batch 1 / 64 / 1024 with one thread.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import sys
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime
import torch

from models.onnx_export import (
    OPSET,
    PARITY_TOLERANCE,
    ExportError,
    check_parity,
    export_and_load,
    onnx_latency,
    write_card,
)
from models.pointnet_grasp.data import GraspQualityData, load_dataset
from models.pointnet_grasp.metrics import (
    CLASSES,
    analytic_prediction,
    classification_report,
    confusion_markdown,
)
from models.pointnet_grasp.network import (
    PointNetGrasp,
    ProbabilityModel,
    count_parameters,
)
from models.pointnet_grasp.plots import plot_confusion
from models.pointnet_grasp.train import load_checkpoint, predict
from service.core.grasp import LEARNED_CLASSES
from service.pipeline.learned_quality import CROP

INPUT_NAME, OUTPUT_NAME = "points", "probabilities"
PARITY_BATCHES = (1, 7, 64)  # random crops, every row at each batch size
HELD_OUT_PARITY_ROWS = 1024  # the first held-out crops, one call
LATENCY_BATCHES = (1, 64, 1024)


def random_crops(batch: int, num_points: int, seed: int) -> np.ndarray:
    """Crops of the scale the service makes (grasp-frame coordinates / 0.03 m are O(1))."""
    return np.random.default_rng(seed).normal(0.0, 0.6, (batch, num_points, 3)).astype(np.float32)


def build_card(
    net: PointNetGrasp,
    state: dict[str, Any],
    version: str,
    metrics: dict[str, Any],
    data_summary: dict[str, Any] | None,
) -> dict[str, Any]:
    """``model.json``: what the server reads (see docs/INTERFACES-learned.md)."""
    cfg = net.config
    history = state["history"]
    # Earlier training stages this run started from (train.py --init-from), oldest first.
    stages: list[dict[str, Any]] = []
    earlier = state.get("init_from")
    while earlier:
        stages.insert(0, {k: earlier.get(k) for k in ("path", "epochs", "command", "train_config")})
        earlier = earlier.get("init_from")
    stages.append({"epochs": len(history), "command": state.get("command"), "train_config": state["train_config"]})
    return {
        "name": "pointnet_grasp",
        "version": version,
        "task": "grasp_quality",
        "inputs": {INPUT_NAME: [-1, cfg.num_points, 3]},
        "outputs": {OUTPUT_NAME: [-1, cfg.num_classes]},
        "classes": [str(c) for c in CLASSES],
        "preprocessing": {
            **CROP.preprocessing(),
            "num_points": cfg.num_points,
            "network_point_stride": cfg.point_stride,
        },
        "metrics": metrics,
        "architecture": {**cfg.to_dict(), "parameters": count_parameters(net)},
        "trained": {
            "command": state.get("command"),
            "epochs": sum(st["epochs"] for st in stages),
            "stages": stages,
            "train_config": state["train_config"],
            "git_commit": state.get("git_commit"),
            "data": data_summary or state.get("data"),
        },
    }


def held_out_metrics(net: PointNetGrasp, data: GraspQualityData) -> tuple[dict[str, Any], dict[str, Any]]:
    """(the model's report, the analytic score's report) on the dataset's test split."""
    _, pred = predict(net, data.points[data.test])
    rows = data.test
    model = classification_report(data.label[rows], pred, data.hard_negative[rows])
    analytic = classification_report(
        data.label[rows], analytic_prediction(data.analytic_class[rows]), data.hard_negative[rows]
    )
    return model, analytic


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.1%}"


def model_card_markdown(card: dict[str, Any], extra: dict[str, Any]) -> str:
    """MODEL_CARD.md from the card and the export's measurements."""
    m = card["metrics"]
    data = card["trained"]["data"] or {}
    arch = card["architecture"]
    lines = [
        f"# pointnet_grasp {card['version']}: grasp-quality classifier",
        "",
        "PointNet with input and feature T-Nets, skip connections and point-cloud attention "
        "(PointNet grasp-quality paper, Sec. 4), trained by `models/pointnet_grasp/train.py`. "
        "Input: the closing-region crop of one grasp (`service.pipeline.learned_quality.closing_region_points`), "
        f"{card['inputs'][INPUT_NAME]} float32; output: probabilities of quality classes 1..5 "
        "(5 = force closure at mu 0.1-0.2, 1 = mu 0.9-1.0 or not force closure).",
        "",
    ]
    lines += ["## Data", ""]
    if data:
        lines += [f"- file: `{data.get('file')}`", f"- points per crop: {data.get('points_per_sample')}"]
        for part in ("train", "test"):
            p = data.get(part, {})
            lines.append(
                f"- {part}: {p.get('samples')} samples, {len(p.get('objects', []))} objects, "
                f"hard negatives {p.get('hard_negatives')}, "
                f"classes 1..5: {', '.join(str(p.get('class_counts', {}).get(str(c))) for c in CLASSES)}"
            )
        lines.append(f"- test objects: {', '.join(data.get('test', {}).get('objects', []))}")
        lines.append("- split: the dataset's `object_split` (4:1 by object; no test object is seen in training)")
    lines += [
        "",
        "## Network",
        "",
        f"- parameters: {arch['parameters']:,}",
        f"- {json.dumps({k: v for k, v in arch.items() if k != 'parameters'})}",
        "",
        "## Where it differs from the paper (Sec. 4-5) and why",
        "",
        f"- widths: global feature {arch['global_dim']} (paper 1024), T-Nets {arch['tnet_conv']} "
        f"+ FC {arch['tnet_fc']} (paper 64-128-1024 + 512-256), head FC {arch['head_fc']} (PointNet 512-256); "
        f"the network sees one point in {arch['point_stride']} of the 256-point crop "
        f"({arch['num_points'] // arch['point_stride']} points), inside the graph. "
        "Reason: a forward+backward step (1 thread of a 2-core x86_64 CPU) costs ~34 ms per crop at the paper's "
        "widths and 256 points against ~3.8 ms here (`python -m models.pointnet_grasp.steptime`, table below when "
        "appended); 200 epochs of the paper's network on 25k crops would be ~47 CPU-hours.",
        f"- epochs: {card['trained']['epochs']} (paper 200): the CPU budget. "
        + "; ".join(f"{st['epochs']} epochs at lr {st['train_config']['lr']}" for st in card["trained"]["stages"])
        + " (Adam; Formula 16's decay, gamma 0.9 every 30 epochs, never fires at these counts). "
        + (
            "The lower-lr stage is there because at lr 0.005 the held-out accuracy swung by up to 4 points from one "
            "epoch to the next (the run's log.json)."
            if len(card["trained"]["stages"]) > 1
            else ""
        ),
        "- A_c's MLP acts on each point's two pooled descriptors (a per-point single-hidden-layer MLP), keeping "
        "permutation equivariance; A_n reduces channels by r = 16 (CBAM's; the paper gives no r).",
        "- labels include hard negatives (not force closure at any mu) merged into class 1; the paper's data has none, "
        "so the accuracy without them is given too.",
        "",
        "## Training",
        "",
        *(
            f"- stage {i + 1}: `{st['command']}` ({st['epochs']} epochs)"
            for i, st in enumerate(card["trained"]["stages"])
        ),
        f"- epochs: {card['trained']['epochs']}",
        f"- optimiser: {json.dumps(card['trained']['train_config'])}",
        f"- git commit: {card['trained']['git_commit']}",
        "",
        "## Held-out accuracy (test objects)",
        "",
        f"- accuracy: **{_fmt(m.get('held_out_accuracy'))}** on {m.get('held_out_samples')} crops "
        f"(without hard negatives: {_fmt(m.get('held_out_accuracy_without_hard_negatives'))}; "
        f"within one class: {_fmt(m.get('held_out_within_one_accuracy'))})",
        "- the analytic score alone (its class from the partial cloud, 0 read as 1) on the same crops: "
        f"{_fmt(m.get('analytic_accuracy'))}",
        "- per-class recall: " + ", ".join(f"{c}: {_fmt(m.get('per_class_recall', {}).get(str(c)))}" for c in CLASSES),
        "",
        "Confusion matrix (rows true, columns predicted; `confusion.png`):",
        "",
        confusion_markdown(m["confusion_matrix"]) if m.get("confusion_matrix") else "-",
        "",
        "## Export",
        "",
        f"- `model.onnx`: {extra['size_bytes'] / 1e6:.2f} MB, opset {OPSET}, dynamic batch axis",
        "- torch vs onnxruntime, max abs difference of the probabilities: "
        f"random crops {extra['parity']['random']:.2e}"
        + (f", held-out crops {extra['parity']['held_out']:.2e}" if extra["parity"].get("held_out") is not None else "")
        + f" (tolerance {PARITY_TOLERANCE:g})",
        "",
        f"onnxruntime {onnxruntime.__version__} latency, 1 intra-op thread, {extra['machine']}:",
        "",
        "| batch | wall median ms | wall p90 ms | wall per grasp ms | CPU median ms (this process) |",
        "|---|---|---|---|---|",
    ]
    for batch, t in extra["latency"].items():
        lines.append(
            f"| {batch} | {t['median_ms']:.2f} | {t['p90_ms']:.2f} | {t['per_grasp_ms']:.3f} "
            f"| {t['cpu_median_ms']:.2f} |"
        )
    lines += [
        "",
        "Wall time includes any wait for a core while other processes run (see the load average); "
        "the CPU time is the cost of the run itself on one thread.",
    ]
    lines += [
        "",
        f"Measured by: `{extra['command']}`"
        + (f" (load average at the start: {extra['load']})" if extra.get("load") else ""),
        "",
    ]
    for path in extra.get("append", ()):
        lines += [f"## From `{path}`", "", Path(path).read_text().strip(), ""]
    return "\n".join(lines)


def export(
    checkpoint: Path,
    out: Path,
    *,
    data: GraspQualityData | Path | None = None,
    version: str = "v1",
    command: str | None = None,
    latency_seconds: float = 2.0,
    append: tuple[Path, ...] = (),
) -> dict[str, Any]:
    """Write model.onnx, model.json, confusion.png and MODEL_CARD.md to ``out``; returns the card.

    ``append``: markdown files (the step-time table, the ablation) copied into MODEL_CARD.md.

    Raises ``models.onnx_export.ParityError`` when torch and onnxruntime differ by
    more than ``PARITY_TOLERANCE``, ``ExportError`` when the file or the network
    breaks the server's contract.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    net, state = load_checkpoint(Path(checkpoint))
    if net.config.num_classes != LEARNED_CLASSES:
        raise ExportError(
            f"{checkpoint}: {net.config.num_classes} classes; the server reads {LEARNED_CLASSES} "
            "(service.core.grasp.LEARNED_CLASSES)"
        )
    metrics: dict[str, Any] = {}
    data_summary = None
    if data is not None:
        if not isinstance(data, GraspQualityData):
            data = load_dataset(Path(data))
        model_report, analytic = held_out_metrics(net, data)
        metrics = {
            "held_out_accuracy": model_report["accuracy"],
            "held_out_samples": model_report["n"],
            "held_out_accuracy_without_hard_negatives": model_report["accuracy_without_hard_negatives"],
            "held_out_within_one_accuracy": model_report["within_one_accuracy"],
            "per_class_recall": model_report["per_class_recall"],
            "confusion_matrix": model_report["confusion_matrix"],
            "analytic_accuracy": analytic["accuracy"],
            "analytic_per_class_recall": analytic["per_class_recall"],
        }
        data_summary = data.summary()
        plot_confusion(
            model_report["confusion_matrix"],
            out / "confusion.png",
            title=f"pointnet_grasp {version}: held-out accuracy {model_report['accuracy']:.1%}",
        )
    card = build_card(net, state, version, metrics, data_summary)
    n = net.config.num_points
    graph = ProbabilityModel(net).eval()
    model = export_and_load(graph, (torch.zeros(2, n, 3),), out, card)
    checks: dict[str, float | None] = {
        "random": check_parity(graph, model, {INPUT_NAME: random_crops(64, n, 64)}, batch_sizes=PARITY_BATCHES)
    }
    if data is not None:
        held = data.points[data.test[:HELD_OUT_PARITY_ROWS]]
        checks["held_out"] = (
            check_parity(graph, model, {INPUT_NAME: held}, batch_sizes=(HELD_OUT_PARITY_ROWS,)) if len(held) else None
        )
    card["metrics"]["onnx_parity_max_abs_diff"] = checks
    write_card(out, card)
    timings = onnx_latency(
        model,
        lambda batch: {INPUT_NAME: random_crops(batch, n, batch)},
        LATENCY_BATCHES,
        runs=200,
        seconds=latency_seconds,
    )
    latency = {
        str(batch): {
            "median_ms": t.median_ms,
            "p90_ms": t.p90_ms,
            "runs": t.runs,
            "per_grasp_ms": t.median_ms / batch,
            "cpu_median_ms": t.cpu_median_ms,
        }
        for batch, t in timings.items()
    }
    size_bytes = (out / "model.onnx").stat().st_size
    extra = {
        "size_bytes": size_bytes,
        "parity": checks,
        "latency": latency,
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs ({platform.processor() or platform.platform()})",
        "command": command or "export()",
        "load": load,
        "append": append,
    }
    card["metrics"]["latency"] = latency
    card["metrics"]["model_onnx_bytes"] = size_bytes
    write_card(out, card)
    (out / "MODEL_CARD.md").write_text(model_card_markdown(card, extra))
    return card


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--out", type=Path, required=True, help="models/pointnet_grasp/<version>")
    parser.add_argument(
        "--data", type=Path, default=None, help="the dataset: held-out metrics and parity on real crops"
    )
    parser.add_argument("--version", default="v1")
    parser.add_argument(
        "--append",
        type=Path,
        action="append",
        default=[],
        help="a markdown file to copy into MODEL_CARD.md (repeatable)",
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    command = "python -m models.pointnet_grasp.export " + shlex.join(sys.argv[1:] if argv is None else argv)
    card = export(
        args.checkpoint, args.out, data=args.data, version=args.version, command=command, append=tuple(args.append)
    )
    print(
        json.dumps(
            {
                k: card["metrics"].get(k)
                for k in (
                    "held_out_accuracy",
                    "analytic_accuracy",
                    "onnx_parity_max_abs_diff",
                    "latency",
                    "model_onnx_bytes",
                )
            },
            indent=2,
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
