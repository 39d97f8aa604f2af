"""Model selection (issue 28): every candidate fits every fold, the same choice on every BLAS
kernel, selection that never ends with nothing while a candidate can be fitted, and the
board's shape chosen by the same held-out folds."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from circlecal.calibration import selection
from circlecal.calibration.board import BoardShape, board_basis
from circlecal.calibration.mono import CalibrationOptions, CalibrationView
from circlecal.camera import CameraModel
from circlecal.errors import InputError
from circlecal.simulate.scenes import calibration_views, exact_edge_points
from circlecal.targets import target_from_dict
from helpers import GRID, TRUE, exact_views

SETS = {"boofcv-circle-asym": {"rows": 5, "cols": 4, "spacing": 30, "radius": 10,
                               "layout": "asymmetric"},
        "boofcv-circle-hexagonal": {"rows": 24, "cols": 14, "spacing": 12, "radius": 5,
                                    "layout": "hexagonal"}}


def _photo_views(name):
    from circlecal.datasets import image_set
    from circlecal.detection.pipeline import detect_target
    from circlecal.io import read_image

    target = target_from_dict({"grid": SETS[name]})
    views = []
    for p in image_set(name):
        det = detect_target(read_image(p), target)
        views.append(CalibrationView.from_detection(p.name, det, target))
    return views


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SETS))
def test_every_candidate_fits_every_fold_of_the_boofcv_photos(name, monkeypatch):
    """With nothing pruned, every lens model (rational8 included, which failed folds when it
    started from zero) fits every fold of both real photo sets and predicts every left-out
    view; its denominator stays positive over the image."""
    monkeypatch.setattr(selection, "PRUNE_RATIO", float("inf"))
    views = _photo_views(name)
    sel = selection.select_model(views, 640, 480, CalibrationOptions(), jobs=2)
    lens = [e for e in sel.candidates if e.board == sel.candidates[0].board]
    assert [e.model for e in lens] == list(selection.CANDIDATES)
    for e in sel.candidates:
        assert e.judged and e.failed_folds == 0 and e.invertible, e
        assert np.isfinite(e.heldout_rms_px) and np.isfinite(e.fit_rms_px)
    full, folds = sel.fits[("rational8", sel.candidates[0].board)]
    for cam in [full, *folds]:
        r2 = np.linspace(0, 1.0, 200) ** 2
        k4, k5, k6 = cam.dist[5:8]
        assert np.all(1 + r2 * (k4 + r2 * (k5 + r2 * k6)) > 0.5)


_KERNEL_SCRIPT = r"""
import json, sys
sys.path.insert(0, sys.argv[1])
from helpers import TRUE, exact_views
from circlecal.calibration import selection
from circlecal.calibration.mono import CalibrationOptions
views, _ = exact_views(TRUE, n=8, noise=0.03, seed=2)
sel = selection.select_model(views, TRUE.width, TRUE.height, CalibrationOptions(), jobs=1)
print(json.dumps({"chosen": sel.chosen, "board": sel.board,
                  "evidence": [[e.model, e.board, e.fit_rms_px, e.heldout_rms_px,
                                e.failed_folds] for e in sel.candidates]}))
