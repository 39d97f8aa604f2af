"""Estimators of the image of a circle's centre, from identified ellipses.

All take the identified circles' edge points (pixels) and the target geometry; with a camera,
edge points are first undistorted to ideal pinhole pixels and results are distorted back.

``conic-center``
    The centre of each fitted conic (seed 000, model 1). Biased by perspective: the ellipse
    centre is the pole of the image's line at infinity, not of the plane's vanishing line.
``tangent``
    Common tangents (seed 000, model 2, as BoofCV). For two circles, the outer tangents meet
    at their external centre of similitude and the inner ones at the internal centre, both on
    the line of centres; tangency and incidence are projective, so in the image the line
    through the two tangent intersections is the image of the line of centres. A circle's
    centre image is the least-squares meeting point of its lines with every other circle.
    For equal circles this is the diagonal construction of the seed's tangent quadrilateral,
    generalised to any radii and any pairs (collinear pairs included).
``homography``
    One plane-to-image homography H fitted jointly to every circle's edge points: circle i's
    predicted image conic is ``H^-T Q_i H^-1``; residuals are Sampson distances (px). The
    centres are ``H (x_i, y_i, 1)``. Needs no intrinsics, only the target geometry.
``pole-polar``
    Each circle's own fitted conic gives its centre image as the pole ``C^-1 l`` of the plane's
    vanishing line l; l comes from the homography of the centres themselves, found as a fixed
    point (:func:`pole_polar_centers`). Needs at least 4 circles.
``exact``
    The default: pole-polar, which measured best in ``bench/centers.py`` (0.002-0.005 px RMS
    on the CUMCM sweep and on grids, against 0.006-0.010 px for the joint homography's own
    centres); with ``--camera`` on undistorted edge points (distortion-aware), redistorted at
    the end.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .camera import CameraModel, distort_pixels, undistort_point_sets
from .conics import (
    circle_conic,
    common_tangents,
    conic_center,
    dehomogenize,
    fit_ellipse_direct,
    fit_ellipse_geometric,
    normalize_conics,
    vanishing_line,
)
from .errors import InputError
from .homography import apply_homography, fit_homography
from .targets import Target

METHODS = ("exact", "conic-center", "tangent", "homography", "pole-polar")


@dataclass(frozen=True)
class CenterEstimate:
    """Centre images of identified circles.

    Attributes
    ----------
    ids : list of str
    centers : (N, 2) pixels (distorted, as in the image)
    method : str, the method that produced them (``exact`` names what it used in ``detail``)
    homography : (3, 3) plane (mm) -> ideal pixels, where the method fitted one
    detail : str
    """

    ids: list[str]
    centers: np.ndarray
    method: str
    homography: np.ndarray | None
    detail: str


def _to_image(points_ideal: np.ndarray, camera: CameraModel | None) -> np.ndarray:
    if camera is None or not camera.has_distortion:
        return points_ideal
    return distort_pixels(camera, points_ideal)


def _fit_conics(edges, weights=None):
    weights = weights or [None] * len(edges)
    return [fit_ellipse_geometric(e, fit_ellipse_direct(e), loss="soft_l1", f_scale=0.1,
                                  weights=w).conic for e, w in zip(edges, weights)]


def fit_plane_homography(edges: list[np.ndarray], centers_mm: np.ndarray, radii_mm: np.ndarray,
                         H0: np.ndarray | None = None,
                         weights: list[np.ndarray] | None = None) -> np.ndarray:
    """Plane-to-image homography fitted jointly to the edge points of several circles.

    Parameters
    ----------
    edges : per circle, (K_i, 2) edge points in ideal (undistorted) pixels
    centers_mm, radii_mm : the circles on the target plane
    H0 : starting value; by default the DLT homography of the conic centres
    weights : per circle, relative inverse variances of its edge points

    Returns
    -------
    (3, 3) H, normalised so that H[2, 2] = 1.

    Notes
    -----
    The residual of an edge point x of circle i is its Sampson distance to the predicted
    conic ``C_i = H^-T Q_i H^-1``: ``x^T C x / |2 (C x)_{1,2}|``, a first-order orthogonal
    distance in pixels. Pixel coordinates are centred and scaled for conditioning.
    """
    if len(edges) < 2:
        raise InputError("the homography method needs at least two circles")
    allpts = np.vstack(edges)
    c0 = allpts.mean(axis=0)
    s = 1.0 / np.sqrt(np.mean(np.sum((allpts - c0) ** 2, axis=1)))
    T = np.array([[s, 0, -s * c0[0]], [0, s, -s * c0[1]], [0, 0, 1.0]])
    if H0 is None:
        conic_centers = np.array([conic_center(C) for C in _fit_conics(edges, weights)])
        if len(edges) >= 4:
            H0 = fit_homography(centers_mm, conic_centers)
        else:
            raise InputError("the homography method needs a starting homography for fewer "
                             "than 4 circles")
    Hn0 = T @ H0
    Hn0 = Hn0 / Hn0[2, 2]
    Qs = [circle_conic(c, r) for c, r in zip(centers_mm, radii_mm)]
    hom = [np.c_[e @ T[:2, :2].T + T[:2, 2], np.ones(len(e))] for e in edges]
    sqw = [np.ones(len(e)) if weights is None else np.sqrt(np.asarray(w) / np.mean(w))
           for e, w in zip(edges, weights or [None] * len(edges))]

    def residuals(p):
        Hn = np.append(p, 1.0).reshape(3, 3)
        Hi = np.linalg.inv(Hn)
        out = []
        for Q, X, sw in zip(Qs, hom, sqw):
            C = Hi.T @ Q @ Hi
            CX = X @ C
            val = np.sum(CX * X, axis=1)
            grad = 2.0 * np.hypot(CX[:, 0], CX[:, 1])
            out.append(sw * val / grad / s)  # back to pixels
        return np.concatenate(out)

    from scipy.optimize import least_squares  # only this estimator needs it

    sol = least_squares(residuals, Hn0.ravel()[:8], method="lm", xtol=1e-14, ftol=1e-14)
    Hn = np.append(sol.x, 1.0).reshape(3, 3)
    H = np.linalg.solve(T, Hn)
    return H / H[2, 2]


def pole_polar_centers(conics: list[np.ndarray], centers_mm: np.ndarray,
                       max_iter: int = 20, tol_px: float = 1e-9
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Centre images as poles of the plane's vanishing line, the line found by a fixed point.

    The image of a circle's centre is the pole of the vanishing line l w.r.t. its image conic C:
    ``c ~ C^-1 l``. l itself is the vanishing line of the plane-to-image homography, and the
    homography follows from the centres' images by the DLT. Starting from the conic centres
    (the poles of the line at infinity), centres -> H -> l -> centres is iterated; the
    perspective bias is a small perturbation, so this converges in a few steps. On rendered
    scenes it matches the joint fit of H to all edge points to 1e-5 px RMS at a hundredth of
    the cost.

    Parameters
    ----------
    conics : image conics (ideal pixels) of at least 4 circles, not all collinear
    centers_mm : (N, 2) their centres on the target

    Returns
    -------
    H : (3, 3) target (mm) -> ideal pixels, from the final centres
    centres : (N, 2) ideal pixels
    """
    if len(conics) < 4:
        raise InputError("pole-polar centres need at least 4 circles for the vanishing line")
    # every pole in one batched solve: the conic centres (of the line at infinity), then
    # those of the vanishing line (conic_center and center_from_vanishing_line, batched; a
    # pole does not depend on the conic's scale)
    Cs = normalize_conics(conics)
    c = np.linalg.solve(Cs[:, :2, :2], -Cs[:, :2, 2:3])[..., 0]
    H = fit_homography(centers_mm, c)
    for _ in range(max_iter):
        lv = vanishing_line(H)
        new = dehomogenize(np.linalg.solve(Cs, np.broadcast_to(lv, (len(Cs), 3))[..., None])
                           [..., 0])
        moved = np.abs(new - c).max()
        c = new
        H = fit_homography(centers_mm, c)
        if moved < tol_px:
            break
    return H, c


