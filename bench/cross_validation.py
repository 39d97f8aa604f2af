"""The projection sigma against cross-validation by two halves of the views (issue 31).

For each set the views are calibrated at once and as two disjoint halves balanced in pose
(:func:`circlecal.calibration.crossval.cross_validate`, what ``calibrate --cross-validate``
runs); the halves' lens maps are compared over a 16x12 grid with the rotation between their
frames fitted. Each sigma map predicts that difference as ``sqrt(s_a^2 + s_b^2)``: reported
is predicted / observed RMS, in the inner 60 % of the image and over the whole image. An
honest sigma gives 1 (the issue asks 0.67-1.5, median over 10 seeds).

Sets:

- ``white``: 16 views of a 6x7 grid by a brown5 camera (1280x960), exact (analytic) edge
  points with 0.05 px of white noise each, the model fitted brown5 on a flat board;
- ``board``: the same with a per-circle print error of 0.1 mm RMS (each circle off the
  board's plane by a normal deviate, the same in every view), the board taken as flat: an
  error correlated across views, as real sets show;
- the shipped BoofCV photos (9 of a 4x5 asymmetric grid, 7 of a hexagonal one; the latter
  are too few for two halves and are skipped), calibrated with brown5.

Usage: python bench/cross_validation.py [--seeds 10] [--jobs 2]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import circlecal
from circlecal.api import _calibrate_views, _options
from circlecal.calibration import crossval
from circlecal.calibration.board import BoardShape, board_basis
from circlecal.calibration.mono import CalibrationView
from circlecal.camera import CameraModel
from circlecal.conics import fit_ellipse_direct
from circlecal.datasets import image_set
from circlecal.parallel import parallel_map
from circlecal.simulate.scenes import calibration_views, exact_edge_points
from circlecal.targets import target_from_dict

GRID = target_from_dict({"grid": {"rows": 6, "cols": 7, "spacing": 25, "radius": 8,
                                  "layout": "symmetric"}})
TRUE = CameraModel(1280, 960, 1200, 1195, 640.5, 480.5, 0,
                   np.array([-0.25, 0.1, 0.001, -0.0005]), "brown5")
ASYM = target_from_dict({"grid": {"rows": 5, "cols": 4, "spacing": 30, "radius": 10,
                                  "layout": "asymmetric"}})


def exact_views(seed: int, print_error_mm: float) -> list[CalibrationView]:
    """16 analytic views (0.05 px of edge noise) of a 6x7 grid by a brown5 camera,
    the board printed with per-circle height errors of ``print_error_mm`` RMS."""
    rng = np.random.default_rng(seed)
    board = None
    if print_error_mm:
        basis = board_basis("free", GRID.ids, GRID.centers)
        p = basis.height.T @ rng.normal(0, print_error_mm, len(GRID.ids))
        board = BoardShape(basis, p, np.zeros((len(p), len(p))))
    views = []
    for k, (R, t) in enumerate(calibration_views(GRID, TRUE, 16, (400, 700), (15, 45), rng)):
        edges = exact_edge_points(GRID, TRUE, R, t, noise_px=0.05, rng=rng, board=board)
        views.append(CalibrationView(f"v{k}", list(GRID.ids), GRID.points3d, edges,
                                     [np.ones(len(e)) for e in edges],
                                     [fit_ellipse_direct(e) for e in edges], TRUE.size))
    return views


def check(views, width, height, model="brown5", board="flat", jobs=1):
    """The cross-validation of one set of views at a named model and board."""
    opts, _ = _options({"model": model, "board": board})
    full = _calibrate_views(views, width, height, opts, False, jobs, None)[0]
    return crossval.cross_validate(
        full, views, lambda half: _calibrate_views(half, width, height, full.options, False,
                                                   jobs, None)[0])


def _seed_task(job):
    seed, error = job
    cv = check(exact_views(seed, error), *TRUE.size)
    return {(k, r): cv.ratio(k, r) for k in cv.predicted_px for r in ("inner", "whole")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--jobs", type=int, default=None)
    args = ap.parse_args()
    t0 = time.perf_counter()
    print(f"{'set':<26} {'sigma':<11} {'inner 60 %: predicted / observed':<40} "
          f"{'whole image':<12}")
    for name, error in (("white", 0.0), ("board 0.1 mm", 0.1)):
        runs = parallel_map(_seed_task, [(s, error) for s in range(args.seeds)], args.jobs)
        for kind in ("covariance", "jackknife"):
            inner = [r[(kind, "inner")] for r in runs if (kind, "inner") in r]
            whole = [r[(kind, "whole")] for r in runs if (kind, "whole") in r]
            if inner:
                print(f"{name + f' ({len(inner)} seeds)':<26} {kind:<11} "
                      f"median {np.median(inner):5.2f} ({min(inner):.2f}-{max(inner):.2f})"
                      f"{'':<14} median {np.median(whole):5.2f} "
                      f"({min(whole):.2f}-{max(whole):.2f})", flush=True)
    views = circlecal.detect_views([[str(p) for p in image_set("boofcv-circle-asym")]],
                                   ASYM, args.jobs)[0]
    cv = check(views.found, *views.size, jobs=args.jobs)
    for kind in cv.predicted_px:
        print(f"{'boofcv-circle-asym (9)':<26} {kind:<11} "
              f"{cv.ratio(kind, 'inner'):5.2f} (observed {cv.observed_rms('inner'):.4f} px)"
              f"{'':<11} {cv.ratio(kind, 'whole'):5.2f} (observed "
              f"{cv.observed_rms('whole'):.4f} px)")
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
