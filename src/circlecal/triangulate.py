"""Binocular positioning: 3-D points from a calibrated rig and a pixel in each camera.

Rig convention (docs/FORMATS.md): ``X_right = R X_left + T``; points are in the left
camera's frame, mm.

Raw pixels are first undistorted by each camera's model to ideal pixels. Then:

``linear``
    The homogeneous DLT: the four rows ``x p3^T - p1^T`` ... of both projection matrices, solved
    by SVD. Not optimal under pixel noise; the fallback.
``optimal``
    Lindstrom's (2010) ``niter2``: the smallest corrections of the two ideal pixels that satisfy
    the epipolar constraint exactly (two closed-form iterations, equal to Hartley and Sturm's
    polynomial solution to machine precision in practice), then the exact intersection of the
    corrected rays. This is the maximum-likelihood point under isotropic Gaussian pixel noise.

The covariance of a point is first order: ``sigma^2 (J^T J)^-1``, with J the 4x3 Jacobian of
both (distorted) projections w.r.t. the point.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace

import numpy as np

from .camera import CameraModel, project, undistort_pixels
from .errors import InputError
from .rotations import rotation_matrix, rotation_vector, skew


@dataclass(frozen=True)
class Rig:
    """Two cameras and their relative pose ``X_right = R X_left + T`` (mm).

    ``covariance`` (optional) is the calibration's covariance of the camera parameters keyed
    by ``parameters``, each ``(camera, name)`` with camera 0 the left and 1 the right (the
    right's extrinsics are the rig's ``R``, ``T``): triangulated points then carry the
    calibration's uncertainty beside the pixels', as a :class:`MultiRig`'s do.
    """

    left: CameraModel
    right: CameraModel
    R: np.ndarray
    T: np.ndarray
    covariance: np.ndarray | None = None
    parameters: tuple[tuple[int, str], ...] = ()

    def __post_init__(self) -> None:
        cov, keys = check_covariance(self.covariance, self.parameters, ["left", "right"])
        object.__setattr__(self, "covariance", cov)
        object.__setattr__(self, "parameters", keys)

    @property
    def E(self) -> np.ndarray:
        """Essential matrix: ``x_r^T E x_l = 0`` for normalised rays."""
        return skew(self.T) @ self.R

    @property
    def F(self) -> np.ndarray:
        """Fundamental matrix in ideal (undistorted) pixels: ``u_r^T F u_l = 0``."""
        F = np.linalg.inv(self.right.K).T @ self.E @ np.linalg.inv(self.left.K)
        return F / np.linalg.norm(F)

    def right_poses(self, rvecs: np.ndarray, tvecs: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
        """Target poses seen by the right camera from poses seen by the left: R R_v, R t_v + T.

        Parameters
        ----------
        rvecs, tvecs : (V, 3) target poses in the left camera's frame (radians, mm)
        """
        return right_poses(self.R, self.T, rvecs, tvecs)

    def projection_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """Ideal-pixel projection matrices ``K_l [I | 0]`` and ``K_r [R | T]``."""
        Pl = self.left.K @ np.hstack([np.eye(3), np.zeros((3, 1))])
        Pr = self.right.K @ np.hstack([self.R, self.T.reshape(3, 1)])
        return Pl, Pr

    def triangulate(self, left_px: np.ndarray, right_px: np.ndarray, sigma_px: float = 0.05,
                    method: str = "optimal", calibration: bool = True) -> Located:
        """3-D points (left camera frame, mm) from raw (distorted) pixel pairs ((N, 2) each),
        with their covariance for ``sigma_px`` of pixel noise (and the calibration's, where
        the rig carries it and ``calibration`` is true): see :func:`locate`."""
        return locate(self, left_px, right_px, sigma_px, method, calibration)

    @classmethod
    def load(cls, path) -> Rig:
        """The rig of a RIG.json (``circlecal.rig/1``)."""
        from .exports import rig_from_document
        from .io import read_json

        return rig_from_document(read_json(path, "rig file"))


def check_covariance(covariance, parameters, names: list[str]
                     ) -> tuple[np.ndarray | None, tuple[tuple[int, str], ...]]:
    """A rig's calibration covariance and its keys, checked: ``parameters`` are
    ``(camera, name)`` keys (or texts ``<camera>.<name>``, matched whole, see
    :func:`~circlecal.names.covariance_keys`), one per row of a finite, symmetric (K, K)
    matrix with a non-negative diagonal (mm, radians, px).

    Returns
    -------
    (covariance or None, keys as a tuple of (camera position, parameter name))

    Raises
    ------
    InputError for a matrix of another shape, keys of no camera or named twice, or a matrix
    that is not a covariance.
    """
    from .camera import INTRINSIC_NAMES
    from .names import EXTRINSIC_NAMES, covariance_keys

    if covariance is None:
        if len(parameters):
            raise InputError("covariance parameters are given without a covariance")
        return None, ()
    keys = list(parameters)
    if keys and all(isinstance(k, str) for k in keys):
        keys = covariance_keys(keys, names)
    known = (*INTRINSIC_NAMES, *EXTRINSIC_NAMES)
    checked = []
    for k in keys:
        if not (isinstance(k, tuple) and len(k) == 2 and isinstance(k[0], (int, np.integer))
                and not isinstance(k[0], bool) and 0 <= k[0] < len(names) and k[1] in known):
            raise InputError(f"covariance key {k!r} is not (camera 0..{len(names) - 1}, "
                             "parameter name)")
        if k[0] == 0 and k[1] in EXTRINSIC_NAMES:
            raise InputError("the reference camera's extrinsics are fixed: the covariance "
                             "cannot hold them")
        checked.append((int(k[0]), str(k[1])))
    if len(set(checked)) != len(checked):
        raise InputError("the covariance holds a camera's parameter twice")
    M = np.asarray(covariance, dtype=float)
    n = len(checked)
    if M.shape != (n, n) or not np.all(np.isfinite(M)):
        raise InputError(f"the covariance must be {n}x{n} finite numbers, one row per "
                         "parameter")
    scale = float(np.abs(M).max()) if n else 0.0
    if np.any(np.diag(M) < 0) or np.abs(M - M.T).max(initial=0.0) > 1e-9 * scale:
        raise InputError("the covariance is not one: it must be symmetric with a "
                         "non-negative diagonal")
    return M, tuple(checked)


def camera_covariance(covariance: np.ndarray, parameters, names: list[str],
                      aliases: dict[str, int] | None = None
                      ) -> tuple[np.ndarray | None, tuple[tuple[int, str], ...]]:
    """The cameras' block of a calibration's covariance (its board poses' rows left out) and
    its keys ``(camera position, parameter)``, each parameter text matched whole against the
    cameras' names (:func:`~circlecal.names.covariance_keys`); (None, ()) where no camera
    parameter is free.

    >>> cov, keys = camera_covariance(np.diag([1.0, 2.0, 3.0]), ["a.fx", "view0.rx", "b.tz"],
    ...                               ["a", "b"])
    >>> np.diag(cov).tolist(), keys
    ([1.0, 3.0], ((0, 'fx'), (1, 'tz')))
    """
    from .names import covariance_keys

    keys = covariance_keys(parameters, names, aliases)
    keep = [k for k, key in enumerate(keys) if key is not None]
    if not keep:
        return None, ()
    M = np.asarray(covariance, dtype=float)
    return M[np.ix_(keep, keep)], tuple(keys[k] for k in keep)


def right_poses(R: np.ndarray, T: np.ndarray, rvecs: np.ndarray, tvecs: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """Poses ``X_right = (R R_v) X + (R t_v + T)`` of target views given in the left frame."""
    rv = np.array([rotation_vector(R @ rotation_matrix(r)) for r in np.atleast_2d(rvecs)])
    tv = np.atleast_2d(tvecs) @ R.T + T
    return rv, tv


@dataclass(frozen=True)
class Rectification:
    """Stereo rectification (OpenCV's stereoRectify, alpha = 0) and its remap tables.

    Attributes
    ----------
    R1, R2 : rectifying rotations of the left and right cameras
    P1, P2 : projection matrices of the rectified cameras
    Q : disparity-to-depth matrix
    left_maps, right_maps : (map_x, map_y) float32 tables for cv2.remap
    """

    R1: np.ndarray
    R2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    Q: np.ndarray
    left_maps: tuple[np.ndarray, np.ndarray]
    right_maps: tuple[np.ndarray, np.ndarray]

    def remap(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The rectified pair of a left and a right image."""
        return self.remap_one(left, "left"), self.remap_one(right, "right")

    def remap_one(self, image: np.ndarray, side: str) -> np.ndarray:
        """One rectified image of the ``left`` or ``right`` camera."""
        import cv2

        maps = self.left_maps if side == "left" else self.right_maps
        if image.shape[:2] != maps[0].shape[:2]:
            raise InputError(f"the {side} image is {image.shape[1]}x{image.shape[0]}, not "
                             f"{maps[0].shape[1]}x{maps[0].shape[0]}")
        return cv2.remap(image, maps[0], maps[1], cv2.INTER_LINEAR)

    def npz_bytes(self) -> bytes:
        """The maps and matrices as one compressed NumPy archive."""
        import io

        buf = io.BytesIO()
        np.savez_compressed(buf, left_map_x=self.left_maps[0], left_map_y=self.left_maps[1],
                            right_map_x=self.right_maps[0], right_map_y=self.right_maps[1],
                            R1=self.R1, R2=self.R2, P1=self.P1, P2=self.P2, Q=self.Q)
        return buf.getvalue()


def save_rectification(rig: Rig, out_dir, left=None, right=None) -> list:
    """Write ``rectify_maps.npz`` and, for the images given (paths), ``rectified_left.png``
    and ``rectified_right.png`` into the existing folder ``out_dir``; returns the paths."""
    from pathlib import Path

    from .io import encode_image, read_image, write_files

    out = Path(out_dir)
    if not out.is_dir():
        raise InputError(f"output folder {out} does not exist")
    rect = rectify(rig)
    files = {out / "rectify_maps.npz": rect.npz_bytes()}
    for side, path in (("left", left), ("right", right)):
        if path:
            img = rect.remap_one(read_image(path, grey=False), side)
            files[out / f"rectified_{side}.png"] = encode_image(img, ".png")
    write_files(files)
    return list(files)


def rectify(rig: Rig) -> Rectification:
    """Rectification of a rig (both images at the left camera's size)."""
    import cv2

    size = rig.left.size

    def dist(c):  # OpenCV's pinhole functions know no fisheye: the rotation ignores its lens
        return np.zeros(5) if c.model == "fisheye" else c.dist_opencv()

    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(rig.left.K, dist(rig.left), rig.right.K,
                                                dist(rig.right), size, rig.R,
                                                rig.T.reshape(3, 1), alpha=0)
    maps = [_rectify_map(c, Rr, P, size) if c.model == "fisheye" else
            tuple(cv2.initUndistortRectifyMap(c.K, c.dist_opencv(), Rr, P, size, cv2.CV_32FC1))
            for c, Rr, P in ((rig.left, R1, P1), (rig.right, R2, P2))]
    return Rectification(R1, R2, P1, P2, Q, maps[0], maps[1])


def _rectify_map(camera: CameraModel, Rr: np.ndarray, P: np.ndarray, size) -> tuple:
    """Remap tables through circlecal's own lens model: each rectified pixel's ray (through
    the new camera matrix P and the rectifying rotation Rr) projected by ``camera``; the
    same tables cv2.initUndistortRectifyMap builds, for any model."""
    w, h = size
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], axis=1)
    rays = pix @ np.linalg.inv(P[:, :3]).T @ Rr  # rows of Rr^T K_new^-1 (u, v, 1)
    uv = project(camera, rays)
    uv = np.where(np.isfinite(uv), uv, -1.0).astype(np.float32)
    return uv[:, 0].reshape(h, w), uv[:, 1].reshape(h, w)


