"""The board's own shape: the models, their estimation with the lens, rendering a bent board,
and the files that carry the estimate."""

import numpy as np
import pytest

from circlecal.calibration.board import BoardShape, board_basis, resolve_board
from circlecal.calibration.mono import (
    CalibrationOptions,
    CalibrationView,
    calibrate,
    model_difference,
)
from circlecal.conics import conic_center, fit_ellipse_direct
from circlecal.errors import InputError
from circlecal.simulate.scenes import calibration_views, exact_edge_points
from helpers import GRID, TRUE


def _shape(model, parameters):
    basis = board_basis(model, GRID.ids, GRID.centers)
    return BoardShape(basis, np.asarray(parameters, float), np.zeros((basis.size,) * 2))


def _bent_views(board, n=10, noise=0.0, seed=1):
    rng = np.random.default_rng(seed)
    views = []
    for k, (R, t) in enumerate(calibration_views(GRID, TRUE, n, (400, 700), (15, 45), rng)):
        edges = exact_edge_points(GRID, TRUE, R, t, noise_px=noise, rng=rng, board=board)
        views.append(CalibrationView(f"v{k}", list(GRID.ids), GRID.points3d, edges,
                                     [np.ones(len(e)) for e in edges],
                                     [fit_ellipse_direct(e) for e in edges], TRUE.size))
    return views


def test_warp_heights_and_slopes_agree_with_the_surface():
    shape = _shape("warp", [0.7, -0.3])
    xy = GRID.centers
    z = shape.height_at(xy)
    assert np.allclose(shape.heights_mm, z)
    # zero at the pattern's corners, warp_x + warp_y at its middle
    xm, _, ym, _ = shape.basis.extent
    assert abs(shape.height_at(np.array([[xm, ym]]))[0] - 0.4) < 1e-12
    assert abs(shape.height_at(xy[[0]])[0]) < 1e-12
    # the normals' slopes are the surface's derivatives (central differences)
    hx, hy = np.array([1e-4, 0.0]), np.array([0.0, 1e-4])
    dzdx = (shape.height_at(xy + hx) - shape.height_at(xy - hx)) / 2e-4
    dzdy = (shape.height_at(xy + hy) - shape.height_at(xy - hy)) / 2e-4
    n = shape.normals_of(GRID.ids)
    assert np.allclose(-n[:, 0], dzdx, atol=1e-8) and np.allclose(-n[:, 1], dzdy, atol=1e-8)


def test_free_heights_are_gauge_fixed_to_their_best_plane():
    rng = np.random.default_rng(0)
    basis = board_basis("free", GRID.ids, GRID.centers)
    assert basis.size == len(GRID.ids) - 3
    z = basis.heights(rng.normal(size=basis.size))
    A = np.column_stack([np.ones(len(z)), GRID.centers])
    assert np.abs(A.T @ z).max() < 1e-9
    with pytest.raises(InputError, match="not on one line"):
        board_basis("free", list("abcd"), np.array([[0.0, 0], [1, 0], [2, 0], [3, 0]]))


def test_auto_is_warp_only_with_enough_views():
    assert resolve_board("auto", 5) == "flat" and resolve_board("auto", 6) == "warp"
    with pytest.raises(InputError, match="unknown board model"):
        resolve_board("bent", 10)


@pytest.mark.parametrize("bend", [0.2, 1.0])
def test_a_bent_board_is_recovered_exactly_and_a_flat_fit_is_biased(bend):
    """Exact edge points of a bent board: the warp model recovers the bend and the lens; the
    flat model's focal length is off by pixels."""
    truth = _shape("warp", [bend, 0.4 * bend])
    views = _bent_views(truth)
    warp = calibrate(views, *TRUE.size, CalibrationOptions(model="brown5", board="warp"))
    flat = calibrate(views, *TRUE.size, CalibrationOptions(model="brown5", board="flat"))
    # what is left is the circles' own curvature (the board departs from each circle's
    # tangent plane by curvature x r^2 / 2): 1e-4 of the bend, far below any noise
    assert np.abs(warp.board.parameters - truth.parameters).max() < 1e-4 * bend
    assert abs(warp.camera.fx - TRUE.fx) < 0.01
    assert np.sqrt(np.nanmean(model_difference(TRUE, warp.camera) ** 2)) < 5e-3 * bend + 5e-4
    assert abs(flat.camera.fx - TRUE.fx) > 1.0
    assert flat.board is None and flat.rms_px > 20 * warp.rms_px
    ptv, _ = warp.board.peak_to_valley()
    assert abs(ptv - np.ptp(truth.heights_mm)) < 2e-4 * bend


