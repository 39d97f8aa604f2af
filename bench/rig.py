"""Rigs of N cameras against the renderer's truth, with cv2.calibrateMultiview (OpenCV 5) on
the same images in the same run (issue 14).

Scenes (:func:`circlecal.simulate.rigs.rig_scene`), each with 20 board placements for the
calibration and 3 more held out for triangulation, a 4x11 asymmetric grid (20 mm spacing,
radius 6 mm; ``--spacing`` for a larger board), Brown-Conrady lenses (k1, k2, p1, p2), blur
0.7 px, noise 1 grey level (supersample 8):

- ``line``: 3 cameras 100 mm apart, toed in to a point 650 mm ahead;
- ``ring``: 4 cameras 90 degrees apart on a circle of 650 mm around the board; each
  placement faces two neighbours, so opposite cameras share no view;
- ``mixed``: 6 cameras on an arc of 100 degrees, alternately 1280x960 (f 1200) and 640x480
  (f 600).

Protocol, the same lens family for both tools (k1, k2, p1, p2; k3 held):

- circlecal: ``calibrate_rig`` on the images (each camera calibrated alone first, then one
  joint bias-free adjustment), ``model="brown5", fix=("k3",)``, the board model ``auto``.
- OpenCV: ``findCirclesGrid`` (its centres labelled by the nearest true centre, so its
  labelling is perfect), ``calibrateCamera`` per camera, then ``calibrateMultiview`` with
  those intrinsics as its guess (as OpenCV's own sample does). OpenCV is given the pattern
  in metres: in millimetres its normalisation trips a collinearity check.

Reported per scene, medians over ``--seeds``: the worst camera's rotation error (degrees)
and position error (optical centre, mm) against the truth; the z-scores of circlecal's
reported covariance (RMS over cameras and seeds of sqrt(e^T C^-1 e / 3), for the rotation
error as a small rotation and for the optical centre); triangulation of the held-out
placements' circle centres (bias-free, with the calibrated cameras) from every camera that
sees them against the first two, 3-D RMS and the z-scores of the reported point covariance;
and times: circlecal's calibration (detection excluded) beside calibrateCamera +
calibrateMultiview's, and circlecal's detection beside findCirclesGrid's, both in this run.

Usage: python bench/rig.py [--seeds 10] [--jobs 2] [--scenes line,ring,mixed]
"""

from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import ProcessPoolExecutor

import cv2
import numpy as np

from circlecal.api import calibrate_rig, detect_views
from circlecal.calibration.observations import bias_free_centers
from circlecal.calibration.pose import solve_pose
from circlecal.camera import project
from circlecal.rotations import rotation_angle_deg, rotation_vector
from circlecal.simulate.render import RenderSettings, render
from circlecal.simulate.rigs import rig_scene
from circlecal.targets import target_from_dict
from circlecal.triangulate import MultiRig

GRID = target_from_dict({"grid": {"rows": 11, "cols": 4, "spacing": 20, "radius": 6,
                                  "layout": "asymmetric"}})
MOMENTS, HELD_OUT = 20, 3


def _render(job):
    c, m, cam, R, t, seed, target = job
    img = render(target, cam, R, t, RenderSettings(psf_sigma=0.7, read_noise=1.0, seed=seed,
                                                 supersample=8)).image
    return c, m, img


def _opencv(scene, images, truth):
    """findCirclesGrid + calibrateCamera + calibrateMultiview; returns (R, T) per camera,
    seconds of calibration, seconds of detection."""
    N, M = len(scene.names), MOMENTS
    t0 = time.perf_counter()
    found = {}
    for (c, m), img in images.items():
        if m >= M:
            continue
        ok, pts = cv2.findCirclesGrid(img, (4, 11), flags=cv2.CALIB_CB_ASYMMETRIC_GRID)
        if ok:
            pts = pts.reshape(-1, 2)
            order = np.argmin(np.linalg.norm(truth[c, m][:, None] - pts[None], axis=2),
                              axis=1)
            found[c, m] = pts[order].astype(np.float32)
    t_detect = time.perf_counter() - t0
    mask = np.array([[(c, m) in found for m in range(M)] for c in range(N)], np.uint8)
    obj = (GRID.points3d / 1000.0).astype(np.float32)
    img_pts = [[found.get((c, m), np.full((len(obj), 2), -1.0, np.float32))
                for m in range(M)] for c in range(N)]
    sizes = [(cam.width, cam.height) for cam in scene.cameras]
    t0 = time.perf_counter()
    Ks, Ds = [], []
    for c in range(N):
        ip = [found[c, m] for m in range(M) if mask[c, m]]
        _, K, D, _, _ = cv2.calibrateCamera([obj] * len(ip), ip, sizes[c], None, None,
                                            flags=cv2.CALIB_FIX_K3)
        Ks.append(K)
        Ds.append(D)
    out = cv2.calibrateMultiview(objPoints=[obj] * M, imagePoints=img_pts, imageSize=sizes,
                                 detectionMask=mask, models=np.zeros(N, np.uint8), Ks=Ks,
                                 distortions=Ds, Rs=None, Ts=None,
                                 flagsForIntrinsics=np.full(N, cv2.CALIB_FIX_K3, int),
                                 flags=cv2.CALIB_USE_INTRINSIC_GUESS)
    t_cal = time.perf_counter() - t0
    Rs = [np.asarray(r) if np.asarray(r).shape == (3, 3) else cv2.Rodrigues(np.asarray(r))[0]
          for r in out[3]]
    Ts = [np.asarray(t, float).ravel() * 1000.0 for t in out[4]]
    return np.array(Rs), np.array(Ts), t_cal, t_detect, int(mask.sum())


