"""Grid identification: layouts, orientation, partial views, light-on-dark prints."""

import json

import numpy as np
import pytest

from circlecal.camera import CameraModel
from circlecal.cli import main
from circlecal.detection.grid import Lattice, place_lattice, target_lattice
from circlecal.detection.pipeline import detect_target
from circlecal.errors import InputError
from circlecal.io import encode_image
from circlecal.simulate.poses import look_at_pose
from circlecal.simulate.render import RenderSettings, render
from circlecal.simulate.scenes import random_view
from circlecal.simulate.surroundings import Surroundings, second_target, target_extent
from circlecal.targets import target_from_dict

CAM = CameraModel(1280, 960, 1200, 1200, 640.5, 480.5, 0, np.zeros(4))
GRIDS = {
    "symmetric": {"rows": 6, "cols": 7, "spacing": 25, "radius": 8, "layout": "symmetric"},
    "asymmetric": {"rows": 11, "cols": 4, "spacing": 20, "radius": 6, "layout": "asymmetric"},
    "hexagonal": {"rows": 7, "cols": 6, "spacing": 25, "radius": 7, "layout": "hexagonal"},
}


def _grid(layout, **kw):
    return target_from_dict({"grid": {**GRIDS[layout], **kw}})


def _truth(r):
    return {c["id"]: (np.array(c["center_px"]), c["visibility"]) for c in r.truth}


def _painted_over(img, truth, ids):
    """A copy of the image with the circles ``ids`` painted over in the paper's level (each
    a 45 px square about its true centre: these views image the circles under 40 px across)."""
    img = img.copy()
    for cid in ids:
        x, y = np.round(truth[cid][0]).astype(int)
        img[y - 22:y + 23, x - 22:x + 23] = 220
    return img


@pytest.mark.parametrize("layout", list(GRIDS))
def test_target_lattice_reproduces_the_layout(layout):
    T = _grid(layout)
    lat = target_lattice(T)
    assert np.allclose(lat.origin + lat.coords @ lat.basis, T.centers)
    # the basis is a nearest-neighbour basis: both vectors have the grid's neighbour distance
    d = np.sort(np.linalg.norm(T.centers[1:] - T.centers[0], axis=1))[0]
    assert np.allclose(np.linalg.norm(lat.basis, axis=1), d)
    # every rotation maps the lattice onto itself (integer coordinates, same basis lengths)
    for g in lat.rotations:
        v = (g @ np.array([1, 0])) @ lat.basis
        assert np.isclose(np.linalg.norm(v), d)


@pytest.mark.slow
@pytest.mark.parametrize("layout", list(GRIDS))
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_whole_grid_in_order_under_rotation_and_tilt(layout, seed):
    T = _grid(layout)
    rng = np.random.default_rng(100 + seed)
    R, t = random_view(T, CAM, rng.uniform(350, 800), rng.uniform(0, 60), rng,
                       max_roll_deg=80)
    r = render(T, CAM, R, t, RenderSettings(psf_sigma=0.7, read_noise=1.0, seed=seed))
    truth = _truth(r)
    det = detect_target(r.image, T, "exact")
    assert det.ids == list(T.ids)  # every circle, in target order
    err = np.linalg.norm(det.centers.centers - np.array([truth[i][0] for i in det.ids]), axis=1)
    assert err.max() < 0.05


@pytest.mark.slow
def test_symmetric_grid_turned_by_half_a_turn_is_reported_upright():
    # a full 7x6 grid turned by 180 degrees looks identical: the convention is the upright view
    T = _grid("symmetric")
    R, t = look_at_pose(600, 20, 30, 178, look_at=tuple(T.centers.mean(axis=0)))
    r = render(T, CAM, R, t, RenderSettings(psf_sigma=0.7, read_noise=1.0))
    truth = _truth(r)
    det = detect_target(r.image, T, "conic-center")
    got = {i: c for i, c in zip(det.ids, det.centers.centers)}
    flipped = T.ids[::-1]  # the 180-degree symmetry reverses the order
    assert np.linalg.norm(got[T.ids[0]] - truth[flipped[0]][0]) < 1.0


