"""The input contract (issue 12), class by class: nothing lost, nothing invented, one line.

Every bad input gets exactly one ``circlecal: error:`` line, exit 1 or 2, no traceback, no
warning text, no file written, and its inputs unchanged. Each test is written from the class
of failure, not from one instance of it.
"""

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import pytest

import circlecal
from circlecal.cli import main
from helpers import GRID, TRUE, exact_views, run

CAMERA = {"schema": "circlecal.camera/1", "width": 320, "height": 240, "model": "brown5",
          "K": [[400, 0, 159.5], [0, 400, 119.5], [0, 0, 1]], "dist": [-0.1, 0.01, 0, 0, 0]}
POSE = {"distance": 600, "tilt": 30, "roll": 10}


def _digest(paths) -> dict:
    return {str(p): hashlib.sha256(Path(p).read_bytes()).hexdigest()
            for p in paths if Path(p).is_file()}




def assert_refused(capsys, args, fragment="", inputs=(), outputs=()):
    """The contract for a refused input."""
    before = _digest(inputs)
    rc, _, err = run(capsys, *args)
    lines = err.strip().splitlines()
    assert rc in (1, 2), (rc, err)
    assert len(lines) == 1 and lines[0].startswith("circlecal: error: "), err
    assert fragment in lines[0], lines[0]
    assert "Traceback" not in err and "Warning" not in err
    assert _digest(inputs) == before, "an input changed"
    for p in outputs:
        assert not Path(p).exists() or str(p) in before, f"{p} was written"
    return lines[0]


@pytest.fixture
def scene(tmp_path):
    (tmp_path / "camera.json").write_text(json.dumps(CAMERA))
    (tmp_path / "pose.json").write_text(json.dumps(POSE))
    (tmp_path / "target.yaml").write_text("circles:\n" + "".join(
        f"  - {{id: {c}, x: {x}, y: {y}, r: 12}}\n" for c, x, y in
        (("A", -50, 50), ("B", -20, 50), ("C", 50, 50), ("D", 50, -50), ("E", -50, -50))))
    assert main(["render", "--target", "cumcm2008", "--camera", str(tmp_path / "camera.json"),
                 "--pose", str(tmp_path / "pose.json"), "-o", str(tmp_path / "img.png"),
                 "--supersample", "2"]) == 0
    return tmp_path


# ---------------------------------------------------------------------- nothing lost
def test_no_command_writes_over_its_inputs(scene, capsys):
    d = scene
    cam, pose, img, tgt = d / "camera.json", d / "pose.json", d / "img.png", d / "target.yaml"
    inputs = [cam, pose, img, tgt]
    render = ["render", "--target", tgt, "--camera", cam, "--pose", pose]
    cases = [
        ["calibrate", img, img, img, "--target", tgt, "-o", img],
        ["calibrate", img, "--target", tgt, "-o", tgt],
        [*render, "-o", d / "new.png", "--truth", cam],
        [*render, "-o", d / "new.png", "--truth", pose],
        [*render, "-o", d / "new.png", "--truth", tgt],
        [*render, "-o", d / "new.png", "--truth", d / "." / "camera.json"],  # ./ is the same
        [*render, "-o", d / "new.png", "--truth", d / "sub" / ".." / "pose.json"],
        ["report", cam, "-o", cam],
        ["stereo", "--left", img, "--right", img, "--target", tgt, "-o", img],
        ["rectify", cam, "-o", d, "--left", d / "rectified_left.png"],
    ]
    (d / "sub").mkdir()
    (d / "rectified_left.png").write_bytes(img.read_bytes())
    inputs.append(d / "rectified_left.png")
    for args in cases:
        assert_refused(capsys, args, "", inputs, [d / "new.png"])
    # through a symlink, and through a hard link
    (d / "link.json").symlink_to(cam)
    os.link(pose, d / "hard.json")
    for out in (d / "link.json", d / "hard.json"):
        assert_refused(capsys, [*render, "-o", d / "new.png", "--truth", out], "is the input",
                       inputs, [d / "new.png"])
    # two outputs on one path
    assert_refused(capsys, [*render, "-o", d / "x.png", "--truth", d / "x.png"],
                   "the same file", inputs, [d / "x.png"])


def test_outputs_are_checked_before_the_work(scene, capsys):
    d = scene
    for out, fragment in ((d / "nofolder" / "cam.json", "does not exist"),
                          (d, "is a folder"), (d / "img.png" / "cam.json", "does not exist")):
        line = assert_refused(capsys, ["calibrate", d / "img.png", "--target", "cumcm2008",
                                       "-o", out], fragment, [d / "img.png"])
        assert str(out) in line or str(out.parent) in line  # the path is named


