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
from ..rotations import rotate_with_jacobian, rotation_matrix
from .board import BoardBasis
from .schur import levenberg_marquardt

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
                  board_start: np.ndarray | None = None,
                  prior: dict[str, tuple[float, float]] | None = None) -> BundleResult:
    """Refine the free intrinsics and all poses.

    Parameters
    ----------
    camera : starting camera (also the values of the fixed intrinsics)
    rvecs, tvecs : (V, 3) starting poses
    object_points : per view (N_v, 3) target points, mm
    image_points : per view (N_v, 2) observed pixels
    free_names : intrinsic names to estimate
    tie_fxfy : keep fy / fx at its starting ratio (fx = fy when they start equal)
    loss, f_scale : robust loss of ``least_squares`` (scale in px); the plain sum of squares
        (``linear``) is solved by :func:`~circlecal.calibration.schur.levenberg_marquardt`,
        the poses eliminated
    max_nfev : most steps
    board : optional shape model of the board; its heights are added to the points' z
    board_index : per view, each point's row in ``board.ids``
    board_start : (P,) starting shape parameters (default 0: flat)
    prior : optional Gaussian priors ``{name: (mean, sigma)}`` on free intrinsics (in the
        parameter's own units): rows ``(x - mean) / sigma`` beside the pixel residuals,
        counted in the covariance (the rational model's denominator, see :mod:`.mono`)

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
    names = tuple(INTRINSIC_NAMES[i] for i in free)
    unknown = [k for k in (prior or {}) if k not in names]
    if unknown:
        raise InputError("priors on parameters that are not free: " + ", ".join(unknown))
    p_idx = np.array([names.index(k) for k in (prior or {})], int)
    p_mid = np.array([float(v[0]) for v in (prior or {}).values()])
    p_sd = np.array([float(v[1]) for v in (prior or {}).values()])

    # the unknowns in the solver's order: intrinsics, board (the globals), then the poses
    ng = ni + nb

    def unpack(x):
        intr = base.copy()
        intr[free] = x[:ni]
        if tie_fxfy:
            intr[FY] = ratio * intr[FX]
        cam = CameraModel.from_vector(intr, camera.width, camera.height, camera.model)
        return cam, x[ng:].reshape(V, 6)

    obj_all = np.vstack(obj)
    obs_all = np.vstack(obs).ravel()
    dz_all = np.vstack(dz) if nb else None
    point_view = np.repeat(np.arange(V), counts)

    def camera_points(x, poses, jacobians):
        """Every view's points in its camera frame (and d/d rvec), all views at once: each
        view's R and dR/d rvec (the rotation of the three unit vectors), applied per point."""
        P = obj_all
        if nb:
            P = P.copy()
            P[:, 2] += dz_all @ x[ni:ng]
        Rs = np.empty((V, 3, 3))
        dR = np.empty((V, 3, 3, 3)) if jacobians else None  # [v, :, j, k] = d R[:, j] / d r_k
        for v in range(V):
            if jacobians:
                cols, d = rotate_with_jacobian(poses[v, :3], np.eye(3))
                Rs[v], dR[v] = cols.T, np.transpose(d, (1, 0, 2))
            else:
                Rs[v] = rotation_matrix(poses[v, :3])
        Rp = Rs[point_view]
        Xc = np.einsum("nij,nj->ni", Rp, P) + poses[point_view, 3:]
        dX = np.einsum("nijk,nj->nik", dR[point_view], P) if jacobians else None
        return Xc, dX, Rp

    def evaluate(x, jacobians):
        try:
            cam, poses = unpack(x)
        except InputError:  # e.g. a negative focal length during a trial step
            if jacobians:
                raise
            return np.full(m, np.inf)
        Xc, dX, Rp = camera_points(x, poses, jacobians)
        if not jacobians:
            return project(cam, Xc).ravel() - obs_all
        pred, J = project(cam, Xc, jacobians=True)
        out = pred.ravel() - obs_all
        Jint = J["intrinsics"]
        Jg = np.empty((m, ng))
        blk = Jint[:, :, free]
        if tie_fxfy and FX in free:
            blk = blk.copy()
            blk[:, :, free.index(FX)] += ratio * Jint[:, :, FY]
        Jg[:, :ni] = blk.reshape(m, ni)
        Jc = J["point"]  # d uv / d X_cam (no pose was given to project)
        if nb:  # a height moves the point along the board's z: R's third column
            dz_uv = np.einsum("nij,nj->ni", Jc, Rp[:, :, 2])
            Jg[:, ni:] = (dz_uv[:, :, None] * dz_all[:, None, :]).reshape(m, nb)
        Jp = np.concatenate([Jc @ dX, Jc], axis=2).reshape(-1, 6)
        if not (np.all(np.isfinite(out)) and np.all(np.isfinite(Jg)) and
                np.all(np.isfinite(Jp))):
            raise InputError("a target point projects behind the camera or outside the lens "
                             "model's domain during the adjustment")
        return out, Jg, Jp

    x0 = np.concatenate([base[free],
                         np.zeros(nb) if board_start is None else np.asarray(board_start, float),
                         np.column_stack([rvecs, tvecs]).ravel()])
    if loss == "linear":
        sol = levenberg_marquardt(evaluate, x0, ng, row0,
                                  (p_idx, p_mid, p_sd) if len(p_idx) else None,
                                  max_iterations=max_nfev or 200)
        x = sol.x
    else:
        x = _robust_solution(evaluate, x0, row0, ng, loss, f_scale, max_nfev or 200,
                             (p_idx, p_mid, p_sd))
    r, Jg, Jp = evaluate(x, True)
    cam, poses = unpack(x)
    # the covariance in the documented order: intrinsics, the poses, then the board
    J = np.zeros((m + len(p_idx), n))
    J[:m, :ni] = Jg[:, :ni]
    J[:m, ni + 6 * V:] = Jg[:, ni:]
    for v in range(V):
        J[row0[v]:row0[v + 1], ni + 6 * v:ni + 6 * v + 6] = Jp[row0[v]:row0[v + 1]]
    J[m + np.arange(len(p_idx)), p_idx] = 1.0 / p_sd
    JtJ = J.T @ J
    sigma2 = float(r @ r) / (m - n)
    cov = parameter_covariance(JtJ) * sigma2
    std = {nm: float(np.sqrt(cov[k, k])) for k, nm in enumerate(names)}
    if tie_fxfy and "fx" in std:
        std["fy"] = ratio * std["fx"]
    res = [r[row0[v]:row0[v + 1]].reshape(-1, 2) for v in range(V)]
    rms = float(np.sqrt(np.mean(np.sum(r.reshape(-1, 2) ** 2, axis=1))))
    return BundleResult(cam, poses[:, :3].copy(), poses[:, 3:].copy(), res, rms,
                        float(np.sqrt(sigma2)), names, cov, std, x[ni:ng].copy())


