"""Stage 3: antipodal grasp candidates with a gripper collision check.

For each object:
1. Seeds: ``seeds_per_object`` surface points p1 (outward normal n1), drawn from
   the request's generator.
2. Antipodal partner: among the object's points p2 at a distance in
   [min_width, max_width - width_margin], the one whose line u = (p2 - p1)/|.|
   lies deepest inside both friction cones of the widest grid friction mu_max:
   angle(u, -n1) <= atan(mu_max) and angle(u, n2) <= atan(mu_max).
3. Orientations: the closing axis is y = u; the approach x is swept about y
   (the Darboux-frame rotation GPD uses) over ``orientations`` angles in
   [-pi/2, pi/2) that include the most top-down direction (or, when the reach
   limit's cone does not hold straight down, the direction nearest its axis), and
   kept only inside the reach limit (``ReachLimit``): never from under the table,
   and at most ``max_approach_angle_deg`` from the cone's axis (straight down
   unless the request names one).
   With ``level_orientations`` > 0 (off by default), each seed also gets its
   most level partner inside both cones (where that is another point), with
   that many approaches nearest straight down: the deepest-in-cone partner of a
   seed on a rounded side often lies below it, which tilts the closing line and
   so every approach about it, while executed trials hold far more often from
   above (97.9% of 95 top grasps from above against 67.4% of 46 from the side
   on the held-out family, in ``python -m models.pointnet_grasp.trials``'
   summary). It did not pay: at 3 it made more frames to check, and in ``graspd
   bench sim --scene single --rounds 100 --seed 2026 --planners success,random``
   success on objects that fit went 82.4% [71.6, 89.6] -> 81.4% [70.8, 88.8]
   on superquadric + convex_hull (random 77.5% -> 70.7%) and 90.5% [82.3,
   95.1] -> 89.5% [81.3, 94.4] on the held-out blob family (random 81.1% ->
   77.7%): no gain. The failures are on objects lying on their narrowest side,
   which no level closing fits (the bench's pose split).
4. Placement: the fingertips sit ``contact_depth`` beyond the pair's midpoint
   along x, less if the table is in the way (and for low objects the contact
   line moves up instead, so the pads still hold MIN_DEPTH of the object). The object's points between the
   pads set the opening (extent + ``width_margin``, within the gripper's
   range) and the gripper is centred on them along y.
4b. Shallow retry: an object that rests on another (its lowest point, hidden sides
   completed, ``objects.RESTS_ON_OBJECT`` above the table) and none of whose frames clears
   step 5 at ``contact_depth`` is tried again from the same seeds with the contacts
   ``shallow_contact_depth`` behind the fingertips. A short object on another (a 3 cm
   box or a pyramid on a box) has no grasp at the full depth, whose fingertips reach
   into its support; its only grasps are shallower. The table needs no retry: step 4
   keeps the fingertips off its plane. The retry runs only for objects that need it,
   so every other object keeps the deeper grasps, which hold better where both exist.
   Executed on such tops in the simulated cell, the shallower grasps held where the
   deep ones could not be placed (``client/sim/README.md``, *Stacked scenes*).
5. Collision: the finger and palm boxes (``GripperGeometry.collision_boxes``)
   swept as the hand comes in, fully open, from ``APPROACH_DISTANCE`` back along
   the approach (a real hand's pre-grasp; the simulated cell's), against every
   observed point above the table (all objects, not just the
   target) and the table plane itself; other objects inside the closing region
   also reject (the grasp would close on two things). A grasp whose pads hold
   no point of the target closes on nothing and is dropped. Steps 4-5 run per
   candidate in ``service.pipeline.jaw_check`` (compiled).
6. Reach: a grasp whose position falls outside ``reachable_box`` is dropped. An
   object that had frames (step 3) or grasps (step 5) but lost every one to the
   reach limit is reported (``SampledGrasps.out_of_reach``), so the plan can say
   so rather than "no grasp found".

``candidate_frames`` makes the frames (steps 1-3 and the depth of step 4);
``place_and_check_candidates`` opens and centres them and runs the collision
check (the rest of step 4, step 5), public for callers that make or move
candidate frames themselves (the grasp-quality dataset's perturbed copies).

Everything is in the table frame (z up, table z = 0) but the request's reach limit,
which ``ReachLimit.from_params`` brings in from the cloud's frame. The two contacts are the
target's outermost points along y in a thin tube about the closing line,
reported on that line (where the jaws push).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import partial

import numba
import numpy as np

from service.core.arrays import cross_rows, in_box, row_dots, row_norms
from service.core.grasp import GraspBatch
from service.core.gripper import GripperGeometry
from service.core.params import SampleParams, Workspace
from service.core.transform import Transform
from service.pipeline.jaw_check import APPROACH_DISTANCE, check_frames
from service.pipeline.kernel_math import FAR, maximum, minimum
from service.pipeline.object_workers import ObjectWorkers
from service.pipeline.objects import ObjectCloud

TABLE_CLEARANCE = 0.002  # m between the lowest gripper corner and the table plane
MIN_DEPTH = 0.005  # m: shallower contacts sit on the very edge of the pads
MAX_RAISE = 0.015  # m the contact line may move up from the sampled pair to clear the table
CONTACT_TUBE_RADIUS = 0.006  # m about the closing line, ~1 voxel


DOWN = np.array([0.0, 0.0, -1.0])  # into the support plane, table frame


@dataclass(frozen=True)
class ReachLimit:
    """Which grasps the robot can reach, in the table frame: the approach (grasp x) at
    most ``max_angle_deg`` from ``axis`` and never from under the table, and the grasp
    position inside ``box`` (an axis-aligned box of the cloud's frame, tested there
    through ``T_cloud_table``). The sampler sweeps each pair's approaches starting from
    ``sweep_axis``: straight down when the cone holds it, since top-down grasps are the
    ones that hold best and that arms reach most easily (so a cone that only trims the
    far tilts leaves the other grasps as they were), else the cone's axis, so that a
    narrow cone about a tilted axis still gets frames."""

    axis: np.ndarray = field(default_factory=DOWN.copy)  # (3,) unit
    max_angle_deg: float = 90.0
    box: Workspace | None = None
    T_cloud_table: Transform = field(default_factory=Transform.identity)

    @classmethod
    def from_params(cls, params: SampleParams, T_table_cloud: Transform | None = None) -> ReachLimit:
        """The request's limit (``params``, cloud frame) in the table frame that
        ``T_table_cloud`` maps the cloud into (identity: the cloud is the table frame)."""
        T_table_cloud = T_table_cloud if T_table_cloud is not None else Transform.identity()
        axis = DOWN.copy()
        if params.approach_axis is not None:
            axis = T_table_cloud.rotation.apply(np.asarray(params.approach_axis, dtype=float))
            axis /= np.linalg.norm(axis)
        return cls(axis, params.max_approach_angle_deg, params.reachable_box, T_table_cloud.inverse())

    @property
    def sweep_axis(self) -> np.ndarray:
        """(3,) where each pair's sweep of approaches starts: straight down if the cone holds it."""
        holds_down = float(DOWN @ self.axis) >= np.cos(np.radians(self.max_angle_deg)) - 1e-9
        return DOWN if holds_down else self.axis

    def describe(self) -> str:
        """The cone, in words, about its axis in the cloud's frame (as the request named it)."""
        axis = ", ".join(f"{round(v, 2) + 0.0:.2f}" for v in self.T_cloud_table.rotation.apply(self.axis))
        return f"{self.max_angle_deg:g} deg about ({axis}) in the cloud frame"

    def approach_ok(self, rotations: np.ndarray) -> np.ndarray:
        """(C,) bool for (C, 3, 3) grasp rotations (columns approach, closing, z)."""
        approach = rotations[:, :, 0]
        in_cone = approach @ self.axis >= np.cos(np.radians(self.max_angle_deg)) - 1e-9
        return in_cone & (approach[:, 2] <= 1e-9)  # into the table's half-space, never up from under it

    def position_ok(self, positions: np.ndarray) -> np.ndarray:
        """(C,) bool for (C, 3) grasp positions in the table frame."""
        if self.box is None:
            return np.ones(len(positions), dtype=bool)
        return in_box(self.T_cloud_table.apply(positions), np.asarray(self.box.lower), np.asarray(self.box.upper))


