"""GraphGrasp's labelled scenes: piles in the Baxter cell, one D415 view each, labels per point.

    python -m models.graphgrasp.dataset --out data/graphgrasp/train.npz --families train --scenes N \\
        [--objects-per-scene 1-5] [--trials-per-scene 8] [--contact-radius 0.01] \\
        [--config-json '{"num_points": 2048}'] [--depth-noise 0] [--seed 0] [--workers 1]

Per scene (``scene_labels``; every draw from ``default_rng([seed, families digest, scene])``):

1. A pile (``BaxterCell.reset_scene("pile")``, settled) of 1-5 objects (``--objects-per-scene``),
   each drawn family first, then object, so each named family is equally likely whatever its
   size (``scene_pool``: 1000 random_urdf blobs would otherwise be three quarters of every
   pile). The pile draws from a pool of ``POOL_SIZE`` such draws, so some object appears twice
   in about 1 in 16 piles of 5 from the training families (6.1% of 4,000 simulated draws).
2. One D415 view (``BaxterCell.observe``), cropped to the workspace as the benchmark's client
   crops it (``CellConfig.workspace``), thinned to ``max_points`` as ``models.pointnet_grasp.trials``
   thins it. The service's own stages on it, in-process: ``segment_scene``, ``sample_scene``
   (hidden-side completion, collision-free antipodal candidates) and ``evaluate_grasps`` (every
   candidate's force-closure class and the paper's multi-metric score S, Sec. 3.5).
3. Executed trials, as ``trials.py`` runs them: the analytic top grasp (the highest S among
   the force-closure ones), then random candidates up to ``--trials-per-scene`` (force-closure
   ones twice as likely), each with the benchmark's protocol (``BaxterCell.attempt``: pre-grasp
   5 cm back, approach, close, lift 15 cm, carry 30 cm, judge) from a saved state restored after
   it. The target body is the benchmark's (``benchmark.target_body``). Outcomes are
   ``trials.OUTCOMES``.
4. The network's input: ``num_points`` points drawn at random (Sec. 3.3's random downsampling)
   from the view inside ``network_box`` (the workspace narrowed to ``crop_half_extent`` about the
   table centre), in the table frame of the service's own support plane (``segment_scene``'s
   ``T_table_cloud``: z up, table z = 0, origin under the view's centroid), metres; a view with no
   table found is left out. The labels' grasps are in that frame too.

Labels per point (``point_labels``; the rules and why):

- ``object_mask``: the point's pixel in PyBullet's segmentation buffer (``Frame.segmentation``,
  carried with each point as ``Observation.body_ids``) is a placed object's body; the table, the
  floor and empty pixels are background. Ground truth, not the service's segmentation.
- Candidates to points (GraspNet's rule: a scene point takes the grasps annotated at the object
  surface near it): an object point carries every candidate with a contact within
  ``contact_radius`` of it. An executed candidate's contacts also mark the drawn point nearest
  each (within the radius, an object point) as where that trial touched (``executed``).
- ``grasp_score`` S: a grasp's value is its executed outcome (1 success, 0 slip, miss or
  collision) where it was executed, else its analytic S (``evaluate_grasps``, the paper's
  S = 0.7 S_F + 0.05 S_f + 0.1 S_s + 0.05 S_g + 0.1 S_c). At a point an executed grasp touched,
  the outcome stands (1 if a grasp executed there held, else 0, whatever other candidates
  through it say): the trial is ground truth for that spot, and the analytic test on a partial
  cloud often disagrees with it (``trials.py``'s summary). Elsewhere S is the best value among
  the point's grasps: a point is as graspable as its best grasp (the paper's S is per grasp, its
  graph nodes per point; GraspNet's graspness is the best over a point's grasps too), so a
  failed grasp lowers a nearby point only where no other grasp through it scores higher. The
  outcome is confined to the touched points because a failed top-down grasp says nothing of a
  side grasp through the point a centimetre away. Background points are S = 0 and labelled
  (nothing on the table can be grasped). An object the service found no grasp on at all (no
  candidate's contact or centre within ``OBJECT_REACH`` of any of its points: wider than the
  opening, a plate flat on the table) is S = 0 at every point and labelled: that no grasp exists
  is what the network should say of it (without this, 80% of the training families' object
  points went unlabelled in a toy run, most of them on such objects). An object point with no
  candidate near it on an object that has some is unlabelled (``score_valid`` False): the
  sampler's budget missing it says nothing about it.
- ``hop_level`` S_h: Sec. 3.5 exactly, S_h = floor((S - S_min) / (S_max - S_min) H_S) over the
  scene's labelled points (H_S = ``max_hop_level``; 0 where S_max = S_min). The formula needs
  only the scores, not the graph, so no kNN graph is built for it.
- Pose (Sec. 3.6, GraspNet's parameterisation) from the grasp that set S, and only where that
  grasp is a positive (executed and held, or not executed and force closure), so the pose heads
  learn no failed grasp: ``view`` the nearest of ``network.approach_views`` to -approach (the
  gripper approaches along -view); ``angle`` the closing axis's in-plane angle about that view
  (``inplane_angles``, GraspNet's reference frame, [0, π) since the jaws are symmetric), in
  ``num_angles`` bins; ``depth`` the bin of ``depths`` nearest the candidate's depth (its
  contacts' distance behind the fingertips, as GraspNet's depth); ``width`` its opening within
  the gripper's range. The raw approach, closing and depth are kept too, so other bins can be
  derived without new scenes.

File format (one ``.npz``; S scenes, N = ``num_points``, T executed trials):

    points (S, N, 3) float32 m, table frame      instance (S, N) int64 object of the pile (-1 background)
    object_mask (S, N) bool      grasp_score (S, N) float32 in [0, 1]    score_valid (S, N) bool
    ungraspable (S, N) bool on an object with no candidate at all (scored S = 0)
    hop_level (S, N) float32 in {0 .. H_S}       analytic_score (S, N) float32 (NaN: no candidate)
    executed (S, N) bool an executed grasp touched the point   success (S, N) bool and one of those held
    view, angle, depth (S, N) int64   width (S, N) float32 m   pose_valid (S, N) bool
    approach, closing (S, N, 3) float32   grasp_depth (S, N) float32 m (NaN: no candidate)
    T_world_camera, T_table_world (S, 4, 4) float32   scene_index, scene_objects, scene_candidates (S,) int64
    scene_object_names (S,) str (comma-joined, in ``instance`` order)
    trial_scene (T,) int64 row in S   trial_outcome (T,) int64 into OUTCOMES   trial_top (T,) bool
    trial_score (T,) float32 analytic S   trial_points (T, 2) int64 the contacts' points (-1 none)
    meta () str  JSON: parameters, split, counts, scenes per CPU-second, git commit

Resumable: one shard per scene under ``<out>.work/<parameter hash>/``, skipped when present; a
scene that could not be built (nothing placed, too few points, no table) is a shard marked empty
and left out.
Deterministic for a seed (each scene's generator depends on the seed, the families and its index
alone; physics is deterministic per process). Held out: ``client.sim.families`` leaves
``assets.HELD_OUT`` out of every family, and a file is either all training families or all
``HELD_OUT_FAMILIES`` (its ``split``); the trainer refuses a held-out file for training.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import multiprocessing
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from client.sim import families
from client.sim.assets import ObjectSpec
from client.sim.benchmark import parse_objects_per_scene, target_body
from client.sim.planners import PlannedGrasp
from client.sim.simulation import BaxterCell, CellConfig, GraspOutcome
from models.graphgrasp.network import GraphGraspConfig, approach_views
from models.pointnet_grasp.dataset import git_commit
from models.pointnet_grasp.train import parse_config
from models.pointnet_grasp.trials import OUTCOMES
from service.core.grasp import GraspBatch
from service.core.gripper import gripper_preset
from service.core.params import Limits, PlanOptions, ScoreParams
from service.core.transform import Transform
from service.pipeline.grasp_proposal import view_frame
from service.pipeline.run import sample_scene, segment_scene, validate_points
from service.pipeline.scoring import evaluate_grasps

# Bumped when a shard's fields change, so a resumed run does not mix shards of two layouts.
SHARD_FORMAT = 3
POOL_SIZE = 256  # family-balanced draws a pile picks from (see the module docstring)
# m: a candidate whose contacts or centre lie this close to one of an object's points is on that
# object. Generous (the contacts of a grasp on a hidden side are a few cm from the seen points),
# since it only decides whether an object had any candidate at all.
OBJECT_REACH = 0.03


@dataclass(frozen=True)
class SceneParams:
    """What a scene's labels depend on (its shard's hash). The label fields (num_points ..
    gripper) come from the network's ``GraphGraspConfig`` (``from_config``)."""

    objects_per_scene: tuple[int, int] = (1, 5)
    trials_per_scene: int = 8  # executed candidates per view: the top one + random ones
    contact_radius: float = 0.01  # m, a contact's nearest drawn point must be this close
    depth_noise: float = 0.0  # m, gaussian depth noise of the camera
    max_points: int = 100_000  # the view is thinned to this before the service's stages
    # m, x and y half-size of the box about the table centre the network's points come from
    # (None: the whole workspace). The workspace leaves objects 2-3% of the points, ~50 of
    # 2,048 for a pile of three; the piles lie within ~0.13 m of the centre.
    crop_half_extent: float | None = 0.15
    seed: int = 0
    num_points: int = GraphGraspConfig.num_points
    num_views: int = GraphGraspConfig.num_views
    num_angles: int = GraphGraspConfig.num_angles
    depths: tuple[float, ...] = GraphGraspConfig.depths
    max_hop_level: int = GraphGraspConfig.max_hop_level
    gripper: str = GraphGraspConfig.gripper

    LABEL_FIELDS: ClassVar[tuple[str, ...]] = (
        "num_points",
        "num_views",
        "num_angles",
        "depths",
        "max_hop_level",
        "gripper",
    )

    @classmethod
    def from_config(cls, config: GraphGraspConfig, **changes: Any) -> SceneParams:
        return cls(**{name: getattr(config, name) for name in cls.LABEL_FIELDS}, **changes)

    def mismatches(self, config: GraphGraspConfig) -> list[str]:
        """The label fields in which ``config`` differs from these labels. Scenes of more points
        than the network takes fit it (the trainer draws ``num_points`` of them, ``subset``)."""
        return [
            f"{name}: data {getattr(self, name)!r}, network {getattr(config, name)!r}"
            for name in self.LABEL_FIELDS
            if (
                self.num_points < config.num_points
                if name == "num_points"
                else getattr(self, name) != getattr(config, name)
            )
        ]

    def digest(self, family_names: Sequence[str]) -> str:
        fields = asdict(self) | {"families": list(family_names), "shard_format": SHARD_FORMAT}
        return hashlib.sha1(json.dumps(fields, sort_keys=True).encode()).hexdigest()[:12]

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SceneParams:
        values: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
        return cls(**values)


