"""The N-camera paths under the input contract (issue 30): camera names checked where they
enter and escaped where they leave, covariance keyed by position, a rig/1 file's covariance
kept when it is read as N cameras, and every JSON reader strict.

Each refusal is checked as the contract states it: exactly one ``circlecal: error:`` line,
exit 1 or 2, no traceback or warning, no output written; and, where a check needs no
calibration, it is shown to run before any image is read (the images given are unreadable,
so a later check would name them instead).
"""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

import circlecal
from circlecal.api import camera_names
from circlecal.calibration.multirig import calibrate_cameras
from circlecal.calibration.stereo import calibrate_rig as calibrate_stereo
from circlecal.documents import MAX_DEPTH, nesting_depth, parse_json
from circlecal.errors import InputError
from circlecal.exports import kalibr_camchain, mrcal_file, multirig_opencv_yaml, yaml_quoted
from circlecal.names import camera_reference, check_camera_names, covariance_keys
from circlecal.simulate.rigs import rig_scene
from circlecal.targets import target_from_dict
from circlecal.triangulate import MultiRig, Rig
from helpers import exact_rig_views, refused, run

SPEC = {"grid": {"rows": 11, "cols": 4, "spacing": 20, "radius": 6, "layout": "asymmetric"}}
GRID = target_from_dict(SPEC)
BROWN = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2")
CAMERA = {"schema": "circlecal.camera/1", "width": 320, "height": 240, "model": "brown5",
          "K": [[400, 0, 159.5], [0, 400, 119.5], [0, 0, 1]], "dist": [-0.1, 0.01, 0, 0, 0]}


@pytest.fixture(scope="module")
def line():
    """A three-camera rig (cameras in a line) calibrated from exact views: the scene (its
    truth) and the calibration."""
    scene = rig_scene("line", GRID, 8, np.random.default_rng(4))
    views = exact_rig_views(scene, GRID, seed=3)
    res = calibrate_cameras(scene.cameras, scene.names, views,
                            [f"m{m}" for m in range(8)], [BROWN] * 3)
    return scene, views, res


@pytest.fixture
def unreadable(tmp_path):
    """Two camera folders whose images cannot be decoded: a check that runs after any image
    is read names them, one that runs before does not."""
    for name in ("cam0", "cam1"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "000.png").write_bytes(b"\x89PNG\r\n\x1a\nnot an image")
    return tmp_path


# ---------------------------------------------------------------------- names
BAD_NAMES = ["../escape", "/tmp/abs", "a/b", "a.b", "cam 0", 'say"hi', "a\nb", "", "0", "12",
             "x" * 33, "view3", "-lead", "é"]


@pytest.mark.parametrize("name", BAD_NAMES)
def test_a_camera_name_outside_the_safe_set_is_refused(name):
    with pytest.raises(InputError, match="camera name"):
        check_camera_names([name, "other"])


def test_safe_names_pass_and_repeats_are_refused_ignoring_case():
    assert check_camera_names(["cam0", "left-1", "_ir", "X" * 32, "viewer"]) == \
        ["cam0", "left-1", "_ir", "X" * 32, "viewer"]
    with pytest.raises(InputError, match="twice"):
        check_camera_names(["a", "a"])
    with pytest.raises(InputError, match="differing only in case"):
        check_camera_names(["cam", "CAM"])
    with pytest.raises(InputError, match="not one text"):
        check_camera_names("ab")


