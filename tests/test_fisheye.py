"""The fisheye (Kannala-Brandt) model: projection against OpenCV's, its Jacobians, its
inverse, files, and calibration and exact centres through it."""

import cv2
import numpy as np
import pytest

from circlecal.calibration.mono import (
    CalibrationOptions,
    CalibrationView,
    calibrate,
    model_difference,
)
from circlecal.camera import CameraModel, project, undistort
from circlecal.conics import fit_ellipse_direct
from circlecal.errors import InputError
from circlecal.exports import opencv_yaml, ros_camera_info
from circlecal.simulate.scenes import calibration_views, exact_edge_points
from helpers import GRID

FISH = CameraModel.from_K(np.array([[600.0, 0, 640], [0, 605, 480], [0, 0, 1]]),
                          [0.05, -0.02, 0.004, -0.001], 1280, 960, "fisheye")


def _rays(n=400, max_deg=85, seed=0):
    rng = np.random.default_rng(seed)
    th, ph = rng.uniform(0, np.radians(max_deg), n), rng.uniform(0, 2 * np.pi, n)
    return np.column_stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])


def test_projection_is_opencvs_fisheye_model():
    X = 500 * _rays()
    ref, _ = cv2.fisheye.projectPoints(X[None], np.zeros(3), np.zeros(3), FISH.K,
                                       FISH.dist_opencv())
    assert np.abs(project(FISH, X) - ref[0]).max() < 1e-9
    # its inverse, out to 85 degrees off the axis
    xy, ok = undistort(FISH, project(FISH, X))
    assert ok.all() and np.abs(xy - X[:, :2] / X[:, 2:]).max() < 1e-9


def test_fisheye_jacobians_match_finite_differences():
    X = 300 * _rays(60, 70, 1)
    rv, tv = np.array([0.05, -0.1, 0.02]), np.array([1.0, -2.0, 30.0])
    uv, J = project(FISH, X, rv, tv, jacobians=True)
    h = 1e-6
    for k in (0, 1, 2, 3, 5, 6, 9, 10):  # fx fy cx cy, k1 k2 k3 k4 (slots 0, 1, 4, 5)
        v = FISH.intrinsics.copy()
        v[k] += h
        moved = project(CameraModel.from_vector(v, 1280, 960, "fisheye"), X, rv, tv)
        assert np.abs((moved - uv) / h - J["intrinsics"][:, :, k]).max() < 2e-5
    for axis in range(3):
        P = X.copy()
        P[:, axis] += h
        assert np.abs((project(FISH, P, rv, tv) - uv) / h - J["point"][:, :, axis]).max() < 2e-5
    # on the axis itself (r = 0) the limits are finite
    _, J0 = project(FISH, np.array([[0.0, 0, 1]]), jacobians=True)
    assert np.all(np.isfinite(J0["intrinsics"])) and np.all(np.isfinite(J0["point"]))


def test_fisheye_files_carry_opencvs_four_coefficients():
    d = FISH.to_dict()
    assert d["model"] == "fisheye" and d["dist"] == [0.05, -0.02, 0.004, -0.001]
    back = CameraModel.from_dict(d)
    assert np.array_equal(back.intrinsics, FISH.intrinsics) and back.model == "fisheye"
    with pytest.raises(InputError, match="4 coefficients"):
        CameraModel.from_K(FISH.K, [0.1, 0.2, 0.3, 0.4, 0.5], 1280, 960, "fisheye")
    with pytest.raises(InputError, match=r"fisheye.*has no p1"):
        CameraModel(1280, 960, 600, 600, 640, 480, 0, [0.1, 0, 0.01], "fisheye")
    # k = 0 is the equidistant projection, not the pinhole
    plain = CameraModel.from_K(FISH.K, [], 1280, 960, "fisheye")
    assert plain.has_distortion and plain.without_distortion().model == "pinhole"
    assert "distortion_model: fisheye" in opencv_yaml(FISH)
    assert "distortion_model: equidistant" in ros_camera_info(FISH)


def test_rectification_maps_match_opencvs_fisheye_maps():
    from circlecal.triangulate import _rectify_map

    R = cv2.Rodrigues(np.array([0.01, -0.02, 0.005]))[0]
    P = np.array([[400.0, 0, 640, 0], [0, 400, 480, 0], [0, 0, 1, 0]])
    mx, my = _rectify_map(FISH, R, P, (1280, 960))
    cx, cy = cv2.fisheye.initUndistortRectifyMap(FISH.K, FISH.dist_opencv(), R, P,
                                                 (1280, 960), cv2.CV_32FC1)
    assert max(np.abs(mx - cx).max(), np.abs(my - cy).max()) < 1e-2


