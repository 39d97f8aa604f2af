"""Target specs, validation and printable files."""

import json
import math
import re

import numpy as np
import pytest
import yaml

from circlecal.errors import InputError
from circlecal.targets import load_target, print_layout, target_from_dict, target_pdf, target_svg


def test_builtin_cumcm2008():
    t = load_target("cumcm2008")
    assert t.ids == ("A", "B", "C", "D", "E")
    np.testing.assert_array_equal(t.centers[t.index_of("B")], [-20, 50])
    assert np.all(t.radii == 12)
    # B on edge AC, 30 mm from A; A-C-D-E a 100 mm square
    A, B, C, D, E = t.centers
    assert np.linalg.norm(B - A) == 30 and np.linalg.norm(C - A) == 100
    assert np.linalg.norm(D - C) == 100 and np.linalg.norm(E - D) == 100


@pytest.mark.parametrize("layout", ["symmetric", "asymmetric", "hexagonal"])
def test_grid_layouts(layout):
    t = target_from_dict({"grid": {"rows": 5, "cols": 6, "spacing": 20, "radius": 4,
                                   "layout": layout}})
    assert len(t) == 30 and t.grid_shape == (5, 6)
    k = t.ids.index("r3c2")
    i, j = 3, 2
    expected = {"symmetric": (j * 20, i * 20), "asymmetric": ((2 * j + 1) * 20, i * 20),
                "hexagonal": ((2 * j + 1) * 10, i * 20 * math.sqrt(3) / 2)}[layout]
    np.testing.assert_allclose(t.centers[k], expected)
    d = np.linalg.norm(t.centers[:, None] - t.centers[None], axis=2)
    nearest = np.sort(d, axis=1)[:, 1]
    if layout == "hexagonal":  # every neighbour at `spacing`
        np.testing.assert_allclose(nearest, 20.0)
        assert np.sum(np.isclose(d[t.ids.index("r2c2")], 20.0)) == 6


def test_explicit_circles_from_yaml_and_json(tmp_path):
    spec = {"name": "two", "dark_on_light": False,
            "circles": [{"id": "A", "x": -50, "y": 50, "r": 12}, {"id": 7, "x": 0, "y": 0,
                                                                   "r": 5.5}]}
    (tmp_path / "t.yaml").write_text(yaml.safe_dump(spec))
    (tmp_path / "t.json").write_text(json.dumps(spec))
    for f in ("t.yaml", "t.json"):
        t = load_target(tmp_path / f)
        assert t.name == "two" and t.ids == ("A", "7") and not t.dark_on_light
        np.testing.assert_array_equal(t.radii, [12, 5.5])


@pytest.mark.parametrize("spec, message", [
    ({"circles": [{"id": "a", "x": 0, "y": 0, "r": 5}, {"id": "b", "x": 8, "y": 0, "r": 5}]},
     "overlap"),
    ({"circles": [{"id": "a", "x": 0, "y": 0, "r": 5}, {"id": "b", "x": 10, "y": 0, "r": 5}]},
     "overlap"),  # touching circles cannot be told apart either
    ({"circles": [{"id": "a", "x": 0, "y": 0, "r": 0}]}, "radius must be between"),
    ({"circles": [{"id": "a", "x": 0, "y": 0, "r": -2}]}, "radius must be between"),
    ({"grid": {"rows": 2, "cols": 2, "spacing": 10, "radius": -1}}, "radius must be between"),
    ({"circles": [{"id": "a", "x": 0, "y": 0, "r": 1, "colour": "red"}]}, "unknown key"),
    ({"circles": [], "units": "mm"}, "unknown key"),
    ({"grid": {"rows": 2, "cols": 2, "spacing": 10, "radius": 1, "pitch": 3}}, "unknown key"),
    ({"circles": [{"id": "a", "x": 0, "y": 0, "r": 1}, {"id": "a", "x": 9, "y": 0, "r": 1}]},
     "duplicate"),
    ({"circles": [{"id": "a", "x": "zero", "y": 0, "r": 1}]}, "must be a number"),
    ({"circles": [{"id": "a", "x": float("nan"), "y": 0, "r": 1}]}, "finite"),
    ({"circles": [{"id": "a", "x": 0, "y": 0}]}, "lacks"),
    ({"grid": {"rows": 2, "cols": 2, "spacing": 10, "radius": 1, "layout": "square"}},
     "layout"),
    ({"grid": {"rows": 0, "cols": 2, "spacing": 10, "radius": 1}}, "positive integer"),
    ({"grid": {"rows": 2, "cols": 2, "spacing": 3, "radius": 2}}, "overlap"),
    ({"grid": {"rows": 2, "cols": 2, "spacing": 3, "radius": 1},
      "circles": [{"id": "a", "x": 0, "y": 0, "r": 1}]}, "exactly one"),
    ({}, "exactly one"),
    ([1, 2], "mapping"),
])
def test_invalid_specs_are_refused(spec, message):
    with pytest.raises(InputError, match=message):
        target_from_dict(spec)


