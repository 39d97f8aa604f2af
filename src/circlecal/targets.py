"""Planar circle targets: geometry, the spec format (docs/FORMATS.md), printable files.

Target frame
------------
Millimetres. Circle centres are ``(x, y, 0)``. The frame is right-handed and the print's front
face is its +z side: seen from the front, x runs to the right and y *up* (the built-in
``cumcm2008`` has A (-50, 50) top-left). The printable SVG/PDF is drawn that way, so a camera
looking at the print from the front has ``R = diag(1, -1, -1)`` in its frontal pose.

Spec format (binding, docs/FORMATS.md)
--------------------------------
Explicit circles::

    circles:
      - {id: A, x: -50, y: 50, r: 12}

or a grid, circle (i, j) with i = row and j = column::

    grid: {rows: 4, cols: 11, spacing: 20, radius: 6, layout: asymmetric}

    symmetric:  x = j*spacing,            y = i*spacing
    asymmetric: x = (2*j + i%2)*spacing,  y = i*spacing
    hexagonal:  x = (2*j + i%2)*spacing/2, y = i*spacing*sqrt(3)/2

Optional keys ``dark_on_light`` (default true) and ``name``. Grid circles have ids ``"r{i}c{j}"``.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import yaml

from .documents import parse_json
from .errors import InputError

#: Largest target file read, in bytes, and largest number of circles accepted.
MAX_SPEC_BYTES = 8 * 1024 * 1024
MAX_CIRCLES = 100_000
GRID_LAYOUTS = ("symmetric", "asymmetric", "hexagonal")


@dataclass(frozen=True)
class Target:
    """A planar target of circles.

    Attributes
    ----------
    name : str
    ids : tuple of str, one per circle
    centers : (N, 2) circle centres in mm, target frame
    radii : (N,) radii in mm
    dark_on_light : bool, dark circles on a light ground
    layout : ``"circles"`` or one of :data:`GRID_LAYOUTS`
    grid_shape : (rows, cols) for grids, else None
    grid_index : (N, 2) int (row, column) for grids, else None
    spacing : grid spacing in mm, else None
    """

    name: str
    ids: tuple[str, ...]
    centers: np.ndarray
    radii: np.ndarray
    dark_on_light: bool = True
    layout: str = "circles"
    grid_shape: tuple[int, int] | None = None
    grid_index: np.ndarray | None = None
    spacing: float | None = None

    def __len__(self) -> int:
        return len(self.ids)

    def save(self, path) -> None:
        """Write the printable target at 1:1 scale: ``.svg`` or ``.pdf`` by extension."""
        from .io import check_suffix, write_files

        check_suffix(path, (".svg", ".pdf"), "a printable target")
        ext = Path(path).suffix.lower()
        content: bytes | str = target_svg(self) if ext == ".svg" else target_pdf(self)
        write_files({path: content})

    @property
    def points3d(self) -> np.ndarray:
        """(N, 3) circle centres with z = 0, mm."""
        return np.concatenate([self.centers, np.zeros((len(self), 1))], axis=1)

    def index_of(self, circle_id: str) -> int:
        """The index of a circle id (ValueError for an id the target has not)."""
        try:
            return self._index[circle_id]
        except KeyError:
            raise ValueError(f"{circle_id!r} is not a circle of {self.name!r}") from None

    @cached_property
    def _index(self) -> dict[str, int]:
        # once per target: a list search per id made identifying a 336-circle grid
        # quadratic in its circles
        return {cid: k for k, cid in enumerate(self.ids)}

    def describe(self) -> dict:
        """A JSON-ready description (the spec form)."""
        d: dict = {"name": self.name, "dark_on_light": self.dark_on_light}
        if self.layout == "circles":
            d["circles"] = [{"id": i, "x": float(c[0]), "y": float(c[1]), "r": float(r)}
                            for i, c, r in zip(self.ids, self.centers, self.radii)]
        else:
            d["grid"] = {"rows": self.grid_shape[0], "cols": self.grid_shape[1],
                         "spacing": self.spacing, "radius": float(self.radii[0]),
                         "layout": self.layout}
        return d


# ---------------------------------------------------------------------- built-ins
def _cumcm2008() -> Target:
    ids = ("A", "B", "C", "D", "E")
    centers = np.array([[-50.0, 50.0], [-20.0, 50.0], [50.0, 50.0], [50.0, -50.0],
                        [-50.0, -50.0]])
    return Target("cumcm2008", ids, centers, np.full(5, 12.0))


BUILTIN_TARGETS = {"cumcm2008": _cumcm2008}


# ---------------------------------------------------------------------- parsing
class _UniqueKeyLoader(yaml.SafeLoader):
    """YAML's safe loader, refusing a mapping that repeats a key (the plain loader keeps the
    last one silently, so a typo'd duplicate would change the target without a word)."""

    def construct_mapping(self, node, deep=False):
        keys = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            try:
                repeated = key in keys
            except TypeError:  # an unhashable key: the safe loader's own error names it
                break
            if repeated:
                raise InputError(f"duplicate key {key!r} in the target file (line "
                                 f"{key_node.start_mark.line + 1})")
            keys.add(key)
        return super().construct_mapping(node, deep)


