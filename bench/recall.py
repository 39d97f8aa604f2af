"""Recall on a stress set of rendered scenes, circlecal beside cv2.findCirclesGrid (issue 10).

Every scene is rendered with its exact truth (800x600, f = 900 px, a 7x6 symmetric or 4x11
asymmetric grid at 300-650 mm, tilt up to 55 degrees unless said), under one stress condition:

- ``plain``: blur 0.6-1.2 px, noise 1;
- ``dark room``: the board ends 0.3-1 spacing beyond the circles, in a dark surround;
- ``frame``: a printed black frame 2-5 mm inside the board's edge, 1-3 mm from the circles;
- ``bright rim``: a bright band at the board's edge (a backlit panel's glare), dark beyond;
- ``clutter``: dark rectangles, strokes and ellipses on the board and a second, smaller grid;
- ``jpeg``: JPEG quality 50-70;
- ``motion``: linear motion blur of 2-4 px at any angle, PSF 0.8 px;
- ``low contrast``: 20-30 grey levels between ink and paper, noise 1-2;
- ``noise``: noise 3-5 grey levels, a gradient of +-40 % and vignetting of 40 %;
- ``small``: far views with minor semi-axes of 2.5-4.5 px;
- ``partial``: the grid cut by the image border (findCirclesGrid cannot succeed by design);
- ``light on dark``: light circles on a dark board (findCirclesGrid with blobColor 255);
- ``glare``: a spot of reflected light (sigma 30-80 px, 60-200 grey levels) added to ink and
  paper alike somewhere over the grid, saturating the paper where it exceeds 255;
- ``steep``: views at 62-76 degrees of tilt from 200-450 mm, where the spacing and the
  ellipses' shapes change fast from the far side to the near one (often cut by the border);
- ``fisheye 150``, ``fisheye 170``, ``fisheye 190``: 1280x960 Kannala-Brandt lenses of that
  diagonal field (:func:`~circlecal.simulate.scenes.fisheye_camera`), the board towards the
  image's edge at 40-80 % of the border's field angle, as close as it fits, tilted up to 60
  degrees (:func:`~circlecal.simulate.scenes.edge_of_field_view`): its rows visibly curved,
  its ellipses turning and flattening fast from one circle to the next (to a minor semi-axis
  of 2.5 px, the detection's floor, at the least); blur 0.7-1.2 px;
- ``thermal``: a 640x512 camera with strong barrel distortion (k1 = -0.45), a heated plate
  with a 4x3 grid of large dots (90 mm pitch, radius 22 mm) in a dark surround, at 500-900
  mm: 25-45 grey levels of contrast, blur 1.5-3 px, noise 1.5-3, vignetting 35 % and a
  gradient; ``thermal unbent``: the same scenes through the same camera without distortion
  (the reference for the centres' accuracy).

The bent scenes (fisheye, thermal) are detected with their lens known (as ``detect --camera``
does), so the centre error measures detection, not the lens's bias.

Judged per image, against the truth:

- *full*: every fully visible circle found with its right id (circlecal), or findCirclesGrid
  returning the whole grid with every centre within 0.3 minor semi-axes of a true one;
- *wrong ids*: circlecal's reported circles more than 1 px from the true centre of their id;
- centre error RMS over circlecal's correctly identified circles, and over OpenCV's matched
  centres (both against the exact centre images).

Usage::

    python bench/recall.py [--per N] [--jobs J] [--csv FILE] [--conditions A,B]
"""

from __future__ import annotations

import argparse
import csv
import sys
import time

import cv2
import numpy as np

from circlecal.camera import CameraModel
from circlecal.detection.pipeline import detect_target
from circlecal.errors import InputError
from circlecal.parallel import parallel_map
from circlecal.simulate.poses import look_at_pose
from circlecal.simulate.render import RenderSettings, render
from circlecal.simulate.scenes import (
    edge_of_field_view,
    exact_edge_points,
    fisheye_camera,
    outline_minor,
    thermal_scene,
)
from circlecal.simulate.surroundings import (
    Surroundings,
    framed_board,
    random_clutter,
    second_target,
    target_extent,
)
from circlecal.targets import target_from_dict

CONDITIONS = ("plain", "dark room", "frame", "bright rim", "clutter", "jpeg", "motion",
              "low contrast", "noise", "small", "partial", "light on dark", "glare", "steep",
              "fisheye 150", "fisheye 170", "fisheye 190", "thermal", "thermal unbent")
GRIDS = {
    "7x6": {"rows": 6, "cols": 7, "spacing": 25, "radius": 8, "layout": "symmetric"},
    "4x11": {"rows": 11, "cols": 4, "spacing": 20, "radius": 6, "layout": "asymmetric"},
}
CAMERA = CameraModel(800, 600, 900, 900, 399.5, 299.5, 0, np.zeros(4))
#: The smallest minor semi-axis (px) of a fisheye scene's circles.
MIN_MINOR_PX = 2.5


