"""What a real photo has around the circles: the board's edge, a printed frame, a dark room, a
bright rim, clutter and a second target.

These are the scenes that break detectors (a board in a dark surround, a black border, glare
at a backlit panel's edge, text and other dark shapes beside the dots). They are rendered as a
*background layer*: a reflectance map on the target plane, evaluated through the lens at S x S
samples per pixel and blurred by the PSF. The circles' exact coverage is added on top, which is
exact as long as the layer is the plain ground everywhere under a circle (checked): the scene's
reflectance is then ``layer(x) + (circle level - ground) * coverage(x)``, and the PSF is linear.
The ground truth of the circles is therefore unchanged by any surroundings.

>>> from circlecal.targets import load_target
>>> s = framed_board(load_target("cumcm2008"), margin_mm=20, frame_mm=5, rim_mm=4)
>>> [round(v) for v in s.board]
[-82, -82, 82, 82]
>>> pts = np.array([[0.0, 0.0], [-80.0, 0.0], [-84.0, 0.0], [500.0, 0.0]])
>>> s.level_at(pts, ground=220, ink=30).tolist()  # paper, frame, rim, the dark room
[220.0, 30.0, 255.0, 15.0]
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ..camera import CameraModel
from ..errors import InputError
from ..targets import Target

SHAPE_KINDS = ("rect", "ellipse")
#: Pixel spacing of the grid on which the layer's plane points are solved through the lens.
GRID_STEP = 4


@dataclass(frozen=True)
class Shape:
    """A clutter shape printed on the target plane.

    Attributes
    ----------
    kind : "rect" or "ellipse"
    center : (x, y), mm, target frame
    size : (w, h), mm: full side lengths, or the ellipse's two diameters
    angle_deg : rotation of the w side from the target's +x axis, degrees
    level : grey level (8-bit scale)
    """

    kind: str
    center: tuple[float, float]
    size: tuple[float, float]
    angle_deg: float
    level: float

    def __post_init__(self) -> None:
        if self.kind not in SHAPE_KINDS:
            raise InputError(f"clutter shape kind must be one of {', '.join(SHAPE_KINDS)}")
        if not np.all(np.isfinite([*self.center, *self.size, self.angle_deg, self.level])):
            raise InputError("clutter shapes must be finite")
        if min(self.size) <= 0:
            raise InputError("clutter shapes must have positive size")

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """Inside test for (N, 2) target-plane points, mm."""
        c, s = np.cos(np.radians(self.angle_deg)), np.sin(np.radians(self.angle_deg))
        d = xy - np.asarray(self.center)
        u = (c * d[:, 0] + s * d[:, 1]) / (0.5 * self.size[0])
        v = (-s * d[:, 0] + c * d[:, 1]) / (0.5 * self.size[1])
        if self.kind == "rect":
            return (np.abs(u) <= 1) & (np.abs(v) <= 1)
        return u * u + v * v <= 1

    def distance_bound(self, xy: np.ndarray) -> np.ndarray:
        """A lower bound on the distance (mm) from points to the shape (its circumcircle)."""
        return np.linalg.norm(xy - np.asarray(self.center), axis=1) - 0.5 * np.hypot(*self.size)


@dataclass(frozen=True)
class Surroundings:
    """The scene around the circles, on the target plane (mm, target frame).

    Attributes
    ----------
    board : (x0, y0, x1, y1) extent of the board, mm; None: the ground extends everywhere
    surround : grey level beyond the board (a dark room, a black table)
    frame_mm : width of a printed frame along the inside of the board's edge, mm (0: none)
    frame_level : its grey level; None: the target's ink level
    rim_mm : width of a band just outside the board, mm (0: none), e.g. the glare at a
        backlit panel's edge or a light mount
    rim_level : its grey level
    clutter : shapes printed on the plane (text, marks, a second target)
    """

    board: tuple[float, float, float, float] | None = None
    surround: float = 15.0
    frame_mm: float = 0.0
    frame_level: float | None = None
    rim_mm: float = 0.0
    rim_level: float = 255.0
    clutter: tuple[Shape, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        vals = [self.surround, self.frame_mm, self.rim_mm, self.rim_level]
        if self.board is not None:
            vals += list(self.board)
        if self.frame_level is not None:
            vals.append(self.frame_level)
        if not np.all(np.isfinite(vals)):
            raise InputError("surroundings must be finite")
        if self.frame_mm < 0 or self.rim_mm < 0:
            raise InputError("frame and rim widths must be >= 0")
        if self.board is not None and not (self.board[0] < self.board[2]
                                           and self.board[1] < self.board[3]):
            raise InputError("the board extent must be (x0, y0, x1, y1) with x0 < x1, y0 < y1")

    def level_at(self, xy: np.ndarray, ground: float, ink: float) -> np.ndarray:
        """Grey level of the layer at (N, 2) target-plane points (NaN points: the surround).

        ``ground`` is the level under the circles (the paper of a dark-on-light target).
        """
        xy = np.asarray(xy, float).reshape(-1, 2)
        out = np.full(len(xy), float(ground))
        x, y = xy[:, 0], xy[:, 1]
        ok = np.isfinite(x) & np.isfinite(y)
        if self.clutter and len(xy):
            safe = np.where(ok[:, None], xy, 0.0)
            # the layer is evaluated in bands of image rows: a shape whose circumcircle misses
            # the bounding box of the band's points changes none of them, and is not tested
            # (fmin/fmax skip NaN; an all-NaN band gives NaN bounds, and nothing is skipped)
            lo = np.array([np.fmin.reduce(x), np.fmin.reduce(y)])
            hi = np.array([np.fmax.reduce(x), np.fmax.reduce(y)])
            for shape in self.clutter:
                c, reach = np.asarray(shape.center), 0.5 * float(np.hypot(*shape.size))
                if np.any(c + reach < lo) or np.any(c - reach > hi):
                    continue
                out[ok & shape.contains(safe)] = shape.level
        if self.board is not None:
            x0, y0, x1, y1 = self.board
            with np.errstate(invalid="ignore"):
                inside = ok & (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
                edge_dist = np.minimum.reduce([x - x0, x1 - x, y - y0, y1 - y])
                # beyond the board: the distance outside its rectangle
                out_dist = np.hypot(np.maximum(np.maximum(x0 - x, x - x1), 0),
                                    np.maximum(np.maximum(y0 - y, y - y1), 0))
            if self.frame_mm > 0:
                level = ink if self.frame_level is None else self.frame_level
                out[inside & (edge_dist < self.frame_mm)] = level
            rim = ok & ~inside & (out_dist < self.rim_mm)
            out[rim] = self.rim_level
            out[~inside & ~rim] = self.surround
        else:
            out[~ok] = self.surround
        return out

    def check_clear_of(self, target: Target, ground: float, ink: float) -> None:
        """Refuse a layer that is not the plain ground under every circle (the rendering's
        exactness needs it)."""
        rho = np.sqrt(np.linspace(0.0, 1.0, 9))
        ang = np.linspace(0.0, 2 * np.pi, 48, endpoint=False)
        disk = np.stack([np.outer(rho, np.cos(ang)).ravel(),
                         np.outer(rho, np.sin(ang)).ravel()], axis=1)
        pts = (target.centers[:, None, :] + target.radii[:, None, None] * 1.02 * disk[None]
               ).reshape(-1, 2)
        if np.any(self.level_at(pts, ground, ink) != ground):
            raise InputError("the surroundings overlap a circle of the target (board edge, "
                             "frame, rim or clutter under a circle)")


def render_layer(surroundings: Surroundings, camera: CameraModel, R, t, ground: float,
                 ink: float, psf_sigma: float, supersample: int = 4) -> np.ndarray:
    """The background layer as an image (H, W) of grey levels, area-sampled and PSF-blurred.

    The plane points are solved exactly (through the lens) on a grid of every ``GRID_STEP``-th
    pixel corner and interpolated bilinearly to S x S samples per pixel (``cv2.remap``), the
    samples' levels averaged per pixel: the layer is not ground truth, and the map is smooth at
    that scale.

    Parameters
    ----------
    surroundings : the scene on the target plane
    camera, R, t : the camera and the pose (``X_cam = R X_target + t``, mm)
    ground, ink : the level under the circles and the target's ink level
    psf_sigma : Gaussian PSF sigma, px (a sampled Gaussian)
    supersample : samples per pixel side
    """
    from .render import pixels_to_plane

    H, W = camera.height, camera.width
    S = int(supersample)
    G = GRID_STEP
    xs = np.arange(0, W + G, G) - 0.5
    ys = np.arange(0, H + G, G) - 0.5
    gx, gy = np.meshgrid(xs, ys)
    P, _ = pixels_to_plane(camera, R, t, np.stack([gx.ravel(), gy.ravel()], axis=1))
    # NaN (no ray, or a ray that misses the plane) is carried through the interpolation:
    # such samples are the surround
    P = P.reshape(len(ys), len(xs), 2).astype(np.float32)
    # grid index of the sample at pixel x + (k + 0.5) / S - 0.5 is (x + (k + 0.5) / S) / G
    out = np.empty((H, W))
    step = max(1, (1 << 20) // (W * S * S))
    map_x = ((np.arange(W * S) + 0.5) / (S * G)).astype(np.float32)
    for r0 in range(0, H, step):
        r1 = min(H, r0 + step)
        map_y = ((np.arange(r0 * S, r1 * S) + 0.5) / (S * G)).astype(np.float32)
        mx, my = np.meshgrid(map_x, map_y)
        samples = cv2.remap(P, mx, my, cv2.INTER_LINEAR)
        lv = surroundings.level_at(samples.reshape(-1, 2).astype(np.float64), ground, ink)
        lv = lv.reshape(r1 - r0, S, W, S)
        out[r0:r1] = lv.mean(axis=(1, 3))
    if psf_sigma > 0:
        out = cv2.GaussianBlur(out, (0, 0), psf_sigma, borderType=cv2.BORDER_REPLICATE)
    return out


# ---------------------------------------------------------------------- scene builders
def target_extent(target: Target) -> tuple[float, float, float, float]:
    """The bounding box of the target's circles, mm."""
    lo = (target.centers - target.radii[:, None]).min(axis=0)
    hi = (target.centers + target.radii[:, None]).max(axis=0)
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def framed_board(target: Target, margin_mm: float, frame_mm: float = 0.0, rim_mm: float = 0.0,
                 surround: float = 15.0, rim_level: float = 255.0,
                 clutter: tuple[Shape, ...] = ()) -> Surroundings:
    """A board that ends ``margin_mm`` beyond the circles' bounding box, in a dark surround,
    optionally with a printed frame inside its edge and a bright rim outside it."""
    x0, y0, x1, y1 = target_extent(target)
    m = float(margin_mm)
    return Surroundings((x0 - m, y0 - m, x1 + m, y1 + m), surround, frame_mm, None, rim_mm,
                        rim_level, tuple(clutter))


