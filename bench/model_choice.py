"""`--model auto` against the truth: does held-out evidence choose the lens family (issue 13)?

Scenes: 12 rendered views (blur 0.7 px, noise 1 grey level, supersample 16) of a 4x11
asymmetric grid by a 1280x960 camera (fx = fy = 1200 unless said), one scene per lens family:

- ``mild radial``: k1 = -0.08, k2 = 0.01 (radial2);
- ``tangential``: k1 = -0.25, k2 = 0.1, p1 = 0.001, p2 = -0.0005 (brown5);
- ``strong barrel``: a rational lens, k1 = -0.9, k2 = 0.3, k4 = -0.55, k5 = 0.1 (rational8);
- ``fisheye``: a 150-degree Kannala-Brandt lens (fx = fy = 600, k1..k4 = 0.05, -0.02, 0.004,
  -0.001), the views at 200-350 mm, tilts 10-50 degrees, panned up to 50 degrees so that
  circles reach 65 degrees off the axis.

For each: the model auto chooses, every candidate's held-out error, and the model error
(RMS over a 16x12 pixel grid after fitting the frames' rotation, px) of auto's calibration
beside that of the calibration with the true model named (nan where the views do not
determine the true model and its calibration is refused).

Usage: python bench/model_choice.py [--views 12] [--jobs 2]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from _views import render_and_detect
from circlecal.api import _calibrate_views, _options
from circlecal.calibration.mono import model_difference
from circlecal.camera import CameraModel
from circlecal.errors import InputError
from circlecal.parallel import parallel_map
from circlecal.simulate.scenes import calibration_views
from circlecal.targets import target_from_dict

TARGET = target_from_dict({"grid": {"rows": 11, "cols": 4, "spacing": 20, "radius": 6,
                                    "layout": "asymmetric"}})
SCENES = {
    "mild radial": ("radial2", [-0.08, 0.01]),
    "tangential": ("brown5", [-0.25, 0.1, 0.001, -0.0005]),
    "strong barrel": ("rational8", [-0.9, 0.3, 0.0, 0.0, 0.0, -0.55, 0.1, 0.0]),
    "fisheye": ("fisheye", [0.05, -0.02, 0.0, 0.0, 0.004, -0.001, 0.0, 0.0]),
}
#: Per scene: focal length (px), distances (mm), tilts (degrees), largest pan (degrees).
FRAMING = {"fisheye": (600.0, (200, 350), (10, 50), 50.0)}
NARROW = (1200.0, (380, 650), (10, 45), 12.0)


def _camera(name: str) -> CameraModel:
    model, dist = SCENES[name]
    f = FRAMING.get(name, NARROW)[0]
    return CameraModel(1280, 960, f, f, 640.5, 480.5, 0, np.array(dist, float), model)


def _view(job):
    name, k, R, t = job
    return render_and_detect(TARGET, _camera(name), R, t, 100 + k, f"v{k}")[0]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--views", type=int, default=12)
    ap.add_argument("--jobs", type=int, default=None)
    args = ap.parse_args()
    print(f"{'scene':<14} {'true':<10} {'auto':<10} {'auto model err':>15} "
          f"{'true-model err':>15} {'ratio':>6} {'seconds':>8}   held-out px per model")
    for name in SCENES:
        cam = _camera(name)
        _, distances, tilts, pan = FRAMING.get(name, NARROW)
        poses = calibration_views(TARGET, cam, args.views, distances, tilts,
                                  np.random.default_rng(7), max_pan_deg=pan)
        views = parallel_map(_view, [(name, k, R, t) for k, (R, t) in enumerate(poses)],
                             args.jobs)
        t0 = time.perf_counter()
        opts, _ = _options({})
        auto = _calibrate_views(views, 1280, 960, opts, True, args.jobs, None)[0]
        seconds = time.perf_counter() - t0
        e_auto = np.sqrt(np.nanmean(model_difference(cam, auto.camera, None, True) ** 2))
        try:
            named = _calibrate_views(views, 1280, 960, _options({"model": cam.model})[0],
                                     False, None, None, jackknife=False)[0]
            e_true = np.sqrt(np.nanmean(model_difference(cam, named.camera, None, True) ** 2))
        except InputError:  # the true model is not determined by these views: refused
            e_true = np.nan
        held = "  ".join(f"{e.model} " + (f"{e.heldout_rms_px:.4f}" if not e.failed_folds
                                          else f"n.d. ({e.failed_folds} folds failed)")
                         for e in auto.model_selection.candidates)
        print(f"{name:<14} {cam.model:<10} {auto.camera.model:<10} {e_auto:15.4f} "
              f"{e_true:15.4f} {e_auto / e_true:6.2f} {seconds:8.1f}   {held}")


if __name__ == "__main__":
    main()
