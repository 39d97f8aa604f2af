"""Detection in the scenes real photos have (issue 10), against the renderer's ground truth:
a dark room around the board, a printed frame, a bright rim, clutter and a second target,
JPEG, motion blur, low contrast, small and oblique ellipses, and explicit targets of any
layout."""

import io

import numpy as np
import pytest

from circlecal.camera import CameraModel
from circlecal.conics import circle_conic, conic_to_ellipse, transform_conic
from circlecal.cumcm import cumcm_camera
from circlecal.detection.batch import detect_images
from circlecal.detection.blobs import find_blobs
from circlecal.detection.identify import check_distinguishable
from circlecal.detection.pipeline import detect_target
from circlecal.errors import InputError, ViewRefused
from circlecal.progress import Progress
from circlecal.simulate.poses import look_at_pose
from circlecal.simulate.render import RenderSettings, motion_kernel, render
from circlecal.simulate.scenes import random_view
from circlecal.simulate.surroundings import (
    Shape,
    Surroundings,
    framed_board,
    random_clutter,
    scattered_disks,
    second_target,
    target_extent,
)
from circlecal.targets import load_target, target_from_dict

GRID = target_from_dict({"grid": {"rows": 6, "cols": 8, "spacing": 20, "radius": 6,
                                  "layout": "symmetric"}})
CAM = CameraModel(800, 600, 900, 900, 400, 300, 0, np.zeros(4))


def _render(target, surroundings=None, camera=CAM, tilt=20, distance=450, seed=0, **kw):
    R, t = look_at_pose(distance, tilt, 30, 0, look_at=tuple(target.centers.mean(axis=0)))
    settings = RenderSettings(**{"psf_sigma": 0.8, "read_noise": 1.0, "supersample": 8,
                                 "seed": seed, **kw})
    return render(target, camera, R, t, settings, surroundings=surroundings)


def _errors(det, rendering, target):
    truth = {c["id"]: np.array(c["center_px"]) for c in rendering.truth}
    return np.array([det.centers.centers[k] - truth[i] for k, i in enumerate(det.ids)])


def _outer(target, ids):
    x, y = target.centers[[target.index_of(i) for i in ids]].T
    cx, cy = target.centers[:, 0], target.centers[:, 1]
    return np.isclose(x, cx.min()) | np.isclose(x, cx.max()) | np.isclose(y, cy.min()) | \
        np.isclose(y, cy.max())


@pytest.mark.parametrize("name, surroundings", [
    ("dark room, 2 mm from the circles", framed_board(GRID, 2.0)),
    ("bright rim 1.5 mm from the circles", framed_board(GRID, 1.5, rim_mm=4)),
    ("printed frame 1.5 mm from the circles", framed_board(GRID, 6.5, frame_mm=5)),
    ("frame and rim", framed_board(GRID, 6, frame_mm=3, rim_mm=3)),
])
@pytest.mark.slow
def test_borders_beside_the_circles_do_not_shift_them(name, surroundings):
    """Every circle is found inside a dark ring, and the circles next to the border are as
    accurate as the inner ones: no systematic shift towards or away from it."""
    r = _render(GRID, surroundings)
    det = detect_target(r.image, GRID)
    assert len(det.ids) == len(GRID), name
    e = _errors(det, r, GRID)
    outer = _outer(GRID, det.ids)
    rms = np.sqrt(np.mean(np.sum(e**2, axis=1)))
    assert rms < 0.01, name
    assert np.abs(e[outer].mean(axis=0)).max() < 0.005, name  # no common shift
    assert np.linalg.norm(e, axis=1).max() < 0.03, name


@pytest.mark.slow
def test_the_old_detector_lost_a_board_in_a_dark_ring():
    """The ring of dark surround holds every circle in its hole: only the contour hierarchy
    keeps them (external contours alone found one blob, the ring)."""
    r = _render(GRID, framed_board(GRID, 8.0))
    assert len(find_blobs(r.image)) >= len(GRID)


