"""Sub-pixel edge points of a blob, from the grey levels of the pixels at its edge.

Model: across the edge, the pixel-integrated, PSF-blurred step is close to
``u(d) = Phi((d0 - d) / w)``, where ``d`` is a pixel's signed distance (px, positive outside)
to an initial ellipse, ``d0`` the true edge's offset and ``u`` the pixel's level normalised by
the local ink and paper levels. Each transition pixel inverts the model to one estimate
``d0 = d + w Phi^-1(u)`` at its exact position, so no image interpolation enters. Estimates are
averaged per angular bin, weighted by the model's information ``phi(Phi^-1(u))^2``; the width w
is the one that makes the estimates within each bin agree best. The ink and paper levels are
robust low-order surfaces fitted to the pixels just inside and just outside the edge, so
illumination gradients and neighbours do not bias them and their noise averages out.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from ..conics import ellipse_foot_frames, ellipse_half_extents, ellipse_signed_distances
from ..segments import ragged, segment_gram, segment_median, sorted_runs


@dataclass(frozen=True)
class EdgePoints:
    """Sub-pixel edge points of one blob.

    Attributes
    ----------
    points : (K, 2) pixels
    weights : (K,) relative information of each point
    width : float, the fitted edge width w (px)
    contrast : float, median |ink - paper| at the edge (grey levels)
    clipped : bool, part of the lighter side (paper, or light ink) is saturated: its level
        was the darker side's plus the image's typical contrast (see :func:`_levels`), or,
        where none was known, the clipped one
    """

    points: np.ndarray
    weights: np.ndarray
    width: float
    contrast: float
    clipped: bool = False


def typical_contrast(edge_sets: list[EdgePoints | None]) -> float | None:
    """The median contrast (grey levels) of the edges whose paper is not clipped, or None."""
    clean = [e.contrast for e in edge_sets if e is not None and not e.clipped]
    return float(np.median(clean)) if clean else None


#: chi-square 99% points for 2 and 5 extra degrees of freedom (plane, quadric)
_CHI2_99 = {2: 9.21, 5: 15.09}
#: ... and the 1 - 3e-7 point for 2 (5 sigma): the ink's own plane, which light that adds
#: to the paper's (glare) gives a blob, is promoted only then. A plane that is not there
#: moves a small blob's centre by up to 0.01 px (at the 99.9 % point, bench/centers.py's
#: worst centres moved so); the glare gradients that matter score in the hundreds
_CHI2_INK_PLANE = 30.2
#: ... when it changes the ink level at the edge by more than this fraction of the contrast.
_INK_PLANE_MIN = 0.01
#: Inverse normal CDF on the transition range of u, tabulated once and interpolated linearly:
#: the error is below 3e-8 (w x 3e-8 px on an edge point), and detection does not pay
#: scipy.special's import (0.17 s) per call.
_U_MIN, _U_MAX, _U_STEPS = 0.03, 0.97, 40001
#: The table's nodes come from this many exact values of the standard library's
#: ``NormalDist.inv_cdf`` (pure Python: all 40001 would cost 30 ms per process) by cubic
#: Hermite interpolation with the exact slopes dz/du = 1 / phi(z), whose error (of order
#: h^4 max |d^4 z / du^4| / 384) is 3e-10 here, far below the linear table's 3e-8.
_U_EXACT = 2001


@lru_cache(maxsize=1)
def _inverse_normal_table() -> np.ndarray:
    from statistics import NormalDist

    inv = NormalDist().inv_cdf
    z = np.array([inv(float(x)) for x in np.linspace(_U_MIN, _U_MAX, _U_EXACT)])
    h = (_U_MAX - _U_MIN) / (_U_EXACT - 1)
    slope = h * np.sqrt(2.0 * np.pi) * np.exp(0.5 * z * z)  # dz/du per coarse step
    x = np.linspace(0.0, _U_EXACT - 1, _U_STEPS)
    i = np.minimum(x.astype(np.intp), _U_EXACT - 2)
    f = x - i
    f2, f3 = f * f, f * f * f
    return ((2 * f3 - 3 * f2 + 1) * z[i] + (f3 - 2 * f2 + f) * slope[i] +
            (3 * f2 - 2 * f3) * z[i + 1] + (f3 - f2) * slope[i + 1])


def inverse_normal_cdf(u: np.ndarray) -> np.ndarray:
    """Phi^-1(u) for u in [0.03, 0.97] (the transition pixels of an edge), vectorised.

    >>> float(np.round(inverse_normal_cdf(np.array([0.5, 0.8413447460685429]))[1], 6))
    1.0
    """
    values = _inverse_normal_table()
    # a uniform table: the cell is found by arithmetic, not by a search
    x = (np.clip(u, _U_MIN, _U_MAX) - _U_MIN) * ((_U_STEPS - 1) / (_U_MAX - _U_MIN))
    i = np.minimum(x.astype(np.intp), _U_STEPS - 2)
    f = x - i
    return values.take(i) * (1.0 - f) + values.take(i + 1) * f


#: Interior pixels sampled per blob for its ink level (big blobs are subsampled). With the
#: band's own deep-inside pixels that is over 1000 grey levels per blob, so the ink level's
#: median has a standard error below 0.04 noise sigmas; an error of it is common to the whole
#: edge, which then grows or shrinks without moving its centre.
_INTERIOR_SAMPLES = 1000


@dataclass(frozen=True)
class _Pixels:
    """Pixels of many blobs, concatenated; ``blob`` is each pixel's ellipse index."""

    xy: np.ndarray  # (N, 2) float pixel coordinates
    vals: np.ndarray  # (N,) grey levels
    blob: np.ndarray  # (N,) int

    def take(self, mask: np.ndarray) -> _Pixels:
        # by index: numpy's boolean and fancy indexing of (N, 2) rows is several times slower
        sel = np.flatnonzero(mask)
        return _Pixels(self.xy.take(sel, axis=0), self.vals.take(sel), self.blob.take(sel))


def _annulus_radii(dx, dy, c, s, a_out, b_out, a_in, b_in):
    """Normalised radii of points (offsets dx, dy from an ellipse's centre, whose a axis has
    the direction (c, s)) against the ellipse grown to semi-axes (a_out, b_out) and shrunk to
    (a_in, b_in): a point lies between the two when the first is <= 1 and the second >= 1 (an
    algebraic pre-selection, cheaper than orthogonal distances)."""
    px, py = c * dx + s * dy, -s * dx + c * dy
    rho_out = np.sqrt((px / a_out) ** 2 + (py / b_out) ** 2)
    rho_in = np.sqrt((px / np.maximum(a_in, 1e-6)) ** 2 + (py / np.maximum(b_in, 1e-6)) ** 2)
    return rho_out, rho_in


def _row_spans(dy, a, b, angle):
    """x offsets (left, right) where each row at offset ``dy`` from an ellipse's centre
    crosses it, NaN where it misses.

    The ellipse (semi-axes a, b, the a axis at ``angle``) is
    ``alpha dx^2 + 2 beta dx dy + gamma dy^2 = 1``, a quadratic in dx per row.
    """
    c, s = np.cos(angle), np.sin(angle)
    ia, ib = 1.0 / np.maximum(a, 1e-6) ** 2, 1.0 / np.maximum(b, 1e-6) ** 2
    alpha = c * c * ia + s * s * ib
    beta = c * s * (ia - ib)
    gamma = s * s * ia + c * c * ib
    disc = (beta * dy) ** 2 - alpha * (gamma * dy * dy - 1.0)
    with np.errstate(invalid="ignore"):
        root = np.where(disc >= 0, np.sqrt(disc), np.nan)
    return (-beta * dy - root) / alpha, (-beta * dy + root) / alpha


