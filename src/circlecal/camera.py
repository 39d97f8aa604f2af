"""Camera models: pinhole with Brown-Conrady (and rational) distortion.

Frames and units
----------------
* Camera frame: OpenCV's, x right, y down, z forward; millimetres.
* Normalised image coordinates: ``(X/Z, Y/Z)``, unitless.
* Pixels: ``(x, y)`` = (column, row), the centre of the top-left pixel is ``(0, 0)``.

The projection of a camera-frame point ``(X, Y, Z)`` is

    x, y   = X/Z, Y/Z
    r2     = x^2 + y^2
    rad    = (1 + k1 r2 + k2 r2^2 + k3 r2^3) / (1 + k4 r2 + k5 r2^2 + k6 r2^3)
    xd     = x rad + 2 p1 x y + p2 (r2 + 2 x^2)
    yd     = y rad + p1 (r2 + 2 y^2) + 2 p2 x y
    u      = fx xd + skew yd + cx
    v      = fy yd + cy

which is OpenCV's model with the coefficient order ``(k1, k2, p1, p2, k3, k4, k5, k6)``; with
``skew = 0`` it matches ``cv2.projectPoints`` exactly.

The ``fisheye`` model is Kannala-Brandt's, as OpenCV's cv2.fisheye:

    r      = sqrt(x^2 + y^2),  theta = atan(r)
    theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)
    xd, yd = (theta_d / r) (x, y)

with its four coefficients held in the slots named k1, k2, k3, k4 of the same 8-vector
(indices 0, 1, 4, 5); files and OpenCV's fisheye functions carry them as ``(k1, k2, k3, k4)``.
Like OpenCV's, it works on normalised coordinates, so its field of view is below 180 degrees.

Valid domain
------------
The distortion map is invertible only where it does not fold over: where the radial factor is
positive and ``d(r rad)/dr > 0`` from the centre out to the point. :func:`valid_radius` finds the
first radius where this fails; :func:`undistort` reports points beyond it, or where the Newton
iteration does not converge, as invalid rather than returning a wrong ray.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import InputError
from .rotations import rotate_with_jacobian, rotation_matrix

#: Names of the 13 intrinsic parameters, in the order used by every Jacobian.
INTRINSIC_NAMES = ("fx", "fy", "cx", "cy", "skew",
                   "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
#: Names of the distortion coefficients, OpenCV's order.
DIST_NAMES = INTRINSIC_NAMES[5:]

#: Largest image side (px) and largest distortion coefficient a camera may have.
MAX_IMAGE_SIDE = 100_000
MAX_DIST_COEFFICIENT = 1e4
#: Lens models and the distortion coefficients each one may have non-zero.
MODELS = {
    "pinhole": (),
    "radial2": ("k1", "k2"),
    "brown5": ("k1", "k2", "p1", "p2", "k3"),
    "rational8": DIST_NAMES,
    "fisheye": ("k1", "k2", "k3", "k4"),
}
#: Slots of the 8-vector that hold the fisheye model's k1..k4.
FISHEYE_SLOTS = (0, 1, 4, 5)


def focal_range(width: int, height: int) -> tuple[float, float]:
    """The physical focal lengths (px) of a camera of this image size: a thousandth of the
    image's larger side to a thousand of them."""
    side = float(max(width, height))
    return 1e-3 * side, 1e3 * side


