"""Candidate blobs: a local threshold that survives illumination gradients and vignetting.

A pixel is ink when it is darker (or, for light-on-dark targets, lighter) than its local mean
by a margin of a few noise sigmas. The local window is large against the smallest circles but
may be smaller than the largest: a big blob then thresholds as a ring along its edge, whose
outer contour is still the blob's outline, so each blob is the outer contour of a connected
component, filled.

Every component counts, wherever it lies: a board seen in a dark room, or printed with a black
frame, thresholds as a dark ring around the whole target, and every circle lies in that ring's
hole. The contour hierarchy (``RETR_CCOMP``) keeps the outer boundary of each component,
including those inside another's hole; the holes' own boundaries are left out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..conics import ellipse_half_extents
from ..segments import ragged


@dataclass(frozen=True)
class BlobConfig:
    """Settings of :func:`find_blobs` (pixels, grey levels of the input's scale)."""

    min_radius: float = 2.5  # sqrt(a b) of the smallest blob, px
    max_radius: float = 400.0
    window: int | None = None  # local-mean window (odd); None: 1/8 of the smaller image side
    border: int = 2  # blobs closer than this to the image border are clipped: rejected
    min_solidity: float = 0.9  # area / convex-hull area
    max_ellipse_misfit: float = 0.12  # |area / (pi a b) - 1| of the contour's own ellipse
    # the second look at a noisy image (:func:`is_noisy`): the ink mask of the image smoothed
    # by 1 px, and the blurred step along a dark surround opened away
    smooth: bool = False


@dataclass(frozen=True)
class Blob:
    """A candidate blob: its outer contour and the ellipse OpenCV fits to it (pixels)."""

    contour: np.ndarray  # (K, 2) int pixel coordinates
    center: np.ndarray  # (2,) ellipse centre
    axes: np.ndarray  # (2,) semi-axes, a >= b
    angle: float  # radians, direction of the a axis
    area: float


#: Neighbour differences sampled by :func:`noise_sigma`.
_NOISE_SAMPLES = 65_536


def noise_sigma(img: np.ndarray) -> float:
    """Robust noise estimate: MAD of the difference of neighbouring pixels / sqrt(2).

    About 65 000 differences are enough for a robust scale (the MAD's relative standard error
    is then about 0.5 %): rows evenly spaced over the image, every 19th of a megapixel image.
    """
    H, W = img.shape
    step = max(1, int(np.ceil(H * (W - 1) / _NOISE_SAMPLES)))
    rows = img[::step]
    if rows.dtype.kind in "ui" and rows.dtype.itemsize <= 2:
        # integer levels: both medians by counting (one histogram each, no sort), the same
        # values as np.median's
        d = np.diff(rows.astype(np.int32), axis=1).ravel()
        if len(d):
            med2 = _twice_median_of_integers(d)  # 2 x the median, an integer
            return float(1.4826 * 0.5 * _twice_median_of_integers(np.abs(2 * d - med2))
                         / 2.0 / np.sqrt(2.0))
    d = np.diff(rows.astype(np.float64), axis=1).ravel()
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / np.sqrt(2.0))


