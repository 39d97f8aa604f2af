"""`locate` refuses what no data support (issue 30): views that disagree beyond the stated
pixel noise (unless --allow-inconsistent, which flags the point), a pixel outside its image,
a point beyond the rig's reach; and `--csv` for N views. Through the API (the results'
chi2, its limit and the flags) and through the command line (one error line, the value
named)."""

import json

import numpy as np
import pytest
from scipy.stats import chi2 as chi2_dist

from circlecal.camera import CameraModel
from circlecal.cli import build_parser
from circlecal.errors import InputError
from circlecal.io import read_view_pixels
from circlecal.triangulate import MultiRig, Rig, check_on_image, reach_mm
from helpers import exact_line_rig, run

PINHOLE = {"schema": "circlecal.camera/1", "width": 640, "height": 480, "model": "pinhole",
           "K": [[800, 0, 319.5], [0, 800, 239.5], [0, 0, 1]], "dist": [0, 0, 0, 0, 0]}
RIG1 = {"schema": "circlecal.rig/1", "R": np.eye(3).tolist(), "T": [-100, 0, 0],
        "left": PINHOLE, "right": PINHOLE}
CAM = CameraModel(640, 480, 800.0, 800.0, 319.5, 239.5)


def refused(capsys, args, *fragments):
    """One error line holding every fragment, exit 1, nothing on stdout."""
    rc, out, err = run(capsys, *args)
    lines = err.strip().splitlines()
    assert rc == 1, (rc, err)
    assert len(lines) == 1 and lines[0].startswith("circlecal: error: "), err
    assert "Traceback" not in err and "Warning" not in err and out == ""
    for f in fragments:
        assert f in lines[0], lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def rig2(tmp_path_factory):
    """A rig/2 file of three cameras in a line (calibrated from exact views) and its rig."""
    res = exact_line_rig()
    path = tmp_path_factory.mktemp("rig2") / "rig.json"
    path.write_text(json.dumps(res.to_document()))
    return path, res.rig


@pytest.fixture
def rig1(tmp_path):
    path = tmp_path / "rig1.json"
    path.write_text(json.dumps(RIG1))
    return path


def xy(p):
    return f"{p[0]:.6f},{p[1]:.6f}"


# ---------------------------------------------------------------------- through the API
def test_a_pair_exposes_its_chi2_and_is_flagged_inconsistent():
    """rig/1: chi2 = (e_left^2 + e_right^2) / sigma^2 with 1 degree of freedom, against its
    99.9 % point; a pair 10 px off the epipolar line is inconsistent, the exact pair not."""
    rig = Rig(CAM, CAM, np.eye(3), np.array([-100.0, 0, 0]))
    res = rig.triangulate([[400, 240], [400, 240]], [[320, 240], [320, 250]], sigma_px=0.05)
    assert res.chi2_dof.tolist() == [1, 1]
    assert res.chi2_limit == pytest.approx([chi2_dist.ppf(0.999, 1)] * 2)
    assert res.chi2[0] < 1e-6 and res.chi2[1] == pytest.approx(
        (res.reprojection_left[1]**2 + res.reprojection_right[1]**2) / 0.05**2)
    assert res.inconsistent.tolist() == [False, True]
    assert not res.off_image.any() and not res.beyond_reach.any()
    assert res.range_mm[0] == pytest.approx(np.hypot(1000, 0.625))  # from the nearer (right)
    with pytest.raises(InputError, match=r"point 2 .* chi2 2e\+04 \(sigma 0\.05 px\) is above "
                                         r"10\.83, the 99\.9 % point of chi2 with 1 degree"):
        res.check_supported()
    res.check_supported(allow_inconsistent=True)
    doc = res.to_document([[400, 240]] * 2, [[320, 240], [320, 250]], 0.05)
    assert [p["inconsistent"] for p in doc["points"]] == [False, True]
    assert doc["points"][1]["chi2"] == pytest.approx(res.chi2[1])
    # with sigma 0 no noise is stated to judge by: nothing is inconsistent
    assert not rig.triangulate([[400, 240]], [[320, 250]], sigma_px=0).inconsistent.any()


def test_views_expose_chi2_with_2n_minus_3_degrees_of_freedom():
    """N views: the chi2 over the views used, its limit at 2V - 3 degrees of freedom; two of
    three views moved apart cannot be explained by one outlier, and the point is flagged."""
    R = np.stack([np.eye(3)] * 3)
    T = np.array([[0.0, 0, 0], [-100.0, 0, 0], [-200.0, 0, 0]])
    rig = MultiRig(["a", "b", "c"], [CAM] * 3, R, T)
    X = np.array([[10.0, -5.0, 800.0], [30.0, 20.0, 900.0]])
    px = np.stack([rig.project(c, X) for c in range(3)])
    px[1, 1] += [0, 6.0]
    px[2, 1] += [0, -6.0]
    res = rig.triangulate(px, 0.05)
    assert res.views.tolist() == [3, 3] and res.chi2_dof.tolist() == [3, 3]
    assert res.chi2_limit == pytest.approx([chi2_dist.ppf(0.999, 3)] * 2)
    assert res.inconsistent.tolist() == [False, True]
    assert (res.consistent == ~res.inconsistent).all()
    with pytest.raises(InputError, match=r"point 2 .*with 3 degrees of freedom"):
        res.check_supported()
    # one view that disagrees is left out as an outlier, and the rest is consistent
    one = np.stack([rig.project(c, X) for c in range(3)])
    one[2, 0] += [0, 20.0]
    got = rig.triangulate(one, 0.05)
    assert got.outlier[0] == "c" and not got.inconsistent.any()


