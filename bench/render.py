"""Render-time benchmark: prints seconds per scene (median of 3 runs).

Scenes (issue 2): the 1024x768 CUMCM scene of the demo, and a 1280x960 view of a 4x11
asymmetric grid (44 circles) through Brown-Conrady distortion, both with a 0.7 px PSF and
1 grey level of noise.
"""

import time

import numpy as np

from circlecal.camera import CameraModel
from circlecal.demo import cumcm_camera
from circlecal.simulate.poses import look_at_pose
from circlecal.simulate.render import RenderSettings, render
from circlecal.targets import load_target, target_from_dict


def _time(fn, repeats=3):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def main() -> None:
    settings = RenderSettings(psf_sigma=0.7, read_noise=1.0)
    cumcm = load_target("cumcm2008")
    R, t = look_at_pose(487.6, 30, 20, 5)
    sec, r = _time(lambda: render(cumcm, cumcm_camera(), R, t, settings))
    edge = int(((r.coverage > 0) & (r.coverage < 1)).sum())
    print(f"cumcm2008 1024x768, 5 circles, no distortion:       {sec:6.3f} s  "
          f"({edge} edge pixels, 256 samples each)")
    grid = target_from_dict({"grid": {"rows": 4, "cols": 11, "spacing": 20, "radius": 6,
                                      "layout": "asymmetric"}})
    cam = CameraModel(1280, 960, 1200, 1200, 640.5, 480.5, 0,
                      np.array([-0.25, 0.1, 0.001, -0.0005]))
    R, t = look_at_pose(500, 30, 20, 0, look_at=(200, 30))
    sec, r = _time(lambda: render(grid, cam, R, t, settings))
    edge = int(((r.coverage > 0) & (r.coverage < 1)).sum())
    print(f"4x11 asymmetric grid 1280x960, 44 circles, k1=-0.25: {sec:6.3f} s  "
          f"({edge} edge pixels, 256 samples each)")


if __name__ == "__main__":
    main()
