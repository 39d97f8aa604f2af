"""Warnings a user needs (issue 30): rational coefficients that cancel, a named model whose
residuals show structure (a tangential pattern under radial2, a rig camera whose RMS stands
out), and a jackknife that was not run, with why. Each warning is shown where it must
appear (in the result, the file and the command's text) and absent from a clean case.

The images are rendered with known truth: a left camera without tangential distortion (the
clean case for radial2) and a right camera with p1, p2 = 0.004, -0.003.
"""

import json
import shutil

import numpy as np
import pytest

import circlecal
from circlecal.api import _calibration_warnings
from circlecal.calibration.diagnostics import (
    CANCEL_SWING,
    jackknife_warning,
    rational_cancellation,
    rms_outliers,
)
from circlecal.calibration.mono import Calibration
from circlecal.camera import CameraModel
from circlecal.io import encode_image
from circlecal.rotations import axis_angle_matrix
from circlecal.simulate.render import RenderSettings, render
from circlecal.simulate.scenes import rig_views
from circlecal.targets import target_from_dict
from helpers import run

GRID = {"rows": 4, "cols": 11, "spacing": 20, "radius": 6, "layout": "asymmetric"}
LEFT = CameraModel(640, 480, 600, 600, 320.5, 240.5, 0, np.array([-0.1, 0.02]), "radial2")
RIGHT = CameraModel(640, 480, 605, 603, 318.5, 242.5, 0,
                    np.array([-0.12, 0.03, 0.003, -0.0022, 0.0]), "brown5")
#: the right camera with twice that tangential distortion: radial2 bends its poses beyond
#: the rig's agreement
STRONG = CameraModel(640, 480, 605, 603, 318.5, 242.5, 0,
                     np.array([-0.12, 0.03, 0.004, -0.003, 0.0]), "brown5")
FAST = {"psf_sigma": 0.7, "read_noise": 0.5, "supersample": 4}




@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """grid.json, left/0..5.png, right/0..5.png and strong/0..5.png: six moments of a
    two-camera rig (the right camera's lens, or one with twice its tangential distortion)."""
    d = tmp_path_factory.mktemp("warnings")
    target = target_from_dict({"grid": GRID})
    (d / "grid.json").write_text(json.dumps({"grid": GRID}))
    R = axis_angle_matrix(np.array([0.0, 1.0, 0.0]), np.radians(-4.0))
    T = np.array([-60.0, 0.5, 1.0])
    poses = rig_views(target, LEFT, RIGHT, R, T, 6, (550, 680), (15, 35),
                      np.random.default_rng(6))
    for side in ("left", "right", "strong"):
        (d / side).mkdir()
    for k, (Rv, tv) in enumerate(poses):
        for side, cam, RR, tt in (("left", LEFT, Rv, tv), ("right", RIGHT, R @ Rv, R @ tv + T),
                                  ("strong", STRONG, R @ Rv, R @ tv + T)):
            img = render(target, cam, RR, tt, RenderSettings(seed=k, **FAST)).image
            (d / side / f"{k}.png").write_bytes(encode_image(img, ".png"))
    return d


def _images(d, side, n=6):
    return [d / side / f"{k}.png" for k in range(n)]


# ---------------------------------------------------------------------- rational8
#: coefficients of the issue's size (k1 = -31 against k4, k3 = 733 against k6), with the
#: signs that keep the denominator positive (a vanishing one is refused by the fit itself)
ISSUE = CameraModel(640, 480, 600, 600, 319.5, 239.5, 0,
                    np.array([30.0, 0, 0, 0, 700.0, 30.4, 0, 702.0]), "rational8")


def test_cancelling_rational_coefficients_are_named():
    """Coefficients of the issue's size: each polynomial moves by tens within the views while
    the map moves by under 1 %."""
    w = rational_cancellation(ISSUE, 0.5)
    assert w is not None and "nearly cancel" in w and "k1, k2, k3 = 30, 0, 700" in w
    # the map is what the coefficients make of it: the same numbers beyond the views
    # (reach 0.05) move the polynomials too little to be a warning
    assert rational_cancellation(ISSUE, 0.05) is None


def test_an_honest_rational_lens_is_not_warned_of():
    """A wide lens whose denominator is real (OpenCV's typical k4 of the order of k1) moves
    its polynomials by less than the threshold; a lens whose ratio moves as much as its
    polynomials (no cancellation) is not warned of either."""
    wide = CameraModel(640, 480, 600, 600, 319.5, 239.5, 0,
                       np.array([0.8, 0.1, 0, 0, 0.0, 1.1, 0.2, 0.0]), "rational8")
    assert rational_cancellation(wide, 0.6) is None
    strong = CameraModel(640, 480, 600, 600, 319.5, 239.5, 0,
                         np.array([-3.5, 0, 0, 0, 0, 0, 0, 0]), "rational8")
    r2 = 0.8 ** 2
    assert abs(strong.dist[0]) * r2 > CANCEL_SWING  # it swings, but nothing cancels it
    assert rational_cancellation(strong, 0.8) is None