def tangent_centers(conics: list[np.ndarray]) -> np.ndarray:
    """Centre images by the common-tangent construction (see the module notes).

    Parameters
    ----------
    conics : image conics of the circles (any radii), pixels

    Returns
    -------
    (N, 2); NaN for a circle with fewer than two usable, non-parallel centre lines.
    """
    n = len(conics)
    lines = [[] for _ in range(n)]
    for i in range(n):
        for j in range(i + 1, n):
            try:
                ct = common_tangents(conics[i], conics[j])
            except (InputError, np.linalg.LinAlgError):
                continue
            if len(ct.lines) != 4 or ct.outer.sum() != 2:
                continue  # overlapping images: no inner tangents
            outer = np.cross(*ct.lines[ct.outer])
            inner = np.cross(*ct.lines[~ct.outer])
            line = np.cross(outer / np.linalg.norm(outer), inner / np.linalg.norm(inner))
            nrm = np.hypot(line[0], line[1])
            if nrm == 0:
                continue
            lines[i].append(line / nrm)
            lines[j].append(line / nrm)
    out = np.full((n, 2), np.nan)
    for i in range(n):
        if len(lines[i]) < 2:
            continue
        L = np.array(lines[i])
        A, b = L[:, :2], -L[:, 2]
        if np.linalg.svd(A, compute_uv=False)[-1] < 1e-3:
            continue  # all lines through i are parallel (collinear circles only)
        out[i] = np.linalg.lstsq(A, b, rcond=None)[0]
    return out