@dataclass(frozen=True)
class CameraModel:
    """A pinhole camera with Brown-Conrady / rational distortion.

    Parameters
    ----------
    width, height : int
        Image size in pixels.
    fx, fy : float
        Focal lengths in pixels.
    cx, cy : float
        Principal point in pixels (0-based, pixel centres at integers).
    skew : float
        Skew term of K (pixels); ``u = fx xd + skew yd + cx``.
    dist : (8,) array
        ``(k1, k2, p1, p2, k3, k4, k5, k6)``; shorter inputs are zero-padded.
    model : str
        One of :data:`MODELS`; says which coefficients a calibration may free.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    skew: float = 0.0
    dist: np.ndarray = field(default_factory=lambda: np.zeros(8))
    model: str = "brown5"

    def __post_init__(self) -> None:
        d = np.zeros(8)
        given = np.asarray(self.dist, dtype=float).ravel()
        if given.size > 8:
            raise InputError(f"distortion has {given.size} coefficients; at most 8 are supported")
        d[: given.size] = given
        object.__setattr__(self, "dist", d)
        if not isinstance(self.model, str) or self.model not in MODELS:
            raise InputError(f"unknown camera model {self.model!r}; expected one of "
                             + ", ".join(MODELS))
        vals = np.array([self.fx, self.fy, self.cx, self.cy, self.skew, *d])
        if not np.all(np.isfinite(vals)):
            raise InputError("camera parameters must be finite numbers")
        if isinstance(self.width, (bool, np.bool_)) or isinstance(self.height, (bool, np.bool_)) \
                or int(self.width) != self.width or int(self.height) != self.height or \
                not (0 < self.width <= MAX_IMAGE_SIDE and 0 < self.height <= MAX_IMAGE_SIDE):
            raise InputError(f"camera width and height must be integers in 1..{MAX_IMAGE_SIDE}")
        # physical ranges: a focal length of a thousandth of the image to a thousand images,
        # the principal point within ten image sizes, distortion coefficients of real lenses
        side = float(max(self.width, self.height))
        f_lo, f_hi = focal_range(self.width, self.height)
        if not (f_lo <= self.fx <= f_hi and f_lo <= self.fy <= f_hi):
            raise InputError(f"camera focal lengths must be positive and within "
                             f"{f_lo:g}-{f_hi:g} px for a {side:.0f} px image, not "
                             f"fx={self.fx:g}, fy={self.fy:g}")
        if max(abs(self.cx), abs(self.cy), abs(self.skew)) > 10 * side:
            raise InputError("camera principal point and skew must lie within ten image sizes")
        if np.abs(d).max() > MAX_DIST_COEFFICIENT:
            raise InputError(f"camera distortion coefficients must be within "
                             f"+-{MAX_DIST_COEFFICIENT:g}, not {np.abs(d).max():g}")
        extra = [n for n, v in zip(DIST_NAMES, d) if v != 0 and n not in MODELS[self.model]]
        if extra:
            raise InputError(f"camera model {self.model!r} has no " + ", ".join(extra)
                             + f", but they are non-zero; use model "
                             f"{model_for_dist(d)!r} or set them to 0")

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_K(cls, K: np.ndarray, dist, width: int, height: int,
               model: str | None = None) -> CameraModel:
        """Build from a 3x3 camera matrix, OpenCV distortion coefficients and the image size
        (px); the model is the smallest that holds the coefficients unless given."""
        K = np.asarray(K, dtype=float)
        if K.shape != (3, 3):
            raise InputError("K must be a 3x3 matrix")
        if not np.allclose([K[1, 0], K[2, 0], K[2, 1], K[2, 2]], [0, 0, 0, 1]):
            raise InputError("K must be upper triangular with K[2][2] = 1")
        d = np.asarray(dist, dtype=float).ravel()
        if model == "fisheye" and d.size != 8:
            # OpenCV's fisheye D = (k1, k2, k3, k4), into their slots of the 8-vector (an
            # 8-vector is taken as the slots themselves)
            if d.size not in (0, 4):
                raise InputError(f"a fisheye camera has 4 coefficients (k1..k4), not {d.size}")
            full = np.zeros(8)
            if d.size:
                full[list(FISHEYE_SLOTS)] = d
            d = full
        return cls(int(width), int(height), K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1], d,
                   model or model_for_dist(d))

    @classmethod
    def from_vector(cls, params: np.ndarray, width: int, height: int,
                    model: str = "brown5") -> CameraModel:
        """Build from the 13-vector of :data:`INTRINSIC_NAMES`."""
        p = np.asarray(params, dtype=float)
        return cls(width, height, p[0], p[1], p[2], p[3], p[4], p[5:13].copy(), model)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CameraModel:
        """Build from a ``circlecal.camera/1`` dictionary (keys width, height, K, dist, model),
        its values typed strictly (:mod:`circlecal.documents`): ``width`` and ``height``
        whole numbers in 1..:data:`MAX_IMAGE_SIDE` (``true`` is not a width), ``K`` a 3x3
        and ``dist`` a list of numbers (``"500"`` is not a number), ``model`` a model's
        name."""
        from .documents import array, integer, text

        if not isinstance(d, dict):
            raise InputError("a camera file must hold a JSON object")
        schema = d.get("schema", "circlecal.camera/1")
        if schema != "circlecal.camera/1":
            raise InputError(f"this is a {str(schema)[:40]} file, not a camera file "
                             "(circlecal.camera/1)")
        missing = [k for k in ("width", "height", "K") if k not in d]
        if missing:
            raise InputError("camera file lacks " + ", ".join(missing))
        w = integer(d["width"], "camera width", 1, MAX_IMAGE_SIDE)
        h = integer(d["height"], "camera height", 1, MAX_IMAGE_SIDE)
        K = array(d["K"], "camera K", (3, 3))
        dist = array(d.get("dist", []), "camera dist", (None,))
        model = d.get("model")
        if model is not None:
            model = text(model, "camera model", 40)
        if dist.size not in (0, 4, 5, 8):
            raise InputError(f"camera dist must have 0, 4, 5 or 8 coefficients, not {dist.size}")
        return cls.from_K(K, dist, w, h, model)

    # ------------------------------------------------------------------ views
    @property
    def K(self) -> np.ndarray:
        """The 3x3 camera matrix."""
        return np.array([[self.fx, self.skew, self.cx], [0.0, self.fy, self.cy], [0, 0, 1.0]])

    @property
    def size(self) -> tuple[int, int]:
        """Image size ``(width, height)``."""
        return (int(self.width), int(self.height))

    @property
    def intrinsics(self) -> np.ndarray:
        """The 13-vector of :data:`INTRINSIC_NAMES`."""
        return np.array([self.fx, self.fy, self.cx, self.cy, self.skew, *self.dist])

    @property
    def has_distortion(self) -> bool:
        """Whether pixels differ from the ideal pinhole's: any non-zero coefficient, and
        always for ``fisheye`` (with k1..k4 = 0 it is the equidistant projection)."""
        return self.model == "fisheye" or bool(np.any(self.dist != 0))

    def dist_opencv(self) -> np.ndarray:
        """Distortion coefficients as OpenCV takes them: trimmed to the shortest faithful
        length (5 or 8), or for ``fisheye`` cv2.fisheye's ``(k1, k2, k3, k4)``."""
        if self.model == "fisheye":
            return self.dist[list(FISHEYE_SLOTS)].copy()
        return self.dist.copy() if np.any(self.dist[5:] != 0) else self.dist[:5].copy()

    def to_dict(self) -> dict[str, Any]:
        """The ``circlecal.camera/1`` core keys (``dist`` as :meth:`dist_opencv`)."""
        return {"schema": "circlecal.camera/1", "width": int(self.width),
                "height": int(self.height), "model": self.model,
                "K": self.K.tolist(), "dist": self.dist_opencv().tolist()}

    def project(self, points: np.ndarray, rvec=None, tvec=None) -> np.ndarray:
        """(N, 2) pixels of (N, 3) points, mm: in the camera frame, or in a frame posed by
        ``X_cam = R(rvec) X + tvec`` (see :func:`project`)."""
        return project(self, points, rvec, tvec)

    def undistort(self, pixels: np.ndarray) -> np.ndarray:
        """(N, 2) ideal pinhole pixels (no distortion, same K) of raw pixels; NaN where a
        pixel lies outside the lens model's domain (see :func:`undistort_pixels`).

        >>> cam = CameraModel(640, 480, 500.0, 500.0, 319.5, 239.5, dist=[-0.2])
        >>> raw = cam.project(np.array([[0.1, -0.05, 1.0]]))
        >>> cam.undistort(raw).round(9).tolist()
        [[369.5, 214.5]]
        """
        uv, ok = undistort_pixels(self, pixels)
        return np.where(ok[:, None], uv, np.nan)

    def without_distortion(self) -> CameraModel:
        """The same camera with all distortion coefficients zero (an ideal pinhole; a fisheye
        becomes the ``pinhole`` model)."""
        return CameraModel(self.width, self.height, self.fx, self.fy, self.cx, self.cy,
                           self.skew, np.zeros(8),
                           "pinhole" if self.model == "fisheye" else self.model)