def _errors(R, T, scene):
    """(N,) rotation errors (deg) and optical-centre errors (mm) against the truth."""
    rot = np.array([rotation_angle_deg(R[c] @ scene.R[c].T) for c in range(len(R))])
    C = -np.einsum("nji,nj->ni", R, T)
    C0 = -np.einsum("nji,nj->ni", scene.R, scene.T)
    return rot, np.linalg.norm(C - C0, axis=1)


def _triangulation(res, scene, views):
    """Held-out placements: 3-D errors of circle centres from all views and from two, and
    the z-scores of the all-view covariance."""
    rig: MultiRig = res.rig
    all_err, two_err, z = [], [], []
    for m in range(MOMENTS, MOMENTS + HELD_OUT):
        cams = [c for c in range(len(rig.names)) if views[c][m] is not None]
        ids = set.intersection(*(set(views[c][m].ids) for c in cams)) if cams else set()
        if len(cams) < 2 or len(ids) < 4:
            continue
        ids = sorted(ids, key=GRID.index_of)
        px = np.full((len(rig.names), len(ids), 2), np.nan)
        for c in cams:
            v = views[c][m]
            k = [v.ids.index(i) for i in ids]
            # bias-free centres under the calibrated camera, from its own pose of the board
            est = solve_pose(rig.cameras[c], v.object_points[k], _centres(v, k))
            for _ in range(2):
                got, _ = bias_free_centers(rig.cameras[c], rotation_vector(est.R)[None],
                                           est.t[None], [[v.edge_points[j] for j in k]],
                                           [[v.edge_weights[j] for j in k]])
                est = solve_pose(rig.cameras[c], v.object_points[k], got[0])
            px[c, :] = got[0]
        Rm, tm = scene.poses[m]
        X = GRID.points3d[[GRID.index_of(i) for i in ids]] @ Rm.T + tm
        loc = rig.triangulate(px, res.sigma_px)
        d = loc.points - X
        all_err.append(np.linalg.norm(d, axis=1))
        z += [float(e @ np.linalg.solve(S, e) / 3) for e, S in zip(d, loc.covariance)]
        two = np.full_like(px, np.nan)
        two[cams[:2]] = px[cams[:2]]
        two_err.append(np.linalg.norm(rig.triangulate(two, res.sigma_px).points - X, axis=1))
    if not all_err:
        return np.nan, np.nan, np.nan, 0
    n_views = len(cams)
    return (float(np.sqrt(np.mean(np.concatenate(all_err) ** 2))),
            float(np.sqrt(np.mean(np.concatenate(two_err) ** 2))),
            float(np.sqrt(np.mean(z))), n_views)


def _centres(view, k):
    from circlecal.calibration.mono import _start_centers

    return _start_centers(view, "exact")[k]


