"""``plan()``: one observation in, objects and ranked grasps out.

A plain function: numpy arrays in, a ``Plan`` dataclass out, no state between
calls (randomness comes from ``options.seed``). The transports decode, call this
and encode; nothing here knows about HTTP, gRPC or PyBullet.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from functools import partial

import numpy as np

from service import __version__
from service.core.errors import InvalidArgument
from service.core.grasp import GraspBatch
from service.core.params import Limits, PlanOptions, SampleParams, ScoreParams, check_point_count
from service.core.results import DECLINES, Plan
from service.core.transform import Transform
from service.pipeline.completion import FreeSpace, complete_hidden_sides, complete_scene, scene_completion
from service.pipeline.decline import Decline, decline_after_scoring, decline_wide, min_p_success_for
from service.pipeline.filtering import filter_cloud, remove_outliers
from service.pipeline.grasp_order import order_scene
from service.pipeline.grasp_proposal import GraspProposal, propose, proposed_grasps
from service.pipeline.input_checks import input_warnings
from service.pipeline.normals import estimate_normals
from service.pipeline.object_workers import ObjectWorkers
from service.pipeline.objects import ObjectCloud, describe_objects
from service.pipeline.relations import ObjectFeatures, RelationEdge, features_of, object_features, predict_relations
from service.pipeline.sampling import ReachLimit, SampledGrasps, sample_grasps, scene_obstacles
from service.pipeline.scoring import rank_grasps, score_candidates, stacked_rows
from service.pipeline.segmentation import body_labels, point_pairs, segment_instances
from service.pipeline.shape_classes import (
    ClassifierInputParams,
    ShapeLabel,
    classify_objects,
    labels_from_inputs,
    prepare_classifier_input,
)
from service.pipeline.success_features import reads_bodies
from service.pipeline.support_plane import SupportPlane, find_support_plane
from service.pipeline.targets import resolve_target
from service.runtime.model_slots import LoadedModels
from service.runtime.success import p_success

PROPOSAL_STREAM = 1  # the grasp-proposal stage's generator: default_rng([options.seed, this])


class StageTimer:
    """Wall time per stage (``ms``, what a plan reports) and the planning thread's CPU
    time per stage (``cpu_ms``: ``time.thread_time``, so other processes and threads on
    a shared machine do not count; work a library hands to its own threads does not
    count either). ``graspd bench latency`` reads both."""

    def __init__(self) -> None:
        self.ms: dict[str, float] = {}
        self.cpu_ms: dict[str, float] = {}

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        start, cpu_start = time.perf_counter(), time.thread_time()
        try:
            yield
        finally:
            self.ms[name] = self.ms.get(name, 0.0) + (time.perf_counter() - start) * 1e3
            self.cpu_ms[name] = self.cpu_ms.get(name, 0.0) + (time.thread_time() - cpu_start) * 1e3


def validate_points(points: np.ndarray, limits: Limits) -> np.ndarray:
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise InvalidArgument("cloud.points", f"must be an (N, 3) array of xyz, got shape {tuple(points.shape)}")
    if len(points) == 0:
        raise InvalidArgument("cloud.points", "the cloud is empty (0 points)")
    check_point_count(len(points), limits)
    return points.astype(np.float64, copy=False)


def camera_position_in_cloud(options: PlanOptions) -> np.ndarray | None:
    """Where the camera is in the cloud's frame, when we can tell."""
    if options.camera_pose is not None:
        return options.camera_pose.translation
    if options.frame.lower() in ("camera", "optical", "camera_optical", "camera_depth_optical_frame"):
        return np.zeros(3)
    return None


