"""A view where the target cannot be identified never ends a batch (issue 29).

One rendered scene serves every test: a two-camera rig looking at a 4x11 asymmetric grid from
4 poses, and a fifth left image taken so close to the board's middle that only a few circles
are in view, whose place on the grid cannot be told (``steep.png``). calibrate, stereo and rig
leave it out, name it with its reason, and go on; ``--strict`` refuses it in one line; an
image that cannot be read is an error either way.
"""

import json
import re

import numpy as np
import pytest

import circlecal
from circlecal.camera import CameraModel
from circlecal.cli import main
from circlecal.detection.batch import SkippedImage, detect_one, skipped_summary
from circlecal.detection.pipeline import detect_target
from circlecal.errors import InputError, TargetNotFound, ViewRefused
from circlecal.exports import calibration_from_document
from circlecal.io import encode_image, json_dumps
from circlecal.rotations import axis_angle_matrix
from circlecal.simulate.poses import look_at_pose
from circlecal.simulate.render import RenderSettings, render
from circlecal.simulate.scenes import rig_views
from circlecal.targets import target_from_dict

GRID = {"rows": 4, "cols": 11, "spacing": 20, "radius": 6, "layout": "asymmetric"}
LEFT = CameraModel(640, 480, 600, 600, 320.5, 240.5, 0, np.array([-0.1, 0.02]), "radial2")
RIGHT = CameraModel(640, 480, 605, 603, 318.5, 242.5, 0, np.array([-0.12, 0.03]), "radial2")
#: the rendering's settings: supersampled 4x4 at the edges, enough for these tests and fast
FAST = {"psf_sigma": 0.7, "read_noise": 0.5, "supersample": 4}


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """Files of the scene: grid.json, left.json, right.json, l0..l3.png and r0..r4.png (4
    pairs and a fifth right image), steep.png (the left camera's fifth image: ambiguous) and
    trunc.png (a truncated PNG)."""
    d = tmp_path_factory.mktemp("skip")
    target = target_from_dict({"grid": GRID})
    (d / "grid.json").write_text(json.dumps({"grid": GRID}))
    R = axis_angle_matrix(np.array([0.0, 1.0, 0.0]), np.radians(-4.0))
    T = np.array([-60.0, 0.5, 1.0])
    poses = rig_views(target, LEFT, RIGHT, R, T, 5, (550, 680), (15, 35),
                      np.random.default_rng(6))
    for k, (Rv, tv) in enumerate(poses):
        sides = [("r", RIGHT, R @ Rv, R @ tv + T)] + ([("l", LEFT, Rv, tv)] if k < 4 else [])
        for side, cam, RR, tt in sides:
            img = render(target, cam, RR, tt, RenderSettings(seed=k, **FAST)).image
            (d / f"{side}{k}.png").write_bytes(encode_image(img, ".png"))
    # 90 mm from the middle of a 420 mm wide board: a few circles, far from every edge
    Rs, ts = look_at_pose(90, 0, 30, 0, look_at=tuple(target.centers.mean(axis=0)))
    img = render(target, LEFT, Rs, ts, RenderSettings(**FAST)).image
    (d / "steep.png").write_bytes(encode_image(img, ".png"))
    (d / "trunc.png").write_bytes((d / "l0.png").read_bytes()[:200])
    for side, cam in (("left", LEFT), ("right", RIGHT)):
        (d / f"{side}.json").write_text(json_dumps(cam.to_dict()))
    return d


def _left(d):
    return [str(d / f"l{k}.png") for k in range(4)]


def _right(d):
    return [str(d / f"r{k}.png") for k in range(5)]


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("circlecal: error: "), err
    return err[0]


# ---------------------------------------------------------------------- detection
def test_an_ambiguous_view_is_refused_as_a_view_not_as_bad_input(scene):
    """The refusal is a ViewRefused, a TargetNotFound: a batch keeps the reason and goes on;
    what is wrong with the input itself stays a plain InputError."""
    from circlecal.io import read_image

    target = target_from_dict({"grid": GRID})
    img = read_image(scene / "steep.png")
    with pytest.raises(ViewRefused, match="ambiguous") as info:
        detect_target(img, target)
    assert isinstance(info.value, TargetNotFound)
    got = detect_one(scene / "steep.png", target)
    assert got.view is None and got.name == "steep.png" and "ambiguous" in got.reason
    assert got.size == (640, 480)
    # an image too small to hold a target is the input's fault: an error, named
    with pytest.raises(InputError, match="tiny: the image is 10x10") as info:
        detect_one(np.zeros((10, 10), np.uint8), target, "tiny")
    assert not isinstance(info.value, TargetNotFound)


