"""Camera models against OpenCV, finite differences and round trips."""

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from circlecal.camera import (
    CameraModel,
    distort,
    distort_pixels,
    model_for_dist,
    project,
    undistort,
    undistort_pixels,
    valid_radius,
)
from circlecal.errors import InputError
from circlecal.rotations import (
    rotate_with_jacobian,
    rotation_matrix,
    rotation_vector,
)


def _points(rng, n=500):
    return rng.uniform([-400, -300, 300], [400, 300, 1200], (n, 3))


@pytest.mark.parametrize("dist", [
    [],
    [-0.25, 0.1],
    [-0.25, 0.1, 0.001, -0.0005, 0.02],
    [-0.3, 0.12, 0.0008, -0.0006, -0.02, 0.05, 0.01, 0.002],
])
def test_project_matches_opencv(dist):
    rng = np.random.default_rng(1)
    cam = CameraModel.from_K([[1200, 0, 640.5], [0, 1190, 480.5], [0, 0, 1]], dist, 1280, 960)
    P = _points(rng)
    rvec, tvec = np.array([0.2, -0.3, 0.1]), np.array([15.0, -20.0, 40.0])
    ours = project(cam, P, rvec, tvec)
    cv_dist = np.zeros(max(4, len(dist)))  # OpenCV takes 4, 5 or 8 coefficients
    cv_dist[: len(dist)] = dist
    ref, _ = cv2.projectPoints(P, rvec, tvec, cam.K, cv_dist)
    assert np.abs(ours - ref.reshape(-1, 2)).max() < 1e-9


def _numeric_jacobian(f, x, h=1e-6):
    x = np.asarray(x, dtype=float)
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e.flat[i] = h * max(1.0, abs(x.flat[i]))
        cols.append((f(x + e) - f(x - e)) / (2 * e.flat[i]))
    return np.stack(cols, axis=-1)


