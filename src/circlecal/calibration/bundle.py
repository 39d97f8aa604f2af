"""Bundle adjustment of one camera over many views of a planar target.

Unknowns: the camera's free intrinsics (any subset of :data:`~circlecal.camera.INTRINSIC_NAMES`,
optionally with fy tied to fx), every view's pose ``(rvec, tvec)`` and, optionally, the board's
shape (:mod:`.board`: circle heights linear in a few parameters, shared by all views).
Residuals: predicted minus observed pixels of every circle centre. The Jacobian is analytic
(from :func:`~circlecal.camera.project`) and sparse: a dense block for the intrinsics (and the
board's shape), and per view a 6-column block touching only that view's rows;
``scipy.optimize.least_squares`` solves it
with its trust-region method and LSMR.

The covariance of the free parameters is ``s^2 (J^T J)^-1`` at the optimum with the residual
variance ``s^2 = |r|^2 / (m - n)``: the standard first-order result for least squares with
independent, equal pixel noise.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import sparse
from scipy.optimize import least_squares

from ..camera import INTRINSIC_NAMES, CameraModel, project
from ..errors import InputError
from .board import BoardBasis

FX, FY = 0, 1


@dataclass(frozen=True)
class BundleResult:
    """Result of :func:`bundle_adjust`.

    Attributes
    ----------
    camera : the refined camera
    rvecs, tvecs : (V, 3) each view's pose (radians, mm), ``X_cam = R(rvec) X + t``
    residuals : list of (N_v, 2) predicted minus observed, px
    rms_px : RMS over all residual vectors (sqrt of the mean squared length)
    sigma_px : residual standard deviation per coordinate, |r| / sqrt(m - n)
    free : tuple of the free intrinsic names (fy absent when tied to fx)
    covariance : (n, n) of the free intrinsics, the poses (6 per view), then the board's
        shape parameters
    intrinsic_std : dict name -> standard deviation (free ones; fy too when tied)
    board_parameters : (P,) the board's shape parameters (empty for a flat board)
    """

    camera: CameraModel
    rvecs: np.ndarray
    tvecs: np.ndarray
    residuals: list[np.ndarray]
    rms_px: float
    sigma_px: float
    free: tuple[str, ...]
    covariance: np.ndarray
    intrinsic_std: dict[str, float]
    board_parameters: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def pose_std(self) -> np.ndarray:
        """(V, 6) standard deviations of (rvec, tvec) per view (radians, mm)."""
        n, V = len(self.free), len(self.rvecs)
        d = np.sqrt(np.clip(np.diag(self.covariance)[n:n + 6 * V], 0, None))
        return d.reshape(-1, 6)

    @property
    def board_covariance(self) -> np.ndarray:
        """(P, P) covariance of the board's shape parameters, mm^2."""
        P = len(self.board_parameters)
        return self.covariance[len(self.covariance) - P:, len(self.covariance) - P:]


# problems whose Jacobian has at most this many entries take dense exact trust-region steps:
# there one SVD per step costs about what LSMR's hundreds of sparse products do, or less
# (measured on one BLAS thread: a 10-view fold fit of model selection 3x faster, a 4-camera
# rig of 20 boards 2.5x, a 30-view calibration 1.1x slower), and is exact; larger ones (a
# board of free per-circle heights) keep LSMR's sparse steps, whose cost grows with the
# non-zeros only
DENSE_ENTRIES = 2_000_000


def trust_region_solver(jac, m: int, n: int) -> tuple:
    """``(jac, options)`` for ``least_squares(method="trf")`` with ``m`` residuals and ``n``
    unknowns: the sparse Jacobian made dense with the exact solver up to
    :data:`DENSE_ENTRIES` entries, else LSMR on the sparse matrix."""
    if m * n <= DENSE_ENTRIES:
        return (lambda x: jac(x).toarray()), {"tr_solver": "exact"}
    return jac, {"tr_solver": "lsmr", "tr_options": {"atol": 1e-12, "btol": 1e-12}}


