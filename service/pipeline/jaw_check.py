"""The sampler's inner loop, compiled: open, centre and collision-check gripper frames.

``service.pipeline.sampling`` (steps 4-5 of its docstring) asks, for every candidate
frame on a target object and every obstacle point near it, where the point sits in
the grasp frame: between the pads (it sets the opening), on the closing line (a
contact), under a finger or in the palm (a collision). The finger and palm boxes are
swept as a hand comes in: fully open, from ``APPROACH_DISTANCE`` back along the
approach, then closing to the contacts; a point anywhere on that way blocks the grasp,
since the hand would push it (or the object) on the way in. As whole-array numpy that was
three (C, P) GEMMs and some thirty elementwise passes over them, about 30 ms of a
100 ms plan, nearly all of it on pairs that cannot matter: a point more than a
finger's breadth off the closing plane, or behind the palm, touches nothing.

Here one loop per candidate does the same tests in float64 on each point, with
selects instead of branches so that the compiler vectorises them; the collision pass
skips the other objects' points once the target's own hit. The numbers are the numpy
version's up to float32 rounding, which that version used for speed (a frame whose
test sits within ~1e-7 m of a limit can come out the other way).

Compiled by numba on first use and cached next to this file (or under
``NUMBA_CACHE_DIR``, which the read-only images point at a tmpfs); ``nogil`` so a
plan on one thread does not hold up the server's others.

The frames are independent, so with ``set_jaw_check_threads(n)`` (``graspd serve
--jaw-check-threads``) a call splits them into n runs of the same kernel, n - 1 on
a pool's threads and one on the caller's: the same results to the bit, in about half
the time when the second core is free. A share that no pool thread has started when
the caller finishes its own, because the pool is busy with another plan's, the
caller runs itself, so a busy pool costs a plan nothing over running alone.
"""

from __future__ import annotations

import threading
from concurrent.futures import Future, ThreadPoolExecutor

import numba
import numpy as np

from service.core.gripper import GripperGeometry
from service.pipeline.kernel_math import FAR, frame_axes, maximum, minimum

# How far back along the approach the hand starts, fully open, m (a pre-grasp pose; the
# simulated cell's ``PREGRASP_DISTANCE`` is this).
APPROACH_DISTANCE = 0.05
# Fewer frames than this run on the caller's thread alone: a share handed to another
# thread costs some tens of microseconds, about what 30 frames of a small object take.
MIN_FRAMES_TO_SPLIT = 64


