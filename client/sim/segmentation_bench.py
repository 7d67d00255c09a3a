"""``graspd bench segmentation``: the service's segmentation against the simulator's truth.

    nice -n 10 .venv/bin/python -m client.sim.segmentation_bench --scenes 30 --out bench-out/segmentation

Scene i (``default_rng([seed, i])``) is a ``stacked`` scene of the Baxter cell
(base boxes, smaller boxes / cylinders / pyramids on them, one long box or
cylinder leaning on a base) with 5-8 objects (drawn; ``--objects`` fixes it).
One D415 view each; the service's own filter / plane / outlier / segmentation
stages run in-process (``client.sim.ground_truth.segment_observation``) once per
method (``convexity``, the default, by geometry alone and with the view's colours,
and ``dbscan``) on the SAME view, and the segments are matched to PyBullet's per-pixel body labels
(``ground_truth.match_scene``; reference points: what the segmenter saw, see
there).

Reported per method: per-object IoU of each visible body's best segment (mean,
median, p10; 0 for a body no segment holds), the same by role (base, on top,
leaning), merged segments (holding >= 20 % of two or more bodies) and split
bodies (>= 20 % in each of two or more segments) per scene, objects found
(best IoU >= 0.5) vs present (placed and still on the table) vs seen (with
points in the view), segments per scene, segmentation time (median ms, the four
stages). Writes ``OUT/segmentation.json`` and ``OUT/segmentation.md``.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
from tqdm import tqdm

from client.bench.common import write_report
from client.sim.ground_truth import match_scene, segment_observation
from client.sim.simulation import BaxterCell, CellConfig
from service.core.params import PlanOptions

# name -> (segment.method, with the colour cue): convexity by geometry alone, the same with
# the view's colours (every stacked-scene object has a colour of its own), and DBSCAN.
METHODS: dict[str, tuple[Literal["convexity", "dbscan"], bool]] = {
    "convexity": ("convexity", False),
    "convexity+colour": ("convexity", True),
    "dbscan": ("dbscan", False),
}
FOUND_IOU = 0.5
COLUMNS = (
    "method",
    "objects present / seen / found",
    "segments",
    "IoU mean / median / p10",
    "IoU base / top / leaning (mean)",
    "merged per scene (total)",
    "split per scene (total)",
    "scenes clean",
    "ms median",
)


def role_of(name: str) -> str:
    """base / top / lean from the stacked scene's procedural names."""
    if "lean" in name:
        return "lean"
    if "stack_base" in name:
        return "base"
    return "top"


