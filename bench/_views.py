"""Shared by the calibration benchmarks: one rendered view detected by circlecal and OpenCV."""

from __future__ import annotations

import cv2
import numpy as np

from circlecal.calibration.mono import CalibrationView
from circlecal.detection.pipeline import detect_target
from circlecal.simulate.render import RenderSettings, render


def render_and_detect(target, camera, R, t, seed: int, name: str, pattern=(4, 11), board=None):
    """Render a view (blur 0.7 px, noise 1 grey level), detect it with circlecal, and with
    cv2.findCirclesGrid (asymmetric ``pattern``). ``board``: an optional
    :class:`~circlecal.calibration.board.BoardShape` the board is bent to.

    Returns
    -------
    view : circlecal's :class:`CalibrationView`
    cv : None if findCirclesGrid failed, else (target index of each found centre, found (N, 2)):
        the centres are labelled by the nearest true centre, so only their positions are judged
    truth : (N, 2) the true centre images, in target order
    """
    r = render(target, camera, R, t, RenderSettings(psf_sigma=0.7, read_noise=1.0, seed=seed),
               board=board)
    truth = np.array([c["center_px"] for c in r.truth])
    view = CalibrationView.from_detection(name, detect_target(r.image, target, "exact"), target)
    ok, found = cv2.findCirclesGrid(r.image, pattern, flags=cv2.CALIB_CB_ASYMMETRIC_GRID)
    cv = None
    if ok:
        found = found.reshape(-1, 2)
        cv = np.argmin(np.linalg.norm(found[:, None] - truth[None], axis=2), axis=1), found
    return view, cv, truth
