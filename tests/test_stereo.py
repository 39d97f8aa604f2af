"""Rig calibration (three methods), E and F, triangulation, and the stereo/locate CLI."""

import json

import numpy as np
import pytest
from scipy.optimize import least_squares

from circlecal.calibration.mono import CalibrationView
from circlecal.calibration.stereo import average_rotations, calibrate_rig
from circlecal.camera import CameraModel, project, undistort_pixels
from circlecal.cli import main
from circlecal.conics import fit_ellipse_direct
from circlecal.errors import InputError
from circlecal.exports import rig_document
from circlecal.io import encode_image, json_dumps
from circlecal.rotations import axis_angle_matrix, rotation_angle_deg, rotation_vector
from circlecal.simulate.render import RenderSettings, render
from circlecal.simulate.scenes import exact_edge_points, rig_views
from circlecal.targets import load_target, target_from_dict
from circlecal.triangulate import Rig, locate

LEFT = CameraModel(1280, 960, 1200, 1200, 640.5, 480.5, 0,
                   np.array([-0.25, 0.1, 0.001, -0.0005]))
RIGHT = CameraModel(1280, 960, 1190, 1192, 630.5, 470.5, 0,
                    np.array([-0.2, 0.08, -0.0005, 0.0003]))
R_TRUE = axis_angle_matrix(np.array([0.1, 1.0, 0.05]), np.radians(3.0))
T_TRUE = np.array([-120.0, 1.5, -2.0])
GRID = target_from_dict({"grid": {"rows": 11, "cols": 4, "spacing": 20, "radius": 6,
                                  "layout": "asymmetric"}})


def _view(target, cam, R, t, name, noise, rng):
    e = exact_edge_points(target, cam, R, t, noise_px=noise, rng=rng)
    return CalibrationView(name, list(target.ids), target.points3d, e,
                           [np.ones(len(x)) for x in e], [fit_ellipse_direct(x) for x in e])


def _pairs(n=8, noise=0.02, seed=0, target=GRID, left=LEFT, right=RIGHT, R=R_TRUE, T=T_TRUE):
    rng = np.random.default_rng(seed)
    poses = rig_views(target, left, right, R, T, n, (450, 800), (10, 40), rng)
    return [(_view(target, left, Rv, tv, f"v{k}", noise, rng),
             _view(target, right, R @ Rv, R @ tv + T, f"v{k}", noise, rng))
            for k, (Rv, tv) in enumerate(poses)], poses


@pytest.fixture(scope="module")
def pairs():
    return _pairs()


def test_rotation_average_is_the_geodesic_mean():
    rng = np.random.default_rng(1)
    base = axis_angle_matrix(np.array([0.3, -0.2, 1.0]), 0.7)
    ws = rng.normal(0, 0.01, (20, 3))
    ws -= ws.mean(axis=0)  # perturbations that average to zero
    Rs = [base @ axis_angle_matrix(w / np.linalg.norm(w), np.linalg.norm(w)) for w in ws]
    assert rotation_angle_deg(average_rotations(Rs) @ base.T) < 1e-4


@pytest.mark.parametrize("method, rot_tol, t_tol", [
    ("joint", 0.0005, 0.005), ("composition", 0.002, 0.02), ("essential", 0.005, 0.05)])
def test_three_relative_pose_methods_against_the_truth(pairs, method, rot_tol, t_tol):
    res = calibrate_rig(LEFT, RIGHT, pairs[0], method=method)
    assert rotation_angle_deg(res.rig.R @ R_TRUE.T) < rot_tol
    assert np.linalg.norm(res.rig.T - T_TRUE) < t_tol
    assert res.rms_px < 0.05


@pytest.mark.slow
def test_joint_standard_deviations_are_consistent_with_errors():
    z = []
    for seed in range(6):
        res = calibrate_rig(LEFT, RIGHT, _pairs(n=6, noise=0.05, seed=10 + seed)[0])
        z.extend((res.rig.T - T_TRUE) / res.translation_std_mm)
    zr = np.sqrt(np.mean(np.square(z)))
    assert 0.3 < zr < 3.0


def test_essential_matrix_refuses_a_single_plane(pairs):
    with pytest.raises(InputError, match="one plane"):
        calibrate_rig(LEFT, RIGHT, pairs[0][:1], method="essential")
    # the default still works from one view pair and says why E was not used
    res = calibrate_rig(LEFT, RIGHT, pairs[0][:1], method="composition")
    assert "one plane" in res.failed["essential"] and "essential" not in res.compared


