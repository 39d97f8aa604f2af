"""Homographies and target poses against exact synthetic data."""

import numpy as np
import pytest

from circlecal.calibration.pose import solve_pose
from circlecal.camera import project
from circlecal.errors import InputError
from circlecal.homography import apply_homography, fit_homography, pose_from_homography
from circlecal.rotations import rotation_matrix, rotation_vector
from circlecal.simulate.poses import look_at_pose
from circlecal.targets import load_target


def test_dlt_homography_is_exact():
    rng = np.random.default_rng(0)
    H = np.array([[1.3, 0.2, 40.0], [-0.1, 0.9, 12.0], [1e-4, -2e-4, 1.0]])
    src = rng.uniform(-100, 100, (12, 2))
    dst = apply_homography(H, src)
    np.testing.assert_allclose(fit_homography(src, dst), H, rtol=1e-9, atol=1e-12)
    with pytest.raises(InputError):
        fit_homography(src[:3], dst[:3])
    line = np.stack([np.linspace(0, 1, 6), np.linspace(0, 2, 6)], axis=1)
    with pytest.raises(InputError):
        fit_homography(line, line)


def test_pose_from_homography_is_exact():
    K = np.array([[1200.0, 0, 640], [0, 1200.0, 480], [0, 0, 1]])
    R, t = look_at_pose(600, 35, 20, 10, look_at=(30, -10))
    H = K @ np.column_stack([R[:, 0], R[:, 1], t])
    R2, t2 = pose_from_homography(K, H * -3.7)  # any scale and sign
    np.testing.assert_allclose(R2, R, atol=1e-12)
    np.testing.assert_allclose(t2, t, atol=1e-9)


def test_solve_pose_with_distortion(brown_camera):
    target = load_target("cumcm2008")
    R, t = look_at_pose(450, 40, 60, 25, look_at=(20, 10))
    uv = project(brown_camera, target.points3d, rotation_vector(R), t)
    est = solve_pose(brown_camera, target.points3d, uv)
    assert est.rms_px < 1e-9
    assert np.degrees(np.linalg.norm(rotation_vector(est.R @ R.T))) < 1e-9
    np.testing.assert_allclose(est.t, t, atol=1e-7)
    # with noise the residuals are of its size
    noisy = uv + np.random.default_rng(1).normal(0, 0.1, uv.shape)
    assert 0.01 < solve_pose(brown_camera, target.points3d, noisy).rms_px < 0.2
    assert np.allclose(rotation_matrix(rotation_vector(est.R)), est.R)


def test_four_point_homography_is_exact():
    """Exactly four pairs: the DLT's null vector must come from the full SVD (a thin SVD of
    the 8x9 system leaves it out)."""
    from circlecal.homography import apply_homography, fit_homography

    src = np.array([[0.0, 0.0], [90.0, 10.0], [70.0, 80.0], [-5.0, 60.0]])
    H = np.array([[2.3, -0.3, 254.0], [0.04, -2.5, 671.0], [1.5e-3, -6.8e-4, 1.0]])
    dst = apply_homography(H, src)
    Hf = fit_homography(src, dst)
    assert np.allclose(Hf / Hf[2, 2], H, rtol=1e-8, atol=1e-10)
