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

import cv2
import numpy as np
from scipy.special import ndtri

from ..conics import ellipse_foot_points


@dataclass(frozen=True)
class EdgePoints:
    """Sub-pixel edge points of one blob.

    Attributes
    ----------
    points : (K, 2) pixels
    weights : (K,) relative information of each point
    width : float, the fitted edge width w (px)
    contrast : float, median |ink - paper| at the edge (grey levels)
    """

    points: np.ndarray
    weights: np.ndarray
    width: float
    contrast: float


#: chi-square 99% points for 2 and 5 extra degrees of freedom (plane, quadric)
_CHI2_99 = {2: 9.21, 5: 15.09}


def _paper_surface(pix, vals, center, scale, degree):
    """Robust fit of the paper level around a blob: a constant, or a plane (a quadric for big
    blobs) when the data demand it.

    A level gradient across a blob mimics a shift of its centre, so fitting one that is not
    there costs accuracy: on small, noisy blobs a plane fitted everywhere doubled the centre
    error. The slope terms are kept only when they lower the residual sum of squares by more
    than the 99% chi-square point of pure noise. Two passes drop pixels beyond 3 robust sigmas
    (a neighbouring blob in the band). Returns a function of pixel positions, or None.
    """
    q = (pix - center) / scale
    v = vals

    def design(x, deg):
        cols = [np.ones(len(x))]
        if deg >= 1:
            cols += [x[:, 0], x[:, 1]]
        if deg == 2:
            cols += [x[:, 0] ** 2, x[:, 0] * x[:, 1], x[:, 1] ** 2]
        return np.column_stack(cols)

    A = design(q, degree)
    if len(v) < 3 * A.shape[1]:
        return None
    keep = np.ones(len(v), bool)
    floor = max(1e-3 * np.abs(v).max(), 1e-9)  # quantised noise-free levels have zero MAD
    for _ in range(2):
        coef, *_ = np.linalg.lstsq(A[keep], v[keep], rcond=None)
        res = v - A @ coef
        spread = max(1.4826 * np.median(np.abs(res[keep])), floor)
        keep = np.abs(res) <= 3.0 * spread
        if keep.sum() < 3 * A.shape[1]:
            return None
    rss_full = float(np.sum((v[keep] - A[keep] @ coef) ** 2))
    mean = float(np.mean(v[keep]))
    rss_const = float(np.sum((v[keep] - mean) ** 2))
    if rss_const - rss_full < _CHI2_99[A.shape[1] - 1] * spread**2:
        return lambda x: np.full(len(x), mean)
    return lambda x: design((x - center) / scale, degree) @ coef


def edge_points(img: np.ndarray, center, axes, angle: float, dark: bool = True,
                band: float = 4.0, bins: int | None = None) -> EdgePoints | None:
    """Sub-pixel edge points around an initial ellipse.

    Parameters
    ----------
    img : (H, W) grey image
    center, axes, angle : the initial ellipse (pixels, semi-axes, radians); within ~1.5 px
    dark : ink darker than paper
    band : half-width (px) of the band of pixels used on each side of the initial edge
    bins : number of angular bins (edge points); default about one per pixel of perimeter

    Returns
    -------
    :class:`EdgePoints`, or None when the blob has no usable edge.
    """
    return edge_points_many(img, [(center, axes, angle)], dark, [band], bins)[0]


