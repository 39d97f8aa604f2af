"""Centre accuracy against the renderer's ground truth, with OpenCV in the same run (issue 3).

Every scene is rendered with its exact truth (the image of each circle's centre, distorted when
the lens is). circlecal detects once and re-estimates the centres by every method; OpenCV runs
on the same 8-bit image:

- ``cv2-blob``: SimpleBlobDetector keypoints (what findCirclesGrid uses), matched to the truth
  by nearest neighbour. maxArea is widened to 1e6 px so that near views are not lost to a
  default; minArea 10 px.
- ``cv2-grid``: cv2.findCirclesGrid (symmetric and asymmetric grids only; all or nothing).
- ``cv2-fitEllipse``: the centre of cv2.fitEllipse on the outer contours of a local-mean
  threshold (the usual OpenCV recipe for sub-pixel circle centres).

Groups (issue 3): the cumcm2008 sweep (f = 1577 px, 1024x768, 300-1500 mm, tilt 0-70 degrees,
blur 0.7 px, noise 1 grey level, contrast 190); 7x6 symmetric and 4x11 asymmetric grids at
0.3-1 m, tilt up to 60 degrees, blur 0.5-1 px, noise 0-3 (1280x960, f = 1200 px); the same
grids with lens distortion, k1 from -0.3 to +0.1, the camera known to circlecal; and with an
illumination gradient and vignetting.

Errors are in px over all fully visible circles of a group; the detection rate is the fraction
of those found (OpenCV: matched within 0.3 minor semi-axes). Usage::

    python bench/centers.py [--quick] [--csv FILE] [--jobs N]
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from circlecal.camera import CameraModel
from circlecal.centers import METHODS
from circlecal.cumcm import cumcm_camera
from circlecal.detection.pipeline import detect_target, reestimate
from circlecal.errors import InputError
from circlecal.simulate.render import RenderSettings, render
from circlecal.simulate.scenes import random_view
from circlecal.targets import load_target, target_from_dict

GRIDS = {
    "7x6 symmetric": {"rows": 6, "cols": 7, "spacing": 25, "radius": 8, "layout": "symmetric"},
    "4x11 asymmetric": {"rows": 11, "cols": 4, "spacing": 20, "radius": 6,
                        "layout": "asymmetric"},
}
OPENCV = ("cv2-blob", "cv2-grid", "cv2-fitEllipse")


@dataclass(frozen=True)
class Scene:
    group: str
    target: dict | str
    camera: dict
    distance: float
    tilt: float
    blur: float
    noise: float
    gradient: tuple[float, float]
    vignetting: float
    camera_known: bool
    seed: int


def _grid_camera(k1: float = 0.0) -> CameraModel:
    dist = np.array([k1, 0.0, 0.0005, -0.0003]) if k1 else np.zeros(4)
    return CameraModel(1280, 960, 1200, 1200, 640.5, 480.5, 0, dist)


def scenes(quick: bool) -> list[Scene]:
    rng = np.random.default_rng(2008)
    out = []
    dists = (300, 500, 1000, 1500) if quick else (300, 400, 500, 700, 1000, 1500)
    tilts = (0, 40, 70) if quick else (0, 20, 40, 55, 70)
    cam = cumcm_camera().to_dict()
    for d in dists:
        for tilt in tilts:
            out.append(Scene("cumcm2008 sweep", "cumcm2008", cam, d, tilt, 0.7, 1.0, (0, 0), 0,
                             False, int(rng.integers(1 << 30))))
    n = 4 if quick else 12
    for name, spec in GRIDS.items():
        for _ in range(n):
            out.append(Scene(f"{name}", spec, _grid_camera().to_dict(),
                             rng.uniform(300, 1000), rng.uniform(0, 60),
                             float(rng.choice([0.5, 0.75, 1.0])), float(rng.choice([0, 1, 2, 3])),
                             (0, 0), 0, False, int(rng.integers(1 << 30))))
    for name, spec in GRIDS.items():
        for k1 in np.linspace(-0.3, 0.1, 3 if quick else 6):
            out.append(Scene(f"{name}, distortion", spec, _grid_camera(k1).to_dict(),
                             rng.uniform(300, 1000), rng.uniform(0, 60), 0.7, 1.0, (0, 0), 0,
                             True, int(rng.integers(1 << 30))))
    for name, spec in GRIDS.items():
        for _ in range(2 if quick else 4):
            g = tuple(rng.uniform(-0.4, 0.4, 2))
            out.append(Scene(f"{name}, gradient", spec, _grid_camera().to_dict(),
                             rng.uniform(300, 1000), rng.uniform(0, 60), 0.7, 1.0, g, 0.3,
                             False, int(rng.integers(1 << 30))))
    return out


def _blob_detector():
    p = cv2.SimpleBlobDetector_Params()
    p.minArea, p.maxArea = 10.0, 1e6
    return cv2.SimpleBlobDetector_create(p)


def _match(estimates: np.ndarray, truth: np.ndarray, tol: np.ndarray) -> np.ndarray:
    """Error per truth circle of its nearest estimate; NaN when none is within tol."""
    err = np.full(len(truth), np.nan)
    if len(estimates) == 0:
        return err
    d = np.linalg.norm(truth[:, None, :] - estimates[None, :, :], axis=2)
    j = np.argmin(d, axis=1)
    best = d[np.arange(len(truth)), j]
    ok = best <= tol
    err[ok] = best[ok]
    return err


def _fit_ellipse_centers(img: np.ndarray) -> np.ndarray:
    block = max(15, (min(img.shape) // 8) | 1)
    mask = cv2.adaptiveThreshold(img, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY_INV,
                                 block, 10)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    out = []
    for c in contours:
        if len(c) >= 8 and cv2.contourArea(c) > 20:
            (x, y), _, _ = cv2.fitEllipse(c)
            out.append((x, y))
    return np.array(out).reshape(-1, 2)


def run_scene(sc: Scene) -> dict:
    target = load_target(sc.target) if isinstance(sc.target, str) else \
        target_from_dict({"grid": sc.target})
    camera = CameraModel.from_dict(sc.camera)
    rng = np.random.default_rng(sc.seed)
    R, t = random_view(target, camera, sc.distance, sc.tilt, rng)
    settings = RenderSettings(psf_sigma=sc.blur, read_noise=sc.noise, gradient=sc.gradient,
                              vignetting=sc.vignetting, seed=sc.seed)
    r = render(target, camera, R, t, settings)
    truth = {c["id"]: c for c in r.truth if c["visibility"] == "full"}
    ids = list(truth)
    true_px = np.array([truth[i]["center_px"] for i in ids])
    minor = np.array([truth[i]["ellipse_ideal"]["axes_px"][1] for i in ids])
    errors: dict[str, np.ndarray] = {}
    known = camera if sc.camera_known else None
    t0 = time.perf_counter()
    try:
        det = detect_target(r.image, target, "exact", known)
    except InputError:
        det = None
    seconds = time.perf_counter() - t0
    for m in METHODS:
        e = np.full(len(ids), np.nan)
        if det is not None:
            est = det.centers if m == "exact" else reestimate(det, target, m, known)
            for k, cid in enumerate(est.ids):
                if cid in truth:
                    e[ids.index(cid)] = np.linalg.norm(est.centers[k] - truth[cid]["center_px"])
        errors[m] = e
    img = r.image
    kps = _blob_detector().detect(img)
    errors["cv2-blob"] = _match(np.array([k.pt for k in kps]).reshape(-1, 2), true_px,
                                0.3 * minor)
    errors["cv2-fitEllipse"] = _match(_fit_ellipse_centers(img), true_px, 0.3 * minor)
    e = np.full(len(ids), np.nan)
    if target.layout in ("symmetric", "asymmetric"):
        rows, cols = target.grid_shape
        flags = cv2.CALIB_CB_SYMMETRIC_GRID if target.layout == "symmetric" else \
            cv2.CALIB_CB_ASYMMETRIC_GRID
        ok, found = cv2.findCirclesGrid(img, (cols, rows), flags=flags,
                                        blobDetector=_blob_detector())
        if ok:
            e = _match(found.reshape(-1, 2), true_px, 0.3 * minor)
    errors["cv2-grid"] = e
    return {"group": sc.group, "errors": errors, "seconds": seconds}


def _summary(rows: list[dict]) -> list[tuple]:
    groups = list(dict.fromkeys(r["group"] for r in rows))
    out = []
    for g in groups:
        rs = [r for r in rows if r["group"] == g]
        for m in (*METHODS, *OPENCV):
            e = np.concatenate([r["errors"][m] for r in rs])
            found = np.isfinite(e)
            if not found.any():
                out.append((g, m, len(rs), np.nan, np.nan, 0.0))
                continue
            out.append((g, m, len(rs), float(np.sqrt(np.mean(e[found] ** 2))),
                        float(e[found].max()), float(found.mean())))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer scenes")
    ap.add_argument("--csv", help="also write the table as CSV")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)
    todo = scenes(args.quick)
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.jobs) as pool:
        rows = list(pool.map(run_scene, todo))
    table = _summary(rows)
    print(f"{len(todo)} scenes in {time.perf_counter() - t0:.0f} s; circlecal detection "
          f"median {np.median([r['seconds'] for r in rows]):.2f} s per image")
    print(f"{'group':<30} {'method':<16} {'scenes':>6} {'RMS px':>9} {'max px':>9} "
          f"{'detected':>9}")
    last = None
    for g, m, n, rms, mx, rate in table:
        if g != last and last is not None:
            print()
        last = g
        print(f"{g:<30} {m:<16} {n:6d} {rms:9.4f} {mx:9.4f} {100 * rate:8.1f}%")
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["group", "method", "scenes", "rms_px", "max_px", "detection_rate"])
            w.writerows(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
