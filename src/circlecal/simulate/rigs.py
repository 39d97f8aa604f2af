"""Rigs of N cameras with ground truth, for benchmarks and tests: cameras in a line, in a
ring around the board, or of mixed resolutions, and board placements each seen by two or
more of them.

Frames follow :mod:`circlecal.calibration.multirig`: camera c's extrinsics are
``X_c = R_c X_ref + T_c`` (mm), camera 0 the reference; a board pose is
``X_ref = R_m P + t_m``. A camera sees a placement when the board's front (+z) faces it
within ``max_view_deg`` and every circle lies inside its image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import CameraModel
from ..errors import InputError
from ..rotations import axis_angle_matrix
from ..targets import Target
from .scenes import all_visible


@dataclass(frozen=True)
class RigScene:
    """Cameras, their true extrinsics, and board placements with who sees them.

    Attributes
    ----------
    names, cameras : (N,) camera names and models
    R, T : (N, 3, 3), (N, 3) true extrinsics ``X_c = R_c X_ref + T_c``
    poses : (M,) true board poses (R_m, t_m) in the reference frame
    seen : (N, M) bool, camera c sees placement m whole
    """

    names: list[str]
    cameras: list[CameraModel]
    R: np.ndarray
    T: np.ndarray
    poses: list[tuple[np.ndarray, np.ndarray]]
    seen: np.ndarray

    def camera_pose(self, camera: int, moment: int) -> tuple[np.ndarray, np.ndarray]:
        """The board's pose in camera ``camera`` at ``moment``: (R_c R_m, R_c t_m + T_c)."""
        Rm, tm = self.poses[moment]
        return self.R[camera] @ Rm, self.R[camera] @ tm + self.T[camera]