def test_files_that_are_not_yaml_or_json(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("circles: [ {id: a, x: 0\n  - oops: [")
    with pytest.raises(InputError, match="not valid YAML"):
        load_target(bad)
    badj = tmp_path / "bad.json"
    badj.write_text("{'circles': }")
    with pytest.raises(InputError, match="not valid JSON"):
        load_target(badj)
    binary = tmp_path / "img.yaml"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe")
    with pytest.raises(InputError):
        load_target(binary)
    with pytest.raises(InputError, match="neither a built-in"):
        load_target(tmp_path / "missing.yaml")
    unsafe = tmp_path / "unsafe.yaml"
    unsafe.write_text("!!python/object/apply:os.system ['echo hi']")
    with pytest.raises(InputError, match="not valid YAML"):
        load_target(unsafe)


def test_svg_is_at_one_to_one_scale():
    t = load_target("cumcm2008")
    svg = target_svg(t)
    L = print_layout(t)
    m = re.search(r'width="([\d.]+)mm" height="([\d.]+)mm" viewBox="0 0 ([\d.]+) ([\d.]+)"', svg)
    assert m and float(m[1]) == pytest.approx(float(m[3])) and float(m[2]) == pytest.approx(
        float(m[4]))  # user units are millimetres
    circles = [tuple(map(float, c)) for c in
               re.findall(r'<circle cx="([\d.]+)" cy="([\d.]+)" r="([\d.]+)"', svg)]
    assert len(circles) == 5
    c = np.array(circles)
    # A is top-left, E bottom-left (y up when seen from the front); AC = 100 mm on paper
    a, cc, e = c[0], c[2], c[4]
    assert a[0] < cc[0] and a[1] < e[1]
    assert np.hypot(*(cc[:2] - a[:2])) == pytest.approx(100.0)
    assert np.all(c[:, 2] == 12.0)
    bar = re.search(r'<rect x="[\d.]+" y="[\d.]+" width="([\d.]+)" height="2"', svg)
    assert float(bar[1]) == 50.0 and "cumcm2008" in svg and L.width > 124


def test_pdf_is_well_formed_and_at_scale():
    t = target_from_dict({"name": "grid (4x11)", "grid": {"rows": 4, "cols": 11, "spacing": 20,
                                                          "radius": 6, "layout": "asymmetric"}})
    pdf = target_pdf(t)
    assert pdf.startswith(b"%PDF-1.4") and pdf.rstrip().endswith(b"%%EOF")
    # the xref offsets point at the objects
    xref = int(re.search(rb"startxref\n(\d+)", pdf)[1])
    assert pdf[xref:xref + 4] == b"xref"
    offsets = [int(o) for o in re.findall(rb"(\d{10}) 00000 n", pdf)]
    for n, off in enumerate(offsets, start=1):
        assert pdf[off:].startswith(f"{n} 0 obj".encode())
    L = print_layout(t)
    box = [float(v) for v in re.search(rb"/MediaBox \[0 0 ([\d.]+) ([\d.]+)\]", pdf).groups()]
    np.testing.assert_allclose(box, [L.width * 72 / 25.4, L.height * 72 / 25.4], rtol=1e-6)
    # 44 circles, each starting at (x + r, y) in points
    starts = re.findall(rb"\n([\d.]+) ([\d.]+) m\n", pdf)
    assert len(starts) == 44
    x0 = float(starts[0][0]) / (72 / 25.4) - 6.0
    x1 = float(starts[1][0]) / (72 / 25.4) - 6.0
    assert x1 - x0 == pytest.approx(40.0, abs=1e-4)  # same-row neighbours 2 * spacing apart
    assert b"(grid \\(4x11\\): 44 circles" in pdf