def model_for_dist(dist: np.ndarray) -> str:
    """The smallest model of :data:`MODELS` that holds these coefficients."""
    d = np.zeros(8)
    d[: len(dist)] = dist
    if np.any(d[5:] != 0):
        return "rational8"
    if np.any(d[2:5] != 0):
        return "brown5"
    if np.any(d[:2] != 0):
        return "radial2"
    return "pinhole"


# ---------------------------------------------------------------------- distortion
def _radial(r2: np.ndarray, dist: np.ndarray):
    """Radial factor, its derivative w.r.t. r2, numerator and denominator."""
    k1, k2, _, _, k3, k4, k5, k6 = dist
    num = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    den = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6))
    dnum = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    dden = k4 + r2 * (2.0 * k5 + 3.0 * k6 * r2)
    rad = num / den
    drad = (dnum * den - num * dden) / (den * den)
    return rad, drad, num, den


def _theta_d(theta: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """The fisheye model's distorted angle ``theta (1 + k1 theta^2 + ... + k4 theta^8)``."""
    k1, k2, k3, k4 = dist[list(FISHEYE_SLOTS)]
    t2 = theta * theta
    return theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))


def _theta_d_slope(t2: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """d theta_d / d theta of the fisheye model at theta^2 = ``t2``."""
    k1, k2, k3, k4 = dist[list(FISHEYE_SLOTS)]
    return 1.0 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))