"""


def _kernels() -> list[str]:
    """Two OpenBLAS kernels this CPU can run (by its instruction-set flags)."""
    try:
        flags = Path("/proc/cpuinfo").read_text().split()
    except OSError:
        flags = []
    usable = [k for k, f in (("Haswell", "avx2"), ("Sandybridge", "avx"), ("Nehalem", "sse4_2"))
              if f in flags]
    return usable[:2]


@pytest.mark.slow
def test_the_choice_does_not_depend_on_the_blas_kernel_or_threads():
    """Model selection in fresh processes under two OpenBLAS kernels and two thread counts:
    the same choice and the same held-out numbers to 1e-6 px (a fold fit that converged on one
    CPU and diverged on another made the answer depend on the machine)."""
    kernels = _kernels()
    if len(kernels) < 2:
        pytest.skip("this CPU runs fewer than two of OpenBLAS's x86 kernels")
    tests = str(Path(__file__).parent)
    runs = []
    for kernel, threads in [(kernels[0], "1"), (kernels[1], "2"), (kernels[0], "2")]:
        env = {**os.environ, "OPENBLAS_CORETYPE": kernel, "OPENBLAS_NUM_THREADS": threads,
               "OMP_NUM_THREADS": threads}
        out = subprocess.run([sys.executable, "-c", _KERNEL_SCRIPT, tests], env=env,
                             capture_output=True, text=True, timeout=600)
        assert out.returncode == 0, out.stderr
        runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
    first = runs[0]
    assert all(e[4] == 0 for e in first["evidence"])  # no fold failed on any kernel
    for other in runs[1:]:
        assert (other["chosen"], other["board"]) == (first["chosen"], first["board"])
        for a, b in zip(first["evidence"], other["evidence"]):
            assert a[:2] == b[:2] and a[4] == b[4]
            assert a[2] == pytest.approx(b[2], abs=1e-6)
            assert a[3] == pytest.approx(b[3], abs=1e-6, nan_ok=True)


def _failing(monkeypatch, models):
    """Make every fit of these lens models fail, as a diverging fit does."""
    real = selection._fold_task

    def task(t):
        if t[4].model in models:
            return selection.FitResult(None, np.nan, [np.nan] * len(t[1]),
                                       f"{t[4].model} forced to fail")
        return real(t)

    monkeypatch.setattr(selection, "_fold_task", task)


@pytest.mark.slow
def test_a_failing_judged_model_brings_the_pruned_ones_to_judgement(monkeypatch):
    """The machine-dependent failure: every model but the best-fitting one pruned
    (PRUNE_RATIO = 1), and that one failing its folds. The pruned models are judged after all,
    and the choice is made among them; with every candidate failing, the error names each."""
    views, _ = exact_views(TRUE, n=8, noise=0.03, seed=2)
    opts = CalibrationOptions(board="flat")
    monkeypatch.setattr(selection, "PRUNE_RATIO", 1.0)
    _failing(monkeypatch, {"rational8"})
    sel = selection.select_model(views, TRUE.width, TRUE.height, opts, jobs=1)
    ev = {e.model: e for e in sel.candidates}
    assert ev["rational8"].failed_folds or not np.isfinite(ev["rational8"].fit_rms_px)
    assert "forced to fail" in ev["rational8"].error
    assert all(ev[m].judged for m in ("pinhole", "radial2", "brown5"))
    assert sel.chosen == "brown5"  # the truth's model, now judged
    _failing(monkeypatch, set(selection.CANDIDATES))
    with pytest.raises(InputError) as err:
        selection.select_model(views, TRUE.width, TRUE.height, opts, jobs=1)
    for m in selection.CANDIDATES:
        assert f"{m} / flat: its fit to all views failed ({m} forced to fail)" in str(err.value)


def _board_views(board, n=12, seed=5):
    """Exact edge points (0.02 px noise) of a 6x7 grid on a board of this shape."""
    rng = np.random.default_rng(seed)
    poses = calibration_views(GRID, TRUE, n, (400, 700), (15, 45), rng)
    views = []
    for k, (R, t) in enumerate(poses):
        edges = exact_edge_points(GRID, TRUE, R, t, noise_px=0.02, rng=rng, board=board)
        from circlecal.conics import fit_ellipse_direct

        views.append(CalibrationView(f"v{k}", list(GRID.ids), GRID.points3d, edges,
                                     [np.ones(len(e)) for e in edges],
                                     [fit_ellipse_direct(e) for e in edges], TRUE.size))
    return views


def _shape(kind, rng):
    basis = board_basis("warp" if kind == "warp" else "free", GRID.ids, GRID.centers)
    if kind == "warp":
        p = np.array([0.4, -0.25])
    else:  # per-circle print errors of 0.1 mm RMS, not a smooth warp
        p = basis.height.T @ rng.normal(0, 0.1, len(GRID.ids))
    return BoardShape(basis, p, np.zeros((len(p), len(p))))


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["flat", "warp", "free"])
def test_the_board_model_is_chosen_by_held_out_views(kind):
    """Boards that are flat, warped (0.4 and -0.25 mm) and printed with per-circle errors of
    0.1 mm RMS: --board auto picks the model that made them, and says why."""
    rng = np.random.default_rng(11)
    board = None if kind == "flat" else _shape(kind, rng)
    views = _board_views(board)
    sel = selection.select_model(views, TRUE.width, TRUE.height,
                                 CalibrationOptions(model="brown5", board="auto"),
                                 candidates=("brown5",), jobs=2)
    assert sorted(e.board for e in sel.candidates) == ["flat", "free", "warp"]
    assert sel.board == kind, sel.table()
    assert sel.board in sel.board_reason
    ev = {e.board: e for e in sel.candidates}
    if kind == "free":  # the pattern repeats in every view: left out, it costs
        for other in ("warp", "flat"):
            if ev[other].judged:
                assert ev[other].heldout_rms_px > 1.5 * ev["free"].heldout_rms_px
            else:  # pruned by its fit alone, and said so
                assert ev[other].fit_rms_px > 2 * ev["free"].fit_rms_px
                assert other in sel.board_reason


def test_too_few_views_leave_free_out_and_say_so():
    """Below MIN_FREE_VIEWS the per-circle board is not judged; below MIN_WARP_VIEWS neither
    is the warp, and the reason says flat was the only one."""
    assert selection.board_candidates("auto", 9) == (("flat", "warp"), "warp")
    assert selection.board_candidates("auto", 5) == (("flat",), "flat")
    assert "too few views" in selection._only_board("flat", "auto")
    assert selection._only_board("flat", "flat") == "flat: as requested"


def test_a_rig_shares_a_model_its_cameras_do_not_separate():
    """Two identical cameras whose evidence differs within a standard error use one model;
    cameras whose evidence separates the models keep their own."""
    def ev(m, h, se=0.01):
        return selection.ModelEvidence(m, h, h, se, 0.01, board="free")

    left = selection.ModelSelection([ev("radial2", 0.100), ev("brown5", 0.096)], "radial2", "",
                                    5, board="free")
    right = selection.ModelSelection([ev("radial2", 0.115), ev("brown5", 0.100)], "brown5", "",
                                     5, board="free")
    model, why = selection.shared_model([left, right])
    assert model == "brown5" and "within one standard error" in why
    apart = selection.ModelSelection([ev("radial2", 0.200, 0.005), ev("brown5", 0.100)],
                                     "brown5", "", 5, board="free")
    sure = selection.ModelSelection([ev("radial2", 0.100, 0.001), ev("brown5", 0.150, 0.001)],
                                    "radial2", "", 5, board="free")
    assert selection.shared_model([sure, apart]) == (None, "")


def test_a_rational_fit_starts_from_brown5_and_keeps_its_denominator_near_one():
    """rational8 on views of a brown5 lens, from the closed form: it starts from the fitted
    brown5, so its denominator stays near 1 (no cancelling terms of hundreds) and its lens
    map equals brown5's to a small fraction of a pixel over the views."""
    from circlecal.calibration.mono import calibrate, model_difference, pixel_grid

    views, _ = exact_views(TRUE, n=6, noise=0.02, seed=3)
    r8 = calibrate(views, 1280, 960, CalibrationOptions(model="rational8", board="flat"))
    b5 = calibrate(views, 1280, 960, CalibrationOptions(model="brown5", board="flat"))
    assert r8.init.startswith("started from a fitted brown5")
    assert np.all(np.abs(r8.camera.dist[5:]) < 1.0)
    inner = pixel_grid(1280, 960, 8, 6, margin=0.2)
    assert np.nanmax(model_difference(b5.camera, r8.camera, inner, True)) < 0.05
    assert abs(r8.rms_px - b5.rms_px) < 0.1 * b5.rms_px