def parameter_covariance(JtJ: np.ndarray) -> np.ndarray:
    """``(J^T J)^-1``, refused where the views do not determine some parameters.

    The parameters' scales differ by many orders (a focal length in px, k6 on r^12, a
    translation in mm), so ``J^T J`` is first scaled to unit diagonal (Jacobi): its
    condition number then measures how well the data determine the parameters, not their
    units, and the inverse keeps its precision. ``(J^T J)^-1 = D^-1 (D^-1 J^T J D^-1)^-1
    D^-1`` with ``D = sqrt(diag(J^T J))``. A direction the views do not determine shows as
    a singular matrix or a variance that is not positive.
    """
    d = np.sqrt(np.diag(JtJ))
    if not np.all(np.isfinite(d)) or np.any(d <= 0):
        raise InputError("the calibration is degenerate: some parameters do not affect the "
                         "residuals; fix them or add views with other tilts")
    try:
        cov = np.linalg.inv(JtJ / np.outer(d, d)) / np.outer(d, d)
    except np.linalg.LinAlgError:
        cov = np.full(JtJ.shape, np.nan)
    if not np.all(np.isfinite(cov)) or np.any(np.diag(cov) <= 0):
        raise InputError("the calibration is degenerate: some parameters are not observable "
                         "from these views; fix them or add views with other tilts")
    return cov


def _layout(free_names, tie_fxfy):
    free = [INTRINSIC_NAMES.index(n) for n in free_names]
    if tie_fxfy and FY in free:
        free.remove(FY)
    return free