@dataclass(frozen=True)
class SegmentedScene:
    """The first stages' output (filter, plane, outliers, segmentation), all in the
    table frame (z up, table at z = 0, m) except ``filtered_points`` (cloud frame).

    ``object_points`` are the points the segmenter saw (above ``min_height``, outliers
    removed); ``labels`` (one per object point, -1 = in no object) index ``objects``,
    whose ``points`` are subsets of ``object_points``."""

    T_table_cloud: Transform
    support: SupportPlane
    filtered_points: np.ndarray  # (M, 3) cloud frame, after crop + voxel grid
    scene_table: np.ndarray  # (M, 3) the same points in the table frame
    camera_table: np.ndarray | None  # (3,) camera position in the table frame, when known
    object_points: np.ndarray  # (K, 3) table frame
    labels: np.ndarray  # (K,) int64
    objects: list[ObjectCloud]
    counts: dict[str, int]
    # (len(objects),) int64: the rigid body each object is taken to be part of, for what
    # its weight does to a grasp (segmentation.body_labels); None: each object its own
    bodies: np.ndarray | None = None


def segment_scene(
    points: np.ndarray,
    options: PlanOptions | None = None,
    *,
    rng: np.random.Generator | None = None,
    timer: StageTimer | None = None,
    rgb: np.ndarray | None = None,
    bodies: bool | None = None,
) -> SegmentedScene:
    """Filter, find the support plane, drop outliers and segment: ``plan()``'s first
    stages, callable on their own (benchmarks and dataset generators use the service's
    own segmentation in-process). ``points``: (N, 3) finite-or-not xyz (m) in the
    cloud's frame, already validated (``validate_points``). ``rng`` defaults to
    ``default_rng(options.seed)``, which is what ``plan()`` passes, so a plan and a
    ``segment_scene`` call with the same options find the same objects. ``rgb``: (N, 3)
    uint8 colours of the points, the segmentation's colour cue (``segment.color_distance``).
    ``bodies``: work out the objects' rigid bodies (``SegmentedScene.bodies``), which only
    the success scorer's body features read; None: when the scorer is unset or "success"
    (a dataset generator that scores the trials itself gets them)."""
    options = options or PlanOptions()
    rng = rng if rng is not None else np.random.default_rng(options.seed)
    timer = timer or StageTimer()

    with timer.stage("filter"):
        filtered = filter_cloud(points, options.filter, rgb)
    counts = dict(filtered.counts)

    camera_cloud = camera_position_in_cloud(options)
    with timer.stage("plane"):
        support = find_support_plane(filtered.points, options.segment, rng, camera_cloud)
        T_table_cloud = support.T_table_cloud
        scene_table = T_table_cloud.apply(filtered.points)
        camera_table = None if camera_cloud is None else T_table_cloud.apply(camera_cloud)
    counts["plane_inliers"] = len(support.inliers)

    with timer.stage("segment"):
        above = scene_table[:, 2] > options.segment.min_height
        object_points = scene_table[above]
        inliers = remove_outliers(object_points, options.filter)
        object_points = object_points[inliers]
        colors = filtered.colors[above][inliers] if filtered.colors is not None else None
        normals = estimate_normals(object_points, options.segment.normal_radius, camera_table)
        if bodies is None:
            bodies = options.score.scorer in (None, "success")
        # the bodies read the same point pairs as the segmentation: one neighbour search for both
        pairs = point_pairs(object_points, options.segment.adjacency_distance) if bodies else None
        labels = segment_instances(object_points, normals, options.segment, colors, pairs)
        rigid_bodies = body_labels(object_points, normals, labels, options.segment, colors, pairs) if bodies else None
        objects = [
            ObjectCloud(id=int(label), points=object_points[labels == label], normals=normals[labels == label])
            for label in range(int(labels.max(initial=-1)) + 1)
        ]
    counts["above_plane"] = int(above.sum())
    counts["after_outliers"] = len(object_points)
    counts["objects"] = len(objects)
    return SegmentedScene(
        T_table_cloud=T_table_cloud,
        support=support,
        filtered_points=filtered.points,
        scene_table=scene_table,
        camera_table=camera_table,
        object_points=object_points,
        labels=labels,
        objects=objects,
        counts=counts,
        bodies=rigid_bodies,
    )


