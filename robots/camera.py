"""The fixed scene camera as a pinhole model: world <-> pixel, and back-projection onto a plane.

Conventions: MuJoCo cameras look along their -z axis with +y up; image rows grow downward.
Pixel (u, v) = (column, row) with the centre of the top-left pixel at (0.5, 0.5).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robots.scene import CAMERA_FOVY, CAMERA_POS, CAMERA_TARGET, IMAGE_SIZE


def _look_at_rotation(pos: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Columns: camera x (right), y (up), z (backward) axes in the world frame."""
    z = pos - target
    z = z / np.linalg.norm(z)
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


@dataclass(frozen=True)
class Camera:
    """Pinhole model of a square camera. ``rotation`` columns are the camera axes (world frame)."""

    position: np.ndarray
    rotation: np.ndarray
    fovy_deg: float
    size: int = IMAGE_SIZE

    @classmethod
    def scene(cls, size: int = IMAGE_SIZE) -> "Camera":
        """The scene's fixed ``front`` camera (the same numbers that build the MuJoCo camera)."""
        return cls(CAMERA_POS.copy(), _look_at_rotation(CAMERA_POS, CAMERA_TARGET), CAMERA_FOVY, size)

    @property
    def focal(self) -> float:
        """Focal length in pixels."""
        return (self.size / 2) / np.tan(np.radians(self.fovy_deg) / 2)

    def project(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) world points (m) -> (..., 2) pixel coordinates (u = column, v = row)."""
        pc = (np.asarray(points, float) - self.position) @ self.rotation
        depth = -pc[..., 2]
        u = self.size / 2 + self.focal * pc[..., 0] / depth
        v = self.size / 2 - self.focal * pc[..., 1] / depth
        return np.stack([u, v], axis=-1)

    def ray(self, uv: np.ndarray) -> np.ndarray:
        """(..., 2) pixels -> (..., 3) unit ray directions in the world frame."""
        uv = np.asarray(uv, float)
        d = np.stack([(uv[..., 0] - self.size / 2) / self.focal,
                      -(uv[..., 1] - self.size / 2) / self.focal,
                      -np.ones(uv.shape[:-1])], axis=-1) @ self.rotation.T
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def backproject_to_plane(self, uv: np.ndarray, z: float) -> np.ndarray:
        """(..., 2) pixels -> (..., 3) points where their rays meet the plane ``z`` (m)."""
        d = self.ray(uv)
        s = (z - self.position[2]) / d[..., 2]
        return self.position + s[..., None] * d