def test_project_jacobians_match_finite_differences(rational_camera):
    cam = rational_camera
    rng = np.random.default_rng(2)
    P = _points(rng, 20) * np.array([0.5, 0.5, 1.0])
    rvec, tvec = np.array([0.3, 0.2, -0.4]), np.array([5.0, 10.0, 50.0])
    _, J = project(cam, P, rvec, tvec, jacobians=True)
    Jr = _numeric_jacobian(lambda r: project(cam, P, r, tvec), rvec, 1e-7)
    Jt = _numeric_jacobian(lambda t: project(cam, P, rvec, t), tvec, 1e-6)
    np.testing.assert_allclose(J["rvec"], Jr, rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(J["tvec"], Jt, rtol=1e-6, atol=1e-6)
    for n in range(len(P)):
        Jp = _numeric_jacobian(lambda p: project(cam, p[None], rvec, tvec)[0], P[n], 1e-6)
        np.testing.assert_allclose(J["point"][n], Jp, rtol=1e-6, atol=1e-6)
    w, h, model = cam.width, cam.height, cam.model

    def by_intrinsics(v):
        return project(CameraModel.from_vector(v, w, h, model), P, rvec, tvec)

    Ji = _numeric_jacobian(by_intrinsics, cam.intrinsics.copy(), 1e-7)
    np.testing.assert_allclose(J["intrinsics"], Ji, rtol=1e-5, atol=1e-5)


def test_skew_enters_projection():
    base = CameraModel(640, 480, 500, 500, 320, 240, 0.0, np.zeros(8))
    skewed = CameraModel(640, 480, 500, 500, 320, 240, 2.0, np.zeros(8))
    P = np.array([[10.0, 20.0, 100.0]])
    d = project(skewed, P) - project(base, P)
    np.testing.assert_allclose(d, [[2.0 * 0.2, 0.0]], atol=1e-12)


def test_distortion_jacobian_matches_finite_differences():
    dist = np.array([-0.3, 0.12, 0.0008, -0.0006, -0.02, 0.05, 0.01, 0.002])
    xy = np.random.default_rng(3).uniform(-0.6, 0.6, (30, 2))
    _, J, Jd = distort(xy, dist, jacobians=True)
    for n in range(len(xy)):
        num = _numeric_jacobian(lambda p: distort(p[None], dist)[0], xy[n], 1e-7)
        np.testing.assert_allclose(J[n], num, rtol=1e-6, atol=1e-8)
        numd = _numeric_jacobian(lambda d, n=n: distort(xy[n][None], d)[0], dist, 1e-7)
        np.testing.assert_allclose(Jd[n], numd, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("cam_name", ["brown_camera", "rational_camera"])
def test_undistort_round_trip_to_1e9_px(cam_name, request):
    cam = request.getfixturevalue(cam_name)
    yy, xx = np.mgrid[0:cam.height:7, 0:cam.width:7]
    uv = np.stack([xx.ravel(), yy.ravel()], axis=1).astype(float) + 0.37
    xy, valid = undistort(cam, uv)
    assert valid.all()
    back = project(cam, np.concatenate([xy, np.ones((len(xy), 1))], axis=1))
    assert np.abs(back - uv).max() < 1e-9


def test_undistort_flags_points_beyond_the_fold():
    # strong barrel: r * (1 + k1 r^2) peaks at r = 1/sqrt(-3 k1); beyond its image no ray exists
    cam = CameraModel(1000, 1000, 500, 500, 499.5, 499.5, 0.0, np.array([-0.5, 0.0]))
    r_fold = 1.0 / np.sqrt(1.5)
    assert valid_radius(cam.dist) == pytest.approx(r_fold, rel=1e-9)
    rd_max = r_fold * (1 - 0.5 * r_fold**2)  # largest distorted radius
    inside = np.array([[499.5 + 500 * 0.9 * rd_max, 499.5]])
    beyond = np.array([[499.5 + 500 * 1.05 * rd_max, 499.5]])
    xy, ok = undistort(cam, np.vstack([inside, beyond]))
    assert ok.tolist() == [True, False]
    assert np.isnan(xy[1]).all()
    back = project(cam, np.append(xy[0], 1.0)[None])
    assert np.abs(back - inside).max() < 1e-9


def test_ideal_pixels_round_trip(brown_camera):
    uv = np.random.default_rng(4).uniform([0, 0], [1279, 959], (200, 2))
    ideal, ok = undistort_pixels(brown_camera, uv)
    assert ok.all()
    assert np.abs(distort_pixels(brown_camera, ideal) - uv).max() < 1e-9


@settings(max_examples=60, deadline=None)
@given(u=st.floats(0, 1279), v=st.floats(0, 959), k1=st.floats(-0.35, 0.1),
       k2=st.floats(-0.05, 0.15), p1=st.floats(-0.002, 0.002), p2=st.floats(-0.002, 0.002))
def test_undistort_round_trip_property(u, v, k1, k2, p1, p2):
    cam = CameraModel(1280, 960, 1200, 1200, 640.5, 480.5, 0, np.array([k1, k2, p1, p2]))
    xy, ok = undistort(cam, np.array([[u, v]]))
    if ok[0]:  # wherever the model is invertible the ray reprojects exactly
        back = project(cam, np.append(xy[0], 1.0)[None])
        assert np.abs(back - [u, v]).max() < 1e-9
    else:  # invalid only beyond the fold of the radial model
        assert np.isfinite(valid_radius(cam.dist))


def test_points_behind_the_camera_give_nan(brown_camera):
    uv = project(brown_camera, np.array([[0.0, 0.0, -10.0], [0.0, 0.0, 10.0]]))
    assert np.isnan(uv[0]).all() and np.isfinite(uv[1]).all()


def test_camera_validation():
    with pytest.raises(InputError, match="focal"):
        CameraModel(640, 480, -1, 500, 320, 240)
    with pytest.raises(InputError, match="finite"):
        CameraModel(640, 480, np.nan, 500, 320, 240)
    with pytest.raises(InputError, match="dist"):
        CameraModel.from_dict({"width": 640, "height": 480, "K": np.eye(3).tolist(),
                               "dist": [0.1, 0.2, 0.3]})
    with pytest.raises(InputError, match="lacks"):
        CameraModel.from_dict({"width": 640, "K": np.eye(3).tolist()})
    assert model_for_dist([0.1, 0.0]) == "radial2"
    assert model_for_dist([0.1, 0.0, 0.001]) == "brown5"
    assert model_for_dist([0, 0, 0, 0, 0, 0.1]) == "rational8"


def test_camera_dict_round_trip(rational_camera):
    back = CameraModel.from_dict(rational_camera.to_dict())
    np.testing.assert_array_equal(back.intrinsics, rational_camera.intrinsics)
    assert back.model == "rational8" and back.size == rational_camera.size


# ---------------------------------------------------------------------- rotations
@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-4, 5e-3, 0.2, 2.0, np.pi - 1e-6, np.pi])
def test_rotation_vector_round_trip(angle):
    axis = np.array([0.3, -0.5, 0.8])
    r = axis / np.linalg.norm(axis) * angle
    R = rotation_matrix(r)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-15)
    ref, _ = cv2.Rodrigues(r)
    np.testing.assert_allclose(R, ref, atol=1e-14)
    back = rotation_vector(R)
    np.testing.assert_allclose(rotation_matrix(back), R, atol=1e-14)


@pytest.mark.parametrize("angle", [0.0, 1e-5, 3e-3, 0.5, 3.0])
def test_rotation_jacobian_matches_finite_differences(angle):
    axis = np.array([-0.2, 0.9, 0.4])
    r = axis / np.linalg.norm(axis) * angle
    p = np.array([[1.0, 2.0, 3.0], [-4.0, 0.5, 2.0]])
    _, J = rotate_with_jacobian(r, p)
    for n in range(len(p)):
        num = _numeric_jacobian(lambda v, n=n: rotation_matrix(v) @ p[n], r, 1e-7)
        np.testing.assert_allclose(J[n], num, atol=1e-8)


def test_valid_radius_of_a_vanishing_rational_denominator_is_quiet():
    """1 + k4 r^2 vanishes at r = 1, a point of the scan: the model is not invertible from
    there, and finding that raises no warning (the command line runs warnings as errors)."""
    import warnings

    from circlecal.camera import valid_radius

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r = valid_radius(np.array([0, 0, 0, 0, 0, -1.0, 0, 0]), r_max=20.0)
    assert abs(r - 1.0) < 1e-9
