"""Known answers for the synthetic scenes, the D415 camera model and the renderer."""

from __future__ import annotations

import time

import numpy as np
import pytest

from service.scenes import synthetic
from service.scenes.synthetic import D415_640X480, TABLE_LABEL


def _world_to_camera(T_world_camera: np.ndarray, points_world: np.ndarray) -> np.ndarray:
    T_camera_world = np.linalg.inv(T_world_camera)
    return np.atleast_2d(points_world) @ T_camera_world[:3, :3].T + T_camera_world[:3, 3]


def test_d415_intrinsics_are_the_nominal_640x480_ones() -> None:
    K = D415_640X480.matrix
    assert (D415_640X480.width, D415_640X480.height) == (640, 480)
    np.testing.assert_allclose(K, np.array([[616.0, 0, 320.0], [0, 616.0, 240.0], [0, 0, 1]]))
    # A point on the optical axis projects to the principal point; one 0.1 m right at 1 m to cx + 61.6.
    np.testing.assert_allclose(
        D415_640X480.project(np.array([[0.0, 0.0, 2.0], [0.1, -0.05, 1.0]])), np.array([[320.0, 240.0], [381.6, 209.2]])
    )


def test_camera_pose_looking_at_is_opencv_optical() -> None:
    eye, target = np.array([0.2, -0.1, 0.5]), np.array([0.6, 0.0, 0.0])
    T_world_camera = synthetic.camera_pose_looking_at(eye, target)
    R = T_world_camera[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(T_world_camera[:3, 3], eye)
    np.testing.assert_allclose(R[:, 2], (target - eye) / np.linalg.norm(target - eye))  # z forward
    assert R[2, 1] < 0  # image y (down) points downwards in the world
    assert abs(R[2, 0]) < 1e-12  # image x is horizontal (no roll)
    target_camera = _world_to_camera(T_world_camera, target)
    np.testing.assert_allclose(D415_640X480.project(target_camera), [[320.0, 240.0]])


def test_default_camera_is_above_and_in_front() -> None:
    scene = synthetic.single_box()
    T_world_camera = scene.default_camera_pose()
    offset = T_world_camera[:3, 3] - scene.center
    distance = np.linalg.norm(offset)
    elevation = np.degrees(np.arcsin(offset[2] / distance))
    assert 0.6 <= distance <= 0.7
    assert 45.0 <= elevation <= 60.0
    assert offset[0] < 0  # on the robot's side of the scene


def test_box_top_face_is_at_the_box_height_in_the_render() -> None:
    size = (0.04, 0.1, 0.06)
    scene = synthetic.single_box(size=size)
    cloud = synthetic.render_point_cloud(scene)
    box = cloud.points_world[cloud.labels == 0]
    assert len(box) > 1000
    assert box[:, 2].max() == pytest.approx(size[2], abs=1e-5)
    top = box[box[:, 2] > size[2] - 1e-4]
    assert len(top) > 300
    centre = scene.center[:2]
    assert (np.abs(top[:, :2] - centre) <= np.array(size[:2]) / 2 + 1e-5).all()
    table = cloud.points_world[cloud.labels == TABLE_LABEL]
    np.testing.assert_allclose(table[:, 2], 0.0, atol=1e-5)
    assert cloud.points_world.dtype == np.float32 and cloud.points_camera.dtype == np.float32
    assert cloud.labels.dtype == np.int64


def test_rendered_point_lies_in_the_pixel_its_projection_names() -> None:
    scene = synthetic.single_box(size=(0.04, 0.1, 0.06))
    cloud = synthetic.render_point_cloud(scene)
    top_centre = scene.center + np.array([0.0, 0.0, 0.06])
    u, v = D415_640X480.project(_world_to_camera(cloud.T_world_camera, top_centre))[0]
    row, col = int(np.floor(v)), int(np.floor(u))
    index = np.flatnonzero((cloud.pixels[:, 0] == row) & (cloud.pixels[:, 1] == col))
    assert len(index) == 1
    assert cloud.labels[index[0]] == 0
    # One pixel at ~0.6 m is ~1 mm wide.
    np.testing.assert_allclose(cloud.points_world[index[0]], top_centre, atol=2e-3)
    assert cloud.depth[row, col] == pytest.approx(cloud.points_camera[index[0], 2])
    # camera and world points agree through T_world_camera
    back = cloud.points_camera.astype(np.float64) @ cloud.T_world_camera[:3, :3].T + cloud.T_world_camera[:3, 3]
    np.testing.assert_allclose(back, cloud.points_world, atol=1e-5)


def test_sphere_render_lies_on_the_sphere() -> None:
    radius = 0.025
    scene = synthetic.single_sphere(radius=radius)
    cloud = synthetic.render_point_cloud(scene)
    sphere = cloud.points_world[cloud.labels == 0].astype(np.float64)
    centre = scene.center + np.array([0.0, 0.0, radius])
    distance = np.linalg.norm(sphere - centre, axis=1)
    assert len(sphere) > 500
    # The mesh is a 24-segment tessellation: within ~1% of the radius.
    assert np.abs(distance - radius).max() < 0.01 * radius + 1e-4


def test_standard_scene_labels_cover_every_object() -> None:
    scene = synthetic.standard_scene(seed=0)
    assert len(scene.objects) == 6
    assert [obj.id for obj in scene.objects] == list(range(6))
    assert set(scene.kinds) == {"box", "cylinder", "sphere", "pyramid"}
    cloud = synthetic.render_point_cloud(scene)
    counts = np.bincount(cloud.labels[cloud.labels >= 0], minlength=6)
    assert (counts > 300).all(), counts
    assert set(np.unique(cloud.labels)) == {TABLE_LABEL, 0, 1, 2, 3, 4, 5}


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_standard_scene_objects_are_graspable_and_apart(seed: int) -> None:
    scene = synthetic.standard_scene(seed=seed)
    footprints = []
    for obj in scene.objects:
        vertices = np.asarray(obj.mesh.vertices)
        assert vertices[:, 2].min() == pytest.approx(0.0, abs=1e-9)  # standing on the table
        if obj.kind == "box":
            across = min(obj.dims["x"], obj.dims["y"])
        elif obj.kind == "pyramid":
            across = obj.dims["base"]
        else:
            across = 2 * obj.dims["radius"]
        assert 0.016 <= across <= 0.057, (obj.name, across)
        offset = vertices[:, :2] - scene.center[:2]
        assert (np.abs(offset) <= np.array([0.25, 0.2]) + 1e-9).all(), obj.name
        footprints.append(vertices[:, :2])
    # No two objects overlap: every footprint point of one is away from every other's.
    for i in range(len(footprints)):
        for j in range(i + 1, len(footprints)):
            gap = np.linalg.norm(footprints[i][:, None] - footprints[j][None], axis=2).min()
            assert gap > 0.012, (i, j, gap)


def test_contact_scenes_touch() -> None:
    two = synthetic.two_boxes_touching()
    a, b = (np.asarray(obj.mesh.vertices) for obj in two.objects)
    assert a[:, 1].min() == pytest.approx(b[:, 1].max(), abs=1e-12)  # a shared face plane
    assert a[:, 2].max() > b[:, 2].max()  # different heights

    stacked = synthetic.box_on_box()
    lower, upper = (np.asarray(obj.mesh.vertices) for obj in stacked.objects)
    assert upper[:, 2].min() == pytest.approx(lower[:, 2].max(), abs=1e-12)

    leaning = synthetic.cylinder_leaning_on_box()
    box, cylinder = leaning.objects
    box_vertices, cylinder_vertices = np.asarray(box.mesh.vertices), np.asarray(cylinder.mesh.vertices)
    assert cylinder_vertices[:, 2].min() == pytest.approx(0.0, abs=1e-9)
    assert cylinder_vertices[:, 0].max() == pytest.approx(box_vertices[:, 0].min(), abs=1e-9)
    axis = cylinder.T_world_object[:3, 2]
    assert 30.0 <= np.degrees(np.arccos(axis[2])) <= 40.0


def test_sample_surface_covers_hidden_faces() -> None:
    size = (0.04, 0.1, 0.06)
    scene = synthetic.single_box(size=size)
    points, labels = synthetic.sample_surface(scene, spacing=0.003)
    box = points[labels == 0]
    area = 2 * (size[0] * size[1] + size[0] * size[2] + size[1] * size[2])
    assert len(box) == pytest.approx(area / 0.003**2, rel=0.01)
    assert (box[:, 2] >= -1e-9).all() and (box[:, 2] <= size[2] + 1e-9).all()
    bottom = np.abs(box[:, 2]) < 1e-9  # the face on the table, never seen by a camera
    assert bottom.sum() == pytest.approx(size[0] * size[1] / 0.003**2, rel=0.2)
    assert (labels == TABLE_LABEL).sum() > 0
    assert (points[labels == TABLE_LABEL, 2] <= 1e-9).all()
    points_n, labels_n, normals = synthetic.sample_surface(scene, spacing=0.003, return_normals=True)
    np.testing.assert_array_equal(points_n, points)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0)
    top = (labels_n == 0) & (points_n[:, 2] > size[2] - 1e-9)
    np.testing.assert_allclose(normals[top], np.tile([0.0, 0.0, 1.0], (top.sum(), 1)), atol=1e-9)