def test_the_estimated_bend_is_within_its_sigma_under_noise():
    truth = _shape("warp", [0.2, 0.0])
    z_bend, z_fx = [], []
    for seed in range(4):
        views = _bent_views(truth, n=8, noise=0.03, seed=10 + seed)
        cal = calibrate(views, *TRUE.size, CalibrationOptions(model="brown5", board="warp"))
        sd = np.sqrt(np.diag(cal.board.covariance))
        z_bend += list((cal.board.parameters - truth.parameters) / sd)
        z_fx.append((cal.camera.fx - TRUE.fx) / cal.std["fx"])
    assert np.sqrt(np.mean(np.square(z_bend))) < 2.0
    assert np.sqrt(np.mean(np.square(z_fx))) < 2.5


def test_per_circle_heights_are_recovered():
    rng = np.random.default_rng(5)
    basis = board_basis("free", GRID.ids, GRID.centers)
    truth = BoardShape(basis, basis.height.T @ rng.normal(0, 0.1, len(GRID.ids)),
                       np.zeros((basis.size, basis.size)))
    views = _bent_views(truth, n=10)
    free = calibrate(views, *TRUE.size, CalibrationOptions(model="brown5", board="free"))
    assert np.abs(free.board.heights_mm - truth.heights_mm).max() < 1e-4
    assert abs(free.camera.fx - TRUE.fx) < 5e-3
    warp = calibrate(views, *TRUE.size, CalibrationOptions(model="brown5", board="warp"))
    assert warp.rms_px > 50 * free.rms_px  # random heights are no paraboloid


def test_a_rendered_bent_board_matches_the_lifted_circles():
    """The renderer's ray-surface intersection against the analytic boundary: detected
    ellipse centres of a board bent by 1 mm follow the lifted circles, not the flat ones."""
    from circlecal.detection.pipeline import detect_target
    from circlecal.simulate.render import RenderSettings, render

    truth = _shape("warp", [1.0, 0.0])
    R, t = calibration_views(GRID, TRUE, 1, (450, 450), (35, 35), np.random.default_rng(2))[0]
    shot = render(GRID, TRUE, R, t, RenderSettings(psf_sigma=0.7, supersample=8), board=truth)
    det = detect_target(shot.image, GRID, "conic-center")
    idx = [GRID.index_of(i) for i in det.ids]
    found = np.array([conic_center(e.conic) for e in det.ellipses])

    def conic_centres(board):
        edges = exact_edge_points(GRID, TRUE, R, t, per_circle=360, board=board)
        return np.array([conic_center(fit_ellipse_direct(edges[k])) for k in idx])

    bent, flat = conic_centres(truth), conic_centres(None)
    assert np.sqrt(np.mean(np.sum((found - bent) ** 2, axis=1))) < 0.02
    assert np.sqrt(np.mean(np.sum((bent - flat) ** 2, axis=1))) > 0.1
    # the truth's centre images are the lifted centres' projections
    assert {r["height_mm"] for r in shot.truth} == set(truth.heights_mm.round(12)) or \
        np.allclose([r["height_mm"] for r in shot.truth], truth.heights_mm)


def test_the_board_survives_camera_json(tmp_path):
    from circlecal.calibration.mono import Calibration

    views = _bent_views(_shape("warp", [0.5, 0.1]), n=8, noise=0.02)
    cal = calibrate(views, *TRUE.size, CalibrationOptions(model="brown5"))
    assert cal.board.model == "warp"  # auto, with 8 views
    path = tmp_path / "camera.json"
    cal.save(path)
    back = Calibration.load(path)
    assert np.allclose(back.board.parameters, cal.board.parameters)
    assert np.allclose(back.board.covariance, cal.board.covariance)
    assert back.options.board == "auto"
    grid = np.array([[10.0, 10.0], [640, 480], [1200, 900]])
    assert np.allclose(back.projection_std(grid), cal.projection_std(grid))
    assert back.board.peak_to_valley() == pytest.approx(cal.board.peak_to_valley())