@pytest.mark.slow
def test_clutter_and_a_second_target_do_not_break_identification():
    rng = np.random.default_rng(4)
    x0, y0, x1, y1 = target_extent(GRID)
    clutter = random_clutter(GRID, rng, 25, (x0 - 60, y0 - 30, x1 + 60, y1 + 30))
    small = target_from_dict({"grid": {"rows": 3, "cols": 4, "spacing": 10, "radius": 3,
                                       "layout": "symmetric"}})
    clutter += second_target(small, (x1 + 25, y0 + 10))
    board = Surroundings((x0 - 70, y0 - 40, x1 + 90, y1 + 40), clutter=clutter)
    r = _render(GRID, board, distance=550)
    det = detect_target(r.image, GRID)
    assert len(det.ids) == len(GRID)
    assert np.linalg.norm(_errors(det, r, GRID), axis=1).max() < 0.05  # no wrong id


@pytest.mark.parametrize("kw, tol", [
    ({"jpeg_quality": 50}, 0.05),
    ({"motion_blur": (3.0, 30.0)}, 0.02),
    ({"paper": 60.0, "ink": 40.0, "read_noise": 1.0}, 0.05),  # 20 grey levels of contrast
    ({"read_noise": 5.0}, 0.05),
    ({"gradient": (0.4, -0.3), "vignetting": 0.5}, 0.02),
])
@pytest.mark.slow
def test_photometric_conditions(kw, tol):
    r = _render(GRID, framed_board(GRID, 10), **kw)
    det = detect_target(r.image, GRID)
    assert len(det.ids) == len(GRID)
    e = _errors(det, r, GRID)
    assert np.sqrt(np.mean(np.sum(e**2, axis=1))) < tol


LIGHT_GRID = target_from_dict({"grid": {"rows": 6, "cols": 8, "spacing": 20, "radius": 6,
                                        "layout": "symmetric"}, "dark_on_light": False})


@pytest.mark.parametrize("target, kw, saturated, found, rms, worst", [
    # a glare spot adds light to ink and paper alike: the ink is no multiple of the paper
    # there (measured 0.0071 / 0.016 px; the last release, with ink = kappa x paper only:
    # RMS 0.066 px, worst 0.167)
    pytest.param(GRID, {"paper": 150.0, "glare": (430.0, 280.0, 40.0, 90.0)}, 0, 48, 0.015,
                 0.04, id="additive"),
    # paper + glare beyond 255: a clipped paper's level is the ink's plus the image's typical
    # contrast (measured 0.011 / 0.058; the last release found 47 of the 48 circles, RMS
    # 0.147 px, worst 0.36; with the ink plane alone, RMS 0.117, worst 0.37)
    pytest.param(GRID, {"glare": (430.0, 280.0, 40.0, 160.0)}, 1000, 48, 0.02, 0.1,
                 id="saturated paper"),
    # light circles on a dark board: the glare clips the circles (the lighter side), whose
    # level is then the board's plus the typical contrast (measured 0.0048 / 0.011; without
    # it: RMS 0.047 px, worst 0.137)
    pytest.param(LIGHT_GRID, {"glare": (430.0, 280.0, 40.0, 120.0)}, 1000, 48, 0.015, 0.04,
                 id="saturated light circles"),
    # 30 grey levels of contrast under +190 of glare: the crossings' mid-level follows the
    # sloped ink and paper (measured 0.041 / 0.109; with one mid-level per circle: RMS
    # 0.92 px, 12 centres more than 0.5 px off, the worst 2.5); the circles under the spot
    # are washed out: refused
    pytest.param(GRID, {"paper": 120.0, "ink": 90.0, "glare": (430.0, 280.0, 50.0, 190.0)},
                 0, 40, 0.08, 0.25, id="low contrast"),
])
@pytest.mark.slow
def test_glare_does_not_shift_the_centres(target, kw, saturated, found, rms, worst):
    r = _render(target, **kw)
    if saturated:
        assert (r.image == 255).sum() > saturated
    det = detect_target(r.image, target)
    assert len(target) >= len(det.ids) >= found
    e = np.linalg.norm(_errors(det, r, target), axis=1)
    assert np.sqrt(np.mean(e**2)) < rms and e.max() < worst


