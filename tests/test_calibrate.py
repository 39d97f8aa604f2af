"""Calibration: closed forms, bundle adjustment, bias-free observations, exports, errors."""

import json
import re

import cv2
import numpy as np
import pytest
import yaml

from circlecal.calibration.bundle import bundle_adjust
from circlecal.calibration.mono import (
    CalibrationOptions,
    CalibrationView,
    calibrate,
    holdout,
    model_difference,
    projection_uncertainty,
)
from circlecal.calibration.zhang import (
    intrinsics_general,
    intrinsics_known_center,
)
from circlecal.camera import CameraModel, project
from circlecal.cli import main
from circlecal.conics import fit_ellipse_direct
from circlecal.errors import InputError
from circlecal.exports import opencv_yaml, ros_camera_info
from circlecal.io import encode_image, read_camera
from circlecal.rotations import rotation_vector
from circlecal.simulate.render import RenderSettings, render
from circlecal.simulate.scenes import calibration_views, exact_edge_points
from circlecal.targets import load_target, target_from_dict
from helpers import GRID, TRUE, exact_views

_views = exact_views


def _homography(K, R, t):
    return K @ np.column_stack([R[:, 0], R[:, 1], t])


def test_zhang_closed_forms_are_exact_on_exact_homographies():
    K = TRUE.K
    poses = calibration_views(GRID, TRUE, 5, (400, 700), (15, 45), np.random.default_rng(1))
    Hs = [_homography(K, R, t) for R, t in poses]
    assert np.allclose(intrinsics_general(Hs), K, atol=1e-6)
    assert np.allclose(intrinsics_known_center(Hs, K[0, 2], K[1, 2]), K, atol=1e-6)
    Ks = np.diag([1200.0, 1200.0, 1.0])
    Ks[:2, 2] = K[:2, 2]
    one = [_homography(Ks, *poses[0])]
    assert np.allclose(intrinsics_known_center(one, K[0, 2], K[1, 2], square=True), Ks,
                       atol=1e-6)
    # a fronto-parallel view does not determine f
    R0 = np.diag([1.0, -1.0, -1.0])
    with pytest.raises(InputError):
        intrinsics_known_center([_homography(Ks, R0, np.array([0, 0, 500.0]))], K[0, 2],
                                K[1, 2], square=True)


@pytest.mark.slow
def test_bundle_adjustment_converges_from_a_perturbed_start():
    rng = np.random.default_rng(2)
    poses = calibration_views(GRID, TRUE, 8, (400, 700), (15, 45), rng)
    obj = [GRID.points3d] * len(poses)
    img = [project(TRUE, GRID.points3d, rotation_vector(R), t) for R, t in poses]
    start = CameraModel(1280, 960, 1150, 1150, 630, 470, 0, np.zeros(8), "brown5")
    rv = np.array([rotation_vector(R) + 0.01 for R, _ in poses])
    tv = np.array([t + 5.0 for _, t in poses])
    res = bundle_adjust(start, rv, tv, obj, img, ("fx", "fy", "cx", "cy", "k1", "k2", "p1",
                                                   "p2", "k3"))
    assert res.rms_px < 1e-6
    assert np.allclose(res.camera.intrinsics, TRUE.intrinsics, atol=1e-5)
    assert np.nanmax(model_difference(TRUE, res.camera)) < 1e-5


@pytest.mark.slow
def test_fixed_and_tied_parameters_are_respected():
    views, _ = _views(TRUE, n=6)
    cal = calibrate(views, 1280, 960, CalibrationOptions(model="brown5", fix=("k3", "p1"),
                                                         tie_fxfy=True))
    assert cal.camera.dist[4] == 0.0 and cal.camera.dist[2] == 0.0
    assert cal.camera.fx == cal.camera.fy
    assert "k3" not in cal.bundle.free and "fy" not in cal.bundle.free
    assert set(cal.std) >= {"fx", "fy", "cx", "cy", "k1", "k2", "p2"}