def test_names_are_checked_where_they_enter_the_api(tmp_path, line):
    scene, views, res = line
    # calibration: before any folder is listed (the folders do not exist)
    with pytest.raises(InputError, match=r"camera name '\.\./x'"):
        circlecal.calibrate_rig([tmp_path / "nope0", tmp_path / "nope1"], GRID,
                                names=["../x", "b"])
    with pytest.raises(InputError, match="nope0 does not exist"):  # the next check
        circlecal.calibrate_rig([tmp_path / "nope0", tmp_path / "nope1"], GRID,
                                names=["a", "b"])
    with pytest.raises(InputError, match=r"camera name 'a\.b'"):
        calibrate_cameras(scene.cameras, ["a.b", "c", "d"], views, [f"m{m}" for m in range(8)],
                          [BROWN] * 3)
    # a MultiRig, constructed or loaded
    with pytest.raises(InputError, match="camera name"):
        MultiRig(["ok", "1"], scene.cameras[:2], res.R[:2], res.T[:2])
    with pytest.raises(InputError, match="twice"):
        MultiRig(["a", "a"], scene.cameras[:2], res.R[:2], res.T[:2])
    # the default names of folders that are not safe names are the positions
    (tmp_path / "1").mkdir()
    (tmp_path / "left.cam").mkdir()
    assert camera_names([tmp_path / "1", tmp_path / "left.cam"]) == ["cam0", "cam1"]


def test_no_name_makes_a_path_outside_the_output_folder(tmp_path):
    for name in ("../escape", "/etc/passwd", "a/b", ".."):
        with pytest.raises(InputError, match="camera name"):
            mrcal_file(tmp_path, name)
    assert mrcal_file(tmp_path, "cam_0").parent == tmp_path


def test_rig_refuses_bad_names_and_references_before_reading_an_image(unreadable, capsys):
    d = unreadable
    out = d / "rig.json"
    base = ["rig", "--camera", d / "cam0", "--camera", d / "cam1", "--target", "cumcm2008",
            "-o", out, "--quiet", "--jobs", "1"]
    cases = [
        (["--names", "../escape,b"], "camera name '../escape'"),
        (["--names", "/tmp/abs,b"], "camera name '/tmp/abs'"),
        (["--names", 'a"b,c'], "camera name 'a\"b'"),
        (["--names", "a\nb,c"], r"camera name 'a\nb'"),
        (["--names", "a.b,c"], "camera name 'a.b'"),
        (["--names", "1,2"], "position"),
        (["--names", "a,A"], "differing only in case"),
        (["--names", "a"], "1 names for 2 cameras"),
        (["--camera-file", "3=x.json"], "no camera 3: the cameras are 1 to 2"),
        (["--camera-file", "0=x.json"], "no camera 0: the cameras are 1 to 2"),
        (["--camera-file", "nosuch=x.json"], "no camera named 'nosuch'"),
        (["--camera-file", "cam0=x.json", "--camera-file", "1=y.json"],
         "camera cam0 is given two"),
    ]
    for extra, fragment in cases:
        line = refused(capsys, [*base, *extra], fragment, [out])
        assert "000.png" not in line  # refused before any image was read
    # and mrcal's folder of files: a name never reaches the file system
    (d / "models").mkdir()
    refused(capsys, [*base[:8], d / "models", "--format", "mrcal", "--names", "../x,b",
                     "--quiet"], "camera name '../x'")
    assert not list((d / "models").iterdir()) and not (d / "x.cameramodel").exists()
    # with good names the run reaches the images
    assert "000.png" in refused(capsys, [*base, "--names", "a,b"], "", [out])


def test_view_references_are_names_or_numbers_from_one(line, tmp_path, capsys):
    _, _, res = line
    res.save(tmp_path / "rig.json")
    rig = res.rig
    X = np.array([[5.0, 12.0, 600.0]])
    px = {n: rig.project(n, X)[0] for n in rig.names}

    def view(key, name):
        return ["--view", f"{key}={float(px[name][0])!r},{float(px[name][1])!r}"]

    loc = ["locate", tmp_path / "rig.json"]
    refused(capsys, [*loc, *view(0, "cam0"), *view(2, "cam1")], "no camera 0: the cameras are "
            "1 to 3 (cam0, cam1, cam2)")
    refused(capsys, [*loc, *view(4, "cam0"), *view(2, "cam1")], "no camera 4")
    refused(capsys, [*loc, *view("1" * 5000, "cam0"), *view(2, "cam1")], "no camera 1111")
    refused(capsys, [*loc, *view("cam0", "cam0"), *view(1, "cam0")], "camera cam0 is given "
            "twice")
    rc, out, _ = run(capsys, *loc, *view(1, "cam0"), *view("cam2", "cam2"), "--json")
    assert rc == 0
    doc = json.loads(out)
    assert set(doc["points"][0]["pixels"]) == {"cam0", "cam2"}
    assert np.allclose(doc["points"][0]["point_mm"], X[0], atol=1e-6)
    assert camera_reference(" 3 ", rig.names) == 2


