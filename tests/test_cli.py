"""The command line: outputs, and the error contract (one line, non-zero, nothing written)."""

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from circlecal.cli import main
from circlecal.demo import published_tangent_px


def _run(*args):
    return subprocess.run([sys.executable, "-m", "circlecal", *map(str, args)],
                          capture_output=True, text=True, timeout=300)


@pytest.fixture
def scene_files(tmp_path):
    cam = {"schema": "circlecal.camera/1", "width": 320, "height": 240, "model": "brown5",
           "K": [[400, 0, 159.5], [0, 400, 119.5], [0, 0, 1]], "dist": [-0.1, 0.01, 0, 0, 0]}
    (tmp_path / "camera.json").write_text(json.dumps(cam))
    (tmp_path / "pose.json").write_text(json.dumps({"distance": 600, "tilt": 30, "roll": 10}))
    return tmp_path


def test_render_writes_image_and_truth(scene_files, capsys):
    d = scene_files
    rc = main(["render", "--target", "cumcm2008", "--camera", str(d / "camera.json"),
               "--pose", str(d / "pose.json"), "-o", str(d / "img.png"), "--truth",
               str(d / "truth.json"), "--blur", "0.7", "--noise", "1", "--seed", "4"])
    assert rc == 0
    img = cv2.imread(str(d / "img.png"), cv2.IMREAD_UNCHANGED)
    assert img.shape == (240, 320) and img.dtype == np.uint8
    truth = json.loads((d / "truth.json").read_text())
    assert truth["schema"] == "circlecal.truth/1" and len(truth["circles"]) == 5
    A = truth["circles"][0]
    x, y = np.rint(A["center_px"]).astype(int)
    assert img[y, x] < 60  # the centre of A is dark ink
    assert "fully visible: 5/5" in capsys.readouterr().out


def test_render_16_bit(scene_files):
    d = scene_files
    assert main(["render", "--target", "cumcm2008", "--camera", str(d / "camera.json"),
                 "--pose", str(d / "pose.json"), "-o", str(d / "img16.png"), "--bits",
                 "16"]) == 0
    assert cv2.imread(str(d / "img16.png"), cv2.IMREAD_UNCHANGED).dtype == np.uint16


@pytest.mark.parametrize("ext", ["svg", "pdf"])
def test_target_command(tmp_path, ext):
    out = tmp_path / f"t.{ext}"
    r = _run("target", "cumcm2008", "-o", out)
    assert r.returncode == 0, r.stderr
    head = out.read_bytes()[:5]
    assert head == (b"%PDF-" if ext == "pdf" else b"<?xml")


def _assert_error(r, fragment):
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("circlecal: error: ") and fragment in lines[0], lines[0]
    assert "Traceback" not in r.stderr


@pytest.mark.slow
def test_bad_inputs_give_one_line_and_write_nothing(scene_files):
    d = scene_files
    cam, pose = d / "camera.json", d / "pose.json"
    out, truth = d / "out.png", d / "out.json"
    (d / "bad_pose.json").write_text('{"distance": NaN}')
    (d / "trunc.json").write_text('{"width": 320, "height"')
    (d / "bad_target.yaml").write_text("circles: [{id: a, x: 0, y: 0, r: -1}]")
    (d / "huge.yaml").write_bytes(b"#" * (9 * 1024 * 1024))
    cases = [
        (["--pose", d / "bad_pose.json"], "NaN"),
        (["--camera", d / "trunc.json"], "not valid JSON"),
        (["--camera", d / "missing.json"], "does not exist"),
        (["--target", d / "bad_target.yaml"], "radius must be between"),
        (["--target", d / "huge.yaml"], "limit"),
        (["--target", "nosuchtarget"], "neither a built-in"),
        (["--truth", d / "nofolder" / "t.json"], "does not exist"),
        (["--blur", "-1"], "psf_sigma"),
        (["--gradient", "1,2,3"], "--gradient"),
        (["-o", d / "out.jpg"], "lossless"),
        (["--board-margin", "nan"], "finite"),
        (["--board-margin", "-5"], "overlap a circle"),
        (["--rim", "3"], "need --board-margin"),
        (["--jpeg", "101"], "jpeg_quality"),
        (["--motion-blur", "1e9,3"], "motion blur"),
        (["--motion-blur", "3"], "--motion-blur"),
    ]
    for extra, fragment in cases:
        args = {"--target": "cumcm2008", "--camera": cam, "--pose": pose, "-o": out,
                "--truth": truth}
        flags = []
        it = iter(extra)
        for k in it:
            v = next(it)
            args[k] = v
        for k, v in args.items():
            flags += [k, v]
        r = _run("render", *flags)
        _assert_error(r, fragment)
        assert not out.exists() and not truth.exists(), extra  # nothing partial is left
        assert not list(d.glob(".*.tmp"))


def test_usage_errors_are_one_line():
    _assert_error(_run("render", "--target"), "argument")
    _assert_error(_run("frobnicate"), "invalid choice")
    _assert_error(_run("target", "cumcm2008", "-o", "/tmp/x.docx"), ".svg or .pdf")


def test_help_describes_commands():
    r = _run("--help")
    assert r.returncode == 0 and "render" in r.stdout and "target" in r.stdout
    r = _run("render", "--help")
    assert "POSE.json" in r.stdout and "TRUTH.json" in r.stdout


@pytest.mark.slow
def test_demo_reproduces_the_published_centers(demo_run):
    tmp_path, out = demo_run
    truth = json.loads((tmp_path / "cumcm2008_truth.json").read_text())
    pub = published_tangent_px()
    for c in truth["circles"]:
        # the pose was solved so that the true centre images match the published tangent
        # solution within ~0.1 px; the ellipse centres are biased by a few tenths
        assert np.linalg.norm(np.subtract(c["center_px"], pub[c["id"]])) < 0.1
        assert 0.2 < np.linalg.norm(c["bias_px"]) < 1.0
    assert "bias" in out and out.count("(") >= 15
    img = cv2.imread(str(tmp_path / "cumcm2008_render.png"), cv2.IMREAD_GRAYSCALE)
    assert img.shape == (768, 1024)
    # task 2 on the problem's own image (shipped): every method beside the published values,
    # and computed sentences comparing them
    assert "the problem's own image" in out and "forum tangent" in out
    assert out.count("agrees with") + out.count("differs from") == 3


@pytest.mark.slow
def test_demo_task4_recovers_the_true_rig():
    from circlecal.demo import origin_scene, task4_rig
    from circlecal.rotations import rotation_angle_deg

    t4 = task4_rig(origin_scene())
    for R, T in t4.estimates.values():
        assert rotation_angle_deg(R @ t4.R_true.T) < 0.01
        assert np.linalg.norm(T - t4.T_true) < 0.05
    assert np.abs(t4.points - t4.points_true).max() < 0.05


def test_the_cli_is_parsing_and_printing_only():
    """cli.py imports no numerical library and no function of it exceeds 40 lines."""
    import ast

    import circlecal.cli as cli

    tree = ast.parse(open(cli.__file__).read())
    imported = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import)
                for a in n.names}
    imported |= {(n.module or "").split(".")[0] for n in ast.walk(tree)
                 if isinstance(n, ast.ImportFrom) and n.level == 0}
    assert not imported & {"numpy", "scipy", "cv2"}
    long = [(n.name, n.end_lineno - n.lineno + 1) for n in ast.walk(tree)
            if isinstance(n, ast.FunctionDef) and n.end_lineno - n.lineno + 1 > 40]
    assert long == []