def triangulate_linear(Pl: np.ndarray, Pr: np.ndarray, ul: np.ndarray, ur: np.ndarray
                       ) -> np.ndarray:
    """DLT triangulation of ideal pixels ``ul``, ``ur`` (N, 2) -> (N, 3)."""
    ul, ur = np.atleast_2d(ul), np.atleast_2d(ur)
    out = np.empty((len(ul), 3))
    for k in range(len(ul)):
        A = np.vstack([ul[k, 0] * Pl[2] - Pl[0], ul[k, 1] * Pl[2] - Pl[1],
                       ur[k, 0] * Pr[2] - Pr[0], ur[k, 1] * Pr[2] - Pr[1]])
        A /= np.linalg.norm(A, axis=1, keepdims=True)
        X = np.linalg.svd(A)[2][-1]
        out[k] = X[:3] / X[3] if abs(X[3]) > 1e-15 else np.nan
    return out


def correct_correspondences(F: np.ndarray, ul: np.ndarray, ur: np.ndarray
                            ) -> tuple[np.ndarray, np.ndarray]:
    """Lindstrom's niter2: minimal corrections so that ``ur^T F ul = 0`` exactly.

    With ``E' = F^T`` the constraint reads ``ul^T E' ur = 0`` as in the paper; S = [I2 0].
    """
    E = F.T
    S = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    Et = S @ E @ S.T
    out_l, out_r = np.empty_like(ul, dtype=float), np.empty_like(ur, dtype=float)
    for k in range(len(ul)):
        x = np.array([ul[k, 0], ul[k, 1], 1.0])
        xp = np.array([ur[k, 0], ur[k, 1], 1.0])
        n = S @ E @ xp
        n_p = S @ E.T @ x
        a = n @ Et @ n_p
        b = 0.5 * (n @ n + n_p @ n_p)
        c = x @ E @ xp
        d = np.sqrt(max(b * b - a * c, 0.0))
        lam = c / (b + d)
        dx, dxp = lam * n, lam * n_p
        n = n - Et @ dxp
        n_p = n_p - Et.T @ dx
        lam = lam * 2.0 * d / (n @ n + n_p @ n_p)
        out_l[k] = ul[k] - lam * n
        out_r[k] = ur[k] - lam * n_p
    return out_l, out_r



