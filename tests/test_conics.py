"""Conic algebra against closed forms."""

import numpy as np
import pytest

from circlecal import conics as cn
from circlecal.errors import InputError


def _random_homography(rng):
    """A plane-to-image homography of a real camera view (K [r1 r2 t])."""
    from circlecal.rotations import rotation_matrix

    R = rotation_matrix(rng.uniform(-0.8, 0.8, 3))
    t = np.array([rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(300, 900)])
    K = np.array([[1500.0, 0, 512], [0, 1500.0, 384], [0, 0, 1]])
    return K @ np.column_stack([R[:, 0], R[:, 1], t])


def _ellipse_points(center, axes, angle, n=100, start=0.0, span=2 * np.pi):
    t = start + np.linspace(0, span, n, endpoint=span < 2 * np.pi)
    c, s = np.cos(angle), np.sin(angle)
    x = axes[0] * np.cos(t)
    y = axes[1] * np.sin(t)
    return np.stack([center[0] + c * x - s * y, center[1] + s * x + c * y], axis=1)


def test_ellipse_parameters_round_trip():
    C = cn.ellipse_to_conic((120.5, -33.2), (40.0, 17.5), 0.7)
    c, axes, ang = cn.conic_to_ellipse(C)
    np.testing.assert_allclose(c, [120.5, -33.2], atol=1e-10)
    np.testing.assert_allclose(axes, [40.0, 17.5], rtol=1e-12)
    assert ang == pytest.approx(0.7, abs=1e-12)
    pts = _ellipse_points((120.5, -33.2), (40.0, 17.5), 0.7)
    h = np.c_[pts, np.ones(len(pts))]
    assert np.abs(np.einsum("ni,ij,nj->n", h, cn.normalize_conic(C), h)).max() < 1e-12


def test_non_ellipses_are_refused():
    hyperbola = np.diag([1.0, -1.0, -1.0])
    imaginary = np.diag([1.0, 1.0, 1.0])
    assert not cn.is_ellipse(hyperbola) and not cn.is_ellipse(imaginary)
    with pytest.raises(InputError):
        cn.conic_to_ellipse(imaginary)


def test_pole_of_vanishing_line_is_the_center_image():
    """The exactness the product rests on: c' = C'^-1 l_inf equals H c to 1e-9 px."""
    rng = np.random.default_rng(7)
    worst_pole, worst_ellipse_center = 0.0, 0.0
    for _ in range(200):
        H = _random_homography(rng)
        center = rng.uniform(-60, 60, 2)
        C = cn.transform_conic(cn.circle_conic(center, rng.uniform(3, 20)), H)
        truth = cn.dehomogenize(H @ np.append(center, 1.0))
        got = cn.center_from_vanishing_line(C, cn.vanishing_line(H))
        worst_pole = max(worst_pole, np.abs(got - truth).max())
        worst_ellipse_center = max(worst_ellipse_center,
                                   np.abs(cn.conic_center(C) - truth).max())
    assert worst_pole < 1e-9
    assert worst_ellipse_center > 0.05  # the conic's own centre is biased


def test_transform_conic_maps_points():
    rng = np.random.default_rng(8)
    H = _random_homography(rng)
    pts = _ellipse_points((5.0, -7.0), (12.0, 12.0), 0.0, 50)
    img = cn.dehomogenize(np.c_[pts, np.ones(50)] @ H.T)
    C = cn.normalize_conic(cn.transform_conic(cn.circle_conic((5.0, -7.0), 12.0), H))
    h = np.c_[img, np.ones(50)]
    # x^T C x = 0 for every mapped point; distances are the honest measure
    assert np.abs(cn.ellipse_distances(C, img)).max() < 1e-9
    assert np.abs(np.einsum("ni,ij,nj->n", h, C, h)).max() < 1e-9
    lhs = cn.transform_line(cn.polar(cn.circle_conic((5.0, -7.0), 12.0), pts[0]), H)
    rhs = cn.polar(C, img[0])
    assert abs(abs(lhs @ rhs) / np.linalg.norm(lhs) / np.linalg.norm(rhs) - 1) < 1e-12


def test_pole_and_polar_are_inverse():
    C = cn.ellipse_to_conic((3.0, 4.0), (5.0, 2.0), 0.3)
    p = np.array([10.0, -2.0, 1.0])
    back = cn.pole(C, cn.polar(C, p))
    np.testing.assert_allclose(back / back[2], p, atol=1e-12)


def test_line_conic_intersection_closed_form():
    C = cn.circle_conic((1.0, 2.0), 5.0)
    pts = cn.intersect_line_conic(C, np.array([0.0, 1.0, -2.0]))  # y = 2
    xs = sorted(cn.dehomogenize(pts)[:, 0])
    np.testing.assert_allclose(xs, [-4.0, 6.0], atol=1e-12)
    assert len(cn.intersect_line_conic(C, np.array([0.0, 1.0, -9.0]))) == 0  # misses
    tangent = cn.intersect_line_conic(C, np.array([1.0, 0.0, -6.0]))  # x = 6
    np.testing.assert_allclose(cn.dehomogenize(tangent)[:, 1], 2.0, atol=1e-6)


