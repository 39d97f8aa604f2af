"""Cross-validation by two halves of the views (issue 31): the split, the comparison, and the
command."""

import json

import numpy as np
import pytest

from circlecal.api import _calibrate_views, _options
from circlecal.calibration import crossval
from circlecal.calibration.mono import model_difference, pixel_grid
from circlecal.cli import main
from circlecal.errors import InputError
from helpers import TRUE, exact_views


def _full(views):
    opts, _ = _options({"model": "brown5", "board": "flat"})
    return _calibrate_views(views, *TRUE.size, opts, False, 1, None)[0]


def _halves_fit(full):
    return lambda half: _calibrate_views(half, *TRUE.size, full.options, False, 1, None)[0]


def test_split_by_pose_puts_each_kind_of_pose_in_both_halves():
    """Views in three clusters of pose (tilted left, tilted right, far): each half holds as
    many of each as the other (within one)."""
    rng = np.random.default_rng(3)
    kinds = np.repeat([0, 1, 2], [6, 5, 4])
    rng.shuffle(kinds)
    normals = np.array([[0.4, 0], [-0.4, 0], [0, 0.1]])[kinds] + rng.normal(0, 0.02, (15, 2))
    directions = rng.normal(0, 0.05, (15, 2))
    distances = np.array([500, 500, 1500])[kinds] * np.exp(rng.normal(0, 0.02, 15))
    a, b = crossval.split_by_pose(normals, directions, distances)
    assert sorted(a + b) == list(range(15)) and abs(len(a) - len(b)) <= 1
    for k in range(3):
        assert abs(np.sum(kinds[a] == k) - np.sum(kinds[b] == k)) <= 1


def test_halves_of_noise_free_views_agree():
    """Without noise both halves find the true lens: the comparison's grids, rotation fit and
    regions leave only the bias-free rounds' tolerance (1e-4 px of the observations), grown
    in the corners, which five views do not reach (with 0.05 px of noise the inner region
    differs by 0.02-0.04 px)."""
    views, _ = exact_views(TRUE, n=10, seed=2)
    full = _full(views)
    cv = crossval.cross_validate(full, views, _halves_fit(full))
    assert sorted(cv.halves[0] + cv.halves[1]) == sorted(v.name for v in views)
    assert not set(cv.halves[0]) & set(cv.halves[1]) and {len(h) for h in cv.halves} == {5}
    assert cv.observed_rms("inner") < 2e-4 and cv.observed_rms("whole") < 1e-2
    assert 0 < cv.inner.sum() < len(cv.pixels)


def test_cross_validation_compares_the_halves_own_fits():
    """With noise: the observed difference is that of the two halves calibrated alone, and
    the predictions are the halves' own: the covariances propagated to the lens-map
    difference, and sqrt(s_a^2 + s_b^2) of their jackknife maps (each half having 6 views or
    more)."""
    views, _ = exact_views(TRUE, n=14, seed=4, noise=0.05)
    full = _full(views)
    cv = crossval.cross_validate(full, views, _halves_fit(full))
    by_name = {v.name: v for v in views}
    a, b = (_halves_fit(full)([by_name[n] for n in h]) for h in cv.halves)
    grid = pixel_grid(*TRUE.size)
    np.testing.assert_allclose(cv.difference_px, model_difference(a.camera, b.camera, grid,
                                                                  fit_rotation=True),
                               atol=1e-9)
    np.testing.assert_allclose(cv.predicted_px["covariance"],
                               crossval.lens_map_std(a, b, grid), rtol=1e-9)
    np.testing.assert_allclose(cv.predicted_px["jackknife"],
                               np.hypot(a.jackknife.std_px, b.jackknife.std_px), rtol=1e-9)
    assert cv.observed_rms("inner") > 1e-4  # the noise shows
    assert cv.ratio("covariance", "inner") == pytest.approx(
        cv.predicted_rms("covariance", "inner") / cv.observed_rms("inner"))
    doc = cv.to_document()
    assert doc["observed_rms_px"]["inner"] == pytest.approx(cv.observed_rms("inner"))
    assert set(doc["predicted_rms_px"]) == {"covariance", "jackknife"}
    json.dumps(doc, allow_nan=False)  # (finite or null: strict JSON)