def _load_yaml(text: str, what: str):
    """A YAML document under the rules JSON documents follow (see
    :mod:`circlecal.documents`): no repeated key, nesting and integers bounded."""
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)
    except yaml.YAMLError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"{what} is not valid YAML: {first}") from None
    except RecursionError:  # the composer recurses once per level of nesting
        raise InputError(f"{what} nests too deeply to be read") from None
    except ValueError as exc:  # an integer beyond Python's conversion limit, and the like
        if isinstance(exc, InputError):
            raise
        raise InputError(f"{what} holds a value that cannot be read: "
                         f"{str(exc).split(';')[0]}") from None


def load_target(spec: str | os.PathLike) -> Target:
    """A target from a built-in name or a YAML/JSON file.

    Raises
    ------
    InputError
        For an unknown name, an unreadable or oversized file, a file that is not YAML/JSON, or
        an invalid spec (see :func:`target_from_dict`).
    """
    key = str(spec)
    if key in BUILTIN_TARGETS:
        return BUILTIN_TARGETS[key]()
    path = Path(key)
    if not path.exists():
        raise InputError(f"target {key!r} is neither a built-in ("
                         + ", ".join(BUILTIN_TARGETS) + ") nor an existing file")
    try:
        size = path.stat().st_size
        if size > MAX_SPEC_BYTES:
            raise InputError(f"target file {key} is {size} bytes; the limit is {MAX_SPEC_BYTES}")
        raw = path.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read target file {key}: {exc.strerror}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(f"target file {key} is not UTF-8 text (YAML or JSON)") from None
    if path.suffix.lower() == ".json":
        data = parse_json(text, f"target file {key}")
    else:
        data = _load_yaml(text, f"target file {key}")
    default_name = path.stem
    return target_from_dict(data, default_name=default_name)


#: Printable sizes (mm): a radius or spacing below the first is below any printer's dot, an
#: extent beyond the second is not a board; positions stay within the second too.
MIN_SIZE_MM, MAX_SIZE_MM = 0.01, 10_000.0


def _number(value, what: str) -> float:
    if isinstance(value, str) and re.fullmatch(r"\s*[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+\s*",
                                               value):
        # YAML 1.1 reads 1e-3 (no dot in the mantissa) as a string: it is meant as a number
        value = float(value)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{what} must be a number, not {value!r}")
    try:
        v = float(value)
    except OverflowError:
        raise InputError(f"{what} is too large: {value!r}") from None
    if not math.isfinite(v):
        raise InputError(f"{what} must be finite, not {value!r}")
    return v


def _size(value, what: str) -> float:
    """A printable length (mm): positive, within [MIN_SIZE_MM, MAX_SIZE_MM]."""
    v = _number(value, what)
    if not MIN_SIZE_MM <= v <= MAX_SIZE_MM:
        raise InputError(f"{what} must be between {MIN_SIZE_MM} mm and {MAX_SIZE_MM:g} mm "
                         f"(printable), not {value!r}")
    return v