def split_of(family_names: Sequence[str]) -> str:
    """``held_out`` if no family may be trained on (``UNTRAINED_FAMILIES``), ``train`` if
    every one may; a mix is refused."""
    held = [f in families.UNTRAINED_FAMILIES for f in family_names]
    if all(held):
        return "held_out"
    if not any(held):
        return "train"
    raise ValueError(
        f"families: {list(family_names)} mixes held-out families {list(families.UNTRAINED_FAMILIES)} "
        "with training ones; write them to separate files"
    )


# --------------------------------------------------------------------------- pose bins (GraspNet's)


def inplane_angles(approaches: np.ndarray, closings: np.ndarray) -> np.ndarray:
    """(M,) the closing axes' angles about the approaches in [0, π) (a jaw turned half a turn
    is the same grasp); a closing axis off the plane normal to its approach (a quantised view)
    is projected onto it."""
    y0, z0 = view_frame(approaches)
    return np.mod(np.arctan2((closings * z0).sum(1), (closings * y0).sum(1)), np.pi)


def view_classes(approaches: np.ndarray, views: np.ndarray) -> np.ndarray:
    """(M,) the nearest view to each -approach (the gripper approaches along -view)."""
    return np.argmax(-approaches @ views.T, axis=1).astype(np.int64)


