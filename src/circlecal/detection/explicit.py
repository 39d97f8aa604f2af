"""Identification of any explicit-circle target (at least 4 circles, any sizes and layout).

A homography consensus over subsets of the ellipses:

1. Four *basis* circles of the target, spread as widely as possible (largest quadrilateral).
2. Every ordered triple of ellipses with the basis triangle's orientation (the print seen from
   its front: target y up, image y down, so orientation reverses) gives an affine map, which
   predicts the fourth basis circle roughly; the ellipses nearest that prediction complete a
   four-point homography hypothesis.
3. Each hypothesis predicts every target circle: its centre and its image ellipse (the circle's
   conic through the homography). A circle is matched when an ellipse lies within a fraction
   of its predicted size and has the predicted size (radii that differ between circles are
   what tell a symmetric layout's orientations apart).
4. The hypotheses with the most matches are refitted on all their matches and scored by how
   well the predicted ellipses fit the observed ones in shape (four points alone always fit a
   homography exactly; their ellipses do not). A second assignment that fits as well, as a
   symmetric layout seen without a size difference does, makes the view ambiguous: refused.
"""

from __future__ import annotations

from itertools import combinations

import numpy as np
from scipy.spatial import cKDTree

from ..conics import circle_conic, conics_to_ellipses, ellipse_signed_distances
from ..errors import InputError, ViewRefused
from ..homography import apply_homography, fit_homography
from ..targets import Target

#: A circle is matched when an ellipse centre lies within this fraction of its predicted
#: image radius.
MATCH_TOLERANCE = 0.5
#: ... and the ellipse's size sqrt(a b) is within this factor of the predicted size.
SIZE_TOLERANCE = 1.25
#: Most ellipses searched (those of the most typical size first).
MAX_CANDIDATES = 40
#: Hypotheses (by match count) refitted and scored by shape.
MAX_SCORED = 64
#: Two assignments are told apart when the worse shape residual exceeds the better by this
#: factor plus a floor (relative to the ellipse size).
AMBIGUITY_FACTOR = 2.0
AMBIGUITY_FLOOR = 0.01


def _basis(target: Target) -> np.ndarray:
    """Four target circles spanning the largest quadrilateral (convex order)."""
    P = target.centers
    n = len(P)
    best, best_area = None, -1.0
    idx = range(n) if n <= 24 else np.linspace(0, n - 1, 24).astype(int)
    for quad in combinations(idx, 4):
        q = P[list(quad)]
        c = q.mean(axis=0)
        order = np.argsort(np.arctan2(q[:, 1] - c[1], q[:, 0] - c[0]))
        q = q[order]
        x, y = q[:, 0], q[:, 1]
        area = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
        if area > best_area:
            best, best_area = np.array(quad)[order], area
    span = np.ptp(P, axis=0).max()
    if best is None or best_area < 1e-3 * span**2:
        raise InputError(f"the circles of {target.name!r} are collinear: no view of them "
                         "determines a homography")
    return best


