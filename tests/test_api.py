"""The public Python API: the README's script, the same files as the CLI, models that keep
their uncertainty, and the flat namespace."""

import json
import os
import re
from pathlib import Path

import numpy as np
import pytest

import circlecal
from circlecal.cli import main
from circlecal.rotations import axis_angle_matrix
from circlecal.simulate.scenes import rig_views

README = Path(__file__).resolve().parents[1] / "README.md"
LEFT = circlecal.Camera(800, 600, 760.0, 760.0, 399.5, 299.5, dist=[-0.2, 0.06])
RIGHT = circlecal.Camera(800, 600, 750.0, 752.0, 402.0, 297.0, dist=[-0.18, 0.05])
R_TRUE = axis_angle_matrix(np.array([0.0, 1.0, 0.0]), np.radians(-4.0))
T_TRUE = np.array([-100.0, 0.5, 1.0])
TARGET_YAML = "grid:\n  rows: 6\n  cols: 7\n  spacing: 25\n  radius: 8\n  layout: symmetric\n"


@pytest.fixture(scope="module")
def stereo_folder(tmp_path_factory):
    """A rendered stereo set in a folder, as a user would have it: target.yaml, left/ and
    right/ images (6 pairs, blur 0.7 px, noise 1 grey level)."""
    root = tmp_path_factory.mktemp("rigset")
    (root / "target.yaml").write_text(TARGET_YAML)
    target = circlecal.load_target(root / "target.yaml")
    poses = rig_views(target, LEFT, RIGHT, R_TRUE, T_TRUE, 6, (450, 650), (15, 40),
                      np.random.default_rng(5))
    for side in ("left", "right"):
        (root / side).mkdir()
    for k, (R, t) in enumerate(poses):
        for side, cam, (Rs, ts) in (("left", LEFT, (R, t)),
                                    ("right", RIGHT, (R_TRUE @ R, R_TRUE @ t + T_TRUE))):
            shot = circlecal.render(target, cam, (Rs, ts), blur=0.7, noise=1.0,
                                    supersample=4, seed=k)
            shot.save(root / side / f"{k:02d}.png", target, cam)
    return root


def _readme_script() -> str:
    text = README.read_text()
    m = re.search(r"<!-- from-python -->\s*```python\n(.*?)```", text, re.S)
    assert m, "README lacks the From Python script"
    return m.group(1)


@pytest.mark.slow
def test_the_readme_script_writes_the_files_the_cli_writes(stereo_folder, capsys):
    script = _readme_script()
    lines = [ln for ln in script.splitlines() if ln.strip()]
    assert len(lines) <= 10
    here = os.getcwd()
    os.chdir(stereo_folder)
    try:
        exec(compile(script, "README.md", "exec"), {})
        printed = capsys.readouterr().out
        left, right = sorted(Path("left").glob("*.png")), sorted(Path("right").glob("*.png"))
        assert main(["calibrate", *map(str, left), "--target", "target.yaml",
                     "-o", "cli_camera.json", "--quiet"]) == 0
        assert main(["stereo", "--left", *map(str, left), "--right", *map(str, right),
                     "--target", "target.yaml", "-o", "cli_rig.json", "--quiet"]) == 0
        same_camera = Path("camera.json").read_bytes() == Path("cli_camera.json").read_bytes()
        same_rig = Path("rig.json").read_bytes() == Path("cli_rig.json").read_bytes()
        rig = json.loads(Path("rig.json").read_text())
    finally:
        os.chdir(here)
    assert same_camera and same_rig
    # and the script's answers are right: the rig against the truth, the printed points
    assert np.linalg.norm(np.array(rig["T"]) - T_TRUE) < 0.2
    numbers = np.array(re.findall(r"-?\d+\.\d+", printed), float)
    assert numbers.size >= 3 * 42 and np.all(np.isfinite(numbers))


