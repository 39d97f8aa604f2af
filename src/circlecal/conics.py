"""Conic algebra: fitting, ellipse parameters, transforms, pole-polar, common tangents.

A conic is a symmetric 3x3 matrix ``C``; a point ``x = (u, v, 1)`` lies on it when
``x^T C x = 0``. Ellipses are normalised so that ``x^T C x < 0`` inside. The dual conic, the
set of tangent lines ``l`` with ``l^T C* l = 0``, is ``C* = C^-1`` (up to scale).

Under a point map ``x' = H x`` a conic maps to ``C' = H^-T C H^-1`` and a line to
``l' = H^-T l``; incidence and tangency are preserved. Hence the two facts the product rests on:

* **Pole of the vanishing line.** The centre ``c`` of a circle ``Q`` is the pole of the line at
  infinity: ``c ~ Q^-1 (0, 0, 1)``. Mapping everything by the plane-to-image homography ``H``,
  the image of the centre is the pole of the image's vanishing line ``l = H^-T (0, 0, 1)`` with
  respect to the image conic: ``c' ~ C'^-1 l``. The ellipse's own centre is the pole of the
  image's line at infinity instead, which is why it is biased.
* **Common tangents.** Tangent lines of two circles map to tangent lines of their images, so
  constructions from common tangents (and their intersections) commute with projection.

Coordinates are pixels unless said otherwise; every routine that solves a polynomial system
first moves the data to a well-conditioned frame (centroid at 0, unit scale).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .segments import segment_gram, segment_mad, segment_sum


# ---------------------------------------------------------------------- basics
def symmetrize(C: np.ndarray) -> np.ndarray:
    C = np.asarray(C, dtype=float)
    return 0.5 * (C + C.T)


def normalize_conic(C: np.ndarray) -> np.ndarray:
    """Scale to unit Frobenius norm with the sign that makes an ellipse's inside negative."""
    C = symmetrize(C)
    C = C / np.linalg.norm(C)
    if C[0, 0] + C[1, 1] < 0:
        C = -C
    return C


def normalize_conics(C: np.ndarray) -> np.ndarray:
    """:func:`normalize_conic` of a stack of conics (N, 3, 3), in one pass.

    >>> C = np.array([[[2.0, 0, 0], [0, 2, 0], [0, 0, -2]], [[-1.0, 0, 0], [0, -4, 0], [0, 0, 1]]])
    >>> bool(np.allclose(normalize_conics(C), [normalize_conic(c) for c in C]))
    True
    """
    C = np.asarray(C, dtype=float)
    C = 0.5 * (C + np.transpose(C, (0, 2, 1)))
    C = C / np.linalg.norm(C, axis=(1, 2))[:, None, None]
    return np.where((C[:, 0, 0] + C[:, 1, 1] < 0)[:, None, None], -C, C)


def ellipse_half_extents(a, b, angle) -> tuple[np.ndarray, np.ndarray]:
    """Half-widths (x, y) of the bounding box of ellipses with semi-axes (a, b), the a axis
    at ``angle`` (radians): sqrt((a cos)^2 + (b sin)^2) and sqrt((a sin)^2 + (b cos)^2).

    >>> [round(float(v), 12) for v in ellipse_half_extents(2.0, 1.0, np.pi / 2)]
    [1.0, 2.0]
    """
    c, s = np.cos(angle), np.sin(angle)
    return np.sqrt((a * c) ** 2 + (b * s) ** 2), np.sqrt((a * s) ** 2 + (b * c) ** 2)


def is_ellipse(C: np.ndarray) -> bool:
    """True for a real, non-degenerate ellipse."""
    C = normalize_conic(C)
    A = C[:2, :2]
    if np.linalg.det(A) <= 0:
        return False
    # real: the value at the centre is negative (inside), with trace(A) > 0
    c = conic_center(C)
    h = np.append(c, 1.0)
    return bool(h @ C @ h < 0)


def circle_conic(center, radius: float) -> np.ndarray:
    """Conic of the circle ``|x - center| = radius``."""
    cx, cy = center
    return np.array([[1.0, 0.0, -cx], [0.0, 1.0, -cy], [-cx, -cy, cx * cx + cy * cy - radius**2]])


def ellipse_to_conic(center, axes, angle: float) -> np.ndarray:
    """Conic of an ellipse.

    Parameters
    ----------
    center : (2,) centre
    axes : (2,) semi-axes (a, b), a along the direction ``angle``
    angle : float, radians, from the x axis to the a axis
    """
    a, b = axes
    c, s = np.cos(angle), np.sin(angle)
    Rm = np.array([[c, -s], [s, c]])
    A = Rm @ np.diag([1.0 / a**2, 1.0 / b**2]) @ Rm.T
    x0 = np.asarray(center, dtype=float)
    C = np.zeros((3, 3))
    C[:2, :2] = A
    C[:2, 2] = C[2, :2] = -A @ x0
    C[2, 2] = x0 @ A @ x0 - 1.0
    return C


def conic_center(C: np.ndarray) -> np.ndarray:
    """Centre of a central conic: the pole of the line at infinity, ``C^-1 (0, 0, 1)``."""
    C = symmetrize(C)
    return np.linalg.solve(C[:2, :2], -C[:2, 2])


def conic_to_ellipse(C: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Ellipse parameters of a conic.

    Returns
    -------
    center : (2,)
    axes : (2,) semi-axes (a >= b)
    angle : float, radians in (-pi/2, pi/2], direction of the a axis
    """
    if not is_ellipse(C):
        raise InputError("the conic is not a real ellipse")
    C = normalize_conic(C)
    c = conic_center(C)
    h = np.append(c, 1.0)
    k = -(h @ C @ h)  # A-normalised: (x-c)^T A (x-c) = k on the ellipse
    w, V = np.linalg.eigh(C[:2, :2])  # ascending: w[0] is the long axis
    axes = np.sqrt(k / w)
    v = V[:, 0]
    angle = float(np.arctan2(v[1], v[0]))
    if angle <= -np.pi / 2:
        angle += np.pi
    elif angle > np.pi / 2:
        angle -= np.pi
    return c, axes, angle


def conics_to_ellipses(Cs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`conic_to_ellipse` for a stack of conics (K, 3, 3), vectorised.

    Returns
    -------
    params : (K, 5) ``(xc, yc, a, b, angle)`` (NaN rows where a conic is not a real ellipse)
    ok : (K,) bool, which conics are real ellipses
    """
    C = normalize_conics(Cs)
    A = C[:, :2, :2]
    detA = A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] ** 2
    ok = detA > 0
    out = np.full((len(C), 5), np.nan)
    if not ok.any():
        return out, ok
    Ao, bo = A[ok], C[ok, :2, 2]
    c = -np.linalg.solve(Ao, bo[:, :, None])[..., 0]
    h = np.concatenate([c, np.ones((len(c), 1))], axis=1)
    k = -np.einsum("ki,kij,kj->k", h, C[ok], h)
    w, V = np.linalg.eigh(Ao)
    real = (k > 0) & (w[:, 0] > 0)
    axes = np.sqrt(np.where(real[:, None], k[:, None] / np.where(w > 0, w, 1.0), np.nan))
    angle = np.arctan2(V[:, 1, 0], V[:, 0, 0])
    angle = np.where(angle <= -np.pi / 2, angle + np.pi,
                     np.where(angle > np.pi / 2, angle - np.pi, angle))
    out[ok] = np.column_stack([c, axes, angle])
    ok[ok] = real
    out[~ok] = np.nan
    return out, ok


