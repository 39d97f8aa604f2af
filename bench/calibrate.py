"""Calibration accuracy against the renderer's truth, with OpenCV in the same run (issue 4).

Scene: 15 views of a 4x11 asymmetric grid (OpenCV layout, 20 mm spacing, radius 6 mm) by a
1280x960 camera, fx = fy = 1200, cx = 640.5, cy = 480.5, k1 = -0.25, k2 = 0.1, p1 = 0.001,
p2 = -0.0005; distances 380-650 mm, tilts 10-45 degrees, blur 0.7 px, noise 1 grey level.
Harder variant: tilts up to 60 degrees, radius 8 mm, k1 = -0.35. Every method fits brown5 with
k3 fixed at 0 (its true value).

Methods on the same images:
- ``circlecal conic``: circlecal's adjustment on the conic (ellipse) centres;
- ``circlecal exact``: the default, bias-free observations;
- ``OpenCV``: cv2.findCirclesGrid + cv2.calibrateCamera (CALIB_FIX_K3); findCirclesGrid's
  centres are labelled by the nearest true centre, so only their positions are judged.

Reported: parameter errors; the model error over a 16x12 pixel grid, plain and after fitting
the rotation between the camera frames (mrcal's measure); the true reprojection error (the
true centre images against the projection of the target by the estimated model and poses);
time. Then the z-scores of circlecal's reported standard deviations over ``--seeds`` noise
seeds, and the speed of 30 views x 44 circles and 26 views x 100 circles against
calibrateCamera on the same points, with circlecal's time by stage.

Usage: python bench/calibrate.py [--seeds 20] [--jobs 2] [--speed-only]
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

import cv2
import numpy as np

from _views import render_and_detect
from circlecal.calibration.mono import (
    CalibrationOptions,
    CalibrationView,
    calibrate,
    model_difference,
)
from circlecal.camera import CameraModel, project
from circlecal.conics import fit_ellipse_direct
from circlecal.errors import InputError
from circlecal.rotations import rotation_vector
from circlecal.simulate.scenes import calibration_views, exact_edge_points
from circlecal.targets import target_from_dict

PARAMS = ("fx", "fy", "cx", "cy", "k1", "k2")
VARIANTS = {
    "base": dict(radius=6, tilt=(10, 45), k1=-0.25),
    "hard": dict(radius=8, tilt=(10, 60), k1=-0.35),
}


def _camera(k1: float) -> CameraModel:
    return CameraModel(1280, 960, 1200, 1200, 640.5, 480.5, 0,
                       np.array([k1, 0.1, 0.001, -0.0005]), "brown5")


def _target(radius: float):
    return target_from_dict({"grid": {"rows": 11, "cols": 4, "spacing": 20, "radius": radius,
                                      "layout": "asymmetric"}})


def _views_job(job):
    """Render and detect one view: circlecal's detection and OpenCV's."""
    variant, seed, k, R, t = job
    v = VARIANTS[variant]
    T = _target(v["radius"])
    view, cv, truth = render_and_detect(T, _camera(v["k1"]), R, t, 1000 * seed + k,
                                        f"s{seed}v{k}")
    if cv is not None:
        cv = (T.points3d[cv[0]].astype(np.float32), cv[1].astype(np.float32))
    return variant, seed, k, view, cv, truth


def _poses(variant, seed, n=15):
    v = VARIANTS[variant]
    return calibration_views(_target(v["radius"]), _camera(v["k1"]), n, (380, 650), v["tilt"],
                             np.random.default_rng(seed))


def _true_reprojection(cam, rvecs, tvecs, T, truths):
    err = [np.linalg.norm(project(cam, T.points3d, rv, tv) - tr, axis=1)
           for rv, tv, tr in zip(rvecs, tvecs, truths)]
    e = np.concatenate(err)
    return float(np.sqrt(np.mean(e**2)))


def _row(name, cam, true, seconds, reproj):
    plain = model_difference(true, cam)
    fitted = model_difference(true, cam, fit_rotation=True)
    est = dict(zip(PARAMS, [cam.fx, cam.fy, cam.cx, cam.cy, cam.dist[0], cam.dist[1]]))
    tru = dict(zip(PARAMS, [true.fx, true.fy, true.cx, true.cy, true.dist[0], true.dist[1]]))
    errs = " ".join(f"{est[p] - tru[p]:+9.4f}" if p[0] != "k" else f"{est[p] - tru[p]:+9.1e}"
                    for p in PARAMS)
    print(f"  {name:<16} {errs}  {np.sqrt(np.nanmean(plain**2)):7.4f} {np.nanmax(plain):7.4f}"
          f"  {np.sqrt(np.nanmean(fitted**2)):7.4f} {np.nanmax(fitted):7.4f}  {reproj:8.4f}"
          f"  {seconds:6.2f}")


def _calibrate_all(variant, views, cvs, truths):
    T = _target(VARIANTS[variant]["radius"])
    out = {}
    for mode in ("conic-center", "exact"):
        t0 = time.perf_counter()
        cal = calibrate(views, 1280, 960, CalibrationOptions(model="brown5", fix=("k3",),
                                                             centers=mode))
        out[mode] = (cal, time.perf_counter() - t0,
                     _true_reprojection(cal.camera, cal.rvecs, cal.tvecs, T,
                                        [truths[int(n.split("v")[1])] for n in cal.views]))
    ok = [c for c in cvs if c is not None]
    t0 = time.perf_counter()
    _, K, dist, rv, tv = cv2.calibrateCamera([o for o, _ in ok], [i for _, i in ok],
                                               (1280, 960), None, None,
                                               flags=cv2.CALIB_FIX_K3)
    sec = time.perf_counter() - t0
    cam = CameraModel.from_K(K, dist.ravel(), 1280, 960, "brown5")
    idx = [k for k, c in enumerate(cvs) if c is not None]
    out["opencv"] = (cam, sec, _true_reprojection(cam, [r.ravel() for r in rv],
                                                  [t.ravel() for t in tv], T,
                                                  [truths[k] for k in idx]), len(ok))
    return out


def _print_table(variant, res):
    v = VARIANTS[variant]
    true = _camera(v["k1"])
    print(f"\n{variant}: 15 views, radius {v['radius']} mm, tilts {v['tilt'][0]}-{v['tilt'][1]}"
          f" deg, k1 = {v['k1']}")
    print(f"  {'method':<16} " + " ".join(f"{'d' + p:>9}" for p in PARAMS)
          + "  model px (plain)  model px (rot.fit)  true-reproj  seconds")
    print(f"  {'':<16} " + " " * 60 + "   RMS     max      RMS     max       RMS px")
    cal, sec, rep = res["conic-center"]
    _row("circlecal conic", cal.camera, true, sec, rep)
    cal, sec, rep = res["exact"]
    _row("circlecal exact", cal.camera, true, sec, rep)
    cam, sec, rep, n = res["opencv"]
    _row(f"OpenCV ({n} views)", cam, true, sec, rep)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--speed-only", action="store_true", help="only the speed comparison")
    args = ap.parse_args()
    if args.speed_only:
        speed()
        return
    t_all = time.perf_counter()
    jobs = []
    for variant in VARIANTS:
        for seed in range(args.seeds if variant == "base" else 1):
            for k, (R, t) in enumerate(_poses(variant, seed)):
                jobs.append((variant, seed, k, R, t))
    with ProcessPoolExecutor(args.jobs) as pool:
        done = list(pool.map(_views_job, jobs, chunksize=2))
    sets: dict = {}
    for variant, seed, _, view, cv, truth in done:
        s = sets.setdefault((variant, seed), ([], [], []))
        s[0].append(view)
        s[1].append(cv)
        s[2].append(truth)
    print(f"rendered and detected {len(jobs)} views in {time.perf_counter() - t_all:.0f} s")
    for variant in VARIANTS:
        views, cvs, truths = sets[(variant, 0)]
        _print_table(variant, _calibrate_all(variant, views, cvs, truths))

    # z-scores of the reported standard deviations over the seeds (base scene)
    z = {p: [] for p in PARAMS}
    fx_err = {"exact": [], "conic-center": [], "opencv": []}
    model_rms = {"exact": [], "conic-center": [], "opencv": []}
    true = _camera(VARIANTS["base"]["k1"])
    for seed in range(args.seeds):
        views, cvs, truths = sets[("base", seed)]
        res = _calibrate_all("base", views, cvs, truths)
        cal = res["exact"][0]
        est = [cal.camera.fx, cal.camera.fy, cal.camera.cx, cal.camera.cy, cal.camera.dist[0],
               cal.camera.dist[1]]
        tru = [true.fx, true.fy, true.cx, true.cy, true.dist[0], true.dist[1]]
        for p, e, t in zip(PARAMS, est, tru):
            z[p].append((e - t) / cal.std[p])
        for m in fx_err:
            cam = res[m][0] if m == "opencv" else res[m][0].camera
            fx_err[m].append(cam.fx - true.fx)
            model_rms[m].append(np.sqrt(np.nanmean(model_difference(true, cam) ** 2)))
    print(f"\nover {args.seeds} seeds (base scene):")
    print("  z-score RMS of circlecal exact: " + ", ".join(
        f"{p} {np.sqrt(np.mean(np.square(z[p]))):.2f}" for p in PARAMS)
          + f"; all {np.sqrt(np.mean(np.square(np.concatenate(list(z.values()))))):.2f}")
    for m in fx_err:
        e = np.array(fx_err[m])
        print(f"  {m:<13} |fx - 1200| mean {np.mean(np.abs(e)):.4f} px, max "
              f"{np.max(np.abs(e)):.4f} px; model error RMS (plain), median over seeds "
              f"{np.median(model_rms[m]):.4f} px")

    speed()


def speed() -> None:
    """circlecal's calibration time (with its bias-free rounds, by stage) beside
    calibrateCamera on the same points: 30 views x 44 circles of the 4x11 grid, and 26 views x
    100 circles of a 10x10 grid at 1280x964 (analytic edge points, no rendering needed)."""
    big = target_from_dict({"grid": {"rows": 10, "cols": 10, "spacing": 20, "radius": 6,
                                     "layout": "symmetric"}})
    big_cam = CameraModel(1280, 964, 1100, 1100, 640, 482, 0, np.array([-0.2, 0.1, 0, 0]),
                          "brown5")
    for T, cam, n, tilt in ((_target(6), _camera(-0.25), 30, (10, 45)),
                            (big, big_cam, 26, (10, 40))):
        rng = np.random.default_rng(7)
        views, obj, img = [], [], []
        for k, (R, t) in enumerate(calibration_views(T, cam, n, (380, 650), tilt, rng)):
            edges = exact_edge_points(T, cam, R, t, per_circle=60, noise_px=0.02, rng=rng)
            conics = [fit_ellipse_direct(e) for e in edges]
            views.append(CalibrationView(f"v{k}", list(T.ids), T.points3d, edges,
                                         [np.ones(len(e)) for e in edges], conics))
            obj.append(T.points3d.astype(np.float32))
            img.append(project(cam, T.points3d, rotation_vector(R), t).astype(np.float32))
        t0 = time.perf_counter()
        cal = calibrate(views, *cam.size, CalibrationOptions(model="brown5", fix=("k3",)))
        ours = time.perf_counter() - t0
        t0 = time.perf_counter()
        cv2.calibrateCamera(obj, img, cam.size, None, None, flags=cv2.CALIB_FIX_K3)
        theirs = time.perf_counter() - t0
        print(f"\nspeed, {n} views x {len(T)} circles: circlecal exact {ours:.2f} s (with its "
              f"bias-free rounds), cv2.calibrateCamera {theirs:.3f} s on the same points "
              f"({ours / theirs:.0f}x)")
        print("  circlecal by stage: " + ", ".join(f"{k} {v:.2f} s"
                                                   for k, v in cal.timings.items())
              + f"; {cal.rounds} bias-free rounds, board "
              f"{cal.board.model if cal.board else 'flat'}")

if __name__ == "__main__":
    try:
        main()
    except InputError as exc:
        raise SystemExit(f"bench failed: {exc}") from None
