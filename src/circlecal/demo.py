"""The origin problem's scene (CUMCM 2008 A), rendered with its ground truth.

The problem gives a 1024 x 768 image of the ``cumcm2008`` target, an image distance of 1577 px
and no pose. We recover a pose from the published tangent-construction centres (a forum post
of 2008, the cleanest published estimate of the true centre images), render the scene with
our ground-truth renderer, and tabulate the true centres, the ellipse centres and the
perspective bias between them: the error every ellipse-centre method makes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .calibrate.pose import PoseEstimate, solve_pose
from .camera import CameraModel
from .cumcm import cumcm_camera, published_tangent_px
from .simulate.render import Rendering, RenderSettings, render
from .targets import Target, load_target


@dataclass(frozen=True)
class DemoScene:
    target: Target
    camera: CameraModel
    pose: PoseEstimate
    settings: RenderSettings
    rendering: Rendering


def origin_scene(settings: RenderSettings | None = None) -> DemoScene:
    """Solve the pose from the published centres and render the origin problem's scene.

    The default rendering matches the problem's figure: grey 220 paper, grey 25 ink, with a
    mild blur (0.7 px) and noise (1 grey level) of a real camera.
    """
    target = load_target("cumcm2008")
    camera = cumcm_camera()
    pub = published_tangent_px()
    image_pts = np.array([pub[i] for i in target.ids])
    pose = solve_pose(camera, target.points3d, image_pts)
    settings = settings or RenderSettings(paper=220.0, ink=25.0, psf_sigma=0.7, read_noise=1.0,
                                          seed=2008)
    rendering = render(target, camera, pose.R, pose.t, settings)
    return DemoScene(target, camera, pose, settings, rendering)


def truth_table(scene: DemoScene) -> str:
    """Text table: published centre, true centre, its difference, ellipse centre and bias."""
    pub = published_tangent_px()
    lines = [
        "circle  published tangent (0-based)   true centre image      diff px   "
        "ellipse centre           bias px (|b|)",
    ]
    for rec in scene.rendering.truth:
        cid = rec["id"]
        c = np.array(rec["center_px"])
        e = np.array(rec["ellipse_center_px"])
        b = np.array(rec["bias_px"])
        p = pub[cid]
        lines.append(
            f"{cid:>6}  ({p[0]:8.2f}, {p[1]:8.2f})          ({c[0]:8.3f}, {c[1]:8.3f})  "
            f"{np.linalg.norm(c - p):7.3f}   ({e[0]:8.3f}, {e[1]:8.3f})  "
            f"({b[0]:+.3f}, {b[1]:+.3f}) {np.linalg.norm(b):.3f}")
    return "\n".join(lines)


def write_scene(scene: DemoScene, out_dir: Path) -> dict[Path, bytes | str]:
    """The files of the scene: image, truth, camera and pose (not yet written)."""
    from .io import encode_image, json_dumps

    out_dir = Path(out_dir)
    truth = scene.rendering.truth_document(scene.target, scene.camera, scene.settings)
    return {
        out_dir / "cumcm2008_render.png": encode_image(scene.rendering.image, "x.png"),
        out_dir / "cumcm2008_truth.json": json_dumps(truth),
        out_dir / "cumcm2008_camera.json": json_dumps(scene.camera.to_dict()),
        out_dir / "cumcm2008_pose.json": json_dumps({"R": scene.pose.R, "t": scene.pose.t}),
    }


#: The origin problem's image, when ../shared/data is beside the checkout.
PROBLEM_IMAGE = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "cumcm2008a" \
    / "cumcm2008a.jpg"
#: Seed 000's published centres (MATLAB 1-based): model 1 (conic centres) and model 2
#: (common tangents).
SEED000_MODEL1_1BASED = {"A": (322.89682, 189.61023), "B": (423.00273, 197.06280),
                         "C": (639.91289, 213.26380), "D": (582.75218, 503.07979),
                         "E": (284.67960, 501.87983)}
SEED000_MODEL2_1BASED = {"A": (323.30371, 189.87734), "B": (423.29359, 197.51240),
                         "C": (640.08497, 213.70159), "D": (582.23246, 503.31215),
                         "E": (285.03296, 502.26962)}


def detection_table(scene: DemoScene) -> str:
    """Every centre method on the rendered scene, against the renderer's truth."""
    from .centers import METHODS
    from .detect.pipeline import detect_target, reestimate

    truth = {c["id"]: np.array(c["center_px"]) for c in scene.rendering.truth}
    lines = ["method         RMS error px   max error px   (rendered scene, vs truth)"]
    det = detect_target(scene.rendering.image, scene.target)
    for m in METHODS:
        est = reestimate(det, scene.target, m)
        err = np.array([np.linalg.norm(c - truth[i]) for i, c in zip(est.ids, est.centers)])
        lines.append(f"{m:<14} {np.sqrt(np.mean(err**2)):12.4f}   {err.max():12.4f}")
    return "\n".join(lines)