def _bent_scene(condition: str, seed: int, rng):
    """The fisheye and thermal scenes: (name, target, camera, R, t, settings, surroundings)."""
    if condition.startswith("fisheye"):
        name = "7x6" if seed % 2 == 0 else "4x11"
        target = target_from_dict({"grid": GRIDS[name]})
        camera = fisheye_camera(float(condition.split()[1]))
        # every circle at least the detection's smallest size
        R, t = edge_of_field_view(target, camera, rng, min_minor_px=MIN_MINOR_PX)
        kw = {"psf_sigma": float(rng.uniform(0.7, 1.2)), "read_noise": 1.0, "supersample": 4,
              "seed": seed}
        return name, target, camera, R, t, RenderSettings(**kw), None
    if condition == "thermal unbent":  # the same scene through the lens without distortion
        rng = np.random.default_rng([CONDITIONS.index("thermal"), seed])
    target, camera, R, t, settings, sur = thermal_scene(rng, condition == "thermal unbent")
    return "4x3", target, camera, R, t, settings, sur


def scene(condition: str, seed: int):
    """The grid's name, target, camera, pose, settings and surroundings of one stress
    scene."""
    rng = np.random.default_rng([CONDITIONS.index(condition), seed])
    if condition.startswith(("fisheye", "thermal")):
        return _bent_scene(condition, seed, rng)
    name = "7x6" if seed % 2 == 0 else "4x11"
    spec = GRIDS[name]
    target = target_from_dict({"grid": spec, "dark_on_light": condition != "light on dark"})
    x0, y0, x1, y1 = target_extent(target)
    s = spec["spacing"]
    distance = float(rng.uniform(300, 650))
    tilt = float(rng.uniform(0, 55))
    if condition == "small":  # minor semi-axes of 2.5-4.5 px
        tilt = float(rng.uniform(0, 50))
        minor = float(rng.uniform(2.5, 4.5))
        distance = CAMERA.fx * spec["radius"] * np.cos(np.radians(tilt)) / minor
    if condition == "steep":
        tilt, distance = float(rng.uniform(62, 76)), float(rng.uniform(200, 450))
    look = target.centers.mean(axis=0)
    if condition == "partial":  # aim at a corner region: part of the grid leaves the image
        look = look + rng.choice([-1, 1], 2) * np.array([x1 - x0, y1 - y0]) * 0.45
        distance = float(rng.uniform(300, 420))
    R, t = look_at_pose(distance, tilt, float(rng.uniform(0, 360)), float(rng.uniform(0, 360)),
                        look_at=tuple(look))
    kw = {"psf_sigma": float(rng.uniform(0.6, 1.2)), "read_noise": 1.0, "supersample": 8,
          "seed": seed}
    sur = None
    if condition == "dark room":
        sur = framed_board(target, float(rng.uniform(0.3, 1.0)) * s, surround=rng.uniform(5, 40))
    elif condition == "frame":
        fw = float(rng.uniform(2, 5))
        sur = framed_board(target, fw + float(rng.uniform(1, 3)), frame_mm=fw,
                           surround=rng.uniform(5, 60))
    elif condition == "bright rim":
        sur = framed_board(target, float(rng.uniform(0.2, 0.6)) * s,
                           rim_mm=float(rng.uniform(2, 6)), rim_level=255.0)
    elif condition == "clutter":
        region = (x0 - 2 * s, y0 - 2 * s, x1 + 2 * s, y1 + 2 * s)
        clutter = random_clutter(target, rng, 30, region)
        small = target_from_dict({"grid": {"rows": 3, "cols": 4, "spacing": s / 2,
                                           "radius": spec["radius"] / 2,
                                           "layout": "symmetric"}})
        clutter += second_target(small, (x1 + 0.6 * s, y0))
        clutter = tuple(c for c in clutter if np.all(c.distance_bound(target.centers)
                                                     - target.radii > 0.5 * s))
        sur = Surroundings((x0 - 3 * s, y0 - 3 * s, x1 + 3 * s, y1 + 3 * s), clutter=clutter)
    elif condition == "jpeg":
        kw["jpeg_quality"] = int(rng.integers(50, 71))
    elif condition == "motion":
        kw.update(psf_sigma=0.8, motion_blur=(float(rng.uniform(2, 4)),
                                              float(rng.uniform(0, 180))))
    elif condition == "low contrast":
        paper = float(rng.uniform(80, 200))
        kw.update(paper=paper, ink=paper - float(rng.uniform(20, 30)),
                  read_noise=float(rng.uniform(1, 2)))
    elif condition == "noise":
        kw.update(read_noise=float(rng.uniform(3, 5)), gradient=(0.4, -0.4), vignetting=0.4)
    elif condition == "glare":
        kw["glare"] = (float(rng.uniform(0.3, 0.7) * CAMERA.width),
                       float(rng.uniform(0.3, 0.7) * CAMERA.height),
                       float(rng.uniform(30, 80)), float(rng.uniform(60, 200)))
    return name, target, CAMERA, R, t, RenderSettings(**kw), sur