def bundle_adjust(camera: CameraModel, rvecs: np.ndarray, tvecs: np.ndarray,
                  object_points: list[np.ndarray], image_points: list[np.ndarray],
                  free_names: tuple[str, ...], tie_fxfy: bool = False, loss: str = "linear",
                  f_scale: float = 1.0, max_nfev: int | None = None,
                  board: BoardBasis | None = None, board_index: list[np.ndarray] | None = None,
                  board_start: np.ndarray | None = None) -> BundleResult:
    """Refine the free intrinsics and all poses.

    Parameters
    ----------
    camera : starting camera (also the values of the fixed intrinsics)
    rvecs, tvecs : (V, 3) starting poses
    object_points : per view (N_v, 3) target points, mm
    image_points : per view (N_v, 2) observed pixels
    free_names : intrinsic names to estimate
    tie_fxfy : keep fy / fx at its starting ratio (fx = fy when they start equal)
    loss, f_scale : robust loss of ``least_squares`` (scale in px)
    board : optional shape model of the board; its heights are added to the points' z
    board_index : per view, each point's row in ``board.ids``
    board_start : (P,) starting shape parameters (default 0: flat)

    Returns
    -------
    :class:`BundleResult`
    """
    V = len(object_points)
    if V == 0 or V != len(image_points) or V != len(rvecs) or V != len(tvecs):
        raise InputError("bundle adjustment needs one pose and one point set per view")
    free = _layout(free_names, tie_fxfy)
    ratio = camera.fy / camera.fx
    ni = len(free)
    nb = 0 if board is None else board.size
    counts = np.array([len(p) for p in object_points])
    m = 2 * int(counts.sum())
    n = ni + 6 * V + nb
    if m <= n:
        raise InputError(f"the calibration is underdetermined: {m} residuals for {n} unknowns; "
                         "add views or fix parameters")
    base = camera.intrinsics.copy()
    obs = [np.asarray(p, float) for p in image_points]
    obj = [np.asarray(p, float) for p in object_points]
    row0 = np.concatenate([[0], np.cumsum(2 * counts)])
    if nb:
        # each point's row of d(height)/d(shape parameters)
        dz = [board.height[np.asarray(i, int)] for i in board_index]

    def unpack(x):
        intr = base.copy()
        intr[free] = x[:ni]
        if tie_fxfy:
            intr[FY] = ratio * intr[FX]
        cam = CameraModel.from_vector(intr, camera.width, camera.height, camera.model)
        poses = x[ni:ni + 6 * V].reshape(V, 6)
        return cam, poses

    def points(x, v):
        if not nb:
            return obj[v]
        lifted = obj[v].copy()
        lifted[:, 2] += dz[v] @ x[ni + 6 * V:]
        return lifted

    def fun(x):
        try:
            cam, poses = unpack(x)
        except InputError:  # e.g. a negative focal length during a trial step
            return np.full(m, 1e6)
        out = np.empty(m)
        for v in range(V):
            pred = project(cam, points(x, v), poses[v, :3], poses[v, 3:])
            out[row0[v]:row0[v + 1]] = (pred - obs[v]).ravel()
        return np.nan_to_num(out, nan=1e6)

    # sparsity pattern: fixed, so the index arrays are built once
    rows_i = np.repeat(np.arange(m), ni)
    cols_i = np.tile(np.arange(ni), m)
    rows_p = np.concatenate([np.repeat(np.arange(row0[v], row0[v + 1]), 6) for v in range(V)])
    cols_p = np.concatenate([np.tile(ni + 6 * v + np.arange(6), 2 * counts[v])
                             for v in range(V)])
    rows_b = np.repeat(np.arange(m), nb)
    cols_b = np.tile(ni + 6 * V + np.arange(nb), m)
    rows = np.concatenate([rows_i, rows_p, rows_b])
    cols = np.concatenate([cols_i, cols_p, cols_b])

    def jac(x):
        try:
            cam, poses = unpack(x)
        except InputError:
            return sparse.csr_matrix((np.zeros(len(rows)), (rows, cols)), shape=(m, n))
        Ji, Jp, Jb = [], [], []
        for v in range(V):
            _, J = project(cam, points(x, v), poses[v, :3], poses[v, 3:], jacobians=True)
            Jint = J["intrinsics"]
            blk = Jint[:, :, free].copy()
            if tie_fxfy and FX in free:
                blk[:, :, free.index(FX)] += ratio * Jint[:, :, FY]
            Ji.append(blk.reshape(2 * len(obj[v]), ni))
            Jp.append(np.concatenate([J["rvec"], J["tvec"]], axis=2).reshape(-1, 6))
            if nb:  # a height moves the point along the board's z
                Jb.append((J["point"][:, :, 2, None] * dz[v][:, None, :]).reshape(-1, nb))
        vals = [np.vstack(Ji).ravel(), np.concatenate([j.ravel() for j in Jp])]
        if nb:
            vals.append(np.vstack(Jb).ravel())
        vals = np.concatenate(vals)
        return sparse.csr_matrix((np.nan_to_num(vals), (rows, cols)), shape=(m, n))

    x0 = np.concatenate([base[free], np.column_stack([rvecs, tvecs]).ravel(),
                         np.zeros(nb) if board_start is None else np.asarray(board_start, float)])
    step_jac, solver = trust_region_solver(jac, m, n)
    sol = least_squares(fun, x0, jac=step_jac, method="trf", x_scale="jac", loss=loss,
                        f_scale=f_scale, xtol=1e-12, ftol=1e-12, gtol=1e-12,
                        max_nfev=max_nfev or 200, **solver)
    cam, poses = unpack(sol.x)
    r = fun(sol.x)
    J = jac(sol.x).toarray()
    JtJ = J.T @ J
    sigma2 = float(r @ r) / (m - n)
    cov = parameter_covariance(JtJ) * sigma2
    names = tuple(INTRINSIC_NAMES[i] for i in free)
    std = {nm: float(np.sqrt(cov[k, k])) for k, nm in enumerate(names)}
    if tie_fxfy and "fx" in std:
        std["fy"] = ratio * std["fx"]
    res = [r[row0[v]:row0[v + 1]].reshape(-1, 2) for v in range(V)]
    rms = float(np.sqrt(np.mean(np.sum(r.reshape(-1, 2) ** 2, axis=1))))
    return BundleResult(cam, poses[:, :3].copy(), poses[:, 3:].copy(), res, rms,
                        float(np.sqrt(sigma2)), names, cov, std, sol.x[ni + 6 * V:].copy())