def problem_image_table(path: Path = PROBLEM_IMAGE) -> str | None:
    """Every centre method on the problem's own image beside the published values, 0-based."""
    from .centers import METHODS
    from .detect.pipeline import detect_target, reestimate
    from .io import read_image

    if not Path(path).is_file():
        return None
    img = read_image(path)
    target = load_target("cumcm2008")
    det = detect_target(img, target)
    cols = {m: reestimate(det, target, m) for m in METHODS}
    pub = published_tangent_px()
    s1 = {k: np.array(v) - 1 for k, v in SEED000_MODEL1_1BASED.items()}
    s2 = {k: np.array(v) - 1 for k, v in SEED000_MODEL2_1BASED.items()}
    head = "id  " + "".join(f"{m:>20}" for m in METHODS) + \
        f"{'seed000 m1':>20}{'seed000 m2':>20}{'forum tangent':>20}"
    lines = [head]
    for cid in target.ids:
        row = f"{cid:<4}"
        for m in METHODS:
            c = cols[m].centers[cols[m].ids.index(cid)]
            row += f"  ({c[0]:7.2f},{c[1]:7.2f})"
        for ref in (s1, s2, pub):
            row += f"  ({ref[cid][0]:7.2f},{ref[cid][1]:7.2f})"
        lines.append(row)
    return "\n".join(lines)


@dataclass(frozen=True)
class Task4Result:
    """Task 4: the relative pose of two fixed cameras from one view of the target each."""

    R_true: np.ndarray
    T_true: np.ndarray
    estimates: dict  # method -> (R, T)
    points_true: np.ndarray  # (5, 3) circle centres, left frame, mm
    points: np.ndarray  # triangulated from the detected centres
    right_image: np.ndarray


def task4_rig(scene: DemoScene, baseline_mm: float = 150.0) -> Task4Result:
    """A second camera (the same f = 1577 px), ``baseline_mm`` to the right of the problem's
    camera and turned to look at the target, sees the target once; both views are detected and
    the rig is recovered by composition (seed 000) and by the joint adjustment.

    The rig convention is ``X_right = R X_left + T``.
    """
    from .calibrate.mono import CalibrationView
    from .calibrate.observations import bias_free_centers
    from .calibrate.stereo import calibrate_rig
    from .detect.pipeline import detect_target
    from .rotations import axis_angle_matrix, rotation_matrix, rotation_vector
    from .triangulate import locate

    cam, target = scene.camera, scene.target
    C_r = np.array([baseline_mm, 0.0, 0.0])
    d = scene.pose.t - C_r  # the target's centre as the right camera sees it
    R = axis_angle_matrix(np.array([0.0, 1.0, 0.0]), np.arctan2(-d[0], d[2]))
    T = -R @ C_r
    right = render(target, cam, R @ scene.pose.R, R @ scene.pose.t + T, scene.settings)
    views = []
    for img in (scene.rendering.image, right.image):
        det = detect_target(img, target)
        views.append(CalibrationView.from_detection("cumcm2008", det, target))
    est = {}
    for method in ("composition", "joint"):
        res = calibrate_rig(cam, cam, [tuple(views)], method=method)
        est[method] = (res.rig.R, res.rig.T)
    rig = res.rig
    # centres, bias-free under the joint solution's poses, then triangulated
    rv, tv = res.rvecs[0], res.tvecs[0]
    cl = bias_free_centers(cam, rv[None], tv[None], [views[0].edge_points],
                           [views[0].edge_weights])[0][0]
    cr = bias_free_centers(cam, rotation_vector(rig.R @ rotation_matrix(rv))[None],
                           (rig.R @ tv + rig.T)[None], [views[1].edge_points],
                           [views[1].edge_weights])[0][0]
    pts = locate(rig, cl, cr).points
    truth = target.points3d @ scene.pose.R.T + scene.pose.t
    return Task4Result(R, T, est, truth, pts, right.image)


def task4_table(t4: Task4Result) -> str:
    """Text: each method's rig against the truth, then the triangulated centres."""
    from .rotations import rotation_angle_deg

    angle = rotation_angle_deg(t4.R_true)
    lines = [f"true rig: R = {angle:.3f} deg about y, T = ({t4.T_true[0]:.2f}, "
             f"{t4.T_true[1]:.2f}, {t4.T_true[2]:.2f}) mm",
             "method        rotation error deg   translation error mm   T estimated (mm)"]
    for m, (R, T) in t4.estimates.items():
        lines.append(f"{m:<13} {rotation_angle_deg(R @ t4.R_true.T):18.5f}   "
                     f"{np.linalg.norm(T - t4.T_true):20.4f}   ({T[0]:.3f}, {T[1]:.3f}, "
                     f"{T[2]:.3f})")
    lines.append("triangulated circle centres (left camera frame, mm) vs truth:")
    for cid, p, q in zip("ABCDE", t4.points, t4.points_true):
        lines.append(f"  {cid}  ({p[0]:9.3f}, {p[1]:9.3f}, {p[2]:9.3f})   true ({q[0]:9.3f}, "
                     f"{q[1]:9.3f}, {q[2]:9.3f})   error {np.linalg.norm(p - q):.4f}")
    return "\n".join(lines)
