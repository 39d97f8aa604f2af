"""The pose of a planar target from known centre images and a known camera (PnP for a plane).

Initialisation by the normalised DLT homography on undistorted points (Zhang's decomposition),
then Levenberg-Marquardt on the reprojection error with the analytic Jacobians of
:func:`circlecal.camera.project`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from ..camera import CameraModel, project, undistort
from ..errors import InputError
from ..homography import fit_homography, pose_from_homography
from ..rotations import rotation_matrix, rotation_vector


@dataclass(frozen=True)
class PoseEstimate:
    """A target pose ``X_cam = R X_target + t`` (mm) and its fit.

    Attributes
    ----------
    R, t : the pose
    residuals_px : (N, 2) reprojection residuals, predicted minus observed
    rms_px : float
    """

    R: np.ndarray
    t: np.ndarray
    residuals_px: np.ndarray
    rms_px: float


def refine_pose(camera: CameraModel, object_points: np.ndarray, image_points: np.ndarray,
                R0: np.ndarray, t0: np.ndarray) -> PoseEstimate:
    """Minimise the reprojection error over the 6 pose parameters.

    Parameters
    ----------
    object_points : (N, 3) mm, target frame
    image_points : (N, 2) observed pixels
    R0, t0 : starting pose
    """
    obj = np.asarray(object_points, dtype=float).reshape(-1, 3)
    img = np.asarray(image_points, dtype=float).reshape(-1, 2)

    def fun(p):
        return (project(camera, obj, p[:3], p[3:]) - img).ravel()

    def jac(p):
        _, J = project(camera, obj, p[:3], p[3:], jacobians=True)
        return np.concatenate([J["rvec"], J["tvec"]], axis=2).reshape(-1, 6)

    p0 = np.concatenate([rotation_vector(R0), np.asarray(t0, dtype=float).ravel()])
    sol = least_squares(fun, p0, jac=jac, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    res = sol.fun.reshape(-1, 2)
    return PoseEstimate(rotation_matrix(sol.x[:3]), sol.x[3:].copy(), res,
                        float(np.sqrt(np.mean(np.sum(res**2, axis=1)))))


def solve_pose(camera: CameraModel, object_points: np.ndarray,
               image_points: np.ndarray) -> PoseEstimate:
    """Pose of a planar target from >= 4 point correspondences and a known camera.

    The points may stand off the plane z = 0 by a little (a board's own shape, at most 5 % of
    their extent): the homography of their x, y starts the refinement, which uses them in 3-D.
    """
    obj = np.asarray(object_points, dtype=float).reshape(-1, 3)
    img = np.asarray(image_points, dtype=float).reshape(-1, 2)
    if len(obj) < 4 or len(obj) != len(img):
        raise InputError("a pose needs at least 4 point correspondences")
    extent = float(np.ptp(obj[:, :2], axis=0).max())
    if np.any(np.abs(obj[:, 2]) > 0.05 * extent + 1e-9):
        raise InputError("solve_pose expects nearly planar target points (|z| at most 5 % "
                         "of their extent)")
    xy, ok = undistort(camera, img)
    if not ok.all():
        raise InputError("some image points lie outside the lens model's valid domain")
    H = fit_homography(obj[:, :2], xy)  # plane -> normalised image
    R0, t0 = pose_from_homography(np.eye(3), H)
    return refine_pose(camera, obj, img, R0, t0)