def _spans_to_pixels(row_y, x_start, x_end, owner):
    """Pixel coordinates of integer spans [x_start, x_end] on rows, with each span's owner."""
    seg, local = ragged(np.maximum(x_end - x_start + 1, 0))
    return x_start.take(seg) + local, row_y.take(seg), owner.take(seg)


def _coordinates(xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """(N, 2) float pixel coordinates from integer columns and rows."""
    xy = np.empty((len(xs), 2))
    xy[:, 0], xy[:, 1] = xs, ys
    return xy


def _grey_levels(img: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Float grey levels of pixels (columns xs, rows ys), by flat index: numpy's 2-D fancy
    indexing is several times slower (a view that is not contiguous, e.g. a crop, is read
    in place rather than copied whole)."""
    if not img.flags.c_contiguous:
        return img[ys, xs].astype(float)
    return img.reshape(-1).take(ys * img.shape[1] + xs).astype(float)


def _inner_band(bands: np.ndarray, b: np.ndarray) -> np.ndarray:
    """How far (px) a band reaches inside each ellipse: its band, but no deeper than 0.6 of
    the minor semi-axis ``b``."""
    return np.minimum(bands, 0.6 * b)


def _box_pixels(img: np.ndarray, params: np.ndarray, bands: np.ndarray):
    """The pixels of each ellipse's band, and a subsample of its deep interior.

    The band lies between the ellipse grown by ``band`` and shrunk by ``band_in``; both are
    intersected with every image row in closed form (:func:`_row_spans`), so only the band's
    own pixels are generated, not the whole box. The deep interior is pure ink: it joins the
    ink level's fit (a small blob's ring alone has too few pixels), on a regular lattice of at
    most about ``_INTERIOR_SAMPLES`` pixels per blob.

    Returns the band pixels, the interior pixels and ``band_in`` per ellipse.
    """
    H, W = img.shape
    cx, cy, a, b, ang = params.T
    band_in = _inner_band(bands, b)
    ag, bg = a + bands, b + bands
    hx, hy = ellipse_half_extents(ag, bg, ang)
    x0 = np.maximum(np.floor(cx - hx), 0).astype(int)
    y0 = np.maximum(np.floor(cy - hy), 0).astype(int)
    x1 = np.minimum(np.ceil(cx + hx), W - 1).astype(int)
    y1 = np.minimum(np.ceil(cy + hy), H - 1).astype(int)
    usable = (x1 - x0 >= 3) & (y1 - y0 >= 3)
    rows = np.where(usable, y1 - y0 + 1, 0)
    owner, row = ragged(rows)
    ry = y0.take(owner) + row
    dy = ry - cy.take(owner)
    ol, orr = _row_spans(dy, ag.take(owner), bg.take(owner), ang.take(owner))
    il, ir = _row_spans(dy, (a - band_in).take(owner), (b - band_in).take(owner), ang.take(owner))
    with np.errstate(invalid="ignore"):
        lo = np.maximum(np.ceil(cx.take(owner) + ol), x0.take(owner))
        hi = np.minimum(np.floor(cx.take(owner) + orr), x1.take(owner))
        lo = np.where(np.isnan(lo), 1, lo).astype(int)
        hi = np.where(np.isnan(hi), 0, hi).astype(int)
        # pixels strictly inside the shrunk ellipse are the interior (rho_in < 1)
        in_lo = np.floor(cx.take(owner) + il) + 1
        in_hi = np.ceil(cx.take(owner) + ir) - 1
    hole = np.isfinite(in_lo) & (in_lo <= in_hi)
    in_lo = np.where(hole, in_lo, hi + 1).astype(int)
    in_hi = np.where(hole, in_hi, hi).astype(int)
    left_end = np.minimum(hi, in_lo - 1)
    right_start = np.maximum(np.maximum(lo, in_hi + 1), left_end + 1)
    # each row's left and right spans in turn, so that the pixels come sorted by blob (the
    # per-blob sums are then contiguous reductions)
    span_y, span_owner = np.repeat(ry, 2), np.repeat(owner, 2)
    xs, ys, blob = _spans_to_pixels(span_y, np.stack([lo, right_start], axis=1).ravel(),
                                    np.stack([left_end, hi], axis=1).ravel(), span_owner)
    band = _Pixels(_coordinates(xs, ys), _grey_levels(img, xs, ys), blob)
    # the interior on a lattice of stride s: every s-th row, every s-th column
    area = np.pi * np.maximum(a - band_in, 0) * np.maximum(b - band_in, 0)
    stride = np.maximum(np.ceil(np.sqrt(area / _INTERIOR_SAMPLES)), 1).astype(int)
    s_row = stride.take(owner)
    take = hole & ((ry - y0.take(owner)) % s_row == 0)
    start = np.maximum(in_lo, x0.take(owner))[take]  # the interior's part inside the image
    first = start + (-start) % s_row[take]  # lattice columns: multiples of s
    count = np.maximum((np.minimum(in_hi, x1.take(owner))[take] - first) // s_row[take] + 1, 0)
    seg, local = ragged(count)
    ix = first.take(seg) + local * s_row[take][seg]
    iy = ry[take][seg]
    ib = owner[take][seg]
    interior = _Pixels(_coordinates(ix, iy), _grey_levels(img, ix, iy), ib)
    return band, interior, band_in


def _near_foreign(band: _Pixels, d: np.ndarray, interior: _Pixels, width: np.ndarray,
                  n: int) -> np.ndarray:
    """Band pixels near something that is neither their blob's ink nor its paper.

    A bright rim, glare, a printed frame, a dark surround or a neighbouring shape beside a
    circle puts pixels in its band whose levels the blurred-edge model cannot explain; left
    in, they pull the paper level and give false transition pixels, a systematic shift of the
    centre towards or away from the neighbour. Pixels clear of the edge (beyond 2.5 w + 0.5
    px) whose level is far from the blob's robust paper level (outside) or ink level (inside)
    are foreign; every pixel of the same blob within the reach of their own blur
    (1.5 w + 1 px, rounded up) is dropped.

    Returns a boolean mask over the band pixels: True = drop.
    """
    blob = band.blob
    clear = (2.5 * width + 0.5).take(blob)
    out_, in_ = d > clear, d < -clear
    outside = np.flatnonzero(out_)
    out_v, out_b = band.vals.take(outside), blob.take(outside)
    paper = segment_median(out_v, out_b, n)
    ink_v = np.concatenate([band.vals[in_], interior.vals])
    ink_b = np.concatenate([blob[in_], interior.blob])
    ink = segment_median(ink_v, ink_b, n)
    noise = 1.4826 * segment_median(np.abs(out_v - paper.take(out_b)), out_b, n)
    thr = np.maximum(5.0 * noise, 0.1 * np.abs(paper - ink))
    enough = (np.bincount(out_b, minlength=n) >= 8) & (np.bincount(ink_b, minlength=n) >= 3)
    with np.errstate(invalid="ignore"):
        limit = thr.take(blob)
        bad = enough.take(blob) & ((out_ & (np.abs(band.vals - paper.take(blob)) > limit)) |
                                   (in_ & (np.abs(band.vals - ink.take(blob)) > limit)))
    if not bad.any():
        return np.zeros(len(d), bool)
    return _within_reach(band.xy, blob, bad, np.ceil(1.5 * width + 1.0).astype(int))


def _within_reach(xy: np.ndarray, blob: np.ndarray, marked: np.ndarray, reach: np.ndarray
                  ) -> np.ndarray:
    """Which pixels lie within ``reach[blob]`` px (Euclidean, inclusive) of a marked pixel of
    their own blob.

    Pixels sit on the integer lattice, so this is a dilation by a disk of integer offsets
    (dx^2 + dy^2 <= r^2): each blob's pixels are drawn into their own tile of one atlas image
    (tiles padded by the reach, so blobs never meet), the marks dilated by OpenCV once per
    distinct reach, and read back at the pixels.

    Parameters
    ----------
    xy : (N, 2) integer-valued pixel coordinates, sorted by ``blob``
    blob : (N,) int; marked : (N,) bool; reach : int px per blob (indexed by ``blob``)
    """
    x, y = xy[:, 0].astype(np.intp), xy[:, 1].astype(np.intp)
    bounds = sorted_runs(blob)
    runs = bounds[:-1]
    owner = blob.take(runs)
    x_lo, x_hi = np.minimum.reduceat(x, runs), np.maximum.reduceat(x, runs)
    y_lo, y_hi = np.minimum.reduceat(y, runs), np.maximum.reduceat(y, runs)
    pad = int(reach.max())
    width = int((x_hi - x_lo).max()) + 1 + 2 * pad
    rows = y_hi - y_lo + 1 + 2 * pad
    top = np.concatenate([[0], np.cumsum(rows)[:-1]])
    tile = ragged(np.diff(bounds))[0]
    at = (top.take(tile) + y - y_lo.take(tile) + pad) * width + (x - x_lo.take(tile) + pad)
    atlas = np.zeros(int(rows.sum()) * width, np.uint8)
    atlas[at[marked]] = 1
    atlas = atlas.reshape(-1, width)
    out = np.zeros(len(blob), bool)
    pixel_reach = reach.take(blob)
    for r in np.unique(reach.take(owner)).tolist():
        dy, dx = np.mgrid[-r:r + 1, -r:r + 1]
        disk = (dx * dx + dy * dy <= r * r).astype(np.uint8)
        grown = cv2.dilate(atlas, disk, borderType=cv2.BORDER_CONSTANT, borderValue=0)
        these = pixel_reach == r
        out[these] = grown.reshape(-1).take(at[these]) > 0
    return out


#: Rows of blobs compared with all others at once when pairing neighbours.
_PAIR_BLOCK = 256


def _previous_width(bands: np.ndarray) -> np.ndarray:
    """The edge width (px) a band was matched to: bands are 3 w + 1.5 px (0.5 px at least)."""
    return np.maximum(0.5, (bands - 1.5) / 3.0)


def _near_neighbour(xy: np.ndarray, blob: np.ndarray, skip: np.ndarray, params: np.ndarray,
                    bands: np.ndarray, members: np.ndarray) -> np.ndarray:
    """Band pixels within the blur of another blob's edge.

    Circles closer than about two bands apart (small, far or oblique views of a tight grid)
    reach into each other's bands: a pixel beside the neighbour holds some of its ink, so its
    level is neither this blob's paper nor its edge. A pixel whose orthogonal distance to
    another blob's ellipse is below that blob's blur reach, 2.5 w + 0.5 px (its ink
    contributes under 0.6 % there), is dropped. Only pairs of blobs whose grown ellipses can
    meet are examined, and only pixels inside the neighbour's grown ellipse are measured, so
    targets with wider gaps pay one comparison per pair (and no pixel is gathered at all).

    Parameters
    ----------
    xy, blob : the pixels and their blobs (indices into ``members``), sorted by blob
    skip : the pixels already dropped (not measured; False in the result)
    params, bands : every blob of the image (its neighbours included)
    members : the blobs (rows of ``params``) the pixels belong to

    Returns a boolean mask over the pixels: True = drop.
    """
    n = len(params)
    drop = np.zeros(len(xy), bool)
    if n < 2:
        return drop
    reach = 2.5 * _previous_width(bands) + 0.5
    center, a = params[:, :2], params[:, 2]
    cx, cy = center[:, 0], center[:, 1]
    # pairs by blocks of rows: a cluttered image may hold thousands of blobs
    firsts, others = [], []
    for lo in range(0, len(members), _PAIR_BLOCK):
        rows = members[lo:lo + _PAIR_BLOCK]
        gx, gy = cx.take(rows)[:, None] - cx, cy.take(rows)[:, None] - cy
        limit = (a + bands).take(rows)[:, None] + (a + reach)
        near = gx * gx + gy * gy < limit * limit
        near[np.arange(len(rows)), rows] = False
        f, o = np.nonzero(near)
        firsts.append(lo + f)
        others.append(o)
    first, other = np.concatenate(firsts), np.concatenate(others)
    if len(first) == 0:
        return drop
    # blob first's pixels against blob other's edge, each pixel once per neighbour of its
    # blob: pixels sorted by blob, pairs by first
    counts = np.bincount(blob, minlength=len(members))
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    pair, local = ragged(counts[first])
    pix = starts[first].take(pair) + local
    j = other.take(pair)
    # first the circle of the neighbour's grown major semi-axis (it holds the grown ellipse):
    # in a tight grid most pixels of a blob face away from each neighbour
    x, y = np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1])
    dx, dy = x.take(pix) - cx.take(j), y.take(pix) - cy.take(j)
    grown = (np.maximum(a, params[:, 3]) + reach).take(j)
    sel = np.flatnonzero((dx * dx + dy * dy <= grown * grown) & ~skip.take(pix))
    pix, j = pix.take(sel), j.take(sel)
    q = params.take(j, axis=0)
    rho_out, _ = _annulus_radii(dx.take(sel), dy.take(sel), np.cos(params[:, 4]).take(j),
                                np.sin(params[:, 4]).take(j), q[:, 2] + reach.take(j),
                                q[:, 3] + reach.take(j), q[:, 2], q[:, 3])
    inside = rho_out <= 1.0
    if not inside.any():
        return drop
    pix, j = pix[inside], j[inside]
    d_other = ellipse_signed_distances(params, xy.take(pix, axis=0), owner=j, loose=True)
    drop[pix[d_other < reach[j]]] = True
    return drop


def _design(q: np.ndarray, quadric: np.ndarray | None, columns: int = 6) -> np.ndarray:
    """Columns 1, x, y (and x^2, x y, y^2) of the paper surface; the quadric ones zero unless
    the pixel's blob has a quadric surface. ``columns`` 3 leaves them out altogether (no blob
    is big enough for a quadric)."""
    x, y = q[:, 0], q[:, 1]
    if columns == 3:
        return np.stack([np.ones(len(q)), x, y], axis=1)
    z = quadric.astype(float)
    return np.stack([np.ones(len(q)), x, y, z * x * x, z * x * y, z * y * y], axis=1)


def _blob_frame(xy: np.ndarray, blob: np.ndarray, center: np.ndarray, scale: np.ndarray
                ) -> np.ndarray:
    """Pixels ``xy`` (N, 2) in their blobs' own frames: the offsets from each blob's
    ``center`` over its ``scale`` (the coordinates of the level surfaces)."""
    return (xy - center.take(blob, axis=0)) / scale.take(blob)[:, None]


def _plane_design(xy: np.ndarray, blob: np.ndarray, center: np.ndarray, scale: np.ndarray
                  ) -> np.ndarray:
    """Columns 1, x, y of a plane per blob at pixels ``xy`` (N, 2), in each blob's own frame
    (:func:`_blob_frame`)."""
    return _design(_blob_frame(xy, blob, center, scale), None, 3)


def _largest_levels(v: np.ndarray, blob: np.ndarray, n: int) -> np.ndarray:
    """Per blob, the largest |v| of its values (0 for a blob without any): the scale of the
    floors that keep quantised noise-free levels' zero MAD from being a zero sigma."""
    out = np.zeros(n)
    np.maximum.at(out, blob, np.abs(v))
    return out


