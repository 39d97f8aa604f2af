"""Reductions over segments of a concatenated array: many small sets handled in one call.

Detection works on dozens to hundreds of small point sets (one per ellipse). Looping over them
in Python costs more than the arithmetic, so their values are concatenated with a segment
index per value and reduced here in a few vectorised calls.

>>> import numpy as np
>>> v = np.array([3.0, 1.0, 2.0, 10.0, 20.0])
>>> seg = np.array([0, 0, 0, 1, 1])
>>> segment_median(v, seg, 3).tolist()  # the third segment is empty
[2.0, 15.0, nan]
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np


def segment_median(values: np.ndarray, segment: np.ndarray, count: int) -> np.ndarray:
    """Median of ``values`` within each segment (NaN for an empty segment), as np.median.

    Parameters
    ----------
    values : (N,) float
    segment : (N,) int in [0, count), the segment of each value (any order)
    count : number of segments
    """
    values = np.asarray(values, dtype=float)
    segment = np.asarray(segment)
    out = np.full(count, np.nan)
    if len(values) == 0:
        return out
    if len(values) >= _COUNTING_MIN:
        counted = _counting_median(values, segment, count)
        if counted is not None:
            return counted
    return _sorting_median(values, segment, count)


#: The row-sort path pads segments to the longest: used while that at most doubles the values.
_PADDING_MAX = 2.0


def _sorting_median(values: np.ndarray, segment: np.ndarray, count: int) -> np.ndarray:
    """:func:`segment_median` of any values, by one sort."""
    out = np.full(count, np.nan)
    bounds = sorted_runs(segment)
    if bounds is not None:
        # segments in order (the usual case): each a row of a NaN-padded array, sorted along
        # the rows (NaN last, as np.sort), about twice as fast as the one sort of keys below
        n = np.diff(bounds)
        width = int(n.max())
        if width * len(n) <= _PADDING_MAX * len(values):
            rows = np.full(len(n) * width, np.nan)
            row, col = ragged(n)
            rows[row * width + col] = values
            rows = np.sort(rows.reshape(len(n), width), axis=1)
            i = np.arange(len(n))
            out[segment.take(bounds[:-1])] = 0.5 * (rows[i, (n - 1) // 2] + rows[i, n // 2])
            return out
    # one float sort on segment + a rank-preserving map of the value into [0, 0.5): cheaper
    # than a lexsort; NaN values sort last within their segment, as np.sort does
    finite = np.isfinite(values)
    lo, hi = (values[finite].min(), values[finite].max()) if finite.any() else (0.0, 1.0)
    span = max(hi - lo, 1e-300)
    key = segment + np.where(finite, 0.49 * (values - lo) / span, 0.499)
    order = np.argsort(key, kind="quicksort")
    v = values[order]
    n = np.bincount(segment, minlength=count)
    start = np.concatenate([[0], np.cumsum(n)[:-1]])
    ok = n > 0
    lo = start[ok] + (n[ok] - 1) // 2
    hi = start[ok] + n[ok] // 2
    out[ok] = 0.5 * (v[lo] + v[hi])
    return out


#: Sets of at least this many values try the counting median first.
_COUNTING_MIN = 2000
#: ... when their segments times their distinct levels stay within this many histogram cells.
_COUNTING_CELLS = 1 << 22


def _counting_median(values: np.ndarray, segment: np.ndarray, count: int):
    """:func:`segment_median` by counting, for values on a grid of half units (grey levels of
    8-bit images, and their deviations from a median of them) in a narrow range: one
    histogram per segment instead of a sort, the same result. None when the values are not
    such, or the histograms would be too large.

    >>> v = np.arange(5000) % 7 + 0.5 * (np.arange(5000) % 2)
    >>> seg = np.arange(5000) % 3
    >>> bool(np.array_equal(_counting_median(v, seg, 4), _sorting_median(v, seg, 4),
    ...                     equal_nan=True))
    True
    """
    head = values[:64] * 2.0  # (residuals and other real values fail here, at once)
    if not np.array_equal(head, np.rint(head)):
        return None
    halves = values * 2.0
    lo, hi = halves.min(), halves.max()
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return None
    span = int(hi - lo) + 1
    if span * count > _COUNTING_CELLS or not np.array_equal(halves, np.rint(halves)):
        return None
    level = (halves - lo).astype(np.intp)
    # the histograms of all segments, row after row, and their running count through all of
    # them: within row r it is the count of the rows before (base) plus the row's own
    cum = np.cumsum(np.bincount(segment * span + level, minlength=count * span))
    ends = cum[span - 1::span]
    n = np.diff(ends, prepend=0)
    out = np.full(count, np.nan)
    r = np.flatnonzero(n > 0)
    base, m = (ends - n)[r], n[r]
    # the (m - 1) // 2-th and m // 2-th smallest values (from 0) of row r: the first levels
    # where its running count exceeds those ranks, found in the one nondecreasing sequence
    below = np.searchsorted(cum, base + (m - 1) // 2, side="right") - r * span
    above = np.searchsorted(cum, base + m // 2, side="right") - r * span
    out[r] = (below + above + 2.0 * lo) / 4.0  # the mean of the two, in half units
    return out


def segment_mad(values: np.ndarray, segment: np.ndarray, count: int) -> np.ndarray:
    """Median absolute deviation from the segment median, per segment (not scaled)."""
    med = segment_median(values, segment, count)
    return segment_median(np.abs(values - med[segment]), segment, count)


def ragged(length: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Runs of ``length[i]`` items, concatenated: each item's run ``i`` and its place
    ``0 .. length[i] - 1`` within it.

    >>> [v.tolist() for v in ragged(np.array([2, 0, 3]))]
    [[0, 0, 2, 2, 2], [0, 1, 0, 1, 2]]
    """
    seg = np.repeat(np.arange(len(length)), length)
    return seg, np.arange(int(length.sum())) - np.repeat(np.cumsum(length) - length, length)


