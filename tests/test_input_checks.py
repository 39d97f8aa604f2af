"""Inputs refused in one line before any work (issue 30): NaN, infinite and mistyped image
arrays, output extensions that would lie about their content, the checks a calibration does
not need (the holdout range, what an export cannot hold), the Python API's option types,
and triangulate's points that no two views support (a NaN row, not a refused batch).

Each refusal is checked as the contract states it: one ``circlecal: error:`` line, exit 1
or 2, no traceback or warning, no output written; and a check that needs no calibration is
shown to run before any image is read (the images given are unreadable, so a later check
would name them instead).
"""

import json
import re

import cv2
import numpy as np
import pytest

import circlecal
from circlecal.errors import InputError
from circlecal.simulate.rigs import rig_scene
from circlecal.targets import target_from_dict
from circlecal.triangulate import MultiRig
from helpers import GRID, TRUE, exact_views, refused

CAMERA = {"schema": "circlecal.camera/1", "width": 320, "height": 240, "model": "brown5",
          "K": [[400, 0, 159.5], [0, 400, 119.5], [0, 0, 1]], "dist": [-0.1, 0.01, 0, 0, 0]}


@pytest.fixture
def unreadable(tmp_path):
    """Images that cannot be decoded (in two camera folders, too): a check that runs after
    any image is read names them, one that runs before does not."""
    for name in ("cam0", "cam1"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "000.png").write_bytes(b"\x89PNG\r\n\x1a\nnot an image")
    (tmp_path / "camera.json").write_text(json.dumps(CAMERA))
    return tmp_path


@pytest.fixture(scope="module")
def shot():
    """A rendered view of cumcm2008 (grey uint8) that detect finds whole."""
    cam = circlecal.Camera(640, 480, 600.0, 600.0, 319.5, 239.5, model="pinhole")
    return circlecal.render("cumcm2008", cam, {"distance": 600, "tilt": 20},
                            supersample=2).image


# ---------------------------------------------------------------------- image arrays
def test_nan_pixels_are_refused_not_taken_for_no_target(shot):
    img = shot.astype(float)
    assert len(circlecal.detect(img, "cumcm2008").ids) == 5  # a float image is fine
    one = img.copy()
    one[10, 10] = np.nan
    with pytest.raises(InputError, match="finite numbers; 1 of its 307200 values"):
        circlecal.detect(one, "cumcm2008")
    with pytest.raises(InputError, match="NaN or infinite"):
        circlecal.detect(np.full_like(img, np.inf), "cumcm2008")
    with pytest.raises(InputError, match="NaN or infinite"):  # calibrate's arrays too
        circlecal.calibrate([one, img], "cumcm2008", jobs=1)


@pytest.mark.parametrize("kind", [complex, bool, object, "U3"])
def test_arrays_of_other_types_are_refused(shot, kind):
    with pytest.raises(InputError, match="integers or floats"):
        circlecal.detect(shot.astype(kind), "cumcm2008")


def test_a_float_colour_array_is_converted_not_crashed_on(shot):
    bgr = np.dstack([shot.astype(np.float64)] * 3)
    assert len(circlecal.detect(bgr, "cumcm2008").ids) == 5


def test_a_float_image_file_with_nan_is_one_line(shot, tmp_path, capsys):
    img = shot.astype(np.float32)
    img[5, 5] = np.nan
    path = tmp_path / "nan.tif"
    assert cv2.imwrite(str(path), img)
    refused(capsys, ["detect", path, "--target", "cumcm2008"], "NaN or infinite")


# ---------------------------------------------------------------------- output extensions
def test_report_writes_html_only_under_an_html_name(unreadable, tmp_path, capsys):
    """report -o x.pdf or onto an existing PNG: refused before the input is read (the input
    here is not even a calibration file), the PNG unchanged."""
    png = tmp_path / "plot.png"
    png.write_bytes(b"\x89PNG old")
    for out in (tmp_path / "x.pdf", png):
        line = refused(capsys, ["report", unreadable / "cam0" / "000.png", "-o", out],
                       "the report (HTML) must end in .html or .htm")
        assert "000.png" not in line
    assert png.read_bytes() == b"\x89PNG old"
    assert not (tmp_path / "x.pdf").exists()