def _fisheye(xy: np.ndarray, dist: np.ndarray, jacobians: bool, coefficient_jacobian: bool):
    """Kannala-Brandt distortion (see the module's description) with its Jacobians."""
    k1, k2, k3, k4 = dist[list(FISHEYE_SLOTS)]
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    r = np.sqrt(r2)
    th = np.arctan(r)
    t2 = th * th
    poly = 1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))
    small = r < 1e-8
    rs = np.where(small, 1.0, r)
    # theta / r -> 1 at the centre, so s = theta_d / r -> 1
    th_over_r = np.where(small, 1.0, th / rs)
    s = th_over_r * poly
    out = np.stack([s * x, s * y], axis=1)
    if not jacobians:
        return out
    # d s / d r / r, by the quotient rule: (theta_d' / (1 + r^2) - s) / r^2, and its limit
    # 2 (k1 - 1/3) at the centre
    dpoly = _theta_d_slope(t2, dist)
    g = np.where(small, 2.0 * (k1 - 1.0 / 3.0),
                 (dpoly / (1.0 + r2) - s) / np.where(small, 1.0, r2))
    J = np.empty((len(x), 2, 2))
    J[:, 0, 0] = s + g * x * x
    J[:, 0, 1] = g * x * y
    J[:, 1, 0] = J[:, 0, 1]
    J[:, 1, 1] = s + g * y * y
    if not coefficient_jacobian:
        return out, J, None
    Jd = np.zeros((len(x), 2, 8))
    power = t2
    for slot in FISHEYE_SLOTS:  # d theta_d / d k_i = theta^(2i + 1)
        f = th_over_r * power
        Jd[:, 0, slot] = f * x
        Jd[:, 1, slot] = f * y
        power = power * t2
    return out, J, Jd