# ---------------------------------------------------------------------- what data support
#: The quantile of chi-square above which a point's views disagree beyond the pixel noise.
CONSISTENCY_QUANTILE = 0.999
#: A point farther from every camera than this many times the rig's largest baseline is
#: beyond the rig's reach: its depth rests on a parallax of under about 0.6 degrees, and a
#: far-off point is usually a pixel pair that does not correspond.
REACH_BASELINES = 100.0


def chi2_limit(views) -> np.ndarray:
    """The chi-square value of :data:`CONSISTENCY_QUANTILE` for points seen in ``views``
    cameras (``2 views - 3`` degrees of freedom: two coordinates per view, three of the
    point; at least one)."""
    # scipy.special's inverse of the upper tail: the same numbers as scipy.stats.chi2.ppf,
    # without loading scipy.stats (a second of a single locate's run)
    from scipy.special import chdtri

    dof = np.maximum(2 * np.asarray(views) - 3, 1).astype(float)
    return chdtri(dof, 1.0 - CONSISTENCY_QUANTILE)


def camera_centres(R: np.ndarray, T: np.ndarray) -> np.ndarray:
    """(N, 3) the cameras' optical centres ``-R_c^T T_c`` in the reference frame, mm, of
    extrinsics ``X_c = R_c X_ref + T_c`` ((N, 3, 3) and (N, 3))."""
    return -np.einsum("nji,nj->ni", R, T)


def reach_mm(centres: np.ndarray) -> float:
    """The rig's plausible reach, mm: :data:`REACH_BASELINES` times its largest baseline
    (the largest distance between two of the optical centres ``centres``, (N, 3) mm)."""
    d = np.linalg.norm(centres[:, None] - centres[None], axis=2)
    return REACH_BASELINES * float(d.max())


