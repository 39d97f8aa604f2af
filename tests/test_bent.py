"""Grids that lenses bend and thermal cameras blur (issue 29): identification through a
fisheye's edge and a low-contrast, blurred, barrel-distorted thermal view, against the
renderer's truth; and the shape geometry the lattice growth relies on."""

import math

import cv2
import numpy as np
import pytest

from circlecal.detection.grid import _affine_shape, ellipse_shapes, shape_distance
from circlecal.detection.pipeline import detect_target
from circlecal.simulate.render import RenderSettings, render
from circlecal.simulate.scenes import edge_of_field_view, fisheye_camera, thermal_scene
from circlecal.targets import target_from_dict

GRIDS = {"7x6": {"rows": 6, "cols": 7, "spacing": 25, "radius": 8, "layout": "symmetric"},
         "4x11": {"rows": 11, "cols": 4, "spacing": 20, "radius": 6, "layout": "asymmetric"}}


def _shape(aspect, angle):
    a = np.array([[aspect, 1.0]])
    return ellipse_shapes(a, np.array([angle])).reshape(4).tolist()


def test_shape_distance_is_the_log_ratio_of_the_aspects_and_ignores_a_common_turn():
    for r1, r2, turn in ((1.1, 1.6, 0.0), (4.0, 5.0, 0.7), (2.0, 2.0, 1.3)):
        d = shape_distance(_shape(r1, turn), _shape(r2, turn))
        assert d == pytest.approx(math.sqrt(2) * abs(math.log(r2 / r1)), abs=1e-9)
    u, v = _shape(3.0, 0.2), _shape(2.5, 0.5)
    assert shape_distance(u, v) == pytest.approx(shape_distance(v, u), abs=1e-12)
    # the same pair turned together keeps its distance
    assert shape_distance(_shape(3.0, 1.2), _shape(2.5, 1.5)) == pytest.approx(
        shape_distance(u, v), abs=1e-9)
    # a turn of an elongated ellipse is a large change of shape
    assert shape_distance(_shape(3.0, 0.0), _shape(3.0, 0.3)) > 0.5


@pytest.mark.parametrize("layout", list(GRIDS))
def test_affine_shape_is_the_shape_of_a_circle_mapped_through_the_lattice(layout):
    from circlecal.detection.grid import target_lattice

    lattice = target_lattice(target_from_dict({"grid": GRIDS[layout]}))
    rng = np.random.default_rng(3)
    gi = np.linalg.inv(lattice.basis @ lattice.basis.T)
    for _ in range(5):
        M = rng.normal(0, 30, (2, 2))
        if np.linalg.det(M) < 0:
            M[:, 0] *= -1
        # a circle on the target in lattice coordinates (a, b) = B^-T X, imaged by M
        t = np.linspace(0, 2 * np.pi, 200, endpoint=False)
        X = 7.0 * np.column_stack([np.cos(t), np.sin(t)])
        ab = np.linalg.solve(lattice.basis.T, X.T).T
        (_, _), (w, h), ang = cv2.fitEllipse((ab @ M.T).astype(np.float32))
        axes = np.array([[max(w, h), min(w, h)]]) / 2
        angle = np.radians(ang + (90 if h > w else 0))
        measured = ellipse_shapes(axes, np.array([angle])).reshape(4).tolist()
        want = _affine_shape(M.ravel().tolist(), (gi[0, 0], gi[0, 1], gi[1, 1]))
        assert shape_distance(measured, want) < 1e-3


def _identified_against_truth(img, target, camera, truth):
    det = detect_target(img, target, camera=camera)
    err = np.array([np.linalg.norm(det.centers.centers[k] - truth[i])
                    for k, i in enumerate(det.ids)])
    return det, err


def _symmetric_ok(target, det, truth):
    """Right up to the grid's own half turn (a whole symmetric grid looks the same)."""
    c = target.centers.mean(axis=0)
    turned = {i: target.ids[int(np.argmin(np.linalg.norm(target.centers - (2 * c - p), axis=1)))]
              for i, p in zip(target.ids, target.centers)}
    return [min(np.linalg.norm(det.centers.centers[k] - truth[i]),
                np.linalg.norm(det.centers.centers[k] - truth[turned[i]]))
            for k, i in enumerate(det.ids)]


