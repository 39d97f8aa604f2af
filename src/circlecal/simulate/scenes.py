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
                max_pan_deg: float = 10.0, tries: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """A pose at ``distance`` mm (to the target's centre) and ``tilt_deg`` with the whole target
    in view.

    The tilt axis is uniform in [0, 360) degrees, the roll uniform in +-``max_roll_deg``; the
    camera then turns by up to ``max_pan_deg`` about its own x and y axes. Pan and roll shrink
    when the target would not fit.

    Raises
    ------
    InputError when the target cannot be fitted into the image at this distance.
    """
    centre = target.centers.mean(axis=0)
    for k in range(tries):
        shrink = 1.0 - k / tries
        axis = rng.uniform(0.0, 360.0)
        roll = rng.uniform(-max_roll_deg, max_roll_deg) * shrink
        R, t = look_at_pose(distance, tilt_deg, axis, roll, look_at=tuple(centre))
        pan = np.radians(rng.uniform(-max_pan_deg, max_pan_deg, 2) * shrink)
        turn = axis_angle_matrix(np.array([1.0, 0, 0]), pan[0]) @ \
            axis_angle_matrix(np.array([0, 1.0, 0]), pan[1])
        R, t = turn @ R, turn @ t
        if all_visible(target, camera, R, t):
            return R, t
    raise InputError(f"the target does not fit into the image at {distance} mm, "
                     f"tilt {tilt_deg} degrees")
