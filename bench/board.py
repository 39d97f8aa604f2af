"""The board's own shape: a bent board recovered, and what ignoring it costs (issue 13).

Scene: the calibration benchmark's camera (1280x960, fx = fy = 1200, brown5 with k1 = -0.25)
and 15 views of its 4x11 asymmetric grid (20 mm spacing, radius 6 mm; 380-650 mm, tilts
10-45 degrees, blur 0.7 px, noise 1 grey level), the board rendered bent along its width:
``z = bend (1 - u^2)``, u from -1 to +1 across the circles, so the middle stands ``bend`` mm
off the line through the edge circles. Bends 0, 0.2 and 1 mm, ``--seeds`` noise and pose seeds
each.

Methods on the same images (all brown5 with k3 fixed, its true value):
- ``flat``: circlecal assuming a flat board (every other tool's assumption);
- ``warp``: circlecal with the two-parameter warp (the default with 6 views or more);
- ``free``: circlecal with one height per circle (gauge: orthogonal to 1, x, y);
- ``OpenCV``: cv2.findCirclesGrid + cv2.calibrateCamera (flat, CALIB_FIX_K3).

Reported per bend (medians over seeds): the fx and cx errors, the model error after fitting
the frames' rotation (RMS over a 16x12 grid), the recovered peak-to-valley and its z-score
against the truth, and the RMS of the z-scores of the shape against the truth (warp: warp_x
and warp_y; free: every circle's height, both relative to their best plane). The z-score of
the peak-to-valley is biased upward on a flat board: the spread of pure noise is never
negative.

Usage: python bench/board.py [--seeds 3] [--jobs 2]
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor

import cv2
import numpy as np

from _views import render_and_detect
from circlecal.calibration.board import BoardShape, board_basis
from circlecal.calibration.mono import CalibrationOptions, calibrate, model_difference
from circlecal.camera import CameraModel
from circlecal.simulate.scenes import calibration_views
from circlecal.targets import target_from_dict

BENDS = (0.0, 0.2, 1.0)
TARGET = target_from_dict({"grid": {"rows": 11, "cols": 4, "spacing": 20, "radius": 6,
                                    "layout": "asymmetric"}})
CAMERA = CameraModel(1280, 960, 1200, 1200, 640.5, 480.5, 0,
                     np.array([-0.25, 0.1, 0.001, -0.0005]), "brown5")


def true_board(bend: float) -> BoardShape:
    """The rendered shape: a bend along the board's width (its x axis, 4 columns wide is the
    short side here, so the bend is along the 11-circle y axis: the longer side)."""
    return BoardShape(board_basis("warp", TARGET.ids, TARGET.centers), np.array([0.0, bend]),
                      np.zeros((2, 2)))


def _view(job):
    bend, seed, k, R, t = job
    view, cv, _ = render_and_detect(TARGET, CAMERA, R, t, 1000 * seed + k, f"s{seed}v{k}",
                                    board=true_board(bend))
    if cv is not None:
        cv = (TARGET.points3d[cv[0]].astype(np.float32), cv[1].astype(np.float32))
    return bend, seed, k, view, cv


def _model_error(cam) -> float:
    d = model_difference(CAMERA, cam, fit_rotation=True)
    return float(np.sqrt(np.nanmean(d**2)))


def _evaluate(bend, views, cvs):
    truth = true_board(bend)
    rows = {}
    for model in ("flat", "warp", "free"):
        cal = calibrate(views, 1280, 960, CalibrationOptions(model="brown5", fix=("k3",),
                                                             board=model))
        row = {"fx": cal.camera.fx - CAMERA.fx, "cx": cal.camera.cx - CAMERA.cx,
               "model": _model_error(cal.camera)}
        if cal.board is not None:
            ptv, sd = cal.board.peak_to_valley()
            # the truth's peak-to-valley over the same circles, relative to the same gauge
            z = truth.height_at(cal.board.basis.xy)
            if model == "free":  # heights relative to their best plane, as the estimate
                A = np.column_stack([np.ones(len(z)), cal.board.basis.xy])
                z = z - A @ np.linalg.lstsq(A, z, rcond=None)[0]
            row["ptv"], row["ptv_z"] = ptv, (ptv - float(np.ptp(z))) / sd
            if model == "warp":
                sdp = np.sqrt(np.diag(cal.board.covariance))
                row["param_z"] = float(np.sqrt(np.mean(
                    ((cal.board.parameters - truth.parameters) / sdp) ** 2)))
            else:  # every circle's height against the truth's, in the same gauge
                zz = (cal.board.heights_mm - z) / cal.board.heights_std_mm
                row["param_z"] = float(np.sqrt(np.mean(zz**2)))
        rows[model] = row
    ok = [c for c in cvs if c is not None]
    _, K, dist, _, _ = cv2.calibrateCamera([o for o, _ in ok], [i for _, i in ok], (1280, 960),
                                           None, None, flags=cv2.CALIB_FIX_K3)
    cam = CameraModel.from_K(K, dist.ravel(), 1280, 960, "brown5")
    rows["OpenCV"] = {"fx": cam.fx - CAMERA.fx, "cx": cam.cx - CAMERA.cx,
                      "model": _model_error(cam)}
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    jobs = []
    for bend in BENDS:
        for seed in range(args.seeds):
            poses = calibration_views(TARGET, CAMERA, 15, (380, 650), (10, 45),
                                      np.random.default_rng(seed))
            jobs += [(bend, seed, k, R, t) for k, (R, t) in enumerate(poses)]
    with ProcessPoolExecutor(args.jobs) as pool:
        done = list(pool.map(_view, jobs))
    print(f"15 views per set, {args.seeds} seeds per bend; medians over seeds\n")
    print(f"{'bend mm':>7}  {'method':<7} {'fx err':>8} {'cx err':>8} {'model px':>9} "
          f"{'PtV mm':>8} {'PtV z':>7} {'shape z RMS':>11}")
    for bend in BENDS:
        per_seed = []
        for seed in range(args.seeds):
            mine = sorted((d for d in done if d[0] == bend and d[1] == seed), key=lambda d: d[2])
            per_seed.append(_evaluate(bend, [d[3] for d in mine], [d[4] for d in mine]))
        for method in ("flat", "warp", "free", "OpenCV"):
            cells = []
            for key, fmt in (("fx", "{:+8.4f}"), ("cx", "{:+8.4f}"), ("model", "{:9.4f}"),
                             ("ptv", "{:8.4f}"), ("ptv_z", "{:+7.2f}"),
                             ("param_z", "{:11.2f}")):
                vals = [r[method][key] for r in per_seed if key in r[method]]
                width = len(fmt.format(0.0))
                cells.append(fmt.format(float(np.median(vals))) if vals else " " * width)
            print(f"{bend:7.1f}  {method:<7} " + " ".join(cells))


if __name__ == "__main__":
    main()
