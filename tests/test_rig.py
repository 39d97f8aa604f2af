"""Rigs of N cameras: the camera graph, the joint calibration against the truth, N-view
triangulation against the reprojection-error minimiser, the exports read back, rig/1
compatibility, and the `rig` / `locate --view` commands with their bad input."""

import ast
import json
import shutil
import subprocess

import cv2
import numpy as np
import pytest
import yaml
from scipy.optimize import least_squares

from circlecal.calibration.multirig import calibrate_cameras, camera_graph, initial_extrinsics
from circlecal.calibration.stereo import calibrate_rig as calibrate_stereo
from circlecal.camera import CameraModel
from circlecal.cli import main
from circlecal.errors import InputError
from circlecal.exports import kalibr_camchain, mrcal_cameramodel, multirig_opencv_yaml
from circlecal.io import encode_image
from circlecal.rotations import axis_angle_matrix, rotation_angle_deg
from circlecal.simulate.render import RenderSettings, render
from circlecal.simulate.rigs import rig_scene
from circlecal.targets import target_from_dict
from circlecal.triangulate import MultiRig, Rig
from helpers import exact_rig_views

SPEC = {"grid": {"rows": 11, "cols": 4, "spacing": 20, "radius": 6, "layout": "asymmetric"}}
GRID = target_from_dict(SPEC)
BROWN = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2")


def _centres(R, T):
    return -np.einsum("nji,nj->ni", R, T)


@pytest.fixture(scope="module")
def ring():
    scene = rig_scene("ring", GRID, 20, np.random.default_rng(1))
    rng = np.random.default_rng(5)
    start = [CameraModel.from_vector(c.intrinsics * (1 + 1e-3 * rng.normal(size=13)), c.width,
                                     c.height, "brown5") for c in scene.cameras]
    res = calibrate_cameras(start, scene.names, exact_rig_views(scene, GRID), [f"m{m}" for m in
                                                                range(len(scene.poses))],
                            [BROWN] * 4)
    return scene, res


# ---------------------------------------------------------------------- the graph
def test_graph_chain_takes_the_only_path_and_ring_the_best_supported():
    chain = camera_graph(list("abcd"), np.array([[1, 1, 0, 0, 0], [1, 1, 1, 0, 0],
                                                 [0, 0, 1, 1, 0], [0, 0, 0, 1, 1]], bool))
    assert chain.path(3) == [0, 1, 2, 3]
    # a ring where a-d shares 3 moments and a-b-c-d one each: d joins through a
    seen = np.zeros((4, 6), bool)
    seen[[0, 1], 0] = seen[[1, 2], 1] = seen[[2, 3], 2] = True
    seen[[0, 3], 3:] = True
    ring = camera_graph(list("abcd"), seen)
    assert ring.path(3) == [0, 3] and ring.path(2) == [0, 3, 2]
    assert ring.shared[0, 2] == 0  # opposite cameras share nothing


def test_graph_refuses_disconnected_and_blind_cameras_by_name():
    seen = np.array([[1, 1, 0], [1, 1, 0], [0, 0, 1], [0, 0, 1]], bool)
    with pytest.raises(InputError, match="cameras c, d share no view"):
        camera_graph(list("abcd"), seen)
    with pytest.raises(InputError, match="camera c see the target in none"):
        camera_graph(list("abc"), np.array([[1, 1], [1, 1], [0, 0]], bool))


def test_averaging_over_a_loop_recovers_exact_extrinsics():
    scene = rig_scene("ring", GRID, 20, np.random.default_rng(2))
    poses = {(c, m): scene.camera_pose(c, m) for c in range(4) for m in range(20)
             if scene.seen[c, m]}
    graph = camera_graph(scene.names, scene.seen)
    R, T = initial_extrinsics(graph, poses)
    for c in range(4):
        assert rotation_angle_deg(R[c] @ scene.R[c].T) < 1e-9
        assert np.allclose(T[c], scene.T[c], atol=1e-8)


# ---------------------------------------------------------------------- calibration
def test_ring_rig_recovers_every_camera_within_its_sigma(ring):
    scene, res = ring
    assert scene.seen[0] @ scene.seen[2] == 0 and scene.seen[1] @ scene.seen[3] == 0
    true_C = _centres(scene.R, scene.T)
    for c in range(1, 4):
        rot = rotation_angle_deg(res.R[c] @ scene.R[c].T)
        dC = res.positions_mm[c] - true_C[c]
        assert rot < 0.02 and np.linalg.norm(dC) < 0.3
        z = dC / res.position_std_mm[c]
        assert np.all(np.abs(z) < 5), z
    assert res.rms_px < 0.01
    for cam, true in zip(res.cameras, scene.cameras):
        assert abs(cam.fx - true.fx) < 0.5


