"""Stage 4: force closure, GraphGrasp's multi-metric score, pose NMS, top-k.

Force closure (two point contacts with Coulomb friction, Nguyen 1988): a
two-finger grasp is force closure at friction mu iff the line of action lies
inside both friction cones. For a parallel jaw the line of action is the
closing axis u (the jaws push along it), so with outward normals n1, n2 at the
contacts, angle(u, -n1) <= atan(mu) and angle(u, n2) <= atan(mu) (the
antipodal test of Dex-Net / GPD). The smallest grid value
that satisfies both is ``mu_min`` (PointNet grasp-quality paper, Sec. 5.1.2);
lambda = 1/mu_min is its quality score and the quality class splits the grid
into five equal bins: class 5 for the lowest-friction bin (mu 0.1-0.2 on the
default grid) down to class 1 (mu 0.9-1.0); 0 = not force closure on the grid.

Metrics (GraphGrasp, Sec. 3.5), each normalised to [0, 1]:
- S_F force closure: lambda / lambda_max = mu_grid[0] / mu_min (1 at the lowest
  grid friction, 0 when not force closure).
- S_f flatness: S_f = 1/(2K) sum_i sum_k cos(F_i, F_k) over the K nearest
  neighbours of each contact i (normals F), clipped to [0, 1].
- S_s stability: S_s = 1/2 sum_i |cos(F_i, F_g)|, F_g the closing axis.
- S_g centroid: S_g = 1 - d / r, d = |p_l p_c × p_r p_c| / |p_l p_r| the distance
  from the object's centroid p_c to the contact line, r the object's bounding
  radius about p_c (the paper's 1 - d is in metres; dividing by r makes it a
  scale-free [0, 1] number), clipped to [0, 1].
- S_c collision margin: S_c = min(|p_l p_el|, |p_r p_er|) / pad_length, the
  distance from each contact to its fingertip's inner edge over the pad length
  (contacts deep on the pads are safer), clipped to [0, 1].
S = (b1 S_F + b2 S_f + b3 S_s + b4 S_g + b5 S_c) / sum(b), b = (0.7, 0.05, 0.1,
0.05, 0.1) by default, so S is in [0, 1].

Scorers (``ScoreParams.scorer``; unset, a plan takes the server's default,
``service.pipeline.run.default_scorer``: see ``service.core.params.SCORERS`` for the
measured reason):

- ``analytic``: S as above; a grasp that is not force closure on the observed
  normals (quality class 0) is dropped.
- ``learned``: the PointNet grasp-quality network (``service.pipeline.learned_quality``)
  scores the points inside each candidate's closing region; the score is its
  expected quality E_L = (E[class] - 1) / 4 in [0, 1]. Nothing is vetoed but
  grasps whose closing region holds no point: the analytic test does not veto
  (the network judges the same partial cloud, trained against the full meshes),
  and neither does the network's class 1 (mu >= 0.9 or no force closure, where
  the training set put every hard negative) -- a high P(class 1) ranks a grasp
  down instead. (Dropping argmax-class-1 grasps left 22 of 50 simulated pile
  rounds without a grasp, against 11 for the analytic veto.)
- ``combined``: S with the analytic S_F replaced by E_L, the other four metrics
  kept: S = (b1 E_L + b2 S_f + b3 S_s + b4 S_g + b5 S_c) / sum(b). Rejection is
  the analytic one (quality class 0 dropped): the network re-ranks the grasps
  the analytic test lets through.
- ``success``: the executed-success model's p_success
  (``service.pipeline.success_features``: the five metrics above, the approach
  against the table, the opening used, the depth on the object), i.e. ranked by
  how likely the grasp is to hold when executed. Rejection is the analytic one.
  The score is that p_success and fills the grasp's ``p_success`` too; the
  feature build and the network's call go into the timings as ``score.success``.
  A second network may score the grasps on objects that rest on another object
  (``ObjectCloud.rests_on_object``): one trained with executed trials of objects
  on a base and of stacked scenes' tops, which the first network's trials (objects
  on the table) hold none of. On the stacked benchmark that model alone cut the
  falls from 22 to 9 in 50 rounds, but on the held-out family's objects on the
  table it did worse than the table model (``models/README.md``), so each model
  scores the objects it was trained for.

With a learned scorer the candidates are cropped and run through the network in
one batched onnxruntime call: every candidate under ``learned``, the ones the
analytic test lets through under ``combined`` (the others are dropped whatever
the network says, and it costs ~1 ms of CPU a grasp); ``learned_class`` and
``class_probabilities`` are filled (zeros under ``analytic``); the ``metrics``
columns stay the analytic ones (``force_closure`` = S_F) in every mode, and the
crop and the inference times go into the plan's timings as ``score.crop`` and
``score.inference`` (parts of ``score``).
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

from service.core.arrays import cross_rows, distances_from, row_dots, row_norms
from service.core.grasp import LEARNED_CLASSES, GraspBatch
from service.core.gripper import GripperGeometry
from service.core.params import ScoreParams
from service.pipeline.learned_quality import (
    CropParams,
    QualityModel,
    closing_region_points,
    expected_quality,
    predict_quality,
)
from service.pipeline.objects import ObjectCloud
from service.pipeline.success_features import grasp_features, predict_success, reads_pad_fills
from service.runtime.onnx_model import OnnxModel


def quality_class(grid_index: np.ndarray, grid_size: int) -> np.ndarray:
    """Five equal bins over the grid: index 0 (lowest mu) -> 5 ... last -> 1; out of grid -> 0."""
    classes = LEARNED_CLASSES - (grid_index * LEARNED_CLASSES) // grid_size
    return np.where(grid_index < grid_size, classes, 0)


def force_closure_mu(closing: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Smallest friction coefficient at which each two-contact grasp is force closure.

    ``closing`` (N, 3) unit closing axes (from finger 1 towards finger 2),
    ``normals`` (N, 2, 3) outward unit normals at finger 1's and finger 2's contact.
    Returns (N,) tan(max(theta_1, theta_2)); inf when a contact pushes away from its surface.
    """
    u = closing
    cos_1 = np.clip(-row_dots(u, normals[:, 0]), -1.0, 1.0)
    cos_2 = np.clip(row_dots(u, normals[:, 1]), -1.0, 1.0)
    theta = np.arccos(np.minimum(cos_1, cos_2))
    with np.errstate(over="ignore"):
        return np.where(theta < np.pi / 2, np.tan(theta), np.inf)


