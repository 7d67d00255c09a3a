"""Export a trained shape classifier to ``models/socn/<version>/``: ONNX + model.json + MODEL_CARD.md.

    OMP_NUM_THREADS=1 nice -n 10 .venv/bin/python -m models.socn.export \\
        --run runs/socn_seed0 --run runs/socn_seed1 --run runs/socn_seed2 --data data/socn/full.npz --version v2

Each ``--run`` is one ``models.socn.train`` output, one training seed. The card gives
every model's test accuracy as mean ± sd over the seeds. ``--ship auto`` ships the
better of SOCN and its PointConv pool head (``pointconv``) by mean VALIDATION accuracy
(the training scenes held back; the test split picks nothing), from the seed whose
validation accuracy was highest.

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
from models.socn.network import SOCN, SOCNConfig, WithSoftmax, parameter_count, used_inputs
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


def input_shapes(params: ClassifierInputParams, config: SOCNConfig | None = None) -> dict[str, list[int]]:
    """The card's ``inputs``, in ``INPUT_NAMES`` order (the network's argument order): the
    ones a network of ``config`` (default ``SOCNConfig()``) reads (``used_inputs``)."""
    M, K = params.num_centroids, params.neighbors
    shapes = {
        "grouped_xyz": [-1, M, K, 3],
        "grouped_points": [-1, M, K, 3],
        "grouped_density": [-1, M, K, 1],
        "visible_volume": [-1, 1],
    }
    return {name: shapes[name] for name in used_inputs(config or SOCNConfig())}


def base_card(
    version: str, params: ClassifierInputParams | None = None, config: SOCNConfig | None = None
) -> dict[str, Any]:
    """What the server needs of ``model.json`` (``params``: the preprocessing, default
    ``ClassifierInputParams()``; ``config``: the network's, for the inputs it reads);
    ``main`` adds the metrics and provenance."""
    params = params or ClassifierInputParams()
    return {
        "name": "socn",
        "version": version,
        "task": "shape_classification",
        "inputs": input_shapes(params, config),
        "outputs": {"probabilities": [-1, len(SHAPE_CLASSES)]},
        "classes": list(SHAPE_CLASSES),
        "preprocessing": params.to_card(),
    }


def export_graph(net: SOCN, directory: Path, card: dict[str, Any]) -> OnnxModel:
    """``net`` with softmax appended (eval mode: no dropout in the graph) as
    ``directory/model.onnx`` + ``card``, loaded back by the server's loader."""
    dummy = tuple(torch.rand(2, *shape[1:]) for shape in card["inputs"].values())
    return export_and_load(WithSoftmax(net).eval(), dummy, directory, card)


def test_logits(net: SOCN, data: dict[str, np.ndarray], mask: np.ndarray) -> np.ndarray:
    """(S, classes) the network's logits for the ``mask`` samples, one forward pass that the
    card's breakdowns below all read."""
    net.eval()
    with torch.no_grad():
        return net(
            *[torch.from_numpy(np.ascontiguousarray(data[k][mask], dtype=np.float32)) for k in INPUT_NAMES]
        ).numpy()


def breakdown(
    logits: np.ndarray, data: dict[str, np.ndarray], mask: np.ndarray
) -> dict[str, dict[str, dict[str, float]]]:
    """The accuracy of ``logits`` (``test_logits`` of the ``mask`` samples) by scene recipe,
    depth noise and held-out object (``client.sim.assets.HELD_OUT``): {group: {value: accuracy, n}}."""
    right = logits.argmax(1) == data["labels"][mask]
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


# The paper's three classes (its real-data test set has no "other"). Our "other" is every
# mesh, box-like ones (YCB's duplo bricks) and round ones among them, so some of its
# segments are a shape class in all but name.
PAPER_CLASSES = ("cube", "cylinder", "pyramid")


def paper_classes_accuracy(confusion: list[list[int]]) -> float:
    """From a 4-class confusion matrix: the share of the segments of the paper's three
    classes that were given their class (an "other" answer counts as wrong)."""
    rows = [SHAPE_CLASSES.index(c) for c in PAPER_CLASSES]
    return float(sum(confusion[i][i] for i in rows) / max(sum(sum(confusion[i]) for i in rows), 1))


def three_way_accuracy(logits: np.ndarray, labels: np.ndarray) -> float:
    """The paper's setting: on the samples of its three classes (``logits`` and ``labels``
    row for row), the arg max over those three classes only."""
    columns = [SHAPE_CLASSES.index(c) for c in PAPER_CLASSES]
    mine = np.isin(labels, columns)
    predicted = np.asarray(columns)[logits[mine][:, columns].argmax(axis=1)]
    return float((predicted == labels[mine]).mean())


def other_taken_for_a_shape(
    logits: np.ndarray, labels: np.ndarray, objects: np.ndarray, top: int = 8
) -> dict[str, int]:
    """The ``top`` objects whose "other" samples (``logits``, ``labels`` and ``objects`` row
    for row) the network most often gave one of the paper's classes: {object name: samples}."""
    other = SHAPE_CLASSES.index("other")
    taken = (labels == other) & (logits.argmax(axis=1) != other)
    names, counts = np.unique(objects[taken], return_counts=True)
    order = np.argsort(-counts, kind="stable")[:top]
    return {str(names[i]): int(counts[i]) for i in order}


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


def seed_summary(results: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per model trained in every run: its test and validation accuracies by seed, and
    their mean and sample sd (0 for one seed)."""
    names = [n for n in results[0]["models"] if all(n in r["models"] for r in results)]
    summary = {}
    for name in names:
        test = [r["models"][name]["test"]["accuracy"] for r in results]
        paper = [paper_classes_accuracy(r["models"][name]["test"]["confusion"]) for r in results]
        val = [r["models"][name].get("val_accuracy", float("nan")) for r in results]
        summary[name] = {
            "description": results[0]["models"][name]["description"],
            "parameters": results[0]["models"][name]["parameters"],
            "seeds": [r["settings"]["seed"] for r in results],
            "test": test,
            "val": val,
            "test_mean": float(np.mean(test)),
            "test_sd": float(np.std(test, ddof=1)) if len(test) > 1 else 0.0,
            "val_mean": float(np.mean(val)),
            "paper_classes_test": paper,
            "paper_classes_test_mean": float(np.mean(paper)),
            "paper_classes_test_sd": float(np.std(paper, ddof=1)) if len(paper) > 1 else 0.0,
            "train_s_mean": float(np.mean([r["models"][name]["train_s"] for r in results])),
            "recall_mean": {
                c: float(np.mean([r["models"][name]["test"]["recall"][c] for r in results])) for c in SHAPE_CLASSES
            },
        }
    return summary


SHIPPABLE = ("socn", "pointconv")  # the paper's network, and its PointConv pool head


def choose(summary: dict[str, dict[str, Any]], ship: str) -> tuple[str, int]:
    """(model, index of the run) to ship: ``ship`` or, for ``auto``, the one of
    ``SHIPPABLE`` with the higher mean validation accuracy; the run whose validation
    accuracy for it was highest."""
    if ship == "auto":
        candidates = [n for n in SHIPPABLE if n in summary]
        if not candidates:
            raise SystemExit(f"--ship auto: the runs trained none of {SHIPPABLE}")
        ship = max(candidates, key=lambda n: summary[n]["val_mean"])
    if ship not in summary:
        raise SystemExit(f"--ship {ship}: not trained in every run (trained: {sorted(summary)})")
    return ship, int(np.argmax(summary[ship]["val"]))


def _table_row(*cells: object) -> str:
    return "| " + " | ".join(str(c) for c in cells) + " |"


def model_card_md(card: dict[str, Any]) -> str:
    m = card["metrics"]
    data = card["data"]
    seeds = m["seeds"]
    shipped = card["architecture"]
    lines = [
        f"# socn/{card['version']}: stacked-object shape classifier ({shipped})",
        "",
        "The stacked-objects paper's shape classifier (Sec. 3.2), classifying one segmented object's points into "
        f"{', '.join(SHAPE_CLASSES)}. SOCN is PointConvSSN (PointConv whose inverse density is adjusted by the "
        "object's visible volume V, Eq. 3-5) and TransformerSSN (Eq. 6-9); `pointconv` is PointConv with its own "
        f"max-pool classifier. This card ships **{shipped}** ({seeds[shipped]['description']}): of the two, the one "
        "with the higher mean validation accuracy over the training seeds. Serving: "
        "`service.pipeline.shape_classes.classify_objects` (numpy preprocessing, then this graph through "
        "onnxruntime, one call per request).",
        "",
        "## Data",
        "",
        f"`{data['command']}`: {data['samples']} segments from {data['scenes']} simulated scenes "
        "(PyBullet Baxter cell, D415 view from a drawn viewpoint, depth noise 0/1/2 mm), segmented by the service's "
        "own stages in-process (`client.sim.ground_truth.segment_observation`), each labelled with its majority "
        "body's class (box of any aspect ratio = cube; meshes and URDFs = other); segments with purity < 0.8 dropped "
        f"({data['dropped']}). Split by scene 4:1; the held-out objects (`client.sim.assets.HELD_OUT`) appear in "
        "test scenes only. Validation: 1/8 of the training scenes, held back from training.",
        "",
        _table_row("split", *SHAPE_CLASSES),
        "|---|" + "---|" * len(SHAPE_CLASSES),
        *[_table_row(split, *(row[c] for c in SHAPE_CLASSES)) for split, row in data["per_split"].items()],
        "",
        "## Network and training",
        "",
        f"Config: `{json.dumps(card['network'])}`; {card['parameters']} parameters; ONNX {card['onnx_bytes']} bytes "
        f"(sha256 {card['onnx_sha256'][:16]}...); graph inputs {list(card['inputs'])}. Preprocessing (model.json "
        f"`preprocessing`): `{json.dumps(card['preprocessing'])}`. Trained with "
        f"{'; '.join(f'`{t}`' for t in card['trained'])} "
        f"({card['training_settings']}); the shipped weights are seed {m['shipped_seed']}'s.",
        "",
        "## Held-out results (test split)",
        "",
        f"Mean ± sd over seeds {seeds[shipped]['seeds']}; validation accuracy picks, the test split only reports:",
        "",
        _table_row(
            "model",
            "test accuracy",
            "per seed",
            "cube / cylinder / pyramid segments right",
            "validation (mean)",
            *(f"recall {c}" for c in SHAPE_CLASSES),
            "parameters",
            "train s (mean)",
        ),
        "|---|---|---|---|---|" + "---|" * len(SHAPE_CLASSES) + "---|---|",
    ]
    for name, r in seeds.items():
        lines.append(
            _table_row(
                f"{name} ({r['description']})",
                f"{r['test_mean']:.3f} ± {r['test_sd']:.3f}",
                ", ".join(f"{a:.3f}" for a in r["test"]),
                f"{r['paper_classes_test_mean']:.3f} ± {r['paper_classes_test_sd']:.3f}",
                f"{r['val_mean']:.3f}",
                *(f"{r['recall_mean'][c]:.3f}" for c in SHAPE_CLASSES),
                r["parameters"],
                f"{r['train_s_mean']:.0f}",
            )
        )
    count = m["test_samples"]
    acc = m["held_out_accuracy"]
    notes = [
        f"The shipped weights: test accuracy {acc:.3f} on {count} segments (binomial standard error "
        f"{float(np.sqrt(acc * (1 - acc) / count)):.3f}); on the test segments of the paper's three classes, "
        f"{m['paper_classes_accuracy']:.3f} right among four classes and {m['three_way_accuracy']:.3f} with the "
        'arg max over those three only, the paper\'s setting. Our "other" class is every mesh, box-like and '
        'round ones among them; the objects whose "other" segments it most often gave a shape class: '
        + ", ".join(f"{name} {n}" for name, n in m["other_taken_for_a_shape"].items())
        + "."
    ]
    if "socn" in seeds and "socn_no_volume" in seeds:
        notes.append(
            "The visible-volume term (socn against socn_no_volume, the same network otherwise) changes the mean "
            f"test accuracy by {seeds['socn']['test_mean'] - seeds['socn_no_volume']['test_mean']:+.3f}."
        )
    lines += [
        "",
        " ".join(notes),
        "",
        "The paper: SOCN 90.3 %, PointConv 87.1 % (real Azure Kinect data, 3 classes, 300 test samples).",
        "",
        "The shipped weights' test accuracy by group: "
        + "; ".join(
            f"{g}: " + ", ".join(f"{v} {r['accuracy']:.3f} (n={r['n']})" for v, r in values.items())
            for g, values in m["test_breakdown"].items()
        )
        + ".",
        "",
        f"Their confusion matrix ({count} test segments; rows = true, columns = predicted):",
        "",
        _table_row("true \\ predicted", *SHAPE_CLASSES),
        "|---|" + "---|" * len(SHAPE_CLASSES),
    ]
    for c, row in zip(SHAPE_CLASSES, m["confusion"], strict=True):
        lines.append(_table_row(c, *row))
    latency = card["latency"]
    lines += [
        "",
        "## Parity and latency",
        "",
        f"torch vs onnxruntime, max abs difference of the probabilities over the {count} test samples "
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
    parser.add_argument(
        "--run", type=Path, action="append", help="a models.socn.train output (default runs/socn); once per seed"
    )
    parser.add_argument("--ship", choices=("auto", *SHIPPABLE), default="auto")
    parser.add_argument("--data", type=Path, default=Path("data/socn/full.npz"))
    parser.add_argument("--version", default="v1")
    parser.add_argument("--models-dir", type=Path, default=Path("models/socn"))
    args = parser.parse_args(argv)
    runs: list[Path] = args.run or [Path("runs/socn")]
    torch.set_num_threads(1)
    results = [json.loads((run / "results.json").read_text()) for run in runs]
    seeds = seed_summary(results)
    shipped, index = choose(seeds, args.ship)
    run = runs[index]
    net = load_checkpoint(run / shipped / "checkpoint.pt")
    out = args.models_dir / args.version
    card = base_card(args.version, config=net.config)
    model = export_graph(net, out, card)
    data = dict(np.load(args.data, allow_pickle=False))
    test = data["split"] == "test"
    worst = check_parity(
        WithSoftmax(net).eval(), model, {k: data[k][test] for k in INPUT_NAMES}, batch_sizes=PARITY_BATCHES
    )
    logits = test_logits(net, data, test)
    summary = json.loads((args.data.parent / "summary.json").read_text())
    settings = results[index]["settings"]
    chosen = results[index]["models"][shipped]["test"]
    onnx_path = out / "model.onnx"
    card |= {
        "architecture": shipped,
        "metrics": {
            "held_out_accuracy": chosen["accuracy"],
            "held_out_recall": chosen["recall"],
            "test_samples": chosen["count"],
            "confusion": chosen["confusion"],
            "parity_max_abs_diff": worst,
            "test_breakdown": breakdown(logits, data, test),
            "shipped_seed": settings["seed"],
            "paper_classes_accuracy": paper_classes_accuracy(chosen["confusion"]),
            "three_way_accuracy": three_way_accuracy(logits, data["labels"][test]),
            "other_taken_for_a_shape": other_taken_for_a_shape(logits, data["labels"][test], data["object"][test]),
            "seeds": seeds,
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
        "trained": [
            f"python -m models.socn.train --data {args.data} --out {r} --models {','.join(seeds)} "
            f"--epochs {res['settings']['epochs']} --batch {res['settings']['batch']} --lr {res['settings']['lr']} "
            f"--seed {res['settings']['seed']}"
            for r, res in zip(runs, results, strict=True)
        ],
        "training_settings": {k: settings[k] for k in ("train", "val", "test", "machine")},
        "exported": "python -m models.socn.export "
        + " ".join(f"--run {r}" for r in runs)
        + f" --ship {args.ship} --data {args.data} --version {args.version}",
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
    (out / "MODEL_CARD.md").write_text(model_card_md(card))
    print(json.dumps({k: card[k] for k in ("architecture", "metrics", "onnx_bytes", "latency")}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