def test_every_export_escapes_names(line, tmp_path):
    _, _, res = line
    # OpenCV's reader takes back any text the escape wrote, quotes and newlines included
    nasty = 'a "b" \\ c\nd: [e]\t#f'
    (tmp_path / "t.yaml").write_text(f"%YAML:1.0\n---\nname: {yaml_quoted(nasty)}\nn: 3\n")
    fs = cv2.FileStorage(str(tmp_path / "t.yaml"), cv2.FILE_STORAGE_READ)
    assert fs.getNode("name").string() == nasty and fs.getNode("n").real() == 3
    assert "\n" not in yaml_quoted("x\x01\ny")
    # a rig's names, through each export
    rig = res.rig
    renamed = MultiRig(["_a", "b-2", "C3"], rig.cameras, rig.R, rig.T)
    (tmp_path / "rig.yaml").write_text(multirig_opencv_yaml(renamed, 0.1))
    fs = cv2.FileStorage(str(tmp_path / "rig.yaml"), cv2.FILE_STORAGE_READ)
    assert [fs.getNode(f"camera_name_{k}").string() for k in range(3)] == ["_a", "b-2", "C3"]
    radtan = MultiRig(renamed.names, [circlecal.Camera.from_vector(
        np.r_[c.intrinsics[:4], 0, c.intrinsics[5:9], np.zeros(4)], c.width, c.height,
        "brown5") for c in rig.cameras], rig.R, rig.T)
    chain = yaml.safe_load(kalibr_camchain(radtan))
    assert [chain[f"cam{k}"]["rostopic"] for k in range(3)] == ["/_a/image_raw",
                                                                "/b-2/image_raw",
                                                                "/C3/image_raw"]


# ---------------------------------------------------------------------- covariance keys
def _renamed(res, names):
    """The same calibration with other camera names (its covariance's texts renamed)."""
    from dataclasses import replace

    table = {f"{a}.": f"{b}." for a, b in zip(res.names, names)}
    params = [next((table[k] + p[len(k):] for k in table if p.startswith(k)), p)
              for p in res.parameters]
    return replace(res, names=list(names), parameters=params)


def test_located_sigma_does_not_depend_on_the_names_characters(line):
    _, _, res = line
    X = np.array([[5.0, 12.0, 600.0], [-30.0, 20.0, 700.0]])
    px = np.stack([res.rig.project(c, X) for c in range(3)])
    base = res.rig.triangulate(px, sigma_px=0.05)
    pixel_only = res.rig.triangulate(px, sigma_px=0.05, calibration=False)
    # the calibration's covariance is in the sigma: of every camera, cam0's intrinsics too
    assert np.all(base.std > pixel_only.std * 1.01)
    assert {c for c, _ in res.rig.parameters} == {0, 1, 2}
    # names whose characters differ (prefixes of each other, "view" at the start, -, _)
    # give the same keys and the same sigma
    for names in (["cam", "cam0", "cam_0"], ["viewer", "view_1", "v-2"], ["Z", "y", "_x"]):
        other = _renamed(res, names).rig
        assert other.parameters == res.rig.parameters
        got = other.triangulate(px, sigma_px=0.05)
        assert np.array_equal(got.covariance, base.covariance), names
    with pytest.raises(InputError, match="view0, view1"):  # what the covariance calls poses
        _ = _renamed(res, ["view0", "b", "c"]).rig