def test_detect_of_the_one_ambiguous_image_still_fails_in_one_line(scene, capsys):
    assert main(["detect", str(scene / "steep.png"), "--target", str(scene / "grid.json")]) == 1
    assert "ambiguous" in _one_error_line(capsys)


def test_the_summary_of_skipped_images_is_brief():
    many = [SkippedImage(f"v{k}.png", "no target in view") for k in range(5)]
    text = skipped_summary(many)
    assert text.startswith("5 images left out: v0.png (no target in view)")
    assert "v2.png" in text and "v3.png" not in text and text.endswith("and 2 more")
    assert skipped_summary([SkippedImage("a.png", "why", "left")]) == \
        "1 image left out: a.png (left camera) (why)"


# ---------------------------------------------------------------------- calibrate
def test_calibrate_leaves_out_the_ambiguous_view_and_names_it(scene, capsys):
    out = scene / "cam.json"
    images = [*_left(scene)[:2], str(scene / "steep.png"), *_left(scene)[2:]]
    assert main(["calibrate", *images, "--target", str(scene / "grid.json"), "-o", str(out),
                 "--model", "radial2", "--jobs", "1", "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert re.search(r"skipped 1 image .*\n\s+steep\.png: .*ambiguous \(\d+ placements fit\)",
                     printed)
    doc = json.loads(out.read_text())
    assert doc["skipped"] == ["steep.png"]  # names, as older readers expect
    [entry] = doc["skipped_reasons"]
    assert entry["image"] == "steep.png" and "partly visible" in entry["reason"]
    assert [v["image"] for v in doc["views"]] == [f"l{k}.png" for k in range(4)]
    assert abs(doc["K"][0][0] - LEFT.fx) < 1.0  # the calibration went on, and is right
    back = circlecal.Calibration.load(out)
    assert back.skipped == ["steep.png"] and back.skipped_reasons[0].image == "steep.png"
    assert "ambiguous" in back.skipped_reasons[0].reason
    # --skip-missing, the old switch of this default, changes nothing
    again = scene / "cam_skip.json"
    assert main(["calibrate", *images, "--target", str(scene / "grid.json"), "-o", str(again),
                 "--model", "radial2", "--jobs", "1", "--quiet", "--skip-missing"]) == 0
    assert json.loads(again.read_text()) == doc


def test_strict_refuses_the_ambiguous_view_in_one_line(scene, capsys):
    out = scene / "strict.json"
    images = [*_left(scene), str(scene / "steep.png")]
    assert main(["calibrate", *images, "--target", str(scene / "grid.json"), "-o", str(out),
                 "--model", "radial2", "--jobs", "1", "--quiet", "--strict"]) == 1
    line = _one_error_line(capsys)
    assert line.startswith("circlecal: error: steep.png: ") and "ambiguous" in line
    assert not out.exists()
    # the Python API: strict=True, and the old skip_missing=False, refuse it alike
    for kw in ({"strict": True}, {"skip_missing": False}):
        with pytest.raises(InputError, match=r"^steep\.png: .*ambiguous"):
            circlecal.calibrate(images, scene / "grid.json", model="radial2", jobs=1, **kw)


def test_an_unreadable_or_odd_sized_image_is_an_error_without_strict(scene, capsys):
    out = scene / "bad.json"
    odd = scene / "odd.png"
    odd.write_bytes(encode_image(np.full((240, 320), 200, np.uint8), ".png"))
    for bad, fragment in ((scene / "trunc.png", "cannot be decoded"), (odd, "320x240")):
        assert main(["calibrate", *_left(scene), str(bad), "--target",
                     str(scene / "grid.json"), "-o", str(out), "--model", "radial2",
                     "--jobs", "1", "--quiet"]) == 1
        line = _one_error_line(capsys)
        assert fragment in line and bad.name in line
        assert not out.exists()


def test_too_few_views_left_name_the_skipped_images_and_why(scene, capsys):
    out = scene / "few.json"
    assert main(["calibrate", _left(scene)[0], str(scene / "steep.png"), "--target",
                 str(scene / "grid.json"), "-o", str(out), "--model", "radial2", "--jobs", "1",
                 "--quiet"]) == 1
    line = _one_error_line(capsys)
    assert "too few views" in line
    assert re.search(r"1 image left out: steep\.png \(.*ambiguous", line)
    assert not out.exists()
    # no view at all: the same
    with pytest.raises(InputError, match=r"no image shows the target; 1 image left out: "
                                         r"steep\.png"):
        circlecal.calibrate([scene / "steep.png"], scene / "grid.json", model="radial2",
                            jobs=1)


def test_camera_files_without_reasons_still_load(scene):
    """Files older than ``skipped_reasons`` load with none; a malformed entry is one error."""
    from pathlib import Path

    example = Path(__file__).resolve().parents[1] / "docs" / "examples" / "camera.json"
    doc = json.loads(example.read_text())
    assert "skipped_reasons" not in doc
    cal = calibration_from_document(doc)
    assert cal.skipped == [] and cal.skipped_reasons == []
    doc["skipped"] = ["x.png"]
    doc["skipped_reasons"] = [{"image": "x.png", "reason": "no target in view"}]
    assert calibration_from_document(doc).skipped_reasons == [
        SkippedImage("x.png", "no target in view")]
    for bad in ([{"reason": "no image"}], "x.png", [{"image": "x.png", "reason": 3}]):
        doc["skipped_reasons"] = bad
        with pytest.raises(InputError, match="skipped_reasons"):
            calibration_from_document(doc)


# ---------------------------------------------------------------------- stereo, rig
def _stereo(d, left, right, out, *extra) -> int:
    """circlecal stereo with both camera files given (no mono calibrations: fast)."""
    return main(["stereo", "--left", *left, "--right", *right, "--target", str(d / "grid.json"),
                 "--left-camera", str(d / "left.json"), "--right-camera", str(d / "right.json"),
                 "--jobs", "1", "--quiet", "-o", str(out), *extra])


def test_stereo_leaves_out_the_pair_and_says_which_camera_failed(scene, capsys):
    out = scene / "rig.json"
    left = [*_left(scene), str(scene / "steep.png")]
    assert _stereo(scene, left, _right(scene), out) == 0
    printed = capsys.readouterr().out
    assert re.search(r"skipped the pair steep\.png\|r4\.png: steep\.png \(left camera\): "
                     r".*ambiguous", printed)
    doc = json.loads(out.read_text())
    assert doc["skipped"] == ["steep.png|r4.png"] and len(doc["views"]) == 4
    [entry] = doc["skipped_reasons"]
    assert entry["camera"] == "left" and entry["image"] == "steep.png"
    assert entry["moment"] == "steep.png|r4.png" and "ambiguous" in entry["reason"]
    assert abs(doc["baseline_mm"] - 60.0) < 1.0  # the rig went on, and is right
    # --strict: one line naming the image and its camera, no file
    strict = scene / "rig_strict.json"
    assert _stereo(scene, left, _right(scene), strict, "--strict") == 1
    line = _one_error_line(capsys)
    assert line.startswith("circlecal: error: steep.png (left camera): ")
    assert "ambiguous" in line and not strict.exists()
    # an unreadable image is an error without --strict
    right = [*_right(scene)[:4], str(scene / "trunc.png")]
    assert _stereo(scene, left, right, strict) == 1
    assert "cannot be decoded" in _one_error_line(capsys) and not strict.exists()


def test_a_rig_of_cameras_leaves_out_one_cameras_image(scene):
    """calibrate_rig with N camera lists: the camera's observation of that moment is left
    out (the other cameras' stay), named ``camera@moment`` with its image and reason."""
    from circlecal.exports import rig2_document

    cams = [[*_left(scene), scene / "steep.png"], _right(scene)]
    res = circlecal.calibrate_rig(cams, scene / "grid.json", camera_models=[LEFT, RIGHT],
                                  jobs=1)
    # (lists that share no file name pair by position; a moment takes the first camera's)
    assert res.skipped == ["cam0@steep.png"]
    [s] = res.skipped_reasons
    assert (s.camera, s.moment, s.image) == ("cam0", "steep.png", "steep.png")
    assert "ambiguous" in s.reason
    assert any(n.startswith("skipped steep.png (cam0 camera): ") for n in res.notes)
    # the right camera's view of that moment is kept
    assert (1, res.moments.index("steep.png")) in res.observations
    doc = json.loads(json_dumps(rig2_document(res)))
    assert doc["skipped"] == ["cam0@steep.png"] and doc["skipped_reasons"][0]["camera"] == "cam0"
    with pytest.raises(InputError, match=r"^steep\.png \(cam0 camera\): .*ambiguous"):
        circlecal.calibrate_rig(cams, scene / "grid.json", camera_models=[LEFT, RIGHT],
                                strict=True, jobs=1)
