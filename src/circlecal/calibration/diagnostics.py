"""Warnings a user needs about a fit that looks fine by its RMS (issue 30).

Three things a calibration can get wrong while its numbers look good:

* **Cancelling rational coefficients.** A rational model's numerator ``1 + k1 r^2 + k2 r^4 +
  k3 r^6`` and denominator ``1 + k4 r^2 + k5 r^4 + k6 r^6`` can both swing far from 1 over
  the views' reach while their ratio, the lens map, stays modest: the coefficients then
  describe the map's conditioning, not the lens, and extrapolate wildly beyond the views.
* **Structure a named model cannot fit.** Residuals that a missing term would explain (a
  tangential pattern under ``radial2``), or one camera of a rig whose RMS is several times
  the others': the covariance then understates the error (the issue's 34-sigma rotation).
* **A jackknife that did not run.** The covariance's sigma assumes independent pixel noise;
  the jackknife is the trusted one, and a file without it must say why.

Each function here is pure: numbers in, texts (or None) out.
"""

from __future__ import annotations

import numpy as np

from ..camera import CameraModel, undistort

#: The rational model's polynomials are said to cancel when one of them moves more than
#: this (a factor of 1 + 2 = 3 on a radius) within the views' reach ...
CANCEL_SWING = 2.0
#: ... while their ratio, the lens map's radial factor, moves this many times less.
CANCEL_RATIO = 10.0
#: A camera of a rig whose fit RMS is over this many times the median of the others' is
#: named: its lens model, or its images, do not fit the rest of the rig.
RMS_RATIO = 2.5
#: A tangential term matters when a refit with it lowers the RMS by over this factor (noise
#: alone lowers it by a hair: two coefficients among hundreds of residuals) ...
TANGENTIAL_GAIN = 1.25
#: ... with an F statistic (2 and n - p degrees of freedom) above this: far beyond the 1e-6
#: tail of the F distribution for any n over 20, so that noise never passes.
TANGENTIAL_F = 30.0


def observed_reach(camera: CameraModel, observations: list[np.ndarray]) -> float:
    """The largest ideal normalised radius |(x, y)| of the observed centres (px) undistorted
    under ``camera`` (0 for none): how far into the field the views reach."""
    if not observations:
        return 0.0
    xy, ok = undistort(camera, np.vstack([np.asarray(o, float).reshape(-1, 2)
                                          for o in observations]))
    r = np.hypot(xy[ok, 0], xy[ok, 1])
    return float(np.max(r, initial=0.0))


def rational_cancellation(camera: CameraModel, reach: float) -> str | None:
    """A warning when a rational8 model's numerator and denominator cancel over the views.

    Parameters
    ----------
    camera : the fitted model (other models give None)
    reach : the largest ideal normalised radius |(x, y) / z| the views reach (unitless)

    Returns
    -------
    The warning text, or None.

    Examples
    --------
    Coefficients of tens and hundreds whose ratio moves by under 1 % within the views:

    >>> cam = CameraModel(640, 480, 500.0, 500.0, 319.5, 239.5, model="rational8",
    ...                   dist=[30, 0, 0, 0, 700, 30.4, 0, 702])
    >>> rational_cancellation(cam, 0.5)[:40]
    'rational coefficients that nearly cancel'
    >>> cam = CameraModel(640, 480, 500.0, 500.0, 319.5, 239.5, model="rational8",
    ...                   dist=[-0.3, 0.1, 0, 0, 0, 0.05, 0, 0])
    >>> rational_cancellation(cam, 0.5) is None
    True
    """
    if camera.model != "rational8" or not reach > 0:
        return None
    k = np.asarray(camera.dist, float)
    r2 = np.linspace(0.0, float(reach), 200) ** 2
    num = 1 + k[0] * r2 + k[1] * r2**2 + k[4] * r2**3
    den = 1 + k[5] * r2 + k[6] * r2**2 + k[7] * r2**3
    swing = float(max(np.abs(num - 1).max(), np.abs(den - 1).max()))
    with np.errstate(divide="ignore", invalid="ignore"):
        net = float(np.nanmax(np.abs(num / den - 1)))
    if swing <= CANCEL_SWING or not swing > CANCEL_RATIO * net:
        return None
    return (f"rational coefficients that nearly cancel: within the views' reach (r = "
            f"{reach:.3g}) the numerator (k1, k2, k3 = {k[0]:.3g}, {k[1]:.3g}, {k[4]:.3g}) and "
            f"the denominator (k4, k5, k6 = {k[5]:.3g}, {k[6]:.3g}, {k[7]:.3g}) each move by "
            f"up to {swing:.3g} while their ratio moves by {net:.3g}: the coefficients are "
            "not determined as such and extrapolate badly beyond the views (brown5, or "
            "--model auto, may fit with less)")


