"""``graspd bench segmentation``: the service's segmentation against the simulator's truth.

    nice -n 10 .venv/bin/python -m client.sim.segmentation_bench --scenes 30 --out bench-out/segmentation

Scene i (``default_rng([seed, i])``) is by default a ``stacked`` scene of the Baxter
cell (base boxes, smaller boxes / cylinders / pyramids on them, one long box or
cylinder leaning on a base) with 5-8 objects (drawn; ``--objects`` fixes it).
``--scene single`` / ``pile`` / ``packed`` build ``graspd bench sim``'s scenes from an
object pool instead (``--family`` or ``--object-set``, as there), with its RNGs: round
i's scene from ``default_rng([seed, i])`` (single: object ``i`` of the pool) and its
view from ``default_rng([seed, i, 1])``, so scene i here is the first view the sim
bench's round i plans on. There the figure that matters is how often one object comes
in several segments (split), by family.
One D415 view each; the service's own filter / plane / outlier / segmentation
stages run in-process (``client.sim.ground_truth.segment_observation``) once per
method (``METHODS``: ``convexity``, the default, by geometry alone, then with one cue
off at a time, with the view's colours, and ``dbscan``) on the SAME view, and the
segments are matched to PyBullet's per-pixel body labels (``ground_truth.match_scene``;
reference points: what the segmenter saw, see there).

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
from typing import Any

import numpy as np
from tqdm import tqdm

from client.bench.common import write_report
from client.sim import families
from client.sim.assets import ObjectSpec
from client.sim.ground_truth import match_scene, segment_observation
from client.sim.simulation import BaxterCell, CellConfig, Observation
from service.core.params import PlanOptions

# name -> (the segment options that differ from the service's defaults, with the colour
# cue): convexity by geometry alone (the default), then one cue off at a time (the
# concave-piece merge; the step between parallel faces, LCCP's smoothness check, off by a
# tolerance no step exceeds; the normals' convexity test, off by a concavity tolerance
# that calls every edge flat, leaving steps and colour), with the view's colours (every
# stacked-scene object has a colour of its own), and DBSCAN.
METHODS: dict[str, tuple[dict[str, Any], bool]] = {
    "convexity": ({}, False),
    "convexity without merge": ({"merge_concave_depth": 0.0}, False),
    "convexity without step": ({"step_tolerance": 0.2}, False),
    "convexity+colour": ({}, True),
    "convexity+colour without normals": ({"concavity_tolerance_deg": 90.0}, True),
    "dbscan": ({"method": "dbscan"}, False),
}
DEFAULT_METHODS = ["convexity", "convexity without merge", "convexity+colour", "dbscan"]
SCENE_KINDS = ("stacked", "single", "pile", "packed")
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


def scene_pool(args: argparse.Namespace) -> tuple[tuple[ObjectSpec, ...], str]:
    """The objects of single / pile / packed scenes, as ``graspd bench sim`` picks them."""
    if args.scene == "stacked":
        if args.family is not None or args.object_set is not None:
            raise SystemExit("--family and --object-set are for --scene single, pile or packed")
        return (), "procedural boxes, cylinders and pyramids of random sizes"
    if args.family is not None and args.object_set is not None:
        raise SystemExit("--family and --object-set: give one")
    return families.object_pool(args.family, args.object_set, args.scene)


def build_scene(cell: BaxterCell, args: argparse.Namespace, i: int, pool: tuple[ObjectSpec, ...]) -> Observation:
    """Scene i and its view (module docstring), cropped to the cell's workspace."""
    if args.scene == "stacked":
        rng = np.random.default_rng([args.seed, i])
        n = args.objects if args.objects else int(rng.integers(5, 9))
        cell.config = replace(cell.config, objects_per_scene=n)
        cell.reset_scene("stacked", rng, ())
        observation = cell.observe(rng)
    else:
        cell.config = replace(cell.config, objects_per_scene=args.objects or 5)
        cell.reset_scene(args.scene, np.random.default_rng([args.seed, i]), pool, index=i)
        observation = cell.observe(np.random.default_rng([args.seed, i, 1]))
    lower, upper = cell.config.workspace
    keep = np.all((observation.points >= lower) & (observation.points <= upper), axis=1)
    return replace(
        observation,
        points=observation.points[keep],
        body_ids=observation.body_ids[keep],
        rgb=observation.rgb[keep] if observation.rgb is not None else None,
    )