def distort(xy: np.ndarray, dist: np.ndarray, jacobians: bool = False,
            coefficient_jacobian: bool = True, model: str = "rational8"):
    """Apply the distortion to normalised coordinates.

    Parameters
    ----------
    xy : (N, 2) normalised (undistorted) coordinates
    dist : (8,) coefficients ``(k1, k2, p1, p2, k3, k4, k5, k6)``
    model : ``fisheye`` for Kannala-Brandt (its k1..k4 in slots 0, 1, 4, 5); any other model
        is the polynomial / rational one (its absent coefficients are zero)
    jacobians : bool
        Also return d xd / d xy (N, 2, 2) and d xd / d dist (N, 2, 8).
    coefficient_jacobian : bool
        With ``jacobians``, whether to compute d xd / d dist (None otherwise).

    Returns
    -------
    xd : (N, 2) distorted normalised coordinates, and the Jacobians if asked for.
    """
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    dist = np.asarray(dist, dtype=float)
    if model == "fisheye":
        return _fisheye(xy, dist, jacobians, coefficient_jacobian)
    p1, p2 = dist[2], dist[3]
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    rad, drad, num, den = _radial(r2, dist)
    xd = x * rad + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * rad + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    out = np.stack([xd, yd], axis=1)
    if not jacobians:
        return out
    J = np.empty((len(x), 2, 2))
    J[:, 0, 0] = rad + 2.0 * x * x * drad + 2.0 * p1 * y + 6.0 * p2 * x
    J[:, 0, 1] = 2.0 * x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y
    J[:, 1, 0] = J[:, 0, 1]
    J[:, 1, 1] = rad + 2.0 * y * y * drad + 6.0 * p1 * y + 2.0 * p2 * x
    if not coefficient_jacobian:
        return out, J, None
    Jd = np.empty((len(x), 2, 8))
    r4, r6 = r2 * r2, r2 * r2 * r2
    for col, rp in ((0, r2), (1, r4), (4, r6)):  # k1, k2, k3: d rad = r^p / den
        Jd[:, 0, col] = x * rp / den
        Jd[:, 1, col] = y * rp / den
    for col, rp in ((5, r2), (6, r4), (7, r6)):  # k4, k5, k6: d rad = -num r^p / den^2
        g = -num * rp / (den * den)
        Jd[:, 0, col] = x * g
        Jd[:, 1, col] = y * g
    Jd[:, 0, 2] = 2.0 * x * y
    Jd[:, 1, 2] = r2 + 2.0 * y * y
    Jd[:, 0, 3] = r2 + 2.0 * x * x
    Jd[:, 1, 3] = 2.0 * x * y
    return out, J, Jd


def valid_radius(dist: np.ndarray, r_max: float = 20.0, model: str = "rational8") -> float:
    """Largest normalised radius out to which the radial distortion is invertible.

    It is the first radius where the radial factor stops being positive or ``r * rad(r)``
    stops increasing (for ``fisheye``: where theta_d(theta) stops increasing), found by a
    dense scan and bisection; ``inf`` if none up to ``r_max``. Tangential terms are small and
    are checked pointwise in :func:`undistort`. Cached per coefficient set: undistortion asks
    for it on every call.
    """
    return _valid_radius(tuple(float(v) for v in np.asarray(dist, dtype=float).ravel()),
                         float(r_max), model == "fisheye")


@functools.lru_cache(maxsize=64)
def _valid_radius(dist_key: tuple, r_max: float, fisheye: bool = False) -> float:
    dist = np.array(dist_key)

    def ok(r):
        if fisheye:
            t2 = np.arctan(r) ** 2
            return _theta_d_slope(t2, dist) > 0
        # a rational model's denominator may vanish on the scan: not invertible there
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            rad, drad, _, den = _radial(r * r, dist)
            return (den > 0) & (rad > 0) & (rad + 2.0 * r * r * drad > 0)

    r = np.linspace(0.0, r_max, 200001)
    good = ok(r)
    if good.all():
        return float("inf")
    i = int(np.argmin(good))
    lo, hi = r[i - 1], r[i]
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if ok(np.array([mid]))[0]:
            lo = mid
        else:
            hi = mid
    return float(lo)