def _segment_lstsq(A: np.ndarray, v: np.ndarray, blob: np.ndarray, use: np.ndarray,
                   ncols: np.ndarray, n: int) -> np.ndarray:
    """Least squares per blob over the pixels in ``use`` (normal equations, batched); columns
    beyond a blob's ``ncols`` are held at 0."""
    k = A.shape[1]
    if use.all():  # (a robust fit's first pass: no copies)
        N, g = segment_gram(A, blob, n, v)
    else:
        sel = np.flatnonzero(use)
        N, g = segment_gram(A.take(sel, axis=0), blob.take(sel), n, v.take(sel))
    unused = np.arange(k)[None, :] >= ncols[:, None]
    N[unused[:, :, None] | unused[:, None, :]] = 0.0
    diag = np.einsum("bii->bi", N)
    # the unused columns get identity rows; a tiny ridge keeps empty blobs solvable
    N[:, np.arange(k), np.arange(k)] = diag + unused + 1e-12 * (diag.sum(axis=1,
                                                                         keepdims=True) + 1)
    g[unused] = 0.0
    return np.linalg.solve(N, g[:, :, None])[..., 0]


@dataclass(frozen=True)
class _Surface:
    """A robust low-order surface per blob (see :func:`_robust_surface`)."""

    coef: np.ndarray  # (n, columns) least-squares coefficients over the kept values
    mean: np.ndarray  # (n,) mean of the kept values
    spread: np.ndarray  # (n,) robust sigma (1.4826 MAD) of the residuals
    enough: np.ndarray  # (n,) bool: at least 3 kept values per column
    kept: np.ndarray  # (n,) number of kept values
    rss_full: np.ndarray  # (n,) residual sum of squares of the surface over the kept values
    rss_const: np.ndarray  # (n,) ... and of their mean

    def constant(self, chi2: np.ndarray, variance: np.ndarray) -> np.ndarray:
        """Where the terms beyond the constant are not significant: they lower the residual
        sum of squares by less than ``chi2`` (the chi-square point for their number) times
        the residual ``variance``."""
        return self.rss_const - self.rss_full < chi2 * variance

    def steep(self, reach: np.ndarray, limit: np.ndarray, variance_floor) -> np.ndarray:
        """Where a plane's (1, x, y) slope is both significant, at ``_CHI2_INK_PLANE`` times
        its own residual variance (the MAD of grey levels quantised to whole numbers, at a
        noise of about one level, is 0.5 or 1, which misjudges sigma by 25-40 %; bounded
        below by ``variance_floor``), and large: it changes the level over ``reach`` (in the
        design's units) by more than ``limit``."""
        variance = np.maximum(self.rss_full / np.maximum(self.kept - 3, 1), variance_floor)
        with np.errstate(invalid="ignore"):
            change = np.hypot(self.coef[:, 1], self.coef[:, 2]) * reach
            return self.enough & ~self.constant(_CHI2_INK_PLANE, variance) & (change > limit)