def _box_corners(boxes: np.ndarray) -> np.ndarray:
    """(B, 2, 3) min/max boxes -> (B*8, 3) corners."""
    signs = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    return np.concatenate([np.where(signs == 0, box[0], box[1]) for box in boxes])


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _best_partners(
    seed_sq: np.ndarray,
    point_sq: np.ndarray,
    seed_dot_points: np.ndarray,
    points_dot_seed_normals: np.ndarray,
    seed_dot_own_normal: np.ndarray,
    point_dot_own_normal: np.ndarray,
    seed_dot_normals: np.ndarray,
    seed_z: np.ndarray,
    point_z: np.ndarray,
    min_width: float,
    max_width: float,
    cos_cone: float,
    level: bool,
    partner: np.ndarray,
    level_partner: np.ndarray,
    has_pair: np.ndarray,
) -> None:
    # Per seed, one pass over its row of the three products that works out every point's
    # quality (and rise) and their maxima, then a search for the first point at each
    # maximum, instead of some fifteen numpy passes over (S, M) arrays. The first pass
    # keeps no index, so the compiler runs it a vector of points a step (an argmax carried
    # through the loop kept it scalar); the search finds what argmax would, the first of
    # equals. The same operations in the same order as the whole-array form it replaced
    # (no fastmath: IEEE sqrt and division, so the same bits). A point outside the cones
    # or the width range is not counted and its quality is pushed to -FAR, or to NaN
    # where it was infinite or NaN (the seed itself, at distance 0), which maximum passes
    # over and no maximum equals; inside, times 1 less 0, a quality is its own bits.
    m = point_sq.shape[0]
    quality = np.empty(m)
    rise = np.empty(m)
    for s in range(seed_sq.shape[0]):
        best, most_level = -FAR, -FAR
        valid = 0
        for j in range(m):
            squared = (point_sq[j] + seed_sq[s]) - 2.0 * seed_dot_points[s, j]
            distance = np.sqrt(max(squared, 0.0))
            cos_1 = -(points_dot_seed_normals[j, s] - seed_dot_own_normal[s]) / distance
            cos_2 = (point_dot_own_normal[j] - seed_dot_normals[s, j]) / distance
            ok = (distance >= min_width) & (distance <= max_width) & (cos_1 >= cos_cone) & (cos_2 >= cos_cone)
            inside = np.float64(ok)
            off = (1.0 - inside) * FAR
            valid += ok
            quality[j] = minimum(cos_1, cos_2) * inside - off
            best = maximum(best, quality[j])
            if level:
                rise[j] = -(abs(point_z[j] - seed_z[s]) / distance) * inside - off  # -|u . z|
                most_level = maximum(most_level, rise[j])
        best_index = _first_at(quality, best) if valid else 0
        partner[s] = best_index
        level_partner[s] = (_first_at(rise, most_level) if valid else 0) if level else best_index
        has_pair[s] = valid > 0