def test_calibration_outputs_are_checked_against_their_format_first(unreadable, capsys):
    d = unreadable
    imgs = [d / "cam0" / "000.png"]
    for out, extra, fragment in (
            (d / "cam.txt", [], "cannot tell the format"),
            (d / "cam.json", ["--format", "opencv"], "does not end in .yaml or .yml"),
            (d / "cam.yaml", ["--format", "json"], "does not end in .json"),
            (d / "cam.png", ["--format", "ros"], "the extension of the ros format")):
        line = refused(capsys, ["calibrate", *imgs, "--target", "cumcm2008", "-o", out,
                                *extra], fragment, [out])
        assert "000.png" not in line  # refused before the image was read
    refused(capsys, ["stereo", "--left", *imgs, "--right", *imgs, "--target", "cumcm2008",
                     "-o", d / "rig.png"], "cannot tell the format")
    refused(capsys, ["stereo", "--left", *imgs, "--right", *imgs, "--target", "cumcm2008",
                     "-o", d / "rig.yaml", "--format", "json"], "does not end in .json")
    refused(capsys, ["rig", "--camera", d / "cam0", "--camera", d / "cam1", "--target",
                     "cumcm2008", "-o", d / "rig.json", "--format", "kalibr"],
            "does not end in .yaml or .yml", [d / "rig.json"])
    (d / "afile").write_text("x")
    refused(capsys, ["rig", "--camera", d / "cam0", "--camera", d / "cam1", "--target",
                     "cumcm2008", "-o", d / "afile", "--format", "mrcal"],
            "is a file; --format mrcal writes a folder")


def test_render_and_target_outputs_are_checked_before_the_work(unreadable, capsys):
    d = unreadable
    (d / "pose.json").write_text(json.dumps({"distance": 600, "tilt": 20}))
    base = ["render", "--target", "cumcm2008", "--camera", d / "camera.json", "--pose",
            d / "pose.json"]
    refused(capsys, [*base, "-o", d / "out.jpg"], "the rendered image (lossless) must end in",
            [d / "out.jpg"])
    refused(capsys, [*base, "-o", d / "out.png", "--truth", d / "truth.yaml"],
            "the truth file must end in .json", [d / "out.png", d / "truth.yaml"])
    refused(capsys, ["target", "cumcm2008", "-o", d / "t.png"],
            "a printable target must end in .svg or .pdf", [d / "t.png"])


def test_an_output_that_is_an_input_is_refused_for_every_command(unreadable, capsys):
    d = unreadable
    img = d / "cam0" / "000.png"
    (d / "camera.html").write_text(json.dumps(CAMERA))  # a report's name, a camera's text
    refused(capsys, ["report", d / "camera.html", "-o", d / "camera.html"], "is the input")
    refused(capsys, ["report", d / "camera.html"], "is the input")  # the default: beside it
    (d / "cam.json").write_text(json.dumps(CAMERA))
    refused(capsys, ["calibrate", img, d / "cam.json", "--target", "cumcm2008", "-o",
                     d / "cam.json"], "is the input")
    refused(capsys, ["rig", "--camera", d / "cam0", "--camera", d / "cam1", "--target",
                     "cumcm2008", "--camera-file", f"cam0={d / 'camera.json'}", "-o",
                     d / "camera.json"], "is the input")


# ---------------------------------------------------------------------- before the work
def test_the_holdout_range_is_checked_before_detection(unreadable, capsys):
    d = unreadable
    line = refused(capsys, ["calibrate", d / "cam0" / "000.png", d / "cam1" / "000.png",
                            "--target", "cumcm2008", "--holdout", "2", "-o", d / "c.json"],
                   "--holdout K must leave 4 views or more", [d / "c.json"])
    assert "000.png" not in line
    with pytest.raises(InputError, match="holdout must be a whole number"):
        circlecal.calibrate([d / "cam0" / "000.png"] * 3, "cumcm2008", holdout=2.5)
    with pytest.raises(InputError, match="1 <= K <= 2 with 6 views"):
        circlecal.calibrate([d / "cam0" / "000.png"] * 6, "cumcm2008", holdout=-1)
    with pytest.raises(InputError, match="1 <= K <= 2 with 6 views"):
        circlecal.calibrate([d / "cam0" / "000.png"] * 6, "cumcm2008", holdout=3)


def test_what_an_export_cannot_hold_is_refused_before_any_image_is_read(unreadable, capsys):
    d = unreadable
    base = ["rig", "--camera", d / "cam0", "--camera", d / "cam1", "--target", "cumcm2008"]
    for model, fragment in (("rational8", "--format kalibr cannot hold the rational8 model"),
                            ("brown5", "(or brown5 with --fix k3)")):
        line = refused(capsys, [*base, "--model", model, "-o", d / "chain.yaml", "--format",
                                "kalibr"], fragment, [d / "chain.yaml"])
        assert "000.png" not in line
    refused(capsys, [*base, "--model", "fisheye", "-o", d / "models", "--format", "mrcal"],
            "--format mrcal cannot hold the fisheye model")
    # a camera file with k3 is refused for Kalibr before the images are read
    (d / "k3.json").write_text(json.dumps({**CAMERA, "dist": [-0.1, 0.01, 0, 0, 0.02]}))
    line = refused(capsys, [*base, "--model", "radial2", "--camera-file",
                            f"cam1={d / 'k3.json'}", "-o", d / "chain.yaml", "--format",
                            "kalibr"], "camera cam1's brown5 model has k3")
    assert "000.png" not in line