@pytest.mark.slow
def test_a_circle_whose_paper_glare_saturates_all_round_is_refused(monkeypatch):
    """Under a glare spot that saturates a circle's paper all round, only the ink side of its
    edge is seen: the blurred-edge model's width goes to its lower bound, which no blurred
    edge reaches (pixel integration alone blurs by 0.29 px), and the circle is refused. Kept,
    it was 0.14 px off: the worst of the 9286 circles of bench/recall.py (its glare scene
    10, rendered here)."""
    from circlecal.detection import ellipses

    grid = target_from_dict({"grid": {"rows": 6, "cols": 7, "spacing": 25, "radius": 8,
                                      "layout": "symmetric"}})
    cam = CameraModel(800, 600, 900, 900, 399.5, 299.5, 0, np.zeros(4))
    R = np.array([[-0.37647063, -0.9160084, -0.13855852],
                  [-0.86640579, 0.40107797, -0.29745162],
                  [0.32804095, 0.00806611, -0.94462906]])
    t = np.array([85.48582282, 39.91306103, 465.22250691])
    r = render(grid, cam, R, t, RenderSettings(
        psf_sigma=0.6625, read_noise=1.0, supersample=8, seed=10,
        glare=(399.2924, 197.4348, 55.5178, 190.4989)))
    truth = np.array([c["center_px"] for c in r.truth])

    def nearest():  # each centre's distance to its true circle, and which (ids aside)
        d = np.linalg.norm(detect_target(r.image, grid).centers.centers[:, None] - truth[None],
                           axis=2)
        return d.min(axis=1), d.argmin(axis=1).tolist()

    e, which = nearest()
    monkeypatch.setattr(ellipses, "WIDTH_MIN_PX", 0.0)  # the floor's rule off
    e_all, which_all = nearest()
    extra = set(which_all) - set(which)
    assert len(extra) == 1 and set(which) <= set(which_all)
    assert e_all[which_all.index(extra.pop())] > 0.1
    assert e.max() < 0.05


def test_arc_coverage_counts_the_sectors_that_hold_edge_points():
    # an ellipse fitted to less than half of its edge (a glare, a shadow) is refused: the
    # coverage is what that refusal counts, on half a circle and on a whole rotated ellipse
    from circlecal.detection.ellipses import arc_coverage

    t = np.linspace(-0.5 * np.pi, 0.5 * np.pi, 40)
    half = np.c_[5 * np.cos(t), 5 * np.sin(t)]
    t = np.linspace(0, 2 * np.pi, 80, endpoint=False)
    whole = np.c_[9 * np.cos(t), 4 * np.sin(t)] @ [[0.6, 0.8], [-0.8, 0.6]] + [30, 40]
    got = arc_coverage([half, whole], np.array([[0, 0, 5, 5, 0.0],
                                                [30, 40, 9, 4, np.arctan2(0.8, 0.6)]]))
    assert got.tolist() == [0.5625, 1.0]


def test_a_clipped_paper_is_known_to_the_edge_points():
    # the edge points say where their paper level came from: the blobs under the glare spot
    # only, and a board with no glare has none
    from circlecal.detection.edges import edge_points_many

    r = _render(GRID, glare=(430.0, 280.0, 40.0, 160.0))
    blobs = find_blobs(r.image)
    edges = edge_points_many(r.image, [(b.center, b.axes, b.angle) for b in blobs])
    clipped = [e.clipped for e in edges if e is not None]
    assert 0 < sum(clipped) < len(clipped) / 2
    near = [np.hypot(*(b.center - (430, 280))) < 120 for b, e in zip(blobs, edges)
            if e is not None and e.clipped]
    assert all(near)
    plain = _render(GRID)
    blobs = find_blobs(plain.image)
    assert not any(e.clipped for e in edge_points_many(
        plain.image, [(b.center, b.axes, b.angle) for b in blobs]) if e is not None)


