"""Validation studies on small grids, report contents, and the demo report in a real browser."""

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from circlecal.cli import main
from circlecal.errors import InputError
from circlecal.simulate import studies as S
from circlecal.simulate.studies import conic_center_bias, run_studies


@pytest.mark.slow
def test_distance_study_bias_falls_and_exact_stays_at_the_noise_floor():
    st = S.distance_sweep(distances=[150.0, 400.0, 700.0, 1200.0])
    d = st.column("distance [mm]")
    b = st.column("conic bias, in view [px]")
    assert np.all(np.diff(b) < 0)  # the bias shrinks with distance
    assert b[0] > 1.0 and b[-1] < 0.2
    ex = st.column("exact RMS [px]")
    cc = st.column("conic-center RMS [px]")
    seen = np.isfinite(ex)
    assert seen.sum() >= 2 and np.all(ex[seen] < 0.01)
    assert np.all(cc[seen] > 10 * ex[seen])  # rendered conic centres carry the bias
    assert not np.isfinite(ex[d < 200]).any()  # the target does not fit that close
    assert "exact centres" in " ".join(st.notes)


@pytest.mark.slow
def test_tilt_study_and_the_fronto_parallel_case():
    st = S.tilt_sweep(angles=[-60.0, 0.0, 40.0], axis="y")
    b = st.column("conic bias, on axis [px]")
    assert b[1] < 1e-9 and b[0] > 0.1 and b[2] > 0.1
    assert np.all(st.column("exact RMS [px]") < 0.01)


def test_conjecture_is_tested_and_refuted_off_axis():
    st = S.normal_axis_conjecture(offsets=np.array([0.0, 100.0]))
    bias = st.column("bias of a circle at the target centre [px]")
    assert bias[0] < 1e-9 and bias[1] > 0.05
    assert st.notes[0] == S.conjecture_note(st.column("offset [mm]"), bias,
                                            st.column("max bias of the 5 circles [px]"))
    assert st.notes[0].startswith("refuted")
    # the verdict follows the numbers: biases below the threshold make it hold
    tiny = S.conjecture_note(np.array([0.0, 100.0]), np.array([0.0, 1e-5]),
                             np.array([0.0, 2e-5]))
    assert tiny.startswith("holds")
    assert "no such minimum" in S.minimum_note(0.2) and "real" in S.minimum_note(1e-4)


def test_conic_bias_vanishes_for_a_plane_parallel_to_the_image():
    from circlecal.cumcm import cumcm_camera
    from circlecal.simulate.poses import FRONTAL
    from circlecal.targets import load_target

    b = conic_center_bias(cumcm_camera(), load_target("cumcm2008"), FRONTAL,
                          np.array([80.0, -40.0, 600.0]))
    assert np.nanmax(b) < 1e-9


@pytest.mark.slow
def test_noise_and_feature_studies_are_reproducible_and_sensible():
    a = S.noise_monte_carlo(levels=[0.0, 1.0], trials=20, seed=3)
    b = S.noise_monte_carlo(levels=[0.0, 1.0], trials=20, seed=3)
    assert a.rows == b.rows
    sd = a.column("sd f [px]")
    assert sd[0] < 1e-6 < sd[1]
    assert abs(a.column("mean f [px]")[0] - 1577) < 1e-6
    f = S.feature_count(counts=(4, 13), trials=40, seed=1)
    rot = f.column("rotation error RMS [deg]")
    assert rot[1] < rot[0]  # more points, smaller error


@pytest.mark.slow
def test_lens_and_blur_studies():
    st = S.lens_sweep(k1s=np.array([-0.25]))
    assert st.column("exact RMS [px]")[0] < 0.01
    assert st.column("exact without camera RMS [px]")[0] > 3 * st.column("exact RMS [px]")[0]
    bl = S.blur_sweep(sigmas=np.array([1.0]))
    assert bl.column("exact RMS [px]")[0] < 0.01