def test_calibration_through_a_150_degree_fisheye():
    """Exact edge points of circles out to ~65 degrees off the axis: the fisheye model
    recovers the lens over the whole image. The rational model, with twice the coefficients,
    fits the circles as well but does not extrapolate beyond them."""
    rng = np.random.default_rng(1)
    views = []
    poses = calibration_views(GRID, FISH, 12, (200, 350), (10, 50), rng, max_pan_deg=50)
    for k, (R, t) in enumerate(poses):
        e = exact_edge_points(GRID, FISH, R, t, noise_px=0.02, rng=rng)
        views.append(CalibrationView(f"v{k}", list(GRID.ids), GRID.points3d, e,
                                     [np.ones(len(x)) for x in e],
                                     [fit_ellipse_direct(x) for x in e], FISH.size))
    fish = calibrate(views, 1280, 960, CalibrationOptions(model="fisheye", board="flat"))
    d = model_difference(FISH, fish.camera, fit_rotation=True)
    assert abs(fish.camera.fx - FISH.fx) < 0.05 and fish.rms_px < 0.01
    assert np.sqrt(np.nanmean(d**2)) < 0.02
    rational = calibrate(views, 1280, 960, CalibrationOptions(model="rational8", board="flat"))
    d_rational = model_difference(FISH, rational.camera, fit_rotation=True)
    assert np.sqrt(np.nanmean(d_rational**2)) > 10 * np.sqrt(np.nanmean(d**2))


@pytest.mark.slow
def test_exact_centres_through_a_rendered_fisheye():
    import circlecal

    R, t = calibration_views(GRID, FISH, 1, (250, 250), (40, 40), np.random.default_rng(4),
                             max_pan_deg=45)[0]
    shot = circlecal.render(GRID, FISH, (R, t), blur=0.7, noise=1.0, supersample=8)
    det = circlecal.detect(shot.image, GRID, camera=FISH)
    err = np.linalg.norm(det.centers.centers - shot.centers_px(det.ids), axis=1)
    assert len(det.ids) == len(GRID) and np.sqrt(np.mean(err**2)) < 0.015
    blind = circlecal.detect(shot.image, GRID, method="conic-center")
    worse = np.linalg.norm(blind.centers.centers - shot.centers_px(blind.ids), axis=1)
    assert np.sqrt(np.mean(worse**2)) > 5 * np.sqrt(np.mean(err**2))


WIDE = CameraModel.from_K(np.array([[476.6, 0, 639.5], [0, 476.6, 479.5], [0, 0, 1]]),
                          [0.05, -0.02, 0.004, -0.001], 1280, 960, "fisheye")  # 190 degrees


def test_a_190_degree_lens_undistorts_inside_and_refuses_rays_behind():
    """The image corners of a 190-degree lens see rays beyond 90 degrees: no point of the
    plane z = 1 is theirs, so they are invalid (quietly: no warning); every ray in front
    round-trips."""
    import warnings

    rays = _rays(2000, max_deg=89.5, seed=3)
    px = project(WIDE, rays)
    corners = np.array([[0.0, 0.0], [1279.0, 959.0], [0.0, 959.0], [1279.0, 0.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        xy, ok = undistort(WIDE, px)
        _, ok_corner = undistort(WIDE, corners)
    assert ok.all() and not ok_corner.any()
    back = np.c_[xy, np.ones(len(xy))]
    back /= np.linalg.norm(back, axis=1, keepdims=True)
    assert np.max(np.abs(back - rays)) < 1e-9


@pytest.mark.slow
def test_calibration_and_centres_through_a_rendered_190_degree_lens():
    import warnings

    import circlecal

    rng = np.random.default_rng(190)
    poses = calibration_views(GRID, WIDE, 8, (200, 320), (10, 50), rng, max_pan_deg=50)
    views, err = [], []
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # as the command line runs
        for k, (R, t) in enumerate(poses):
            shot = circlecal.render(GRID, WIDE, (R, t), blur=0.7, noise=1.0, supersample=4,
                                    seed=k)
            det = circlecal.detect(shot.image, GRID, camera=WIDE)
            err.append(np.linalg.norm(det.centers.centers - shot.centers_px(det.ids), axis=1))
            views.append(CalibrationView.from_detection(f"v{k}", circlecal.detect(
                shot.image, GRID), GRID))
        cal = calibrate(views, 1280, 960, CalibrationOptions(model="fisheye", board="flat"))
    assert np.sqrt(np.mean(np.concatenate(err) ** 2)) < 0.015
    # judged where the views put circles: beyond them every model extrapolates
    from circlecal.calibration.mono import pixel_grid
    from circlecal.conics import conic_center

    seen = np.array([conic_center(C) for v in views for C in v.conics])
    reach = np.max(np.hypot(*(seen - [WIDE.cx, WIDE.cy]).T))
    grid = pixel_grid(1280, 960)
    grid = grid[np.hypot(*(grid - [WIDE.cx, WIDE.cy]).T) <= reach]
    d = model_difference(WIDE, cal.camera, grid, fit_rotation=True)
    assert abs(cal.camera.fx - WIDE.fx) < 0.3 and np.sqrt(np.mean(d**2)) < 0.02