def test_covariance_texts_are_matched_whole():
    names = ["cam", "cam_0"]
    assert covariance_keys(["cam.fx", "cam_0.fx", "cam_0.rx", "view12.tz"], names) == \
        [(0, "fx"), (1, "fx"), (1, "rx"), None]
    for bad, fragment in ((["cam.0.fx"], "of no camera"), (["cam.fx", "cam.fx"], "twice"),
                          (["cam.shoe"], "of no camera"), ([3], "texts")):
        with pytest.raises(InputError, match=fragment):
            covariance_keys(bad, names)


def test_a_rig_file_with_a_dotted_name_is_refused_in_one_line(line, tmp_path, capsys):
    _, _, res = line
    doc = res.to_document()
    old = doc["cameras"][0]["name"]
    doc["cameras"][0]["name"] = doc["extrinsics"][0]["name"] = doc["reference"] = "cam.0"
    doc["covariance"]["parameters"] = [p.replace(f"{old}.", "cam.0.")
                                       for p in doc["covariance"]["parameters"]]
    path = tmp_path / "dotted.json"
    path.write_text(json.dumps(doc))
    refused(capsys, ["locate", path, "--view", "1=600,400", "--view", "2=500,400"],
            "camera name 'cam.0'")
    refused(capsys, ["report", path, "-o", tmp_path / "r.html"], "camera name 'cam.0'",
            [tmp_path / "r.html"])
    with pytest.raises(InputError, match=r"camera name 'cam\.0'"):
        MultiRig.load(path)


# ---------------------------------------------------------------------- rig/1 as N cameras
@pytest.fixture(scope="module")
def pair_files(tmp_path_factory, line):
    """Cameras 0 and 1 of the line rig calibrated as a stereo pair (rig/1) and as a rig of
    two (rig/2), from the same views, both with their intrinsics free."""
    scene, views, _ = line
    d = tmp_path_factory.mktemp("pair")
    both = [m for m in range(len(scene.poses)) if scene.seen[0, m] and scene.seen[1, m]]
    a, b = scene.cameras[0], scene.cameras[1]
    stereo = calibrate_stereo(a, b, [(views[0][m], views[1][m]) for m in both], "joint",
                              BROWN, BROWN)
    stereo.save(d / "rig1.json")
    multi = calibrate_cameras([a, b], ["left", "right"], [[views[0][m] for m in both],
                                                          [views[1][m] for m in both]],
                              [str(m) for m in both], [BROWN, BROWN])
    multi.save(d / "rig2.json")
    return scene, d, stereo


def _true_points(scene, count, rng):
    """Points (camera 0's frame, mm) that both cameras 0 and 1 see inside their images."""
    out = []
    while len(out) < count:
        X = rng.uniform([-250, -200, 450], [250, 200, 800], (count, 3))
        ok = np.ones(len(X), bool)
        for c in (0, 1):
            uv = scene.cameras[c].project(X @ scene.R[c].T + scene.T[c])
            ok &= np.all((uv > 20) & (uv < np.array(scene.cameras[c].size) - 20), axis=1)
        out.extend(X[ok])
    return np.array(out[:count])


def test_a_rig1_file_read_as_n_cameras_keeps_its_covariance(pair_files):
    """On rendered truth (exact edge points, 0.02 px of noise): exact pixels of 300 true
    points, located with the rig/1 file read as N cameras and with the same rig as rig/2,
    give one z-RMS (the RMS of the errors over their standard deviations, which here hold
    the calibration's covariance alone) within 10 %; the rig/1 path (--left/--right) gives
    the same sigma."""
    scene, d, stereo = pair_files
    X = _true_points(scene, 300, np.random.default_rng(7))
    px = np.stack([scene.cameras[c].project(X @ scene.R[c].T + scene.T[c]) for c in (0, 1)])
    one = circlecal.load_multirig(d / "rig1.json")
    two = circlecal.load_multirig(d / "rig2.json")
    assert one.covariance is not None and {c for c, _ in one.parameters} == {0, 1}
    z = {}
    for name, rig in (("rig/1", one), ("rig/2", two)):
        got = rig.triangulate(px, sigma_px=0.0)
        assert np.all(got.std > 1e-4), name  # pixel noise 0: the sd is the calibration's
        assert got.uncertainty == "pixel noise and the calibration's covariance"
        z[name] = float(np.sqrt(np.mean(((got.points - X) / got.std) ** 2)))
    assert abs(z["rig/1"] / z["rig/2"] - 1) < 0.10, z
    # the two-camera path of the same file: the same sigma
    pair = Rig.load(d / "rig1.json").triangulate(px[0], px[1], sigma_px=0.0)
    views = one.triangulate(px, sigma_px=0.0)
    assert np.allclose(pair.std, views.std, rtol=2e-3)
    assert pair.uncertainty == views.uncertainty
    # and the calibration's own rig, in memory, carries the covariance its file holds
    assert stereo.rig.parameters == Rig.load(d / "rig1.json").parameters
    assert np.allclose(stereo.rig.covariance, Rig.load(d / "rig1.json").covariance,
                       rtol=1e-12, atol=0)