def evaluate_grasps(
    candidates: GraspBatch, objects: list[ObjectCloud], gripper: GripperGeometry, params: ScoreParams
) -> GraspBatch:
    """Score every candidate (none dropped): mu_min, quality class, metrics, score."""
    n = len(candidates)
    if n == 0:
        return candidates
    grid = np.asarray(params.friction_grid, dtype=np.float64)
    contacts = candidates.contacts
    closing = candidates.closings
    contact_normals = np.zeros((n, 2, 3))
    flatness = np.zeros(n)
    centroid_score = np.zeros(n)
    by_id = {obj.id: obj for obj in objects}
    for object_id in np.unique(candidates.object_ids):
        obj = by_id[int(object_id)]
        rows = np.flatnonzero(candidates.object_ids == object_id)
        tree = cKDTree(obj.points)
        k = min(params.flatness_neighbors + 1, len(obj.points))
        _, neighbours = tree.query(contacts[rows].reshape(-1, 3), k=k)
        neighbours = neighbours.reshape(len(rows), 2, -1)
        own = obj.normals[neighbours[:, :, 0]]  # the contact is a point of the cloud
        contact_normals[rows] = own
        around = obj.normals[neighbours[:, :, 1:]] if k > 1 else obj.normals[neighbours]
        flatness[rows] = np.clip(row_dots(around, own[:, :, None, :]).mean(axis=(1, 2)), 0.0, 1.0)

        centroid = obj.points.mean(axis=0)
        radius = max(float(distances_from(obj.points, centroid).max()), 1e-6)
        p_l, p_r = contacts[rows, 0], contacts[rows, 1]
        cross = cross_rows(p_l - centroid, p_r - centroid)
        distance = row_norms(cross) / np.maximum(row_norms(p_r - p_l), 1e-12)
        centroid_score[rows] = np.clip(1.0 - distance / radius, 0.0, 1.0)

    mu_needed = force_closure_mu(closing, contact_normals)
    grid_index = np.searchsorted(grid, mu_needed - 1e-9, side="left")
    closes = grid_index < len(grid)
    mu_min = np.where(closes, grid[np.minimum(grid_index, len(grid) - 1)], 0.0)
    s_force = np.where(closes, grid[0] / np.where(closes, mu_min, 1.0), 0.0)

    s_stability = 0.5 * np.abs(row_dots(contact_normals, closing[:, None, :])).sum(axis=1)
    s_stability = np.clip(s_stability, 0.0, 1.0)

    half_w = candidates.widths[:, None] / 2
    tips = np.stack([candidates.positions - half_w * closing, candidates.positions + half_w * closing], axis=1)
    margin = row_norms(contacts - tips).min(axis=1)
    s_collision = np.clip(margin / gripper.pad_length, 0.0, 1.0)

    metrics = np.column_stack([s_force, flatness, s_stability, centroid_score, s_collision])
    weights = np.asarray(params.weights, dtype=np.float64)
    scores = metrics @ weights / weights.sum()
    return candidates.with_scores(
        scores=scores, mu_min=mu_min, quality_classes=quality_class(grid_index, len(grid)), metrics=metrics
    )


