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
from .simulate.render import Rendering, RenderSettings, render
from .targets import Target, load_target

#: Published tangent-construction centres (forum post madio.net thread-17736, 2008),
#: MATLAB 1-based pixel indices.
PUBLISHED_TANGENT_1BASED = {
    "A": (323.22, 189.90), "B": (423.28, 197.35), "C": (640.15, 213.51),
    "D": (582.97, 503.24), "E": (284.94, 502.09),
}
#: The problem's image distance (px) and pixel pitch (px per mm).
IMAGE_DISTANCE_PX = 1577.0
PX_PER_MM = 3.78


def cumcm_camera() -> CameraModel:
    """The origin problem's camera: 1024 x 768, f = 1577 px, principal point at the centre."""
    return CameraModel(1024, 768, IMAGE_DISTANCE_PX, IMAGE_DISTANCE_PX, 511.5, 383.5,
                       model="pinhole")


def published_tangent_px() -> dict[str, np.ndarray]:
    """The published tangent centres in our 0-based pixel convention."""
    return {k: np.array(v) - 1.0 for k, v in PUBLISHED_TANGENT_1BASED.items()}


def problem_frame_mm(uv: np.ndarray, camera: CameraModel) -> np.ndarray:
    """Pixels to the origin problem's frame: mm, origin at the optical centre, x right, y up,
    image plane at z = -f (f = image distance in mm)."""
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    x = (uv[:, 0] - camera.cx) / PX_PER_MM
    y = -(uv[:, 1] - camera.cy) / PX_PER_MM
    return np.stack([x, y, np.full(len(x), -camera.fx / PX_PER_MM)], axis=1)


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