def test_the_schur_solver_matches_a_dense_least_squares_fit():
    """Bundle adjustment by the pose-eliminated Levenberg-Marquardt reaches the optimum of
    scipy's dense trust-region solver on the same problem (a robust loss takes that path) to
    1e-9 px, and the same parameters to a millionth of their sigma."""
    from circlecal.calibration.bundle import bundle_adjust
    from circlecal.camera import project
    from circlecal.rotations import rotation_vector

    rng = np.random.default_rng(4)
    poses = calibration_views(GRID, TRUE, 5, (400, 700), (15, 45), rng)
    obj = [GRID.points3d] * len(poses)
    img = [project(TRUE, GRID.points3d, rotation_vector(R), t) + rng.normal(0, 0.05, (42, 2))
           for R, t in poses]
    start = CameraModel(1280, 960, 1180, 1180, 630, 470, 0, np.zeros(8), "brown5")
    rv = np.array([rotation_vector(R) for R, _ in poses])
    tv = np.array([t for _, t in poses])
    free = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
    ours = bundle_adjust(start, rv, tv, obj, img, free)
    # huber with a scale far above every residual is the plain sum of squares
    theirs = bundle_adjust(start, rv, tv, obj, img, free, loss="huber", f_scale=1e6)
    assert ours.rms_px == pytest.approx(theirs.rms_px, abs=1e-9)
    # the same parameters to a millionth of their standard deviations
    diff = np.abs(ours.camera.intrinsics - theirs.camera.intrinsics)
    names = ("fx", "fy", "cx", "cy", "skew", "k1", "k2", "p1", "p2", "k3")
    for k, n in enumerate(names):
        if n in ours.intrinsic_std:
            assert diff[k] < 1e-6 * ours.intrinsic_std[n], n