@pytest.mark.slow
def test_bias_free_calibration_recovers_the_truth_and_conic_centers_do_not():
    views, poses = _views(TRUE, n=10)
    exact = calibrate(views, 1280, 960, CalibrationOptions(model="brown5", fix=("k3",)))
    conic = calibrate(views, 1280, 960, CalibrationOptions(model="brown5", fix=("k3",),
                                                           centers="conic-center"))
    d_exact = model_difference(TRUE, exact.camera)
    d_conic = model_difference(TRUE, conic.camera)
    assert np.nanmax(d_exact) < 2e-3
    assert abs(exact.camera.fx - TRUE.fx) < 2e-3
    assert np.nanmax(d_conic) > 10 * np.nanmax(d_exact)  # the bias the conic centres carry
    assert exact.rounds >= 2 and exact.moves_px[-1] < 1e-3
    for (_, t), tv in zip(poses, exact.tvecs):
        assert np.linalg.norm(tv - t) < 0.05


@pytest.mark.slow
def test_standard_deviations_match_the_spread_of_noisy_calibrations():
    # the same poses with 12 noise draws: reported sigma vs the observed scatter of fx
    _, poses = _views(TRUE, n=8, seed=3)
    fx, sd = [], []
    for s in range(12):
        rng = np.random.default_rng(100 + s)
        views = []
        for k, (R, t) in enumerate(poses):
            edges = exact_edge_points(GRID, TRUE, R, t, noise_px=0.05, rng=rng)
            views.append(CalibrationView(f"v{k}", list(GRID.ids), GRID.points3d, edges,
                                         [np.ones(len(e)) for e in edges],
                                         [fit_ellipse_direct(e) for e in edges]))
        cal = calibrate(views, 1280, 960, CalibrationOptions(model="brown5", fix=("k3",)))
        fx.append(cal.camera.fx - TRUE.fx)
        sd.append(cal.std["fx"])
    z = np.array(fx) / np.array(sd)
    assert 0.4 < np.sqrt(np.mean(z**2)) < 2.5


def test_single_view_with_a_known_focal_length_solves_the_pose():
    cam = CameraModel(1024, 768, 1577, 1577, 511.5, 383.5, model="pinhole")
    cumcm = load_target("cumcm2008")
    views, poses = _views(cam, n=1, target=cumcm, tilt=(30, 30))
    cal = calibrate(views, 1024, 768, CalibrationOptions(model="pinhole", focal=1577.0))
    assert cal.bundle.free == ()
    assert np.linalg.norm(cal.tvecs[0] - poses[0][1]) < 1e-3
    # without the focal length, fx = fy and a fixed principal point still give f from one view
    cal2 = calibrate(views, 1024, 768, CalibrationOptions(model="pinhole", tie_fxfy=True,
                                                          principal_point=(511.5, 383.5)))
    assert abs(cal2.camera.fx - 1577) < 0.01


def test_underdetermined_problems_fail_clearly():
    cumcm = load_target("cumcm2008")
    cam = CameraModel(1024, 768, 1577, 1577, 511.5, 383.5, model="pinhole")
    views, _ = _views(cam, n=1, target=cumcm, tilt=(30, 30))
    with pytest.raises(InputError, match="too few views"):
        calibrate(views, 1024, 768, CalibrationOptions(model="rational8"))
    two = views + _views(cam, n=1, seed=5, target=cumcm, tilt=(30, 30))[0]
    with pytest.raises(InputError, match="underdetermined"):  # 20 residuals, 24 unknowns
        calibrate(two, 1024, 768, CalibrationOptions(model="rational8"))
    # fronto-parallel views do not determine the focal length: a degenerate geometry
    R0 = np.diag([1.0, -1.0, -1.0])
    flat = []
    for k, d in enumerate((400.0, 600.0)):
        t = np.array([-75.0, 62.0, d])
        edges = exact_edge_points(GRID, TRUE.without_distortion(), R0, t)
        flat.append(CalibrationView(f"f{k}", list(GRID.ids), GRID.points3d, edges,
                                    [np.ones(len(e)) for e in edges],
                                    [fit_ellipse_direct(e) for e in edges]))
    with pytest.raises(InputError, match=r"degenerate|determine|not physical"):
        calibrate(flat, 1280, 960, CalibrationOptions(model="pinhole"))