def _robust_solution(evaluate, x0, row0, ng, loss, f_scale, max_nfev, prior):
    """The optimum under a robust loss, by ``least_squares``' trust-region method on the
    sparse Jacobian (the priors' rows appended to the residuals)."""
    p_idx, p_mid, p_sd = prior
    m, n, V = int(row0[-1]), len(x0), len(row0) - 1
    # the pattern: every data row touches the globals and its own view's pose
    view_of_row = np.repeat(np.arange(V), np.diff(row0))
    rows = np.concatenate([np.repeat(np.arange(m), ng), np.repeat(np.arange(m), 6),
                           m + np.arange(len(p_idx))])
    cols = np.concatenate([np.tile(np.arange(ng), m),
                           (ng + 6 * view_of_row[:, None] + np.arange(6)).ravel(), p_idx])

    def fun(x):
        r = evaluate(x, False)
        return np.concatenate([np.where(np.isfinite(r), r, 1e6), (x[p_idx] - p_mid) / p_sd])

    def jac(x):
        try:
            _, Jg, Jp = evaluate(x, True)
        except InputError:
            vals = np.zeros(len(rows))
        else:
            vals = np.concatenate([Jg.ravel(), Jp.ravel(), 1.0 / p_sd])
        return sparse.csr_matrix((vals, (rows, cols)), shape=(m + len(p_idx), n))

    step_jac, solver = trust_region_solver(jac, m + len(p_idx), n)
    return least_squares(fun, x0, jac=step_jac, method="trf", x_scale="jac", loss=loss,
                         f_scale=f_scale, xtol=1e-12, ftol=1e-12, gtol=1e-12,
                         max_nfev=max_nfev, **solver).x