def tangential_refit(views: list, width: int, height: int, cal) -> tuple[float, float, float]:
    """How much a tangential term would improve a fit of a model without one.

    The views are refitted with brown5 holding every coefficient the fitted model lacks
    except p1 and p2 (k3, and for pinhole k1 and k2, at 0): the same model plus OpenCV's
    tangential term, started from the fit. Fitting the residuals alone would not do: the
    poses and the principal point absorb most of a tangential pattern in the first fit, so
    only a refit shows what the term explains.

    Parameters
    ----------
    views : the :class:`~circlecal.calibration.mono.CalibrationView` the fit used
    width, height : the image size, px
    cal : the :class:`~circlecal.calibration.mono.Calibration` of ``pinhole`` or ``radial2``

    Returns
    -------
    rms, rms_tangential : the fit RMS without and with the term, px
    f : the F statistic of the two added coefficients (n residual components, p free
        parameters of the refit)
    """
    from ..errors import InputError
    from .mono import calibrate

    held = ("k3",) if cal.camera.model == "radial2" else ("k1", "k2", "k3")
    opts = cal.options.for_model("brown5")
    opts = type(opts)(**{**opts.__dict__, "fix": tuple(dict.fromkeys((*opts.fix, *held)))})
    try:
        refit = calibrate(views, width, height, opts, start=cal.warm)
    except InputError:
        return cal.rms_px, float("nan"), 0.0
    n = 2 * sum(len(r) for r in refit.residuals)
    p = len(refit.bundle.free) + 6 * len(refit.views)
    rss0 = cal.rms_px ** 2 * n / 2
    rss1 = refit.rms_px ** 2 * n / 2
    if n <= p or rss1 <= 0:
        return cal.rms_px, refit.rms_px, 0.0
    f = max(rss0 - rss1, 0.0) / 2 / (rss1 / (n - p))
    return cal.rms_px, refit.rms_px, float(f)


def tangential_warning(views: list, width: int, height: int, cal) -> str | None:
    """A warning when a model without tangential terms (pinhole, radial2) leaves a
    tangential pattern in its residuals: its refit with the term (:func:`tangential_refit`)
    lowers the RMS by over :data:`TANGENTIAL_GAIN` times with an F statistic over
    :data:`TANGENTIAL_F`. None otherwise (other models, or no such pattern)."""
    if cal.camera.model not in ("pinhole", "radial2") or not views:
        return None
    rms, rms_t, f = tangential_refit(views, width, height, cal)
    if not rms_t > 0 or rms < TANGENTIAL_GAIN * rms_t or f < TANGENTIAL_F:
        return None
    return (f"the residuals of {cal.camera.model} show a tangential pattern: with p1, p2 "
            f"the RMS falls from {rms:.4f} px to {rms_t:.4f} px (F = {f:.3g}); the model "
            "cannot fit this lens and its uncertainty is too small (use brown5, or --model "
            "auto)")


def rms_outliers(names: list[str], rms_px: np.ndarray, ratio: float = RMS_RATIO
                 ) -> list[str]:
    """Warnings for the cameras whose fit RMS is over ``ratio`` times the median of the
    other cameras' (px): for two cameras, the other one's.

    >>> rms_outliers(["a", "b", "c"], np.array([0.02, 0.021, 0.075]))[0][:40]
    'camera c: its fit RMS 0.0750 px is 3.7x '
    >>> rms_outliers(["a", "b"], np.array([0.02, 0.03]))
    []
    """
    rms = np.asarray(rms_px, float)
    out = []
    for c, name in enumerate(names):
        others = np.delete(rms, c)
        others = others[np.isfinite(others)]
        if not others.size or not np.isfinite(rms[c]):
            continue
        med = float(np.median(others))
        if med > 0 and rms[c] > ratio * med:
            out.append(f"camera {name}: its fit RMS {rms[c]:.4f} px is {rms[c] / med:.1f}x the "
                       f"median {med:.4f} px of the other cameras': its lens model does not "
                       "fit it (a model too simple, e.g. radial2 for a lens with tangential "
                       "distortion) or its images disagree with the rig; its uncertainty is "
                       "then too small")
    return out


def jackknife_warning(reason: str) -> str:
    """The warning of a calibration whose jackknife was not run, for ``reason``."""
    return (f"the jackknife was not run ({reason}): the projection uncertainty is the "
            "covariance's alone, which assumes independent pixel noise and can be several "
            "times too small")