def test_two_camera_case_equals_the_stereo_calibration():
    scene = rig_scene("line", GRID, 8, np.random.default_rng(4))
    views = exact_rig_views(scene, GRID, seed=3)
    both = [m for m in range(8) if scene.seen[0, m] and scene.seen[1, m]]
    pairs = [(views[0][m], views[1][m]) for m in both]
    a, b = scene.cameras[0], scene.cameras[1]
    st = calibrate_stereo(a, b, pairs)
    nr = calibrate_cameras([a, b], ["left", "right"], [[views[0][m] for m in both],
                                                       [views[1][m] for m in both]],
                           [str(m) for m in both], [(), ()])
    assert rotation_angle_deg(st.rig.R @ nr.R[1].T) < 1e-7
    assert np.allclose(st.rig.T, nr.T[1], atol=1e-6)
    k = st.parameters.index("rig.rx")
    assert np.allclose(st.covariance[k:k + 6, k:k + 6], nr.extrinsic_covariance[1],
                       rtol=1e-4, atol=1e-14)


def test_same_camera_twice_is_refused():
    scene = rig_scene("line", GRID, 6, np.random.default_rng(6))
    views = exact_rig_views(scene, GRID, seed=1)
    with pytest.raises(InputError, match="stand at one place"):
        calibrate_cameras([scene.cameras[0]] * 2, ["a", "b"], [views[0], views[0]],
                          [str(m) for m in range(6)], [(), ()])


# ---------------------------------------------------------------------- triangulation
def _three():
    cam = CameraModel(1280, 960, 1200, 1190, 640, 480, 0, np.array([-0.2, 0.08, 1e-3, 0]))
    R = np.stack([np.eye(3), axis_angle_matrix(np.array([0, 1.0, 0]), np.radians(-8)),
                  axis_angle_matrix(np.array([0.2, 1.0, 0]), np.radians(-16))])
    T = np.array([[0, 0, 0], [-100.0, 1, 5], [-200.0, -2, 20]])
    return MultiRig(["a", "b", "c"], [cam] * 3, R, T)


def test_n_view_point_is_the_reprojection_error_minimiser():
    rig = _three()
    rng = np.random.default_rng(0)
    X = rng.uniform([-100, -80, 600], [100, 80, 900], (6, 3))
    px = np.stack([rig.project(c, X) for c in range(3)]) + rng.normal(0, 0.5, (3, 6, 2))
    got = rig.triangulate(px, sigma_px=0.5)
    for k in range(6):
        def reprojection(x, k=k):
            return np.concatenate([(rig.project(c, x) - px[c, k]).ravel() for c in range(3)])

        ref = least_squares(reprojection, X[k] + 5, xtol=1e-15, ftol=1e-15, gtol=1e-15).x
        assert np.allclose(got.points[k], ref, atol=1e-7)
    assert got.views.tolist() == [3] * 6 and not any(got.outlier)


def test_n_view_covariance_is_honest_and_three_views_beat_two():
    rig = _three()
    rng = np.random.default_rng(1)
    X = np.array([[20.0, -10, 750]])
    z, err2, err3 = [], [], []
    for _ in range(300):
        px = np.stack([rig.project(c, X) for c in range(3)]) + rng.normal(0, 0.3, (3, 1, 2))
        r3 = rig.triangulate(px, 0.3)
        r2 = rig.triangulate({"a": px[0], "b": px[1]}, 0.3)
        d = r3.points[0] - X[0]
        z.append(d @ np.linalg.solve(r3.covariance[0], d) / 3)
        err3.append(np.linalg.norm(d))
        err2.append(np.linalg.norm(r2.points[0] - X[0]))
    assert 0.8 < np.mean(z) < 1.25
    assert np.sqrt(np.mean(np.square(err3))) < np.sqrt(np.mean(np.square(err2)))


def test_an_outlier_view_is_named_and_left_out():
    rig = MultiRig(["a", "b", "c", "d"], [_three().cameras[0]] * 4,
                   np.concatenate([_three().R, _three().R[1:2]]),
                   np.concatenate([_three().T, [[50.0, -40, 0]]]))
    X = np.array([[0.0, 10, 800]])
    px = {n: rig.project(n, X) for n in rig.names}
    px["c"] = px["c"] + [4.0, -3.0]
    got = rig.triangulate(px, sigma_px=0.1)
    assert got.outlier == ["c"] and got.views[0] == 3
    assert np.allclose(got.points[0], X[0], atol=1e-6)
    assert got.residuals_px[0, 2] > 3 and got.consistent[0]
    with pytest.raises(InputError, match="seen by 1 camera"):
        rig.triangulate({"a": px["a"]})
    with pytest.raises(InputError, match="behind camera"):  # rays that do not meet in front
        rig.triangulate({"a": [[-5000.0, 400.0]], "b": px["b"]})


