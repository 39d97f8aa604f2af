"""Validation studies of the origin problem (task 3), as in the seeds and beyond.

Each study returns a :class:`Study`: a table (one row per setting) with a seed that makes it
reproducible, what to plot, and the conclusions read off the numbers. The setting is the
origin problem's camera (1024x768, f = 1577 px, principal point at the centre) and target.

- :func:`distance_sweep` (seed 000): the target at distance k along a fixed oblique ray.
- :func:`tilt_sweep` (seed 000): the target turned about its x or y axis by -85..85 degrees;
  with :func:`normal_axis_conjecture`, seed 000's conjecture that the conic centre is exact when
  the target's normal axis passes through the optical centre.
- :func:`noise_monte_carlo` (seed 001): noise on the feature points, the pose and focal length
  estimated from them, mean and spread of every parameter.
- :func:`feature_count` (seed 001): 4, 7 and 13 feature points.
- :func:`lens_sweep`, :func:`blur_sweep`: the centre error against k1 and against the PSF.

Centre errors come from two sources: the analytic image conic (the conic centre's bias
without any noise, wherever the circle projects) and, where the whole target is in view,
rendered images detected by every method against the renderer's truth.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..calibration.bundle import bundle_adjust
from ..camera import CameraModel, project
from ..centers import METHODS
from ..conics import circle_conic, conic_center, is_ellipse, transform_conic
from ..cumcm import cumcm_camera
from ..errors import InputError
from ..rotations import axis_angle_matrix, rotation_vector
from ..targets import load_target
from .poses import FRONTAL
from .render import RenderSettings, render
from .scenes import all_visible


@dataclass(frozen=True)
class Study:
    """One study's numbers.

    Attributes
    ----------
    name : short identifier (file names)
    title : one line
    columns : column names, units in brackets
    rows : list of tuples
    x : the column on the plot's x axis; ys: the columns plotted; ylabel: the y axis with unit
    logy : log scale on y
    notes : conclusions
    """

    name: str
    title: str
    columns: list[str]
    rows: list[tuple]
    x: str
    ys: list[str]
    ylabel: str
    logy: bool = False
    notes: list[str] = field(default_factory=list)

    def column(self, name: str) -> np.ndarray:
        k = self.columns.index(name)
        return np.array([np.nan if r[k] is None else r[k] for r in self.rows], dtype=float)

    def csv(self) -> str:
        out = ",".join(self.columns) + "\n"
        for r in self.rows:
            out += ",".join("" if v is None or (isinstance(v, float) and not np.isfinite(v))
                            else f"{v:.6g}" if isinstance(v, float) else str(v)
                            for v in r) + "\n"
        return out


def conic_center_bias(camera: CameraModel, target, R, t) -> np.ndarray:
    """Per circle, |ellipse centre - image of the centre| (px) of the ideal pinhole image;
    NaN where the circle's image is not an ellipse (behind or through the camera)."""
    H = camera.K @ np.column_stack([R[:, 0], R[:, 1], t])
    out = np.full(len(target), np.nan)
    for k, (c, r) in enumerate(zip(target.centers, target.radii)):
        C = transform_conic(circle_conic(c, r), H)
        X = R @ np.array([c[0], c[1], 0.0]) + t
        if X[2] <= 0 or not is_ellipse(C):
            continue
        img = camera.K @ (X / X[2])
        out[k] = np.linalg.norm(conic_center(C) - img[:2])
    return out


def _detect_errors(target, camera, R, t, settings, use_camera: bool = False) -> dict:
    """Render, detect, and each method's RMS centre error (px) against the truth; NaNs when the
    target is not wholly in view or not found."""
    from ..detection.pipeline import detect_target, reestimate

    nan = {m: np.nan for m in METHODS}
    if not all_visible(target, camera, R, t, margin_px=3.0):
        return nan
    r = render(target, camera, R, t, settings)
    truth = {c["id"]: np.array(c["center_px"]) for c in r.truth}
    known = camera if use_camera else None
    try:
        det = detect_target(r.image, target, "exact", known)
    except InputError:
        return nan
    out = {}
    for m in METHODS:
        est = det.centers if m == "exact" else reestimate(det, target, m, known)
        e = [np.linalg.norm(c - truth[i]) for i, c in zip(est.ids, est.centers)]
        out[m] = float(np.sqrt(np.mean(np.square(e)))) if len(e) == len(target) else np.nan
    return out


