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
are weighted sums of monomials of degree <= 4 (15 of them for M, the 6 of xi for L), so an
iteration of all sets is two batched weighted sums over padded (set, point) arrays, two
constant linear maps to the 6x6 entries, and one batched 6x6 solve (a step of inverse
iteration).

References: W. Chojnacki, M. J. Brooks, A. van den Hengel, D. Gawley, "On the fitting of surfaces
to data with covariances", IEEE TPAMI 22 (2000); K. Kanatani, Y. Sugaya, K. Kanazawa, "Ellipse
fitting for computer vision", Morgan & Claypool (2016), ch. 3.
"""

from __future__ import annotations

import numpy as np

from .conics import (
    EllipseFit,
    _direct_from_scatter,
    _monomials,
    _pixel_conics,
    _set_frames,
    conics_to_ellipses,
    ellipse_signed_distances,
    loss_weights_of_z,
    normalize_conics,
)
from .segments import segment_mad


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


#: Exponents (i, j) of x^i y^j in xi = (x^2, x y, y^2, x, y, 1), and the 15 monomials of
#: degree <= 4: every entry of M = sum c_i xi_i xi_i^T is a weighted sum of one of them, so
#: an iteration sums 15 columns per set (and maps them to M's 36 entries by a constant
#: matrix) instead of forming 36 products per point.
_XI_EXPONENTS = ((2, 0), (1, 1), (0, 2), (1, 0), (0, 1), (0, 0))
_MOMENT_EXPONENTS = tuple((i, d - i) for d in range(4, -1, -1) for i in range(d, -1, -1))


def _moments(xi: np.ndarray) -> np.ndarray:
    """x^i y^j for the 15 exponents of ``_MOMENT_EXPONENTS``, (..., 15), from the points'
    monomials xi (..., 6): the degrees 3 and 4 as products of xi's own entries."""
    xx, xy, yy, x, y = (xi[..., i] for i in range(5))
    by_exponent = {(4, 0): xx * xx, (3, 1): xx * xy, (2, 2): xx * yy, (1, 3): xy * yy,
                   (0, 4): yy * yy, (3, 0): xx * x, (2, 1): xx * y, (1, 2): yy * x,
                   (0, 3): yy * y}
    by_exponent.update(zip(_XI_EXPONENTS, (xi[..., i] for i in range(6))))
    return np.stack([by_exponent[e] for e in _MOMENT_EXPONENTS], axis=-1)


def _moment_to_m() -> np.ndarray:
    """(15, 36): M's entries (row-major) from the moments' weighted sums."""
    T = np.zeros((15, 36))
    for a, (ia, ja) in enumerate(_XI_EXPONENTS):
        for b, (ib, jb) in enumerate(_XI_EXPONENTS):
            T[_MOMENT_EXPONENTS.index((ia + ib, ja + jb)), 6 * a + b] = 1.0
    return T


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


_MOMENTS_TO_M = _moment_to_m()
#: (6, 36): L's entries from the weighted sums of xi (the map of :func:`_v_matrices`, linear)
_SUMS_TO_V = _v_matrices(np.eye(6)).reshape(6, 36)


def _value_and_gradient_map() -> np.ndarray:
    """(6, 18): theta -> the (6, 3) matrix T whose product with xi gives a conic's value and
    gradient there, (F, F_x, F_y) = xi T, with F = theta . xi, F_x = 2 A x + B y + D and
    F_y = B x + 2 C y + E (theta = (A, B, C, D, E, F0), xi = (x^2, x y, y^2, x, y, 1))."""
    G = np.zeros((6, 6, 3))  # (theta entry, xi entry, output)
    G[np.arange(6), np.arange(6), 0] = 1.0
    for t, x, c in ((0, 3, 2.0), (1, 4, 1.0), (3, 5, 1.0)):  # F_x: 2A x + B y + D
        G[t, x, 1] = c
    for t, x, c in ((1, 3, 1.0), (2, 4, 2.0), (4, 5, 1.0)):  # F_y: B x + 2C y + E
        G[t, x, 2] = c
    return G.reshape(6, 18)