def _band_pixels(img, center, axes, angle, band):
    """The pixels of one blob's band (algebraic pre-selection) and a sample of its interior."""
    H, W = img.shape
    a, b = float(axes[0]), float(axes[1])
    band_in = min(band, 0.6 * b)
    x0, x1 = int(np.floor(center[0] - a - band)), int(np.ceil(center[0] + a + band))
    y0, y1 = int(np.floor(center[1] - a - band)), int(np.ceil(center[1] + a + band))
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W - 1), min(y1, H - 1)
    if x1 - x0 < 3 or y1 - y0 < 3:
        return None
    yy, xx = np.mgrid[y0:y1 + 1, x0:x1 + 1]
    pix = np.stack([xx.ravel(), yy.ravel()], axis=1).astype(float)
    vals = img[y0:y1 + 1, x0:x1 + 1].astype(float).ravel()
    c, s = np.cos(angle), np.sin(angle)
    dx, dy = pix[:, 0] - center[0], pix[:, 1] - center[1]
    px, py = c * dx + s * dy, -s * dx + c * dy
    rho = np.sqrt((px / (a + band)) ** 2 + (py / (b + band)) ** 2)
    rho_in = np.sqrt((px / max(a - band_in, 1e-6)) ** 2 + (py / max(b - band_in, 1e-6)) ** 2)
    pre = (rho <= 1.0) & (rho_in >= 1.0)
    # the blob's deep interior is pure ink: it joins the ink level's fit (a small blob's ring
    # alone has too few pixels), subsampled on big blobs
    inside = rho_in < 1.0
    interior = np.nonzero(inside)[0][::max(1, int(np.sum(inside)) // 4000 + 1)]
    return pix[pre], vals[pre], pix[interior], vals[interior], band_in


def _levels(pix, vals, d, pix_int, vals_int, center, a, band, band_in):
    """Ink and paper levels at the band's pixels, and the contrast; None if not measurable."""
    deep_in = d <= -band_in + min(1.5, 0.5 * band_in)
    far_out = d >= band - 1.5
    centre, degree = np.asarray(center, float), 2 if a > 40 else 1
    paper_at = _paper_surface(pix[far_out], vals[far_out], centre, a + band, degree)
    if paper_at is None:
        return None
    # illumination is a multiplicative field: ink = kappa * paper level, one robust kappa
    ink_pix = np.vstack([pix[deep_in], pix_int])
    ink_vals = np.concatenate([vals[deep_in], vals_int])
    if len(ink_vals) < 3:
        return None
    base = paper_at(ink_pix)
    with np.errstate(divide="ignore", invalid="ignore"):
        kappa = float(np.median(ink_vals / base)) if np.all(base != 0) else np.nan
    if not np.isfinite(kappa):
        return None
    hi_out = paper_at(pix)
    lo_in = kappa * hi_out
    contrast = float(np.median(np.abs(hi_out - lo_in)))
    if not np.isfinite(contrast) or contrast <= 0:
        return None
    return lo_in, hi_out, contrast


def _near_foreign(pix, vals, d, vals_int, width):
    """Band pixels near something that is neither this blob's ink nor its paper.

    A bright rim, glare, a printed frame, a dark surround or a neighbouring shape beside a
    circle puts pixels in its band whose levels the blurred-edge model cannot explain; left
    in, they pull the paper level and give false transition pixels, a systematic shift of the
    centre towards or away from the neighbour. Pixels clear of the edge (beyond 2.5 w + 0.5
    px) whose level is far from the robust paper level (outside) or ink level (inside) are
    foreign; every pixel within the reach of their own blur (2.5 w + 1.5 px) is dropped.

    Returns a boolean mask of the pixels to drop (all False when nothing is foreign).
    """
    clear = 2.5 * width + 0.5
    out_, in_ = d > clear, d < -clear
    drop = np.zeros(len(d), bool)
    if out_.sum() < 8:
        return drop
    paper = np.median(vals[out_])
    ink_vals = np.concatenate([vals[in_], vals_int])
    if len(ink_vals) < 3:
        return drop
    ink = np.median(ink_vals)
    dev = np.abs(vals[out_] - paper)
    noise = 1.4826 * np.median(dev)
    thr = max(5.0 * noise, 0.1 * abs(paper - ink))
    bad = (out_ & (np.abs(vals - paper) > thr)) | (in_ & (np.abs(vals - ink) > thr))
    if not bad.any():
        return drop
    # dilate the foreign pixels on the blob's pixel box
    ij = pix.astype(int)
    lo = ij.min(axis=0)
    rad = int(np.ceil(clear + 1.0))
    box = np.zeros((ij[:, 1].max() - lo[1] + 1 + 2 * rad, ij[:, 0].max() - lo[0] + 1 + 2 * rad),
                   np.uint8)
    box[ij[bad, 1] - lo[1] + rad, ij[bad, 0] - lo[0] + rad] = 1
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * rad + 1, 2 * rad + 1))
    near = cv2.dilate(box, disk)
    return near[ij[:, 1] - lo[1] + rad, ij[:, 0] - lo[0] + rad].astype(bool)