def _settings(seed: int, blur: float = 0.7, noise: float = 1.0) -> RenderSettings:
    return RenderSettings(paper=220.0, ink=25.0, psf_sigma=blur, read_noise=noise, seed=seed)


def _seed000_pose(a: float, b: float, k: float) -> tuple[np.ndarray, np.ndarray]:
    """Seed 000's geometry as we read it: the target's centre at (k, 0, k) mm in the camera
    frame (45 degrees right of the optical axis, outside the image), turned by a (y towards z,
    about x) and b (z towards x, about y), radians, from the fronto-parallel pose; b = -pi/4
    makes the target's normal axis pass through the optical centre, as in the seed's
    conjecture."""
    R = axis_angle_matrix(np.array([0, 1.0, 0]), -b) @ \
        axis_angle_matrix(np.array([1.0, 0, 0]), a) @ FRONTAL
    return R, np.array([k, 0.0, k])


def _in_view_pose(distance: float) -> tuple[np.ndarray, np.ndarray]:
    """A view inside the 1024x768 image: the target 6 degrees right of the axis at
    ``distance`` mm, turned by 30 degrees about x and 20 about y."""
    ray = np.array([np.sin(np.radians(6.0)), 0.0, np.cos(np.radians(6.0))])
    R = FRONTAL @ axis_angle_matrix(np.array([1.0, 0, 0]), np.radians(30)) @ \
        axis_angle_matrix(np.array([0, 1.0, 0]), np.radians(20))
    return R, distance * ray


def _max_or_nan(v):
    return float(np.nanmax(v)) if np.isfinite(v).any() else np.nan


def distance_sweep(distances=None, seed: int = 0, render_images: bool = True) -> Study:
    """The centre error against the camera-target distance (mm).

    Two geometries: seed 000's (a = 0, b = -0.7 rad, the target at (k, 0, k), 45 degrees off the
    optical axis and so outside the image: the conic centre's bias from the exact image conic),
    and a view inside the image (:func:`_in_view_pose`), rendered and detected by every method
    where the whole target fits.
    """
    distances = np.geomspace(50, 1400, 20) if distances is None else np.asarray(distances)
    cam, target = cumcm_camera(), load_target("cumcm2008")
    rows = []
    for k, d in enumerate(distances):
        R0, t0 = _seed000_pose(0.0, -0.7, d / np.sqrt(2))
        R1, t1 = _in_view_pose(d)
        errs = _detect_errors(target, cam, R1, t1, _settings(seed + k)) if render_images \
            else {m: np.nan for m in METHODS}
        rows.append((float(d), _max_or_nan(conic_center_bias(cam, target, R0, t0)),
                     _max_or_nan(conic_center_bias(cam, target, R1, t1)),
                     *[errs[m] for m in METHODS]))
    cols = ["distance [mm]", "conic bias, seed 000 geometry [px]", "conic bias, in view [px]",
            *[f"{m} RMS [px]" for m in METHODS]]
    st = Study("distance", "Centre error against the camera-target distance", cols, rows,
               "distance [mm]", cols[1:], "centre error [px]", logy=True)
    d = st.column("distance [mm]")
    for col in cols[1:3]:
        b = st.column(col)

        def beyond(lim, b=b):
            over = np.flatnonzero(~(b < lim))
            if not len(over):
                return f"{d[0]:.0f} mm"
            if over[-1] + 1 < len(d):
                return f"{d[over[-1] + 1]:.0f} mm"
            return f"nowhere up to {d[-1]:.0f} mm"

        st.notes.append(f"{col}: below 1 px beyond {beyond(1.0)}, below 0.1 px beyond "
                        f"{beyond(0.1)} (seed 000 reports about 200 and 500 mm for its model)")
    ex = st.column("exact RMS [px]")
    if np.isfinite(ex).any():
        st.notes.append(f"exact centres, wherever the target is in view: RMS {np.nanmin(ex):.4f}"
                        f"-{np.nanmax(ex):.4f} px at every distance (the noise floor)")
    return st