def test_ellipses_down_to_a_3px_minor_axis():
    tiny = target_from_dict({"grid": {"rows": 6, "cols": 7, "spacing": 8, "radius": 1.5,
                                      "layout": "symmetric"}})
    r = _render(tiny, tilt=40)
    minor = min(c["ellipse_ideal"]["axes_px"][1] for c in r.truth)
    assert minor < 3.0
    det = detect_target(r.image, tiny)
    assert len(det.ids) == len(tiny)
    assert np.sqrt(np.mean(np.sum(_errors(det, r, tiny) ** 2, axis=1))) < 0.02


@pytest.mark.parametrize("seed", [2, 5])
def test_far_oblique_cumcm_circles_joined_by_blur_are_split(seed):
    """1500 mm, 70 degrees: A and B image 4 px wide and blur into one blob; a stricter
    threshold inside the blob separates them."""
    target, cam = load_target("cumcm2008"), cumcm_camera()
    R, t = random_view(target, cam, 1500, 70, np.random.default_rng(seed))
    r = render(target, cam, R, t, RenderSettings(psf_sigma=0.7, read_noise=1.0, seed=seed))
    det = detect_target(r.image, target)
    assert det.ids == list("ABCDE")
    assert np.linalg.norm(_errors(det, r, target), axis=1).max() < 0.05


# ---------------------------------------------------------------------- explicit targets
def _explicit(circles, name):
    return target_from_dict({"name": name, "circles": [
        {"id": f"c{k}", "x": x, "y": y, "r": r} for k, (x, y, r) in enumerate(circles)]})


@pytest.mark.parametrize("circles", [
    [(0, 0, 8), (60, 0, 8), (100, 30, 8), (20, 70, 8), (80, 90, 8), (-10, 110, 8)],
    [(0, 0, 8), (90, 10, 8), (70, 80, 8), (-5, 60, 8)],  # 4 equal circles, no symmetry
    [(0, 0, 12), (80, 0, 8), (80, 80, 8), (0, 80, 8)],  # a square oriented by one radius
])
@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_explicit_targets_are_identified_by_geometry(circles, seed):
    target = _explicit(circles, "explicit")
    cam = CameraModel(1024, 768, 1100, 1100, 512, 384, 0, np.zeros(4))
    rng = np.random.default_rng(seed)
    R, t = random_view(target, cam, 500, 45, rng)
    x0, y0, x1, y1 = target_extent(target)
    clutter = random_clutter(target, rng, 8, (x0 - 40, y0 - 40, x1 + 40, y1 + 40)) \
        if seed else ()
    r = render(target, cam, R, t, RenderSettings(psf_sigma=0.8, read_noise=1.0,
                                                 supersample=4),
               surroundings=framed_board(target, 40, clutter=clutter))
    det = detect_target(r.image, target)
    assert sorted(det.ids) == sorted(target.ids)
    assert np.linalg.norm(_errors(det, r, target), axis=1).max() < 0.05


@pytest.mark.parametrize("circles", [
    [(0, 0, 8), (80, 0, 8), (80, 80, 8), (0, 80, 8)],
    [(60 * np.cos(a), 60 * np.sin(a), 7) for a in np.linspace(0, 2 * np.pi, 8,
                                                             endpoint=False)],
])
def test_symmetric_explicit_layouts_are_refused(circles):
    target = _explicit(circles, "symmetric")
    cam = CameraModel(1024, 768, 1100, 1100, 512, 384, 0, np.zeros(4))
    R, t = random_view(target, cam, 500, 40, np.random.default_rng(3))
    r = render(target, cam, R, t, RenderSettings(psf_sigma=0.8, read_noise=1.0,
                                                 supersample=4))
    with pytest.raises(InputError, match="symmetric"):
        detect_target(r.image, target)


def test_explicit_targets_below_four_circles_are_refused():
    target = _explicit([(0, 0, 8), (50, 0, 8), (0, 50, 8)], "three")
    r = _render(target, distance=300)
    with pytest.raises(InputError, match="at least 4"):
        detect_target(r.image, target)