def _robust_surface(A: np.ndarray, v: np.ndarray, seg: np.ndarray, ncols: np.ndarray,
                    floor: np.ndarray, n: int) -> _Surface:
    """Least squares of values ``v`` on the design ``A`` per blob, with two passes that drop
    values beyond 3 robust sigmas, and what the test of the terms beyond the constant needs
    (:meth:`_Surface.constant`). ``floor`` bounds the robust sigma below (quantised
    noise-free levels have zero MAD)."""
    enough = np.bincount(seg, minlength=n) >= 3 * ncols
    coef = _segment_lstsq(A, v, seg, np.ones(len(v), bool), ncols, n)
    res = v - np.einsum("ij,ij->i", A, coef.take(seg, axis=0))
    spread = np.maximum(1.4826 * segment_median(np.abs(res), seg, n), floor)
    with np.errstate(invalid="ignore"):
        keep = np.abs(res) <= 3.0 * spread.take(seg)
    enough &= np.bincount(seg[keep], minlength=n) >= 3 * ncols
    # The second pass: a blob that kept all its values would fit them again to the same
    # coefficients, residuals, spread and values kept, so only those that dropped some do
    changed = np.bincount(seg, ~keep, n) > 0
    if changed.any():
        on = np.flatnonzero(changed.take(seg))
        sub = (A.take(on, axis=0), v.take(on), seg.take(on), keep.take(on))
        coef = np.where(changed[:, None], _segment_lstsq(*sub[:3], sub[3], ncols, n), coef)
        res_on = sub[1] - np.einsum("ij,ij->i", sub[0], coef.take(sub[2], axis=0))
        res[on] = res_on
        kept = np.flatnonzero(sub[3])
        again = 1.4826 * segment_median(np.abs(res_on.take(kept)), sub[2].take(kept), n)
        spread = np.where(changed, np.maximum(again, floor), spread)
        with np.errstate(invalid="ignore"):
            keep[on] = np.abs(res_on) <= 3.0 * spread.take(sub[2])
        enough &= ~changed | (np.bincount(seg[keep], minlength=n) >= 3 * ncols)
    kept = np.flatnonzero(keep)  # (res is that of the last coefficients)
    kb, kv = seg.take(kept), v.take(kept)
    count = np.bincount(kb, minlength=n)
    rss_full = np.bincount(kb, res.take(kept) ** 2, n)
    mean = np.bincount(kb, kv, n) / np.maximum(count, 1)
    rss_const = np.bincount(kb, (kv - mean.take(kb)) ** 2, n)
    return _Surface(coef, mean, spread, enough, count, rss_full, rss_const)


def _plane_scores(A: np.ndarray, v: np.ndarray, seg: np.ndarray, n: int) -> np.ndarray:
    """Per blob, the drop of the residual sum of squares from a constant to the plane
    ``A`` = (1, x, y) by plain least squares, over the plane's residual variance (a
    chi-square with 2 degrees of freedom for pure noise); 0 where there are fewer than 6
    values."""
    x, y = A[:, 1], A[:, 2]
    m = np.bincount(seg, minlength=n).astype(float)
    N = np.empty((n, 3, 3))
    cols = (np.ones(len(v)), x, y)
    for i in range(3):
        for j in range(i, 3):
            N[:, i, j] = N[:, j, i] = m if i == j == 0 else np.bincount(seg, cols[i] * cols[j], n)
    g = np.stack([np.bincount(seg, v * c, n) for c in cols], axis=1)
    vv = np.bincount(seg, v * v, n)
    use = m >= 6
    N[~use] = np.eye(3)
    with np.errstate(divide="ignore", invalid="ignore"):
        coef = np.linalg.solve(N + 1e-12 * np.eye(3), g[:, :, None])[..., 0]
        rss_full = vv - np.einsum("ij,ij->i", g, coef)
        rss_const = vv - g[:, 0] ** 2 / np.maximum(m, 1)
        score = (rss_const - rss_full) / (np.maximum(rss_full, 1e-300) / np.maximum(m - 3, 1))
    return np.where(use & np.isfinite(score), score, 0.0)


