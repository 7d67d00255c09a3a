"""Export a trained SOCN to ``models/socn/<version>/``: ONNX + model.json + MODEL_CARD.md.

    OMP_NUM_THREADS=1 nice -n 10 .venv/bin/python -m models.socn.export \\
        --run runs/socn --data data/socn/full.npz --version v1

The graph (``models.onnx_export``: ``torch.onnx.export(..., dynamo=False)``, opset
17, one file, the ONNX checker, loaded back by the server's ``OnnxModel``) takes
the four tensors of ``service.pipeline.shape_classes.prepare_classifier_input``
with a dynamic batch axis and returns softmax ``probabilities`` (B, 4). The
export checks, on every test-split sample at batch 1 and 128, that onnxruntime
and torch agree to ``PARITY_TOLERANCE`` (max abs difference of the
probabilities) and fails otherwise; it measures the serving latency
(``classify_objects`` through ``service.runtime.onnx_model.OnnxModel``:
preprocessing + one onnxruntime call, 1 thread) for 1 and 16 objects.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch

from client.sim.assets import HELD_OUT
from models.onnx_export import PARITY_TOLERANCE, Timing, check_parity, export_and_load, time_calls, write_card
from models.socn.network import SOCN, SOCNConfig, WithSoftmax, parameter_count
from service.pipeline.objects import ObjectCloud
from service.pipeline.shape_classes import (
    INPUT_NAMES,
    SHAPE_CLASSES,
    ClassifierInputParams,
    classify_objects,
    prepare_classifier_input,
    stack_inputs,
)
from service.runtime.onnx_model import OnnxModel

PARITY_BATCHES = (1, 128)
LATENCY_REPEATS = 30


def load_checkpoint(path: Path) -> SOCN:
    checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    config: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in checkpoint["config"].items()}
    net = SOCN(SOCNConfig(**config))
    net.load_state_dict(checkpoint["state_dict"])
    return net.eval()


def input_shapes(params: ClassifierInputParams) -> dict[str, list[int]]:
    """The card's ``inputs``, in ``INPUT_NAMES`` order (the network's argument order)."""
    M, K = params.num_centroids, params.neighbors
    shapes = {
        "grouped_xyz": [-1, M, K, 3],
        "grouped_points": [-1, M, K, 3],
        "grouped_density": [-1, M, K, 1],
        "visible_volume": [-1, 1],
    }
    return {name: shapes[name] for name in INPUT_NAMES}


def base_card(version: str, params: ClassifierInputParams | None = None) -> dict[str, Any]:
    """What the server needs of ``model.json`` (``params``: the preprocessing, default
    ``ClassifierInputParams()``); ``main`` adds the metrics and provenance."""
    params = params or ClassifierInputParams()
    return {
        "name": "socn",
        "version": version,
        "task": "shape_classification",
        "inputs": input_shapes(params),
        "outputs": {"probabilities": [-1, len(SHAPE_CLASSES)]},
        "classes": list(SHAPE_CLASSES),
        "preprocessing": params.to_card(),
    }


def export_graph(net: SOCN, directory: Path, card: dict[str, Any]) -> OnnxModel:
    """``net`` with softmax appended (eval mode: no dropout in the graph) as
    ``directory/model.onnx`` + ``card``, loaded back by the server's loader."""
    dummy = tuple(torch.rand(2, *shape[1:]) for shape in card["inputs"].values())
    return export_and_load(WithSoftmax(net).eval(), dummy, directory, card)


def breakdown(net: SOCN, data: dict[str, np.ndarray], mask: np.ndarray) -> dict[str, dict[str, dict[str, float]]]:
    """SOCN's accuracy on the ``mask`` samples by scene recipe, depth noise and
    held-out object (``client.sim.assets.HELD_OUT``): {group: {value: accuracy, n}}."""
    net.eval()
    with torch.no_grad():
        probabilities = torch.softmax(
            net(*[torch.from_numpy(np.ascontiguousarray(data[k][mask], dtype=np.float32)) for k in INPUT_NAMES]), -1
        ).numpy()
    right = probabilities.argmax(1) == data["labels"][mask]
    groups = {
        "recipe": data["recipe"][mask],
        "noise_m": data["noise"][mask].astype(str),
        "held_out_object": np.isin(data["object"][mask], HELD_OUT).astype(str),
    }
    return {
        g: {
            str(v): {"accuracy": round(float(right[values == v].mean()), 4), "n": int((values == v).sum())}
            for v in np.unique(values)
        }
        for g, values in groups.items()
    }