# ---------------------------------------------------------------------- disks of other sizes
# (issue 29) Disks of other sizes printed inside or beside an explicit target are clutter: an
# identification is refused only for circles of the target's size (on the plane, within a few
# percent) where the target has none.
CUMCM = load_target("cumcm2008")
#: the square A-C-D-E less one circle radius and a clearance: disk centres inside the outline
CUMCM_INSIDE = (-38.0, -38.0, 38.0, 38.0)
#: the bounding box of the circles: disk centres beside the target lie beyond it
CUMCM_BOX = target_extent(CUMCM)


def _cumcm_among_disks(seed, inside_radii, beside_radii):
    """cumcm2008 (radius 12 mm) on a board with dark disks of the given radii (mm) inside
    its outline and beside it, 4 mm clear of every edge, seen 450-650 mm away at a tilt of
    0-50 degrees by the origin problem's camera (1024 x 768).

    Returns the rendering and the disks inside the outline."""
    rng = np.random.default_rng([29, seed])
    inside = scattered_disks(CUMCM, rng, inside_radii, CUMCM_INSIDE, 4.0)
    beside = scattered_disks(CUMCM, rng, beside_radii, (-120.0, -100.0, 120.0, 100.0), 4.0,
                             exclude=CUMCM_BOX, among=inside)
    board = Surroundings((-150.0, -125.0, 150.0, 125.0), clutter=inside + beside)
    R, t = look_at_pose(float(rng.uniform(450, 650)), float(rng.uniform(0, 50)),
                        float(rng.uniform(0, 360)), float(rng.uniform(0, 360)))
    settings = RenderSettings(psf_sigma=0.8, read_noise=1.0, supersample=4, seed=seed)
    return render(CUMCM, cumcm_camera(), R, t, settings, surroundings=board), inside


@pytest.mark.parametrize("seed", [0, 1] + [pytest.param(k, marks=pytest.mark.slow)
                                     for k in range(2, 6)])
def test_disks_of_other_sizes_inside_cumcm2008_are_clutter(seed):
    """One disk of 1.5-1.9x the target's radius and two of 0.4-0.6x inside its outline, two
    and three more beside it: identified, every id right (the loose size band of the last
    release took a disk of 1.5x, 18 mm, inside the outline for a sixth circle: refused)."""
    rng = np.random.default_rng(seed)
    r_t = 12.0
    big = [1.5 * r_t] if seed == 0 else list(rng.uniform(1.5, 1.9, 1) * r_t)  # the edge case
    small = list(rng.uniform(0.4, 0.6, 2) * r_t)
    beside = list(rng.uniform(1.5, 1.9, 2) * r_t) + list(rng.uniform(0.4, 0.6, 3) * r_t)
    r, inside = _cumcm_among_disks(seed, big + small, beside)
    assert len(inside) == 3  # the scene is what it claims: three disks inside the outline
    det = detect_target(r.image, CUMCM)
    assert det.ids == list("ABCDE")
    assert np.linalg.norm(_errors(det, r, CUMCM), axis=1).max() < 1.0


@pytest.mark.parametrize("seed", [0] + [pytest.param(k, marks=pytest.mark.slow)
                                  for k in (1, 2)])
def test_a_circle_of_the_targets_size_inside_cumcm2008_is_still_refused(seed):
    """The same scenes with a 12 mm disk inside the outline (beside disks of other sizes): five
    of six like circles are part of another pattern."""
    r, inside = _cumcm_among_disks(seed, [12.0, 20.0, 6.0], [20.0, 6.0])
    assert len(inside) == 3
    with pytest.raises(InputError, match=r"^1 more circle\(s\) of the size of cumcm2008 lie "
                                         "inside its outline"):
        detect_target(r.image, CUMCM)


def test_a_second_cumcm2008_overlapping_the_first_is_refused():
    """A copy shifted by (30, -30) mm: two of its circles lie inside the first's outline, and
    one of the first's inside the copy's, whichever the identification finds."""
    board = Surroundings((-110.0, -130.0, 130.0, 110.0), clutter=second_target(CUMCM, (30, -30)))
    R, t = look_at_pose(650, 25, 30, 10, look_at=(15.0, -15.0))
    r = render(CUMCM, cumcm_camera(), R, t, RenderSettings(psf_sigma=0.8, read_noise=1.0,
                                                            supersample=4), surroundings=board)
    with pytest.raises(InputError, match="lie inside its outline"):
        detect_target(r.image, CUMCM)


