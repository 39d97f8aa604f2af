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

from .calibration.pose import PoseEstimate, solve_pose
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

    @property
    def distance_mm(self) -> float:
        """Distance from the camera to the target's origin (circle A), mm."""
        return float(np.linalg.norm(self.pose.t))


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


#: Seed 000's published centres (MATLAB 1-based): model 1 (conic centres) and model 2
#: (common tangents).
SEED000_MODEL1_1BASED = {"A": (322.89682, 189.61023), "B": (423.00273, 197.06280),
                         "C": (639.91289, 213.26380), "D": (582.75218, 503.07979),
                         "E": (284.67960, 501.87983)}
#: Seed 001's centres (its Table 1): integer pixels read with ACDSee, pixel base not stated;
#: shown as published.
SEED001_PX = {"A": (331.0, 193.0), "B": (422.0, 195.0), "C": (635.0, 199.0), "D": (585.0, 504.0),
              "E": (281.0, 497.0)}
SEED000_MODEL2_1BASED = {"A": (323.30371, 189.87734), "B": (423.29359, 197.51240),
                         "C": (640.08497, 213.70159), "D": (582.23246, 503.31215),
                         "E": (285.03296, 502.26962)}


def detection_table(scene: DemoScene) -> str:
    """Every centre method on the rendered scene, against the renderer's truth."""
    from .centers import METHODS
    from .detection.pipeline import detect_target, reestimate

    truth = {c["id"]: np.array(c["center_px"]) for c in scene.rendering.truth}
    lines = ["method         RMS error px   max error px   (rendered scene, vs truth)"]
    det = detect_target(scene.rendering.image, scene.target)
    for m in METHODS:
        est = reestimate(det, scene.target, m)
        err = np.array([np.linalg.norm(c - truth[i]) for i, c in zip(est.ids, est.centers)])
        lines.append(f"{m:<14} {np.sqrt(np.mean(err**2)):12.4f}   {err.max():12.4f}")
    return "\n".join(lines)


#: Two centre sets "agree" when their RMS difference is below this (px); the published values
#: are given to 0.01 px and the problem image is a JPEG, so closer agreement is not expected.
AGREE_PX = 0.2


def agreement_note(ours: str, theirs: str, difference_px: np.ndarray,
                   threshold_px: float = AGREE_PX) -> str:
    """One sentence comparing two centre sets from their per-circle differences (px): whether
    they agree within ``threshold_px`` (RMS), with the numbers.

    >>> agreement_note("exact", "the forum", np.array([0.02, 0.04]))
    'exact agrees with the forum within 0.2 px: RMS 0.032 px, max 0.040 px'
    >>> agreement_note("exact", "the forum", np.array([0.5, 0.1]))
    'exact differs from the forum by more than 0.2 px: RMS 0.361 px, max 0.500 px'
    """
    d = np.asarray(difference_px, float)
    rms, worst = float(np.sqrt(np.mean(d**2))), float(np.max(d))
    verb = f"agrees with {theirs} within" if rms < threshold_px else \
        f"differs from {theirs} by more than"
    return f"{ours} {verb} {threshold_px:g} px: RMS {rms:.3f} px, max {worst:.3f} px"


@dataclass(frozen=True)
class ProblemImage:
    """Every centre method on the problem's own image beside the published values.

    Attributes
    ----------
    table : text table, 0-based pixels
    notes : sentences comparing our methods with the published ones, computed
    centers : method -> {id: (x, y)} (ours, 0-based px)
    """

    table: str
    notes: list[str]
    centers: dict