def _twice_median_of_integers(v: np.ndarray) -> int:
    """Twice the median of integers (the sum of the two middle values of the sorted ones, an
    integer: the median itself can be a half), from their histogram."""
    lo = int(v.min())
    cum = np.cumsum(np.bincount(v - lo))
    n = int(cum[-1])
    below = int(np.searchsorted(cum, (n - 1) // 2, side="right"))  # value of rank (n - 1) // 2
    above = int(np.searchsorted(cum, n // 2, side="right"))
    return below + above + 2 * lo


def find_blobs(img: np.ndarray, dark: bool = True, config: BlobConfig | None = None
               ) -> list[Blob]:
    """Elliptic blobs of ink.

    Parameters
    ----------
    img : (H, W) grey image, any numeric type
    dark : look for dark blobs on a light ground (else light on dark)

    Returns
    -------
    Blobs, largest first; clipped blobs (touching the border), non-convex or non-elliptic
    shapes and shapes outside the radius range are left out.
    """
    cfg = config or BlobConfig()
    grey = _SignedImage(img, dark)
    H, W = img.shape
    win = cfg.window or max(15, (min(H, W) // 8) | 1)
    win |= 1
    # the local mean straight from the input's type: OpenCV sums integer images exactly, and
    # no float copy of the whole image is made; ``local`` is that of the signed image
    mean = cv2.boxFilter(grey.source, cv2.CV_32F, (win, win), borderType=cv2.BORDER_REFLECT)
    noise, spread = _noise_and_range(grey.source)
    margin = max(4.0 * noise, 0.04 * spread, 1e-6)
    mask = _ink_mask(_smoothed(grey.source) if cfg.smooth else grey.source, mean, margin,
                     dark)
    local = mean if dark else -mean
    blobs, large = _blobs_of_mask(grey, mask, local, margin, cfg, np.pi * (win / 4.0) ** 2)
    if large is not None:
        full = grey.full()
        local, mask = _without_large_regions(_smoothed(full) if cfg.smooth else full, local,
                                             large, margin, win, cfg.smooth)
        blobs, _ = _blobs_of_mask(grey, mask, local, margin, cfg, None)
    blobs.sort(key=lambda b: -b.area)
    return blobs


#: Where the noise margin (4 sigma) exceeds this share of the grey range, an image is noisy
#: (:func:`is_noisy`).
NOISY_MARGIN_SHARE = 0.1


def is_noisy(img: np.ndarray) -> bool:
    """Whether an image's noise is large against its grey range (4 sigma over
    :data:`NOISY_MARGIN_SHARE` of its 1st-99th percentile range): a thermal camera's low
    contrast, where a second look with :attr:`BlobConfig.smooth` may find circles whose
    masks the noise tore."""
    noise, spread = _noise_and_range(img)
    return 4.0 * noise > NOISY_MARGIN_SHARE * spread


def _noise_and_range(img: np.ndarray) -> tuple[float, float]:
    """The image's noise sigma (:func:`noise_sigma`) and its grey range, the 1st to 99th
    percentile, from a subsample (the range needs no full resolution)."""
    k = max(4, int(np.sqrt(img.size / 62_500)))
    p1, p99 = _percentiles(img[::k, ::k], (1.0, 99.0))
    return noise_sigma(img), float(p99 - p1)


def _smoothed(img: np.ndarray) -> np.ndarray:
    """The image smoothed by a Gaussian of 1 px for the ink mask (:attr:`BlobConfig.smooth`).

    Where each pixel's noise decides its side of the threshold, a circle's mask is ragged,
    fails the solidity and ellipse tests and is lost, where the smoothed one is whole (white
    noise divided by 2 sqrt(pi), 3.5). Only the blobs come from it; the ellipses are measured
    in the image itself."""
    return cv2.GaussianBlur(img, (5, 5), 1.0)


def _percentiles(values: np.ndarray, q: tuple[float, ...]) -> np.ndarray:
    """``np.percentile(values, q)`` (linear interpolation), by counting for 8- and 16-bit
    grey levels: one histogram and a search of its running count for each rank, not a
    partition of the values (a fifth of the cost at 0.3 MP).

    >>> v = np.array([[3, 9, 1], [200, 7, 7]], np.uint8)
    >>> bool(np.array_equal(_percentiles(v, (1.0, 50.0, 99.0)), np.percentile(v, [1, 50, 99])))
    True
    """
    flat = values.reshape(-1)
    if flat.dtype not in (np.uint8, np.uint16) or not len(flat):
        return np.percentile(flat, q)
    running = np.cumsum(np.bincount(flat))
    n = len(flat)
    quantile = np.asarray(q, float) / 100.0
    # numpy's own virtual index and interpolation (its "linear" method), in its order of
    # operations, so that the values are the same to the last bit
    at = (n - 1) * quantile
    lo = np.floor(at)
    t = at - lo
    lo_rank = np.clip(lo, 0, n - 1).astype(np.intp)
    hi_rank = np.clip(lo + 1, 0, n - 1).astype(np.intp)
    a = np.searchsorted(running, lo_rank, side="right").astype(float)
    b = np.searchsorted(running, hi_rank, side="right").astype(float)
    step = b - a
    return np.where(t >= 0.5, b - step * (1.0 - t), a + step * t)


def _ink_mask(img: np.ndarray, mean: np.ndarray, margin: float, dark: bool) -> np.ndarray:
    """255 where the grey level is beyond its local ``mean`` by the margin towards the ink:
    img < mean - margin for dark ink, img > mean + margin for light.

    For 8-bit images the comparison is made in integers: an integer img is below t exactly
    when it is below ceil(t), and above t when above floor(t); OpenCV's saturating conversion
    of t + 0.5 and t - 0.5 rounds to those (half-way ties aside, where t is an integer to
    float32 precision), without a float copy of the image.
    """
    if img.dtype == np.uint8:
        if dark:
            return cv2.compare(img, cv2.subtract(mean, margin - 0.5, dtype=cv2.CV_8U),
                               cv2.CMP_LT)
        return cv2.compare(img, cv2.add(mean, margin - 0.5, dtype=cv2.CV_8U), cv2.CMP_GT)
    beyond = cv2.subtract(mean, img, dtype=cv2.CV_32F) if dark else \
        cv2.subtract(img, mean, dtype=cv2.CV_32F)
    return cv2.compare(beyond, float(margin), cv2.CMP_GT)


class _SignedImage:
    """The grey image as float32 with ink low (negated for light-on-dark targets), made only
    where it is needed: a patch, or the whole image on the rare path that needs it."""

    def __init__(self, img: np.ndarray, dark: bool):
        # OpenCV's filters and arithmetic take these types as they are; others as float32
        ok = img.dtype in (np.uint8, np.uint16, np.float32)
        self.source = img if ok else img.astype(np.float32)
        self.dark = dark
        self.shape = img.shape

    def patch(self, y: int, x: int, h: int, w: int) -> np.ndarray:
        p = self.source[y:y + h, x:x + w].astype(np.float32)
        return p if self.dark else -p

    def full(self) -> np.ndarray:
        return self.patch(0, 0, *self.shape)


def _blobs_of_mask(f, mask, local, margin, cfg: BlobConfig, large_area: float | None):
    """The elliptic blobs of an ink mask: outer contours of its components (at any depth of
    the hierarchy), joined blobs split, and no blob that holds another.

    A shape whose outline holds another blob's centre is no circle of a target (the dark
    ring of a board's surround or frame can be as elliptic as a circle: its hole holds them
    all).

    Returns the blobs, and (when ``large_area`` is given) a mask of the components of more
    than ``large_area`` pixels that gave no blob (their holes left out), or None if there is
    none. When there is one, the caller thresholds again, and no blobs come with it.
    """
    H, W = f.shape
    contours, hierarchy = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    outer = [] if hierarchy is None else np.flatnonzero(hierarchy[0][:, 3] < 0).tolist()
    fewest = _fewest_points(cfg)

    def found_in(indices: list[int]) -> dict[int, list[Blob]]:
        """The blobs of each contour: itself, or the parts of a shape that is none."""
        out, shapes = {}, []
        for i in indices:
            if len(contours[i]) < fewest:
                out[i] = []  # no blob: most of a real photo's shapes stop here
                continue
            blob, why = _blob_from_contour(contours[i], cfg, W, H)
            out[i] = [blob] if blob is not None else []
            if why == "shape":
                shapes.append(i)
        for i, parts in zip(shapes, _split(f, [contours[i] for i in shapes], local, margin,
                                            cfg, W, H)):
            out[i] = parts
        return out

    def unheld(indices) -> tuple[list[Blob], list[int]]:
        """The blobs of these contours that hold no other's centre, and their contours."""
        blobs = [b for i in indices for b in found[i]]
        origin = [i for i in indices for _ in found[i]]
        kept = _unheld(blobs)
        return ([b for b, k in zip(blobs, kept) if k], [o for o, k in zip(origin, kept) if k])

    found: dict[int, list[Blob]] = {}
    if large_area is not None:
        # Only long outlines bound large regions, and a component gave a blob unless all its
        # blobs hold another blob's centre, which lies in that blob's contour's box. So the
        # large regions are decided from the long outlines and the shapes whose boxes meet
        # their blobs' ellipses' boxes alone: real photos hold thousands of other shapes
        # (texture, JPEG, print), and where a large region is found the blobs are sought
        # again anyway
        big = [i for i in outer if _may_be_large(contours[i], large_area)]
        found = found_in(big)
        reach = np.array([_ellipse_box(b) for i in big for b in found[i]]).reshape(-1, 4)
        rest = [i for i in outer if i not in found and len(contours[i]) >= fewest]
        near = []
        if len(reach) and rest:
            # a blob's centre lies inside its contour's box (widened by half, to be sure)
            x, y, w, h = np.array([cv2.boundingRect(contours[i]) for i in rest]).T[:, :, None]
            meet = ((x - w / 2 <= reach[:, 2]) & (x + 1.5 * w >= reach[:, 0]) &
                    (y - h / 2 <= reach[:, 3]) & (y + 1.5 * h >= reach[:, 1]))
            near = [i for i, m in zip(rest, meet.any(axis=1).tolist()) if m]
        own = _unheld_contours(found, big, near, found_in)
        large = _large_regions(contours, hierarchy, big, own, large_area, H, W)
        if large is not None:
            return [], large
    found.update(found_in([i for i in outer if i not in found]))
    blobs, origin = unheld(outer)
    if large_area is None:
        return blobs, None
    return blobs, _large_regions(contours, hierarchy, outer, set(origin), large_area, H, W)


def _unheld_contours(found: dict, big: list[int], near: list[int], found_in) -> set[int]:
    """The long outlines among ``big`` (contour indices, their blobs in ``found``) that gave a
    blob holding no other blob's centre, measuring the ``near`` shapes (``found_in``; their
    blobs added to ``found``) one at a time, only until every big blob is held: one blob inside is
    enough to hold it, and a dark room's band around the board is an elliptic outline whose
    box holds all the board's shapes (measuring all of them cost 4 ms per image there, only
    to find the board's circles again from the next mask)."""
    blobs = [b for i in big for b in found[i]]
    origin = [i for i in big for _ in found[i]]
    held = np.logical_not(_unheld(blobs))
    for i in near:
        if held.all():
            break
        found[i] = found_in([i])[i]
        centers = [b.center for b in found[i]]
        for k in np.flatnonzero(~held).tolist():
            held[k] = _holds_any(blobs[k], centers)
    return {o for o, h in zip(origin, held.tolist()) if not h}


def _holds_any(blob: Blob, centers: list[np.ndarray]) -> bool:
    """Whether any of the points ``centers`` (pixels) lies inside ``blob``'s ellipse."""
    if not centers:
        return False
    return bool(np.any(_inside_ellipse(np.asarray(centers, float) - blob.center,
                                       math.cos(blob.angle), math.sin(blob.angle),
                                       blob.axes[0], blob.axes[1])))


def _inside_ellipse(d: np.ndarray, c, s, a, b) -> np.ndarray:
    """Whether offsets ``d`` ((N, 2) px from an ellipse's centre) lie inside the ellipse of
    semi-axes ``a``, ``b`` whose a axis has the direction ``(c, s)`` (scalars, or one per
    offset)."""
    u = (c * d[:, 0] + s * d[:, 1]) / a
    v = (-s * d[:, 0] + c * d[:, 1]) / b
    return u * u + v * v < 1.0


def _ellipse_box(blob: Blob) -> tuple[float, float, float, float]:
    """The box (x0, y0, x1, y1) of a blob's ellipse (pixels)."""
    (cx, cy), (a, b) = blob.center, blob.axes
    hx, hy = ellipse_half_extents(a, b, blob.angle)
    return cx - hx, cy - hy, cx + hx, cy + hy



def _unheld(blobs: list[Blob]) -> list[bool]:
    """Which blobs hold no other blob's centre inside their ellipse.

    A centre inside an ellipse lies within its major semi-axis of the ellipse's centre, so
    only the pairs that close in x are tested (from the blobs sorted by x): a few per blob in
    a grid, where all pairs would grow with the square of a cluttered photo's blobs."""
    if len(blobs) < 2:
        return [True] * len(blobs)
    centers = np.array([b.center for b in blobs])
    axes = np.array([b.axes for b in blobs])
    ang = np.array([b.angle for b in blobs])
    order = np.argsort(centers[:, 0], kind="stable")
    xs = centers[order, 0]
    a = axes[:, 0]
    lo = np.searchsorted(xs, centers[:, 0] - a, side="left")
    hi = np.searchsorted(xs, centers[:, 0] + a, side="right")
    holder, k = ragged(hi - lo)
    held = order.take(lo.take(holder) + k)
    pair = held != holder
    holder, held = holder[pair], held[pair]
    d = centers.take(held, axis=0) - centers.take(holder, axis=0)
    inside = _inside_ellipse(d, np.cos(ang).take(holder), np.sin(ang).take(holder),
                             a.take(holder), axes[:, 1].take(holder))
    holds = np.bincount(holder, inside, len(blobs)) > 0
    return (~holds).tolist()


def _may_be_large(contour: np.ndarray, large_area: float) -> bool:
    """Whether an outer contour may bound a region of more than ``large_area`` pixels: a
    region that large has a long outline (at least the circumference of a disk of that area,
    which is above 3.5 sqrt(area) points)."""
    return len(contour) >= 4 * np.sqrt(large_area)


def _large_regions(contours, hierarchy, outer, own: set, large_area: float, H: int, W: int):
    """A 0/1 mask of the components of more than ``large_area`` pixels (their holes left
    out) that gave no blob (``own``: the contours that did), or None if there is none."""
    large = None
    h = hierarchy[0] if hierarchy is not None else np.zeros((0, 4), int)
    for i in outer:
        if i in own or not _may_be_large(contours[i], large_area):
            continue  # most contours stop here
        area = cv2.contourArea(contours[i])
        child = h[i, 2]
        while child >= 0:  # minus its holes (RETR_CCOMP: the second level)
            area -= cv2.contourArea(contours[child])
            child = h[child, 0]
        if area > large_area:
            if large is None:
                large = np.zeros((H, W), np.uint8)
            cv2.drawContours(large, contours, int(i), 1, thickness=-1, hierarchy=hierarchy,
                             maxLevel=1)
    return large


def _without_large_regions(f, local, large, margin, win: int, second_look: bool = False):
    """The local mean and the ink mask again, with large dark regions left out of the mean.

    A dark room around the board, a printed frame or a dark table pulls the local mean down
    beside it: at low contrast a circle near the board's corner is then no darker than the
    mean, and is lost. Components of the first mask larger than a disk of a quarter window's
    radius that are not blobs are such regions (``large``, a 0/1 mask); the mean is
    recomputed over the other pixels (a masked box filter), and the regions themselves are no
    ink.
    """
    region = cv2.dilate(large, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5)))
    keep = cv2.compare(region, 0, cv2.CMP_EQ)  # 255 where a pixel counts in the mean
    if second_look:
        # Only the band of such a region next to the board is ink by the first mask (where
        # the window reaches enough paper to lift the mean above it); the dark beyond it
        # still pulls the mean down within half a window of the board's edge. So every pixel
        # within half a window of the region and as dark as it is left out of the mean too
        # (the circles' ink there as well: the mean is then the paper's). The blurred step
        # from the region to the paper is then ink too, and is opened away below: both only
        # on the second look at a noisy image, since the opening can notch a circle close to
        # a printed frame
        sample = f[::3, ::3][large[::3, ::3] > 0]  # (its grey level: a third of its pixels)
        level = float(np.percentile(sample if len(sample) else f[large > 0], 95)) + margin
        # (a square, as the mean's window is: OpenCV dilates by a rectangle in 1-D passes)
        reach = cv2.dilate(region, np.ones((win // 2 | 1, win // 2 | 1), np.uint8))
        keep = cv2.compare(cv2.bitwise_and(reach, cv2.compare(f, level, cv2.CMP_LT)), 0,
                           cv2.CMP_EQ)
    # (OpenCV's arithmetic throughout: numpy's temporaries of the whole image cost twice as
    # much; the box sums of the 0/255 mask and of the kept grey levels are exact in float32)
    num = cv2.boxFilter(cv2.bitwise_and(f, f, mask=keep), -1, (win, win),
                        borderType=cv2.BORDER_REFLECT, normalize=False)
    den = cv2.boxFilter(keep, cv2.CV_32F, (win, win), borderType=cv2.BORDER_REFLECT,
                        normalize=False)
    masked = cv2.divide(num, den, scale=255.0)
    np.copyto(masked, local, where=den <= 255.0 * 0.05 * win * win)
    mask = cv2.bitwise_and(cv2.compare(f, cv2.subtract(masked, margin), cv2.CMP_LT),
                           cv2.compare(region, 0, cv2.CMP_EQ)) & np.uint8(1)
    if not second_look:
        return masked, mask
    # the blurred step from the region to the paper, darker than the paper's mean, is a line
    # a pixel or two wide along the region's edge that joins the circles beside it into one
    # shape: an opening by 3x3 removes such lines
    return masked, cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))


#: Fewer contour points than this make no blob (the first test of :func:`_blob_from_contour`).
_MIN_CONTOUR_POINTS = 6


def _fewest_points(cfg: BlobConfig) -> int:
    """Fewer points than this make a contour too small for a blob of ``cfg.min_radius``,
    before any of OpenCV's measures: a closed chain of n 8-connected steps is at most n sqrt(2)
    long, and encloses at most (n sqrt(2))^2 / (4 pi) (the isoperimetric inequality), under
    pi r^2 for n < sqrt(2) pi r (11 points for 2.5 px). Most of a real photo's texture stops
    here, a Python call earlier."""
    return max(_MIN_CONTOUR_POINTS, int(np.floor(np.sqrt(2.0) * np.pi * cfg.min_radius)))


def _blob_sized(area: float, cfg: BlobConfig) -> bool:
    """Whether a contour's area (px^2) is that of a blob between ``cfg``'s radii."""
    return np.pi * cfg.min_radius**2 <= area <= np.pi * cfg.max_radius**2


def _blob_from_contour(c: np.ndarray, cfg: BlobConfig, W: int, H: int,
                       offset=(0, 0)) -> tuple[Blob | None, str]:
    """The blob of one outer contour, or None with the reason: "size", "border" or "shape"."""
    if len(c) < _MIN_CONTOUR_POINTS:
        return None, "size"
    area = cv2.contourArea(c)
    if not _blob_sized(area, cfg):
        return None, "size"
    x, y, w, h = cv2.boundingRect(c)
    x, y = x + offset[0], y + offset[1]
    if x < cfg.border or y < cfg.border or x + w > W - cfg.border or y + h > H - cfg.border:
        return None, "border"
    hull = cv2.convexHull(c)
    if area < cfg.min_solidity * cv2.contourArea(hull):
        return None, "shape"
    (cx, cy), (d1, d2), ang = cv2.fitEllipseDirect(c)
    a, b = 0.5 * max(d1, d2), 0.5 * min(d1, d2)
    if b <= 0 or abs(area / (np.pi * a * b) - 1.0) > cfg.max_ellipse_misfit:
        return None, "shape"
    # (plain floats: this runs per contour, where numpy's scalar calls cost more than the sums)
    theta = math.radians(ang) + (0.0 if d1 >= d2 else math.pi / 2)
    points = c.reshape(-1, 2) if offset == (0, 0) else c.reshape(-1, 2) + np.asarray(offset)
    return Blob(points, np.array([cx + offset[0], cy + offset[1]]), np.array([a, b]),
                math.atan2(math.sin(theta), math.cos(theta)), float(area)), ""


def _group_percentiles(values: np.ndarray, group: np.ndarray, count: int, q: float
                       ) -> np.ndarray:
    """``np.percentile(values[group == k], q)`` for every k < ``count`` (linear: the same value
    and type; 0 for an empty group), from one sort of (group, value).

    >>> v = np.array([3.0, 1.0, 4.0, 1.5, 9.0, 2.6], np.float32)
    >>> g = np.array([0, 0, 0, 1, 1, 1])
    >>> bool(_group_percentiles(v, g, 2, 5.0)[1] == np.percentile(v[3:], 5.0))
    True
    """
    n = np.bincount(group, minlength=count)
    if not len(values):
        return np.zeros(count, values.dtype)
    if values.dtype == np.float32:
        # one integer sort: the float32 bits in their order as unsigned 32 bits
        bits = values.view(np.int32).astype(np.int64)
        order = np.argsort((group.astype(np.int64) << 32) |
                           np.where(bits >= 0, bits + (1 << 31), -bits - 1))
    else:
        order = np.lexsort((values, group))
    v = values.take(order)
    first = np.concatenate([[0], np.cumsum(n)[:-1]])
    pos = q / 100.0 * np.maximum(n - 1, 0)
    lo = np.floor(pos).astype(int)
    hi = np.minimum(lo + 1, np.maximum(n - 1, 0))
    has = n > 0
    a = np.where(has, v.take(np.where(has, first + lo, 0)), 0).astype(v.dtype)
    b = np.where(has, v.take(np.where(has, first + hi, 0)), 0).astype(v.dtype)
    t, d = pos - lo, b - a
    # numpy's own lerp, both halves, in the values' type
    return np.where(t < 0.5, a + d * t.astype(v.dtype), b - d * (1 - t).astype(v.dtype))


#: Thresholds tried inside a component that is not one ellipse, as fractions of the way from
#: its ink level to the local mean (stricter thresholds separate blobs joined by blur).
SPLIT_LEVELS = (0.5, 0.3)


def _split(f, contours: list[np.ndarray], local, margin, cfg: BlobConfig, W: int, H: int
           ) -> list[list[Blob]]:
    """Ellipses inside components that are not one: two circles joined by blur at an oblique
    view, or a circle touching a frame or another shape.

    Each component's pixels are thresholded again nearer its own ink level (its 5th
    percentile), as a blob detector at several thresholds does; the parts that pass the shape
    tests are blobs. All components are handled at once, each a tile of one atlas image
    (packed in shelves, a pixel of background around each), so that every threshold is one
    pass of numpy and one ``findContours``.

    Returns the blobs found in each component (in ``findContours``' order within it).
    """
    out: list[list[Blob]] = [[] for _ in contours]
    fewest = _fewest_points(cfg)
    boxes = [cv2.boundingRect(c) for c in contours]
    fit = [k for k, (_, _, w, h) in enumerate(boxes)
           if w * h <= 4 * np.pi * cfg.max_radius**2 and min(w, h) >= 2 * cfg.min_radius]
    if not fit:
        return out
    # shelves: tiles by decreasing height, left to right, each shelf as tall as its first
    fit.sort(key=lambda k: -boxes[k][3])
    width = max(256, max(boxes[k][2] for k in fit) + 2)
    place, x, top, shelf = {}, 0, 0, boxes[fit[0]][3] + 2
    for k in fit:
        w, h = boxes[k][2] + 2, boxes[k][3] + 2
        if x + w > width:
            x, top, shelf = 0, top + shelf, h
        place[k] = (x + 1, top + 1)  # the component's origin in the atlas
        x += w
    rows = top + shelf
    tile = np.full((rows, width), -1, np.int32)
    own = np.zeros((rows, width), np.uint8)
    patch = np.zeros((rows, width), np.float32)
    ref = np.zeros((rows, width), np.float32)
    for k in fit:
        (x, y, w, h), (ox, oy) = boxes[k], place[k]
        tile[oy:oy + h, ox:ox + w] = k
        patch[oy:oy + h, ox:ox + w] = f.patch(y, x, h, w)
        ref[oy:oy + h, ox:ox + w] = local[y:y + h, x:x + w]
    shift = {k: np.array([place[k][0] - boxes[k][0], place[k][1] - boxes[k][1]], np.int32)
             for k in fit}
    cv2.drawContours(own, [contours[k] + shift[k] for k in fit], -1, 1, thickness=-1)
    # each component's ink level: the 5th percentile of its pixels
    inside = np.flatnonzero(own.reshape(-1))
    ink = _group_percentiles(patch.reshape(-1).take(inside), tile.reshape(-1).take(inside),
                             len(contours), 5.0)
    ink_px = np.append(ink.astype(np.float32), np.float32(0)).take(tile)  # -1: background
    todo = np.zeros(len(contours) + 1, bool)
    todo[fit] = True
    for frac in SPLIT_LEVELS:
        level = ink_px + np.float32(frac) * (ref - ink_px)
        sub = ((patch < level) & (patch < ref - np.float32(margin)) & (own > 0) &
               todo.take(tile)).astype(np.uint8)
        cs, _ = cv2.findContours(sub, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        # (findContours' order within a tile is its order in the tile alone)
        for c in cs:
            if len(c) < fewest or not _blob_sized(cv2.contourArea(c), cfg):
                continue  # no blob (the area is the shifted contour's): most pieces stop here
            k = int(tile[c[0, 0, 1], c[0, 0, 0]])
            # in the component's own box, as the shape tests and OpenCV's fit saw it alone
            blob = _blob_from_contour(c - np.array(place[k], np.int32), cfg, W, H,
                                      boxes[k][:2])[0]
            if blob is not None:
                out[k].append(blob)
        for k in fit:
            todo[k] = todo[k] and not out[k]
        if not todo.any():
            break
    return out