def latency_ms(model: OnnxModel, clouds: list[np.ndarray], repeats: int = LATENCY_REPEATS) -> dict[str, float]:
    """Median ms of ``classify_objects`` (preprocessing + one run) and of the run alone:
    wall time, and this process's CPU time for ``classify_objects`` (the wall time
    includes any wait for a core; onnxruntime with one intra-op thread runs in the
    calling thread, so its work is in the CPU time)."""
    objects = [
        ObjectCloud(id=i, points=c.astype(np.float64), normals=np.zeros_like(c, dtype=np.float64))
        for i, c in enumerate(clouds)
    ]
    params = ClassifierInputParams.from_card(model.preprocessing)
    batch = stack_inputs([prepare_classifier_input(o.points, params) for o in objects])
    classify: Timing = time_calls(partial(classify_objects, objects, model), runs=repeats, warmup=1)
    run: Timing = time_calls(partial(model.run, batch), runs=repeats, warmup=1)
    return {
        "classify_objects_ms": round(classify.median_ms, 2),
        "classify_objects_cpu_ms": round(classify.cpu_median_ms, 2),
        "onnxruntime_ms": round(run.median_ms, 2),
    }


def _table_row(*cells: object) -> str:
    return "| " + " | ".join(str(c) for c in cells) + " |"