def tilt_sweep(angles=None, axis: str = "x", seed: int = 0, render_images: bool = True
               ) -> Study:
    """The centre error against the tilt a (about the target's x axis, b = -0.7) or b (a = 0),
    degrees: seed 000's geometry at k = 350 mm analytically, and the target on the optical axis
    at 490 mm turned by the same angle, rendered and detected by every method."""
    angles = np.arange(-88, 89, 8.0) if angles is None else np.asarray(angles, float)
    cam, target = cumcm_camera(), load_target("cumcm2008")
    v = np.array([1.0, 0, 0]) if axis == "x" else np.array([0, 1.0, 0])
    rows = []
    for k, ang in enumerate(angles):
        rad = np.radians(ang)
        R0, t0 = _seed000_pose(rad, -0.7, 350.0) if axis == "x" else \
            _seed000_pose(0.0, rad, 350.0)
        R1 = axis_angle_matrix(v, rad) @ FRONTAL
        t1 = np.array([0.0, 0.0, 490.0])
        errs = _detect_errors(target, cam, R1, t1, _settings(seed + k)) \
            if render_images and abs(ang) <= 75 else {m: np.nan for m in METHODS}
        rows.append((float(ang), _max_or_nan(conic_center_bias(cam, target, R0, t0)),
                     _max_or_nan(conic_center_bias(cam, target, R1, t1)),
                     *[errs[m] for m in METHODS]))
    name = "a" if axis == "x" else "b"
    cols = [f"{name} [deg]", "conic bias, seed 000 geometry [px]",
            "conic bias, on axis [px]", *[f"{m} RMS [px]" for m in METHODS]]
    st = Study(f"tilt_{name}", f"Centre error against the tilt {name} (about the target's "
               f"{axis} axis)", cols, rows, cols[0], cols[1:], "centre error [px]", logy=True)
    ang = st.column(cols[0])
    b = st.column(cols[1])
    ok = ang[b < 1.0]
    st.notes.append(f"seed 000 geometry: conic bias up to {np.nanmax(b):.2f} px; below 1 px for "
                    f"{name} in [{ok.min():.0f}, {ok.max():.0f}] degrees" if len(ok) else
                    f"seed 000 geometry: conic bias up to {np.nanmax(b):.2f} px")
    if axis == "y":
        R45, t45 = _seed000_pose(0.0, -np.pi / 4, 350.0)
        b45 = _max_or_nan(conic_center_bias(cam, target, R45, t45))
        st.notes.append(minimum_note(b45))
    return st


def normal_axis_conjecture(offsets=None, distance: float = 490.0) -> Study:
    """Seed 000's conjecture: the conic centre is exact when the target's normal axis passes
    through the optical centre. The target is moved off the optical axis by each offset (mm)
    and turned so that its normal axis points at the optical centre; the bias of every circle
    is computed exactly."""
    offsets = np.array([0, 25, 50, 100, 150, 200, 300]) if offsets is None else offsets
    cam, target = cumcm_camera(), load_target("cumcm2008")
    rows = []
    for off in offsets:
        t = np.array([float(off), 0.0, distance])
        n = -t / np.linalg.norm(t)  # the target's +z must point at the camera
        z = np.array([0.0, 0.0, -1.0])  # FRONTAL's target normal in the camera frame
        ax = np.cross(z, n)
        ang = np.arctan2(np.linalg.norm(ax), z @ n)
        turn = axis_angle_matrix(ax / np.linalg.norm(ax), ang) if np.linalg.norm(ax) > 0 \
            else np.eye(3)
        R = turn @ FRONTAL
        bias = conic_center_bias(cam, target, R, t)
        center_bias = conic_center_bias(cam, _center_circle(target), R, t)[0]
        rows.append((float(off), float(np.degrees(ang)), float(center_bias),
                     float(np.nanmax(bias))))
    st = Study("conjecture", "Seed 000's conjecture: normal axis through the optical centre",
               ["offset [mm]", "tilt to face the camera [deg]",
                "bias of a circle at the target centre [px]", "max bias of the 5 circles [px]"],
               rows, "offset [mm]", ["bias of a circle at the target centre [px]",
                                     "max bias of the 5 circles [px]"], "conic-centre bias [px]")
    cb = st.column("bias of a circle at the target centre [px]")
    mb = st.column("max bias of the 5 circles [px]")
    st.notes.append(conjecture_note(st.column("offset [mm]"), cb, mb))
    return st


#: A conic-centre bias below this (px) is "no bias": a tenth of the best centre error measured
#: on renders (0.002-0.005 px RMS) would be invisible in any image.
NO_BIAS_PX = 1e-3


def minimum_note(bias_px: float, threshold_px: float = NO_BIAS_PX) -> str:
    """Seed 000's second minimum of the conic-centre bias at b = -45 degrees, judged by the
    exact bias there.

    >>> minimum_note(0.25).split("; ")[-1]
    'the exact image conic has a bias of 0.250 px there (above 0.001 px): no such minimum exists'
    >>> minimum_note(0.0002).split(": ")[-1]
    'the minimum is real'
    """
    verdict = (f"(above {threshold_px:g} px): no such minimum exists" if bias_px > threshold_px
               else f"(below {threshold_px:g} px): the minimum is real")
    return ("seed 000 saw a second near-zero minimum at b = -45 degrees, where the target's "
            "normal axis meets the optical centre; the exact image conic has a bias of "
            f"{bias_px:.3f} px there {verdict}")