def test_the_warning_reaches_the_calibration_and_its_file(scene, tmp_path):
    cal = circlecal.calibrate(_images(scene, "left"), scene / "grid.json", model="brown5",
                              jobs=1)
    assert not any("cancel" in w for w in _calibration_warnings(cal))
    fake = Calibration(**{**cal.__dict__, "camera": ISSUE})
    warnings = _calibration_warnings(fake)
    assert any("nearly cancel" in w for w in warnings), warnings


# ---------------------------------------------------------------------- named models
def test_radial2_on_a_lens_with_tangential_distortion_is_warned_of(scene, tmp_path, capsys):
    out = tmp_path / "right.json"
    rc, text, err = run(capsys, "calibrate", *_images(scene, "right"), "--target",
                        scene / "grid.json", "--model", "radial2", "-o", out, "--quiet",
                        "--jobs", "1")
    assert rc == 0, err
    assert "warning: the residuals of radial2 show a tangential pattern" in text
    doc = json.loads(out.read_text())
    assert any("tangential pattern" in w for w in doc["warnings"])
    # the same lens under brown5 fits the pattern: no warning
    cal = circlecal.calibrate(_images(scene, "right"), scene / "grid.json", model="brown5",
                              jobs=1)
    assert not any("tangential" in w for w in cal.warnings), cal.warnings


def test_radial2_on_a_radial_lens_gives_no_warning(scene, tmp_path, capsys):
    """The clean case: a radial2 lens under radial2, six views: no warning, the jackknife
    run and trusted."""
    out = tmp_path / "left.json"
    rc, text, err = run(capsys, "calibrate", *_images(scene, "left"), "--target",
                        scene / "grid.json", "--model", "radial2", "-o", out, "--quiet",
                        "--jobs", "1")
    assert rc == 0, err
    assert "warning" not in text, text
    doc = json.loads(out.read_text())
    assert "warnings" not in doc
    assert doc["uncertainty"]["trusted"] == "jackknife"
    assert "jackknife_not_run" not in doc["uncertainty"]


def test_a_rig_camera_under_a_model_too_simple_is_warned_of(scene, tmp_path, capsys):
    """rig --model radial2 with the tangential lens as the second camera: its own
    calibration's tangential pattern is a warning in the text and the file, the other
    camera's is not."""
    out = tmp_path / "rig.json"
    rc, text, err = run(capsys, "rig", "--camera", scene / "left", "--camera",
                        scene / "right", "--target", scene / "grid.json", "--model", "radial2",
                        "--board", "flat", "-o", out, "--quiet", "--jobs", "1")
    assert rc == 0, err
    assert "warning: right camera: the residuals of radial2 show a tangential pattern" in text
    assert "warning: left camera" not in text
    notes = json.loads(out.read_text())["notes"]
    assert any(n.startswith("warning: right camera: the residuals of radial2") for n in notes)
    assert not any(n.startswith("warning: left") for n in notes)


def _line_rig(tangential):
    """Exact views of a three-camera line rig whose third camera has tangential distortion
    ``tangential`` (p1, p2) and the others none."""
    from dataclasses import replace as copy

    from circlecal.simulate.rigs import rig_scene
    from helpers import exact_rig_views

    grid = target_from_dict({"grid": GRID})
    scene = rig_scene("line", grid, 8, np.random.default_rng(4))
    cams = [CameraModel(c.width, c.height, c.fx, c.fy, c.cx, c.cy, 0.0,
                        np.array([c.dist[0], c.dist[1], *(tangential if k == 2 else (0, 0))]))
            for k, c in enumerate(scene.cameras)]
    return exact_rig_views(copy(scene, cameras=cams), grid, seed=3), grid


def test_a_rig_camera_whose_rms_stands_out_is_named():
    """The issue's case: radial2 for a camera with tangential distortion, in a rig of three:
    its RMS is several times the others' and the notes say so; the clean rig says
    nothing."""
    views, grid = _line_rig((0.004, -0.003))
    res = circlecal.calibrate_rig(views, grid, model="radial2", board="flat", jobs=1)
    rms = res.camera_rms_px()
    assert rms[2] > 2.5 * np.median(rms[:2])
    [w] = [n for n in res.notes if n.startswith("warning: camera")]
    assert w.startswith("warning: camera cam2: its fit RMS")
    assert any(n.startswith("warning: cam2 camera: the residuals of radial2") for n in res.notes)
    assert not any(n.startswith(("warning: cam0", "warning: cam1")) for n in res.notes)
    views, grid = _line_rig((0.0, 0.0))
    clean = circlecal.calibrate_rig(views, grid, model="radial2", board="flat", jobs=1)
    assert not any(n.startswith("warning") for n in clean.notes), clean.notes