def test_replaced_files_keep_their_mode_and_symlinks_their_place(scene, capsys):
    d = scene
    render = ["render", "--target", "cumcm2008", "--camera", d / "camera.json", "--pose",
              d / "pose.json", "--supersample", "2"]
    out = d / "out.png"
    out.write_bytes(b"old")
    out.chmod(0o640)
    assert run(capsys, *render, "-o", out)[0] == 0
    assert out.stat().st_mode & 0o777 == 0o640 and out.read_bytes()[:4] == b"\x89PNG"
    real = d / "real.png"
    real.write_bytes(b"old")
    (d / "alias.png").symlink_to(real)
    assert run(capsys, *render, "-o", d / "alias.png")[0] == 0
    assert (d / "alias.png").is_symlink() and real.read_bytes()[:4] == b"\x89PNG"


# ---------------------------------------------------------------------- nothing invented
def test_a_grid_is_not_taken_for_an_explicit_target(capsys):
    """cumcm2008 in photos of circle grids: five dots of a lattice are not the target."""
    from circlecal.datasets import image_set

    for name in ("boofcv-circle-asym", "boofcv-circle-hexagonal"):
        for p in image_set(name)[:3]:
            assert_refused(capsys, ["detect", p, "--target", "cumcm2008"], "", [p])
    shot = circlecal.render(GRID, TRUE, {"distance": 500, "tilt": 25,
                                         "look_at": list(GRID.centers.mean(axis=0))},
                            blur=0.7, supersample=4)
    with pytest.raises(circlecal.InputError,
                       match=r"another pattern|times its radius|not circles on the plane"):
        circlecal.detect(shot.image, "cumcm2008")
    assert len(circlecal.detect(shot.image, GRID).ids) == len(GRID)  # the right spec works


def test_a_block_of_a_larger_grid_is_not_the_target():
    """Through the check itself: a 4x5 block of a 7x6 lattice, with the rest in view."""
    from circlecal.detection.identify import check_distinguishable
    from circlecal.targets import target_from_dict

    big = target_from_dict({"grid": {"rows": 6, "cols": 7, "spacing": 20, "radius": 6}})
    small = target_from_dict({"grid": {"rows": 4, "cols": 5, "spacing": 20, "radius": 6}})
    H = np.array([[2.0, 0.1, 100], [0.05, 2.1, 80], [1e-4, 2e-4, 1]])
    pts = big.centers @ H[:2, :2].T + H[:2, 2]
    w = big.centers @ H[2, :2] + H[2, 2]
    centers = pts / w[:, None]
    axes = np.full((len(centers), 2), 12.0 / np.sqrt(w[:, None]))
    block = {f"r{i}c{j}": big.index_of(f"r{i + 1}c{j + 1}") for i in range(4) for j in range(5)}
    with pytest.raises(circlecal.InputError, match="continues beyond"):
        check_distinguishable(block, centers, axes, small)
    whole = {i: k for k, i in enumerate(big.ids)}
    check_distinguishable(whole, centers, axes, big)  # the whole grid is fine


def _rig_pairs(n=6, noise=0.02, seed=0):
    from circlecal.calibration.mono import CalibrationView
    from circlecal.conics import fit_ellipse_direct
    from circlecal.rotations import axis_angle_matrix
    from circlecal.simulate.scenes import exact_edge_points, rig_views

    right = circlecal.Camera(1280, 960, 1150, 1152, 650.0, 470.0, dist=[-0.15, 0.05])
    R = axis_angle_matrix(np.array([0.0, 1.0, 0.0]), np.radians(5.0))
    T = np.array([-120.0, 1.0, 2.0])
    rng = np.random.default_rng(seed)
    poses = rig_views(GRID, TRUE, right, R, T, n, (450, 700), (10, 40), rng)

    def view(cam, Rv, tv, name):
        e = exact_edge_points(GRID, cam, Rv, tv, noise_px=noise, rng=rng)
        return CalibrationView(name, list(GRID.ids), GRID.points3d, e,
                               [np.ones(len(x)) for x in e], [fit_ellipse_direct(x) for x in e],
                               cam.size)

    pairs = [(view(TRUE, Rv, tv, f"l{k}"), view(right, R @ Rv, R @ tv + T, f"r{k}"))
             for k, (Rv, tv) in enumerate(poses)]
    return pairs, right