# ---------------------------------------------------------------------- exports
def test_exports_read_back(ring, tmp_path):
    _, res = ring
    rig = res.rig
    path = tmp_path / "rig.yaml"
    path.write_text(multirig_opencv_yaml(rig, res.rms_px))
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert int(fs.getNode("nb_cameras").real()) == 4
    for k in range(4):
        assert np.allclose(fs.getNode(f"K_{k}").mat(), rig.cameras[k].K, rtol=1e-15)
        assert np.allclose(fs.getNode(f"R_{k}").mat(), rig.R[k], atol=1e-15)
        assert np.allclose(fs.getNode(f"T_{k}").mat().ravel(), rig.T[k], atol=1e-12)
    # Kalibr: the chain of T_cn_cnm1 (metres) composes to each camera's extrinsics
    radtan = MultiRig(rig.names, [CameraModel.from_vector(
        np.r_[c.intrinsics[:4], 0, c.intrinsics[5:9], np.zeros(4)], c.width, c.height,
        "brown5") for c in rig.cameras], rig.R, rig.T)
    chain = yaml.safe_load(kalibr_camchain(radtan))
    M = np.eye(4)
    for k in range(4):
        cam = chain[f"cam{k}"]
        assert cam["camera_model"] == "pinhole" and cam["distortion_model"] == "radtan"
        assert cam["resolution"] == [rig.cameras[k].width, rig.cameras[k].height]
        assert np.allclose(cam["intrinsics"], radtan.cameras[k].intrinsics[[0, 1, 2, 3]])
        if k:
            M = np.array(cam["T_cn_cnm1"]) @ M
            assert np.allclose(M[:3, :3], rig.R[k], atol=1e-12)
            assert np.allclose(M[:3, 3] * 1000, rig.T[k], atol=1e-9)
    k3 = rig.cameras[1].intrinsics.copy()
    k3[9] = 0.01
    strained = MultiRig(rig.names, [rig.cameras[0], CameraModel.from_vector(
        k3, 1280, 960, "brown5"), *rig.cameras[2:]], rig.R, rig.T)
    with pytest.raises(InputError, match="cam1's brown5 model has k3"):
        kalibr_camchain(strained)  # Kalibr's radtan cannot hold k3
    # mrcal: mrcal's own parser where it is installed (Debian's python3-mrcal), else the
    # documented fields
    text = mrcal_cameramodel(rig, 2)
    doc = ast.literal_eval(text.split("\n", 1)[1])
    assert doc["lensmodel"] == "LENSMODEL_OPENCV5" and doc["imagersize"] == [1280, 960]
    assert np.allclose(np.array(doc["extrinsics"][3:]) * 1000, rig.T[2])
    (tmp_path / "c.cameramodel").write_text(text)
    probe = np.array([[30.0, -20.0, 700.0]])
    py = shutil.which("python3", path="/usr/bin")
    if py and subprocess.run([py, "-c", "import mrcal"], capture_output=True).returncode == 0:
        code = ("import mrcal, numpy as np, sys; m = mrcal.cameramodel(sys.argv[1]); "
                "print(*mrcal.project(np.array([0.03, -0.02, 0.7]), *m.intrinsics()), "
                "*m.extrinsics_rt_fromref())")
        out = subprocess.run([py, "-c", code, str(tmp_path / "c.cameramodel")],
                             capture_output=True, text=True, check=True).stdout.split()
        vals = np.array(out, float)
        assert np.allclose(vals[:2], rig.cameras[2].project(probe)[0], atol=1e-6)
        assert np.allclose(vals[5:] * 1000, rig.T[2], atol=1e-9)