def test_a_point_beyond_the_reach_and_a_pixel_outside_the_image():
    """The reach is 100 times the largest baseline; a pixel outside the image is refused
    before any triangulation, by name and value."""
    R = np.stack([np.eye(3)] * 2)
    T = np.array([[0.0, 0, 0], [-100.0, 0, 0]])
    rig = MultiRig(["a", "b"], [CAM] * 2, R, T)
    assert reach_mm(np.array([[0.0, 0, 0], [100.0, 0, 0]])) == pytest.approx(1e4)
    X = np.array([[10.0, -5.0, 5e3], [10.0, -5.0, 5e4]])
    px = np.stack([rig.project(c, X) for c in range(2)])
    res = rig.triangulate(px, 0.05)
    assert res.beyond_reach.tolist() == [False, True] and not res.inconsistent.any()
    with pytest.raises(InputError, match=r"point 2 .* beyond the rig's reach \(100 times its "
                                         r"largest baseline, 1e\+04 mm\)"):
        res.check_supported(allow_inconsistent=True)  # refused either way
    px[1, 0] = [-3.0, 100.0]  # outside, yet within the lens model's domain
    with pytest.raises(InputError, match=r"point 1: the b pixel \(-3, 100\) lies outside its "
                                         r"640x480 image"):
        check_on_image(rig.cameras, rig.names, px)
    check_on_image(rig.cameras, rig.names, [[[-0.5, 479.5]], [[639.5, -0.5]]])  # the edges


# ---------------------------------------------------------------------- through the CLI
def test_locate_pair_refuses_inconsistent_views_unless_allowed(rig1, capsys):
    good = ["locate", rig1, "--left", "400,240", "--right", "320,240"]
    bad = ["locate", rig1, "--left", "400,240", "--right", "320,250"]
    assert run(capsys, *good)[0] == 0
    line = refused(capsys, bad, "point 1", "inconsistent", "chi2 2e+04", "sigma 0.05 px",
                   "10.83", "--allow-inconsistent")
    assert "1 degree of freedom" in line
    rc, out, err = run(capsys, *bad, "--allow-inconsistent")
    assert rc == 0 and err == "" and "INCONSISTENT (chi2 2e+04 > 10.83)" in out
    rc, out, _ = run(capsys, *bad, "--allow-inconsistent", "--json")
    point = json.loads(out)["points"][0]
    assert rc == 0 and point["inconsistent"] is True and point["chi2"] > 1e4
    assert point["chi2_limit"] == pytest.approx(chi2_dist.ppf(0.999, 1))
    # a larger stated noise explains the same pair
    assert run(capsys, *bad, "--sigma-px", "5")[0] == 0


def test_locate_pair_refuses_a_pixel_outside_and_a_point_out_of_reach(rig1, capsys):
    refused(capsys, ["locate", rig1, "--left", "700,240", "--right", "320,240"],
            "left pixel (700, 240) lies outside its 640x480 image")
    refused(capsys, ["locate", rig1, "--left", "400,240", "--right", "399.9,240",
                     "--allow-inconsistent"], "beyond the rig's reach", "8.04e+05 mm")
    csv = rig1.parent / "p.csv"
    csv.write_text("xl,yl,xr,yr\n400,240,320,240\n400,240,320,-2\n")
    refused(capsys, ["locate", rig1, "--csv", csv], "row 3: the right pixel (320, -2)")


def test_locate_views_refuses_inconsistent_views_unless_allowed(rig2, capsys):
    path, rig = rig2
    X = np.array([[10.0, -5.0, 600.0]])
    p0, p1 = rig.project(0, X)[0], rig.project(1, X)[0]
    ok = ["locate", path, "--view", f"cam0={xy(p0)}", "--view", f"cam1={xy(p1)}"]
    moved = p1 + np.array([0.0, 10.0])
    bad = ["locate", path, "--view", f"cam0={xy(p0)}", "--view", f"cam1={xy(moved)}"]
    assert run(capsys, *ok)[0] == 0
    refused(capsys, bad, "inconsistent", "chi2", "1 degree of freedom", "--allow-inconsistent")
    rc, out, _ = run(capsys, *bad, "--allow-inconsistent")
    assert rc == 0 and "INCONSISTENT, given by --allow-inconsistent" in out
    rc, out, _ = run(capsys, *bad, "--allow-inconsistent", "--json")
    point = json.loads(out)["points"][0]
    assert point["inconsistent"] is True and point["consistent"] is False
    refused(capsys, ["locate", path, "--view", "cam0=-3,464", "--view", f"cam1={xy(p1)}"],
            "the cam0 pixel (-3, 464) lies outside its 1280x960 image")
    far = np.array([[10.0, -5.0, 1e5]])  # reach: 100 x 200 mm
    refused(capsys, ["locate", path, *[a for c in (0, 1) for a in
                                       ("--view", f"{c + 1}={xy(rig.project(c, far)[0])}")]],
            "beyond the rig's reach", "2e+04 mm")