def test_essential_and_fundamental_matrices_hold_the_centers(pairs):
    res = calibrate_rig(LEFT, RIGHT, pairs[0][0:4])
    rig = res.rig
    _, poses = pairs
    for Rv, tv in poses[:4]:
        pl = project(LEFT, GRID.points3d, rotation_vector(Rv), tv)
        pr = project(RIGHT, GRID.points3d, rotation_vector(R_TRUE @ Rv), R_TRUE @ tv + T_TRUE)
        ul, _ = undistort_pixels(rig.left, pl)
        ur, _ = undistort_pixels(rig.right, pr)
        hl, hr = np.c_[ul, np.ones(len(ul))], np.c_[ur, np.ones(len(ur))]
        lines = hl @ rig.F.T  # epipolar lines in the right image
        dist = np.abs(np.sum(lines * hr, axis=1)) / np.hypot(lines[:, 0], lines[:, 1])
        assert dist.max() < 0.01  # px
        xl = (np.linalg.inv(rig.left.K) @ hl.T).T
        xr = (np.linalg.inv(rig.right.K) @ hr.T).T
        En = rig.E / np.linalg.norm(rig.T)  # unit baseline: the residual is an angle (rad)
        assert np.abs(np.sum(xr * (xl @ En.T), axis=1)).max() < 1e-5


def test_triangulation_recovers_known_points_and_is_optimal():
    rig = Rig(LEFT, RIGHT, R_TRUE, T_TRUE)
    rng = np.random.default_rng(3)
    X = np.column_stack([rng.uniform(-150, 150, 30), rng.uniform(-100, 100, 30),
                         rng.uniform(500, 1000, 30)])
    pl = project(LEFT, X)
    pr = project(RIGHT, X, rotation_vector(R_TRUE), T_TRUE)
    exact = locate(rig, pl, pr)
    assert np.abs(exact.points - X).max() < 1e-6
    assert exact.reprojection_left.max() < 1e-6
    # with noise: the optimal method beats the DLT on reprojection, and equals the
    # minimiser of the reprojection error in ideal pixels
    nl, nr = pl + rng.normal(0, 0.3, pl.shape), pr + rng.normal(0, 0.3, pr.shape)
    opt = locate(rig, nl, nr, sigma_px=0.3, method="optimal")
    lin = locate(rig, nl, nr, method="linear")
    ul, _ = undistort_pixels(LEFT, nl)
    ur, _ = undistort_pixels(RIGHT, nr)
    ideal_l, ideal_r = LEFT.without_distortion(), RIGHT.without_distortion()
    for k in range(len(X)):
        def res(p, k=k):
            return np.concatenate([project(ideal_l, p[None])[0] - ul[k],
                                   project(ideal_r, p[None], rotation_vector(R_TRUE),
                                           T_TRUE)[0] - ur[k]])
        gold = least_squares(res, lin.points[k], xtol=1e-14, ftol=1e-14).x
        assert np.linalg.norm(opt.points[k] - gold) < 1e-3
        assert np.sum(res(opt.points[k])**2) <= np.sum(res(lin.points[k])**2) + 1e-12
    # depth error grows with Z^2 as expected: dZ = Z^2 dd / (f B)
    sd_z = np.sqrt(opt.covariance[:, 2, 2])
    expect = X[:, 2] ** 2 * 0.3 * np.sqrt(2) / (1200 * 120)
    assert np.all(sd_z < 3 * expect) and np.all(sd_z > expect / 3)


def test_point_behind_a_camera_is_refused():
    rig = Rig(LEFT, RIGHT, R_TRUE, T_TRUE)
    # a negative disparity: the rays diverge and meet behind the cameras
    X = np.array([[0.0, 0.0, 700.0]])
    pl = project(LEFT, X)
    pr = project(RIGHT, X, rotation_vector(R_TRUE), T_TRUE)
    with pytest.raises(InputError, match="behind"):
        shift = np.array([300.0, 0.0])
        locate(rig, pl - shift, pr + shift)


def test_origin_problem_task4_two_cameras_one_view_each():
    # two cameras with the problem's image distance, each seeing the cumcm2008 target once
    cam = CameraModel(1024, 768, 1577, 1577, 511.5, 383.5, model="pinhole")
    cumcm = load_target("cumcm2008")
    R = axis_angle_matrix(np.array([0.0, 1.0, 0.0]), np.radians(-8.0))
    T = np.array([-150.0, 0.0, 10.0])
    pairs, _ = _pairs(n=1, noise=0.02, seed=4, target=cumcm, left=cam, right=cam, R=R, T=T)
    res = calibrate_rig(cam, cam, pairs, method="composition")
    assert rotation_angle_deg(res.rig.R @ R.T) < 0.05
    assert np.linalg.norm(res.rig.T - T) < 0.5
    joint = calibrate_rig(cam, cam, pairs, method="joint")
    assert rotation_angle_deg(joint.rig.R @ R.T) < 0.05