@pytest.mark.slow
def test_no_photo_of_a_grid_is_taken_for_cumcm2008():
    """Every photo of both real grid sets (16): five dots of a lattice that fit cumcm2008's
    layout are refused by their own sizes on the plane their centres imply (0.34x-4.2x the
    target's radius, or no circles on it at all), not by a dot that happens to lie inside
    the outline at the size of the five."""
    from circlecal.datasets import image_set
    from circlecal.io import read_image

    for name in ("boofcv-circle-asym", "boofcv-circle-hexagonal"):
        for p in image_set(name):
            with pytest.raises(InputError, match=r"times its radius|not circles on the plane"):
                detect_target(read_image(p), CUMCM)


def test_the_size_on_the_plane_is_the_pulled_back_conic():
    """Through the check itself, on exact image conics under a strong perspective: a circle's
    image pulled back by the plane's homography is that circle, and only a disk within a few
    percent of the target's radius inside its outline refuses the identification."""
    from circlecal.detection.identify import _plane_circles

    H = np.array([[2.6, 0.4, 510.0], [-0.2, 2.2, 380.0], [2e-3, -1.5e-3, 1.0]])
    found = {cid: CUMCM.index_of(cid) for cid in CUMCM.ids}

    def with_disk(radius_mm, at=(5.0, -8.0)):
        """The exact image ellipses (centres, semi-axes, angles) of the target's circles and
        one disk inside its outline."""
        e = [conic_to_ellipse(transform_conic(circle_conic(c, r), H))
             for c, r in [*zip(CUMCM.centers, CUMCM.radii), (at, radius_mm)]]
        return tuple(np.array([x[k] for x in e]) for k in range(3))

    centers, axes, angles = with_disk(21.0)
    plane, radius = _plane_circles(H, centers, axes, angles)
    assert np.allclose(plane, np.vstack([CUMCM.centers, [5.0, -8.0]]), atol=1e-9)
    assert np.allclose(radius, [12.0] * 5 + [21.0], rtol=1e-9)
    for r_mm in (4.8, 7.2, 18.0, 22.8, 13.5):  # 0.4x, 0.6x, 1.5x, 1.9x and even 1.125x
        centers, axes, angles = with_disk(r_mm)
        check_distinguishable(found, centers, axes, CUMCM, angles)
    for r_mm in (12.0, 12.4):  # the target's size, and 3 % above it
        centers, axes, angles = with_disk(r_mm)
        with pytest.raises(InputError, match="lie inside its outline"):
            check_distinguishable(found, centers, axes, CUMCM, angles)


# ---------------------------------------------------------------------- renderer cases
@pytest.mark.slow
def test_surroundings_leave_the_truth_and_the_circles_unchanged():
    plain = _render(GRID)
    framed = _render(GRID, framed_board(GRID, 15, frame_mm=3, rim_mm=2))
    assert [c["center_px"] for c in plain.truth] == [c["center_px"] for c in framed.truth]
    # around each circle (away from the frame) the images are the same
    for c in plain.truth:
        x, y = np.round(c["center_px"]).astype(int)
        a = plain.image[y - 8:y + 9, x - 8:x + 9].astype(int)
        b = framed.image[y - 8:y + 9, x - 8:x + 9].astype(int)
        assert np.abs(a - b).max() <= 1
    # and the board's surroundings are really there: dark beyond, bright at the rim
    assert framed.image[5, 5] < 40 and plain.image[5, 5] > 200


def test_clutter_under_a_circle_is_refused():
    shape = Shape("rect", tuple(GRID.centers[0]), (4.0, 4.0), 0.0, 30.0)
    with pytest.raises(InputError, match="overlap"):
        _render(GRID, Surroundings(clutter=(shape,)))