def estimate_centers(ids: list[str], edge_sets: list[np.ndarray], target: Target,
                     method: str = "exact", camera: CameraModel | None = None,
                     conics: list[np.ndarray] | None = None,
                     weights: list[np.ndarray] | None = None) -> CenterEstimate:
    """Centre images of identified circles by one method.

    Parameters
    ----------
    ids : the circles' target ids
    edge_sets : per circle, its sub-pixel edge points (image pixels)
    target : the target geometry
    method : one of :data:`METHODS`
    camera : optional lens model; edge points are undistorted first and results redistorted
    conics : the fitted conics in image pixels, if already known (used without a camera)
    weights : per circle, the edge points' relative inverse variances (default: equal)
    """
    if method not in METHODS:
        raise InputError(f"unknown method {method!r}; expected one of " + ", ".join(METHODS))
    idx = [target.index_of(i) for i in ids]
    centers_mm, radii_mm = target.centers[idx], target.radii[idx]
    edges, weights = undistort_point_sets(camera, edge_sets, weights)
    ideal = camera is not None and camera.has_distortion
    if conics is None or ideal:
        conics = _fit_conics(edges, weights)
    conics = list(normalize_conics(np.array(conics))) if len(conics) else []
    H = None
    if method == "conic-center":
        c = np.array([conic_center(C) for C in conics])
        detail = "centre of each fitted conic (biased by perspective)"
    elif method == "tangent":
        c = tangent_centers(conics)
        detail = "meeting point of the centre lines from common tangents"
    else:
        if method in ("pole-polar", "exact"):
            H, c = pole_polar_centers(conics, centers_mm)
            detail = "pole of the plane's vanishing line w.r.t. each conic"
        else:
            H0 = fit_homography(centers_mm, np.array([conic_center(C) for C in conics])) \
                if len(conics) >= 4 else None
            H = fit_plane_homography(edges, centers_mm, radii_mm, H0=H0, weights=weights)
            c = apply_homography(H, centers_mm)
            detail = "joint homography fit to all edge points"
    if ideal:
        detail += "; edge points undistorted by the camera model"
    if method == "exact":
        detail = "exact = pole-polar: " + detail
    return CenterEstimate(list(ids), _to_image(c, camera), method, H, detail)
