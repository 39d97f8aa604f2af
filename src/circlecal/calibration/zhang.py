"""Closed-form intrinsics from plane homographies (Zhang 2000), with constrained variants.

For a view of the plane z = 0, ``H ~ K [r1 r2 t]``. With ``B = K^-T K^-1`` (the image of the
absolute conic), orthonormality of r1 and r2 gives two linear equations in B per view:
``h1^T B h2 = 0`` and ``h1^T B h1 - h2^T B h2 = 0``. B is symmetric, so it has 6 entries up to
scale; the variants here restrict it:

``general``
    zero skew (B12 = 0): 4 unknowns + scale, at least 2 views, 3 for a stable answer.
``principal_point``
    the principal point known (moved to the origin first): B = diag(b11, b22, b33), any number
    of views >= 1 for fx = fy, >= 2 for fx != fy.
``square``
    the principal point known and fx = fy: B = diag(b, b, b33); one view suffices (the origin
    problem's single image), unless it is fronto-parallel, where f is not observable.

Each returns K, or raises :class:`~circlecal.errors.InputError` when the data cannot determine
it (a negative f^2, a fronto-parallel view, too few views).
"""

from __future__ import annotations

import numpy as np

from ..camera import focal_range
from ..errors import InputError
from ..linalg import null_vector


def _normalise(H: np.ndarray) -> np.ndarray:
    H = np.asarray(H, dtype=float)
    return H / np.linalg.norm(H[:, :2])


def _rows(H: np.ndarray, terms) -> np.ndarray:
    """The two constraint rows of one homography, for B = sum_k x_k E_k."""
    h1, h2 = H[:, 0], H[:, 1]
    return np.vstack([_bil(h1, h2, terms), _bil(h1, h1, terms) - _bil(h2, h2, terms)])


def _bil(a, b, terms) -> np.ndarray:
    """a^T E_k b for each basis matrix E_k, given as lists of (i, j) index pairs (symmetric)."""
    out = []
    for pairs in terms:
        v = 0.0
        for i, j in pairs:
            v += a[i] * b[j] if i == j else a[i] * b[j] + a[j] * b[i]
        out.append(v)
    return np.array(out)


def _solve(rows: np.ndarray) -> np.ndarray:
    s, null = null_vector(rows)
    if rows.shape[0] < rows.shape[1] - 1 or s[-2] < 1e-9 * s[0]:
        raise InputError("the views do not determine the intrinsics (too few views, or views "
                         "too close to fronto-parallel); fix more parameters or add views")
    return null


def intrinsics_general(homographies: list[np.ndarray]) -> np.ndarray:
    """K with zero skew from >= 2 homographies (plane -> pixels)."""
    terms = [[(0, 0)], [(1, 1)], [(0, 2)], [(1, 2)], [(2, 2)]]  # b11 b22 b13 b23 b33
    b = _solve(np.vstack([_rows(_normalise(H), terms) for H in homographies]))
    b11, b22, b13, b23, b33 = b
    if b11 < 0:
        b11, b22, b13, b23, b33 = -b
    if b11 <= 0 or b22 <= 0:
        raise InputError("the closed-form intrinsics are not physical (B not positive)")
    cx, cy = -b13 / b11, -b23 / b22
    lam = b33 - b13 * b13 / b11 - b23 * b23 / b22
    if lam <= 0:
        raise InputError("the closed-form intrinsics are not physical (negative focal^2)")
    return np.array([[np.sqrt(lam / b11), 0, cx], [0, np.sqrt(lam / b22), cy], [0, 0, 1.0]])


def intrinsics_known_center(homographies: list[np.ndarray], cx: float, cy: float,
                            square: bool = False) -> np.ndarray:
    """K from homographies with the principal point known; ``square`` ties fx = fy."""
    T = np.array([[1.0, 0, -cx], [0, 1.0, -cy], [0, 0, 1.0]])
    terms = [[(0, 0), (1, 1)], [(2, 2)]] if square else [[(0, 0)], [(1, 1)], [(2, 2)]]
    b = _solve(np.vstack([_rows(_normalise(T @ H), terms) for H in homographies]))
    if b[0] < 0:
        b = -b
    if square:
        b11 = b22 = b[0]
        b33 = b[1]
    else:
        b11, b22, b33 = b
    if b11 <= 0 or b22 <= 0 or b33 <= 0:
        raise InputError("the closed-form focal length is not physical (negative focal^2); "
                         "the view may be too close to fronto-parallel")
    return np.array([[np.sqrt(b33 / b11), 0, cx], [0, np.sqrt(b33 / b22), cy], [0, 0, 1.0]])


def initial_intrinsics(homographies: list[np.ndarray], width: int, height: int,
                       principal_point: tuple[float, float] | None = None,
                       square: bool = False) -> tuple[np.ndarray, str]:
    """The most general closed form the views support, falling back to constrained ones.

    Order: ``general`` (>= 3 views, principal point inside the image), then the principal
    point at ``principal_point`` (default the image centre), then that with fx = fy.

    Returns
    -------
    K : (3, 3)
    how : str, which variant gave it
    """
    cx0, cy0 = principal_point or ((width - 1) / 2.0, (height - 1) / 2.0)
    if principal_point is None and not square and len(homographies) >= 3:
        try:
            K = intrinsics_general(homographies)
            if 0 <= K[0, 2] < width and 0 <= K[1, 2] < height and \
                    0.5 < K[0, 0] / K[1, 1] < 2.0:
                return K, "Zhang closed form, zero skew"
        except InputError:
            pass  # fall back to a constrained form
    if not square and len(homographies) >= 2:
        try:
            K = intrinsics_known_center(homographies, cx0, cy0)
            if 0.5 < K[0, 0] / K[1, 1] < 2.0:
                return K, "closed form, principal point fixed"
        except InputError:
            pass
    K = intrinsics_known_center(homographies, cx0, cy0, square=True)
    # views near fronto-parallel leave b11 at the level of rounding, of either sign: a
    # positive one gives a focal length of 1e16 px, no camera (CameraModel's range)
    f_lo, f_hi = focal_range(width, height)
    if not f_lo <= K[0, 0] <= f_hi:
        raise InputError("the closed-form focal length is not physical "
                         f"({K[0, 0]:.3g} px for a {max(width, height):.0f} px image); the "
                         "views may be too close to fronto-parallel")
    return K, "closed form, principal point fixed, fx = fy"