def rotation_distance(reference: np.ndarray, others: np.ndarray) -> np.ndarray:
    """Angle (rad) between one grasp rotation and many, treating the 180-degree turn
    about the approach axis as the same grasp (the two jaws are interchangeable)."""
    relative = np.einsum("ji,njk->nik", reference, others)
    trace = np.trace(relative, axis1=1, axis2=2)
    # turning `others` by pi about x flips the signs of their y and z columns
    trace_flipped = relative[:, 0, 0] - relative[:, 1, 1] - relative[:, 2, 2]
    best = np.maximum(trace, trace_flipped)
    return np.arccos(np.clip((best - 1) / 2, -1.0, 1.0))


def rank_grasps(scored: GraspBatch, params: ScoreParams, keep: np.ndarray | None = None) -> GraspBatch:
    """Keep the ``keep`` rows (default: the force-closure ones), pose-NMS, keep the top
    per object and overall."""
    keep = scored.quality_classes > 0 if keep is None else np.asarray(keep, dtype=bool)
    closing = scored[keep].sort_by_score()
    if len(closing) == 0:
        return closing
    positions, rotations, object_ids = closing.positions, closing.rotation_matrices, closing.object_ids
    max_angle = np.radians(params.nms_angle_deg)
    # Greedy, best first: a grasp is kept unless a kept one lies within nms_distance and
    # nms_angle_deg of it or its object has its grasps_per_object. Each kept grasp
    # strikes out the later ones it suppresses in one vectorised pass, so the loop runs
    # once per kept grasp (at most max_grasps), not once per candidate.
    alive = np.ones(len(closing), dtype=bool)
    kept: list[int] = []
    per_object: dict[int, int] = {}
    while len(kept) < params.max_grasps:
        remaining = np.flatnonzero(alive)
        if len(remaining) == 0:
            break
        i, later = int(remaining[0]), remaining[1:]
        kept.append(i)
        alive[i] = False
        object_id = int(object_ids[i])
        per_object[object_id] = per_object.get(object_id, 0) + 1
        if per_object[object_id] >= params.grasps_per_object:
            full = object_ids[later] == object_id
            alive[later[full]] = False
            later = later[~full]
        near = later[distances_from(positions[later], positions[i]) < params.nms_distance]
        if len(near):
            alive[near[rotation_distance(rotations[i], rotations[near]) < max_angle]] = False
    return closing[np.asarray(kept)]


