"""Ellipses from blobs: sub-pixel edges, robust conic fits, rejection of non-ellipses.

Each blob's ellipse is refined a few times: edge points around the current ellipse, a
Sampson-distance fit (the orthogonal-distance estimator to first order, see
:mod:`circlecal.sampson`) with a robust loss and outlier rejection, then a band matched to the
measured edge width (3 w + 1.5 px each side), so blur and small or flat ellipses are handled.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..sampson import fit_ellipses_sampson
from .blobs import BlobConfig, find_blobs, noise_sigma
from .edges import WIDTH_MIN_PX, crossing_points_many, edge_points_many, typical_contrast
from .memory import keep_freed_memory

#: A band this much narrower (px) than the measured edge width asks for still holds it.
BAND_SLACK_PX = 0.25
#: Above this fit RMS (px) of the blurred-edge model, mid-level crossings are tried too.
POOR_FIT_RMS = 0.12


@dataclass(frozen=True)
class EllipseConfig:
    """Settings of :func:`detect_ellipses`."""

    blobs: BlobConfig = field(default_factory=BlobConfig)
    iterations: int = 3
    settled_px: float = 0.3  # an ellipse whose fit moved less than this is final (see below)
    settled_axes_px: float = 0.75  # ... or whose centre did and axes moved less than this
    outlier_sigma: float = 4.0
    max_fit_rms: float = 0.45  # px; a worse fit is not an ellipse (aliased edges: ~0.3)
    relative_fit_rms: float = 8.0  # nor one above this many times the image's median fit RMS
    relative_fit_floor: float = 0.1  # ... unless below this, px
    min_edge_points: int = 16
    min_coverage: float = 0.5  # of the 16 sectors of eccentric angle, those with edge points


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


def _fit_all(edge_sets, cfg: EllipseConfig) -> list:
    """Robust Sampson-distance fits of many edge-point sets in one batch (None where one
    fails). Each starts from the direct fit of its points: FNS needs a start near the
    solution, and the ellipse the points were sampled around can be a pixel off (a small
    blob's threshold outline), from where it may end on a hyperbola."""
    use = [k for k, e in enumerate(edge_sets)
           if e is not None and len(e.points) >= cfg.min_edge_points]
    out = [None] * len(edge_sets)
    if not use:
        return out
    try:
        fits = fit_ellipses_sampson([edge_sets[k].points for k in use],
                                    [edge_sets[k].weights for k in use], loss="soft_l1",
                                    f_scale=0.1,
                                    outlier_sigma=cfg.outlier_sigma)
    except (InputError, np.linalg.LinAlgError, ValueError):
        return out
    fitted = [(k, f) for k, f in zip(use, fits) if f is not None]
    if fitted:
        # positive finite axes are an ellipse (one test of all the fits' parameters)
        p = np.array([f.params for _, f in fitted])
        good = np.all(np.isfinite(p), axis=1) & (np.minimum(p[:, 2], p[:, 3]) > 0)
        for (k, f), g in zip(fitted, good.tolist()):
            if g:
                out[k] = f
    return out


#: Sectors of eccentric angle counted by :func:`arc_coverage`.
COVERAGE_SECTORS = 16


def arc_coverage(point_sets: list[np.ndarray], params: np.ndarray) -> np.ndarray:
    """For each ellipse, the fraction of its ``COVERAGE_SECTORS`` sectors of eccentric angle
    that hold at least one of its edge points (pixels), all ellipses at once: an ellipse
    fitted to an arc is no measurement of the whole (half a circle's edge hidden by glare, a
    shadow or a neighbour leaves a fit whose centre can be pixels off with a low RMS).

    Parameters
    ----------
    point_sets : per ellipse, (K_i, 2) edge points
    params : (N, 5) ``(xc, yc, a, b, angle)`` per ellipse

    >>> t = np.linspace(0, np.pi, 50)
    >>> arc_coverage([np.c_[10 + 5 * np.cos(t), 20 + 3 * np.sin(t)]],
    ...              np.array([[10, 20, 5, 3, 0.0]])).tolist()
    [0.5625]
    """
    n = len(point_sets)
    if n == 0:
        return np.zeros(0)
    owner = np.repeat(np.arange(n), [len(p) for p in point_sets])
    return _arc_coverage(np.vstack(point_sets).reshape(-1, 2), owner, np.asarray(params, float))


def _arc_coverage(pts: np.ndarray, owner: np.ndarray, params: np.ndarray) -> np.ndarray:
    """:func:`arc_coverage` of points (K, 2) concatenated, each with its ellipse (row of
    ``params``) in ``owner``."""
    n = len(params)
    cx, cy, a, b = (params[:, i].take(owner) for i in range(4))
    c, s = np.cos(params[:, 4]).take(owner), np.sin(params[:, 4]).take(owner)  # per ellipse
    dx, dy = pts[:, 0] - cx, pts[:, 1] - cy
    t = np.arctan2((c * dy - s * dx) / b, (c * dx + s * dy) / a)
    sector = np.floor((t + np.pi) * (COVERAGE_SECTORS / (2 * np.pi))).astype(int)
    cells = np.bincount(owner * COVERAGE_SECTORS + sector % COVERAGE_SECTORS,
                        minlength=n * COVERAGE_SECTORS).reshape(n, COVERAGE_SECTORS)
    return np.count_nonzero(cells, axis=1) / COVERAGE_SECTORS


#: Blobs of the first round measured before the rest of an image's are ...
_PROBE_BLOBS = 24
#: ... in an image of at least this many blobs: the sample decides whether the others skip
#: the edge model, and its edge width sets their first band (a band as wide as the edge needs
#: settles them in one round, where the default band can need a second). A call costs 5-9 ms
#: of its own besides 0.2-0.3 ms per blob, which a few hundred blobs repay: at 100 blobs the
#: sample's call cost as much as it saved (+9 ms on sharp 0.3 MP renders, whose blobs all
#: settle in one round anyway; -10 ms on blurred 1.2 MP ones) ...
_PROBE_MIN_BLOBS = 160
#: ... and the crossings must win on at least this share of the sample for the others to
#: skip the model.
_CROSSINGS_WIN = 0.9
#: The percentile of the sample's edge widths that sets the others' first band.
_PROBE_WIDTH_PERCENTILE = 90.0


def matched_band(width: float) -> float:
    """The half-width (px) of the band of pixels that an edge of blur ``width`` (px, the edge
    model's sigma; 0 for crossings) needs on each side: 3 sigma of blur and 1.5 px beyond it
    for the paper's and the ink's levels, and at least 3 px.

    >>> matched_band(1.0), matched_band(0.0)
    (4.5, 3.0)
    """
    return max(3.0, 3.0 * width + 1.5)


def _measure(img, ellipses, bands, contrast, cfg: EllipseConfig, model: bool):
    """Edge points and their fits for some ellipses: the blurred-edge model's and, where that
    fits poorly (or is not tried), the mid-level crossings', the better fit kept. Returns the
    edge sets, the fits, on how many the crossings won, and the typical contrast of the
    model's edges (or the given one)."""
    if model:
        edges = edge_points_many(img, ellipses, bands, contrast=contrast)
        fits = _fit_all(edges, cfg)
        if contrast is None:
            contrast = typical_contrast(edges)
    else:
        edges, fits = [None] * len(ellipses), [None] * len(ellipses)
    poor = [i for i, f in enumerate(fits) if f is None or f.rms > POOR_FIT_RMS]
    won = 0
    if poor:
        cross = crossing_points_many(img, [ellipses[i] for i in poor])
        for i, e, f in zip(poor, cross, _fit_all(cross, cfg)):
            if f is not None and (fits[i] is None or f.rms < fits[i].rms):
                edges[i], fits[i] = e, f
                won += 1
    return edges, fits, won, contrast


def noise_limited_rms(noise: float, width: float, contrast: float) -> float:
    """The fit RMS (px) that pixel noise alone gives a blurred edge: a step of ``contrast``
    grey levels blurred by a Gaussian of ``width`` px has the slope ``contrast / (sqrt(2 pi)
    width)`` at its middle, so a grey level off by ``noise`` moves the edge by ``noise /
    slope``. A low-contrast, blurred and noisy image (a thermal camera's) fits its true
    ellipses at that level, above the fixed limit that clean photos need.

    >>> round(noise_limited_rms(3.0, 2.4, 29.0), 3)
    0.622
    """
    return float(noise * math.sqrt(2 * math.pi) * max(width, 1.0) / max(contrast, 1e-9))


def refine_ellipses(img: np.ndarray, initial: list[tuple],
                    config: EllipseConfig | None = None, noise: float = 0.0
                    ) -> list[DetectedEllipse | None]:
    """Refine many ellipses from initial guesses (centre, semi-axes, angle), all at once.

    Each round extracts edge points around every pending ellipse and fits them in one batch
    (the robust Sampson-distance fit, :func:`circlecal.sampson.fit_ellipses_sampson`); where
    the blurred-edge model fits poorly (a sharp, aliased edge has few transition pixels;
    the edges of the hexagonal BoofCV photos, JPEG and sharpened, fit it at 0.13-0.33 px, 5th
    to 95th percentile, where their crossings fit at 0.04-0.06 px: 2406 of their 2413 poor
    fits), mid-level crossings are tried as well and the better fit is kept. Where the
    crossings win on nearly all of a first sample of a crowded image's blobs
    (``_PROBE_BLOBS`` of at least ``_PROBE_MIN_BLOBS``; at least ``_CROSSINGS_WIN`` of them),
    the image's other blobs are measured by crossings alone, which spares real photos the
    model's edge pass and fit; they are measured with a band as wide as the sample's edges
    need (its 90th percentile of width), together with the sample's second round, and most
    then settle in one round, where the default 4 px band can leave them a second. An
    ellipse whose fit
    moved by less than ``settled_px`` is final: an edge point depends on the ellipse only
    through its normal and its angular bin. An ellipse off by delta px turns the normals by
    about delta / R (R its radius of curvature), and a point moved by w z <= 2 px along a
    normal turned by that much is off the edge by (w z) (delta / R)^2 / 2, along the edge by
    (w z) delta / R: the first is 1e-4 px for delta = 0.5, R = 25 px, the second slides the
    point along the ellipse and does not move the fit. Returns None where an ellipse does not
    hold up: its fit RMS above ``max_fit_rms``, or above the noise-limited RMS
    (:func:`noise_limited_rms`, with ``noise`` the image's noise sigma in grey levels) where
    that is higher, or too little of its outline covered.
    """
    cfg = config or EllipseConfig()
    n = len(initial)
    ell = [(np.asarray(c, float), np.asarray(a, float), float(t)) for c, a, t in initial]
    band = [4.0] * n
    result: list[DetectedEllipse | None] = [None] * n
    done: dict[int, tuple] = {}
    pending = list(range(n))
    deferred: list[int] = []  # measured from the second call on, with the sample's band
    if n >= _PROBE_MIN_BLOBS:
        # a sample of the blobs first: its edges' width sets the others' band (they are then
        # measured with the sample's own second round), and where the crossings win on
        # nearly all of it (real JPEG photos), the others skip the model's edge points and fit
        probe = set(np.linspace(0, n - 1, _PROBE_BLOBS).astype(int).tolist())
        deferred = [k for k in pending if k not in probe]
        pending = [k for k in pending if k in probe]
    rounds = [0] * n
    contrast = None  # the first call's typical contrast, for clipped paper in later rounds
    model = True  # the blurred-edge model is tried (else: the image's edges are crossings')
    first_call = True
    while pending:
        edges, fits, won, c = _measure(img, [ell[k] for k in pending],
                                       [band[k] for k in pending], contrast, cfg, model)
        if first_call:
            contrast = c
            if deferred:
                model = won < _CROSSINGS_WIN * len(pending)
            widths = [e.width for e, f in zip(edges, fits) if f is not None and e.width > 0]
            if deferred and widths:
                wide = matched_band(float(np.percentile(widths, _PROBE_WIDTH_PERCENTILE)))
                for k in deferred:
                    band[k] = max(band[k], wide)
            first_call = False
        still = []
        for k, e, f in zip(pending, edges, fits):
            if f is None:
                continue
            c, ax, ang = f.ellipse()
            (c0x, c0y), (a0, b0) = ell[k][0], ell[k][1]
            shifted = math.hypot(c[0] - c0x, c[1] - c0y)
            grown = max(abs(ax[0] - a0), abs(ax[1] - b0))
            used, matched = band[k], matched_band(e.width)
            ell[k] = (c, ax, ang)
            band[k] = matched
            # final when the ellipse barely moved, or when it only grew or shrank a little
            # (the blob stage's axes are off by up to half a pixel) inside a band that was
            # as wide as the measured edge needs: the edge points then hold (see above),
            # and the far-out pixels that set the paper level lay beyond 3 w - grown
            settled = shifted + grown < cfg.settled_px or (
                shifted < cfg.settled_px and grown < cfg.settled_axes_px and
                used >= matched - BAND_SLACK_PX)
            rounds[k] += 1
            if settled or rounds[k] == cfg.iterations:
                done[k] = (e, f, (c, ax, ang))
            else:
                still.append(k)
        pending, deferred = still + deferred, []
    final = list(done.items())
    if not final:
        return result
    # every final ellipse's inlier points and weights at once: concatenated, then split
    sel = np.flatnonzero(np.concatenate([f.inliers for _, (_, f, _) in final]))
    owner = np.repeat(np.arange(len(final)), [len(f.inliers) for _, (_, f, _) in final])
    owner = owner.take(sel)
    points = np.concatenate([e.points for _, (e, _, _) in final]).take(sel, axis=0)
    weights = np.concatenate([e.weights for _, (e, _, _) in final]).take(sel)
    count = np.bincount(owner, minlength=len(final))
    weights = weights / (np.bincount(owner, weights, len(final)) / count).take(owner)
    coverage = _arc_coverage(points, owner, np.array(
        [[*c, *ax, ang] for _, (_, _, (c, ax, ang)) in final]))
    cut = np.cumsum(count)[:-1]
    # (an edge measured by crossings has no width of its own: the image's blur is its)
    widths = [e.width for _, (e, _, _) in final if e.width > 0]
    typical_width = float(np.median(widths)) if widths else 1.0
    for (k, (e, f, (c, ax, ang))), pts, w, covered in zip(
            final, np.split(points, cut), np.split(weights, cut), coverage.tolist()):
        # (a model fit whose width sits at its lower bound measured no blurred edge: under a
        # glare spot that saturates a circle's paper all round, its centre was 0.14 px off)
        limit = max(cfg.max_fit_rms, noise_limited_rms(noise, e.width or typical_width,
                                                       e.contrast))
        if f.rms > limit or covered < cfg.min_coverage or \
                0.0 < e.width <= WIDTH_MIN_PX:
            continue
        result[k] = DetectedEllipse(f.conic, c, ax, ang, pts, w, f.rms, e.width, e.contrast)
    return result


def detect_ellipses(img: np.ndarray, dark: bool = True, config: EllipseConfig | None = None,
                    timings: dict | None = None) -> list[DetectedEllipse]:
    """All ellipses in a grey image, largest first.

    Parameters
    ----------
    img : (H, W) grey image (uint8, uint16 or float)
    dark : dark ellipses on a light ground (the target's ``dark_on_light``)
    timings : optional dict that receives the seconds of the stages "blobs" and "ellipses"
    """
    if img.ndim != 2:
        raise InputError("detection needs a single-channel image")
    keep_freed_memory()  # (once per process: the allocator keeps the temporaries' pages)
    cfg = config or EllipseConfig()
    H, W = img.shape
    t0 = time.perf_counter()
    blobs = find_blobs(img, dark, cfg.blobs)
    t1 = time.perf_counter()
    refined = refine_ellipses(img, [(b.center, b.axes, b.angle) for b in blobs], cfg,
                              noise_sigma(img) if blobs else 0.0)
    if timings is not None:
        timings["blobs"] = t1 - t0
        timings["ellipses"] = time.perf_counter() - t1
    # the blob stage already refused blobs within `border` px of the edge; here an ellipse is
    # refused only if its sub-pixel edge reaches the outermost pixel, whose blur tail is cut
    # (every ellipse's extent from one pass over all their edge points)
    m = 1.0
    found = [e for e in refined if e is not None]
    out = []
    if found:
        points = np.concatenate([e.edge_points for e in found])
        starts = np.cumsum([0] + [len(e.edge_points) for e in found[:-1]])
        lo, hi = np.minimum.reduceat(points, starts), np.maximum.reduceat(points, starts)
        inside = (lo.min(axis=1) >= m) & (hi[:, 0] <= W - 1 - m) & (hi[:, 1] <= H - 1 - m)
        out = [e for e, ok in zip(found, inside.tolist()) if ok]
    # a fit far worse than the image's typical one is not a clean edge (a neighbour inside
    # the band, a corrupted blob): such a centre would be off by a large fraction of a pixel
    if len(out) >= 3:
        typical = float(np.median([e.fit_rms for e in out]))
        limit = max(cfg.relative_fit_floor, cfg.relative_fit_rms * typical)
        out = [e for e in out if e.fit_rms <= limit]
    return out