def run_scene(kind, seed, jobs):
    scene = rig_scene(kind, GRID, MOMENTS + HELD_OUT, np.random.default_rng(100 + seed))
    N = len(scene.names)
    work = [(c, m, scene.cameras[c], *scene.camera_pose(c, m), 1000 * seed + 50 * c + m, GRID)
            for c in range(N) for m in range(MOMENTS + HELD_OUT) if scene.seen[c, m]]
    with ProcessPoolExecutor(jobs) as pool:
        images = {(c, m): img for c, m, img in pool.map(_render, work, chunksize=2)}
    truth = {}
    for c in range(N):
        for m in range(MOMENTS + HELD_OUT):
            if scene.seen[c, m]:
                R, t = scene.camera_pose(c, m)
                truth[c, m] = project(scene.cameras[c], GRID.points3d, rotation_vector(R), t)
    lists = [[images.get((c, m)) for m in range(MOMENTS + HELD_OUT)] for c in range(N)]
    t0 = time.perf_counter()
    found = detect_views([[i for i in row if i is not None] for row in lists], GRID, jobs)
    t_detect = time.perf_counter() - t0
    views = []
    for row, cam in zip(lists, found):
        it = iter(cam.views)
        views.append([None if i is None else next(it) for i in row])
    t0 = time.perf_counter()
    res = calibrate_rig([row[:MOMENTS] for row in views], GRID, names=scene.names,
                        model="brown5", fix=("k3",), jobs=jobs)
    t_cal = time.perf_counter() - t0
    rot, pos = _errors(res.R, res.T, scene)
    z_rot, z_pos = [], []
    true_C = -np.einsum("nji,nj->ni", scene.R, scene.T)
    for c in range(1, N):
        # the rotation error as a small rotation, against its covariance; the optical
        # centre's error against the position covariance (Mahalanobis, per degree of freedom)
        w = rotation_vector(scene.R[c] @ res.R[c].T)
        z_rot.append(float(w @ np.linalg.solve(res.rotation_covariance[c], w)) / 3)
        d = res.positions_mm[c] - true_C[c]
        z_pos.append(float(d @ np.linalg.solve(res.position_covariance[c], d)) / 3)
    tri = _triangulation(res, scene, views)
    Rcv, Tcv, t_cv, t_cv_detect, n_cv = _opencv(scene, images, truth)
    rot_cv, pos_cv = _errors(Rcv, Tcv, scene)
    n_seen = int(scene.seen[:, :MOMENTS].sum())
    n_ours = sum(v is not None for row in views for v in row[:MOMENTS])
    return dict(kind=kind, seed=seed, rot=rot.max(), pos=pos.max(), rot_cv=rot_cv.max(),
                pos_cv=pos_cv.max(), z_rot=np.array(z_rot), z_pos=np.array(z_pos),
                tri_all=tri[0], tri_two=tri[1],
                tri_z=tri[2], tri_views=tri[3], t_cal=t_cal, t_cv=t_cv,
                t_detect=t_detect / max(n_ours, 1), t_cv_detect=t_cv_detect / max(n_seen, 1),
                found=n_ours, found_cv=n_cv, seen=n_seen)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--jobs", type=int, default=os.cpu_count())
    ap.add_argument("--scenes", default="line,ring,mixed")
    ap.add_argument("--spacing", type=float, default=20.0,
                    help="the grid's spacing, mm (radius 0.3 of it; default 20)")
    args = ap.parse_args()
    global GRID
    GRID = target_from_dict({"grid": {"rows": 11, "cols": 4, "spacing": args.spacing,
                                      "radius": 0.3 * args.spacing, "layout": "asymmetric"}})
    rows = {}
    for kind in args.scenes.split(","):
        for seed in range(args.seeds):
            t0 = time.perf_counter()
            r = run_scene(kind, seed, args.jobs)
            rows.setdefault(kind, []).append(r)
            print(f"{kind} seed {seed}: rot {r['rot']:.5f} / {r['rot_cv']:.5f} deg, pos "
                  f"{r['pos']:.4f} / {r['pos_cv']:.4f} mm, calib {r['t_cal']:.1f} s "
                  f"({time.perf_counter() - t0:.0f} s with rendering)", flush=True)
    print()
    print("| scene | cameras seen (circlecal / findCirclesGrid / truth) | worst rotation err "
          "deg: circlecal / OpenCV (ratio) | worst position err mm: circlecal / OpenCV "
          "(ratio) | z RMS rotation / position | 3-D RMS mm: all views / two (views) | "
          "point z RMS | calibration s: circlecal / OpenCV | detection ms per image: "
          "circlecal / findCirclesGrid |")
    print("|---|---|---|---|---|---|---|---|---|")
    for kind, rs in rows.items():
        med = {k: float(np.median([r[k] for r in rs])) for k in
               ("rot", "rot_cv", "pos", "pos_cv", "tri_all", "tri_two", "tri_z", "t_cal",
                "t_cv", "t_detect", "t_cv_detect", "tri_views")}
        z_rot = np.sqrt(np.mean(np.concatenate([r["z_rot"] for r in rs])))
        z_pos = np.sqrt(np.mean(np.concatenate([r["z_pos"] for r in rs])))
        found = (sum(r["found"] for r in rs), sum(r["found_cv"] for r in rs),
                 sum(r["seen"] for r in rs))
        print(f"| {kind} | {found[0]} / {found[1]} / {found[2]} | {med['rot']:.5f} / "
              f"{med['rot_cv']:.5f} ({med['rot_cv'] / med['rot']:.0f}x) | {med['pos']:.4f} / "
              f"{med['pos_cv']:.4f} ({med['pos_cv'] / med['pos']:.0f}x) | "
              f"{z_rot:.2f} / {z_pos:.2f} | {med['tri_all']:.4f} / {med['tri_two']:.4f} "
              f"({med['tri_views']:.0f} / 2) | {med['tri_z']:.2f} | {med['t_cal']:.1f} / "
              f"{med['t_cv']:.2f} | {1000 * med['t_detect']:.0f} / "
              f"{1000 * med['t_cv_detect']:.0f} |")
    print(f"\nmedians over {args.seeds} seeds; --jobs {args.jobs}; grid spacing "
          f"{args.spacing:g} mm")


if __name__ == "__main__":
    main()