def test_sample_surface_drops_faces_in_contact() -> None:
    scene = synthetic.two_boxes_touching()
    points, labels = synthetic.sample_surface(scene, spacing=0.003, include_table=False)
    kept, kept_labels = synthetic.sample_surface(scene, spacing=0.003, include_table=False, contact_distance=0.001)
    assert len(kept) < len(points)
    # No box point left on the table, and none on the face the two boxes share.
    assert (kept[:, 2] > 0.001 - 1e-9).all()
    shared_y = np.asarray(scene.objects[0].mesh.vertices)[:, 1].min()
    b_top = np.asarray(scene.objects[1].mesh.vertices)[:, 2].max()
    on_shared = (np.abs(kept[:, 1] - shared_y) < 1e-9) & (kept[:, 2] < b_top - 0.002)
    a_x, b_x = (np.asarray(obj.mesh.vertices)[:, 0] for obj in scene.objects)
    overlap = (max(a_x.min(), b_x.min()), min(a_x.max(), b_x.max()))  # where the two faces meet
    on_shared &= (kept[:, 0] > overlap[0] + 0.002) & (kept[:, 0] < overlap[1] - 0.002)
    assert not on_shared.any()
    # The part of box a's side above box b is still there.
    above = (kept_labels == 0) & (np.abs(kept[:, 1] - shared_y) < 1e-9) & (kept[:, 2] > b_top + 0.002)
    assert above.sum() > 50