def random_clutter(target: Target, rng: np.random.Generator, count: int,
                   region: tuple[float, float, float, float], level: float = 30.0,
                   clearance_mm: float | None = None) -> tuple[Shape, ...]:
    """Random dark rectangles, bars (text-like strokes) and ellipses in a region of the plane,
    each at least ``clearance_mm`` (default: one circle radius) from every circle's edge.

    Ellipses have an aspect ratio of at least 1.6 or a size unlike the circles', so they are
    distractors of circle shape that no identification should take for a target circle.
    """
    clear = float(np.max(target.radii)) if clearance_mm is None else float(clearance_mm)
    rmax = float(np.max(target.radii))
    x0, y0, x1, y1 = region
    shapes: list[Shape] = []
    tries = 0
    while len(shapes) < count and tries < 200 * max(count, 1):
        tries += 1
        kind = rng.choice(["rect", "bar", "ellipse"])
        if kind == "bar":  # a stroke of text
            size = (float(rng.uniform(0.3, 1.2) * rmax), float(rng.uniform(0.08, 0.2) * rmax))
            kind = "rect"
        elif kind == "rect":
            size = tuple(float(v) for v in rng.uniform(0.4, 2.5, 2) * rmax)
        else:
            d = float(rng.uniform(0.5, 3.0) * rmax)
            size = (d, d / float(rng.uniform(1.6, 3.0)))
        c = (float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1)))
        s = Shape(str(kind), c, size, float(rng.uniform(0, 180)), level)
        gap = s.distance_bound(target.centers) - target.radii
        if np.all(gap > clear):
            shapes.append(s)
    return tuple(shapes)


