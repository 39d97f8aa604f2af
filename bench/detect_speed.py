"""Detection time against the number of circles and the image size, beside OpenCV in the same
run (issue 10). Milliseconds per image: the median of several runs after three warm-up runs
(the first runs of a new scene still grow the process's heap), one process, OpenCV limited to
one thread like circlecal; the two are timed alternately, call by call, so that the shared
machine's changing load falls on both. 15 runs per scene up to 1.2 MP (the load of these
shared machines changes within seconds: with 7, the ratio of one scene moved by 0.1-0.2
between full runs), 5 from 5 MP on, 5 with ``--quick`` (0.3 and 1.2 MP only).

Scenes (rendered with a 0.8 px PSF and 1 grey level of noise, supersample 4: speed does not
need the exact renderer): the target fills the same part of the image at every size (the
focal length scales with the width), so circles grow with the image:

- circles: 5 (cumcm2008), 44 (4x11 asymmetric), 100 (10x10 symmetric), 336 (16x21
  symmetric);
- image sizes: 0.3 MP (640x480), 1.2 MP (1280x960), 5 MP (2592x1944), 12 MP (4000x3000).

circlecal: ``detect_target`` (blobs, sub-pixel edges, robust ellipse fits, identification,
exact centres) with its stage timings. OpenCV: ``cv2.findCirclesGrid`` on the grids (its
SimpleBlobDetector's maxArea widened, else it fails from 5 MP on); on the 5-circle cumcm2008
target, which is no grid, ``SimpleBlobDetector.detect`` alone.

The growth exponents are least-squares slopes of log time against log circles (at 1.2 MP)
and log pixels (at 100 circles). ``--plot FILE`` writes the log-log plot.

Dark surround (issue 29; held-out real photos of a backlit panel were 4-39x findCirclesGrid
where the rendered scenes above were under 2x): 6 renders of a 10x10 grid of dark dots of
8-14 px radius on a light panel with its bright rim in a dark room, JPEG 90, 1280x964
(:func:`dark_surround_scenes`); in-process as the photos below, and end to end: a
``circlecal detect`` process against a Python process that reads the image and calls
findCirclesGrid, alternated.

Real photos: the shipped BoofCV sets (640x480 JPEG): 9 photos of a 4x5 asymmetric grid
(OpenCV: ``findCirclesGrid``) and 7 of a 336-circle hexagonal grid (OpenCV has no hexagonal
grid finder: ``SimpleBlobDetector.detect`` alone, a lower bound). Per set, the median over the
photos of each one's median time, and the range of the per-photo ratios. Real edges are
noisier than rendered ones (JPEG, texture, print): most blobs take the mid-level crossings'
second fit, and the blob stage meets hundreds of non-elliptic shapes.

Usage::

    python bench/detect_speed.py [--quick] [--plot FILE.png]
"""

from __future__ import annotations

import argparse
import sys
import time

import cv2
import numpy as np

from circlecal.camera import CameraModel
from circlecal.datasets import image_set
from circlecal.detection.pipeline import detect_target
from circlecal.io import read_image
from circlecal.simulate.poses import look_at_pose
from circlecal.simulate.render import RenderSettings, render
from circlecal.targets import load_target, target_from_dict

TARGETS = {
    5: ("cumcm2008", None),
    44: ({"rows": 11, "cols": 4, "spacing": 20, "radius": 6, "layout": "asymmetric"},
         (4, 11, cv2.CALIB_CB_ASYMMETRIC_GRID)),
    100: ({"rows": 10, "cols": 10, "spacing": 20, "radius": 6, "layout": "symmetric"},
          (10, 10, cv2.CALIB_CB_SYMMETRIC_GRID)),
    336: ({"rows": 16, "cols": 21, "spacing": 12, "radius": 3.5, "layout": "symmetric"},
          (21, 16, cv2.CALIB_CB_SYMMETRIC_GRID)),
}
SIZES = {0.3: (640, 480), 1.2: (1280, 960), 5.0: (2592, 1944), 12.0: (4000, 3000)}
STAGES = ("blobs", "ellipses", "identify", "centers")


#: Untimed calls of each side before the timed ones.
WARM_UP = 3


def _paired_ms(ours, theirs, repeats: int) -> tuple[float, float]:
    """Median times (ms) of two functions timed alternately, call by call, after ``WARM_UP``
    untimed calls each: a change of the shared machine's load falls on both sides of the
    ratio alike, where timing one side's runs and then the other's put it on one side."""
    for _ in range(WARM_UP):
        ours(), theirs()
    a, b = [], []
    for _ in range(repeats):
        for fn, times in ((ours, a), (theirs, b)):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
    return 1000.0 * float(np.median(a)), 1000.0 * float(np.median(b))


