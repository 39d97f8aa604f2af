"""Ellipse fits that minimise Sampson distances, for many point sets in one batch.

The Sampson distance of a point x to the conic ``F(x) = theta . xi(x) = 0``, with
``xi = (x^2, x y, y^2, x, y, 1)``, is ``F(x) / |grad F(x)|``: the orthogonal distance to first
order, off by about ``d^2 kappa / 2`` (d the distance, kappa the curvature), 1e-5 px for an edge
point 0.02 px off a circle of radius 20 px. Minimising ``J = sum_i w_i F_i^2 / |grad F_i|^2``
therefore gives the orthogonal-distance (maximum-likelihood) fit to first order in the noise,
with no foot point to find. Its stationary points solve ``(M - L) theta = 0`` with

    M = sum_i w_i xi_i xi_i^T / g_i,   L = sum_i w_i F_i^2 / g_i^2 V_i,   g_i = theta^T V_i theta,

where ``V_i = xi_x xi_x^T + xi_y xi_y^T`` (the derivatives of xi), so that ``g_i = |grad F_i|^2``.
Chojnacki et al.'s fundamental numerical scheme (FNS) takes theta as the eigenvector of
``M - L`` whose eigenvalue is nearest 0, and repeats with the new theta. Every set's 6x6 matrices
are weighted sums of monomial products, so an iteration of all sets is two batched matrix
products on padded (set, point) arrays and one batched 6x6 solve (a step of inverse iteration).

References: W. Chojnacki, M. J. Brooks, A. van den Hengel, D. Gawley, "On the fitting of surfaces
to data with covariances", IEEE TPAMI 22 (2000); K. Kanatani, Y. Sugaya, K. Kanazawa, "Ellipse
fitting for computer vision", Morgan & Claypool (2016), ch. 3.
"""

from __future__ import annotations

import numpy as np

from .conics import (
    EllipseFit,
    _direct_fits,
    _loss_weights,
    conics_to_ellipses,
    ellipse_foot_points,
)
from .segments import segment_mad, segment_sum


def _monomials(q: np.ndarray) -> np.ndarray:
    """xi = (x^2, x y, y^2, x, y, 1) of points (..., 2): (..., 6)."""
    x, y = q[..., 0], q[..., 1]
    return np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], axis=-1)


def _v_matrices(s: np.ndarray) -> np.ndarray:
    """sum_i c_i V_i per set, (m, 6, 6), from the sums ``s`` (m, 6) of c_i xi_i.

    V = xi_x xi_x^T + xi_y xi_y^T with xi_x = (2x, y, 0, 1, 0, 0), xi_y = (0, x, 2y, 0, 1, 0):
    its entries are monomials of xi, so their weighted sums are those of xi.
    """
    sxx, sxy, syy, sx, sy, s0 = s.T
    L = np.zeros((len(s), 6, 6))
    L[:, 0, 0] = 4 * sxx
    L[:, 0, 1] = L[:, 1, 0] = 2 * sxy
    L[:, 0, 3] = L[:, 3, 0] = 2 * sx
    L[:, 1, 1] = sxx + syy
    L[:, 1, 2] = L[:, 2, 1] = 2 * sxy
    L[:, 1, 3] = L[:, 3, 1] = sy
    L[:, 1, 4] = L[:, 4, 1] = sx
    L[:, 2, 2] = 4 * syy
    L[:, 2, 4] = L[:, 4, 2] = 2 * sy
    L[:, 3, 3] = L[:, 4, 4] = s0
    return L


def _theta_from_params(params: np.ndarray, center: np.ndarray, scale: np.ndarray
                       ) -> np.ndarray:
    """Unit conic vectors, in each set's normalised frame q = (x - center) scale, of ellipses
    (xc, yc, a, b, angle) given in pixels."""
    xc, yc, a, b, ang = params.T
    c, s = np.cos(ang), np.sin(ang)
    # the ellipse is (x - xc)^T [[P, Q], [Q, R]] (x - xc) = 1; with x = q / scale + center
    # its offset from the centre is q / scale + o, o = center - (xc, yc)
    ox, oy = center[:, 0] - xc, center[:, 1] - yc
    ia, ib = 1.0 / a**2, 1.0 / b**2
    P = c * c * ia + s * s * ib
    Q = c * s * (ia - ib)
    R = s * s * ia + c * c * ib
    k = 1.0 / scale
    theta = np.stack([P * k * k, 2 * Q * k * k, R * k * k, 2 * k * (P * ox + Q * oy),
                      2 * k * (Q * ox + R * oy),
                      P * ox * ox + 2 * Q * ox * oy + R * oy * oy - 1.0], axis=1)
    return theta / np.linalg.norm(theta, axis=1, keepdims=True)