@pytest.mark.slow
def test_a_loaded_calibration_gives_the_same_projection_uncertainty(stereo_folder, tmp_path):
    images = sorted((stereo_folder / "left").glob("*.png"))
    cal = circlecal.calibrate(images, stereo_folder / "target.yaml", model="brown5",
                              fix=["k3"], holdout=1, jobs=1)
    path = tmp_path / "cam.json"
    cal.save(path)
    back = circlecal.Calibration.load(path)
    grid = np.array([[0.0, 0.0], [399.5, 299.5], [790.0, 10.0], [123.4, 567.8]])
    assert np.max(np.abs(back.projection_std(grid) - cal.projection_std(grid))) < 1e-9
    assert np.array_equal(back.camera.intrinsics, cal.camera.intrinsics)
    assert back.holdout == cal.holdout and back.options == cal.options
    # the stored grid is the same map
    doc = json.loads(path.read_text())
    px = np.array(doc["projection_std_px"]["pixels"])
    assert np.allclose(doc["projection_std_px"]["std_px"], back.projection_std(px),
                       rtol=0, atol=1e-12)
    # a file written before the covariance was stored still loads, and says what it lacks
    for key in ("covariance", "projection_std_px"):
        doc.pop(key)
    old = tmp_path / "old.json"
    old.write_text(json.dumps(doc))
    older = circlecal.Calibration.load(old)
    assert np.array_equal(older.camera.intrinsics, cal.camera.intrinsics)
    with pytest.raises(circlecal.InputError, match="no covariance"):
        older.projection_std(grid)


@pytest.mark.slow
def test_detect_takes_paths_and_arrays_alike(stereo_folder):
    path = sorted((stereo_folder / "left").glob("*.png"))[0]
    target = circlecal.load_target(stereo_folder / "target.yaml")
    from circlecal.io import read_image

    a = circlecal.detect(path, target)
    b = circlecal.detect(read_image(path), target)
    assert a.ids == b.ids and np.array_equal(a.centers.centers, b.centers.centers)
    with pytest.raises(circlecal.InputError, match="camera is 1280x960"):
        circlecal.detect(path, target, circlecal.Camera(1280, 960, 1e3, 1e3, 640, 480))


def test_rig_load_and_triangulate(tmp_path):
    rig = circlecal.Rig(LEFT, RIGHT, R_TRUE, T_TRUE)
    X = np.array([[10.0, -20.0, 600.0], [-50.0, 30.0, 700.0]])
    from circlecal.rotations import rotation_vector

    pl = LEFT.project(X)
    pr = RIGHT.project(X, rotation_vector(R_TRUE), T_TRUE)
    got = rig.triangulate(pl, pr, sigma_px=0.05)
    assert np.max(np.abs(got.points - X)) < 1e-6
    assert got.std.shape == (2, 3) and np.all(got.std > 0)
    # the camera's own undistortion inverts its projection
    ideal = LEFT.without_distortion().project(X)
    assert np.max(np.abs(LEFT.undistort(pl) - ideal)) < 1e-6


def test_the_namespace_is_flat_documented_and_cheap():
    import subprocess
    import sys

    for name in circlecal.__all__:
        assert getattr(circlecal, name).__doc__, name
    # importing circlecal loads neither scipy nor OpenCV, and leaves OpenCV's log alone
    code = ("import sys, os, circlecal; print('scipy' in sys.modules, 'cv2' in sys.modules, "
            "'OPENCV_LOG_LEVEL' in os.environ)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={k: v for k, v in os.environ.items() if k != "OPENCV_LOG_LEVEL"})
    assert out.stdout.split() == ["False", "False", "False"]


@pytest.mark.slow
def test_worker_processes_do_not_rerun_the_callers_script(tmp_path):
    """A script without an ``if __name__ == "__main__"`` guard, and one read from standard
    input, detect in worker processes and run once."""
    import subprocess
    import sys

    script = ("import circlecal\n"
              "from circlecal.datasets import image_set\n"
              "print('start', flush=True)\n"
              "target = {'grid': {'rows': 5, 'cols': 4, 'spacing': 30, 'radius': 10,\n"
              "                   'layout': 'asymmetric'}}\n"
              "[cam] = circlecal.detect_views([image_set('boofcv-circle-asym')[:3]], target,\n"
              "                               jobs=2)\n"
              "print('found', len(cam.found))\n")
    path = tmp_path / "unguarded.py"
    path.write_text(script)
    for args, stdin in (([str(path)], None), (["-"], script)):
        r = subprocess.run([sys.executable, *args], input=stdin, capture_output=True,
                           text=True, timeout=120, cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        assert r.stdout.split() == ["start", "found", "3"]
    # a task function of the script itself still reaches the workers (the script is guarded)
    own = tmp_path / "own_task.py"
    own.write_text("from circlecal.parallel import parallel_map\n"
                   "def square(x):\n    return x * x\n"
                   "if __name__ == '__main__':\n"
                   "    print(parallel_map(square, [1, 2, 3], jobs=2))\n")
    r = subprocess.run([sys.executable, str(own)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "[1, 4, 9]", r.stderr
