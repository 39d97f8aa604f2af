"""Ground-truth renderer of a circle target seen by a camera.

Image formation, in this order (the physical order):

1. **Area coverage** of each pixel by the circles, by supersampling. A sample's value is found
   by going backwards through the lens: pixel -> :func:`circlecal.camera.undistort` -> ray ->
   intersection with the target plane -> inside test against the true circles. No ellipse is
   ever drawn: under distortion the image of a circle is not one.
2. A Gaussian **PSF** blur (sigma in px).
3. **Illumination**: a linear gradient and a radial vignetting fall-off (multiplicative).
4. **Noise**: shot noise (Poisson in electrons) and read noise (Gaussian, grey levels).
5. An optional **gamma**.
6. **Quantisation** to 8 or 16 bits (or none: a float image).

Adaptive supersampling
----------------------
Each pixel's centre and corners are mapped to the target plane. The signed distance from the
centre to the nearest circle edge is exact (KD-tree over the centres) and 1-Lipschitz, so if it
exceeds the pixel's footprint radius (plus a bound on the bending of the pixel-to-plane map)
the whole pixel is inside or outside and its coverage is exactly 1 or 0.
Only the remaining pixels are supersampled on an S x S grid. Because both paths use the same
samples, the result is bit-identical to supersampling every pixel (a self-test checks it).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np
from scipy.ndimage import binary_dilation, convolve1d
from scipy.spatial import cKDTree
from scipy.special import ndtr

from ..camera import CameraModel, project, undistort, valid_radius
from ..conics import circle_conic, conic_to_ellipse, is_ellipse, transform_conic
from ..errors import InputError
from ..rotations import rotation_vector
from ..targets import Target

#: Footprint safety factor on the footprint radius (see :func:`render_coverage`).
FOOTPRINT_SAFETY = 1.05
#: Block size (px) of the first, coarse classification level.
BLOCK = 8
#: Most samples held in memory at once.
_CHUNK_SAMPLES = 1 << 21


@dataclass(frozen=True)
class RenderSettings:
    """Settings of :func:`render`.

    Attributes
    ----------
    supersample : int, samples per pixel side at edge pixels (S x S samples)
    psf_sigma : float, Gaussian PSF sigma, px (0 = none)
    paper, ink : float, grey levels (8-bit scale) of the light ground and the dark print
    gradient : (gx, gy), fractional change of the illumination across the image width and
        height (0.3 = 30% brighter at the right edge than at the left)
    vignetting : float, fractional fall-off at the image corners (quadratic in radius)
    read_noise : float, Gaussian read noise, grey levels (8-bit scale)
    electrons_per_level : float, shot noise: photo-electrons per grey level (0 = no shot noise)
    gamma : float, output = 255 (I/255)^(1/gamma); 1 = linear
    bit_depth : 8, 16 or None (float64 output, 8-bit scale)
    seed : int, noise seed
    motion_blur : (length px, angle degrees), a uniform linear motion during the exposure,
        centred on the pose (so the circles' centre images are unchanged); (0, 0) = none
    jpeg_quality : None, or the JPEG quality (1-100) the 8-bit image is compressed with
    glare : (x px, y px, sigma px, level), a spot of light reflected off the board (a
        specular highlight): a Gaussian of peak ``level`` grey levels *added* to ink and paper
        alike, before noise and clipping (so it saturates where paper + glare > 255);
        level 0 = none
    """

    supersample: int = 16
    psf_sigma: float = 0.0
    paper: float = 220.0
    ink: float = 30.0
    gradient: tuple[float, float] = (0.0, 0.0)
    vignetting: float = 0.0
    read_noise: float = 0.0
    electrons_per_level: float = 0.0
    gamma: float = 1.0
    bit_depth: int | None = 8
    seed: int = 0
    motion_blur: tuple[float, float] = (0.0, 0.0)
    jpeg_quality: int | None = None
    glare: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if not (isinstance(self.supersample, int) and 1 <= self.supersample <= 64):
            raise InputError("supersample must be an integer from 1 to 64")
        vals = [self.psf_sigma, self.paper, self.ink, *self.gradient, self.vignetting,
                self.read_noise, self.electrons_per_level, self.gamma, *self.motion_blur,
                *self.glare]
        if not np.all(np.isfinite(vals)):
            raise InputError("render settings must be finite")
        if not (0 <= self.psf_sigma <= 50 and 0 <= self.read_noise <= 1e4 and
                0 <= self.electrons_per_level <= 1e9):
            raise InputError("psf_sigma (<= 50 px), read_noise (<= 1e4) and "
                             "electrons_per_level (<= 1e9) must be >= 0")
        if not (-1e4 <= min(self.paper, self.ink) and max(self.paper, self.ink) <= 1e6):
            raise InputError("paper and ink levels must be within -1e4..1e6")
        if not (max(abs(g) for g in self.gradient) < 1 and 0.01 <= self.gamma <= 100):
            raise InputError("the gradient must be within (-1, 1) and gamma within 0.01-100")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or \
                not 0 <= self.seed < 2**63:
            raise InputError(f"the seed must be a whole number >= 0, not {self.seed!r}")
        if self.gamma <= 0:
            raise InputError("gamma must be positive")
        if not 0 <= self.vignetting < 1:
            raise InputError("vignetting must be in [0, 1)")
        if self.bit_depth not in (8, 16, None):
            raise InputError("bit_depth must be 8, 16 or None")
        if not 0 <= self.motion_blur[0] <= 200:
            raise InputError("the motion blur length must be in [0, 200] px")
        if len(self.glare) != 4 or not (0 <= self.glare[3] <= 1e6 and
                                        (self.glare[3] == 0 or 0 < self.glare[2] <= 1e5)):
            raise InputError("glare is X,Y,SIGMA,LEVEL: a level of 0-1e6 grey levels, and a "
                             "sigma of up to 1e5 px (above 0 where the level is)")
        if self.jpeg_quality is not None and (self.bit_depth != 8 or
                                              not 1 <= self.jpeg_quality <= 100):
            raise InputError("jpeg_quality must be 1-100, with bit_depth 8")

    def to_dict(self) -> dict:
        return asdict(self)


# ---------------------------------------------------------------------- geometry
#: Most fixed-point steps of a ray's intersection with a board that is not flat: each step's
#: error is the last one's times slope x tan(incidence) (below 0.3 for the bends
#: :func:`circlecal.api.render` accepts, seen at up to 70 degrees); the steps stop once no
#: height changes by more than 1e-9 mm.
_SURFACE_STEPS = 60


def normalized_to_plane(xy: np.ndarray, valid: np.ndarray, R: np.ndarray, t: np.ndarray,
                        surface=None):
    """Intersect camera rays ``(x, y, 1)`` with the target plane z = 0, or with the board's
    surface ``z = surface(x, y)`` (a callable on (K, 2) target points, mm).

    Returns target-frame points (N, 2), mm (the x, y of the point on the surface), and
    validity: the ray exists and meets the board in front of the camera.
    """
    rays = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    n = R[:, 2]  # plane normal in the camera frame
    denom = rays @ n
    height = np.zeros(len(rays))
    # the target-frame z of the ray's point at depth s is s (ray . n) - n . t: set it to the
    # surface's height there, and repeat from the new point
    for _ in range(1 if surface is None else _SURFACE_STEPS):
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (n @ t + height) / denom
        ok = valid & np.isfinite(s) & (s > 0)
        X = rays * np.where(ok, s, 0.0)[:, None] - t[None, :]
        out = (X @ R)[:, :2]  # rows of R^T (X - t)
        if surface is not None:
            before = height
            height = np.zeros(len(rays))
            if ok.any():
                height[ok] = surface(out[ok])
            if not ok.any() or float(np.abs(height - before)[ok].max()) < 1e-9:
                break
    valid = ok
    out[~valid] = np.nan
    return out, valid


def pixels_to_plane(camera: CameraModel, R: np.ndarray, t: np.ndarray, uv: np.ndarray,
                    initial: np.ndarray | None = None, surface=None):
    """Target-plane points (mm) seen at pixels, through the lens model.

    Parameters
    ----------
    uv : (N, 2) pixels
    initial : optional (N, 2) starting normalised coordinates for the undistortion
    surface : optional board height z(x, y) (see :func:`normalized_to_plane`)

    Returns
    -------
    xy : (N, 2) target-frame points on the plane z = 0 (NaN where invalid)
    valid : (N,) bool: the pixel has a ray (see :func:`undistort`) and the ray meets the
        plane in front of the camera.
    """
    ray_xy, valid = undistort(camera, uv, initial=initial)
    return normalized_to_plane(ray_xy, valid, np.asarray(R, float), np.asarray(t, float),
                               surface)


def _bilinear(coarse: np.ndarray, xs: np.ndarray, ys: np.ndarray, qx: np.ndarray,
              qy: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of a (len(ys), len(xs), 2) grid at integer grid positions."""
    fx = np.interp(qx, xs, np.arange(len(xs)))
    fy = np.interp(qy, ys, np.arange(len(ys)))
    ix = np.clip(fx.astype(int), 0, max(len(xs) - 2, 0))
    iy = np.clip(fy.astype(int), 0, max(len(ys) - 2, 0))
    ix1 = np.minimum(ix + 1, len(xs) - 1)
    iy1 = np.minimum(iy + 1, len(ys) - 1)
    ax = (fx - ix)[:, None]
    ay = (fy - iy)[:, None]
    return ((1 - ay) * ((1 - ax) * coarse[iy, ix] + ax * coarse[iy, ix1])
            + ay * ((1 - ax) * coarse[iy1, ix] + ax * coarse[iy1, ix1]))


class _CircleField:
    """Exact nearest-edge distance and inside tests for a set of disjoint circles."""

    def __init__(self, target: Target):
        self.c = target.centers
        self.r = target.radii
        self.rmax = float(self.r.max())
        self.equal = bool(np.all(self.r == self.r[0]))
        self.tree = cKDTree(self.c)
        self.k = 1 if self.equal else min(len(self.c), 8)

    def signed_distance(self, p: np.ndarray) -> np.ndarray:
        """Signed distance (mm) to the nearest circle edge, negative inside."""
        d, idx = self.tree.query(p, k=self.k)
        if self.k == 1:
            return d - self.r[idx]
        sd = (d - self.r[np.minimum(idx, len(self.r) - 1)]).min(axis=1)
        # circles not among the k nearest are at least d_k - rmax away
        unsure = sd > d[:, -1] - self.rmax
        if unsure.any():
            q = p[unsure]
            sd[unsure] = (np.linalg.norm(q[:, None, :] - self.c[None], axis=2) - self.r).min(1)
        return sd

    def inside(self, p: np.ndarray) -> np.ndarray:
        """True where p is inside a circle (strictly)."""
        d, idx = self.tree.query(p, k=self.k, distance_upper_bound=self.rmax)
        if self.k == 1:
            ok = np.isfinite(d)
            return ok & (d < self.r[np.where(ok, idx, 0)])
        ok = np.isfinite(d)
        rr = self.r[np.where(ok, idx, 0)]
        res = np.any(ok & (d < rr), axis=1)
        full = ok[:, -1]  # all k within rmax: there may be more
        if full.any():
            q = p[full]
            res[full] = np.any(np.linalg.norm(q[:, None, :] - self.c[None], axis=2) < self.r,
                               axis=1)
        return res


def sample_offsets(S: int) -> np.ndarray:
    """The S*S sample offsets within a pixel, in (-1/2, 1/2).

    A rotated grid: sample (k, l) sits at ``((k + (l + 1/2)/S)/S, (l + (k + 1/2)/S)/S)``, so all
    S^2 samples have distinct x and distinct y. Axis-aligned edges, which a circle has at four
    places, are then resolved to 1/S^2 of a pixel instead of 1/S.
    """
    k, l = np.meshgrid(np.arange(S), np.arange(S), indexing="ij")
    x = (k + (l + 0.5) / S) / S - 0.5
    y = (l + (k + 0.5) / S) / S - 0.5
    return np.stack([x.ravel(), y.ravel()], axis=1)


def _supersample(camera, R, t, field: _CircleField, pix: np.ndarray, S: int,
                 corner_xy: np.ndarray, surface=None) -> np.ndarray:
    """Inside flags of the S x S point samples of the given pixels ((M, 2) integer x, y).

    Each sample's undistortion starts from the bilinear interpolation of its pixel's corner
    rays (``corner_xy``, (H+1, W+1, 2) normalised), so both render paths do the same arithmetic.

    Returns
    -------
    (M, S*S) bool, in the order of :func:`sample_offsets`.
    """
    off = sample_offsets(S)
    wx = (off[:, 0] + 0.5)[None, :, None]
    wy = (off[:, 1] + 0.5)[None, :, None]
    out = np.zeros((len(pix), S * S), dtype=bool)
    per = max(1, _CHUNK_SAMPLES // (S * S))
    for a in range(0, len(pix), per):
        block = pix[a: a + per]
        x, y = block[:, 0], block[:, 1]
        c00, c01 = corner_xy[y, x][:, None], corner_xy[y, x + 1][:, None]
        c10, c11 = corner_xy[y + 1, x][:, None], corner_xy[y + 1, x + 1][:, None]
        init = (1 - wy) * ((1 - wx) * c00 + wx * c01) + wy * ((1 - wx) * c10 + wx * c11)
        uv = (block.astype(float)[:, None, :] + off[None, :, :]).reshape(-1, 2)
        xy, valid = pixels_to_plane(camera, R, t, uv, initial=init.reshape(-1, 2),
                                    surface=surface)
        hit = np.zeros(len(uv), dtype=bool)
        hit[valid] = field.inside(xy[valid])
        out[a: a + per] = hit.reshape(len(block), S * S)
    return out


def _second_difference_bound(P: np.ndarray) -> np.ndarray:
    """Bound on how far the map bends inside a cell, from second differences of the
    cell-centre plane points P (h, w, 2): max over |d|_inf <= 1/2 of |d^T H d| / 2.
    Non-finite entries (invalid cells) give an infinite bound.
    """
    h, w = P.shape[:2]
    dxx = np.zeros((h, w))
    dyy = np.zeros((h, w))
    dxy = np.zeros((h, w))
    if w > 2:
        dxx = np.pad(np.linalg.norm(P[:, 2:] - 2 * P[:, 1:-1] + P[:, :-2], axis=2),
                     [(0, 0), (1, 1)], mode="edge")
    if h > 2:
        dyy = np.pad(np.linalg.norm(P[2:] - 2 * P[1:-1] + P[:-2], axis=2),
                     [(1, 1), (0, 0)], mode="edge")
    if h > 1 and w > 1:
        cross = np.linalg.norm(P[1:, 1:] - P[1:, :-1] - P[:-1, 1:] + P[:-1, :-1], axis=2)
        dxy = np.pad(cross, [(0, 1), (0, 1)], mode="edge")
    k = 0.5 * (0.25 * dxx + 0.5 * dxy + 0.25 * dyy)
    return np.where(np.isfinite(k), k, np.inf)


def _classify(sd, P, corners, valid_c, valid_k):
    """Cells sure to be outside / inside every circle (see :func:`render_coverage`).

    sd, P: signed distance and plane point at cell centres; corners: (h+1, w+1, 2) plane points.
    """
    rho = np.zeros(sd.shape)
    for c in (corners[:-1, :-1], corners[:-1, 1:], corners[1:, :-1], corners[1:, 1:]):
        rho = np.maximum(rho, np.linalg.norm(c - P, axis=2))
    kappa = _second_difference_bound(P)
    allvalid = valid_c & valid_k[:-1, :-1] & valid_k[:-1, 1:] & valid_k[1:, :-1] & valid_k[1:, 1:]
    anyvalid = valid_c | valid_k[:-1, :-1] | valid_k[:-1, 1:] | valid_k[1:, :-1] | valid_k[1:, 1:]
    margin = FOOTPRINT_SAFETY * rho + 3.0 * kappa + 1e-12
    with np.errstate(invalid="ignore"):
        sure_out = allvalid & (sd > margin)
        sure_in = allvalid & (sd < -margin)
    return sure_out, sure_in, anyvalid


def _plane_and_distance(camera, R, t, field, uv, initial, surface=None):
    P, ok = pixels_to_plane(camera, R, t, uv, initial=initial, surface=surface)
    sd = np.full(len(P), np.nan)
    sd[ok] = field.signed_distance(P[ok])
    return P, ok, sd


@dataclass(frozen=True)
class Coverage:
    """Pixel coverage and the point samples of the pixels that were supersampled.

    Attributes
    ----------
    values : (H, W) fraction of each pixel covered by circles
    edge_xy : (M, 2) int pixel (x, y) of the supersampled pixels
    edge_hits : (M, S*S) bool, their samples (order of :func:`sample_offsets`)
    supersample : S
    """

    values: np.ndarray
    edge_xy: np.ndarray
    edge_hits: np.ndarray
    supersample: int


def render_coverage(target: Target, camera: CameraModel, R: np.ndarray, t: np.ndarray,
                    supersample: int = 16, adaptive: bool = True, surface=None) -> np.ndarray:
    """Fraction of each pixel covered by the target's circles, (H, W) in [0, 1].

    See :func:`coverage_samples` for the parameters and the method.
    """
    return coverage_samples(target, camera, R, t, supersample, adaptive, surface).values


def coverage_samples(target: Target, camera: CameraModel, R: np.ndarray, t: np.ndarray,
                     supersample: int = 16, adaptive: bool = True, surface=None) -> Coverage:
    """Coverage of each pixel by the target's circles, with the samples of edge pixels.

    Parameters
    ----------
    target, camera : the scene
    R, t : pose, ``X_cam = R X_target + t`` (mm)
    supersample : S, samples per pixel side (S^2 samples, see :func:`sample_offsets`)
    adaptive : if False, supersample every pixel (the reference the adaptive path must equal)
    surface : optional board height z(x, y) (mm, a callable on (K, 2) target points): a
        board that is not flat; a circle is the part of the surface over its disc

    Returns
    -------
    :class:`Coverage`

    Notes
    -----
    Two levels, blocks of ``BLOCK`` x ``BLOCK`` pixels and then pixels. A cell (block or pixel)
    is uniform when the signed distance of its centre's plane point to the nearest circle edge
    exceeds ``1.05 rho + 3 kappa``: ``rho`` is the largest distance from the centre's plane
    point to a corner's (the exact footprint radius of an affine map) and ``kappa`` bounds the
    map's bending over the cell (from second differences of neighbouring centres). The
    distance is 1-Lipschitz, so no sample of a uniform cell can disagree with it.
    """
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float).reshape(3)
    W, H = camera.size
    field = _CircleField(target)
    B = BLOCK
    nbx, nby = -(-W // B), -(-H // B)
    # block corners (pixel coordinates) and centres, solved from scratch
    bxs = np.minimum(np.arange(nbx + 1) * B, W) - 0.5
    bys = np.minimum(np.arange(nby + 1) * B, H) - 0.5
    gx, gy = np.meshgrid(bxs, bys)
    bk_xy, bk_ok = undistort(camera, np.stack([gx.ravel(), gy.ravel()], axis=1))
    bk_xy = bk_xy.reshape(nby + 1, nbx + 1, 2)
    # every pixel corner starts Newton from the bilinear interpolation of the block corners;
    # it is a function of position only, so both paths compute identical corner rays
    need_block = np.ones((nby, nbx), dtype=bool)
    if adaptive:
        bP_k, bvalid_k = normalized_to_plane(bk_xy.reshape(-1, 2), bk_ok, R, t, surface)
        bcx = 0.5 * (bxs[:-1] + bxs[1:])
        bcy = 0.5 * (bys[:-1] + bys[1:])
        gx, gy = np.meshgrid(bcx, bcy)
        binit = 0.25 * (bk_xy[:-1, :-1] + bk_xy[:-1, 1:] + bk_xy[1:, :-1] + bk_xy[1:, 1:])
        bP, bok, bsd = _plane_and_distance(camera, R, t, field,
                                           np.stack([gx.ravel(), gy.ravel()], 1),
                                           binit.reshape(-1, 2), surface)
        b_out, b_in, _ = _classify(bsd.reshape(nby, nbx), bP.reshape(nby, nbx, 2),
                                   bP_k.reshape(nby + 1, nbx + 1, 2), bok.reshape(nby, nbx),
                                   bvalid_k.reshape(nby + 1, nbx + 1))
        need_block = ~(b_out | b_in)
    else:
        b_in = np.zeros((nby, nbx), dtype=bool)
    cov = np.zeros((H, W))
    for by, bx in zip(*np.nonzero(b_in)):
        cov[by * B:(by + 1) * B, bx * B:(bx + 1) * B] = 1.0
    # pixel corners of the blocks that need work
    need_px = np.repeat(np.repeat(need_block, B, 0), B, 1)[:H, :W]
    need_k = np.zeros((H + 1, W + 1), dtype=bool)
    for dy in (0, 1):
        for dx in (0, 1):
            need_k[dy:H + dy, dx:W + dx] |= need_px
    ky, kx = np.nonzero(need_k)
    corner_xy = np.full((H + 1, W + 1, 2), np.nan)
    corner_ok = np.zeros((H + 1, W + 1), dtype=bool)
    if len(ky):
        init = _bilinear(bk_xy, bxs, bys, kx - 0.5, ky - 0.5)
        kxy, kok = undistort(camera, np.stack([kx - 0.5, ky - 0.5], axis=1), initial=init)
        corner_xy[ky, kx] = kxy
        corner_ok[ky, kx] = kok
    if not adaptive:
        yy, xx = np.mgrid[0:H, 0:W]
        pix = np.stack([xx.ravel(), yy.ravel()], axis=1)
        hits = _supersample(camera, R, t, field, pix, supersample, corner_xy, surface)
        return Coverage(hits.mean(axis=1).reshape(H, W), pix, hits, supersample)
    cP, cvalid = normalized_to_plane(corner_xy.reshape(-1, 2), corner_ok.ravel(), R, t,
                                     surface)
    cP = cP.reshape(H + 1, W + 1, 2)
    cvalid = cvalid.reshape(H + 1, W + 1)
    # pixel centres of those blocks, and a ring of one pixel around them so that the second
    # differences of every needed pixel exist; plane points elsewhere stay NaN
    need_c = binary_dilation(need_px, np.ones((3, 3), dtype=bool))
    py, px = np.nonzero(need_c)
    P = np.full((H, W, 2), np.nan)
    pvalid = np.zeros((H, W), dtype=bool)
    sd = np.full((H, W), np.nan)
    if len(py):
        init = _bilinear(bk_xy, bxs, bys, px, py)
        Pv, okv, sdv = _plane_and_distance(camera, R, t, field,
                                           np.stack([px, py], 1).astype(float), init,
                                           surface)
        P[py, px], pvalid[py, px], sd[py, px] = Pv, okv, sdv
    sure_out, sure_in, anyvalid = _classify(sd, P, cP, pvalid, cvalid)
    cov[need_px & sure_in] = 1.0
    cov[need_px & sure_out] = 0.0
    # pixels with no valid centre or corner (beyond the lens model's domain, or looking away
    # from the plane) stay background
    ey, ex = np.nonzero(need_px & ~(sure_out | sure_in) & anyvalid)
    edge = np.stack([ex, ey], axis=1)
    hits = _supersample(camera, R, t, field, edge, supersample, corner_xy, surface)
    if len(ey):
        cov[ey, ex] = hits.mean(axis=1)
    return Coverage(cov, edge, hits, supersample)


# ---------------------------------------------------------------------- photometry
def psf_margin(sigma: float) -> int:
    """Pixels of scene outside the image that reach it through the PSF (5 sigma + 1)."""
    return int(np.ceil(5.0 * sigma)) + 1 if sigma > 0 else 0


def _pixel_psf_kernel(sigma: float, offsets: np.ndarray, M: int) -> np.ndarray:
    """1-D response of pixels -M..M to a unit line source at ``offsets`` (px from the centre
    of pixel 0): the PSF integrated over each pixel, Phi((m - o + 1/2)/s) - Phi((m - o - 1/2)/s).
    """
    m = np.arange(-M, M + 1)[None, :] - np.asarray(offsets, dtype=float)[:, None]
    return ndtr((m + 0.5) / sigma) - ndtr((m - 0.5) / sigma)


def _pixel_pixel_kernel(sigma: float, M: int) -> np.ndarray:
    """1-D response of pixels -M..M to a uniformly lit pixel at 0: box * box * Gaussian.

    With Phi_s(z) = Phi(z/s) and its antiderivative F(z) = z Phi_s(z) + s^2 g_s(z) (g_s the
    Gaussian density), the response is F(m + 1) - 2 F(m) + F(m - 1).
    """
    def F(z):
        return z * ndtr(z / sigma) + sigma * np.exp(-0.5 * (z / sigma) ** 2) / np.sqrt(2 * np.pi)

    m = np.arange(-M, M + 1, dtype=float)
    return F(m + 1) - 2 * F(m) + F(m - 1)


def blur_coverage(cov: Coverage, sigma: float) -> np.ndarray:
    """The coverage seen through a Gaussian PSF and integrated over each pixel, exactly.

    The scene is 1 inside circles and 0 outside; the pixel value is its integral against the
    pixel box convolved with the PSF. Uniform pixels contribute the closed-form
    box * box * Gaussian kernel (separable); supersampled pixels contribute each sample as a
    point of area 1/S^2 through box * Gaussian. Sampling the blurred image after blurring the
    sampled one (a discrete Gaussian filter) would alias: 2-4% of the contrast at sigma 0.5-0.7.
    """
    if sigma <= 0:
        return cov.values.copy()
    H, W = cov.values.shape
    M = psf_margin(sigma)
    uniform = cov.values.copy()
    ex, ey = cov.edge_xy[:, 0], cov.edge_xy[:, 1]
    uniform[ey, ex] = 0.0
    k2 = _pixel_pixel_kernel(sigma, M)
    out = convolve1d(convolve1d(uniform, k2, axis=0, mode="constant"), k2, axis=1,
                     mode="constant")
    if len(ex):
        S = cov.supersample
        off = sample_offsets(S)
        KX = _pixel_psf_kernel(sigma, off[:, 0], M)  # (S^2, 2M+1)
        KY = _pixel_psf_kernel(sigma, off[:, 1], M)
        padded = np.zeros((H + 2 * M, W + 2 * M))
        per = max(1, (1 << 22) // (S * S * (2 * M + 1)))
        my, mx = np.mgrid[0:2 * M + 1, 0:2 * M + 1]
        for a in range(0, len(ex), per):
            h = cov.edge_hits[a: a + per].astype(float) / (S * S)
            patches = np.einsum("es,sy,sx->eyx", h, KY, KX, optimize=True)
            np.add.at(padded, (ey[a: a + per, None, None] + my[None],
                               ex[a: a + per, None, None] + mx[None]), patches)
        out += padded[M:M + H, M:M + W]
    return out


def motion_kernel(length: float, angle_deg: float) -> np.ndarray:
    """A normalised kernel of uniform linear motion, ``length`` px at ``angle_deg``, centred.

    The segment is sampled densely and each sample splatted bilinearly, so sub-pixel lengths
    and any angle are represented; the kernel is point-symmetric (no shift of any centre).
    """
    half = 0.5 * float(length)
    M = int(np.ceil(half)) + 1
    s = np.linspace(-half, half, max(2, int(np.ceil(8 * length)) + 1))
    x = M + s * np.cos(np.radians(angle_deg))
    y = M + s * np.sin(np.radians(angle_deg))
    k = np.zeros((2 * M + 1, 2 * M + 1))
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    for dy, dx, w in ((0, 0, (1 - fx) * (1 - fy)), (0, 1, fx * (1 - fy)),
                      (1, 0, (1 - fx) * fy), (1, 1, fx * fy)):
        np.add.at(k, (y0 + dy, x0 + dx), w)
    k = 0.5 * (k + k[::-1, ::-1])  # exact point symmetry despite rounding
    return k / k.sum()


def motion_margin(settings: RenderSettings) -> int:
    """Pixels of scene outside the image that reach it through the PSF and the motion."""
    extra = int(np.ceil(0.5 * settings.motion_blur[0])) + 1 if settings.motion_blur[0] else 0
    return psf_margin(settings.psf_sigma) + extra


def form_image(cov: Coverage, settings: RenderSettings, dark_on_light: bool = True,
               crop: int = 0, background: np.ndarray | None = None):
    """Turn coverage into an image: PSF, motion, illumination, noise, gamma, quantisation,
    JPEG.

    ``crop`` pixels are removed from every side after the blur (the margin rendered so that
    the scene just outside the image reaches it through the PSF and the motion).
    ``background`` is an optional blurred layer of the surroundings (grey levels, the size of
    the coverage), equal to the ground level under every circle.
    """
    s = settings
    bg, fg = (s.paper, s.ink) if dark_on_light else (s.ink, s.paper)
    blurred = blur_coverage(cov, s.psf_sigma)
    img = (bg if background is None else background) + (fg - bg) * blurred
    if s.motion_blur[0] > 0:
        img = cv2.filter2D(img, -1, motion_kernel(*s.motion_blur),
                           borderType=cv2.BORDER_REPLICATE)
    if crop:
        img = img[crop:-crop, crop:-crop]
    H, W = img.shape
    if any(s.gradient) or s.vignetting or s.glare[3] > 0:
        yy, xx = np.mgrid[0:H, 0:W].astype(float)
    if any(s.gradient) or s.vignetting:
        xc, yc = (W - 1) / 2.0, (H - 1) / 2.0
        gain = 1.0 + s.gradient[0] * (xx - xc) / W + s.gradient[1] * (yy - yc) / H
        if s.vignetting:
            r2 = ((xx - xc) ** 2 + (yy - yc) ** 2) / (xc**2 + yc**2)
            gain *= 1.0 - s.vignetting * r2
        img = img * gain
    if s.glare[3] > 0:
        # reflected light adds to ink and paper alike (no multiple of the illumination)
        gx, gy, sigma, level = s.glare
        img = img + level * np.exp(-((xx - gx) ** 2 + (yy - gy) ** 2) / (2.0 * sigma**2))
    rng = np.random.default_rng(s.seed)
    if s.electrons_per_level > 0:
        img = rng.poisson(np.clip(img, 0, None) * s.electrons_per_level) / s.electrons_per_level
    if s.read_noise > 0:
        img = img + rng.normal(0.0, s.read_noise, img.shape)
    if s.gamma != 1.0:
        img = 255.0 * (np.clip(img, 0, None) / 255.0) ** (1.0 / s.gamma)
    if s.bit_depth == 8:
        img8 = np.clip(np.rint(img), 0, 255).astype(np.uint8)
        if s.jpeg_quality is None:
            return img8
        _, buf = cv2.imencode(".jpg", img8, [cv2.IMWRITE_JPEG_QUALITY, int(s.jpeg_quality)])
        return cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
    if s.bit_depth == 16:
        return np.clip(np.rint(img * 257.0), 0, 65535).astype(np.uint16)
    return img


# ---------------------------------------------------------------------- truth
def circle_truth(target: Target, camera: CameraModel, R: np.ndarray, t: np.ndarray,
                 boundary_samples: int = 720, board=None) -> list[dict]:
    """Ground truth of each circle's image.

    For each circle: ``center_px``, the exact (distorted) image of its centre;
    ``center_ideal_px``, the same through the ideal pinhole (no distortion); the image
    ellipse of the ideal pinhole (``ellipse_ideal``: centre, semi-axes, angle) and the
    perspective bias ``bias_ideal_px = ellipse centre - centre image``; without distortion the
    same values as ``ellipse_center_px`` and ``bias_px`` (``None`` with distortion, where the
    image is not an ellipse); ``visibility``: ``"full"``, ``"partial"`` or ``"none"``.

    ``board`` (a :class:`~circlecal.calibration.board.BoardShape`, optional) bends the board:
    centres and boundaries are lifted to its surface, and each record gains ``height_mm``;
    the ideal-ellipse entries are then None (a circle on a curved board is not planar).
    """
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float).reshape(3)
    ideal = camera.without_distortion()
    Hm = camera.K @ np.column_stack([R[:, 0], R[:, 1], t])  # plane -> ideal pixels
    def lift(points):
        return points if board is None else board.on_surface(points)

    centers = project(camera, lift(target.points3d), rotation_vector(R), t)
    centers_ideal = project(ideal, lift(target.points3d), rotation_vector(R), t)
    W, Hh = camera.size
    rlim = valid_radius(camera.dist, model=camera.model)
    ang = np.linspace(0, 2 * np.pi, boundary_samples, endpoint=False)
    out = []
    for k, cid in enumerate(target.ids):
        cx, cy = target.centers[k]
        r = target.radii[k]
        ring = lift(np.stack([cx + r * np.cos(ang), cy + r * np.sin(ang),
                              np.zeros_like(ang)], 1))
        Xc = ring @ R.T + t
        front = Xc[:, 2] > 0
        with np.errstate(divide="ignore", invalid="ignore"):
            rn = np.hypot(Xc[:, 0], Xc[:, 1]) / Xc[:, 2]
        inlens = front & (rn < rlim)
        uv = project(camera, ring, rotation_vector(R), t)
        inimg = inlens & (uv[:, 0] >= -0.5) & (uv[:, 0] <= W - 0.5) & \
            (uv[:, 1] >= -0.5) & (uv[:, 1] <= Hh - 0.5)
        vis = "full" if inimg.all() else ("none" if not inimg.any() else "partial")
        rec = {"id": cid, "target_mm": [float(cx), float(cy)], "radius_mm": float(r),
               "center_px": centers[k].tolist(), "center_ideal_px": centers_ideal[k].tolist(),
               "visibility": vis}
        if board is not None:
            rec["height_mm"] = float(board.height_at(np.array([[cx, cy]]))[0])
        C = transform_conic(circle_conic((cx, cy), r), Hm)
        if board is None and front.all() and is_ellipse(C):
            ec, axes, angle = conic_to_ellipse(C)
            bias = ec - centers_ideal[k]
            rec["ellipse_ideal"] = {"center_px": ec.tolist(), "axes_px": axes.tolist(),
                                    "angle_deg": float(np.degrees(angle))}
            rec["bias_ideal_px"] = bias.tolist()
            rec["ellipse_center_px"] = None if camera.has_distortion else ec.tolist()
            rec["bias_px"] = None if camera.has_distortion else bias.tolist()
        else:
            rec["ellipse_ideal"] = rec["ellipse_center_px"] = rec["bias_px"] = None
            rec["bias_ideal_px"] = None
        out.append(rec)
    return out


@dataclass(frozen=True)
class Rendering:
    """A rendered image with its ground truth.

    Attributes
    ----------
    image : (H, W) the rendered image
    coverage : (H, W) the ink coverage of each pixel in [0, 1], before blur and noise
    truth : per circle, the ground-truth record of :func:`circle_truth`
    R, t : the pose, ``X_cam = R X_target + t`` (mm)
    settings : the :class:`RenderSettings` used
    """

    image: np.ndarray
    coverage: np.ndarray
    truth: list[dict]
    R: np.ndarray
    t: np.ndarray
    settings: RenderSettings | None = None

    def centers_px(self, ids=None) -> np.ndarray:
        """(N, 2) exact (distorted) images of the circles' centres, px, for ``ids`` (default:
        every circle, in target order)."""
        by_id = {rec["id"]: rec["center_px"] for rec in self.truth}
        return np.array([by_id[i] for i in (ids if ids is not None else by_id)], dtype=float)

    def save(self, image_path, target: Target, camera: CameraModel, truth_path=None) -> None:
        """Write the image (.png, .tif or .pgm: lossless) and optionally its
        ``circlecal.truth/1`` document, all or nothing."""

        from ..io import encode_image, json_dumps, write_files

        check_render_outputs(image_path, truth_path)
        outputs: dict = {image_path: encode_image(self.image, image_path)}
        if truth_path:
            outputs[truth_path] = json_dumps(self.truth_document(target, camera))
        write_files(outputs)

    def truth_document(self, target: Target, camera: CameraModel,
                       settings: RenderSettings | None = None) -> dict:
        """The ``circlecal.truth/1`` JSON document."""
        settings = settings or self.settings or RenderSettings()
        camera_center = -(self.R.T @ self.t)  # in the target frame; the front is +z
        return {"schema": "circlecal.truth/1", "target": target.name,
                "width": camera.size[0], "height": camera.size[1],
                "camera": camera.to_dict(), "pose": {"R": self.R.tolist(), "t": self.t.tolist()},
                "seen_from_front": bool(camera_center[2] > 0),
                "settings": settings.to_dict(), "circles": self.truth}


def render(target: Target, camera: CameraModel, R: np.ndarray, t: np.ndarray,
           settings: RenderSettings | None = None, surroundings=None, board=None) -> Rendering:
    """Render a target seen by a camera at a pose, with its ground truth.

    Parameters
    ----------
    target, camera
    R, t : pose, ``X_cam = R X_target + t`` (mm)
    settings : :class:`RenderSettings`
    surroundings : optional :class:`circlecal.simulate.surroundings.Surroundings` (the board's
        edge, a frame, a dark surround, a bright rim, clutter); it must leave every circle on
        plain ground, and the truth is the same with or without it
    board : optional :class:`~circlecal.calibration.board.BoardShape`: the board bent (a
        warp) or its circles at their own heights; the truth follows it
    """
    settings = settings or RenderSettings()
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float).reshape(3)
    m = motion_margin(settings)
    padded = CameraModel(camera.width + 2 * m, camera.height + 2 * m, camera.fx, camera.fy,
                         camera.cx + m, camera.cy + m, camera.skew, camera.dist, camera.model)
    surface = None if board is None or board.model == "flat" else board.height_at
    cov = coverage_samples(target, padded, R, t, settings.supersample, surface=surface)
    layer = None
    if surroundings is not None:
        from .surroundings import render_layer

        ground, ink = ((settings.paper, settings.ink) if target.dark_on_light
                       else (settings.ink, settings.paper))
        surroundings.check_clear_of(target, ground, ink)
        layer = render_layer(surroundings, padded, R, t, ground, ink, settings.psf_sigma)
    img = form_image(cov, settings, target.dark_on_light, crop=m, background=layer)
    values = cov.values[m:m + camera.height, m:m + camera.width] if m else cov.values
    return Rendering(img, values, circle_truth(target, camera, R, t, board=board), R, t,
                     settings)


#: The lossless image formats a rendering is written in.
IMAGE_EXTENSIONS = (".png", ".tif", ".tiff", ".pgm")


def check_render_outputs(image_path, truth_path=None) -> None:
    """Refuse, before rendering, an image path of another format than
    :data:`IMAGE_EXTENSIONS` (lossless) and a truth path not ending in .json."""
    from ..io import check_suffix

    check_suffix(image_path, IMAGE_EXTENSIONS, "the rendered image (lossless)")
    check_suffix(truth_path, (".json",), "the truth file")