@dataclass(frozen=True)
class SampledScene:
    """``plan()``'s sample stage: the objects grasps are sampled on (with their inferred
    hidden sides when completion is on), everything that can collide, and the candidates;
    all in the table frame."""

    grasp_objects: list[ObjectCloud]
    obstacles: np.ndarray  # (P, 3) every point above the table, inferred walls included
    obstacle_labels: np.ndarray  # (P,) object id, -1 for points in no object
    candidates: GraspBatch
    out_of_reach: dict[int, str]  # object id -> why the reach limit left it no candidate


def sample_scene(
    scene: SegmentedScene,
    options: PlanOptions,
    rng: np.random.Generator,
    only: int | None = None,
    *,
    grasp_objects: list[ObjectCloud] | None = None,
    workers: ObjectWorkers | None = None,
    proposal: GraspProposal | None = None,
) -> SampledScene:
    """Complete hidden sides (when ``options.sample.complete_hidden_sides``), gather the
    obstacles and sample candidates on every object: what ``plan()`` does after
    segmenting, callable on its own (the grasp-quality dataset generator labels exactly
    the candidates the service would score). ``only``: sample that object id alone
    (a request's target), with the candidates it gets in a full plan. ``grasp_objects``:
    the objects already completed (``prepare_objects``); ``workers``: helper processes
    that sample a share of the objects (the same candidates). ``proposal``: the grasp-proposal
    network's output, which places ``options.sample.proposal_weight`` of each object's seeds,
    or, with ``options.sample.candidates`` "graph", proposes the candidates themselves."""
    if grasp_objects is None and options.sample.complete_hidden_sides:
        grasp_objects = complete_scene(scene.objects, scene.scene_table, scene.camera_table, options.filter.voxel_size)
    elif grasp_objects is None:
        grasp_objects = scene.objects
    # Everything above the table can collide: every object (with its inferred walls)
    # and the points that belong to no object.
    obstacles, obstacle_labels = scene_obstacles(scene.object_points, scene.labels, scene.objects, grasp_objects)
    reach = ReachLimit.from_params(options.sample, scene.T_table_cloud)
    wanted = None if only is None else {only}
    if options.sample.candidates == "graph":
        if proposal is None and grasp_objects:
            raise ValueError("sample.candidates 'graph' needs the grasp proposal (propose(..., poses=True))")
        sampled = (
            SampledGrasps(GraspBatch())
            if proposal is None
            else proposed_grasps(
                proposal, grasp_objects, obstacles, obstacle_labels, options.gripper, options.sample, reach, wanted
            )
        )
    else:
        weights = None
        if proposal is not None and options.sample.proposal_weight > 0:
            weights = proposal.seed_weights(grasp_objects, options.sample.proposal_weight)
        sampled = sample_grasps(
            grasp_objects,
            obstacles,
            obstacle_labels,
            options.gripper,
            options.sample,
            max(options.score.friction_grid),
            rng,
            reach,
            only=wanted,
            workers=workers,
            seed_weights=weights,
        )
    return SampledScene(grasp_objects, obstacles, obstacle_labels, sampled.grasps, sampled.out_of_reach)


@dataclass(frozen=True)
class PreparedObject:
    """The per-object work before sampling, for one object: the object as observed and
    with its inferred hidden sides (or as observed), each with its top-view rectangle
    and box worked out (``ObjectCloud`` caches them: the response, the relations and
    the width decline read them), the shape classifier's input and the relation
    features (None without their models)."""

    observed: ObjectCloud
    completed: ObjectCloud
    classifier_input: dict[str, np.ndarray] | None
    features: ObjectFeatures | None


