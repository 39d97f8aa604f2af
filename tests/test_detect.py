"""Detection, identification and centre estimators against the renderer's ground truth."""

import json
import os
import sys

import cv2
import numpy as np
import pytest

from circlecal.camera import CameraModel
from circlecal.centers import METHODS, estimate_centers
from circlecal.cli import main
from circlecal.cumcm import cumcm_camera, published_tangent_px
from circlecal.demo import SEED000_MODEL1_1BASED
from circlecal.detection import detect_ellipses
from circlecal.detection.pipeline import detect_target
from circlecal.errors import InputError
from circlecal.io import read_image
from circlecal.simulate.poses import look_at_pose
from circlecal.simulate.render import RenderSettings, render
from circlecal.targets import load_target, target_from_dict

CUMCM = load_target("cumcm2008")


def _scene(distance, tilt, roll, blur=0.7, noise=1.0, camera=None, **kw):
    cam = camera or cumcm_camera()
    R, t = look_at_pose(distance, tilt, 20 + roll, roll)
    r = render(CUMCM, cam, R, t, RenderSettings(psf_sigma=blur, read_noise=noise, seed=3, **kw))
    return r, {c["id"]: np.array(c["center_px"]) for c in r.truth}


@pytest.mark.parametrize("distance, tilt, roll", [
    (487, 30, 10), (300, 55, 200), (1500, 70, 300), (600, 65, 135), (350, 70, 270),
])
@pytest.mark.slow
def test_identification_under_rotation_and_tilt(distance, tilt, roll):
    r, truth = _scene(distance, tilt, roll)
    det = detect_target(r.image, CUMCM, "conic-center")
    assert det.ids == list("ABCDE")
    for cid, e in zip(det.ids, det.ellipses):
        assert np.linalg.norm(e.center - truth[cid]) < 3.0


def test_identification_ignores_extra_dark_blobs():
    r, truth = _scene(487, 30, 10)
    img = r.image.copy()
    yy, xx = np.mgrid[0:768, 0:1024]
    for cx, cy, rad in ((900, 650, 30), (120, 100, 25), (800, 120, 18)):
        img[(xx - cx) ** 2 + (yy - cy) ** 2 < rad**2] = 30
    det = detect_target(img, CUMCM, "exact")
    assert det.ids == list("ABCDE")
    assert np.abs(det.centers.centers - np.array([truth[i] for i in det.ids])).max() < 0.02


def test_exact_methods_against_ground_truth_noise_free():
    r, truth = _scene(300, 55, 200, noise=0.0)
    ells = detect_target(r.image, CUMCM, "conic-center").ellipses
    edges = [e.edge_points for e in ells]
    ids = list("ABCDE")
    true = np.array([truth[i] for i in ids])
    errs = {}
    for m in METHODS:
        c = estimate_centers(ids, edges, CUMCM, m).centers
        errs[m] = np.abs(c - true).max()
    assert errs["pole-polar"] < 3e-3 and errs["exact"] < 3e-3 and errs["tangent"] < 4e-3
    assert errs["homography"] < 0.02
    assert errs["conic-center"] > 1.0  # 300 mm and 55 degrees: the bias is large


def test_ellipse_centers_match_the_truth_ellipse():
    r, _ = _scene(400, 40, 45, blur=1.5, noise=2.0, gradient=(0.5, 0.25), vignetting=0.25)
    found = detect_ellipses(r.image)
    assert len(found) == 5
    for e in found:
        near = min(r.truth, key=lambda q: np.linalg.norm(np.subtract(q["ellipse_center_px"],
                                                                     e.center)))
        assert np.linalg.norm(e.center - near["ellipse_center_px"]) < 0.03