def test_locate_csv_for_n_views(rig2, capsys, tmp_path):
    """A rig/2 file's CSV: x,y per camera in the rig's order, empty where a camera did not
    see the point; one row per point in text and JSON; a bad row is named by its line."""
    path, rig = rig2
    X = np.array([[10.0, -5.0, 600.0], [50.0, 20.0, 500.0], [-20.0, 10.0, 700.0]])
    px = np.stack([rig.project(c, X) for c in range(3)])
    rows = [",".join(f"{v:.6f}" for v in px[:, k].ravel()) for k in range(3)]
    parts = rows[1].split(",")
    rows[1] = ",".join([*parts[:2], "", "", *parts[4:]])  # cam1 did not see point 2
    csv = tmp_path / "v.csv"
    csv.write_text("x_cam0,y_cam0,x_cam1,y_cam1,x_cam2,y_cam2\n# a comment\n"
                   + "\n".join(rows) + "\n")
    assert read_view_pixels(csv, rig.names).lines == [3, 4, 5]
    rc, out, err = run(capsys, "locate", path, "--csv", csv)
    assert rc == 0 and err == "", err
    lines = out.strip().splitlines()
    assert len(lines) == 4 and "cam0 / cam1 / cam2" in lines[0]
    assert lines[2].split()[0] == "4" and " - " in lines[2]
    got = np.array([[float(v) for v in ln.split()[1:4]] for ln in lines[1:]])
    assert np.abs(got - X).max() < 0.01
    rc, out, _ = run(capsys, "locate", path, "--csv", csv, "--json")
    doc = json.loads(out)
    assert doc["schema"] == "circlecal.points/2" and len(doc["points"]) == 3
    assert sorted(doc["points"][1]["pixels"]) == ["cam0", "cam2"]
    assert doc["points"][1]["views"] == 2
    # a row of the wrong width, an inconsistent row, one coordinate of a pixel
    (tmp_path / "w.csv").write_text(rows[0] + ",1\n")
    refused(capsys, ["locate", path, "--csv", tmp_path / "w.csv"],
            "line 1 needs 6 finite numbers x_cam0,y_cam0,x_cam1,y_cam1,x_cam2,y_cam2")
    moved = px.copy()
    moved[1, 2] += [0, 8]
    moved[2, 2] += [0, -8]
    (tmp_path / "i.csv").write_text("\n".join(",".join(f"{v:.6f}" for v in moved[:, k].ravel())
                                              for k in range(3)) + "\n")
    refused(capsys, ["locate", path, "--csv", tmp_path / "i.csv"], "row 3 ", "inconsistent",
            "3 degrees of freedom")
    rc, out, _ = run(capsys, "locate", path, "--csv", tmp_path / "i.csv",
                     "--allow-inconsistent")
    assert rc == 0 and out.strip().splitlines()[3].endswith(")") and "INCONSISTENT" in out
    (tmp_path / "h.csv").write_text(",".join(rows[0].split(",")[:5]) + ",\n")
    refused(capsys, ["locate", path, "--csv", tmp_path / "h.csv"], "one coordinate")
    # a row seen by one camera among triangulated ones: flagged, with its reason in JSON
    parts = rows[2].split(",")
    (tmp_path / "o.csv").write_text(rows[0] + "\n" + ",".join([*parts[:2], "", "", "", ""])
                                    + "\n")
    rc, out, _ = run(capsys, "locate", path, "--csv", tmp_path / "o.csv")
    assert rc == 0 and "NOT TRIANGULATED" in out.strip().splitlines()[2]
    assert "NOT TRIANGULATED" not in out.strip().splitlines()[1]
    rc, out, _ = run(capsys, "locate", path, "--csv", tmp_path / "o.csv", "--json")
    one = json.loads(out)["points"][1]
    assert one["point_mm"] is None and "seen by 1 camera" in one["not_triangulated"]
    # --left/--right need a rig/1 file
    refused(capsys, ["locate", path, "--left", "1,2", "--right", "3,4"], "rig/1")


def test_locate_help_documents_the_csv_columns():
    sub = build_parser()._subparsers._group_actions[0].choices["locate"]
    text = " ".join(sub.format_help().split())
    assert "x_<cam1>,y_<cam1>,x_<cam2>,y_<cam2>" in text and "empty where a camera" in text
    assert "--allow-inconsistent" in text and "2N-3" in text
