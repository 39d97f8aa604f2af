"""Random but reproducible views of a target, for benchmarks, tests and studies.

A view is the look-at pose of :func:`~circlecal.simulate.poses.look_at_pose` (distance, tilt
about a random in-plane axis, roll) followed by a small pan and tilt of the camera, which puts
the target off the image centre, where the perspective bias of a circle's image is largest.
Views are redrawn until every circle is fully inside the image.
"""

from __future__ import annotations

import numpy as np

from ..camera import CameraModel
from ..errors import InputError
from ..rotations import axis_angle_matrix
from ..targets import Target
from .poses import look_at_pose
from .render import circle_truth


def all_visible(target: Target, camera: CameraModel, R: np.ndarray, t: np.ndarray,
                margin_px: float = 4.0) -> bool:
    """True when every circle's image lies inside the image, ``margin_px`` from the border."""
    W, H = camera.size
    for rec in circle_truth(target, camera, R, t, boundary_samples=72):
        if rec["visibility"] != "full":
            return False
        e = rec["ellipse_ideal"]
        if e is None:
            return False
        c, a = np.asarray(rec["center_px"]), e["axes_px"][0]
        if c[0] - a < margin_px or c[1] - a < margin_px or c[0] + a > W - 1 - margin_px or \
                c[1] + a > H - 1 - margin_px:
            return False
    return True


