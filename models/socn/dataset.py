"""SOCN dataset: segmented, partially occluded object clouds from simulated scenes,
segmented by the SERVICE's own stages, labelled from the simulator.

    nice -n 10 .venv/bin/python -m models.socn.dataset --scenes 600 --out data/socn/full.npz

Per scene i (seeded: ``default_rng([seed, i])``; scene i is a test scene when
i % 5 == 4, so the split is by scene, 4:1):

1. one of three recipes (``RECIPES``, drawn with ``RECIPE_WEIGHTS`` = 0.45 / 0.4 / 0.15):
   ``stacked``: ``BaxterCell.reset_scene("stacked")``, 4-7 objects (base boxes;
   smaller boxes / cylinders / pyramids on top; a long box or cylinder leaning);
   ``procedural``: ``pile`` or ``packed`` of freshly drawn boxes, cylinders and
   pyramids of random sizes (``random_procedural``; cylinders and pyramids drawn more
   often than boxes, since every stacked scene is mostly boxes), plus the named
   procedural shapes; ``cluttered``: ``pile`` or ``packed`` of YCB meshes and
   pybullet random_urdfs (-> "other") with a few procedural shapes among them.
   Objects in ``client.sim.assets.HELD_OUT`` are only used in TEST scenes (train
   scenes draw from ``object_set("train")``), so no held-out object is trained on;
2. a D415 view from a drawn viewpoint around the cell's default one (elevation
   45-70 deg, azimuth -40..80 deg, 0.55-0.75 m) with depth noise 0, 1 or 2 mm;
3. the service's filter / plane / outlier / segmentation stages in-process
   (``client.sim.ground_truth.segment_observation``): the segments serving sees,
   partial and occluded ones included, in the table frame;
4. each segment's label = the shape class (``ground_truth.shape_class_of``) of its
   majority body (``ground_truth.match_scene``); segments with purity < MIN_PURITY
   (0.8: a merged stack would teach the network a made-up shape) or no object
   body are dropped and counted.

Scenes are written in shards of ``--shard-size`` under ``OUT_DIR/shards/`` (an
existing shard is skipped: the run resumes); then ``--out`` gets every sample:
``points`` (P, 3) float32 concatenated raw segment points (table frame, m) with
``offsets`` (S + 1,), ``labels`` (S,) int64 in ``SHAPE_CLASSES`` order, ``split``
(S,) train|test, ``scene``, ``recipe``, ``object`` (simulator name), ``purity``,
``completeness``, ``noise`` and the preprocessed network inputs
(``service.pipeline.shape_classes.prepare_classifier_input``, the serving code) stacked;
and ``summary.json`` / ``summary.md`` next to it (class balance per split,
counts per recipe, drops, wall time).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
from tqdm import tqdm

from client.sim import assets, ground_truth
from client.sim.assets import HELD_OUT, ObjectSpec
from client.sim.camera import D415Camera
from client.sim.simulation import BaxterCell, CellConfig
from service.pipeline.shape_classes import (
    INPUT_NAMES,
    SHAPE_CLASSES,
    ClassifierInputParams,
    prepare_classifier_input,
    stack_inputs,
)
from service.scenes import synthetic

RECIPES = ("stacked", "procedural", "cluttered")
RECIPE_WEIGHTS = (0.45, 0.4, 0.15)  # cluttered scenes give many "other" segments (meshes cut at concavities)
MIN_PURITY = 0.8
NOISE_LEVELS = (0.0, 0.001, 0.002)  # m, depth noise std
ARRANGEMENTS: tuple[Literal["pile", "packed"], ...] = ("pile", "packed")  # of the procedural and cluttered recipes
PROCEDURAL_KIND_WEIGHTS: dict[Literal["box", "cylinder", "pyramid"], float] = {
    "box": 0.2,
    "cylinder": 0.4,
    "pyramid": 0.4,
}


def random_procedural(rng: np.random.Generator, count: int, tag: str) -> list[ObjectSpec]:
    """``count`` boxes / cylinders / pyramids of random sizes (m), each graspable-sized."""
    kinds = list(PROCEDURAL_KIND_WEIGHTS)
    p = np.array(list(PROCEDURAL_KIND_WEIGHTS.values()))
    specs = []
    for k in range(count):
        kind = kinds[int(rng.choice(len(kinds), p=p / p.sum()))]
        color = (*rng.uniform(0.2, 0.9, 3), 1.0)
        if kind == "box":
            dims = tuple(float(d) for d in rng.uniform([0.025, 0.025, 0.02], [0.06, 0.09, 0.08]))
        elif kind == "cylinder":
            dims = (float(rng.uniform(0.012, 0.035)), float(rng.uniform(0.03, 0.11)))
        else:
            dims = (float(rng.uniform(0.03, 0.065)), float(rng.uniform(0.025, 0.075)))
        specs.append(ObjectSpec(f"procedural/random_{tag}_{k}_{kind}", kind, dims=dims, color=color))
    return specs


def _pools(split: str) -> tuple[list[ObjectSpec], list[ObjectSpec]]:
    specs = assets.object_set("all" if split == "test" else "train")
    clutter = [s for s in specs if s.kind in ("mesh", "urdf")]
    named = [s for s in specs if s.kind in ("box", "cylinder", "pyramid")]
    return clutter, named


def _set_viewpoint(cell: BaxterCell, rng: np.random.Generator, noise: float) -> None:
    c = cell.config
    eye = synthetic.default_eye(
        c.center, float(rng.uniform(0.55, 0.75)), float(rng.uniform(45.0, 70.0)), float(rng.uniform(-40.0, 80.0))
    )
    cell.camera = D415Camera(synthetic.camera_pose_looking_at(eye, c.center), noise_std=noise)


def scene_samples(cell: BaxterCell, index: int, seed: int) -> tuple[list[dict[str, Any]], dict[str, int]]:
    """Build, observe, segment and label scene ``index``; (samples, drop counts)."""
    rng = np.random.default_rng([seed, index])
    split = "test" if index % 5 == 4 else "train"
    recipe = RECIPES[int(rng.choice(len(RECIPES), p=RECIPE_WEIGHTS))]
    n_objects = int(rng.integers(4, 8))
    cell.config = replace(cell.config, objects_per_scene=n_objects)
    noise = float(rng.choice(NOISE_LEVELS))
    clutter, named = _pools(split)
    arrangement = ARRANGEMENTS[int(rng.integers(len(ARRANGEMENTS)))]
    if recipe == "stacked":
        cell.reset_scene("stacked", rng)
    elif recipe == "procedural":
        pool = random_procedural(rng, n_objects + 2, str(index)) + [named[int(rng.integers(len(named)))]]
        cell.reset_scene(arrangement, rng, pool)
    else:
        pool = list(clutter) + random_procedural(rng, 2, str(index))
        cell.reset_scene(arrangement, rng, pool)
    _set_viewpoint(cell, rng, noise)
    observation = cell.observe(rng)
    scene = ground_truth.segment_observation(observation, cell.config, seed=index)
    match = ground_truth.match_scene(observation, scene, cell.object_bodies())
    samples, drops = [], {"no_body": 0, "impure": 0}
    for seg, obj in zip(match.segments, scene.objects, strict=True):
        if seg.majority_body < 0:
            drops["no_body"] += 1
            continue
        if seg.purity < MIN_PURITY:
            drops["impure"] += 1
            continue
        spec = cell.spec_of(seg.majority_body)
        if spec is None:  # match_scene only names the cell's object bodies
            raise RuntimeError(f"scene {index}: body {seg.majority_body} is not one of the placed objects")
        samples.append(
            {
                "points": obj.points.astype(np.float32),
                "label": ground_truth.SHAPE_CLASSES.index(ground_truth.shape_class_of(spec)),
                "split": split,
                "scene": index,
                "recipe": recipe,
                "object": spec.name,
                "purity": seg.purity,
                "completeness": seg.completeness,
                "noise": noise,
            }
        )
    return samples, drops


_META = ("label", "split", "scene", "recipe", "object", "purity", "completeness", "noise")


def _write_shard(path: Path, samples: list[dict[str, Any]], drops: dict[str, int], scenes: int) -> None:
    counts = [len(s["points"]) for s in samples]
    # Any values: numpy's stubs would read a key of ``**arrays`` as savez's ``allow_pickle``.
    arrays: dict[str, Any] = {
        "points": np.concatenate([s["points"] for s in samples]) if samples else np.zeros((0, 3), np.float32),
        "offsets": np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        **{k: np.array([s[k] for s in samples]) for k in _META},
        "drops": np.array([drops["no_body"], drops["impure"], scenes]),
    }
    tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.replace(path)


def generate_shards(shard_dir: Path, scenes: int, shard_size: int, seed: int, quiet: bool = False) -> list[Path]:
    shard_dir.mkdir(parents=True, exist_ok=True)
    paths = [shard_dir / f"shard_{k:04d}.npz" for k in range((scenes + shard_size - 1) // shard_size)]
    todo = [k for k, p in enumerate(paths) if not p.exists()]
    with BaxterCell(CellConfig()) as cell:
        bar = tqdm(total=len(todo) * shard_size, desc="socn scenes", unit="scene", disable=quiet)
        for k in todo:
            samples, drops = [], {"no_body": 0, "impure": 0}
            indices = range(k * shard_size, min((k + 1) * shard_size, scenes))
            for i in indices:
                s, d = scene_samples(cell, i, seed)
                samples += s
                drops = {key: drops[key] + d[key] for key in drops}
                bar.update()
            _write_shard(paths[k], samples, drops, len(indices))
        bar.close()
    return paths


def _per_class(meta: dict[str, np.ndarray], key: str, value: str) -> dict[str, int]:
    """Samples of each class among those whose ``meta[key]`` is ``value``."""
    return {c: int(((meta[key] == value) & (meta["label"] == i)).sum()) for i, c in enumerate(SHAPE_CLASSES)}


def merge(paths: list[Path], out: Path, seed: int, wall_s: float) -> dict[str, Any]:
    shards = [dict(np.load(p, allow_pickle=False)) for p in paths]
    point_parts: list[np.ndarray] = []
    offset_list = [0]
    meta_parts: dict[str, list[np.ndarray]] = {k: [] for k in _META}
    drops = np.zeros(3, dtype=np.int64)
    for shard in shards:
        base = offset_list[-1]
        point_parts.append(shard["points"])
        offset_list += (shard["offsets"][1:] + base).tolist()
        for k in _META:
            meta_parts[k].append(shard[k])
        drops += shard["drops"]
    points = np.concatenate(point_parts)
    offsets = np.asarray(offset_list, dtype=np.int64)
    meta = {k: np.concatenate(v) for k, v in meta_parts.items()}
    params = ClassifierInputParams()
    start = time.perf_counter()
    inputs = stack_inputs(
        [prepare_classifier_input(points[a:b], params) for a, b in zip(offsets[:-1], offsets[1:], strict=True)]
    )
    prep_ms = (time.perf_counter() - start) * 1e3 / max(len(offsets) - 1, 1)
    out.parent.mkdir(parents=True, exist_ok=True)
    # Any values: numpy's stubs would read a key of ``**arrays`` as savez's ``allow_pickle``.
    arrays: dict[str, Any] = {
        "points": points,
        "offsets": offsets,
        "labels": meta["label"].astype(np.int64),
        **{k: v for k, v in meta.items() if k != "label"},
        **inputs,
    }
    np.savez_compressed(out, **arrays)

    held_out = np.isin(meta["object"], list(HELD_OUT))
    sizes = np.diff(offsets)
    summary: dict[str, Any] = {
        "command": "python -m models.socn.dataset",
        "seed": seed,
        "scenes": int(drops[2]),
        "samples": int(len(offsets) - 1),
        "classes": list(SHAPE_CLASSES),
        "min_purity": MIN_PURITY,
        "dropped": {"no_object_body": int(drops[0]), "purity_below_min": int(drops[1])},
        "per_split": {s: _per_class(meta, "split", s) for s in ("train", "test")},
        "per_recipe": {r: _per_class(meta, "recipe", r) for r in RECIPES},
        "held_out_objects_in_test": int(held_out.sum()),
        "held_out_objects_in_train": int((held_out & (meta["split"] == "train")).sum()),
        "points_per_segment": {"median": float(np.median(sizes)), "min": int(sizes.min()), "max": int(sizes.max())},
        "mean_purity": float(meta["purity"].mean()),
        "mean_completeness": float(meta["completeness"].mean()),
        "preprocessing": params.to_card(),
        "inputs": {k: list(inputs[k].shape[1:]) for k in INPUT_NAMES},
        "preprocess_ms_per_object": round(prep_ms, 3),
        "wall_s": round(wall_s, 1),
        "machine": f"{platform.node()} {platform.machine()} cpus={os.cpu_count()}",
    }
    (out.parent / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    lines = [
        f"# SOCN dataset: {summary['samples']} segments from {summary['scenes']} scenes",
        "",
        "| split | " + " | ".join(SHAPE_CLASSES) + " | total |",
        "|---|" + "---|" * (len(SHAPE_CLASSES) + 1),
    ]
    for split, row in summary["per_split"].items():
        lines.append(f"| {split} | " + " | ".join(str(row[c]) for c in SHAPE_CLASSES) + f" | {sum(row.values())} |")
    lines += ["", "| recipe | " + " | ".join(SHAPE_CLASSES) + " |", "|---|" + "---|" * len(SHAPE_CLASSES)]
    for recipe, row in summary["per_recipe"].items():
        lines.append(f"| {recipe} | " + " | ".join(str(row[c]) for c in SHAPE_CLASSES) + " |")
    lines += [
        "",
        f"Dropped: {summary['dropped']}; mean purity {summary['mean_purity']:.3f}, "
        f"mean completeness {summary['mean_completeness']:.3f}; held-out objects: "
        f"{summary['held_out_objects_in_test']} test segments, {summary['held_out_objects_in_train']} train.",
        f"Wall time {summary['wall_s']} s on {summary['machine']}.",
    ]
    (out.parent / "summary.md").write_text("\n".join(lines) + "\n")
    return summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m models.socn.dataset", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("data/socn/full.npz"))
    parser.add_argument("--scenes", type=int, default=600)
    parser.add_argument("--shard-size", type=int, default=25)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    paths = generate_shards(args.out.parent / "shards", args.scenes, args.shard_size, args.seed, args.quiet)
    summary = merge(paths, args.out, args.seed, time.perf_counter() - start)
    print(json.dumps({k: summary[k] for k in ("samples", "scenes", "per_split", "dropped", "wall_s")}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