def conjecture_note(offsets: np.ndarray, center_bias: np.ndarray, max_bias: np.ndarray,
                    threshold_px: float = NO_BIAS_PX) -> str:
    """Seed 000's conjecture (no conic-centre bias when the target's normal axis passes
    through the optical centre), judged by the exact biases at each off-axis offset.

    >>> conjecture_note(np.array([0, 100.0]), np.array([0, 0.2]), np.array([0, 0.3]))[:40]
    'refuted off the optical axis: with the n'
    >>> conjecture_note(np.array([0, 100.0]), np.array([0, 1e-5]), np.array([0, 2e-5]))[:40]
    'holds (bias below 0.001 px at every offs'
    """
    off = np.asarray(offsets) > 0
    worst = float(np.max(max_bias[off])) if off.any() else 0.0
    if worst > threshold_px:
        first = float(np.asarray(offsets)[off][np.argmax(max_bias[off] > threshold_px)])
        return (f"refuted off the optical axis: with the normal axis through the optical centre "
                f"the circle on that axis has a bias of up to {np.max(center_bias[off]):.3f} px "
                f"and the five circles up to {worst:.3f} px (above {threshold_px:g} px from "
                f"{first:.0f} mm off-axis); on the axis (offset 0) "
                f"{float(max_bias[~off].max()) if (~off).any() else float('nan'):.2e} px")
    return (f"holds (bias below {threshold_px:g} px at every offset tested, at most "
            f"{worst:.2e} px)")


def _center_circle(target):
    from ..targets import target_from_dict

    r = float(target.radii[0])
    return target_from_dict({"circles": [{"id": "O", "x": 0.0, "y": 0.0, "r": r}]})


# ---------------------------------------------------------------------- seed 001's studies
def _features(target):
    """Feature points on the target: the 5 centres and the 8 outer tangent points of the
    square's edges (tangency is projective, so their images are exact features)."""
    c = {i: target.centers[target.index_of(i)] for i in target.ids}
    r = float(target.radii[0])
    pts = [c[i] for i in "ABCDE"]
    square = np.array([c["A"], c["C"], c["D"], c["E"]])
    mid = square.mean(axis=0)
    for p, q in zip(square, np.roll(square, -1, axis=0)):
        d = (q - p) / np.linalg.norm(q - p)
        n = np.array([d[1], -d[0]])
        if n @ ((p + q) / 2 - mid) < 0:
            n = -n
        pts += [p + r * n, q + r * n]
    return np.array(pts)


def _estimate(points_mm, image_px, camera, R, t, free_focal: bool):
    obj = np.c_[points_mm, np.zeros(len(points_mm))]
    start = CameraModel(camera.width, camera.height, camera.fx, camera.fy, camera.cx,
                        camera.cy, model="pinhole")
    res = bundle_adjust(start, rotation_vector(R)[None], t[None], [obj], [image_px],
                        ("fx",) if free_focal else (), tie_fxfy=True)
    return res.camera.fx, np.degrees(res.rvecs[0]), res.tvecs[0]


def _true_pose():
    from ..demo import origin_scene

    s = origin_scene(RenderSettings(supersample=1))
    return s.pose.R, s.pose.t