@pytest.fixture(scope="module")
def rendered_rig(tmp_path_factory):
    d = tmp_path_factory.mktemp("rig")
    left = CameraModel(640, 480, 600, 600, 320.5, 240.5, 0, np.array([-0.1, 0.02]), "radial2")
    right = CameraModel(640, 480, 605, 603, 318.5, 242.5, 0, np.array([-0.12, 0.03]),
                        "radial2")
    R = axis_angle_matrix(np.array([0.0, 1.0, 0.0]), np.radians(-4.0))
    T = np.array([-60.0, 0.5, 1.0])
    grid = {"rows": 5, "cols": 6, "spacing": 20, "radius": 6, "layout": "symmetric"}
    target = target_from_dict({"grid": grid})
    spec = d / "grid.json"
    spec.write_text(json.dumps({"grid": grid}))
    poses = rig_views(target, left, right, R, T, 5, (350, 500), (15, 35),
                      np.random.default_rng(6))
    lp, rp = [], []
    for k, (Rv, tv) in enumerate(poses):
        for cam, RR, tt, lst, side in ((left, Rv, tv, lp, "l"),
                                       (right, R @ Rv, R @ tv + T, rp, "r")):
            img = render(target, cam, RR, tt, RenderSettings(psf_sigma=0.7, read_noise=0.5,
                                                             seed=k)).image
            path = d / f"{side}{k}.png"
            path.write_bytes(encode_image(img, ".png"))
            lst.append(str(path))
    for side, cam in (("left", left), ("right", right)):
        (d / f"{side}.json").write_text(json_dumps(cam.to_dict()))
    return d, str(spec), lp, rp, left, right, R, T


@pytest.mark.slow
def test_cli_stereo_locate_rectify(rendered_rig, capsys):
    d, spec, lp, rp, left, right, R, T = rendered_rig
    out = d / "rig.json"
    assert main(["stereo", "--left", *lp, "--right", *rp, "--target", spec, "-o", str(out),
                 "--left-camera", str(d / "left.json"), "--right-camera",
                 str(d / "right.json"), "--quiet"]) == 0
    doc = json.loads(out.read_text())
    assert doc["schema"] == "circlecal.rig/1"
    assert rotation_angle_deg(np.array(doc["R"]) @ R.T) < 0.01
    assert np.linalg.norm(np.array(doc["T"]) - T) < 0.1
    assert set(doc["methods"]) >= {"joint", "composition"}
    capsys.readouterr()
    X = np.array([[10.0, -5.0, 420.0]])
    pl = project(left, X)[0]
    pr = project(right, X, rotation_vector(R), T)[0]
    assert main(["locate", str(out), "--left", f"{pl[0]},{pl[1]}", "--right",
                 f"{pr[0]},{pr[1]}", "--json"]) == 0
    got = json.loads(capsys.readouterr().out)["points"][0]
    assert np.linalg.norm(np.array(got["point_mm"]) - X[0]) < 0.5
    csv = d / "pts.csv"
    csv.write_text(f"xl,yl,xr,yr\n{pl[0]},{pl[1]},{pr[0]},{pr[1]}\n{pl[0]},{pl[1]},{pr[0]},"
                   f"{pr[1]}\n")
    assert main(["locate", str(out), "--csv", str(csv)]) == 0
    assert len(capsys.readouterr().out.strip().splitlines()) == 3
    assert main(["rectify", str(out), "-o", str(d), "--left", lp[0], "--right", rp[0]]) == 0
    maps = np.load(d / "rectify_maps.npz")
    assert maps["left_map_x"].shape == (480, 640)
    assert (d / "rectified_left.png").exists()
    # the rig report: pose tables, both cameras, the epipolar error and the rectified pair
    assert main(["report", str(out), "-o", str(d / "rig.html"), "--left", lp[0], "--right",
                 rp[0]]) == 0
    html = (d / "rig.html").read_text()
    assert "Epipolar error" in html and "Rectified pair" in html and "composition" in html
    assert html.count("data:image/png;base64,") == 6  # 2 distortion, 2 residual, epipolar, pair


@pytest.mark.slow
def test_cli_stereo_errors(rendered_rig, tmp_path, capsys):
    d, spec, lp, rp, *_ = rendered_rig
    out = tmp_path / "rig.json"
    blank = tmp_path / "blank.png"
    blank.write_bytes(encode_image(np.full((480, 640), 200, np.uint8), ".png"))
    capsys.readouterr()
    assert main(["stereo", "--left", *lp, "--right", *rp[:-1], "--target", spec, "-o",
                 str(out), "--quiet"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pairs" in err[0] and not out.exists()
    # a pair where the right camera misses the target is skipped, and said so
    assert main(["stereo", "--left", *lp, "--right", *rp[:-1], str(blank), "--target", spec,
                 "-o", str(out), "--left-camera", str(d / "left.json"), "--right-camera",
                 str(d / "right.json"), "--quiet"]) == 0
    assert "skipped" in capsys.readouterr().out
    # a point behind a camera
    bad = tmp_path / "bad.csv"
    bad.write_text("100,240,540,240\n")
    capsys.readouterr()
    assert main(["locate", str(out), "--csv", str(bad)]) == 1
    assert "behind" in capsys.readouterr().err


def test_rig_document_is_json(pairs):
    res = calibrate_rig(LEFT, RIGHT, pairs[0][:3])
    doc = json.loads(json_dumps(rig_document(res)))
    assert np.allclose(np.array(doc["E"]), res.rig.E)
    assert doc["rotation_std_deg"] > 0 and len(doc["translation_std_mm"]) == 3