def test_a_far_warm_start_falls_back_to_the_direct_fit():
    """An ideal conic warm-started from an ellipse far from its edge points (a camera that
    changed much since the last round) is fitted again from its own direct fit, not
    refused."""
    from circlecal.calibration.observations import ideal_conics
    from circlecal.conics import ellipse_to_conic

    t = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    pts = np.c_[300 + 20 * np.cos(t), 200 + 12 * np.sin(t)]
    far = ellipse_to_conic((900.0, 700.0), (3.0, 1.0), 1.2)
    [C] = ideal_conics(None, [pts], None, [far])
    x = np.c_[pts, np.ones(len(pts))]
    assert np.abs(np.einsum("ni,ij,nj->n", x, C / np.linalg.norm(C), x)).max() < 1e-6


@pytest.mark.parametrize("change", [
    lambda d: d.update(candidates=[1, 2]), lambda d: d.update(candidates="x"),
    lambda d: d.pop("chosen"), lambda d: d.update(folds="five"),
    lambda d: d.update(folds=-3), lambda d: d["candidates"][0].update(heldout_rms_px=1e308),
    lambda d: d["candidates"][0].update(fit_rms_px="0.1"),
    lambda d: d["candidates"][0].update(judged="yes"), lambda d: d.update(board="banana"),
    lambda d: d.update(chosen="zzz"), lambda d: d.update(warnings="boo")])
def test_a_malformed_model_selection_is_refused_by_name(change, tmp_path):
    """CAMERA.json's model_selection is checked where it is read: the file's reader and
    `report` refuse a malformed one with one line (exit 1), and a sound one round-trips."""
    import circlecal
    from circlecal.cli import main

    views, _ = exact_views(TRUE, n=6, noise=0.02, seed=3)
    cal = circlecal.calibrate(views, GRID, model="brown5", board="auto", jobs=1)
    assert cal.model_selection is not None and cal.model_selection.requested == "brown5"
    good = tmp_path / "good.json"
    cal.save(good)
    back = circlecal.Calibration.load(good)
    assert back.model_selection == cal.model_selection
    doc = json.loads(good.read_text())
    change(doc["model_selection"])
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    with pytest.raises(InputError, match="model_selection has a malformed"):
        circlecal.Calibration.load(bad)
    assert main(["report", str(bad), "-o", str(tmp_path / "r.html")]) == 1
    assert not (tmp_path / "r.html").exists()


def _render_view(job):
    """One rendered view of a backlit board in a dark room (its bright rim, JPEG 90),
    detected."""
    from circlecal.detection.pipeline import detect_target
    from circlecal.simulate.render import RenderSettings, render
    from circlecal.simulate.surroundings import framed_board

    camera, R, t, board, seed = job
    r = render(GRID, camera, R, t, RenderSettings(supersample=4, psf_sigma=0.8, read_noise=1.5,
                                                  paper=235, ink=25, seed=seed,
                                                  jpeg_quality=90),
               framed_board(GRID, margin_mm=12, rim_mm=4, surround=10), board)
    return CalibrationView.from_detection(f"v{seed}", detect_target(r.image, GRID), GRID)


@pytest.mark.slow
def test_a_rendered_board_with_print_errors_in_a_dark_room_is_judged_free():
    """Ten renders of a board printed with per-circle errors of 0.15 mm RMS, backlit in a dark
    room with its bright rim, JPEG 90: detection finds every circle, and --board auto takes
    one height per circle; warp and flat are left out by their fits (the print's pattern
    repeats in every view), and the heights found follow the true ones."""
    from circlecal.parallel import parallel_map

    camera = CameraModel(800, 600, 750, 750, 400.5, 300.5, 0,
                         np.array([-0.3, 0.12, 0.0005, -0.0003, 0.0]), "brown5")
    rng = np.random.default_rng(3)
    board = _shape("free", np.random.default_rng(7))
    board = BoardShape(board.basis, 1.5 * board.parameters, board.covariance)
    poses = calibration_views(GRID, camera, 10, (300, 450), (15, 45), rng)
    views = parallel_map(_render_view, [(camera, R, t, board, k)
                                        for k, (R, t) in enumerate(poses)], 2)
    assert all(len(v.ids) == len(GRID.ids) for v in views)
    sel = selection.select_model(views, 800, 600, CalibrationOptions(model="brown5"),
                                 candidates=("brown5",), jobs=2)
    assert sel.board == "free", sel.table()
    cal = sel.calibrations[("brown5", "free")]
    got = cal.board.heights_mm[[cal.board.basis.ids.index(i) for i in GRID.ids]]
    true = board.heights_mm
    assert np.corrcoef(got, true)[0, 1] > 0.9
