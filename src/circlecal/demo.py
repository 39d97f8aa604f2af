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
