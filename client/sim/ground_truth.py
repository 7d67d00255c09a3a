"""Ground truth from the simulator: shape classes and segment-to-body matching.

Shape classes (``shape_class_of``)
    The stacked-objects paper's classes (cube, cylinder, pyramid) plus ``other``:
    ``box`` -> ``cube`` (a box of ANY aspect ratio: the paper's "cube" class is its
    cuboid blocks), ``cylinder`` -> ``cylinder``, ``pyramid`` -> ``pyramid``, and every
    mesh or URDF object (YCB, random_urdfs, folders) -> ``other``.

Segment matching (``match_segments``)
    The service segments a voxel-filtered cloud, the simulator labels every raw camera
    point with its body (``Observation.points`` / ``body_ids``). To compare the two we
    count on ONE point set, the *reference points*: the points the segmenter worked on,
    after the service's voxel filter (``SegmentedScene.object_points``: above the
    plane's ``min_height``, outliers removed; or, say, ``filtered_points`` to also
    charge the segmentation for what the height and outlier filters dropped). Each
    reference point gets the body of its nearest raw observed point (``cKDTree``; a
    voxel centroid lies among the raw points of its voxel, so its nearest raw point is
    almost always one of them; a voxel straddling two bodies goes to the nearer one).
    A body's point set = the reference points labelled with it; a
    segment's points are a subset of the reference points (every segmented point gets
    its label the same way, so the two agree). Then per segment s and body b:
    ``|s ∩ b|`` = points of s labelled b, purity = ``|s ∩ b*| / |s|`` for the majority
    body b*, completeness = ``|s ∩ b*| / |b*|``, IoU = ``|s ∩ b| / (|s| + |b| - |s ∩ b|)``.

    Thresholds (``SPLIT_MERGE_FRACTION`` = 0.2): a body is *split* when more than one
    segment holds at least 20 % of the body's points each; a segment is *merged* when it
    holds at least 20 % of the points of each of two (or more) bodies. Points labelled
    with a body that is not an object (table, floor, robot) count in ``|s|`` but belong
    to no body, so they lower purity.

All point arrays are (N, 3) in one frame (world = the robot base frame for
``Observation``); bring table-frame segments back with ``T_table_cloud.inverse()``
(``match_scene`` does it).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from client.sim.assets import ObjectSpec
from service.core.params import PlanOptions, Workspace
from service.pipeline.run import SegmentedScene, segment_scene

if TYPE_CHECKING:  # for the annotations only: this module itself does not need PyBullet
    from client.sim.simulation import CellConfig, Observation

SHAPE_CLASSES: tuple[str, ...] = ("cube", "cylinder", "pyramid", "other")
_CLASS_OF_KIND = {"box": "cube", "cylinder": "cylinder", "pyramid": "pyramid"}
SPLIT_MERGE_FRACTION = 0.2  # of a body's points: a segment holding this much "covers" it


def shape_class_of(spec: ObjectSpec) -> str:
    """The object's class in ``SHAPE_CLASSES``: box (any aspect ratio) -> cube,
    cylinder, pyramid; meshes and URDFs -> other."""
    return _CLASS_OF_KIND.get(spec.kind, "other")


def nearest_body(points: np.ndarray, observed_points: np.ndarray, observed_body_ids: np.ndarray) -> np.ndarray:
    """(N,) int64 body id of each point's nearest observed point (same frame, m)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    _, index = cKDTree(np.asarray(observed_points, dtype=np.float64)).query(points)
    return np.asarray(observed_body_ids, dtype=np.int64)[index]


@dataclass(frozen=True)
class SegmentMatch:
    """One segment. ``majority_body`` = -1 when none of its points is on an object."""

    segment: int
    points: int
    majority_body: int
    purity: float  # |s ∩ b*| / |s|
    completeness: float  # |s ∩ b*| / |b*|
    iou: float  # with b*
    body_points: dict[int, int]  # object body -> |s ∩ b|
    merged: bool  # holds >= SPLIT_MERGE_FRACTION of two or more bodies' points


@dataclass(frozen=True)
class BodyMatch:
    """One object body with reference points. ``best_segment`` = -1 when no segment
    holds any of its points; ``iou`` / ``completeness`` are the best segment's."""

    body: int
    points: int
    best_segment: int
    iou: float
    completeness: float
    covering_segments: tuple[int, ...]  # segments holding >= SPLIT_MERGE_FRACTION of it
    split: bool


@dataclass(frozen=True)
class SceneMatch:
    segments: tuple[SegmentMatch, ...]
    bodies: tuple[BodyMatch, ...]  # the bodies with at least one reference point
    unseen_bodies: tuple[int, ...]  # object bodies with no reference point (occluded, off view)

    @property
    def merged(self) -> int:
        return sum(s.merged for s in self.segments)

    @property
    def split(self) -> int:
        return sum(b.split for b in self.bodies)

    @property
    def mean_iou(self) -> float:
        """Mean over the seen bodies of their best segment's IoU (0 when unsegmented)."""
        return float(np.mean([b.iou for b in self.bodies])) if self.bodies else float("nan")