def test_locate_says_what_its_sigma_holds(pair_files, tmp_path, capsys):
    scene, d, _ = pair_files
    X = _true_points(scene, 1, np.random.default_rng(3))
    px = [scene.cameras[c].project(X @ scene.R[c].T + scene.T[c])[0] for c in (0, 1)]
    xy = [f"{float(p[0])!r},{float(p[1])!r}" for p in px]
    rig1 = d / "rig1.json"
    by_views = ["locate", rig1, "--view", f"left={xy[0]}", "--view", f"right={xy[1]}",
                "--sigma-px", "0"]
    by_pair = ["locate", rig1, "--left", xy[0], "--right", xy[1], "--sigma-px", "0"]
    docs = []
    for args in (by_views, by_pair):
        rc, out, _ = run(capsys, *args, "--json")
        assert rc == 0
        docs.append(json.loads(out))
        assert docs[-1]["uncertainty"] == "pixel noise and the calibration's covariance"
        assert "calibration's covariance" in run(capsys, *args)[1]
    sd = [np.array(doc["points"][0]["std_mm"]) for doc in docs]
    assert np.all(sd[0] > 0) and np.allclose(sd[0], sd[1], rtol=2e-3)
    # a file without covariance says so, on both paths, in text and JSON
    bare = json.loads(rig1.read_text())
    del bare["covariance"]
    (tmp_path / "bare.json").write_text(json.dumps(bare))
    for args in (by_views, by_pair):
        args = [args[0], tmp_path / "bare.json", *args[2:]]
        rc, out, _ = run(capsys, *args, "--json")
        doc = json.loads(out)
        assert rc == 0 and doc["uncertainty"].startswith("pixel noise only")
        assert np.all(np.array(doc["points"][0]["std_mm"]) == 0)  # sigma 0, nothing else
        assert "pixel noise only (the rig carries no calibration covariance)" in \
            run(capsys, *args)[1]


# ---------------------------------------------------------------------- documents
def test_the_strict_parser():
    assert nesting_depth('{"a": [[1, "[[[["], {"b": []}]}') == 4
    assert parse_json('{"a": [1, 2.5, "x"]}', "f") == {"a": [1, 2.5, "x"]}
    for text, fragment in (('{"a": 1, "a": 2}', "duplicate key 'a'"),
                           ("[" * 100_000 + "]" * 100_000, "100000 deep"),
                           ("[" * (MAX_DEPTH + 1) + "]" * (MAX_DEPTH + 1), "deep"),
                           ("1" * 5000, "5000 digits"), ("-" + "9" * 21, "21 digits"),
                           ('{"x": NaN}', "NaN"),
                           ("[-Infinity]", "Infinity"), ('{"a": }', "not valid JSON")):
        with pytest.raises(InputError, match=fragment):
            parse_json(text, "f")