def test_scenes_and_renders_are_deterministic() -> None:
    one, two = synthetic.standard_scene(seed=7), synthetic.standard_scene(seed=7)
    assert [o.dims for o in one.objects] == [o.dims for o in two.objects]
    for a, b in zip(one.objects, two.objects):
        np.testing.assert_array_equal(a.T_world_object, b.T_world_object)
    other = synthetic.standard_scene(seed=8)
    assert [o.dims for o in one.objects] != [o.dims for o in other.objects]

    T_world_camera = one.default_camera_pose()
    noisy_1 = synthetic.render_point_cloud(one, T_world_camera, noise_std=0.001, rng=np.random.default_rng(3))
    noisy_2 = synthetic.render_point_cloud(two, T_world_camera, noise_std=0.001, rng=np.random.default_rng(3))
    np.testing.assert_array_equal(noisy_1.points_world, noisy_2.points_world)
    np.testing.assert_array_equal(noisy_1.labels, noisy_2.labels)
    np.testing.assert_array_equal(synthetic.sample_surface(one, seed=1)[0], synthetic.sample_surface(two, seed=1)[0])


def test_depth_noise_has_the_requested_spread() -> None:
    scene = synthetic.single_box()
    T_world_camera = scene.default_camera_pose()
    clean = synthetic.render_depth(scene, T_world_camera)
    noisy = synthetic.render_depth(scene, T_world_camera, noise_std=0.002, rng=np.random.default_rng(0))
    assert clean.shape == (480, 640) and clean.dtype == np.float32
    hit = (clean > 0) & (noisy > 0)
    assert hit.sum() > 0.9 * (clean > 0).sum()
    assert np.std(noisy[hit] - clean[hit]) == pytest.approx(0.002, rel=0.05)


def test_render_is_fast() -> None:
    scene = synthetic.standard_scene(seed=0)
    T_world_camera = scene.default_camera_pose()
    synthetic.render_point_cloud(scene, T_world_camera)  # builds the Embree scene once
    start = time.perf_counter()
    for _ in range(5):
        synthetic.render_point_cloud(scene, T_world_camera)
    per_render = (time.perf_counter() - start) / 5
    print(f"\nrender_point_cloud 640x480: {per_render * 1e3:.1f} ms")
    assert per_render < 0.5  # generous: ~30-50 ms on 2 cores