def pose_bins(
    approaches: np.ndarray, closings: np.ndarray, depths: np.ndarray, params: SceneParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(view, angle, depth) classes of (M,) grasps; the angle about the chosen view's approach."""
    views = approach_views(params.num_views)
    view = view_classes(approaches, views)
    angle = inplane_angles(-views[view], closings)
    angle_bin = np.minimum((angle / np.pi * params.num_angles).astype(np.int64), params.num_angles - 1)
    depth_bin = np.argmin(np.abs(depths[:, None] - np.asarray(params.depths)[None, :]), axis=1).astype(np.int64)
    return view, angle_bin, depth_bin


# --------------------------------------------------------------------------- labels of one view


def hop_levels(score: np.ndarray, valid: np.ndarray, max_hop_level: int) -> np.ndarray:
    """Sec. 3.5: S_h = floor((S - S_min) / (S_max - S_min) H_S) over the labelled points; 0 elsewhere."""
    level = np.zeros(len(score), np.float32)
    if not valid.any():
        return level
    low, high = float(score[valid].min()), float(score[valid].max())
    if high > low:
        level[valid] = np.floor((score[valid] - low) / (high - low) * max_hop_level)
    return level


def assign_contacts(points: np.ndarray, is_object: np.ndarray, contacts: np.ndarray, radius: float) -> np.ndarray:
    """(C, 2) index of each contact's nearest point of ``points`` (same frame), -1 where that is
    further than ``radius`` or not an object point: where a grasp touched, as far as the drawn points tell."""
    if len(contacts) == 0:
        return np.zeros((0, 2), np.int64)
    distance, nearest = cKDTree(points).query(contacts.reshape(-1, 3))
    nearest = nearest.astype(np.int64)
    return np.where((distance <= radius) & is_object[nearest], nearest, -1).reshape(-1, 2)


def points_near_contacts(
    points: np.ndarray, is_object: np.ndarray, contacts: np.ndarray, radius: float
) -> tuple[np.ndarray, np.ndarray]:
    """(point, candidate) index pairs, each once: every object point within ``radius`` of one of
    the candidate's contacts (``contacts`` (C, 2, 3), the points' frame)."""
    balls = cKDTree(points).query_ball_point(contacts.reshape(-1, 3), radius) if len(contacts) else []
    counts = np.asarray([len(b) for b in balls], np.int64)
    if not counts.sum():
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    pair_point = np.concatenate([np.asarray(b, np.int64) for b in balls])
    pair_candidate = np.repeat(np.arange(len(balls)) // 2, counts)
    keep = is_object[pair_point]
    pairs = np.unique(np.stack([pair_point[keep], pair_candidate[keep]]), axis=1)
    return pairs[0], pairs[1]


def objects_without_candidates(
    points: np.ndarray, instance: np.ndarray, candidates: GraspBatch, reach: float = OBJECT_REACH
) -> np.ndarray:
    """(N,) bool: the points of every object (``instance`` >= 0) with no candidate's contact or
    centre (the contacts' midpoint) within ``reach`` of any of its points."""
    if len(candidates) == 0:
        return instance >= 0
    anchors = np.concatenate([candidates.contacts.reshape(-1, 3), candidates.contacts.mean(axis=1)])
    distance, _ = cKDTree(anchors).query(points)
    reached = np.unique(instance[(distance <= reach) & (instance >= 0)])
    return (instance >= 0) & ~np.isin(instance, reached)


def point_labels(
    object_mask: np.ndarray,
    near: tuple[np.ndarray, np.ndarray],
    contact_points: np.ndarray,
    candidates: GraspBatch,
    executed: np.ndarray,
    success: np.ndarray,
    params: SceneParams,
    ungraspable: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """The per-point labels of one view (the module docstring's rules). ``near``: the (point,
    candidate) pairs of ``points_near_contacts``; ``contact_points`` (C, 2): ``assign_contacts``;
    ``candidates`` scored, in the points' frame; ``executed`` / ``success`` (C,) per candidate;
    ``ungraspable`` (N,) bool: the points of objects with no candidate at all
    (``objects_without_candidates``), labelled S = 0."""
    n = len(object_mask)
    ran = np.flatnonzero(executed)
    touched = contact_points[ran].reshape(-1)  # the points an executed grasp's contacts are nearest
    on_point = touched >= 0
    pair_point = np.concatenate([near[0], touched[on_point]])
    pair_candidate = np.concatenate([near[1], np.repeat(ran, 2)[on_point]])
    at_contact = np.arange(len(pair_point)) >= len(near[0])
    # a grasp's value: its outcome where it was executed, else its analytic S
    value = np.where(executed[pair_candidate], success[pair_candidate], candidates.scores[pair_candidate])
    # Per point, the pair that sets its labels: an executed grasp's own contact point first (the
    # trial is ground truth there), then the highest value (lexsort's last key is the primary one).
    order = np.lexsort((-value, ~at_contact, pair_point))
    points, first = np.unique(pair_point[order], return_index=True)
    best, deciding = pair_candidate[order][first], order[first]

    labels: dict[str, np.ndarray] = {
        "object_mask": object_mask.copy(),
        "grasp_score": np.zeros(n, np.float32),
        # background and objects without a candidate: S = 0, labelled; other object points only with one
        "score_valid": ~object_mask | (ungraspable if ungraspable is not None else False),
        "analytic_score": np.full(n, np.nan, np.float32),
        "executed": np.zeros(n, bool),
        "success": np.zeros(n, bool),
        "view": np.zeros(n, np.int64),
        "angle": np.zeros(n, np.int64),
        "depth": np.zeros(n, np.int64),
        "width": np.zeros(n, np.float32),
        "pose_valid": np.zeros(n, bool),
        "approach": np.full((n, 3), np.nan, np.float32),
        "closing": np.full((n, 3), np.nan, np.float32),
        "grasp_depth": np.full(n, np.nan, np.float32),
    }
    labels["ungraspable"] = ungraspable.copy() if ungraspable is not None else np.zeros(n, bool)
    np.fmax.at(labels["analytic_score"], pair_point, candidates.scores[pair_candidate].astype(np.float32))
    labels["executed"][points] = at_contact[deciding]
    labels["success"][points] = at_contact[deciding] & success[best]
    labels["grasp_score"][points] = value[deciding]
    labels["score_valid"][points] = True
    labels["hop_level"] = hop_levels(labels["grasp_score"], labels["score_valid"], params.max_hop_level)

    chosen = candidates[best]
    view, angle, depth = pose_bins(chosen.approaches, chosen.closings, chosen.depths, params)
    gripper = gripper_preset(params.gripper)
    labels["view"][points], labels["angle"][points], labels["depth"][points] = view, angle, depth
    labels["width"][points] = np.clip(chosen.widths, gripper.min_width, gripper.max_width)
    labels["pose_valid"][points] = np.where(executed[best], success[best], chosen.quality_classes > 0)
    labels["approach"][points], labels["closing"][points] = chosen.approaches, chosen.closings
    labels["grasp_depth"][points] = chosen.depths
    return labels


def choose_trials(scored: GraspBatch, budget: int, rng: np.random.Generator) -> np.ndarray:
    """The candidates to execute: the analytic top one (the highest S among the force-closure
    ones, as ``rank_grasps`` orders them), then a random draw, force-closure ones twice as likely."""
    chosen: list[int] = []
    closing = np.flatnonzero(scored.quality_classes > 0)
    if len(closing) and budget > 0:
        chosen.append(int(closing[np.argmax(scored.scores[closing])]))
    weights = np.where(scored.quality_classes > 0, 2.0, 1.0)
    weights[chosen] = 0.0
    extra = min(budget - len(chosen), int((weights > 0).sum()))
    if extra > 0:
        chosen += rng.choice(len(scored), extra, replace=False, p=weights / weights.sum()).tolist()
    return np.asarray(chosen, dtype=np.int64)


def outcome_index(result: GraspOutcome) -> int:
    """``trials.OUTCOMES``: success, slip (closed on an object, did not hold it), miss, collision."""
    if result.outcome == "collision":
        return OUTCOMES.index("collision")
    if result.success:
        return OUTCOMES.index("success")
    return OUTCOMES.index("slip" if result.closed_on else "miss")


def scene_pool(
    by_family: Mapping[str, Sequence[ObjectSpec]], rng: np.random.Generator, size: int = POOL_SIZE
) -> list[ObjectSpec]:
    """``size`` objects, each of a uniformly drawn family, then a uniform object of it."""
    names = list(by_family)
    picks = rng.integers(len(names), size=size)
    return [by_family[names[f]][int(rng.integers(len(by_family[names[f]])))] for f in picks]


def network_box(config: CellConfig, params: SceneParams) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) world-frame box the network's points are drawn from: the workspace, narrowed
    to ``crop_half_extent`` about the table centre in x and y when that is set."""
    lower, upper = config.workspace
    if params.crop_half_extent is None:
        return lower, upper
    lower, upper = lower.copy(), upper.copy()
    lower[:2] = np.maximum(lower[:2], config.center[:2] - params.crop_half_extent)
    upper[:2] = np.minimum(upper[:2], config.center[:2] + params.crop_half_extent)
    return lower, upper


def scene_labels(
    cell: BaxterCell,
    by_family: Mapping[str, Sequence[ObjectSpec]],
    params: SceneParams,
    rng: np.random.Generator,
) -> dict[str, np.ndarray] | None:
    """One scene's points, labels and trials (the module docstring's steps); None when the
    cell placed nothing, the box holds fewer than ``num_points`` points or no table is found."""
    lo, hi = params.objects_per_scene
    cell.config = replace(cell.config, objects_per_scene=int(rng.integers(lo, hi + 1)))
    placed = cell.reset_scene("pile", rng, scene_pool(by_family, rng))
    if not placed:
        return None
    observation = cell.observe(rng)
    lower, upper = cell.config.workspace
    inside = np.all((observation.points >= lower) & (observation.points <= upper), axis=1)
    points, bodies = observation.points[inside], observation.body_ids[inside]
    if len(points) > params.max_points:
        thin = np.sort(rng.choice(len(points), params.max_points, replace=False))
        points, bodies = points[thin], bodies[thin]
    box_lower, box_upper = network_box(cell.config, params)
    in_box = np.flatnonzero(np.all((points >= box_lower) & (points <= box_upper), axis=1))
    if len(in_box) < params.num_points:
        return None
    drawn = np.sort(rng.choice(in_box, params.num_points, replace=False))
    net_points, net_bodies = points[drawn], bodies[drawn]
    # PyBullet's body ids depend on what the cell made before; the index into the pile does not
    instance = np.full(len(drawn), -1, np.int64)
    for i, body in enumerate(cell.object_bodies()):
        instance[net_bodies == body] = i
    object_mask = instance >= 0

    options = PlanOptions(frame="base", camera_pose=observation.T_world_camera, seed=int(rng.integers(2**31 - 1)))
    try:
        scene = segment_scene(validate_points(points, Limits()), options)
    except ValueError:  # no table found, too few points: no table frame for the network's input
        return None
    # The network sees the table frame (z up, table z = 0, origin under the view's centroid), as
    # every stage after the plane does: decimetre inputs a few units across, not the base frame's
    # ~7 (float32 kNN distances and the position embedding lose digits far from the origin), and
    # views and angles relative to the table's up wherever the robot stands. Candidates are in it.
    T_table_world = scene.T_table_cloud
    net_points = T_table_world.apply(net_points)
    scored = GraspBatch()
    if scene.objects:
        sampled = sample_scene(scene, options, np.random.default_rng(options.seed))
        scored = evaluate_grasps(sampled.candidates, sampled.grasp_objects, options.gripper, ScoreParams())

    rows = choose_trials(scored, params.trials_per_scene, rng) if len(scored) else np.zeros(0, np.int64)
    outcome = np.zeros(len(rows), np.int64)
    T_world_table = T_table_world.inverse()
    world = scored[rows].transformed(T_world_table.rotation.as_matrix(), T_world_table.translation)
    grasps = [Transform(Rotation.from_matrix(world.rotation_matrices[i]), world.positions[i]) for i in range(len(rows))]
    object_bodies = cell.object_bodies()
    targets = [
        target_body(
            observation, PlannedGrasp(T, float(world.widths[i]), float(world.scores[i]), 0, 0, 0), object_bodies
        )
        for i, T in enumerate(grasps)
    ]
    for i, result in enumerate(cell.attempt_each(grasps, targets)):
        outcome[i] = outcome_index(result)

    executed = np.zeros(len(scored), bool)
    success = np.zeros(len(scored), bool)
    executed[rows], success[rows] = True, outcome == OUTCOMES.index("success")
    assigned = assign_contacts(net_points, object_mask, scored.contacts, params.contact_radius)
    near = points_near_contacts(net_points, object_mask, scored.contacts, params.contact_radius)
    ungraspable = objects_without_candidates(net_points, instance, scored)
    labels = point_labels(object_mask, near, assigned, scored, executed, success, params, ungraspable)
    return labels | {
        "points": net_points.astype(np.float32),
        "instance": instance,
        "T_world_camera": observation.T_world_camera.as_matrix().astype(np.float32),
        "T_table_world": T_table_world.as_matrix().astype(np.float32),
        "scene_objects": np.asarray(len(placed), np.int64),
        "scene_candidates": np.asarray(len(scored), np.int64),
        "scene_object_names": np.asarray(",".join(o.spec.name for o in cell.placed)),
        "trial_outcome": outcome,
        "trial_top": np.arange(len(rows)) < (1 if (scored.quality_classes > 0).any() else 0),
        "trial_score": scored.scores[rows].astype(np.float32),
        "trial_points": assigned[rows],
    }


SCENE_FIELDS = (
    "points",
    "instance",
    "object_mask",
    "grasp_score",
    "score_valid",
    "ungraspable",
    "hop_level",
    "analytic_score",
    "executed",
    "success",
    "view",
    "angle",
    "depth",
    "width",
    "pose_valid",
    "approach",
    "closing",
    "grasp_depth",
    "T_world_camera",
    "T_table_world",
    "scene_objects",
    "scene_candidates",
    "scene_object_names",
)
TRIAL_FIELDS = ("trial_outcome", "trial_top", "trial_score", "trial_points")


# --------------------------------------------------------------------------- shards and the driver


_worker: dict[str, Any] = {}


def _worker_cell(config: CellConfig) -> BaxterCell:
    """One cell per process (making one costs ~1 s), kept across its scenes."""
    if _worker.get("config") != config:
        if "cell" in _worker:
            _worker["cell"].close()
        _worker.update(config=config, cell=BaxterCell(config, objects=()))
    cell: BaxterCell = _worker["cell"]
    return cell


def scene_seed(params: SceneParams, family_names: Sequence[str], index: int) -> list[int]:
    """The scene's generator seed: the run's seed, the families (so a held-out file's piles are
    not the training file's layouts with other objects) and the scene's index."""
    digest = hashlib.sha256(",".join(family_names).encode()).digest()
    return [params.seed, int.from_bytes(digest[:4], "little"), index]


@dataclass(frozen=True)
class ShardJob:
    index: int
    params: SceneParams
    family_names: tuple[str, ...]
    shard: Path
    cache_dir: Path


def _shard_job(job: ShardJob) -> tuple[int, bool, float]:
    """Make the scene's shard unless it exists: (index, made now, CPU seconds it cost)."""
    if job.shard.exists():
        with np.load(job.shard) as part:
            return job.index, False, float(part["cpu_s"])
    start = time.process_time()
    cell = _worker_cell(CellConfig(cache_dir=job.cache_dir, depth_noise_std=job.params.depth_noise))
    by_family = {f: families.family_objects([f], job.cache_dir) for f in job.family_names}
    rng = np.random.default_rng(scene_seed(job.params, job.family_names, job.index))
    labels = scene_labels(cell, by_family, job.params, rng)
    cell.clear()
    shard: dict[str, Any] = labels if labels is not None else {}
    shard |= {"empty": np.asarray(labels is None), "cpu_s": np.asarray(time.process_time() - start)}
    tmp = job.shard.with_suffix(f".{os.getpid()}.tmp.npz")
    np.savez(tmp, **shard)
    tmp.replace(job.shard)
    return job.index, True, float(shard["cpu_s"])


def generate(
    out: Path,
    family_names: tuple[str, ...],
    scenes: int,
    params: SceneParams,
    *,
    workers: int = 1,
    cache_dir: Path = families.DEFAULT_CACHE_DIR,
    quiet: bool = False,
) -> dict[str, Any]:
    """Write ``out`` (and ``<out>.summary.json`` / ``.md``) from ``scenes`` scenes; returns the summary."""
    start = time.perf_counter()
    split = split_of(family_names)
    work = out.with_name(out.stem + ".work") / params.digest(family_names)
    work.mkdir(parents=True, exist_ok=True)
    jobs = [ShardJob(i, params, family_names, work / f"scene_{i:05d}.npz", Path(cache_dir)) for i in range(scenes)]
    made, cpu_s = 0, 0.0
    bar = tqdm(total=len(jobs), desc="graphgrasp scenes", unit="scene", disable=quiet)
    results = []
    if workers > 1:
        with multiprocessing.get_context("spawn").Pool(workers) as pool:
            for result in pool.imap_unordered(_shard_job, jobs):
                results.append(result)
                bar.update()
    else:
        for job in jobs:
            results.append(_shard_job(job))
            bar.update()
    bar.close()
    for _, now, seconds in results:
        made += int(now)
        cpu_s += seconds

    parts = []
    for job in jobs:
        with np.load(job.shard) as part:
            if not bool(part["empty"]):
                parts.append({k: part[k] for k in (*SCENE_FIELDS, *TRIAL_FIELDS)} | {"scene_index": job.index})
    if not parts:
        raise ValueError(f"{out}: none of the {scenes} scenes could be built (nothing placed or too few points)")
    data: dict[str, Any] = {k: np.stack([p[k] for p in parts]) for k in SCENE_FIELDS}
    data["scene_index"] = np.asarray([p["scene_index"] for p in parts], np.int64)
    for k in TRIAL_FIELDS:
        data[k] = np.concatenate([p[k] for p in parts])
    data["trial_scene"] = np.concatenate([np.full(len(p["trial_outcome"]), i, np.int64) for i, p in enumerate(parts)])
    box = network_box(CellConfig(), params)
    summary = summarize(data, scenes, split, family_names, params, time.perf_counter() - start, cpu_s, made, box)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.stem + f".{os.getpid()}.tmp.npz")
    np.savez_compressed(tmp, **data, meta=np.asarray(json.dumps(summary | {"git_commit": git_commit()})))
    tmp.replace(out)
    Path(str(out) + ".summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    Path(str(out) + ".summary.md").write_text(summary_markdown(summary, out))
    return summary


def _mean(values: np.ndarray) -> float | None:
    return float(values.mean()) if values.size else None


def summarize(
    data: Mapping[str, np.ndarray],
    scenes: int,
    split: str,
    family_names: Sequence[str],
    params: SceneParams,
    wall_s: float,
    cpu_s: float,
    made: int,
    box: tuple[np.ndarray, np.ndarray],
) -> dict[str, Any]:
    mask, outcome = data["object_mask"], data["trial_outcome"]
    return {
        "split": split,
        "families": list(family_names),
        "scenes_asked": scenes,
        "scenes": len(data["scene_index"]),
        "shards_made": made,
        "shards_reused": scenes - made,
        "points_per_scene": params.num_points,
        "object_fraction": _mean(mask),
        "objects_per_scene": _mean(data["scene_objects"]),
        "candidates_per_scene": _mean(data["scene_candidates"]),
        # of the object points: with a score label (a candidate's contact), with a pose label
        "object_points_scored": _mean(data["score_valid"][mask]),
        # of the object points: on an object with no candidate at all (scored S = 0)
        "object_points_ungraspable": _mean(data["ungraspable"][mask]),
        "object_points_posed": _mean(data["pose_valid"][mask]),
        "executed_points": int(data["executed"].sum()),
        "trials": len(outcome),
        "outcomes": {o: int((outcome == i).sum()) for i, o in enumerate(OUTCOMES)},
        "trial_success_rate": _mean(outcome == 0),
        "top_success_rate": _mean(outcome[data["trial_top"].astype(bool)] == 0),
        "wall_s": round(wall_s, 1),
        # CPU seconds of every shard (those reused: what they cost when made)
        "cpu_s": round(cpu_s, 1),
        "scenes_per_cpu_s": round(scenes / cpu_s, 4) if cpu_s > 0 else None,
        "params": asdict(params),
        # the box the network's points come from (world = base frame): what serving must crop to
        "network_box": {"lower": box[0].tolist(), "upper": box[1].tolist()},
        "shard_format": SHARD_FORMAT,
    }


def summary_markdown(summary: Mapping[str, Any], out: Path) -> str:
    def fmt(v: float | None) -> str:
        return "-" if v is None else f"{v:.3f}"

    lines = [
        f"# GraphGrasp scenes `{out.name}` ({summary['split']})",
        "",
        f"{summary['scenes']} of {summary['scenes_asked']} scenes (families: {', '.join(summary['families'])}), "
        f"{summary['points_per_scene']} points each; {summary['shards_made']} shards made, "
        f"{summary['shards_reused']} reused; {summary['cpu_s']} CPU-s, {summary['scenes_per_cpu_s']} scenes per "
        f"CPU-second, {summary['wall_s']} s wall.",
        "",
        "| objects/scene | object fraction | object points scored | on objects without a candidate "
        "| posed | trials | success | top success |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
        f"| {fmt(summary['objects_per_scene'])} | {fmt(summary['object_fraction'])} | "
        f"{fmt(summary['object_points_scored'])} | {fmt(summary['object_points_ungraspable'])} | "
        f"{fmt(summary['object_points_posed'])} | {summary['trials']} | "
        f"{fmt(summary['trial_success_rate'])} | {fmt(summary['top_success_rate'])} |",
        "",
        "Outcomes: " + ", ".join(f"{k} {v}" for k, v in summary["outcomes"].items()),
    ]
    return "\n".join(lines) + "\n"


def read_meta(path: Path) -> dict[str, Any]:
    """A dataset file's ``meta`` JSON."""
    with np.load(path) as data:
        meta: dict[str, Any] = json.loads(str(data["meta"]))
    return meta


def network_config(text: str | None) -> GraphGraspConfig:
    """``--config-json``: GraphGraspConfig overrides as inline JSON (an object) or a JSON file's path."""
    return GraphGraspConfig.from_dict({**GraphGraspConfig().to_dict(), **parse_config(text)})


def command_line(prog: str, doc: str | None) -> argparse.ArgumentParser:
    """The parser of one of this package's commands, its module docstring as the help."""
    return argparse.ArgumentParser(prog=prog, description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)


def build_parser() -> argparse.ArgumentParser:
    p = command_line("python -m models.graphgrasp.dataset", __doc__)
    d = SceneParams()
    p.add_argument("--out", type=Path, required=True, help="the .npz to write; <out>.work/ holds its shards")
    # no default: a file is a training or a held-out split, and the command should say which
    p.add_argument(
        "--families",
        required=True,
        help="'train', 'held_out' or comma-separated family names (client.sim.families), not both kinds",
    )
    p.add_argument("--scenes", type=int, required=True, help="scenes (one view each): indices 0 .. N-1")
    p.add_argument("--seed", type=int, default=d.seed, help="with the families and the index, a scene's seed")
    p.add_argument(
        "--objects-per-scene",
        type=parse_objects_per_scene,
        default=d.objects_per_scene,
        help="N or LO-HI objects in each pile (default 1-5)",
    )
    p.add_argument("--trials-per-scene", type=int, default=d.trials_per_scene, help="grasps executed per view")
    p.add_argument("--contact-radius", type=float, default=d.contact_radius, help="m, contact to drawn point")
    p.add_argument("--depth-noise", type=float, default=d.depth_noise, help="m, the camera's gaussian depth noise")
    p.add_argument("--config-json", help="GraphGraspConfig overrides (JSON text or file): the label fields")
    p.add_argument("--workers", type=int, default=1, help="scenes made side by side, one cell a process")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    family_names = families.parse_families(args.families)
    params = SceneParams.from_config(
        network_config(args.config_json),
        objects_per_scene=args.objects_per_scene,
        trials_per_scene=args.trials_per_scene,
        contact_radius=args.contact_radius,
        depth_noise=args.depth_noise,
        seed=args.seed,
    )
    summary = generate(args.out, family_names, args.scenes, params, workers=args.workers, quiet=args.quiet)
    print(summary_markdown(summary, args.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