def model_card_md(card: dict[str, Any], results: dict[str, Any]) -> str:
    m = card["metrics"]
    socn = results["models"]["socn"]
    data = card["data"]
    lines = [
        f"# socn/{card['version']}: stacked-object shape classifier (SOCN)",
        "",
        "The stacked-objects paper's SOCN (Sec. 3.2): PointConvSSN (PointConv whose inverse density is adjusted by "
        "the object's visible volume V, Eq. 3-5) and TransformerSSN (Eq. 6-9), classifying one segmented object's "
        f"points into {', '.join(SHAPE_CLASSES)}. Serving: `service.pipeline.shape_classes.classify_objects` "
        "(numpy preprocessing, then this graph through onnxruntime, one call per request).",
        "",
        "## Data",
        "",
        f"`{data['command']}`: {data['samples']} segments from {data['scenes']} simulated scenes "
        "(PyBullet Baxter cell, D415 view from a drawn viewpoint, depth noise 0/1/2 mm), segmented by the service's "
        "own stages in-process (`client.sim.ground_truth.segment_observation`), each labelled with its majority "
        "body's class (box of any aspect ratio = cube; meshes and URDFs = other); segments with purity < 0.8 dropped "
        f"({data['dropped']}). Split by scene 4:1; the held-out objects (`client.sim.assets.HELD_OUT`) appear in "
        "test scenes only.",
        "",
        _table_row("split", *SHAPE_CLASSES),
        "|---|" + "---|" * len(SHAPE_CLASSES),
        *[_table_row(split, *(row[c] for c in SHAPE_CLASSES)) for split, row in data["per_split"].items()],
        "",
        "## Network and training",
        "",
        f"Config: `{json.dumps(card['network'])}`; {card['parameters']} parameters; ONNX {card['onnx_bytes']} bytes "
        f"(sha256 {card['onnx_sha256'][:16]}...). Preprocessing (model.json `preprocessing`): "
        f"`{json.dumps(card['preprocessing'])}`. Trained with `{card['trained']}`: {results['settings']}.",
        "",
        "## Held-out results (test split)",
        "",
        _table_row("model", "accuracy", *(f"recall {c}" for c in SHAPE_CLASSES), "parameters", "train s"),
        "|---|---|" + "---|" * len(SHAPE_CLASSES) + "---|---|",
    ]
    for name, r in results["models"].items():
        t = r["test"]
        lines.append(
            _table_row(
                f"{name} ({r['description']})",
                f"{t['accuracy']:.3f}",
                *(f"{t['recall'][c]:.3f}" for c in SHAPE_CLASSES),
                r["parameters"],
                f"{r['train_s']:.0f}",
            )
        )
    lines += [
        "",
        "SOCN's test accuracy by group: "
        + "; ".join(
            f"{g}: " + ", ".join(f"{v} {r['accuracy']:.3f} (n={r['n']})" for v, r in values.items())
            for g, values in m["test_breakdown"].items()
        )
        + ".",
        "",
    ]
    acc = {k: v["test"]["accuracy"] for k, v in results["models"].items()}
    count = socn["test"]["count"]
    se = float(np.sqrt(acc["socn"] * (1 - acc["socn"]) / count))
    notes = [
        "Reading it: one training seed; the binomial standard error of an accuracy near SOCN's on "
        f"{count} samples is {se:.3f}."
    ]
    if "socn_no_volume" in acc:
        notes.append(
            "The visible-volume term (socn vs socn_no_volume, same network otherwise) changes the test accuracy by "
            f"{acc['socn'] - acc['socn_no_volume']:+.3f}."
        )
    better = [k for k, a in acc.items() if k != "socn" and a > acc["socn"]]
    if better:
        notes.append(
            f"Higher than SOCN here: {', '.join(f'{k} ({acc[k]:.3f})' for k in better)}; "
            "this card ships SOCN, the paper's network."
        )
    lines += [" ".join(notes), ""]
    lines += [
        "The paper: SOCN 90.3 %, PointConv 87.1 % (real Azure Kinect data, 3 classes, 300 test samples).",
        "",
        f"SOCN confusion matrix ({count} test segments; rows = true, columns = predicted):",
        "",
        _table_row("true \\ predicted", *SHAPE_CLASSES),
        "|---|" + "---|" * len(SHAPE_CLASSES),
    ]
    for c, row in zip(SHAPE_CLASSES, socn["test"]["confusion"], strict=True):
        lines.append(_table_row(c, *row))
    latency = card["latency"]
    lines += [
        "",
        "## Parity and latency",
        "",
        f"torch vs onnxruntime, max abs difference of the probabilities over the {m['test_samples']} test samples "
        f"(batch {' and '.join(map(str, PARITY_BATCHES))}): {m['parity_max_abs_diff']:.2e} "
        f"(tolerance {PARITY_TOLERANCE}).",
        "",
        f"Latency ({latency['machine']}; median of {LATENCY_REPEATS}; `classify_objects` = the numpy preprocessing "
        "+ one onnxruntime call, 1 intra-op thread; test-split segments):",
        "",
        _table_row(
            "objects", "classify_objects, wall (ms)", "classify_objects, CPU (ms)", "onnxruntime run alone, wall (ms)"
        ),
        "|---|---|---|---|",
        *[
            _table_row(
                n,
                latency[n]["classify_objects_ms"],
                latency[n]["classify_objects_cpu_ms"],
                latency[n]["onnxruntime_ms"],
            )
            for n in ("1", "16")
        ],
        "",
        f"Made by `{card['exported']}`.",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m models.socn.export", description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", type=Path, default=Path("runs/socn"))
    parser.add_argument("--data", type=Path, default=Path("data/socn/full.npz"))
    parser.add_argument("--version", default="v1")
    parser.add_argument("--models-dir", type=Path, default=Path("models/socn"))
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    net = load_checkpoint(args.run / "socn" / "checkpoint.pt")
    out = args.models_dir / args.version
    card = base_card(args.version)
    model = export_graph(net, out, card)
    data = dict(np.load(args.data, allow_pickle=False))
    test = data["split"] == "test"
    worst = check_parity(
        WithSoftmax(net).eval(), model, {k: data[k][test] for k in INPUT_NAMES}, batch_sizes=PARITY_BATCHES
    )
    results = json.loads((args.run / "results.json").read_text())
    summary = json.loads((args.data.parent / "summary.json").read_text())
    settings = results["settings"]
    socn = results["models"]["socn"]["test"]
    onnx_path = out / "model.onnx"
    card |= {
        "metrics": {
            "held_out_accuracy": socn["accuracy"],
            "held_out_recall": socn["recall"],
            "test_samples": socn["count"],
            "confusion": socn["confusion"],
            "parity_max_abs_diff": worst,
            "test_breakdown": breakdown(net, data, test),
            "baselines": {k: v["test"]["accuracy"] for k, v in results["models"].items() if k != "socn"},
        },
        "network": {k: list(v) if isinstance(v, tuple) else v for k, v in vars(net.config).items()},
        "parameters": parameter_count(net),
        "data": {
            "command": summary["command"] + f" --scenes {summary['scenes']}",
            "samples": summary["samples"],
            "scenes": summary["scenes"],
            "per_split": summary["per_split"],
            "dropped": summary["dropped"],
        },
        "trained": f"python -m models.socn.train --data {args.data} --out {args.run} --epochs {settings['epochs']} "
        f"--batch {settings['batch']} --lr {settings['lr']} --seed {settings['seed']}",
        "exported": f"python -m models.socn.export --run {args.run} --data {args.data} --version {args.version}",
        "onnx_bytes": onnx_path.stat().st_size,
        "onnx_sha256": hashlib.sha256(onnx_path.read_bytes()).hexdigest(),
    }
    write_card(out, card)
    points, offsets = data["points"], data["offsets"]
    test_index = np.flatnonzero(test)
    clouds = [points[offsets[i] : offsets[i + 1]] for i in test_index[:16]]
    card["latency"] = {
        "1": latency_ms(model, clouds[:1]),
        "16": latency_ms(model, clouds[:16]),
        "machine": f"{platform.node()} {platform.machine()} cpus={os.cpu_count()}, "
        f"load average {os.getloadavg()[0]:.2f}",
    }
    write_card(out, card)
    (out / "MODEL_CARD.md").write_text(model_card_md(card, results))
    print(json.dumps({k: card[k] for k in ("metrics", "onnx_bytes", "latency")}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