def learned_scores(
    candidates: GraspBatch,
    points: np.ndarray,
    gripper: GripperGeometry,
    model: QualityModel,
    timings: dict[str, float] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(N, 5) class probabilities of every candidate and its crop's point count, from
    one batched call of the grasp-quality network on the closing-region crops of
    ``points`` (observed points, the candidates' frame)."""
    crop = CropParams.from_preprocessing(dict(model.card.get("preprocessing") or {}))
    start = time.perf_counter()
    crops, counts = closing_region_points(points, candidates, gripper, crop.num_points, crop.scale)
    middle = time.perf_counter()
    probabilities = predict_quality(model, crops, batch=max(len(crops), 1))
    end = time.perf_counter()
    if timings is not None:
        timings["score.crop"] = timings.get("score.crop", 0.0) + (middle - start) * 1e3
        timings["score.inference"] = timings.get("score.inference", 0.0) + (end - middle) * 1e3
    return probabilities, counts


def stacked_rows(object_ids: np.ndarray, objects: list[ObjectCloud]) -> np.ndarray:
    """(N,) bool: which of the grasps on ``object_ids`` are on an object that rests on
    another (``ObjectCloud.rests_on_object`` of the completed clouds ``objects``)."""
    resting = [obj.id for obj in objects if obj.rests_on_object]
    return np.isin(object_ids, resting)


def combined_scores(metrics: np.ndarray, learned: np.ndarray, weights: Sequence[float]) -> np.ndarray:
    """The "combined" score: GraphGrasp's weighted metrics with the network's expected
    quality E_L in place of S_F (``metrics`` (N, 5) as ``GraspBatch.metrics``)."""
    metrics = metrics.copy()
    metrics[:, 0] = learned
    w = np.asarray(weights, dtype=np.float64)
    return metrics @ w / w.sum()


def score_candidates(
    candidates: GraspBatch,
    objects: list[ObjectCloud],
    gripper: GripperGeometry,
    params: ScoreParams,
    *,
    points: np.ndarray | None = None,
    model: QualityModel | None = None,
    success_model: OnnxModel | None = None,
    stacked_success_model: OnnxModel | None = None,
    timings: dict[str, float] | None = None,
    bodies: np.ndarray | None = None,
) -> tuple[GraspBatch, np.ndarray]:
    """Score every candidate with ``params.scorer`` (see the module docstring): the scored
    batch (candidate order) and which rows the scorer keeps, for ``rank_grasps``.

    ``points``: the observed points the learned scorers crop (table frame, as the
    candidates); ``model``: the loaded grasp-quality network (``OnnxModel``);
    ``success_model``: the executed-success network (the "success" scorer);
    ``stacked_success_model``: the one for the grasps on objects that rest on another
    (``None``: ``success_model`` scores those too);
    ``timings``: the plan's stage timings, which get ``score.crop`` / ``score.inference``;
    ``bodies``: the rigid body of each object id (``SegmentedScene.bodies``), whose weight
    the success model's features weigh.
    """
    scorer = params.scorer or "analytic"  # unset here (no server to ask): the scorer that needs no model
    scored = evaluate_grasps(candidates, objects, gripper, params)
    if scorer == "analytic" or len(scored) == 0:
        return scored, scored.quality_classes > 0
    if scorer == "success":
        if success_model is None:
            raise ValueError("scorer 'success' needs the executed-success model")
        keep = scored.quality_classes > 0
        rows = np.flatnonzero(keep)
        start = time.perf_counter()
        p = np.zeros(len(scored), dtype=np.float32)
        stacked = np.zeros(len(rows), dtype=bool)  # rows the second model scores
        if stacked_success_model is not None:
            stacked = stacked_rows(scored.object_ids[rows], objects)
        fills = reads_pad_fills(success_model) or (bool(stacked.any()) and reads_pad_fills(stacked_success_model))
        features = grasp_features(scored[rows], objects, gripper, bodies=bodies, with_pad_fills=fills)
        p[rows[~stacked]] = predict_success(success_model, features[~stacked])
        if stacked_success_model is not None and stacked.any():
            p[rows[stacked]] = predict_success(stacked_success_model, features[stacked])
        if timings is not None:
            timings["score.success"] = timings.get("score.success", 0.0) + (time.perf_counter() - start) * 1e3
        scored = scored.with_scores(
            scores=p, mu_min=scored.mu_min, quality_classes=scored.quality_classes, metrics=scored.metrics
        )
        return scored.with_p_success(p), keep
    if model is None or points is None:
        raise ValueError(f"scorer {scorer!r} needs the grasp-quality model and the observed points")
    if scorer not in ("learned", "combined"):
        raise ValueError(f"unknown scorer {scorer!r}")
    # "combined" drops what the analytic test rejects whatever the network says, so
    # only the rest is run through it (the same plan, at a fraction of the network's
    # ~1 ms per grasp); "learned" needs every candidate.
    rows = np.arange(len(scored)) if scorer == "learned" else np.flatnonzero(scored.quality_classes > 0)
    if len(rows) == 0:
        return scored, scored.quality_classes > 0
    probabilities = np.zeros((len(scored), LEARNED_CLASSES))
    counts = np.zeros(len(scored), dtype=np.int64)
    probabilities[rows], counts[rows] = learned_scores(scored[rows], points, gripper, model, timings)
    learned = expected_quality(probabilities)
    scored_rows = scored[rows].with_learned(probabilities[rows])
    scored = GraspBatch(scored.array.copy())
    scored.array[rows] = scored_rows.array
    if scorer == "learned":
        scores = learned
        keep = counts > 0
    else:
        scores = combined_scores(scored.metrics, learned, params.weights)
        keep = scored.quality_classes > 0
    scored = scored.with_scores(
        scores=scores, mu_min=scored.mu_min, quality_classes=scored.quality_classes, metrics=scored.metrics
    )
    return scored, keep
