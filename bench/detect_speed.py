"""Detection speed against OpenCV on the same images (issue 3). Prints milliseconds per image,
the median of 7 runs after one warm-up, one process.

Images: the 1024x768 cumcm2008 scene of the demo, and a 1280x960 view of a 4x11 asymmetric grid
(44 circles), both rendered with a 0.7 px PSF and 1 grey level of noise.

- circlecal: ``detect_target`` (blobs, sub-pixel edges, robust ellipse fits, identification,
  exact centres); for the grid also with a known distorted camera (edge points undistorted).
- OpenCV: ``cv2.findCirclesGrid`` (its default SimpleBlobDetector) on the grid; on the cumcm2008
  scene, which is no grid, its first stage ``SimpleBlobDetector.detect`` alone.
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from circlecal.camera import CameraModel
from circlecal.demo import origin_scene
from circlecal.detect.pipeline import detect_target
from circlecal.simulate.poses import look_at_pose
from circlecal.simulate.render import RenderSettings, render
from circlecal.targets import load_target, target_from_dict


def _ms(fn, repeats: int = 7) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1000.0 * float(np.median(times))


def main() -> None:
    cv2.setNumThreads(1)
    scene = origin_scene()
    cumcm = load_target("cumcm2008")
    img = scene.rendering.image
    ours = _ms(lambda: detect_target(img, cumcm, "exact"))
    blob = cv2.SimpleBlobDetector_create()
    cv = _ms(lambda: blob.detect(img))
    print(f"{'image':<34} {'circlecal ms':>12} {'OpenCV ms':>10}  OpenCV step")
    print(f"{'cumcm2008 1024x768 (5 circles)':<34} {ours:12.1f} {cv:10.1f}  "
          "SimpleBlobDetector.detect (no grid: findCirclesGrid does not apply)")

    grid = target_from_dict({"grid": {"rows": 11, "cols": 4, "spacing": 20, "radius": 6,
                                      "layout": "asymmetric"}})
    cam = CameraModel(1280, 960, 1200, 1200, 640.5, 480.5, 0,
                      np.array([-0.25, 0.1, 0.001, -0.0005]))
    R, t = look_at_pose(500, 30, 20, 0, look_at=tuple(grid.centers.mean(axis=0)))
    img = render(grid, cam, R, t, RenderSettings(psf_sigma=0.7, read_noise=1.0)).image
    ok, _ = cv2.findCirclesGrid(img, (4, 11), flags=cv2.CALIB_CB_ASYMMETRIC_GRID)
    if not ok:
        raise SystemExit("findCirclesGrid failed on the benchmark image")
    cv = _ms(lambda: cv2.findCirclesGrid(img, (4, 11), flags=cv2.CALIB_CB_ASYMMETRIC_GRID))
    ours = _ms(lambda: detect_target(img, grid, "exact"))
    ours_cam = _ms(lambda: detect_target(img, grid, "exact", cam))
    print(f"{'4x11 asymmetric 1280x960 (44)':<34} {ours:12.1f} {cv:10.1f}  findCirclesGrid")
    print(f"{'  same, camera known (undistort)':<34} {ours_cam:12.1f} {cv:10.1f}  findCirclesGrid")


if __name__ == "__main__":
    main()