def test_conic_intersection_of_two_circles():
    a = cn.circle_conic((0.0, 0.0), 5.0)
    b = cn.circle_conic((6.0, 0.0), 5.0)
    pts = cn.dehomogenize(cn.intersect_conics(a, b))
    finite = pts[np.all(np.isfinite(pts), axis=1) & (np.abs(pts).max(axis=1) < 1e6)]
    got = sorted(map(tuple, np.round(finite, 9)))
    assert got == [(3.0, -4.0), (3.0, 4.0)]


def test_common_tangents_of_two_circles_closed_form():
    # equal circles of radius r at (0,0) and (d,0): outer tangents y = +-r, inner tangents
    # through (d/2, 0) with slope +-r/sqrt((d/2)^2 - r^2)
    r, d = 2.0, 10.0
    ct = cn.common_tangents(cn.circle_conic((0, 0), r), cn.circle_conic((d, 0), r))
    assert len(ct.lines) == 4 and ct.outer.sum() == 2
    outer = ct.lines[ct.outer]
    ys = sorted(-l[2] / l[1] for l in outer)
    np.testing.assert_allclose(ys, [-r, r], atol=1e-12)
    slope = r / np.sqrt((d / 2) ** 2 - r**2)
    for l in ct.lines[~ct.outer]:
        assert abs(l @ [d / 2, 0, 1]) < 1e-12
        assert abs(abs(-l[0] / l[1]) - slope) < 1e-12
    # tangent points lie on both the line and their circle
    for l, p1, p2 in zip(ct.lines, ct.points1, ct.points2):
        assert abs(l @ np.append(p1, 1)) < 1e-12 and abs(l @ np.append(p2, 1)) < 1e-12
        assert abs(np.linalg.norm(p1) - r) < 1e-12
        assert abs(np.linalg.norm(p2 - [d, 0]) - r) < 1e-12


def test_common_tangents_commute_with_projection():
    """Tangents of the images = images of the tangents, to 1e-9 px at the tangent points."""
    rng = np.random.default_rng(9)
    for _ in range(50):
        H = _random_homography(rng)
        c1, c2 = np.array([-30.0, 10.0]), np.array([rng.uniform(0, 40), rng.uniform(-30, 30)])
        r1, r2 = 12.0, rng.uniform(5, 12)
        if np.linalg.norm(c1 - c2) < r1 + r2 + 1:
            continue
        plane = cn.common_tangents(cn.circle_conic(c1, r1), cn.circle_conic(c2, r2))
        image = cn.common_tangents(cn.transform_conic(cn.circle_conic(c1, r1), H),
                                   cn.transform_conic(cn.circle_conic(c2, r2), H))
        assert len(image.lines) == 4
        mapped = cn.dehomogenize(np.c_[plane.points1, np.ones(4)] @ H.T)
        for p in mapped:  # each mapped tangent point is one of the image's tangent points
            assert np.linalg.norm(image.points1 - p, axis=1).min() < 1e-9


def test_direct_fit_is_exact_on_exact_points():
    pts = _ellipse_points((400.0, 300.0), (35.0, 20.0), -0.4, 40)
    c, axes, ang = cn.conic_to_ellipse(cn.fit_ellipse_direct(pts))
    np.testing.assert_allclose(c, [400.0, 300.0], atol=1e-9)
    np.testing.assert_allclose(axes, [35.0, 20.0], atol=1e-9)
    assert ang == pytest.approx(-0.4, abs=1e-11)


def test_geometric_fit_beats_the_direct_fit_on_a_short_arc():
    """On a partial arc with noise, the algebraic fit is biased; the orthogonal one is not."""
    rng = np.random.default_rng(10)
    errs_direct, errs_geo = [], []
    for _ in range(30):
        pts = _ellipse_points((0.0, 0.0), (30.0, 18.0), 0.2, 120, start=0.3, span=2.6)
        pts = pts + rng.normal(0, 0.3, pts.shape)
        d = cn.conic_to_ellipse(cn.fit_ellipse_direct(pts))
        g = cn.fit_ellipse_geometric(pts)
        gg = cn.conic_to_ellipse(g.conic)
        errs_direct.append(np.abs(d[1] - [30.0, 18.0]).max())
        errs_geo.append(np.abs(gg[1] - [30.0, 18.0]).max())
        assert g.rms == pytest.approx(0.3, rel=0.25)
    assert np.mean(errs_geo) < 0.7 * np.mean(errs_direct)