def nearest_range_mm(points: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """(P,) each point's distance from the nearest optical centre, mm (both in one frame)."""
    return np.linalg.norm(points[:, None] - centres[None], axis=2).min(axis=1)


def off_image(camera: CameraModel, px: np.ndarray) -> np.ndarray:
    """(P,) whether raw pixels (P, 2) lie off the camera's image: outside
    ``[-0.5, width - 0.5] x [-0.5, height - 0.5]``, the pixels' extent (centres at integers);
    NaN (not seen) is not off the image."""
    px = np.asarray(px, float).reshape(-1, 2)
    lim = np.array(camera.size, float) - 0.5
    with np.errstate(invalid="ignore"):
        return np.any((px < -0.5) | (px > lim), axis=1)


def check_on_image(cameras, names, pixels, rows=None) -> None:
    """Refuse a pixel off its camera's image (:func:`off_image`), before any triangulation:
    no camera saw it there, and the point it would give is no point of the scene.

    Parameters
    ----------
    cameras, names : the rig's cameras and their names
    pixels : (N, P, 2) raw pixels per camera, NaN where a camera did not see a point
    rows : a label per point for the message (default: its number from 1)

    Raises
    ------
    InputError naming the camera, the point and the pixel.
    """
    pixels = np.asarray(pixels, float)
    for c, cam in enumerate(cameras):
        off = off_image(cam, pixels[c])
        if off.any():
            k = int(np.argmax(off))
            label = f"point {k + 1}" if rows is None else f"row {rows[k]}"
            x, y = pixels[c, k]
            raise InputError(f"{label}: the {names[c]} pixel ({x:g}, {y:g}) lies outside its "
                             f"{cam.width}x{cam.height} image (x in -0.5..{cam.width - 0.5:g}, "
                             f"y in -0.5..{cam.height - 0.5:g})")


class _Support:
    """What a triangulation's data support, for :class:`Located` and :class:`LocatedViews`:
    each holds ``chi2``, ``chi2_limit``, ``off_image``, ``range_mm``, ``reach_mm`` and
    ``sigma_px``."""

    @property
    def inconsistent(self) -> np.ndarray:
        """(P,) the views disagree beyond the pixel noise: ``chi2`` above ``chi2_limit``
        (never with sigma 0, where no noise is stated to judge by)."""
        return np.asarray(self.chi2) > np.asarray(self.chi2_limit)

    @property
    def beyond_reach(self) -> np.ndarray:
        """(P,) the point lies farther from every camera than the rig's reach."""
        return np.asarray(self.range_mm) > self.reach_mm

    def unsupported(self, k: int) -> list[str]:
        """Why point ``k`` (0-based) is not supported by its data, each reason one phrase
        (empty when it is)."""
        out = []
        if self.off_image[k]:
            out.append("a pixel lies outside its camera's image")
        if self.beyond_reach[k]:
            out.append(f"it lies {self.range_mm[k]:.4g} mm from the nearest camera, beyond "
                       f"the rig's reach ({REACH_BASELINES:g} times its largest baseline, "
                       f"{self.reach_mm:.4g} mm)")
        if self.inconsistent[k]:
            out.append(self.inconsistency(k))
        return out

    def inconsistency(self, k: int) -> str:
        """The phrase that says how point ``k``'s views disagree."""
        dof = int(self.chi2_dof[k])
        return (f"its views are inconsistent: the reprojection residuals' chi2 "
                f"{self.chi2[k]:.4g} (sigma {self.sigma_px:g} px) is above "
                f"{self.chi2_limit[k]:.4g}, the {100 * CONSISTENCY_QUANTILE:g} % point of "
                f"chi2 with {dof} degree"
                f"{'s' if dof != 1 else ''} of freedom")

    def _support_document(self, k: int) -> dict:
        """Point ``k``'s support, for its JSON record."""
        return {"chi2": float(self.chi2[k]), "chi2_limit": float(self.chi2_limit[k]),
                "inconsistent": bool(self.inconsistent[k]), "range_mm": float(self.range_mm[k]),
                "beyond_reach": bool(self.beyond_reach[k]), "off_image": bool(self.off_image[k])}

    def check_supported(self, allow_inconsistent: bool = False, rows=None) -> None:
        """Refuse the first point its data do not support: a pixel off its image, a point
        beyond the rig's reach, or (unless ``allow_inconsistent``) views that disagree
        beyond the noise.

        Parameters
        ----------
        allow_inconsistent : give inconsistent points anyway (they stay flagged in
            ``inconsistent``)
        rows : a label per point for the message (default: its number from 1)

        Raises
        ------
        InputError naming the point and why, with the chi-square value where the views
        disagree.
        """
        for k in range(len(self.points)):
            why = self.unsupported(k)
            if allow_inconsistent and self.inconsistent[k]:
                why = why[:-1]
            if why:
                label = f"point {k + 1}" if rows is None else f"row {rows[k]}"
                hint = "; check the pixels' correspondence, or --allow-inconsistent gives " \
                    "it anyway, flagged" if self.inconsistent[k] and len(why) == 1 and \
                    not self.off_image[k] and not self.beyond_reach[k] else ""
                raise InputError(f"{label} is not supported by its data: "
                                 + "; ".join(why) + hint)


@dataclass(frozen=True)
class Located(_Support):
    """Triangulated points.

    Attributes
    ----------
    points : (N, 3) mm, left camera frame
    reprojection_left, reprojection_right : (N,) px, in the raw (distorted) images
    covariance : (N, 3, 3) mm^2 for the given pixel sigma (and the calibration's covariance,
        see ``uncertainty``)
    method : "optimal" or "linear"
    uncertainty : what the covariance holds: ``pixel noise and the calibration's
        covariance``, or ``pixel noise only`` (with the reason)
    chi2 : (N,) both reprojection errors squared over sigma^2 (1 degree of freedom; 0 with
        sigma 0)
    chi2_limit : (N,) its :data:`CONSISTENCY_QUANTILE` point: above it the point is
        ``inconsistent``
    off_image : (N,) a pixel lies off its image
    range_mm : (N,) the distance from the nearer camera, mm; ``beyond_reach`` above
        ``reach_mm`` (:func:`reach_mm`)
    sigma_px : the pixel noise stated, px
    """

    points: np.ndarray
    reprojection_left: np.ndarray
    reprojection_right: np.ndarray
    covariance: np.ndarray
    method: str
    uncertainty: str = "pixel noise only"
    chi2: np.ndarray | None = None
    chi2_limit: np.ndarray | None = None
    off_image: np.ndarray | None = None
    range_mm: np.ndarray | None = None
    reach_mm: float = np.inf
    sigma_px: float = 0.05

    @property
    def chi2_dof(self) -> np.ndarray:
        """(N,) the degrees of freedom of ``chi2``: one (four pixel coordinates, three of the
        point)."""
        return np.ones(len(self.points), int)

    @property
    def std(self) -> np.ndarray:
        """(N, 3) standard deviations of the points' X, Y, Z, mm."""
        return np.sqrt(np.einsum("nii->ni", self.covariance))

    def to_document(self, left_px: np.ndarray, right_px: np.ndarray, sigma_px: float) -> dict:
        """The ``circlecal.points/1`` document of these points and the pixels they came
        from."""
        pts = []
        for k in range(len(self.points)):
            pts.append({"left_px": np.asarray(left_px[k]).tolist(),
                        "right_px": np.asarray(right_px[k]).tolist(),
                        "point_mm": self.points[k].tolist(),
                        "reprojection_px": [float(self.reprojection_left[k]),
                                            float(self.reprojection_right[k])],
                        "std_mm": self.std[k].tolist(),
                        "covariance_mm2": self.covariance[k].tolist(),
                        **self._support_document(k)})
        return {"schema": "circlecal.points/1", "frame": "left camera, mm",
                "sigma_px": sigma_px, "method": self.method, "uncertainty": self.uncertainty,
                "points": pts}


def locate(rig: Rig, left_px: np.ndarray, right_px: np.ndarray, sigma_px: float = 0.05,
           method: str = "optimal", calibration: bool = True) -> Located:
    """3-D points from raw (distorted) pixel pairs.

    The covariance is ``sigma^2 (J^T J)^-1`` of both projections' Jacobian J at the point,
    plus, where the rig carries its calibration's covariance and ``calibration`` is true,
    that of the cameras' parameters (as :func:`locate_views` adds it, so the two paths give
    one sigma).

    Raises
    ------
    InputError for pixels outside a lens model's domain, or a point that is not in front of
    both cameras.
    """
    if method not in ("optimal", "linear"):
        raise InputError(f"unknown triangulation method {method!r}")
    if not (np.isfinite(sigma_px) and sigma_px >= 0):
        raise InputError("the pixel sigma must be a non-negative number")
    left_px = np.asarray(left_px, float).reshape(-1, 2)
    right_px = np.asarray(right_px, float).reshape(-1, 2)
    if len(left_px) != len(right_px):
        raise InputError("locate needs as many left as right pixels")
    if not (np.all(np.isfinite(left_px)) and np.all(np.isfinite(right_px))):
        raise InputError("pixel coordinates must be finite")
    for side, px, cam in (("left", left_px, rig.left), ("right", right_px, rig.right)):
        far = np.abs(px - np.array(cam.size) / 2).max(axis=1) > 10 * max(cam.size)
        if far.any():
            k = int(np.argmax(far))
            raise InputError(f"{side} pixel {k + 1} ({px[k, 0]:g}, {px[k, 1]:g}) lies far "
                             f"outside the {cam.width}x{cam.height} image")
    ul, okl = undistort_pixels(rig.left, left_px)
    ur, okr = undistort_pixels(rig.right, right_px)
    if not (okl.all() and okr.all()):
        raise InputError("a pixel lies outside its camera's lens model domain")
    Pl, Pr = rig.projection_matrices()
    if method == "optimal":
        cl, cr = correct_correspondences(rig.F, ul, ur)
        X = triangulate_linear(Pl, Pr, cl, cr)
    else:
        X = triangulate_linear(Pl, Pr, ul, ur)
    Xr = X @ rig.R.T + rig.T
    behind = ~np.isfinite(X).all(axis=1) | (X[:, 2] <= 0) | (Xr[:, 2] <= 0)
    if behind.any():
        k = int(np.argmax(behind))
        raise InputError(f"point {k + 1} triangulates behind a camera (z_left "
                         f"{X[k, 2]:.1f} mm, z_right {Xr[k, 2]:.1f} mm): the pixels do not "
                         "correspond")
    pl, Jl = project(rig.left, X, jacobians=True)
    pr, Jr = project(rig.right, X, rotation_vector(rig.R), rig.T, jacobians=True)
    J = np.concatenate([Jl["point"], Jr["point"]], axis=1)  # (N, 4, 3)
    Hinv = np.linalg.inv(np.einsum("nki,nkj->nij", J, J))
    cov = sigma_px**2 * Hinv
    with_calibration = calibration and rig.covariance is not None and len(rig.parameters) > 0
    if with_calibration:
        cov = cov + _calibration_covariance(MultiRig.from_rig(rig), X, Hinv,
                                            np.ones((2, len(X)), bool))
    el, er = np.linalg.norm(pl - left_px, axis=1), np.linalg.norm(pr - right_px, axis=1)
    centres = camera_centres(np.stack([np.eye(3), rig.R]), np.stack([np.zeros(3), rig.T]))
    return Located(X, el, er, cov, method,
                   _uncertainty(rig.covariance is not None and len(rig.parameters) > 0,
                                calibration),
                   chi2=(el**2 + er**2) / sigma_px**2 if sigma_px > 0 else np.zeros(len(X)),
                   chi2_limit=chi2_limit(np.full(len(X), 2)),
                   off_image=off_image(rig.left, left_px) | off_image(rig.right, right_px),
                   range_mm=nearest_range_mm(X, centres), reach_mm=reach_mm(centres),
                   sigma_px=float(sigma_px))


def _uncertainty(has_covariance: bool, calibration: bool) -> str:
    """What a located point's covariance holds, as its outputs say it."""
    if has_covariance and calibration:
        return "pixel noise and the calibration's covariance"
    if not calibration:
        return "pixel noise only"
    return "pixel noise only (the rig carries no calibration covariance)"


def _calibration_covariance(rig: MultiRig, X: np.ndarray, Hinv: np.ndarray,
                            use: np.ndarray) -> np.ndarray:
    """(P, 3, 3) the points' covariance from the calibration's, mm^2: with
    ``D = H^-1 G`` (see :func:`locate_views`), ``D Sigma_theta D^T``."""
    D = Hinv @ _calibration_jacobian(rig, X, use)
    return np.einsum("nik,kl,njl->nij", D, rig.covariance, D)


# ---------------------------------------------------------------------- N cameras
@dataclass(frozen=True)
class MultiRig:
    """N cameras and their extrinsics ``X_c = R_c X_ref + T_c`` (mm), the reference first
    (identity). A two-camera :class:`Rig` is the case ``names = ["left", "right"]``.

    ``names`` are of the safe set of :mod:`circlecal.names` (checked here). ``covariance``
    (optional) is the calibration's covariance of the camera parameters keyed by
    ``parameters``: each ``(camera position, parameter)``, an intrinsic's name or
    ``rx..tz`` (texts ``<camera>.<parameter>`` are taken too, matched whole): triangulated
    points then carry the calibration's uncertainty beside the pixels'.

    >>> cam = CameraModel(640, 480, 500.0, 500.0, 319.5, 239.5)
    >>> R = np.stack([np.eye(3)] * 3)
    >>> T = np.array([[0.0, 0, 0], [-100.0, 0, 0], [-200.0, 0, 0]])
    >>> rig = MultiRig(["a", "b", "c"], [cam] * 3, R, T)
    >>> X = np.array([[10.0, -5.0, 800.0]])
    >>> px = {n: rig.project(n, X) for n in rig.names}
    >>> rig.triangulate(px, sigma_px=0.1).points.round(6).tolist()
    [[10.0, -5.0, 800.0]]
    """

    names: list[str]
    cameras: list[CameraModel]
    R: np.ndarray
    T: np.ndarray
    covariance: np.ndarray | None = None
    parameters: tuple[tuple[int, str], ...] = ()

    def __post_init__(self) -> None:
        from .names import MAX_CAMERAS, check_camera_names

        names = check_camera_names(self.names)
        if not 2 <= len(names) <= MAX_CAMERAS:
            raise InputError(f"a rig has 2 to {MAX_CAMERAS} cameras, not {len(names)}")
        if len(self.cameras) != len(names) or not all(isinstance(c, CameraModel)
                                                      for c in self.cameras):
            raise InputError(f"a rig of {len(names)} names needs {len(names)} cameras")
        R, T = np.asarray(self.R, dtype=float), np.asarray(self.T, dtype=float)
        if R.shape != (len(names), 3, 3) or T.shape != (len(names), 3):
            raise InputError(f"a rig of {len(names)} cameras needs R ({len(names)}, 3, 3) and "
                             f"T ({len(names)}, 3)")
        cov, keys = check_covariance(self.covariance, self.parameters, names)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "cameras", list(self.cameras))
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "T", T)
        object.__setattr__(self, "covariance", cov)
        object.__setattr__(self, "parameters", keys)

    def index(self, camera) -> int:
        """The position of a camera given by name or number (0-based)."""
        if isinstance(camera, (int, np.integer)) and not isinstance(camera, bool):
            if 0 <= camera < len(self.names):
                return int(camera)
        elif camera in self.names:
            return self.names.index(camera)
        raise InputError(f"no camera {camera!r} in this rig (cameras: "
                         + ", ".join(self.names) + ")")

    def project(self, camera, points: np.ndarray) -> np.ndarray:
        """(P, 2) raw pixels in one camera of (P, 3) points in the reference frame, mm."""
        c = self.index(camera)
        return project(self.cameras[c], np.asarray(points, float).reshape(-1, 3),
                       rotation_vector(self.R[c]), self.T[c])

    def pair(self, left, right) -> Rig:
        """The two-camera :class:`Rig` of two of the cameras (``X_right = R X_left + T``)."""
        i, j = self.index(left), self.index(right)
        R = self.R[j] @ self.R[i].T
        return Rig(self.cameras[i], self.cameras[j], R, self.T[j] - R @ self.T[i])

    def triangulate(self, pixels, sigma_px: float = 0.05,
                    calibration: bool = True) -> LocatedViews:
        """3-D points from raw pixels in 2..N cameras: see :func:`locate_views`."""
        return locate_views(self, pixels, sigma_px, calibration)

    @classmethod
    def from_rig(cls, rig: Rig) -> MultiRig:
        """The two cameras of a :class:`Rig`, named ``left`` and ``right``, with its
        calibration covariance where it carries one."""
        return cls(["left", "right"], [rig.left, rig.right], np.stack([np.eye(3), rig.R]),
                   np.stack([np.zeros(3), np.asarray(rig.T, float)]), rig.covariance,
                   rig.parameters)

    @classmethod
    def load(cls, path) -> MultiRig:
        """The rig of a RIG.json: ``circlecal.rig/2``, or ``circlecal.rig/1`` (as cameras
        ``left`` and ``right``)."""
        from .exports import multirig_from_document
        from .io import read_json

        return multirig_from_document(read_json(path, "rig file"))


