"""Grasp labels from executed trials: what happens when the gripper closes.

    python -m models.pointnet_grasp.trials --out data/grasp_trials/train.npz --families train \\
        [--objects-per-family N] [--views 4] [--trials-per-view 8] [--workers 2] [--seed 0]

The ranking has to predict the outcome of a grasp, so the labels come from
executing grasps (VGN's and GIGA's self-supervised simulated trials), not only from
the analytic test on the full mesh. (Poses, metrics and the other pieces of the
success model's features are in the table frame: z up, table at z = 0.) Per object (``client.sim.families``) and view:

1. The object dropped in a random pose on the Baxter cell's table
   (``BaxterCell.reset_scene("single")``, settled), one D415 view
   (``BaxterCell.observe``), cropped to the workspace as the benchmark's client does.
2. The service's own stages on it, in-process, as ``plan()`` runs them:
   ``segment_scene`` then ``sample_scene`` (hidden-side completion and the sampler's
   collision-free antipodal candidates). Every candidate is scored analytically
   (``evaluate_grasps``: class, score) and, with the shipped grasp-quality network,
   by the learned and combined scorers, so each trial carries what every scorer
   would have said of it.
3. Trials: the analytic scorer's top grasp of the view, then up to
   ``--trials-per-view`` - 1 more drawn at random from the candidates (those the
   analytic test keeps twice as likely). Each is executed with the benchmark's
   protocol (``BaxterCell.attempt``: pre-grasp 5 cm back, approach, close, lift
   15 cm, carry 30 cm, judge), physics only, from a saved state that is restored
   after it, so every trial of a view starts from the same scene.
4. Labels: ``success``; ``outcome`` (``OUTCOMES``: success, slip = closed on the
   object but did not hold it, miss = closed on nothing, collision = the pre-grasp
   pose touched something); the paper's mu-class from the full mesh as the second
   label (``dataset.mesh_labels``: the closing line ray cast against the mesh in
   its simulated pose).
5. The network's inputs: the closing-region crop of the observed points
   (``crop_observed``, what the shipped network sees) and of the observed points
   plus the inferred hidden sides (``crop_completed``, the completed object the
   sampler uses; neighbours' points included as obstacles see them).

File format (one ``.npz``, rows = trials):

    crop_observed   (M, 256, 3) float32   crop_completed (M, 256, 3) float32
    success (M,) bool     outcome (M,) int64 index into OUTCOMES
    mu_class (M,) int64 1..5 from the mesh (1 = also hard negatives)   hard_negative (M,) bool
    analytic_class (M,) int64 0..5   analytic_score (M,) float32
    learned_score (M,) float32   combined_score (M,) float32 (NaN without the model)
    analytic_top (M,) bool  the view's top analytic grasp    width (M,) float32 m
    approach_z (M,) float32 approach . -z (1 = straight down)  candidates (M,) int64 in the view
    metrics (M, 5) float32 GraspBatch.metrics   rotation (M, 3, 3) float32   position (M, 3) float32 m
    object_top (M,) float32 m   object_bottom (M,) float32 m (success_features.object_bottoms)
    tapers (M, 2) float32 m, pad_fills (M, 2) float32 (success_features.pad_fills)
    object_volume (M,) float32 litres   object_centroid (M, 3) float32 m (success_features.object_solids)
    body_volume (M,) float32 litres   body_centroid (M, 3) float32 m (the same of the object's rigid body:
        object_solids with the scene's bodies, segmentation.body_labels)
    features (M, F) float32 service.pipeline.success_features
    class_probabilities (M, 5) float32 the network's (NaN without it)
    observed_count (M,) int64 observed points in the closing region (0 without the network)
    object_index (M,) int64 into object_names   view_index (M,) int64
    object_names (K,) str   object_family (K,) str   narrowest_width (K,) float32 m (assets.narrowest_width)
    object_mass (K,) float32 kg, the cell's (assets.object_mass; recorded when the file is put together)
    meta () str  JSON: parameters, counts, trials per CPU-second, git commit

Resumable: one shard per object under ``<out>.work/<parameter hash>/``, skipped when
present. Deterministic for a given ``--seed`` on one kind of machine, with any worker
count (physics is deterministic per process; each object's generator is
``default_rng([seed, family, index, view])``). Not across CPUs: the service's float32
GEMMs round by the CPU's kernels, so a few candidates differ; the same command on an
AVX-512 machine gave the same 3,474 / 1,148 trials in count, with a validation success
rate of 90.0% against 89.8%, and a success_mlp retrained on it within 0.003 AUC.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import multiprocessing
import os
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from client.sim import assets, families
from client.sim.assets import ObjectSpec
from client.sim.benchmark import rate_with_interval
from client.sim.simulation import BaxterCell, CellConfig
from client.sim.stack_tops import DOWN_WITHIN_DEG
from models.pointnet_grasp.dataset import MeshOracle, git_commit, mesh_labels
from service.core.arrays import in_box
from service.core.grasp import LEARNED_CLASSES
from service.core.gripper import BAXTER_ELECTRIC
from service.core.params import METRIC_NAMES, Limits, PlanOptions, ScoreParams
from service.core.transform import Transform
from service.pipeline.learned_quality import CROP, closing_region_points, expected_quality
from service.pipeline.run import sample_scene, segment_scene, validate_points
from service.pipeline.scoring import combined_scores, evaluate_grasps, learned_scores
from service.pipeline.success_features import (
    FEATURE_NAMES,
    fingertip_tapers,
    grasp_features,
    object_bottoms,
    object_solids,
    object_tops,
    pad_fills,
    solids_by_body,
)
from service.runtime.model_slots import MODEL_SLOTS, LoadedModels, load_models

OUTCOMES: tuple[str, ...] = ("success", "slip", "miss", "collision")
TrialScene = Literal["single", "on_base"]
TRIAL_SCENES: tuple[TrialScene, ...] = ("single", "on_base")
# Bumped when a shard's fields change, so a resumed run does not mix shards of two layouts.
SHARD_FORMAT = 8


@dataclass(frozen=True)
class TrialParams:
    views: int = 4
    trials_per_view: int = 8
    seed: int = 0
    depth_noise: float = 0.0
    max_points: int = 100_000
    # "single": the object alone on the table; "on_base": resting on a stacked scene's base
    # box (BaxterCell's scene of that name), its grasps sampled with the base as an obstacle.
    scene: TrialScene = "single"

    def digest(self) -> str:
        fields = asdict(self) | {"shard_format": SHARD_FORMAT}
        if self.scene == "single":  # the hash trials had before there was a choice, so their shards resume
            del fields["scene"]
        return hashlib.sha1(json.dumps(fields, sort_keys=True).encode()).hexdigest()[:12]


# --------------------------------------------------------------------------- the object's mesh in the cell


def object_mesh(spec: ObjectSpec) -> tuple[np.ndarray, np.ndarray, bool]:
    """(vertices in the body's link frame, triangles, watertight) of the object's full surface."""
    mesh = assets.object_trimesh(spec)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces), bool(mesh.is_watertight)


# --------------------------------------------------------------------------- one view


def _view_trials(
    cell: BaxterCell,
    spec: ObjectSpec,
    mesh: tuple[np.ndarray, np.ndarray, bool],
    models: LoadedModels,
    params: TrialParams,
    rng: np.random.Generator,
) -> dict[str, np.ndarray] | None:
    placed = cell.reset_scene(params.scene, rng, [spec], index=0)
    body = next((o.body for o in placed if o.spec.name == spec.name), None)
    if body is None:
        return None
    on_base = params.scene == "on_base"
    if on_base and not cell.resting_on(body, next(o.body for o in placed if o.body != body)):
        return None  # it fell off the base: not the case these trials are for
    observation = cell.observe(rng)
    keep = np.flatnonzero(in_box(observation.points, *cell.config.workspace))
    if len(keep) > params.max_points:
        keep = keep[np.sort(rng.choice(len(keep), params.max_points, replace=False))]
    points = observation.points[keep]
    # On a base the colours part the object from the base, as they do for the bench's
    # stacked scenes (--rgb); alone on the table the trials stay geometry-only, as they were.
    rgb = observation.rgb[keep] if on_base and observation.rgb is not None else None
    options = PlanOptions(frame="base", camera_pose=observation.T_world_camera, seed=int(rng.integers(2**31 - 1)))
    try:
        scene = segment_scene(validate_points(points, Limits()), options, rgb=rgb)
    except ValueError:  # no table found, too few points: nothing the service could plan on
        return None
    if not scene.objects:
        return None
    only = None
    if on_base:  # the segment nearest the object's centre of mass; the base's grasps are not these trials'
        position = scene.T_table_cloud.apply(np.asarray(cell.p.getBasePositionAndOrientation(body)[0])[None])[0]
        only = min(scene.objects, key=lambda o: float(np.linalg.norm(o.centroid - position))).id
    sampled = sample_scene(scene, options, np.random.default_rng(options.seed), only=only)
    candidates = sampled.candidates
    if len(candidates) == 0:
        return None
    gripper, score_params = options.gripper, ScoreParams()
    scored = evaluate_grasps(candidates, sampled.grasp_objects, gripper, score_params)
    n = len(scored)
    learned = np.full(n, np.nan, np.float32)
    combined = np.full(n, np.nan, np.float32)
    probabilities = np.full((n, LEARNED_CLASSES), np.nan)
    counts = np.zeros(n, np.int64)
    if models.grasp_quality is not None:
        probabilities, counts = learned_scores(scored, scene.object_points, gripper, models.grasp_quality)
        expected = expected_quality(probabilities)
        learned = np.where(counts > 0, expected, np.nan).astype(np.float32)  # no crop: the learned scorer drops it
        combined = combined_scores(scored.metrics, expected, score_params.weights).astype(np.float32)

    # The trials: the analytic top grasp (the first of the highest force-closure score, as
    # rank_grasps orders them), then a random draw (force-closure ones twice as likely).
    chosen: list[int] = []
    closing = np.flatnonzero(scored.quality_classes > 0)
    if len(closing):
        chosen.append(int(closing[np.argmax(scored.scores[closing])]))
    weights_draw = np.where(scored.quality_classes > 0, 2.0, 1.0)
    weights_draw[chosen] = 0.0
    extra = min(params.trials_per_view - len(chosen), int((weights_draw > 0).sum()))
    if extra > 0:
        chosen += rng.choice(n, extra, replace=False, p=weights_draw / weights_draw.sum()).tolist()
    rows = np.asarray(chosen, dtype=np.int64)
    trials = scored[rows]

    T_cloud_table = scene.T_table_cloud.inverse()
    world = trials.transformed(T_cloud_table.rotation.as_matrix(), T_cloud_table.translation)
    outcome = np.zeros(len(rows), np.int64)
    grasps = [Transform(Rotation.from_matrix(world.rotation_matrices[i]), world.positions[i]) for i in range(len(rows))]
    for i, result in enumerate(cell.attempt_each(grasps, [body] * len(rows))):
        if result.outcome == "collision":
            outcome[i] = OUTCOMES.index("collision")
        elif result.success:
            outcome[i] = OUTCOMES.index("success")
        else:
            outcome[i] = OUTCOMES.index("slip" if result.closed_on else "miss")

    # The second label: the paper's mu-class on the full mesh, where the object lies (table frame).
    vertices, triangles, watertight = mesh
    T_table_link = scene.T_table_cloud * cell.link_pose(body)
    oracle = MeshOracle(T_table_link.apply(vertices), triangles, watertight)
    mu_class, _, hard = mesh_labels(oracle, trials, score_params.friction_grid)

    completed = np.concatenate([o.points for o in sampled.grasp_objects])
    tops = object_tops(trials, sampled.grasp_objects)
    bottoms = object_bottoms(trials, sampled.grasp_objects)
    tapers = fingertip_tapers(trials, sampled.grasp_objects, gripper)
    fills = pad_fills(trials, sampled.grasp_objects, gripper)
    volumes, centroids = object_solids(trials, sampled.grasp_objects)
    body_volumes, body_centroids = solids_by_body(trials, sampled.grasp_objects, scene.bodies, (volumes, centroids))
    crop_observed, _ = closing_region_points(scene.object_points, trials, gripper)
    crop_completed, _ = closing_region_points(completed, trials, gripper)
    return {
        "crop_observed": crop_observed,
        "crop_completed": crop_completed,
        "success": outcome == 0,
        "outcome": outcome,
        "mu_class": mu_class,
        "hard_negative": hard,
        "analytic_class": trials.quality_classes.astype(np.int64),
        "analytic_score": trials.scores.astype(np.float32),
        "learned_score": learned[rows],
        "combined_score": combined[rows],
        "analytic_top": np.arange(len(rows)) < (1 if len(closing) else 0),
        "width": trials.widths.astype(np.float32),
        "approach_z": (-trials.rotation_matrices[:, 2, 0]).astype(np.float32),
        "candidates": np.full(len(rows), n, np.int64),
        # The raw pieces of the success model's features (table frame), and the features themselves.
        "metrics": trials.metrics.astype(np.float32),
        "rotation": trials.rotation_matrices.astype(np.float32),
        "position": trials.positions.astype(np.float32),
        "object_top": tops.astype(np.float32),
        "object_bottom": bottoms.astype(np.float32),
        "tapers": tapers.astype(np.float32),
        "pad_fills": fills.astype(np.float32),
        "object_volume": volumes.astype(np.float32),
        "object_centroid": centroids.astype(np.float32),
        "body_volume": body_volumes.astype(np.float32),
        "body_centroid": body_centroids.astype(np.float32),
        "features": grasp_features(
            trials,
            sampled.grasp_objects,
            gripper,
            tops,
            tapers,
            (volumes, centroids),
            body_solids=(body_volumes, body_centroids),
            fills=fills,
            bottoms=bottoms,
        ),
        "class_probabilities": probabilities[rows].astype(np.float32),
        "observed_count": counts[rows].astype(np.int64),
    }


FIELDS = (
    "crop_observed",
    "crop_completed",
    "success",
    "outcome",
    "mu_class",
    "hard_negative",
    "analytic_class",
    "analytic_score",
    "learned_score",
    "combined_score",
    "analytic_top",
    "width",
    "approach_z",
    "candidates",
    "metrics",
    "rotation",
    "position",
    "object_top",
    "object_bottom",
    "tapers",
    "pad_fills",
    "object_volume",
    "object_centroid",
    "body_volume",
    "body_centroid",
    "features",
    "class_probabilities",
    "observed_count",
    "view_index",
)


def empty_trials() -> dict[str, np.ndarray]:
    shapes: dict[str, tuple[tuple[int, ...], Any]] = {
        "crop_observed": ((0, CROP.num_points, 3), np.float32),
        "crop_completed": ((0, CROP.num_points, 3), np.float32),
        "success": ((0,), bool),
        "hard_negative": ((0,), bool),
        "analytic_top": ((0,), bool),
        "analytic_score": ((0,), np.float32),
        "learned_score": ((0,), np.float32),
        "combined_score": ((0,), np.float32),
        "width": ((0,), np.float32),
        "approach_z": ((0,), np.float32),
        "metrics": ((0, len(METRIC_NAMES)), np.float32),
        "rotation": ((0, 3, 3), np.float32),
        "position": ((0, 3), np.float32),
        "object_top": ((0,), np.float32),
        "object_bottom": ((0,), np.float32),
        "tapers": ((0, 2), np.float32),
        "pad_fills": ((0, 2), np.float32),
        "object_volume": ((0,), np.float32),
        "object_centroid": ((0, 3), np.float32),
        "body_volume": ((0,), np.float32),
        "body_centroid": ((0, 3), np.float32),
        "features": ((0, len(FEATURE_NAMES)), np.float32),
        "class_probabilities": ((0, LEARNED_CLASSES), np.float32),
    }
    return {k: np.zeros(*shapes.get(k, ((0,), np.int64))) for k in FIELDS}


# --------------------------------------------------------------------------- one object (a shard)


def _object_seed(spec: ObjectSpec) -> list[int]:
    family, index = families.family_of(spec.name), spec.name.rsplit("/", 1)[1]
    return [int.from_bytes(hashlib.sha256(f"{family}/{index}".encode()).digest()[:4], "little")]


_worker: dict[str, Any] = {}


def _worker_state(config: CellConfig) -> tuple[BaxterCell, LoadedModels]:
    """One cell and the shipped grasp-quality network per process (making a cell costs ~1 s)."""
    if _worker.get("config") != config:
        if "cell" in _worker:
            _worker["cell"].close()
        models = load_models({"grasp_quality": MODEL_SLOTS["grasp_quality"].default})
        _worker.update(config=config, cell=BaxterCell(config, objects=()), models=models)
    return _worker["cell"], _worker["models"]


def object_trials(spec: ObjectSpec, params: TrialParams, cache_dir: Path) -> dict[str, np.ndarray]:
    cell, models = _worker_state(CellConfig(cache_dir=cache_dir, depth_noise_std=params.depth_noise))
    mesh = object_mesh(spec)
    parts = []
    for view in range(params.views):
        rng = np.random.default_rng([params.seed, *_object_seed(spec), view])
        trials = _view_trials(cell, spec, mesh, models, params, rng)
        if trials is not None:
            trials["view_index"] = np.full(len(trials["success"]), view, np.int64)
            parts.append(trials)
    cell.clear()
    narrowest = np.float32(assets.narrowest_width(spec))
    trials = {k: np.concatenate([p[k] for p in parts]) for k in FIELDS} if parts else empty_trials()
    return trials | {"narrowest_width": np.asarray(narrowest)}


def _shard_job(job: tuple[ObjectSpec, TrialParams, Path, Path]) -> tuple[str, int, float]:
    spec, params, shard, cache_dir = job
    if not shard.exists():
        start = time.process_time()
        trials: dict[str, Any] = object_trials(spec, params, cache_dir)
        trials["cpu_s"] = np.asarray(time.process_time() - start)  # what this shard cost, for trials per CPU-second
        tmp = shard.with_suffix(f".{os.getpid()}.tmp.npz")
        np.savez(tmp, **trials)
        tmp.replace(shard)
    with np.load(shard) as part:
        return spec.name, len(part["success"]), float(part["cpu_s"]) if "cpu_s" in part else float("nan")


# --------------------------------------------------------------------------- driver


def choose_objects(names: tuple[str, ...], per_family: int | None, cache_dir: Path) -> list[ObjectSpec]:
    """Every object of the families, or the first ``per_family`` of each in a seeded order."""
    chosen: list[ObjectSpec] = []
    for family in names:
        specs = list(families.family_objects([family], cache_dir))
        if per_family is not None and per_family < len(specs):
            order = np.random.default_rng([7, len(family)]).permutation(len(specs))[:per_family]
            specs = [specs[i] for i in sorted(order)]
        chosen += specs
    return chosen


def generate(
    out: Path,
    family_names: tuple[str, ...],
    params: TrialParams,
    *,
    per_family: int | None = None,
    workers: int = 1,
    cache_dir: Path = families.DEFAULT_CACHE_DIR,
    quiet: bool = False,
) -> dict[str, Any]:
    start = time.perf_counter()
    specs = choose_objects(family_names, per_family, cache_dir)
    work = out.with_name(out.stem + ".work") / params.digest()
    work.mkdir(parents=True, exist_ok=True)
    shards = [work / (s.name.replace("/", "__") + ".npz") for s in specs]
    jobs = [(s, params, shard, cache_dir) for s, shard in zip(specs, shards)]
    cpu_s, total, timed = 0.0, 0, 0  # CPU seconds of the shards that recorded them, and their trials
    bar = tqdm(total=len(jobs), desc="grasp trials", unit="object", disable=quiet)
    if workers > 1:
        with multiprocessing.get_context("spawn").Pool(workers) as pool:
            for _, count, seconds in pool.imap_unordered(_shard_job, jobs):
                total += count
                if seconds == seconds:
                    cpu_s, timed = cpu_s + seconds, timed + count
                bar.update()
                bar.set_postfix_str(f"{total} trials")
    else:
        for job in jobs:
            _, count, seconds = _shard_job(job)
            total += count
            if seconds == seconds:
                cpu_s, timed = cpu_s + seconds, timed + count
            bar.update()
            bar.set_postfix_str(f"{total} trials")
    bar.close()

    parts, narrowest = [], []
    for i, shard in enumerate(shards):
        with np.load(shard) as part:
            parts.append({k: part[k] for k in FIELDS} | {"object_index": np.full(len(part["success"]), i, np.int64)})
            narrowest.append(float(part["narrowest_width"]))
    data: dict[str, Any] = {k: np.concatenate([p[k] for p in parts]) for k in (*FIELDS, "object_index")}
    data["narrowest_width"] = np.asarray(narrowest, np.float32)
    names = [s.name for s in specs]
    summary = summarize(data, names, time.perf_counter() - start, (cpu_s, timed), params, family_names)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.stem + f".{os.getpid()}.tmp.npz")
    np.savez_compressed(
        tmp,
        **data,
        object_names=np.asarray(names, dtype=str),
        object_family=np.asarray([families.family_of(n) for n in names], dtype=str),
        object_mass=np.asarray([assets.object_mass(s, cache_dir) for s in specs], np.float32),
        meta=np.asarray(json.dumps(summary | {"git_commit": git_commit(), "crop": CROP.preprocessing()})),
    )
    tmp.replace(out)
    Path(str(out) + ".summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    Path(str(out) + ".summary.md").write_text(summary_markdown(summary, out))
    return summary


def fits_opening(data: Mapping[str, np.ndarray]) -> np.ndarray:
    """Per trial of a trials file: its object's narrowest width (``assets.narrowest_width``) is within
    the Baxter opening. The service declines the others by their width, so fits and
    evaluations of the grasps it offers use these rows."""
    return data["narrowest_width"][data["object_index"]] <= BAXTER_ELECTRIC.max_width


def _rate(mask: np.ndarray) -> float:
    return float(mask.mean()) if len(mask) else float("nan")


# The summary's table of the objects whose trials fail most: objects that fit the opening with at
# least this many trials, this many of them, lowest success first.
HARDEST_MIN_TRIALS = 16
HARDEST_OBJECTS = 10


def _median(values: np.ndarray) -> float:
    return float(np.median(values)) if len(values) else float("nan")


def hardest_objects(data: Mapping[str, np.ndarray], names: list[str]) -> list[dict[str, Any]]:
    """The objects that fit the opening whose trials fail most (``HARDEST_MIN_TRIALS`` or more
    trials, the ``HARDEST_OBJECTS`` lowest success rates), each with the medians of what
    the success model reads of a grasp's pose, over the trials that held and those that did
    not: the opening, the grasp centre's height above the table and the approach against it."""
    fits = fits_opening(data)
    rows = []
    for index in np.unique(data["object_index"][fits]):
        mine = fits & (data["object_index"] == index)
        trials = int(mine.sum())
        if trials < HARDEST_MIN_TRIALS:
            continue
        held, failed = mine & data["success"], mine & ~data["success"]
        row: dict[str, Any] = {
            "object": names[int(index)],
            "trials": trials,
            "success": _rate(data["success"][mine]),
        }
        for name, values in (
            ("width", data["width"]),
            ("height", data["position"][:, 2]),
            ("approach_z", data["approach_z"]),
        ):
            row[name] = {"held": _median(values[held]), "failed": _median(values[failed])}
        rows.append(row)
    return sorted(rows, key=lambda r: (r["success"], r["object"]))[:HARDEST_OBJECTS]


# The summary's split of the force-closure trials by how much of the pads their object fills
# (success_features.pad_fills): bin edges, as fractions of the pad's length / breadth.
PAD_FILL_BINS = (0.0, 0.2, 0.4, 0.6, 1.0)


def by_pad_fill(data: Mapping[str, np.ndarray]) -> dict[str, list[dict[str, Any]]]:
    """Success of the force-closure trials by their pad fills (depth, breadth), per
    ``PAD_FILL_BINS`` bin (the last closed); empty for files made before they were recorded."""
    if "pad_fills" not in data:
        return {}
    fc = data["analytic_class"] > 0
    table: dict[str, list[dict[str, Any]]] = {}
    for column, name in enumerate(("depth", "breadth")):
        # fills lie in [0, 1], so the inner edges alone place them (1.0 in the last bin)
        bins = np.digitize(data["pad_fills"][:, column], PAD_FILL_BINS[1:-1])
        rows = []
        for i, (lo, hi) in enumerate(zip(PAD_FILL_BINS[:-1], PAD_FILL_BINS[1:], strict=True)):
            inside = fc & (bins == i)
            rows.append({"bin": [lo, hi], "trials": int(inside.sum()), "success": _rate(data["success"][inside])})
        table[name] = rows
    return table


# The summary's split of every trial by where the fingertips close on the object: their
# height above its lowest point (success_features' above_bottom), bin edges in m; the approach
# straight down (within DOWN_WITHIN_DEG, client.sim.stack_tops' pose classes), tilted but from above
# (approach . -z >= 0.9, as elsewhere in the summary) or from the side; sloped sides are an object that widens
# towards the fingertips (taper_pad, the outer half's extent minus the inner half's) by more
# than SLOPED_SIDES, m.
FOOT_BINS = (-np.inf, 0.005, 0.012, np.inf)
SLOPED_SIDES = 0.001
STRAIGHT_DOWN = float(np.cos(np.radians(DOWN_WITHIN_DEG)))


def by_foot(data: Mapping[str, np.ndarray]) -> list[dict[str, Any]]:
    """Success of every trial by the approach (straight down, from above, from the side), whether its object
    has sloped sides where the pads meet it, and the fingertips' height above the object's
    bottom (``FOOT_BINS``): the rows of the summary's table; empty for files made before
    ``object_bottom`` was recorded."""
    if "object_bottom" not in data:
        return []
    # from the stored pieces rather than the feature column: many grasps close exactly at the
    # sampler's 5 mm clearance, on the first edge, and the two roundings place some of them apart
    foot = np.digitize(data["position"][:, 2] - data["object_bottom"], FOOT_BINS[1:-1])
    sloped = data["tapers"][:, 0] > SLOPED_SIDES
    down = data["approach_z"]
    rows = []
    approaches = (
        ("straight down", down >= STRAIGHT_DOWN),
        ("tilted, from above", (down >= 0.9) & (down < STRAIGHT_DOWN)),
        ("from the side", down < 0.9),
    )
    for approach, of_approach in approaches:
        for sides, slope in (("sloped", True), ("not sloped", False)):
            chosen = of_approach & (sloped == slope)
            cells = []
            for i in range(len(FOOT_BINS) - 1):
                inside = chosen & (foot == i)
                held = data["success"][inside]
                cells.append({"trials": int(inside.sum()), "held": int(held.sum()), "success": _rate(held)})
            rows.append({"approach": approach, "sides": sides, "bins": cells})
    return rows


def summarize(
    data: dict[str, np.ndarray],
    names: list[str],
    wall_s: float,
    cpu: tuple[float, int],
    params: TrialParams,
    family_names: tuple[str, ...],
) -> dict[str, Any]:
    success, outcome = data["success"], data["outcome"]
    fc = data["analytic_class"] > 0
    top, above = data["analytic_top"], data["approach_z"] >= 0.9
    scored = np.isfinite(data["class_probabilities"]).all(axis=1)
    predicted = np.nan_to_num(data["class_probabilities"]).argmax(axis=1) + 1
    family_of_row = np.asarray([families.family_of(n) for n in names] or [""])[data["object_index"]]
    per_family = {}
    for family in family_names:
        rows = family_of_row == family
        per_family[family] = {
            "trials": int(rows.sum()),
            "success": _rate(success[rows]),
            "top_success": _rate(success[rows & data["analytic_top"]]),
        }
    return {
        "trials": int(len(success)),
        "objects": len(names),
        "objects_with_trials": int(len(np.unique(data["object_index"]))),
        "families": list(family_names),
        "outcomes": {o: int((outcome == i).sum()) for i, o in enumerate(OUTCOMES)},
        "success_rate": _rate(success),
        "analytic_top_success": _rate(success[data["analytic_top"]]),
        "random_candidate_success": _rate(success[~data["analytic_top"]]),
        # How often the analytic test (force closure on the partial cloud) agrees with what happened.
        "analytic_fc_agreement": _rate(fc == success),
        "success_given_fc": _rate(success[fc]),
        "success_given_not_fc": _rate(success[~fc]),
        "mesh_fc_agreement": _rate(~data["hard_negative"] == success),
        # The analytic top grasp from above (approach . -z >= 0.9) and from the side: what the
        # success model's pose features are for.
        "top_from_above": {"trials": int((top & above).sum()), "success": _rate(success[top & above])},
        "top_from_side": {"trials": int((top & ~above).sum()), "success": _rate(success[top & ~above])},
        # The shipped network's mu-class (argmax) against the mesh's, where it scored the trial.
        "network_mu_class_accuracy": _rate(predicted[scored] == data["mu_class"][scored]),
        "network_mu_class_within_one": _rate(np.abs(predicted[scored] - data["mu_class"][scored]) <= 1),
        "per_family": per_family,
        "hardest_objects": hardest_objects(data, names),
        "by_pad_fill": by_pad_fill(data),
        "by_foot": by_foot(data),
        "wall_s": round(wall_s, 1),
        "cpu_s": round(cpu[0], 1),
        # Over the shards whose CPU time is recorded (a shard made by an older run has none).
        "trials_per_cpu_s": round(cpu[1] / cpu[0], 3) if cpu[0] > 0 else None,
        "params": asdict(params),
    }


def summary_markdown(summary: dict[str, Any], out: Path) -> str:
    pct = lambda v: "-" if v != v else f"{v:.1%}"  # noqa: E731 (NaN-safe percent)
    lines = [
        f"# Executed grasp trials `{out.name}`",
        "",
        f"{summary['trials']} trials on {summary['objects_with_trials']} of {summary['objects']} objects "
        f"(families: {', '.join(summary['families'])}), {summary['params']['views']} views x up to "
        f"{summary['params']['trials_per_view']} trials, seed {summary['params']['seed']}; "
        f"{summary['wall_s']:.0f} s wall, {summary['cpu_s']:.0f} CPU-s in the workers for the shards made "
        f"and timed (any made before are reused), {summary['trials_per_cpu_s']} trials per CPU-second.",
        "",
        "| outcome | " + " | ".join(OUTCOMES) + " |",
        "|---|" + "---:|" * len(OUTCOMES),
        "| trials | " + " | ".join(str(summary["outcomes"][o]) for o in OUTCOMES) + " |",
        "",
        f"- success: {pct(summary['success_rate'])} of all trials; the analytic top grasp "
        f"{pct(summary['analytic_top_success'])}, a random candidate {pct(summary['random_candidate_success'])}",
        f"- analytic force closure (partial cloud) agrees with the executed outcome in "
        f"{pct(summary['analytic_fc_agreement'])} of trials (success {pct(summary['success_given_fc'])} when it says "
        f"force closure, {pct(summary['success_given_not_fc'])} when not)",
        f"- full-mesh force closure agrees with the executed outcome in {pct(summary['mesh_fc_agreement'])}",
        f"- the analytic top grasp from above (approach . -z >= 0.9) succeeded "
        f"{pct(summary['top_from_above']['success'])} of {summary['top_from_above']['trials']} trials, "
        f"from the side {pct(summary['top_from_side']['success'])} of {summary['top_from_side']['trials']}",
        f"- the shipped network's mu-class matches the mesh's in {pct(summary['network_mu_class_accuracy'])} "
        f"of the trials it scored, within one class in {pct(summary['network_mu_class_within_one'])}",
        "",
        "| family | trials | success | analytic top success |",
        "|---|---:|---:|---:|",
    ]
    lines += [
        f"| {f} | {v['trials']} | {pct(v['success'])} | {pct(v['top_success'])} |"
        for f, v in summary["per_family"].items()
    ]
    if summary.get("by_pad_fill"):
        fills = summary["by_pad_fill"]
        lines += [
            "",
            "Force-closure trials by how much of the pads their object fills where it meets them "
            "(success_features.pad_fills; the smaller pad's extent along the approach / the pad length, "
            "and across the breadth / the finger breadth): success (trials)",
            "",
            "| fill | " + " | ".join(f"{r['bin'][0]:.1f}-{r['bin'][1]:.1f}" for r in fills["depth"]) + " |",
            "|---|" + "---:|" * len(fills["depth"]),
        ]
        lines += [
            f"| {name} | " + " | ".join(f"{pct(r['success'])} ({r['trials']})" for r in rows) + " |"
            for name, rows in fills.items()
        ]
    if summary.get("by_foot"):
        edges = [f"{1000 * e:.0f}" for e in FOOT_BINS[1:-1]]
        spans = [f"{a}-{b} mm" for a, b in zip(edges, edges[1:], strict=False)]
        heads = [f"under {edges[0]} mm", *spans, f"{edges[-1]} mm and up"]
        lines += [
            "",
            "Every trial by where the fingertips close: their height above the object's lowest point "
            "(success_features' above_bottom); the approach within 10 deg of straight down, tilted but from above "
            "(approach . -z >= 0.9) or from the side; on an object "
            f"with sloped sides where the pads meet it (widening towards the fingertips by more than "
            f"{1000 * SLOPED_SIDES:.0f} mm, taper_pad) or not: success (held/trials) [95% Wilson interval]",
            "",
            "| approach | sides | " + " | ".join(heads) + " |",
            "|---|---|" + "---:|" * len(heads),
        ]
        lines += [
            f"| {r['approach']} | {r['sides']} | "
            + " | ".join(rate_with_interval(c["held"], c["trials"], empty="- (0)") for c in r["bins"])
            + " |"
            for r in summary["by_foot"]
        ]
    if summary.get("hardest_objects"):
        mm = lambda v: "-" if v != v else f"{1000 * v:.0f}"  # noqa: E731 (NaN-safe millimetres)
        num = lambda v: "-" if v != v else f"{v:.2f}"  # noqa: E731
        lines += [
            "",
            f"Objects that fit the opening whose trials fail most ({HARDEST_MIN_TRIALS} trials or more), with the "
            "medians over the trials that held / those that did not: the opening and the grasp centre's height "
            "above the table (mm), the approach against the table (approach . -z):",
            "",
            "| object | trials | success | opening | height | approach |",
            "|---|---:|---:|---:|---:|---:|",
        ]
        lines += [
            f"| {r['object']} | {r['trials']} | {pct(r['success'])} | {mm(r['width']['held'])} / "
            f"{mm(r['width']['failed'])} | {mm(r['height']['held'])} / {mm(r['height']['failed'])} | "
            f"{num(r['approach_z']['held'])} / {num(r['approach_z']['failed'])} |"
            for r in summary["hardest_objects"]
        ]
    return "\n".join(lines) + "\n"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m models.pointnet_grasp.trials",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    d = TrialParams()
    p.add_argument("--out", type=Path, required=True, help="the .npz to write (summaries next to it)")
    p.add_argument(
        "--families",
        default="train",
        help="comma-separated families, or 'train' / 'held_out' (client.sim.families); default train",
    )
    p.add_argument("--objects-per-family", type=int, default=None, help="a seeded subset of each family")
    p.add_argument("--views", type=int, default=d.views, help="resting poses + camera views per object")
    p.add_argument("--trials-per-view", type=int, default=d.trials_per_view, help="grasps executed per view")
    p.add_argument("--depth-noise", type=float, default=d.depth_noise, help="gaussian depth noise std, m")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument(
        "--scene",
        choices=TRIAL_SCENES,
        default=d.scene,
        help="single: alone on the table; on_base: on a stacked scene's base box (a view where it falls off: skipped)",
    )
    p.add_argument("--workers", type=int, default=1, help="processes (one cell each)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    params = TrialParams(
        views=args.views,
        trials_per_view=args.trials_per_view,
        seed=args.seed,
        depth_noise=args.depth_noise,
        scene=args.scene,
    )
    summary = generate(
        args.out,
        families.parse_families(args.families),
        params,
        per_family=args.objects_per_family,
        workers=args.workers,
        quiet=args.quiet,
    )
    print(summary_markdown(summary, args.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
