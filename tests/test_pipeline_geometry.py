"""Known-answer geometry through the whole pipeline (no server): plan() on
synthetic single-view and complete clouds, checked against the meshes."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from service.core.errors import InvalidArgument
from service.core.gripper import BAXTER_ELECTRIC
from service.core.params import Limits, PlanOptions, SampleParams, ScoreParams
from service.core.transform import Transform
from service.pipeline.completion import complete_scene
from service.pipeline.run import plan, segment_scene, validate_points
from service.pipeline.sampling import candidate_frames
from service.scenes import synthetic


def _with_camera(rendered: synthetic.RenderedCloud, **kwargs) -> PlanOptions:
    return PlanOptions(camera_pose=Transform.from_matrix(rendered.T_world_camera), **kwargs)


def _gripper_corners(grasps) -> np.ndarray:
    """(N, 24, 3) corners of the finger and palm boxes of each grasp, cloud frame."""
    signs = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    out = []
    for grasp in grasps:
        boxes = BAXTER_ELECTRIC.collision_boxes(grasp.width)
        local = np.concatenate([np.where(signs == 0, box[0], box[1]) for box in boxes])
        out.append(local @ grasp.rotation.T + grasp.position)
    return np.asarray(out)


def _assert_valid_frames(result) -> None:
    grasps = result.grasps
    rotations = grasps.rotation_matrices
    assert np.allclose(np.einsum("nji,njk->nik", rotations, rotations), np.eye(3), atol=1e-6)
    assert np.allclose(np.linalg.det(rotations), 1.0, atol=1e-6)
    # the quaternion (x, y, z, w) and the matrix describe the same rotation
    back = Transform.from_quat_xyzw(grasps.quats_xyzw[0], np.zeros(3)).rotation.as_matrix()
    assert np.allclose(back, rotations[0], atol=1e-6)
    assert ((grasps.scores >= 0) & (grasps.scores <= 1)).all()
    assert set(grasps.quality_classes.tolist()) <= {1, 2, 3, 4, 5}
    assert ((grasps.widths >= BAXTER_ELECTRIC.min_width) & (grasps.widths <= BAXTER_ELECTRIC.max_width)).all()
    assert (np.diff(grasps.scores) <= 1e-12).all(), "grasps must come ranked best first"


@pytest.mark.parametrize("yaw", [0.0, 0.6])
def test_box_is_grasped_across_its_short_side(yaw: float) -> None:
    size = (0.04, 0.1, 0.06)
    scene = synthetic.single_box(size=size, yaw=yaw)
    rendered = synthetic.render_point_cloud(scene)
    result = plan(rendered.points_world, _with_camera(rendered))
    assert len(result.objects) == 1
    assert len(result.grasps) >= 3
    _assert_valid_frames(result)
    box_axes = scene.objects[0].T_world_object[:3, :3]
    short_axis = box_axes[:, 0]
    for grasp in result.grasps:
        # closing along the 4 cm side, and the opening just wider than 4 cm
        assert abs(grasp.closing @ short_axis) > np.cos(np.radians(15))
        assert size[0] < grasp.width <= BAXTER_ELECTRIC.max_width
        assert grasp.mu_min <= 0.3


def test_sphere_is_grasped_through_its_centre() -> None:
    radius = 0.025
    scene = synthetic.single_sphere(radius=radius)
    centre = np.asarray(scene.objects[0].mesh.get_center())
    complete = synthetic.sample_surface(scene, spacing=0.003)[0]
    complete = complete[complete[:, 2] > scene.table_height - 1e-3]  # no sensor sees under the table top
    for points, options in [
        (complete, PlanOptions()),
        (lambda r: (r.points_world, _with_camera(r)))(synthetic.render_point_cloud(scene)),
    ]:
        result = plan(points, options)
        assert len(result.grasps) >= 1
        best = result.grasps[0]
        contacts = result.grasps.contacts[0]
        # distance from the sphere's centre to the line the jaws push along
        offset = centre - contacts[0]
        distance = np.linalg.norm(np.cross(offset, best.closing))
        assert distance < 0.4 * radius, f"closing line passes {distance * 1e3:.1f} mm from the centre"
        assert best.width > 2 * radius * 0.9


def test_no_grasp_collides_with_the_table_or_the_scene() -> None:
    scene = synthetic.standard_scene(seed=0)
    rendered = synthetic.render_point_cloud(scene)
    result = plan(rendered.points_world, _with_camera(rendered))
    assert len(result.grasps) > 0
    corners = _gripper_corners(result.grasps)
    table = scene.table_height
    assert corners[..., 2].min() > table, "a finger or the palm goes below the table top"
    # and no observed point lies inside a finger box
    points = rendered.points_world.astype(np.float64)
    for grasp in result.grasps:
        local = (points - grasp.position) @ grasp.rotation
        for box in BAXTER_ELECTRIC.collision_boxes(grasp.width)[:2]:
            inside = ((local >= box[0] + 1e-3) & (local <= box[1] - 1e-3)).all(axis=1)
            assert inside.sum() == 0


def test_standard_scene_in_base_and_camera_frames() -> None:
    scene = synthetic.standard_scene(seed=0)
    rendered = synthetic.render_point_cloud(scene)
    in_base = plan(rendered.points_world)  # no options at all
    in_camera = plan(rendered.points_camera, PlanOptions(frame="camera"))
    for result in (in_base, in_camera):
        assert len(result.objects) == len(scene.objects)
        assert len(set(result.grasps.object_ids.tolist())) >= 4
        _assert_valid_frames(result)
    # the plane normal points up in each frame: at the camera in the camera frame
    assert in_base.support_plane[2] > 0.99
    assert in_camera.support_plane[3] > 0  # origin (the camera) on the positive side
    # the same grasps, seen from the two frames: map camera-frame positions to the world
    T_world_camera = Transform.from_matrix(rendered.T_world_camera)
    world_from_camera = T_world_camera.apply(in_camera.grasps.positions)
    nearest = np.linalg.norm(world_from_camera[:, None] - in_base.grasps.positions[None], axis=2).min(axis=1)
    assert np.median(nearest) < 0.02
    # approaches come from above the table in both
    up_world = np.array([0.0, 0.0, 1.0])
    assert (in_base.grasps.approaches @ up_world <= 0.05).all()  # within the plane fit's tilt
    assert (T_world_camera.apply_vectors(in_camera.grasps.approaches) @ up_world <= 0.05).all()


def test_same_seed_same_plan_and_seed_changes_sampling() -> None:
    # with sensor noise, so RANSAC has real choices to make
    rendered = synthetic.render_point_cloud(
        synthetic.standard_scene(seed=1), noise_std=0.001, rng=np.random.default_rng(3)
    )
    first = plan(rendered.points_world, PlanOptions(seed=7))
    again = plan(rendered.points_world, PlanOptions(seed=7))
    other = plan(rendered.points_world, PlanOptions(seed=8))
    assert np.array_equal(first.grasps.array, again.grasps.array)
    assert not np.array_equal(first.grasps.array, other.grasps.array)


def test_per_object_and_total_limits() -> None:
    rendered = synthetic.render_point_cloud(synthetic.standard_scene(seed=0))

    result = plan(rendered.points_world, PlanOptions(score=ScoreParams(grasps_per_object=2, max_grasps=7)))
    assert len(result.grasps) == 7
    assert np.bincount(result.grasps.object_ids).max() <= 2


def test_completion_is_what_makes_single_view_boxes_graspable() -> None:
    rendered = synthetic.render_point_cloud(synthetic.single_box(yaw=0.6))
    without = plan(rendered.points_world, _with_camera(rendered, sample=SampleParams(complete_hidden_sides=False)))
    with_walls = plan(rendered.points_world, _with_camera(rendered))
    assert len(with_walls.grasps) > len(without.grasps)


def _lying_cylinder(radius: float, length: float) -> synthetic.SyntheticScene:
    T_table_object = np.eye(4)
    T_table_object[:3, :3] = Rotation.from_euler("y", 90, degrees=True).as_matrix()
    T_table_object[:3, 3] = [-length / 2, 0.0, radius]
    return synthetic._scene(
        "lying_cylinder",
        [("marker", "cylinder", {"radius": radius, "height": length}, T_table_object)],
        0.0,
        synthetic.DEFAULT_CENTER_XY,
    )


@pytest.mark.parametrize(
    "scene",
    [synthetic.single_box(size=(0.03, 0.1, 0.015), yaw=0.3), _lying_cylinder(0.0095, 0.12)],
    ids=["box_1.5cm_tall", "marker_lying"],
)
def test_low_objects_get_grasps_clear_of_the_table(scene) -> None:
    rendered = synthetic.render_point_cloud(scene)
    result = plan(rendered.points_world, _with_camera(rendered))
    assert len(result.grasps) >= 1
    corners = _gripper_corners(result.grasps)
    assert corners[..., 2].min() > scene.table_height
    # the pads still hold the object: contacts between the table and the object's top
    top = max(np.asarray(obj.mesh.vertices)[:, 2].max() for obj in scene.objects)
    heights = result.grasps.contacts[..., 2]
    assert (heights > 0.004).all() and (heights < top).all()


def test_a_short_box_on_a_box_is_grasped_shallower_and_only_it() -> None:
    """A 2.6 cm box on a 7 cm one (told apart by colour): at the full contact depth the
    fingertips would reach into the base, so the top has no grasp; the shallow retry
    (``sample.shallow_contact_depth``) gives it grasps at that depth, clear of the base,
    and leaves the base's own grasps as they were."""
    scene = synthetic.box_on_box(
        lower=(0.045, 0.07, 0.07), upper=(0.04, 0.045, 0.026), offset_xy=(0.0, 0.0), yaw_upper=0.2
    )
    rendered = synthetic.render_point_cloud(scene)
    rgb = np.where((rendered.labels == 1)[:, None], [30, 30, 200], [200, 30, 30]).astype(np.uint8)
    off = plan(rendered.points_world, _with_camera(rendered, sample=SampleParams(shallow_contact_depth=0.0)), rgb=rgb)
    on = plan(rendered.points_world, _with_camera(rendered), rgb=rgb)
    assert len(off.objects) == len(on.objects) == 2
    top_off, top_on = (max(result.objects, key=lambda o: o.top_height) for result in (off, on))
    assert top_off.decline_code == "NO_CANDIDATE"
    shallow = on.grasps[on.grasps.object_ids == top_on.id]
    assert len(shallow) >= 1 and top_on.decline_code == "NOT_DECLINED"
    np.testing.assert_allclose(shallow.depths, SampleParams().shallow_contact_depth)
    assert (shallow.positions[:, 2] > 0.07).all()  # the fingertips stop above the base's top face
    base_off, base_on = (
        result.grasps[result.grasps.object_ids != top.id] for result, top in ((off, top_off), (on, top_on))
    )
    np.testing.assert_array_equal(base_off.array, base_on.array)
    with pytest.raises(InvalidArgument, match="sample.shallow_contact_depth"):
        SampleParams(shallow_contact_depth=-0.01).validate()