@pytest.mark.slow
def test_global_search_reaches_the_same_calibration():
    views, _ = _views(TRUE, n=4)
    opt = dict(model="brown5", fix=("k3",))
    closed = calibrate(views, 1280, 960, CalibrationOptions(**opt))
    glob = calibrate(views, 1280, 960, CalibrationOptions(**opt, global_search=True))
    assert glob.init.startswith("differential evolution")
    assert np.nanmax(model_difference(closed.camera, glob.camera)) < 1e-4


@pytest.mark.slow
def test_projection_uncertainty_and_holdout():
    views, _ = _views(TRUE, n=8, noise=0.05)
    opt = CalibrationOptions(model="brown5", fix=("k3",))
    cal = calibrate(views, 1280, 960, opt)
    px = np.array([[640.0, 480.0], [20.0, 20.0]])
    unc = projection_uncertainty(cal, px)
    assert np.all(np.isfinite(unc)) and np.all(unc > 0)
    assert unc[1] > unc[0]  # the corner is extrapolated, the centre is not
    held = holdout(views, 1280, 960, 2, opt, cal)
    assert len(held.left_out) == 2
    assert 0 < held.rms_px <= held.max_px < 0.5


def test_exports_read_back():
    cam = CameraModel(1280, 960, 1200.123456789, 1199.5, 640.25, 480.75, 0,
                      np.array([-0.25, 0.1, 0.001, -0.0005, 0.01]), "brown5")
    text = opencv_yaml(cam, 0.0123)
    fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    assert np.array_equal(fs.getNode("camera_matrix").mat(), cam.K)
    assert np.array_equal(fs.getNode("distortion_coefficients").mat().ravel(), cam.dist[:5])
    assert fs.getNode("image_width").real() == 1280
    ros = yaml.safe_load(ros_camera_info(cam, "left cam"))
    assert ros["distortion_model"] == "plumb_bob"
    assert ros["camera_matrix"]["data"] == cam.K.ravel().tolist()
    assert len(ros["projection_matrix"]["data"]) == 12
    cam8 = CameraModel(1280, 960, 1200, 1200, 640, 480, 0, np.arange(1, 9) * 1e-3, "rational8")
    assert yaml.safe_load(ros_camera_info(cam8))["distortion_model"] == "rational_polynomial"


@pytest.fixture(scope="module")
def rendered_set(tmp_path_factory):
    """Four rendered views of a small grid with distortion, written as PNG files."""
    d = tmp_path_factory.mktemp("calib")
    cam = CameraModel(640, 480, 600, 600, 320.5, 240.5, 0, np.array([-0.2, 0.05]), "radial2")
    grid = target_from_dict({"grid": {"rows": 5, "cols": 6, "spacing": 20, "radius": 6,
                                      "layout": "symmetric"}})
    spec = d / "grid.json"
    spec.write_text(json.dumps({"grid": {"rows": 5, "cols": 6, "spacing": 20, "radius": 6,
                                         "layout": "symmetric"}}))
    poses = calibration_views(grid, cam, 5, (300, 420), (20, 40), np.random.default_rng(4))
    paths = []
    for k, (R, t) in enumerate(poses):
        img = render(grid, cam, R, t, RenderSettings(psf_sigma=0.7, read_noise=0.5, seed=k))
        p = d / f"view{k}.png"
        p.write_bytes(encode_image(img.image, ".png"))
        paths.append(str(p))
    return d, cam, str(spec), paths