def test_auto_chooses_among_the_models_the_export_holds():
    """``candidates``: auto never chooses a model the export cannot write."""
    spec = {"grid": {"rows": 11, "cols": 4, "spacing": 20, "radius": 6,
                     "layout": "asymmetric"}}
    grid = target_from_dict(spec)
    from helpers import exact_rig_views

    scene = rig_scene("line", grid, 7, np.random.default_rng(4))
    views = exact_rig_views(scene, grid, seed=3)
    res = circlecal.calibrate_rig(views[:2], grid, board="flat", jobs=1,
                                  candidates=("pinhole", "radial2", "fisheye"))
    assert {c.model for c in res.cameras} <= {"pinhole", "radial2", "fisheye"}
    with pytest.raises(InputError, match="candidates must be lens models"):
        circlecal.calibrate_rig(views[:2], grid, candidates=("radtan",))


# ---------------------------------------------------------------------- API types
@pytest.fixture(scope="module")
def views():
    return exact_views(TRUE, n=6, seed=2, noise=0.02)[0]


def test_fix_as_one_text_is_one_name(views):
    cal = circlecal.calibrate(views, GRID, model="brown5", fix="k3", jobs=1)
    assert cal.camera.dist[4] == 0 and "k3" not in cal.std and "k1" in cal.std
    with pytest.raises(InputError, match="unknown parameter"):
        circlecal.calibrate(views, GRID, model="brown5", fix="k", jobs=1)
    with pytest.raises(InputError, match="fix takes parameter names"):
        circlecal.calibrate(views, GRID, model="brown5", fix=3, jobs=1)


@pytest.mark.parametrize("options, fragment", [
    ({"focal": "700"}, "focal must be a number, not str '700'"),
    ({"focal": True}, "focal must be a number"),
    ({"outlier_sigma": "5"}, "outlier_sigma must be a number"),
    ({"principal_point": "320,240"}, "principal_point must be two numbers"),
    ({"principal_point": (320, "240")}, "principal_point must be two numbers"),
    ({"free_skew": "no"}, "free_skew must be True or False"),
    ({"max_rounds": 2.5}, "max_rounds must be a whole number"),
    ({"model": 5}, "model must be a name"),
    ({"holdout": 2.5}, "holdout must be a whole number of views"),
    ({"holdout": "2"}, "holdout must be a whole number of views"),
    ({"jobs": "2"}, "--jobs (jobs) must be a whole number"),
])
def test_numbers_and_names_of_the_wrong_type_are_one_line(views, options, fragment):
    with pytest.raises(InputError, match=re.escape(fragment)) as exc:
        circlecal.calibrate(views, GRID, **options)
    assert "\n" not in str(exc.value)


def test_numpy_numbers_are_numbers(views):
    cal = circlecal.calibrate(views, GRID, model="radial2", focal=np.float64(1197.5),
                              principal_point=np.array([640.5, 480.5]), jobs=1)
    assert cal.camera.fx == pytest.approx(1197.5) and cal.camera.cx == pytest.approx(640.5)


# ---------------------------------------------------------------------- triangulate
def test_a_point_seen_once_is_a_nan_row_not_a_refused_batch():
    spec = {"grid": {"rows": 11, "cols": 4, "spacing": 20, "radius": 6,
                     "layout": "asymmetric"}}
    scene = rig_scene("line", target_from_dict(spec), 4, np.random.default_rng(4))
    rig = MultiRig(scene.names, scene.cameras, scene.R, scene.T)
    X = np.array([[5.0, 12.0, 650.0], [-20.0, 3.0, 700.0], [10.0, -8.0, 600.0]])
    px = np.stack([rig.project(c, X) for c in range(3)])
    alone = rig.triangulate(px[:, [0, 2]], 0.05)
    px[1:, 1] = np.nan  # point 2 only in the first camera
    res = rig.triangulate(px, 0.05)
    assert np.all(np.isnan(res.points[1])) and res.views[1] == 0 and not res.consistent[1]
    assert np.all(np.isnan(res.covariance[1])) and np.all(np.isnan(res.residuals_px[1]))
    np.testing.assert_allclose(res.points[[0, 2]], alone.points, atol=1e-9)
    np.testing.assert_allclose(res.points[[0, 2]], X[[0, 2]], atol=1e-6)
    assert list(res.views[[0, 2]]) == [3, 3]
    doc = res.to_document(px, 0.05)
    assert doc["points"][1]["point_mm"] is None and doc["points"][1]["views"] == 0
    json.dumps(doc, allow_nan=False)  # a strict document: no NaN in it
    # a batch of which no point is supported is still refused
    with pytest.raises(InputError, match="seen by 1 camera"):
        rig.triangulate(px[:, [1]], 0.05)
    # a refusal among the supported points names the point by its number in the batch
    far = px.copy()
    far[0, 2] = [1e6, 1e6]
    with pytest.raises(InputError, match="pixel of point 3 lies far outside"):
        rig.triangulate(far, 0.05)