@numba.njit(cache=True, nogil=True, inline="always")
def _first_at(values: np.ndarray, target: float) -> int:
    for j in range(values.shape[0]):
        if values[j] == target:
            return j
    return 0


def antipodal_pairs(
    points: np.ndarray,
    normals: np.ndarray,
    seeds: np.ndarray,
    gripper: GripperGeometry,
    params: SampleParams,
    mu_max: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each seed: the partner deepest inside both cones, the partner whose closing line is
    most level (also inside both cones; the first one again unless ``params.level_orientations``
    asks for it), and a validity mask (seeds with no pair are False)."""
    cos_cone = float(np.cos(np.arctan(mu_max)))
    seed_points, seed_normals = points[seeds], normals[seeds]
    # Three (S, M) GEMMs instead of an (S, M, 3) offset array, for |p_j - p_s|^2 =
    # |p_j|^2 + |p_s|^2 - 2 p_s . p_j, (p_j - p_s) . n_s and (p_j - p_s) . n_j.
    n = len(seeds)
    partner, level_partner = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)
    has_pair = np.zeros(n, dtype=bool)
    _best_partners(
        row_dots(seed_points, seed_points),
        row_dots(points, points),
        seed_points @ points.T,
        points @ seed_normals.T,
        row_dots(seed_points, seed_normals),
        row_dots(points, normals),
        seed_points @ normals.T,
        np.ascontiguousarray(seed_points[:, 2]),
        np.ascontiguousarray(points[:, 2]),
        float(gripper.min_width),
        float(gripper.max_width - params.width_margin),
        cos_cone,
        params.level_orientations > 0,
        partner,
        level_partner,
        has_pair,
    )
    return partner, level_partner, has_pair


def approach_directions(closing: np.ndarray, orientations: int, axis: np.ndarray = DOWN) -> np.ndarray:
    """(S, K, 3) approach axes perpendicular to each closing axis, swept over [-pi/2, pi/2)
    about it (phi = 0 is the projection of ``axis``, by default -z: the most downward
    approach)."""
    a = axis - (closing @ axis)[:, None] * closing
    norm = row_norms(a)
    degenerate = norm < 1e-6  # closing axis vertical: any perpendicular will do
    fallback = cross_rows(closing, np.array([1.0, 0.0, 0.0]))
    a = np.where(degenerate[:, None], fallback, a)
    a /= row_norms(a)[:, None]
    b = cross_rows(closing, a)
    # A uniform grid over [-pi/2, pi/2) that always holds phi = 0 (straight from
    # above, unless the reach limit's cone excludes it): tilting a 42 mm wide
    # pad even 13 degrees dips its corner 5 mm, which is the whole clearance a low
    # object has over the table.
    phis = (np.arange(orientations) - orientations // 2) * (np.pi / orientations)
    return np.cos(phis)[None, :, None] * a[:, None, :] + np.sin(phis)[None, :, None] * b[:, None, :]


def _pair_frames(
    p1: np.ndarray, p2: np.ndarray, orientations: int, axis: np.ndarray, keep: int | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(approach (C, 3), closing (C, 3), pair midpoint (C, 3)) for pairs p1 -> p2, each with
    the ``orientations`` approaches of ``approach_directions`` about ``axis``, or only the
    ``keep`` of them nearest it (phi = 0 first, then the closest on either side)."""
    closing = (p2 - p1) / row_norms(p2 - p1)[:, None]
    approach = approach_directions(closing, orientations, axis)  # (S, K, 3)
    if keep is not None:
        phi_index = np.arange(orientations) - orientations // 2
        nearest = np.argsort(np.abs(phi_index) - 0.5 * (phi_index > 0), kind="stable")[:keep]
        approach = approach[:, np.sort(nearest)]
    k = approach.shape[1]
    return approach.reshape(-1, 3), np.repeat(closing, k, axis=0), np.repeat((p1 + p2) / 2, k, axis=0)


def _no_frames() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0)