def edge_points_many(img: np.ndarray, ellipses: list[tuple], dark: bool = True,
                     bands: list[float] | None = None, bins: int | None = None
                     ) -> list[EdgePoints | None]:
    """:func:`edge_points` for many ellipses at once.

    The per-blob work that is small (pixel boxes, level surfaces) runs blob by blob; the
    per-pixel work (orthogonal distances, the edge model's inversion, the closed-form width,
    the binned averages) runs once over the pixels of all blobs, each pixel carrying its blob's
    index. The result is the same as one call per ellipse.

    Parameters
    ----------
    ellipses : (center, axes, angle) per blob
    bands : band half-width per blob (default 4 px each)
    """
    n = len(ellipses)
    bands = [4.0] * n if bands is None else list(bands)
    out: list[EdgePoints | None] = [None] * n
    parts = []
    for k, (center, axes, angle) in enumerate(ellipses):
        bp = _band_pixels(img, center, axes, angle, bands[k])
        if bp is not None and len(bp[0]):
            parts.append((k, bp))
    if not parts:
        return out
    # orthogonal distances of every band pixel to its own blob's ellipse, in one call
    sizes = np.array([len(bp[0]) for _, bp in parts])
    params = np.array([[ellipses[k][0][0], ellipses[k][0][1], ellipses[k][1][0],
                        ellipses[k][1][1], ellipses[k][2]] for k, _ in parts], dtype=float)
    t, _, d, normal_local = ellipse_foot_points(np.repeat(params, sizes, axis=0),
                                                np.vstack([bp[0] for _, bp in parts]))
    starts = np.concatenate([[0], np.cumsum(sizes)])
    sel, lo, hi, blob, contrasts = [], [], [], [], {}
    for j, (k, (pix, vals, pix_int, vals_int, band_in)) in enumerate(parts):
        dj = d[starts[j]:starts[j + 1]]
        keep = (dj <= bands[k]) & (dj >= -band_in)
        width_prev = max(0.5, (bands[k] - 1.5) / 3.0)  # the band is 3 w + 1.5 px
        keep[keep] = ~_near_foreign(pix[keep], vals[keep], dj[keep], vals_int, width_prev)
        if keep.sum() < 20:
            continue
        a = float(ellipses[k][1][0])
        lv = _levels(pix[keep], vals[keep], dj[keep], pix_int, vals_int, ellipses[k][0], a,
                     bands[k], band_in)
        if lv is None:
            continue
        idx = starts[j] + np.flatnonzero(keep)
        sel.append(idx)
        lo.append(lv[0])
        hi.append(lv[1])
        blob.append(np.full(len(idx), j))
        contrasts[j] = lv[2]
    if not sel:
        return out
    idx = np.concatenate(sel)
    blob = np.concatenate(blob)
    lo_in, hi_out = np.concatenate(lo), np.concatenate(hi)
    allpix = np.vstack([bp[0] for _, bp in parts])
    vals = np.concatenate([bp[1] for _, bp in parts])[idx]
    pix, t, d, normal_local = allpix[idx], t[idx], d[idx], normal_local[idx]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = (vals - hi_out) / (lo_in - hi_out)  # 1 inside (ink), 0 outside
    trans = (u > 0.04) & (u < 0.96) & np.isfinite(u)
    u, d, t, pix, blob = u[trans], d[trans], t[trans], pix[trans], blob[trans]
    normal_local = normal_local[trans]
    z = ndtri(u)
    info = np.exp(-z * z)  # phi(z)^2 up to a constant
    ab = params[:, 2] + params[:, 3]
    nb = np.full(len(parts), bins) if bins else \
        np.clip(np.round(np.pi * ab), 16, 1440).astype(int)
    offset = np.concatenate([[0], np.cumsum(nb)])
    local_bin = np.floor((t % (2 * np.pi)) / (2 * np.pi) * nb[blob]).astype(int) % nb[blob]
    gbin = offset[blob] + local_bin
    total = int(offset[-1])
    # The within-bin weighted variance of d0 = d + w z is a quadratic in w,
    # S_dd + 2 w S_dz + w^2 S_zz (within-bin covariances), so the width that makes the
    # estimates agree best is -S_dz / S_zz in closed form, per blob.
    sw = np.bincount(gbin, info, total)
    inv = 1.0 / np.where(sw > 0, sw, 1)
    dc = d - (np.bincount(gbin, info * d, total) * inv)[gbin]
    zc = z - (np.bincount(gbin, info * z, total) * inv)[gbin]
    s_zz = np.bincount(blob, info * zc * zc, len(parts))
    s_dz = np.bincount(blob, info * dc * zc, len(parts))
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.where(s_zz > 0, np.clip(-s_dz / s_zz, 0.3, 3.0), 1.0)
    d0 = d + w[blob] * z
    # each estimate as a point: the pixel moved along its normal onto the edge
    ang = params[blob, 4]
    ca, sa = np.cos(ang), np.sin(ang)
    n_img = np.stack([ca * normal_local[:, 0] - sa * normal_local[:, 1],
                      sa * normal_local[:, 0] + ca * normal_local[:, 1]], axis=1)
    edge = pix + (d0 - d)[:, None] * n_img
    ex = np.bincount(gbin, info * edge[:, 0], total)
    ey = np.bincount(gbin, info * edge[:, 1], total)
    counts = np.bincount(blob, minlength=len(parts))
    for j, (k, _) in enumerate(parts):
        if j not in contrasts or counts[j] < 12:
            continue
        sl = slice(offset[j], offset[j + 1])
        ok = sw[sl] > 0
        pts = np.stack([ex[sl][ok] / sw[sl][ok], ey[sl][ok] / sw[sl][ok]], axis=1)
        out[k] = EdgePoints(pts, sw[sl][ok], float(w[j]), contrasts[j])
    return out