def _levels(band: _Pixels, d: np.ndarray, interior: _Pixels, params: np.ndarray,
            bands: np.ndarray, band_in: np.ndarray, n: int, saturation: float = np.inf,
            contrast_prior: float | None = None):
    """Ink and paper levels at the band's pixels and the contrast per blob, all blobs at once.

    The paper level is a robust low-order surface fitted to the pixels just outside the edge:
    a constant, promoted to a plane (a quadric for blobs with a > 40 px) only when the slope
    terms lower the residual sum of squares by more than the 99% chi-square point of pure
    noise: a level gradient across a blob mimics a shift of its centre, so fitting one that is
    not there costs accuracy (on small, noisy blobs a plane fitted everywhere doubled the
    centre error). Two passes drop pixels beyond 3 robust sigmas (a neighbour in the band).

    Illumination is mostly a multiplicative field, so ink = kappa x paper, one robust kappa
    per blob. Light that adds instead (glare, a specular highlight, a reflection) raises ink
    and paper by the same amount, so the ink is then no multiple of the paper: its own
    gradient across the blob, left out, shifts the centre (0.1-0.9 px under a rendered glare
    spot). The interior's residuals from kappa x paper get the same test, at 5 sigma,
    where the paper shows the light too (sloped or clipped): a plane where its slope is
    significant and changes the ink at the edge by over 1 % of the contrast, else none (nor
    is the median kappa then changed).

    Where glare saturates a blob's lighter side (at ``saturation``, the image type's largest
    value: the paper of dark ink, the ink of light), in part or all round, its true level is
    not measured there, and under glare it varies round the blob: the clipped level would put
    the edge off by an amount that varies round it, a shift of the centre (0.1-0.5 px,
    rendered). That level is then the darker side's surface plus ``contrast_prior``, the
    contrast typical of the image's blobs without saturation (:func:`typical_contrast`;
    None: the clipped level stays): glare adds to both, so their difference holds, and an
    error of that contrast changes the normalised profile alike all round, which grows or
    shrinks the ellipse without moving it (the clipped pixels themselves are no transition
    pixels, see :func:`_edge_points_block`). A blob whose darker side is clipped too has a
    part that is not seen at all: it has no measurable levels.

    Returns (lo_in, hi_out) at the band pixels, the contrast per blob, which blobs have
    measurable levels, and which have clipped paper.
    """
    blob = band.blob
    center, a = params[:, :2], params[:, 2]
    scale = a + bands
    quadric = a > 40
    ncols = np.where(quadric, 6, 3)
    far_out = d >= (bands - 1.5).take(blob)
    deep_in = d <= (-band_in + np.minimum(1.5, 0.5 * band_in)).take(blob)
    # the paper surface is fitted to the far-out pixels only
    fo = band.take(far_out)
    columns = 6 if quadric.any() else 3
    A = _design(_blob_frame(fo.xy, fo.blob, center, scale), quadric.take(fo.blob), columns)
    v, fb = fo.vals, fo.blob
    vmax = _largest_levels(v, fb, n)
    floor = np.maximum(1e-3 * vmax, 1e-9)
    paper = _robust_surface(A, v, fb, ncols, floor, n)
    ok = paper.enough
    constant = paper.constant(np.where(quadric, _CHI2_99[5], _CHI2_99[2]), paper.spread**2)
    coef = np.where(constant[:, None], np.c_[paper.mean, np.zeros((n, columns - 1))],
                    paper.coef)
    offset_level = np.ascontiguousarray(coef[:, 0])

    def paper_at(px: _Pixels) -> np.ndarray:
        level = offset_level.take(px.blob)  # the usual case: a constant, nothing to evaluate
        sloped = np.flatnonzero(~constant.take(px.blob))
        if len(sloped):
            sb = px.blob.take(sloped)
            qq = _blob_frame(px.xy.take(sloped, axis=0), sb, center, scale)
            level[sloped] = np.einsum("ij,ij->i", _design(qq, quadric.take(sb), columns),
                                      coef.take(sb, axis=0))
        return level

    # the ink pixels: the band's deep-inside ones and the interior samples; their positions
    # are needed only where the paper is sloped (a constant needs no surface evaluated)
    inner = np.flatnonzero(deep_in)
    ink_vals = np.concatenate([band.vals.take(inner), interior.vals])
    ink_blob = np.concatenate([blob.take(inner), interior.blob])
    # kappa = median(ink / paper) per blob; where the paper is a constant (most blobs) that is
    # median(ink) / constant, a median of grey levels (see segment_median's counting path)
    flat = constant.take(ink_blob)
    every = flat.all()
    with np.errstate(divide="ignore", invalid="ignore"):
        kappa = segment_median(ink_vals if every else ink_vals[flat],
                               ink_blob if every else ink_blob[flat], n) / offset_level
        zero_base = constant & (offset_level == 0)
        if not every:
            sloped = np.flatnonzero(~flat)
            ink_xy = np.vstack([band.xy.take(inner, axis=0), interior.xy])
            sv, sb = ink_vals.take(sloped), ink_blob.take(sloped)
            base = paper_at(_Pixels(ink_xy.take(sloped, axis=0), sv, sb))
            ratio = segment_median(sv / base, sb, n)
            kappa = np.where(constant, kappa, ratio)
            zero_base |= np.bincount(sb, base == 0, n) > 0
    ok &= (np.bincount(ink_blob, minlength=n) >= 3) & np.isfinite(kappa) & ~zero_base
    # The ink's residual plane (the additive part of the light), where significant, from the
    # interior samples alone: the band's deep-inside pixels of an ellipse still a fraction of
    # a pixel off hold a trace of the blurred edge on one side, which a plane would take for
    # a gradient of the ink. Light that adds to the ink adds to the paper too: its slope
    # shows there, or the paper is clipped (JPEG's blocks give a small blob's interior slopes
    # that its paper lacks), so only such blobs are tested (most images have none).
    additive = np.zeros(n, bool)
    # (far-out pixels at the saturation level, per blob)
    paper_clipped = np.isfinite(saturation) & (np.bincount(fb, v >= saturation, n) > 0)
    lit = ~constant | paper_clipped
    maybe = np.zeros(n, bool)
    if lit.any():
        interior = interior.take(lit.take(interior.blob))
        Ai = _plane_design(interior.xy, interior.blob, center, scale)
        with np.errstate(invalid="ignore"):
            resid = np.nan_to_num(interior.vals - kappa.take(interior.blob) * paper_at(interior))
            ink_floor = np.maximum(np.nan_to_num(1e-3 * np.abs(kappa) * vmax), 1e-9)
        # the robust fit only for the blobs whose plain least-squares plane already scores
        # a quarter of the test's point (a few sums per blob)
        maybe = lit & (_plane_scores(Ai, resid, interior.blob, n) > 0.25 * _CHI2_INK_PLANE)
    if maybe.any():
        sel = np.flatnonzero(maybe.take(interior.blob))
        ink_plane = _robust_surface(Ai.take(sel, axis=0), resid.take(sel),
                                    interior.blob.take(sel), np.full(n, 3), ink_floor, n)
        # ... kept only where it matters: a plane that changes the ink at the edge by under
        # 1 % of the contrast moves the centre by under ~0.006 w px
        with np.errstate(invalid="ignore"):
            limit = _INK_PLANE_MIN * np.abs((1.0 - kappa) * offset_level)
        additive = maybe & ok & ink_plane.steep(a / scale, limit, ink_floor**2)
    hi_out = paper_at(band)
    with np.errstate(invalid="ignore"):  # kappa is not finite where the levels are not ok
        lo_in = kappa.take(blob) * hi_out
    if additive.any():
        on = np.flatnonzero(additive.take(blob))
        ob = blob.take(on)
        lo_in[on] += np.einsum("ij,ij->i", _plane_design(band.xy.take(on, axis=0), ob, center,
                                                         scale), ink_plane.coef.take(ob, axis=0))
    # |hi - lo| = |1 - kappa| |hi|: the median of |hi| is the constant itself where the paper
    # is flat, and needs a median only where it is sloped (or the ink has its own plane)
    level = np.abs(offset_level)
    sloped = np.flatnonzero(~constant.take(blob))
    if len(sloped):
        med = segment_median(np.abs(hi_out.take(sloped)), blob.take(sloped), n)
        level = np.where(constant, level, med)
    with np.errstate(invalid="ignore"):
        contrast = np.abs(1.0 - kappa) * level
    if additive.any():
        contrast = np.where(additive, segment_median(np.abs(hi_out - lo_in), blob, n),
                            contrast)
    ok &= np.isfinite(contrast) & (contrast > 0)
    clipped = np.zeros(n, bool)
    if np.isfinite(saturation):
        ink_clipped = np.bincount(ink_blob, ink_vals >= saturation, n) > 0
        light_paper = kappa < 1.0  # dark ink on light paper
        # the lighter side clipped is measured from the darker one (below); the darker side
        # clipped means both are at the top there: that part of the blob is not seen at
        # all, and its outline is the edge of the saturation, not of the circle
        ok &= ~np.where(light_paper, ink_clipped, paper_clipped)
        clipped = ok & np.where(light_paper, paper_clipped, ink_clipped)
        if contrast_prior is not None and clipped.any():
            sign = np.where(light_paper, 1.0, -1.0).take(blob)
            on = np.flatnonzero((clipped & light_paper).take(blob))
            hi_out[on] = lo_in[on] + sign[on] * contrast_prior
            on = np.flatnonzero((clipped & ~light_paper).take(blob))
            lo_in[on] = hi_out[on] - sign[on] * contrast_prior
            contrast = np.where(clipped, contrast_prior, contrast)
    return lo_in, hi_out, contrast, ok, clipped