def test_a_rig_of_one_camera_twice_is_refused():
    pairs, _ = _rig_pairs()
    same = [(left, left) for left, _ in pairs]
    with pytest.raises(circlecal.InputError, match="not significant"):
        circlecal.calibrate_rig([p[0] for p in same], [p[1] for p in same], GRID,
                                left_camera=TRUE, right_camera=TRUE)
    # and a rig file with no baseline is refused where it is read
    doc = {"schema": "circlecal.rig/1", "left": TRUE.to_dict(), "right": TRUE.to_dict(),
           "R": np.eye(3).tolist(), "T": [0.0, 0.0, 0.0]}
    from circlecal.exports import rig_from_document

    with pytest.raises(circlecal.InputError, match="baseline"):
        rig_from_document(doc)


def test_mis_paired_images_are_named_and_refused_when_they_dominate():
    pairs, right = _rig_pairs(n=8)
    left = [p[0] for p in pairs]
    rights = [p[1] for p in pairs]
    good = circlecal.calibrate_rig(left, rights, GRID, left_camera=TRUE, right_camera=right)
    assert good.mispaired == [] and not any("left out" in n for n in good.notes)
    # two pairs swapped with each other: named, left out, and the rig is unchanged
    one = rights[:]
    one[2], one[5] = one[5], one[2]
    res = circlecal.calibrate_rig(left, one, GRID, left_camera=TRUE, right_camera=right)
    assert set(res.mispaired) == {"l2", "l5"} and any("l2" in n for n in res.notes)
    assert np.linalg.norm(res.rig.T - good.rig.T) < 0.05
    # the whole right list reversed: most pairs disagree, so nothing is guessed
    with pytest.raises(circlecal.InputError, match="same order"):
        circlecal.calibrate_rig(left, rights[::-1], GRID, left_camera=TRUE, right_camera=right)


def test_swapped_camera_files_are_refused():
    pairs, right = _rig_pairs()
    left = [p[0] for p in pairs]
    rights = [p[1] for p in pairs]
    with pytest.raises(circlecal.InputError, match="swapped"):
        circlecal.calibrate_rig(left, rights, GRID, left_camera=right, right_camera=TRUE)


def test_a_repeated_view_counts_once():
    views, _ = exact_views(TRUE, n=6, noise=0.02)
    once = circlecal.calibrate(views, GRID, model="brown5", fix=("k3",))
    twice = circlecal.calibrate([*views, views[2], views[4]], GRID, model="brown5",
                                fix=("k3",))
    assert twice.duplicates == [("v2", "v2"), ("v4", "v4")]
    assert np.allclose(twice.camera.intrinsics, once.camera.intrinsics)
    assert twice.std == once.std  # the sigma is not shrunk by a repeat
    # one view three times is one view: brown5 cannot come from it, nor auto choose a model
    with pytest.raises(circlecal.InputError, match="one view"):
        circlecal.calibrate([views[0]] * 3, GRID, model="brown5")
    with pytest.raises(circlecal.InputError, match="1 given"):
        circlecal.calibrate([views[0]] * 3, GRID)


def test_locate_csv_with_a_byte_order_mark_and_row_numbers(tmp_path, capsys):
    rig = {"schema": "circlecal.rig/1", "left": TRUE.to_dict(), "right": TRUE.to_dict(),
           "R": np.eye(3).tolist(), "T": [-100.0, 0.0, 0.0]}
    (tmp_path / "rig.json").write_text(json.dumps(rig))
    X = np.array([[0.0, 0, 600], [10, 5, 650], [-20, 8, 700], [5, -10, 620], [1, 1, 800]])
    pl = TRUE.project(X)
    pr = TRUE.project(X, np.zeros(3), np.array([-100.0, 0, 0]))
    rows = "\n".join(",".join(f"{v:.6f}" for v in (*a, *b)) for a, b in zip(pl, pr))
    (tmp_path / "p.csv").write_bytes("\ufeff".encode() + rows.encode())
    rc, out, _ = run(capsys, "locate", tmp_path / "rig.json", "--csv", tmp_path / "p.csv")
    body = [ln for ln in out.splitlines()[1:] if ln.strip()]
    assert rc == 0 and len(body) == 5 and [ln.split()[0] for ln in body] == list("12345")
    # a first line that holds numbers is data: a bad one is an error, never a dropped header
    (tmp_path / "q.csv").write_text("1,2,3,x\n" + rows)
    assert_refused(capsys, ["locate", tmp_path / "rig.json", "--csv", tmp_path / "q.csv"],
                   "line 1")
    (tmp_path / "h.csv").write_text("xl,yl,xr,yr\n" + rows)
    assert run(capsys, "locate", tmp_path / "rig.json", "--csv", tmp_path / "h.csv")[0] == 0