def scene(n: int, mp: float):
    spec, cv_pattern = TARGETS[n]
    target = load_target(spec) if isinstance(spec, str) else target_from_dict({"grid": spec})
    W, H = SIZES[mp]
    # the target's extent fills about 60 % of the image width at 500 mm
    extent = np.ptp(target.centers, axis=0).max() + 2 * target.radii.max()
    f = 0.6 * W * 500.0 / extent
    cam = CameraModel(W, H, f, f, (W - 1) / 2, (H - 1) / 2, 0, np.array([-0.1, 0.02, 0, 0]))
    R, t = look_at_pose(500, 25, 20, 5, look_at=tuple(target.centers.mean(axis=0)))
    img = render(target, cam, R, t, RenderSettings(psf_sigma=0.8, read_noise=1.0,
                                                   supersample=4)).image
    return target, img, cv_pattern


def measure(n: int, mp: float, repeats: int) -> dict:
    target, img, cv_pattern = scene(n, mp)
    det = detect_target(img, target)
    if len(det.ids) != len(target):
        raise SystemExit(f"circlecal found {len(det.ids)}/{len(target)} circles ({n}, {mp} MP)")
    stage = {s: [] for s in STAGES}

    def ours():
        d = detect_target(img, target)
        for s in STAGES:
            stage[s].append(d.timings[s])

    if cv_pattern is None:
        blob = cv2.SimpleBlobDetector_create()
        t_ours, t_cv = _paired_ms(ours, lambda: blob.detect(img), repeats)
        cv_what = "SimpleBlobDetector"
    else:
        cols, rows, flags = cv_pattern
        # the default blob detector refuses blobs over 5000 px^2 (big images): widened
        params = cv2.SimpleBlobDetector_Params()
        params.maxArea = 1e8
        blob = cv2.SimpleBlobDetector_create(params)
        ok, _ = cv2.findCirclesGrid(img, (cols, rows), flags=flags, blobDetector=blob)
        t_ours, t_cv = _paired_ms(ours, lambda: cv2.findCirclesGrid(
            img, (cols, rows), flags=flags, blobDetector=blob), repeats)
        cv_what = "findCirclesGrid" if ok else "findCirclesGrid (failed)"
    return {"n": n, "mp": mp, "ours": t_ours, "cv": t_cv, "cv_what": cv_what,
            **{s: 1000 * float(np.median(v)) for s, v in stage.items()}}


PHOTO_SETS = {
    "boofcv-circle-asym": ({"rows": 5, "cols": 4, "spacing": 30, "radius": 10,
                            "layout": "asymmetric"}, (4, 5, cv2.CALIB_CB_ASYMMETRIC_GRID)),
    "boofcv-circle-hexagonal": ({"rows": 24, "cols": 14, "spacing": 12, "radius": 5,
                                 "layout": "hexagonal"}, None),
}


def _photo_times(img: np.ndarray, target, opencv, repeats: int):
    """circlecal's and OpenCV's (``opencv(img)``) median times on one photo (ms), the stages'
    median times, and whether circlecal found the whole target."""
    stage = {s: [] for s in STAGES}

    def ours():
        d = detect_target(img, target)
        for s in STAGES:
            stage[s].append(d.timings[s])
        return d

    whole = len(ours().ids) == len(target)
    t_ours, t_cv = _paired_ms(ours, lambda: opencv(img), repeats)
    return t_ours, t_cv, {s: 1000 * float(np.median(v)) for s, v in stage.items()}, whole


def measure_photos(name: str, repeats: int) -> dict:
    """Detection time on one shipped photo set beside OpenCV's, photo by photo."""
    spec, cv_pattern = PHOTO_SETS[name]
    target = target_from_dict({"grid": spec})
    if cv_pattern is None:
        blob = cv2.SimpleBlobDetector_create()
        opencv = blob.detect
    else:
        cols, rows, flags = cv_pattern

        def opencv(img):
            return cv2.findCirclesGrid(img, (cols, rows), flags=flags)

    runs = [_photo_times(read_image(p), target, opencv, repeats) for p in image_set(name)]
    ours, cv = np.array([r[0] for r in runs]), np.array([r[1] for r in runs])
    ratio = ours / cv
    return {"name": name, "photos": len(runs), "found": sum(r[3] for r in runs),
            "ours": float(np.median(ours)), "cv": float(np.median(cv)),
            "ratio": float(np.median(ratio)), "lo": float(ratio.min()),
            "hi": float(ratio.max()),
            "cv_what": "SimpleBlobDetector" if cv_pattern is None else "findCirclesGrid",
            **{s: float(np.median([r[2][s] for r in runs])) for s in STAGES}}


