"""The compiled jaw check (``service.pipeline.jaw_check``) against the whole-array numpy
version it replaced, on the frames the sampler really makes on the synthetic scenes."""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from service.core.gripper import BAXTER_ELECTRIC, GripperGeometry
from service.core.params import Limits, PlanOptions
from service.core.transform import Transform
from service.pipeline import jaw_check
from service.pipeline.jaw_check import (
    APPROACH_DISTANCE,
    MIN_FRAMES_TO_SPLIT,
    check_frames,
    jaw_check_threads,
    set_jaw_check_threads,
)
from service.pipeline.run import segment_scene, validate_points
from service.pipeline.sampling import CONTACT_TUBE_RADIUS, candidate_frames, scene_obstacles
from service.scenes import synthetic

MARGIN = PlanOptions().sample.width_margin


def numpy_check(
    points: np.ndarray,
    is_target: np.ndarray,
    origin: np.ndarray,
    rotation: np.ndarray,
    depth: np.ndarray,
    gripper: GripperGeometry,
    dtype: type,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The sampler's check as it was: three (C, P) GEMMs and elementwise tests over them
    (in float32 there, for speed). Returns (ok, width, shift, y_contact)."""
    order = np.argsort(~is_target, kind="stable")
    pts: np.ndarray = points[order].astype(dtype)
    n_t = int(is_target.sum())
    R: np.ndarray = rotation.astype(dtype)
    o: np.ndarray = origin.astype(dtype)
    lx = R[:, :, 0] @ pts.T - (o * R[:, :, 0]).sum(1, keepdims=True)
    ly = R[:, :, 1] @ pts.T - (o * R[:, :, 1]).sum(1, keepdims=True)
    lz = np.abs(R[:, :, 2] @ pts.T - (o * R[:, :, 2]).sum(1, keepdims=True))
    span = (lz <= gripper.finger_breadth / 2) & (lx >= -gripper.finger_length) & (lx <= 0)
    tx, ty, tz, tspan = lx[:, :n_t], ly[:, :n_t], lz[:, :n_t], span[:, :n_t]
    pads = tspan & (tx >= -gripper.pad_length) & (np.abs(ty) <= gripper.max_width / 2)
    y_min = np.where(pads, ty, np.inf).min(axis=1)
    y_max = np.where(pads, ty, -np.inf).max(axis=1)
    extent = y_max - y_min
    ok = np.isfinite(extent) & (extent >= gripper.min_width) & (extent + MARGIN <= gripper.max_width)
    width = np.where(ok, np.clip(extent + MARGIN, gripper.min_width, gripper.max_width), gripper.max_width)
    with np.errstate(invalid="ignore"):
        shift = np.where(ok, (y_min + y_max) / 2, 0.0)
    along = tx + depth.astype(dtype)[:, None]
    tube = pads & (along * along + tz * tz <= CONTACT_TUBE_RADIUS**2)
    first = np.where(tube, ty, np.inf).argmin(axis=1)
    last = np.where(tube, ty, -np.inf).argmax(axis=1)
    ok &= tube.sum(axis=1) >= 2
    rows = np.arange(len(origin))
    y_contact = np.stack([ty[rows, first], ty[rows, last]], axis=1).astype(np.float64)
    half_w: np.ndarray = (width / 2).astype(dtype)[:, None]
    ly = np.abs(ly - shift.astype(dtype)[:, None])
    outer = half_w + gripper.finger_thickness
    hit_t = tspan & (ly[:, :n_t] > half_w) & (ly[:, :n_t] <= outer)
    hit_o = span[:, n_t:] & (ly[:, n_t:] <= outer)
    palm = (lx < -gripper.finger_length) & (lx >= -gripper.finger_length - gripper.palm_depth)
    palm &= (ly <= gripper.palm_span / 2) & (lz <= gripper.palm_breadth / 2)
    ok &= ~(hit_t.any(axis=1) | hit_o.any(axis=1) | palm.any(axis=1))
    return ok, width, shift, y_contact


def sampler_frames(scene: synthetic.SyntheticScene) -> list[tuple[np.ndarray, ...]]:
    """(points, is_target, origins, rotations, depths) per object: the frames the sampler
    makes on a rendered view of ``scene`` and the obstacle points they are checked against."""
    rendered = synthetic.render_point_cloud(scene, noise_std=0.001, rng=np.random.default_rng(0))
    options = PlanOptions(camera_pose=Transform.from_matrix(rendered.T_world_camera))
    segmented = segment_scene(validate_points(rendered.points_world, Limits()), options)
    obstacles, labels = scene_obstacles(segmented.object_points, segmented.labels, segmented.objects, segmented.objects)
    rng = np.random.default_rng(1)
    cases: list[tuple[np.ndarray, ...]] = []
    for obj in segmented.objects:
        origins, rotations, depths = candidate_frames(obj, BAXTER_ELECTRIC, options.sample, 1.0, rng)
        cases.append((obstacles, labels == obj.id, origins, rotations, depths))
    return cases


@pytest.fixture(scope="module")
def frames() -> list[tuple[np.ndarray, ...]]:
    scenes = [synthetic.standard_scene(seed=0), synthetic.two_boxes_touching(), synthetic.cylinder_leaning_on_box()]
    return [case for scene in scenes for case in sampler_frames(scene)]


def test_compiled_check_is_the_numpy_check_in_float64(frames) -> None:
    n_ok = n_frames = 0
    for points, is_target, origins, rotations, depths in frames:
        ok, width, shift, y_contact = check_frames(
            points, is_target, origins, rotations, depths, BAXTER_ELECTRIC, MARGIN, CONTACT_TUBE_RADIUS
        )
        ref_ok, ref_width, ref_shift, ref_y = numpy_check(
            points, is_target, origins, rotations, depths, BAXTER_ELECTRIC, np.float64
        )
        np.testing.assert_array_equal(ok, ref_ok)
        # (where a frame fails, the numpy version kept the opening its pads gave)
        np.testing.assert_allclose(width[ok], ref_width[ok], rtol=0, atol=1e-12)
        np.testing.assert_allclose(shift[ok], ref_shift[ok], rtol=0, atol=1e-12)
        np.testing.assert_allclose(y_contact[ok], ref_y[ok], rtol=0, atol=1e-12)
        n_ok, n_frames = n_ok + int(ok.sum()), n_frames + len(ok)
    assert n_frames > 500 and 0.1 * n_frames < n_ok < n_frames  # a real mix of kept and rejected frames


def test_float32_rounding_moves_few_frames(frames) -> None:
    """The numpy version ran in float32: the compiled one agrees with it but for frames whose
    test sits within float32 rounding of a limit."""
    agree = total = 0
    for points, is_target, origins, rotations, depths in frames:
        ok, width, *_ = check_frames(
            points, is_target, origins, rotations, depths, BAXTER_ELECTRIC, MARGIN, CONTACT_TUBE_RADIUS
        )
        ref_ok, ref_width, *_ = numpy_check(points, is_target, origins, rotations, depths, BAXTER_ELECTRIC, np.float32)
        agree, total = agree + int((ok == ref_ok).sum()), total + len(ok)
        both = ok & ref_ok
        np.testing.assert_allclose(width[both], ref_width[both], rtol=0, atol=1e-5)
    assert agree >= 0.995 * total


def test_a_point_in_the_palm_or_under_a_finger_rejects_the_frame() -> None:
    gripper = BAXTER_ELECTRIC
    # A 3 cm wide target between the pads of a top-down frame at the origin (approach -z,
    # closing y): points on both faces along the closing line, 2 cm behind the fingertips.
    rotation = np.array([[[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]])  # columns x, y, z
    target = np.array([[0.0, y, 0.02] for y in (-0.015, -0.0149, 0.0149, 0.015)])
    origin, depth = np.zeros((1, 3)), np.array([0.02])

    def check(extra: np.ndarray, extra_is_target: bool) -> tuple[bool, float]:
        points = np.vstack([target, extra])
        is_target = np.r_[np.ones(len(target), bool), np.full(len(extra), extra_is_target)]
        ok, width, _, _ = check_frames(points, is_target, origin, rotation, depth, gripper, MARGIN, CONTACT_TUBE_RADIUS)
        return bool(ok[0]), float(width[0])

    far = np.array([[0.5, 0.5, 0.5]])
    assert check(far, False) == (True, pytest.approx(0.03 + MARGIN))
    under_finger = np.array([[0.0, 0.015 + MARGIN / 2 + gripper.finger_thickness / 2, 0.05]])
    assert not check(under_finger, False)[0]
    assert not check(under_finger, True)[0]  # the target itself under a finger: it would not fit
    between = np.array([[0.0, 0.0, 0.05]])
    assert not check(between, False)[0]  # another object between the jaws
    assert check(between, True)[0]  # the target's own point between the jaws is what it grasps
    in_palm = np.array([[0.0, 0.03, gripper.finger_length + gripper.palm_depth / 2]])
    assert not check(in_palm, True)[0]
    # The hand comes in fully open from APPROACH_DISTANCE back: what lies on that way, or
    # beside the jaws within the full opening, blocks it; what lies beyond does not.
    behind_palm = np.array([[0.0, 0.0, gripper.finger_length + gripper.palm_depth + 0.01]])
    assert not check(behind_palm, False)[0]
    beyond = np.array([[0.0, 0.0, gripper.finger_length + gripper.palm_depth + APPROACH_DISTANCE + 0.01]])
    assert check(beyond, False)[0]
    beside = np.array([[0.0, gripper.max_width / 2 - 0.002, 0.01]])
    assert not check(beside, False)[0]


def check(case: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
    points, is_target, origins, rotations, depths = case
    return check_frames(points, is_target, origins, rotations, depths, BAXTER_ELECTRIC, MARGIN, CONTACT_TUBE_RADIUS)


@pytest.fixture
def jaw_threads() -> Iterator[Callable[[int], None]]:
    """``set_jaw_check_threads`` for one test, back to one thread after it."""
    yield set_jaw_check_threads
    set_jaw_check_threads(1)


@pytest.mark.parametrize("threads", [2, 3])
def test_frames_split_over_threads_give_the_same_results(frames, jaw_threads, threads: int) -> None:
    alone = [check(case) for case in frames]
    jaw_threads(threads)
    assert jaw_check_threads() == threads
    split = [check(case) for case in frames]
    assert sum(len(case[2]) >= MIN_FRAMES_TO_SPLIT for case in frames) >= 3  # some calls did split
    for a, b in zip(alone, split, strict=True):
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)


def test_a_share_the_busy_pool_has_not_started_runs_on_the_callers_thread(frames, jaw_threads) -> None:
    jaw_threads(2)
    case = max(frames, key=lambda c: len(c[2]))
    want = check(case)
    _, pool = jaw_check._SPLIT.pool()
    assert pool is not None
    release = threading.Event()
    # Every thread of the pool busy with other plans' shares (an earlier test may have grown
    # it past one thread): the call's own share can only run if the call takes it back.
    blockers = [pool.submit(release.wait, 60.0) for _ in range(pool._max_workers)]
    try:
        got = check(case)
        assert not any(blocker.done() for blocker in blockers)  # the call did not wait for the pool
    finally:
        release.set()
    for x, y in zip(want, got, strict=True):
        np.testing.assert_array_equal(x, y)


def test_jaw_check_threads_must_be_positive(jaw_threads) -> None:
    with pytest.raises(ValueError, match="at least 1"):
        jaw_threads(0)