def test_geometric_fit_rejects_outliers():
    rng = np.random.default_rng(11)
    pts = _ellipse_points((50.0, 60.0), (25.0, 15.0), 1.0, 200)
    pts += rng.normal(0, 0.05, pts.shape)
    pts[::20] += rng.normal(0, 4.0, (10, 2))
    fit = cn.fit_ellipse_geometric(pts, loss="soft_l1", f_scale=0.1, outlier_sigma=4.0)
    c, _axes, _ = cn.conic_to_ellipse(fit.conic)
    assert np.abs(c - [50.0, 60.0]).max() < 0.02
    assert (~fit.inliers).sum() >= 8 and fit.rms < 0.08


def test_fit_needs_five_points():
    with pytest.raises(InputError):
        cn.fit_ellipse_direct(np.zeros((4, 2)))


# ---------------------------------------------------------------------- batched fits (issue 10)
def test_batched_direct_fits_equal_single_fits():
    from circlecal.conics import fit_ellipse_direct, fit_ellipses_direct

    rng = np.random.default_rng(5)
    sets = []
    for k in range(6):
        t = rng.uniform(0, 2 * np.pi, 40 + 10 * k)
        c, a, b, th = rng.uniform(-50, 50, 2), rng.uniform(5, 40), rng.uniform(2, 5), k * 0.4
        x = c[0] + a * np.cos(t) * np.cos(th) - b * np.sin(t) * np.sin(th)
        y = c[1] + a * np.cos(t) * np.sin(th) + b * np.sin(t) * np.cos(th)
        sets.append(np.c_[x, y] + rng.normal(0, 0.05, (len(t), 2)))
    sets.append(np.c_[np.arange(8.0), 2 * np.arange(8.0)])  # collinear: no ellipse
    batch = fit_ellipses_direct(sets)
    assert batch[-1] is None
    for P, C in zip(sets[:-1], batch[:-1]):
        assert np.allclose(C, fit_ellipse_direct(P), atol=1e-9)


def test_vectorised_conic_parameters_equal_the_single_ones():
    from circlecal.conics import conic_to_ellipse, conics_to_ellipses, ellipse_to_conic

    Cs = [ellipse_to_conic(np.array([3.0, -1.0]), np.array([5.0, 2.0]), 0.7),
          -2.0 * ellipse_to_conic(np.array([0.0, 0.0]), np.array([1.0, 1.0]), 0.0),
          np.diag([1.0, 1.0, 1.0]),  # no real points
          np.diag([1.0, -1.0, -1.0])]  # a hyperbola
    params, ok = conics_to_ellipses(np.array(Cs))
    assert ok.tolist() == [True, True, False, False]
    for C, p in zip(Cs[:2], params[:2]):
        c, ax, ang = conic_to_ellipse(C)
        assert np.allclose(p[:4], [*c, *ax])
        assert np.isclose(np.cos(2 * p[4]), np.cos(2 * ang)) or ax[0] == ax[1]


def test_sampson_fits_reject_outliers():
    from circlecal.sampson import fit_ellipses_sampson

    t = np.linspace(0, 2 * np.pi, 80, endpoint=False)
    P = np.c_[10 + 6 * np.cos(t), 4 + 3 * np.sin(t)]
    P[::10] = (P[::10] - [10, 4]) * 1.5 + [10, 4]  # 8 gross outliers, 1.5-3 px outside
    fit = fit_ellipses_sampson([P])[0]
    assert fit.inliers.sum() == 72 and not fit.inliers[::10].any()
    c, ax, _ = fit.ellipse()
    assert np.allclose(c, [10, 4], atol=1e-9) and np.allclose(ax, [6, 3], atol=1e-9)


def _noisy_ellipses(seed: int, count: int = 40):
    """Edge-like point sets: ellipses of 5-25 px, 0.03 px noise along the normal, two gross
    outliers each, and per-point weights."""
    rng = np.random.default_rng(seed)
    sets, weights, truth = [], [], []
    for _ in range(count):
        a = rng.uniform(5, 25)
        b, ang = a * rng.uniform(0.3, 1.0), rng.uniform(-1.5, 1.5)
        t = np.sort(rng.uniform(0, 2 * np.pi, int(np.pi * 2 * a)))
        c, s = np.cos(ang), np.sin(ang)
        x, y = a * np.cos(t), b * np.sin(t)
        nrm = np.c_[c * b * np.cos(t) - s * a * np.sin(t), s * b * np.cos(t) + c * a * np.sin(t)]
        nrm /= np.linalg.norm(nrm, axis=1)[:, None]
        center = rng.uniform(50, 500, 2)
        P = center + np.c_[c * x - s * y, s * x + c * y] + nrm * rng.normal(0, 0.03, (len(t), 1))
        P[:2] += nrm[:2] * 1.5
        sets.append(P)
        weights.append(rng.uniform(0.5, 1.5, len(t)))
        truth.append(center)
    return sets, weights, np.array(truth)


