"""The origin problem, CUMCM 2008 A: its camera, its frame and the published values."""

from __future__ import annotations

import numpy as np

from .camera import CameraModel

#: Published tangent-construction centres (forum post madio.net thread-17736, 2008),
#: MATLAB 1-based pixel indices.
PUBLISHED_TANGENT_1BASED = {
    "A": (323.22, 189.90), "B": (423.28, 197.35), "C": (640.15, 213.51),
    "D": (582.97, 503.24), "E": (284.94, 502.09),
}
#: The problem's image distance (px) and pixel pitch (px per mm).
IMAGE_DISTANCE_PX = 1577.0
PX_PER_MM = 3.78


def cumcm_camera() -> CameraModel:
    """The origin problem's camera: 1024 x 768, f = 1577 px, principal point at the centre."""
    return CameraModel(1024, 768, IMAGE_DISTANCE_PX, IMAGE_DISTANCE_PX, 511.5, 383.5,
                       model="pinhole")


def published_tangent_px() -> dict[str, np.ndarray]:
    """The published tangent centres in our 0-based pixel convention."""
    return {k: np.array(v) - 1.0 for k, v in PUBLISHED_TANGENT_1BASED.items()}


def problem_frame_mm(uv: np.ndarray, camera: CameraModel) -> np.ndarray:
    """Pixels to the origin problem's frame: mm, origin at the optical centre, x right, y up,
    image plane at z = -f (f = image distance in mm)."""
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    x = (uv[:, 0] - camera.cx) / PX_PER_MM
    y = -(uv[:, 1] - camera.cy) / PX_PER_MM
    return np.stack([x, y, np.full(len(x), -camera.fx / PX_PER_MM)], axis=1)