@dataclass(frozen=True)
class LocatedViews(_Support):
    """Points triangulated from 2..N cameras.

    Attributes
    ----------
    names : the rig's camera names
    points : (P, 3) mm, reference camera frame: the maximum-likelihood point (Gauss-Newton on
        the raw pixels' reprojection error, started from the linear solution), from every
        view but an outlier
    covariance : (P, 3, 3) mm^2 for the given pixel sigma
    residuals_px : (P, N) each view's reprojection error, px (NaN where a camera did not see
        the point); an outlier's is its distance from the others' point
    views : (P,) the number of views each point was triangulated from
    chi2 : (P,) the sum of squared residuals over sigma^2 of those views (2V - 3 degrees of
        freedom under the noise model)
    outlier : (P,) the name of the view left out as an outlier, or None
    consistent : (P,) the views used agree within the noise (chi2 below its 99.9 % point;
        always True with sigma 0)
    uncertainty : what the covariance holds: ``pixel noise and the calibration's
        covariance``, or ``pixel noise only`` (with the reason)
    chi2_limit : (P,) the :data:`CONSISTENCY_QUANTILE` point of chi2 for the views used:
        above it the point is ``inconsistent`` (``consistent`` is its negation)
    off_image : (P,) a pixel lies off its camera's image
    range_mm : (P,) the distance from the nearest camera, mm; ``beyond_reach`` above
        ``reach_mm`` (:func:`reach_mm`)
    sigma_px : the pixel noise stated, px
    """

    names: list[str]
    points: np.ndarray
    covariance: np.ndarray
    residuals_px: np.ndarray
    views: np.ndarray
    chi2: np.ndarray
    outlier: list
    consistent: np.ndarray
    uncertainty: str = "pixel noise only"
    chi2_limit: np.ndarray | None = None
    off_image: np.ndarray | None = None
    range_mm: np.ndarray | None = None
    reach_mm: float = np.inf
    sigma_px: float = 0.05

    @property
    def chi2_dof(self) -> np.ndarray:
        """(P,) the degrees of freedom of ``chi2``: 2V - 3 for V views used (at least 1)."""
        return np.maximum(2 * np.asarray(self.views) - 3, 1)

    @property
    def std(self) -> np.ndarray:
        """(P, 3) standard deviations of X, Y, Z, mm."""
        return np.sqrt(np.einsum("nii->ni", self.covariance))

    def to_document(self, pixels: np.ndarray, sigma_px: float) -> dict:
        """The ``circlecal.points/2`` document: per point its pixels by camera, the point,
        its covariance, each view's residual and the outlier named."""
        pts = []
        for k in range(len(self.points)):
            seen = [c for c in range(len(self.names)) if np.isfinite(pixels[c, k]).all()]
            if self.views[k] == 0:  # not supported: seen by fewer than two cameras
                pts.append({"pixels": {self.names[c]: pixels[c, k].tolist() for c in seen},
                            "point_mm": None, "std_mm": None, "covariance_mm2": None,
                            "residuals_px": {}, "views": 0, "chi2": None,
                            "consistent": False, "outlier": None,
                            "not_triangulated": f"seen by {len(seen)} camera(s); "
                                                "triangulation needs two or more"})
                continue
            pts.append({"pixels": {self.names[c]: pixels[c, k].tolist() for c in seen},
                        "point_mm": self.points[k].tolist(),
                        "std_mm": self.std[k].tolist(),
                        "covariance_mm2": self.covariance[k].tolist(),
                        "residuals_px": {self.names[c]: float(self.residuals_px[k, c])
                                         for c in seen},
                        "views": int(self.views[k]), "chi2": float(self.chi2[k]),
                        "consistent": bool(self.consistent[k]), "outlier": self.outlier[k],
                        **self._support_document(k)})
        return {"schema": "circlecal.points/2", "frame": f"{self.names[0]} camera, mm",
                "sigma_px": sigma_px, "method": "maximum likelihood (Gauss-Newton)",
                "uncertainty": self.uncertainty, "points": pts}