@pytest.mark.slow
def test_distortion_aware_centers_with_a_known_camera():
    cam = CameraModel(1024, 768, 1577.0, 1577.0, 511.5, 383.5, 0.0,
                      np.array([-0.3, 0.1, 0.0005, -0.0005]))
    r, truth = _scene(450, 40, 30, camera=cam)
    with_cam = detect_target(r.image, CUMCM, "exact", cam)
    without = detect_target(r.image, CUMCM, "exact")
    true = np.array([truth[i] for i in with_cam.ids])
    err_cam = np.sqrt(np.mean(np.sum((with_cam.centers.centers - true) ** 2, axis=1)))
    err_no = np.sqrt(np.mean(np.sum((without.centers.centers - true) ** 2, axis=1)))
    assert err_cam < 0.015 and err_no > 3 * err_cam


def test_no_target_in_view_is_an_error():
    blank = np.full((300, 400), 200, np.uint8)
    with pytest.raises(InputError, match="no target in view"):
        detect_target(blank, CUMCM)
    img = blank.copy()
    img[100:150, 100:150] = 20  # a square blob is not an ellipse of the target
    with pytest.raises(InputError, match="no target in view"):
        detect_target(img, CUMCM)


def test_detect_json_schema(tmp_path, capsys):
    r, truth = _scene(487, 30, 10)
    cv2.imwrite(str(tmp_path / "scene.png"), r.image)
    (tmp_path / "cam.json").write_text(json.dumps(cumcm_camera().to_dict()))
    assert main(["detect", str(tmp_path / "scene.png"), "--target", "cumcm2008", "--camera",
                 str(tmp_path / "cam.json"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["schema"] == "circlecal.detection/1" and doc["method"] == "exact"
    assert [c["id"] for c in doc["circles"]] == list("ABCDE")
    for c in doc["circles"]:
        assert np.linalg.norm(np.subtract(c["center_px"], truth[c["id"]])) < 0.02
        assert set(c) >= {"target_mm", "ellipse", "edge_points", "fit_rms_px",
                          "center_problem_mm"}
        assert c["center_problem_mm"][2] == pytest.approx(-1577 / 3.78)


def test_detect_cli_errors(tmp_path):
    import subprocess
    import sys

    (tmp_path / "trunc.png").write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00")
    cv2.imwrite(str(tmp_path / "blank.png"), np.full((100, 100), 200, np.uint8))
    for img, frag in (("trunc.png", "cannot be decoded"), ("blank.png", "no target in view"),
                      ("none.png", "does not exist")):
        r = subprocess.run([sys.executable, "-m", "circlecal", "detect", str(tmp_path / img),
                            "--target", "cumcm2008"], capture_output=True, text=True)
        lines = r.stderr.strip().splitlines()
        assert r.returncode != 0 and len(lines) == 1 and frag in lines[0], r.stderr


def test_origin_problem_image(shared_data):
    """conic-center is seed 000's model 1 (within 0.3 px); the exact methods land on the
    published tangent solution."""
    img = read_image(shared_data / "cumcm2008a" / "cumcm2008a.jpg")
    seed000_model1 = SEED000_MODEL1_1BASED  # MATLAB 1-based
    conic = detect_target(img, CUMCM, "conic-center")
    for cid, c in zip(conic.ids, conic.centers.centers):
        assert np.linalg.norm(c - (np.array(seed000_model1[cid]) - 1.0)) < 0.3
    pub = published_tangent_px()
    for m in ("tangent", "pole-polar"):
        est = detect_target(img, CUMCM, m)
        for cid, c in zip(est.ids, est.centers.centers):
            assert np.linalg.norm(c - pub[cid]) < 0.1, (m, cid)


@pytest.mark.slow
@pytest.mark.parametrize("radius_mm, distance", [(60, 235), (3, 600)])
def test_ellipses_from_6_to_300_px_radius(radius_mm, distance):
    cam = CameraModel(1280, 960, 1200, 1200, 640.5, 480.5)
    T = target_from_dict({"circles": [{"id": "A", "x": 0, "y": 0, "r": radius_mm}]})
    R, t = look_at_pose(distance, 10, 30, 0)
    r = render(T, cam, R, t, RenderSettings(psf_sigma=0.7, read_noise=1.0))
    found = detect_ellipses(r.image)
    assert len(found) == 1
    truth = np.array(r.truth[0]["ellipse_ideal"]["center_px"])
    assert np.linalg.norm(found[0].center - truth) < 0.01


@pytest.mark.parametrize("blur", [0.6, 1.4])
def test_one_edge_pass_where_the_band_held_the_edge(blur, monkeypatch):
    """An ellipse that only grew from the blob stage's (inner) outline, inside a band as wide
    as its edge needs, is final after one edge pass, and its centre is the one a second pass
    gives (the truth decides both); a blurrier edge, which needs a wider band, gets its
    second pass."""
    import circlecal.detection.ellipses as ellipses_module
    from circlecal.detection.ellipses import EllipseConfig

    r, truth = _scene(487, 30, 10, blur=blur)
    passes = []
    real = ellipses_module.edge_points_many
    monkeypatch.setattr(ellipses_module, "edge_points_many",
                        lambda img, ells, bands=None, bins=None, contrast=None:
                        passes.append(len(ells)) or real(img, ells, bands, bins, contrast))
    one = detect_target(r.image, CUMCM)
    single = list(passes)
    passes.clear()
    two = detect_target(r.image, CUMCM, config=EllipseConfig(settled_axes_px=0.0))
    true = np.array([truth[i] for i in one.ids])
    assert one.ids == two.ids == list("ABCDE")
    if blur < 1.0:  # w about 0.75 px: the default 4 px band holds 3 w + 1.5
        assert single == [5] and passes[0] == 5 and len(passes) >= 2
    else:  # w about 1.5 px: the band must widen, a second pass runs
        assert len(single) >= 2
    assert np.abs(one.centers.centers - two.centers.centers).max() < 0.003
    assert np.abs(one.centers.centers - true).max() < 0.02


@pytest.mark.parametrize("tilt, axis", [(17.2, 326.0), (40.0, 80.0)])
def test_circles_whose_bands_overlap_their_neighbours(tilt, axis):
    """A far view of a tight grid: circles of 3.7 px radius about 4 px apart, blur 1 px, so
    each circle's band reaches into its neighbours' blur. Pixels within a neighbour's blur
    are left out of the edge model: every circle is found, at the truth."""
    grid = target_from_dict({"grid": {"rows": 6, "cols": 7, "spacing": 25, "radius": 8,
                                      "layout": "symmetric"}})
    cam = CameraModel(800, 600, 900, 900, 399.5, 299.5, 0, np.zeros(4))
    distance = 900 * 8 * np.cos(np.radians(tilt)) / 3.7
    R, t = look_at_pose(distance, tilt, axis, 171.0,
                        look_at=tuple(grid.centers.mean(axis=0)))
    r = render(grid, cam, R, t, RenderSettings(psf_sigma=1.0, read_noise=1.0, supersample=8,
                                               seed=8))
    gaps = [np.linalg.norm(np.subtract(p["center_px"], q["center_px"]))
            - p["ellipse_ideal"]["axes_px"][0] - q["ellipse_ideal"]["axes_px"][0]
            for p, q in zip(r.truth[:-1], r.truth[1:]) if p["id"][:2] == q["id"][:2]]
    assert min(gaps) < 5.0  # closer than two bands (2 x 4 px) minus the edge's own width
    det = detect_target(r.image, grid)
    assert len(det.ids) == len(grid)
    # a symmetric grid's ids are settled up to its half turn: each centre against the
    # nearest true one, every true one matched once
    truth = np.array([c["center_px"] for c in r.truth])
    dist = np.linalg.norm(det.centers.centers[:, None] - truth[None], axis=2)
    nearest = dist.argmin(axis=1)
    assert len(set(nearest.tolist())) == len(grid)
    err = dist[np.arange(len(nearest)), nearest]
    assert np.sqrt(np.mean(err**2)) < 0.02


def test_edge_points_do_not_depend_on_the_blocks(monkeypatch):
    """Edge points are extracted for blocks of blobs at a time (to keep the temporaries in
    cache); a blob's points depend only on its pixels and its neighbours' ellipses, so the
    same tight grid (bands reaching into the neighbours) gives the same points in blocks of
    about one blob as in a single block."""
    from circlecal.detection import edges

    grid = target_from_dict({"grid": {"rows": 6, "cols": 7, "spacing": 25, "radius": 8,
                                      "layout": "symmetric"}})
    cam = CameraModel(800, 600, 900, 900, 399.5, 299.5, 0, np.zeros(4))
    R, t = look_at_pose(900 * 8 * np.cos(np.radians(40.0)) / 3.7, 40.0, 80.0, 171.0,
                        look_at=tuple(grid.centers.mean(axis=0)))
    img = render(grid, cam, R, t, RenderSettings(psf_sigma=1.0, read_noise=1.0,
                                                 supersample=4, seed=8)).image
    from circlecal.detection.blobs import find_blobs

    seeds = [(b.center, b.axes, b.angle) for b in find_blobs(img)]
    assert len(seeds) == len(grid)
    params = np.array([[*c, *a, t] for c, a, t in seeds])
    bands = np.full(len(seeds), 4.0)
    assert len(edges._pixel_blocks(params, bands)) == 1
    whole = edges.edge_points_many(img, seeds)
    monkeypatch.setattr(edges, "_BLOCK_PIXELS", 50)
    assert len(edges._pixel_blocks(params, bands)) == len(seeds)
    single = edges.edge_points_many(img, seeds)
    for e1, e2 in zip(whole, single):
        assert (e1 is None) == (e2 is None)
        if e1 is not None:
            assert e1.points.shape == e2.points.shape
            assert np.abs(e1.points - e2.points).max() < 1e-9
            assert abs(e1.width - e2.width) < 1e-12


@pytest.mark.parametrize("dark", [True, False])
def test_eight_bit_ink_mask_is_the_float_comparison(dark):
    """8-bit images are thresholded in integers (img < ceil(t), or img > floor(t)); the mask
    must be the float comparison f < local - margin of the signed image, pixel for pixel."""
    from circlecal.detection.blobs import _ink_mask

    rng = np.random.default_rng(11)
    img = cv2.GaussianBlur((rng.random((200, 260)) * 255).astype(np.uint8), (0, 0), 2.5)
    f = img.astype(np.float32) if dark else -img.astype(np.float32)
    mean = cv2.boxFilter(img.astype(np.float32), -1, (31, 31), borderType=cv2.BORDER_REFLECT)
    local = mean if dark else -mean  # the signed image's local mean
    for margin in (0.37, 1.9, 4.61, 12.3):
        want = f < local - np.float32(margin)
        got = _ink_mask(img, mean, margin, dark) > 0
        assert 0 < want.sum() < want.size
        assert np.array_equal(got, want)
        assert np.array_equal(_ink_mask(img.astype(np.uint16), mean, margin, dark) > 0, want)


def test_crossing_points_of_many_ellipses_are_each_ones_own():
    """Mid-level crossings are found for all poor blobs in one pass; each blob's points are
    the ones it has alone (its own box, levels and order), and they lie on the true ellipse
    of a sharp render. Boxes clipped at the image border (or too small) are handled too."""
    from circlecal.detection.edges import crossing_points_many
    from circlecal.sampson import fit_ellipses_sampson

    grid = target_from_dict({"grid": {"rows": 4, "cols": 5, "spacing": 30, "radius": 9,
                                      "layout": "symmetric"}})
    cam = CameraModel(640, 480, 800, 800, 319.5, 239.5, 0, np.zeros(4))
    R, t = look_at_pose(650, 35.0, 60.0, 20.0, look_at=tuple(grid.centers.mean(axis=0)))
    shot = render(grid, cam, R, t, RenderSettings(psf_sigma=0.25, read_noise=0.5,
                                                  supersample=8, seed=2))
    truth = [rec["ellipse_ideal"] for rec in shot.truth]
    ells = [(np.array(e["center_px"]), np.array(e["axes_px"]), np.radians(e["angle_deg"]))
            for e in truth]
    H, W = shot.image.shape
    ells += [((1.5, 2.0), np.array([6.0, 4.0]), 0.3),
             ((W - 2.0, H - 1.0), np.array([5.0, 5.0]), 0.0),
             ((100.0, 100.0), np.array([0.5, 0.4]), 0.0)]
    many = crossing_points_many(shot.image, ells)
    for e, got in zip(ells, many):
        alone = crossing_points_many(shot.image, [e])[0]
        assert (got is None) == (alone is None)
        if got is not None:
            assert np.array_equal(got.points, alone.points) and got.contrast == alone.contrast
    assert many[-1] is None  # an ellipse too small for 12 crossings
    fits = fit_ellipses_sampson([m.points for m in many[:len(truth)]], outlier_sigma=None)
    err = [np.hypot(*(f.params[:2] - e["center_px"])) for f, e in zip(fits, truth)]
    assert max(err) < 0.05


def test_split_percentiles_are_numpys():
    """The joined-blob split takes every shape's 5th percentile from one sort: the same value
    and type as np.percentile of each shape alone, for float32 and float64 grey levels of any
    count (empty shapes give 0)."""
    from circlecal.detection.blobs import _group_percentiles
    from circlecal.segments import ragged

    rng = np.random.default_rng(5)
    sizes = [*range(1, 40), 97, 256, 1001, 0]
    group = np.repeat(np.arange(len(sizes)), sizes)
    for dtype in (np.float32, np.float64):
        v = (rng.normal(size=len(group)) * 60).astype(dtype)
        place = ragged(np.array(sizes))[1]
        tie = place < np.array(sizes)[group] // 3
        v[tie] = np.round(v[tie])  # a third of each shape tied, as 8-bit levels give
        perm = rng.permutation(len(v))  # in any order
        for q in (5.0, 50.0, 95.0):
            got = _group_percentiles(v[perm], group[perm], len(sizes), q)
            assert got.dtype == dtype and got[-1] == 0
            for k in range(len(sizes) - 1):
                want = np.percentile(v[group == k], q)
                assert got[k] == want and np.asarray(want).dtype == dtype



def test_grey_range_percentiles_are_numpys():
    """The blob stage's grey range (its 1st and 99th percentiles) is counted from a histogram
    for 8- and 16-bit images: the same values as np.percentile, to the last bit, for any
    count, range and percentile (sorted, tied or one level)."""
    from circlecal.detection.blobs import _percentiles

    rng = np.random.default_rng(17)
    qs = (0.0, 1.0, 2.5, 33.3, 50.0, 99.0, 100.0)
    for dtype, top in ((np.uint8, 255), (np.uint16, 4095), (np.uint16, 65535)):
        for n in (1, 2, 3, 10, 101, 4096, 19200):
            for v in (rng.integers(0, top + 1, n), np.sort(rng.integers(0, 40, n)),
                      np.full(n, top)):
                v = v.astype(dtype)
                got = _percentiles(v, qs)
                want = np.percentile(v, qs)
                assert np.array_equal(got, want), (dtype, n, got, want)
    f = rng.normal(size=300).astype(np.float32)  # other types: numpy's own
    assert np.array_equal(_percentiles(f, (1.0, 99.0)), np.percentile(f, [1.0, 99.0]))


def test_pixels_within_reach_of_their_own_blobs_marks():
    """The foreign-pixel dilation (one atlas of blob tiles, a disk per reach) against brute
    force: a pixel is within reach of a marked pixel of its own blob, never of another's,
    even where the blobs' pixels share the same image positions."""
    from circlecal.detection.edges import _within_reach

    rng = np.random.default_rng(3)
    for _ in range(20):
        n = int(rng.integers(1, 6))
        sizes = rng.integers(0, 60, n)
        blob = np.repeat(np.arange(n), sizes)
        xy = np.c_[rng.integers(0, 25, len(blob)), rng.integers(0, 25, len(blob))].astype(float)
        marked = rng.random(len(blob)) < 0.08
        reach = rng.integers(1, 5, n)
        if not len(blob):
            continue
        got = _within_reach(xy, blob, marked, reach)
        d2 = ((xy[:, None, :] - xy[None, :, :]) ** 2).sum(axis=2)
        same = (blob[:, None] == blob[None, :]) & marked[None, :]
        want = ((d2 <= reach[blob][:, None] ** 2) & same).any(axis=1)
        assert np.array_equal(got, want)


def test_joined_blobs_split_in_one_atlas():
    """Circles joined by blur, or touching a bar, are split by thresholding each component
    again nearer its ink; all components share one atlas image, and each gives the blobs it
    gives alone (same contours, same order), at the true centres."""
    from circlecal.detection import blobs

    big = np.full((4 * 120, 4 * 200), 220, np.uint8)
    truth = []
    for k, (x, y) in enumerate([(30.0, 40.0), (43.5, 41.0), (100.0, 30.0), (112.75, 35.25),
                                (160.0, 80.0)]):
        r = 6.0 if k < 4 else 7.0
        X, Y = 4 * x + 1.5, 4 * y + 1.5
        cv2.circle(big, (round(X * 4), round(Y * 4)), round(4 * r * 4), 30, -1,
                   lineType=cv2.LINE_8, shift=2)
        truth.append((x, y))
    cv2.rectangle(big, (4 * 168, 4 * 60), (4 * 175, 4 * 100), 30, -1)  # a bar touching the last
    img = cv2.GaussianBlur(cv2.resize(big, (200, 120), interpolation=cv2.INTER_AREA), (0, 0),
                           1.3)
    seeds = np.array([b.center for b in blobs.find_blobs(img)])
    refined = np.array([e.center for e in detect_ellipses(img)])
    for k, xy in enumerate(truth):
        # a split piece's outline is eroded at the neck (seeds are off by up to a pixel);
        # the refined joined circles are exact, the one touching the bar off by about 0.12 px
        assert np.hypot(*(seeds - xy).T).min() < 1.0
        assert np.hypot(*(refined - xy).T).min() < (0.05 if k < 4 else 0.25)
    # the atlas against each component alone
    f = blobs._SignedImage(img, True)
    local = cv2.boxFilter(img, cv2.CV_32F, (31, 31), borderType=cv2.BORDER_REFLECT)
    mask = cv2.compare(img, cv2.subtract(local, 20.0, dtype=cv2.CV_8U), cv2.CMP_LT)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cfg = blobs.BlobConfig()
    together = blobs._split(f, list(contours), local, 20.0, cfg, 200, 120)
    assert sum(len(t) > 1 for t in together) == 2  # the two joined pairs
    for c, t in zip(contours, together):
        alone = blobs._split(f, [c], local, 20.0, cfg, 200, 120)[0]
        assert [b.contour.tolist() for b in alone] == [b.contour.tolist() for b in t]


@pytest.mark.slow
def test_jpeg_photos_skip_the_edge_model_where_crossings_win(monkeypatch):
    """On a real JPEG photo the mid-level crossings beat the blurred-edge model on nearly every
    blob: after a first sample, the others skip the model, and the circles come out as the
    full path (both ways on every blob) gives them."""
    import circlecal.detection.ellipses as ellipses_module
    from circlecal.datasets import image_set

    img = read_image(image_set("boofcv-circle-hexagonal")[0])
    hexagonal = target_from_dict({"grid": {"rows": 24, "cols": 14, "spacing": 12, "radius": 5,
                                           "layout": "hexagonal"}})
    modelled = []
    real = ellipses_module.edge_points_many
    monkeypatch.setattr(ellipses_module, "edge_points_many",
                        lambda img, ells, bands=None, bins=None, contrast=None:
                        modelled.append(len(ells)) or real(img, ells, bands, bins, contrast))
    fast = detect_target(img, hexagonal)
    assert modelled == [ellipses_module._PROBE_BLOBS]  # the sample only, in every round
    monkeypatch.setattr(ellipses_module, "_CROSSINGS_WIN", 2.0)  # never skip
    full = detect_target(img, hexagonal)
    assert fast.ids == full.ids and len(fast.ids) == len(hexagonal)
    d = np.linalg.norm(fast.centers.centers - full.centers.centers, axis=1)
    # the few where the model would win move (and, through the exact centres' homography,
    # the others by about 2e-6 px)
    assert np.median(d) < 1e-4 and d.max() < 0.1


_FAULTS_SCRIPT = r"""
import resource, sys
import numpy as np
from circlecal.detection.memory import keep_freed_memory
ok = keep_freed_memory()
rng = np.random.default_rng(0)
def work():
    # the edge pass's pattern: temporaries of 0.2-2 MB made and freed, sizes varying
    for n in rng.integers(30_000, 250_000, 40):
        a = np.ones(int(n))
        b = a * 2.0
        c = np.cumsum(b)
        del a, b, c
work()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(10):
    work()
print(int(ok), resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc settings")
def test_detection_keeps_its_temporaries_pages():
    """Detection's temporaries of 0.1-2 MB come back from the heap image after image, not as
    fresh pages from the system (each of which faults on its first write): with the
    allocator's settings (detection.memory) a loop of such arrays faults a hundredth as often
    as with the system's defaults (CIRCLECAL_MALLOC=system), which fault on every fresh page
    (35 against 208 000 here)."""
    import subprocess

    def run(extra):
        env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
        env.update(extra)
        out = subprocess.run([sys.executable, "-c", _FAULTS_SCRIPT], env=env, check=True,
                             capture_output=True, text=True).stdout.split()
        return int(out[0]), int(out[1])

    kept_set, kept = run({})
    default_set, default = run({"CIRCLECAL_MALLOC": "system"})
    assert default_set == 0
    if not kept_set:
        pytest.skip("the C library is not glibc")
    assert default > 10_000 and kept < 0.01 * default, (kept, default)


@pytest.mark.parametrize("light_on_dark", [False, True])
def test_a_dark_rooms_band_is_held_as_soon_as_one_blob_lies_inside(monkeypatch, light_on_dark):
    """A dark room's band around a backlit board is one long elliptic outline whose box holds
    every shape of the board. The blob stage stops measuring those shapes at the first blob
    inside it; the blobs are then the same as when every shape is measured (the old way)."""
    from circlecal.detection import blobs
    from circlecal.simulate.surroundings import framed_board

    grid = target_from_dict({"grid": {"rows": 6, "cols": 7, "spacing": 25, "radius": 8,
                                      "layout": "symmetric"}})
    cam = CameraModel(1024, 768, 1000, 1000, 511.5, 383.5, 0, np.array([-0.2, 0.05, 0, 0]))
    R, t = look_at_pose(520, 30, 60, 5, look_at=tuple(grid.centers.mean(axis=0)))
    img = render(grid, cam, R, t, RenderSettings(psf_sigma=0.9, read_noise=2.0, supersample=4,
                                                 paper=235, ink=25, jpeg_quality=90),
                 framed_board(grid, margin_mm=15, rim_mm=5, surround=10)).image
    if light_on_dark:
        img = 255 - img
    measured = []
    real = blobs._blob_from_contour
    monkeypatch.setattr(blobs, "_blob_from_contour",
                        lambda *a, **k: measured.append(1) or real(*a, **k))
    fast = blobs.find_blobs(img, dark=not light_on_dark)
    calls = len(measured)

    def every_shape(found, big, near, found_in):  # the old way: all near shapes measured
        found.update(found_in(near))
        kept = blobs._unheld([b for i in big + near for b in found[i]])
        origin = [i for i in big + near for _ in found[i]]
        return {o for o, k in zip(origin, kept) if k}

    monkeypatch.setattr(blobs, "_unheld_contours", every_shape)
    measured.clear()
    full = blobs.find_blobs(img, dark=not light_on_dark)
    assert len(fast) == len(grid)
    assert [(b.center.tolist(), b.axes.tolist()) for b in fast] == \
        [(b.center.tolist(), b.axes.tolist()) for b in full]
    assert calls < len(measured)  # (the band was held early: fewer shapes measured)