def test_a_number_beyond_a_double_is_refused_where_it_is_read(tmp_path, capsys):
    """1e999 parses as infinity (no hook per float, which would double the parsing time of
    a covariance); every field that reads it refuses it."""
    assert parse_json("[1e999]", "f") == [float("inf")]
    K = [[400, 0, 159.5], [0, 400, 119.5], [0, 0, 1]]
    text = json.dumps({**CAMERA, "K": K}).replace("159.5", "1e999", 1)
    (tmp_path / "c.json").write_text(text)
    (tmp_path / "p.json").write_text('{"distance": 1e999}')
    (tmp_path / "r.json").write_text(json.dumps(_rig1()).replace("-100", "-1e999"))
    (tmp_path / "img.png").write_bytes(cv2.imencode(".png", np.full((240, 320), 200,
                                                                    np.uint8))[1].tobytes())
    (tmp_path / "cam.json").write_text(json.dumps(CAMERA))
    refused(capsys, ["detect", tmp_path / "img.png", "--target", "cumcm2008", "--camera",
                     tmp_path / "c.json"], "camera K must hold finite numbers")
    refused(capsys, ["render", "--target", "cumcm2008", "--camera", tmp_path / "cam.json",
                     "--pose", tmp_path / "p.json", "-o", tmp_path / "o.png"],
            "pose distance must be a finite number", [tmp_path / "o.png"])
    refused(capsys, ["locate", tmp_path / "r.json", "--left", "1,2", "--right", "3,4"],
            "rig T must hold finite numbers")


def _rig1(**change):
    return {"schema": "circlecal.rig/1", "left": CAMERA, "right": CAMERA,
            "R": np.eye(3).tolist(), "T": [-100, 0, 0], **change}


def test_every_reader_refuses_what_parses_but_is_no_document(line, tmp_path, capsys):
    """A 5000-digit integer, nesting 100,000 deep, a repeated key: in a camera file, a rig/1,
    a rig/2, a target spec and a pose file, one error line (never exit 70)."""
    _, _, res = line
    res.save(tmp_path / "rig2.json")
    rig2 = (tmp_path / "rig2.json").read_text()
    (tmp_path / "cam.json").write_text(json.dumps(CAMERA))
    (tmp_path / "pose.json").write_text('{"distance": 600}')
    (tmp_path / "img.png").write_bytes(cv2.imencode(".png", np.full((240, 320), 200,
                                                                    np.uint8))[1].tobytes())
    texts = {"camera": json.dumps(CAMERA), "rig1": json.dumps(_rig1()), "rig2": rig2,
             "target": json.dumps(SPEC), "pose": '{"distance": 600, "tilt": 10}'}
    for kind, text in texts.items():
        first = next(iter(json.loads(text)))  # a key the document holds, to repeat
        body = text.rstrip()[:-1]  # the document without its closing brace
        hazards = {"digits": body + ', "extra": ' + "7" * 5000 + "}",
                   "deep": body + ', "extra": ' + "[" * 100_000 + "]" * 100_000 + "}",
                   "repeat": body + f', "{first}": 1}}'}
        for hazard, content in hazards.items():
            path = tmp_path / f"{kind}_{hazard}.json"
            path.write_text(content)
            out = tmp_path / "out.svg" if kind == "target" else tmp_path / "out.png"
            args = {"camera": ["detect", tmp_path / "img.png", "--target", "cumcm2008",
                               "--camera", path],
                    "rig1": ["locate", path, "--left", "1,2", "--right", "3,4"],
                    "rig2": ["locate", path, "--view", "1=600,400", "--view", "2=500,400"],
                    "target": ["target", path, "-o", out],
                    "pose": ["render", "--target", "cumcm2008", "--camera",
                             tmp_path / "cam.json", "--pose", path, "-o", out]}[kind]
            fragment = {"digits": "5000 digits", "deep": "100001 deep",
                        "repeat": f"duplicate key '{first}'"}[hazard]
            refused(capsys, args, fragment, [out])