@pytest.mark.slow
def test_partial_grid_cut_by_the_image_border_is_identified():
    T = _grid("symmetric")
    # look at a point near the grid's right edge: its left column is cut by the image border
    R, t = look_at_pose(250, 0, 90, 0, look_at=(135, 62))
    r = render(T, CAM, R, t, RenderSettings(psf_sigma=0.7, read_noise=1.0))
    truth = _truth(r)
    full = [i for i in T.ids if truth[i][1] == "full"]
    assert 8 <= len(full) < len(T)
    det = detect_target(r.image, T, "exact")
    assert set(det.ids) <= set(full)
    assert len(det.ids) >= len(full) - 2
    err = [np.linalg.norm(c - truth[i][0]) for i, c in zip(det.ids, det.centers.centers)]
    assert max(err) < 0.05


@pytest.mark.slow
def test_partial_grid_hidden_inside_the_image_is_refused_as_ambiguous():
    # only a 3x3 block of a 7x6 grid is printed in view; where it sits on the grid is unknown
    T = _grid("symmetric")
    R, t = look_at_pose(500, 10, 0, 0, look_at=tuple(T.centers.mean(axis=0)))
    r = render(T, CAM, R, t, RenderSettings(psf_sigma=0.7, read_noise=1.0))
    truth = _truth(r)
    keep = {f"r{i}c{j}" for i in (2, 3, 4) for j in (2, 3, 4)}
    img = _painted_over(r.image, truth, set(truth) - keep)
    with pytest.raises(InputError, match="ambiguous"):
        detect_target(img, T, "exact")


#: Steep views (tilt 70-75 degrees, 200-235 mm away) where the spacing and the ellipses'
#: shapes change fast from the far side to the near one: the last release grew these lattices
#: with a slip of one spacing and reported 21 and 7 circles under wrong ids.
STEEP_VIEWS = [("asymmetric", 202.8, 70.3, 304.1, 351.1, 1.07),
               ("symmetric", 234.5, 75.3, 253.8, 7.8, 0.71)]
STEEP_CAM = CameraModel(800, 600, 900, 900, 399.5, 299.5, 0, np.zeros(4))


@pytest.mark.slow
@pytest.mark.parametrize("view", STEEP_VIEWS, ids=["asymmetric", "symmetric"])
def test_steep_views_are_identified_without_a_slip(view):
    layout, distance, tilt, axis, roll, psf = view
    T = _grid(layout)
    R, t = look_at_pose(distance, tilt, axis, roll, look_at=tuple(T.centers.mean(axis=0)))
    r = render(T, STEEP_CAM, R, t, RenderSettings(psf_sigma=psf, read_noise=1.0,
                                                  supersample=8, seed=3))
    det = detect_target(r.image, T, "exact")
    truth = _truth(r)
    # a whole symmetric grid is identified up to its half turn (r, c) -> (5 - r, 6 - c)
    maps = [lambda i: i]
    if layout == "symmetric":
        def turned(i):
            r, c = map(int, i[1:].split("c"))
            return f"r{5 - r}c{6 - c}"
        maps.append(turned)
    err = min((np.array([np.linalg.norm(c - truth[m(i)][0])
                         for i, c in zip(det.ids, det.centers.centers)]) for m in maps),
              key=lambda e: np.sum(e > 1.0))
    assert err.max() < 0.1, err.max()  # every reported circle is at its own id's truth
    seen = [i for i, (c, vis) in truth.items() if vis == "full" and
            4 < c[0] < STEEP_CAM.width - 5 and 4 < c[1] < STEEP_CAM.height - 5]
    assert len(det.ids) >= len(seen) - 1, (len(det.ids), len(seen))


def test_place_lattice_refuses_a_placement_that_the_image_contradicts():
    T = _grid("symmetric")  # 7 columns, 6 rows, 25 mm apart
    lat = target_lattice(T)
    grown = {(a, b): 6 * a + b for a in range(3) for b in range(6)}  # 3 columns found

    def block(x0):  # the 3 columns' ellipses, 40 px apart, the first at x0
        return np.array([[x0 + 40.0 * a, 800.0 + 40 * b] for a in range(3) for b in range(6)])

    # at the left border (x0 = 20 px) they are the target's last 3 columns, the others cut off
    ids = place_lattice(T, lat, grown, block(20.0), 2000, 2000)
    assert sorted(ids) == sorted(f"r{r}c{c}" for r in range(6) for c in (4, 5, 6))
    # 80 px further right, every placement puts at least 2 more columns well inside the image,
    # where there is nothing: the least contradicted one would be a guess
    with pytest.raises(InputError, match="predicts at least 12 more circles"):
        place_lattice(T, lat, grown, block(100.0), 2000, 2000)