def _fns_map() -> np.ndarray:
    """(30, 36): M - L (row-major) from the weighted sums of the 15 moments with M's weights
    (first 15) and with L's (last 15): L's sums of xi are those of moments of degree <= 2."""
    xi_columns = [_MOMENT_EXPONENTS.index(e) for e in _XI_EXPONENTS]
    to_l = np.zeros((15, 36))
    to_l[xi_columns] = _SUMS_TO_V
    return np.vstack([_MOMENTS_TO_M, -to_l])


_VALUE_AND_GRADIENT = _value_and_gradient_map()
_FNS_MAP = _fns_map()


def _value_and_gradient(theta: np.ndarray, xi: np.ndarray):
    """F and |grad F|^2 of conics theta (m, 6) at padded point sets, xi (m, K, 6): one
    product of xi with each conic's (6, 3) map (see :func:`_value_and_gradient_map`)."""
    FG = xi @ (theta @ _VALUE_AND_GRADIENT).reshape(-1, 6, 3)
    gx, gy = FG[..., 1], FG[..., 2]
    # (a floor where the gradient vanishes: the centre of the conic, or an empty slot)
    return FG[..., 0], np.maximum(gx * gx + gy * gy, 1e-12)


def _fns(theta, xi, moments, prior, scale, loss, f_scale, max_iter, tol):
    """FNS iterations with robust (IRLS) weights on padded point sets (xi (m, K, 6) and their
    moments (m, K, 15), padding with prior 0), all sets together while many move: once fewer
    than half of them do, the settled ones (a step below ``tol``) stop and the rest iterate
    alone (a poor set, or one of a real photo's noisier edges, whose robust weights move with
    the fit and slow the contraction to about 2-fold per step, can take all ``max_iter``).

    An iteration is a few batched products, so that small batches (a real photo's few
    blobs) pay few numpy calls: the conic's value and gradient at every point from one
    product of xi with a (6, 3) map of theta; the sums of M and L from one product of the
    two rows of weights with the moments; M - L from one constant map of those.

    Returns theta and the Sampson distances in pixels, (m, K)."""
    theta = np.array(theta, dtype=float)
    diag = np.arange(6)
    act = None  # the sets still iterating, once some have stopped (None: all)
    # the robust loss's z = (sqrt(prior) r_px / f_scale)^2 = F^2 / g times this, per point
    z_per = prior / (scale[:, None] * f_scale) ** 2
    th, xa, ma, pa, za = theta, xi, moments, prior, z_per
    weights = np.empty((len(xi), 2, xi.shape[1]))
    for _ in range(max_iter):
        F, g = _value_and_gradient(th, xa)
        Fg = F * F / g
        w = pa * loss_weights_of_z(Fg * za, loss) / g
        weights[:, 0], weights[:, 1] = w, w * Fg  # M's and L's per point
        X = ((weights @ ma).reshape(len(xa), 30) @ _FNS_MAP).reshape(len(xa), 6, 6)
        # one step of inverse iteration on M - L converges to the eigenvector whose eigenvalue
        # is nearest 0, FNS's choice, and a batched 6x6 solve is cheaper than a batched eigh;
        # both iterations share the fixed point (M - L) theta = 0
        # (a shift of 1e-9 keeps a converged, exactly singular M - L solvable without changing
        # its eigenvectors)
        X[:, diag, diag] += 1e-9 * np.abs(X).max(axis=(1, 2))[:, None]
        try:
            new = np.linalg.solve(X, th[:, :, None])[..., 0]
        except np.linalg.LinAlgError:
            lam, vec = np.linalg.eigh(X)
            new = vec[np.arange(len(X)), :, np.argmin(np.abs(lam), axis=1)]
        # unit length, on theta's side
        flip = np.where(np.einsum("ij,ij->i", new, th) < 0, -1.0, 1.0)
        new *= (flip / np.sqrt(np.einsum("ij,ij->i", new, new)))[:, None]
        moving = np.abs(new - th).max(axis=1) >= tol
        th = new
        if act is None:
            theta = new
        else:
            theta[act] = new
        count = int(np.count_nonzero(moving))
        if count == 0:
            break
        if count < 0.5 * len(moving):
            keep = np.flatnonzero(moving)
            act = keep if act is None else act[keep]
            th, xa, ma, pa, za = (v[keep] for v in (th, xa, ma, pa, za))
            weights = weights[:len(keep)]
    F, g = _value_and_gradient(theta, xi)
    return theta, F / np.sqrt(g) / scale[:, None]


