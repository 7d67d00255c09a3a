"""What the executed-success model sees of a grasp: a few numbers per candidate.

The analytic test judges the contacts on the observed normals; what happens when
the gripper closes and lifts also depends on how the grasp meets the object and
the table. Executed trials show it plainly: in the summary of
``python -m models.pointnet_grasp.trials --families held_out --objects-per-family 40``
the analytic scorer's top grasp on the held-out blob family held in 97.9% of 95
trials when it came from above (approach . -z >= 0.9) and in 67.4% of 46 from the
side. So the success model
(``models/success_mlp``) reads the five analytic metrics together with the
pose relative to the table and the opening:

======================  =========================================================
feature                 what
======================  =========================================================
force_closure ..        the five ``GraspBatch.metrics`` columns (GraphGrasp's
collision_margin        S_F, S_f, S_s, S_g, S_c), each in [0, 1]
approach_down           approach . -z: 1 straight down, 0 horizontal
closing_tilt            abs(closing . z): 0 when the jaws close horizontally
width_ratio             finger opening / the gripper's max opening
height                  grasp centre above the table, m
object_top              the object's highest point above the table, m
below_top               object_top - height: how deep the fingers reach, m
taper_pad               the object's extent along the closing axis in the pads'
                        outer half (towards the fingertips) minus that in their
                        inner half, / the max opening
taper_beyond            its extent in the 15 mm past the fingertips minus that
                        between the pads, / the max opening (0 - the pads'
                        extent where nothing is there)
object_volume           the object's volume under its surface, litres: per 5 mm
                        cell of its top view, its highest point above its lowest
gravity_lever           how far, m, the object's weight pulls round the closing
                        axis: the horizontal offset of its centroid (of that
                        same solid) from the grasp centre, across the closing
                        direction: abs((centroid - centre) x z . closing)
gravity_torque          gravity_lever x object_volume, litre-metres: the turning
                        moment of the weight at one density
body_volume,            the same three of the object's rigid body: every segment
body_lever,             that ``segmentation.body_labels`` joins to the grasp's
body_torque             object (``segment.body_depth``), together
pad_depth_fill          how much of the pads' length the object fills where it
                        meets them: the extent along the approach of its points
                        within ``CONTACT_BAND`` of each pad's face, the smaller
                        side's, / the pad length
pad_breadth_fill        the same across the pads' breadth, / the finger breadth
above_bottom            height - the object's lowest point: how high above its
                        own bottom (hidden sides completed) the fingertips close, m
======================  =========================================================

The two tapers are there for the failure the pose alone does not explain: an
object that widens towards the fingertips or past them is squeezed out along the
approach as the jaws close. From above, that pushes it into the table, which
holds it; from the side it slides away. The side grasps that fail in the bench
are on objects at the limit of the opening lying with their narrow side tilted
(``graspd bench sim`` summary's pose table), where this is the likely mechanism.
They are measured on the grasp's object as the sampler sees it (observed points
plus the inferred hidden sides), in the grasp frame, over the pads' breadth.

``object_volume`` is there for how heavy the object is: the gripper squeezes every
object alike, so a grasp that holds a light object lets a heavy one slip. On executed
trials of a training family left out of the fit, grasps on objects of 0.15-0.3 kg held
far less often than the network without it said (``models.success_mlp.train
--cross-family``, the card's split by mass). A camera sees no mass; the volume under
the seen surface is the visual stand-in (the simulated cell weighs objects by their
volume, so there it is nearly the mass; real densities vary).

The two gravity features are there for how heavy objects slip: the pads squeeze the
object at one small patch each, and the weight of an object held off its centre of
mass turns it about the line between the pads, the one axis a parallel-jaw grip
resists only by the pads' torsional friction. A hammer held by the handle swings
out of the grip where the same grasp on a light stick holds. The centroid is
``height_map_solid``'s: of the columns under the seen surface, each weighed by
its height.

The body's three are there because a one-sided view cuts many objects at their
creases, and the piece a grasp is on is often the light part of something heavy: a
hammer's or a mallet's handle, a bottle's neck, a lid's knob. The piece's own solid,
centred under the pads, says the grasp turns nothing; the body's says what hangs from
it. The segmentation keeps such pieces apart (a deeper merge there would join touching
objects and offer grasps across them); the body is a second, deeper grouping that only
these features read.

The two pad fills are there for how a grip on a small patch lets go: the pads resist
the object turning, about the line between them or across them, by friction spread
over where they touch it, so an object held across a thin edge (a flat tool's handle,
a plate's rim, the tip of a cone) turns out of the grip on the lift or the carry where
the same squeeze on a broad face holds. The trials summary splits the force-closure
trials by them: in ``models.pointnet_grasp.trials --families train --objects-per-family 80``
(``data/grasp_trials_v10``) those whose object filled under a fifth of the pads' length held
in 59.8% of 1,503, against 87.5-92.4% above that; on the held-out blob family 56.1% of 139.

``above_bottom`` is there for objects that rest on another. On the table it is nearly
``height``; on a base, ``height`` and ``object_top`` count the base's height too, so
without it a model cannot tell a grasp at its object's foot from one halfway up. The
trials summary splits every trial by it (``models.pointnet_grasp.trials``' ``by_foot``).
In ``--families stack_top --scene on_base`` (``data/grasp_trials_v12``), the stacked
scenes' tops on a base box, grasps straight down within 5 mm of the foot of a top with
sloped sides (the square pyramids) held in 51.9% (28/54) [38.9, 64.6], tilted ones there
in 95.9% (47/49) [86.3, 98.9]; on the training families upright on a base, straight down at
the foot of sloped sides held in 94.7% (142/150) [89.8, 97.3], and on the table in 89.6%
(1480/1652) [88.0, 91.0]; the same tops on the table (``--families stack_top``) straight down
at the foot held in 69.0% (80/116) [60.1, 76.7] (95% Wilson intervals). So what
fails is the pyramids' flat sloped faces first, the support second; no shipped model reads
it (a fit with it ranked those grasps no better: ``models/README.md``).

Everything is in the table frame (z up, table at z = 0), where the scoring stage
works. The trial generator stores the raw pieces (metrics, rotations, positions,
widths, object tops, tapers, pad fills, the object's volume and centroid) and builds the
features with ``features_from`` too (and the body's volume and centroid), so training
and serving compute them with the same code. A model reads the features its card names (``model_columns``), so adding
one changes no shipped model's plans.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import TypeVar

import numba
import numpy as np

from service.core.grasp import GraspBatch
from service.core.gripper import GripperGeometry
from service.core.params import METRIC_NAMES
from service.pipeline.kernel_math import FAR, frame_axes, maximum, minimum
from service.pipeline.objects import ObjectCloud
from service.runtime.onnx_model import OnnxModel

FEATURE_NAMES: tuple[str, ...] = (
    *METRIC_NAMES,
    "approach_down",
    "closing_tilt",
    "width_ratio",
    "height",
    "object_top",
    "below_top",
    "taper_pad",
    "taper_beyond",
    "object_volume",
    "gravity_lever",
    "gravity_torque",
    "body_volume",
    "body_lever",
    "body_torque",
    "pad_depth_fill",
    "pad_breadth_fill",
    "above_bottom",
)
# How far past the fingertips ``taper_beyond`` looks, m: about the pads' half-length,
# the scale on which a rounded object's side turns.
BEYOND_FINGERTIPS = 0.015
# The top-view cells ``object_volume`` sums over, m: about the voxel grid's spacing, so
# a cell holds a point or two of the seen surface.
VOLUME_CELL = 0.005
# How far inside a pad's face the pad fills look for the object's surface, m: at the
# planned opening the surface is the sampler's width margin (3 mm a side) inside the
# face; 8 mm also takes in a few millimetres of noise and curvature.
CONTACT_BAND = 0.008


def features_from(
    metrics: np.ndarray,
    rotations: np.ndarray,
    positions: np.ndarray,
    widths: np.ndarray,
    object_tops: np.ndarray,
    max_width: float,
    tapers: np.ndarray,
    volumes: np.ndarray,
    centroids: np.ndarray,
    body_volumes: np.ndarray | None = None,
    body_centroids: np.ndarray | None = None,
    *,
    pad_fills: np.ndarray,
    object_bottoms: np.ndarray,
) -> np.ndarray:
    """(N, len(FEATURE_NAMES)) float32 from the raw pieces (table frame): ``metrics`` (N, 5),
    ``rotations`` (N, 3, 3) with columns approach, closing, z; ``positions`` (N, 3);
    ``widths`` (N,) m; ``object_tops`` (N,) m, the top of each grasp's object; ``tapers``
    (N, 2) m, ``fingertip_tapers``' (outer half - inner half, past the tips - pads);
    ``volumes`` (N,) litres and ``centroids`` (N, 3) m, ``object_solids``', and
    ``body_volumes`` / ``body_centroids`` the same of each grasp's object's rigid body
    (``object_solids`` with the bodies; None: each object its own body); ``pad_fills``
    (N, 2), ``pad_fills``' (depth, breadth), fractions of the pads'; ``object_bottoms``
    (N,) m, ``object_bottoms``'."""
    rotations = np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3)
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    height = positions[:, 2]
    tops = np.asarray(object_tops, dtype=np.float64).reshape(-1)
    volumes = np.asarray(volumes, dtype=np.float64).reshape(-1)
    closing = rotations[:, :, 1]
    lever = _lever(centroids, positions, closing)
    body_volumes = volumes if body_volumes is None else np.asarray(body_volumes, dtype=np.float64).reshape(-1)
    body_lever = lever if body_centroids is None else _lever(body_centroids, positions, closing)
    columns = [
        np.asarray(metrics, dtype=np.float64).reshape(-1, len(METRIC_NAMES)),
        -rotations[:, 2, 0:1],
        np.abs(rotations[:, 2, 1:2]),
        (np.asarray(widths, dtype=np.float64).reshape(-1) / max_width)[:, None],
        height[:, None],
        tops[:, None],
        (tops - height)[:, None],
        np.asarray(tapers, dtype=np.float64).reshape(-1, 2) / max_width,
        volumes[:, None],
        lever[:, None],
        (lever * volumes)[:, None],
        body_volumes[:, None],
        body_lever[:, None],
        (body_lever * body_volumes)[:, None],
        np.asarray(pad_fills, dtype=np.float64).reshape(-1, 2),
        (height - np.asarray(object_bottoms, dtype=np.float64).reshape(-1))[:, None],
    ]
    return np.concatenate(columns, axis=1).astype(np.float32)