def random_view(target: Target, camera: CameraModel, distance: float, tilt_deg: float,
                rng: np.random.Generator, max_roll_deg: float = 30.0,
                max_pan_deg: float = 10.0, tries: int = 200,
                tilt_axis_deg: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A pose at ``distance`` mm (to the target's centre) and ``tilt_deg`` with the whole target
    in view.

    The tilt axis is ``tilt_axis_deg``, or uniform in [0, 360) degrees; the roll uniform in
    +-``max_roll_deg``; the camera then turns by up to ``max_pan_deg`` about its own x and y
    axes. Pan and roll shrink when the target would not fit.

    Raises
    ------
    InputError when the target cannot be fitted into the image at this distance.
    """
    center = target.centers.mean(axis=0)
    for k in range(tries):
        shrink = 1.0 - k / tries
        axis = rng.uniform(0.0, 360.0) if tilt_axis_deg is None else tilt_axis_deg
        roll = rng.uniform(-max_roll_deg, max_roll_deg) * shrink
        R, t = look_at_pose(distance, tilt_deg, axis, roll, look_at=tuple(center))
        pan = np.radians(rng.uniform(-max_pan_deg, max_pan_deg, 2) * shrink)
        turn = axis_angle_matrix(np.array([1.0, 0, 0]), pan[0]) @ \
            axis_angle_matrix(np.array([0, 1.0, 0]), pan[1])
        R, t = turn @ R, turn @ t
        if all_visible(target, camera, R, t):
            return R, t
    raise InputError(f"the target does not fit into the image at {distance} mm, "
                     f"tilt {tilt_deg} degrees")


def calibration_views(target: Target, camera: CameraModel, count: int,
                      distance_mm: tuple[float, float], tilt_deg: tuple[float, float],
                      rng: np.random.Generator, max_roll_deg: float = 30.0,
                      max_pan_deg: float = 12.0) -> list[tuple[np.ndarray, np.ndarray]]:
    """Poses for a calibration set: distances and tilts uniform in their ranges, tilt axes
    spread evenly around the circle (so the views constrain every direction), the target fully
    in view in each."""
    out = []
    axes = (np.arange(count) * 360.0 / count + rng.uniform(0, 360)) % 360
    for k in range(count):
        d = rng.uniform(*distance_mm)
        tilt = rng.uniform(*tilt_deg)
        for _ in range(50):
            try:
                R, t = random_view(target, camera, d, tilt, rng, max_roll_deg, max_pan_deg,
                                   tries=60, tilt_axis_deg=axes[k])
                break
            except InputError:
                d *= 1.05  # too close for the whole target: step back
        else:
            raise InputError(f"cannot fit the target into the image at {d:.0f} mm")
        out.append((R, t))
    return out


def edge_of_field_view(target: Target, camera: CameraModel, rng: np.random.Generator,
                       max_tilt_deg: float = 60.0, reach: tuple[float, float] = (0.45, 0.9),
                       tries: int = 400, min_minor_px: float = 0.0
                       ) -> tuple[np.ndarray, np.ndarray]:
    """A view with the target far off the optical axis, towards the image's edge, where a
    wide lens bends the grid most (every circle still fully in view).

    A direction in the image is drawn, and the field angle of the image's border that way
    (the ray of the border pixel); the target's centre is put at ``reach`` (a range of
    fractions) of that angle, tilted by up to ``max_tilt_deg`` about a random axis and
    rolled at random, as close as its angular size allows: its half-diagonal then subtends
    the rest of the angle to the border, or less (within 2.5 half-diagonals); the tilt is
    drawn from the upper half of its range. ``min_minor_px``: every circle's image at least
    this wide (its fitted ellipse's smaller semi-axis): a wide lens's edge flattens a tilted
    board's circles to slivers.

    Raises
    ------
    InputError when no such view keeps every circle in the image.
    """
    from ..camera import unproject

    center = target.centers.mean(axis=0)
    lo, hi = target.centers.min(axis=0), target.centers.max(axis=0)
    half_diagonal = 0.5 * float(np.hypot(*(hi - lo))) + float(target.radii.max())
    W, H = camera.size
    for _ in range(tries):
        phi = rng.uniform(0.0, 2 * np.pi)
        # the border pixel in direction phi from the principal point, and its field angle
        d = np.array([np.cos(phi), np.sin(phi)])
        with np.errstate(divide="ignore"):
            steps = [(W - 1 - camera.cx) / d[0] if d[0] > 0 else -camera.cx / d[0]
                     if d[0] < 0 else np.inf,
                     (H - 1 - camera.cy) / d[1] if d[1] > 0 else -camera.cy / d[1]
                     if d[1] < 0 else np.inf]
        border = np.array([camera.cx, camera.cy]) + min(steps) * d
        ray, ok = unproject(camera, border[None])
        if not ok[0]:
            continue
        edge = float(np.arccos(np.clip(ray[0, 2], -1, 1)))
        alpha = rng.uniform(*reach) * edge
        room = edge - alpha
        if room <= 0.02:
            continue
        # as close as the angle left to the border allows (or closer: a tilted board and a
        # fisheye's compression at the edge let it come nearer), and never so far that the
        # board shrinks to a few pixels beside the border
        distance = min(half_diagonal / np.tan(min(room, 1.4)) * rng.uniform(0.3, 1.0),
                       half_diagonal * rng.uniform(0.5, 2.5))
        R, t = look_at_pose(distance, rng.uniform(0.5, 1.0) * max_tilt_deg, rng.uniform(0, 360),
                            rng.uniform(-180, 180), look_at=tuple(center))
        # turn the camera so that the target's centre lies alpha off the axis towards phi
        axis = np.array([-np.sin(phi), np.cos(phi), 0.0])
        turn = axis_angle_matrix(axis, alpha)
        R, t = turn @ R, turn @ t
        if all_visible(target, camera, R, t) and (
                min_minor_px <= 0 or _smallest_minor(target, camera, R, t) >= min_minor_px):
            return R, t
    raise InputError("the target does not fit into the image off the axis")


def outline_minor(points: np.ndarray) -> float:
    """The smaller semi-axis (px) of the ellipse fitted to a circle's outline points through
    the lens (e.g. one set of :func:`exact_edge_points`)."""
    import cv2

    return 0.5 * min(cv2.fitEllipse(np.asarray(points, np.float32))[1])


def _smallest_minor(target: Target, camera: CameraModel, R, t) -> float:
    """The smallest :func:`outline_minor` of the target's circles at this pose."""
    return min(outline_minor(p) for p in exact_edge_points(target, camera, R, t, 72))


def fisheye_camera(fov_deg: float, width: int = 1280, height: int = 960,
                   coefficients=(0.05, -0.02, 0.004, -0.001)) -> CameraModel:
    """A Kannala-Brandt camera whose diagonal field is ``fov_deg``: the focal length puts
    the angle ``fov / 2`` at the image's corner, ``f = r_corner / theta_d(fov / 2)``."""
    k = np.asarray(coefficients, float)
    theta = np.radians(fov_deg / 2)
    f = 0.5 * float(np.hypot(width, height)) / (theta * (1 + k @ theta ** np.array([2, 4, 6, 8])))
    dist = np.zeros(8)
    dist[[0, 1, 4, 5]] = k
    return CameraModel(width, height, f, f, (width - 1) / 2, (height - 1) / 2, 0, dist,
                       "fisheye")


#: A thermal camera (640x512) with a strong barrel lens, and the heated plate it sees: a 4x3
#: grid of large dark dots of 90 mm pitch (see :func:`thermal_scene`).
THERMAL_CAMERA = CameraModel(640, 512, 420, 420, 321.0, 255.0, 0,
                             np.array([-0.45, 0.22, 0.0008, -0.0005, -0.06, 0, 0, 0]),
                             "brown5")
THERMAL_GRID = {"rows": 3, "cols": 4, "spacing": 90, "radius": 22, "layout": "symmetric"}


def thermal_scene(rng: np.random.Generator, unbent: bool = False):
    """A thermal-like view: the heated plate of :data:`THERMAL_GRID` at 500-900 mm, tilted
    up to 50 degrees, through :data:`THERMAL_CAMERA` (``unbent``: the same camera without
    its distortion), rendered as a thermal image is: 25-45 grey levels between plate and
    dots, a blur of 1.5-3 px, noise of 1.5-3 levels, 35 % vignetting and a gradient, and the
    cold room around the plate dark.

    Returns
    -------
    target, camera, R, t, settings (:class:`~.render.RenderSettings`), surroundings
    """
    from ..targets import target_from_dict
    from .render import RenderSettings
    from .surroundings import framed_board

    target = target_from_dict({"grid": THERMAL_GRID})
    R, t = random_view(target, THERMAL_CAMERA, rng.uniform(500, 900), rng.uniform(0, 50), rng,
                       max_roll_deg=40, max_pan_deg=25)
    camera = THERMAL_CAMERA.without_distortion() if unbent else THERMAL_CAMERA
    paper = float(rng.uniform(90, 160))
    settings = RenderSettings(psf_sigma=float(rng.uniform(1.5, 3.0)), paper=paper,
                              ink=paper - float(rng.uniform(25, 45)),
                              read_noise=float(rng.uniform(1.5, 3)), vignetting=0.35,
                              gradient=(0.2, -0.1), supersample=4,
                              seed=int(rng.integers(0, 2**31)))
    return target, camera, R, t, settings, framed_board(target, 40,
                                                         surround=float(rng.uniform(30, 70)))


def exact_edge_points(target: Target, camera: CameraModel, R: np.ndarray, t: np.ndarray,
                      per_circle: int = 90, noise_px: float = 0.0,
                      rng: np.random.Generator | None = None, board=None) -> list[np.ndarray]:
    """Points of every circle's exact image boundary (through the lens), in pixels.

    The analytic counterpart of detected edge points, for tests and studies that need no
    rendering: ``per_circle`` points evenly spaced around each circle on the target, projected
    with the camera's full model, plus optional Gaussian noise (px). ``board`` (a
    :class:`~circlecal.calibration.board.BoardShape`) lifts the points to its surface.
    """
    from ..camera import project
    from ..rotations import rotation_vector

    ang = np.linspace(0, 2 * np.pi, per_circle, endpoint=False)
    ring = np.column_stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)])
    rvec = rotation_vector(R)
    out = []
    for c, r in zip(target.centers, target.radii):
        X = np.array([c[0], c[1], 0.0]) + r * ring
        pts = project(camera, X if board is None else board.on_surface(X), rvec, t)
        if noise_px > 0:
            pts = pts + (rng or np.random.default_rng(0)).normal(0, noise_px, pts.shape)
        out.append(pts)
    return out


def rig_views(target: Target, left: CameraModel, right: CameraModel, R: np.ndarray,
              T: np.ndarray, count: int, distance_mm: tuple[float, float],
              tilt_deg: tuple[float, float], rng: np.random.Generator, tries: int = 400
              ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Target poses (in the left camera's frame) fully visible in both cameras of a rig
    ``X_right = R X_left + T``."""
    out = []
    for _ in range(tries):
        if len(out) == count:
            return out
        d = rng.uniform(*distance_mm)
        tilt = rng.uniform(*tilt_deg)
        try:
            Rv, tv = random_view(target, left, d, tilt, rng, tries=20)
        except InputError:
            continue
        if all_visible(target, right, R @ Rv, R @ tv + T):
            out.append((Rv, tv))
    raise InputError("could not place the target in view of both cameras")