def prepare_object(
    obj: ObjectCloud,
    completion: tuple[float, FreeSpace | None] | None,
    classifier: ClassifierInputParams | None,
    relations: bool,
) -> PreparedObject:
    """``PreparedObject`` of one object. ``completion``: (spacing, free space) to infer
    its hidden sides, None to leave it as observed; ``classifier``: the shape
    classifier's input parameters (None: no classifier); ``relations``: make its relation
    features. A task for ``ObjectWorkers``: it depends on this object alone."""
    completed = complete_hidden_sides(obj, *completion) if completion is not None else obj
    _ = obj.box, completed.box  # cached on the objects, which go back to the plan with them
    return PreparedObject(
        obj,
        completed,
        prepare_classifier_input(obj.points, classifier) if classifier is not None else None,
        object_features(obj.id, obj.points, obj.normals, obj.rectangle) if relations else None,
    )


def prepare_objects(
    scene: SegmentedScene, options: PlanOptions, models: LoadedModels, workers: ObjectWorkers
) -> list[PreparedObject]:
    """Every object's ``prepare_object``, a share of them in the helper processes."""
    completion = None
    if options.sample.complete_hidden_sides:
        completion = scene_completion(scene.scene_table, scene.camera_table, options.filter.voxel_size)
    shape_model = models.shape_classifier
    classifier = ClassifierInputParams.from_card(shape_model.preprocessing) if shape_model is not None else None
    tasks = [partial(prepare_object, obj, completion, classifier, models.relation is not None) for obj in scene.objects]
    # The classifier's input costs about the same on any object (a fixed sample); completion
    # grows with the points.
    return workers.run(tasks, [len(obj.points) + 1500 for obj in scene.objects])


def classify_and_relate(
    objects: list[ObjectCloud],
    models: LoadedModels,
    timer: StageTimer,
    prepared: list[PreparedObject] | None = None,
) -> tuple[list[ShapeLabel], list[RelationEdge] | None]:
    """The stacked-objects paper's per-object shape classes and pairwise relations
    (empty / None without their models), timed as the classify and relate stages;
    from ``prepared``'s inputs and features when given (``prepare_objects``)."""
    with timer.stage("classify"):
        shapes: list[ShapeLabel] = []
        if models.shape_classifier is not None and prepared is None:
            shapes = classify_objects(objects, models.shape_classifier)
        elif models.shape_classifier is not None and prepared is not None:
            inputs = [p.classifier_input for p in prepared if p.classifier_input is not None]
            shapes = labels_from_inputs(inputs, models.shape_classifier)
    with timer.stage("relate"):
        edges = None
        if models.relation is not None:
            features = features_of(objects) if prepared is None else [p.features for p in prepared if p.features]
            edges = predict_relations(features, models.relation)
    return shapes, edges


def default_scorer(models: LoadedModels) -> str:
    """The scorer of a request that names none: "success" where the executed-success model
    is loaded (it grasped best on the held-out object family in simulation), else "analytic"."""
    return "success" if models.success_model is not None else "analytic"


def check_scorer(score: ScoreParams, models: LoadedModels) -> None:
    """A learned scorer asked of a server without the grasp-quality model is the request's error."""
    if score.scorer in ("learned", "combined") and models.grasp_quality is None:
        raise InvalidArgument(
            "score.scorer",
            f"{score.scorer!r} needs the grasp-quality model, which this server has not loaded; use 'analytic'",
        )
    if score.scorer == "success" and models.success_model is None:
        raise InvalidArgument(
            "score.scorer",
            "'success' needs the executed-success model, which this server has not loaded; use 'analytic'",
        )


def check_proposal(sample: SampleParams, models: LoadedModels) -> None:
    """Seeds or candidates from the grasp-proposal network, asked of a server without it, are the request's error."""
    if models.grasp_proposal is not None:
        return
    if sample.proposal_weight > 0:
        raise InvalidArgument(
            "sample.proposal_weight",
            f"{sample.proposal_weight} needs the grasp-proposal model, which this server has not loaded; use 0",
        )
    if sample.candidates == "graph":
        raise InvalidArgument(
            "sample.candidates",
            "'graph' needs the grasp-proposal model, which this server has not loaded; use 'antipodal'",
        )