def test_rig2_document_round_trips_and_rig1_still_reads(ring, tmp_path):
    _, res = ring
    res.save(tmp_path / "rig.json")
    doc = json.loads((tmp_path / "rig.json").read_text())
    assert doc["schema"] == "circlecal.rig/2" and [c["name"] for c in doc["cameras"]] == \
        res.names
    assert np.allclose(doc["extrinsics"][0]["R"], np.eye(3))
    back = MultiRig.load(tmp_path / "rig.json")
    for c in range(4):
        assert np.allclose(back.R[c], res.R[c]) and np.allclose(back.T[c], res.T[c])
        assert np.allclose(back.cameras[c].intrinsics, res.cameras[c].intrinsics)
    # a rig/1 file is a MultiRig of cameras left and right
    two = _three().pair("a", "b")
    from circlecal.calibration.stereo import StereoResult

    st = StereoResult(two, "joint", [], [], np.zeros((0, 3)), np.zeros((0, 3)), [], [], 0.0,
                      0.0, np.zeros(3))
    st.save(tmp_path / "rig1.json")
    old = MultiRig.load(tmp_path / "rig1.json")
    assert old.names == ["left", "right"] and np.allclose(old.pair(0, 1).T, two.T)
    assert isinstance(Rig.load(tmp_path / "rig1.json"), Rig)


# ---------------------------------------------------------------------- the commands
def _render_rig(folder, scene):
    """Every camera's image of every moment; a camera that does not see the board's front
    gets an empty (grey) frame."""
    for c, name in enumerate(scene.names):
        (folder / name).mkdir()
        cam = scene.cameras[c]
        for m in range(len(scene.poses)):
            if scene.seen[c, m]:
                img = render(GRID, cam, *scene.camera_pose(c, m),
                             RenderSettings(psf_sigma=0.7, read_noise=1.0, seed=m + 31 * c,
                                            supersample=4)).image
            else:
                img = np.full((cam.height, cam.width), 120, np.uint8)
            (folder / name / f"m{m:02d}.png").write_bytes(encode_image(img, "x.png"))