# ---------------------------------------------------------------------- one line, not many
def test_extreme_numbers_give_one_line(scene, capsys):
    d = scene
    cam, pose, img = d / "camera.json", d / "pose.json", d / "img.png"
    render = ["render", "--target", "cumcm2008", "--camera", cam, "--pose", pose,
              "-o", d / "o.png", "--supersample", "2"]

    def doc(name, content):
        p = d / name
        p.write_text(content if isinstance(content, str) else json.dumps(content))
        return p

    big_grid = doc("g.yaml", "grid: {rows: 3, cols: 3, spacing: 1.0e+308, radius: 1}")
    tiny = doc("t.yaml", "grid: {rows: 3, cols: 3, spacing: 1e-9, radius: 3e-10}")
    far = doc("far.json", {"R": np.eye(3).tolist(), "t": [0, 0, 1e308]})
    wild = doc("wild.json", {**CAMERA, "dist": [1e308, 0, 0, 0, 0]})
    rig0 = doc("rig0.json", {"schema": "circlecal.rig/1", "left": CAMERA, "right": CAMERA,
                             "R": np.eye(3).tolist(), "T": [0, 0, 0]})
    rigbig = doc("rigbig.json", {"schema": "circlecal.rig/1", "left": CAMERA, "right": CAMERA,
                                 "R": np.eye(3).tolist(), "T": [1e308, 0, 0]})
    rigok = doc("rigok.json", {"schema": "circlecal.rig/1", "left": CAMERA, "right": CAMERA,
                               "R": np.eye(3).tolist(), "T": [-100, 0, 0]})
    notrot = doc("notrot.json", {"schema": "circlecal.rig/1", "left": CAMERA, "right": CAMERA,
                                 "R": (2 * np.eye(3)).tolist(), "T": [-100, 0, 0]})
    import cv2

    cv2.imwrite(str(d / "one.png"), np.zeros((1, 1), np.uint8))
    (d / "trunc.png").write_bytes(img.read_bytes()[:300])
    cases = [
        (["target", big_grid, "-o", d / "g.svg"], "printable"),
        (["target", tiny, "-o", d / "t.svg"], "printable"),
        (["calibrate", img, "--target", "cumcm2008", "-o", d / "c.json", "--focal", "1e308"],
         "focal"),
        (["calibrate", img, "--target", "cumcm2008", "-o", d / "c.json", "--f-scale", "0"],
         "loss scale"),
        (["render", "--target", "cumcm2008", "--camera", cam, "--pose", far, "-o", d / "o.png"],
         "10 km"),
        ([*render, "--seed", "-1"], "seed"),
        (["locate", rig0, "--left", "1,2", "--right", "3,4"], "baseline"),
        (["locate", rigbig, "--left", "1,2", "--right", "3,4"], "baseline"),
        (["locate", notrot, "--left", "1,2", "--right", "3,4"], "not a rotation"),
        (["render", "--target", "cumcm2008", "--camera", wild, "--pose", pose, "-o",
          d / "o.png"], "distortion"),
        (["locate", rigok, "--left", "1e308,100", "--right", "3,4"], "outside"),
        (["detect", d / "one.png", "--target", "cumcm2008"], "too small"),
        (["calibrate", img, d / "one.png", "--target", "cumcm2008", "-o", d / "c.json"],
         "one.png"),
        (["detect", d / "trunc.png", "--target", "cumcm2008"], "cannot be decoded"),
    ]
    for args, fragment in cases:
        assert_refused(capsys, args, fragment, [cam, pose, img],
                       [d / "o.png", d / "c.json", d / "g.svg", d / "t.svg"])
    # a negative coordinate is a value, not an option
    err = run(capsys, "locate", rigok, "--left", "-5000,240", "--right", "3,4")[2]
    assert "expected one argument" not in err


