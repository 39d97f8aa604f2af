"""Ellipses from blobs: sub-pixel edges, robust conic fits, rejection of non-ellipses.

Each blob's ellipse is refined a few times: edge points around the current ellipse, an
orthogonal-distance fit with a robust loss and outlier rejection, then a band matched to the
measured edge width (3 w + 1.5 px each side), so blur and small or flat ellipses are handled.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..conics import conic_to_ellipse, fit_ellipse_direct, fit_ellipse_geometric
from ..errors import InputError
from .blobs import BlobConfig, find_blobs
from .edges import crossing_points, edge_points

#: Above this fit RMS (px) of the blurred-edge model, mid-level crossings are tried too.
POOR_FIT_RMS = 0.12


@dataclass(frozen=True)
class EllipseConfig:
    """Settings of :func:`detect_ellipses`."""

    blobs: BlobConfig = field(default_factory=BlobConfig)
    iterations: int = 3
    outlier_sigma: float = 4.0
    max_fit_rms: float = 0.45  # px; a worse fit is not an ellipse (aliased edges: ~0.3)
    min_edge_points: int = 16


@dataclass(frozen=True)
class DetectedEllipse:
    """One detected ellipse.

    Attributes
    ----------
    conic : (3, 3) normalised conic, pixels
    center, axes, angle : its parameters (pixels, semi-axes a >= b, radians)
    edge_points : (K, 2) the inlier sub-pixel edge points used
    edge_weights : (K,) their relative inverse variances (mean 1)
    fit_rms : float, RMS orthogonal residual of the inliers, px
    edge_width : float, fitted width of the edge profile, px
    contrast : float, grey levels
    """

    conic: np.ndarray
    center: np.ndarray
    axes: np.ndarray
    angle: float
    edge_points: np.ndarray
    edge_weights: np.ndarray
    fit_rms: float
    edge_width: float
    contrast: float


def _fit(e, cfg: EllipseConfig, final: bool = True):
    """Robust orthogonal fit of edge points, or None.

    Intermediate fits only place the next band of pixels, so they stop at 1e-3 px.
    """
    if e is None or len(e.points) < cfg.min_edge_points:
        return None
    try:
        fit = fit_ellipse_geometric(e.points, fit_ellipse_direct(e.points), loss="soft_l1",
                                    f_scale=0.1, outlier_sigma=cfg.outlier_sigma,
                                    step_tol=1e-9 if final else 1e-3, weights=e.weights)
        conic_to_ellipse(fit.conic)
    except (InputError, np.linalg.LinAlgError, ValueError):
        return None
    return fit


def refine_ellipse(img: np.ndarray, center, axes, angle: float, dark: bool = True,
                   config: EllipseConfig | None = None) -> DetectedEllipse | None:
    """Refine one ellipse from an initial guess; None if it does not hold up as an ellipse."""
    cfg = config or EllipseConfig()
    band = 4.0
    ell = (np.asarray(center, float), np.asarray(axes, float), float(angle))
    result = None
    for it in range(cfg.iterations):
        candidates = [edge_points(img, ell[0], ell[1], ell[2], dark=dark, band=band)]
        fits = [_fit(candidates[0], cfg, final=False)]
        if fits[0] is None or fits[0].rms > POOR_FIT_RMS:
            # a sharp, aliased edge has few pixels in transition: try mid-level crossings
            candidates.append(crossing_points(img, ell[0], ell[1], ell[2]))
            fits.append(_fit(candidates[1], cfg, final=False))
        scored = [(f.rms, k) for k, f in enumerate(fits) if f is not None]
        if not scored:
            return None
        k = min(scored)[1]
        e, fit = candidates[k], fits[k]
        c, ax, ang = conic_to_ellipse(fit.conic)
        moved = np.linalg.norm(c - ell[0]) + np.abs(ax - ell[1]).max()
        ell = (c, ax, ang)
        band = max(3.0, 3.0 * e.width + 1.5)
        # an edge point depends on the ellipse only through its normal and its bin, so once the
        # ellipse stops moving by more than a few hundredths of a pixel the points are final
        if moved < 0.03 or it == cfg.iterations - 1:
            fit = _fit(e, cfg, final=True)
            if fit is None:
                return None
            c, ax, ang = conic_to_ellipse(fit.conic)
            w = e.weights[fit.inliers]
            result = DetectedEllipse(fit.conic, c, ax, ang, e.points[fit.inliers], w / w.mean(),
                                     fit.rms, e.width, e.contrast)
            break
    if result is None or result.fit_rms > cfg.max_fit_rms:
        return None
    return result


def detect_ellipses(img: np.ndarray, dark: bool = True,
                    config: EllipseConfig | None = None) -> list[DetectedEllipse]:
    """All ellipses in a grey image, largest first.

    Parameters
    ----------
    img : (H, W) grey image (uint8, uint16 or float)
    dark : dark ellipses on a light ground (the target's ``dark_on_light``)
    """
    if img.ndim != 2:
        raise InputError("detection needs a single-channel image")
    cfg = config or EllipseConfig()
    H, W = img.shape
    out = []
    for blob in find_blobs(img, dark, cfg.blobs):
        e = refine_ellipse(img, blob.center, blob.axes, blob.angle, dark, cfg)
        if e is None:
            continue
        pts = e.edge_points
        m = cfg.blobs.border
        if pts[:, 0].min() < m or pts[:, 1].min() < m or pts[:, 0].max() > W - 1 - m or \
                pts[:, 1].max() > H - 1 - m:
            continue
        out.append(e)
    return out
