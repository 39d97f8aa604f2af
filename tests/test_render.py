"""Self-tests of the ground-truth renderer."""

import numpy as np
import pytest
from scipy.stats import norm

from circlecal.camera import CameraModel, project
from circlecal.conics import ellipse_distances, ellipse_to_conic
from circlecal.errors import InputError
from circlecal.simulate.poses import FRONTAL, look_at_pose, pose_from_dict
from circlecal.simulate.render import RenderSettings, coverage_samples, render, render_coverage
from circlecal.targets import Target, load_target, target_from_dict

CUMCM = load_target("cumcm2008")


def _small_camera(dist=()):
    return CameraModel(200, 150, 180.0, 180.0, 99.5, 74.5, 0.0, np.array(dist, dtype=float))


@pytest.mark.parametrize("tilt, dist", [
    (0, ()), (45, ()), (70, (-0.3, 0.08, 0.001, 0.002)), (85, (-0.3, 0.08, 0.001, 0.002)),
    (60, (0.1, -0.02)),
])
@pytest.mark.slow
def test_adaptive_rendering_is_bit_identical_to_full_supersampling(tilt, dist):
    cam = _small_camera(dist)
    R, t = look_at_pose(300, tilt, 30, 5)
    adaptive = coverage_samples(CUMCM, cam, R, t, 8)
    full = render_coverage(CUMCM, cam, R, t, 8, adaptive=False)
    assert np.array_equal(adaptive.values, full)
    assert ((full > 0) & (full < 1)).sum() > 50  # the scene has edges to get wrong
    assert len(adaptive.edge_xy) < 0.2 * full.size  # and the adaptive path skipped most pixels


@pytest.mark.slow
def test_grid_rendering_is_bit_identical_too():
    grid = target_from_dict({"grid": {"rows": 3, "cols": 4, "spacing": 12, "radius": 4,
                                      "layout": "asymmetric"}})
    cam = _small_camera((-0.25, 0.1, 0.001, -0.0005))
    R, t = look_at_pose(200, 50, 100, 20, look_at=(40, 12))
    assert np.array_equal(render_coverage(grid, cam, R, t, 6),
                          render_coverage(grid, cam, R, t, 6, adaptive=False))


@pytest.mark.parametrize("radius_mm, look_at, blur", [
    (10.0, (1.234, -0.567), 0.0), (6.0, (-2.2, 1.9), 0.8), (3.0, (0.31, 0.77), 0.5),
])
def test_fronto_parallel_disk_centroid_is_the_projected_center(radius_mm, look_at, blur):
    cam = CameraModel(256, 256, 1000.0, 1000.0, 127.5, 127.5, model="pinhole")
    disk = target_from_dict({"circles": [{"id": "a", "x": 0, "y": 0, "r": radius_mm}]})
    R, t = look_at_pose(500, 0, 0, 0, look_at=look_at)
    r = render(disk, cam, R, t, RenderSettings(psf_sigma=blur, bit_depth=None))
    w = (220.0 - r.image) / 190.0
    yy, xx = np.mgrid[0:256, 0:256]
    centroid = np.array([(w * xx).sum(), (w * yy).sum()]) / w.sum()
    truth = np.array(r.truth[0]["center_px"])
    assert np.abs(truth - [127.5, 127.5]).max() > 0.5  # not at a symmetric pixel position
    assert np.abs(centroid - truth).max() < 0.003
    # the area is right as well: pi r^2 in px^2 (2 mm per px... f/Z = 2 px per mm)
    assert w.sum() == pytest.approx(np.pi * (2 * radius_mm) ** 2, rel=1e-3)


@pytest.mark.parametrize("sigma", [0.5, 0.7, 1.0])
def test_edge_profile_matches_the_analytic_psf_profile(sigma):
    """A straight edge through a pixel-integrated Gaussian PSF:
    E(x) = F(xe - x + 1/2) - F(xe - x - 1/2), F(z) = z Phi(z/s) + s phi(z/s)."""
    cam = CameraModel(160, 40, 1000.0, 1000.0, 79.5, 19.5, model="pinhole")
    big, xe = 1e7, 80.3  # a huge circle: its edge is straight to 1e-4 px over the image
    # built directly: a target spec refuses sizes beyond 10 m (not printable)
    target = Target("edge", ("a",), np.array([[-big + (xe - 79.5), 0.0]]), np.array([big]))
    R, t = look_at_pose(1000, 0, 0, 0)  # 1 px per mm
    img = render(target, cam, R, t, RenderSettings(psf_sigma=sigma, bit_depth=None)).image
    x = np.arange(160.0)

    def F(z):
        return z * norm.cdf(z / sigma) + sigma * norm.pdf(z / sigma)

    expected = 220.0 - 190.0 * (F(xe - x + 0.5) - F(xe - x - 0.5))
    assert np.abs(img - expected[None, :]).max() < 0.002 * 190  # 0.2% of the contrast


