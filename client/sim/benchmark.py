"""``graspd bench sim``: clutter-removal rounds in the simulated Baxter cell.

A round (VGN's clutter-removal protocol with the papers' success criterion):
build a seeded scene, then repeat: render the D415's depth, make the cloud in the
base frame, ask the planner (the service, through a planner callable), execute
its grasp (pre-grasp 5 cm back, approach, close, lift, carry 30 cm sideways),
count a success when the object is still between the fingers, remove it and
re-observe; stop when the table is clear, the planner has no grasp, or after two
failures in a row (or ``--max-attempts``). Objects that leave the table are
removed and count as not cleared.

Every planner (``--planners``, ``client.sim.planners.PLANNERS``) runs the same
rounds: round r's scene comes from ``default_rng([seed, r])`` and its planning /
noise RNG from ``default_rng([seed, r, 1])``. In ``single`` scenes round r places
object r mod |set| (the held-out objects by default) in a random pose, so every
object gets its turn, as in the papers' single-object trials.

Writes to ``--out``: ``attempts.jsonl`` (one row per attempt), ``results.json``
(settings, per-round rows, attempts, summary per planner), ``summary.md`` (the
table), ``summary.png`` and ``timing.png`` (matplotlib, Agg), and for the first
``--images`` rounds one PNG per attempt of the rendered RGB with the chosen
grasp drawn on it (``images/``).

Metrics: grasp success rate = successes / attempts; completion rate = objects
cleared / objects placed; attempts per object = attempts / objects placed; plan
time = round trip of one plan call; round time = wall time of a whole round
(physics, rendering, planning); fell = objects knocked off the table or dropped
more than 2 cm by a pick, each put down to a cause (``client.sim.falls``: the approach,
a merged segment, a wrong relation, a support picked knowingly, or the grasp itself);
rounds with a fall; disturbed = other objects moved more than 2 cm by a pick;
unreachable = attempts (arm mode) in which neither the planner's grasp nor any of the
fallbacks tried (``--reach-grasps``) had a motion the arm reaches (IK) without sweeping
through the scene; the arm's execution columns (pose reached at the grasp against the
plan, IK residual, joint-limit margin, arm contacts) are described in client/sim/README.md.

Points only by default; ``--rgb`` sends the view's colours with them (the service's
segmentation then parts touching objects of different colours).

The server: one started on loopback for the run, or ``--grpc`` / ``--http`` (a
running one; with API keys or TLS on, ``--api-key`` or ``$GRASPD_API_KEY``,
``--tls-ca``, ``--tls-cert``, ``--tls-key``). It is checked ready before the first
round; a server that cannot be reached or refuses the credentials ends the run
with one line on stderr and exit status 1.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from scipy.stats import binomtest
from tqdm import tqdm

from client import credentials as creds
from client.graspd_client import PlanError
from client.local_server import LocalServer
from client.planning import PlanningClient
from client.sim import assets, falls, families, relations_truth
from client.sim.assets import ObjectSpec
from client.sim.planners import (
    ORDERED,
    PLANNERS,
    PlannedGrasp,
    Planner,
    PlannerResult,
    ServicePlanner,
    next_object_after_failure,
    plan_object,
    segment_centroid,
)
from client.sim.simulation import (
    BAXTER_REACH,
    PREGRASP_DISTANCE,
    SCENES,
    ArmExecution,
    BaxterCell,
    CellConfig,
    GraspOutcome,
    Observation,
    Reach,
    SceneKind,
)
from service.core.gripper import BAXTER_ELECTRIC as g

PROG = "graspd bench sim"

DISTURBED_DISTANCE = 0.02  # m
# Arm mode: the most of a plan's grasps tried per attempt until one is reachable; each is
# up to four motion plans (two jaw orientations, two arms).
REACH_GRASPS = 10
SUMMARY_COLUMNS = (
    "planner",
    "rounds",
    "objects",
    "attempts",
    "success rate",
    "completion rate",
    "attempts / object",
    "plan ms median / p90",
    "round s median",
    "fell",
    "disturbed",
    "unreachable (IK)",
)


@dataclass
class RoundResult:
    planner: str
    round: int
    scene: str
    placed: int
    objects: list[str]
    cleared: int = 0
    attempts: int = 0
    successes: int = 0
    fell: int = 0
    disturbed: int = 0
    unreachable: int = 0
    end: str = ""
    round_s: float = 0.0
    left: list[str] = field(default_factory=list)  # on the table at the end
    # a "no_grasp" round's last plan: each object's decline code, or "NO_OBJECT" when none was segmented
    no_grasp_why: list[str] = field(default_factory=list)
    rows: list[dict[str, Any]] = field(default_factory=list)


def target_body(
    observation: Observation, grasp: PlannedGrasp, object_bodies: Sequence[int], radius: float = 0.03
) -> int | None:
    """The object the grasp aims at: the body with most observed points inside the
    closing region (between the pads, in the grasp frame), else the body of the
    point nearest the grasp centre (within ``radius``); None if neither."""
    is_object = np.isin(observation.body_ids, np.asarray(list(object_bodies), dtype=np.int64))
    points, bodies = observation.points[is_object], observation.body_ids[is_object]
    if len(points) == 0:
        return None
    local = grasp.T_world_grasp.inverse().apply(points.astype(np.float64))
    inside = (
        (local[:, 0] > -g.pad_length - 0.005)
        & (local[:, 0] < 0.005)
        & (np.abs(local[:, 1]) < grasp.width / 2 + 0.003)
        & (np.abs(local[:, 2]) < g.finger_breadth / 2 + 0.005)
    )
    if inside.any():
        ids, counts = np.unique(bodies[inside], return_counts=True)
        return int(ids[np.argmax(counts)])
    distances = np.linalg.norm(local, axis=1)
    nearest = int(np.argmin(distances))
    return int(bodies[nearest]) if distances[nearest] < radius else None


def objects_in_round(objects_per_scene: tuple[int, int], seed: int, round_index: int) -> int:
    """Objects in round r: drawn from [lo, hi] by ``default_rng([seed, r, 2])``, the same for every planner."""
    lo, hi = objects_per_scene
    return lo if lo == hi else int(np.random.default_rng([seed, round_index, 2]).integers(lo, hi + 1))


def parse_objects_per_scene(text: str) -> tuple[int, int]:
    """``"5"`` -> (5, 5); ``"5-8"`` -> (5, 8)."""
    lo, _, hi = str(text).partition("-")
    try:
        bounds = (int(lo), int(hi or lo))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--objects-per-scene: N or LO-HI, got {text!r}") from None
    if bounds[0] < 1 or bounds[1] < bounds[0]:
        raise argparse.ArgumentTypeError(f"--objects-per-scene: need 1 <= LO <= HI, got {text!r}")
    return bounds


def execution_columns(execution: ArmExecution | None, names_by_body: Mapping[int, str]) -> dict[str, Any]:
    """An attempt row's arm columns (None in floating mode, or where the arm never got there):
    the reached grasp frame against the planned one and the IK solution's residual (mm,
    degrees), its smallest joint-limit margin (degrees), the objects arm links touched."""
    pose = execution.pose_error if execution is not None else None
    ik = execution.ik_residual if execution is not None else None
    margin = execution.limit_margin_rad if execution is not None else float("nan")
    return {
        "pose_error_mm": pose.position_mm if pose is not None else None,
        "pose_error_deg": pose.angle_deg if pose is not None else None,
        "ik_residual_mm": ik.position_mm if ik is not None and np.isfinite(ik.position_m) else None,
        "ik_residual_deg": ik.angle_deg if ik is not None and np.isfinite(ik.angle_rad) else None,
        "joint_limit_margin_deg": float(np.rad2deg(margin)) if np.isfinite(margin) else None,
        "arm_contacts": sorted(names_by_body.get(b, str(b)) for b in execution.arm_contacts)
        if execution is not None
        else [],
    }


@dataclass(frozen=True)
class ReachSearch:
    """Arm mode: the first of a plan's grasps (the planner's choice, then its fallbacks)
    the arm has a motion for. ``grasp`` / ``target``: that grasp and the body it aims at,
    or the planner's choice when none was found; ``grasps_tried``; ``ik_tries``: (jaw
    orientation, arm) pairs planned over them; ``failures``: why those failed, counted."""

    grasp: PlannedGrasp
    target: int | None
    reach: Reach | None
    grasps_tried: int
    ik_tries: int
    failures: dict[str, int]

    def columns(self) -> dict[str, Any]:
        """An attempt row's reach columns; ``fallback``: the executed grasp's place in the
        order tried (0: the planner's choice; None: none was reachable)."""
        return {
            "grasps_tried": self.grasps_tried,
            "ik_tries": self.ik_tries,
            "reach_failures": self.failures,
            "fallback": self.grasps_tried - 1 if self.reach is not None else None,
        }


def first_reachable(
    cell: BaxterCell, observation: Observation, candidates: Sequence[PlannedGrasp], limit: int
) -> ReachSearch:
    """The first of at most ``limit`` ``candidates`` that ``cell.plan_reach`` finds a motion for."""
    failures: Counter[str] = Counter()
    tries = 0
    for i, grasp in enumerate(candidates[:limit]):
        target = target_body(observation, grasp, cell.object_bodies())
        plan = cell.plan_reach(grasp.T_world_grasp, target)
        tries += plan.tries
        failures.update(plan.failures)
        if plan.reach is not None:
            return ReachSearch(grasp, target, plan.reach, i + 1, tries, dict(failures))
    first = candidates[0]
    target = target_body(observation, first, cell.object_bodies())
    return ReachSearch(first, target, None, min(len(candidates), limit), tries, dict(failures))


def scene_truth(cell: BaxterCell, target: int | None) -> dict[tuple[int, int], str]:
    """The ground-truth relation (``relations_truth.pair_relation``) of ``target`` with every
    other object on the table now, keyed (target, other): all a fall's cause asks of the scene."""
    if target is None:
        return {}
    cell.p.performCollisionDetection()
    return {
        (target, b): relations_truth.pair_relation(cell.p, target, b, cell.spec_of(target), cell.spec_of(b))
        for b in cell.object_bodies()
        if b != target
    }


def fall_causes(
    observation: Observation,
    planned: PlannerResult,
    grasp: PlannedGrasp,
    target: int | None,
    outcome: GraspOutcome,
    before: Mapping[int, np.ndarray],
    fell: Sequence[int],
    relations_before: Mapping[tuple[int, int], str],
) -> dict[int, falls.FallCause]:
    """Each fallen object's cause (``client.sim.falls``)."""
    if not fell:
        return {}
    objects = planned.extra.get("objects", [])
    segment = plan_object(objects, grasp.object_id)
    merged = (
        segment is not None
        and "box" in segment
        and falls.is_merged(falls.body_shares(observation.points, observation.body_ids, list(before), segment["box"]))
    )
    at_close = outcome.positions_at_close or {}
    causes: dict[int, falls.FallCause] = {}
    for body in fell:
        if outcome.outcome == "collision":
            moved: float | None = float("inf")  # touched at the pre-grasp: the approach
        else:
            moved = float(np.linalg.norm(at_close[body] - before[body])) if body in at_close else None
        rested = target is not None and relations_before.get((target, body)) in falls.RESTS_ON_TARGET
        knew = falls.plan_says_rests_on(
            objects,
            grasp.object_id,
            falls.segment_of_body(observation.points, observation.body_ids, body, objects),
        )
        causes[body] = falls.fall_cause(
            moved_before_close=moved, merged=merged, rested_on_target=rested, plan_knew=knew
        )
    return causes


def run_round(
    cell: BaxterCell,
    planner: Planner,
    planner_name: str,
    scene: SceneKind,
    round_index: int,
    seed: int,
    pool: Sequence[ObjectSpec],
    *,
    max_attempts: int | None = None,
    image_dir: Path | None = None,
    objects_per_scene: tuple[int, int] | None = None,
    hulls: Mapping[str, np.ndarray] | None = None,
    reach_grasps: int = REACH_GRASPS,
) -> RoundResult:
    start = time.perf_counter()
    if objects_per_scene is not None:
        cell.config = replace(cell.config, objects_per_scene=objects_in_round(objects_per_scene, seed, round_index))
    placed = cell.reset_scene(scene, np.random.default_rng([seed, round_index]), pool, index=round_index)
    rng = np.random.default_rng([seed, round_index, 1])
    result = RoundResult(planner_name, round_index, scene, len(placed), [o.spec.name for o in placed])
    limit = max_attempts if max_attempts is not None else 2 * len(placed) + 2
    consecutive_failures = 0
    # ordered: the segment the last failed attempt was planned on; the next plan takes the
    # next safe object in the order rather than the same one again (planners.next_object_after_failure)
    failed_centroid: np.ndarray | None = None
    next_object = isinstance(planner, ServicePlanner) and planner.choose in ORDERED
    while True:
        if not cell.placed:
            result.end = "cleared"
            break
        if result.attempts >= limit:
            result.end = "max_attempts"
            break
        observation = cell.observe(rng)
        planned = planner(observation, rng)
        if planned.grasp is None:
            result.end = "error" if planned.error else "no_grasp"
            result.no_grasp_why = list(planned.extra.get("decline_codes", [])) or (
                [] if planned.error or planned.objects else ["NO_OBJECT"]
            )
            if planned.error:
                result.rows.append({"planner": planner_name, "round": round_index, "error": planned.error})
            break
        grasp = planned.grasp
        after_failure = next_object_after_failure(planned, failed_centroid) if next_object else None
        if after_failure is not None:
            grasp = after_failure
        target = target_body(observation, grasp, cell.object_bodies())
        search = None
        if cell.config.gripper == "arm":
            search = first_reachable(cell, observation, [grasp, *planned.fallbacks], reach_grasps)
            grasp, target = search.grasp, search.target
        names_by_body = {o.body: o.spec.name for o in cell.placed}
        kinds_by_body = {o.body: o.spec.kind for o in cell.placed}
        target_name = names_by_body.get(target) if target is not None else None
        hull = (hulls or {}).get(target_name or "")
        from_above = None  # the target's width for level jaws in its pose now (assets.width_from_above)
        if hull is not None:
            from_above = assets.width_from_above(hull, cell.p.getBasePositionAndOrientation(target)[1])
        cell.draw_grasp(grasp.T_world_grasp, grasp.width)  # in the GUI only, before it is executed
        relations_before = scene_truth(cell, target)
        before = cell.positions()
        steadied_before = cell.steadied
        t_exec = time.perf_counter()
        if search is not None and search.reach is None:
            outcome = GraspOutcome("unreachable", target=target)
        else:
            outcome = cell.execute(grasp.T_world_grasp, target, search.reach if search is not None else None)
        fallen = set(cell.remove_fallen())
        execute_s = time.perf_counter() - t_exec
        after = cell.positions()
        others = [b for b in before if b not in outcome.held]
        moved = {b: (np.linalg.norm(after[b] - before[b]) if b in after else np.inf) for b in others}
        disturbed = [b for b in others if moved[b] > DISTURBED_DISTANCE]
        fell = [b for b in others if b in fallen or (b in after and before[b][2] - after[b][2] > DISTURBED_DISTANCE)]
        held_names = [names_by_body[b] for b in outcome.held]
        causes = fall_causes(observation, planned, grasp, target, outcome, before, fell, relations_before)
        execution = outcome.execution
        arm_touched = execution.arm_contacts if execution is not None else set()
        row = {
            "planner": planner_name,
            "scene": scene,
            "round": round_index,
            "attempt": result.attempts,
            "object": target_name,
            "object_kind": kinds_by_body.get(target) if target is not None else None,
            "held": held_names,
            "success": outcome.success,
            "outcome": outcome.outcome,
            "arm": outcome.arm,
            "score": grasp.score,
            "quality_class": grasp.quality_class,
            "rank": grasp.rank,
            "width": grasp.width,
            "width_from_above": from_above,
            "candidates": planned.candidates,
            "candidates_scored": planned.extra.get("candidates_scored"),
            "segmented_objects": planned.objects,
            # segments holding >= 20% of the target's observed points: 2 or more, it was cut into pieces
            "target_segments": (
                falls.segments_covering(
                    observation.points, observation.body_ids, target, planned.extra.get("objects", [])
                )
                if target is not None
                else 0
            ),
            "points_sent": planned.points_sent,
            "plan_ms": planned.plan_ms,
            "service_ms": planned.service_ms,
            "execute_s": execute_s,
            "sim_s": outcome.sim_s,
            "fell": len(fell),
            "fell_objects": [names_by_body.get(b, str(b)) for b in fell],
            "fell_kinds": [kinds_by_body.get(b, "") for b in fell],  # a stacked scene's tops: box, cylinder, pyramid
            "fall_causes": [causes[b] for b in fell],  # client.sim.falls, one per fell_objects
            "disturbed": len(disturbed),
            "target_moved_mm": outcome.target_moved_m * 1e3 if outcome.target_moved_m is not None else None,
            "steadied": cell.steadied - steadied_before,  # rolling objects stopped after the attempt
            **execution_columns(execution, names_by_body),
            "disturbed_by_arm": sum(b in arm_touched for b in disturbed),
            **(search.columns() if search is not None else {}),
            "remaining": len(cell.placed),
            "pick": planned.extra.get("pick", -1),
            "next_object_after_failure": after_failure is not None,
            "pick_order": planned.extra.get("pick_order", []),
            "position": [float(v) for v in grasp.T_world_grasp.translation],
            "quat_xyzw": [float(v) for v in grasp.T_world_grasp.quat_xyzw()],
        }
        result.rows.append(row)
        if image_dir is not None:
            save_grasp_image(
                image_dir / f"{planner_name}_round{round_index:03d}_attempt{result.attempts:02d}.png",
                observation,
                grasp,
                f"{planner_name} round {round_index} attempt {result.attempts}: {outcome.outcome} ({target_name})",
            )
        result.attempts += 1
        result.fell += len(fell)
        result.disturbed += len(disturbed)
        result.unreachable += outcome.outcome == "unreachable"
        if outcome.success:
            result.successes += 1
            result.cleared += len(outcome.held)
            consecutive_failures = 0
            failed_centroid = None
        else:
            consecutive_failures += 1
            failed_centroid = segment_centroid(planned, grasp.object_id)
            if consecutive_failures >= 2:
                result.end = "two_failures"
                break
    result.left = [o.spec.name for o in cell.placed]
    result.round_s = time.perf_counter() - start
    return result


# --------------------------------------------------------------------------- images


# Figures are made with matplotlib's object API (``Figure`` and its Agg canvas, chosen by
# ``savefig``), not pyplot: no global backend to switch and no figure registry to close.


def save_grasp_image(path: Path, observation: Observation, grasp: PlannedGrasp, title: str) -> None:
    """The rendered RGB with the gripper drawn at the grasp: fingers (pad faces at the
    planned width), palm, and the approach from the pre-grasp."""
    frame = observation.frame
    half = grasp.width / 2
    L = g.finger_length
    # Segments in the grasp frame (x approach, y closing): two fingers, the palm, the approach.
    segments = [
        ((0, -half, 0), (-L, -half, 0)),
        ((0, half, 0), (-L, half, 0)),
        ((-L, -half - g.finger_thickness, 0), (-L, half + g.finger_thickness, 0)),
        ((-L - PREGRASP_DISTANCE, 0, 0), (-L, 0, 0)),
    ]
    T_camera_world = np.linalg.inv(frame.T_world_camera)
    fig = Figure(figsize=(6.4, 4.8), dpi=100)
    ax = fig.subplots()
    ax.imshow(frame.rgb)
    for (a, b), color in zip(segments, ("lime", "lime", "lime", "red"), strict=True):
        pts = grasp.T_world_grasp.apply(np.array([a, b], dtype=float))
        cam = pts @ T_camera_world[:3, :3].T + T_camera_world[:3, 3]
        if (cam[:, 2] <= 0).any():
            continue
        uv = frame.intrinsics.project(cam)
        ax.plot(uv[:, 0], uv[:, 1], color=color, linewidth=2)
    centre = grasp.T_world_grasp.translation @ T_camera_world[:3, :3].T + T_camera_world[:3, 3]
    u, v = frame.intrinsics.project(centre[None])[0]
    ax.plot([u], [v], "o", color="yellow", markersize=4)
    ax.set_xlim(0, frame.intrinsics.width)
    ax.set_ylim(frame.intrinsics.height, 0)
    ax.set_title(title, fontsize=8)
    ax.axis("off")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")


# --------------------------------------------------------------------------- summary


def _stats(values: Sequence[float]) -> dict[str, float]:
    if not values:
        return {"median": float("nan"), "p90": float("nan"), "mean": float("nan")}
    a = np.asarray(values, dtype=float)
    return {"median": float(np.median(a)), "p90": float(np.percentile(a, 90)), "mean": float(a.mean())}


def wilson_ci95(successes: int, trials: int) -> tuple[float, float]:
    """The Wilson score interval (95%) of a success rate; (nan, nan) with no trials."""
    if trials == 0:
        return (float("nan"), float("nan"))
    interval = binomtest(successes, trials).proportion_ci(confidence_level=0.95, method="wilson")
    return (float(interval.low), float(interval.high))


def rate_with_interval(successes: int, trials: int, empty: str = "-") -> str:
    """``successes`` of ``trials`` as "51.9% (28/54) [38.9, 64.6]", with the 95% Wilson
    interval; ``empty`` with no trials."""
    if not trials:
        return empty
    low, high = wilson_ci95(successes, trials)
    return f"{100 * successes / trials:.1f}% ({successes}/{trials}) [{100 * low:.1f}, {100 * high:.1f}]"


def rates(placed: int, cleared: int, attempts: int, successes: int) -> dict[str, Any]:
    """Counts, success of attempts and completion of placed objects, each with its 95% interval."""
    return {
        "objects_placed": placed,
        "objects_cleared": cleared,
        "attempts": attempts,
        "successes": successes,
        "success_rate": successes / attempts if attempts else float("nan"),
        "success_ci95": wilson_ci95(successes, attempts),
        "completion_rate": cleared / placed if placed else float("nan"),
        "completion_ci95": wilson_ci95(cleared, placed),
    }


def _success_of(outcomes: Sequence[bool]) -> dict[str, Any]:
    """Attempts, successes, their rate and its 95% Wilson interval."""
    return {
        "attempts": len(outcomes),
        "successes": sum(outcomes),
        "success_rate": sum(outcomes) / len(outcomes) if outcomes else float("nan"),
        "success_ci95": wilson_ci95(sum(outcomes), len(outcomes)),
    }


# The attempts' split by the grasp's planned opening (m): label -> upper edge (the last open).
OPENING_BINS: dict[str, float] = {"under 5.2 cm": 0.052, "5.2-5.5 cm": 0.055, "5.5 cm or more": float("inf")}


def opening_bin(width: float) -> str:
    """The ``OPENING_BINS`` label of a grasp opening (m)."""
    return next(label for label, upper in OPENING_BINS.items() if width < upper)


def split_by_width(rounds: list[RoundResult], widths: dict[str, float], opening: float) -> dict[str, dict[str, Any]]:
    """The rates on the objects that fit the opening (narrowest width <= ``opening``) and
    what happened on the ones that do not: attempts aimed at them all fail or are
    refused, so the figure there is how many rounds offered them an attempt that failed."""
    fits = {name for name, w in widths.items() if w <= opening}
    # Only the pool's objects have a width: an on_base scene's base box is in neither split.
    wide = {name for name, w in widths.items() if w > opening}
    placed = cleared = attempts = successes = 0
    wide_attempts = wide_failures = wide_rounds = wide_rounds_failed = 0
    # Attempts on fitting objects by the pose they were in: narrow enough for level jaws
    # (from above), or only across a tilted line (an object lying on its narrowest side).
    by_pose: dict[str, list[bool]] = {"from_above": [], "tilted_only": []}
    # ... and by whether the plan saw the target whole (one segment) or cut into pieces
    by_segments: dict[str, list[bool]] = {"whole": [], "in_pieces": []}
    # ... and by the grasp's opening: how near the limit of the gripper it was planned
    by_opening: dict[str, list[bool]] = {label: [] for label in OPENING_BINS}
    for r in rounds:
        placed += sum(name in fits for name in r.objects)
        failed_on_wide = False
        for row in r.rows:
            if "outcome" not in row:
                continue
            cleared += sum(name in fits for name in row["held"])
            if row["object"] in fits:
                attempts += 1
                successes += bool(row["success"])
                if row.get("width_from_above") is not None:
                    pose = "from_above" if row["width_from_above"] <= opening else "tilted_only"
                    by_pose[pose].append(bool(row["success"]))
                if row.get("target_segments"):
                    by_segments["whole" if row["target_segments"] == 1 else "in_pieces"].append(bool(row["success"]))
                if row.get("width") is not None:
                    by_opening[opening_bin(row["width"])].append(bool(row["success"]))
            elif row["object"] in wide:
                wide_attempts += 1
                wide_failures += not row["success"]
                failed_on_wide |= not row["success"]
        if any(name in wide for name in r.objects):
            wide_rounds += 1
            wide_rounds_failed += failed_on_wide
    return {
        "fits": rates(placed, cleared, attempts, successes),
        "fits_by_pose": {pose: _success_of(outcomes) for pose, outcomes in by_pose.items()},
        "fits_by_segments": {kind: _success_of(outcomes) for kind, outcomes in by_segments.items()},
        "fits_by_opening": {label: _success_of(outcomes) for label, outcomes in by_opening.items()},
        "wider": {
            "rounds": wide_rounds,
            "attempts": wide_attempts,
            "failed_attempts": wide_failures,
            "rounds_with_a_failed_attempt": wide_rounds_failed,
            "failed_round_rate": wide_rounds_failed / wide_rounds if wide_rounds else float("nan"),
            "failed_round_ci95": wilson_ci95(wide_rounds_failed, wide_rounds),
        },
    }


def _attempt_split_table(
    summary: Mapping[str, Mapping[str, Any]], caption: str, key: str, columns: Mapping[str, str]
) -> list[str]:
    """Markdown lines: each planner's success on the fitting objects' attempts, split by
    ``by_width[key]``'s groups (``columns``: group -> header)."""
    lines = ["", caption, "", "| planner | " + " | ".join(f"{h}: success" for h in columns.values()) + " |"]
    lines.append("|---|" + "---:|" * len(columns))
    for name, m in summary.items():
        cells = [
            f"{_pct(x['success_rate'])} ({x['successes']}/{x['attempts']}) {_ci(x['success_ci95'])}"
            for x in (m["by_width"][key][group] for group in columns)
        ]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines


def summarize(
    rounds: list[RoundResult], widths: dict[str, float] | None = None, opening: float = g.max_width
) -> dict[str, dict[str, Any]]:
    """Per planner. ``widths``: object name -> narrowest width (m), for the fits / wider split."""
    summary: dict[str, dict[str, Any]] = {}
    for name in dict.fromkeys(r.planner for r in rounds):
        mine = [r for r in rounds if r.planner == name]
        rows = [row for r in mine for row in r.rows if "outcome" in row]
        attempts, successes = sum(r.attempts for r in mine), sum(r.successes for r in mine)
        placed, cleared = sum(r.placed for r in mine), sum(r.cleared for r in mine)
        outcomes: dict[str, int] = {}
        for row in rows:
            outcomes[row["outcome"]] = outcomes.get(row["outcome"], 0) + 1
        ends: dict[str, int] = {}
        for r in mine:
            ends[r.end] = ends.get(r.end, 0) + 1
        no_grasp_why = dict(Counter(code for r in mine for code in r.no_grasp_why))
        summary[name] = {
            "rounds": len(mine),
            **rates(placed, cleared, attempts, successes),
            "attempts_per_object": attempts / placed if placed else float("nan"),
            "plan_ms": _stats([row["plan_ms"] for row in rows]),
            "service_ms": _stats([row["service_ms"] for row in rows]),
            "candidates_scored": _stats(
                [row["candidates_scored"] for row in rows if row.get("candidates_scored") is not None]
            ),
            "execute_s": _stats([row["execute_s"] for row in rows]),
            "round_s": _stats([r.round_s for r in mine]),
            "fell": sum(r.fell for r in mine),
            "rounds_with_a_fall": sum(r.fell > 0 for r in mine),
            "next_object_after_failure": sum(bool(row.get("next_object_after_failure")) for row in rows),
            "fall_causes": dict(Counter(cause for row in rows for cause in row.get("fall_causes", []))),
            "fell_by_kind": dict(Counter(kind for row in rows for kind in row.get("fell_kinds", []))),
            "attempts_by_kind": dict(Counter(row["object_kind"] for row in rows if row.get("object_kind"))),
            "successes_by_kind": dict(
                Counter(row["object_kind"] for row in rows if row.get("object_kind") and row["success"])
            ),
            "disturbed": sum(r.disturbed for r in mine),
            "fell_per_attempt": sum(r.fell for r in mine) / attempts if attempts else float("nan"),
            "disturbed_per_attempt": sum(r.disturbed for r in mine) / attempts if attempts else float("nan"),
            "unreachable": sum(r.unreachable for r in mine),
            "unreachable_rate": sum(r.unreachable for r in mine) / attempts if attempts else float("nan"),
            "unreachable_ci95": wilson_ci95(sum(r.unreachable for r in mine), attempts),
            "execution": execution_summary(rows),
            "target_moved_mm": _stats(
                [row["target_moved_mm"] for row in rows if row.get("target_moved_mm") is not None]
            ),
            "target_moved_over_5mm": sum((row.get("target_moved_mm") or 0.0) > 5.0 for row in rows),
            "steadied": sum(row.get("steadied", 0) for row in rows),
            "outcomes": outcomes,
            "round_ends": ends,
            "no_grasp_why": no_grasp_why,
            "per_object": per_object(mine),
        }
        if widths:
            summary[name]["by_width"] = split_by_width(mine, widths, opening)
    return summary


EXECUTION_COLUMNS = ("pose_error_mm", "pose_error_deg", "ik_residual_mm", "ik_residual_deg", "joint_limit_margin_deg")


def execution_summary(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Arm mode: median / p90 / mean of each execution column over the attempts that have it,
    how many attempts arm links touched another object in, and the disturbed objects among those."""
    summary: dict[str, Any] = {
        column: _stats([row[column] for row in rows if row.get(column) is not None]) for column in EXECUTION_COLUMNS
    }
    summary["attempts_at_the_grasp"] = sum(row.get("pose_error_mm") is not None for row in rows)
    summary["off_pose"] = sum(row.get("outcome") == "off_pose" for row in rows)
    summary["attempts_with_arm_contact"] = sum(bool(row.get("arm_contacts")) for row in rows)
    summary["disturbed_by_arm"] = sum(int(row.get("disturbed_by_arm", 0)) for row in rows)
    summary["on_a_fallback_grasp"] = sum(bool(row.get("fallback")) for row in rows)
    summary["grasps_tried"] = _stats([row["grasps_tried"] for row in rows if "grasps_tried" in row])
    summary["ik_tries_max"] = max((int(row["ik_tries"]) for row in rows if "ik_tries" in row), default=0)
    summary["reach_failures"] = dict(sum((Counter(row.get("reach_failures", {})) for row in rows), Counter()))
    return summary


def per_object(rounds: list[RoundResult]) -> dict[str, dict[str, int]]:
    """Per object type: placed, cleared, attempts aimed at it, successes among those."""
    table: dict[str, dict[str, int]] = {}
    for r in rounds:
        for name in r.objects:
            table.setdefault(name, {"placed": 0, "cleared": 0, "attempts": 0, "successes": 0})["placed"] += 1
        for row in r.rows:
            if "outcome" not in row:
                continue
            for name in row["held"]:
                table.setdefault(name, {"placed": 0, "cleared": 0, "attempts": 0, "successes": 0})["cleared"] += 1
            if row["object"] is not None:
                entry = table.setdefault(row["object"], {"placed": 0, "cleared": 0, "attempts": 0, "successes": 0})
                entry["attempts"] += 1
                entry["successes"] += bool(row["success"])
    return dict(sorted(table.items()))


def _pct(value: float) -> str:
    return "-" if value != value else f"{value:.1%}"


def _ci(interval: tuple[float, float] | list[float]) -> str:
    low, high = interval
    return "" if low != low else f"[{low:.1%}, {high:.1%}]"


def to_markdown(summary: dict[str, dict[str, Any]], settings: dict[str, Any]) -> str:
    s = settings
    lines = [
        f"## graspd bench sim: {s['scene']}, {s['rounds']} rounds, seed {s['seed']}, {s['gripper']} gripper",
        "",
        f"Objects: {s['object_set']}"
        + (f" ({s['pool_size']} types)" if s["pool_size"] else "")
        + f", {s['objects_per_scene']} per scene (pile/packed/stacked); "
        f"depth noise {s['depth_noise_std']} m; "
        f"{'colours sent' if s.get('rgb') else 'points only (no colours)'}; transport {s['transport']}"
        + (f"; options added to every plan: `{json.dumps(s['plan_options'])}`" if s.get("plan_options") else "")
        + ".",
        "",
        "Rates with their 95% Wilson intervals.",
        "",
        "| " + " | ".join(SUMMARY_COLUMNS) + " |",
        "|---|" + "---:|" * (len(SUMMARY_COLUMNS) - 1),
    ]
    for name, m in summary.items():
        cells = [
            name,
            m["rounds"],
            m["objects_placed"],
            m["attempts"],
            f"{m['success_rate']:.1%} ({m['successes']}/{m['attempts']}) {_ci(m['success_ci95'])}",
            f"{m['completion_rate']:.1%} ({m['objects_cleared']}/{m['objects_placed']}) {_ci(m['completion_ci95'])}",
            f"{m['attempts_per_object']:.2f}",
            f"{m['plan_ms']['median']:.0f} / {m['plan_ms']['p90']:.0f}",
            f"{m['round_s']['median']:.1f}",
            m["fell"],
            m["disturbed"],
            f"{m['unreachable']} ({m['unreachable_rate']:.0%}) {_ci(m['unreachable_ci95'])}",
        ]
        lines.append("| " + " | ".join(str(cell) for cell in cells) + " |")
    scored = {name: m["candidates_scored"] for name, m in summary.items() if "candidates_scored" in m}
    if any(np.isfinite(c["median"]) for c in scored.values()):
        lines += [
            "",
            "Candidates the service checked and scored per plan, and its own plan time (ms), medians / p90:",
            "",
        ]
        lines += [
            f"- {name}: {c['median']:.0f} / {c['p90']:.0f} candidates; "
            f"{summary[name]['service_ms']['median']:.0f} / {summary[name]['service_ms']['p90']:.0f} ms"
            for name, c in scored.items()
        ]
    if any("by_width" in m for m in summary.values()):
        lines += [
            "",
            f"By the objects' narrowest width (convex hull, every direction) against the "
            f"{g.max_width * 100:.2f} cm opening:",
            "",
            "| planner | fits: success | fits: completion | wider: rounds with a failed attempt | wider: attempts |",
            "|---|---:|---:|---:|---:|",
        ]
        for name, m in summary.items():
            f, w = m["by_width"]["fits"], m["by_width"]["wider"]
            lines.append(
                f"| {name} | {_pct(f['success_rate'])} ({f['successes']}/{f['attempts']}) {_ci(f['success_ci95'])} "
                f"| {_pct(f['completion_rate'])} ({f['objects_cleared']}/{f['objects_placed']}) "
                f"{_ci(f['completion_ci95'])} | {_pct(w['failed_round_rate'])} "
                f"({w['rounds_with_a_failed_attempt']}/{w['rounds']}) {_ci(w['failed_round_ci95'])} "
                f"| {w['attempts']} |"
            )
        lines += _attempt_split_table(
            summary,
            "Attempts on the objects that fit, by their pose at the attempt: narrow enough for level jaws "
            "(`width_from_above` within the opening), or only across a tilted line:",
            "fits_by_pose",
            {"from_above": "fits from above", "tilted_only": "fits only tilted"},
        )
        lines += _attempt_split_table(
            summary,
            "Attempts on the objects that fit, by how the plan segmented the target: whole (one segment holds "
            "20% or more of its observed points) or in pieces (two or more do):",
            "fits_by_segments",
            {"whole": "whole", "in_pieces": "in pieces"},
        )
        lines += _attempt_split_table(
            summary,
            f"Attempts on the objects that fit, by the grasp's planned opening (the gripper opens "
            f"{100 * g.max_width:.2f} cm):",
            "fits_by_opening",
            {label: label for label in OPENING_BINS},
        )
    measured = {name: m["execution"] for name, m in summary.items() if m["execution"]["attempts_at_the_grasp"]}
    if measured:
        lines += [
            "",
            "Arm execution (median / p90): the grasp frame the hand reached right before closing against the "
            "planned one, over the attempts that got there; the IK solution's residual at the grasp and its "
            "smallest joint-limit margin; attempts in which arm links (shoulder to wrist) touched another object, "
            "and the disturbed objects among those:",
            "",
            "| planner | at the grasp | pose error mm | pose error deg | IK residual mm | IK residual deg "
            "| joint-limit margin deg | attempts with arm contact | disturbed by the arm |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for name, e in measured.items():
            cells = [f"{e[c]['median']:.2f} / {e[c]['p90']:.2f}" for c in EXECUTION_COLUMNS]
            lines.append(
                f"| {name} | {e['attempts_at_the_grasp']} | "
                + " | ".join(cells)
                + f" | {e['attempts_with_arm_contact']} | {e['disturbed_by_arm']} |"
            )
        lines += [""]
        for name, e in measured.items():
            failures = ", ".join(f"{k} {v}" for k, v in sorted(e.get("reach_failures", {}).items())) or "none"
            lines.append(
                f"- {name}: {e['on_a_fallback_grasp']} attempts executed a fallback grasp (the planner's choice out "
                f"of reach); {e['off_pose']} backed off the grasp (off the plan by more than the tolerance); "
                f"motion plans that failed: {failures}; at most {e['ik_tries_max']} motion plans in one attempt"
            )
    lines += [
        "",
        "How far the target moved between the observation and the closing (centre of mass, mm; "
        "an object still rolling when observed, or pushed on the way):",
        "",
    ]
    for name, m in summary.items():
        moved = m["target_moved_mm"]
        lines.append(
            f"- {name}: median {moved['median']:.1f}, p90 {moved['p90']:.1f}; "
            f"{m['target_moved_over_5mm']} attempts more than 5 mm; "
            f"{m['steadied']} objects still rolling after an attempt were stopped"
        )
    if any(m["fell"] for m in summary.values()):
        lines += ["", "Objects that fell, by cause (client/sim/falls.py), and rounds with a fall:", ""]
        for name, m in summary.items():
            causes = ", ".join(f"{c} {m['fall_causes'][c]}" for c in falls.FALL_CAUSES if m["fall_causes"].get(c))
            kinds = ", ".join(f"{k} {n}" for k, n in sorted(m.get("fell_by_kind", {}).items()))
            lines.append(
                f"- {name}: {m['fell']} fell ({causes or 'none'}; what fell: {kinds or 'none'}); "
                f"{m['rounds_with_a_fall']} of {m['rounds']} rounds"
            )
    if any(m["next_object_after_failure"] for m in summary.values()):
        lines += [""] + [
            f"- {name}: {m['next_object_after_failure']} attempts took the next safe object after a failure"
            for name, m in summary.items()
            if m["next_object_after_failure"]
        ]
    lines += ["", "Successes / attempts by the target's kind (`client.sim.assets.ObjectKind`):", ""]
    for name, m in summary.items():
        by_kind = m.get("attempts_by_kind", {})
        kinds = ", ".join(f"{k} {m['successes_by_kind'].get(k, 0)}/{n}" for k, n in sorted(by_kind.items()))
        lines.append(f"- {name}: {kinds or 'none'}")
    lines += ["", "Outcomes and how rounds ended:", ""]
    for name, m in summary.items():
        outcomes = ", ".join(f"{k} {v}" for k, v in sorted(m["outcomes"].items()))
        ends = ", ".join(f"{k} {v}" for k, v in sorted(m["round_ends"].items()))
        why = ", ".join(f"{k} {v}" for k, v in sorted(m.get("no_grasp_why", {}).items()))
        lines.append(
            f"- {name}: attempts: {outcomes or 'none'}; rounds: {ends}" + (f" (no grasp: {why})" if why else "")
        )
    names = list(summary)
    objects = sorted({o for m in summary.values() for o in m["per_object"]})
    if objects and len(objects) <= 60:
        lines += ["", "Per object: successes / attempts aimed at it, cleared / placed:", ""]
        lines += ["| object | " + " | ".join(names) + " |", "|---|" + "---:|" * len(names)]
        for obj in objects:
            cells = []
            for name in names:
                e = summary[name]["per_object"].get(obj, {"placed": 0, "cleared": 0, "attempts": 0, "successes": 0})
                cells.append(f"{e['successes']}/{e['attempts']}, {e['cleared']}/{e['placed']}")
            lines.append(f"| {obj} | " + " | ".join(cells) + " |")
    lines += ["", f"Machine: {s['machine']}"]
    return "\n".join(lines) + "\n"


def plot(summary: dict[str, dict[str, Any]], rounds: list[RoundResult], out: Path, scene: str) -> None:
    names = list(summary)
    x = np.arange(len(names))
    panels = 4 if scene == "stacked" else 3
    fig = Figure(figsize=(4.2 * panels, 3.6))
    axes = fig.subplots(1, panels)
    axes[0].bar(x - 0.2, [summary[n]["success_rate"] for n in names], 0.4, label="success rate")
    axes[0].bar(x + 0.2, [summary[n]["completion_rate"] for n in names], 0.4, label="completion rate")
    axes[0].set_ylim(0, 1.05)
    axes[0].set_title("rates")
    axes[0].legend(fontsize=8)
    axes[1].bar(x, [summary[n]["attempts_per_object"] for n in names], 0.5, color="tab:gray")
    axes[1].set_title("attempts per object")
    bottom = np.zeros(len(names))
    colors = {
        "success": "tab:green",
        "slipped": "tab:orange",
        "collision": "tab:red",
        "unreachable": "tab:purple",
        "off_pose": "tab:brown",
    }
    for outcome, color in colors.items():
        counts = np.array([summary[n]["outcomes"].get(outcome, 0) / max(summary[n]["attempts"], 1) for n in names])
        axes[2].bar(x, counts, 0.5, bottom=bottom, color=color, label=outcome)
        bottom += counts
    axes[2].set_ylim(0, 1.05)
    axes[2].set_title("outcome per attempt (unreachable = IK)")
    axes[2].legend(fontsize=7)
    if scene == "stacked":
        axes[3].bar(x - 0.2, [summary[n]["fell_per_attempt"] for n in names], 0.4, label="fell")
        axes[3].bar(x + 0.2, [summary[n]["disturbed_per_attempt"] for n in names], 0.4, label="disturbed (> 2 cm)")
        axes[3].set_title("other objects per pick")
        axes[3].legend(fontsize=8)
    for ax in axes:
        ax.set_xticks(x, names)
    fig.suptitle(f"graspd bench sim: {scene}")
    fig.tight_layout()
    fig.savefig(out / "summary.png", dpi=100)

    fig = Figure(figsize=(9, 3.6))
    axes = fig.subplots(1, 2)
    plan_ms = [
        [row["plan_ms"] for r in rounds if r.planner == n for row in r.rows if "plan_ms" in row] or [np.nan]
        for n in names
    ]
    round_s = [[r.round_s for r in rounds if r.planner == n] or [np.nan] for n in names]
    axes[0].boxplot(plan_ms, tick_labels=names)
    axes[0].set_title("time per plan (ms, round trip)")
    axes[1].boxplot(round_s, tick_labels=names)
    axes[1].set_title("time per round (s, wall)")
    fig.tight_layout()
    fig.savefig(out / "timing.png", dpi=100)


# --------------------------------------------------------------------------- CLI


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--scene", choices=SCENES, default="single", help="scene type")
    parser.add_argument("--rounds", type=int, default=10, help="rounds per planner")
    parser.add_argument("--seed", type=int, default=0, help="seeds every scene and planner choice")
    parser.add_argument("--out", type=Path, default=Path("bench-out/sim"), help="output folder")
    parser.add_argument("--planners", default="default,random", help="comma separated, from: " + ", ".join(PLANNERS))
    parser.add_argument(
        "--gripper",
        choices=("floating", "arm"),
        default="floating",
        help="floating Baxter gripper (no IK) or the whole robot",
    )
    parser.add_argument("--http", default=None, help="base URL of a running graspd (REST), http:// or https://")
    parser.add_argument("--grpc", default=None, help="host:port of a running graspd (gRPC)")
    parser.add_argument(
        "--transport",
        choices=("grpc", "rest"),
        default="grpc",
        help="with a started or given server, which transport to plan over",
    )
    parser.add_argument(
        "--objects",
        type=Path,
        default=None,
        help="folder of *.urdf (or *.obj / *.stl meshes, m) to use as the object set",
    )
    parser.add_argument(
        "--object-set",
        choices=("held_out", "train", "all"),
        default=None,
        help="built-in objects (default: held_out for single, else all)",
    )
    parser.add_argument(
        "--family",
        default=None,
        help="object families (client.sim.families), comma-separated, or 'held_out' / 'train': "
        "the generalisation benchmark (held_out = families no model was trained on)",
    )
    parser.add_argument(
        "--objects-per-scene",
        type=parse_objects_per_scene,
        default=(5, 5),
        help="for pile / packed / stacked: N, or LO-HI drawn per round (the same for every planner)",
    )
    parser.add_argument(
        "--plan-options",
        type=json.loads,
        default={},
        help='JSON options added to every planner\'s requests, e.g. \'{"decline": {"min_p_success": 0}}\' '
        "(a planner's own options win where both set a key)",
    )
    parser.add_argument(
        "--reach-limit",
        choices=("auto", "baxter", "none"),
        default="auto",
        help="the reach limit every plan asks for (options.sampling approach cone and reachable box): "
        "baxter = the arm's measured one (client.sim.simulation.BAXTER_REACH), auto = baxter with "
        "--gripper arm and none with the floating gripper",
    )
    parser.add_argument("--depth-noise", type=float, default=0.0, help="gaussian depth noise std, m (0 = none)")
    parser.add_argument(
        "--color-noise", type=float, default=0.0, help="gaussian noise std on each colour channel, [0, 1] units"
    )
    parser.add_argument(
        "--rgb",
        action="store_true",
        help="send the view's colours with the points (the service's segmentation uses them; "
        "off: geometry only, as the benchmarks were measured before)",
    )
    parser.add_argument(
        "--max-points", type=int, default=100_000, help="thin the cloud to at most this many points before sending"
    )
    parser.add_argument("--max-attempts", type=int, default=None, help="per round (default 2 x objects + 2)")
    parser.add_argument(
        "--reach-grasps",
        type=int,
        default=REACH_GRASPS,
        help="arm mode: the most of a plan's grasps (the choice, then its fallbacks) tried per attempt "
        "until the arm reaches one",
    )
    parser.add_argument("--images", type=int, default=3, help="rounds per planner to save grasp images for")
    parser.add_argument("--timeout", type=float, default=60.0, help="per plan call, s")
    parser.add_argument("--gui", action="store_true", help="PyBullet GUI (needs a display)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument(
        "--resummarize",
        action="store_true",
        help="rewrite --out's summary.md, results.json summary and plots from its results.json; runs nothing",
    )
    creds.add_arguments(parser)
    return parser


def run(args: argparse.Namespace, target: str, credentials: creds.Credentials | None = None) -> dict[str, Any]:
    """Every planner's rounds against the server at ``target``; raises ``PlanError`` when it is not
    ready or refuses ``credentials``."""
    credentials = credentials or creds.Credentials()
    names = [n.strip() for n in args.planners.split(",") if n.strip()]
    unknown = [n for n in names if n not in PLANNERS]
    if unknown:
        raise SystemExit(f"--planners: unknown {unknown}; known: {list(PLANNERS)}")
    pool: tuple[ObjectSpec, ...]
    if sum(x is not None for x in (args.objects, args.object_set, args.family)) > 1:
        raise SystemExit("--objects, --object-set and --family: give one")
    if args.objects is not None:
        pool, set_name = assets.objects_from_folder(args.objects), str(args.objects)
    else:
        pool, set_name = families.object_pool(args.family, args.object_set, args.scene)
    if args.scene == "stacked":
        set_name, pool = "procedural boxes, cylinders and pyramids of random sizes", ()
    meshes = {spec.name: assets.object_trimesh(spec) for spec in pool}
    unusable = [name for name, mesh in meshes.items() if not assets.has_surface(mesh)]
    if unusable:
        print(f"skipping {len(unusable)} objects whose mesh has no finite surface: {unusable}", file=sys.stderr)
        pool = tuple(spec for spec in pool if spec.name not in unusable)
    widths = {spec.name: assets.mesh_narrowest_width(meshes[spec.name]) for spec in pool}
    hulls = {spec.name: meshes[spec.name].convex_hull.vertices for spec in pool}  # trimesh caches the hull
    lo, hi = args.objects_per_scene
    config = CellConfig(
        gripper=args.gripper,
        gui=args.gui,
        depth_noise_std=args.depth_noise,
        color_noise_std=args.color_noise,
        objects_per_scene=lo,
    )
    workspace = config.workspace
    reach = reach_limit_options(args.reach_limit, args.gripper)
    plan_options = with_reach_limit(args.plan_options, reach)
    rounds: list[RoundResult] = []
    with PlanningClient(target, timeout=args.timeout, **credentials.client_kwargs()) as client:
        client.check_ready()
        settings = {
            "scene": args.scene,
            "rounds": args.rounds,
            "seed": args.seed,
            "gripper": args.gripper,
            "planners": names,
            "object_set": set_name,
            "pool_size": len(pool),
            "skipped_objects": unusable,
            "objects": [s.name for s in pool],
            "narrowest_width": widths,
            "held_out": list(assets.HELD_OUT),
            "objects_per_scene": str(lo) if lo == hi else f"{lo}-{hi}",
            "depth_noise_std": args.depth_noise,
            "color_noise_std": args.color_noise,
            "rgb": args.rgb,
            "plan_options": args.plan_options,
            "reach_limit": reach,
            "transport": client.transport,
            "server": client.target,
            "max_points": args.max_points,
            "reach_grasps": args.reach_grasps,
            "cell": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(config).items()},
            "machine": f"{platform.node()} {platform.machine()} cpus={os.cpu_count()}",
        }
        args.out.mkdir(parents=True, exist_ok=True)
        with BaxterCell(config, pool) as cell, open(args.out / "attempts.jsonl", "w") as jsonl:
            bar = tqdm(total=len(names) * args.rounds, disable=args.quiet, desc=f"sim {args.scene}", unit="round")
            for name in names:
                planner = PLANNERS[name][1](client, workspace=workspace, max_points=args.max_points, send_rgb=args.rgb)
                if isinstance(planner, ServicePlanner):
                    planner.options = merged_options(plan_options, planner.options)
                for r in range(args.rounds):
                    image_dir = args.out / "images" if r < args.images else None
                    result = run_round(
                        cell,
                        planner,
                        name,
                        args.scene,
                        r,
                        args.seed,
                        pool,
                        max_attempts=args.max_attempts,
                        image_dir=image_dir,
                        objects_per_scene=args.objects_per_scene,
                        hulls=hulls,
                        reach_grasps=args.reach_grasps,
                    )
                    rounds.append(result)
                    for row in result.rows:
                        jsonl.write(json.dumps(row) + "\n")
                    jsonl.flush()
                    done = [x for x in rounds if x.planner == name]
                    successes, attempts = sum(x.successes for x in done), sum(x.attempts for x in done)
                    cleared, placed = sum(x.cleared for x in done), sum(x.placed for x in done)
                    bar.set_postfix_str(f"{name}: success {successes}/{attempts}, cleared {cleared}/{placed}")
                    bar.update()
                if isinstance(planner, ServicePlanner):
                    settings.setdefault("model_versions", {})[name] = planner.model_versions
            bar.close()
    report, markdown = write_outputs(args.out, rounds, settings)
    print(markdown)
    return report


def write_outputs(out: Path, rounds: list[RoundResult], settings: dict[str, Any]) -> tuple[dict[str, Any], str]:
    """Summarise ``rounds`` and write ``results.json``, ``summary.md`` and the plots to
    ``out``; the report and the markdown."""
    summary = summarize(rounds, settings["narrowest_width"])
    report = {
        "settings": settings,
        "summary": summary,
        "rounds": [{k: v for k, v in asdict(r).items() if k != "rows"} for r in rounds],
        "attempts": [row for r in rounds for row in r.rows],
    }
    (out / "results.json").write_text(json.dumps(report, indent=2, default=float))
    markdown = to_markdown(summary, settings)
    (out / "summary.md").write_text(markdown)
    plot(summary, rounds, out, settings["scene"])
    return report, markdown


def rounds_from_report(report: Mapping[str, Any]) -> list[RoundResult]:
    """The rounds of a ``results.json``, each with its attempt rows again."""
    rows: dict[tuple[str, int], list[dict[str, Any]]] = {}
    for row in report["attempts"]:
        rows.setdefault((row["planner"], int(row["round"])), []).append(row)
    return [RoundResult(**r, rows=rows.get((r["planner"], int(r["round"])), [])) for r in report["rounds"]]


def resummarize(out: Path) -> str:
    """Rewrite ``out``'s summary (``summary.md``, ``results.json``'s summary, the plots) from
    its ``results.json``, running nothing: a run made before a table was added gets it."""
    report = json.loads((out / "results.json").read_text())
    return write_outputs(out, rounds_from_report(report), report["settings"])[1]


def reach_limit_options(choice: str, gripper: str) -> dict[str, Any] | None:
    """The ``options.sampling`` reach limit for ``--reach-limit`` (None: none asked for)."""
    if choice == "baxter" or (choice == "auto" and gripper == "arm"):
        return dict(BAXTER_REACH)
    return None


def merged_options(base: Mapping[str, Any], own: Mapping[str, Any]) -> dict[str, Any]:
    """A planner's request options over the bench's (``--plan-options``, the reach limit): its
    own win, and a group both set (``sampling``, ``decline``, ...) is merged key by key."""
    merged = dict(base)
    for key, value in own.items():
        both = isinstance(value, Mapping) and isinstance(merged.get(key), Mapping)
        merged[key] = {**merged[key], **value} if both else value
    return merged


def with_reach_limit(plan_options: Mapping[str, Any], reach: Mapping[str, Any] | None) -> dict[str, Any]:
    """``plan_options`` with the reach limit under ``sampling`` (what --plan-options sets there wins)."""
    options = dict(plan_options)
    if reach is not None:
        options["sampling"] = {**reach, **options.get("sampling", {})}
    return options


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.resummarize:
        if not (args.out / "results.json").is_file():
            raise SystemExit(f"--resummarize: no {args.out / 'results.json'}")
        print(resummarize(args.out))
        return 0
    if args.rounds < 1:
        raise SystemExit("--rounds must be >= 1")
    if args.reach_grasps < 1:
        raise SystemExit("--reach-grasps must be >= 1")
    given = bool(args.http or args.grpc)
    try:
        # A server started here has no keys or TLS: the credential flags are for a given one.
        credentials = creds.from_arguments(args) if given else creds.Credentials()
    except creds.CredentialsError as exc:
        return creds.fail(PROG, str(exc), 2)
    try:
        if given:
            target = args.grpc if (args.grpc and (args.transport == "grpc" or not args.http)) else args.http
            run(args, target, credentials)
            return 0
        args.out.mkdir(parents=True, exist_ok=True)
        with LocalServer(args.out / "serve.log", extra_args=["--log-level", "warning"]) as server:
            run(args, server.grpc_target if args.transport == "grpc" else server.http_url)
    except PlanError as exc:
        return creds.fail(PROG, creds.describe_failure(exc, credentials), 1)
    return 0
