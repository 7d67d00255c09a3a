"""Export a trained SOCN to ``models/socn/<version>/``: ONNX + model.json + MODEL_CARD.md.

    OMP_NUM_THREADS=1 nice -n 10 .venv/bin/python -m models.socn.export --run runs/socn --data data/socn/full.npz --version v1

The graph (``torch.onnx.export(..., dynamo=False)``, opset 17, one file) takes the
four tensors of ``service.pipeline.shape_classes.prepare_classifier_input`` with a dynamic
batch axis and returns softmax ``probabilities`` (B, 4). The export checks, on
every test-split sample, that onnxruntime and torch agree to ``PARITY_TOLERANCE``
(max abs difference of the probabilities) and fails otherwise; it measures the
serving latency (``classify_objects`` through ``service.runtime.onnx_model.OnnxModel``:
preprocessing + one onnxruntime call, 1 thread) for 1 and 16 objects.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import onnxruntime
import torch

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

PARITY_TOLERANCE = 1e-4
OPSET = 17


def load_checkpoint(path: Path) -> SOCN:
    checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    config = {k: tuple(v) if isinstance(v, list) else v for k, v in checkpoint["config"].items()}
    net = SOCN(SOCNConfig(**config))
    net.load_state_dict(checkpoint["state_dict"])
    return net.eval()


def input_shapes(params: ClassifierInputParams) -> dict[str, list[int]]:
    M, K = params.num_centroids, params.neighbors
    return {
        "grouped_xyz": [-1, M, K, 3],
        "grouped_points": [-1, M, K, 3],
        "grouped_density": [-1, M, K, 1],
        "visible_volume": [-1, 1],
    }


def export_onnx(net: SOCN, path: Path, params: ClassifierInputParams = ClassifierInputParams()) -> Path:
    """Write ``net`` (softmax appended) as one ONNX file with a dynamic batch axis.
    The wrapper is put in eval mode (no dropout in the graph) and stays so."""
    path.parent.mkdir(parents=True, exist_ok=True)
    shapes = input_shapes(params)
    dummy = tuple(torch.rand(2, *s[1:]) for s in shapes.values())
    torch.onnx.export(
        WithSoftmax(net).eval(), dummy, str(path), dynamo=False, opset_version=OPSET,
        input_names=list(INPUT_NAMES), output_names=["probabilities"],
        dynamic_axes={**{name: {0: "batch"} for name in INPUT_NAMES}, "probabilities": {0: "batch"}},
    )  # fmt: skip
    return path


def parity(net: SOCN, onnx_path: Path, inputs: dict[str, np.ndarray], batch: int = 128) -> float:
    """Max abs difference of the probabilities, torch vs onnxruntime, over ``inputs``."""

    session = onnxruntime.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    net.eval()  # (the exporter puts a module back into the mode it found it in)
    worst = 0.0
    n = len(inputs[INPUT_NAMES[0]])
    with torch.no_grad():
        for i in range(0, n, batch):
            feed = {k: np.ascontiguousarray(inputs[k][i : i + batch], dtype=np.float32) for k in INPUT_NAMES}
            ours = torch.softmax(net(*[torch.from_numpy(feed[k]) for k in INPUT_NAMES]), dim=-1).numpy()
            theirs = session.run(["probabilities"], feed)[0]
            worst = max(worst, float(np.abs(ours - theirs).max()))
    return worst


def breakdown(net: SOCN, data: dict[str, np.ndarray], mask: np.ndarray) -> dict[str, dict[str, float]]:
    """SOCN's accuracy on the ``mask`` samples by scene recipe, depth noise and
    held-out object (``client.sim.assets.HELD_OUT``): {group: {value: accuracy, n}}."""
    from client.sim.assets import HELD_OUT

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


def write_card(directory: Path, card: dict) -> None:
    (directory / "model.json").write_text(json.dumps(card, indent=2) + "\n")


def latency_ms(model_dir: Path, clouds: list[np.ndarray], repeats: int = 30) -> dict[str, float]:
    """Median ms of ``classify_objects`` (preprocessing + one run) and of the run alone:
    wall time, and this process's CPU time for ``classify_objects`` (on the shared VM
    the wall time includes waiting for a core; onnxruntime with one intra-op thread
    runs in the calling thread, so its work is in the CPU time)."""

    model = OnnxModel(model_dir, threads=1)
    objects = [
        ObjectCloud(id=i, points=c.astype(np.float64), normals=np.zeros_like(c, dtype=np.float64))
        for i, c in enumerate(clouds)
    ]
    params = ClassifierInputParams.from_card(model.preprocessing)
    batch = stack_inputs([prepare_classifier_input(o.points, params) for o in objects])
    classify_objects(objects, model)
    total, cpu, run = [], [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        classify_objects(objects, model)
        total.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
        t = time.perf_counter()
        model.run(batch)
        run.append(time.perf_counter() - t)
    return {
        "classify_objects_ms": round(float(np.median(total)) * 1e3, 2), "classify_objects_cpu_ms": round(float(np.median(cpu)) * 1e3, 2),
        "onnxruntime_ms": round(float(np.median(run)) * 1e3, 2),
    }  # fmt: skip


def model_card_md(card: dict, results: dict) -> str:
    m = card["metrics"]
    socn = results["models"]["socn"]
    lines = [
        f"# socn/{card['version']}: stacked-object shape classifier (SOCN)", "",
        "The stacked-objects paper's SOCN (Sec. 3.2): PointConvSSN (PointConv whose inverse density is adjusted by the "
        "object's visible volume V, Eq. 3-5) and TransformerSSN (Eq. 6-9), classifying one segmented object's points "
        f"into {', '.join(SHAPE_CLASSES)}. Serving: `service.pipeline.shape_classes.classify_objects` (numpy preprocessing, "
        "then this graph through onnxruntime, one call per request).", "",
        "## Data", "",
        f"`{card['data']['command']}`: {card['data']['samples']} segments from {card['data']['scenes']} simulated scenes "
        "(PyBullet Baxter cell, D415 view from a drawn viewpoint, depth noise 0/1/2 mm), segmented by the service's own "
        "stages in-process (`client.sim.ground_truth.segment_observation`), each labelled with its majority body's class "
        "(box of any aspect ratio = cube; meshes and URDFs = other); segments with purity < 0.8 dropped "
        f"({card['data']['dropped']}). Split by scene 4:1; the held-out objects (`client.sim.assets.HELD_OUT`) appear in "
        "test scenes only.", "",
        "| split | " + " | ".join(SHAPE_CLASSES) + " |", "|---|" + "---|" * len(SHAPE_CLASSES),
        *[f"| {s} | " + " | ".join(str(row[c]) for c in SHAPE_CLASSES) + " |" for s, row in card["data"]["per_split"].items()], "",
        "## Network and training", "",
        f"Config: `{json.dumps(card['network'])}`; {card['parameters']} parameters; ONNX {card['onnx_bytes']} bytes "
        f"(sha256 {card['onnx_sha256'][:16]}...). Preprocessing (model.json `preprocessing`): `{json.dumps(card['preprocessing'])}`. "
        f"Trained with `{card['trained']}`: {results['settings']}.", "",
        "## Held-out results (test split)", "",
        "| model | accuracy | " + " | ".join(f"recall {c}" for c in SHAPE_CLASSES) + " | parameters | train s |",
        "|---|---|" + "---|" * len(SHAPE_CLASSES) + "---|---|",
    ]  # fmt: skip
    for name, r in results["models"].items():
        t = r["test"]
        lines.append(
            f"| {name} ({r['description']}) | {t['accuracy']:.3f} | "
            + " | ".join(f"{t['recall'][c]:.3f}" for c in SHAPE_CLASSES)
            + f" | {r['parameters']} | {r['train_s']:.0f} |"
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
    models = results["models"]
    acc = {k: v["test"]["accuracy"] for k, v in models.items()}
    se = float(np.sqrt(acc["socn"] * (1 - acc["socn"]) / socn["test"]["count"]))
    notes = [
        f"Reading it: one training seed; the binomial standard error of an accuracy near SOCN's on {socn['test']['count']} samples is {se:.3f}."
    ]
    if "socn_no_volume" in acc:
        notes.append(
            f"The visible-volume term (socn vs socn_no_volume, same network otherwise) changes the test accuracy by {acc['socn'] - acc['socn_no_volume']:+.3f}."
        )
    better = [k for k, a in acc.items() if k != "socn" and a > acc["socn"]]
    if better:
        notes.append(
            f"Higher than SOCN here: {', '.join(f'{k} ({acc[k]:.3f})' for k in better)}; this card ships SOCN, the paper's network, as the task asks."
        )
    lines += [" ".join(notes), ""]
    lines += ["The paper: SOCN 90.3 %, PointConv 87.1 % (real Azure Kinect data, 3 classes, 300 test samples).", "",
              f"SOCN confusion matrix ({socn['test']['count']} test segments; rows = true, columns = predicted):", "",
              "| true \\ predicted | " + " | ".join(SHAPE_CLASSES) + " |", "|---|" + "---|" * len(SHAPE_CLASSES)]  # fmt: skip
    for c, row in zip(SHAPE_CLASSES, socn["test"]["confusion"]):
        lines.append(f"| {c} | " + " | ".join(str(v) for v in row) + " |")
    lines += [
        "", "## Parity and latency", "",
        f"torch vs onnxruntime, max abs difference of the probabilities over the {m['test_samples']} test samples: "
        f"{m['parity_max_abs_diff']:.2e} (tolerance {PARITY_TOLERANCE}).", "",
        f"Latency ({card['latency']['machine']}; median of 30; `classify_objects` = the numpy preprocessing + one onnxruntime call, "
        "1 intra-op thread; test-split segments):", "",
        "| objects | classify_objects, wall (ms) | classify_objects, CPU (ms) | onnxruntime run alone, wall (ms) |", "|---|---|---|---|",
        *[f"| {n} | {card['latency'][n]['classify_objects_ms']} | {card['latency'][n]['classify_objects_cpu_ms']} | {card['latency'][n]['onnxruntime_ms']} |" for n in ("1", "16")], "",
        f"Made by `{card['exported']}`.",
    ]  # fmt: skip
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
    params = ClassifierInputParams()
    out = args.models_dir / args.version
    onnx_path = export_onnx(net, out / "model.onnx", params)
    data = dict(np.load(args.data, allow_pickle=False))
    test = data["split"] == "test"
    worst = parity(net, onnx_path, {k: data[k][test] for k in INPUT_NAMES})
    if worst > PARITY_TOLERANCE:
        raise SystemExit(f"parity: torch and onnxruntime differ by {worst:.3g} > {PARITY_TOLERANCE}")
    results = json.loads((args.run / "results.json").read_text())
    summary = json.loads((args.data.parent / "summary.json").read_text())
    socn = results["models"]["socn"]["test"]
    card = {
        "name": "socn", "version": args.version, "task": "shape_classification",
        "inputs": input_shapes(params), "outputs": {"probabilities": [-1, len(SHAPE_CLASSES)]},
        "classes": list(SHAPE_CLASSES), "preprocessing": params.to_card(),
        "metrics": {
            "held_out_accuracy": socn["accuracy"], "held_out_recall": socn["recall"], "test_samples": socn["count"],
            "confusion": socn["confusion"], "parity_max_abs_diff": worst, "test_breakdown": breakdown(net, data, test),
            "baselines": {k: v["test"]["accuracy"] for k, v in results["models"].items() if k != "socn"},
        },
        "network": {k: list(v) if isinstance(v, tuple) else v for k, v in vars(net.config).items()},
        "parameters": parameter_count(net),
        "data": {"command": summary["command"] + f" --scenes {summary['scenes']}", "samples": summary["samples"], "scenes": summary["scenes"], "per_split": summary["per_split"], "dropped": summary["dropped"]},
        "trained": f"python -m models.socn.train --data {args.data} --out {args.run} --epochs {results['settings']['epochs']} --batch {results['settings']['batch']} --lr {results['settings']['lr']} --seed {results['settings']['seed']}",
        "exported": f"python -m models.socn.export --run {args.run} --data {args.data} --version {args.version}",
        "onnx_bytes": onnx_path.stat().st_size, "onnx_sha256": hashlib.sha256(onnx_path.read_bytes()).hexdigest(),
    }  # fmt: skip
    write_card(out, card)
    points, offsets = data["points"], data["offsets"]
    test_index = np.flatnonzero(test)
    clouds = [points[offsets[i] : offsets[i + 1]] for i in test_index[:16]]
    card["latency"] = {
        "1": latency_ms(out, clouds[:1]),
        "16": latency_ms(out, clouds[:16]),
        "machine": f"{platform.node()} {platform.machine()} cpus={os.cpu_count()}, shared",
    }
    write_card(out, card)
    (out / "MODEL_CARD.md").write_text(model_card_md(card, results))
    print(json.dumps({k: card[k] for k in ("metrics", "onnx_bytes", "latency")}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