# views the identification lost before it followed the lens's bending (the ellipses'
# shapes turning and flattening from one circle to the next): fisheye lenses of 170 and 190
# degrees, the board near the image's edge, tilted 30-60 degrees
@pytest.mark.parametrize("fov,seed,grid", [(170, 10, "7x6"), (190, 13, "4x11"),
                                           (190, 16, "7x6")])
def test_fisheye_views_at_the_image_edge_are_identified(fov, seed, grid):
    target = target_from_dict({"grid": GRIDS[grid]})
    camera = fisheye_camera(fov)
    rng = np.random.default_rng([14 + (fov - 150) // 20, seed])  # bench/recall.py's scenes
    R, t = edge_of_field_view(target, camera, rng, min_minor_px=2.5)
    r = render(target, camera, R, t, RenderSettings(psf_sigma=float(rng.uniform(0.7, 1.2)),
                                                    read_noise=1.0, supersample=4, seed=seed))
    truth = {c["id"]: np.array(c["center_px"]) for c in r.truth}
    assert all(c["visibility"] == "full" for c in r.truth)
    det = detect_target(r.image, target, camera=camera)
    assert len(det.ids) == len(target)
    err = np.array(_symmetric_ok(target, det, truth))
    assert err.max() < 0.1


@pytest.mark.parametrize("seed", [10, 15, 17])
def test_thermal_views_are_identified_whole(seed):
    """Low contrast, 1.5-3 px of blur, vignetting, a dark room and strong barrel distortion:
    all 12 dots identified, each centre within 0.5 px of its true image (the lens known)."""
    rng = np.random.default_rng([17, seed])  # bench/recall.py's thermal scenes
    target, camera, R, t, settings, sur = thermal_scene(rng)
    r = render(target, camera, R, t, settings, surroundings=sur)
    truth = {c["id"]: np.array(c["center_px"]) for c in r.truth}
    det = detect_target(r.image, target, camera=camera)
    assert len(det.ids) == len(target)
    err = np.array(_symmetric_ok(target, det, truth))
    assert err.max() < 0.5


@pytest.mark.slow
def test_a_fisheye_calibration_goes_on_without_the_one_view_it_cannot_identify():
    """20 views through a 150-degree fisheye, one of them so close to a corner of the 4x11
    grid that a few circles are in view and their place on the grid cannot be told: the
    calibration completes from the other 19, names the one with its reason, and its lens
    matches the truth."""
    from circlecal import calibrate
    from circlecal.calibration.mono import model_difference, pixel_grid
    from circlecal.simulate.poses import look_at_pose
    from circlecal.simulate.scenes import calibration_views

    target = target_from_dict({"grid": GRIDS["4x11"]})
    camera = fisheye_camera(150)
    rng = np.random.default_rng(29)
    poses = calibration_views(target, camera, 19, (220, 320), (10, 50), rng, max_pan_deg=40)
    corner = target.centers.min(axis=0)
    poses.insert(7, look_at_pose(60, 0, 0, 0, look_at=tuple(corner)))
    images = [render(target, camera, R, t, RenderSettings(psf_sigma=0.8, read_noise=1.0,
                                                          supersample=4, seed=k)).image
              for k, (R, t) in enumerate(poses)]
    cal = calibrate(images, target, model="fisheye", jobs=2)
    assert len(cal.views) == 19 and "image 7" not in cal.views
    assert [s.image for s in cal.skipped_reasons] == ["image 7"]
    assert "could not be identified" in cal.skipped_reasons[0].reason or \
        "ambiguous" in cal.skipped_reasons[0].reason
    grid = pixel_grid(*camera.size, 16, 12)
    assert np.sqrt(np.nanmean(model_difference(camera, cal.camera, grid, True) ** 2)) < 0.1
