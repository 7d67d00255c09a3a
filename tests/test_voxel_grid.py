"""The compiled voxel grid against Open3D's: the same array to the bit, in the same order."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from service.core.params import PlanOptions
from service.pipeline import voxel_grid
from service.pipeline.filtering import crop_to_workspace, drop_non_finite, voxel_downsample, voxel_downsample_colored
from service.scenes import synthetic


def open3d_grid(points: np.ndarray, voxel_size: float, colors: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    if colors is not None:
        pcd.colors = o3d.utility.Vector3dVector(colors)
    down = pcd.voxel_down_sample(voxel_size)
    return np.asarray(down.points), np.asarray(down.colors)


def test_the_replay_holds_on_this_platform() -> None:
    # Linux with libstdc++ (the service's images and CI): the compiled grid is what runs
    schedule = voxel_grid.rehash_schedule()
    assert schedule is not None
    assert list(schedule[1][:6]) == [13, 29, 59, 127, 257, 541]  # libstdc++'s prime bucket counts
    assert voxel_grid.open3d_order_holds()


def test_the_standard_view_downsamples_as_open3d_does() -> None:
    scene = synthetic.standard_scene(seed=0)
    rendered = synthetic.render_point_cloud(scene)
    points = crop_to_workspace(drop_non_finite(rendered.points_world.astype(np.float64)), PlanOptions().filter)
    reference, _ = open3d_grid(points, 0.005)
    compiled = voxel_grid.voxel_means(points, 0.005)
    assert compiled is not None and len(reference) > 10_000  # thousands of voxels: many rehashes
    np.testing.assert_array_equal(compiled[0], reference)
    np.testing.assert_array_equal(voxel_downsample(points, 0.005), reference)


@pytest.mark.parametrize("seed", range(8))
def test_random_clouds_downsample_as_open3d_does(seed: int) -> None:
    # sizes from one point to many voxels, coordinates of either sign far from the
    # origin, the points in scan order or shuffled, with and without colours
    rng = np.random.default_rng(seed)
    n = int(rng.choice([1, 2, 37, 5000, 120_000]))
    voxel_size = float(rng.choice([0.002, 0.005, 0.02]))
    points = rng.normal(size=(n, 3)) * rng.uniform(0.005, 0.5, 3) + rng.uniform(-50, 50, 3)
    if seed % 2:
        points = points[np.lexsort(points.T[::-1])]  # a scan: neighbours in a row
    colors = rng.uniform(0.0, 1.0, (n, 3))
    reference, reference_colors = open3d_grid(points, voxel_size, colors)
    down, down_colors = voxel_downsample_colored(points, colors, voxel_size)
    np.testing.assert_array_equal(down, reference)
    np.testing.assert_array_equal(down_colors, reference_colors)
    np.testing.assert_array_equal(voxel_downsample(points, voxel_size), reference)


def test_a_grid_too_wide_for_the_packed_key_goes_to_open3d() -> None:
    # 2^21 voxels along x at 5 mm is 10.5 km: the compiled table cannot key it, Open3D can
    points = np.array([[0.0, 0.0, 0.0], [0.001, 0.0, 0.0], [11_000.0, 0.0, 0.0]])
    assert voxel_grid.voxel_means(points, 0.005) is None
    reference, _ = open3d_grid(points, 0.005)
    np.testing.assert_array_equal(voxel_downsample(points, 0.005), reference)


def test_the_compiled_bounds_are_numpys() -> None:
    rng = np.random.default_rng(3)
    for n in (1, 2, 7, 1000):
        points = rng.normal(size=(n, 3)) * rng.uniform(0.01, 10, 3) + rng.uniform(-5, 5, 3)
        low, high = voxel_grid._column_bounds(points.reshape(-1))
        np.testing.assert_array_equal(low, points.min(axis=0))
        np.testing.assert_array_equal(high, points.max(axis=0))