def test_sampson_fits_equal_the_orthogonal_distance_fits():
    # the same estimator to first order in the noise: centres within 1e-3 px of the
    # Levenberg-Marquardt orthogonal-distance fit, both rejecting the gross outliers
    from circlecal.conics import fit_ellipses_geometric
    from circlecal.sampson import fit_ellipses_sampson

    sets, weights, truth = _noisy_ellipses(3)
    kw = dict(loss="soft_l1", f_scale=0.1, outlier_sigma=4.0)
    geo = fit_ellipses_geometric(sets, weights=weights, **kw)
    sam = fit_ellipses_sampson(sets, weights, **kw)
    for g, s, c in zip(geo, sam, truth):
        assert np.abs(g.params[:4] - s.params[:4]).max() < 1e-3
        assert not s.inliers[:2].any() and s.inliers[2:].mean() > 0.9
        assert (s.inliers != g.inliers).sum() <= 1
        assert np.linalg.norm(s.params[:2] - c) < 0.03
        assert abs(s.rms - g.rms) < 1e-3 * g.rms + 1e-5


def test_sampson_fit_refuses_what_is_no_ellipse():
    from circlecal.sampson import fit_ellipses_sampson

    line = np.c_[np.arange(20.0), 2 * np.arange(20.0) + 1]
    t = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    good = np.c_[5 * np.cos(t), 3 * np.sin(t)]
    fits = fit_ellipses_sampson([line, good, np.zeros((3, 2)), good + np.nan])
    assert fits[0] is None and fits[2] is None and fits[3] is None
    assert np.allclose(fits[1].params[:4], [0, 0, 5, 3], atol=1e-9)


def _foot_by_bisection(a, b, px, py):
    """The nearest point's eccentric angle on x = a cos t, y = b sin t, by a dense scan of the
    squared distance and bisection of its derivative: an independent reference."""
    t = np.linspace(-np.pi, np.pi, 20001)
    i = int(np.argmin((a * np.cos(t) - px) ** 2 + (b * np.sin(t) - py) ** 2))
    lo, hi = t[max(i - 1, 0)], t[min(i + 1, len(t) - 1)]

    def slope(t):  # d/dt of half the squared distance
        return (a * a - b * b) * np.sin(t) * np.cos(t) - a * px * np.sin(t) + b * py * np.cos(t)

    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if np.sign(slope(mid)) == np.sign(slope(lo)) else (lo, mid)
    return 0.5 * (lo + hi)


def test_foot_points_match_an_independent_reference():
    # eccentric and round ellipses, points from deep inside to well outside (edge bands)
    rng = np.random.default_rng(7)
    for a, b in [(12.0, 11.0), (20.0, 6.0), (8.0, 0.9), (30.0, 30.0)]:
        angle = float(rng.uniform(-np.pi, np.pi))
        params = np.array([3.0, -2.0, a, b, angle])
        t = rng.uniform(-np.pi, np.pi, 200)
        # up to 6 px outside; inside no deeper than 0.6 of the local radius of curvature and of
        # the minor semi-axis (as the edge bands), where the nearest point is this one
        bend = (a * a * np.sin(t) ** 2 + b * b * np.cos(t) ** 2) ** 1.5 / (a * b)
        off = np.where(rng.random(200) < 0.5, -0.6 * np.minimum(bend, b), 6.0)
        off = off * rng.uniform(0.0, 1.0, 200)
        on = np.c_[a * np.cos(t), b * np.sin(t)]
        normal = np.c_[b * np.cos(t), a * np.sin(t)]
        local = on + off[:, None] * normal / np.linalg.norm(normal, axis=1, keepdims=True)
        c, s = np.cos(angle), np.sin(angle)
        pts = np.c_[3.0 + c * local[:, 0] - s * local[:, 1],
                    -2.0 + s * local[:, 0] + c * local[:, 1]]
        d, _, ct, st = cn.ellipse_foot_frames(params[None], pts, np.zeros(200, int))
        ref = np.array([_foot_by_bisection(a, b, x, y) for x, y in local])
        dist = np.hypot(a * np.cos(ref) - local[:, 0], b * np.sin(ref) - local[:, 1])
        gap = np.abs(np.angle(np.exp(1j * (np.arctan2(st, ct) - ref))))
        assert np.abs(np.abs(d) - dist).max() < 1e-9
        assert gap.max() < 1e-8


def test_foot_points_of_no_points():
    _, _, d, n = cn.ellipse_foot_points(np.array([[0.0, 0.0, 2.0, 1.0, 0.0]]),
                                        np.zeros((0, 2)), owner=np.zeros(0, int))
    assert d.shape == (0,) and n.shape == (0, 2)