def sorted_runs(segment: np.ndarray) -> np.ndarray | None:
    """Where each run of equal segments begins, and the end, when the (non-empty) segments
    come sorted (the usual case: sets concatenated in order); None otherwise.

    >>> sorted_runs(np.array([0, 0, 2, 3, 3])).tolist(), sorted_runs(np.array([1, 0]))
    ([0, 2, 3, 5], None)
    """
    if len(segment) == 0:
        return np.zeros(1, dtype=np.intp)  # no runs
    step = np.diff(np.asarray(segment).astype(np.intp, copy=False))  # (signed: no wrap)
    if step.size and step.min() < 0:
        return None
    return np.concatenate([[0], np.flatnonzero(step) + 1, [len(segment)]])


def segment_gram(A: np.ndarray, segment: np.ndarray, count: int,
                 v: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """Per segment, the Gram matrix ``A_s^T A_s`` of the rows of ``A`` (N, k) in it, and
    ``A_s^T v_s`` when ``v`` (N,) is given: the normal equations of many small least-squares
    problems. Zero for an empty segment.

    When the segments come sorted (sets concatenated in order), the k (k + 1) / 2 column
    products (and the k products with v) are formed once as rows of one (K, N) array and
    summed per run by one ``np.add.reduceat`` along its contiguous rows: a Python loop of
    one small matrix product per segment costs several times more for a few dozen segments
    of a few hundred rows. The sums' order differs from a matrix product's, so the entries
    agree with it to rounding (1e-14 relative).

    >>> A = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    >>> G, g = segment_gram(A, np.array([0, 0, 2]), 3, np.array([1.0, 1.0, 2.0]))
    >>> G[0].tolist(), G[1].tolist(), g.tolist()
    ([[10.0, 14.0], [14.0, 20.0]], [[0.0, 0.0], [0.0, 0.0]], [[4.0, 6.0], [0.0, 0.0], [10.0, 12.0]])
    """
    A = np.asarray(A, dtype=float)
    segment = np.asarray(segment)
    k = A.shape[1]
    G = np.zeros((count, k, k))
    g = None if v is None else np.zeros((count, k))
    if len(segment) == 0:
        return G, g
    bounds = sorted_runs(segment)
    iu, ju = _upper_triangle(k)
    if bounds is not None:
        runs = bounds[:-1]
        owner = segment.take(runs)
        cols = np.ascontiguousarray(A.T)
        pairs = len(iu)
        P = np.empty((pairs + (0 if v is None else k), len(segment)))
        for r, (i, j) in enumerate(zip(iu.tolist(), ju.tolist())):
            np.multiply(cols[i], cols[j], out=P[r])
        if v is not None:
            np.multiply(cols, np.asarray(v, dtype=float), out=P[pairs:])
        S = np.add.reduceat(P, runs, axis=1)
        G[owner[:, None], iu, ju] = S[:pairs].T
        G[owner[:, None], ju, iu] = S[:pairs].T
        if v is not None:
            g[owner] = S[pairs:].T
        return G, g
    G[:, iu, ju] = segment_sum(A[:, iu] * A[:, ju], segment, count)
    G[:, ju, iu] = G[:, iu, ju]
    if v is not None:
        g = segment_sum(A * np.asarray(v, dtype=float)[:, None], segment, count)
    return G, g


@lru_cache(maxsize=8)
def _upper_triangle(k: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.triu_indices(k)``, once per size (it costs more than a small segment's sums)."""
    return np.triu_indices(k)


def segment_sum(values: np.ndarray, segment: np.ndarray, count: int) -> np.ndarray:
    """Sum of the rows of ``values`` (N,) or (N, K) within each segment: (count,) or
    (count, K), zero for an empty segment.

    >>> segment_sum(np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]), np.array([0, 0, 2]), 3)
    array([[4., 6.],
           [0., 0.],
           [5., 6.]])
    """
    values = np.asarray(values, dtype=float)
    segment = np.asarray(segment)
    if values.ndim == 1:
        return np.bincount(segment, values, count)
    K = values.shape[1]
    out = np.zeros((count, K))
    if len(segment) == 0:
        return out
    bounds = sorted_runs(segment)
    if bounds is not None:
        # one contiguous reduction per non-empty segment, without an index per value
        first = bounds[:-1]
        out[segment[first]] = np.add.reduceat(values, first, axis=0)
        return out
    index = (segment[:, None] * K + np.arange(K)[None, :]).ravel()
    return np.bincount(index, values.ravel(), count * K).reshape(count, K)