def run(args: argparse.Namespace) -> dict[str, Any]:
    pool, set_name = scene_pool(args)
    methods = {name: METHODS[name] for name in args.methods}
    per_scene: list[dict[str, Any]] = []
    config = CellConfig(depth_noise_std=args.depth_noise, color_noise_std=args.color_noise)
    with BaxterCell(config, ()) as cell:
        for i in tqdm(range(args.scenes), desc="segmentation", unit="scene", disable=args.quiet):
            observation = build_scene(cell, args, i, pool)
            bodies = cell.object_bodies()
            names = {b: spec.name for b in bodies if (spec := cell.spec_of(b)) is not None}
            row: dict[str, Any] = {"scene": i, "placed": len(cell.placed), "present": len(bodies), "methods": {}}
            for method, (changes, use_color) in methods.items():
                settings = {
                    "color_distance": args.color_distance,
                    "merge_concave_depth": args.merge_concave_depth,
                    "min_points": args.min_points,
                }
                segment = replace(PlanOptions().segment, **(settings | changes))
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
                            "role": role_of(names[b.body]) if args.scene == "stacked" else "object",
                            "family": families.family_of(names[b.body]),
                            "iou": b.iou,
                            "points": b.points,
                            "split": b.split,
                            "found": b.iou >= FOUND_IOU,
                        }
                        for b in match.bodies
                    ],
                }
            per_scene.append(row)
    summary: dict[str, Any] = {}
    for method in methods:
        rows = [r["methods"][method] for r in per_scene]
        seen_bodies = [b for r in rows for b in r["bodies"]]
        ious = [b["iou"] for b in seen_bodies]
        summary[method] = {
            "scenes": len(rows),
            "present": sum(r["present"] for r in per_scene),
            "seen": sum(r["seen"] for r in rows),
            "found": sum(r["found"] for r in rows),
            "segments": sum(r["segments"] for r in rows),
            "iou": _iou_stats(ious),
            "iou_by_role": {
                role: _iou_stats([b["iou"] for b in seen_bodies if b["role"] == role])
                for role in ("base", "top", "lean")
            },
            "merged_total": sum(r["merged"] for r in rows),
            "merged_per_scene": float(np.mean([r["merged"] for r in rows])),
            "split_total": sum(r["split"] for r in rows),
            "split_per_scene": float(np.mean([r["split"] for r in rows])),
            "scenes_without_merge_or_split": sum(r["merged"] == 0 and r["split"] == 0 for r in rows),
            "ms_median": float(np.median([r["ms"] for r in rows])),
            "by_family": {
                family: {
                    "seen": sum(b["family"] == family for b in seen_bodies),
                    "found": sum(b["found"] for b in seen_bodies if b["family"] == family),
                    "split": sum(b["split"] for b in seen_bodies if b["family"] == family),
                    "split_names": sorted({b["name"] for b in seen_bodies if b["family"] == family and b["split"]}),
                }
                for family in sorted({b["family"] for b in seen_bodies})
            },
        }
    return {
        "settings": {
            "scene": args.scene,
            "scenes": args.scenes,
            "seed": args.seed,
            "objects": args.objects or ("5-8" if args.scene == "stacked" else 5 if args.scene != "single" else 1),
            "object_set": set_name,
            "depth_noise_std": args.depth_noise,
            "color_noise_std": args.color_noise,
            "color_distance": args.color_distance,
            "merge_concave_depth": args.merge_concave_depth,
            "min_points": args.min_points,
            "found_iou": FOUND_IOU,
        },
        "command": "python -m client.sim.segmentation_bench " + " ".join(args.argv),
        "machine": f"{platform.node()} {platform.machine()} cpus={os.cpu_count()}",
        "summary": summary,
        "scenes": per_scene,
    }


def _mean(stats: dict[str, float | int]) -> str:
    """A mean for the table, a dash where there was nothing to average (no such role)."""
    return f"{stats['mean']:.2f}" if stats["n"] else "–"


def to_markdown(report: dict[str, Any]) -> str:
    s = report["settings"]
    lines = [
        f"## graspd bench segmentation: {s['scenes']} {s.get('scene', 'stacked')} scenes, {s['objects']} objects "
        f"({s.get('object_set', 'procedural')}), seed {s['seed']}, "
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
            f"| {' / '.join(_mean(roles[role]) for role in ('base', 'top', 'lean'))} "
            f"| {m['merged_per_scene']:.2f} ({m['merged_total']}) | {m['split_per_scene']:.2f} ({m['split_total']}) "
            f"| {m['scenes_without_merge_or_split']}/{m['scenes']} | {m['ms_median']:.0f} |"
        )
    families_seen = sorted({f for m in report["summary"].values() for f in m.get("by_family", {})})
    lines += [
        "",
        "By family (seen objects: found, split):",
        "",
        "| method | " + " | ".join(families_seen) + " |",
        "|---|" + "---:|" * len(families_seen),
    ]
    for method, m in report["summary"].items():
        cells = []
        for family in families_seen:
            f = m.get("by_family", {}).get(family)
            cells.append(f"{f['found']}/{f['seen']} found, {f['split']} split" if f else "")
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    lines += ["", f"Machine: {report['machine']}", ""]
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="graspd bench segmentation", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--scenes", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scene", choices=SCENE_KINDS, default="stacked")
    parser.add_argument(
        "--objects", type=int, default=0, help="objects per scene (0 = stacked: drawn from 5-8; pile, packed: 5)"
    )
    parser.add_argument(
        "--family",
        default=None,
        help="single / pile / packed: object families (client.sim.families), comma-separated, or 'held_out' / 'train'",
    )
    parser.add_argument(
        "--object-set",
        choices=("held_out", "train", "all"),
        default=None,
        help="single / pile / packed: built-in objects (default: held_out for single, else all)",
    )
    parser.add_argument(
        "--methods",
        type=lambda text: [m.strip() for m in text.split(",") if m.strip()],
        default=DEFAULT_METHODS,
        help=f"comma-separated, of {list(METHODS)} (default: {', '.join(DEFAULT_METHODS)})",
    )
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
    parser.add_argument(
        "--merge-concave-depth",
        type=float,
        default=PlanOptions().segment.merge_concave_depth,
        help="segment.merge_concave_depth for the convexity methods that merge (default: the service's)",
    )
    parser.add_argument(
        "--min-points",
        type=int,
        default=PlanOptions().segment.min_points,
        help="segment.min_points, the size a segment needs to be kept, for every method (default: the service's)",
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
    unknown = [m for m in args.methods if m not in METHODS]
    if unknown or not args.methods:
        raise SystemExit(f"--methods: unknown {unknown}; known: {list(METHODS)}")
    report = run(args)
    write_report(args.out, "segmentation", report, to_markdown(report))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