def draw_seeds(
    obj: ObjectCloud, params: SampleParams, rng: np.random.Generator, weights: np.ndarray | None = None
) -> np.ndarray:
    """Step 1's draw for one object: ``seeds_per_object`` indices into its points (none
    for an object of fewer than 2 points), uniform, or with ``weights`` (a probability per
    point: ``grasp_proposal``'s). The only use of the generator in sampling, so
    drawing every object's seeds first, in order, gives each object the same candidates
    whichever objects are then sampled (``sample_grasps``' ``only``)."""
    if len(obj.points) < 2:
        return np.zeros(0, dtype=np.int64)
    return rng.choice(len(obj.points), size=min(params.seeds_per_object, len(obj.points)), replace=False, p=weights)


def candidate_frames(
    obj: ObjectCloud,
    gripper: GripperGeometry,
    params: SampleParams,
    mu_max: float,
    rng: np.random.Generator,
    reach: ReachLimit | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steps 1-3 and the depth of step 4 (module docstring) for one object:
    (origins (C, 3) fingertip centres before centring, rotations (C, 3, 3), depths (C,)),
    the frames ``place_and_check_candidates`` then opens, centres and checks. ``reach``
    defaults to ``params``' limit with the cloud taken as the table frame."""
    reach = reach if reach is not None else ReachLimit.from_params(params)
    axes = pair_axes(obj, draw_seeds(obj, params, rng), gripper, params, mu_max, reach)
    if axes is None:
        return _no_frames()
    return frames_at(*axes, gripper, params.contact_depth, reach).frames


@dataclass(frozen=True)
class CandidateFrames:
    """``frames_at``'s result: the frames, and how many the approach cone dropped."""

    origins: np.ndarray  # (C, 3)
    rotations: np.ndarray  # (C, 3, 3)
    depths: np.ndarray  # (C,)
    outside_cone: int = 0

    @property
    def frames(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.origins, self.rotations, self.depths


def pair_axes(
    obj: ObjectCloud,
    seeds: np.ndarray,
    gripper: GripperGeometry,
    params: SampleParams,
    mu_max: float,
    reach: ReachLimit,
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Steps 2-3 for seeds already drawn: (approach (C, 3), closing (C, 3), contact-line
    midpoints (C, 3)), which ``frames_at`` places at a depth; None where no seed has a pair."""
    points, normals = obj.points, obj.normals
    if len(seeds) == 0:
        return None
    partner, level_partner, has_pair = antipodal_pairs(points, normals, seeds, gripper, params, mu_max)
    seeds, partner, level_partner = seeds[has_pair], partner[has_pair], level_partner[has_pair]
    if len(seeds) == 0:
        return None
    x_axis, y_axis, middle_c = _pair_frames(points[seeds], points[partner], params.orientations, reach.sweep_axis)
    if params.level_orientations > 0:
        other = level_partner != partner
        x_level, y_level, middle_level = _pair_frames(
            points[seeds[other]],
            points[level_partner[other]],
            params.orientations,
            reach.sweep_axis,
            params.level_orientations,
        )
        x_axis, y_axis = np.vstack([x_axis, x_level]), np.vstack([y_axis, y_level])
        middle_c = np.vstack([middle_c, middle_level])
    return x_axis, y_axis, middle_c


def frames_at(
    x_axis: np.ndarray,
    y_axis: np.ndarray,
    middle_c: np.ndarray,
    gripper: GripperGeometry,
    contact_depth: float | np.ndarray,
    reach: ReachLimit,
) -> CandidateFrames:
    """Frames from approach (``x_axis``) and closing (``y_axis``) unit axes (C, 3) and the
    contact line's midpoints (C, 3): those inside the reach limit's cone, at the depth of
    step 4 (``contact_depth``, one for all or one per frame, as shallow as the table requires).
    The antipodal pairs' frames and the grasp-proposal network's poses both come through here."""
    z_axis = cross_rows(x_axis, y_axis)
    rotation = np.stack([x_axis, y_axis, z_axis], axis=2)  # columns
    keep = reach.approach_ok(rotation)
    outside_cone = int((~keep).sum())

    # Depth: as deep as asked, as shallow as the table requires (the lowest
    # gripper corner is linear in depth along x).
    corners_max = _box_corners(gripper.collision_boxes(gripper.max_width))
    corner_z = np.einsum("cj,nj->cn", rotation[:, 2, :], corners_max)  # z of each corner offset, (C, 8B)
    lowest = corner_z.min(axis=1)
    preferred = np.minimum(contact_depth, gripper.pad_length)
    with np.errstate(divide="ignore", invalid="ignore"):
        table_limit = np.where(
            x_axis[:, 2] < -1e-9, (middle_c[:, 2] + lowest - TABLE_CLEARANCE) / -x_axis[:, 2], np.inf
        )
    table_limit = np.where((x_axis[:, 2] >= -1e-9) & (middle_c[:, 2] + lowest < TABLE_CLEARANCE), -np.inf, table_limit)
    # `beyond`: how far past the pair's midpoint the fingertips go. When the table
    # leaves less than MIN_DEPTH, the fingertips stop at the clearance and the
    # contact line moves up (back along x) to MIN_DEPTH behind them, at most
    # MAX_RAISE from the sampled pair: what makes low objects graspable at all.
    beyond = np.minimum(preferred, table_limit)
    depth = np.maximum(beyond, MIN_DEPTH)
    keep &= beyond >= MIN_DEPTH - MAX_RAISE
    if not keep.any():
        return CandidateFrames(*_no_frames(), outside_cone=outside_cone)
    rotation, middle_c, depth, beyond = rotation[keep], middle_c[keep], depth[keep], beyond[keep]
    origin = middle_c + beyond[:, None] * rotation[:, :, 0]
    return CandidateFrames(origin, rotation, depth, outside_cone)


@dataclass(frozen=True)
class ObjectGrasps:
    """``grasps_from_seeds``' result: the collision-free grasps inside the reach limit, and
    why there are none when the reach limit took every one (else None)."""

    grasps: GraspBatch
    out_of_reach: str | None = None


def grasps_from_frames(
    obj: ObjectCloud,
    frames: CandidateFrames,
    obstacles: np.ndarray,
    obstacle_labels: np.ndarray,
    gripper: GripperGeometry,
    params: SampleParams,
    reach: ReachLimit,
) -> ObjectGrasps:
    """The collision-free grasps on ``obj`` among ``frames`` (``place_and_check_candidates``)
    inside ``reach``'s box (step 6), and why there are none when the reach limit took every one."""
    grasps = place_and_check_candidates(*frames.frames, obj.id, obstacles, obstacle_labels, gripper, params).grasps()
    if len(frames.rotations) == 0 and frames.outside_cone > 0:
        why = f"all {frames.outside_cone} grasp frames outside the approach cone ({reach.describe()})"
        return ObjectGrasps(grasps, why)
    if reach.box is None or len(grasps) == 0:
        return ObjectGrasps(grasps)
    inside = reach.position_ok(grasps.positions)
    if not inside.any():
        return ObjectGrasps(grasps[inside], f"all {len(grasps)} collision-free grasps outside the reachable box")
    return ObjectGrasps(grasps[inside])


def grasps_from_seeds(
    obj: ObjectCloud,
    seeds: np.ndarray,
    obstacles: np.ndarray,
    obstacle_labels: np.ndarray,
    gripper: GripperGeometry,
    params: SampleParams,
    mu_max: float,
    reach: ReachLimit,
) -> ObjectGrasps:
    """The collision-free candidates on one object inside ``reach``: the seeds' pairs
    (``pair_axes``) placed by ``frames_at``, through ``place_and_check_candidates``, then
    the reachable box (step 6); when none clears at ``params.contact_depth``, the same
    pairs placed again at ``shallow_contact_depth`` (step 4b)."""
    axes = pair_axes(obj, seeds, gripper, params, mu_max, reach)
    if axes is None:
        return ObjectGrasps(GraspBatch())  # no seed with a pair: no frame, none out of reach
    frames = frames_at(*axes, gripper, params.contact_depth, reach)
    found = grasps_from_frames(obj, frames, obstacles, obstacle_labels, gripper, params, reach)
    shallow = params.shallow_contact_depth
    if len(found.grasps) or found.out_of_reach is not None or not 0.0 < shallow < params.contact_depth:
        return found
    if not obj.rests_on_object:
        return found  # on the table, whose plane step 4 already keeps the fingertips off
    # the same pairs and approaches, placed shallower: only the depth of step 4 changes
    frames = frames_at(*axes, gripper, shallow, reach)
    return grasps_from_frames(obj, frames, obstacles, obstacle_labels, gripper, params, reach)


@dataclass(frozen=True)
class PlacedCandidates:
    """What ``place_and_check_candidates`` found, row for row of the candidates it was given."""

    ok: np.ndarray  # (C,) bool: collision free, holds the target, clears the table
    positions: np.ndarray  # (C, 3) origin after centring the jaws on the target along y
    rotations: np.ndarray  # (C, 3, 3) as given
    widths: np.ndarray  # (C,) the opening (max_width where not ok)
    depths: np.ndarray  # (C,) as given
    contacts: np.ndarray  # (C, 2, 3) on the closing line, table frame
    object_id: int

    def grasps(self) -> GraspBatch:
        """The ``ok`` rows as a batch, in the order given."""
        if not self.ok.any():
            return GraspBatch()
        good = np.flatnonzero(self.ok)
        return GraspBatch.from_parts(
            positions=self.positions[good],
            rotations=self.rotations[good],
            widths=self.widths[good],
            depths=self.depths[good],
            object_ids=np.full(len(good), self.object_id),
            contacts=self.contacts[good],
        )


def place_and_check_candidates(
    origins: np.ndarray,
    rotations: np.ndarray,
    depths: np.ndarray,
    target_id: int,
    obstacles: np.ndarray,
    obstacle_labels: np.ndarray,
    gripper: GripperGeometry,
    params: SampleParams,
) -> PlacedCandidates:
    """The opening and centring of step 4 and the collision check of step 5 (module
    docstring) for candidate frames on one target object.

    ``origins`` (C, 3) fingertip centres, ``rotations`` (C, 3, 3) grasp frames
    (columns approach, closing, z) and ``depths`` (C,) contact depths behind the
    fingertips, in the table frame; ``obstacles`` (P, 3) every observed point above
    the table with ``obstacle_labels`` (P,) their object ids (``target_id`` marks the
    target's). Sets the opening from the target points between the pads, centres
    the jaws on them along y, finds the contacts, and rejects a frame whose finger
    or palm boxes hold an obstacle point, whose pads hold no pair of target points,
    or whose lowest gripper corner comes within ``TABLE_CLEARANCE`` of the table.
    ``sample_grasps`` runs every candidate it makes through this; the grasp-quality
    dataset runs its perturbed copies through it, so both keep the same grasps.
    """
    if len(origins) == 0:
        empty = np.zeros(0)
        return PlacedCandidates(np.zeros(0, bool), origins, rotations, empty, depths, np.zeros((0, 2, 3)), target_id)

    # Obstacle points that any candidate's gripper can reach (a cheap box about all of
    # them, which leaves out the far objects before the per-candidate loop).
    reach_x = gripper.finger_length + gripper.palm_depth + APPROACH_DISTANCE
    half_y = max(gripper.max_width / 2 + gripper.finger_thickness, gripper.palm_span / 2)
    half_z = max(gripper.finger_breadth, gripper.palm_breadth) / 2
    radius = float(np.sqrt((reach_x / 2) ** 2 + half_y**2 + half_z**2))
    centres = origins - (reach_x / 2) * rotations[:, :, 0]
    lo, hi = centres.min(axis=0) - radius, centres.max(axis=0) + radius
    near = np.flatnonzero(in_box(obstacles, lo, hi))
    ok, width, shift, y_contact = check_frames(
        obstacles[near],
        obstacle_labels[near] == target_id,
        origins,
        rotations,
        depths,
        gripper,
        params.width_margin,
        CONTACT_TUBE_RADIUS,
    )
    # The contacts on the closing line (where the jaws push), at the local y of the
    # outermost tube points.
    contacts = (
        origins[:, None, :]
        - depths[:, None, None] * rotations[:, None, :, 0]
        + y_contact[:, :, None] * rotations[:, None, :, 1]
    )
    positions = origins + shift[:, None] * rotations[:, :, 1]

    # The table, with the actual opening: gripper corners are affine in the width.
    corners_0 = _box_corners(gripper.collision_boxes(0.0))
    corners_1 = _box_corners(gripper.collision_boxes(1.0)) - corners_0
    lowest = (
        np.einsum("cj,nj->cn", rotations[:, 2, :], corners_0)
        + width[:, None] * np.einsum("cj,nj->cn", rotations[:, 2, :], corners_1)
    ).min(axis=1)
    ok &= positions[:, 2] + lowest >= TABLE_CLEARANCE
    return PlacedCandidates(ok, positions, rotations, width, depths, contacts, target_id)


def scene_obstacles(
    object_points: np.ndarray,
    labels: np.ndarray,
    objects: list[ObjectCloud],
    grasp_objects: list[ObjectCloud],
) -> tuple[np.ndarray, np.ndarray]:
    """(obstacles (P, 3), obstacle_labels (P,)) for ``sample_grasps``: everything above
    the table collides, the observed ``object_points`` (``labels``: object id, -1 in
    no object) and the inferred hidden-side points of each of ``grasp_objects`` (the
    ``objects`` after completion: its points beyond the observed ones), labelled with
    the object's id."""
    inferred = [grasp.points[len(obj.points) :] for grasp, obj in zip(grasp_objects, objects, strict=True)]
    obstacles = np.vstack([object_points, *inferred])
    obstacle_labels = np.concatenate(
        [labels, *[np.full(len(w), obj.id) for w, obj in zip(inferred, objects, strict=True)]]
    )
    return obstacles, obstacle_labels


@dataclass(frozen=True)
class SampledGrasps:
    """``sample_grasps``' result: every object's candidates, and object id -> why the reach
    limit left it none (``ObjectGrasps.out_of_reach``)."""

    grasps: GraspBatch
    out_of_reach: dict[int, str] = field(default_factory=dict)


def sample_grasps(
    objects: list[ObjectCloud],
    obstacles: np.ndarray,
    obstacle_labels: np.ndarray,
    gripper: GripperGeometry,
    params: SampleParams,
    mu_max: float,
    rng: np.random.Generator,
    reach: ReachLimit | None = None,
    only: set[int] | None = None,
    workers: ObjectWorkers | None = None,
    seed_weights: Sequence[np.ndarray] | None = None,
) -> SampledGrasps:
    """Candidates for every object. ``obstacles`` are all points above the table
    (table frame) with their object id (-1 for points in no object). Every object's
    seeds are drawn first, in order. ``reach`` defaults to ``params``' limit with the cloud taken as the table frame.
    ``only``: the object ids to sample (None: all); the others' seeds are still drawn,
    so each sampled object gets the candidates it gets when every object is sampled.
    ``workers``: helper processes that sample a share of the objects (the same grasps).
    ``seed_weights``: per object, its points' seed probabilities (``draw_seeds``); None: uniform."""
    if not objects or len(obstacles) == 0:
        return SampledGrasps(GraspBatch())
    reach = reach if reach is not None else ReachLimit.from_params(params)
    weights = seed_weights if seed_weights is not None else [None] * len(objects)
    seeds = [draw_seeds(obj, params, rng, w) for obj, w in zip(objects, weights, strict=True)]

    wanted = [i for i, obj in enumerate(objects) if only is None or obj.id in only]
    tasks = [
        partial(grasps_from_seeds, objects[i], seeds[i], obstacles, obstacle_labels, gripper, params, mu_max, reach)
        for i in wanted
    ]
    if workers is None:
        results = [task() for task in tasks]
    else:  # the jaw check dominates: frames (per seed) times the points near the object
        results = workers.run(tasks, [len(seeds[i]) * (len(objects[i].points) + 500) for i in wanted])
    found = [ObjectGrasps(GraspBatch()) for _ in objects]
    for i, result in zip(wanted, results, strict=True):
        found[i] = result
    return SampledGrasps(
        GraspBatch.concatenate([o.grasps for o in found]),
        {obj.id: o.out_of_reach for obj, o in zip(objects, found, strict=True) if o.out_of_reach is not None},
    )