def test_truth_ellipse_is_the_image_of_the_circle():
    cam = CameraModel(1024, 768, 1577.0, 1577.0, 511.5, 383.5, model="pinhole")
    R, t = look_at_pose(350, 55, 30, 10)
    r = render(CUMCM, cam, R, t, RenderSettings(supersample=4))
    ang = np.linspace(0, 2 * np.pi, 100)
    for k, rec in enumerate(r.truth):
        c, rad = CUMCM.centers[k], CUMCM.radii[k]
        ring = np.stack([c[0] + rad * np.cos(ang), c[1] + rad * np.sin(ang), 0 * ang], 1)
        from circlecal.rotations import rotation_vector

        uv = project(cam, ring, rotation_vector(R), t)
        e = rec["ellipse_ideal"]
        C = ellipse_to_conic(e["center_px"], e["axes_px"], np.radians(e["angle_deg"]))
        assert np.abs(ellipse_distances(C, uv)).max() < 1e-8
        bias = np.array(rec["ellipse_center_px"]) - np.array(rec["center_px"])
        np.testing.assert_allclose(bias, rec["bias_px"], atol=1e-12)
        assert 0.2 < np.linalg.norm(bias) < 3.0  # 350 mm, 55 degrees: a large bias
        assert rec["visibility"] == "full"


def test_fronto_parallel_centered_circle_has_no_bias():
    cam = CameraModel(400, 400, 800.0, 800.0, 199.5, 199.5, model="pinhole")
    disk = target_from_dict({"circles": [{"id": "a", "x": 0, "y": 0, "r": 10}]})
    R, t = look_at_pose(400, 0, 0, 0)
    rec = render(disk, cam, R, t, RenderSettings(supersample=2)).truth[0]
    assert np.abs(rec["bias_px"]).max() < 1e-9


def test_truth_with_distortion(brown_camera):
    R, t = look_at_pose(500, 30, 0, 0)
    rec = render(CUMCM, brown_camera, R, t, RenderSettings(supersample=2)).truth
    for c in rec:
        assert c["ellipse_center_px"] is None and c["bias_px"] is None
        assert c["ellipse_ideal"] is not None and len(c["bias_ideal_px"]) == 2
        assert np.linalg.norm(np.subtract(c["center_px"], c["center_ideal_px"])) > 0.1


def test_visibility():
    cam = CameraModel(200, 200, 300.0, 300.0, 99.5, 99.5, model="pinhole")
    # 1 px per mm: A and E within the 200 px image, C and D at x = 110 mm beyond its edge
    R, t = look_at_pose(300, 0, 0, 0, look_at=(-60, 0))
    vis = {c["id"]: c["visibility"] for c in render(CUMCM, cam, R, t,
                                                    RenderSettings(supersample=2)).truth}
    assert vis["A"] == "full" and vis["E"] == "full"
    assert vis["C"] in ("partial", "none") and vis["D"] in ("partial", "none")
    assert "partial" in vis.values()


