"""Rotations: Rodrigues vectors, their Jacobians, and conversions.

A rotation vector ``r`` (radians) has direction = axis and norm = angle. All functions are
vectorised over a leading batch dimension where that is natural, and exact (closed form with
Taylor series near zero) rather than finite-differenced.
"""

from __future__ import annotations

import numpy as np

# Below this angle (rad) the trigonometric coefficients are evaluated by their Taylor series;
# three terms give full double precision there (the next term is < 1e-16).
_SMALL_ANGLE = 1e-2


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``[v]_x`` so that ``skew(v) @ w == np.cross(v, w)``.

    Parameters
    ----------
    v : (..., 3) array

    Returns
    -------
    (..., 3, 3) array
    """
    v = np.asarray(v, dtype=float)
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def _rodrigues_coefficients(theta: float) -> tuple[float, float, float, float]:
    """Return a, b, alpha, beta for R = I + a [r]x + b [r]x^2.

    a = sin(t)/t, b = (1 - cos t)/t^2, alpha = (da/dt)/t, beta = (db/dt)/t.
    """
    t2 = theta * theta
    if theta < _SMALL_ANGLE:
        a = 1.0 - t2 / 6.0 + t2 * t2 / 120.0
        b = 0.5 - t2 / 24.0 + t2 * t2 / 720.0
        alpha = -1.0 / 3.0 + t2 / 30.0 - t2 * t2 / 840.0
        beta = -1.0 / 12.0 + t2 / 180.0 - t2 * t2 / 6720.0
    else:
        s, c = np.sin(theta), np.cos(theta)
        a = s / theta
        b = (1.0 - c) / t2
        alpha = (theta * c - s) / (t2 * theta)
        beta = (theta * s - 2.0 + 2.0 * c) / (t2 * t2)
    return a, b, alpha, beta


def rotation_matrix(rvec: np.ndarray) -> np.ndarray:
    """Rotation matrix of a Rodrigues vector (radians).

    Parameters
    ----------
    rvec : (3,) array

    Returns
    -------
    (3, 3) orthonormal array with determinant +1.
    """
    r = np.asarray(rvec, dtype=float).reshape(3)
    a, b, _, _ = _rodrigues_coefficients(float(np.linalg.norm(r)))
    rx = skew(r)
    return np.eye(3) + a * rx + b * (rx @ rx)


def rotate_with_jacobian(rvec: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotate points and return d(R p)/d rvec.

    With R p = p + a (r x p) + b (r (r.p) - p |r|^2), differentiate term by term; a and b depend
    on |r| only, with d a / d r = alpha r^T.

    Parameters
    ----------
    rvec : (3,) Rodrigues vector, radians
    points : (N, 3)

    Returns
    -------
    rotated : (N, 3)
    jac : (N, 3, 3), jac[n] = d(R p_n) / d rvec
    """
    r = np.asarray(rvec, dtype=float).reshape(3)
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    theta = float(np.linalg.norm(r))
    a, b, alpha, beta = _rodrigues_coefficients(theta)
    rxp = np.cross(r, p)  # (N,3)
    rdotp = p @ r  # (N,)
    rrp = r[None, :] * rdotp[:, None] - p * theta**2  # r x (r x p)
    rotated = p + a * rxp + b * rrp
    eye = np.eye(3)
    jac = (
        alpha * rxp[:, :, None] * r[None, None, :]
        - a * skew(p)
        + beta * rrp[:, :, None] * r[None, None, :]
        + b
        * (
            rdotp[:, None, None] * eye
            + r[None, :, None] * p[:, None, :]
            - 2.0 * p[:, :, None] * r[None, None, :]
        )
    )
    return rotated, jac


def rotation_vector(R: np.ndarray) -> np.ndarray:
    """Rodrigues vector (radians) of a rotation matrix, stable for every angle including pi.

    Goes through the unit quaternion (Shepperd's method picks the largest of the four
    squared components, so no division by a small number happens).
    """
    q = quaternion_from_matrix(R)
    w, v = q[0], q[1:]
    n = np.linalg.norm(v)
    if n < 1e-300:
        return np.zeros(3)
    if w < 0:  # keep the angle in [0, pi]
        w, v = -w, -v
    angle = 2.0 * np.arctan2(n, w)
    return v / n * angle


def quaternion_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix (Shepperd's method)."""
    R = np.asarray(R, dtype=float)
    tr = np.trace(R)
    candidates = np.array([tr, R[0, 0], R[1, 1], R[2, 2]])
    i = int(np.argmax(candidates))
    if i == 0:
        s = 2.0 * np.sqrt(max(1.0 + tr, 0.0))
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s,
                      (R[1, 0] - R[0, 1]) / s])
    elif i == 1:
        s = 2.0 * np.sqrt(max(1.0 + R[0, 0] - R[1, 1] - R[2, 2], 0.0))
        q = np.array([(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s,
                      (R[0, 2] + R[2, 0]) / s])
    elif i == 2:
        s = 2.0 * np.sqrt(max(1.0 + R[1, 1] - R[0, 0] - R[2, 2], 0.0))
        q = np.array([(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s,
                      (R[1, 2] + R[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(max(1.0 + R[2, 2] - R[0, 0] - R[1, 1], 0.0))
        q = np.array([(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s,
                      (R[1, 2] + R[2, 1]) / s, 0.25 * s])
    return q / np.linalg.norm(q)


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    """The rotation matrix nearest to M in the Frobenius norm (SVD projection, det = +1)."""
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=float))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def axis_angle_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation by ``angle`` radians about ``axis`` (any non-zero length)."""
    axis = np.asarray(axis, dtype=float)
    return rotation_matrix(axis / np.linalg.norm(axis) * angle)


def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle of a rotation matrix, in degrees."""
    return float(np.degrees(np.linalg.norm(rotation_vector(R))))


def chordal_mean(Rs, weights=None) -> np.ndarray:
    """The rotation nearest (Frobenius) to the (weighted) sum of rotations: the SVD
    projection of the sum onto SO(3).

    >>> R = rotation_matrix(np.array([0.0, 0.0, 0.3]))
    >>> bool(np.allclose(chordal_mean([R, R], [1.0, 2.0]), R))
    True
    """
    Rs = np.asarray(Rs, float)
    w = np.ones(len(Rs)) if weights is None else np.asarray(weights, float)
    U, _, Vt = np.linalg.svd(np.einsum("k,kij->ij", w, Rs))
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