def test_types_and_ranges_are_strict(tmp_path, capsys):
    (tmp_path / "img.png").write_bytes(cv2.imencode(".png", np.full((240, 320), 200,
                                                                    np.uint8))[1].tobytes())
    (tmp_path / "cam.json").write_text(json.dumps(CAMERA))

    files = iter(range(1000))

    def written(doc) -> Path:  # each case its own file: the cases are built before they run
        path = tmp_path / f"doc{next(files)}.json"
        path.write_text(json.dumps(doc))
        return path

    def detect_with(camera):
        return ["detect", tmp_path / "img.png", "--target", "cumcm2008", "--camera",
                written(camera)]

    def render_with(pose):
        return ["render", "--target", "cumcm2008", "--camera", tmp_path / "cam.json",
                "--pose", written(pose), "-o", tmp_path / "o.png"]

    def locate_with(rig):  # a point 400 mm ahead, for a rig that reads
        return ["locate", written(rig), "--left", "200,120", "--right", "100,120"]

    K = CAMERA["K"]
    cases = [
        (detect_with({**CAMERA, "width": True}), "camera width must be a whole number, not "
                                                 "true"),
        (detect_with({**CAMERA, "height": "240"}), "camera height must be a whole number"),
        (detect_with({**CAMERA, "width": 320.0}), "camera width must be a whole number"),
        (detect_with({**CAMERA, "width": 0}), "camera width must lie within 1..100000"),
        (detect_with({**CAMERA, "width": 10**6}), "camera width must lie within"),
        (detect_with({**CAMERA, "K": [["400", 0, 159.5], *K[1:]]}), "camera K must be a 3x3"),
        (detect_with({**CAMERA, "K": [[400, False, 159.5], *K[1:]]}), "camera K"),
        (detect_with({**CAMERA, "dist": [-0.1, None]}), "camera dist"),
        (detect_with({**CAMERA, "model": 5}), "camera model must be a text"),
        (render_with({"distance": "600"}), "pose distance must be a number, not '600'"),
        (render_with({"distance": 600, "tilt": True}), "pose tilt must be a number, not true"),
        (render_with({"distance": 600, "look_at": [0, "1"]}), "pose look_at"),
        (render_with({"R": np.eye(3).tolist(), "t": ["0", 0, 500]}), "pose t must be 3"),
        (locate_with(_rig1(T=["-100", 0, 0])), "rig T must be 3 finite numbers"),
        (locate_with(_rig1(R=[[True, 0, 0], [0, 1, 0], [0, 0, 1]])), "rig R"),
        (locate_with(_rig1(left={**CAMERA, "width": True})), "left camera: camera width"),
        (locate_with(_rig1(covariance={"parameters": ["left.fx"], "matrix": [["1"]]})),
         "covariance matrix"),
        (locate_with(_rig1(covariance={"parameters": ["left.fx"], "matrix": [[-1.0]]})),
         "non-negative diagonal"),
        (locate_with(_rig1(covariance={"parameters": ["lft.fx"], "matrix": [[1.0]]})),
         "of no camera"),
    ]
    for args, fragment in cases:
        refused(capsys, args, fragment, [tmp_path / "o.png"])
    # what is right still reads: a camera file, a rig/1 with a covariance
    assert circlecal.load_camera(tmp_path / "cam.json").size == (320, 240)
    pose = ["rig.rx", "rig.ry", "rig.rz", "rig.tx", "rig.ty", "rig.tz"]
    ok = _rig1(covariance={"parameters": ["left.fx", *pose], "matrix": np.eye(7).tolist()})
    rc, out, _ = run(capsys, *locate_with(ok))
    assert rc == 0 and "calibration's covariance" in out
    # a covariance that leaves out the right camera's pose would give it as exact: refused
    part = _rig1(covariance={"parameters": ["left.fx", "rig.tx"], "matrix": np.eye(2).tolist()})
    refused(capsys, locate_with(part), "leaves out camera right's pose (rx, ry, rz, ty, tz)")