def _unsupported_rows(res: LocatedViews, supported: np.ndarray) -> LocatedViews:
    """``res`` (the points ``supported``) spread back to every point: NaN points,
    covariances, residuals, chi2, its limit and range, 0 views, not consistent and on its
    image, where a point is not supported (seen by fewer than two cameras)."""
    P, N = len(supported), len(res.names)
    idx = np.flatnonzero(supported)

    def spread(a, fill):
        out = np.full((P, *np.shape(a)[1:]), fill, dtype=np.asarray(a).dtype
                      if fill is not np.nan else float)
        out[idx] = a
        return out

    outlier = [None] * P
    for k, o in zip(idx, res.outlier):
        outlier[k] = o
    return replace(res, points=spread(res.points, np.nan),
                   covariance=spread(res.covariance, np.nan),
                   residuals_px=spread(res.residuals_px.reshape(-1, N), np.nan),
                   views=spread(res.views, 0), chi2=spread(res.chi2, np.nan),
                   outlier=outlier, consistent=spread(res.consistent, False),
                   chi2_limit=None if res.chi2_limit is None else
                   spread(res.chi2_limit, np.nan),
                   off_image=None if res.off_image is None else spread(res.off_image, False),
                   range_mm=None if res.range_mm is None else spread(res.range_mm, np.nan))