def _positive_int(value, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
        raise InputError(f"{what} must be a positive integer, not {value!r}")
    return value


def _check_keys(d: dict, allowed: set[str], where: str) -> None:
    unknown = sorted(set(map(str, d)) - allowed)
    if unknown:
        raise InputError(f"unknown key{'s' if len(unknown) > 1 else ''} in {where}: "
                         + ", ".join(unknown) + " (allowed: " + ", ".join(sorted(allowed)) + ")")


def target_from_dict(data, default_name: str = "target") -> Target:
    """Validate a spec dictionary and build the target.

    Errors name the problem: unknown keys, both or neither of ``circles``/``grid``, bad numbers,
    non-positive radii, duplicate ids, overlapping circles.
    """
    if not isinstance(data, dict):
        raise InputError("a target spec must be a mapping with 'circles' or 'grid'")
    _check_keys(data, {"circles", "grid", "dark_on_light", "name"}, "target spec")
    if ("circles" in data) == ("grid" in data):
        raise InputError("a target spec needs exactly one of 'circles' and 'grid'")
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name.strip():
        raise InputError("target 'name' must be a non-empty string")
    dark = data.get("dark_on_light", True)
    if not isinstance(dark, bool):
        raise InputError("'dark_on_light' must be true or false")
    if "circles" in data:
        target = _circles_target(data["circles"], name, dark)
    else:
        target = _grid_target(data["grid"], name, dark)
    check_no_overlap(target.centers, target.radii, target.ids)
    return target


def _circles_target(circles, name: str, dark: bool) -> Target:
    if not isinstance(circles, list) or not circles:
        raise InputError("'circles' must be a non-empty list")
    if len(circles) > MAX_CIRCLES:
        raise InputError(f"a target may have at most {MAX_CIRCLES} circles")
    ids, centers, radii = [], [], []
    for k, c in enumerate(circles):
        where = f"circle {k + 1}"
        if not isinstance(c, dict):
            raise InputError(f"{where} must be a mapping with id, x, y, r")
        _check_keys(c, {"id", "x", "y", "r"}, where)
        missing = [key for key in ("id", "x", "y", "r") if key not in c]
        if missing:
            raise InputError(f"{where} lacks " + ", ".join(missing))
        cid = c["id"]
        if isinstance(cid, bool) or not isinstance(cid, (str, int)) or str(cid).strip() == "":
            raise InputError(f"{where}: id must be a non-empty string or an integer")
        cid = str(cid)
        where = f"circle {cid!r}"
        x, y = (_number(c[key], f"{where}: {key}") for key in ("x", "y"))
        if max(abs(x), abs(y)) > MAX_SIZE_MM:
            raise InputError(f"{where}: position beyond {MAX_SIZE_MM:g} mm")
        r = _size(c["r"], f"{where}: radius")
        ids.append(cid)
        centers.append((x, y))
        radii.append(r)
    seen: set[str] = set()
    for cid in ids:
        if cid in seen:
            raise InputError(f"duplicate circle id {cid!r}")
        seen.add(cid)
    return Target(name, tuple(ids), np.array(centers, dtype=float), np.array(radii), dark)


def grid_positions(rows: int, cols: int, spacing: float, layout: str) -> np.ndarray:
    """(rows*cols, 2) centres of a grid in row-major order, mm (formulas in the module doc)."""
    i, j = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    i, j = i.ravel(), j.ravel()
    if layout == "symmetric":
        x, y = j * spacing, i * spacing
    elif layout == "asymmetric":
        x, y = (2 * j + i % 2) * spacing, i * spacing
    elif layout == "hexagonal":
        x, y = (2 * j + i % 2) * spacing / 2.0, i * spacing * math.sqrt(3.0) / 2.0
    else:
        raise InputError(f"unknown grid layout {layout!r}; expected one of "
                         + ", ".join(GRID_LAYOUTS))
    return np.stack([x, y], axis=1).astype(float)


def _grid_target(grid, name: str, dark: bool) -> Target:
    if not isinstance(grid, dict):
        raise InputError("'grid' must be a mapping with rows, cols, spacing, radius")
    _check_keys(grid, {"rows", "cols", "spacing", "radius", "layout"}, "grid")
    missing = [k for k in ("rows", "cols", "spacing", "radius") if k not in grid]
    if missing:
        raise InputError("grid lacks " + ", ".join(missing))
    rows = _positive_int(grid["rows"], "grid rows")
    cols = _positive_int(grid["cols"], "grid cols")
    if rows * cols > MAX_CIRCLES:
        raise InputError(f"a target may have at most {MAX_CIRCLES} circles")
    spacing = _size(grid["spacing"], "grid spacing")
    radius = _size(grid["radius"], "grid radius")
    if max(rows, cols) * spacing > MAX_SIZE_MM:
        raise InputError(f"the grid is more than {MAX_SIZE_MM:g} mm across")
    layout = grid.get("layout", "symmetric")
    if layout not in GRID_LAYOUTS:
        raise InputError(f"unknown grid layout {layout!r}; expected one of "
                         + ", ".join(GRID_LAYOUTS))
    centers = grid_positions(rows, cols, spacing, layout)
    ii, jj = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    index = np.stack([ii.ravel(), jj.ravel()], axis=1)
    ids = tuple(f"r{i}c{j}" for i, j in index)
    return Target(name, ids, centers, np.full(len(ids), radius), dark, layout,
                  (rows, cols), index, spacing)


def check_no_overlap(centers: np.ndarray, radii: np.ndarray, ids) -> None:
    """Raise if two circles overlap or touch (centre distance <= sum of radii)."""
    if len(centers) < 2:
        return
    reach = 2.0 * float(np.max(radii))
    if len(centers) <= 1500:  # brute force: no scipy.spatial import on every command
        d = np.linalg.norm(centers[:, None] - centers[None], axis=2)
        i, j = np.nonzero(np.triu(d <= reach, k=1))
        pairs = np.stack([i, j], axis=1)
    else:
        from scipy.spatial import cKDTree

        pairs = cKDTree(centers).query_pairs(reach, output_type="ndarray")
    if len(pairs) == 0:
        return
    d = np.linalg.norm(centers[pairs[:, 0]] - centers[pairs[:, 1]], axis=1)
    bad = d <= radii[pairs[:, 0]] + radii[pairs[:, 1]]
    if bad.any():
        a, b = pairs[np.argmax(bad)]
        raise InputError(f"circles {ids[a]!r} and {ids[b]!r} overlap (centres "
                         f"{d[np.argmax(bad)]:.3g} mm apart, radii {radii[a]:g} and "
                         f"{radii[b]:g} mm)")


# ---------------------------------------------------------------------- printing
@dataclass(frozen=True)
class PrintLayout:
    """Page geometry of a printable target, mm; page y runs down."""

    width: float
    height: float
    circles: np.ndarray  # (N, 3): page x, page y, r
    label_y: float
    bar_x: float
    bar_y: float
    bar_length: float = 50.0


def print_layout(target: Target, margin: float = 15.0) -> PrintLayout:
    """Lay the target out on a page at 1:1 scale, x right and y up (seen from the front)."""
    lo = (target.centers - target.radii[:, None]).min(axis=0)
    hi = (target.centers + target.radii[:, None]).max(axis=0)
    footer = 22.0
    width = max(hi[0] - lo[0] + 2 * margin, 50.0 + 2 * margin)
    height = hi[1] - lo[1] + 2 * margin + footer
    px = target.centers[:, 0] - lo[0] + margin
    py = hi[1] - target.centers[:, 1] + margin
    circles = np.stack([px, py, target.radii], axis=1)
    base = hi[1] - lo[1] + 2 * margin
    return PrintLayout(width, height, circles, label_y=base + 6.0, bar_x=margin,
                       bar_y=base + 12.0)


def _label(target: Target) -> str:
    return (f"{target.name}: {len(target)} circles. Print at 100% (1:1); "
            "the bar must measure 50 mm.")


def target_svg(target: Target) -> str:
    """An SVG document of the target at exact 1:1 millimetre scale."""
    L = print_layout(target)
    ink, paper = ("black", "white") if target.dark_on_light else ("white", "black")
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{L.width:.4f}mm" '
        f'height="{L.height:.4f}mm" viewBox="0 0 {L.width:.4f} {L.height:.4f}">',
        f'<title>{_xml_escape(target.name)}</title>',
        f'<rect x="0" y="0" width="{L.width:.4f}" height="{L.height:.4f}" fill="white"/>',
    ]
    base = L.label_y - 6.0
    if not target.dark_on_light:
        out.append(f'<rect x="0" y="0" width="{L.width:.4f}" height="{base:.4f}" '
                   f'fill="{paper}"/>')
    for x, y, r in L.circles:
        out.append(f'<circle cx="{x:.6f}" cy="{y:.6f}" r="{r:.6f}" fill="{ink}"/>')
    out.append(f'<text x="{L.bar_x:.3f}" y="{L.label_y:.3f}" font-family="Helvetica, Arial, '
               f'sans-serif" font-size="3.5" fill="black">{_xml_escape(_label(target))}</text>')
    out.append(f'<rect x="{L.bar_x:.4f}" y="{L.bar_y:.4f}" width="{L.bar_length:.4f}" '
               'height="2" fill="black"/>')
    out.append(f'<text x="{L.bar_x + L.bar_length + 3:.3f}" y="{L.bar_y + 2:.3f}" '
               'font-family="Helvetica, Arial, sans-serif" font-size="3.5">50 mm</text>')
    out.append("</svg>")
    return "\n".join(out) + "\n"


