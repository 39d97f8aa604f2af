"""End-to-end calibration time on real-like photos, against OpenCV on the same images in the
same run (issue 28).

Images: 27 renders (1280x964) of a 10x10 grid of 30 mm pitch (radius 8 mm, about 11 px in
the image) on a backlit panel with its bright rim in a dark room: PSF 0.9 px, noise 2 grey
levels, JPEG 90; a strong barrel lens of rational form (k1 = -0.9, k4 = -0.55), the board
printed with per-circle errors of 0.1 mm RMS; 650-1100 mm, tilts 10-45 degrees. The images
are rendered once into a temporary folder (about 2 minutes on 2 cores).

Timed, alternately and ``--repeats`` times (the median reported; these machines are shared):

- OpenCV: ``cv2.findCirclesGrid`` (10x10, symmetric, its blob detector's area limits
  widened) on every image in this process, then ``cv2.calibrateCamera``;
- ``circlecal.calibrate(images, target, model=...)`` from the image files (in the command
  line's process settings: one BLAS thread), for a named model (brown5; the board model
  ``auto`` and the jackknife's fold fits included) and for the defaults (``model="auto"``),
  with ``jobs`` worker processes.

Usage: python bench/calibrate_speed.py [--repeats 3] [--jobs 2] [--dir DIR]
"""

from __future__ import annotations

# ruff: noqa: E402
import os

# the command line's own process settings (circlecal.cli._process_environment), made before
# numpy loads: one BLAS thread in this process as in its workers. With BLAS's default threads
# the in-process fit to all views spun against any other load (1.2-1.3 s against 3.7-4.2 s
# with another process on one of the two cores)
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

import circlecal
from circlecal.calibration.board import BoardShape, board_basis
from circlecal.camera import CameraModel
from circlecal.parallel import parallel_map
from circlecal.simulate.scenes import calibration_views
from circlecal.targets import target_from_dict

TARGET = target_from_dict({"grid": {"rows": 10, "cols": 10, "spacing": 30, "radius": 8,
                                    "layout": "symmetric"}})
CAMERA = CameraModel(1280, 964, 1150, 1150, 641.3, 479.2, 0,
                     np.array([-0.9, 0.3, 0.0005, -0.0003, 0.0, -0.55, 0.1, 0.0]), "rational8")


def _render(job):
    from circlecal.simulate.render import RenderSettings, render
    from circlecal.simulate.surroundings import framed_board

    k, R, t, board, folder = job
    r = render(TARGET, CAMERA, R, t, RenderSettings(supersample=8, psf_sigma=0.9,
                                                    read_noise=2.0, paper=235, ink=25,
                                                    seed=k, jpeg_quality=90),
               framed_board(TARGET, margin_mm=20, rim_mm=6, surround=10), board)
    path = Path(folder) / f"view{k:02d}.png"
    cv2.imwrite(str(path), r.image)
    return str(path)


def images(folder: Path, jobs) -> list[str]:
    have = sorted(str(p) for p in folder.glob("view*.png"))
    if len(have) == 27:
        return have
    rng = np.random.default_rng(0)
    basis = board_basis("free", TARGET.ids, TARGET.centers)
    p = basis.height.T @ rng.normal(0, 0.1, len(TARGET.ids))
    board = BoardShape(basis, p, np.zeros((len(p), len(p))))
    poses = calibration_views(TARGET, CAMERA, 27, (650, 1100), (10, 45), rng, max_pan_deg=20)
    return parallel_map(_render, [(k, R, t, board, str(folder))
                                  for k, (R, t) in enumerate(poses)], jobs)


def opencv(paths: list[str]) -> float:
    params = cv2.SimpleBlobDetector_Params()
    params.maxArea = 1e5
    params.minArea = 20
    blobs = cv2.SimpleBlobDetector_create(params)
    t0 = time.perf_counter()
    obj, img = [], []
    grid = np.array([[x, y, 0] for y in range(10) for x in range(10)], np.float32) * 30
    for p in paths:
        gray = cv2.imread(p, cv2.IMREAD_GRAYSCALE)
        ok, centers = cv2.findCirclesGrid(gray, (10, 10), flags=cv2.CALIB_CB_SYMMETRIC_GRID,
                                          blobDetector=blobs)
        if ok:
            obj.append(grid)
            img.append(centers)
    cv2.calibrateCamera(obj, img, (1280, 964), None, None)
    return time.perf_counter() - t0, len(img)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--jobs", type=int, default=None)
    ap.add_argument("--dir", type=Path, default=None)
    args = ap.parse_args()
    folder = args.dir or Path(tempfile.gettempdir()) / "circlecal-calibrate-speed"
    folder.mkdir(parents=True, exist_ok=True)
    paths = images(folder, args.jobs)
    rows = {"OpenCV": [], "brown5": [], "auto": []}
    chosen = ""
    found = 0
    for _ in range(args.repeats):
        s, found = opencv(paths)
        rows["OpenCV"].append(s)
        for model in ("brown5", "auto"):
            t0 = time.perf_counter()
            cal = circlecal.calibrate(paths, TARGET, model=model, jobs=args.jobs)
            rows[model].append(time.perf_counter() - t0)
            if model == "auto":
                chosen = f"{cal.camera.model}, board {cal.options.board}"
    base = np.median(rows["OpenCV"])
    print(f"27 real-like photos, 100 circles each; findCirclesGrid found {found} of 27")
    print(f"{'what':<34} {'seconds':>8} {'x OpenCV':>9}")
    print(f"{'OpenCV findCirclesGrid + calibrate':<34} {base:8.2f} {1.0:9.2f}")
    for model, label in (("brown5", "circlecal --model brown5"),
                         ("auto", f"circlecal defaults ({chosen})")):
        t = np.median(rows[model])
        print(f"{label:<34} {t:8.2f} {t / base:9.2f}")


if __name__ == "__main__":
    main()