def plan(
    points: np.ndarray,
    options: PlanOptions | None = None,
    *,
    limits: Limits | None = None,
    models: LoadedModels | None = None,
    timer: StageTimer | None = None,
    workers: ObjectWorkers | None = None,
    rgb: np.ndarray | None = None,
) -> Plan:
    """Plan grasps for one table-top observation.

    ``points``: (N, 3) xyz in metres in the frame named by ``options.frame``; ``rgb``
    their (N, 3) uint8 colours, when the sensor gives them (segmentation uses them).
    ``models``: the learned models this server loaded (None = none: analytic
    scoring, no shape classes or relations, no p_success).
    Returns objects and grasps in that same frame, grasps ranked best first (by
    p_success where the success calibration maps the scorer or the scorer is "success",
    else by score); declined
    objects get none and say why (``service.pipeline.decline``).
    ``timer``: where the stage timings go (a fresh one by default; pass one to read
    its CPU times afterwards). ``workers``: helper processes that take a share of the
    per-object work (``service.pipeline.object_workers``); the plan is the same either way.
    Raises ``InvalidArgument`` / ``ResourceExhausted`` for bad input.
    """
    options = options or PlanOptions()
    limits = limits or Limits()
    models = models or LoadedModels()
    total_start, total_cpu_start = time.perf_counter(), time.thread_time()
    points = validate_points(points, limits)
    if rgb is not None and np.shape(rgb) != (len(points), 3):
        raise InvalidArgument("cloud.rgb", f"must be one (r, g, b) per point, got shape {np.shape(rgb)}")
    options.validate()
    scorer = options.score.scorer or default_scorer(models)
    options = replace(options, score=replace(options.score, scorer=scorer))
    check_scorer(options.score, models)
    check_proposal(options.sample, models)
    loaded = models.success_calibration
    success_default = None  # under "success" the scorer's own p_success, with its card's threshold
    if scorer == "success" and models.success_model is not None:
        success_default = float(models.success_model.card.get("default_min_p_success", 0.0))
    min_p_success = min_p_success_for(options.decline, loaded, scorer, success_default)
    calibration = loaded if loaded is not None and loaded.covers(scorer) else None  # what this plan applies
    rng = np.random.default_rng(options.seed)
    timer = timer if timer is not None else StageTimer()

    bodies = scorer == "success" and (reads_bodies(models.success_model) or reads_bodies(models.stacked_success_model))
    scene = segment_scene(points, options, rng=rng, timer=timer, rgb=rgb, bodies=bodies)
    counts = dict(scene.counts)
    objects = scene.objects
    warnings = input_warnings(
        scene.filtered_points, counts, camera_position_in_cloud(options), scene.camera_table, options.segment
    )
    target_id = None if options.target is None else resolve_target(options.target, objects, scene.T_table_cloud)
    # the objects grasps are planned for: the target alone, else all
    planned_ids = {obj.id for obj in objects} if target_id is None else {target_id}

    # Stacked-objects paper: shape class (SOCN) and pairwise relations, for the pick order
    # (after describe). With helper processes, the per-object part of these and of
    # completion runs first, shared out (timed as classify), then sampling is.
    prepared = None
    if workers is not None:
        with timer.stage("classify"):
            prepared = prepare_objects(scene, options, models, workers)
        objects = [p.observed for p in prepared]  # the same objects, with their boxes worked out
        scene = replace(scene, objects=objects)
    shapes, edges = classify_and_relate(objects, models, timer, prepared)
    proposal = None
    graph = options.sample.candidates == "graph"
    if (options.sample.proposal_weight > 0 or graph) and models.grasp_proposal is not None and objects:
        with timer.stage("propose"):
            # its own generator, so the other stages draw what they draw without it
            propose_rng = np.random.default_rng([options.seed, PROPOSAL_STREAM])
            proposal = propose(models.grasp_proposal, points, scene.T_table_cloud, propose_rng, poses=graph)
    with timer.stage("sample"):
        completed = [p.completed for p in prepared] if prepared is not None else None
        sampled = sample_scene(
            scene, options, rng, only=target_id, grasp_objects=completed, workers=workers, proposal=proposal
        )
    grasp_objects, candidates = sampled.grasp_objects, sampled.candidates
    counts["candidates"] = len(candidates)

    declines: dict[int, Decline] = {}
    with timer.stage("decline"):
        if options.decline.check_width:
            declines = decline_wide([obj for obj in grasp_objects if obj.id in planned_ids], options.gripper)
        if declines:  # sampled all the same: the seeded draws of the other objects stay as they were
            candidates = candidates[~np.isin(candidates.object_ids, list(declines))]

    with timer.stage("score"):
        scored, keep = score_candidates(
            candidates,
            grasp_objects,
            options.gripper,
            options.score,
            points=scene.object_points,
            model=models.grasp_quality,
            success_model=models.success_model,
            stacked_success_model=models.stacked_success_model,
            timings=timer.ms,
            bodies=scene.bodies,
        )
        scored_stacked = scorer == "success" and models.stacked_success_model is not None
        scored_stacked = scored_stacked and bool(stacked_rows(scored.object_ids[keep], grasp_objects).any())
        if calibration is not None:
            scored = scored.with_p_success(p_success(calibration, scored.scores, scorer))
    with timer.stage("decline"):
        undecided = [obj.id for obj in grasp_objects if obj.id not in declines and obj.id in planned_ids]
        keep, found = decline_after_scoring(scored, keep, undecided, min_p_success, scorer, sampled.out_of_reach)
        declines.update(found)
    with timer.stage("score"):
        ranked_table = rank_grasps(scored, options.score, keep)
        if calibration is not None:  # the map is monotone, so this keeps the score order but for ties
            ranked_table = ranked_table.sort_by_p_success()
    counts["grasps"] = len(ranked_table)
    declined = {i for i, decline in declines.items() if decline.code in DECLINES}
    counts["declined"] = len(declined)

    T_cloud_table = scene.T_table_cloud.inverse()
    grasps: GraspBatch = ranked_table.transformed(T_cloud_table.rotation.as_matrix(), T_cloud_table.translation)
    described = tuple(
        replace(obj, declined=declines[obj.id].reason, decline_code=declines[obj.id].code)
        if obj.id in declines
        else obj
        for obj in describe_objects(objects, T_cloud_table)
    )
    with timer.stage("order"):
        described, pick_order = order_scene(described, shapes, edges, options.order, declined=declined)
    timer.ms["total"] = (time.perf_counter() - total_start) * 1e3
    timer.cpu_ms["total"] = (time.thread_time() - total_cpu_start) * 1e3
    versions = {"graspd": __version__, "scorer": scorer, **models.versions()}
    if calibration is None:  # none loaded, or it has no map for this scorer: it gave this plan nothing
        versions.pop("grasp_success", None)
    if scorer != "success":  # loaded, but only the "success" scorer uses them
        versions.pop("success_model", None)
    if not scored_stacked:  # loaded, but no grasp of this plan was its to score
        versions.pop("stacked_success_model", None)
    if proposal is None:  # loaded, but this plan asked nothing of it
        versions.pop("grasp_proposal", None)
    return Plan(
        frame=options.frame,
        objects=described,
        pick_order=pick_order,
        grasps=grasps,
        support_plane=scene.support.plane,
        timings_ms=timer.ms,
        counts=counts,
        versions=versions,
        warnings=tuple(warnings),
        target_object_id=target_id,
    )