def test_motion_kernel_is_normalised_and_symmetric():
    for length, ang in ((3.0, 30.0), (5.5, 90.0), (0.7, 0.0)):
        k = motion_kernel(length, ang)
        assert np.isclose(k.sum(), 1.0)
        assert np.allclose(k, k[::-1, ::-1])
        yy, xx = np.mgrid[:k.shape[0], :k.shape[1]] - k.shape[0] // 2
        # second moment along the motion: a uniform segment of length L has L^2 / 12, and the
        # bilinear splat adds at most the variance of its tent (1/6 px^2 per axis)
        u = xx * np.cos(np.radians(ang)) + yy * np.sin(np.radians(ang))
        m2 = np.sum(k * u * u)
        assert length**2 / 12 - 1e-9 <= m2 <= length**2 / 12 + 1 / 3
        v = -xx * np.sin(np.radians(ang)) + yy * np.cos(np.radians(ang))
        assert np.sum(k * v * v) <= 1 / 3  # nothing across the motion but the splat


# ---------------------------------------------------------------------- jobs and progress
@pytest.mark.slow
def test_jobs_give_the_same_detections_as_one_process(tmp_path):
    import cv2

    paths = []
    for k, tilt in enumerate((10, 30, 45)):
        r = _render(GRID, tilt=tilt, seed=k)
        p = tmp_path / f"view{k}.png"
        cv2.imwrite(str(p), r.image)
        paths.append(p)
    one = detect_images(paths, GRID, jobs=1)
    two = detect_images(paths, GRID, jobs=2)
    assert [d.name for d in one] == [d.name for d in two] == [p.name for p in paths]
    for a, b in zip(one, two):
        assert a.view.ids == b.view.ids
        for pa, pb in zip(a.view.edge_points, b.view.edge_points):
            assert np.array_equal(pa, pb)


def test_progress_draws_nothing_off_a_terminal():
    stream = io.StringIO()
    p = Progress(stream=stream)
    p("detecting", 0.5)
    p.close()
    assert stream.getvalue() == ""

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    tty = Terminal()
    p = Progress(stream=tty)
    p("detecting", 0.5)
    p.close()
    assert "detecting" in tty.getvalue()
    quiet = Terminal()
    p = Progress(quiet=True, stream=quiet)
    p("detecting", 0.5)
    assert quiet.getvalue() == ""


@pytest.mark.parametrize("offset", [(160.0, 0.0), (0.0, 160.0), (160.0, 160.0)])
def test_a_second_copy_of_cumcm2008_beside_it_is_refused(offset):
    """Two copies side by side: an identification could take A, B, C of one and D, E of the
    other (an affine image of the layout when the copies are shifted along A-C), and the
    leftover circles are then a copy too: refused, never reported with ids of either."""
    ox, oy = offset
    board = Surroundings((-80.0, -80.0, 80.0 + ox, 80.0 + oy),
                         clutter=second_target(CUMCM, offset))
    R, t = look_at_pose(1000, 15, 30, 0, look_at=(ox / 2, oy / 2))
    r = render(CUMCM, cumcm_camera(), R, t, RenderSettings(psf_sigma=0.8, read_noise=1.0,
                                                            supersample=4), surroundings=board)
    with pytest.raises(ViewRefused):
        detect_target(r.image, CUMCM)


def test_cumcm2008_calibrates_at_the_defaults_from_six_views():
    """Its circles sit on the square's corners and edge, where the warp's 1 - v^2 vanishes:
    with six views or more (where ``--board auto`` would judge a warp) the board is judged
    flat alone, and the calibration is not refused as degenerate."""
    from circlecal import calibrate
    from circlecal.simulate.scenes import calibration_views

    cam = cumcm_camera()
    poses = calibration_views(CUMCM, cam, 6, (500, 700), (15, 40), np.random.default_rng(8))
    images = [render(CUMCM, cam, R, t, RenderSettings(psf_sigma=0.8, read_noise=1.0,
                                                      supersample=4, seed=k)).image
              for k, (R, t) in enumerate(poses)]
    cal = calibrate(images, CUMCM, model="radial2", jobs=1)
    assert cal.options.board == "flat"
    assert abs(cal.camera.fx - cam.fx) < 0.02 * cam.fx