def crossing_points(img: np.ndarray, center, axes, angle: float, band: float = 3.0
                    ) -> EdgePoints | None:
    """Edge points where the grey level crosses the local mid-level between neighbours.

    For sharp (unblurred, aliased) edges, where the blurred-edge model of :func:`edge_points`
    has too few transition pixels: every horizontal or vertical pair of neighbouring pixels
    near the ellipse whose levels straddle the mid-level between ink and paper gives one
    point, linearly interpolated between the two pixel centres.
    """
    H, W = img.shape
    a, b = float(axes[0]), float(axes[1])
    x0, x1 = max(int(center[0] - a - band) - 1, 0), min(int(center[0] + a + band) + 2, W - 1)
    y0, y1 = max(int(center[1] - a - band) - 1, 0), min(int(center[1] + a + band) + 2, H - 1)
    if x1 - x0 < 3 or y1 - y0 < 3:
        return None
    patch = img[y0:y1 + 1, x0:x1 + 1].astype(float)
    yy, xx = np.mgrid[y0:y1 + 1, x0:x1 + 1]
    params = np.array([center[0], center[1], a, b, angle])
    _, _, d, _ = ellipse_foot_points(params, np.stack([xx.ravel(), yy.ravel()], 1).astype(float))
    d = d.reshape(patch.shape)
    inner = patch[d < -band]
    outer = patch[(d > band) & (d < band + 3)]
    if inner.size < 5 or outer.size < 5:
        return None
    ink, paper = np.median(inner), np.median(outer)
    mid = 0.5 * (ink + paper)
    pts = []
    for axis in (0, 1):
        v1 = patch[:-1, :] if axis == 0 else patch[:, :-1]
        v2 = patch[1:, :] if axis == 0 else patch[:, 1:]
        dd = d[:-1, :] if axis == 0 else d[:, :-1]
        m = ((v1 - mid) * (v2 - mid) < 0) & (np.abs(dd) < band)
        f = (mid - v1[m]) / (v2[m] - v1[m])
        py, px = np.nonzero(m)
        if axis == 0:
            pts.append(np.stack([px + x0, py + y0 + f], axis=1))
        else:
            pts.append(np.stack([px + x0 + f, py + y0], axis=1))
    pts = np.vstack(pts)
    if len(pts) < 12:
        return None
    return EdgePoints(pts, np.ones(len(pts)), 0.0, float(abs(paper - ink)))