def _padded(values: np.ndarray, sets: int, K: int, rows, cols, where) -> np.ndarray:
    """(sets, K) array of per-point values in their padded slots (row, col), zero in the
    padding; ``where`` is each filled slot's point."""
    out = np.zeros(sets * K)
    out[rows * K + cols] = values.take(where)
    return out.reshape(sets, K)


def _size_groups(sizes: np.ndarray) -> list[np.ndarray]:
    """Sets grouped so that padding each group to its largest set at most doubles it: runs of
    the sizes in order, each up to twice its smallest (a target's circles are of similar
    size, so they are usually one group, and every FNS iteration is paid once).

    >>> [g.tolist() for g in _size_groups(np.array([70, 300, 60, 100, 130]))]
    [[2, 0, 3], [4], [1]]
    """
    order = np.argsort(sizes, kind="stable")
    groups, start = [], 0
    for i in range(1, len(order) + 1):
        if i == len(order) or sizes[order[i]] > 2 * sizes[order[start]]:
            groups.append(order[start:i])
            start = i
    return groups


def fit_ellipses_sampson(point_sets: list[np.ndarray], weights: list[np.ndarray] | None = None,
                         initial_params: list[np.ndarray] | None = None,
                         loss: str = "soft_l1", f_scale: float = 0.1,
                         outlier_sigma: float | None = 4.0, max_rounds: int = 3,
                         max_iter: int = 30, tol: float = 1e-7) -> list[EllipseFit | None]:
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
        the points' RMS radius is sqrt(2)) moves by more than this, about 1e-6 px. FNS
        converges linearly, about 20-fold per step on edge points (steps of 6e-5, 3e-6,
        2e-7, 9e-9 on rendered ones), so what the last step leaves is of order 1e-8 px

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
    if not sets:
        return out
    # the usable sets: at least 6 points, all finite (one test over all points)
    lengths = np.array([len(P) for P in sets])
    every = np.vstack(sets)
    finite = np.isfinite(every).all(axis=1)
    clean = np.bincount(np.repeat(np.arange(len(sets)), lengths), ~finite,
                        len(sets)) == 0
    usable = clean & (lengths >= 6)
    use = np.flatnonzero(usable).tolist()
    if not use:
        return out
    m = len(use)
    sizes = lengths[use]
    first = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    seg = np.repeat(np.arange(m), sizes)
    # (the usual case, every set usable, keeps the one stack of them all)
    X = every if usable.all() else np.vstack([sets[k] for k in use])
    prior = np.ones(len(X)) if weights is None else np.concatenate(
        [np.ones(len(sets[k])) if weights[k] is None
         else np.asarray(weights[k], float).reshape(-1) for k in use])
    prior = prior / (np.bincount(seg, prior, m) / sizes)[seg]
    # each set in its own well-conditioned frame: centroid 0, RMS radius sqrt(2)
    center, scale, q = _set_frames(X, seg, m)
    # the iterations run on padded (set, point) arrays, a group of similar sizes at a time, so
    # that each set's 6x6 sums are batched weighted sums
    groups = []
    for sel in _size_groups(sizes):
        K = int(sizes[sel].max())
        rows, cols = np.nonzero(np.arange(K)[None, :] < sizes[sel, None])
        where = first[sel][rows] + cols  # the point in each filled slot
        qp = np.zeros((len(sel) * K, 2))
        qp[rows * K + cols] = q.take(where, axis=0)
        qp = qp.reshape(len(sel), K, 2)
        xi = _monomials(qp)
        groups.append((sel, rows, cols, where, xi, _moments(xi)))
    starts = [None if initial_params is None else initial_params[k] for k in use]
    given = np.array([s is not None for s in starts])
    theta = np.zeros((m, 6))
    alive = np.ones(m, bool)
    if not given.all():
        # the direct fit in the sets' own frames, from the same weighted moments that M sums
        # (:func:`circlecal.conics._direct_fits` on these points, without a second pass)
        S = np.zeros((m, 36))
        for sel, rows, cols, where, _, mom in groups:
            wp = _padded(prior, len(sel), mom.shape[1], rows, cols, where)
            S[sel] = (wp[:, None, :] @ mom)[:, 0, :] @ _MOMENTS_TO_M
        a, ok = _direct_from_scatter(S.reshape(m, 6, 6), sizes >= 5)
        theta[~given] = a[~given] / np.linalg.norm(a[~given], axis=1, keepdims=True)
        alive[~given] = ok[~given] & np.all(np.isfinite(theta[~given]), axis=1)
    if given.any():
        p0 = np.array([s for s in starts if s is not None], dtype=float)
        fine = np.all(np.isfinite(p0), axis=1) & (np.min(p0[:, 2:4], axis=1) > 0)
        p0[~fine] = [0.0, 0.0, 1.0, 1.0, 0.0]
        theta[given] = _theta_from_params(p0, center[given], scale[given])
        alive[given] = fine
    theta[~alive] = _theta_from_params(np.array([[0.0, 0.0, 1.0, 1.0, 0.0]]),
                                       np.zeros((1, 2)), np.ones(1))[0]
    inl = np.ones(len(X), bool)
    r_px = np.zeros(len(X))
    todo = np.ones(m, bool)  # the sets whose inliers changed: only they are fitted again
    rounds = 1 if outlier_sigma is None else max_rounds
    for rnd in range(rounds):
        for sel, rows, cols, where, xi, mom in groups:
            again = todo[sel]
            if not again.any():
                continue
            if not again.all():  # the sets of this group to fit again, and their slots
                slot = again[rows]
                sel, xi, mom = sel[again], xi[again], mom[again]
                rows = np.cumsum(again)[rows[slot]] - 1
                cols, where = cols[slot], where[slot]
            K = xi.shape[1]
            wp = _padded(prior * inl, len(xi), K, rows, cols, where)
            theta[sel], r_g = _fns(theta[sel], xi, mom, wp, scale[sel], loss, f_scale,
                                   max_iter, tol)
            r_px[where] = r_g.reshape(-1).take(rows * K + cols)
        if outlier_sigma is None or rnd == rounds - 1:
            break
        # only the sets just fitted can change their inliers (the others' residuals, spread
        # and inliers are those of the last round), so only their points are tested
        on = np.flatnonzero(todo.take(seg))
        r = np.sqrt(prior.take(on)) * r_px.take(on)
        s_on, i_on = seg.take(on), inl.take(on)
        spread = 1.4826 * segment_mad(r[i_on], s_on[i_on], m)
        new_inl = np.abs(r) <= outlier_sigma * np.maximum(np.nan_to_num(spread), 1e-12)[s_on]
        alive &= ~todo | (np.bincount(s_on, new_inl, m) >= 6)
        todo = alive & (np.bincount(s_on, new_inl != i_on, m) > 0)
        if not todo.any():
            break
        inl[on] = np.where(todo.take(s_on), new_inl, i_on)
    C = normalize_conics(_pixel_conics(theta, center, scale))
    params, real = conics_to_ellipses(C)
    alive &= real & np.all(np.isfinite(C), axis=(1, 2))
    if not alive.any():
        return out
    on = np.flatnonzero(alive.take(seg))
    r_orth = np.full(len(X), np.nan)
    # (distances only: stationary in the foot point's angle, so its looser tolerance)
    r_orth[on] = ellipse_signed_distances(params, X.take(on, axis=0), owner=seg.take(on),
                                          loose=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        rms_in = np.sqrt(np.bincount(seg, np.where(inl, r_orth, 0.0) ** 2, m) /
                         np.bincount(seg, inl, m))
    for j, k in enumerate(use):
        if not alive[j]:
            continue
        lo, hi = first[j], first[j] + sizes[j]
        out[k] = EllipseFit(C[j], float(rms_in[j]), inl[lo:hi].copy(), r_orth[lo:hi],
                            params[j])
    return out