#: Band and interior pixels of one block of blobs (about): the per-pixel temporaries of a
#: block stay in the processor's cache, where whole-image arrays of 10^5-10^6 pixels do not
#: (the same work ran 1.2-1.5x slower in one block at 1.2-12 MP, bench/detect_speed.py),
#: while each block pays about 1 ms of numpy calls; 40 000 and 60 000 were within 2 % of
#: each other from 0.3 to 12 MP, the larger 2-4 % faster at 1.2 MP.
_BLOCK_PIXELS = 60000


def _pixel_blocks(params: np.ndarray, bands: np.ndarray) -> list[np.ndarray]:
    """Consecutive runs of blobs whose estimated band and interior pixels sum to about
    ``_BLOCK_PIXELS`` (a blob larger than that is a block of its own)."""
    a, b = params[:, 2], params[:, 3]
    band_in = _inner_band(bands, b)
    ring = np.pi * ((a + bands) * (b + bands) - (a - band_in) * (b - band_in))
    inner = np.minimum(np.pi * (a - band_in) * (b - band_in), _INTERIOR_SAMPLES)
    return _consecutive_blocks(ring + inner)


def _ellipse_rows(ellipses: list[tuple]) -> np.ndarray:
    """(N, 5) ``(xc, yc, a, b, angle)`` rows of ellipses given as (center, axes, angle)."""
    return np.array([[e[0][0], e[0][1], e[1][0], e[1][1], e[2]] for e in ellipses],
                    dtype=float)


def _consecutive_blocks(pixels: np.ndarray) -> list[np.ndarray]:
    """Consecutive runs of blobs (indices) whose ``pixels`` sum to about ``_BLOCK_PIXELS``
    each (a blob larger than that is a block of its own).

    The blocks are as many as the nearest whole number of ``_BLOCK_PIXELS`` in the total
    (at least one), of equal shares: 1.2 blocks' worth is one block, not a full one and a
    fifth that pays a second block's calls (100 circles at 0.3 MP: 3 % of the detection).

    >>> [b.tolist() for b in _consecutive_blocks(np.array([3e4, 3e4, 1.5e4, 4e4, 3e4]))]
    [[0, 1], [2, 3, 4]]
    """
    total = float(np.sum(pixels))
    count = max(1, round(total / _BLOCK_PIXELS))
    share = np.cumsum(pixels) * (count / total) if total > 0 else np.zeros(len(pixels))
    block = np.minimum(np.floor(share).astype(int), count - 1)
    return np.split(np.arange(len(pixels)), np.flatnonzero(np.diff(block)) + 1)


def edge_points_many(img: np.ndarray, ellipses: list[tuple], bands: list[float] | None = None,
                     bins: int | None = None, contrast: float | None = None
                     ) -> list[EdgePoints | None]:
    """Sub-pixel edge points around many initial ellipses, all in one pass.

    Every stage (pixel boxes, foreign pixels, level surfaces, orthogonal distances, the edge
    model's inversion, the closed-form width, the binned averages) runs once over the pixels
    of a block of blobs (:func:`_pixel_blocks`), each pixel carrying its blob's index; each
    blob's result depends only on its own pixels and its neighbours' ellipses (and, where its
    paper is clipped, on the typical contrast of all the others), not on the blocks.

    Parameters
    ----------
    img : (H, W) grey image
    ellipses : (center, axes, angle) per blob: the initial ellipses (pixels, semi-axes,
        radians), each within ~1.5 px
    bands : half-width (px) of the band of pixels used on each side of each initial edge
        (default 4 px each)
    bins : number of angular bins (edge points); default about one per pixel of perimeter
    contrast : the image's typical contrast (grey levels) for the blobs whose lighter side is
        clipped (:func:`_levels`); None: that of these blobs without saturation, where some
        are clipped (their blocks are then done again with it)

    Returns
    -------
    per blob, :class:`EdgePoints`, or None when the blob has no usable edge.
    """
    n = len(ellipses)
    out: list[EdgePoints | None] = [None] * n
    if n == 0:
        return out
    bands_a = np.full(n, 4.0) if bands is None else np.asarray(bands, float)
    params = _ellipse_rows(ellipses)
    blocks = _pixel_blocks(params, bands_a)
    for members in blocks:
        for k, e in zip(members, _edge_points_block(img, params, bands_a, members, bins,
                                                    contrast)):
            out[k] = e
    if contrast is None and any(e is not None and e.clipped for e in out):
        # the clipped blobs' paper from the contrast of all the others, not of their block's
        typical = typical_contrast(out)
        for members in blocks if typical is not None else ():
            if any(out[k] is not None and out[k].clipped for k in members):
                for k, e in zip(members, _edge_points_block(img, params, bands_a, members,
                                                            bins, typical)):
                    out[k] = e
    return out


