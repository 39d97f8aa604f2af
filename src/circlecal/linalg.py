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