def test_level_partners_add_grasps_from_above_on_a_rounded_object() -> None:
    """A seed on a sphere's flank pairs deepest-in-cone with a point below the far side,
    so its closing line tilts; its most level partner (``level_orientations``) adds frames
    whose approach comes from nearly straight above, the frames that hold when executed."""
    scene = synthetic.single_sphere(radius=0.024)
    rendered = synthetic.render_point_cloud(scene)
    options = _with_camera(rendered)
    segmented = segment_scene(validate_points(rendered.points_world, Limits()), options)
    objects = complete_scene(segmented.objects, segmented.scene_table, segmented.camera_table, 0.005)
    gripper, mu_max = options.gripper, max(options.score.friction_grid)

    def frames(level: int) -> np.ndarray:
        params = SampleParams(level_orientations=level)
        return candidate_frames(objects[0], gripper, params, mu_max, np.random.default_rng(3))[1]

    without, with_level = frames(0), frames(3)
    # the level frames come after the usual ones, which are the same draws
    np.testing.assert_allclose(with_level[: len(without)], without)
    added = with_level[len(without) :]
    assert len(added) > 0
    # |closing . z| and approach . -z: rotation columns are approach, closing, z
    assert np.median(np.abs(added[:, 2, 1])) < np.median(np.abs(without[:, 2, 1]))
    assert (-added[:, 2, 0] >= 0.9).mean() > (-without[:, 2, 0] >= 0.9).mean()
    with pytest.raises(InvalidArgument, match="sample.level_orientations"):
        SampleParams(orientations=4, level_orientations=5).validate()


def test_the_pieces_of_a_split_object_are_one_body_for_the_success_scorer() -> None:
    """A peanut with a deep waist (lobes 4.6 cm apart) comes out of the plan's
    segmentation as two objects and one rigid body, whose weight the success scorer's
    features read; the analytic scorer reads no body, so none is worked out."""
    rendered = synthetic.render_point_cloud(synthetic.peanut(separation=0.046))
    points = validate_points(rendered.points_world, Limits())
    success = segment_scene(points, _with_camera(rendered, score=ScoreParams(scorer="success")))
    assert len(success.objects) == 2
    assert success.bodies is not None and success.bodies.tolist() == [0, 0]
    analytic = segment_scene(points, _with_camera(rendered, score=ScoreParams(scorer="analytic")))
    assert len(analytic.objects) == 2 and analytic.bodies is None