def test_bad_board_requests_are_refused():
    from circlecal.api import render

    with pytest.raises(InputError, match="unknown board model"):
        calibrate(_bent_views(None, n=6), *TRUE.size, CalibrationOptions(board="bent"))
    pose = {"distance": 500, "tilt": 20}
    with pytest.raises(InputError, match="warp must be finite and at most"):
        render(GRID, TRUE, pose, warp=(50.0, 0.0))
    with pytest.raises(InputError, match="warp must be finite"):
        render(GRID, TRUE, pose, warp=(float("nan"), 0.0))
    with pytest.raises(InputError, match="two numbers"):
        render(GRID, TRUE, pose, warp=(1.0, 2.0, 3.0))


# ---------------------------------------------------------------------- honest uncertainty
def _views_with_view_errors(scale_px, seed=3, n=12):
    """Exact views whose edge points carry, besides 0.03 px of white noise, an error shared
    by every circle of a view (a smooth random field per view, ``scale_px`` big): residuals
    correlated within views, as on real photos."""
    rng = np.random.default_rng(seed)
    views = []
    for k, (R, t) in enumerate(calibration_views(GRID, TRUE, n, (400, 700), (15, 45), rng)):
        edges = exact_edge_points(GRID, TRUE, R, t, noise_px=0.03, rng=rng)
        a = rng.normal(0, scale_px, (2, 3))  # a field linear in the normalised position
        moved = []
        for e in edges:
            q = np.column_stack([np.ones(len(e)), (e - [640, 480]) / 640])
            moved.append(e + q @ a.T)
        views.append(CalibrationView(f"v{k}", list(GRID.ids), GRID.points3d, moved,
                                     [np.ones(len(e)) for e in moved],
                                     [fit_ellipse_direct(e) for e in moved], TRUE.size))
    return views


@pytest.mark.slow
@pytest.mark.parametrize("scale", [0.0, 0.3])
def test_the_jackknife_sigma_predicts_leave_out_differences(scale):
    """White noise: the jackknife and the covariance agree. Errors shared within views: the
    covariance is too optimistic and the jackknife still predicts what leaving views out
    does (within a factor of 2)."""
    import circlecal
    from circlecal.calibration.mono import holdout, pixel_grid

    views = _views_with_view_errors(scale)
    cal = circlecal.calibrate(views, GRID, model="brown5", board="flat", jobs=1)
    assert cal.trusted_uncertainty == "jackknife" and cal.jackknife.groups == 5
    grid = pixel_grid(*TRUE.size)
    cov = float(np.sqrt(np.mean(cal.projection_std(grid) ** 2)))
    jack = float(np.sqrt(np.mean(cal.jackknife.std_px ** 2)))
    diffs = [holdout(views, *TRUE.size, 2, cal.options, cal, seed=s).rms_px for s in range(6)]
    observed = float(np.sqrt(np.mean(np.square(diffs))))
    predicted = np.sqrt(2 / (len(views) - 2)) * jack
    assert 0.5 < predicted / observed < 2.0
    if scale == 0:
        assert 0.5 < jack / cov < 2.0
    else:
        assert jack / cov > 3.0
        # both figures survive CAMERA.json, with the one to trust
        import json
        import tempfile
        from pathlib import Path

        from circlecal.calibration.mono import Calibration

        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "cam.json"
            cal.save(path)
            doc = json.loads(path.read_text())
            back = Calibration.load(path)
        assert doc["uncertainty"]["trusted"] == "jackknife"
        assert doc["uncertainty"]["jackknife"]["center_px"] == cal.jackknife.center_px
        assert np.allclose(back.jackknife.std_px, cal.jackknife.std_px)


def test_the_report_draws_the_board_or_says_it_was_taken_flat():
    from circlecal.report.reports import camera_report

    views = _bent_views(_shape("warp", [0.5, 0.1]), n=8, noise=0.02)
    warp = camera_report(calibrate(views, *TRUE.size, CalibrationOptions(
        model="brown5", board="warp")).to_document())
    flat = camera_report(calibrate(views, *TRUE.size, CalibrationOptions(
        model="brown5", board="flat")).to_document())
    assert "estimated with the lens" in warp and "warp_x" in warp
    assert "taken as flat" in flat and "estimated with the lens" not in flat
