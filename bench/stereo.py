"""Rig calibration and triangulation against the renderer's truth, with cv2.stereoCalibrate in
the same run (issue 5).

Scene: a rig with a 120 mm baseline and a small rotation (3 degrees), both cameras 1280x960,
fx ~ 1200 with Brown-Conrady distortion; 15 views of a 4x11 asymmetric grid (20 mm spacing,
radius 6 mm) at 450-900 mm, tilts 10-40 degrees, blur 0.7 px, noise 1 grey level.

Protocol, the same for both tools: each camera calibrated alone from its own 15 images, then the
rig with the intrinsics held. circlecal: mono ``calibrate`` (bias-free) then ``calibrate_rig``
(joint, composition, essential). OpenCV: findCirclesGrid + calibrateCamera per camera, then
stereoCalibrate with CALIB_FIX_INTRINSIC.

Reported: rotation error (degrees) and translation error (mm) per method; over ``--seeds``
seeds, the z-scores of circlecal's reported standard deviations; and the 3-D error of target
points triangulated from detected centres, beside the expected dZ = Z^2 dd / (f B).

Usage: python bench/stereo.py [--seeds 5] [--jobs 2]
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

import cv2
import numpy as np

from _views import render_and_detect
from circlecal.calibration.mono import CalibrationOptions, calibrate
from circlecal.calibration.observations import bias_free_centers
from circlecal.calibration.stereo import calibrate_rig
from circlecal.camera import CameraModel
from circlecal.rotations import (
    axis_angle_matrix,
    rotation_angle_deg,
)
from circlecal.simulate.scenes import rig_views
from circlecal.targets import target_from_dict
from circlecal.triangulate import locate

LEFT = CameraModel(1280, 960, 1200, 1200, 640.5, 480.5, 0,
                   np.array([-0.25, 0.1, 0.001, -0.0005]))
RIGHT = CameraModel(1280, 960, 1195, 1197, 632.5, 476.5, 0,
                    np.array([-0.22, 0.08, -0.0005, 0.0003]))
R_TRUE = axis_angle_matrix(np.array([0.1, 1.0, 0.05]), np.radians(3.0))
T_TRUE = np.array([-120.0, 0.8, -1.5])
GRID = {"rows": 11, "cols": 4, "spacing": 20, "radius": 6, "layout": "asymmetric"}


def _job(args):
    seed, k, side, R, t = args
    view, cv, _ = render_and_detect(target_from_dict({"grid": GRID}),
                                    LEFT if side == "l" else RIGHT, R, t,
                                    100000 * seed + 2 * k + (side == "r"), f"{side}{k}")
    return seed, k, side, view, cv


def _opencv(seed_views, target):
    """OpenCV's protocol: mono calibrations, then stereoCalibrate with intrinsics fixed."""
    both = [k for k in seed_views if seed_views[k]["l"][1] is not None
            and seed_views[k]["r"][1] is not None]
    cams = {}
    for side in "lr":
        ks = [k for k in seed_views if seed_views[k][side][1] is not None]
        obj = [target.points3d[seed_views[k][side][1][0]].astype(np.float32) for k in ks]
        img = [seed_views[k][side][1][1].astype(np.float32) for k in ks]
        _, K, D, _, _ = cv2.calibrateCamera(obj, img, (1280, 960), None, None,
                                            flags=cv2.CALIB_FIX_K3)
        cams[side] = (K, D)
    obj, il, ir = [], [], []
    for k in both:
        (nl, fl), (nr, fr) = seed_views[k]["l"][1], seed_views[k]["r"][1]
        common = sorted(set(nl.tolist()) & set(nr.tolist()))
        obj.append(target.points3d[common].astype(np.float32))
        il.append(fl[[nl.tolist().index(c) for c in common]].astype(np.float32))
        ir.append(fr[[nr.tolist().index(c) for c in common]].astype(np.float32))
    t0 = time.perf_counter()
    out = cv2.stereoCalibrate(obj, il, ir, cams["l"][0], cams["l"][1], cams["r"][0],
                              cams["r"][1], (1280, 960), flags=cv2.CALIB_FIX_INTRINSIC)
    R, T = out[5], out[6].ravel()
    return R, T, time.perf_counter() - t0, len(both)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    target = target_from_dict({"grid": GRID})
    jobs, poses = [], {}
    for seed in range(args.seeds):
        poses[seed] = rig_views(target, LEFT, RIGHT, R_TRUE, T_TRUE, 15, (450, 900), (10, 40),
                                np.random.default_rng(seed))
        for k, (Rv, tv) in enumerate(poses[seed]):
            jobs.append((seed, k, "l", Rv, tv))
            jobs.append((seed, k, "r", R_TRUE @ Rv, R_TRUE @ tv + T_TRUE))
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.jobs) as pool:
        done = list(pool.map(_job, jobs, chunksize=2))
    print(f"rendered and detected {len(jobs)} images in {time.perf_counter() - t0:.0f} s")
    views: dict = {}
    for seed, k, side, view, cv in done:
        views.setdefault(seed, {}).setdefault(k, {})[side] = (view, cv)

    rows, z_rot, z_t, z_fixed = [], [], [], []
    tri_err, tri_expect = [], []
    opt = CalibrationOptions(model="brown5", fix=("k3",))
    for seed in range(args.seeds):
        sv = views[seed]
        ks = sorted(sv)
        left = calibrate([sv[k]["l"][0] for k in ks], 1280, 960, opt).camera
        right = calibrate([sv[k]["r"][0] for k in ks], 1280, 960, opt).camera
        pairs = [(sv[k]["l"][0], sv[k]["r"][0]) for k in ks]
        row = {}
        free = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2")
        for method in ("joint", "joint+intrinsics", "composition", "essential"):
            t1 = time.perf_counter()
            if method == "joint+intrinsics":
                res = calibrate_rig(left, right, pairs, method="joint", free_left=free,
                                    free_right=free)
                joint = res
            else:
                res = calibrate_rig(left, right, pairs, method=method)
            row[method] = (rotation_angle_deg(res.rig.R @ R_TRUE.T),
                           float(np.linalg.norm(res.rig.T - T_TRUE)),
                           time.perf_counter() - t1)
            if method == "joint":
                fixed = res
        R, T, sec, _ = _opencv(sv, target)
        row["opencv"] = (rotation_angle_deg(R @ R_TRUE.T), float(np.linalg.norm(T - T_TRUE)),
                         sec)
        rows.append(row)
        # z-scores: per translation axis, and the rotation angle against its RMS sigma, for the
        # joint adjustment with intrinsics refined (held intrinsics hide their own error)
        z_t.extend((joint.rig.T - T_TRUE) / joint.translation_std_mm)
        z_rot.append(row["joint+intrinsics"][0] / joint.rotation_std_deg)
        z_fixed.extend((fixed.rig.T - T_TRUE) / fixed.translation_std_mm)
        # triangulation of detected centres, bias-free under the calibrated rig's models and
        # the estimated poses; the expected depth error uses the measured centre noise
        sigma = joint.rms_px / np.sqrt(2)
        rig = joint.rig
        for j, k in enumerate(ks):
            vl, vr = sv[k]["l"][0], sv[k]["r"][0]
            rv, tv = joint.rvecs[j], joint.tvecs[j]
            cl = bias_free_centers(rig.left, rv[None], tv[None], [vl.edge_points],
                                   [vl.edge_weights])[0][0]
            cr = bias_free_centers(rig.right, *rig.right_poses(rv, tv), [vr.edge_points],
                                   [vr.edge_weights])[0][0]
            Rv, tv_true = poses[seed][k]
            X_true = vl.object_points @ Rv.T + tv_true
            loc = locate(rig, cl, cr, sigma_px=sigma)
            tri_err.append(np.linalg.norm(loc.points - X_true, axis=1))
            tri_expect.append(X_true[:, 2] ** 2 * np.sqrt(2) * sigma / (1200 * 120))

    print(f"\n{'method':<14} {'rotation err deg':>18} {'translation err mm':>20} "
          f"{'seconds':>8}   (median and max over {args.seeds} seeds)")
    for m in ("joint", "joint+intrinsics", "composition", "essential", "opencv"):
        r = np.array([row[m][0] for row in rows])
        t = np.array([row[m][1] for row in rows])
        s = np.array([row[m][2] for row in rows])
        name = "cv2.stereoCal" if m == "opencv" else m
        print(f"{name:<17} {np.median(r):9.5f} {r.max():8.5f} {np.median(t):10.5f} "
              f"{t.max():9.5f} {np.median(s):8.3f}")
    print(f"\njoint+intrinsics z-scores: translation RMS "
          f"{np.sqrt(np.mean(np.square(z_t))):.2f} ({len(z_t)} axis values); rotation angle / "
          f"its sigma, RMS {np.sqrt(np.mean(np.square(z_rot))):.2f} (about 1 for a 3-D angle); "
          f"joint with intrinsics held: translation z RMS "
          f"{np.sqrt(np.mean(np.square(z_fixed))):.2f} (its sigma omits the intrinsics' error)")
    e = np.concatenate(tri_err)
    x = np.concatenate(tri_expect)
    print(f"triangulated target points at 0.45-0.9 m: 3-D error RMS {np.sqrt(np.mean(e**2)):.4f}"
          f" mm, max {e.max():.4f} mm; expected depth sd Z^2 dd/(f B), dd = sqrt(2) x the "
          f"measured centre sigma: {np.sqrt(np.mean(x**2)):.4f} mm RMS")


if __name__ == "__main__":
    main()