def _iou_stats(values: list[float]) -> dict[str, float | int]:
    if not values:
        return {"n": 0, "mean": float("nan"), "median": float("nan"), "p10": float("nan")}
    a = np.asarray(values, dtype=float)
    return {
        "n": int(len(a)),
        "mean": float(a.mean()),
        "median": float(np.median(a)),
        "p10": float(np.percentile(a, 10)),
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    per_scene: list[dict[str, Any]] = []
    config = CellConfig(depth_noise_std=args.depth_noise, color_noise_std=args.color_noise)
    with BaxterCell(config, ()) as cell:
        for i in tqdm(range(args.scenes), desc="segmentation", unit="scene", disable=args.quiet):
            rng = np.random.default_rng([args.seed, i])
            n = args.objects if args.objects else int(rng.integers(5, 9))
            cell.config = replace(cell.config, objects_per_scene=n)
            cell.reset_scene("stacked", rng, ())
            observation = cell.observe(rng)
            lower, upper = cell.config.workspace
            keep = np.all((observation.points >= lower) & (observation.points <= upper), axis=1)
            observation = replace(
                observation,
                points=observation.points[keep],
                body_ids=observation.body_ids[keep],
                rgb=observation.rgb[keep] if observation.rgb is not None else None,
            )
            bodies = cell.object_bodies()
            names = {b: spec.name for b in bodies if (spec := cell.spec_of(b)) is not None}
            row: dict[str, Any] = {"scene": i, "placed": n, "present": len(bodies), "methods": {}}
            for method, (segment_method, use_color) in METHODS.items():
                segment = replace(PlanOptions().segment, method=segment_method, color_distance=args.color_distance)
                options = replace(PlanOptions(), segment=segment)
                t = time.perf_counter()
                scene = segment_observation(
                    observation, cell.config, seed=args.seed, options=options, use_color=use_color
                )
                ms = (time.perf_counter() - t) * 1e3
                match = match_scene(observation, scene, bodies)
                row["methods"][method] = {
                    "segments": len(scene.objects),
                    "seen": len(match.bodies),
                    "unseen": len(match.unseen_bodies),
                    "found": sum(b.iou >= FOUND_IOU for b in match.bodies),
                    "merged": match.merged,
                    "split": match.split,
                    "ms": ms,
                    "bodies": [
                        {
                            "body": b.body,
                            "name": names[b.body],
                            "role": role_of(names[b.body]),
                            "iou": b.iou,
                            "points": b.points,
                        }
                        for b in match.bodies
                    ],
                }
            per_scene.append(row)
    summary: dict[str, Any] = {}
    for method in METHODS:
        rows = [r["methods"][method] for r in per_scene]
        ious = [b["iou"] for r in rows for b in r["bodies"]]
        summary[method] = {
            "scenes": len(rows),
            "present": sum(r["present"] for r in per_scene),
            "seen": sum(r["seen"] for r in rows),
            "found": sum(r["found"] for r in rows),
            "segments": sum(r["segments"] for r in rows),
            "iou": _iou_stats(ious),
            "iou_by_role": {
                role: _iou_stats([b["iou"] for r in rows for b in r["bodies"] if b["role"] == role])
                for role in ("base", "top", "lean")
            },
            "merged_total": sum(r["merged"] for r in rows),
            "merged_per_scene": float(np.mean([r["merged"] for r in rows])),
            "split_total": sum(r["split"] for r in rows),
            "split_per_scene": float(np.mean([r["split"] for r in rows])),
            "scenes_without_merge_or_split": sum(r["merged"] == 0 and r["split"] == 0 for r in rows),
            "ms_median": float(np.median([r["ms"] for r in rows])),
        }
    return {
        "settings": {
            "scenes": args.scenes,
            "seed": args.seed,
            "objects": args.objects or "5-8",
            "depth_noise_std": args.depth_noise,
            "color_noise_std": args.color_noise,
            "found_iou": FOUND_IOU,
        },
        "command": "python -m client.sim.segmentation_bench " + " ".join(args.argv),
        "machine": f"{platform.node()} {platform.machine()} cpus={os.cpu_count()}",
        "summary": summary,
        "scenes": per_scene,
    }


def to_markdown(report: dict[str, Any]) -> str:
    s = report["settings"]
    lines = [
        f"## graspd bench segmentation: {s['scenes']} stacked scenes, {s['objects']} objects, seed {s['seed']}, "
        f"depth noise {s['depth_noise_std']} m, colour noise {s.get('color_noise_std', 0.0)} a channel",
        "",
        f"`{report['command']}`; the service's segmentation in-process on one D415 view per scene, "
        "every method on the same view, "
        "against PyBullet's segmentation mask. Found = best segment IoU >= 0.5; "
        "merged = a segment holding >= 20 % of two or more "
        "bodies; split = a body with >= 20 % in each of two or more segments.",
        "",
        "| " + " | ".join(COLUMNS) + " |",
        "|---|" + "---:|" * (len(COLUMNS) - 1),
    ]
    for method, m in report["summary"].items():
        iou, roles = m["iou"], m["iou_by_role"]
        lines.append(
            f"| {method} | {m['present']} / {m['seen']} / {m['found']} ({m['found'] / max(m['present'], 1):.0%}) "
            f"| {m['segments']} "
            f"| {iou['mean']:.2f} / {iou['median']:.2f} / {iou['p10']:.2f} "
            f"| {roles['base']['mean']:.2f} / {roles['top']['mean']:.2f} / {roles['lean']['mean']:.2f} "
            f"| {m['merged_per_scene']:.2f} ({m['merged_total']}) | {m['split_per_scene']:.2f} ({m['split_total']}) "
            f"| {m['scenes_without_merge_or_split']}/{m['scenes']} | {m['ms_median']:.0f} |"
        )
    lines += ["", f"Machine: {report['machine']}", ""]
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="graspd bench segmentation", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--scenes", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--objects", type=int, default=0, help="objects per scene (0 = drawn from 5-8)")
    parser.add_argument("--depth-noise", type=float, default=0.0, help="gaussian depth noise std, m")
    parser.add_argument(
        "--color-noise", type=float, default=0.0, help="gaussian noise std on each colour channel, [0, 1] units"
    )
    parser.add_argument(
        "--color-distance",
        type=float,
        default=PlanOptions().segment.color_distance,
        help="segment.color_distance for convexity+colour (default: the service's)",
    )
    parser.add_argument("--out", type=Path, default=Path("bench-out/segmentation"))
    parser.add_argument("--quiet", action="store_true")
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    args.argv = argv
    if args.scenes < 1:
        raise SystemExit("--scenes must be >= 1")
    report = run(args)
    write_report(args.out, "segmentation", report, to_markdown(report))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