def test_an_inconsistent_rig2_file_is_refused_by_locate_and_report(line, tmp_path, capsys):
    _, _, res = line
    good = res.to_document()

    def check(change, fragment):
        doc = json.loads(json.dumps(good))
        change(doc)
        path = tmp_path / "bad.json"
        path.write_text(json.dumps(doc))
        refused(capsys, ["locate", path, "--view", "1=600,400", "--view", "2=500,400"],
                fragment)
        refused(capsys, ["report", path, "-o", tmp_path / "r.html"], fragment,
                [tmp_path / "r.html"])

    def drop_last_camera(doc):  # removed from cameras and extrinsics, left in the graph
        doc["cameras"].pop()
        doc["extrinsics"].pop()

    def loop(doc):
        doc["graph"]["tree"] = {"cam1": "cam2", "cam2": "cam1"}

    check(drop_last_camera, "names 'cam2', which is not one of its cameras")
    check(loop, "does not link camera cam1 to the reference")
    check(lambda d: d["graph"]["links"].append({"cameras": ["cam0", "cam0"], "shared": 1}),
          "to itself")
    check(lambda d: d["graph"]["links"][0].update(shared=True), "shared moments")
    check(lambda d: d.update(reference="cam1"), "reference 'cam1' is not its first camera")
    check(lambda d: d["observations"][0].update(camera="cam9"), "camera 'cam9'")
    check(lambda d: d["observations"][0].update(moment="never"), "moment 'never'")
    check(lambda d: d["observations"][0]["residuals_px"].pop(), "one residual per id")
    check(lambda d: d["extrinsics"][1].update(position_mm=["1", 2, 3]), "position_mm")
    check(lambda d: d["board_poses"]["tvecs"].pop(), "as many rvecs as tvecs")
    check(lambda d: d["covariance"]["parameters"].__setitem__(0, "cam9.fx"), "of no camera")
    # the file as written reads, and its report is drawn
    (tmp_path / "good.json").write_text(json.dumps(good))
    assert run(capsys, "report", tmp_path / "good.json", "-o", tmp_path / "g.html")[0] == 0
    assert (tmp_path / "g.html").exists()


def test_a_camera_report_of_a_malformed_section_is_one_line(tmp_path, capsys):
    doc = {**CAMERA, "rms_px": 0.1, "views": [{"image": "a.png", "rms_px": "high"}]}
    (tmp_path / "c.json").write_text(json.dumps(doc))
    refused(capsys, ["report", tmp_path / "c.json", "-o", tmp_path / "r.html"],
            "malformed section", [tmp_path / "r.html"])


def test_a_calibration_file_is_read_strictly(tmp_path):
    """CAMERA.json's calibration sections: a text or a bool where a number belongs is
    refused by name, as in the camera's core keys."""
    from circlecal.calibration.mono import Calibration

    example = Path(__file__).resolve().parents[1] / "docs" / "examples" / "camera.json"
    good = json.loads(example.read_text())
    assert len(Calibration.load(example).views) == len(good["views"])
    for change, fragment in ((lambda d: d["views"][0]["rvec"].__setitem__(0, "0.1"), "rvec"),
                             (lambda d: d["views"][0]["t"].__setitem__(2, True), "a view's t"),
                             (lambda d: d.update(rms_px="0.1"), "rms_px must be a number"),
                             (lambda d: d["std"].update(fx=True), "std of fx")):
        doc = json.loads(json.dumps(good))
        change(doc)
        (tmp_path / "c.json").write_text(json.dumps(doc))
        with pytest.raises(InputError, match=fragment):
            Calibration.load(tmp_path / "c.json")


@pytest.mark.parametrize("names, shown", [("a,", "''"), (" a,b", "' a'")])
def test_names_are_taken_as_typed_not_stripped_or_dropped(names, shown, tmp_path, capsys):
    """An empty field or one with spaces in --names is refused by name, not dropped or
    stripped into another camera's name."""
    line = refused(capsys, ["rig", "--camera", tmp_path / "a", "--camera", tmp_path / "b",
                            "--names", names, "--target", "cumcm2008", "-o",
                            tmp_path / "r.json"], f"camera name {shown}")
    assert "letters, digits" in line
