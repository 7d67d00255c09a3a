"""A RealSense D415 in PyBullet: pinhole intrinsics -> OpenGL matrices, depth -> cloud.

Intrinsics default to ``service.scenes.synthetic.D415_640X480`` (640x480, fx = fy = 616 px,
principal point at the centre). The camera frame is the OpenCV optical frame (z
forward, x right, y down), as in ``service.scenes.synthetic``; ``T_world_camera`` is its
pose in the world (= robot base) frame. Pixel (row j, column i) looks through
its centre, ((i + 0.5 - cx) / fx, (j + 0.5 - cy) / fy, 1), the same convention
as the synthetic renderer. Depth noise: zero-mean gaussian of ``noise_std`` m on
each valid pixel's depth (moving the point along its ray), from a seeded RNG.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pybullet

from service.scenes.synthetic import D415_640X480, Intrinsics

NEAR, FAR = 0.1, 3.0  # m, clipping planes (the D415's minimum range is about 0.16 m at 640x480)

# OpenGL camera (x right, y up, z backwards) in the OpenCV optical frame.
T_CV_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def projection_matrix(intrinsics: Intrinsics, near: float = NEAR, far: float = FAR) -> list[float]:
    """OpenGL projection of a pinhole camera, column-major as PyBullet takes it."""
    w, h = intrinsics.width, intrinsics.height
    P = np.array(
        [
            [2 * intrinsics.fx / w, 0.0, 1 - 2 * intrinsics.cx / w, 0.0],
            [0.0, 2 * intrinsics.fy / h, 2 * intrinsics.cy / h - 1, 0.0],
            [0.0, 0.0, -(far + near) / (far - near), -2 * far * near / (far - near)],
            [0.0, 0.0, -1.0, 0.0],
        ]
    )
    return P.T.reshape(-1).tolist()


def view_matrix(T_world_camera: np.ndarray) -> list[float]:
    """OpenGL view matrix (world -> GL camera), column-major."""
    T_gl_world = np.linalg.inv(np.asarray(T_world_camera, dtype=np.float64) @ T_CV_GL)
    return T_gl_world.T.reshape(-1).tolist()


@dataclass
class Frame:
    """One capture: ``rgb`` (H, W, 3) uint8, ``depth`` (H, W) float32 m (0 = no return),
    ``segmentation`` (H, W) int body id (-1 = background), ``T_world_camera`` 4x4."""

    rgb: np.ndarray
    depth: np.ndarray
    segmentation: np.ndarray
    T_world_camera: np.ndarray
    intrinsics: Intrinsics

    def _valid(self, exclude_bodies: tuple[int, ...]) -> np.ndarray:
        valid = self.depth > 0
        if exclude_bodies:
            valid &= ~np.isin(self.segmentation, np.asarray(exclude_bodies))
        return valid

    def point_colors(self, exclude_bodies: tuple[int, ...] = ()) -> np.ndarray:
        """(N, 3) uint8 colours of ``point_cloud``'s points, in its order."""
        return self.rgb[self._valid(exclude_bodies)]

    def point_cloud(self, exclude_bodies: tuple[int, ...] = ()) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) float32 points in the world frame and their (N,) body ids, for pixels with
        depth, leaving out ``exclude_bodies`` (the robot's own links: a self-filter)."""
        rows, cols = np.nonzero(self._valid(exclude_bodies))
        z = self.depth[rows, cols].astype(np.float64)
        k = self.intrinsics
        points_camera = np.stack([(cols + 0.5 - k.cx) / k.fx * z, (rows + 0.5 - k.cy) / k.fy * z, z], axis=1)
        R, t = self.T_world_camera[:3, :3], self.T_world_camera[:3, 3]
        return (points_camera @ R.T + t).astype(np.float32), self.segmentation[rows, cols]


class D415Camera:
    """Renders through a PyBullet client (tiny renderer in DIRECT mode, OpenGL with a GUI)."""

    def __init__(
        self,
        T_world_camera: np.ndarray,
        intrinsics: Intrinsics = D415_640X480,
        *,
        noise_std: float = 0.0,
        color_noise_std: float = 0.0,
    ) -> None:
        """``noise_std``: gaussian depth noise, m; ``color_noise_std``: gaussian noise on each
        colour channel, in [0, 1] units (a real sensor's; the renderer's colours have none)."""
        self.T_world_camera = np.asarray(T_world_camera, dtype=np.float64)
        self.intrinsics = intrinsics
        self.noise_std = float(noise_std)
        self.color_noise_std = float(color_noise_std)
        self._projection = projection_matrix(intrinsics)
        self._view = view_matrix(self.T_world_camera)

    def capture(self, client: Any, rng: np.random.Generator, *, renderer: int | None = None) -> Frame:
        """One frame through ``client`` (a ``pybullet_utils.bullet_client.BulletClient``: untyped)."""
        k = self.intrinsics
        _, _, rgba, depth_buffer, segmentation = client.getCameraImage(
            k.width,
            k.height,
            viewMatrix=self._view,
            projectionMatrix=self._projection,
            renderer=pybullet.ER_TINY_RENDERER if renderer is None else renderer,
        )
        depth_buffer = np.asarray(depth_buffer, dtype=np.float64).reshape(k.height, k.width)
        depth = FAR * NEAR / (FAR - (FAR - NEAR) * depth_buffer)
        hit = depth_buffer < 1.0 - 1e-7
        if self.noise_std > 0:
            depth = depth + rng.normal(0.0, self.noise_std, size=depth.shape) * hit
            hit &= depth > NEAR
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(k.height, k.width, 4)[:, :, :3].copy()
        if self.color_noise_std > 0:  # drawn after the depth noise: depth-noise runs draw as before
            noisy = rgb + rng.normal(0.0, self.color_noise_std * 255.0, size=rgb.shape)
            rgb = np.clip(np.round(noisy), 0, 255).astype(np.uint8)
        segmentation = np.asarray(segmentation, dtype=np.int64).reshape(k.height, k.width)
        return Frame(
            rgb=rgb,
            depth=np.where(hit, depth, 0.0).astype(np.float32),
            segmentation=segmentation,
            T_world_camera=self.T_world_camera,
            intrinsics=k,
        )