def view_pixels(rig: MultiRig, pixels) -> np.ndarray:
    """(N, P, 2) raw pixels per camera, NaN where a camera did not see a point, from a
    mapping of camera (name or number) to (P, 2) pixels, or an (N, P, 2) array."""
    if isinstance(pixels, dict):
        if not pixels:
            raise InputError("no pixels given")
        given = {rig.index(k): np.asarray(v, float).reshape(-1, 2) for k, v in pixels.items()}
        P = {len(v) for v in given.values()}
        if len(P) != 1:
            raise InputError("every camera needs the same number of pixels (NaN where a "
                             "camera did not see a point)")
        out = np.full((len(rig.names), P.pop(), 2), np.nan)
        for c, v in given.items():
            out[c] = v
        return out
    out = np.asarray(pixels, float)
    if out.ndim != 3 or out.shape[0] != len(rig.names) or out.shape[2] != 2:
        raise InputError(f"pixels must be (N={len(rig.names)}, P, 2)")
    return out


def _gauss_newton(rig: MultiRig, X: np.ndarray, px: np.ndarray, seen: np.ndarray,
                  iterations: int = 30):
    """Minimise each point's squared reprojection error over its views (all points at once).

    Returns the points, the (P, 3, 3) normal matrices J^T J and the (P, N) residual norms."""
    rv = [rotation_vector(R) for R in rig.R]

    def linearise(X):
        cost = np.zeros(len(X))
        H = np.zeros((len(X), 3, 3))
        g = np.zeros((len(X), 3))
        res = np.full(seen.shape[::-1], np.nan)
        for c, cam in enumerate(rig.cameras):
            k = np.flatnonzero(seen[c])
            if not len(k):
                continue
            uv, J = project(cam, X[k], rv[c], rig.T[c], jacobians=True)
            r = uv - px[c, k]
            Jp = J["point"]
            cost[k] += np.sum(r**2, axis=1)
            H[k] += np.einsum("nki,nkj->nij", Jp, Jp)
            g[k] += np.einsum("nki,nk->ni", Jp, r)
            res[k, c] = np.linalg.norm(r, axis=1)
        return np.nan_to_num(cost, nan=np.inf), H, g, res

    cost, H, g, res = linearise(X)
    for _ in range(iterations):
        step = -np.linalg.solve(H + 1e-12 * np.eye(3), g[..., None])[..., 0]
        t = np.ones(len(X))
        trial_cost = linearise(X + step)[0]
        for _ in range(10):  # halve the step where it does not lower the cost
            worse = trial_cost > cost
            if not worse.any():
                break
            t[worse] *= 0.5
            trial_cost = linearise(X + t[:, None] * step)[0]
        ok = trial_cost <= cost
        X = np.where(ok[:, None], X + t[:, None] * step, X)
        cost, H, g, res = linearise(X)
        if np.all(np.abs(t[:, None] * step) < 1e-12 * (1 + np.abs(X))):
            break
    return X, H, res


def _calibration_jacobian(rig: MultiRig, X: np.ndarray, use: np.ndarray) -> np.ndarray:
    """(P, 3, K) derivative of each view's ``J_point^T r`` sum with respect to the K camera
    parameters of ``rig.parameters``, at the points (the residuals' first-order change)."""
    from .camera import INTRINSIC_NAMES

    G = np.zeros((len(X), 3, len(rig.parameters)))
    ext = ("rx", "ry", "rz", "tx", "ty", "tz")
    for c, cam in enumerate(rig.cameras):
        k = np.flatnonzero(use[c])
        if not len(k):
            continue
        _, J = project(cam, X[k], rotation_vector(rig.R[c]), rig.T[c], jacobians=True)
        Jx = np.concatenate([J["rvec"], J["tvec"]], axis=2)
        for j, (camera, p) in enumerate(rig.parameters):  # keyed by position, not by name
            if camera != c:
                continue
            col = J["intrinsics"][:, :, INTRINSIC_NAMES.index(p)] if p in INTRINSIC_NAMES \
                else Jx[:, :, ext.index(p)]
            G[k, :, j] += np.einsum("nki,nk->ni", J["point"], col)
    return G