def _homographies_4pt(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Homographies mapping 4 source points onto 4 destination points, batched: (T, 3, 3).

    src (4, 2) shared, dst (T, 4, 2). Both sides are normalised (centroid 0, unit RMS
    distance) before the 8x8 solve; singular configurations give NaN.
    """
    T = len(dst)
    cs = src.mean(axis=0)
    ss = np.sqrt(2.0) / np.sqrt(np.mean(np.sum((src - cs) ** 2, axis=1)))
    sn = (src - cs) * ss
    cd = dst.mean(axis=1, keepdims=True)
    sd = np.sqrt(2.0) / np.maximum(np.sqrt(np.mean(np.sum((dst - cd) ** 2, axis=2),
                                                   axis=1)), 1e-300)
    dn = (dst - cd) * sd[:, None, None]
    A = np.zeros((T, 8, 8))
    b = np.zeros((T, 8))
    for k in range(4):
        x, y = sn[k]
        u, v = dn[:, k, 0], dn[:, k, 1]
        A[:, 2 * k, 0:3] = [x, y, 1.0]
        A[:, 2 * k, 6] = -u * x
        A[:, 2 * k, 7] = -u * y
        A[:, 2 * k + 1, 3:6] = [x, y, 1.0]
        A[:, 2 * k + 1, 6] = -v * x
        A[:, 2 * k + 1, 7] = -v * y
        b[:, 2 * k], b[:, 2 * k + 1] = u, v
    ok = np.abs(np.linalg.det(A)) > 1e-9
    h = np.full((T, 8), np.nan)
    if ok.any():
        h[ok] = np.linalg.solve(A[ok], b[ok][:, :, None])[..., 0]
    Hn = np.concatenate([h, np.ones((T, 1))], axis=1).reshape(T, 3, 3)
    Ts = np.array([[ss, 0, -ss * cs[0]], [0, ss, -ss * cs[1]], [0, 0, 1.0]])
    Td_inv = np.zeros((T, 3, 3))  # inverse of the destination normaliser
    Td_inv[:, 0, 0] = Td_inv[:, 1, 1] = 1.0 / sd
    Td_inv[:, :2, 2] = cd[:, 0, :]
    Td_inv[:, 2, 2] = 1.0
    return Td_inv @ Hn @ Ts


def _project(H: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 2) through homographies (T, 3, 3): images (T, N, 2) and the local area
    scale |det J| (T, N) of each map at each point."""
    Ph = np.concatenate([P, np.ones((len(P), 1))], axis=1)
    q = np.einsum("tij,nj->tni", H, Ph)
    w = q[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        img = q[..., :2] / w[..., None]
        # J = (H[:2, :2] - img h3[:2]) / w, its determinant in closed form
        h3 = H[:, 2, :2][:, None, :]
        J = (H[:, None, :2, :2] - img[..., :, None] * h3[..., None, :]) / w[..., None, None]
    det = J[..., 0, 0] * J[..., 1, 1] - J[..., 0, 1] * J[..., 1, 0]
    return img, det


def _match(H, target, centers, sizes, tree):
    """Matches of every target circle under each hypothesis: (T, N) ellipse index or -1."""
    img, det = _project(H, target.centers)
    r_img = target.radii[None, :] * np.sqrt(np.abs(det))  # predicted image radius, px
    T, N = det.shape
    flat = img.reshape(-1, 2)
    finite = np.all(np.isfinite(flat), axis=1) & np.isfinite(r_img.ravel()) & \
        (det.ravel() < 0)  # a front view reverses orientation (target y up, image y down)
    dist = np.full(len(flat), np.inf)
    idx = np.full(len(flat), len(centers))
    if finite.any():
        dist[finite], idx[finite] = tree.query(flat[finite])
    match = idx.reshape(T, N)
    ok = (dist.reshape(T, N) <= MATCH_TOLERANCE * r_img) & (match < len(centers))
    safe = np.minimum(match, len(centers) - 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = sizes[safe] / r_img
    ok &= (ratio < SIZE_TOLERANCE) & (ratio > 1.0 / SIZE_TOLERANCE)
    match = np.where(ok, match, -1)
    # one ellipse for one circle: a hypothesis that gives an ellipse twice loses both
    for t in np.flatnonzero((np.sort(match, axis=1)[:, 1:] ==
                             np.sort(match, axis=1)[:, :-1]).any(axis=1)):
        m = match[t]
        vals, counts = np.unique(m[m >= 0], return_counts=True)
        for v in vals[counts > 1]:
            m[m == v] = -1
    return match


def _shape_residual(H: np.ndarray, target: Target, found: dict[int, int], centers, axes,
                    angles) -> float:
    """RMS distance (relative to each ellipse's size) of the predicted ellipses' boundaries
    to the observed ellipses."""
    n_ids = list(found)
    try:
        Hi = np.linalg.inv(H)
    except np.linalg.LinAlgError:
        return np.inf
    Cs = np.array([Hi.T @ circle_conic(target.centers[n], target.radii[n]) @ Hi for n in n_ids])
    params, ok = conics_to_ellipses(Cs)
    if not ok.all():
        return np.inf
    # 12 boundary points of each predicted ellipse, against its observed ellipse, in one call
    t = np.linspace(0, 2 * np.pi, 12, endpoint=False)[None, :]
    xc, yc, a, b, th = (params[:, k:k + 1] for k in range(5))
    c, s = np.cos(th), np.sin(th)
    pts = np.stack([xc + a * np.cos(t) * c - b * np.sin(t) * s,
                    yc + a * np.cos(t) * s + b * np.sin(t) * c], axis=2).reshape(-1, 2)
    e = np.repeat([found[n] for n in n_ids], t.shape[1])
    obs = np.column_stack([centers[e], axes[e], angles[e]])
    r = ellipse_signed_distances(obs, pts) / np.sqrt(axes[e, 0] * axes[e, 1])
    return float(np.sqrt(np.mean(r * r)))


def identify_explicit(centers: np.ndarray, axes: np.ndarray, angles: np.ndarray,
                      target: Target) -> dict[str, int]:
    """Assign an explicit target's ids to ellipses (dict id -> ellipse index).

    Parameters
    ----------
    centers, axes, angles : the ellipses (px, semi-axes a >= b px, radians)
    target : an explicit-circle target of at least 4 circles

    Returns
    -------
    dict id -> ellipse index; empty when no consistent assignment of at least 4 circles
    exists.

    Raises
    ------
    InputError when the target has fewer than 4 circles or its circles are collinear (the
    spec is wrong); ViewRefused (a TargetNotFound) when the view is ambiguous (a symmetric
    layout that the ellipses cannot orient).
    """
    N = len(target)
    if N < 4:
        raise InputError(f"target {target.name!r} has {N} circles; identifying an explicit "
                         "target needs at least 4")
    basis = _basis(target)
    M = len(centers)
    if M < 4:
        return {}
    sizes_all = np.sqrt(axes[:, 0] * axes[:, 1])
    # the ellipses of the most typical size first (clutter is rarely circle-sized)
    typical = np.abs(np.log(sizes_all / np.median(sizes_all)))
    cand = np.argsort(typical, kind="stable")[:MAX_CANDIDATES]
    C, S = centers[cand], sizes_all[cand]
    tree = cKDTree(C)
    m = len(C)
    # ordered triples with the basis triangle's orientation reversed (front view)
    i, j, k = np.meshgrid(np.arange(m), np.arange(m), np.arange(m), indexing="ij")
    i, j, k = i.ravel(), j.ravel(), k.ravel()
    distinct = (i != j) & (j != k) & (i != k)
    i, j, k = i[distinct], j[distinct], k[distinct]
    B = target.centers[basis]

    def cross(o, p, q):
        return (p[..., 0] - o[..., 0]) * (q[..., 1] - o[..., 1]) - \
            (p[..., 1] - o[..., 1]) * (q[..., 0] - o[..., 0])

    tri_sign = np.sign(cross(B[0], B[1], B[2]))
    img_cross = cross(C[i], C[j], C[k])
    keep = np.sign(img_cross) == -tri_sign
    i, j, k, img_cross = i[keep], j[keep], k[keep], img_cross[keep]
    if len(i) == 0:
        return {}
    # affine map of the basis triangle onto each triple, predicting the fourth basis circle
    Bt = np.c_[B[:3], np.ones(3)]
    coef = np.linalg.solve(Bt, np.eye(3))  # barycentric weights: p = coef^T-weighted corners
    w4 = np.r_[B[3], 1.0] @ coef
    pred = w4[0] * C[i] + w4[1] * C[j] + w4[2] * C[k]
    scale = np.sqrt(np.abs(img_cross))
    near_d, near_l = tree.query(pred, k=min(3, m))
    near_d, near_l = near_d.reshape(len(i), -1), near_l.reshape(len(i), -1)
    rows, cols = np.nonzero(near_d <= 0.6 * scale[:, None])
    l = near_l[rows, cols]
    i, j, k = i[rows], j[rows], k[rows]
    fresh = (l != i) & (l != j) & (l != k)
    i, j, k, l = i[fresh], j[fresh], k[fresh], l[fresh]
    if len(i) == 0:
        return {}
    H = _homographies_4pt(B, np.stack([C[i], C[j], C[k], C[l]], axis=1))
    good = np.all(np.isfinite(H), axis=(1, 2))
    H = H[good]
    if len(H) == 0:
        return {}
    match = _match(H, target, C, S, tree)
    count = (match >= 0).sum(axis=1)
    best_count = int(count.max())
    if best_count < 4:
        return {}
    # refit and score the hypotheses with the most matches, one per distinct assignment
    top = np.flatnonzero(count >= max(4, best_count - 1))
    top = top[np.argsort(-count[top], kind="stable")][:MAX_SCORED * 4]
    scored: dict[tuple, tuple] = {}
    for t in top:
        key = tuple(match[t])
        if key in scored:
            continue
        found = {n: int(e) for n, e in enumerate(match[t]) if e >= 0}
        try:
            Hr = fit_homography(target.centers[list(found)], C[list(found.values())])
        except InputError:
            continue
        # the refitted homography may match more circles: refit once more on those
        again = _match(Hr[None], target, C, S, tree)[0]
        found2 = {n: int(e) for n, e in enumerate(again) if e >= 0}
        if len(found2) >= len(found):
            found = found2
            try:
                Hr = fit_homography(target.centers[list(found)], C[list(found.values())])
            except InputError:
                pass
        res = _shape_residual(Hr, target, found, C, axes[cand], angles[cand])
        if np.isfinite(res):
            scored[tuple(sorted(found.items()))] = (len(found), res, found, Hr)
        if len(scored) >= MAX_SCORED:
            break
    if not scored:
        return {}
    ranked = sorted(scored.values(), key=lambda s: (-s[0], s[1]))
    n_best, r_best, found, Hb = ranked[0]
    for n_o, r_o, f_o, _ in ranked[1:]:
        if n_o < n_best:
            break
        if r_o <= AMBIGUITY_FACTOR * r_best + AMBIGUITY_FLOOR and \
                {cand[e] for e in f_o.values()} == {cand[e] for e in found.values()}:
            raise ViewRefused(f"{n_best} circles of {target.name!r} found, but the layout is "
                              "symmetric and the view cannot tell its orientation (give the "
                              "circles different radii, or add an asymmetric circle)")
    # the ellipse centres are biased by up to a few px, far less than a circle's size
    pred = apply_homography(Hb, target.centers[list(found)])
    err = np.linalg.norm(pred - C[list(found.values())], axis=1)
    if np.any(err > MATCH_TOLERANCE * S[list(found.values())]):
        return {}
    return {target.ids[n]: int(cand[e]) for n, e in found.items()}