@pytest.mark.slow
def test_rig_command_and_locate_views(tmp_path, capsys):
    scene = rig_scene("line", GRID, 7, np.random.default_rng(8))
    _render_rig(tmp_path, scene)
    (tmp_path / "grid.json").write_text(json.dumps(SPEC))
    args = ["rig", *[a for n in scene.names for a in ("--camera", str(tmp_path / n))],
            "--target", str(tmp_path / "grid.json"), "--model", "brown5", "--fix", "k3",
            "--board", "flat",
            "--jobs", "1", "-o", str(tmp_path / "rig.json")]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "rig of 3 cameras" in out and "cam2 via" in out
    rig = MultiRig.load(tmp_path / "rig.json")
    true_C = _centres(scene.R, scene.T)
    for c in range(3):
        C = -rig.R[c].T @ rig.T[c]
        assert np.linalg.norm(C - true_C[c]) < 0.5
        assert rotation_angle_deg(rig.R[c] @ scene.R[c].T) < 0.05
    # Kalibr (brown5 with k3 held is radtan) and mrcal exports from the command line
    assert main([*args[:-1], str(tmp_path / "chain.yaml"), "--format", "kalibr"]) == 0
    assert set(yaml.safe_load((tmp_path / "chain.yaml").read_text())) == {"cam0", "cam1",
                                                                          "cam2"}
    (tmp_path / "mrcal").mkdir()
    assert main([*args[:-1], str(tmp_path / "mrcal"), "--format", "mrcal"]) == 0
    assert sorted(p.name for p in (tmp_path / "mrcal").iterdir()) == [
        "cam0.cameramodel", "cam1.cameramodel", "cam2.cameramodel"]
    capsys.readouterr()
    X = np.array([[5.0, 12.0, 700.0]])
    views = [f"{n}={','.join(repr(float(v)) for v in rig.project(n, X)[0])}"
             for n in rig.names]
    assert main(["locate", str(tmp_path / "rig.json"), *[a for v in views
                                                          for a in ("--view", v)],
                 "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["schema"] == "circlecal.points/2"
    assert np.allclose(doc["points"][0]["point_mm"], X[0], atol=1e-6)


@pytest.mark.slow
def test_rig_command_bad_input(tmp_path, capsys):
    scene = rig_scene("ring", GRID, 5, np.random.default_rng(9))
    _render_rig(tmp_path, scene)
    (tmp_path / "grid.json").write_text(json.dumps(SPEC))
    out = tmp_path / "rig.json"

    def run(*cams, extra=()):
        code = main(["rig", *[a for n in cams for a in ("--camera", str(n))], "--target",
                     str(tmp_path / "grid.json"), "--model", "radial2", "--jobs", "1",
                     "-o", str(out), *extra])
        return code, capsys.readouterr().err.strip()

    # opposite cameras of the ring alone share no view
    code, err = run(tmp_path / "cam0", tmp_path / "cam2")
    assert code != 0 and err.startswith("circlecal: error:") and "cam2" in err
    assert "no view of the target" in err and "\n" not in err and not out.exists()
    # unequal lists whose names pair nothing
    other = tmp_path / "other"
    other.mkdir()
    for k, f in enumerate(sorted((tmp_path / "cam1").iterdir())[:-1]):
        shutil.copy(f, other / f"x{k}.png")
    code, err = run(tmp_path / "cam0", other)
    assert code != 0 and "differ in length" in err and "other" in err and not out.exists()
    # one image of another size mid-list
    bad = sorted((tmp_path / "cam1").iterdir())[1]
    cv2.imwrite(str(bad), np.full((480, 640), 200, np.uint8))
    code, err = run(tmp_path / "cam0", tmp_path / "cam1")
    assert code != 0 and "camera cam1" in err and "640x480" in err and not out.exists()


def test_rig_report_shows_every_camera_and_small_pairwise_epipolar_errors(ring, tmp_path):
    from circlecal.report.reports import pairwise_epipolar, write_report

    _, res = ring
    res.save(tmp_path / "rig.json")
    doc = json.loads((tmp_path / "rig.json").read_text())
    ep = pairwise_epipolar(doc)
    # neighbours share moments, opposite cameras none
    assert set(ep) == {("cam0", "cam1"), ("cam0", "cam3"), ("cam1", "cam2"), ("cam2", "cam3")}
    for d in ep.values():
        assert np.sqrt(np.mean(d**2)) < 0.02
    html = (tmp_path / "r.html")
    write_report(tmp_path / "rig.json", html)
    text = html.read_text()
    assert text.count("camera cam") >= 4 and "Pairwise epipolar error" in text
    assert text.count("<img") == 1 + 4  # the top view and each camera's residuals


def test_a_camera_whose_lens_model_folds_over_is_named(monkeypatch):
    """A camera model that cannot be inverted at its own image points stops the rig with one
    error that names the camera and its model (it said only that some points lay outside a
    lens model's valid domain)."""
    from circlecal.calibration import multirig

    scene = rig_scene("line", GRID, 4, np.random.default_rng(3))
    solve_pose = multirig.solve_pose

    def refuse(camera, *args, **kw):
        if camera is scene.cameras[2]:
            raise InputError("some image points lie outside the lens model's valid domain")
        return solve_pose(camera, *args, **kw)

    monkeypatch.setattr(multirig, "solve_pose", refuse)
    with pytest.raises(InputError, match=r"^camera cam2 \(brown5 model\): some image points"):
        calibrate_cameras(scene.cameras, scene.names, exact_rig_views(scene, GRID),
                          [f"m{m}" for m in range(len(scene.poses))], [BROWN] * 3)


@pytest.mark.slow
def test_the_readme_three_camera_script_matches_the_cli(tmp_path, capsys):
    import os
    import re
    from pathlib import Path

    text = (Path(__file__).parents[1] / "README.md").read_text()
    script = re.search(r"<!-- three-cameras -->\s*```python\n(.*?)```", text, re.S).group(1)
    scene = rig_scene("line", GRID, 6, np.random.default_rng(12))
    for c, name in enumerate(scene.names):
        (tmp_path / name).mkdir()
        for m in range(6):
            assert scene.seen[c, m] or m > 0  # the script's moment 000 is seen by all
            if scene.seen[c, m]:
                img = render(GRID, scene.cameras[c], *scene.camera_pose(c, m),
                             RenderSettings(psf_sigma=0.7, read_noise=1.0, seed=m + 7 * c,
                                            supersample=4)).image
                (tmp_path / name / f"{m:03d}.png").write_bytes(encode_image(img, "x.png"))
    (tmp_path / "target.yaml").write_text(yaml.safe_dump(SPEC))
    here = os.getcwd()
    os.chdir(tmp_path)
    try:
        exec(compile(script, "README.md", "exec"), {})
        printed = capsys.readouterr().out
        assert main(["rig", "--camera", "cam0", "--camera", "cam1", "--camera", "cam2",
                     "--target", "target.yaml", "-o", "cli_rig.json", "--quiet"]) == 0
        same = Path("rig.json").read_bytes() == Path("cli_rig.json").read_bytes()
        rig = MultiRig.load("rig.json")
        fs = cv2.FileStorage("rig.yaml", cv2.FILE_STORAGE_READ)
        cv_read = fs.getNode("nb_cameras").real()
    finally:
        os.chdir(here)
    assert same and cv_read == 3
    true_C = _centres(scene.R, scene.T)
    for c in range(3):
        assert np.linalg.norm(-rig.R[c].T @ rig.T[c] - true_C[c]) < 0.5
    numbers = np.array(re.findall(r"-?\d+\.\d+", printed), float)
    assert numbers.size >= 3 * 44 and np.all(np.isfinite(numbers))
