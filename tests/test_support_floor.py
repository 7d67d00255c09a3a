"""Grasps on an object that rests on another (``sampling.support_floor``): the fingertips
stop above the support's top as they stop above the table. Before, they went as deep as
on the table: into the support, where the collision check dropped them (in the simulated
stacks a 2.5 cm box and a pyramid on a base had no grasp left) or, on the observed points'
gaps, let them through just below its top. What lies on the table plans as before."""

from __future__ import annotations

import numpy as np

from service.core.params import PlanOptions
from service.core.transform import Transform
from service.pipeline.objects import ObjectCloud
from service.pipeline.run import plan
from service.pipeline.sampling import SUPPORT_MIN_HEIGHT, TABLE_CLEARANCE, support_floor
from service.scenes import synthetic

LOWER_HEIGHT = 0.06


def _plan_short_box_on_a_box(height: float):
    scene = synthetic.box_on_box(lower=(0.12, 0.1, LOWER_HEIGHT), upper=(0.04, 0.045, height))
    view = synthetic.render_point_cloud(scene)
    options = PlanOptions(camera_pose=Transform.from_matrix(view.T_world_camera))
    return view, plan(view.points_world, options)


def test_a_short_box_on_a_box_gets_grasps_clear_of_the_box_under_it() -> None:
    view, result = _plan_short_box_on_a_box(0.025)
    assert len(result.objects) == 2
    upper = max(result.objects, key=lambda o: o.centroid[2])
    on_upper = result.grasps.object_ids == upper.id
    assert on_upper.any(), [o.declined for o in result.objects]
    # fingertips (the grasp origin, table frame z = height above the table here) stay above the lower box
    tips_z = result.grasps.positions[on_upper][:, 2]
    assert (tips_z > LOWER_HEIGHT + TABLE_CLEARANCE - 1e-3).all(), tips_z.min()


def test_the_floor_is_the_supports_top_and_the_table_elsewhere() -> None:
    base = np.column_stack([np.random.default_rng(0).uniform(-0.06, 0.06, (400, 2)), np.full(400, 0.06)])
    top = np.column_stack([np.random.default_rng(1).uniform(-0.02, 0.02, (100, 2)), np.full(100, 0.063)])
    normals = np.tile([0.0, 0.0, 1.0], (100, 1))
    obstacles, labels = np.vstack([base, top]), np.r_[np.zeros(400, int), np.ones(100, int)]
    assert support_floor(ObjectCloud(1, top, normals), obstacles, labels) == 0.06
    on_table = top.copy()
    on_table[:, 2] = SUPPORT_MIN_HEIGHT - 0.001
    beside = np.column_stack([np.random.default_rng(2).uniform(0.1, 0.2, (100, 2)), np.full(100, 0.009)])
    assert support_floor(ObjectCloud(1, on_table, normals), np.vstack([beside, on_table]), labels) == 0.0