def test_photometry_noise_gradient_depth_and_polarity():
    cam = CameraModel(200, 150, 300.0, 300.0, 99.5, 74.5, model="pinhole")
    R, t = look_at_pose(200, 0, 0, 0, look_at=(1000, 1000))  # nothing in view: pure paper
    flat = render(CUMCM, cam, R, t, RenderSettings(read_noise=2.0, bit_depth=None, seed=3))
    assert flat.image.mean() == pytest.approx(220, abs=0.05)
    assert flat.image.std() == pytest.approx(2.0, rel=0.03)
    shot = render(CUMCM, cam, R, t, RenderSettings(electrons_per_level=4.0, bit_depth=None))
    assert shot.image.var() == pytest.approx(220 / 4.0, rel=0.05)  # Poisson: var = mean / e
    grad = render(CUMCM, cam, R, t, RenderSettings(gradient=(0.4, 0.0), bit_depth=None)).image
    assert grad[:, -1].mean() / grad[:, 0].mean() == pytest.approx(
        (1 + 0.2 * 199 / 200) / (1 - 0.2 * 199 / 200), rel=1e-6)
    vig = render(CUMCM, cam, R, t, RenderSettings(vignetting=0.3, bit_depth=None)).image
    assert vig[0, 0] == pytest.approx(220 * 0.7, rel=1e-9) and vig[75, 100] > 219
    deep = render(CUMCM, cam, R, t, RenderSettings(bit_depth=16)).image
    assert deep.dtype == np.uint16 and deep.max() == 220 * 257
    # glare adds light: a Gaussian of its level at its centre, whatever the paper
    glare = render(CUMCM, cam, R, t, RenderSettings(glare=(60.0, 40.0, 15.0, 50.0),
                                                    bit_depth=None)).image
    assert glare[40, 60] == pytest.approx(270) and glare[40, 75] == pytest.approx(
        220 + 50 * np.exp(-0.5)) and glare[0, 199] == pytest.approx(220, abs=1e-6)
    gam = render(CUMCM, cam, R, t, RenderSettings(gamma=2.2, bit_depth=None)).image
    assert gam.mean() == pytest.approx(255 * (220 / 255) ** (1 / 2.2))
    R, t = look_at_pose(400, 0, 0, 0)
    light = target_from_dict({"dark_on_light": False,
                              "circles": [{"id": "a", "x": 0, "y": 0, "r": 20}]})
    img = render(light, cam, R, t, RenderSettings()).image
    assert img[74, 99] == 220 and img[0, 0] == 30


def test_identical_seeds_give_identical_images():
    cam = _small_camera()
    R, t = look_at_pose(300, 20, 0, 0)
    s = RenderSettings(read_noise=1.0, psf_sigma=0.7, seed=5)
    a = render(CUMCM, cam, R, t, s).image
    b = render(CUMCM, cam, R, t, s).image
    c = render(CUMCM, cam, R, t, RenderSettings(read_noise=1.0, psf_sigma=0.7, seed=6)).image
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_look_at_pose_geometry():
    R, t = look_at_pose(500, 0, 0, 0)
    np.testing.assert_allclose(R, FRONTAL)
    np.testing.assert_allclose(t, [0, 0, 500])
    R, t = look_at_pose(500, 40, 30, 15, look_at=(10, -20))
    np.testing.assert_allclose(R @ [10, -20, 0] + t, [0, 0, 500], atol=1e-12)  # on the axis
    normal_cam = R @ [0, 0, 1]  # the target's normal, seen from the camera
    assert np.degrees(np.arccos(-normal_cam[2])) == pytest.approx(40)
    assert (-(R.T @ t))[2] > 0  # the camera is in front of the print


def test_pose_dict_validation():
    _R, t = pose_from_dict({"R": np.eye(3).tolist(), "t": [0, 0, 100]})
    assert t[2] == 100
    R2, _t2 = pose_from_dict({"distance": 400, "tilt": 30, "tilt_axis": 90, "roll": 5})
    np.testing.assert_allclose(R2, look_at_pose(400, 30, 90, 5)[0])
    for bad, msg in [({"R": [[1, 0, 0], [0, 1, 0], [0, 0, 2]], "t": [0, 0, 1]}, "rotation"),
                     ({"R": np.eye(3).tolist()}, "both"),
                     ({"R": np.eye(3).tolist(), "t": [0, 0]}, "3 finite"),
                     ({"distance": -5}, "positive"),
                     ({"distance": 100, "tilt": 95}, "90"),
                     ({"distance": 100, "yaw": 3}, "unknown"),
                     ({"tilt": 3}, "distance"),
                     ([1, 2, 3], "object")]:
        with pytest.raises(InputError, match=msg):
            pose_from_dict(bad)


def test_render_settings_validation():
    with pytest.raises(InputError):
        RenderSettings(psf_sigma=-1)
    for glare in [(0, 0, 10, -1), (0, 0, 0, 20), (0, 0, 10, np.nan), (0, 0, 10)]:
        with pytest.raises(InputError, match=r"glare|finite"):
            RenderSettings(glare=glare)
    with pytest.raises(InputError):
        RenderSettings(bit_depth=12)
    with pytest.raises(InputError):
        RenderSettings(supersample=0)