def _conics_in_pixels(theta: np.ndarray, center: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """(m, 3, 3) pixel conics, Frobenius-normalised, negative inside."""
    A, B, C, D, E, F = theta.T
    Cq = np.stack([A, B / 2, D / 2, B / 2, C, E / 2, D / 2, E / 2, F], axis=1).reshape(-1, 3, 3)
    T = np.zeros_like(Cq)
    T[:, 0, 0] = T[:, 1, 1] = scale
    T[:, :2, 2] = -scale[:, None] * center
    T[:, 2, 2] = 1.0
    Cp = np.einsum("kji,kjl,klm->kim", T, Cq, T)
    Cp = Cp / np.linalg.norm(Cp, axis=(1, 2))[:, None, None]
    return np.where((Cp[:, 0, 0] + Cp[:, 1, 1] < 0)[:, None, None], -Cp, Cp)


def _sampson_px(theta: np.ndarray, xi: np.ndarray, scale: np.ndarray):
    """F, |grad F|^2 and the Sampson distances (px) of padded point sets, xi (m, K, 6)."""
    F = (xi @ theta[:, :, None])[..., 0]
    x, y = xi[..., 3], xi[..., 4]
    A, B, C, D, E = (theta[:, i, None] for i in range(5))
    gx, gy = 2 * A * x + B * y + D, B * x + 2 * C * y + E
    # (a floor where the gradient vanishes: the centre of the conic, or an empty slot)
    g = np.maximum(gx * gx + gy * gy, 1e-12)
    return F, g, F / np.sqrt(g) / scale[:, None]


def _fns(theta, xi, prior, scale, loss, f_scale, max_iter, tol):
    """FNS iterations with robust (IRLS) weights on padded point sets (xi (m, K, 6), padding
    with prior 0), all sets together until every one has settled.

    Returns theta and the Sampson distances in pixels, (m, K)."""
    xiT = np.transpose(xi, (0, 2, 1))
    sq = np.sqrt(prior)
    diag = np.arange(6)
    for _ in range(max_iter):
        F, g, r_px = _sampson_px(theta, xi, scale)
        w = prior * _loss_weights(sq * r_px, loss, f_scale)
        X = (xiT * (w / g)[:, None, :]) @ xi  # M
        X -= _v_matrices(((w * F * F / (g * g))[:, None, :] @ xi)[:, 0, :])  # - L
        # one step of inverse iteration on M - L converges to the eigenvector whose eigenvalue
        # is nearest 0, FNS's choice, and a batched 6x6 solve is cheaper than a batched eigh;
        # both iterations share the fixed point (M - L) theta = 0
        # (a shift of 1e-9 keeps a converged, exactly singular M - L solvable without changing
        # its eigenvectors)
        X[:, diag, diag] += 1e-9 * np.abs(X).max(axis=(1, 2))[:, None]
        try:
            new = np.linalg.solve(X, theta[:, :, None])[..., 0]
        except np.linalg.LinAlgError:
            lam, vec = np.linalg.eigh(X)
            new = vec[np.arange(len(X)), :, np.argmin(np.abs(lam), axis=1)]
        new /= np.linalg.norm(new, axis=1, keepdims=True)
        new *= np.where(np.einsum("ij,ij->i", new, theta) < 0, -1.0, 1.0)[:, None]
        step = np.abs(new - theta).max()
        theta = new
        if step < tol:
            break
    return theta, _sampson_px(theta, xi, scale)[2]


def _size_groups(sizes: np.ndarray) -> list[np.ndarray]:
    """Sets grouped so that padding each group to its largest set at most doubles it."""
    key = np.ceil(np.log2(np.maximum(sizes, 1))).astype(int)
    return [np.flatnonzero(key == k) for k in np.unique(key)]


def fit_ellipses_sampson(point_sets: list[np.ndarray], weights: list[np.ndarray] | None = None,
                         initial_params: list[np.ndarray] | None = None,
                         loss: str = "soft_l1", f_scale: float = 0.1,
                         outlier_sigma: float | None = 4.0, max_rounds: int = 3,
                         max_iter: int = 30, tol: float = 1e-8) -> list[EllipseFit | None]:
    """Robust Sampson-distance ellipse fits of many point sets (see the module docstring).

    The same estimator as :func:`circlecal.conics.fit_ellipses_geometric` to first order in the
    noise (robust loss on the standardised residuals, MAD outlier rounds), without foot points
    in the iteration: the reported residuals and RMS are orthogonal distances, computed once at
    the end.

    Parameters
    ----------
    point_sets : per set, (K_i, 2) points (pixels), K_i >= 6
    weights : per set, (K_i,) relative inverse variances (normalised to mean 1 per set)
    initial_params : per set, a starting (xc, yc, a, b, angle) near the solution (FNS from a
        start a pixel off a small ellipse may end on a hyperbola), or None for the direct fit
    loss, f_scale : a robust loss of ``scipy.optimize.least_squares`` and its scale (px)
    outlier_sigma : points beyond this many robust spreads (1.4826 MAD) of the standardised
        residuals are dropped and the fit repeated, up to ``max_rounds`` fits; None: one fit
    tol : the iteration stops when no set's unit conic vector (in its normalised frame, where
        the points' RMS radius is sqrt(2)) moves by more than this, about 1e-7 px

    Returns
    -------
    per set, an :class:`~circlecal.conics.EllipseFit`, or None where no ellipse was found.

    Examples
    --------
    >>> t = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    >>> pts = np.c_[40 + 12 * np.cos(t), 30 + 7 * np.sin(t)]
    >>> fit = fit_ellipses_sampson([pts])[0]
    >>> np.round(fit.params, 9).tolist(), round(fit.rms, 12)
    ([40.0, 30.0, 12.0, 7.0, 0.0], 0.0)
    """
    sets = [np.asarray(P, dtype=float).reshape(-1, 2) for P in point_sets]
    out: list[EllipseFit | None] = [None] * len(sets)
    use = [k for k, P in enumerate(sets) if len(P) >= 6 and np.all(np.isfinite(P))]
    if not use:
        return out
    m = len(use)
    sizes = np.array([len(sets[k]) for k in use])
    first = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    seg = np.repeat(np.arange(m), sizes)
    X = np.vstack([sets[k] for k in use])
    prior = np.concatenate([np.ones(len(sets[k])) if weights is None or weights[k] is None
                            else np.asarray(weights[k], float).reshape(-1) for k in use])
    prior = prior / (np.bincount(seg, prior, m) / sizes)[seg]
    # each set in its own well-conditioned frame: centroid 0, RMS radius sqrt(2)
    center = segment_sum(X, seg, m) / sizes[:, None]
    rms = np.sqrt(np.bincount(seg, np.sum((X - center[seg]) ** 2, axis=1), m) / sizes)
    scale = np.sqrt(2.0) / np.maximum(rms, 1e-300)
    q = (X - center[seg]) * scale[seg, None]
    starts = [None if initial_params is None else initial_params[k] for k in use]
    if any(s is None for s in starts):
        direct, _ = conics_to_ellipses(_direct_fits(X, seg, m, prior)[0])
        starts = [direct[j] if s is None else s for j, s in enumerate(starts)]
    p0 = np.array(starts, dtype=float)
    alive = np.all(np.isfinite(p0), axis=1) & (np.min(p0[:, 2:4], axis=1) > 0)
    p0[~alive] = [0.0, 0.0, 1.0, 1.0, 0.0]
    theta = _theta_from_params(p0, center, scale)
    # the iterations run on padded (set, point) arrays, a group of similar sizes at a time, so
    # that each set's 6x6 sums are batched matrix products
    groups = []
    for sel in _size_groups(sizes):
        K = int(sizes[sel].max())
        rows, cols = np.nonzero(np.arange(K)[None, :] < sizes[sel, None])
        where = first[sel][rows] + cols  # the point in each filled slot
        qp = np.zeros((len(sel), K, 2))
        qp[rows, cols] = q[where]
        groups.append((sel, rows, cols, where, _monomials(qp)))
    inl = np.ones(len(X), bool)
    r_px = np.zeros(len(X))
    todo = np.ones(m, bool)  # the sets whose inliers changed: only they are fitted again
    rounds = 1 if outlier_sigma is None else max_rounds
    for rnd in range(rounds):
        for sel, rows, cols, where, xi in groups:
            again = todo[sel]
            if not again.any():
                continue
            if not again.all():  # the sets of this group to fit again, and their slots
                slot = again[rows]
                sel, xi = sel[again], xi[again]
                rows = np.cumsum(again)[rows[slot]] - 1
                cols, where = cols[slot], where[slot]
            wp = np.zeros(xi.shape[:2])
            wp[rows, cols] = (prior * inl)[where]
            theta[sel], r_g = _fns(theta[sel], xi, wp, scale[sel], loss, f_scale, max_iter,
                                   tol)
            r_px[where] = r_g[rows, cols]
        if outlier_sigma is None or rnd == rounds - 1:
            break
        r = np.sqrt(prior) * r_px
        spread = 1.4826 * segment_mad(r[inl], seg[inl], m)
        new_inl = np.abs(r) <= outlier_sigma * np.maximum(np.nan_to_num(spread), 1e-12)[seg]
        alive &= np.bincount(seg, new_inl, m) >= 6
        todo = alive & (np.bincount(seg, new_inl != inl, m) > 0)
        if not todo.any():
            break
        inl = np.where(todo[seg], new_inl, inl)
    C = _conics_in_pixels(theta, center, scale)
    params, real = conics_to_ellipses(C)
    alive &= real & np.all(np.isfinite(C), axis=(1, 2))
    if not alive.any():
        return out
    on = alive[seg]
    r_orth = np.full(len(X), np.nan)
    r_orth[on] = ellipse_foot_points(params, X[on], owner=seg[on])[2]
    for j, k in enumerate(use):
        if not alive[j]:
            continue
        sl = slice(first[j], first[j] + sizes[j])
        ri, ii = r_orth[sl], inl[sl].copy()
        out[k] = EllipseFit(C[j], float(np.sqrt(np.mean(ri[ii] ** 2))), ii, ri, params[j])
    return out