def look_from(center: np.ndarray, at: np.ndarray, up=(0.0, -1.0, 0.0)
              ) -> tuple[np.ndarray, np.ndarray]:
    """Extrinsics (R, T) of a camera at ``center`` (mm) looking at ``at``, its image y axis
    along ``-up`` as far as the view direction allows (``up`` (0, -1, 0): the frame's y
    stays downward, as OpenCV's)."""
    z = np.asarray(at, float) - np.asarray(center, float)
    z /= np.linalg.norm(z)
    x = np.cross(-np.asarray(up, float), z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.vstack([x, y, z])
    return R, -R @ np.asarray(center, float)


def facing(R_cm: np.ndarray, t_cm: np.ndarray, max_view_deg: float) -> bool:
    """True when the board's front faces the camera within ``max_view_deg`` of its
    normal."""
    C = -R_cm.T @ t_cm  # the camera centre in the board's frame
    return C[2] > np.cos(np.radians(max_view_deg)) * np.linalg.norm(C)


def place_boards(target: Target, names, cameras, R, T, count: int, center, spread_mm: float,
                 rng: np.random.Generator, min_views: int = 2, max_view_deg: float = 60.0,
                 tries: int = 4000) -> RigScene:
    """``count`` board placements near ``center`` (reference frame, mm), each seen whole by
    at least ``min_views`` cameras.

    A placement's normal points toward the optical centres of a random camera and a random
    other camera that can see the same region (their mean direction), tilted by up to 25
    degrees, rolled at random; its centre is ``center`` plus a uniform offset of up to
    ``spread_mm`` per axis.
    """
    N = len(cameras)
    C = np.array([-R[c].T @ T[c] for c in range(N)])
    half = target.centers.mean(axis=0)
    poses, seen = [], []
    for _ in range(tries):
        if len(poses) == count:
            break
        p = np.asarray(center, float) + rng.uniform(-spread_mm, spread_mm, 3)
        a, b = rng.choice(N, 2, replace=False) if N > 1 else (0, 0)
        d = (C[a] - p) / np.linalg.norm(C[a] - p) + (C[b] - p) / np.linalg.norm(C[b] - p)
        if np.linalg.norm(d) < 1e-6:
            continue
        n = d / np.linalg.norm(d)
        tilt_axis = np.cross(n, rng.normal(size=3))
        n = axis_angle_matrix(tilt_axis / np.linalg.norm(tilt_axis),
                              np.radians(rng.uniform(0, 25))) @ n
        # board axes: z along the normal (its front), x and y in its plane, rolled
        x = np.cross([0.0, 1.0, 0.0], n)
        if np.linalg.norm(x) < 1e-6:
            x = np.array([1.0, 0.0, 0.0])
        x /= np.linalg.norm(x)
        y = np.cross(n, x)
        roll = rng.uniform(-np.pi, np.pi)
        x, y = np.cos(roll) * x + np.sin(roll) * y, -np.sin(roll) * x + np.cos(roll) * y
        Rm = np.column_stack([x, y, n])
        tm = p - Rm @ np.array([half[0], half[1], 0.0])
        who = np.array([facing(R[c] @ Rm, R[c] @ tm + T[c], max_view_deg) and
                        all_visible(target, cameras[c], R[c] @ Rm, R[c] @ tm + T[c])
                        for c in range(N)])
        if who.sum() >= min_views:
            poses.append((Rm, tm))
            seen.append(who)
    if len(poses) < count:
        raise InputError(f"could place only {len(poses)} of {count} boards in view of "
                         f"{min_views} cameras")
    return RigScene(list(names), list(cameras), np.asarray(R), np.asarray(T), poses,
                    np.array(seen).T)


def _lens(width: int, height: int, f: float, rng: np.random.Generator) -> CameraModel:
    """A camera of this size with a little radial and tangential distortion."""
    return CameraModel(width, height, f * rng.uniform(0.99, 1.01), f * rng.uniform(0.99, 1.01),
                       (width - 1) / 2 + rng.uniform(-8, 8), (height - 1) / 2 + rng.uniform(-6, 6),
                       0.0, np.array([rng.uniform(-0.25, -0.15), rng.uniform(0.05, 0.12),
                                      rng.uniform(-1e-3, 1e-3), rng.uniform(-1e-3, 1e-3)]))


def _rig(centers: np.ndarray, at: np.ndarray):
    """Extrinsics relative to camera 0 of cameras at ``centers`` (a world frame, mm) all
    looking at ``at``, and ``at`` in camera 0's frame."""
    world = [look_from(c, at) for c in centers]
    R0, T0 = world[0]
    R = np.array([Rc @ R0.T for Rc, _ in world])
    T = np.array([Tc - Rc @ R0.T @ T0 for Rc, Tc in world])
    return R, T, R0 @ at + T0


def rig_scene(kind: str, target: Target, moments: int, rng: np.random.Generator,
              distance_mm: float = 650.0) -> RigScene:
    """A rig and ``moments`` placements of ``target``, each seen whole by two cameras or
    more.

    ``line``
        3 cameras 100 mm apart on a line, toed in to a point ``distance_mm`` ahead.
    ``ring``
        4 cameras on a circle of radius ``distance_mm`` around the board, 90 degrees apart:
        a placement faces two neighbours, and opposite cameras share no view.
    ``mixed``
        6 cameras of two resolutions (1280x960 and 640x480) on an arc of 100 degrees.
    """
    if kind == "line":
        centers = np.array([[x, 0.0, 0.0] for x in (-100.0, 0.0, 100.0)])
        R, T, at = _rig(centers, np.array([0.0, 0.0, distance_mm]))
        cams = [_lens(1280, 960, 1200.0, rng) for _ in range(3)]
        spread, view = 60.0, 60.0
    elif kind == "ring":
        ang = np.radians([0.0, 90.0, 180.0, 270.0])
        centers = np.column_stack([distance_mm * np.sin(ang), np.zeros(4),
                                   -distance_mm * np.cos(ang)])
        R, T, at = _rig(centers, np.zeros(3))
        cams = [_lens(1280, 960, 1200.0, rng) for _ in range(4)]
        spread, view = 40.0, 62.0
    elif kind == "mixed":
        ang = np.radians(np.linspace(-50.0, 50.0, 6))
        centers = np.column_stack([distance_mm * np.sin(ang), 60.0 * (-1.0) ** np.arange(6),
                                   -distance_mm * np.cos(ang)])
        R, T, at = _rig(centers, np.zeros(3))
        cams = [_lens(1280, 960, 1200.0, rng) if k % 2 == 0 else _lens(640, 480, 600.0, rng)
                for k in range(6)]
        spread, view = 50.0, 60.0
    else:
        raise InputError(f"unknown rig scene {kind!r}; expected line, ring or mixed")
    return place_boards(target, [f"cam{k}" for k in range(len(cams))], cams, R, T, moments,
                        at, spread, rng, min_views=2, max_view_deg=view)