class _SplitPool:
    """The threads that take shares of a call's frames: none until more than one thread is
    asked for; then a pool that only grows, so that changing the count between plans (the
    latency benchmark's columns) starts no threads once they exist."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._threads = 1
        self._pool: ThreadPoolExecutor | None = None
        self._pool_size = 0

    def configure(self, threads: int) -> None:
        if threads < 1:
            raise ValueError(f"jaw-check threads must be at least 1, got {threads}")
        with self._lock:
            self._threads = threads
            if threads - 1 <= self._pool_size:
                return
            old, self._pool_size = self._pool, threads - 1
            self._pool = ThreadPoolExecutor(self._pool_size, thread_name_prefix="graspd-jaw-check")
        if old is not None:
            old.shutdown(wait=False)  # its shares in flight finish; their callers wait for them

    @property
    def threads(self) -> int:
        return self._threads

    def pool(self) -> tuple[int, ThreadPoolExecutor | None]:
        with self._lock:
            return self._threads, (self._pool if self._threads > 1 else None)


_SPLIT = _SplitPool()


def set_jaw_check_threads(threads: int) -> None:
    """Split each ``check_frames`` call over ``threads`` threads, the caller's among them
    (1: the caller's alone, the default), for the rest of the process."""
    _SPLIT.configure(threads)


def jaw_check_threads() -> int:
    """The threads a ``check_frames`` call uses (``set_jaw_check_threads``)."""
    return _SPLIT.threads


# The collision count of one frame, a function of its own rather than a loop inside
# ``_check_frames``: there (whole, or in blocks that stopped at the first hit) LLVM left
# it scalar, and on its own it vectorises. Stopping early went with the blocks: four
# frames in five on the standard scene are collision free and so ran every point anyway.
@numba.njit(cache=True, nogil=True, fastmath=True)
def _hits(
    points: np.ndarray,
    ox: float,
    oy: float,
    oz: float,
    xx: float,
    xy: float,
    xz: float,
    yx: float,
    yy: float,
    yz: float,
    zx: float,
    zy: float,
    zz: float,
    s: float,
    inner: float,
    boxes: tuple[float, float, float, float, float, float, float],
) -> int:
    outer, finger_end, finger_length, palm_end, half_finger_breadth, half_palm_span, half_palm_breadth = boxes
    xs, ys, zs = points[0], points[1], points[2]
    hits = 0
    for p in range(xs.shape[0]):
        dx, dy, dz = xs[p] - ox, ys[p] - oy, zs[p] - oz
        lx = dx * xx + dy * xy + dz * xz
        ly = abs(dx * yx + dy * yy + dz * yz - s)
        lz = abs(dx * zx + dy * zy + dz * zz)
        under = (ly > inner) & (ly <= outer)
        finger = (lx <= 0.0) & (lx >= finger_end) & (lz <= half_finger_breadth) & under
        palm = (lx < -finger_length) & (lx >= palm_end) & (ly <= half_palm_span) & (lz <= half_palm_breadth)
        hits += 1 if finger | palm else 0
    return hits


# fastmath lets LLVM vectorise the loops below (the counts, the frame arithmetic, with
# ``kernel_math``'s minimum and maximum the running extremes); every input is finite,
# which is all it assumes.
@numba.njit(cache=True, nogil=True, fastmath=True)
def _check_frames(
    target: np.ndarray,
    other: np.ndarray,
    origins: np.ndarray,
    rotations: np.ndarray,
    depths: np.ndarray,
    limits: np.ndarray,
    ok: np.ndarray,
    width: np.ndarray,
    shift: np.ndarray,
    y_contact: np.ndarray,
) -> None:
    (
        finger_length,
        half_finger_breadth,
        pad_length,
        min_width,
        max_width,
        width_margin,
        finger_thickness,
        palm_depth,
        half_palm_span,
        half_palm_breadth,
        tube_radius_sq,
        approach_distance,
    ) = limits
    half_max_width = max_width / 2
    # The hand comes in fully open from approach_distance back along x, then closes: the
    # fingers sweep out to the full opening and back by that distance, the palm too.
    outer = half_max_width + finger_thickness
    finger_end = -finger_length - approach_distance
    palm_end = -finger_length - palm_depth - approach_distance
    boxes = (outer, finger_end, finger_length, palm_end, half_finger_breadth, half_palm_span, half_palm_breadth)
    tx, ty, tz = target[0], target[1], target[2]
    for c in range(origins.shape[0]):
        ox, oy, oz, xx, xy, xz, yx, yy, yz, zx, zy, zz = frame_axes(origins, rotations, c)
        depth = depths[c]
        # Pass 1, target points: the extent between the pads, and the contacts: the
        # outermost points along y in a thin tube about the closing line (local x =
        # -depth, z = 0).
        y_min, y_max = FAR, -FAR
        first_y, last_y = FAR, -FAR
        in_tube = 0
        for p in range(tx.shape[0]):
            dx, dy, dz = tx[p] - ox, ty[p] - oy, tz[p] - oz
            lx = dx * xx + dy * xy + dz * xz
            ly = dx * yx + dy * yy + dz * yz
            lz = abs(dx * zx + dy * zy + dz * zz)
            pad = (lz <= half_finger_breadth) & (lx <= 0.0) & (lx >= -pad_length) & (abs(ly) <= half_max_width)
            along = lx + depth
            tube = pad & (along * along + lz * lz <= tube_radius_sq)
            in_tube += 1 if tube else 0
            # A point outside the pads (the tube) is pushed FAR away rather than selected
            # out, which keeps the loop in vector registers; a point inside adds 0.0.
            off_pads = (1.0 - np.float64(pad)) * FAR
            off_tube = (1.0 - np.float64(tube)) * FAR
            y_min = minimum(y_min, ly + off_pads)
            y_max = maximum(y_max, ly - off_pads)
            first_y = minimum(first_y, ly + off_tube)
            last_y = maximum(last_y, ly - off_tube)
        if in_tube > 0:
            y_contact[c, 0], y_contact[c, 1] = first_y, last_y
        extent = y_max - y_min
        if not (in_tube >= 2 and extent >= min_width and extent + width_margin <= max_width):
            ok[c], width[c], shift[c] = False, max_width, 0.0
            continue
        w = min(max(extent + width_margin, min_width), max_width)
        s = (y_min + y_max) / 2
        half_w = w / 2
        # Pass 2: a target point collides only under a finger (|y| beyond half the
        # opening), any other point inside the finger span (under the fingers or between
        # them) collides, and any point in the palm box does. The other points are not
        # looked at once a target point hits.
        hits = _hits(target, ox, oy, oz, xx, xy, xz, yx, yy, yz, zx, zy, zz, s, half_w, boxes)
        if hits == 0:
            hits = _hits(other, ox, oy, oz, xx, xy, xz, yx, yy, yz, zx, zy, zz, s, -1.0, boxes)
        ok[c], width[c], shift[c] = hits == 0, w, s


def check_frames(
    points: np.ndarray,
    is_target: np.ndarray,
    origins: np.ndarray,
    rotations: np.ndarray,
    depths: np.ndarray,
    gripper: GripperGeometry,
    width_margin: float,
    tube_radius: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Opening, centring, collision and contacts for candidate frames (C,) against points (P,).

    ``points`` (P, 3) and ``origins`` (C, 3) fingertip centres in the table frame,
    ``rotations`` (C, 3, 3) grasp frames (columns approach x, closing y, z), ``depths``
    (C,) contact depth behind the fingertips, ``is_target`` (P,) the target's points.
    Returns (ok (C,), width (C,) the opening (max_width where the pads hold no fitting
    pair), shift (C,) along y that centres the jaws on the target, y_contact (C, 2) the
    contacts' local y before the shift, 0 where the tube holds no point)."""
    n = len(origins)
    ok, width, shift = np.zeros(n, dtype=bool), np.empty(n), np.empty(n)
    y_contact = np.zeros((n, 2))
    limits = np.array(
        [
            gripper.finger_length,
            gripper.finger_breadth / 2,
            gripper.pad_length,
            gripper.min_width,
            gripper.max_width,
            width_margin,
            gripper.finger_thickness,
            gripper.palm_depth,
            gripper.palm_span / 2,
            gripper.palm_breadth / 2,
            tube_radius**2,
            APPROACH_DISTANCE,
        ]
    )
    # Coordinates as rows (3, P), target and other points apart: contiguous loops the
    # compiler can vectorise, with no per-point branch on the label.
    points = np.asarray(points, dtype=np.float64)
    target = np.ascontiguousarray(points[is_target].T)
    other = np.ascontiguousarray(points[~is_target].T)
    origins = np.ascontiguousarray(origins, dtype=np.float64)
    rotations = np.ascontiguousarray(rotations, dtype=np.float64)
    depths = np.ascontiguousarray(depths, dtype=np.float64)

    def run(lo: int, hi: int) -> None:  # frames lo..hi-1, into their rows of the outputs
        rows = slice(lo, hi)
        _check_frames(
            target,
            other,
            origins[rows],
            rotations[rows],
            depths[rows],
            limits,
            ok[rows],
            width[rows],
            shift[rows],
            y_contact[rows],
        )

    threads, pool = _SPLIT.pool()
    if pool is None or n < MIN_FRAMES_TO_SPLIT:
        run(0, n)
        return ok, width, shift, y_contact
    bounds = [int(b) for b in np.linspace(0, n, threads + 1)]
    shares: list[tuple[Future[None] | None, int, int]] = []
    for lo, hi in zip(bounds[1:-1], bounds[2:]):
        try:
            shares.append((pool.submit(run, lo, hi), lo, hi))
        except RuntimeError:  # the pool was replaced (set_jaw_check_threads) since this call took it
            shares.append((None, lo, hi))
    run(0, bounds[1])
    for future, lo, hi in shares:
        if future is None or future.cancel():  # not started (the pool is busy elsewhere): run it here
            run(lo, hi)
        else:
            future.result()
    return ok, width, shift, y_contact
