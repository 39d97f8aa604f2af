"""Segment reductions against numpy's own, per segment."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from circlecal.segments import segment_mad, segment_median, segment_sum


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 5), st.floats(-1e6, 1e6)), max_size=60))
def test_segment_median_is_numpys_median(pairs):
    seg = np.array([p[0] for p in pairs], dtype=int)
    v = np.array([p[1] for p in pairs], dtype=float)
    med = segment_median(v, seg, 7)
    mad = segment_mad(v, seg, 7)
    sums = segment_sum(v, seg, 7)
    for k in range(7):
        part = v[seg == k]
        if len(part) == 0:
            assert np.isnan(med[k]) and sums[k] == 0
            continue
        assert np.isclose(med[k], np.median(part), rtol=1e-12, atol=1e-9)
        assert np.isclose(mad[k], np.median(np.abs(part - np.median(part))), rtol=1e-9,
                          atol=1e-6)
        assert np.isclose(sums[k], part.sum(), rtol=1e-12, atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 40), min_size=1, max_size=8), st.integers(0, 2**32 - 1))
def test_median_of_segments_in_order_is_numpys_median(sizes, seed):
    # sets concatenated in order take the row-sort path (or the key sort when padding to the
    # longest would more than double them): np.median exactly; with NaN values (sorted last
    # and counted) the same as the key sort of the same values shuffled
    rng = np.random.default_rng(seed)
    seg = np.repeat(np.arange(len(sizes)), sizes)
    v = np.round(rng.normal(size=len(seg)), int(rng.integers(0, 3)))
    med = segment_median(v, seg, len(sizes) + 1)
    assert np.isnan(med[-1])
    for k, n in enumerate(sizes):
        if n == 0:
            assert np.isnan(med[k])
        else:
            assert med[k] == np.median(v[seg == k])
    v[rng.random(len(v)) < 0.1] = np.nan
    perm = rng.permutation(len(v))
    assert np.array_equal(segment_median(v, seg, len(sizes)),
                          segment_median(v[perm], seg[perm], len(sizes)), equal_nan=True)


def test_segment_sum_of_rows():
    seg = np.array([2, 0, 2, 2])
    rows = np.arange(8.0).reshape(4, 2)
    assert segment_sum(rows, seg, 3).tolist() == [[2.0, 3.0], [0.0, 0.0], [10.0, 13.0]]


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 40), st.sampled_from([1, 2, 300, 70000]))
def test_counting_median_of_grey_levels_is_numpys_median(seed, segments, levels):
    # grey levels of an 8-bit (or 16-bit) image and their deviations from a median: the
    # counting path (large sets of half-unit values) must give np.median exactly; the widest
    # range falls back to the sort
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2000, 6000))
    v = rng.integers(0, levels, n) + 0.5 * rng.integers(0, 2, n)
    seg = rng.integers(0, segments + 1, n)  # segment `segments` + 1 is left empty
    med = segment_median(v, seg, segments + 2)
    for k in range(segments + 2):
        part = v[seg == k]
        assert np.isnan(med[k]) if len(part) == 0 else med[k] == np.median(part)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 6), st.integers(1, 5))
def test_segment_gram_is_each_segments_normal_equations(seed, count, k):
    # sorted segments (one product per segment) and any order (summed column products) give
    # each segment's A^T A and A^T v
    from circlecal.segments import segment_gram

    rng = np.random.default_rng(seed)
    seg = rng.integers(0, count, 50)
    A, v = rng.normal(size=(50, k)), rng.normal(size=50)
    for s in (np.sort(seg), seg):
        G, g = segment_gram(A, s, count, v)
        for j in range(count):
            rows = A[s == j]
            assert np.allclose(G[j], rows.T @ rows, atol=1e-12)
            assert np.allclose(g[j], v[s == j] @ rows, atol=1e-12)