def locate_views(rig: MultiRig, pixels, sigma_px: float = 0.05,
                 calibration: bool = True) -> LocatedViews:
    """3-D points from raw (distorted) pixels in 2..N cameras.

    The linear (DLT) solution on the undistorted rays starts a Gauss-Newton minimisation of
    the reprojection error in the raw pixels: the maximum-likelihood point under isotropic
    Gaussian pixel noise of ``sigma_px``, with covariance ``sigma^2 (J^T J)^-1``. Where the
    views disagree beyond the noise (chi-square of the residuals over its 99.9 % point, with
    2V - 3 degrees of freedom) and three or more views remain, the view whose removal leaves
    the others consistent is named an outlier and the point is triangulated without it.

    The covariance adds, where the rig carries its calibration's covariance and
    ``calibration`` is true, that of the cameras' parameters: with the point's normal matrix
    ``H = J^T J`` and ``G = dg/dtheta`` the change of its gradient ``g = J^T r`` with the
    parameters, the point moves by ``dX = -H^-1 G dtheta``, so
    ``cov X = sigma^2 H^-1 + H^-1 G Sigma_theta G^T H^-1``.

    Parameters
    ----------
    rig : the :class:`MultiRig`
    pixels : camera (name or number) -> (P, 2) raw pixels, NaN where a camera did not see a
        point; or an (N, P, 2) array
    sigma_px : pixel noise, px
    calibration : include the calibration's uncertainty (where the rig has it)

    A point seen by fewer than two cameras is not supported by the data: its row is NaN
    (point, covariance, residuals, chi2) with 0 views, and the batch's other points are
    located as they would be alone.

    Raises
    ------
    InputError for a batch of which no point is seen by two cameras, pixels outside an image
    or a lens model's domain, or a point behind a camera.
    """

    if not (np.isfinite(sigma_px) and sigma_px >= 0):
        raise InputError("the pixel sigma must be a non-negative number")
    px = view_pixels(rig, pixels)
    seen = np.isfinite(px).all(axis=2)  # (N, P)
    if np.any(np.isfinite(px).any(axis=2) & ~seen):
        raise InputError("a pixel has one coordinate: give both, or NaN for both")
    if np.any(np.abs(px[seen]) > 1e12):
        raise InputError("pixel coordinates must be finite numbers of sensible size")
    count = seen.sum(axis=0)
    if np.all(count < 2):
        k = int(np.argmax(count < 2))
        raise InputError(f"point {k + 1} is seen by {count[k]} camera(s); triangulation needs "
                         "two or more")
    if np.any(count < 2):
        # a point seen once is not supported by the data: its row is NaN (0 views), and the
        # other points of the batch are located as they would be alone (a refusal among them
        # names the point by its number in the batch)
        idx = np.flatnonzero(count >= 2)
        try:
            sub = locate_views(rig, px[:, idx], sigma_px, calibration)
        except InputError as exc:
            raise InputError(re.sub(r"point (\d+)", lambda m: f"point {idx[int(m[1]) - 1] + 1}",
                                    str(exc))) from None
        return _unsupported_rows(sub, count >= 2)
    rays = np.full((*px.shape[:2], 2), np.nan)
    for c, cam in enumerate(rig.cameras):
        k = np.flatnonzero(seen[c])
        far = np.abs(px[c, k] - np.array(cam.size) / 2).max(axis=1) > 10 * max(cam.size)
        if far.any():
            raise InputError(f"{rig.names[c]} pixel of point {k[np.argmax(far)] + 1} lies far "
                             f"outside the {cam.width}x{cam.height} image")
        uv, ok = undistort_pixels(cam, px[c, k])
        if not ok.all():
            raise InputError(f"a {rig.names[c]} pixel lies outside its lens model's domain")
        rays[c, k] = uv
    # the DLT over every view of each point, in ideal pixels
    P = [cam.K @ np.hstack([rig.R[c], rig.T[c][:, None]]) for c, cam in enumerate(rig.cameras)]
    X0 = np.empty((px.shape[1], 3))
    for k in range(px.shape[1]):
        A = np.vstack([np.vstack([rays[c, k, 0] * P[c][2] - P[c][0],
                                  rays[c, k, 1] * P[c][2] - P[c][1]])
                       for c in np.flatnonzero(seen[:, k])])
        A /= np.linalg.norm(A, axis=1, keepdims=True)
        h = np.linalg.svd(A)[2][-1]
        X0[k] = h[:3] / h[3] if abs(h[3]) > 1e-15 else np.nan
    if not np.all(np.isfinite(X0)):
        raise InputError("a point triangulates at infinity: its rays are parallel")
    use = seen.copy()
    X, H, res = _gauss_newton(rig, X0, px, use)
    outlier = [None] * len(X)
    if sigma_px > 0:
        chi2 = np.nansum(res**2, axis=1) / sigma_px**2
        limit = chi2_limit(count)
        for k in np.flatnonzero((chi2 > limit) & (count >= 3)):
            best = None
            for c in np.flatnonzero(seen[:, k]):
                trial = seen[:, [k]].copy()
                trial[c] = False
                _, _, rk = _gauss_newton(rig, X[[k]], px[:, [k]], trial)
                rest = float(np.nansum(rk**2)) / sigma_px**2
                if best is None or rest < best[0]:
                    best = (rest, c)
            if best[0] <= chi2_limit(count[k] - 1):
                use[best[1], k] = False
                outlier[k] = rig.names[best[1]]
        if any(o is not None for o in outlier):
            X, H, res = _gauss_newton(rig, X, px, use)
    # each view's residual, the outliers' against the others' point
    full = np.full(res.shape, np.nan)
    for c in range(len(rig.cameras)):
        k = np.flatnonzero(seen[c])
        if len(k):
            full[k, c] = np.linalg.norm(rig.project(c, X[k]) - px[c, k], axis=1)
    for c in range(len(rig.cameras)):
        k = np.flatnonzero(use[c])
        z = (X[k] @ rig.R[c].T + rig.T[c])[:, 2]
        if np.any(~(z > 0)):  # behind the camera, or no point at all (NaN)
            raise InputError(f"point {k[np.argmax(~(z > 0))] + 1} triangulates behind camera "
                             f"{rig.names[c]}, or nowhere: the pixels do not correspond")
    views = use.sum(axis=0)
    used_res = np.where(use.T, full, np.nan)
    chi2 = np.nansum(used_res**2, axis=1) / sigma_px**2 if sigma_px > 0 else \
        np.zeros(len(X))
    limit = chi2_limit(views)
    consistent = chi2 <= limit
    try:
        Hinv = np.linalg.inv(H)
    except np.linalg.LinAlgError:
        raise InputError("a point's position is not determined by its views (the rays "
                         "coincide)") from None
    cov = sigma_px**2 * Hinv
    has = rig.covariance is not None and len(rig.parameters) > 0
    if calibration and has:
        cov = cov + _calibration_covariance(rig, X, Hinv, use)
    centres = camera_centres(rig.R, rig.T)
    outside = np.zeros(len(X), bool)
    for c, cam in enumerate(rig.cameras):
        outside |= off_image(cam, px[c])
    return LocatedViews(list(rig.names), X, cov, full, views, chi2, outlier, consistent,
                        _uncertainty(has, calibration), limit, outside,
                        nearest_range_mm(X, centres), reach_mm(centres), float(sigma_px))
