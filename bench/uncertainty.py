"""Honest uncertainty: the reported projection sigma against what leaving views out does
(issue 13), on BoofCV's two real photo sets and on a rendered set.

For each set, circlecal calibrates every view (the model named, or chosen by ``auto``) and
reports two projection sigma maps over a 16x12 pixel grid: from the covariance (independent
pixel noise) and from the jackknife over 5 groups of views. Then ``--refits`` random
leave-K-out refits (K = 2) are compared with the full fit over the same grid (rotation
fitted, :func:`~circlecal.calibration.mono.model_difference`); a sigma map predicts their RMS
difference as sqrt(K / (V - K)) times its own RMS (nested fits). Reported: the observed RMS
difference (root mean square over the refits) and each prediction with its ratio to it. A
sigma is honest when the ratio is within 0.5-2.

Rendered set: 12 views of the 4x11 asymmetric grid by the calibration benchmark's camera
(blur 0.7 px, noise 1 grey level): white noise, where both sigmas should agree.

Usage: python bench/uncertainty.py [--refits 10] [--jobs 2]
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

import circlecal
from circlecal.calibration.mono import holdout, pixel_grid
from circlecal.datasets import image_set
from circlecal.targets import target_from_dict

ASYM = target_from_dict({"grid": {"rows": 5, "cols": 4, "spacing": 30, "radius": 10,
                                  "layout": "asymmetric"}})
HEX = target_from_dict({"grid": {"rows": 24, "cols": 14, "spacing": 12, "radius": 5,
                                 "layout": "hexagonal"}})
GRID = target_from_dict({"grid": {"rows": 11, "cols": 4, "spacing": 20, "radius": 6,
                                  "layout": "asymmetric"}})


def _rendered_views():
    from _views import render_and_detect
    from circlecal.camera import CameraModel
    from circlecal.simulate.scenes import calibration_views

    cam = CameraModel(1280, 960, 1200, 1200, 640.5, 480.5, 0,
                      np.array([-0.25, 0.1, 0.001, -0.0005]), "brown5")
    poses = calibration_views(GRID, cam, 12, (380, 650), (10, 45), np.random.default_rng(7))
    return [render_and_detect(GRID, cam, R, t, 50 + k, f"r{k}")[0]
            for k, (R, t) in enumerate(poses)]


def _refit(task):
    views, size, options, full, seed = task
    return holdout(views, *size, 2, options, full, seed=seed).rms_px


def evaluate(name, images, target, model, refits, jobs):
    t0 = time.perf_counter()
    cal = circlecal.calibrate(images, target, model=model, jobs=jobs)
    seconds = time.perf_counter() - t0
    views = circlecal.detect_views([images], target, jobs)[0].found
    w, h = cal.camera.size
    V = len(views)
    with ProcessPoolExecutor(jobs) as pool:
        diffs = list(pool.map(_refit, [(views, (w, h), cal.options, cal, s)
                                       for s in range(refits)]))
    observed = float(np.sqrt(np.mean(np.square(diffs))))
    factor = np.sqrt(2 / (V - 2))
    grid = pixel_grid(w, h)
    pred = {"covariance": factor * float(np.sqrt(np.mean(cal.projection_std(grid) ** 2)))}
    if cal.jackknife is not None:
        pred["jackknife"] = factor * float(np.sqrt(np.mean(cal.jackknife.std_px ** 2)))
    u, j = cal.uncertainty_summary(), cal.jackknife
    print(f"{name}: {V} views, {cal.camera.model}, board {cal.board.model if cal.board else 'flat'}"
          f", RMS {cal.rms_px:.4f} px ({seconds:.0f} s)")
    print(f"  projection sigma, centre / worst corner: covariance {u.center_px:.4f} / "
          f"{u.worst_corner_px:.4f} px" + (f"; jackknife {j.center_px:.4f} / "
                                           f"{j.worst_corner_px:.4f} px" if j else ""))
    print(f"  leave-2-out, {refits} refits: observed RMS difference {observed:.4f} px")
    for k, v in pred.items():
        print(f"    predicted by the {k:<10}: {v:.4f} px (ratio {v / observed:5.2f})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--refits", type=int, default=10)
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    evaluate("BoofCV asymmetric (real)", image_set("boofcv-circle-asym"), ASYM, "auto",
             args.refits, args.jobs)
    evaluate("BoofCV hexagonal (real)", image_set("boofcv-circle-hexagonal"), HEX, "brown5",
             args.refits, args.jobs)
    evaluate("rendered 4x11, 12 views", _rendered_views(), GRID, "brown5", args.refits,
             args.jobs)


if __name__ == "__main__":
    main()