def noise_monte_carlo(levels=None, trials: int = 100, seed: int = 0,
                      n_features: int = 13) -> Study:
    """Pixel noise on the feature points (px), the focal length and pose re-estimated in each
    trial; mean and standard deviation of every parameter per noise level."""
    levels = np.round(np.arange(0, 2.01, 0.2), 2) if levels is None else np.asarray(levels)
    cam, target = cumcm_camera(), load_target("cumcm2008")
    R, t = _true_pose()
    pts = _features(target)[:n_features]
    exact = project(cam, np.c_[pts, np.zeros(len(pts))], rotation_vector(R), t)
    rng = np.random.default_rng(seed)
    rows = []
    for s in levels:
        est = []
        for _ in range(trials):
            noisy = exact + rng.normal(0, s, exact.shape)
            f, rv, tv = _estimate(pts, noisy, cam, R, t, free_focal=True)
            est.append([f, *rv, *tv])
        e = np.array(est)
        rows.append((float(s), *[float(v) for v in e.mean(axis=0)],
                     *[float(v) for v in e.std(axis=0)]))
    names = ["f [px]", "r1 [deg]", "r2 [deg]", "r3 [deg]", "tx [mm]", "ty [mm]", "tz [mm]"]
    st = Study("noise", f"Monte Carlo: {trials} trials per noise level, {n_features} feature "
               "points, focal length and pose estimated",
               ["noise [px]", *[f"mean {n}" for n in names], *[f"sd {n}" for n in names]],
               rows, "noise [px]", ["sd f [px]", "sd tz [mm]"],
               "standard deviation (f in px, tz in mm)", logy=False)
    f_mean, f_sd = st.column("mean f [px]"), st.column("sd f [px]")
    z = (f_mean[1:] - cam.fx) / (f_sd[1:] / np.sqrt(trials))
    st.notes.append(f"unknown focal length (true {cam.fx:.0f} px): mean {f_mean[-1]:.1f} px, sd "
                    f"{f_sd[-1]:.1f} px at {levels[-1]} px noise; "
                    f"{linearity_note(st.column('noise [px]'), f_sd)}; mean minus truth within "
                    f"{np.max(np.abs(z)):.1f} standard errors over all levels")
    return st


def linearity_note(x: np.ndarray, y: np.ndarray, tolerance: float = 0.2) -> str:
    """Whether y grows in proportion to x: the least-squares slope through the origin, and
    the largest relative departure from it over the points with x > 0 (within ``tolerance``
    is "about linearly").

    >>> linearity_note(np.array([0.0, 1, 2]), np.array([0.0, 10, 21]))
    'the sd grows about linearly (10.4 px per px of noise, off it by at most 4 %)'
    >>> linearity_note(np.array([1.0, 2, 3]), np.array([1.0, 4, 9]))
    'the sd does not grow linearly (2.6 px per px of noise, off it by up to 61 %)'
    """
    x, y = np.asarray(x, float), np.asarray(y, float)
    use = x > 0
    k = float(np.sum(x[use] * y[use]) / np.sum(x[use] ** 2))
    dev = float(np.max(np.abs(y[use] - k * x[use]) / (k * x[use])))
    if dev <= tolerance:
        return (f"the sd grows about linearly ({k:.1f} px per px of noise, off it by at most "
                f"{100 * dev:.0f} %)")
    return f"the sd does not grow linearly ({k:.1f} px per px of noise, off it by up to " \
           f"{100 * dev:.0f} %)"


def feature_count(counts=(4, 7, 13), noise: float = 0.5, trials: int = 200,
                  seed: int = 0) -> Study:
    """The spread of the estimates against the number of feature points (seed 001: 4, 7, 13):
    4 = the square's corner centres; 7 = the 5 centres and 2 tangent points; 13 = 5 + 8."""
    cam, target = cumcm_camera(), load_target("cumcm2008")
    R, t = _true_pose()
    feats = _features(target)
    rng = np.random.default_rng(seed)
    rows = []
    for n in counts:
        pts = feats[[0, 2, 3, 4]] if n == 4 else feats[:n]
        exact = project(cam, np.c_[pts, np.zeros(len(pts))], rotation_vector(R), t)
        est = []
        for _ in range(trials):
            f, rv, tv = _estimate(pts, exact + rng.normal(0, noise, exact.shape), cam, R, t,
                                  free_focal=False)
            est.append([f, np.linalg.norm(rv - np.degrees(rotation_vector(R))),
                        np.linalg.norm(tv - t)])
        e = np.array(est)
        rows.append((n, float(np.std(e[:, 0])), float(np.sqrt(np.mean(e[:, 1] ** 2))),
                     float(np.sqrt(np.mean(e[:, 2] ** 2)))))
    st = Study("features", f"Pose error against the number of feature points ({noise} px "
               f"noise, {trials} trials, f = 1577 px known)",
               ["points", "sd f [px]", "rotation error RMS [deg]",
                "translation error RMS [mm]"], rows, "points",
               ["rotation error RMS [deg]", "translation error RMS [mm]"],
               "error (rotation in deg, translation in mm)")
    rot = st.column("rotation error RMS [deg]")
    st.notes.append("rotation error " + " / ".join(f"{r:.3f}" for r in rot) + " deg with "
                    + " / ".join(str(c) for c in counts) + " points")
    return st


