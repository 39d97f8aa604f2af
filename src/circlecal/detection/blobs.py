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

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class BlobConfig:
    """Settings of :func:`find_blobs` (pixels, grey levels of the input's scale)."""

    min_radius: float = 2.5  # sqrt(a b) of the smallest blob, px
    max_radius: float = 400.0
    window: int | None = None  # local-mean window (odd); None: 1/8 of the smaller image side
    border: int = 2  # blobs closer than this to the image border are clipped: rejected
    min_solidity: float = 0.9  # area / convex-hull area
    max_ellipse_misfit: float = 0.12  # |area / (pi a b) - 1| of the contour's own ellipse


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
    d = np.diff(img[::step].astype(np.float64), axis=1).ravel()
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / np.sqrt(2.0))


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
    k = max(4, int(np.sqrt(img.size / 62_500)))  # the grey range needs no full resolution
    p1, p99 = np.percentile(grey.source[::k, ::k], [1, 99])
    spread = float(p99 - p1)
    margin = max(4.0 * noise_sigma(grey.source), 0.04 * spread, 1e-6)
    mask = _ink_mask(grey.source, mean, margin, dark)
    local = mean if dark else -mean
    blobs, large = _blobs_of_mask(grey, mask, local, margin, cfg, np.pi * (win / 4.0) ** 2)
    if large is not None:
        local, mask = _without_large_regions(grey.full(), local, large, margin, win)
        blobs, _ = _blobs_of_mask(grey, mask, local, margin, cfg, None)
    blobs.sort(key=lambda b: -b.area)
    return blobs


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
    none. When there is one, the caller thresholds again, and the blobs returned with it are
    only those found before it was (small shapes are not split).
    """
    H, W = f.shape
    contours, hierarchy = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    blobs, origin = [], []
    outer = [] if hierarchy is None else np.flatnonzero(hierarchy[0][:, 3] < 0)
    # shapes that cannot be large regions are split only once no large region was found (real
    # photos hold hundreds of such shapes: JPEG texture, print, clutter)
    deferred = []
    for i in outer:
        c = contours[i]
        blob, why = _blob_from_contour(c, cfg, W, H)
        if blob is not None:
            blobs.append(blob)
            origin.append(i)
        elif why == "shape":
            if large_area is not None and not _may_be_large(c, large_area):
                deferred.append(i)
                continue
            found = _split(f, c, local, margin, cfg, W, H)
            blobs.extend(found)
            origin.extend([i] * len(found))
    if large_area is not None and deferred:
        # More blobs only drop more holders, and the deferred ones come from no large
        # component: unless a large component's blob survives without them, the large
        # regions are those decided without them
        own = {o for o, k in zip(origin, _unheld(blobs)) if k}
        if not any(_may_be_large(contours[i], large_area) for i in own):
            large = _large_regions(contours, hierarchy, outer, own, large_area, H, W)
            if large is not None:
                return blobs, large
    for i in deferred:
        found = _split(f, contours[i], local, margin, cfg, W, H)
        blobs.extend(found)
        origin.extend([i] * len(found))
    kept = _unheld(blobs)
    blobs = [b for b, k in zip(blobs, kept) if k]
    origin = [o for o, k in zip(origin, kept) if k]
    if large_area is None:
        return blobs, None
    return blobs, _large_regions(contours, hierarchy, outer, set(origin), large_area, H, W)


def _unheld(blobs: list[Blob]) -> list[bool]:
    """Which blobs hold no other blob's centre inside their ellipse."""
    if len(blobs) < 2:
        return [True] * len(blobs)
    centers = np.array([b.center for b in blobs])
    axes = np.array([b.axes for b in blobs])
    ang = np.array([b.angle for b in blobs])
    d = centers[None, :, :] - centers[:, None, :]  # [holder, held]
    c, s = np.cos(ang)[:, None], np.sin(ang)[:, None]
    u = (c * d[..., 0] + s * d[..., 1]) / axes[:, :1]
    v = (-s * d[..., 0] + c * d[..., 1]) / axes[:, 1:]
    holds = (u * u + v * v < 1.0)
    np.fill_diagonal(holds, False)
    return (~holds.any(axis=1)).tolist()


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


