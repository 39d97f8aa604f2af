"""Fisheye lenses: exact centres and calibration through the Kannala-Brandt model, beside
cv2.fisheye.calibrate on the same images (issue 13).

Scenes: 1280x960 fisheye cameras (OpenCV's fisheye model, k1..k4 = 0.05, -0.02, 0.004,
-0.001) of 150, 170, 180 and 190 degrees across the diagonal (f = 800 px / theta_d(fov / 2):
597, 539, 497 and 476 px; from 180 degrees on, the image corners see rays at or beyond 90
degrees off the axis, behind the image plane of a pinhole). 14 views
each of the 7x6 symmetric grid (25 mm spacing, radius 8 mm) at 200-350 mm, tilts 10-50
degrees, panned up to 50 degrees off the axis so the circles reach far into the field; blur
0.7 px, noise 1 grey level.

Reported per camera:
- the centre error against the truth with the camera known (circlecal ``exact``), and of the
  ellipse centres (what a tool without the model measures);
- calibration by circlecal (``--model fisheye``, and ``--model auto`` with the model it
  chooses) and by cv2.findCirclesGrid + cv2.fisheye.calibrate: fx error and the model error
  against the truth after fitting the frames' rotation (RMS and max over a 16x12 grid within
  the field the views cover), and the ratio of OpenCV's RMS to circlecal's.

Usage: python bench/fisheye.py [--jobs 2]
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor

import cv2
import numpy as np

import circlecal
from circlecal.calibration.mono import (
    CalibrationOptions,
    CalibrationView,
    calibrate,
    model_difference,
    pixel_grid,
)
from circlecal.camera import CameraModel
from circlecal.conics import conic_center
from circlecal.simulate.scenes import calibration_views
from circlecal.targets import target_from_dict

TARGET = target_from_dict({"grid": {"rows": 6, "cols": 7, "spacing": 25, "radius": 8,
                                    "layout": "symmetric"}})
COEFFICIENTS = [0.05, -0.02, 0.004, -0.001]
FIELDS = (150, 170, 180, 190)


def focal_for(fov_deg: float) -> float:
    """The focal length (px) that puts half the diagonal field at the image corner (800 px
    from the centre of a 1280x960 image): f = 800 / theta_d(fov / 2)."""
    theta = np.radians(fov_deg / 2)
    k = np.array(COEFFICIENTS)
    return 800.0 / (theta * (1 + k @ theta ** np.array([2, 4, 6, 8])))


def camera(fov: int) -> CameraModel:
    f = focal_for(fov)
    return CameraModel.from_K(np.array([[f, 0, 639.5], [0, f, 479.5], [0, 0, 1]]),
                              COEFFICIENTS, 1280, 960, "fisheye")


def _view(job):
    fov, k, R, t = job
    cam = camera(fov)
    shot = circlecal.render(TARGET, cam, (R, t), blur=0.7, noise=1.0, seed=k)
    det = circlecal.detect(shot.image, TARGET, camera=cam)
    truth = shot.centers_px(det.ids)
    exact = np.linalg.norm(det.centers.centers - truth, axis=1)
    conic = np.linalg.norm(np.array([conic_center(e.conic) for e in det.ellipses]) - truth,
                           axis=1)
    # the calibration starts from a detection that does not know the camera
    view = CalibrationView.from_detection(f"v{k}", circlecal.detect(shot.image, TARGET), TARGET)
    ok, found = cv2.findCirclesGrid(shot.image, (7, 6), flags=cv2.CALIB_CB_SYMMETRIC_GRID)
    cv = None
    if ok:
        found = found.reshape(-1, 2)
        all_truth = shot.centers_px()
        idx = np.argmin(np.linalg.norm(found[:, None] - all_truth[None], axis=2), axis=1)
        cv = (TARGET.points3d[idx], found)
    return fov, k, exact, conic, view, cv


def _errors(true: CameraModel, est: CameraModel, grid: np.ndarray) -> tuple[float, float]:
    d = model_difference(true, est, grid, fit_rotation=True)
    return float(np.sqrt(np.nanmean(d**2))), float(np.nanmax(d))


def _opencv(cvs, size):
    obj = [o.reshape(-1, 1, 3).astype(np.float64) for o, _ in cvs]
    img = [i.reshape(-1, 1, 2).astype(np.float64) for _, i in cvs]
    flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    _, K, D, _, _ = cv2.fisheye.calibrate(obj, img, size, None, None, flags=flags,
                                          criteria=crit)
    return CameraModel.from_K(K, D.ravel(), *size, "fisheye")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--fields", default=",".join(map(str, FIELDS)),
                    help="diagonal fields of view, degrees (default 150,170,180,190)")
    args = ap.parse_args()
    fields = [int(f) for f in args.fields.split(",")]
    jobs = []
    for fov in fields:
        poses = calibration_views(TARGET, camera(fov), 14, (200, 350), (10, 50),
                                  np.random.default_rng(fov), max_pan_deg=50)
        jobs += [(fov, k, R, t) for k, (R, t) in enumerate(poses)]
    with ProcessPoolExecutor(args.jobs) as pool:
        done = list(pool.map(_view, jobs))
    for fov in fields:
        true = camera(fov)
        rows = [d for d in done if d[0] == fov]
        exact = np.concatenate([d[2] for d in rows])
        conic = np.concatenate([d[3] for d in rows])
        views = [d[4] for d in rows]
        cvs = [d[5] for d in rows if d[5] is not None]
        # the model error is judged where the views put circles (beyond, every model
        # extrapolates)
        seen = np.vstack([conic_center(C)[None] for v in views for C in v.conics])
        reach = float(np.max(np.hypot(*(seen - [true.cx, true.cy]).T)))
        grid = pixel_grid(1280, 960)
        grid = grid[np.hypot(*(grid - [true.cx, true.cy]).T) <= reach]
        print(f"{fov} degrees (f = {true.fx:.0f} px): {len(views)} views, circles out to "
              f"{reach:.0f} px from the centre")
        print(f"  centres with the camera known: exact RMS {np.sqrt(np.mean(exact**2)):.4f} / "
              f"max {exact.max():.4f} px; ellipse centres RMS {np.sqrt(np.mean(conic**2)):.4f}"
              f" / max {conic.max():.4f} px")
        print(f"  {'calibration':<34} {'fx err px':>10} {'model RMS px':>13} {'max px':>8}")
        results = {}
        for name, opts in (("circlecal fisheye", dict(model="fisheye")),):
            cal = calibrate(views, 1280, 960, CalibrationOptions(board="flat", **opts))
            results[name] = (cal.camera, _errors(true, cal.camera, grid))
        auto = circlecal.calibrate(views, TARGET, board="flat", jobs=args.jobs)
        results[f"circlecal auto (chose {auto.camera.model})"] = (
            auto.camera, _errors(true, auto.camera, grid))
        try:
            cvcam = _opencv(cvs, (1280, 960))
            results[f"OpenCV fisheye ({len(cvs)} views found)"] = (cvcam,
                                                                  _errors(true, cvcam, grid))
        except cv2.error as exc:
            print(f"  cv2.fisheye.calibrate failed: {str(exc).splitlines()[0][:80]}")
        for name, (cam, (rms, mx)) in results.items():
            print(f"  {name:<34} {cam.fx - true.fx:+10.4f} {rms:13.4f} {mx:8.4f}")
        mine = results["circlecal fisheye"][1][0]
        for name, (_, (rms, _)) in results.items():
            if name.startswith("OpenCV"):
                print(f"  OpenCV's model error / circlecal's: {rms / mine:.1f}x")


if __name__ == "__main__":
    main()