def test_silent_acceptance_is_refused(scene, capsys):
    d = scene
    img, cam = d / "img.png", d / "camera.json"
    rig = d / "rig.json"
    rig.write_text(json.dumps({"schema": "circlecal.rig/1", "left": CAMERA, "right": CAMERA,
                               "R": np.eye(3).tolist(), "T": [-100, 0, 0]}))
    (d / "dup.yaml").write_text("grid: {rows: 3, cols: 3, spacing: 20, radius: 5}\n"
                                "grid: {rows: 4, cols: 3, spacing: 20, radius: 5}\n")
    (d / "pinhole.json").write_text(json.dumps({**CAMERA, "model": "pinhole"}))
    calib = ["calibrate", img, "--target", "cumcm2008", "-o", d / "c.json"]
    cases = [
        ([*calib, "--outlier-sigma", "0"], "outlier sigma"),
        ([*calib, "--outlier-sigma", "-3"], "outlier sigma"),
        (["locate", rig, "--csv", d / "x.csv", "--left", "1,2"], "not both"),
        (["study", "--only", "", "-o", d], "names no study"),
        ([*calib, "--model", "radial2", "--fix", "k3"], "no k3"),
        (["target", d / "dup.yaml", "-o", d / "x.svg"], "duplicate key"),
        (["detect", img, "--target", "cumcm2008", "--camera", d / "pinhole.json"], "pinhole"),
        (["detect", img, "--target", "cumcm2008", "--camera", rig], "rig/1"),
    ]
    for args, fragment in cases:
        assert_refused(capsys, args, fragment, [img, cam, rig], [d / "c.json", d / "x.svg"])


def test_detect_gives_the_problem_frame_only_for_the_problem(scene, capsys):
    d = scene
    rc, out, _ = run(capsys, "detect", d / "img.png", "--target", "cumcm2008", "--camera",
                     d / "camera.json", "--json")
    assert rc == 0 and all("center_problem_mm" in c for c in json.loads(out)["circles"])
    rc, out, _ = run(capsys, "detect", d / "img.png", "--target", d / "target.yaml",
                     "--camera", d / "camera.json", "--json")
    assert rc == 0 and not any("center_problem_mm" in c for c in json.loads(out)["circles"])


def test_a_truncated_image_gives_one_line_even_from_the_decoder(tmp_path, capfd):
    """libpng and libjpeg write to file descriptor 2 themselves: that is silenced too."""
    import cv2

    img = np.full((60, 80), 200, np.uint8)
    cv2.circle(img, (40, 30), 10, 20, -1)
    for ext in (".png", ".jpg"):
        buf = cv2.imencode(ext, img)[1]
        path = tmp_path / f"cut{ext}"
        path.write_bytes(buf.tobytes()[: len(buf) // 2])
        rc = main(["detect", str(path), "--target", "cumcm2008"])
        err = capfd.readouterr().err
        lines = err.strip().splitlines()
        assert rc == 1 and len(lines) == 1 and lines[0].startswith("circlecal: error: "), err


def test_a_rig_report_shows_the_jointly_refined_sigmas(tmp_path, capsys):
    examples = Path(__file__).resolve().parents[1] / "docs" / "examples"
    out = tmp_path / "rig.html"
    rc, _, _ = run(capsys, "report", examples / "rig.json", "-o", out)
    html = out.read_text()
    doc = json.loads((examples / "rig.json").read_text())
    assert rc == 0 and doc["left_std"]["fx"] > 0
    # the parameter table's fx row carries a number, not "fixed"
    row = html[html.index("<td>fx</td>"):][:200]
    assert "fixed" not in row


def test_images_whose_header_claims_too_many_pixels_are_refused_before_decoding(tmp_path,
                                                                                capsys):
    """A PNG and a JPEG header that claim 100000x100000 (a decompression bomb): one line,
    exit 1, from the header alone (OpenCV's own refusal was an internal error)."""
    import struct
    import zlib

    from circlecal.cli import main

    ihdr = struct.pack(">IIBBBBB", 100000, 100000, 8, 0, 0, 0, 0)
    png = (b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + ihdr +
           struct.pack(">I", zlib.crc32(b"IHDR" + ihdr)))
    jpg = (b"\xff\xd8\xff\xc0" + struct.pack(">HBHHB", 11, 8, 100000 % 65536, 60000, 1) +
           b"\x01\x11\x00" + b"\xff\xd9")
    for name, data in (("huge.png", png), ("huge.jpg", jpg)):
        (tmp_path / name).write_bytes(data)
        assert main(["detect", str(tmp_path / name), "--target", "cumcm2008"]) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "by its header: over the limit" in err[0]


def test_demo_refuses_an_output_folder_that_is_a_file(tmp_path, capsys):
    from circlecal.cli import main

    f = tmp_path / "afile"
    f.write_text("x")
    for out in (f, f / "sub"):
        assert main(["demo", "--out", str(out)]) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("circlecal: error: ")
    assert f.read_text() == "x"
