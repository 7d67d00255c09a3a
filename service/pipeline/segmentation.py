"""Stage 2b: split the points above the support plane into object instances.

Two methods, chosen by ``SegmentParams.method``:

``convexity`` (default): locally convex connected patches in the spirit of LCCP
(Stein et al., "Object Partitioning using Local Convexity", CVPR 2014), which is
what the stacked-objects paper's Algorithm 1 runs (line 6):

1. over-segment into patches: the points of one ``patch_size`` voxel whose
   normals point into the same one of 6 axis bins (a cheap stand-in for VCCS
   supervoxels, which also split on normal direction). A patch's normal is the
   PCA plane normal of its own points when it is planar (enough points, spread
   in two directions, little surface variation), which is sharp even where the
   point normals, estimated over ``normal_radius``, blend across a crease;
   otherwise the mean point normal;
2. adjacency: two patches are adjacent when any of their points come within
   ``adjacency_distance`` of each other;
3. each adjacency is classified with LCCP's criteria, with d = x_i - x_j
   between the centroids: convex when (n_i - n_j) . d >= 0, or when the normals
   differ by less than ``concavity_tolerance_deg`` (nearly flat); never convex
   when singular (LCCP's sanity criterion: d nearly along the crease
   n_i x n_j, with its sigmoid threshold in the normal angle), when a step
   (LCCP's smoothness check: plane offset beyond what curvature explains plus
   ``step_tolerance``), or, our addition, when the normals are more than
   120 degrees apart (surfaces facing each other, as where a leaning cylinder's
   underside meets a wall: the convexity test is meaningless there);
4. non-planar patches with a concave edge lie on a crease, mixing points and
   normals of both sides: they take no part in region growing, which runs over
   the convex edges between the other (core) patches (connected components);
   then each crease point joins the core point, among its nearest, whose tangent
   plane it lies closest to (so it goes to the face it is on);
5. segments that Algorithm 1's size filter would drop (``min_points`` points
   or fewer) are merged into the largest bigger segment they touch, as LCCP
   merges segments below its minimum size.

Objects that touch meet at a concave crease (a box beside a taller one, a box
on a box, a cylinder leaning on a box), so they end up in different segments,
while the convex edges of each object keep it whole. Limits, shared with LCCP:
faces of two objects that are flush (coplanar and adjacent) join them; a
concave object is cut at its concavities. Normals must point outwards.

Colour, when the cloud has it: each point's colour is scaled to unit length (its
chromaticity: a face turned from the light is darker, not another hue), and an edge
between patches whose mean chromaticities are more than ``color_distance`` apart
joins nothing, so two touching objects of different colours part even where their
faces are flush. A patch that straddles a colour boundary (its points' chromaticities
spread more than half that about their mean) takes no part in region growing, and its
points are handed out as a crease patch's are (step 4), each to the face it lies on.
Objects that differ only in brightness (two greys) are not told apart by colour.

Pieces of one concave object (a blob cut along a dent, a bowl's rim from its wall) meet
at a concave crease too, as two touching objects do. What tells them apart is the
depth of the crease at the gripper's scale: the points where the two pieces meet lie
on, or just under, the convex hull of the pair when they are one object with a shallow
dent, and deep under it when they are two objects (the hull bridges the groove between
two spheres, or the step from a small box down to the base it stands on). So, last,
adjacent segments whose meeting points lie within ``merge_concave_depth`` of their
union's hull (the 90th percentile of those points' depths, so that depth noise does not
decide) are merged, the shallowest pair first, until no pair is that shallow (0 = off).
Pieces of different colours (when the cloud has them) are never merged.

``dbscan``: Euclidean clustering (Open3D's DBSCAN, ``dbscan_eps``,
``dbscan_min_points``); fine for objects apart, merges objects that touch.

Both end with Algorithm 1's filters (``filter_segments``).
"""

from __future__ import annotations

import itertools

import numpy as np
import open3d as o3d
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, QhullError, cKDTree

from service.core.arrays import cross_rows, row_dots, row_norms
from service.core.params import SegmentParams

# Normal bins for the patches: the 6 axis directions. (26 bins, the 3x3x3
# neighbourhood, made patches of 1-5 points whose normals were too noisy under
# 1-2 mm depth noise; on the synthetic contact scenes 6 bins did better.)
_NORMAL_BINS = np.array([d for d in itertools.product((-1, 0, 1), repeat=3) if sum(map(abs, d)) == 1], dtype=np.float64)
_NORMAL_BINS /= np.linalg.norm(_NORMAL_BINS, axis=1, keepdims=True)