def second_target(target: Target, offset_mm: tuple[float, float], scale: float = 1.0,
                  level: float = 30.0) -> tuple[Shape, ...]:
    """The circles of a copy of ``target`` (scaled, shifted) as clutter: a second target in
    view, which must not be mistaken for the first."""
    return tuple(Shape("ellipse", (float(scale * x + offset_mm[0]),
                                   float(scale * y + offset_mm[1])),
                       (2 * scale * float(r), 2 * scale * float(r)), 0.0, level)
                 for (x, y), r in zip(target.centers, target.radii))


def disks(centers_mm, radii_mm, level: float = 30.0) -> tuple[Shape, ...]:
    """Dark disks of given radii at given places on the target plane, as clutter.

    Parameters
    ----------
    centers_mm : (N, 2) disk centres, mm, target frame
    radii_mm : (N,) or a scalar, disk radii, mm
    level : grey level (8-bit scale) of every disk

    Returns
    -------
    tuple of N ``Shape("ellipse", ...)`` with equal diameters: circles the renderer draws in
    its background layer (no ground truth; they are what a detector must not take for the
    target's circles, or must, when they are the target's size).

    >>> [s.size for s in disks([[0.0, 0.0], [30.0, 0.0]], [5.0, 18.0])]
    [(10.0, 10.0), (36.0, 36.0)]
    """
    c = np.asarray(centers_mm, float).reshape(-1, 2)
    r = np.broadcast_to(np.asarray(radii_mm, float), (len(c),))
    return tuple(Shape("ellipse", (float(x), float(y)), (2 * float(d), 2 * float(d)), 0.0,
                       float(level)) for (x, y), d in zip(c, r))


