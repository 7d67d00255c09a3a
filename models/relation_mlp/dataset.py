"""Relation dataset: pair features from the SERVICE's segmentation of simulated scenes,
labels from PyBullet contacts.

    nice -n 10 .venv/bin/python -m models.relation_mlp.dataset \\
        --stacked 480 --pile 40 --packed 30 --out data/relation_mlp

Per scene (seeded: scene i of kind k uses ``default_rng([seed, k, i])``):

1. build it in ``client.sim.simulation.BaxterCell`` (DIRECT): ``stacked`` with 5-8
   objects (base boxes, smaller boxes / cylinders / pyramids on top, one long box
   or cylinder leaning on a base), ``pile`` and ``packed`` of the procedural shapes
   (more oblique contacts and side-by-side NR pairs); depth noise 0 or 1 mm (half
   the scenes each, drawn);
2. render the D415 view and run the service's own filter / plane / outlier /
   segmentation stages in-process (``client.sim.ground_truth.segment_observation``),
   so training sees the segments serving will see, merged and partial ones
   included;
3. match segments to bodies (``ground_truth.match_scene``): a segment stands for
   its majority body when its purity is at least ``MIN_PURITY`` (0.8); a body
   covered by several such segments keeps the one with the best IoU;
4. label every pair of matched bodies with ``client.sim.relations_truth``
   (contact normals, forces, tilt; thresholds there) and compute the pair's
   ``service.pipeline.relations.pair_features`` on the two segments; keep the pairs whose
   top-view rectangles are within ``service.pipeline.relations.GATE_DISTANCE`` (the
   pairs serving asks the network about). One order (i < j) per pair is stored;
   training adds the swapped order (``train.py``);
5. the same for the *oracle* segmentation of the same view: the service's points
   (after its filters) grouped by the body of their nearest camera point, normals
   estimated as the pipeline does. The service merges many stacked pairs (a small
   box on a base box often ends up as one segment), which leaves few related pairs
   with both sides matched; the oracle pairs add them (source ``oracle``). The
   test accuracy is reported on both sources (``train.py``).

Scenes are written one ``.npz`` each under ``OUT/scenes/`` (an existing one is
skipped: the run resumes), then ``OUT/dataset.npz`` (``features`` (M, 10) float32,
``labels`` (M,) int64 in ``RELATION_CLASSES`` order, ``scene`` (M,) int64,
``kind`` (M,) str, ``source`` (M,) service | oracle) and ``OUT/summary.json`` (counts per class and scene kind,
segmentation match rates, top-normal error against the simulator, wall time).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from client.sim import assets
from client.sim.ground_truth import match_scene, nearest_body, segment_observation
from client.sim.relations_truth import scene_relations
from client.sim.simulation import BaxterCell, CellConfig
from service.core.params import PlanOptions
from service.core.transform import Transform
from service.pipeline.normals import estimate_normals
from service.pipeline.objects import ObjectCloud
from service.pipeline.relations import GATE_DISTANCE, RELATION_CLASSES, features_of, pair_features, rectangle_distance

SceneKind = Literal["stacked", "pile", "packed"]
SCENE_KINDS: tuple[SceneKind, ...] = ("stacked", "pile", "packed")
MIN_PURITY = 0.8


def _true_top_normal(p: Any, body: int, T_table_world: Transform) -> np.ndarray:
    """The simulated body's axis closest to the vertical, turned up, in the table frame
    (``p``: the cell's pybullet client)."""
    _, quat = p.getBasePositionAndOrientation(body)
    R = T_table_world.rotation.as_matrix() @ Rotation.from_quat(quat).as_matrix()
    n = R[:, int(np.argmax(np.abs(R[2])))]
    return n * (1.0 if n[2] >= 0 else -1.0)


def scene_samples(cell: BaxterCell, kind: SceneKind, index: int, seed: int) -> dict[str, np.ndarray]:
    """Build, observe, segment, match and label one scene; arrays for its ``.npz``."""
    rng = np.random.default_rng([seed, SCENE_KINDS.index(kind), index])
    n_objects = int(rng.integers(5, 9))
    cell.config = replace(cell.config, objects_per_scene=n_objects)
    cell.camera.noise_std = float(rng.choice([0.0, 0.001]))
    cell.reset_scene(kind, rng, assets.PROCEDURAL)
    observation = cell.observe(rng)
    lower, upper = cell.config.workspace
    keep = np.all((observation.points >= lower) & (observation.points <= upper), axis=1)
    observation = replace(
        observation, points=observation.points[keep], body_ids=observation.body_ids[keep]
    )  # matching is on the cropped view
    scene = segment_observation(observation, cell.config, seed=int(rng.integers(2**31 - 1)))
    bodies = cell.object_bodies()
    match = match_scene(observation, scene, bodies)
    cell.p.performCollisionDetection()
    truth = scene_relations(cell.p, bodies, [cell.spec_of(b) for b in bodies])

    best: dict[int, tuple[float, int]] = {}  # body -> (IoU, segment)
    for s in match.segments:
        if s.majority_body >= 0 and s.purity >= MIN_PURITY and s.iou > best.get(s.majority_body, (-1.0, -1))[0]:
            best[s.majority_body] = (s.iou, s.segment)
    features = features_of(scene.objects)
    matched = sorted((segment, body) for body, (_, segment) in best.items())
    T_table_world = scene.T_table_cloud
    boxes_and_cylinders = {
        b for b in bodies if (spec := cell.spec_of(b)) is not None and spec.kind in ("box", "cylinder")
    }
    normal_error = [
        float(np.degrees(np.arccos(np.clip(features[s].normal @ _true_top_normal(cell.p, b, T_table_world), -1, 1))))
        for s, b in matched
        if b in boxes_and_cylinders
    ]
    rows, labels, all_labels = [], [], []
    for x, (si, bi) in enumerate(matched):
        for sj, bj in matched[x + 1 :]:
            label = RELATION_CLASSES.index(truth[(bi, bj)])
            all_labels.append(label)
            if rectangle_distance(features[si], features[sj]) <= GATE_DISTANCE:
                rows.append(pair_features(features[si], features[sj]))
                labels.append(label)
    # Related pairs among ALL bodies (matched or not): how many the segmentation lets us see.
    related = sum(1 for (a, b), k in truth.items() if a < b and k != "NR")
    # The same scene segmented by the simulator's truth: the service's points, each
    # given the body of its nearest camera point, normals as the pipeline estimates them.
    oracle_rows, oracle_labels = [], []
    T_world_table = T_table_world.inverse()
    point_body = nearest_body(T_world_table.apply(scene.object_points), observation.points, observation.body_ids)
    normals = estimate_normals(scene.object_points, PlanOptions().segment.normal_radius, scene.camera_table)
    clouds = [
        ObjectCloud(id=b, points=scene.object_points[point_body == b], normals=normals[point_body == b])
        for b in bodies
        if (point_body == b).sum() > PlanOptions().segment.min_points
    ]
    oracle = features_of(clouds)
    for x, fa in enumerate(oracle):
        for fb in oracle[x + 1 :]:
            if rectangle_distance(fa, fb) <= GATE_DISTANCE:
                oracle_rows.append(pair_features(fa, fb))
                oracle_labels.append(RELATION_CLASSES.index(truth[(fa.id, fb.id)]))
    return {
        "features": np.asarray(rows, dtype=np.float32).reshape(-1, 10),
        "labels": np.asarray(labels, dtype=np.int64),
        "oracle_features": np.asarray(oracle_rows, dtype=np.float32).reshape(-1, 10),
        "oracle_labels": np.asarray(oracle_labels, dtype=np.int64),
        "all_pair_labels": np.asarray(all_labels, dtype=np.int64),  # matched pairs before the gate
        "normal_error_deg": np.asarray(normal_error, dtype=np.float64),
        "stats": np.array(
            [len(bodies), len(scene.objects), len(matched), match.merged, match.split, related], dtype=np.int64
        ),
    }


def build(args: argparse.Namespace) -> dict[str, Any]:
    out = Path(args.out)
    (out / "scenes").mkdir(parents=True, exist_ok=True)
    jobs = [
        (kind, i)
        for kind, n in (("stacked", args.stacked), ("pile", args.pile), ("packed", args.packed))
        for i in range(n)
    ]
    start = time.perf_counter()
    made = 0
    with BaxterCell(CellConfig(), ()) as cell:
        for kind, i in tqdm(jobs, desc="relation scenes", unit="scene", disable=args.quiet):
            path = out / "scenes" / f"{kind}_{i:05d}.npz"
            if path.exists():
                continue
            # Any values: numpy's stubs would read a key of ``**arrays`` as savez's ``allow_pickle``.
            arrays: dict[str, Any] = scene_samples(cell, kind, i, args.seed)
            tmp = path.with_name(path.stem + ".tmp.npz")
            np.savez(tmp, **arrays)
            tmp.replace(path)  # a scene file is complete or absent
            made += 1
    features, labels, scene_ids, kinds, sources, errors, stats, all_labels = [], [], [], [], [], [], [], []
    for n_scene, (kind, i) in enumerate(jobs):
        with np.load(out / "scenes" / f"{kind}_{i:05d}.npz") as z:
            for source, key in (("service", ""), ("oracle", "oracle_")):
                features.append(z[key + "features"])
                labels.append(z[key + "labels"])
                scene_ids.append(np.full(len(z[key + "labels"]), n_scene, dtype=np.int64))
                kinds += [kind] * len(z[key + "labels"])
                sources += [source] * len(z[key + "labels"])
            errors.append(z["normal_error_deg"])
            stats.append(z["stats"])
            all_labels.append(z["all_pair_labels"])
    X, y, scenes = np.concatenate(features), np.concatenate(labels), np.concatenate(scene_ids)
    np.savez(
        out / "dataset.npz",
        features=X,
        labels=y,
        scene=scenes,
        kind=np.asarray(kinds),
        source=np.asarray(sources),
        scene_names=np.asarray([f"{k}_{i:05d}" for k, i in jobs]),
    )
    stats_a = np.asarray(stats)
    errors_a = np.concatenate(errors) if errors else np.zeros(0)
    summary = {
        "command": args.command,
        "scenes": {kind: sum(1 for k, _ in jobs if k == kind) for kind in SCENE_KINDS},
        "seed": args.seed,
        "pairs": int(len(y)),
        "pairs_per_class": {c: int((y == k).sum()) for k, c in enumerate(RELATION_CLASSES)},
        "pairs_per_class_by_kind_and_source": {
            f"{kind}/{source}": {
                c: int(((y == k) & (np.asarray(kinds) == kind) & (np.asarray(sources) == source)).sum())
                for k, c in enumerate(RELATION_CLASSES)
            }
            for kind in SCENE_KINDS
            for source in ("service", "oracle")
        },
        "matched_pairs_before_gate_per_class": {
            c: int((np.concatenate(all_labels) == k).sum()) for k, c in enumerate(RELATION_CLASSES)
        },
        "bodies": int(stats_a[:, 0].sum()),
        "segments": int(stats_a[:, 1].sum()),
        "matched_bodies": int(stats_a[:, 2].sum()),
        "merged_segments": int(stats_a[:, 3].sum()),
        "split_bodies": int(stats_a[:, 4].sum()),
        "related_pairs_in_scenes": int(stats_a[:, 5].sum()),
        "top_normal_error_deg": {
            "boxes_and_cylinders": int(len(errors_a)),
            "median": float(np.median(errors_a)) if len(errors_a) else None,
            "p90": float(np.percentile(errors_a, 90)) if len(errors_a) else None,
        },
        "scenes_made_this_run": made,
        "wall_s_this_run": time.perf_counter() - start,
        "machine": f"{os.uname().nodename} cpus={os.cpu_count()}",
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--stacked", type=int, default=480, help="stacked scenes")
    parser.add_argument("--pile", type=int, default=40, help="pile scenes (procedural shapes)")
    parser.add_argument("--packed", type=int, default=30, help="packed scenes (procedural shapes)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("data/relation_mlp"))
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    args.command = "python -m models.relation_mlp.dataset " + " ".join(argv if argv is not None else sys.argv[1:])
    summary = build(args)
    print(
        json.dumps(
            {
                k: summary[k]
                for k in (
                    "pairs",
                    "pairs_per_class",
                    "matched_bodies",
                    "bodies",
                    "top_normal_error_deg",
                    "wall_s_this_run",
                )
            },
            indent=2,
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
