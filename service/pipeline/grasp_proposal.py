"""Stage 3a (optional): GraphGrasp's network on the whole scene, to seed the sampler or to
propose the candidates themselves.

The GraphGrasp network (``models/graphgrasp``, the GraphGrasp paper Sec. 3.3-3.6) scores the
points of a whole scene: its per-point grasp score S is trained on where the service's own
candidates touched an object, valued by their executed outcome where one was executed and by the
paper's multi-metric score elsewhere (``models.graphgrasp.dataset``); at its top-K grasp nodes it
also gives a grasp pose in GraspNet's terms (approach view, in-plane angle, depth, width). Two uses:

- **Seeds** (``sample.proposal_weight`` w > 0): each object's seeds are drawn with probability
  (1 - w) / n + w S_i / sum(S) over its n points (S_i: the score of the network point nearest
  point i, 0 beyond ``NEAR``), so w = 0 is the uniform draw and w = 1 draws only where the
  network sees a grasp. The antipodal sampler does the rest.
- **Candidates** (``sample.candidates`` = "graph"): no antipodal search. Each grasp node on an
  object (its nearest object point within ``NEAR``) gives its ``POSE_VIEWS`` most likely views
  times ``POSE_ANGLES`` most likely angles (bin centres), at its most likely depth bin: the
  approach is -view, the closing axis the angle about it in GraspNet's reference frame
  (``view_frame``), and since the labels put a grasp at the points near its contacts, the node
  is one contact and the contact line's midpoint lies half the predicted object width (the
  opening less ``width_margin``) along the closing axis, on either side (both are tried: the
  jaw check centres the jaws on what lies between them). Those frames go through the sampler's
  own depth, reach, collision and centring checks (``sampling.frames_at``,
  ``grasps_from_frames``) and the plan's scorer ranks them like any candidate.

Input as the network was trained on it (the card's ``preprocessing``): the request's points
(not the voxel grid's: the training views were the camera's points, thinned at random) in the
table frame, cropped to ``crop`` (|x - center_x|, |y - center_y| <= ``half_extent_xy``, z in
[``z_min``, ``z_max``]: the training crop about the cell's table centre, where that lay on average
in the table frame, ``models.graphgrasp.train.serving_crop``), ``num_points`` of them drawn at
random from the plan's own generator for this stage (with replacement when the crop holds
fewer), one onnxruntime run. Objects outside the crop get no proposal (weight 0 everywhere, so
the uniform share alone draws their seeds; no graph candidates).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from service.core.grasp import GraspBatch
from service.core.gripper import GripperGeometry
from service.core.params import SampleParams
from service.core.transform import Transform
from service.pipeline.objects import ObjectCloud
from service.pipeline.sampling import ObjectGrasps, ReachLimit, SampledGrasps, frames_at, grasps_from_frames
from service.runtime.onnx_model import ModelLoadError, OnnxModel

SCORE_OUTPUT = "grasp_score"  # (B, N): S at the network's object-graph nodes, 0 elsewhere
# (B, K, ...) at the K grasp nodes, row i at grasp_points[:, i]
POSE_OUTPUTS = ("grasp_points", "view_probabilities", "angle_probabilities", "depth_probabilities", "width")
# m: an object point takes the score of the nearest network point this close, and a grasp node
# belongs to the object with a point this close. The network sees ~2,000 of the scene's points,
# ~7 mm apart on a 30 cm crop; completed hidden sides lie up to a few cm from any seen point, so
# they mostly take the uniform share.
NEAR = 0.015
# Frames per grasp node for sample.candidates = "graph": its most likely views times angles (times
# the two sides of the contact), so a node whose first choice the checks reject still offers others.
POSE_VIEWS = 2
POSE_ANGLES = 2


@dataclass(frozen=True)
class ProposalCrop:
    """The box, table frame, the network's points are drawn from (the card's ``crop``)."""

    center_x: float
    center_y: float
    half_extent_xy: float
    z_min: float
    z_max: float

    FIELDS = ("center_x", "center_y", "half_extent_xy", "z_min", "z_max")

    @classmethod
    def from_card(cls, preprocessing: dict[str, Any], where: str) -> ProposalCrop:
        crop = preprocessing.get("crop")
        if not isinstance(crop, dict) or not set(cls.FIELDS) <= set(crop):
            raise ModelLoadError(f"{where}: the card's preprocessing has no crop ({', '.join(cls.FIELDS)})")
        return cls(*(float(crop[name]) for name in cls.FIELDS))

    def inside(self, points: np.ndarray) -> np.ndarray:
        return (
            (np.abs(points[:, 0] - self.center_x) <= self.half_extent_xy)
            & (np.abs(points[:, 1] - self.center_y) <= self.half_extent_xy)
            & (points[:, 2] >= self.z_min)
            & (points[:, 2] <= self.z_max)
        )


@dataclass(frozen=True)
class GraspPoses:
    """The network's pose outputs at its K grasp nodes (table frame), and the card's bins."""

    points: np.ndarray  # (K, 3) the grasp nodes
    view_probabilities: np.ndarray  # (K, V)
    angle_probabilities: np.ndarray  # (K, A) bins of [0, π)
    depth_probabilities: np.ndarray  # (K, D)
    width: np.ndarray  # (K,) m, the opening
    views: np.ndarray  # (V, 3) view class i; the approach is -views[i]
    depths: np.ndarray  # (D,) m, the depth bins: contacts this far behind the fingertips


@dataclass(frozen=True)
class GraspProposal:
    """The network's points (table frame), their grasp scores S in [0, 1], and (when asked
    for) its poses at the grasp nodes."""

    points: np.ndarray  # (M, 3)
    scores: np.ndarray  # (M,)
    poses: GraspPoses | None = None

    def point_scores(self, points: np.ndarray) -> np.ndarray:
        """(P,) S of the nearest network point to each of ``points`` (table frame), 0 beyond ``NEAR``."""
        if len(points) == 0 or len(self.points) == 0:
            return np.zeros(len(points))
        distance, nearest = cKDTree(self.points).query(points, distance_upper_bound=NEAR)
        found = np.isfinite(distance)
        scores = np.zeros(len(points))
        scores[found] = self.scores[nearest[found]]
        return scores

    def seed_weights(self, objects: Sequence[ObjectCloud], proposal_weight: float) -> list[np.ndarray]:
        """Per object, the seed-draw probabilities of its points (the module docstring's mix)."""
        weights = []
        for obj in objects:
            n = len(obj.points)
            uniform = np.full(n, 1.0 / max(n, 1))
            scores = self.point_scores(obj.points)
            total = scores.sum()
            p = uniform if total <= 0 else (1.0 - proposal_weight) * uniform + proposal_weight * scores / total
            # w = 1 leaves unscored points at 0; a draw of more seeds than scored points then
            # takes the rest uniformly (choice without replacement needs that many nonzero)
            p = p + 1e-9 * uniform
            weights.append(p / p.sum())
        return weights


def view_frame(approaches: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """GraspNet's reference axes about each approach (``batch_viewpoint_params_to_matrix``):
    y0 = (-a_y, a_x, 0) normalised ((0, 1, 0) for a vertical approach), z0 = a x y0. The closing
    axis at in-plane angle θ is cos θ y0 + sin θ z0; (M, 3) each."""
    y0 = np.stack([-approaches[:, 1], approaches[:, 0], np.zeros(len(approaches))], axis=1)
    norm = np.linalg.norm(y0, axis=1, keepdims=True)
    y0 = np.where(norm > 1e-9, y0 / np.maximum(norm, 1e-12), [0.0, 1.0, 0.0])
    return y0, np.cross(approaches, y0)


def _top(probabilities: np.ndarray, count: int) -> np.ndarray:
    """(K, count) the classes of highest probability, most likely first."""
    count = min(count, probabilities.shape[1])
    return np.argsort(-probabilities, axis=1, kind="stable")[:, :count]


def pose_axes(poses: GraspPoses, views: int = POSE_VIEWS, angles: int = POSE_ANGLES) -> dict[str, np.ndarray]:
    """Per grasp node, its ``views`` x ``angles`` most likely poses: ``node`` (M,) into the K
    nodes, ``approach`` and ``closing`` (M, 3) unit and orthogonal, ``depth`` (M,) m and
    ``width`` (M,) m (the node's most likely depth bin and its opening)."""
    k = len(poses.points)
    top_views, top_angles = _top(poses.view_probabilities, views), _top(poses.angle_probabilities, angles)
    nv, na = top_views.shape[1], top_angles.shape[1]
    node = np.repeat(np.arange(k), nv * na)
    view = np.repeat(top_views, na, axis=1).reshape(-1)
    angle_bin = np.tile(top_angles, (1, nv)).reshape(-1)
    approach = -poses.views[view]
    y0, z0 = view_frame(approach)
    theta = (angle_bin + 0.5) * np.pi / poses.angle_probabilities.shape[1]  # the bin's centre
    closing = np.cos(theta)[:, None] * y0 + np.sin(theta)[:, None] * z0
    depth = poses.depths[np.argmax(poses.depth_probabilities, axis=1)][node]
    return {"node": node, "approach": approach, "closing": closing, "depth": depth, "width": poses.width[node]}


def proposed_grasps(
    proposal: GraspProposal,
    objects: Sequence[ObjectCloud],
    obstacles: np.ndarray,
    obstacle_labels: np.ndarray,
    gripper: GripperGeometry,
    params: SampleParams,
    reach: ReachLimit,
    only: set[int] | None = None,
) -> SampledGrasps:
    """``sample.candidates`` = "graph": the candidates from the network's poses (the module
    docstring), checked as the sampler checks its own; ``only``: those object ids alone."""
    if proposal.poses is None:
        raise ValueError("the proposal was made without its poses (propose(..., poses=True))")
    if not objects or len(proposal.poses.points) == 0 or len(obstacles) == 0:
        return SampledGrasps(GraspBatch())
    owner = np.concatenate([np.full(len(obj.points), i) for i, obj in enumerate(objects)])
    distance, nearest = cKDTree(np.concatenate([obj.points for obj in objects])).query(
        proposal.poses.points, distance_upper_bound=NEAR
    )
    node_object = np.where(np.isfinite(distance), owner[np.minimum(nearest, len(owner) - 1)], -1)
    axes = pose_axes(proposal.poses)
    half_extent = np.maximum(axes["width"] - params.width_margin, 0.0) / 2
    found: list[ObjectGrasps] = []
    for i, obj in enumerate(objects):
        if only is not None and obj.id not in only:
            continue
        rows = np.flatnonzero(node_object[axes["node"]] == i)
        # the node is one contact; the contact line's midpoint is on one side of it or the other
        rows2 = np.concatenate([rows, rows])
        side = np.repeat([1.0, -1.0], len(rows))[:, None]
        middle = proposal.poses.points[axes["node"][rows2]] + side * half_extent[rows2, None] * axes["closing"][rows2]
        frames = frames_at(
            axes["approach"][rows2], axes["closing"][rows2], middle, gripper, axes["depth"][rows2], reach
        )
        found.append(grasps_from_frames(obj, frames, obstacles, obstacle_labels, gripper, params, reach))
    kept = [obj for obj in objects if only is None or obj.id in only]
    return SampledGrasps(
        GraspBatch.concatenate([o.grasps for o in found]),
        {obj.id: o.out_of_reach for obj, o in zip(kept, found, strict=True) if o.out_of_reach is not None},
    )


def check_model(model: OnnxModel) -> ProposalCrop:
    """The crop of a grasp-proposal model, and that it has the outputs used here (ModelLoadError if not)."""
    missing = [name for name in (SCORE_OUTPUT, *POSE_OUTPUTS) if name not in model.output_names]
    if missing:
        raise ModelLoadError(f"{model.directory}: a grasp-proposal graph needs the outputs {missing}")
    if list(model.input_shapes) != ["points"]:
        inputs = list(model.input_shapes)
        raise ModelLoadError(f"{model.directory}: a grasp-proposal graph takes points alone, not {inputs}")
    for key in ("num_points", "views", "depths"):
        if key not in model.preprocessing:
            raise ModelLoadError(f"{model.directory}: the card's preprocessing has no {key}")
    return ProposalCrop.from_card(model.preprocessing, str(model.directory))


def propose(
    model: OnnxModel, points: np.ndarray, T_table_cloud: Transform, rng: np.random.Generator, *, poses: bool = False
) -> GraspProposal:
    """Run the network on the request's ``points`` (cloud frame, finite or not); ``poses``:
    its grasp nodes' poses too (``sample.candidates`` = "graph")."""
    crop = check_model(model)
    num_points = int(model.preprocessing["num_points"])
    table = T_table_cloud.apply(points)
    with np.errstate(invalid="ignore"):  # a non-finite point compares False: outside the crop
        table = table[crop.inside(table)]
    if len(table) == 0:
        return GraspProposal(np.zeros((0, 3)), np.zeros(0), _no_poses(model) if poses else None)
    drawn = table[rng.choice(len(table), num_points, replace=len(table) < num_points)]
    names = [SCORE_OUTPUT, *POSE_OUTPUTS] if poses else [SCORE_OUTPUT]
    out = {k: v[0].astype(np.float64) for k, v in model.run_outputs({"points": drawn[None]}, names).items()}
    found = None
    if poses:
        found = GraspPoses(
            points=out["grasp_points"],
            view_probabilities=out["view_probabilities"],
            angle_probabilities=out["angle_probabilities"],
            depth_probabilities=out["depth_probabilities"],
            width=out["width"],
            views=np.asarray(model.preprocessing["views"], dtype=np.float64),
            depths=np.asarray(model.preprocessing["depths"], dtype=np.float64),
        )
    return GraspProposal(drawn, np.clip(out[SCORE_OUTPUT], 0.0, 1.0), found)


def _no_poses(model: OnnxModel) -> GraspPoses:
    views = np.asarray(model.preprocessing["views"], dtype=np.float64)
    depths = np.asarray(model.preprocessing["depths"], dtype=np.float64)
    angles = int(model.preprocessing.get("angle_bins", 1))
    return GraspPoses(
        np.zeros((0, 3)),
        np.zeros((0, len(views))),
        np.zeros((0, angles)),
        np.zeros((0, len(depths))),
        np.zeros(0),
        views,
        depths,
    )