@pytest.mark.slow
def test_cli_calibrate_on_rendered_images(rendered_set, capsys):
    d, cam, spec, paths = rendered_set
    out = d / "cam.json"
    assert main(["calibrate", *paths, "--target", spec, "-o", str(out), "--model", "radial2",
                 "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "fx =" in text and "RMS" in text
    got = read_camera(out)
    assert abs(got.fx - cam.fx) < 0.5 and abs(got.dist[0] - cam.dist[0]) < 0.005
    doc = json.loads(out.read_text())
    assert doc["schema"] == "circlecal.camera/1" and len(doc["views"]) == len(paths)
    assert set(doc["std"]) >= {"fx", "fy", "cx", "cy", "k1", "k2"}
    yml = d / "cam.yaml"
    assert main(["calibrate", *paths, "--target", spec, "-o", str(yml), "--model", "radial2",
                 "--quiet"]) == 0
    fs = cv2.FileStorage(str(yml), cv2.FILE_STORAGE_READ)
    assert np.allclose(fs.getNode("camera_matrix").mat(), got.K)


@pytest.mark.slow
def test_cli_calibrate_jobs_give_the_same_camera_file(rendered_set, tmp_path, capsys):
    """Detection in 2 worker processes or in this one: the same CAMERA.json, byte for byte
    but for the time it took; and no progress bar when stderr is no terminal."""
    _, _, spec, paths = rendered_set
    docs = []
    for jobs in ("1", "2"):
        out = tmp_path / f"cam{jobs}.json"
        assert main(["calibrate", *paths, "--target", spec, "-o", str(out), "--model",
                     "radial2", "--jobs", jobs]) == 0
        assert capsys.readouterr().err == ""
        doc = json.loads(out.read_text())
        doc.pop("seconds", None)
        docs.append(doc)
    assert docs[0] == docs[1]
    assert main(["calibrate", *paths, "--target", spec, "-o", str(tmp_path / "x.json"),
                 "--jobs", "0"]) != 0
    assert "--jobs" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_calibrate_errors_write_nothing(rendered_set, tmp_path, capsys):
    _, _, spec, paths = rendered_set
    small = tmp_path / "small.png"
    small.write_bytes(encode_image(np.full((100, 120), 200, np.uint8), ".png"))
    blank = tmp_path / "blank.png"
    blank.write_bytes(encode_image(np.full((480, 640), 200, np.uint8), ".png"))
    out = tmp_path / "cam.json"
    cases = [
        ([*paths, str(small)], "120x100"),
        ([*paths, str(blank), "--strict"], "blank.png: no target in view"),
        (paths[:1], "at least 4 views"),  # --model auto needs views to leave out
    ]
    for images, msg in cases:
        capsys.readouterr()
        rc = main(["calibrate", *images, "--target", spec, "-o", str(out), "--quiet"])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc != 0 and len(err) == 1 and err[0].startswith("circlecal: error:")
        assert re.search(msg, err[0])
        assert not out.exists()
    assert main(["calibrate", paths[0], "--target", spec, "-o", str(out), "--model", "brown5",
                 "--quiet"]) == 1
    assert "too few views" in capsys.readouterr().err
    # the blank image is skipped and named with its reason (--skip-missing, the old switch of
    # that default, is accepted and changes nothing)
    assert main(["calibrate", *paths, str(blank), "--target", spec, "-o", str(out),
                 "--model", "radial2", "--skip-missing", "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "skipped 1 image" in printed and "blank.png: no target in view" in printed


@pytest.mark.slow
def test_boofcv_real_photos_match_the_reference(shared_data):
    """The 9 real photos of BoofCV's asymmetric grid: fx within 1% of BoofCV's 702.3 px."""
    from circlecal.detection.pipeline import detect_target
    from circlecal.io import read_image

    folder = shared_data / "boofcv-circle-asym"
    target = target_from_dict({"grid": {"rows": 5, "cols": 4, "spacing": 30, "radius": 10,
                                        "layout": "asymmetric"}})
    views = []
    for p in sorted(folder.glob("image*.jpg")):
        det = detect_target(read_image(p), target)
        assert len(det.ids) == 20
        views.append(CalibrationView.from_detection(p.name, det, target))
    cal = calibrate(views, 640, 480, CalibrationOptions(model="radial2"))
    assert abs(cal.camera.fx / 702.3106 - 1) < 0.01
    assert abs(cal.camera.dist[0] - (-0.27317)) < 0.01
    assert cal.rms_px < 0.3


@pytest.mark.slow
def test_auto_chooses_the_lens_family_by_held_out_evidence():
    """Views of a lens with tangential distortion: pinhole and radial2 predict left-out views
    worse than brown5, so auto picks brown5 (or rational8 if it is as good within a standard
    error), and the choice and its table are recorded."""
    import circlecal

    views, _ = exact_views(TRUE, n=8, noise=0.03, seed=2)
    cal = circlecal.calibrate(views, GRID, jobs=2)
    sel = cal.model_selection
    assert sel is not None and sel.chosen in ("brown5", "rational8")
    ev = {e.model: e for e in sel.candidates}
    # pinhole fits all views over PRUNE_RATIO times worse: not judged on folds, and named
    assert not ev["pinhole"].judged and np.isnan(ev["pinhole"].heldout_rms_px)
    assert ev["pinhole"].fit_rms_px > 10 * ev["brown5"].fit_rms_px
    assert "pinhole" in sel.reason and "not judged on folds" in sel.table()
    assert ev["brown5"].judged and ev["rational8"].judged
    # radial2's fit is judged or pruned; either way it predicts worse than brown5
    if ev["radial2"].judged:
        assert ev["radial2"].heldout_rms_px > ev["brown5"].heldout_rms_px + \
            ev["brown5"].heldout_se_px
    else:
        assert ev["radial2"].fit_rms_px > 2 * ev["brown5"].fit_rms_px
    assert cal.camera.model == sel.chosen and sel.chosen in sel.table()
    assert np.abs(cal.camera.dist[:4] - TRUE.dist[:4]).max() < 0.01
    # too few views to leave any out: refused, not guessed
    with pytest.raises(InputError, match="at least 4 views"):
        circlecal.calibrate(views[:3], GRID)


@pytest.mark.slow
def test_pruning_checks_its_premise(monkeypatch):
    """Pruned by the fit alone, a model whose fit is near the judged models' held-out error is
    judged on its folds after all: with every model but the best-fitting one pruned, the
    choice is the one made without pruning, and a model far off stays pruned."""
    from circlecal.calibration import selection
    from circlecal.calibration.mono import CalibrationOptions

    views, _ = exact_views(TRUE, n=8, noise=0.03, seed=2)
    opts = CalibrationOptions()
    full = selection.select_model(views, TRUE.width, TRUE.height, opts, jobs=2)
    monkeypatch.setattr(selection, "PRUNE_RATIO", 1.0)
    tight = selection.select_model(views, TRUE.width, TRUE.height, opts, jobs=2)
    assert tight.chosen == full.chosen
    ev = {e.model: e for e in tight.candidates}
    assert ev["brown5"].judged and ev["rational8"].judged and not ev["pinhole"].judged
    for a, b in zip(full.candidates, tight.candidates):
        if a.judged and b.judged:  # the same folds give the same evidence
            assert a.heldout_rms_px == pytest.approx(b.heldout_rms_px, rel=1e-9, nan_ok=True)


def test_a_fit_that_folds_over_at_its_own_edge_points_is_not_invertible():
    """A rational8 fit whose numerator and denominator nearly cancel (fitted by auto to six
    views of one camera of a three-camera rig, which then could not solve its poses) folds
    over inside the image: some pixels there have no ray. _inverts says so for views holding
    such pixels, and not for the same views under a brown5 camera; the flag is stored, read
    back and named in the table."""
    import json
    from dataclasses import replace

    import circlecal
    from circlecal.calibration.mono import CalibrationView
    from circlecal.calibration.selection import ModelEvidence, ModelSelection, _inverts
    from circlecal.camera import undistort
    from circlecal.exports import calibration_document, calibration_from_document

    folded = CameraModel(1280, 960, 1199.26, 1210.29, 635.93, 475.57, 0.0,
                         np.array([-41.5637, 420.0275, 0.00085, 0.00082, 248.3402, -41.3795,
                                   412.2644, 330.1139]), model="rational8")
    u, v = np.meshgrid(np.linspace(0, 1279, 129), np.linspace(0, 959, 97))
    grid = np.c_[u.ravel(), v.ravel()]
    bad = grid[~undistort(folded, grid)[1]]
    assert len(bad)  # the model folds over somewhere inside the image

    def view(points):
        return CalibrationView("v", ["a"], np.zeros((1, 3)), [points], [np.ones(len(points))],
                               [np.eye(3)])

    ring = bad[0] + 3.0 * np.c_[np.cos(np.linspace(0, 6.2, 40)), np.sin(np.linspace(0, 6.2, 40))]
    holding = [view(np.vstack([ring, bad[:1]])), view(grid[:50])]
    assert not _inverts(folded, holding)
    brown = CameraModel(1280, 960, 1199.26, 1210.29, 635.93, 475.57, 0.0,
                        np.array([-0.184, 0.132, 0.001, 0.001, -0.101]))
    assert _inverts(brown, holding)
    views, _ = exact_views(TRUE, n=5, noise=0.02)
    cal = circlecal.calibrate(views, GRID, model="brown5")
    sel = ModelSelection([ModelEvidence("brown5", 0.02, 0.03, 0.002, 0.01),
                          ModelEvidence("rational8", 0.02, 0.03, 0.002, 0.005,
                                        invertible=False)],
                         "brown5", "brown5 predicts left-out views best", 5)
    back = calibration_from_document(json.loads(json.dumps(
        calibration_document(replace(cal, model_selection=sel)))))
    assert not back.model_selection.candidates[1].invertible
    assert back.model_selection.candidates[0].invertible
    assert "not invertible" in back.model_selection.table()


def test_a_model_the_views_do_not_determine_is_stored_and_reported():
    """A candidate that failed in some folds: not chosen, written as null, read back, and
    named in the table."""
    import json

    import circlecal
    from circlecal.calibration.selection import ModelEvidence, ModelSelection

    views, _ = exact_views(TRUE, n=5, noise=0.02)
    cal = circlecal.calibrate(views, GRID, model="brown5")
    sel = ModelSelection([ModelEvidence("brown5", 0.02, 0.03, 0.002, 0.01),
                          ModelEvidence("rational8", np.nan, np.nan, np.nan, np.nan, 3)],
                         "brown5", "brown5 predicts left-out views best", 5)
    from dataclasses import replace

    from circlecal.exports import calibration_document, calibration_from_document

    doc = calibration_document(replace(cal, model_selection=sel))
    assert doc["model_selection"]["candidates"][1]["heldout_rms_px"] is None
    back = calibration_from_document(json.loads(json.dumps(doc)))
    assert back.model_selection.candidates[1].failed_folds == 3
    assert "not determined" in back.model_selection.table()
    # a model not judged on folds is stored as such and read back
    sel = replace(sel, candidates=[*sel.candidates, ModelEvidence("pinhole", 0.9, np.nan,
                                                                  np.nan, np.nan, judged=False)])
    back = calibration_from_document(json.loads(json.dumps(
        calibration_document(replace(cal, model_selection=sel)))))
    assert not back.model_selection.candidates[2].judged
    assert "not judged on folds" in back.model_selection.table()