# How many rounds of merging small segments into large neighbours (each round
# reaches one segment further along a chain of slivers).
_MERGE_ROUNDS = 3
# Crease points go to the core point whose tangent plane they lie closest to;
# this much of the plain distance is added to break ties.
_PLANE_TIE_WEIGHT = 0.25
# A patch is planar with at least this many points, a second principal spread
# (std) of at least this fraction of ``patch_size``, and a surface variation
# lambda_0 / (lambda_0 + lambda_1 + lambda_2) below this.
_MIN_PLANE_POINTS = 5
_MIN_PLANE_SPREAD = 0.125
_MAX_PLANE_VARIATION = 0.02
# Patches whose normals are further apart than this face each other: not convex.
_MAX_CONVEX_NORMAL_ANGLE_DEG = 120.0


def segment_instances(
    points: np.ndarray,
    normals: np.ndarray,
    params: SegmentParams,
    colors: np.ndarray | None = None,
    pairs: np.ndarray | None = None,
) -> np.ndarray:
    """Label (N, 3) points in the table frame (z up, table at z = 0, all above it).

    ``normals`` are unit normals oriented outwards (towards the viewer); ``colors``
    (N, 3) in [0, 1], when the cloud has them, for the convexity method's colour cue;
    ``pairs``: ``point_pairs`` of the points at ``params.adjacency_distance``, where the
    caller has them (``body_labels`` reads the same).
    Returns (N,) int64 labels, -1 for points in no instance, then the paper's
    Algorithm 1 filters applied (see ``filter_segments``), labels renumbered 0..K-1.
    """
    points = np.asarray(points, dtype=np.float64)
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    if params.method == "dbscan":
        labels = dbscan_labels(points, params)
    else:
        labels = convexity_labels(points, np.asarray(normals, dtype=np.float64), params, colors, pairs)
    return filter_segments(points, labels, params)


def dbscan_labels(points: np.ndarray, params: SegmentParams) -> np.ndarray:
    """(N,) int64 DBSCAN cluster labels, -1 for noise."""
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    return np.asarray(pcd.cluster_dbscan(eps=params.dbscan_eps, min_points=params.dbscan_min_points), dtype=np.int64)


def patch_sums(values: np.ndarray, patch_of_point: np.ndarray) -> np.ndarray:
    """(P, 3) the sum of each patch's (N, 3) ``values``."""
    return np.stack([np.bincount(patch_of_point, weights=values[:, k]) for k in range(3)], axis=1)