# ---------------------------------------------------------------------- rig diagnoses
def test_a_missing_folder_is_named_and_the_same_folder_twice_is_called_that(unreadable,
                                                                             capsys):
    d = unreadable
    base = ["--target", "cumcm2008", "-o", d / "rig.json"]
    line = refused(capsys, ["rig", "--camera", d / "cam0", "--camera", d / "nowhere", *base],
                   f"camera nowhere: {d / 'nowhere'} does not exist", [d / "rig.json"])
    (d / "empty").mkdir()
    refused(capsys, ["rig", "--camera", d / "cam0", "--camera", d / "empty", *base],
            f"the folder {d / 'empty'} holds no image file")
    refused(capsys, ["rig", "--camera", d / "cam0", "--camera", str(d / "cam1" / "*.jpg"),
                     *base], "matches no file")
    line = refused(capsys, ["rig", "--camera", d / "cam0", "--camera", d / "cam0", *base],
                   f"cameras cam0 and cam1 are given the same folder {d / 'cam0'}")
    assert "000.png" not in line.replace(str(d / "cam0"), "")  # before any image is read
    refused(capsys, ["rig", "--camera", d / "cam0", "--camera", str(d / "cam0" / "*.png"),
                     *base], "are given the same images")


@pytest.fixture(scope="module")
def line_rig():
    from helpers import exact_rig_views

    spec = {"grid": {"rows": 11, "cols": 4, "spacing": 20, "radius": 6,
                     "layout": "asymmetric"}}
    grid = target_from_dict(spec)
    scene = rig_scene("line", grid, 10, np.random.default_rng(4))
    return scene, exact_rig_views(scene, grid, seed=3), grid


def test_swapped_camera_files_in_a_rig_are_called_swapped(line_rig):
    scene, views, grid = line_rig
    cams = scene.cameras
    with pytest.raises(InputError, match="the camera files of cam0 and cam1 look swapped"):
        circlecal.calibrate_rig(views, grid, camera_models={0: cams[1], 1: cams[0],
                                                            2: cams[2]}, jobs=1)
    # on their own cameras they are not
    res = circlecal.calibrate_rig(views, grid, camera_models={0: cams[0], 1: cams[1],
                                                              2: cams[2]}, jobs=1)
    assert len(res.names) == 3


def test_mis_paired_moments_without_a_majority_are_not_called_every_moment(line_rig):
    """6 of 10 moments of one camera shifted: no majority agrees, and the message says so
    (not "at every moment") and names the pairing of the moments."""
    scene, views, grid = line_rig
    cams = scene.cameras
    shifted = [views[0], views[1][:4] + views[1][5:] + views[1][4:5], views[2]]
    with pytest.raises(InputError) as exc:
        circlecal.calibrate_rig(shifted, grid, camera_models=cams, jobs=1)
    text = str(exc.value)
    assert "no majority of their 10 common moments agrees" in text
    assert "every moment" not in text and "are the moments paired right" in text


def test_a_missing_or_empty_image_is_refused_before_any_detection(tmp_path, monkeypatch):
    """A batch with a missing or empty image fails before any image is detected (it used to
    be named after detecting all the others)."""
    import circlecal.detection.batch as batch
    from circlecal.datasets import image_set

    photos = [str(p) for p in image_set("boofcv-circle-asym")]
    (tmp_path / "empty.png").write_bytes(b"")
    detected = []
    real = batch.detect_images
    monkeypatch.setattr(batch, "detect_images",
                        lambda *a, **k: detected.append(1) or real(*a, **k))
    for bad, fragment in ((tmp_path / "none.png", "does not exist"),
                          (tmp_path / "empty.png", "is empty")):
        with pytest.raises(InputError, match=fragment):
            circlecal.calibrate([*photos, bad], "cumcm2008", jobs=1)
    assert detected == []