# ---------------------------------------------------------------------- projection
def project(camera: CameraModel, points: np.ndarray, rvec=None, tvec=None,
            jacobians: bool = False):
    """Project 3-D points to pixels.

    Parameters
    ----------
    camera : CameraModel
    points : (N, 3) points in mm, in the target frame when a pose is given, else in the
        camera frame.
    rvec, tvec : (3,) optional pose, ``X_cam = R(rvec) @ X + tvec`` (radians, mm).
    jacobians : bool
        Also return a dict of analytic Jacobians: ``"point"`` (N, 2, 3) with respect to
        ``points`` (in their own frame), ``"rvec"`` (N, 2, 3), ``"tvec"`` (N, 2, 3) and
        ``"intrinsics"`` (N, 2, 13) in the order of :data:`INTRINSIC_NAMES`.

    Returns
    -------
    uv : (N, 2) pixels. Points with Z <= 0 give NaN.
    """
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    if rvec is not None:
        Xc, dX_dr = rotate_with_jacobian(rvec, P)
        R = rotation_matrix(rvec)
        Xc = Xc + np.asarray(tvec, dtype=float).reshape(1, 3)
    else:
        Xc, dX_dr, R = P, None, np.eye(3)
    Z = Xc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        iz = np.where(Z > 0, 1.0 / Z, np.nan)
    xy = Xc[:, :2] * iz[:, None]
    if not jacobians:
        xd = distort(xy, camera.dist, model=camera.model)
        return _to_pixels(camera, xd)
    xd, Jdist, Jdd = distort(xy, camera.dist, jacobians=True, model=camera.model)
    uv = _to_pixels(camera, xd)
    n = len(P)
    # d(x, y)/d Xc
    Jn = np.zeros((n, 2, 3))
    Jn[:, 0, 0] = iz
    Jn[:, 1, 1] = iz
    Jn[:, 0, 2] = -xy[:, 0] * iz
    Jn[:, 1, 2] = -xy[:, 1] * iz
    Kp = np.array([[camera.fx, camera.skew], [0.0, camera.fy]])
    J_uv_xc = Kp @ Jdist @ Jn  # (n, 2, 3): d uv / d Xc
    jac = {"tvec": J_uv_xc, "point": J_uv_xc @ R}
    jac["rvec"] = J_uv_xc @ dX_dr if dX_dr is not None else np.zeros((n, 2, 3))
    Ji = np.zeros((n, 2, 13))
    Ji[:, 0, 0] = xd[:, 0]
    Ji[:, 1, 1] = xd[:, 1]
    Ji[:, 0, 2] = 1.0
    Ji[:, 1, 3] = 1.0
    Ji[:, 0, 4] = xd[:, 1]
    Ji[:, :, 5:] = Kp @ Jdd
    jac["intrinsics"] = Ji
    return uv, jac


def _to_pixels(camera: CameraModel, xd: np.ndarray) -> np.ndarray:
    u = camera.fx * xd[:, 0] + camera.skew * xd[:, 1] + camera.cx
    v = camera.fy * xd[:, 1] + camera.cy
    return np.stack([u, v], axis=1)


def pixels_to_distorted(camera: CameraModel, uv: np.ndarray) -> np.ndarray:
    """Invert K: pixels to distorted normalised coordinates (exact, linear)."""
    uv = np.asarray(uv, dtype=float).reshape(-1, 2)
    yd = (uv[:, 1] - camera.cy) / camera.fy
    xd = (uv[:, 0] - camera.cx - camera.skew * yd) / camera.fx
    return np.stack([xd, yd], axis=1)