def scattered_disks(target: Target, rng: np.random.Generator, radii_mm,
                    region: tuple[float, float, float, float], clearance_mm: float,
                    level: float = 30.0, exclude: tuple[float, float, float, float] | None = None,
                    among: tuple[Shape, ...] = (), tries: int = 400) -> tuple[Shape, ...]:
    """Disks of the given radii placed at random in a region of the plane, each at least
    ``clearance_mm`` from every circle's edge, from the shapes ``among`` and from every disk
    placed before it.

    Parameters
    ----------
    target : the target whose circles the disks keep clear of
    rng : the random generator (the placement is reproducible from its seed)
    radii_mm : (N,) the disks' radii, mm, placed in this order (largest first fits best)
    region : (x0, y0, x1, y1), mm, target frame: where a disk's *centre* may go
    clearance_mm : the smallest gap between two edges (a disk's and a circle's, or two
        disks'), mm: below a few pixels the blobs of a detector join
    level : grey level of the disks
    exclude : (x0, y0, x1, y1), mm, or None: a box no disk's centre may fall in (disks
        *beside* the target: its outline)
    among : shapes already on the plane (e.g. disks placed by an earlier call), kept clear of
        by their circumcircles
    tries : random positions drawn per disk before it is left out

    Returns
    -------
    The disks placed (:func:`disks`); a disk for which no clear position was drawn is left
    out, so the count may be below N.
    """
    x0, y0, x1, y1 = region
    # the target's circles, the shapes given and the disks already placed are obstacles
    # alike: a new disk of radius r at c is clear of an obstacle (p, q) when
    # |c - p| - r - q >= clearance (an ellipse's circumcircle: its major semi-axis; a
    # rectangle's: half its diagonal)
    obst_c = np.vstack([target.centers, np.array([s.center for s in among]).reshape(-1, 2)])
    obst_r = np.concatenate([target.radii, [0.5 * (max(s.size) if s.kind == "ellipse"
                                                   else float(np.hypot(*s.size)))
                                            for s in among]])
    placed_c: list[np.ndarray] = []
    placed_r: list[float] = []
    for r in np.asarray(radii_mm, float).ravel():
        c = np.column_stack([rng.uniform(x0, x1, tries), rng.uniform(y0, y1, tries)])
        gap = np.linalg.norm(c[:, None] - obst_c[None], axis=2) - r - obst_r[None]
        ok = gap.min(axis=1) >= clearance_mm
        if exclude is not None:
            ok &= ~((c[:, 0] >= exclude[0]) & (c[:, 0] <= exclude[2])
                    & (c[:, 1] >= exclude[1]) & (c[:, 1] <= exclude[3]))
        hit = np.flatnonzero(ok)
        if not len(hit):
            continue
        placed_c.append(c[hit[0]])
        placed_r.append(float(r))
        obst_c = np.vstack([obst_c, c[hit[0]]])
        obst_r = np.append(obst_r, r)
    return disks(np.array(placed_c).reshape(-1, 2), placed_r, level)