def _xml_escape(s: str) -> str:
    return s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;").replace('"', "&quot;")


_PT_PER_MM = 72.0 / 25.4


def _pdf_circle(x: float, y: float, r: float, segments: int = 8) -> str:
    """A circle as cubic Bezier arcs (PDF points). With 8 arcs the radial error is 4e-6 r."""
    dt = 2 * math.pi / segments
    k = 4.0 / 3.0 * math.tan(dt / 4.0)
    parts = [f"{x + r:.5f} {y:.5f} m"]
    for s in range(segments):
        a0, a1 = s * dt, (s + 1) * dt
        p1 = (x + r * (math.cos(a0) - k * math.sin(a0)), y + r * (math.sin(a0) + k * math.cos(a0)))
        p2 = (x + r * (math.cos(a1) + k * math.sin(a1)), y + r * (math.sin(a1) - k * math.cos(a1)))
        p3 = (x + r * math.cos(a1), y + r * math.sin(a1))
        parts.append(f"{p1[0]:.5f} {p1[1]:.5f} {p2[0]:.5f} {p2[1]:.5f} {p3[0]:.5f} {p3[1]:.5f} c")
    parts.append("h f")
    return "\n".join(parts)


def _pdf_text(s: str) -> str:
    s = s.encode("latin-1", errors="replace").decode("latin-1")
    return s.replace("\\", "\\\\").replace("(", "\\(").replace(")", "\\)")


