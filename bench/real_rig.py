"""Defaults against every named combination on a real-like stereo rig (issue 28).

The rig is what held-out real stereo sets showed: two 1280x964 cameras (baseline 250 mm,
converging 8 degrees) with strong barrel lenses of a rational form (k1 = -0.9, k2 = 0.3,
k4 = -0.55, k5 = 0.1 and small tangential terms: brown5 strains on it, rational8 fits), a
10x10 grid of 30 mm pitch (radius 8 mm) printed with per-circle errors: each circle off the
board's plane by a normal deviate of 0.1 mm RMS, drawn anew per seed (the pattern of a real
set, the same in every view, not a smooth warp).

Each seed has 14 calibration pairs and 6 held-out pairs at 600-1100 mm, tilts 10-45 degrees.
Views are analytic (the exact image of every circle's boundary through the lens, each edge
point with 0.05 px of noise; ``--render`` renders them instead: a backlit board with its
bright rim in a dark room, PSF 0.9 px, noise 2 grey levels, JPEG 90, and detects them).

For every seed: ``calibrate_stereo`` at the defaults (auto lens, auto board) and for each
named lens (radial2, brown5, rational8) x board (flat, warp, free); then the held-out 3-D
error: the true images of the held-out boards' circle centres triangulated with the
calibrated rig, against their true 3-D positions (RMS, mm, left camera frame). OpenCV on the
same points: ``cv2.stereoCalibrate`` (CALIB_RATIONAL_MODEL, intrinsics from
``cv2.calibrateCamera`` on the ellipse centres) with ``cv2.triangulatePoints`` on
``cv2.undistortPoints``.

Reported per seed: the combination auto chose, the best named combination by held-out 3-D
error, the defaults' error against the best, and OpenCV's. Then: in how many seeds auto
picked the best (or one within 10 % of it), and the median time of a default stereo
calibration against OpenCV's on the same views.

Usage: python bench/real_rig.py [--seeds 10] [--jobs 2] [--render]
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

import circlecal
from circlecal.calibration.board import BoardShape, board_basis
from circlecal.calibration.mono import CalibrationView
from circlecal.camera import CameraModel, project
from circlecal.conics import conic_center, fit_ellipse_direct
from circlecal.errors import InputError
from circlecal.rotations import rotation_vector
from circlecal.simulate.rigs import look_from
from circlecal.simulate.scenes import exact_edge_points, rig_views
from circlecal.targets import target_from_dict

TARGET = target_from_dict({"grid": {"rows": 10, "cols": 10, "spacing": 30, "radius": 8,
                                    "layout": "symmetric"}})
SIZE = (1280, 964)
LENSES = [np.array([-0.9, 0.3, 0.0005, -0.0003, 0.0, -0.55, 0.1, 0.0]),
          np.array([-0.88, 0.28, -0.0004, 0.0002, 0.0, -0.53, 0.09, 0.0])]
COMBOS = [(m, b) for m in ("radial2", "brown5", "rational8") for b in ("flat", "warp", "free")]


def rig(seed: int):
    """The two cameras, the extrinsics (X_right = R X_left + T) and the board of one seed."""
    rng = np.random.default_rng(seed)
    left = CameraModel(*SIZE, 1150.0, 1150.0, 641.3, 479.2, 0, LENSES[0], "rational8")
    right = CameraModel(*SIZE, 1156.0, 1153.0, 637.9, 484.6, 0, LENSES[1], "rational8")
    R, T = look_from(np.array([250.0, 0.0, 0.0]), np.array([0.0, 0.0, 900.0]))
    basis = board_basis("free", TARGET.ids, TARGET.centers)
    p = basis.height.T @ rng.normal(0, 0.1, len(TARGET.ids))
    board = BoardShape(basis, p, np.zeros((len(p), len(p))))
    return left, right, R, T, board, rng


def analytic_view(target, camera, R, t, board, rng, name):
    edges = exact_edge_points(target, camera, R, t, per_circle=80, noise_px=0.05, rng=rng,
                              board=board)
    return CalibrationView(name, list(target.ids), target.points3d, edges,
                           [np.ones(len(e)) for e in edges],
                           [fit_ellipse_direct(e) for e in edges], camera.size)


def rendered_view(job):
    from circlecal.calibration.mono import CalibrationView as View
    from circlecal.detection.pipeline import detect_target
    from circlecal.simulate.render import RenderSettings, render
    from circlecal.simulate.surroundings import framed_board

    camera, R, t, board, seed, name = job
    surround = framed_board(TARGET, margin_mm=20, rim_mm=6, surround=10)
    r = render(TARGET, camera, R, t, RenderSettings(supersample=8, psf_sigma=0.9,
                                                    read_noise=2.0, paper=235, ink=25,
                                                    seed=seed, jpeg_quality=90),
               surround, board)
    return View.from_detection(name, detect_target(r.image, TARGET), TARGET)


def views_of(seed: int, render: bool, jobs):
    left, right, R, T, board, rng = rig(seed)
    poses = rig_views(TARGET, left, right, R, T, 20, (600, 1100), (10, 45), rng)
    cams = [(left, [(Rv, tv) for Rv, tv in poses]),
            (right, [(R @ Rv, R @ tv + T) for Rv, tv in poses])]
    out = []
    for c, (cam, ps) in enumerate(cams):
        if render:
            from circlecal.parallel import parallel_map

            out.append(parallel_map(rendered_view, [(cam, Rv, tv, board, 100 * seed + k,
                                                     f"c{c}v{k}")
                                                    for k, (Rv, tv) in enumerate(ps)], jobs))
        else:
            out.append([analytic_view(TARGET, cam, Rv, tv, board, rng, f"c{c}v{k}")
                        for k, (Rv, tv) in enumerate(ps)])
    # truth of the held-out pairs: circle centres on the board (with their heights)
    lifted = board.lift(TARGET.ids, TARGET.points3d)
    truth = [(lifted @ Rv.T + tv) for Rv, tv in poses[14:]]
    pix = [(project(left, lifted, rotation_vector(Rv), tv),
            project(right, lifted, rotation_vector(R @ Rv), R @ tv + T))
           for Rv, tv in poses[14:]]
    return out, truth, pix


def error_3d(res, truth, pix) -> float:
    """RMS of the triangulated held-out centres against the truth, mm."""
    d = []
    for X, (ul, ur) in zip(truth, pix):
        got = res.rig.triangulate(ul, ur).points
        d.append(np.linalg.norm(got - X, axis=1))
    return float(np.sqrt(np.mean(np.concatenate(d) ** 2)))


def opencv_3d(views, truth, pix) -> tuple[float, float]:
    """OpenCV's rig (rational model, ellipse centres) and its held-out 3-D error, with its
    time (calibrateCamera per camera + stereoCalibrate)."""
    obj = [TARGET.points3d.astype(np.float32)] * 14
    img = [[np.array([conic_center(C) for C in v.conics], np.float32) for v in cam[:14]]
           for cam in views]
    flags = cv2.CALIB_RATIONAL_MODEL
    t0 = time.perf_counter()
    Ks, ds = [], []
    for c in range(2):
        _, K, d, _, _ = cv2.calibrateCamera(obj, img[c], SIZE, None, None, flags=flags)
        Ks.append(K)
        ds.append(d)
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    _, K1, d1, K2, d2, R, T, _, _ = cv2.stereoCalibrate(
        obj, img[0], img[1], Ks[0], ds[0], Ks[1], ds[1], SIZE, criteria=crit,
        flags=flags | cv2.CALIB_USE_INTRINSIC_GUESS)
    seconds = time.perf_counter() - t0
    P1 = np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = np.hstack([R, T.reshape(3, 1)])
    d = []
    for X, (ul, ur) in zip(truth, pix):
        a = cv2.undistortPoints(ul.reshape(-1, 1, 2), K1, d1).reshape(-1, 2)
        b = cv2.undistortPoints(ur.reshape(-1, 1, 2), K2, d2).reshape(-1, 2)
        H = cv2.triangulatePoints(P1, P2, a.T, b.T)
        d.append(np.linalg.norm((H[:3] / H[3]).T - X, axis=1))
    return float(np.sqrt(np.mean(np.concatenate(d) ** 2))), seconds


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--jobs", type=int, default=None)
    ap.add_argument("--render", action="store_true")
    args = ap.parse_args()
    print(f"{'seed':>4} {'auto chose':<18} {'auto mm':>8} {'best named':<18} {'best mm':>8} "
          f"{'auto/best':>9} {'OpenCV mm':>9} {'auto s':>7} {'OpenCV s':>8}")
    hits, near, ratios, times = 0, 0, [], []
    for seed in range(args.seeds):
        views, truth, pix = views_of(seed, args.render, args.jobs)
        left, right = views[0][:14], views[1][:14]
        t0 = time.perf_counter()
        auto = circlecal.calibrate_stereo(left, right, TARGET, jobs=args.jobs)
        seconds = time.perf_counter() - t0
        picked = (auto.rig.left.model, _board_of(auto))
        e_auto = error_3d(auto, truth, pix)
        named = {}
        for m, b in COMBOS:
            try:
                res = circlecal.calibrate_stereo(left, right, TARGET, model=m, board=b,
                                                 jobs=args.jobs)
                named[m, b] = error_3d(res, truth, pix)
            except InputError:
                named[m, b] = np.nan
        best = min((k for k in named if np.isfinite(named[k])), key=lambda k: named[k])
        e_cv, s_cv = opencv_3d(views, truth, pix)
        hits += picked == best
        near += e_auto <= 1.1 * named[best]
        ratios.append(e_auto / named[best])
        times.append((seconds, s_cv))
        print(f"{seed:4d} {'/'.join(picked):<18} {e_auto:8.4f} {'/'.join(best):<18} "
              f"{named[best]:8.4f} {e_auto / named[best]:9.3f} {e_cv:9.4f} {seconds:7.1f} "
              f"{s_cv:8.2f}", flush=True)
    print(f"auto picked the best named combination in {hits} of {args.seeds} seeds; its 3-D "
          f"error was within 10 % of the best in {near} of {args.seeds} (median ratio "
          f"{np.median(ratios):.3f})")
    t = np.array(times)
    print(f"median default stereo calibration {np.median(t[:, 0]):.1f} s (14 pairs, jobs "
          f"{args.jobs or 'all'}); OpenCV's calibrateCamera x2 + stereoCalibrate on the same "
          f"points {np.median(t[:, 1]):.2f} s")


def _board_of(res) -> str:
    for n in res.notes:
        if n.startswith("board shape ("):
            return n.split("(")[1].split(")")[0]
    return "flat"


if __name__ == "__main__":
    main()