def lens_sweep(k1s=None, seed: int = 0) -> Study:
    """Centre error by method against the radial distortion k1, the camera known to the
    distortion-aware methods (the demo scene's pose)."""
    k1s = np.linspace(-0.3, 0.1, 5) if k1s is None else np.asarray(k1s)
    base, target = cumcm_camera(), load_target("cumcm2008")
    R, t = _true_pose()
    rows = []
    for k, k1 in enumerate(k1s):
        cam = CameraModel(base.width, base.height, base.fx, base.fy, base.cx, base.cy, 0.0,
                          np.array([k1, 0.0, 0.0, 0.0]), "radial2")
        errs = _detect_errors(target, cam, R, t, _settings(seed + k), use_camera=True)
        blind = _detect_errors(target, cam, R, t, _settings(seed + k), use_camera=False)
        rows.append((float(k1), *[errs[m] for m in METHODS], blind["exact"]))
    return Study("lens", "Centre error against the radial distortion k1 (camera known)",
                 ["k1", *[f"{m} RMS [px]" for m in METHODS], "exact without camera RMS [px]"],
                 rows, "k1", [*[f"{m} RMS [px]" for m in METHODS],
                              "exact without camera RMS [px]"], "centre error [px]", logy=True)


def blur_sweep(sigmas=None, seed: int = 0) -> Study:
    """Centre error by method against the PSF sigma (px), the demo scene's pose."""
    sigmas = np.array([0.0, 0.35, 0.7, 1.0, 1.5, 2.0]) if sigmas is None else sigmas
    cam, target = cumcm_camera(), load_target("cumcm2008")
    R, t = _true_pose()
    rows = []
    for k, s in enumerate(sigmas):
        errs = _detect_errors(target, cam, R, t, _settings(seed + k, blur=float(s)))
        rows.append((float(s), *[errs[m] for m in METHODS]))
    return Study("blur", "Centre error against the blur (Gaussian PSF sigma)",
                 ["psf sigma [px]", *[f"{m} RMS [px]" for m in METHODS]], rows,
                 "psf sigma [px]", [f"{m} RMS [px]" for m in METHODS], "centre error [px]",
                 logy=True)


STUDIES = {
    "distance": distance_sweep,
    "tilt_a": lambda **kw: tilt_sweep(axis="x", **kw),
    "tilt_b": lambda **kw: tilt_sweep(axis="y", **kw),
    "conjecture": lambda **kw: normal_axis_conjecture(),
    "noise": noise_monte_carlo,
    "features": feature_count,
    "lens": lens_sweep,
    "blur": blur_sweep,
}


def _run_study(task) -> Study:
    name, kw = task
    return STUDIES[name](**kw)


def run_studies(names=None, seed: int = 0, quick: bool = False, progress=None,
                jobs: int | None = None) -> list[Study]:
    """Run the named studies (all by default); ``quick`` uses coarser grids and fewer trials
    (the demo's setting). The studies are independent and run in ``jobs`` worker processes
    (default all cores); the results are those of one process."""
    from ..parallel import parallel_map

    names = list(STUDIES) if names is None else list(names)
    unknown = [n for n in names if n not in STUDIES]
    if unknown:
        raise InputError("unknown study: " + ", ".join(unknown) + "; studies are "
                         + ", ".join(STUDIES))
    tasks = []
    for n in names:
        kw = {} if n == "conjecture" else {"seed": seed}
        if quick:
            kw.update({"distance": {"distances": np.geomspace(50, 1400, 12)},
                       "tilt_a": {"angles": np.arange(-85, 86, 17.0)},
                       "tilt_b": {"angles": np.arange(-85, 86, 17.0)},
                       "noise": {"trials": 30}, "features": {"trials": 60},
                       "lens": {"k1s": np.array([-0.3, -0.1, 0.1])},
                       "blur": {"sigmas": np.array([0.0, 0.7, 1.5])}}.get(n, {}))
        tasks.append((n, kw))
    return parallel_map(_run_study, tasks, jobs, progress, [f"study {n}" for n in names],
                        preload=["circlecal.simulate.studies"])


def write_studies(studies: list[Study], out) -> list:
    """Write each study's CSV and PNG plot into the existing folder ``out``; returns the
    paths, all written or none."""
    from pathlib import Path

    from ..io import write_files
    from ..report import plots

    out = Path(out)
    if not out.is_dir():
        raise InputError(f"output folder {out} does not exist")
    files = {}
    for st in studies:
        files[out / f"{st.name}.csv"] = st.csv()
        files[out / f"{st.name}.png"] = plots.study_plot(st)
    write_files(files)
    return list(files)
