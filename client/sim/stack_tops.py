"""Grasp trials on one object resting on a base box: what the stacked scenes' tops need.

    nice .venv/bin/python -m client.sim.stack_tops --scenes 120 --seed 2 --out bench-out/stack-tops

Scene i (``default_rng([seed, i])``) is one base box of the stacked scenes
(``simulation.stack_base_spec``) on the table and one of their tops
(``simulation.stack_top_spec``: a box, a cylinder or a pyramid) on it, each its own
colour, seen once by the cell's camera. The service plans in process on the view with
its colours (the models ``graspd serve`` loads, ``--shallow-contact-depth`` as the
request's ``sample.shallow_contact_depth``, no decline so every object's grasps come
back), and the top's best ``--grasps`` grasps (the segment nearest the top body) are
executed one by one from the same saved state with the floating gripper, as
``graspd bench sim`` executes them. Per kind of top: scenes, tops with no grasp, the
success of the top's best grasp (what a pick executes) with its 95% Wilson interval,
and of all the grasps tried, beside a random valid candidate on the top (drawn as
``graspd bench sim``'s ``random`` planner draws, from its own ``default_rng([seed, i,
1])``); per grasp its outcome, ``p_success``, approach z, contact depth and how it sits on
the top (``grasp_geometry``: the approach's and the closing axis's tilts, the fingertips'
height above the base, the closing axis's angle from the top's sides), and every grasp
tried by its pose class (``POSE_CLASSES``), with the mean ``p_success`` of those that held
and of those that did not and the fingertips' median height above the base. Writes ``OUT/stack_tops.json`` and
``OUT/stack_tops.md``.

The tops' grasps are the part of a stack's order that the order cannot fix: when the
top has no grasp or its grasp slips, the base under it can only be left or taken with
the top still on it.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from client.bench.common import load_server_models
from client.sim.benchmark import rate_with_interval, wilson_ci95
from client.sim.simulation import STACK_TOP_KINDS, BaxterCell, CellConfig, stack_base_spec, stack_top_spec
from service.core.arrays import in_box
from service.core.params import DeclineParams, PlanOptions, SampleParams, ScoreParams
from service.core.transform import Transform
from service.pipeline.run import plan

KINDS = STACK_TOP_KINDS
# The plan ``graspd bench sim``'s random planner draws from: up to 50 of the analytic
# ranking's valid candidates (its decline left on, as the server's default is).
RANDOM_OPTIONS: dict[str, Any] = {
    "score": ScoreParams(scorer="analytic", grasps_per_object=50, max_grasps=50),
    "decline": DeclineParams(),
}


def run_scene(
    cell: BaxterCell, models: Any, rng: np.random.Generator, pick_rng: np.random.Generator, shallow: float, grasps: int
) -> dict[str, Any]:
    """One base with one top on it: plan, then execute the top's best ``grasps`` grasps, and
    a random valid candidate on it (``RANDOM_OPTIONS``' plan, drawn with ``pick_rng``)."""
    cell.clear()
    base_spec, top_spec = stack_base_spec(rng, 0), stack_top_spec(rng, 0)
    xy = np.asarray(cell.config.table_center_xy) + rng.uniform(-0.03, 0.03, 2)
    yaw = float(rng.uniform(-0.4, 0.4))
    base = cell.spawn(
        base_spec, [*xy, 0.3], Rotation.from_euler("z", yaw).as_quat(), bottom_z=cell.config.table_top_z + 0.001
    )
    top = cell.place_on(top_spec, base, xy, yaw, rng)
    cell.settle(2.0)
    observation = cell.observe(rng)
    keep = in_box(observation.points, *cell.config.workspace)
    options = PlanOptions(
        camera_pose=observation.T_world_camera,
        sample=SampleParams(shallow_contact_depth=shallow),
        score=ScoreParams(grasps_per_object=grasps),
        decline=DeclineParams(min_p_success=0.0),
    )
    rgb = observation.rgb[keep] if observation.rgb is not None else None  # the cell's camera always has colours
    result = plan(observation.points[keep], options, models=models, rgb=rgb)
    row: dict[str, Any] = {"kind": top_spec.kind, "dims_cm": [round(d * 100, 2) for d in top_spec.dims]}
    row["segments"], row["trials"] = len(result.objects), []
    if not result.objects:
        return row
    top_position = np.asarray(cell.p.getBasePositionAndOrientation(top)[0])
    centroids = np.array([obj.centroid for obj in result.objects])
    target = result.objects[int(np.argmin(np.linalg.norm(centroids - top_position, axis=1)))]
    row["decline_code"] = target.decline_code
    found = result.grasps[result.grasps.object_ids == target.id]
    poses = [Transform(Rotation.from_matrix(found.rotation_matrices[i]), found.positions[i]) for i in range(len(found))]
    # the baseline: the bench's random valid candidate (``planners``' ``random``), on the top
    candidates = plan(observation.points[keep], replace(options, **RANDOM_OPTIONS), models=models, rgb=rgb)
    on_top = candidates.grasps[candidates.grasps.object_ids == target.id]
    if len(on_top):
        pick = int(pick_rng.integers(len(on_top)))
        poses.append(Transform(Rotation.from_matrix(on_top.rotation_matrices[pick]), on_top.positions[pick]))
    # the poses as the cell settled them, before any attempt: what each grasp is measured against
    base_top_z = float(cell.p.getAABB(base)[1][2])
    R_world_top = Rotation.from_quat(cell.p.getBasePositionAndOrientation(top)[1]).as_matrix()
    outcomes = cell.attempt_each(poses, [top] * len(poses))
    row["random"] = outcomes.pop().outcome if len(on_top) else None
    for i, outcome in enumerate(outcomes):
        closing = found.rotation_matrices[i][:, 1]
        row["trials"].append(
            {
                "outcome": outcome.outcome,
                "p_success": round(float(found.p_success[i]), 3),
                "approach_z": round(float(found.approaches[i][2]), 3),
                "depth_m": round(float(found.depths[i]), 4),
                "width_m": round(float(found.widths[i]), 4),
                **grasp_geometry(
                    found.approaches[i],
                    closing,
                    found.positions[i],
                    R_world_top,
                    base_top_z,
                    top_spec.kind != "cylinder",
                ),
            }
        )
    return row


# A pose class of the grasps tried (``pose_class``): approach within this of straight down ...
DOWN_WITHIN_DEG = 10.0
# ... and, on a box or pyramid top, a closing axis within this of a side's normal (about the vertical)
ACROSS_SIDES_WITHIN_DEG = 8.0
POSE_CLASSES = ("down, across sides", "down, other", "tilted, across sides", "tilted, other")


def grasp_geometry(
    approach: np.ndarray,
    closing: np.ndarray,
    position: np.ndarray,
    R_world_top: np.ndarray,
    base_top_z: float,
    has_sides: bool,
) -> dict[str, float | None]:
    """How one grasp sits on its top (world frame, as the cell placed them): its approach's
    angle from straight down, its closing axis's angle from level, the height of the point
    between the fingertips above the base's top face, and the closing axis's angle about the
    vertical from the nearest normal of the top's sides (0: squarely across two sides, 45:
    across two corners; the boxes' and square pyramids' sides are the body's x and y faces;
    ``None`` for a top with no flat sides, ``has_sides`` false)."""
    c = R_world_top.T @ np.asarray(closing, dtype=np.float64)
    about_vertical = float(np.degrees(np.arctan2(c[1], c[0]))) % 90.0
    return {
        "approach_tilt_deg": round(float(np.degrees(np.arccos(np.clip(-approach[2], -1.0, 1.0)))), 1),
        "closing_tilt_deg": round(float(np.degrees(np.arcsin(np.clip(abs(closing[2]), 0.0, 1.0)))), 1),
        "fingertips_above_base_mm": round(1e3 * (float(position[2]) - base_top_z), 1),
        "closing_off_sides_deg": round(min(about_vertical, 90.0 - about_vertical), 1) if has_sides else None,
    }


def pose_class(trial: dict[str, Any]) -> str:
    """Which of ``POSE_CLASSES`` a trial's grasp is (``grasp_geometry``'s angles)."""
    down = "down" if trial["approach_tilt_deg"] <= DOWN_WITHIN_DEG else "tilted"
    off_sides = trial["closing_off_sides_deg"]
    across = "across sides" if off_sides is not None and off_sides <= ACROSS_SIDES_WITHIN_DEG else "other"
    return f"{down}, {across}"


def by_pose(trials: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per ``POSE_CLASSES`` name, the trials of that pose class and how many held; the mean
    ``p_success`` of those that held and of those that did not (None where there are none),
    which shows whether the ranking tells them apart; and the median height of the
    fingertips above the base, mm."""
    grouped: dict[str, list[dict[str, Any]]] = {name: [] for name in POSE_CLASSES}
    for trial in trials:
        grouped[pose_class(trial)].append(trial)
    out: dict[str, dict[str, Any]] = {}
    for name, mine in grouped.items():
        held = [t["p_success"] for t in mine if t["outcome"] == "success"]
        failed = [t["p_success"] for t in mine if t["outcome"] != "success"]
        heights = [t["fingertips_above_base_mm"] for t in mine]
        out[name] = {
            "success": len(held),
            "tried": len(mine),
            "mean_p_held": round(float(np.mean(held)), 3) if held else None,
            "mean_p_failed": round(float(np.mean(failed)), 3) if failed else None,
            "median_fingertips_above_base_mm": round(float(np.median(heights)), 1) if heights else None,
        }
    return out


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per kind of top (and all): scenes, no grasp, best-grasp and all-grasp success."""
    out = []
    for kind in (*KINDS, "all"):
        mine = [r for r in rows if kind in ("all", r["kind"])]
        tried = [r for r in mine if r["trials"]]
        first = sum(r["trials"][0]["outcome"] == "success" for r in tried)
        every = [t["outcome"] == "success" for r in tried for t in r["trials"]]
        shallow = [r for r in tried if r["trials"][0]["depth_m"] < SampleParams().contact_depth - 1e-9]
        random = [r["random"] == "success" for r in mine if r.get("random") is not None]
        out.append(
            {
                "kind": kind,
                "scenes": len(mine),
                "no_grasp": len(mine) - len(tried),
                "best_success": first,
                "best_tried": len(tried),
                "best_ci95": wilson_ci95(first, len(tried)),
                "all_success": int(sum(every)),
                "all_tried": len(every),
                "best_shallow": len(shallow),
                "best_shallow_success": sum(r["trials"][0]["outcome"] == "success" for r in shallow),
                "random_success": int(sum(random)),
                "random_tried": len(random),
                "by_pose": by_pose([t for r in tried for t in r["trials"]]),
            }
        )
    return out


def _ranked(pose: dict[str, Any]) -> str:
    if not pose["tried"]:
        return "-"
    held, failed = (f"{p:.2f}" if p is not None else "-" for p in (pose["mean_p_held"], pose["mean_p_failed"]))
    return f"{held} / {failed}; {pose['median_fingertips_above_base_mm']:g} mm"


def markdown(summary: list[dict[str, Any]], settings: dict[str, Any]) -> str:
    lines = [
        f"## Grasps on a top resting on a base box: {settings['scenes']} scenes, seed {settings['seed']}, "
        f"shallow_contact_depth {settings['shallow_contact_depth']} m",
        "",
        "Held, with 95% Wilson intervals: the top's best grasp; of those, the ones placed shallower than "
        "contact_depth; every grasp tried; a random valid candidate (the analytic ranking's, up to 50).",
        "",
        "| top | scenes | no grasp | best grasp held | of them shallow: held | every grasp tried held "
        "| a random valid candidate held |",
        "|---|---:|---:|---|---|---|---|",
    ]
    for s in summary:
        held = [rate_with_interval(s[f"{which}_success"], s[f"{which}_tried"]) for which in ("best", "all", "random")]
        shallow = rate_with_interval(s["best_shallow_success"], s["best_shallow"])
        lines.append(
            f"| {s['kind']} | {s['scenes']} | {s['no_grasp']} | {held[0]} | {shallow} | {held[1]} | {held[2]} |"
        )
    lines += [
        "",
        f"Every grasp tried, by its pose (approach within {DOWN_WITHIN_DEG:g} deg of straight down or tilted; "
        f"closing within {ACROSS_SIDES_WITHIN_DEG:g} deg of a side's normal, i.e. squarely across two sides, or not; "
        "a cylinder's sides are all 'other'):",
        "",
        "| top | " + " | ".join(POSE_CLASSES) + " |",
        "|---|" + "---|" * len(POSE_CLASSES),
    ]
    for s in summary:
        cells = [
            rate_with_interval(s["by_pose"][name]["success"], s["by_pose"][name]["tried"]) for name in POSE_CLASSES
        ]
        lines.append(f"| {s['kind']} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "The same grasps: mean p_success of those that held / of those that did not; the median height of the "
        "fingertips above the base's top, mm:",
        "",
        "| top | " + " | ".join(POSE_CLASSES) + " |",
        "|---|" + "---|" * len(POSE_CLASSES),
    ]
    for s in summary:
        cells = [_ranked(s["by_pose"][name]) for name in POSE_CLASSES]
        lines.append(f"| {s['kind']} | " + " | ".join(cells) + " |")
    lines += ["", f"Machine: {settings['machine']}", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, default=120)
    parser.add_argument("--seed", type=int, default=2)
    parser.add_argument(
        "--grasps", type=int, default=6, help="the top's best grasps to execute, each from the same state"
    )
    parser.add_argument(
        "--shallow-contact-depth", type=float, default=SampleParams().shallow_contact_depth, help="0 = no shallow retry"
    )
    parser.add_argument("--out", type=Path, default=Path("bench-out/stack-tops"))
    args = parser.parse_args(argv)
    models = load_server_models()
    rows = []
    with BaxterCell(CellConfig()) as cell:
        for i in range(args.scenes):
            rows.append(
                run_scene(
                    cell,
                    models,
                    np.random.default_rng([args.seed, i]),
                    np.random.default_rng([args.seed, i, 1]),
                    args.shallow_contact_depth,
                    args.grasps,
                )
            )
    settings = {
        "scenes": args.scenes,
        "seed": args.seed,
        "grasps": args.grasps,
        "shallow_contact_depth": args.shallow_contact_depth,
        "machine": f"{platform.machine()} cpus={len(os.sched_getaffinity(0))}",
    }
    summary = summarise(rows)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "stack_tops.json").write_text(
        json.dumps({"settings": settings, "summary": summary, "scenes": rows}, indent=1)
    )
    text = markdown(summary, settings)
    (args.out / "stack_tops.md").write_text(text)
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