def target_pdf(target: Target) -> bytes:
    """A one-page PDF of the target at exact 1:1 scale (a minimal writer, no dependency).

    The page is sized to the target; PDF's y runs up, so page coordinates are flipped.
    """
    L = print_layout(target)
    W, H = L.width * _PT_PER_MM, L.height * _PT_PER_MM
    ops = ["1 g", f"0 0 {W:.4f} {H:.4f} re f"]
    base = (L.label_y - 6.0) * _PT_PER_MM
    if not target.dark_on_light:
        ops += ["0 g", f"0 {H - base:.4f} {W:.4f} {base:.4f} re f", "1 g"]
    else:
        ops.append("0 g")
    for x, y, r in L.circles:
        ops.append(_pdf_circle(x * _PT_PER_MM, H - y * _PT_PER_MM, r * _PT_PER_MM))
    ops.append("0 g")
    ops.append(f"{L.bar_x * _PT_PER_MM:.4f} {H - (L.bar_y + 2) * _PT_PER_MM:.4f} "
               f"{L.bar_length * _PT_PER_MM:.4f} {2 * _PT_PER_MM:.4f} re f")
    fs = 3.5 * _PT_PER_MM
    ops.append(f"BT /F1 {fs:.3f} Tf {L.bar_x * _PT_PER_MM:.3f} {H - L.label_y * _PT_PER_MM:.3f} "
               f"Td ({_pdf_text(_label(target))}) Tj ET")
    ops.append(f"BT /F1 {fs:.3f} Tf {(L.bar_x + L.bar_length + 3) * _PT_PER_MM:.3f} "
               f"{H - (L.bar_y + 2) * _PT_PER_MM:.3f} Td (50 mm) Tj ET")
    content = "\n".join(ops).encode("latin-1")
    objects = [
        b"<< /Type /Catalog /Pages 2 0 R >>",
        b"<< /Type /Pages /Kids [3 0 R] /Count 1 >>",
        (f"<< /Type /Page /Parent 2 0 R /MediaBox [0 0 {W:.4f} {H:.4f}] "
         "/Resources << /Font << /F1 5 0 R >> >> /Contents 4 0 R >>").encode(),
        b"<< /Length " + str(len(content)).encode() + b" >>\nstream\n" + content
        + b"\nendstream",
        b"<< /Type /Font /Subtype /Type1 /BaseFont /Helvetica /Encoding /WinAnsiEncoding >>",
        (f"<< /Title ({_pdf_text(target.name)}) /Producer (circlecal) >>").encode("latin-1"),
    ]
    out = bytearray(b"%PDF-1.4\n%\xe2\xe3\xcf\xd3\n")
    offsets = []
    for n, obj in enumerate(objects, start=1):
        offsets.append(len(out))
        out += f"{n} 0 obj\n".encode() + obj + b"\nendobj\n"
    xref = len(out)
    out += f"xref\n0 {len(objects) + 1}\n0000000000 65535 f \n".encode()
    for off in offsets:
        out += f"{off:010d} 00000 n \n".encode()
    out += (f"trailer\n<< /Size {len(objects) + 1} /Root 1 0 R /Info {len(objects)} 0 R >>\n"
            f"startxref\n{xref}\n%%EOF\n").encode()
    return bytes(out)