def make_patches(
    points: np.ndarray, normals: np.ndarray, patch_size: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Over-segment into voxel x normal-bin patches.

    Returns (patch_of_point (N,) int64, centroids (P, 3), unit mean normals (P, 3),
    point counts (P,))."""
    voxel = np.floor(points / patch_size).astype(np.int64)
    voxel -= voxel.min(axis=0)
    extent = voxel.max(axis=0) + 1
    normal_bin = np.argmax(normals @ _NORMAL_BINS.T, axis=1)
    key = ((voxel[:, 0] * extent[1] + voxel[:, 1]) * extent[2] + voxel[:, 2]) * len(_NORMAL_BINS) + normal_bin
    _, patch_of_point = np.unique(key, return_inverse=True)
    patch_of_point = patch_of_point.astype(np.int64).ravel()
    count = np.bincount(patch_of_point)
    centroids = patch_sums(points, patch_of_point) / count[:, None]
    normal_sum = patch_sums(normals, patch_of_point)
    norm = np.linalg.norm(normal_sum, axis=1, keepdims=True)
    patch_normals = np.where(
        norm > 1e-12,
        normal_sum / np.maximum(norm, 1e-12),
        _NORMAL_BINS[normal_bin[np.unique(patch_of_point, return_index=True)[1]]],
    )
    return patch_of_point, centroids, patch_normals, count


def patch_planes(
    points: np.ndarray,
    patch_of_point: np.ndarray,
    centroids: np.ndarray,
    mean_normals: np.ndarray,
    count: np.ndarray,
    patch_size: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Plane normals of the patches by PCA of their own points (sharp, unlike point
    normals estimated over a radius that reaches across a crease), turned to agree
    with the mean point normal. Returns (normals (P, 3), planar (P,) bool): a patch
    is planar when it has at least ``_MIN_PLANE_POINTS`` points spread in two
    directions and little surface variation; the others keep their mean normal."""
    n_patches = len(centroids)
    offset = points - centroids[patch_of_point]
    cov = np.empty((n_patches, 3, 3))
    for a in range(3):
        for b in range(a, 3):
            cov[:, a, b] = cov[:, b, a] = (
                np.bincount(patch_of_point, weights=offset[:, a] * offset[:, b], minlength=n_patches) / count
            )
    eigenvalues, eigenvectors = np.linalg.eigh(cov)
    plane_normals = eigenvectors[:, :, 0]
    plane_normals *= np.where(row_dots(plane_normals, mean_normals) < 0, -1.0, 1.0)[:, None]
    variation = eigenvalues[:, 0] / np.maximum(eigenvalues.sum(axis=1), 1e-18)
    spread = np.sqrt(np.maximum(eigenvalues[:, 1], 0.0))
    planar = (
        (count >= _MIN_PLANE_POINTS) & (spread > _MIN_PLANE_SPREAD * patch_size) & (variation < _MAX_PLANE_VARIATION)
    )
    return np.where(planar[:, None], plane_normals, mean_normals), planar


def point_pairs(points: np.ndarray, distance: float) -> np.ndarray:
    """(M, 2) index pairs of points within ``distance`` (m) of each other."""
    return cKDTree(points).query_pairs(distance, output_type="ndarray")


def patch_adjacency(pairs: np.ndarray, patch_of_point: np.ndarray, n_patches: int) -> tuple[np.ndarray, np.ndarray]:
    """(E,) (E,) patch index pairs i < j that share a point pair."""
    a, b = patch_of_point[pairs[:, 0]], patch_of_point[pairs[:, 1]]
    keep = a != b
    lo, hi = np.minimum(a[keep], b[keep]), np.maximum(a[keep], b[keep])
    edge_key = np.unique(lo * n_patches + hi)
    return edge_key // n_patches, edge_key % n_patches


def classify_edges(
    centroids: np.ndarray, normals: np.ndarray, i: np.ndarray, j: np.ndarray, params: SegmentParams
) -> tuple[np.ndarray, np.ndarray]:
    """(E,) bool convex, (E,) bool concave for the patch edges (i, j).

    convex: LCCP's convexity with concavity tolerance, sanity and smoothness
    criteria, and normals at most 120 degrees apart. concave: a clear concave
    crease, i.e. concave by the test, normals more than
    ``concavity_tolerance_deg`` apart, and not singular. Edges that are neither
    (singular, steps, facing surfaces) join nothing."""
    n_i, n_j = normals[i], normals[j]
    d = centroids[i] - centroids[j]
    length = row_norms(d)
    d_unit = d / np.maximum(length, 1e-12)[:, None]
    normal_angle = np.degrees(np.arccos(np.clip(row_dots(n_i, n_j), -1.0, 1.0)))
    # Convexity: angle(d, n_i) <= angle(d, n_j)  <=>  (n_i - n_j) . d >= 0.
    convexity = row_dots(n_i - n_j, d_unit)
    flat = normal_angle < params.concavity_tolerance_deg
    # Sanity: d nearly along the crease direction n_i x n_j -> undefined.
    crease = cross_rows(n_i, n_j)
    crease_norm = row_norms(crease)
    cos_intersect = np.abs(row_dots(crease, d_unit)) / np.maximum(crease_norm, 1e-12)
    intersect_angle = np.degrees(np.arccos(np.clip(cos_intersect, 0.0, 1.0)))
    intersect_threshold = 60.0 / (1.0 + np.exp(-0.25 * (normal_angle - 25.0)))
    singular = (crease_norm > 1e-6) & (intersect_angle < intersect_threshold)
    # Smoothness: a step between patches with (nearly) parallel normals.
    expected = crease_norm * params.patch_size
    offset = np.minimum(np.abs(row_dots(d, n_i)), np.abs(row_dots(d, n_j)))
    step = offset > expected + params.step_tolerance
    facing = normal_angle > _MAX_CONVEX_NORMAL_ANGLE_DEG
    convex = ((convexity >= 0.0) | flat) & ~singular & ~step & ~facing
    concave = (convexity < 0.0) & ~flat & ~singular
    return convex, concave


def segment_pair_keys(labels: np.ndarray, pairs: np.ndarray, n_labels: int) -> tuple[np.ndarray, np.ndarray]:
    """The point ``pairs`` whose two points are in different segments, and for each the
    key ``lo * n_labels + hi`` of its two segments' labels (lo < hi)."""
    a, b = labels[pairs[:, 0]], labels[pairs[:, 1]]
    across = a != b
    return pairs[across], np.minimum(a[across], b[across]) * n_labels + np.maximum(a[across], b[across])


def merge_small_segments(labels: np.ndarray, pairs: np.ndarray, min_points: int) -> np.ndarray:
    """Merge each segment of ``min_points`` points or fewer into the largest bigger
    segment it touches (point ``pairs``), as LCCP merges segments below its
    minimum size; segments that touch no bigger one are kept as they are."""
    n_labels = int(labels.max()) + 1
    touching = np.unique(segment_pair_keys(labels, pairs, n_labels)[1])
    a = np.concatenate([touching // n_labels, touching % n_labels])
    b = np.concatenate([touching % n_labels, touching // n_labels])
    for _ in range(_MERGE_ROUNDS):
        n_segments = int(labels.max()) + 1
        size = np.bincount(labels, minlength=n_segments)
        small = size <= min_points
        candidate = small[a] & ~small[b]
        if not candidate.any():
            break
        a_c, b_c = a[candidate], b[candidate]
        order = np.lexsort((-size[b_c], a_c))
        a_c, b_c = a_c[order], b_c[order]
        first = np.r_[True, a_c[1:] != a_c[:-1]]
        target = np.arange(n_segments)
        target[a_c[first]] = b_c[first]
        labels, a, b = target[labels], target[a], target[b]
    return labels


# Two segments must meet at this many point pairs (within ``adjacency_distance``) for
# the concave-piece merge to consider them: a touch at a point or two says nothing of
# the crease between them.
_MIN_MEETING_PAIRS = 8
# The depth of a meeting is this percentile of its points' depths under the pair's hull.
_MEETING_DEPTH_PERCENTILE = 90.0


def meeting_depth(points: np.ndarray, meeting: np.ndarray, meeting_normals: np.ndarray) -> float:
    """How far the ``meeting`` points (M, 3), with outward unit normals (M, 3), lie under
    the convex hull of ``points`` (N, 3) (the two pieces together, ``meeting`` among them):
    the ``_MEETING_DEPTH_PERCENTILE`` of their distances to the nearest hull facet that
    faces the way their surface does (m). Only those facets: a view sees one side of
    the objects, and the hull's facets behind that surface (the flanks of a groove seen
    from its open side) pass through the very points a groove is made of. inf when the
    hull is degenerate (flat or too few points: nothing can be said) or no facet faces
    the points' way."""
    try:
        hull = ConvexHull(points)
    except QhullError:
        return float("inf")
    # Qhull's facet equations: unit outward normal n and offset d, n . p + d <= 0 inside.
    normal, offset = hull.equations[:, :3], hull.equations[:, 3]
    depth = -(meeting @ normal.T + offset)
    depth[meeting_normals @ normal.T <= 0.0] = np.inf
    nearest = np.maximum(depth.min(axis=1), 0.0)
    return float(np.percentile(nearest, _MEETING_DEPTH_PERCENTILE))


def merge_concave_pieces(
    points: np.ndarray,
    normals: np.ndarray,
    labels: np.ndarray,
    pairs: np.ndarray,
    max_depth: float,
    chroma: np.ndarray | None = None,
    color_distance: float = 0.0,
) -> np.ndarray:
    """Merge adjacent segments that are one concave object's pieces (module docstring;
    ``normals`` (N, 3) the points' outward unit normals):
    while some pair of segments meets at ``_MIN_MEETING_PAIRS`` or more point ``pairs``
    and its meeting points lie within ``max_depth`` (m) of the pair's convex hull, merge
    the shallowest such pair. ``chroma`` (N, 3), the points' ``chromaticity``: pieces whose
    mean chromaticities are further apart than ``color_distance`` are not merged. Returns
    the labels, the merged segment taking the smaller label."""
    labels = labels.copy()
    if max_depth <= 0 or len(pairs) == 0:
        return labels
    # depth of each pair of segments, computed once and again only for a merged one's pairs
    depth: dict[tuple[int, int], float] = {}
    while True:
        n_labels = int(labels.max()) + 1
        crossing, pair_key = segment_pair_keys(labels, pairs, n_labels)
        key, count = np.unique(pair_key, return_counts=True)
        best: tuple[float, int, int] | None = None
        for k in key[count >= _MIN_MEETING_PAIRS]:
            i, j = int(k // n_labels), int(k % n_labels)
            if (i, j) not in depth:
                meeting = crossing[pair_key == k]
                depth[(i, j)] = _pair_depth(points, normals, labels, meeting, i, j, chroma, color_distance)
            if depth[(i, j)] <= max_depth and (best is None or depth[(i, j)] < best[0]):
                best = (depth[(i, j)], i, j)
        if best is None:
            return labels
        _, i, j = best
        labels[labels == j] = i
        depth = {pair: d for pair, d in depth.items() if i not in pair and j not in pair}


def _pair_depth(
    points: np.ndarray,
    normals: np.ndarray,
    labels: np.ndarray,
    meeting_pairs: np.ndarray,
    i: int,
    j: int,
    chroma: np.ndarray | None,
    color_distance: float,
) -> float:
    """``meeting_depth`` of segments i and j; inf when their mean chromaticities (of the
    points' ``chroma``, when the cloud has colours) are more than ``color_distance`` apart."""
    in_i, in_j = labels == i, labels == j
    if chroma is not None and np.linalg.norm(chroma[in_i].mean(axis=0) - chroma[in_j].mean(axis=0)) > color_distance:
        return float("inf")
    meeting = np.unique(meeting_pairs)
    return meeting_depth(points[in_i | in_j], points[meeting], normals[meeting])


# Colours darker than this (RGB norm, channels in [0, 1]) are not scaled up to unit length:
# their direction is mostly sensor noise.
DARK_COLOR_NORM = 0.05


def chromaticity(colors: np.ndarray) -> np.ndarray:
    """(N, 3) each colour scaled to unit length: its direction in RGB, which shading does not
    change (a face turned from the light is darker, not another hue)."""
    norm = np.linalg.norm(colors, axis=1, keepdims=True)
    return colors / np.maximum(norm, DARK_COLOR_NORM)


def patch_colors(colors: np.ndarray, patch_of_point: np.ndarray, count: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(P, 3) each patch's mean colour and (P,) its points' RMS distance from it."""
    mean = patch_sums(colors, patch_of_point) / count[:, None]
    squared = ((colors - mean[patch_of_point]) ** 2).sum(axis=1)
    return mean, np.sqrt(np.bincount(patch_of_point, weights=squared) / count)


def convexity_labels(
    points: np.ndarray,
    normals: np.ndarray,
    params: SegmentParams,
    colors: np.ndarray | None = None,
    pairs: np.ndarray | None = None,
) -> np.ndarray:
    """(N,) int64 segment labels (not yet filtered or renumbered) by the convexity method;
    with ``colors``, patches whose mean chromaticities differ by more than ``params.color_distance``
    are not joined (module docstring); ``pairs``: the points' ``point_pairs`` when known."""
    patch_of_point, centroids, patch_normals, patch_count = make_patches(points, normals, params.patch_size)
    n_patches = len(centroids)
    patch_normals, planar = patch_planes(
        points, patch_of_point, centroids, patch_normals, patch_count, params.patch_size
    )
    pairs = point_pairs(points, params.adjacency_distance) if pairs is None else pairs
    i, j = patch_adjacency(pairs, patch_of_point, n_patches)
    convex, concave = classify_edges(centroids, patch_normals, i, j, params)
    # Non-planar patches with a concave edge sit on a crease and mix both sides'
    # points and normals: their edges are noise. Grow regions over the convex
    # edges between the other (core) patches only, then hand each crease point
    # to the core point whose tangent plane it lies closest to.
    on_crease = np.zeros(n_patches, dtype=bool)
    on_crease[i[concave]] = True
    on_crease[j[concave]] = True
    on_crease &= ~planar
    chroma = chromaticity(colors) if colors is not None and params.color_distance > 0 else None
    if chroma is not None:
        mean_color, color_spread = patch_colors(chroma, patch_of_point, patch_count)
        convex &= np.linalg.norm(mean_color[i] - mean_color[j], axis=1) <= params.color_distance
        # A patch straddling a colour boundary mixes both sides' colours as a crease
        # patch mixes their normals: its points are handed out like a crease's.
        on_crease |= color_spread > params.color_distance / 2
    core_edge = convex & ~on_crease[i] & ~on_crease[j]
    graph = coo_matrix((np.ones(int(core_edge.sum())), (i[core_edge], j[core_edge])), shape=(n_patches, n_patches))
    _, segment_of_patch = connected_components(graph, directed=False)
    segment_of_patch = segment_of_patch.astype(np.int64)
    labels = segment_of_patch[patch_of_point]
    core_point = ~on_crease[patch_of_point]
    if core_point.any() and not core_point.all():
        labels[~core_point] = _closest_surface_labels(
            points[~core_point], points[core_point], patch_normals[patch_of_point[core_point]], labels[core_point]
        )
    labels = merge_small_segments(labels, pairs, params.min_points)
    return merge_concave_pieces(
        points, normals, labels, pairs, params.merge_concave_depth, chroma, params.color_distance
    )


def body_labels(
    points: np.ndarray,
    normals: np.ndarray,
    labels: np.ndarray,
    params: SegmentParams,
    colors: np.ndarray | None = None,
    pairs: np.ndarray | None = None,
) -> np.ndarray:
    """(K,) int64, for each segment 0..K-1 of ``labels`` (``segment_instances``' output,
    -1 = in no segment), the rigid body it is taken to be part of, numbered 0..B-1 in the
    order of their first segments: the segments joined by ``merge_concave_pieces`` at
    ``params.body_depth`` instead of ``merge_concave_depth`` (colours kept apart as there).
    ``pairs``: ``point_pairs`` of all the points, as ``segment_instances`` took them.

    Why a second, deeper grouping: a merge at the segmentation's own depth decides which
    points a grasp may close on, so a wrong one (two touching objects taken for one) costs
    grasps, and it is kept shallow. What the weight of the object does to a grasp is a
    property of the whole rigid body, though: a hammer's handle, a bottle's neck or a
    lid's knob comes out of a one-sided view as a segment of its own, and its own small
    volume, centred under the pads, says nothing of the head or the body that hangs from
    it. Only the success model's weight features read the body, so a deeper join there
    moves two features, not the grasps (``success_features.object_solids``)."""
    n_segments = int(labels.max(initial=-1)) + 1
    if n_segments <= 1 or params.body_depth <= 0:
        return np.arange(n_segments, dtype=np.int64)
    kept = labels >= 0
    if pairs is None:
        pairs = point_pairs(points, params.adjacency_distance)
    # the pairs between points in segments, numbered among those points
    index = np.cumsum(kept) - 1
    pairs = index[pairs[kept[pairs[:, 0]] & kept[pairs[:, 1]]]]
    points, normals, labels = points[kept], normals[kept], labels[kept]
    chroma = chromaticity(colors[kept]) if colors is not None and params.color_distance > 0 else None
    merged = merge_concave_pieces(points, normals, labels, pairs, params.body_depth, chroma, params.color_distance)
    body = np.empty(n_segments, dtype=np.int64)
    body[labels] = merged  # a merge relabels whole segments, so each segment has one
    return np.unique(body, return_inverse=True)[1].astype(np.int64)


def _closest_surface_labels(
    query: np.ndarray, reference: np.ndarray, reference_normals: np.ndarray, reference_labels: np.ndarray, k: int = 24
) -> np.ndarray:
    """Label each query point like the reference point whose tangent plane it lies
    closest to, among its ``k`` nearest (ties broken by distance): a point in the
    band along a crease goes to the face it lies on, not just the nearest one."""
    k = min(k, len(reference))
    distance, index = cKDTree(reference).query(query, k=k)
    distance, index = distance.reshape(len(query), k), index.reshape(len(query), k)
    offset = query[:, None, :] - reference[index]
    plane_distance = np.abs((offset * reference_normals[index]).sum(axis=2))
    best = np.argmin(plane_distance + _PLANE_TIE_WEIGHT * distance, axis=1)
    return reference_labels[index[np.arange(len(query)), best]]


def filter_segments(points: np.ndarray, labels: np.ndarray, params: SegmentParams) -> np.ndarray:
    """Algorithm 1, lines 7-14: keep a segment when its mean height is below
    ``max_mean_height`` and it has more than ``min_points`` points; renumber the
    kept ones 0..K-1 in order of their old labels; the rest become -1."""
    labels = np.asarray(labels, dtype=np.int64)
    out = np.full(len(labels), -1, dtype=np.int64)
    valid = labels >= 0
    if not valid.any():
        return out
    old, inverse = np.unique(labels[valid], return_inverse=True)
    count = np.bincount(inverse, minlength=len(old))
    mean_height = np.bincount(inverse, weights=points[valid, 2], minlength=len(old)) / count
    keep = (count > params.min_points) & (mean_height < params.max_mean_height)
    new_id = np.where(keep, np.cumsum(keep) - 1, -1)
    out[valid] = new_id[inverse]
    return out