def _without_large_regions(f, local, large, margin, win: int):
    """The local mean and the ink mask again, with large dark regions left out of the mean.

    A dark room around the board, a printed frame or a dark table pulls the local mean down
    beside it: at low contrast a circle near the board's corner is then no darker than the
    mean, and is lost. Components of the first mask larger than a disk of a quarter window's
    radius that are not blobs are such regions (``large``, a 0/1 mask); the mean is
    recomputed over the other pixels (a masked box filter), and the regions themselves are no
    ink.
    """
    region = cv2.dilate(large, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5)))
    keep = (1 - region).astype(np.float32)
    num = cv2.boxFilter(f * keep, -1, (win, win), borderType=cv2.BORDER_REFLECT,
                        normalize=False)
    den = cv2.boxFilter(keep, -1, (win, win), borderType=cv2.BORDER_REFLECT, normalize=False)
    masked = np.where(den > 0.05 * win * win, num / np.maximum(den, 1e-6), local)
    return masked, ((f < masked - margin) & (region == 0)).astype(np.uint8)


def _blob_from_contour(c: np.ndarray, cfg: BlobConfig, W: int, H: int,
                       offset=(0, 0)) -> tuple[Blob | None, str]:
    """The blob of one outer contour, or None with the reason: "size", "border" or "shape"."""
    if len(c) < 6:
        return None, "size"
    area = cv2.contourArea(c)
    if not np.pi * cfg.min_radius**2 <= area <= np.pi * cfg.max_radius**2:
        return None, "size"
    x, y, w, h = cv2.boundingRect(c)
    x, y = x + offset[0], y + offset[1]
    if x < cfg.border or y < cfg.border or x + w > W - cfg.border or y + h > H - cfg.border:
        return None, "border"
    hull = cv2.convexHull(c)
    if area < cfg.min_solidity * cv2.contourArea(hull):
        return None, "shape"
    (cx, cy), (d1, d2), ang = cv2.fitEllipse(c)
    a, b = 0.5 * max(d1, d2), 0.5 * min(d1, d2)
    if b <= 0 or abs(area / (np.pi * a * b) - 1.0) > cfg.max_ellipse_misfit:
        return None, "shape"
    theta = np.radians(ang) + (0.0 if d1 >= d2 else np.pi / 2)
    return Blob(c.reshape(-1, 2) + np.asarray(offset), np.array([cx + offset[0], cy + offset[1]]),
                np.array([a, b]), float(np.arctan2(np.sin(theta), np.cos(theta))),
                float(area)), ""


def _percentile(values: np.ndarray, q: float):
    """``np.percentile(values, q)`` (linear, the same value and type) by one partition, without
    its general machinery (a few times faster on the small sets of :func:`_split`).

    >>> v = np.array([3.0, 1.0, 4.0, 1.5, 9.0, 2.6], np.float32)
    >>> bool(_percentile(v, 5.0) == np.percentile(v, 5.0))
    True
    """
    x = q / 100.0 * (values.size - 1)
    lo = int(np.floor(x))
    hi = min(lo + 1, values.size - 1)
    part = np.partition(values, [lo, hi])
    a, b = part[lo], part[hi]
    t, d = x - lo, b - a
    return a + d * t if t < 0.5 else b - d * (1 - t)  # numpy's own lerp, both halves


#: Thresholds tried inside a component that is not one ellipse, as fractions of the way from
#: its ink level to the local mean (stricter thresholds separate blobs joined by blur).
SPLIT_LEVELS = (0.5, 0.3)


def _split(f, contour, local, margin, cfg: BlobConfig, W: int, H: int) -> list[Blob]:
    """Ellipses inside a component that is not one: two circles joined by blur at an oblique
    view, or a circle touching a frame or another shape.

    The component's pixels are thresholded again nearer its own ink level, as a blob detector
    at several thresholds does; the parts that pass the shape tests are blobs.
    """
    x, y, w, h = cv2.boundingRect(contour)
    if w * h > 4 * np.pi * cfg.max_radius**2 or min(w, h) < 2 * cfg.min_radius:
        return []
    own = np.zeros((h, w), np.uint8)
    cv2.drawContours(own, [contour], -1, 1, thickness=-1, offset=(-x, -y))
    patch = f.patch(y, x, h, w)
    ink = float(_percentile(patch[own > 0], 5.0))
    ref = local[y:y + h, x:x + w]
    out: list[Blob] = []
    for frac in SPLIT_LEVELS:
        level = ink + frac * (ref - ink)
        sub = ((patch < level) & (patch < ref - margin) & (own > 0)).astype(np.uint8)
        cs, _ = cv2.findContours(sub, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        found = [b for b in (_blob_from_contour(c, cfg, W, H, (x, y))[0] for c in cs)
                 if b is not None]
        if found:
            out = found
            break
    return out
