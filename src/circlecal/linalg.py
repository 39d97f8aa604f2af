"""Small linear-algebra helpers shared by the closed-form estimators."""

from __future__ import annotations

import numpy as np


def null_vector(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The right singular vector of the smallest singular value, and the singular values.

    The same as ``np.linalg.svd(A)`` (``s``, ``Vt[-1]``) without forming the full left basis
    when A is tall: a DLT with a hundred points then costs a 9x9 problem, not a 200x200 one.
    A wide matrix (fewer rows than columns) keeps the full SVD, whose last row of ``Vt`` is
    the null vector that the thin SVD would leave out.

    >>> s, v = null_vector(np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    >>> np.abs(v).tolist(), s.tolist()
    ([0.0, 0.0, 1.0], [1.0, 1.0])
    """
    A = np.asarray(A, dtype=float)
    _, s, Vt = np.linalg.svd(A, full_matrices=A.shape[0] < A.shape[1])
    return s, Vt[-1]


def normalizing_similarity(points: np.ndarray) -> np.ndarray:
    """Hartley's normalisation of 2-D points: the 3x3 similarity that moves their centroid to
    the origin and scales their RMS distance from it to sqrt(2). DLT-type estimators (the
    homography, the essential matrix) are solved in these coordinates, where the design
    matrix is well conditioned, and mapped back.

    >>> T = normalizing_similarity(np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 2.0], [2.0, 2.0]]))
    >>> (T @ [1.0, 1.0, 1.0]).tolist(), float(T[0, 0])
    ([0.0, 0.0, 1.0], 1.0)
    """
    p = np.asarray(points, dtype=float)
    c = p.sum(axis=0) / len(p)
    q = p - c
    d = np.sqrt(np.einsum("ij,ij->", q, q) / len(p))
    s = np.sqrt(2.0) / max(d, 1e-300)
    return np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1.0]])