def transform_conic(C: np.ndarray, H: np.ndarray) -> np.ndarray:
    """Image of a conic under the point map ``x' = H x``: ``H^-T C H^-1``."""
    Hi = np.linalg.inv(np.asarray(H, dtype=float))
    return symmetrize(Hi.T @ symmetrize(C) @ Hi)


def transform_line(l: np.ndarray, H: np.ndarray) -> np.ndarray:
    """Image of a line under the point map ``x' = H x``: ``H^-T l``."""
    return np.linalg.solve(np.asarray(H, dtype=float).T, np.asarray(l, dtype=float))


def dehomogenize(x: np.ndarray) -> np.ndarray:
    """(..., 3) homogeneous points to (..., 2)."""
    x = np.asarray(x, dtype=float)
    return x[..., :2] / x[..., 2:3]


def pole(C: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Pole of a line with respect to a conic, homogeneous: ``C^-1 l``."""
    return np.linalg.solve(symmetrize(C), np.asarray(line, dtype=float))


def polar(C: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Polar line of a point (homogeneous (3,) or Euclidean (2,)): ``C x``."""
    p = np.asarray(point, dtype=float)
    if p.shape == (2,):
        p = np.append(p, 1.0)
    return symmetrize(C) @ p


def center_from_vanishing_line(C: np.ndarray, vanishing_line: np.ndarray) -> np.ndarray:
    """Image of a circle's centre: the pole of the plane's vanishing line w.r.t. its image.

    Parameters
    ----------
    C : (3, 3) image conic of the circle (pixels, or any frame the line is in)
    vanishing_line : (3,) the target plane's vanishing line in the same frame

    Returns
    -------
    (2,) the image of the circle's centre.
    """
    return dehomogenize(pole(C, vanishing_line))


def vanishing_line(H: np.ndarray) -> np.ndarray:
    """Vanishing line of a plane mapped by ``H`` (plane to image): ``H^-T (0, 0, 1)``."""
    return transform_line(np.array([0.0, 0.0, 1.0]), H)


def intersect_line_conic(C: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Real intersection points of a line and a conic.

    The line is parametrised by two points on it, ``x(s) = p + s q``; ``x^T C x = 0`` is a
    quadratic in s.

    Returns
    -------
    (k, 3) homogeneous points, k in {0, 1, 2}, each of unit norm.
    """
    C = symmetrize(C)
    l = np.asarray(line, dtype=float)
    l = l / np.linalg.norm(l)
    # two orthonormal points spanning the line (vectors orthogonal to l)
    _, _, Vt = np.linalg.svd(l[None, :])
    p, q = Vt[1], Vt[2]
    a = q @ C @ q
    b = 2.0 * (p @ C @ q)
    c = p @ C @ p
    scale = max(abs(a), abs(b), abs(c))
    if scale == 0:
        return np.zeros((0, 3))
    a, b, c = a / scale, b / scale, c / scale
    disc = b * b - 4 * a * c
    if disc < -1e-14:
        return np.zeros((0, 3))
    disc = max(disc, 0.0)
    pts = []
    if abs(a) < 1e-14:  # one root at infinity in s: x = q
        pts.append(q)
        if abs(b) > 1e-14:
            pts.append(p - (c / b) * q)
    else:
        sq = np.sqrt(disc)
        # numerically stable roots of a s^2 + b s + c
        t = -0.5 * (b + np.copysign(sq, b))
        roots = [t / a] + ([c / t] if t != 0 else [])
        for s in roots[: 1 if disc == 0 else 2]:
            pts.append(p + s * q)
    pts = np.array(pts)
    return pts / np.linalg.norm(pts, axis=1, keepdims=True)


# ---------------------------------------------------------------------- fitting
def fit_ellipse_direct(points: np.ndarray) -> np.ndarray:
    """Direct least-squares ellipse fit (Fitzgibbon, in Halir and Flusser's stable form).

    Minimises the algebraic distance subject to ``4 a c - b^2 = 1``, which guarantees an
    ellipse. The data are first normalised (centroid 0, unit scale) so that the scatter
    matrices are well conditioned, and the conic is mapped back.

    Parameters
    ----------
    points : (N, 2), N >= 5

    Returns
    -------
    (3, 3) normalised conic.

    Examples
    --------
    >>> t = np.linspace(0, 2 * np.pi, 50)
    >>> C = fit_ellipse_direct(np.c_[3 + 2 * np.cos(t), 1 + np.sin(t)])
    >>> np.round(conic_to_ellipse(C)[1], 6).tolist()
    [2.0, 1.0]
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(pts) < 5 or not np.all(np.isfinite(pts)):
        raise InputError("an ellipse fit needs at least 5 finite points")
    C = fit_ellipses_direct([pts])[0]
    if C is None:
        raise InputError("the points do not determine an ellipse (collinear or degenerate)")
    return C


def _monomials(q: np.ndarray) -> np.ndarray:
    """xi = (x^2, x y, y^2, x, y, 1) of points (..., 2): (..., 6)."""
    x, y = q[..., 0], q[..., 1]
    return np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], axis=-1)


def _set_frames(X: np.ndarray, seg: np.ndarray, m: int):
    """Each point set's well-conditioned frame, centroid 0 and RMS radius sqrt(2): its centre
    (m, 2), scale (m,) and the points in it, q = (x - centre) scale (N, 2)."""
    count = np.maximum(np.bincount(seg, minlength=m), 1)
    center = segment_sum(X, seg, m) / count[:, None]
    off = X - center.take(seg, axis=0)
    rms = np.sqrt(np.bincount(seg, np.sum(off * off, axis=1), m) / count)
    scale = np.sqrt(2.0) / np.maximum(rms, 1e-300)
    return center, scale, off * scale.take(seg)[:, None]


def _pixel_conics(a: np.ndarray, center: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """(m, 3, 3) pixel conics (not normalised) of conic vectors a (m, 6), coefficients of
    (x^2, x y, y^2, x, y, 1) in the frames q = (x - center) scale of :func:`_set_frames`:
    C = T^T Cq T with T = [[s, 0, -s cx], [0, s, -s cy], [0, 0, 1]]."""
    A, B, C, D, E, F = a.T
    Cq = np.stack([A, B / 2, D / 2, B / 2, C, E / 2, D / 2, E / 2, F], axis=1).reshape(-1, 3, 3)
    T = np.zeros_like(Cq)
    T[:, 0, 0] = T[:, 1, 1] = scale
    T[:, :2, 2] = -scale[:, None] * center
    T[:, 2, 2] = 1.0
    return np.einsum("kji,kjl,klm->kim", T, Cq, T)


def _direct_from_scatter(S: np.ndarray, has: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Halir and Flusser's direct ellipse fits from the 6x6 scatter matrices ``S`` (m, 6, 6)
    of the monomials (x^2, x y, y^2, x, y, 1), in whatever frame they were summed.

    Returns the conic vectors (m, 6) in that frame and which are ellipses (``has``: the sets
    with enough points to try)."""
    m = len(S)
    S1, S2, S3 = S[:, :3, :3], S[:, :3, 3:], S[:, 3:, 3:]
    # a singular S3 (collinear points) would stop the whole batch: such sets are left out
    good = has & (np.abs(np.linalg.det(S3)) > 1e-12 * np.einsum("kii->k", S3) ** 3)
    Tm = np.zeros_like(S3)
    if good.any():
        Tm[good] = -np.linalg.solve(S3[good], np.transpose(S2[good], (0, 2, 1)))
    M = S1 + S2 @ Tm
    M = np.stack([M[:, 2] / 2.0, -M[:, 1], M[:, 0] / 2.0], axis=1)  # C1^-1 M
    M[~good] = np.eye(3)
    w, V = np.linalg.eig(M)
    V, w = np.real(V), np.real(w)
    cond = 4 * V[:, 0, :] * V[:, 2, :] - V[:, 1, :] ** 2  # per eigenvector (column)
    score = np.where(cond > 0, np.abs(w), np.inf)
    pick = np.argmin(score, axis=1)
    valid = good & np.isfinite(score[np.arange(m), pick])
    a1 = V[np.arange(m), :, pick]
    return np.concatenate([a1, np.einsum("kij,kj->ki", Tm, a1)], axis=1), valid


def _direct_fits(X: np.ndarray, seg: np.ndarray, m: int, weights: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Direct fits of many point sets given concatenated, each point with its set's index.

    Parameters
    ----------
    X : (N, 2) points; seg : (N,) int in [0, m), any order; weights : (N,) optional >= 0

    Returns
    -------
    conics : (m, 3, 3) normalised conics (identity where a fit fails)
    valid : (m,) bool
    """
    has = np.bincount(seg, minlength=m) >= 5
    c, scale, q = _set_frames(X, seg, m)
    D = _monomials(q)
    if weights is not None:
        D = D * np.sqrt(weights)[:, None]
    # the 6x6 scatter matrix of every set
    a, valid = _direct_from_scatter(segment_gram(D, seg, m)[0], has)
    C = _pixel_conics(a, c, scale)
    norm = np.linalg.norm(C, axis=(1, 2))
    valid &= np.isfinite(norm) & (norm > 0)
    C[valid] = normalize_conics(C[valid])
    C[~valid] = np.eye(3)
    return C, valid


def fit_ellipses_direct(point_sets: list[np.ndarray], weights: list[np.ndarray] | None = None
                        ) -> list[np.ndarray | None]:
    """:func:`fit_ellipse_direct` for many point sets in one batch (None where one fails).

    The scatter matrices of all sets are summed per set and the 3x3 reduced eigenproblems
    solved as one stack. ``weights`` (per set, (K_i,) >= 0) weight each point's algebraic
    residual.
    """
    sets = [np.asarray(P, dtype=float).reshape(-1, 2) for P in point_sets]
    out: list[np.ndarray | None] = [None] * len(sets)
    use = [k for k, P in enumerate(sets) if len(P) >= 5 and np.all(np.isfinite(P))]
    if not use:
        return out
    sizes = np.array([len(sets[k]) for k in use])
    seg = np.repeat(np.arange(len(use)), sizes)
    X = np.vstack([sets[k] for k in use])
    w = None if weights is None else \
        np.concatenate([np.asarray(weights[k], float).reshape(-1) for k in use])
    C, valid = _direct_fits(X, seg, len(use), w)
    for j, k in enumerate(use):
        if valid[j]:
            out[k] = C[j]
    return out


def _ellipse_params(C: np.ndarray) -> np.ndarray:
    c, axes, ang = conic_to_ellipse(C)
    return np.array([c[0], c[1], axes[0], axes[1], ang])


def _params_conic(p: np.ndarray) -> np.ndarray:
    return normalize_conic(ellipse_to_conic(p[:2], p[2:4], p[4]))


#: Halley steps of the foot-point iteration stop below this (rad): the error a step leaves is
#: of order its cube, about 1e-12 rad. A Newton step (taken where Halley's correction is not
#: trusted) stops below ``_FOOT_STEP_TOL``: its error is of order its square, 1e-10 rad.
_HALLEY_STEP_TOL = 1e-4
_FOOT_STEP_TOL = 1e-5
#: ... and in float32 (:func:`ellipse_foot_frames` with ``single``), whose own rounding is
#: 1e-7 rad, or where only distances are wanted (``loose``): a Halley step below 1e-2 rad
#: leaves about 1e-6 rad, a Newton step below 1e-3 rad as much. The edge pass needs no more:
#: an edge point is its pixel moved by w z (under 2 px) along the normal, so a normal off by
#: 1e-6 rad slides it along the edge by 2e-6 px, and the distance, stationary at the foot
#: point, is off by R 1e-12 px. Nearly every band pixel then stops after its first step,
#: where the strict tolerances take a second.
_HALLEY_STEP_TOL_LOOSE = 1e-2
_FOOT_STEP_TOL_LOOSE = 1e-3


def _foot_point_frames(params: np.ndarray, points: np.ndarray, start, owner, iters: int = 30,
                       single: bool = False, loose: bool = False):
    """The foot-point iteration of :func:`ellipse_foot_points`, started from ``start`` (None,
    or the (cos t, sin t) of starting angles); returns cos t, sin t, the points in the ellipse
    frame (px, py) and the per-point (a, b, cos angle, sin angle). ``single``: the iteration
    (not the frame) in float32 (see :func:`ellipse_foot_frames`); it and ``loose`` stop at
    the looser tolerances."""
    P = np.asarray(params, dtype=float)
    xc, yc, a, b, ang = P.T
    c, s = np.cos(ang), np.sin(ang)  # once per ellipse when an owner index is given
    if single:  # (the semi-axes in the iteration's type before they are spread per point)
        a, b = a.astype(np.float32), b.astype(np.float32)
    if owner is not None:
        xc, yc, a, b, c, s = (v.take(owner) for v in (xc, yc, a, b, c, s))
    X = np.asarray(points, dtype=float)
    dx, dy = X[:, 0] - xc, X[:, 1] - yc
    px = c * dx + s * dy
    py = c * dy - s * dx
    if single:
        px, py = px.astype(np.float32), py.astype(np.float32)
    if a.shape != px.shape:
        a, b = np.broadcast_to(a, px.shape), np.broadcast_to(b, px.shape)
    if start is None:
        # the eccentric angle, atan2(a py, b px), as its cosine and sine (angle 0 for a point
        # at the centre)
        u, v = b * px, a * py
        r = np.sqrt(u * u + v * v)
        if r.size and not r.min() > 0:
            zero = ~(r > 0)
            u[zero], v[zero], r[zero] = 1.0, 0.0, 1.0
        inv = 1.0 / r
        ct, st = u * inv, v * inv
    else:
        ct, st = (np.asarray(v, dtype=float).reshape(-1) for v in start)
    e = a * a - b * b
    apx, bpy = a * px, b * py
    tols = (_HALLEY_STEP_TOL_LOOSE, _FOOT_STEP_TOL_LOOSE) if single or loose else \
        (_HALLEY_STEP_TOL, _FOOT_STEP_TOL)
    ct, st, slope = _foot_iteration(ct, st, e, apx, bpy, iters, *tols)
    # D(t), the squared distance, has D' = -2 f and D'' = -2 f': where f' >= 0 at the last
    # step the iteration found a farthest point, not the nearest (a point deep inside the flat
    # side of an eccentric ellipse, whose eccentric angle is far from its foot point's). Those
    # points start again from the nearest of a coarse ring of angles.
    far = np.flatnonzero(slope >= 0)
    if len(far):
        ring = np.linspace(-np.pi, np.pi, _FOOT_RESTARTS, endpoint=False)
        rc, rs = np.cos(ring), np.sin(ring)
        ai, bi = a.take(far)[:, None], b.take(far)[:, None]
        gap = (ai * rc - px.take(far)[:, None]) ** 2 + (bi * rs - py.take(far)[:, None]) ** 2
        best = np.argmin(gap, axis=1)
        ct[far], st[far], _ = _foot_iteration(rc[best], rs[best], e.take(far),
                                              apx.take(far), bpy.take(far), iters, *tols)
    inv = 1.0 / np.sqrt(ct * ct + st * st)  # rotations keep |(cos, sin)| = 1 to rounding
    return ct * inv, st * inv, px, py, a, b, c, s


#: Angles tried for the points whose iteration found a farthest point (4 degree steps).
_FOOT_RESTARTS = 90


def _foot_iteration(ct, st, e, apx, bpy, iters: int, halley_tol: float = _HALLEY_STEP_TOL,
                    newton_tol: float = _FOOT_STEP_TOL):
    """Foot points' (cos t, sin t) from starting ones, where ``e = a^2 - b^2`` and
    ``apx, bpy`` are a px and b py per point (see :func:`_foot_point_frames`), and f' at each
    point's last step."""
    # Halley's method on f(t) = e s c - a px s + b py c, whose derivatives are cheap:
    # f' = e (c^2 - s^2) - a px c - b py s and f'' = -3 e s c - f. Its step
    # f f' / (f'^2 - f f'' / 2) converges cubically; where the denominator is below half of
    # f'^2 (far from the root, near the evolute) Newton's f / f' is taken instead. t is
    # carried as (cos t, sin t) and turned by the rotation of angle 2 atan(dt / 2),
    # ((1 - h^2), 2 h) / (1 + h^2) with h = dt / 2: exactly a rotation, without a
    # trigonometric function, and within dt^3 / 12 of the step. All points step together while
    # many move (a point that has stopped takes no further step: each point's result is its
    # own, whatever else is in the batch); once fewer than half move (after the first step
    # in float32, whose looser tolerance most points meet at once), those are iterated alone.
    idx = None
    cti, sti, ei, ai, bi = ct, st, e, apx, bpy
    # (keeps 0 / 0 at 0 where a point sits at a circle's centre; 1e-300 is 0 in float32)
    tiny = 1e-300 if np.result_type(ct, e) == np.float64 else np.float32(1e-37)
    slope = None  # each point's f' at its last step: its sign tells a nearest point (f' < 0)
    active = None  # which of the points iterated still step (None: all)
    for _ in range(iters):
        esc = ei * sti * cti
        f = esc - ai * sti + bi * cti
        fp = ei * (cti * cti - sti * sti) - ai * cti - bi * sti
        if idx is None:
            slope = fp if active is None else np.where(active, fp, slope)
        else:
            slope[idx] = fp if active is None else np.where(active, fp, slope[idx])
        fp2 = fp * fp
        den = fp2 + 0.5 * f * (3.0 * esc + f)
        newton = ~(den > 0.5 * fp2)
        den = np.where(newton, fp2, den)
        # (f' = 0: no step; such a point is then started again, see _foot_point_frames)
        dt = np.minimum(np.maximum(f * fp / (den + tiny), -0.5), 0.5)  # (np.clip's cost)
        if active is not None:
            dt = np.where(active, dt, 0.0)  # a turn by 0 leaves (cos t, sin t) exactly
        h = 0.5 * dt
        h2 = h * h
        k = 1.0 / (1.0 + h2)
        cd, sd = (1.0 - h2) * k, dt * k
        cti, sti = cti * cd + sti * sd, sti * cd - cti * sd  # t <- t - dt
        if idx is None:
            ct, st = cti, sti
        else:
            ct[idx], st[idx] = cti, sti
        # no further step once what the last one leaves is below ~1e-10 rad: the distance is
        # stationary in t at the foot point, so it is then off by ~R 1e-20 px, the normal by
        # 1e-10 rad
        size = np.abs(dt)
        go = (size >= halley_tol) | (newton & (size >= newton_tol))
        moving = int(np.count_nonzero(go))
        if moving == 0:
            break
        active = go
        if moving < 0.5 * len(go):
            sel = np.flatnonzero(go)
            idx = sel if idx is None else idx[sel]
            cti, sti, ei, ai, bi = cti[sel], sti[sel], ei[sel], ai[sel], bi[sel]
            active = None
    return ct, st, slope


def _foot_normals(ct, st, px, py, a, b):
    """Outward unit normals (ellipse frame) at the foot points (a cos t, b sin t) of the
    points (px, py), and the points' signed distances along them (positive outside)."""
    nx, ny = b * ct, a * st
    inv = 1.0 / np.sqrt(nx * nx + ny * ny)
    nx, ny = nx * inv, ny * inv
    return nx, ny, nx * (px - a * ct) + ny * (py - b * st)


def ellipse_foot_points(params: np.ndarray, points: np.ndarray, iters: int = 30,
                        t0: np.ndarray | None = None, owner: np.ndarray | None = None,
                        loose: bool = False):
    """Orthogonal projections of points onto an ellipse.

    Newton's method on the foot-point condition in the ellipse's own frame,
    ``f(t) = (a^2 - b^2) sin t cos t - a px sin t + b py cos t = 0``, started from the
    point's eccentric angle. Suited to points near the ellipse (edge points).

    Parameters
    ----------
    params : (5,) ``(xc, yc, a, b, angle)``, or (N, 5), one ellipse per point, or (M, 5), one
        row per ellipse with ``owner`` naming each point's row (batched fits)
    points : (N, 2)
    t0 : (N,) optional starting angles (e.g. the previous iteration's foot points)
    owner : (N,) optional int, each point's ellipse (row of ``params``)
    loose : stop at the looser step tolerances of :func:`ellipse_foot_frames`'s float32 (the
        angles and normals then within about 1e-6 rad): where only the distances are wanted,
        which are stationary in the angle at the foot point, so off by R 1e-12 px

    Returns
    -------
    t : (N,) eccentric angles of the foot points
    local : (N, 2) the points in the ellipse frame
    signed_distance : (N,) positive outside
    normal : (N, 2) outward unit normals at the foot points (ellipse frame)

    >>> t, local, d, n = ellipse_foot_points(np.array([0, 0, 2.0, 1.0, 0]),
    ...                                      np.array([[3.0, 0], [0, -0.5]]))
    >>> d.round(12).tolist(), n.round(12).tolist()
    ([1.0, -0.5], [[1.0, 0.0], [0.0, -1.0]])
    """
    start = None if t0 is None else (np.cos(t0), np.sin(t0))
    ct, st, px, py, a, b, _, _ = _foot_point_frames(params, points, start, owner, iters,
                                                    loose=loose)
    nx, ny, sd = _foot_normals(ct, st, px, py, a, b)
    return np.arctan2(st, ct), np.stack([px, py], axis=1), sd, np.stack([nx, ny], axis=1)


def ellipse_foot_frames(params: np.ndarray, points: np.ndarray, owner: np.ndarray,
                        single: bool = False):
    """Signed orthogonal distances and foot-point normals of points near many ellipses: the
    part of :func:`ellipse_foot_points` a caller needs for every point, with the foot points'
    angles as (cos t, sin t), so that ``arctan2`` is paid only where the angle is wanted.

    Parameters
    ----------
    params : (M, 5) ``(xc, yc, a, b, angle)`` per ellipse; points : (N, 2); owner : (N,) int
    single : iterate in float32 from each point's coordinates in its ellipse's frame (taken in
        float64), to float32's looser step tolerances: twice numpy's throughput and most
        points done after one step, for distances within a few 1e-6 px and normals within
        about 1e-6 rad of float64's for points within tens of px of their centre (the
        float32 results are returned)

    Returns
    -------
    signed_distance : (N,) positive outside
    normal : (N, 2) outward unit normals at the foot points (ellipse frame)
    cos_t, sin_t : (N,) the foot points' eccentric angles

    >>> d, n, c, s = ellipse_foot_frames(np.array([[0, 0, 2.0, 1.0, 0]]),
    ...                                  np.array([[3.0, 0], [0, -0.5]]), np.array([0, 0]))
    >>> d.round(12).tolist(), np.arctan2(s, c).round(12).tolist()
    ([1.0, -0.5], [0.0, -1.570796326795])
    """
    ct, st, px, py, a, b, _, _ = _foot_point_frames(params, points, None, owner, single=single)
    nx, ny, sd = _foot_normals(ct, st, px, py, a, b)
    return sd, np.stack([nx, ny], axis=1), ct, st


def ellipse_signed_distances(params: np.ndarray, points: np.ndarray,
                             owner: np.ndarray | None = None, loose: bool = False
                             ) -> np.ndarray:
    """Signed orthogonal distances (positive outside) of points to ellipses: the distances of
    :func:`ellipse_foot_points` (same arguments) without the angles and normals that most
    callers drop.

    >>> ellipse_signed_distances(np.array([0, 0, 2.0, 1.0, 0]),
    ...                          np.array([[3.0, 0], [0, -0.5]])).round(12).tolist()
    [1.0, -0.5]
    """
    ct, st, px, py, a, b, _, _ = _foot_point_frames(params, points, None, owner, loose=loose)
    return _foot_normals(ct, st, px, py, a, b)[2]


def ellipse_distances(C: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Signed orthogonal distances of points to an ellipse (positive outside)."""
    return ellipse_signed_distances(_ellipse_params(C), points)


def _loss_weights(r: np.ndarray, loss: str, f_scale: float) -> np.ndarray:
    """IRLS weights rho'(z), z = (r / f_scale)^2, of scipy's robust losses.

    Minimising sum rho(z_i) by iteratively reweighted least squares with these weights has the
    same stationary points as the robust problem itself.
    """
    return loss_weights_of_z((r / f_scale) ** 2, loss)


def loss_weights_of_z(z: np.ndarray, loss: str) -> np.ndarray:
    """:func:`_loss_weights` from the squared scaled residuals z themselves."""
    if loss == "linear":
        return np.ones_like(z)
    if loss == "soft_l1":
        return 1.0 / np.sqrt(1.0 + z)
    if loss == "huber":
        return np.where(z <= 1.0, 1.0, 1.0 / np.sqrt(np.maximum(z, 1.0)))
    if loss == "cauchy":
        return 1.0 / (1.0 + z)
    raise ValueError(f"unknown loss {loss!r}")


@dataclass(frozen=True)
class EllipseFit:
    """Result of a geometric ellipse fit.

    Attributes
    ----------
    conic : (3, 3) normalised conic
    rms : float, RMS orthogonal residual of the inliers (same unit as the points)
    inliers : (N,) bool
    residuals : (N,) signed orthogonal residuals of all points
    params : (5,) the fitted (xc, yc, a, b, angle), as the fit parametrises it
    """

    conic: np.ndarray
    rms: float
    inliers: np.ndarray
    residuals: np.ndarray
    params: np.ndarray | None = None

    def ellipse(self) -> tuple[np.ndarray, np.ndarray, float]:
        """Centre, semi-axes (a >= b) and the a axis' angle in (-pi/2, pi/2], as
        :func:`conic_to_ellipse` gives them, without going through the conic."""
        if self.params is None:
            return conic_to_ellipse(self.conic)
        xc, yc, a, b, ang = self.params
        if a < b:
            a, b, ang = b, a, ang + np.pi / 2
        ang = (ang + np.pi / 2) % np.pi - np.pi / 2
        if ang <= -np.pi / 2:
            ang += np.pi
        return np.array([xc, yc]), np.array([a, b]), float(ang)


def fit_ellipse_geometric(points: np.ndarray, C0: np.ndarray | None = None,
                          loss: str = "linear", f_scale: float = 1.0,
                          outlier_sigma: float | None = None, max_rounds: int = 3,
                          step_tol: float = 1e-9, weights: np.ndarray | None = None
                          ) -> EllipseFit:
    """Orthogonal-distance ellipse fit (Levenberg-Marquardt; one-set form of
    :func:`fit_ellipses_geometric`).

    The residual of a point is its signed distance to the ellipse along the normal at its
    foot point. By the envelope theorem its derivative w.r.t. a parameter is
    ``n . (d p_local - d X)`` at the fixed foot point, so the Jacobian is analytic.

    Parameters
    ----------
    points : (N, 2)
    C0 : initial conic; the direct fit if None
    loss, f_scale : ``"linear"``, or a robust loss as in ``scipy.optimize.least_squares``
        (``"soft_l1"``, ``"huber"``, ``"cauchy"``) with scale ``f_scale``, solved by IRLS
    outlier_sigma : if given, points farther than ``outlier_sigma`` times the robust residual
        spread (1.4826 MAD) are dropped and the fit repeated, up to ``max_rounds`` times.
    step_tol : the iteration stops when no parameter moves by more than this (px, rad); a
        coarse value suffices for intermediate fits.
    weights : (N,) optional relative inverse variances of the points (normalised to mean 1);
        outliers are judged on the standardised residuals.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    C = fit_ellipse_direct(pts) if C0 is None else normalize_conic(C0)
    fit = fit_ellipses_geometric([pts], [C], None if weights is None else [weights], loss,
                                 f_scale, outlier_sigma, max_rounds, step_tol)[0]
    if fit is None:
        raise InputError("too few inlier points for an ellipse fit")
    return fit


def _foot_residual_jacobian(params: np.ndarray, points: np.ndarray, start=None, owner=None):
    """Signed orthogonal distances and their Jacobian w.r.t. (xc, yc, a, b, angle).

    By the envelope theorem the foot point may be held fixed when differentiating, so
    ``d r / d p = n . (d p_local / d p)`` at the foot point. ``params`` is per point (N, 5),
    or per ellipse with ``owner``; ``start`` is an optional (cos t, sin t) to start from.
    Returns the distances, the (N, 5) Jacobian and the foot points' (cos t, sin t).
    """
    ct, st, px, py, a, b, c, s = _foot_point_frames(params, points, start, owner)
    nx, ny, d = _foot_normals(ct, st, px, py, a, b)
    J = np.empty((len(d), 5))
    J[:, 0] = -nx * c + ny * s
    J[:, 1] = -nx * s - ny * c
    J[:, 2] = -nx * ct
    J[:, 3] = -ny * st
    J[:, 4] = nx * py - ny * px
    return d, J, (ct, st)


def fit_ellipses_geometric(point_sets: list[np.ndarray], initial: list[np.ndarray] | None = None,
                           weights: list[np.ndarray] | None = None, loss: str = "linear",
                           f_scale: float = 1.0, outlier_sigma: float | None = None,
                           max_rounds: int = 3, step_tol: float = 1e-9,
                           max_iter: int = 50,
                           initial_params: list[np.ndarray] | None = None
                           ) -> list[EllipseFit | None]:
    """:func:`fit_ellipse_geometric` for many ellipses at once.

    The same estimator (orthogonal distances, IRLS robust loss, MAD outlier rounds), but every
    Levenberg-Marquardt step treats all ellipses together: the points are concatenated, the
    5x5 normal equations are summed per ellipse with ``np.add.reduceat`` and solved as one
    batch, and each ellipse keeps its own damping and stops on its own. Detection fits dozens
    of small ellipses, where one fit at a time spends its time in Python overhead.

    Parameters
    ----------
    point_sets : per ellipse, (K_i, 2) points, K_i >= 5
    initial : per ellipse, an initial conic; the direct fit if None
    weights : per ellipse, (K_i,) relative inverse variances (each set normalised to mean 1)
    initial_params : per ellipse, an initial (xc, yc, a, b, angle) instead of a conic (e.g. a
        previous fit's ``params``); takes precedence over ``initial``

    Returns
    -------
    per ellipse, an :class:`EllipseFit`, or None where the fit failed (too few points, no
    ellipse).
    """
    m = len(point_sets)
    out: list[EllipseFit | None] = [None] * m
    pts, p0, wts, owner = [], [], [], []
    sets = [np.asarray(P, dtype=float).reshape(-1, 2) for P in point_sets]
    need = [k for k in range(m) if (initial_params is None or initial_params[k] is None)
            and (initial is None or initial[k] is None)]
    direct: dict[int, np.ndarray | None] = dict.fromkeys(need)
    fitted = [(k, C) for k, C in zip(need, fit_ellipses_direct([sets[k] for k in need]))
              if C is not None]
    if fitted:
        dp, dok = conics_to_ellipses(np.array([C for _, C in fitted]))
        for (k, _), p_, o in zip(fitted, dp, dok):
            direct[k] = p_ if o else None
    # the given initial conics, converted in one batch (a round of calibration passes
    # thousands)
    given = [k for k in range(m) if k not in direct and
             (initial_params is None or initial_params[k] is None)]
    from_conic: dict[int, np.ndarray | None] = {}
    if given:
        Cs = np.array([np.asarray(initial[k], dtype=float) for k in given])
        finite = np.all(np.isfinite(Cs), axis=(1, 2))
        Cs[~finite] = np.eye(3)
        gp, gok = conics_to_ellipses(Cs)
        for k, p_, o, f in zip(given, gp, gok, finite):
            from_conic[k] = p_ if (o and f and np.all(np.isfinite(p_))) else None
    for k, P in enumerate(sets):
        if initial_params is not None and initial_params[k] is not None:
            p0.append(np.asarray(initial_params[k], dtype=float).copy())
        else:
            start = direct[k] if k in direct else from_conic[k]
            if start is None:
                continue
            p0.append(start.copy())
        w = np.ones(len(P)) if weights is None or weights[k] is None else \
            np.asarray(weights[k], dtype=float).reshape(-1)
        if len(w) != len(P) or not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
            raise InputError("ellipse-fit weights must be finite, non-negative, not all zero")
        pts.append(P)
        wts.append(w / w.mean())
        owner.append(k)
    if not owner:
        return out
    sizes = np.array([len(P) for P in pts])
    seg = np.repeat(np.arange(len(pts)), sizes)
    X = np.vstack(pts)
    prior = np.concatenate(wts)
    params = np.array(p0)
    inl = np.ones(len(X), bool)
    alive = np.ones(len(pts), bool)

    todo = np.ones(len(pts), bool)
    for _ in range(max_rounds):
        params = _batched_lm(params, X, seg, prior * inl, loss, f_scale, step_tol, max_iter,
                             active=todo)
        params[:, 2:4] = np.abs(params[:, 2:4])
        if outlier_sigma is None:
            break
        r = np.sqrt(prior) * ellipse_signed_distances(params, X, owner=seg)
        # robust spread of each ellipse's inlier residuals, all ellipses at once
        n_in = np.bincount(seg, inl.astype(float), len(pts))
        spread = 1.4826 * segment_mad(r[inl], seg[inl], len(pts))
        new_inl = np.abs(r) <= outlier_sigma * np.maximum(np.nan_to_num(spread), 1e-12)[seg]
        n_new = np.bincount(seg, new_inl.astype(float), len(pts))
        alive &= (n_in >= 5) & (n_new >= 5)
        changed = np.bincount(seg, (new_inl != inl).astype(float), len(pts)) > 0
        todo = alive & changed
        inl = np.where(todo[seg], new_inl, inl)
        if not todo.any():
            break
    r_all = ellipse_signed_distances(params, X, owner=seg)
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    for e, k in enumerate(owner):
        sl = slice(starts[e], starts[e] + sizes[e])
        if not alive[e] or not np.all(np.isfinite(params[e])) or min(params[e][2:4]) <= 0:
            continue
        ri, ii = r_all[sl], inl[sl].copy()
        out[k] = EllipseFit(_params_conic(params[e]), float(np.sqrt(np.mean(ri[ii] ** 2))),
                            ii, ri, params[e].copy())
    return out


def _batched_lm(params, X, seg, prior, loss, f_scale, step_tol, max_iter, active=None):
    """Levenberg-Marquardt over many independent ellipses (see fit_ellipses_geometric).

    Each iteration works on the points of the ellipses still active only, so the few slow
    ones do not make the converged ones pay.
    """
    params = params.copy()
    n = len(params)
    sq = np.sqrt(prior)
    lam = np.full(n, 1e-4)
    r, J, (Tc, Ts) = _foot_residual_jacobian(params, X, owner=seg)
    w = prior * _loss_weights(sq * r, loss, f_scale)
    starts = np.concatenate([[0], np.flatnonzero(np.diff(seg)) + 1])
    cost = np.add.reduceat(w * r * r, starts)
    active = np.ones(n, bool) if active is None else active.copy()
    eye = np.eye(5)
    for _ in range(max_iter):
        act = np.flatnonzero(active)
        if len(act) == 0:
            break
        idx = np.flatnonzero(active[seg])
        sg = seg[idx]
        st = np.concatenate([[0], np.flatnonzero(np.diff(sg)) + 1])
        Ja, ra, wa = J[idx], r[idx], w[idx]
        JW = Ja * wa[:, None]
        A = np.add.reduceat(JW[:, :, None] * Ja[:, None, :], st)
        g = np.add.reduceat(JW * ra[:, None], st)
        D = np.einsum("kii->ki", A)[:, :, None] * eye + 1e-12 * eye
        try:
            step = -np.linalg.solve(A + lam[act, None, None] * D, g[:, :, None])[..., 0]
        except np.linalg.LinAlgError:
            lam[act] *= 10.0
            active &= lam < 1e8
            continue
        trial = params[act] + step
        pos = np.searchsorted(act, sg)  # each active point's row in act
        r_new, J_new, (Tc_new, Ts_new) = _foot_residual_jacobian(trial, X[idx],
                                                                 (Tc[idx], Ts[idx]), pos)
        cost_new = np.add.reduceat(wa * r_new * r_new, st)
        ok = np.isfinite(cost_new) & (cost_new <= cost[act])
        okp = ok[pos]
        params[act[ok]] = trial[ok]
        r[idx[okp]] = r_new[okp]
        J[idx[okp]] = J_new[okp]
        Tc[idx[okp]], Ts[idx[okp]] = Tc_new[okp], Ts_new[okp]
        w[idx[okp]] = prior[idx[okp]] * _loss_weights(sq[idx[okp]] * r_new[okp], loss, f_scale)
        drop = cost[act] - cost_new
        new_cost = np.add.reduceat(w[idx] * r[idx] ** 2, st)
        lam[act] = np.where(ok, np.maximum(lam[act] / 10.0, 1e-9), lam[act] * 10.0)
        cost[act] = np.where(ok, new_cost, cost[act])
        small = np.abs(step).max(axis=1) < step_tol
        done = ok & (small | (drop <= 1e-12 * np.maximum(new_cost, 1e-300)))
        active[act[done]] = False
        active &= lam < 1e8  # no descent left
    return params


# ---------------------------------------------------------------------- intersections
def _det_cubic(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Coefficients (highest first) of the cubic det(A + lam B), exact by interpolation."""
    lams = np.array([-1.0, 0.0, 1.0, 2.0])
    dets = np.array([np.linalg.det(A + lam * B) for lam in lams])
    return np.linalg.solve(np.vander(lams, 4), dets)


def _split_degenerate(G: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Split a rank-2 degenerate conic ``g h^T + h g^T`` into its two real lines.

    adj(G) = -(g x h)(g x h)^T gives the lines' meeting point p = g x h, and
    G + [p]_x = 2 h g^T has rank one (Richter-Gebert, Perspectives on Projective Geometry,
    11.3). Returns None when the lines are complex.
    """
    G = symmetrize(G)
    Badj = np.array([[np.linalg.det(np.delete(np.delete(G, i, 0), j, 1)) * (-1) ** (i + j)
                      for j in range(3)] for i in range(3)])
    i = int(np.argmax(np.abs(np.diag(Badj))))
    if Badj[i, i] > 1e-12 * np.abs(Badj).max():
        return None  # complex conjugate line pair
    beta = np.sqrt(max(-Badj[i, i], 0.0))
    if beta == 0:  # a double line: G = g g^T
        w, V = np.linalg.eigh(G)
        k = int(np.argmax(np.abs(w)))
        g = V[:, k] * np.sqrt(abs(w[k]))
        return g, g
    p = Badj[:, i] / beta
    px = np.array([[0, -p[2], p[1]], [p[2], 0, -p[0]], [-p[1], p[0], 0]])
    M = G + px
    r, c = np.unravel_index(np.argmax(np.abs(M)), M.shape)
    return M[r, :].copy(), M[:, c].copy()


def intersect_conics(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Real intersection points of two conics (homogeneous, unit norm, up to 4).

    A degenerate member ``A + lam B`` of the pencil is split into two lines, each of which is
    intersected with ``A``. Every real root ``lam`` of the cubic is tried and the candidate set
    with the smallest algebraic residual on both conics is kept. Inputs should be well scaled
    (see :func:`common_tangents` for how they are normalised there).
    """
    A = normalize_conic(A)
    B = normalize_conic(B)
    best, best_err = np.zeros((0, 3)), np.inf
    roots = np.roots(_det_cubic(A, B))
    for lam in roots:
        if abs(lam.imag) > 1e-7 * max(1.0, abs(lam)):
            continue
        split = _split_degenerate(A + lam.real * B)
        if split is None:
            continue
        pts = [x for line in split for x in intersect_line_conic(A, line)]
        if not pts:
            continue
        pts = np.array(pts)
        err = max(np.max(np.abs(np.einsum("ni,ij,nj->n", pts, A, pts))),
                  np.max(np.abs(np.einsum("ni,ij,nj->n", pts, B, pts))))
        if len(pts) > len(best) or (len(pts) == len(best) and err < best_err):
            best, best_err = pts, err
    return _polish_intersections(A, B, best)


def _polish_intersections(A: np.ndarray, B: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Newton steps on (x^T A x, x^T B x, |x|^2 - 1) = 0 for each point."""
    out = []
    for x in pts:
        x = x / np.linalg.norm(x)
        for _ in range(8):
            F = np.array([x @ A @ x, x @ B @ x, x @ x - 1.0])
            J = np.stack([2 * A @ x, 2 * B @ x, 2 * x])
            try:
                dx = np.linalg.solve(J, F)
            except np.linalg.LinAlgError:
                break
            x = x - dx
            if np.linalg.norm(dx) < 1e-16:
                break
        out.append(x / np.linalg.norm(x))
    return np.array(out).reshape(-1, 3)


@dataclass(frozen=True)
class CommonTangents:
    """The common tangents of two ellipses.

    Attributes
    ----------
    lines : (k, 3) homogeneous lines (unit norm), k = 4 for disjoint ellipses
    points1, points2 : (k, 2) the tangent points on the first and on the second ellipse
    outer : (k,) bool, True for the outer (direct) tangents, which keep both ellipses on one
        side; False for the inner (transverse) ones, which pass between them.
    """

    lines: np.ndarray
    points1: np.ndarray
    points2: np.ndarray
    outer: np.ndarray


def common_tangents(C1: np.ndarray, C2: np.ndarray) -> CommonTangents:
    """All real common tangents of two ellipses, with their tangent points.

    A line ``l`` is tangent to both when ``l^T C1^-1 l = 0`` and ``l^T C2^-1 l = 0``: the common
    tangents are the intersections of the two dual conics, found by :func:`intersect_conics`.
    The tangent point of ``l`` on ``Ci`` is its pole, ``Ci^-1 l``. Two disjoint ellipses, each
    outside the other, have four; two ellipses that cross have two.

    Computation happens in a frame where both ellipses have unit size and the midpoint of their
    centres is the origin; results are mapped back to the input frame.
    """
    if not (is_ellipse(C1) and is_ellipse(C2)):
        raise InputError("common tangents need two real ellipses")
    c1, c2 = conic_center(C1), conic_center(C2)
    _, ax1, _ = conic_to_ellipse(C1)
    _, ax2, _ = conic_to_ellipse(C2)
    s = 1.0 / max(np.linalg.norm(c1 - c2), ax1[0], ax2[0])
    m = 0.5 * (c1 + c2)
    T = np.array([[s, 0, -s * m[0]], [0, s, -s * m[1]], [0, 0, 1.0]])
    N1, N2 = transform_conic(C1, T), transform_conic(C2, T)
    D1, D2 = normalize_conic(np.linalg.inv(N1)), normalize_conic(np.linalg.inv(N2))
    lines_n = intersect_conics(D1, D2)
    lines, p1, p2, outer = [], [], [], []
    h1, h2 = np.append(c1, 1.0), np.append(c2, 1.0)
    for ln in lines_n:
        l = T.T @ ln  # lines map by H^-T; here H = T^-1
        l = l / np.linalg.norm(l)
        lines.append(l)
        p1.append(dehomogenize(pole(C1, l)))
        p2.append(dehomogenize(pole(C2, l)))
        outer.append(np.sign(l @ h1) == np.sign(l @ h2))
    return CommonTangents(np.array(lines).reshape(-1, 3), np.array(p1).reshape(-1, 2),
                          np.array(p2).reshape(-1, 2), np.array(outer, dtype=bool))
