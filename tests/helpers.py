"""Helpers shared by several test modules (no test module imports another's)."""

from pathlib import Path

import numpy as np

from circlecal.calibration.mono import CalibrationView
from circlecal.camera import CameraModel
from circlecal.conics import fit_ellipse_direct
from circlecal.simulate.scenes import calibration_views, exact_edge_points
from circlecal.targets import target_from_dict

GRID = target_from_dict({"grid": {"rows": 6, "cols": 7, "spacing": 25, "radius": 8,
                                  "layout": "symmetric"}})
TRUE = CameraModel(1280, 960, 1200, 1195, 640.5, 480.5, 0,
                   np.array([-0.25, 0.1, 0.001, -0.0005]), "brown5")


def exact_views(camera, n=8, seed=0, noise=0.0, target=GRID, tilt=(15, 45)):
    """Views with exact (analytic) edge points: no rendering, known truth."""
    rng = np.random.default_rng(seed)
    poses = calibration_views(target, camera, n, (400, 700), tilt, rng)
    views = []
    for k, (R, t) in enumerate(poses):
        edges = exact_edge_points(target, camera, R, t, noise_px=noise, rng=rng)
        views.append(CalibrationView(f"v{k}", list(target.ids), target.points3d, edges,
                                     [np.ones(len(e)) for e in edges],
                                     [fit_ellipse_direct(e) for e in edges], camera.size))
    return views, poses


def exact_rig_views(scene, target, noise=0.02, seed=0):
    """Per camera per moment of a :class:`~circlecal.simulate.rigs.RigScene` a view from the
    exact (analytic) edge points with ``noise`` px, None where the camera does not see the
    board: a rig's images rendered without the renderer's cost, with known truth."""
    rng = np.random.default_rng(seed)
    out = []
    for c in range(len(scene.names)):
        row = []
        for m in range(len(scene.poses)):
            if not scene.seen[c, m]:
                row.append(None)
                continue
            e = exact_edge_points(target, scene.cameras[c], *scene.camera_pose(c, m),
                                  noise_px=noise, rng=rng)
            row.append(CalibrationView(f"m{m}", list(target.ids), target.points3d, e,
                                       [np.ones(len(x)) for x in e],
                                       [fit_ellipse_direct(x) for x in e],
                                       scene.cameras[c].size))
        out.append(row)
    return out


def run(capsys, *args):
    """The CLI in this process: (exit code, stdout, stderr)."""
    from circlecal.cli import main

    rc = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return rc, out, err


def refused(capsys, args, fragment="", outputs=()):
    """The contract for a refused input; returns the error line."""
    rc, _, err = run(capsys, *args)
    lines = err.strip().splitlines()
    assert rc in (1, 2), (rc, err)
    assert len(lines) == 1 and lines[0].startswith("circlecal: error: "), err
    assert fragment in lines[0], lines[0]
    assert "Traceback" not in err and "Warning" not in err and "internal error" not in err
    for p in outputs:
        assert not Path(p).exists(), f"{p} was written"
    return lines[0]


def exact_line_rig():
    """A rig as `circlecal rig` calibrates it: three cameras in a line calibrated from exact
    views of a 4x11 grid (its graph, observations, board poses and covariance all present),
    the :class:`~circlecal.calibration.multirig.RigCalibration`."""
    from circlecal.calibration.multirig import calibrate_cameras
    from circlecal.simulate.rigs import rig_scene

    grid = target_from_dict({"grid": {"rows": 11, "cols": 4, "spacing": 20, "radius": 6,
                                      "layout": "asymmetric"}})
    scene = rig_scene("line", grid, 5, np.random.default_rng(4))
    return calibrate_cameras(scene.cameras, scene.names, exact_rig_views(scene, grid),
                             [f"m{m}" for m in range(5)],
                             [("fx", "fy", "cx", "cy", "k1", "k2")] * 3)
