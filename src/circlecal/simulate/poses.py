"""Poses of a target relative to a camera: explicit (R, t) and look-at descriptions.

A pose maps target to camera: ``X_cam = R @ X_target + t`` (mm). The target's front face is
its +z side (see :mod:`circlecal.targets`), so the frontal pose, with the target's x to the
right and y up in the image, is ``R0 = diag(1, -1, -1)``.
"""

from __future__ import annotations

import numpy as np

from ..documents import array, number
from ..errors import InputError
from ..rotations import axis_angle_matrix

FRONTAL = np.diag([1.0, -1.0, -1.0])


def look_at_pose(distance: float, tilt_deg: float = 0.0, tilt_axis_deg: float = 0.0,
                 roll_deg: float = 0.0, look_at=(0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """A camera looking at a target point from a given distance and tilt.

    The camera starts frontal at ``distance`` mm in front of ``look_at`` (a target point, mm),
    orbits by ``tilt_deg`` about the in-plane axis at ``tilt_axis_deg`` from the target's x
    axis, then rolls by ``roll_deg`` about its optical axis. The optical axis always passes
    through ``look_at``.

    Returns
    -------
    R : (3, 3), t : (3,), with ``X_cam = R X_target + t``.
    """
    vals = [distance, tilt_deg, tilt_axis_deg, roll_deg, *look_at]
    if not np.all(np.isfinite(vals)):
        raise InputError("pose values must be finite")
    if not 0 < distance <= MAX_DISTANCE_MM:
        raise InputError(f"the look-at distance must be positive and at most "
                         f"{MAX_DISTANCE_MM:g} mm")
    if max(abs(v) for v in look_at) > MAX_DISTANCE_MM:
        raise InputError(f"look_at must be within {MAX_DISTANCE_MM:g} mm")
    if abs(tilt_deg) >= 90:
        raise InputError("the tilt must be less than 90 degrees in magnitude")
    phi = np.radians(tilt_axis_deg)
    orbit = axis_angle_matrix(np.array([np.cos(phi), np.sin(phi), 0.0]), np.radians(tilt_deg))
    roll = axis_angle_matrix(np.array([0.0, 0.0, 1.0]), np.radians(roll_deg))
    R = roll @ FRONTAL @ orbit.T
    p = np.array([look_at[0], look_at[1], 0.0], dtype=float)
    center = p + orbit @ np.array([0.0, 0.0, distance])
    return R, -R @ center


def check_rotation(R: np.ndarray, what: str = "R") -> np.ndarray:
    """Validate a rotation matrix (orthonormal to 1e-6, determinant +1)."""
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise InputError(f"{what} must be a finite 3x3 matrix")
    if np.abs(R).max() > 1.0 + 1e-6 or np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or \
            np.linalg.det(R) < 0:
        raise InputError(f"{what} is not a rotation matrix (orthonormal, determinant +1)")
    return R


#: The farthest a pose may place the target (mm): beyond it no camera resolves a circle.
MAX_DISTANCE_MM = 1e7

_LOOK_AT_KEYS = {"distance", "tilt", "tilt_axis", "roll", "look_at"}


def pose_from_dict(d) -> tuple[np.ndarray, np.ndarray]:
    """A pose from a POSE.json object: ``{"R", "t"}`` or a look-at description, its values
    typed strictly (:mod:`circlecal.documents`: numbers, not bools or texts).

    Look-at keys: ``distance`` (mm, required), ``tilt``, ``tilt_axis``, ``roll`` (degrees) and
    ``look_at`` ([x, y] mm on the target).
    """
    if not isinstance(d, dict):
        raise InputError("a pose must be a JSON object")
    keys = {k for k in d if k not in ("schema", "comment")}
    if "R" in keys or "t" in keys:
        extra = keys - {"R", "t"}
        if extra:
            raise InputError("unknown pose keys: " + ", ".join(sorted(extra)))
        if not {"R", "t"} <= keys:
            raise InputError("a pose needs both R and t")
        R = array(d["R"], "pose R", (3, 3))
        t = array(d["t"], "pose t", (3,))
        if np.abs(t).max() > MAX_DISTANCE_MM:
            raise InputError(f"pose t must be within {MAX_DISTANCE_MM:g} mm (10 km)")
        return check_rotation(R), t
    if "distance" not in keys:
        raise InputError("a pose needs R and t, or a look-at description with 'distance'")
    extra = keys - _LOOK_AT_KEYS
    if extra:
        raise InputError("unknown pose keys: " + ", ".join(sorted(extra)))
    # typed strictly: a bool or a text is not a distance or an angle
    args = {k: number(d[k], f"pose {k}") for k in ("distance", "tilt", "tilt_axis", "roll")
            if k in d}
    la = array(d.get("look_at", [0.0, 0.0]), "pose look_at ([x, y] in mm)", (2,)).tolist()
    return look_at_pose(args["distance"], args.get("tilt", 0.0), args.get("tilt_axis", 0.0),
                        args.get("roll", 0.0), la)