@pytest.mark.slow
def test_two_copies_of_the_grid_in_view_are_refused():
    # a second, identical board beside the first: either is "the" target, and a stereo pair
    # could take one in each camera
    T = _grid("symmetric")
    x0, y0, x1, y1 = target_extent(T)
    twin = second_target(T, (x1 - x0 + 50.0, 0.0))
    sur = Surroundings((x0 - 50, y0 - 50, 2 * x1 - x0 + 100, y1 + 50), clutter=twin)
    R, t = look_at_pose(900, 15, 30, 0, look_at=(x1 + 25.0, (y0 + y1) / 2))
    r = render(T, CAM, R, t, RenderSettings(psf_sigma=0.7, read_noise=1.0, supersample=8),
               surroundings=sur)
    with pytest.raises(InputError, match="two copies"):
        detect_target(r.image, T)
    # the same board alone in the same view is identified
    alone = render(T, CAM, R, t, RenderSettings(psf_sigma=0.7, read_noise=1.0, supersample=8))
    assert len(detect_target(alone.image, T).ids) == 42


@pytest.mark.slow
def test_a_block_of_hidden_circles_inside_the_grid_leaves_the_rest_identified():
    # glare or an occluder hides 12 of 42 circles in the middle: the true placement is
    # contradicted at those 12 places, every other one at far more, so it is no guess
    T = _grid("symmetric")
    R, t = look_at_pose(500, 20, 30, 0, look_at=tuple(T.centers.mean(axis=0)))
    r = render(T, CAM, R, t, RenderSettings(psf_sigma=0.7, read_noise=1.0))
    truth = _truth(r)
    hidden = {f"r{i}c{j}" for i in (1, 2, 3, 4) for j in (2, 3, 4)}
    det = detect_target(_painted_over(r.image, truth, hidden), T, "exact")
    assert sorted(det.ids) == sorted(set(truth) - hidden)
    assert max(np.linalg.norm(c - truth[i][0]) for i, c in zip(det.ids, det.centers.centers)) \
        < 0.05


def test_place_lattice_refuses_a_grid_that_does_not_fit():
    T = _grid("symmetric")
    lat = target_lattice(T)
    grown = {(a, b): k for k, (a, b) in enumerate((a, b) for a in range(9) for b in range(2))}
    centers = np.array([[100.0 + 30 * a, 100.0 + 30 * b] for a in range(9) for b in range(2)])
    with pytest.raises(InputError, match="does not fit"):
        place_lattice(T, lat, grown, centers, 1280, 960)
    assert isinstance(lat, Lattice)


@pytest.mark.slow
@pytest.mark.parametrize("layout", ["symmetric", "hexagonal"])
def test_light_on_dark_grid(layout):
    T = target_from_dict({"grid": GRIDS[layout], "dark_on_light": False})
    rng = np.random.default_rng(7)
    R, t = random_view(T, CAM, 500, 35, rng)
    r = render(T, CAM, R, t, RenderSettings(psf_sigma=0.7, read_noise=1.0))  # light on dark
    truth = _truth(r)
    det = detect_target(r.image, T, "exact")
    assert det.ids == list(T.ids)
    err = np.linalg.norm(det.centers.centers - np.array([truth[i][0] for i in det.ids]), axis=1)
    assert err.max() < 0.05
    # the same image searched for dark circles finds no grid
    dark = target_from_dict({"grid": GRIDS[layout]})
    try:
        found = detect_target(r.image, dark, "exact").ids
    except InputError:
        found = []
    assert len(found) < len(T) // 2


@pytest.mark.slow
def test_cli_lists_found_and_missing_circles_of_a_partial_grid(tmp_path, capsys):
    T = _grid("symmetric")
    R, t = look_at_pose(250, 0, 90, 0, look_at=(135, 62))
    r = render(T, CAM, R, t, RenderSettings(psf_sigma=0.7, read_noise=1.0))
    img = tmp_path / "partial.png"
    img.write_bytes(encode_image(r.image, ".png"))
    spec = tmp_path / "grid.json"
    spec.write_text(json.dumps({"grid": GRIDS["symmetric"]}))
    assert main(["detect", str(img), "--target", str(spec)]) == 0
    out = capsys.readouterr().out
    assert "not found:" in out
    assert main(["detect", str(img), "--target", str(spec), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert 8 <= len(doc["circles"]) < len(T)
    assert all(c["id"] in T.ids for c in doc["circles"])