def _edge_points_block(img: np.ndarray, all_params: np.ndarray, all_bands: np.ndarray,
                       members: np.ndarray, bins: int | None, contrast_prior: float | None
                       ) -> list[EdgePoints | None]:
    """:func:`edge_points_many` for the blobs ``members`` (indices into ``all_params``, whose
    other rows are the neighbours)."""
    n = len(members)
    out: list[EdgePoints | None] = [None] * n
    params, bands_a = all_params[members], all_bands[members]
    band, interior, band_in = _box_pixels(img, params, bands_a)
    if len(band.blob) == 0:
        return out
    # orthogonal distances of every band pixel to its own blob's ellipse, in one call; the
    # foot points' angles and normals are kept as they are and read only at the transition
    # pixels, which are the only ones that need them. The iteration runs in float32 (twice
    # numpy's throughput) to float32's tolerances (most pixels take one step): an edge point
    # is its pixel moved by w z along the normal, so the distances' few 1e-6 px enter only
    # through the width w, and the normals' 1e-6 rad slide it along the edge by 2e-6 px
    d_all, normal_all, foot_cos, foot_sin = ellipse_foot_frames(params, band.xy, band.blob,
                                                                single=True)
    blob = band.blob
    keep = (d_all <= bands_a.take(blob)) & (d_all >= -band_in.take(blob))
    where = np.flatnonzero(keep)  # each kept pixel's place in the band arrays
    band, d = band.take(keep), d_all[keep]
    saturation = np.iinfo(img.dtype).max if img.dtype.kind in "ui" else np.inf
    drop = _near_foreign(band, d, interior, _previous_width(bands_a), n)
    drop |= _near_neighbour(band.xy, band.blob, drop, all_params, all_bands, members)
    ok = np.bincount(band.blob[~drop], minlength=n) >= 20
    keep = ~drop & ok.take(band.blob)
    where, band, d = where[keep], band.take(keep), d[keep]
    lo_in, hi_out, contrasts, ok_lv, clipped = _levels(band, d, interior, params, bands_a,
                                                       band_in, n, saturation, contrast_prior)
    ok &= ok_lv
    with np.errstate(divide="ignore", invalid="ignore"):
        u = (band.vals - hi_out) / (lo_in - hi_out)  # 1 inside (ink), 0 outside
    trans = (u > 0.04) & (u < 0.96) & np.isfinite(u) & ok_lv.take(band.blob)
    if np.isfinite(saturation):  # a clipped level says only that the true one is higher
        trans &= band.vals < saturation
    sel = np.flatnonzero(trans)
    u, d, pix, blob = u.take(sel), d.take(sel), band.xy.take(sel, axis=0), band.blob.take(sel)
    where = where.take(sel)
    t = np.arctan2(foot_sin.take(where), foot_cos.take(where))
    normal_local = normal_all.take(where, axis=0)
    z = inverse_normal_cdf(u)
    info = np.exp(-z * z)  # phi(z)^2 up to a constant
    ab = params[:, 2] + params[:, 3]
    nb = np.full(n, bins) if bins else np.clip(np.round(np.pi * ab), 16, 1440).astype(int)
    offset = np.concatenate([[0], np.cumsum(nb)])
    nb_px = nb.take(blob)
    # (t mod 2 pi is >= 0, so truncation is the floor; it reaches nb_px only where the
    # fraction rounds to 1, which is bin 0 again)
    local_bin = ((t % (2 * np.pi)) / (2 * np.pi) * nb_px).astype(np.intp)
    local_bin[local_bin >= nb_px] = 0
    gbin = offset.take(blob) + local_bin
    total = int(offset[-1])
    # The within-bin weighted variance of d0 = d + w z is a quadratic in w,
    # S_dd + 2 w S_dz + w^2 S_zz (within-bin covariances), so the width that makes the
    # estimates agree best is -S_dz / S_zz in closed form, per blob.
    sw = np.bincount(gbin, info, total)
    inv = 1.0 / np.where(sw > 0, sw, 1)
    dc = d - (np.bincount(gbin, info * d, total) * inv).take(gbin)
    zc = z - (np.bincount(gbin, info * z, total) * inv).take(gbin)
    s_zz = np.bincount(blob, info * zc * zc, n)
    s_dz = np.bincount(blob, info * dc * zc, n)
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.where(s_zz > 0, np.clip(-s_dz / s_zz, WIDTH_MIN_PX, WIDTH_MAX_PX), 1.0)
    d0 = d + w.take(blob) * z
    # each estimate as a point: the pixel moved along its normal onto the edge
    ca, sa = np.cos(params[:, 4]).take(blob), np.sin(params[:, 4]).take(blob)  # per blob
    nx, ny = normal_local[:, 0], normal_local[:, 1]
    move = info * (d0 - d)  # (the weight times the move along the image normal)
    ex = np.bincount(gbin, info * pix[:, 0] + move * (ca * nx - sa * ny), total)
    ey = np.bincount(gbin, info * pix[:, 1] + move * (sa * nx + ca * ny), total)
    counts = np.bincount(blob, minlength=n)
    # the filled bins of all blobs at once; each blob's are a run of them (bins are by blob)
    filled = np.flatnonzero(sw > 0)
    weight = sw.take(filled)
    pts = np.stack([ex.take(filled) / weight, ey.take(filled) / weight], axis=1)
    run = np.searchsorted(filled, offset)
    for k in np.flatnonzero(ok & (counts >= 12)).tolist():
        lo, hi = run[k], run[k + 1]
        out[k] = EdgePoints(pts[lo:hi], weight[lo:hi], float(w[k]), float(contrasts[k]),
                            bool(clipped[k]))
    return out


#: Bounds (px) of the blurred-edge model's width. Pixel integration alone blurs an edge by
#: 1 / sqrt(12) = 0.29 px, so a width the fit puts at the lower bound is no blurred edge: a
#: profile cut by saturation, or aliasing (rendered edges with a PSF of 0.2 px measure 0.36).
WIDTH_MIN_PX, WIDTH_MAX_PX = 0.3, 3.0


#: The crossings' mid-level follows the levels' planes where they change across a blob by
#: more than this fraction of its contrast (and pass the ink plane's 5-sigma test).
_CROSSING_SLOPE_MIN = 0.05


def _sloped_levels(xs, ys, vals, blob, inner, outer, params, band, ink, paper, n):
    """Where glare (light several times a circle's contrast across it) slopes both levels
    round a blob, one mid-level puts its crossings off by an amount that varies round it
    (2-5 px at a contrast of 30 under +60-200 grey levels of glare, rendered). There the
    mid-level is the mean of robust planes fitted to the blob's paper and ink pixels (as
    :func:`_levels`' surfaces, at the ink plane's 5 sigma) wherever both change across it by
    over ``_CROSSING_SLOPE_MIN`` of the contrast; elsewhere (the usual case) it stays.
    Returns a function of pixel positions, their blobs and their constant mid-levels giving
    the mid-levels there, or None where no blob is sloped."""
    center, a = params[:, :2], params[:, 2]
    scale = a + band + 3.0
    contrast = np.abs(paper - ink)

    def design(x, y, b):
        return _plane_design(_coordinates(x, y), b, center, scale)

    def steep_plane(side, tested):
        """The robust planes of one side's levels for the blobs ``tested``, and where they
        are steep (each blob's from its own values alone)."""
        sel = np.flatnonzero(side & tested.take(blob))
        v, b = vals.take(sel), blob.take(sel)
        fit = _robust_surface(design(xs.take(sel), ys.take(sel), b), v, b, np.full(n, 3),
                              np.maximum(1e-3 * _largest_levels(v, b, n), 1e-9), n)
        return fit.coef, tested & fit.steep(a / scale, _CROSSING_SLOPE_MIN * contrast, 1e-18)

    # the paper decides which blobs are tested at all: those whose plain least-squares plane
    # scores a quarter of the test's point, then those whose robust one is steep
    sel = np.flatnonzero(outer)
    b = blob.take(sel)
    A = design(xs.take(sel), ys.take(sel), b)
    with np.errstate(invalid="ignore"):
        maybe = _plane_scores(A, vals.take(sel), b, n) > 0.25 * _CHI2_INK_PLANE
    if not maybe.any():
        return None
    paper_coef, steep_paper = steep_plane(outer, maybe)
    if not steep_paper.any():
        return None
    # both sloped: light that adds slopes ink and paper alike, where a neighbour's ink or
    # the board's edge in the paper's ring (real photos) slopes the paper's plane alone
    ink_coef, use = steep_plane(inner, steep_paper)
    if not use.any():
        return None

    def at(x, y, b, m):
        on = np.flatnonzero(use.take(b))
        if len(on):
            bo = b.take(on)
            A = design(np.asarray(x).take(on), np.asarray(y).take(on), bo)
            m = m.copy()
            m[on] = 0.5 * np.einsum("ij,ij->i", A, paper_coef.take(bo, axis=0) +
                                    ink_coef.take(bo, axis=0))
        return m

    return at