def match_segments(
    observed_points: np.ndarray,
    observed_body_ids: np.ndarray,
    segments: Sequence[np.ndarray],
    reference_points: np.ndarray,
    object_bodies: Sequence[int],
    *,
    fraction: float = SPLIT_MERGE_FRACTION,
) -> SceneMatch:
    """Match segments (list of (n_i, 3), subsets of ``reference_points``) to the
    simulator's ``object_bodies`` through the raw observation (points (N, 3) and their
    (N,) body ids); everything in one frame, m. See the module docstring."""
    bodies = [int(b) for b in object_bodies]
    column = {b: k for k, b in enumerate(bodies)}
    ref_labels = nearest_body(reference_points, observed_points, observed_body_ids)
    body_size = np.array([int((ref_labels == b).sum()) for b in bodies], dtype=np.int64)
    # inter[s, k] = |segment s ∩ body k|
    inter = np.zeros((len(segments), len(bodies)), dtype=np.int64)
    seg_size = np.zeros(len(segments), dtype=np.int64)
    for s, seg in enumerate(segments):
        labels = nearest_body(seg, observed_points, observed_body_ids)
        seg_size[s] = len(labels)
        for body, count in zip(*np.unique(labels, return_counts=True)):
            if int(body) in column:
                inter[s, column[int(body)]] = count
    union = seg_size[:, None] + body_size[None, :] - inter
    iou = np.where(union > 0, inter / np.maximum(union, 1), 0.0)
    covers = inter >= fraction * np.maximum(body_size[None, :], 1)
    covers &= inter > 0

    segment_matches = []
    for s in range(len(segments)):
        if inter.shape[1] and inter[s].max() > 0:
            k = int(np.argmax(inter[s]))
            majority, purity = bodies[k], inter[s, k] / max(seg_size[s], 1)
            completeness, seg_iou = inter[s, k] / max(body_size[k], 1), iou[s, k]
        else:
            majority, purity, completeness, seg_iou = -1, 0.0, 0.0, 0.0
        segment_matches.append(
            SegmentMatch(
                segment=s,
                points=int(seg_size[s]),
                majority_body=majority,
                purity=float(purity),
                completeness=float(completeness),
                iou=float(seg_iou),
                body_points={bodies[k]: int(inter[s, k]) for k in np.flatnonzero(inter[s])},
                merged=bool(covers[s].sum() >= 2),
            )
        )
    body_matches = []
    for k, body in enumerate(bodies):
        if body_size[k] == 0:
            continue
        best = int(np.argmax(iou[:, k])) if len(segments) and inter[:, k].max() > 0 else -1
        covering = tuple(int(s) for s in np.flatnonzero(covers[:, k]))
        body_matches.append(
            BodyMatch(
                body=body,
                points=int(body_size[k]),
                best_segment=best,
                iou=float(iou[best, k]) if best >= 0 else 0.0,
                completeness=float(inter[best, k] / body_size[k]) if best >= 0 else 0.0,
                covering_segments=covering,
                split=len(covering) > 1,
            )
        )
    unseen = tuple(b for k, b in enumerate(bodies) if body_size[k] == 0)
    return SceneMatch(segments=tuple(segment_matches), bodies=tuple(body_matches), unseen_bodies=unseen)


def _xyz(values: Sequence[float] | np.ndarray) -> tuple[float, float, float]:
    x, y, z = (float(v) for v in values)
    return x, y, z


def segment_observation(
    observation: Observation,
    config: CellConfig,
    *,
    seed: int = 0,
    options: PlanOptions | None = None,
    use_color: bool = False,
) -> SegmentedScene:
    """The service's own filter / plane / outlier / segmentation stages, in-process,
    on a ``client.sim.simulation.Observation`` (world frame) from a cell with
    ``config`` (``CellConfig``): cropped to ``config.workspace`` (as the benchmark's
    planners crop), with the camera pose, default parameters otherwise (or
    ``options``' own, with the workspace and camera pose set); ``use_color``: with the
    observation's colours (the segmentation's colour cue). Returns
    ``service.pipeline.run.SegmentedScene`` (objects in the table frame)."""
    lower, upper = config.workspace
    base = options or PlanOptions()
    options = replace(
        base,
        seed=seed,
        camera_pose=observation.T_world_camera,
        filter=replace(base.filter, workspace=Workspace(_xyz(lower), _xyz(upper))),
    )
    rgb = observation.rgb if use_color else None
    return segment_scene(np.asarray(observation.points, dtype=np.float64), options, rgb=rgb)


def match_scene(
    observation: Observation,
    scene: SegmentedScene,
    object_bodies: Sequence[int],
    *,
    reference: str = "object_points",
) -> SceneMatch:
    """``match_segments`` for a ``client.sim.simulation.Observation`` (world frame) and
    the ``service.pipeline.run.SegmentedScene`` of its points (planned in the world frame).
    ``reference``: ``"object_points"`` (what the segmenter saw) or ``"filtered_points"``
    (everything after the voxel filter, table included: the height and outlier filters'
    losses count against completeness)."""
    T_cloud_table = scene.T_table_cloud.inverse()
    segments = [T_cloud_table.apply(obj.points) for obj in scene.objects]
    if reference == "object_points":
        reference_points = T_cloud_table.apply(scene.object_points)
    elif reference == "filtered_points":
        reference_points = scene.filtered_points
    else:
        raise ValueError(f"reference must be 'object_points' or 'filtered_points', got {reference!r}")
    return match_segments(observation.points, observation.body_ids, segments, reference_points, object_bodies)
