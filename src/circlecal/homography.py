"""Plane-to-image homographies: the normalised DLT and pose from a homography.

``x_img ~ H x_plane`` with homogeneous points. For a camera with matrix K viewing the plane
z = 0 of a target at pose (R, t), ``H ~ K [r1 r2 t]``.
"""

from __future__ import annotations

import numpy as np

from .errors import InputError
from .linalg import normalizing_similarity, null_vector
from .rotations import nearest_rotation


def fit_homography(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Homography with ``dst ~ H src`` by Hartley's normalised DLT (SVD).

    Parameters
    ----------
    src, dst : (N, 2), N >= 4, no three of the first four collinear

    Returns
    -------
    (3, 3) with H[2, 2] = 1 (or unit norm if H[2, 2] is ~0).
    """
    src = np.asarray(src, dtype=float).reshape(-1, 2)
    dst = np.asarray(dst, dtype=float).reshape(-1, 2)
    if len(src) < 4 or len(src) != len(dst):
        raise InputError("a homography needs at least 4 point pairs")
    Ts, Td = normalizing_similarity(src), normalizing_similarity(dst)
    # (the similarities are a scale and a shift: applied as such, not as matrix products)
    s = src * Ts[0, 0] + Ts[:2, 2]
    d = dst * Td[0, 0] + Td[:2, 2]
    n = len(s)
    # the DLT rows of each pair, x rows then y rows (the null vector does not depend on
    # their order)
    A = np.zeros((2, n, 9))
    A[0, :, 0:2] = s
    A[0, :, 2] = 1
    A[0, :, 6:8] = -d[:, :1] * s
    A[0, :, 8] = -d[:, 0]
    A[1, :, 3:5] = s
    A[1, :, 5] = 1
    A[1, :, 6:8] = -d[:, 1:2] * s
    A[1, :, 8] = -d[:, 1]
    sv, null = null_vector(A.reshape(2 * n, 9))
    if n >= 5 and sv[-2] < 1e-10 * sv[0]:
        raise InputError("the points are degenerate for a homography (collinear?)")
    # H = Td^-1 Hn Ts, with Td^-1 the inverse similarity in closed form
    k = 1.0 / Td[0, 0]
    Td_inv = np.array([[k, 0.0, -k * Td[0, 2]], [0.0, k, -k * Td[1, 2]], [0.0, 0.0, 1.0]])
    H = Td_inv @ null.reshape(3, 3) @ Ts
    return H / H[2, 2] if abs(H[2, 2]) > 1e-12 * np.abs(H).max() else H / np.linalg.norm(H)


def apply_homography(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Map (N, 2) points by H."""
    p = np.asarray(pts, dtype=float).reshape(-1, 2)
    q = p @ H[:, :2].T + H[:, 2]
    return q[:, :2] / q[:, 2:3]


def pose_from_homography(K: np.ndarray, H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pose (R, t) of a plane from its homography and the camera matrix (Zhang 2000).

    ``K^-1 H ~ [r1 r2 t]``; the scale is fixed by |r1| and |r2|, the sign by the plane being in
    front of the camera (t_z > 0), and R is the nearest rotation to ``[r1 r2 r1 x r2]``.
    """
    M = np.linalg.solve(np.asarray(K, dtype=float), np.asarray(H, dtype=float))
    lam = 2.0 / (np.linalg.norm(M[:, 0]) + np.linalg.norm(M[:, 1]))
    M = M * lam
    if M[2, 2] < 0:
        M = -M
    r1, r2, t = M[:, 0], M[:, 1], M[:, 2]
    R = nearest_rotation(np.column_stack([r1, r2, np.cross(r1, r2)]))
    return R, t