def problem_image(path: Path | None = None) -> ProblemImage:
    """Every centre method on the problem's own image (shipped with circlecal) beside the
    published values, 0-based pixels."""
    from .centers import METHODS
    from .datasets import problem_image as shipped
    from .detection.pipeline import detect_target, reestimate
    from .io import read_image

    img = read_image(path or shipped())
    target = load_target("cumcm2008")
    det = detect_target(img, target)
    cols = {m: reestimate(det, target, m) for m in METHODS}
    ours = {m: {i: c for i, c in zip(e.ids, e.centers)} for m, e in cols.items()}
    pub = published_tangent_px()
    s1 = {k: np.array(v) - 1 for k, v in SEED000_MODEL1_1BASED.items()}
    s2 = {k: np.array(v) - 1 for k, v in SEED000_MODEL2_1BASED.items()}
    head = "id  " + "".join(f"{m:>20}" for m in METHODS) + \
        f"{'seed000 m1':>20}{'seed000 m2':>20}{'forum tangent':>20}{'seed001':>20}"
    lines = [head]
    for cid in target.ids:
        row = f"{cid:<4}"
        for m in METHODS:
            c = ours[m][cid]
            row += f"  ({c[0]:7.2f},{c[1]:7.2f})"
        for ref in (s1, s2, pub, SEED001_PX):
            row += f"  ({ref[cid][0]:7.2f},{ref[cid][1]:7.2f})"
        lines.append(row)

    def diff(m, ref):
        return np.array([np.linalg.norm(ours[m][i] - np.asarray(ref[i])) for i in target.ids])

    notes = [agreement_note("conic-center", "seed 000's model 1 (the same method)",
                            diff("conic-center", s1)),
             agreement_note("exact", "the forum's tangent solution", diff("exact", pub)),
             agreement_note("tangent", "the forum's tangent solution", diff("tangent", pub))]
    return ProblemImage("\n".join(lines), notes, ours)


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
    from .calibration.mono import CalibrationView
    from .calibration.observations import bias_free_centers
    from .calibration.stereo import calibrate_rig
    from .detection.pipeline import detect_target
    from .rotations import axis_angle_matrix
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
    cr = bias_free_centers(cam, *rig.right_poses(rv, tv), [views[1].edge_points],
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


def centers_by_method(img: np.ndarray, target: Target, camera: CameraModel) -> dict:
    """Every method's centres of one image: method -> {id: (px (2,), problem-frame mm (3,))}."""
    from .centers import METHODS
    from .cumcm import problem_frame_mm
    from .detection.pipeline import detect_target, reestimate

    det = detect_target(img, target)
    out = {}
    for m in METHODS:
        est = reestimate(det, target, m)
        mm = problem_frame_mm(est.centers, camera)
        out[m] = {i: (c, q) for i, c, q in zip(est.ids, est.centers, mm)}
    return out


def demo_report(scene: DemoScene, t4: Task4Result, studies: list, timings: dict,
                real: ProblemImage) -> str:
    """The origin problem's four tasks as one self-contained HTML page."""
    from .centers import METHODS
    from .cumcm import problem_frame_mm
    from .report import plots
    from .report.html import Page

    page = Page("circlecal: the origin problem (CUMCM 2008 A), solved")
    page.p("Camera: 1024x768, image distance 1577 px, 3.78 px per mm, principal point at the "
           "image centre. Target: a 100 mm square A-C-D-E of circles of radius 12 mm, and B on "
           "AC 30 mm from A. The problem frame: origin at the optical centre, x right, y up, "
           "image plane at z = -f (mm).")
    page.h2("Tasks 1 and 2: the images of the circle centres")
    page.p("Model: a circle images as an ellipse, but the ellipse's centre is not the image of "
           "the circle's centre. circlecal fits each ellipse to sub-pixel edge points, then "
           "finds the centre image exactly: as the pole of the plane's vanishing line with "
           "respect to each ellipse (exact, pole-polar), from the common tangents of ellipse "
           "pairs (tangent, seed 000 model 2), or from one homography fitted to all edges "
           "(homography). The ellipse centre itself (conic-center, seed 000 model 1) is the "
           "biased baseline.")
    page.image(plots.image(scene.rendering.image, "rendered scene (ground truth known)"),
               "The rendered scene: the pose solved from the published tangent centres, "
               "rendered with blur 0.7 px and noise 1 grey level.")
    truth = {c["id"]: np.array(c["center_px"]) for c in scene.rendering.truth}
    found = centers_by_method(scene.rendering.image, scene.target, scene.camera)
    header = ["circle", "true x [px]", "true y [px]", "exact x", "exact y",
              "conic-center x", "conic-center y", *[f"{m} error [px]" for m in METHODS]]
    rows = []
    for cid in scene.target.ids:
        ex, cc = found["exact"][cid][0], found["conic-center"][cid][0]
        rows.append([cid, *map(float, truth[cid]), *map(float, ex), *map(float, cc),
                     *[float(np.linalg.norm(found[m][cid][0] - truth[cid])) for m in METHODS]])
    page.table(header, rows)
    mm_rows = []
    for cid in scene.target.ids:
        tmm = problem_frame_mm(truth[cid][None], scene.camera)[0]
        r = [cid, f"({tmm[0]:.4f}, {tmm[1]:.4f}, {tmm[2]:.2f})"]
        for m in ("exact", "conic-center"):
            q = found[m][cid][1]
            r.append(f"({q[0]:.4f}, {q[1]:.4f}, {q[2]:.2f})")
        mm_rows.append(r)
    page.h3("The same centres in the problem frame (mm)")
    page.table(["circle", "true", "exact", "conic-center"], mm_rows)
    page.h3("The problem's own image")
    page.p("0-based pixels; the published values of seed 000 and the forum (MATLAB, "
           "1-based) are shifted by -1; seed 001's integer readings are shown as published "
           "(its pixel base is not stated; its method read the feature points by hand). "
           + "; ".join(real.notes) + ".")
    page.pre(real.table)
    page.h2("Task 3: accuracy and stability (validation studies)")
    page.p("Each study is reproducible from its seed; the CSV files are beside this page in "
           "studies/. Rendered errors are RMS over the five circles against the renderer's "
           "exact truth.")
    for st in studies:
        page.h3(st.title)
        page.image(plots.study_plot(st), st.title)
        for n in st.notes:
            page.p(n, cls="note")
    page.h2("Task 4: two fixed cameras")
    page.p("A second camera with the same image distance sits 150 mm to the right of the "
           "problem's camera, turned towards the target; each camera sees the target once. "
           "Each camera's pose of the target follows from its bias-free centres (f known); "
           "their composition gives R = R_r R_l^T, T = t_r - R t_l (seed 000), refined jointly. "
           "The circle centres are then triangulated (Lindstrom's optimal method).")
    page.pre(task4_table(t4))
    page.image(plots.image(t4.right_image, "the second camera's view"),
               "The second camera's rendered view.")
    page.h2("Timings")
    page.table(["stage", "seconds"], [[k, float(v)] for k, v in timings.items()])
    return page.render()


@dataclass(frozen=True)
class DemoRun:
    """The origin problem's four tasks, solved (:func:`run_demo`).

    Attributes
    ----------
    scene : the rendered scene (tasks 1-2); real : the problem's own image (task 2)
    truth, detection : text tables of the true centres and of every method's error
    task4 : the two-camera rig; studies : the validation studies (task 3)
    files : every file written, in ``out``; timings : seconds per task
    """

    scene: DemoScene
    real: ProblemImage
    truth: str
    detection: str
    task4: Task4Result
    studies: list
    files: list[Path]
    timings: dict


def run_demo(out: Path, seed: int = 0, full: bool = False, progress=None) -> DemoRun:
    """Solve the origin problem's four tasks and write the report (``out/index.html``), the
    rendered images, the truth and the studies' CSV files and plots into ``out``."""
    import time

    from .io import encode_image, write_files
    from .report import plots
    from .simulate.studies import run_studies

    report = progress or (lambda label, fraction: None)
    out = Path(out)
    timings = {}
    t0 = time.perf_counter()
    report("rendering the scene", 0.0)
    scene = origin_scene()
    files = write_scene(scene, out)
    tables = (truth_table(scene), detection_table(scene))
    real = problem_image()
    timings["tasks 1-2: render and detect"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    report("task 4: second camera", 0.1)
    t4 = task4_rig(scene)
    timings["task 4: second camera, rig, triangulation"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    studies = run_studies(seed=seed, quick=not full,
                          progress=lambda label, f: report(label, 0.2 + 0.75 * f))
    timings["task 3: validation studies"] = time.perf_counter() - t1
    files[out / "cumcm2008_right.png"] = encode_image(t4.right_image, ".png")
    for st in studies:
        files[out / "studies" / f"{st.name}.csv"] = st.csv()
        files[out / "studies" / f"{st.name}.png"] = plots.study_plot(st)
    timings["total"] = time.perf_counter() - t0
    files[out / "index.html"] = demo_report(scene, t4, studies, timings, real)
    (out / "studies").mkdir(parents=True, exist_ok=True)
    write_files(files)
    return DemoRun(scene, real, *tables, t4, studies, list(files), timings)