def test_lens_map_std_is_the_spread_of_maps_drawn_from_the_covariances():
    """Cameras drawn from the two halves' intrinsics covariances differ from the first by
    the spread lens_map_std predicts (rotation fitted), pixel by pixel: its linearisation and
    its projection of the rotation hold."""
    from dataclasses import replace

    from circlecal.camera import INTRINSIC_NAMES

    views, _ = exact_views(TRUE, n=12, seed=5, noise=0.1)
    full = _full(views)
    grid = pixel_grid(*TRUE.size)
    predicted = crossval.lens_map_std(full, full, grid)
    names = list(full.bundle.free)
    S = 2 * full.bundle.covariance[:len(names), :len(names)]  # (a and b alike: twice one)
    rng = np.random.default_rng(0)
    squares = []
    for delta in rng.multivariate_normal(np.zeros(len(names)), S, 300):
        p = dict(zip(INTRINSIC_NAMES, [full.camera.fx, full.camera.fy, full.camera.cx,
                                       full.camera.cy, full.camera.skew,
                                       *full.camera.dist]))
        for n, d in zip(names, delta):
            p[n] += d
        if "fy" not in names:
            p["fy"] += delta[names.index("fx")] * full.camera.fy / full.camera.fx
        cam = replace(full.camera, fx=p["fx"], fy=p["fy"], cx=p["cx"], cy=p["cy"],
                      skew=p["skew"], dist=np.array([p[n] for n in INTRINSIC_NAMES[5:]
                                                     ][:len(full.camera.dist)]))
        squares.append(model_difference(full.camera, cam, grid, fit_rotation=True) ** 2)
    observed = np.sqrt(np.mean(squares, axis=0))
    inner = (np.abs(grid[:, 0] - 639.5) <= 384) & (np.abs(grid[:, 1] - 479.5) <= 288)
    ratio = predicted / observed
    assert np.median(ratio[inner]) == pytest.approx(1.0, abs=0.1)
    assert np.median(ratio) == pytest.approx(1.0, abs=0.15)


@pytest.mark.slow
def test_the_covariance_predicts_the_halves_difference_on_white_noise():
    """On views with white edge noise only, the halves' covariances predict how far their
    lens maps differ in the inner 60 % (predicted / observed, median over 6 seeds, within
    0.67-1.5; 10 seeds of bench/cross_validation.py gave 1.21, 0.78-2.15)."""
    ratios = []
    for seed in range(6):
        views, _ = exact_views(TRUE, n=16, seed=seed, noise=0.05)
        full = _full(views)
        ratios.append(crossval.cross_validate(full, views, _halves_fit(full))
                      .ratio("covariance", "inner"))
    assert 0.67 <= np.median(ratios) <= 1.5


def test_the_halves_do_not_depend_on_the_order_of_the_images():
    """The same views given in another order give the same halves and the same numbers."""
    views, _ = exact_views(TRUE, n=10, seed=6, noise=0.05)
    full = _full(views)
    one = crossval.cross_validate(full, views, _halves_fit(full))
    other = crossval.cross_validate(full, views[::-1], _halves_fit(full))
    assert one.halves == other.halves
    np.testing.assert_allclose(one.difference_px, other.difference_px, atol=1e-9)


def test_halves_that_cannot_fit_the_board_are_refused():
    """Each half is fitted with the board model of all the views: one height per circle from
    halves of 6 views (a free board needs 10) is refused before any calibration."""
    with pytest.raises(InputError, match="halves of 6 views cannot fit the board model free"):
        crossval.check_board("free", 12)
    crossval.check_board("free", 20)
    crossval.check_board("flat", 8)
    with pytest.raises(InputError, match="needs 6 views"):
        crossval.check_board("warp", 10)


def test_too_few_views_are_refused():
    views, _ = exact_views(TRUE, n=7, seed=1)
    with pytest.raises(InputError, match="at least 8 views"):
        crossval.cross_validate(_full(views), views, _halves_fit(_full(views)))


@pytest.mark.slow
def test_calibrate_cross_validate_command(tmp_path, capsys):
    """``calibrate --cross-validate`` on the shipped BoofCV photos (9 of a 4x5 grid): the
    table printed, the summary in CAMERA.json; with 7 photos one error line before any
    calibration."""
    from circlecal.datasets import image_set

    spec = tmp_path / "grid.json"
    spec.write_text(json.dumps({"grid": {"rows": 5, "cols": 4, "spacing": 30, "radius": 10,
                                         "layout": "asymmetric"}}))
    photos = [str(p) for p in image_set("boofcv-circle-asym")]
    out = tmp_path / "cam.json"
    assert main(["calibrate", *photos, "--target", str(spec), "--model", "brown5",
                 "--cross-validate", "-o", str(out), "--jobs", "1"]) == 0
    text = capsys.readouterr().out
    assert "cross-validation: two halves of 5 and 4 views" in text
    doc = json.loads(out.read_text())["cross_validation"]
    names = doc["halves"][0] + doc["halves"][1]
    assert len(names) == len(set(names)) == 9
    assert doc["observed_rms_px"]["whole"] > 0
    few = tmp_path / "few.json"
    assert main(["calibrate", *photos[:7], "--target", str(spec), "--model", "brown5",
                 "--cross-validate", "-o", str(few), "--jobs", "1"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "at least 8 views" in err[0] and not few.exists()