#: The dark-surround scenes (issue 29): what held-out real photos of a backlit panel showed.
DARK_TARGET = {"rows": 10, "cols": 10, "spacing": 30, "radius": 8, "layout": "symmetric"}
DARK_CAMERA = CameraModel(1280, 964, 1150, 1150, 641.3, 479.2, 0,
                          np.array([-0.9, 0.3, 0.0005, -0.0003, 0.0, -0.55, 0.1, 0.0]),
                          "rational8")


def dark_surround_scenes(count: int = 6) -> list[np.ndarray]:
    """``count`` 1280x964 renders of a backlit panel in a dark room: 100 dark dots of 8-14 px
    radius (a 10x10 grid of 30 mm pitch at 650-1100 mm, tilted 10-45 degrees) on a light
    panel with its bright rim (6 mm) and a dark surround, a strong barrel lens, PSF 0.9 px,
    noise 2 grey levels, JPEG 90."""
    from circlecal.simulate.scenes import calibration_views
    from circlecal.simulate.surroundings import framed_board

    target = target_from_dict({"grid": DARK_TARGET})
    poses = calibration_views(target, DARK_CAMERA, count, (650, 1100), (10, 45),
                              np.random.default_rng(29), max_pan_deg=20)
    return [render(target, DARK_CAMERA, R, t,
                   RenderSettings(supersample=4, psf_sigma=0.9, read_noise=2.0, paper=235,
                                  ink=25, seed=k, jpeg_quality=90),
                   framed_board(target, margin_mm=20, rim_mm=6, surround=10)).image
            for k, (R, t) in enumerate(poses)]


#: A user's own script beside ``circlecal detect``: read the image, find the grid, print.
_CV_SCRIPT = """import sys, cv2
p = cv2.SimpleBlobDetector_Params(); p.maxArea = 1e5; p.minArea = 20
img = cv2.imread(sys.argv[1], cv2.IMREAD_GRAYSCALE)
ok, c = cv2.findCirclesGrid(img, (10, 10), flags=cv2.CALIB_CB_SYMMETRIC_GRID,
                            blobDetector=cv2.SimpleBlobDetector_create(p))
print(ok, None if c is None else c.reshape(-1, 2).tolist())
"""


def measure_dark_surround(repeats: int, process_repeats: int) -> dict:
    """In-process detection (``detect_target``) beside findCirclesGrid on the dark-surround
    scenes, photo by photo, and a ``circlecal detect`` process beside a Python process
    running :data:`_CV_SCRIPT` on the same image files (alternated, medians)."""
    import json
    import subprocess
    import tempfile
    from pathlib import Path

    target = target_from_dict({"grid": DARK_TARGET})
    params = cv2.SimpleBlobDetector_Params()
    params.maxArea = 1e5
    params.minArea = 20
    blob = cv2.SimpleBlobDetector_create(params)

    def opencv(img):
        return cv2.findCirclesGrid(img, (10, 10), flags=cv2.CALIB_CB_SYMMETRIC_GRID,
                                   blobDetector=blob)

    images = dark_surround_scenes()
    runs = [_photo_times(img, target, opencv, repeats) for img in images]
    ratio = np.array([r[0] / r[1] for r in runs])
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        (folder / "target.json").write_text(json.dumps({"grid": DARK_TARGET}))
        (folder / "findcircles.py").write_text(_CV_SCRIPT)
        paths = []
        for k, img in enumerate(images):
            paths.append(folder / f"view{k}.png")
            cv2.imwrite(str(paths[-1]), img)
        ours_cmd = [sys.executable, "-m", "circlecal", "detect", "--target",
                    str(folder / "target.json")]
        cv_cmd = [sys.executable, str(folder / "findcircles.py")]
        proc_ours, proc_cv = [], []
        for _ in range(process_repeats):
            for p in paths:
                for cmd, times in ((ours_cmd, proc_ours), (cv_cmd, proc_cv)):
                    t0 = time.perf_counter()
                    subprocess.run([*cmd, str(p)], check=True, capture_output=True)
                    times.append(time.perf_counter() - t0)
    return {"photos": len(runs), "found": sum(r[3] for r in runs),
            "ours": float(np.median([r[0] for r in runs])),
            "cv": float(np.median([r[1] for r in runs])), "ratio": float(np.median(ratio)),
            "lo": float(ratio.min()), "hi": float(ratio.max()),
            "proc_ours": float(np.median(proc_ours)), "proc_cv": float(np.median(proc_cv)),
            **{s: float(np.median([r[2][s] for r in runs])) for s in STAGES}}