def crossing_points_many(img: np.ndarray, ellipses: list[tuple], band: float = 3.0
                         ) -> list[EdgePoints | None]:
    """Edge points where the grey level crosses the local mid-level between neighbours, for
    many ellipses in one pass.

    For sharp (unblurred, aliased) edges, where the blurred-edge model of
    :func:`edge_points_many` has too few transition pixels: every horizontal or vertical pair
    of neighbouring pixels in an ellipse's box whose first pixel lies within ``band`` px of
    the ellipse and whose levels straddle the mid-level between its ink and paper gives one
    point, linearly interpolated between the two pixel centres. The ink level is the median
    of the box's pixels deeper than ``band`` inside, the paper level that of the pixels
    ``band`` to ``band + 3`` px outside.

    Parameters
    ----------
    img : (H, W) grey image
    ellipses : (center, axes, angle) per blob (pixels, semi-axes, radians)
    band : half-width (px) of the band of first pixels around each ellipse

    Returns
    -------
    per blob, :class:`EdgePoints` (vertical pairs first, then horizontal, each in row-major
    order; unit weights, width 0), or None when it has too few levels or points.

    The blobs are handled in consecutive blocks of about ``_BLOCK_PIXELS`` box pixels, as in
    :func:`edge_points_many` (a whole photo's boxes at once are 10^5-10^6 pixels, whose
    temporaries leave the processor's cache); each blob's points depend on its own pixels
    alone.
    """
    n = len(ellipses)
    out: list[EdgePoints | None] = [None] * n
    if n == 0:
        return out
    params = _ellipse_rows(ellipses)
    side = 2.0 * (params[:, 2] + band) + 4.0  # each box's side before clipping, px
    for members in _consecutive_blocks(side * side):
        for k, e in zip(members.tolist(), _crossing_points_block(img, params[members], band)):
            out[k] = e
    return out


def _crossing_points_block(img: np.ndarray, params: np.ndarray, band: float
                           ) -> list[EdgePoints | None]:
    """:func:`crossing_points_many` for the blobs of ``params`` (one row each)."""
    n = len(params)
    out: list[EdgePoints | None] = [None] * n
    H, W = img.shape
    cx, cy, a, b, ang = params.T
    # each ellipse's box: its major semi-axis and the band each way, a pixel more, clipped
    x0 = np.maximum(np.trunc(cx - a - band) - 1, 0).astype(int)
    x1 = np.minimum(np.trunc(cx + a + band) + 2, W - 1).astype(int)
    y0 = np.maximum(np.trunc(cy - a - band) - 1, 0).astype(int)
    y1 = np.minimum(np.trunc(cy + a + band) + 2, H - 1).astype(int)
    usable = (x1 - x0 >= 3) & (y1 - y0 >= 3)
    owner, row = ragged(np.where(usable, y1 - y0 + 1, 0))
    xs, ys, blob = _spans_to_pixels(y0.take(owner) + row, x0.take(owner), x1.take(owner), owner)
    if len(xs) == 0:
        return out
    vals = _grey_levels(img, xs, ys)
    # The distances only classify the pixels (deep inside, within the band, just outside,
    # beyond), so most need no foot point. A pixel at p = rho q, q on the ellipse, is at
    # most |rho - 1| |q| <= |rho - 1| a from it, and at least |rho - 1| b (the ellipse scaled
    # by rho lies that far from it: its support function is at least b): only pixels whose
    # bounds straddle a class boundary are measured. The corners, beyond the ellipse grown by
    # band + 3 px (an algebraic pre-selection), are left at +inf.
    grow = band + 3.0
    # (the direction per ellipse, not per pixel: two transcendentals per pixel cost more than
    # the rest of the pre-selection)
    rho_out, rho = _annulus_radii(xs - cx.take(blob), ys - cy.take(blob),
                                  np.cos(ang).take(blob), np.sin(ang).take(blob),
                                  (a + grow).take(blob), (b + grow).take(blob), a.take(blob),
                                  b.take(blob))
    out_side = rho >= 1.0
    ap, bp = np.maximum(a, b).take(blob), np.minimum(a, b).take(blob)
    d_lo = (rho - 1.0) * np.where(out_side, bp, ap)
    d_hi = (rho - 1.0) * np.where(out_side, ap, bp)
    unsure = np.zeros(len(xs), bool)
    for edge in (-band, band, band + 3.0):
        unsure |= (d_lo <= edge + 1e-9) & (d_hi >= edge - 1e-9)
    unsure &= rho_out <= 1.0
    d = np.where(rho_out > 1.0, np.inf, 0.5 * (d_lo + d_hi))
    sel = np.flatnonzero(unsure)
    d[sel] = ellipse_signed_distances(params, _coordinates(xs.take(sel), ys.take(sel)),
                                      owner=blob.take(sel), loose=True)
    inner, outer = d < -band, (d > band) & (d < band + 3)
    ink = segment_median(vals[inner], blob[inner], n)
    paper = segment_median(vals[outer], blob[outer], n)
    enough = (np.bincount(blob[inner], minlength=n) >= 5) & \
        (np.bincount(blob[outer], minlength=n) >= 5)
    mid = 0.5 * (ink + paper)
    sloped = _sloped_levels(xs, ys, vals, blob, inner, outer, params, band, ink, paper, n)
    close = np.abs(d) < band
    pieces = []
    for axis in (0, 1):  # vertical pairs (x, y)-(x, y + 1), then horizontal (x + 1, y)
        last = (ys < y1.take(blob)) if axis == 0 else (xs < x1.take(blob))
        first = np.flatnonzero(close & last)
        fx, fy = xs.take(first), ys.take(first)
        v1 = vals.take(first)
        v2 = _grey_levels(img, fx + axis, fy + (1 - axis))
        m = mid.take(blob.take(first))
        if sloped is not None:  # the mid-level where the pair meets
            m = sloped(fx + 0.5 * axis, fy + 0.5 * (1 - axis), blob.take(first), m)
        cut = np.flatnonzero((v1 - m) * (v2 - m) < 0)
        f = (m.take(cut) - v1.take(cut)) / (v2.take(cut) - v1.take(cut))
        pts = _coordinates(fx.take(cut) + axis * f, fy.take(cut) + (1 - axis) * f)
        pieces.append((pts, blob.take(first).take(cut)))
    pts = np.vstack([p for p, _ in pieces])
    owner_pt = np.concatenate([o for _, o in pieces])
    # each blob's vertical points, then its horizontal ones (both already in row-major order)
    order = np.argsort(2 * owner_pt + np.repeat([0, 1], [len(o) for _, o in pieces]),
                       kind="stable")
    pts, owner_pt = pts.take(order, axis=0), owner_pt.take(order)
    counts = np.bincount(owner_pt, minlength=n)
    starts = np.concatenate([[0], np.cumsum(counts)])
    contrast = np.abs(paper - ink)
    for k in np.flatnonzero(enough & (counts >= 12)).tolist():
        lo, hi = starts[k], starts[k + 1]
        out[k] = EdgePoints(pts[lo:hi], np.ones(hi - lo), 0.0, float(contrast[k]))
    return out
