"""Every knob of the pipeline, with the papers' values as named defaults.

One frozen dataclass per stage; ``PlanOptions`` bundles them with the request's
frame and seed. The transports build a ``PlanOptions`` from the wire (every field
optional there) and call ``PlanOptions.validate`` before ``plan()``. Lengths are
metres, angles radians unless a name says ``_deg``.

A validation error names the field by its attribute path from ``PlanOptions``
(``segment.plane_distance``, ``score.weights``), never by a wire name: the one
table between the two is ``service.serving.wire.OPTION_PATHS``, which turns the
field back into the request's path for the client.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from service.core.errors import InvalidArgument, ResourceExhausted
from service.core.gripper import BAXTER_ELECTRIC, GripperGeometry
from service.core.transform import Transform

# Force-closure friction grid of the PointNet grasp-quality paper (Sec. 5.1.2):
# mu from 0.1 to 1.0 in steps of 0.1; lambda = 1/mu is the quality score.
FRICTION_GRID: tuple[float, ...] = tuple(round(0.1 * i, 1) for i in range(1, 11))
# GraphGrasp (Sec. 3.5): S = b1*S_F + b2*S_f + b3*S_s + b4*S_g + b5*S_c.
METRIC_WEIGHTS: tuple[float, float, float, float, float] = (0.7, 0.05, 0.1, 0.05, 0.1)
MIN_VOXEL_SIZE = 0.001  # m; see FilterParams.validate
METRIC_NAMES: tuple[str, ...] = ("force_closure", "flatness", "stability", "centroid", "collision_margin")
# Which score ranks the grasps: "analytic" (force closure on the observed normals +
# GraphGrasp metrics), "learned" (the PointNet grasp-quality network's expected
# class), "combined" (the network's expected quality in place of the analytic
# force-closure term, the other four metrics kept). The default is "analytic", as
# measured in the Baxter simulation: with pointnet_grasp/v1 "combined" was within
# 2 points of "analytic" in simulated success (single 98.9 vs 100 %, pile 93.0 vs
# 94.3 %, packed 95.4 vs 96.5 %) and made a plan ~8x slower (987 vs 118 ms median on
# the standard scene); the learned scorers are one request option away.
# "success" ranks the force-closure candidates by the executed-success model's
# p_success (``service.pipeline.success_features``, ``models/success_mlp``): the
# analytic metrics with the grasp's pose against the table and the opening. A
# request that names no scorer gets the server's default
# (``service.pipeline.run.default_scorer``): "success" where that model is loaded,
# since it grasped best on the held-out object family in the Baxter simulation
# (README, "Simulation"), else "analytic".
SCORERS: tuple[str, ...] = ("analytic", "learned", "combined", "success")
# sample.candidates: the antipodal sampler, or the grasp-proposal network's poses (GraphGrasp)
CANDIDATE_SOURCES: tuple[str, ...] = ("antipodal", "graph")
# Stacked-objects paper, Sec. 5.3: class security scores (pyramids first, cubes
# last). The paper has no "other" class: 0.2 (the cylinder's value, the middle of
# its range) neither promotes nor demotes an irregular object; "unknown" (no
# classifier loaded) gets the same.
SHAPE_CLASS_SCORES: dict[str, float] = {"cube": 0.1, "cylinder": 0.2, "pyramid": 0.3, "other": 0.2, "unknown": 0.2}


def _check_range(field_name: str, value: float, low: float, high: float, *, low_open: bool = False) -> None:
    bad = not np.isfinite(value) or value > high or (value <= low if low_open else value < low)
    if bad:
        bracket = "(" if low_open else "["
        raise InvalidArgument(field_name, f"must be in {bracket}{low}, {high}], got {value}")


@dataclass(frozen=True)
class Workspace:
    """Axis-aligned box in the cloud's frame: the passthrough crop of the points
    (``FilterParams.workspace``) and the reachable box of the grasp positions
    (``SampleParams.reachable_box``)."""

    lower: tuple[float, float, float]
    upper: tuple[float, float, float]

    def validate(self, field_name: str = "filter.workspace") -> None:
        lo, hi = np.asarray(self.lower, float), np.asarray(self.upper, float)
        if lo.shape != (3,) or hi.shape != (3,) or not (np.isfinite(lo).all() and np.isfinite(hi).all()):
            raise InvalidArgument(field_name, "lower and upper must be 3 finite numbers each (m)")
        if (lo >= hi).any():
            raise InvalidArgument(field_name, f"lower {lo.tolist()} must be < upper {hi.tolist()} on every axis")


@dataclass(frozen=True)
class FilterParams:
    """Stage 1. Outliers: the stacked-objects paper's Eq. (1)-(2): a point whose mean
    distance to its neighbours within ``outlier_radius`` (epsilon) exceeds
    ``outlier_mean_distance`` (d_thre), or that has fewer than
    ``outlier_min_neighbors`` neighbours, is dropped."""

    workspace: Workspace | None = None
    voxel_size: float = 0.005
    outlier_radius: float = 0.015
    outlier_mean_distance: float = 0.011
    outlier_min_neighbors: int = 4

    def validate(self) -> None:
        if self.workspace is not None:
            self.workspace.validate()
        _check_range("filter.voxel_size", self.voxel_size, 0.0, 0.1)
        # Below a millimetre the grid no longer thins a depth camera's cloud, and
        # every later stage grows as 1/voxel^2 (0.1 mm took 20 s a plan, 1 um ran
        # a replica out of memory): 0 turns downsampling off instead.
        if 0.0 < self.voxel_size < MIN_VOXEL_SIZE:
            raise InvalidArgument(
                "filter.voxel_size",
                f"must be 0 (no downsampling) or in [{MIN_VOXEL_SIZE}, 0.1] m, got {self.voxel_size}",
            )
        _check_range("filter.outlier_radius", self.outlier_radius, 0.0, 0.2, low_open=True)
        _check_range("filter.outlier_mean_distance", self.outlier_mean_distance, 0.0, 0.2, low_open=True)
        _check_range("filter.outlier_min_neighbors", self.outlier_min_neighbors, 0, 1000)


SegmentMethod = Literal["convexity", "dbscan"]


@dataclass(frozen=True)
class SegmentParams:
    """Stage 2. Support plane by RANSAC, then instances by ``method``:
    ``convexity`` (LCCP-style region growing over convex patch adjacencies) or
    ``dbscan``. Algorithm 1's filters: keep a segment when its mean height above
    the plane is below ``max_mean_height`` and it has more than ``min_points``."""

    method: SegmentMethod = "convexity"
    plane_distance: float = 0.006
    plane_iterations: int = 300
    min_height: float = 0.008  # points closer to the plane than this are table
    patch_size: float = 0.015  # voxel-patch (supervoxel seed) edge
    normal_radius: float = 0.015
    concavity_tolerance_deg: float = 15.0  # LCCP uses 10; 15 keeps flat faces whole under 1-2 mm depth noise
    adjacency_distance: float = 0.012
    step_tolerance: float = 0.005  # LCCP smoothness check: plane offset between adjacent patches beyond curvature
    # the colour cue (convexity method, clouds with rgb): patches whose mean chromaticities
    # (each colour scaled to unit length, so shading does not count) are further apart than
    # this are not joined; 0 = geometry only. Chosen on 12 stacked scenes of seed 1 in
    # `graspd bench segmentation`: 0.03 and 0.05 did as well without colour noise, but with
    # 0.02 a channel 0.05 began to split objects; then measured on seed 0's 30 (client/sim/README.md)
    color_distance: float = 0.08
    # adjacent convexity segments whose meeting points lie within this of their union's
    # convex hull are one concave object's pieces and are merged; 0 = off (segmentation.py)
    merge_concave_depth: float = 0.005
    # segments joined at this depth (as merge_concave_depth joins them) are taken as one
    # rigid body by the success model's weight features (its volume and centroid), and
    # only there; deeper, since a wrong join there moves two features, not the grasps
    # (segmentation.body_labels); 0 = each segment its own body
    body_depth: float = 0.02
    dbscan_eps: float = 0.012
    dbscan_min_points: int = 8
    min_points: int = 30
    max_mean_height: float = 0.5

    def validate(self) -> None:
        if self.method not in ("convexity", "dbscan"):
            raise InvalidArgument("segment.method", f"must be 'convexity' or 'dbscan', got {self.method!r}")
        _check_range("segment.plane_distance", self.plane_distance, 0.0, 0.1, low_open=True)
        _check_range("segment.plane_iterations", self.plane_iterations, 1, 100000)
        _check_range("segment.min_height", self.min_height, 0.0, 0.2)
        _check_range("segment.patch_size", self.patch_size, 0.0, 0.2, low_open=True)
        _check_range("segment.normal_radius", self.normal_radius, 0.0, 0.2, low_open=True)
        _check_range("segment.concavity_tolerance_deg", self.concavity_tolerance_deg, 0.0, 90.0)
        _check_range("segment.adjacency_distance", self.adjacency_distance, 0.0, 0.2, low_open=True)
        _check_range("segment.step_tolerance", self.step_tolerance, 0.0, 0.2, low_open=True)
        _check_range("segment.color_distance", self.color_distance, 0.0, 2.0)
        _check_range("segment.merge_concave_depth", self.merge_concave_depth, 0.0, 0.2)
        _check_range("segment.body_depth", self.body_depth, 0.0, 0.2)
        _check_range("segment.dbscan_eps", self.dbscan_eps, 0.0, 0.2, low_open=True)
        _check_range("segment.dbscan_min_points", self.dbscan_min_points, 1, 10000)
        _check_range("segment.min_points", self.min_points, 1, 10**7)
        _check_range("segment.max_mean_height", self.max_mean_height, 0.0, 10.0, low_open=True)


@dataclass(frozen=True)
class SampleParams:
    """Stage 3. Antipodal candidates: ``seeds_per_object`` surface points, each paired
    with an opposing surface point inside the widest friction cone of the grid;
    ``orientations`` gripper rotations about the closing axis (Darboux frame, as
    GPD), kept only when the robot can reach them: the approach never from under the
    table and at most ``max_approach_angle_deg`` from ``approach_axis`` (in the
    cloud's frame; None = straight down into the support plane), and the grasp
    position inside ``reachable_box`` (cloud frame; None = anywhere). A robot
    mounted at an angle, or one that reaches a table only from one side, sends its
    own cone and box (``service.pipeline.sampling.ReachLimit``)."""

    seeds_per_object: int = 48
    orientations: int = 8
    # per seed, also its most level partner with this many near-downward approaches; off by
    # default: it added frames to check and no measured success (see the sampling module)
    level_orientations: int = 0
    max_approach_angle_deg: float = 90.0
    approach_axis: tuple[float, float, float] | None = None  # cloud frame, any length > 0
    reachable_box: Workspace | None = None
    contact_depth: float = 0.02  # contacts this far behind the fingertips (mid-pad on Baxter)
    # an object with no collision-free grasp at contact_depth is sampled again with its
    # contacts this far behind the fingertips (0 = off): a short object resting on another,
    # whose support the fingertips would reach at the full depth (see the sampling module)
    shallow_contact_depth: float = 0.009
    width_margin: float = 0.006  # opening beyond the object's extent (3 mm a side)
    complete_hidden_sides: bool = True  # infer unseen side walls (service.pipeline.completion)
    # share of each object's seed draw placed where the grasp-proposal network (GraphGrasp)
    # scores its points graspable, the rest uniform; 0 = off (service.pipeline.grasp_proposal)
    proposal_weight: float = 0.0
    # where the candidates come from: "antipodal" (seeded pairs, steps 1-3) or "graph" (the
    # grasp-proposal network's poses at its grasp nodes, through the same checks and scorer)
    candidates: str = "antipodal"

    def validate(self) -> None:
        _check_range("sample.seeds_per_object", self.seeds_per_object, 1, 2000)
        _check_range("sample.orientations", self.orientations, 1, 64)
        _check_range("sample.level_orientations", self.level_orientations, 0, self.orientations)
        _check_range("sample.max_approach_angle_deg", self.max_approach_angle_deg, 0.0, 180.0)
        if self.approach_axis is not None:
            axis = np.asarray(self.approach_axis, dtype=float)
            if axis.shape != (3,) or not np.isfinite(axis).all() or np.linalg.norm(axis) < 1e-6:
                raise InvalidArgument(
                    "sample.approach_axis",
                    f"must be 3 finite numbers, not all zero (a direction in the cloud frame), got {axis.tolist()}",
                )
        if self.reachable_box is not None:
            self.reachable_box.validate("sample.reachable_box")
        _check_range("sample.contact_depth", self.contact_depth, 0.0, 0.2)
        _check_range("sample.shallow_contact_depth", self.shallow_contact_depth, 0.0, 0.2)
        _check_range("sample.width_margin", self.width_margin, 0.0, 0.1)
        _check_range("sample.proposal_weight", self.proposal_weight, 0.0, 1.0)
        if self.candidates not in CANDIDATE_SOURCES:
            raise InvalidArgument(
                "sample.candidates", f"must be one of {', '.join(CANDIDATE_SOURCES)}, got {self.candidates!r}"
            )


@dataclass(frozen=True)
class ScoreParams:
    """Stage 4. Force closure over ``friction_grid``; GraphGrasp metric weights
    ``weights`` in the order of ``METRIC_NAMES``; pose NMS; top-k."""

    friction_grid: tuple[float, ...] = FRICTION_GRID
    weights: tuple[float, float, float, float, float] = METRIC_WEIGHTS
    flatness_neighbors: int = 10
    nms_distance: float = 0.02
    nms_angle_deg: float = 30.0
    grasps_per_object: int = 5
    max_grasps: int = 50
    scorer: str | None = None  # one of SCORERS; None = the server's default (service.pipeline.run.default_scorer)

    def validate(self) -> None:
        if self.scorer is not None and self.scorer not in SCORERS:
            raise InvalidArgument("score.scorer", f"must be one of {list(SCORERS)}, got {self.scorer!r}")
        grid = np.asarray(self.friction_grid, dtype=float)
        if grid.ndim != 1 or grid.size < 1 or grid.size > 100 or not np.isfinite(grid).all():
            raise InvalidArgument("score.friction_grid", f"must be 1 to 100 finite values, got {list(grid)}")
        if (grid <= 0).any() or (grid > 10).any() or (np.diff(grid) <= 0).any():
            raise InvalidArgument(
                "score.friction_grid", f"must be strictly increasing values in (0, 10], got {list(grid)}"
            )
        weights = np.asarray(self.weights, dtype=float)
        if weights.shape != (5,) or not np.isfinite(weights).all() or (weights < 0).any() or weights.sum() <= 0:
            raise InvalidArgument(
                "score.weights",
                f"must be 5 non-negative numbers ({', '.join(METRIC_NAMES)}) with a positive sum, got {list(weights)}",
            )
        _check_range("score.flatness_neighbors", self.flatness_neighbors, 1, 200)
        _check_range("score.nms_distance", self.nms_distance, 0.0, 1.0)
        _check_range("score.nms_angle_deg", self.nms_angle_deg, 0.0, 180.0)
        _check_range("score.grasps_per_object", self.grasps_per_object, 1, 1000)
        _check_range("score.max_grasps", self.max_grasps, 1, 10000)


@dataclass(frozen=True)
class OrderParams:
    """Stages relate + order (stacked-objects paper, Sec. 4.2-4.3, defaults of Sec. 5.3).

    delta = psi + phi + omega: psi by set (discrete Q_C 3, top Q_D 2, bottom Q_E 1),
    phi by shape class (``class_scores``), omega by size (small 0.03, medium 0.02,
    large 0.01). Size bins (the paper gives none): the largest side of the object's
    gravity-aligned box, small <= ``small_max_extent`` < medium <= ``medium_max_extent``
    < large. A relation counts when the network gives it at least
    ``relation_min_probability``."""

    relation_discrete: float = 3.0
    relation_top: float = 2.0
    relation_bottom: float = 1.0
    class_scores: dict[str, float] = field(default_factory=lambda: dict(SHAPE_CLASS_SCORES))
    size_small: float = 0.03
    size_medium: float = 0.02
    size_large: float = 0.01
    small_max_extent: float = 0.05
    medium_max_extent: float = 0.10
    relation_min_probability: float = 0.5

    def validate(self) -> None:
        for name in ("relation_discrete", "relation_top", "relation_bottom", "size_small", "size_medium", "size_large"):
            _check_range(f"order.{name}", getattr(self, name), -100.0, 100.0)
        unknown = set(self.class_scores) - set(SHAPE_CLASS_SCORES)
        if unknown:
            raise InvalidArgument(
                f"order.class_scores.{sorted(unknown)[0]}",
                f"unknown class; known: {list(SHAPE_CLASS_SCORES)}",
            )
        for name, value in self.class_scores.items():
            _check_range(f"order.class_scores.{name}", value, -100.0, 100.0)
        _check_range("order.small_max_extent", self.small_max_extent, 0.0, 10.0, low_open=True)
        _check_range("order.medium_max_extent", self.medium_max_extent, 0.0, 10.0, low_open=True)
        if self.medium_max_extent < self.small_max_extent:
            raise InvalidArgument(
                "order.medium_max_extent",
                f"must be >= small_max_extent ({self.small_max_extent}), got {self.medium_max_extent}",
            )
        _check_range("order.relation_min_probability", self.relation_min_probability, 0.0, 1.0)

    def class_score(self, shape_class: str) -> float:
        return float(
            self.class_scores.get(shape_class, SHAPE_CLASS_SCORES.get(shape_class, SHAPE_CLASS_SCORES["unknown"]))
        )


# p_success and its threshold are probabilities.
P_SUCCESS_RANGE: tuple[float, float] = (0.0, 1.0)


@dataclass(frozen=True)
class DeclineParams:
    """Stage decline: objects the plan gives no grasps, with the reason on the object.

    ``check_width``: decline an object wider than the gripper's opening in every
    direction (the narrowest side of its box, hidden sides completed, above
    ``gripper.max_width``): no grasp the fingers can span exists, and grasps on
    such objects slipped in execution. Off for objects with a narrow graspable part
    their box hides (a handle, a rim).
    ``min_p_success``: decline an object whose best grasp's calibrated success
    probability is below it (0 = off). None = the loaded success calibration's
    ``default_min_p_success`` (0 without a calibration, which a value above 0 then needs)."""

    min_p_success: float | None = None
    check_width: bool = True

    def validate(self) -> None:
        if self.min_p_success is not None:
            _check_range("decline.min_p_success", self.min_p_success, *P_SUCCESS_RANGE)


@dataclass(frozen=True)
class Limits:
    """Server-side limits (settings, not request options)."""

    max_points: int = 2_000_000
    max_body_bytes: int = 64 * 1024 * 1024


@dataclass(frozen=True)
class Target:
    """What to grasp (``PlanOptions.target``): the object with an observed point within
    ``max_distance`` of ``point`` (cloud frame; the nearest such), the object
    ``object_id`` of an earlier plan of the same cloud, options and seed, or the object
    holding the most of ``mask_points`` (cloud frame: a depth image's masked pixels)
    within ``max_distance``. Exactly one of the three; the wire's pixel target arrives
    as its ``point``. ``service.pipeline.targets`` resolves it after segmentation."""

    point: tuple[float, float, float] | None = None
    object_id: int | None = None
    mask_points: np.ndarray | None = None  # (M, 3)
    max_distance: float = 0.02  # m

    def validate(self) -> None:
        given = [v is not None for v in (self.point, self.object_id, self.mask_points)]
        if sum(given) != 1:
            raise InvalidArgument("target", "give exactly one of point, object_id, pixel and mask")
        if self.point is not None and (len(self.point) != 3 or not np.isfinite(self.point).all()):
            raise InvalidArgument("target.point", f"must be 3 finite numbers (m), got {list(self.point)}")
        if self.mask_points is not None and len(self.mask_points) == 0:
            raise InvalidArgument("target.mask", "no pixel of the mask has a valid depth")
        if self.object_id is not None:
            _check_range("target.object_id", self.object_id, 0, 2**31 - 1)
        _check_range("target.max_distance", self.max_distance, 0.0, 1.0, low_open=True)


@dataclass(frozen=True)
class PlanOptions:
    frame: str = "base"
    camera_pose: Transform | None = None  # T_frame_camera: where the camera is, in `frame`
    filter: FilterParams = field(default_factory=FilterParams)
    segment: SegmentParams = field(default_factory=SegmentParams)
    sample: SampleParams = field(default_factory=SampleParams)
    score: ScoreParams = field(default_factory=ScoreParams)
    order: OrderParams = field(default_factory=OrderParams)
    decline: DeclineParams = field(default_factory=DeclineParams)
    gripper: GripperGeometry = BAXTER_ELECTRIC
    seed: int = 0
    target: Target | None = None  # None: grasps on every object

    def validate(self) -> None:
        if not self.frame or len(self.frame) > 128:
            raise InvalidArgument("frame", f"must be 1 to 128 characters, got {len(self.frame)}")
        if self.camera_pose is not None and not np.isfinite(self.camera_pose.as_matrix()).all():
            raise InvalidArgument("camera_pose", "must be finite")
        self.filter.validate()
        self.segment.validate()
        self.sample.validate()
        self.score.validate()
        self.order.validate()
        self.decline.validate()
        self.gripper.validate()
        _check_range("seed", self.seed, 0, 2**63 - 1)
        if self.target is not None:
            self.target.validate()


def check_point_count(count: int, limits: Limits) -> None:
    if count > limits.max_points:
        raise ResourceExhausted("cloud.points", f"{count} points is more than the limit of {limits.max_points}")


__all__ = [
    "CANDIDATE_SOURCES",
    "FRICTION_GRID",
    "METRIC_NAMES",
    "METRIC_WEIGHTS",
    "P_SUCCESS_RANGE",
    "SCORERS",
    "SHAPE_CLASS_SCORES",
    "DeclineParams",
    "FilterParams",
    "Limits",
    "OrderParams",
    "PlanOptions",
    "SampleParams",
    "ScoreParams",
    "SegmentParams",
    "Target",
    "Workspace",
    "check_point_count",
]
