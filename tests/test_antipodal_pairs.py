"""The sampler's antipodal partners (``sampling.antipodal_pairs``, compiled) against the
whole-array numpy form it replaced, on the objects of real plans."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from service.core.arrays import row_dots
from service.core.gripper import BAXTER_ELECTRIC, GripperGeometry
from service.core.params import FRICTION_GRID, Limits, PlanOptions, SampleParams
from service.core.transform import Transform
from service.pipeline.run import segment_scene, validate_points
from service.pipeline.sampling import antipodal_pairs, draw_seeds
from service.scenes import synthetic


def numpy_pairs(
    points: np.ndarray,
    normals: np.ndarray,
    seeds: np.ndarray,
    gripper: GripperGeometry,
    params: SampleParams,
    mu_max: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The whole-array form: (S, M) arrays of distances and cosines, then argmax."""
    cos_cone = np.cos(np.arctan(mu_max))
    seed_points, seed_normals = points[seeds], normals[seeds]
    squared = (
        row_dots(points, points)[None, :] + row_dots(seed_points, seed_points)[:, None] - 2 * seed_points @ points.T
    )
    distance = np.sqrt(np.maximum(squared, 0.0))
    along_seed = (points @ seed_normals.T).T - row_dots(seed_points, seed_normals)[:, None]
    along_partner = row_dots(points, normals)[None, :] - seed_points @ normals.T
    with np.errstate(invalid="ignore", divide="ignore"):
        cos_1 = -along_seed / distance
        cos_2 = along_partner / distance
        rise = np.abs(points[:, 2][None, :] - seed_points[:, 2][:, None]) / distance
    ok = (distance >= gripper.min_width) & (distance <= gripper.max_width - params.width_margin)
    ok &= (cos_1 >= cos_cone) & (cos_2 >= cos_cone)
    partner = np.argmax(np.where(ok, np.minimum(cos_1, cos_2), -np.inf), axis=1)
    level = np.argmax(np.where(ok, -rise, -np.inf), axis=1) if params.level_orientations > 0 else partner
    return partner, level, ok.any(axis=1)


@pytest.fixture(scope="module")
def objects() -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(points, normals, seeds) of every segmented object of three rendered scenes."""
    cases = []
    scenes = [synthetic.standard_scene(seed=0), synthetic.two_boxes_touching(), synthetic.cylinder_leaning_on_box()]
    for scene in scenes:
        rendered = synthetic.render_point_cloud(scene, noise_std=0.001, rng=np.random.default_rng(0))
        options = PlanOptions(camera_pose=Transform.from_matrix(rendered.T_world_camera))
        segmented = segment_scene(validate_points(rendered.points_world, Limits()), options)
        rng = np.random.default_rng(1)
        cases += [(obj.points, obj.normals, draw_seeds(obj, options.sample, rng)) for obj in segmented.objects]
    return cases


@pytest.mark.parametrize("level_orientations", [0, 3])
@pytest.mark.parametrize("mu_max", [0.6, max(FRICTION_GRID)])  # a narrower cone, and the sampler's
def test_compiled_partners_are_the_numpy_ones(objects, level_orientations: int, mu_max: float) -> None:
    params = dataclasses.replace(SampleParams(), level_orientations=level_orientations)
    paired, level_differs = 0, False
    for points, normals, seeds in objects:
        got = antipodal_pairs(points, normals, seeds, BAXTER_ELECTRIC, params, mu_max)
        want = numpy_pairs(points, normals, seeds, BAXTER_ELECTRIC, params, mu_max)
        for a, b in zip(got, want, strict=True):
            np.testing.assert_array_equal(a, b)
        paired += int(got[2].sum())
        level_differs |= bool((got[1] != got[0]).any())
    assert paired > 50  # the comparison covered real pairs, not only seeds without one
    assert level_differs == (level_orientations > 0)  # the most level partner is searched for only when asked


def test_a_seed_with_no_partner_in_reach_has_none() -> None:
    # Two points 20 cm apart, facing each other: farther than the opening.
    points = np.array([[0.0, 0.0, 0.05], [0.2, 0.0, 0.05]])
    normals = np.array([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    partner, _, has_pair = antipodal_pairs(points, normals, np.array([0, 1]), BAXTER_ELECTRIC, SampleParams(), 1.0)
    assert not has_pair.any() and (partner == 0).all()