def _cv_grid(img, target):
    rows, cols = target.grid_shape
    flags = cv2.CALIB_CB_SYMMETRIC_GRID if target.layout == "symmetric" else \
        cv2.CALIB_CB_ASYMMETRIC_GRID
    p = cv2.SimpleBlobDetector_Params()
    p.minArea, p.maxArea = 10.0, 1e6
    if not target.dark_on_light:
        p.blobColor = 255
    ok, found = cv2.findCirclesGrid(img, (cols, rows), flags=flags,
                                    blobDetector=cv2.SimpleBlobDetector_create(p))
    return found.reshape(-1, 2) if ok else None


def _inside(ellipse: dict, margin: float, camera: CameraModel = CAMERA) -> bool:
    (x, y), (a, b), ang = ellipse["center_px"], ellipse["axes_px"], np.radians(
        ellipse["angle_deg"])
    hx = np.hypot(a * np.cos(ang), b * np.sin(ang))
    hy = np.hypot(a * np.sin(ang), b * np.cos(ang))
    return bool(x - hx >= margin - 0.5 and y - hy >= margin - 0.5 and
                x + hx <= camera.width - 0.5 - margin and y + hy <= camera.height - 0.5 - margin)


def _outline_inside(points: np.ndarray, margin: float, camera: CameraModel) -> bool:
    """Whether a circle's outline through the lens lies ``margin`` px inside the image."""
    return bool(np.all(points >= margin - 0.5) and
                np.all(points[:, 0] <= camera.width - 0.5 - margin) and
                np.all(points[:, 1] <= camera.height - 0.5 - margin))


def symmetries(target) -> list[np.ndarray]:
    """Permutations of the target's circles by the rotations that map it onto itself (the
    identity, and 180 (or 90) degrees about its centre where the layout allows): a view of a
    whole symmetric grid cannot tell them apart, so an identification is right up to one."""
    c = target.centers.mean(axis=0)
    out = []
    for ang in (0.0, 90.0, 180.0, 270.0):
        a = np.radians(ang)
        Rm = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        moved = (target.centers - c) @ Rm.T + c
        d = np.linalg.norm(moved[:, None] - target.centers[None], axis=2)
        j = d.argmin(axis=1)
        if np.all(d[np.arange(len(j)), j] < 1e-6) and len(set(j.tolist())) == len(j):
            out.append(j)
    return out