def _slope(x, y) -> float:
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="0.3 and 1.2 MP only, 5 runs")
    ap.add_argument("--plot", help="write the log-log plot (PNG)")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    sizes = (0.3, 1.2) if args.quick else tuple(SIZES)
    rows = []
    print(f"{'circles':>7} {'MP':>5} {'circlecal ms':>12} {'OpenCV ms':>10} {'ratio':>6}   "
          + " ".join(f"{s:>9}" for s in STAGES) + "   OpenCV step")
    for mp in sizes:
        for n in TARGETS:
            if n == 336 and mp == 0.3:
                continue  # 3.5 mm circles at 640x480 are below 3 px: not a fair scene
            r = measure(n, mp, 5 if args.quick or mp >= 5 else 15)
            rows.append(r)
            print(f"{n:7d} {mp:5.1f} {r['ours']:12.1f} {r['cv']:10.1f} "
                  f"{r['ours'] / r['cv']:6.1f}   "
                  + " ".join(f"{r[s]:9.1f}" for s in STAGES) + f"   {r['cv_what']}",
                  flush=True)
    at12 = [r for r in rows if r["mp"] == 1.2]
    at100 = [r for r in rows if r["n"] == 100]
    n12, mp100 = [r["n"] for r in at12], [r["mp"] for r in at100]
    print(f"growth: time ~ circles^{_slope(n12, [r['ours'] for r in at12]):.2f} at 1.2 MP "
          f"(OpenCV ^{_slope(n12, [r['cv'] for r in at12]):.2f}); time ~ pixels^"
          f"{_slope(mp100, [r['ours'] for r in at100]):.2f} at 100 circles "
          f"(OpenCV ^{_slope(mp100, [r['cv'] for r in at100]):.2f})")
    print(f"\n{'real photos':<24} {'found':>7} {'circlecal ms':>12} {'OpenCV ms':>10} "
          f"{'ratio':>6} {'range':>10}   " + " ".join(f"{s:>9}" for s in STAGES)
          + "   OpenCV step")
    for name in PHOTO_SETS:
        r = measure_photos(name, 3 if args.quick else 5)
        print(f"{name:<24} {r['found']:>3}/{r['photos']:<3} {r['ours']:12.1f} {r['cv']:10.1f} "
              f"{r['ratio']:6.1f} {r['lo']:4.1f}-{r['hi']:<5.1f}   "
              + " ".join(f"{r[s]:9.1f}" for s in STAGES) + f"   {r['cv_what']}", flush=True)
    r = measure_dark_surround(3 if args.quick else 7, 2 if args.quick else 3)
    print(f"{'dark surround (renders)':<24} {r['found']:>3}/{r['photos']:<3} {r['ours']:12.1f} "
          f"{r['cv']:10.1f} {r['ratio']:6.1f} {r['lo']:4.1f}-{r['hi']:<5.1f}   "
          + " ".join(f"{r[s]:9.1f}" for s in STAGES) + "   findCirclesGrid", flush=True)
    print(f"a `circlecal detect` process on them: {r['proc_ours']:.3f} s, a findCirclesGrid "
          f"script process {r['proc_cv']:.3f} s: {r['proc_ours'] / r['proc_cv']:.2f}x (medians)")
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
        for ax, key, xs, label in ((a1, "mp", at12, "circles (at 1.2 MP)"),
                                   (a2, "n", at100, "image size, MP (100 circles)")):
            x = [r["n"] for r in xs] if key == "mp" else [r["mp"] for r in xs]
            ax.loglog(x, [r["ours"] for r in xs], "o-", label="circlecal detect_target")
            ax.loglog(x, [r["cv"] for r in xs], "s--", label="OpenCV")
            ax.set_xlabel(label)
            ax.set_ylabel("time per image, ms")
            ax.grid(True, which="both", alpha=0.3)
            ax.legend()
        fig.tight_layout()
        fig.savefig(args.plot, dpi=110)
        print(f"wrote {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