def test_study_cli_writes_plot_and_csv(tmp_path, capsys):
    assert main(["study", "--only", "conjecture", "-o", str(tmp_path), "--quiet"]) == 0
    csv = (tmp_path / "conjecture.csv").read_text().splitlines()
    assert csv[0].startswith("offset [mm]") and len(csv) > 3
    assert (tmp_path / "conjecture.png").read_bytes()[:4] == b"\x89PNG"
    assert main(["study", "--only", "nonsense", "-o", str(tmp_path)]) == 1
    with pytest.raises(InputError, match="unknown study"):
        run_studies(["nonsense"])


@pytest.mark.slow
def test_camera_report_contents(tmp_path):
    from circlecal.calibration.mono import CalibrationOptions, calibrate
    from helpers import TRUE, exact_views

    views, _ = exact_views(TRUE, n=4)
    opt = CalibrationOptions(model="brown5", fix=("k3",))
    cal = calibrate(views, 1280, 960, opt)
    path = tmp_path / "cam.json"
    cal.save(path)
    assert main(["report", str(path), "-o", str(tmp_path / "r.html")]) == 0
    html = (tmp_path / "r.html").read_text()
    # vectors, heat map, coverage, distortion, projection uncertainty
    assert html.count("data:image/png;base64,") == 5
    for word in ("fx", "k1", "standard deviation", "residual", "distortion"):
        assert word in html
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"schema": "nope"}))
    assert main(["report", str(bad)]) == 1


@pytest.fixture
def demo_dir(demo_run):
    return demo_run[0]


@pytest.mark.slow
def test_demo_report_has_all_four_tasks(demo_dir):
    html = (demo_dir / "index.html").read_text()
    for part in ("Tasks 1 and 2", "Task 3", "Task 4", "problem frame", "conjecture"):
        assert part in html
    n = html.count("data:image/png;base64,")
    assert n >= 2 + len(S.STUDIES)
    for name in S.STUDIES:
        assert (demo_dir / "studies" / f"{name}.csv").is_file()


@pytest.mark.slow
def test_demo_report_in_a_real_browser(demo_dir):
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("chromium is not installed (apt-get install chromium)")
    url = (demo_dir / "index.html").as_uri()
    common = [chromium, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
              "--enable-logging=stderr", "--v=0", "--virtual-time-budget=5000"]
    dom = subprocess.run([*common, "--dump-dom", url], capture_output=True, text=True,
                         timeout=120)
    assert dom.returncode == 0, dom.stderr[-2000:]
    total = re.search(r'data-images="(\d+)"', dom.stdout)
    ok = re.search(r'data-images-ok="(\d+)"', dom.stdout)
    assert total and ok, "the page's load script did not run"
    assert int(total.group(1)) >= 2 + len(S.STUDIES)
    assert int(ok.group(1)) == int(total.group(1))  # every image decoded
    console = [ln for ln in dom.stderr.splitlines() if "CONSOLE" in ln or "Uncaught" in ln]
    assert not console, console
    shot = demo_dir / "screenshot.png"
    run = subprocess.run([*common, f"--screenshot={shot}", "--window-size=1200,2400", url],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0 and shot.read_bytes()[:4] == b"\x89PNG"


def test_camera_report_shows_the_model_choice(tmp_path):
    """A CAMERA.json with a model selection: the report tables every candidate's evidence."""
    from circlecal.calibration.selection import ModelEvidence, ModelSelection
    from circlecal.io import json_dumps

    doc = json.loads((Path(__file__).resolve().parents[1] / "docs" / "examples" /
                      "camera.json").read_text())
    sel = ModelSelection([ModelEvidence("radial2", 0.2, 0.22, 0.01, 0.4),
                          ModelEvidence("brown5", 0.19, 0.215, 0.01, 0.38)], "radial2",
                         "radial2 is the simplest within one standard error", 5)
    doc["model_selection"] = sel.to_document()
    path = tmp_path / "cam.json"
    path.write_text(json_dumps(doc))
    assert main(["report", str(path), "-o", str(tmp_path / "r.html")]) == 0
    html = (tmp_path / "r.html").read_text()
    assert "held-out RMS px" in html and "* radial2" in html and "0.215" in html