def run(task) -> dict:
    condition, seed = task
    name, target, camera, R, t, settings, sur = scene(condition, seed)
    r = render(target, camera, R, t, settings, surroundings=sur)
    # fully visible: the outline, and the blur around it, inside the image
    margin = 2 * settings.psf_sigma + 1.0
    if camera.has_distortion:  # the outline through the lens (no ellipse)
        outline = dict(zip(target.ids, exact_edge_points(target, camera, R, t, 72)))
        full = [c for c in r.truth if c["visibility"] == "full" and
                _outline_inside(outline[c["id"]], margin, camera)]
    else:
        full = [c for c in r.truth if c["visibility"] == "full" and
                _inside(c["ellipse_ideal"], margin, camera)]
    truth = {c["id"]: np.array(c["center_px"]) for c in full}
    minor = np.array([c["ellipse_ideal"]["axes_px"][1] if not camera.has_distortion else
                      outline_minor(outline[c["id"]]) for c in full])
    true_px = np.array(list(truth.values()))
    out = {"condition": condition, "grid": name, "visible": len(full),
           "minor_px": float(minor.min()) if len(minor) else np.nan}
    t0 = time.perf_counter()
    try:
        det = detect_target(r.image, target,
                            camera=camera if condition.startswith(("fisheye", "thermal"))
                            else None)
        ids, centers = det.ids, det.centers.centers
    except InputError:
        ids, centers = [], np.zeros((0, 2))
    out["seconds"] = time.perf_counter() - t0
    all_truth = np.array([c["center_px"] for c in r.truth])
    # the identification is right up to a symmetry of the whole target (when all is seen)
    best = None
    for perm in symmetries(target):
        e = np.array([np.linalg.norm(centers[k] - all_truth[perm[target.index_of(i)]])
                      for k, i in enumerate(ids)])
        if best is None or np.sum(e > 1.0) < np.sum(best[0] > 1.0):
            best = (e, perm)
    err, perm = best
    ids = [target.ids[perm[target.index_of(i)]] for i in ids]
    out["wrong"] = int(np.sum(err > 1.0))
    right = {i for i, e in zip(ids, err) if e <= 1.0}
    out["full"] = bool(truth) and set(truth) <= right
    out["found"] = len(right & set(truth))
    out["err"] = err[err <= 1.0].tolist()
    found = _cv_grid(r.image, target)
    out["cv_full"], out["cv_err"] = False, []
    if found is not None and len(true_px) == len(target):
        d = np.linalg.norm(found[:, None] - true_px[None], axis=2)
        j = d.argmin(axis=1)
        near = d[np.arange(len(found)), j] <= 0.3 * minor[j]
        out["cv_full"] = bool(near.all() and len(set(j.tolist())) == len(target))
        out["cv_err"] = d[np.arange(len(found)), j][near].tolist()
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per", type=int, default=17, help="scenes per condition (default 17)")
    ap.add_argument("--jobs", type=int, default=None, help="worker processes (all cores)")
    ap.add_argument("--csv", help="also write one row per scene")
    ap.add_argument("--conditions", help="comma-separated conditions (default: all)")
    args = ap.parse_args(argv)
    chosen = CONDITIONS if not args.conditions else tuple(
        c.strip() for c in args.conditions.split(","))
    unknown = [c for c in chosen if c not in CONDITIONS]
    if unknown:
        ap.error(f"unknown condition(s): {', '.join(unknown)}")
    tasks = [(c, s) for c in chosen for s in range(args.per)]
    t0 = time.perf_counter()
    rows = parallel_map(run, tasks, args.jobs)
    print(f"{len(rows)} scenes in {time.perf_counter() - t0:.0f} s (800x600 unless said; "
          f"{sum(r['visible'] for r in rows)} fully visible circles)")
    print(f"{'condition':<14} {'scenes':>6} {'circlecal full':>14} {'cv2 grid full':>13} "
          f"{'cv-only':>7} {'wrong ids':>9} {'found':>7} {'RMS px':>8} {'cv2 RMS px':>10}")
    total = {"n": 0, "full": 0, "cv": 0, "cv_only": 0, "wrong": 0, "err": [], "cv_err": []}
    for c in chosen:
        rs = [r for r in rows if r["condition"] == c]
        full = sum(r["full"] for r in rs)
        cvf = sum(r["cv_full"] for r in rs)
        cv_only = sum(r["cv_full"] and not r["full"] for r in rs)
        wrong = sum(r["wrong"] for r in rs)
        found = sum(r["found"] for r in rs) / max(sum(r["visible"] for r in rs), 1)
        err = np.concatenate([r["err"] for r in rs] + [[]])
        cve = np.concatenate([r["cv_err"] for r in rs] + [[]])
        rms = np.sqrt(np.mean(err**2)) if len(err) else np.nan
        cvr = np.sqrt(np.mean(cve**2)) if len(cve) else np.nan
        print(f"{c:<14} {len(rs):6d} {full:9d} ({100 * full / len(rs):3.0f}%) "
              f"{cvf:7d} ({100 * cvf / len(rs):3.0f}%) {cv_only:7d} {wrong:9d} "
              f"{100 * found:6.1f}% {rms:8.4f} {cvr:10.4f}")
        for k, v in (("n", len(rs)), ("full", full), ("cv", cvf), ("cv_only", cv_only),
                     ("wrong", wrong)):
            total[k] += v
        total["err"].append(err)
        total["cv_err"].append(cve)
    err, cve = np.concatenate(total["err"]), np.concatenate(total["cv_err"])
    n = total["n"]
    print(f"{'all':<14} {n:6d} {total['full']:9d} ({100 * total['full'] / n:3.0f}%) "
          f"{total['cv']:7d} ({100 * total['cv'] / n:3.0f}%) {total['cv_only']:7d} "
          f"{total['wrong']:9d} {'':>7} {np.sqrt(np.mean(err**2)):8.4f} "
          f"{np.sqrt(np.mean(cve**2)):10.4f}")
    print(f"circlecal detection median {1000 * np.median([r['seconds'] for r in rows]):.0f} "
          "ms per image")
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["condition", "grid", "visible", "minor_px", "full", "found", "wrong",
                        "cv_full", "seconds"])
            for r in rows:
                w.writerow([r["condition"], r["grid"], r["visible"], r["minor_px"], r["full"],
                            r["found"], r["wrong"], r["cv_full"], r["seconds"]])
    return 0


if __name__ == "__main__":
    sys.exit(main())
