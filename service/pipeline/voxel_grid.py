"""The filter stage's voxel grid, compiled, with Open3D's output to the bit and in its order.

``PointCloud.voxel_down_sample`` (Open3D 0.20) averages the points of each voxel in a
``std::unordered_map`` keyed by the voxel's (i, j, k) and returns the means in that
map's iteration order. Most of its time is the map (a node allocation per voxel and a
pointer chase per point), and the order matters to everything after it: the seeded
draws (RANSAC, grasp seeds) index the points, so another order is another plan. A
compiled grid in grid-index order was tried first: in ``graspd bench sim --scene single
--rounds 100 --family held_out --planners success`` at seeds 2026-2028 the rounds whose
first grasp changed went worse 15 times and better 3 (success on fitting objects 88.1%
-> 85.5% pooled), a bias nobody found; the order Open3D gives is the one every figure
so far was measured with.

So this does the averaging with an open-addressing table (one pass, no allocation per
voxel; each voxel's sum in the points' order, as Open3D adds them) and then replays
the insertions into libstdc++'s hash table without the payload: the same hash
(Open3D's ``hash_eigen``, boost's ``hash_combine`` over the three ints), the same
bucket counts (libstdc++'s own ``_Prime_rehash_policy``, called through ctypes, so the
platform's policy is the one replayed) and the same linking of nodes into buckets on
insert and on rehash. That reproduces the iteration order exactly.

It rests on how those two libraries are built, so ``open3d_order_holds`` checks it
against Open3D itself once per process, on a cloud that makes the table rehash many
times; where the check fails or libstdc++ is not there, ``voxel_downsample`` falls back
to Open3D (and says so in the log).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import logging

import numba
import numpy as np
import open3d as o3d

from service.pipeline.kernel_math import maximum, minimum

log = logging.getLogger(__name__)

_EMPTY = -2  # a bucket with no node before it
_BEFORE_BEGIN = -1  # the bucket whose first node is the list's head


class _RehashPolicy(ctypes.Structure):
    # std::__detail::_Prime_rehash_policy: max load factor, then the element count that
    # triggers the next rehash check
    _fields_ = [("max_load_factor", ctypes.c_float), ("next_resize", ctypes.c_size_t)]


class _NeedRehash(ctypes.Structure):
    # std::pair<bool, std::size_t>, returned in two registers (trivially copyable)
    _fields_ = [("rehash", ctypes.c_bool), ("buckets", ctypes.c_size_t)]


@functools.cache
def rehash_schedule() -> tuple[np.ndarray, np.ndarray] | None:
    """(element counts at which an insert rehashes, the bucket count it rehashes to), for a
    default-constructed ``std::unordered_map`` filled one insert at a time, from libstdc++'s
    ``_Prime_rehash_policy::_M_need_rehash``; None without libstdc++."""
    name = ctypes.util.find_library("stdc++") or "libstdc++.so.6"
    try:
        need_rehash = ctypes.CDLL(name)._ZNKSt8__detail20_Prime_rehash_policy14_M_need_rehashEmmm
    except (OSError, AttributeError):
        return None
    need_rehash.restype = _NeedRehash
    need_rehash.argtypes = [ctypes.POINTER(_RehashPolicy), ctypes.c_size_t, ctypes.c_size_t, ctypes.c_size_t]
    policy, buckets, count = _RehashPolicy(1.0, 0), 1, 0
    at, sizes = [], []
    # The policy only acts when an insert would pass next_resize, so the counts between
    # are skipped; the map can hold no more voxels than there are points (int32 indices).
    while count < 2**31:
        answer = need_rehash(ctypes.byref(policy), buckets, count, 1)
        if answer.rehash:
            buckets = int(answer.buckets)
            at.append(count)
            sizes.append(buckets)
        count = max(count + 1, int(policy.next_resize))
    return np.array(at, dtype=np.int64), np.array(sizes, dtype=np.int64)


def voxel_means(
    points: np.ndarray, voxel_size: float, colors: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray | None] | None:
    """Open3D's ``voxel_down_sample`` of (N >= 1, 3) finite float64 ``points`` (and their (N, 3)
    ``colors``): (means (M, 3), mean colours (M, 3) or None) in Open3D's order, or None
    where that order cannot be replayed here (``voxel_downsample`` then asks Open3D)."""
    schedule = rehash_schedule()
    if schedule is None or not open3d_order_holds():
        return None
    return _replayed(points, voxel_size, colors, schedule)


def _replayed(
    points: np.ndarray, voxel_size: float, colors: np.ndarray | None, schedule: tuple[np.ndarray, np.ndarray]
) -> tuple[np.ndarray, np.ndarray | None] | None:
    points = np.ascontiguousarray(points, dtype=np.float64)
    # Open3D's grid origin: the bounding box's minimum less half a voxel
    low, high = _column_bounds(points.reshape(-1))
    low = low - voxel_size * 0.5
    if float(((high - low) / voxel_size).max()) >= 2**21 - 1:
        return None  # wider than the table's key packs (10 km at 5 mm voxels; Open3D's int32 grid is checked then)
    with_colors = colors is not None
    values = np.ascontiguousarray(colors, dtype=np.float64) if with_colors else np.zeros((0, 3))
    means, mean_colors, hashes = _voxel_sums(points, values, low, float(voxel_size), with_colors)
    order = _unordered_map_order(hashes, *schedule)
    return means[order], mean_colors[order] if with_colors else None


@functools.cache
def open3d_order_holds() -> bool:
    """Whether the replay gives Open3D's output to the bit on a cloud of ~4,100 voxels
    (nine rehashes), with colours; checked once per process."""
    schedule = rehash_schedule()
    if schedule is None:
        return False
    rng = np.random.default_rng(0)
    points = rng.uniform(-0.1, 0.1, size=(6000, 3))
    points[:, 2] *= 0.1  # a slab, so that voxels hold one to several points
    colors = rng.uniform(0.0, 1.0, size=(6000, 3))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pcd.colors = o3d.utility.Vector3dVector(colors)
    reference = pcd.voxel_down_sample(0.005)
    replayed = _replayed(points, 0.005, colors, schedule)
    holds = (
        replayed is not None
        and np.array_equal(replayed[0], np.asarray(reference.points))
        and replayed[1] is not None
        and np.array_equal(replayed[1], np.asarray(reference.colors))
    )
    if not holds:
        log.warning("voxel grid: the compiled grid does not give Open3D's order here; using Open3D's")
    return bool(holds)


@numba.njit(cache=True, nogil=True)
def _column_bounds(flat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # (lo (3,), hi (3,)) of the (N, 3) points given flat, (3N,): the per-column minimum
    # and maximum (exact, so core.arrays.column_bounds's values) in one pass that LLVM
    # vectorises, without the transposed copy numpy's fast reduction needs. The points
    # are finite (the filter drops the others first): minnum would skip a NaN.
    lo0 = lo1 = lo2 = np.inf
    hi0 = hi1 = hi2 = -np.inf
    for p in range(flat.shape[0] // 3):
        x, y, z = flat[3 * p], flat[3 * p + 1], flat[3 * p + 2]
        lo0, lo1, lo2 = minimum(lo0, x), minimum(lo1, y), minimum(lo2, z)
        hi0, hi1, hi2 = maximum(hi0, x), maximum(hi1, y), maximum(hi2, z)
    return np.array([lo0, lo1, lo2]), np.array([hi0, hi1, hi2])


@numba.njit(cache=True, nogil=True, inline="always")
def _eigen_hash(i: np.int64, j: np.int64, k: np.int64) -> np.uint64:
    # Open3D's utility::hash_eigen<Eigen::Vector3i>: seed ^= std::hash<int>(v) +
    # 0x9e3779b9 + (seed << 6) + (seed >> 2) over the three ints, in size_t (an int
    # sign-extends).
    seed = np.uint64(0)
    for v in (i, j, k):
        seed ^= np.uint64(v) + np.uint64(0x9E3779B9) + (seed << np.uint64(6)) + (seed >> np.uint64(2))
    return seed


@numba.njit(cache=True, nogil=True)
def _voxel_sums(
    points: np.ndarray, colors: np.ndarray, low: np.ndarray, voxel_size: float, with_colors: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    # One pass with an open-addressing table from voxel to output row, rows in the order
    # voxels are first met (the order Open3D's map inserts them); ``_fill`` does the
    # pass until the table is half full, this grows the table and lets it go on (an
    # array reassigned inside the hot loop kept numba from optimising the loop). Returns the
    # means, the mean colours (empty without colours) and each row's Open3D hash.
    n = points.shape[0]
    bits = 12
    table_key = np.full(1 << bits, -1, dtype=np.int64)
    table_row = np.empty(1 << bits, dtype=np.int32)
    hashes = np.empty(n, dtype=np.uint64)
    sums = np.empty((n, 3))
    color_sums = np.empty((n if with_colors else 0, 3))
    counts = np.empty(n, dtype=np.int64)
    state = np.array([0, 0, -1, -1], dtype=np.int64)  # next point, rows used, current row (none yet), its key
    while state[0] < n:
        _fill(
            points,
            colors,
            low,
            voxel_size,
            with_colors,
            table_key,
            table_row,
            bits,
            hashes,
            sums,
            color_sums,
            counts,
            state,
        )
        if state[0] < n:
            bits += 1
            table_key, table_row = _regrown(table_key, table_row, bits)
    used = state[1]
    means = np.empty((used, 3))
    mean_colors = np.empty((used if with_colors else 0, 3))
    for r in range(used):
        for axis in range(3):
            means[r, axis] = sums[r, axis] / counts[r]
            if with_colors:
                mean_colors[r, axis] = color_sums[r, axis] / counts[r]
    return means, mean_colors, hashes[:used]


@numba.njit(cache=True, nogil=True)
def _fill(
    points: np.ndarray,
    colors: np.ndarray,
    low: np.ndarray,
    voxel_size: float,
    with_colors: bool,
    table_key: np.ndarray,
    table_row: np.ndarray,
    bits: int,
    hashes: np.ndarray,
    sums: np.ndarray,
    color_sums: np.ndarray,
    counts: np.ndarray,
    state: np.ndarray,
) -> None:
    # The points from state[0] on, until the last or until a new voxel would fill the
    # table past half. A voxel and a mean are Open3D's expressions, (p - low) /
    # voxel_size floored to int32, the sum in the points' order over the count; no
    # fastmath, so they are its values to the bit. The table holds each voxel as one
    # key, i | j << 21 | k << 42 (the caller keeps every index below 2^21), slotted by
    # Fibonacci hashing: Open3D's own hash collides for one voxel in three of a
    # table-top view, and a key beside its row is one cache line a probe. The current
    # voxel's sums are kept in registers while a scan stays in it (a few points in a
    # row) and written back when it leaves: the same additions in the same order,
    # without a store and reload of each sum per point.
    n = points.shape[0]
    mask = (1 << bits) - 1
    used, row, last = state[1], state[2], state[3]
    p = state[0]
    s0 = s1 = s2 = c0 = c1 = c2 = 0.0
    count = 0
    if row >= 0:
        s0, s1, s2, count = sums[row, 0], sums[row, 1], sums[row, 2], counts[row]
        if with_colors:
            c0, c1, c2 = color_sums[row, 0], color_sums[row, 1], color_sums[row, 2]
    while p < n:
        i = np.int64(np.int32(np.floor((points[p, 0] - low[0]) / voxel_size)))
        j = np.int64(np.int32(np.floor((points[p, 1] - low[1]) / voxel_size)))
        k = np.int64(np.int32(np.floor((points[p, 2] - low[2]) / voxel_size)))
        key = i | (j << 21) | (k << 42)
        if key != last:  # a scan meets the same voxel again and again
            slot = _slot(key, bits)
            while table_key[slot] != -1 and table_key[slot] != key:
                slot = (slot + 1) & mask
            fresh = table_key[slot] == -1
            if fresh and 2 * (used + 1) > table_key.shape[0]:
                break  # it would pass half full: the caller grows the table and goes on from this point
            if row >= 0:  # the voxel the scan leaves
                sums[row, 0], sums[row, 1], sums[row, 2], counts[row] = s0, s1, s2, count
                if with_colors:
                    color_sums[row, 0], color_sums[row, 1], color_sums[row, 2] = c0, c1, c2
            if fresh:
                row = used
                used += 1
                table_key[slot], table_row[slot] = key, row
                hashes[row] = _eigen_hash(i, j, k)
                s0 = s1 = s2 = c0 = c1 = c2 = 0.0
                count = 0
            else:
                row = table_row[slot]
                s0, s1, s2, count = sums[row, 0], sums[row, 1], sums[row, 2], counts[row]
                if with_colors:
                    c0, c1, c2 = color_sums[row, 0], color_sums[row, 1], color_sums[row, 2]
            last = key
        s0 += points[p, 0]
        s1 += points[p, 1]
        s2 += points[p, 2]
        if with_colors:
            c0 += colors[p, 0]
            c1 += colors[p, 1]
            c2 += colors[p, 2]
        count += 1
        p += 1
    if row >= 0:
        sums[row, 0], sums[row, 1], sums[row, 2], counts[row] = s0, s1, s2, count
        if with_colors:
            color_sums[row, 0], color_sums[row, 1], color_sums[row, 2] = c0, c1, c2
    state[0], state[1], state[2], state[3] = p, used, row, last


@numba.njit(cache=True, nogil=True, inline="always")
def _slot(key: np.int64, bits: int) -> np.int64:
    # Fibonacci hashing: the top bits of key * 2^64 / phi (wrapping)
    return np.int64((np.uint64(key) * np.uint64(0x9E3779B97F4A7C15)) >> np.uint64(64 - bits))


@numba.njit(cache=True, nogil=True)
def _regrown(table_key: np.ndarray, table_row: np.ndarray, bits: int) -> tuple[np.ndarray, np.ndarray]:
    grown_key = np.full(1 << bits, -1, dtype=np.int64)
    grown_row = np.empty(1 << bits, dtype=np.int32)
    mask = (1 << bits) - 1
    for old in range(table_key.shape[0]):
        if table_key[old] == -1:
            continue
        slot = _slot(table_key[old], bits)
        while grown_key[slot] != -1:
            slot = (slot + 1) & mask
        grown_key[slot], grown_row[slot] = table_key[old], table_row[old]
    return grown_key, grown_row


@numba.njit(cache=True, nogil=True)
def _unordered_map_order(hashes: np.ndarray, rehash_at: np.ndarray, rehash_to: np.ndarray) -> np.ndarray:
    # libstdc++'s _Hashtable with unique keys, nodes only: one singly linked list through
    # every node; ``buckets[b]`` is the node *before* bucket b's first (_BEFORE_BEGIN for
    # the list head's bucket, _EMPTY for none). _M_insert_bucket_begin puts a node
    # first in its bucket, or at the list's head when the bucket is empty (the old head's
    # bucket then points at it); _M_rehash_aux walks the list and re-links each node the
    # same way into the new buckets. Rows are inserted in order, rehashing before the
    # insert whose count ``rehash_at`` names. Returns the rows in iteration order.
    m = hashes.shape[0]
    following = np.full(m, -1, dtype=np.int64)
    head = -1
    n_buckets = 1
    buckets = np.full(1, _EMPTY, dtype=np.int64)
    step = 0
    for x in range(m):
        if step < rehash_at.shape[0] and rehash_at[step] == x:
            n_buckets = rehash_to[step]
            step += 1
            fresh = np.full(n_buckets, _EMPTY, dtype=np.int64)
            node, head, head_bucket = head, -1, np.int64(0)
            while node != -1:
                after = following[node]
                b = np.int64(hashes[node] % np.uint64(n_buckets))
                if fresh[b] == _EMPTY:
                    following[node], head = head, node
                    fresh[b] = _BEFORE_BEGIN
                    if following[node] != -1:
                        fresh[head_bucket] = node
                    head_bucket = b
                else:
                    before = fresh[b]
                    if before == _BEFORE_BEGIN:
                        following[node], head = head, node
                    else:
                        following[node], following[before] = following[before], node
                node = after
            buckets = fresh
        b = np.int64(hashes[x] % np.uint64(n_buckets))
        before = buckets[b]
        if before == _EMPTY:
            following[x], head = head, x
            if following[x] != -1:
                buckets[np.int64(hashes[following[x]] % np.uint64(n_buckets))] = x
            buckets[b] = _BEFORE_BEGIN
        elif before == _BEFORE_BEGIN:
            following[x], head = head, x
        else:
            following[x], following[before] = following[before], x
    order = np.empty(m, dtype=np.int64)
    node, i = head, 0
    while node != -1:
        order[i] = node
        i += 1
        node = following[node]
    return order