def test_a_model_too_simple_is_not_taken_for_mis_ordered_lists(scene, tmp_path, capsys):
    """radial2 on the stronger tangential lens bends every pose a little: the refusal names
    that cause, not the order of the lists (issue 30's misdiagnosis)."""
    out = tmp_path / "rig.json"
    rc, _, err = run(capsys, "rig", "--camera", scene / "left", "--camera", scene / "strong",
                     "--target", scene / "grid.json", "--model", "radial2", "--board", "flat",
                     "-o", out, "--quiet", "--jobs", "1")
    lines = err.strip().splitlines()
    assert rc == 1 and len(lines) == 1, err
    assert "slightly, as a lens model that cannot fit a camera bends each pose" in lines[0]
    assert "the strong camera's pose fits" in lines[0] and "same order" not in lines[0]
    assert not out.exists()


def test_rms_outliers_compare_with_the_others_median():
    assert rms_outliers(["a", "b", "c", "d"], np.array([0.02, 0.03, 0.025, 0.024])) == []
    [w] = rms_outliers(["a", "b"], np.array([0.02, 0.09]))
    assert w.startswith("camera b: its fit RMS 0.0900 px is 4.5x")
    # a camera without residuals (NaN) is neither named nor counted
    assert rms_outliers(["a", "b", "c"], np.array([0.02, np.nan, 0.021])) == []


# ---------------------------------------------------------------------- the jackknife
def test_a_jackknife_not_run_says_so_and_why(scene, tmp_path, capsys):
    """Five views: the jackknife cannot run; the text, the warnings and the file say so,
    and the file's trust is the covariance's, with the reason beside it."""
    out = tmp_path / "five.json"
    rc, text, err = run(capsys, "calibrate", *_images(scene, "left", 5), "--target",
                        scene / "grid.json", "--model", "brown5", "-o", out, "--quiet",
                        "--jobs", "1")
    assert rc == 0, err
    assert "jackknife not run: 5 views; it needs 6 or more" in text
    assert "warning: the jackknife was not run (5 views" in text
    doc = json.loads(out.read_text())
    assert doc["uncertainty"]["trusted"] == "covariance"
    assert doc["uncertainty"]["jackknife_not_run"] == "5 views; it needs 6 or more"
    assert any(w.startswith("the jackknife was not run") for w in doc["warnings"])
    # read back, the reason stays
    assert Calibration.load(out).jackknife_missing == "5 views; it needs 6 or more"


def test_a_jackknife_whose_folds_fail_says_why(scene, monkeypatch):
    """A named model the folds' fewer views cannot fit (the issue's rational8): the
    calibration stands, its reason names the failed refits."""
    from circlecal.calibration import selection
    from circlecal.errors import InputError

    def refuse(*args, **kwargs):
        raise InputError("no lens model could be fitted to every fold of these views: "
                         "rational8: failed in 2 folds (diverged)")

    monkeypatch.setattr(selection, "select_model", refuse)
    cal = circlecal.calibrate(_images(scene, "left"), scene / "grid.json", model="brown5",
                              jobs=1)
    assert cal.jackknife is None and cal.trusted_uncertainty == "covariance"
    assert cal.jackknife_missing.startswith("brown5 could not be refitted without each fold")
    assert "failed in 2 folds" in cal.jackknife_missing
    assert jackknife_warning(cal.jackknife_missing) in cal.warnings
    assert cal.to_document()["uncertainty"]["jackknife_not_run"] == cal.jackknife_missing


def test_a_rig_of_the_same_images_twice_in_a_folder(scene, tmp_path, capsys):
    """Duplicates in a rig camera's folder (issue 30): the same file content under a second
    name is counted once, and reported, as calibrate does."""
    for side in ("left", "right"):
        shutil.copytree(scene / side, tmp_path / side)
    shutil.copy(tmp_path / "left" / "2.png", tmp_path / "left" / "9.png")
    shutil.copy(tmp_path / "right" / "2.png", tmp_path / "right" / "9.png")
    out = tmp_path / "rig.json"
    rc, text, err = run(capsys, "rig", "--camera", tmp_path / "left", "--camera",
                        tmp_path / "right", "--target", scene / "grid.json", "--model",
                        "brown5", "--board", "flat", "-o", out, "--quiet", "--jobs", "1")
    assert rc == 0, err
    assert "rig of 2 cameras calibrated from 6 moments" in text, text
    assert ("counted once (the same view as an earlier image of the camera): "
            "left@9.png = left@2.png, right@9.png = right@2.png") in text
    assert "counted once" in text and "9.png" in text
    doc = json.loads(out.read_text())
    assert "9" not in [m.split(".")[0] for m in doc.get("moments", [])]
    assert any("counted once" in n and "9.png" in n for n in doc["notes"])