def _lever(centroids: np.ndarray, positions: np.ndarray, closing: np.ndarray) -> np.ndarray:
    """(N,) abs((centroid - position) x z . closing): the weight's moment arm about the
    closing axis, m."""
    offset = np.asarray(centroids, dtype=np.float64).reshape(-1, 3) - positions
    return np.abs(offset[:, 1] * closing[:, 0] - offset[:, 0] * closing[:, 1])


T = TypeVar("T")


def _per_grasp(
    batch: GraspBatch,
    points_of: Mapping[int, np.ndarray],
    of_points: Callable[[np.ndarray], T],
    group: Mapping[int, int] | None = None,
) -> list[T]:
    """``of_points`` of each grasp's object's points: ``points_of`` by object id, or by
    ``group[object id]`` (points shared by a group of objects); once per key the batch grasps."""
    ids = batch.object_ids.astype(int).tolist()
    keys = ids if group is None else [group[i] for i in ids]
    value = {k: of_points(np.asarray(points_of[k], dtype=np.float64)) for k in set(keys)}
    return [value[k] for k in keys]


def object_tops(batch: GraspBatch, objects: list[ObjectCloud]) -> np.ndarray:
    """(N,) the highest point (z, table frame) of each grasp's object."""
    points_of = {obj.id: obj.points for obj in objects}
    tops = _per_grasp(batch, points_of, lambda points: float(points[:, 2].max()) if len(points) else 0.0)
    return np.asarray(tops, dtype=np.float64)


