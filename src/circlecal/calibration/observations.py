"""Bias-free circle observations under the current camera model.

A circle's centre projects to the pole of the plane's vanishing line w.r.t. the circle's image
conic, but only through an ideal pinhole: lens distortion bends the ellipse, so no single-image
correction is exact before the lens is known. Calibration therefore alternates:

1. with the current camera, undistort every circle's edge points to ideal pixels and fit their
   conic (warm-started from the previous one);
2. with the current pose of the view, the plane's vanishing line is ``l = K^-T R n``, the
   image of the line at infinity of the plane with normal ``n`` (target frame; ``(0, 0, 1)``,
   the same as ``H^-T (0, 0, 1)`` with ``H = K [r1 r2 t]``); the centre's ideal image is the
   pole ``C^-1 l``. On a board that is not flat (:mod:`.board`), each circle lies in its own
   tangent plane, with its own normal; over a circle the board departs from that plane by
   only curvature x r^2 / 2;
3. distort it back: that is the observation the bundle adjustment fits next.

Each round's observations are exact for the model and poses of the round, so the alternation
converges to a fixed point where model, poses and observations agree. All views' circles are
undistorted in one call and fitted in one batch.
"""

from __future__ import annotations

import numpy as np

from ..camera import CameraModel, distort_pixels, undistort_point_sets
from ..conics import conics_to_ellipses, dehomogenize, normalize_conics
from ..errors import InputError
from ..rotations import rotation_matrix
from ..sampson import fit_ellipses_sampson


def ideal_conics(camera: CameraModel, edge_sets: list[np.ndarray],
                 weights: list[np.ndarray] | None = None,
                 initial: list[np.ndarray] | None = None) -> list[np.ndarray]:
    """Conics of edge-point sets after undistortion by ``camera`` (ideal pixels).

    The robust Sampson-distance fit (:func:`circlecal.sampson.fit_ellipses_sampson`, the
    orthogonal-distance estimator to first order: edge points lie within ~0.1 px of their
    ellipse, where the two distances differ by d^2 kappa / 2 < 1e-3 of the residual), one
    round without rejection (detection already chose the inliers), warm-started from
    ``initial``, the previous round's conics.
    """
    sets, wts = undistort_point_sets(camera, edge_sets, weights)
    starts = None
    if initial is not None:
        params, _ = conics_to_ellipses(np.asarray(initial, dtype=float))
        starts = [p if np.all(np.isfinite(p)) else None for p in params]
    fits = fit_ellipses_sampson(sets, wts, starts, loss="soft_l1", f_scale=0.1,
                                outlier_sigma=None)
    # a warm start far from a set's ellipse (a camera that changed much since) can keep its
    # fit from converging: those sets are fitted again from their own direct fit
    lost = [k for k, f in enumerate(fits) if f is None and starts is not None and
            starts[k] is not None]
    if lost:
        again = fit_ellipses_sampson([sets[k] for k in lost], [wts[k] for k in lost], None,
                                     loss="soft_l1", f_scale=0.1, outlier_sigma=None)
        for k, f in zip(lost, again):
            fits[k] = f
    out = []
    for f in fits:
        if f is None:
            raise InputError("a circle's undistorted edge points no longer fit an ellipse")
        out.append(f.conic)
    return out


def bias_free_centers(camera: CameraModel, rvecs: np.ndarray, tvecs: np.ndarray,
                      views_edges: list[list[np.ndarray]],
                      views_weights: list[list[np.ndarray]] | None = None,
                      previous: list[list[np.ndarray]] | None = None,
                      normals: list[np.ndarray] | None = None
                      ) -> tuple[list[np.ndarray], list[list[np.ndarray]]]:
    """The observation of every circle of every view under a camera and the views' poses.

    Parameters
    ----------
    camera : current camera model
    rvecs, tvecs : (V, 3) current poses
    views_edges : per view, per circle, (K, 2) edge points in image pixels
    views_weights : the same structure of relative inverse variances, or None
    previous : the previous round's ideal conics (warm starts), same structure, or None
    normals : per view, (N_v, 3) the board's normal under each circle (target frame), or
        None for a flat board

    Returns
    -------
    centers : per view, (N_v, 2) distorted pixels
    conics : per view, per circle, its ideal conic (for the next round's warm start)
    """
    flat = [e for view in views_edges for e in view]
    flat_w = None if views_weights is None else [w for view in views_weights for w in view]
    flat_prev = None if previous is None else [c for view in previous for c in view]
    conics = ideal_conics(camera, flat, flat_w, flat_prev)
    # each circle's plane normal in the target frame (a flat board: +z for all); the image
    # of its plane's line at infinity is K^-T R n, and the centre's ideal image is the pole
    # C^-1 l of that line: all circles of all views in one batched solve
    sizes = [len(view) for view in views_edges]
    lines = []
    for v, count in enumerate(sizes):
        n = np.tile([0.0, 0.0, 1.0], (count, 1)) if normals is None else \
            np.asarray(normals[v], float)
        lines.append(np.linalg.solve(camera.K.T, rotation_matrix(rvecs[v]) @ n.T).T)
    C = normalize_conics(np.asarray(conics, float))
    ideal = dehomogenize(np.linalg.solve(C, np.vstack(lines)[:, :, None])[:, :, 0])
    distorted = distort_pixels(camera, ideal)
    bounds = np.concatenate([[0], np.cumsum(sizes)])
    centers = [distorted[bounds[v]:bounds[v + 1]] for v in range(len(sizes))]
    out_conics = [conics[bounds[v]:bounds[v + 1]] for v in range(len(sizes))]
    return centers, out_conics