def undistort(camera: CameraModel, uv: np.ndarray, tol_px: float = 1e-10,
              max_iter: int = 60, initial: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
    """Pixels to undistorted normalised coordinates (the ray is ``(x, y, 1)``).

    Newton's method on ``distort(xy) = xd`` with the analytic 2x2 Jacobian, started at
    ``xy = xd`` and damped by step halving whenever a step would increase the residual.

    Parameters
    ----------
    camera : CameraModel
    uv : (N, 2) pixels
    tol_px : float
        Convergence threshold on the reprojection residual, in pixels.
    max_iter : int
    initial : (N, 2) optional starting values (normalised); non-finite rows start at ``xd``.
        A good start (e.g. interpolated from neighbours) saves most iterations.

    Returns
    -------
    xy : (N, 2) normalised coordinates; NaN where invalid.
    valid : (N,) bool. False where the iteration did not converge to ``tol_px``, where the
        solution lies beyond :func:`valid_radius` (the model folds over there, so a pixel has
        no unique ray), or where the local Jacobian is not positive definite in orientation.
    """
    xd = pixels_to_distorted(camera, uv)
    n = len(xd)
    if not camera.has_distortion:
        return xd, np.all(np.isfinite(xd), axis=1)
    scale = max(camera.fx, camera.fy)  # normalised -> px, for the tolerance
    if camera.model == "fisheye":
        return _undistort_fisheye(camera.dist, xd, tol_px / scale, max_iter)
    xy = xd.copy()
    if initial is not None:
        initial = np.asarray(initial, dtype=float).reshape(-1, 2)
        good = np.all(np.isfinite(initial), axis=1)
        xy[good] = initial[good]
    res = distort(xy, camera.dist, model=camera.model) - xd
    err = np.linalg.norm(res, axis=1) * scale
    active = np.isfinite(err) & (err > tol_px)
    for _ in range(max_iter):
        if not active.any():
            break
        if np.count_nonzero(active) > 0.5 * n:
            # most points still moving (the first steps): the whole arrays, not gathered
            # copies (each point's arithmetic is its own, so the values are the same; the
            # inactive points' values, NaN among them, are computed and dropped unheard)
            xy, res, err, active = _newton_step(camera, xd, xy, res, err, active, scale,
                                                tol_px, quiet=True)
            continue
        idx = np.nonzero(active)[0]
        xy[idx], res[idx], err[idx], active[idx] = _newton_step(
            camera, xd[idx], xy[idx], res[idx], err[idx], np.ones(len(idx), bool), scale,
            tol_px, quiet=False)
    converged = np.isfinite(err) & (err <= tol_px)
    r_ok = np.hypot(xy[:, 0], xy[:, 1]) < valid_radius(camera.dist, model=camera.model)
    _, J, _ = distort(np.nan_to_num(xy), camera.dist, jacobians=True,
                      coefficient_jacobian=False, model=camera.model)
    det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
    valid = converged & r_ok & (det > 0) & (J[:, 0, 0] > 0) & (J[:, 1, 1] > 0)
    xy[~valid] = np.nan
    assert xy.shape == (n, 2)
    return xy, valid


def _newton_step(camera: CameraModel, xd, xy, res, err, active, scale: float, tol_px: float,
                 quiet: bool):
    """One step of :func:`undistort`'s damped Newton iteration on ``distort(xy) = xd``, kept
    for the ``active`` points (the others stay as they are): the new ``xy, res, err,
    active``. A point whose step, halved up to 20 times, does not lower its residual stops.
    ``quiet``: the inactive points' invalid values and overflows raise no warning."""
    ignore = {"invalid": "ignore", "over": "ignore"} if quiet else {}
    with np.errstate(**ignore):
        _, J, _ = distort(xy, camera.dist, jacobians=True, coefficient_jacobian=False,
                          model=camera.model)
    det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
    with np.errstate(divide="ignore", invalid="ignore", **({"over": "ignore"} if quiet else {})):
        step = np.stack([(J[:, 1, 1] * res[:, 0] - J[:, 0, 1] * res[:, 1]) / det,
                         (-J[:, 1, 0] * res[:, 0] + J[:, 0, 0] * res[:, 1]) / det], axis=1)
    lam = np.ones(len(xy))
    with np.errstate(**ignore):
        new_xy = xy - step
        new_res = distort(new_xy, camera.dist, model=camera.model) - xd
        new_err = np.linalg.norm(new_res, axis=1) * scale
    for _ in range(20):  # halve the steps that did not reduce the residual
        worse = np.flatnonzero(~((new_err < err) | (new_err <= tol_px)) & (lam > 1e-6) &
                               active)
        if not len(worse):
            break
        lam[worse] *= 0.5
        new_xy[worse] = xy[worse] - lam[worse, None] * step[worse]
        new_res[worse] = distort(new_xy[worse], camera.dist, model=camera.model) - xd[worse]
        new_err[worse] = np.linalg.norm(new_res[worse], axis=1) * scale
    improved = ((new_err < err) | (new_err <= tol_px)) & active
    keep = improved[:, None]
    xy = np.where(keep, new_xy, xy)
    res = np.where(keep, new_res, res)
    err = np.where(improved, new_err, err)
    return xy, res, err, improved & np.isfinite(err) & (err > tol_px)


def _undistort_fisheye(dist: np.ndarray, xd: np.ndarray, tol: float, max_iter: int
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Kannala-Brandt undistortion by 1-D Newton on ``theta_d(theta) = |xd|``: the model is
    radially symmetric, so only the angle off the axis is unknown, and the direction of
    ``xd`` is the ray's. A pixel whose angle is 90 degrees or more (the corners of a lens of
    180 degrees or wider) has no point on the plane z = 1: it is invalid here, as is one
    beyond the fold where theta_d stops increasing. ``tol`` is in normalised units."""
    finite = np.all(np.isfinite(xd), axis=1)
    td = np.where(finite, np.hypot(xd[:, 0], xd[:, 1]), 0.0)
    theta = np.minimum(td, np.pi)
    for _ in range(max_iter):
        f = _theta_d(theta, dist) - td
        slope = _theta_d_slope(theta * theta, dist)
        step = np.where(slope > 0, f / np.where(slope > 0, slope, 1.0), 0.0)
        theta = np.clip(theta - step, 0.0, np.pi)
        if np.all(np.abs(step) < 1e-15 + 1e-15 * theta):
            break
    f = _theta_d(theta, dist) - td
    fold = np.arctan(valid_radius(dist, model="fisheye"))
    valid = finite & (np.abs(f) <= tol) & (theta < min(fold, np.pi / 2 - 1e-9))
    r = np.tan(np.where(valid, theta, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(td > 1e-15, r / np.where(td > 1e-15, td, 1.0), 1.0)
    xy = np.where(valid[:, None], xd * ratio[:, None], np.nan)
    return xy, valid


def unproject(camera: CameraModel, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels to unit rays in the camera frame.

    Returns
    -------
    rays : (N, 3) unit vectors, NaN where invalid.
    valid : (N,) bool, as in :func:`undistort`.
    """
    xy, valid = undistort(camera, uv)
    rays = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
    return rays / np.linalg.norm(rays, axis=1, keepdims=True), valid


def undistort_pixels(camera: CameraModel, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distorted pixels to the pixels of the same camera without distortion (ideal pinhole)."""
    xy, valid = undistort(camera, uv)
    return _to_pixels(camera, xy), valid


def undistort_point_sets(camera: CameraModel | None, point_sets: list[np.ndarray],
                         weights: list[np.ndarray] | None = None, min_points: int = 6
                         ) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Many point sets (e.g. each circle's edge points) in ideal pixels, undistorted in one
    call (the cost is per call, not per point), with their weights; points outside the lens
    model's domain are dropped. Without a camera or distortion the sets are returned as they
    are.

    Raises
    ------
    InputError when a set keeps fewer than ``min_points`` points (an ellipse needs 5; one
    more leaves a residual to judge the fit by).
    """
    sets = [np.asarray(e, float).reshape(-1, 2) for e in point_sets]
    wts = [np.ones(len(e)) if weights is None or weights[k] is None else
           np.asarray(weights[k], float).reshape(-1) for k, e in enumerate(sets)]
    if camera is None or not camera.has_distortion or not sets:
        return sets, wts
    p, ok = undistort_pixels(camera, np.vstack(sets))
    split = np.cumsum([len(e) for e in sets])[:-1]
    out, wout = [], []
    for pk, gk, wk in zip(np.split(p, split), np.split(ok, split), wts):
        if gk.sum() < min_points:
            raise InputError("a circle's edge points lie outside the lens model's valid domain")
        out.append(pk[gk])
        wout.append(wk[gk])
    return out, wout


def distort_pixels(camera: CameraModel, uv_ideal: np.ndarray) -> np.ndarray:
    """Ideal pinhole pixels to the distorted pixels of this camera."""
    xy = pixels_to_distorted(camera, uv_ideal)  # with no distortion, K^-1 is the whole inverse
    return _to_pixels(camera, distort(xy, camera.dist, model=camera.model))


#: The public name of :class:`CameraModel`.
Camera = CameraModel