def object_bottoms(batch: GraspBatch, objects: list[ObjectCloud]) -> np.ndarray:
    """(N,) the lowest point (z, table frame) of each grasp's object (``ObjectCloud.bottom``):
    on the completed cloud, about where it rests (the table, 0, or the top of what it rests on)."""
    bottom_of = {obj.id: obj.bottom for obj in objects}
    return np.asarray([bottom_of[int(i)] for i in batch.object_ids], dtype=np.float64)


def height_map_solid(points: np.ndarray, cell: float = VOLUME_CELL) -> tuple[float, np.ndarray]:
    """The solid under the points' surface: per ``cell`` x ``cell`` column of their top
    view (table frame), from the lowest point of them all up to the column's highest.
    What a camera above sees of a solid resting on its lowest point; the inferred hidden
    sides close it where the camera did not look. Returns its volume, litres, and its
    centroid (3,), m (the columns' centres weighed by their heights; zeros for no points)."""
    if len(points) == 0:
        return 0.0, np.zeros(3)
    columns = np.floor(points[:, :2] / cell).astype(np.int64)
    corner = columns.min(axis=0)
    columns -= corner
    rows = int(columns[:, 1].max()) + 1
    keys = columns[:, 0] * rows + columns[:, 1]
    bottom = float(points[:, 2].min())
    tops = np.zeros(int(keys.max()) + 1)
    np.maximum.at(tops, keys, points[:, 2] - bottom)
    total = float(tops.sum())
    if total <= 0.0:  # flat: no height anywhere, the points' own mean stands in
        return 0.0, points.mean(axis=0)
    key = np.arange(len(tops))
    centres = (np.stack([key // rows, key % rows], axis=1) + corner + 0.5) * cell
    centroid = np.concatenate([tops @ centres / total, [bottom + float(tops @ tops) / (2 * total)]])
    return total * cell * cell * 1000.0, centroid


def object_solids(
    batch: GraspBatch, objects: list[ObjectCloud], bodies: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """``height_map_solid`` of each grasp's object: (N,) litres and (N, 3) centroids, m.
    ``bodies``: the rigid body of each object id (``segmentation.body_labels``); the solid
    is then that of all the objects of the grasp's object's body together, since the
    weight that pulls on the pads is the whole body's (once per body)."""
    if bodies is None:
        found = _per_grasp(batch, {obj.id: obj.points for obj in objects}, height_map_solid)
    else:
        body_of = {obj.id: int(bodies[obj.id]) for obj in objects}
        grasped = {body_of[int(i)] for i in batch.object_ids}
        members: dict[int, list[np.ndarray]] = {}
        for obj in objects:
            if body_of[obj.id] in grasped:  # only the bodies the batch grasps are added up
                members.setdefault(body_of[obj.id], []).append(obj.points)
        points_of = {body: parts[0] if len(parts) == 1 else np.concatenate(parts) for body, parts in members.items()}
        found = _per_grasp(batch, points_of, height_map_solid, body_of)
    volumes = np.asarray([v for v, _ in found], dtype=np.float64)
    centroids = np.asarray([c for _, c in found], dtype=np.float64).reshape(-1, 3)
    return volumes, centroids


def solids_by_body(
    batch: GraspBatch,
    objects: list[ObjectCloud],
    bodies: np.ndarray | None,
    solids: tuple[np.ndarray, np.ndarray],
) -> tuple[np.ndarray, np.ndarray]:
    """``object_solids`` with the ``bodies``, where ``solids`` are the batch's without
    them: those again when every object is a body of its own (nothing to add up)."""
    if bodies is None or len(np.unique(bodies)) == len(bodies):
        return solids
    return object_solids(batch, objects, bodies)


@numba.njit(cache=True, nogil=True, inline="always")
def _extent(lo: float, hi: float) -> float:
    # A running minimum and maximum's span; 0 over no point (they stayed at +-FAR).
    return hi - lo if hi >= lo else 0.0


# One loop per grasp over its object's points, as the jaw check does (``jaw_check``),
# instead of a (G, P, 3) array of every point in every grasp's frame. The regions are 0/1
# factors that push a point outside them to +-FAR rather than selects, and the running
# extremes ``kernel_math``'s minimum and maximum, which the compiler keeps in vector
# registers (a select there leaves the loop scalar); a point inside adds exactly 0.0, so
# the extremes are the points' own coordinates.
@numba.njit(cache=True, nogil=True, fastmath=True)
def _tapers(
    points: np.ndarray,
    origins: np.ndarray,
    rotations: np.ndarray,
    _half_widths: np.ndarray,  # not read: the pad fills' signature, so one driver runs both
    limits: np.ndarray,
    out: np.ndarray,
) -> None:
    half_breadth, half_opening, pad, beyond_length = limits[0], limits[1], limits[2], limits[3]
    px, py, pz = points[0], points[1], points[2]
    for c in range(origins.shape[0]):
        ox, oy, oz, xx, xy, xz, yx, yy, yz, zx, zy, zz = frame_axes(origins, rotations, c)
        inner_lo, inner_hi, outer_lo, outer_hi, past_lo, past_hi = FAR, -FAR, FAR, -FAR, FAR, -FAR
        for i in range(px.shape[0]):
            dx, dy, dz = px[i] - ox, py[i] - oy, pz[i] - oz
            lx = dx * xx + dy * xy + dz * xz
            ly = dx * yx + dy * yy + dz * yz
            lz = abs(dx * zx + dy * zy + dz * zz)
            slab = np.float64((lz <= half_breadth) & (abs(ly) <= half_opening))
            away_inner = (1.0 - slab * np.float64((lx >= -pad) & (lx < -pad / 2))) * FAR
            away_outer = (1.0 - slab * np.float64((lx >= -pad / 2) & (lx <= 0.0))) * FAR
            away_past = (1.0 - slab * np.float64((lx > 0.0) & (lx <= beyond_length))) * FAR
            inner_lo, inner_hi = minimum(inner_lo, ly + away_inner), maximum(inner_hi, ly - away_inner)
            outer_lo, outer_hi = minimum(outer_lo, ly + away_outer), maximum(outer_hi, ly - away_outer)
            past_lo, past_hi = minimum(past_lo, ly + away_past), maximum(past_hi, ly - away_past)
        inner_extent = _extent(inner_lo, inner_hi)
        outer_extent = _extent(outer_lo, outer_hi)
        past_extent = _extent(past_lo, past_hi)
        pads_hi, pads_lo = max(inner_hi, outer_hi), min(inner_lo, outer_lo)
        pads_extent = _extent(pads_lo, pads_hi)
        out[c, 0] = outer_extent - inner_extent
        out[c, 1] = past_extent - pads_extent


@numba.njit(cache=True, nogil=True, fastmath=True)
def _pad_fills(
    points: np.ndarray,
    origins: np.ndarray,
    rotations: np.ndarray,
    half_widths: np.ndarray,
    limits: np.ndarray,
    out: np.ndarray,
) -> None:
    # The same frame and 0/1-factor extremes as ``_tapers``, over the points near each pad's face.
    half_breadth, pad, band = limits[0], limits[2], limits[4]
    px, py, pz = points[0], points[1], points[2]
    for c in range(origins.shape[0]):
        ox, oy, oz, xx, xy, xz, yx, yy, yz, zx, zy, zz = frame_axes(origins, rotations, c)
        half_w = half_widths[c]
        px_lo, px_hi, pz_lo, pz_hi = FAR, -FAR, FAR, -FAR  # the +y pad's
        nx_lo, nx_hi, nz_lo, nz_hi = FAR, -FAR, FAR, -FAR  # the -y pad's
        for i in range(px.shape[0]):
            dx, dy, dz = px[i] - ox, py[i] - oy, pz[i] - oz
            lx = dx * xx + dy * xy + dz * xz
            ly = dx * yx + dy * yy + dz * yz
            lz = dx * zx + dy * zy + dz * zz
            on_pads = np.float64((abs(lz) <= half_breadth) & (lx >= -pad) & (lx <= 0.0) & (abs(ly) <= half_w))
            away_pos = (1.0 - on_pads * np.float64(ly >= half_w - band)) * FAR
            away_neg = (1.0 - on_pads * np.float64(ly <= band - half_w)) * FAR
            px_lo, px_hi = minimum(px_lo, lx + away_pos), maximum(px_hi, lx - away_pos)
            pz_lo, pz_hi = minimum(pz_lo, lz + away_pos), maximum(pz_hi, lz - away_pos)
            nx_lo, nx_hi = minimum(nx_lo, lx + away_neg), maximum(nx_hi, lx - away_neg)
            nz_lo, nz_hi = minimum(nz_lo, lz + away_neg), maximum(nz_hi, lz - away_neg)
        depth_pos = _extent(px_lo, px_hi)
        depth_neg = _extent(nx_lo, nx_hi)
        breadth_pos = _extent(pz_lo, pz_hi)
        breadth_neg = _extent(nz_lo, nz_hi)
        out[c, 0] = min(depth_pos, depth_neg) / pad
        out[c, 1] = min(breadth_pos, breadth_neg) / (2.0 * half_breadth)


def _per_object(
    kernel: Callable[..., None], batch: GraspBatch, objects: list[ObjectCloud], gripper: GripperGeometry
) -> np.ndarray:
    """(N, 2): ``kernel`` run on each object's grasps against that object's points."""
    result = np.zeros((len(batch), 2))
    points_of = {obj.id: obj.points for obj in objects}
    ids = batch.object_ids.astype(np.int64)
    limits = np.array(
        [gripper.finger_breadth / 2, gripper.max_width / 2, gripper.pad_length, BEYOND_FINGERTIPS, CONTACT_BAND]
    )
    for object_id in np.unique(ids):
        rows = np.flatnonzero(ids == object_id)
        points = points_of.get(int(object_id))
        if points is None or len(points) == 0:
            continue
        out = np.zeros((len(rows), 2))
        kernel(
            np.ascontiguousarray(np.asarray(points, dtype=np.float64).T),
            np.ascontiguousarray(batch.positions[rows], dtype=np.float64),
            np.ascontiguousarray(batch.rotation_matrices[rows], dtype=np.float64),
            np.ascontiguousarray(batch.widths[rows], dtype=np.float64) / 2,
            limits,
            out,
        )
        result[rows] = out
    return result


def fingertip_tapers(batch: GraspBatch, objects: list[ObjectCloud], gripper: GripperGeometry) -> np.ndarray:
    """(N, 2) m per grasp, on its object's points in the grasp frame (x approach, y closing,
    origin between the fingertips) within the pads' breadth (|z| <= breadth / 2) and the
    max opening (|y| <= max_width / 2): the extent along y over x in [-pad/2, 0] minus that
    over [-pad, -pad/2), and over (0, BEYOND_FINGERTIPS] minus that over [-pad, 0]
    (an extent over no point is 0)."""
    return _per_object(_tapers, batch, objects, gripper)


def pad_fills(batch: GraspBatch, objects: list[ObjectCloud], gripper: GripperGeometry) -> np.ndarray:
    """(N, 2) per grasp, on its object's points in the grasp frame on the pads (x in
    [-pad, 0], |z| <= breadth / 2, |y| within the grasp's half-width) and within
    ``CONTACT_BAND`` of each pad's face: their extent along x / the pad length and along z
    / the finger breadth, the smaller of the two pads' (0 where a pad has no point near it)."""
    return _per_object(_pad_fills, batch, objects, gripper)


def grasp_features(
    batch: GraspBatch,
    objects: list[ObjectCloud],
    gripper: GripperGeometry,
    tops: np.ndarray | None = None,
    tapers: np.ndarray | None = None,
    solids: tuple[np.ndarray, np.ndarray] | None = None,
    bodies: np.ndarray | None = None,
    body_solids: tuple[np.ndarray, np.ndarray] | None = None,
    fills: np.ndarray | None = None,
    *,
    with_pad_fills: bool = True,
    bottoms: np.ndarray | None = None,
) -> np.ndarray:
    """The success model's input for every grasp of a scored batch (table frame). ``tops``,
    ``bottoms``, ``tapers``, ``solids``, ``body_solids`` and ``fills``: ``object_tops``,
    ``object_bottoms``, ``fingertip_tapers``, ``object_solids``, ``object_solids`` with the ``bodies`` (the rigid
    body of each object id, ``segmentation.body_labels``; None: each object its own) and
    ``pad_fills`` of the batch where the caller has them already (computed here otherwise).
    ``with_pad_fills`` False: the pad fills are not worked out (NaN), for a model that does
    not read them (``reads_pad_fills``; they cost as much as the tapers)."""
    solids = object_solids(batch, objects) if solids is None else solids
    volumes, centroids = solids
    if body_solids is None:
        body_solids = solids_by_body(batch, objects, bodies, solids)
    if fills is None:
        fills = pad_fills(batch, objects, gripper) if with_pad_fills else np.full((len(batch), 2), np.nan)
    return features_from(
        batch.metrics,
        batch.rotation_matrices,
        batch.positions,
        batch.widths,
        object_tops(batch, objects) if tops is None else tops,
        gripper.max_width,
        fingertip_tapers(batch, objects, gripper) if tapers is None else tapers,
        volumes,
        centroids,
        *body_solids,
        pad_fills=fills,
        object_bottoms=object_bottoms(batch, objects) if bottoms is None else bottoms,
    )


def model_columns(model: OnnxModel) -> list[int]:
    """The columns of ``FEATURE_NAMES`` the model reads, in its order: its card's
    ``feature_names`` (a model trained before a feature was added reads the ones it knew)."""
    names = model.card.get("feature_names", list(FEATURE_NAMES))
    unknown = [n for n in names if n not in FEATURE_NAMES]
    if unknown:
        raise ValueError(f"success model reads features this service does not compute: {unknown}")
    return [FEATURE_NAMES.index(n) for n in names]


# The features that read the object's rigid body (``segmentation.body_labels``): a plan
# works the bodies out only for a model that reads one of them.
BODY_FEATURES = ("body_volume", "body_lever", "body_torque")


# The pad fills cost a plan as much as the tapers: worked out only for a model that reads them.
PAD_FILL_FEATURES = ("pad_depth_fill", "pad_breadth_fill")


def _reads_any(model: OnnxModel | None, names: tuple[str, ...]) -> bool:
    return model is not None and any(FEATURE_NAMES[i] in names for i in model_columns(model))


def reads_bodies(model: OnnxModel | None) -> bool:
    """Whether the success ``model`` reads any of ``BODY_FEATURES``."""
    return _reads_any(model, BODY_FEATURES)


def reads_pad_fills(model: OnnxModel | None) -> bool:
    """Whether the success ``model`` reads either of ``PAD_FILL_FEATURES``."""
    return _reads_any(model, PAD_FILL_FEATURES)


def predict_success(model: OnnxModel, features: np.ndarray) -> np.ndarray:
    """(N,) float32 p_success of the rows of ``features`` (all of ``FEATURE_NAMES``; the
    ``success_mlp`` network, one call, on the columns its card names)."""
    if len(features) == 0:
        return np.zeros(0, np.float32)
    features = np.asarray(features)[:, model_columns(model)]
    if not np.isfinite(features).all():  # a feature the caller did not work out (grasp_features)
        raise ValueError("success features the model reads are not finite")
    out = model.run({"features": np.ascontiguousarray(features, dtype=np.float32)})
    return np.clip(np.asarray(out, dtype=np.float32).reshape(len(features)), 0.0, 1.0)


__all__ = [
    "BEYOND_FINGERTIPS",
    "BODY_FEATURES",
    "CONTACT_BAND",
    "FEATURE_NAMES",
    "PAD_FILL_FEATURES",
    "features_from",
    "fingertip_tapers",
    "grasp_features",
    "height_map_solid",
    "model_columns",
    "object_bottoms",
    "object_solids",
    "object_tops",
    "pad_fills",
    "predict_success",
    "reads_bodies",
    "reads_pad_fills",
    "solids_by_body",
]
