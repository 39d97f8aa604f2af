"""Rigs of N cameras: the camera graph, the starting extrinsics, and one joint adjustment.

Conventions (DESIGN.md)
    Camera c's extrinsics map the reference camera's frame into its own,
    ``X_c = R_c X_ref + T_c`` (mm); camera 0 is the reference, with the identity. Each board
    placement (a *moment*: the images of the same name, or position, across cameras) has one
    pose in the reference frame, ``X_ref = R_m P + t_m``.

The steps, each a function of its own:

1. :func:`camera_graph`: which cameras see the board together. Each camera is linked to the
   reference along its best-supported path: the maximum-bottleneck spanning tree (Prim's
   algorithm, each camera joining through its strongest link to those already placed), so a
   path's weakest link shares as many moments as any path can. Cameras the tree cannot reach
   are refused by name.
2. :func:`initial_extrinsics`: each link's relative pose from the two cameras' poses of their
   shared moments (:func:`~.stereo.relative_pose_composition`: the geodesic rotation mean),
   composed along the tree, then averaged over every link where several paths exist (a few
   Gauss-Seidel sweeps of the weighted chordal mean: camera c's rotation is the mean of
   ``R_ic R_i`` over its neighbours i, weighted by their shared moments).
3. :func:`adjust_rig`: one sparse least-squares problem over every camera's free intrinsics,
   every non-reference camera's extrinsics and every moment's pose; its covariance is
   ``sigma^2 (J^T J)^-1``.
4. :func:`calibrate_cameras`: the whole, with the bias-free observation rounds of
   :mod:`.observations` for every camera between adjustments.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
from scipy import sparse

from ..camera import INTRINSIC_NAMES, CameraModel, project
from ..errors import InputError
from ..names import MAX_CAMERAS
from ..rotations import chordal_mean, rotate_with_jacobian, rotation_matrix, rotation_vector
from .bundle import parameter_covariance
from .mono import (
    DENOMINATOR,
    DENOMINATOR_PRIOR_PX,
    CalibrationView,
    _start_centers,
    denominator_prior,
    normalised_reach,
)
from .observations import bias_free_centers
from .pose import solve_pose
from .schur import levenberg_marquardt
from .stereo import check_pairing, relative_pose_composition

MIN_COMMON = 4  # circles a view needs to give a pose
POSE_NAMES = ("rx", "ry", "rz", "tx", "ty", "tz")


# ---------------------------------------------------------------------- the camera graph
@dataclass(frozen=True)
class CameraGraph:
    """Which cameras see the board together.

    Attributes
    ----------
    names : (N,) camera names, the reference first
    shared : (N, N) int, moments both cameras see (the diagonal: each camera's own)
    parent : (N,) int, each camera's neighbour on its path to the reference (-1 there)
    """

    names: list[str]
    shared: np.ndarray
    parent: np.ndarray

    def path(self, camera: int) -> list[int]:
        """The cameras from the reference to ``camera``, both included."""
        out = [camera]
        while self.parent[out[-1]] >= 0:
            out.append(int(self.parent[out[-1]]))
        return out[::-1]

    def links(self) -> list[tuple[int, int, int]]:
        """(i, j, shared moments) of every pair of cameras that share a moment, i < j."""
        i, j = np.nonzero(np.triu(self.shared, 1))
        return [(int(a), int(b), int(self.shared[a, b])) for a, b in zip(i, j)]


def camera_graph(names: list[str], seen: np.ndarray) -> CameraGraph:
    """The graph of cameras linked by shared moments, and its best-supported tree.

    Parameters
    ----------
    names : camera names, the reference first
    seen : (N, M) bool, camera c sees the board (at least 4 circles) at moment m

    Raises
    ------
    InputError naming every camera that sees nothing, or that no chain of shared moments
    links to the reference.

    Examples
    --------
    A chain: camera 0 and 1 share two moments, 1 and 2 one.

    >>> g = camera_graph(["a", "b", "c"], np.array([[1, 1, 0], [1, 1, 1], [0, 0, 1]], bool))
    >>> g.path(2), g.links()
    ([0, 1, 2], [(0, 1, 2), (1, 2, 1)])
    """
    seen = np.asarray(seen, bool)
    N = len(names)
    blind = [names[c] for c in range(N) if not seen[c].any()]
    if blind:
        raise InputError(f"camera{'s' if len(blind) > 1 else ''} {', '.join(blind)} "
                         "see the target in none of their images")
    shared = seen.astype(int) @ seen.T.astype(int)
    parent = np.full(N, -1)
    placed = [0]
    while len(placed) < N:
        rest = [c for c in range(N) if c not in placed]
        strength = shared[np.ix_(placed, rest)]
        if strength.max() == 0:
            lonely = ", ".join(names[c] for c in rest)
            raise InputError(f"camera{'s' if len(rest) > 1 else ''} {lonely} share"
                             f"{'' if len(rest) > 1 else 's'} no view of the target with "
                             f"{names[0]} or any camera linked to it: each camera needs a "
                             "moment when it and a linked camera both see the board")
        a, b = np.unravel_index(int(np.argmax(strength)), strength.shape)
        parent[rest[b]] = placed[a]
        placed.append(rest[b])
    return CameraGraph(list(names), shared, parent)


# ---------------------------------------------------------------------- starting values
def initial_extrinsics(graph: CameraGraph, poses: dict, sweeps: int = 10
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Every camera's extrinsics ``X_c = R_c X_ref + T_c`` from per-camera board poses.

    Parameters
    ----------
    graph : the :class:`CameraGraph`
    poses : (camera, moment) -> (R (3, 3), t (3,)), the board's pose in that camera
    sweeps : Gauss-Seidel sweeps of averaging over all links

    Returns
    -------
    R : (N, 3, 3), T : (N, 3) mm
    """
    N = len(graph.names)
    link = {}
    for i, j, _ in graph.links():
        common = sorted(m for (c, m) in poses if c == i and (j, m) in poses)
        R, T = relative_pose_composition([poses[i, m] for m in common],
                                         [poses[j, m] for m in common])
        link[i, j] = (R, T, len(common))
        link[j, i] = (R.T, -R.T @ T, len(common))
    R = np.tile(np.eye(3), (N, 1, 1))
    T = np.zeros((N, 3))
    for c in range(1, N):  # compose along the tree
        path = graph.path(c)
        for a, b in itertools.pairwise(path):
            Rab, Tab, _ = link[a, b]
            R[b], T[b] = Rab @ R[a], Rab @ T[a] + Tab
    for _ in range(sweeps):  # average where several paths exist
        for c in range(1, N):
            nbrs = [i for i in range(N) if (i, c) in link]
            if len(nbrs) < 2:
                continue
            est_R = [link[i, c][0] @ R[i] for i in nbrs]
            est_T = [link[i, c][0] @ T[i] + link[i, c][1] for i in nbrs]
            w = np.array([link[i, c][2] for i in nbrs], float)
            R[c] = chordal_mean(est_R, w)
            T[c] = np.average(est_T, axis=0, weights=w)
    return R, T


def initial_moment_poses(R: np.ndarray, T: np.ndarray, poses: dict, moments: int
                         ) -> tuple[np.ndarray, np.ndarray]:
    """(M, 3) rvecs and tvecs of each moment's board pose in the reference frame: the mean
    over the cameras that see it of ``R_c^T R_cm`` and ``R_c^T (t_cm - T_c)``."""
    rvecs, tvecs = np.zeros((moments, 3)), np.zeros((moments, 3))
    for m in range(moments):
        cams = [c for (c, k) in poses if k == m]
        Rs = [R[c].T @ poses[c, m][0] for c in cams]
        rvecs[m] = rotation_vector(chordal_mean(Rs))
        tvecs[m] = np.mean([R[c].T @ (poses[c, m][1] - T[c]) for c in cams], axis=0)
    return rvecs, tvecs


# ---------------------------------------------------------------------- joint adjustment
@dataclass(frozen=True)
class RigAdjustment:
    """Result of :func:`adjust_rig`.

    Attributes
    ----------
    cameras, names : the refined cameras and their names
    R, T : (N, 3, 3), (N, 3) extrinsics ``X_c = R_c X_ref + T_c`` (mm)
    rvecs, tvecs : (M, 3) each moment's board pose in the reference frame
    residuals : per observation (n, 2) predicted minus observed, px
    covariance : (n, n) of every free parameter, named by ``parameters``:
        ``<camera>.<intrinsic>``, then ``<camera>.rx..tz`` of each non-reference camera, then
        ``view{k}.rx..tz`` of each moment
    sigma_px : residual standard deviation per coordinate
    """

    cameras: list[CameraModel]
    names: list[str]
    R: np.ndarray
    T: np.ndarray
    rvecs: np.ndarray
    tvecs: np.ndarray
    residuals: list[np.ndarray]
    covariance: np.ndarray
    parameters: list[str]
    sigma_px: float

    def extrinsic_covariance(self, camera: int) -> np.ndarray:
        """(6, 6) covariance of camera ``camera``'s (rotation vector, T); zero for the
        reference."""
        if camera == 0:
            return np.zeros((6, 6))
        k = self.parameters.index(f"{self.names[camera]}.rx")
        return self.covariance[k:k + 6, k:k + 6]


def adjust_rig(cameras: list[CameraModel], names: list[str], R: np.ndarray, T: np.ndarray,
               rvecs: np.ndarray, tvecs: np.ndarray, obs_camera, obs_moment,
               object_points: list[np.ndarray], image_points: list[np.ndarray],
               free: list[tuple[str, ...]], max_nfev: int = 200) -> RigAdjustment:
    """Least squares over (free intrinsics of every camera, extrinsics of cameras 1..N-1,
    moment poses).

    Parameters
    ----------
    cameras, names : the N cameras (starting values; also the fixed intrinsics) and names
    R, T : (N, 3, 3), (N, 3) starting extrinsics (camera 0's are the identity and stay so)
    rvecs, tvecs : (M, 3) starting moment poses, reference frame
    obs_camera, obs_moment : (K,) which camera saw which moment, per observation
    object_points, image_points : per observation (n, 3) mm and (n, 2) px
    free : per camera, the intrinsic names to estimate

    Returns
    -------
    :class:`RigAdjustment`
    """
    N, M = len(cameras), len(rvecs)
    cols = [[INTRINSIC_NAMES.index(n) for n in f] for f in free]
    off_int = np.concatenate([[0], np.cumsum([len(c) for c in cols])]).astype(int)
    off_ext = int(off_int[-1])
    off_mom = off_ext + 6 * (N - 1)
    n = off_mom + 6 * M
    counts = np.array([len(p) for p in object_points])
    m = 2 * int(counts.sum())
    if m <= n:
        raise InputError(f"the rig calibration is underdetermined: {m} residuals for {n} "
                         "unknowns; add views")
    base = [c.intrinsics.copy() for c in cameras]
    obj = [np.asarray(p, float) for p in object_points]
    obs = [np.asarray(p, float) for p in image_points]
    row0 = np.concatenate([[0], np.cumsum(2 * counts)])

    def unpack(x):
        cams = []
        for c in range(N):
            v = base[c].copy()
            v[cols[c]] = x[off_int[c]:off_int[c + 1]]
            cams.append(CameraModel.from_vector(v, cameras[c].width, cameras[c].height,
                                                cameras[c].model))
        ext = np.vstack([np.zeros((1, 6)), x[off_ext:off_mom].reshape(N - 1, 6)])
        return cams, ext, x[off_mom:].reshape(M, 6)

    def evaluate(x, want_jac):
        try:
            cams, ext, poses = unpack(x)
        except InputError:  # a trial step beyond a lens model's range: a bad step
            r = np.full(m, 1e6)
            return (r, sparse.csr_matrix((m, n))) if want_jac else r
        r = np.empty(m)
        rows, colv, vals = [], [], []
        for k, (c, mo) in enumerate(zip(obs_camera, obs_moment)):
            X, dX_dr = rotate_with_jacobian(poses[mo, :3], obj[k])
            X = X + poses[mo, 3:]
            out = project(cams[c], X, ext[c, :3], ext[c, 3:], jacobians=want_jac)
            uv, J = out if want_jac else (out, None)
            r[row0[k]:row0[k + 1]] = (uv - obs[k]).ravel()
            if not want_jac:
                continue
            Jp = J["point"]
            blocks = [(J["intrinsics"][:, :, cols[c]], off_int[c] + np.arange(len(cols[c]))),
                      (np.concatenate([Jp @ dX_dr, Jp], axis=2), off_mom + 6 * mo +
                       np.arange(6))]
            if c > 0:
                blocks.append((np.concatenate([J["rvec"], J["tvec"]], axis=2),
                               off_ext + 6 * (c - 1) + np.arange(6)))
            r_idx = row0[k] + np.arange(2 * counts[k])
            for B, cc in blocks:
                rows.append(np.repeat(r_idx, len(cc)))
                colv.append(np.tile(cc, 2 * counts[k]))
                vals.append(B.reshape(2 * counts[k], -1).ravel())
        r = np.nan_to_num(r, nan=1e6)
        if not want_jac:
            return r
        return r, sparse.csr_matrix((np.nan_to_num(np.concatenate(vals)),
                                     (np.concatenate(rows), np.concatenate(colv))),
                                    shape=(m, n))

    x0 = np.concatenate([*(base[c][cols[c]] for c in range(N)),
                         *(np.r_[rotation_vector(R[c]), T[c]] for c in range(1, N)),
                         np.column_stack([rvecs, tvecs]).ravel()])
    # a rational camera's denominator carries the prior of its own calibration (see
    # circlecal.calibration.mono.DENOMINATOR_PRIOR_PX), at the radius its observations reach
    p_idx, p_mid, p_sd = [], [], []
    for c in range(N):
        if not any(nm in DENOMINATOR for nm in free[c]):
            continue
        reach = max(normalised_reach((obj[k] @ rotation_matrix(rvecs[obs_moment[k]]).T +
                                      tvecs[obs_moment[k]]) @ R[c].T + T[c])
                    for k in np.flatnonzero(np.asarray(obs_camera) == c))
        for nm, (mid, sd) in denominator_prior(cameras[c], free[c], reach,
                                               DENOMINATOR_PRIOR_PX).items():
            p_idx.append(off_int[c] + list(free[c]).index(nm))
            p_mid.append(mid)
            p_sd.append(sd)
    p_idx, p_mid, p_sd = np.array(p_idx, int), np.array(p_mid), np.array(p_sd)

    # the observations grouped by moment: each moment's pose is a block of the
    # Levenberg-Marquardt solver, eliminated by the Schur complement (the intrinsics and
    # extrinsics are the globals)
    order = np.argsort(np.asarray(obs_moment), kind="stable")
    ng = off_mom
    counts_sorted = counts[order]
    rows_sorted = np.concatenate([[0], np.cumsum(2 * counts_sorted)])
    moments_sorted = np.asarray(obs_moment)[order]
    # the first row of each moment's observations, and m
    block_rows = np.append(rows_sorted[np.searchsorted(moments_sorted, np.arange(M))], m)
    if not np.array_equal(np.unique(moments_sorted), np.arange(M)):
        raise InputError("every board pose of a rig adjustment needs an observation")
    idx = np.concatenate([np.arange(row0[k], row0[k + 1]) for k in order])  # rows by moment

    def blocks(x, jacobians):
        r, Jm = evaluate(x, jacobians) if jacobians else (evaluate(x, False), None)
        if not jacobians:
            return r[idx] if np.all(r[idx] < 1e6) else np.full(m, np.inf)
        J = Jm.tocsr()[idx]
        Jg = J[:, :ng].toarray()
        Jp = np.zeros((m, 6))
        Jd = J[:, ng:].toarray()
        for mo in range(M):
            s_ = slice(block_rows[mo], block_rows[mo + 1])
            Jp[s_] = Jd[s_, 6 * mo:6 * mo + 6]
        return r[idx], Jg, Jp

    sol = levenberg_marquardt(blocks, x0, ng, block_rows,
                              (p_idx, p_mid, p_sd) if len(p_idx) else None,
                              max_iterations=max_nfev)
    r, Jm = evaluate(sol.x, True)
    n_p = len(p_idx)
    prior_J = sparse.csr_matrix((1.0 / p_sd, (np.arange(n_p), p_idx)), shape=(n_p, n))
    J = sparse.vstack([Jm, prior_J]).toarray()
    sigma2 = float(r @ r) / (m - n)
    cov = parameter_covariance(J.T @ J) * sigma2
    cams, ext, poses = unpack(sol.x)
    from ..exports import pose_parameter_names

    params = ([f"{names[c]}.{p}" for c in range(N) for p in free[c]]
              + [f"{names[c]}.{p}" for c in range(1, N) for p in POSE_NAMES]
              + pose_parameter_names(M))
    Rs = np.array([rotation_matrix(e[:3]) for e in ext])
    return RigAdjustment(cams, list(names), Rs, ext[:, 3:].copy(), poses[:, :3].copy(),
                         poses[:, 3:].copy(),
                         [r[row0[k]:row0[k + 1]].reshape(-1, 2) for k in range(len(obj))],
                         cov, params, float(np.sqrt(sigma2)))


# ---------------------------------------------------------------------- the whole
@dataclass(frozen=True)
class RigCalibration:
    """A calibrated rig of N cameras and its diagnostics.

    Attributes
    ----------
    names : camera names, the reference first
    cameras : the refined :class:`CameraModel` of each
    R, T : (N, 3, 3), (N, 3) extrinsics ``X_c = R_c X_ref + T_c`` (mm)
    extrinsic_covariance : (N, 6, 6) covariance of each camera's (rotation vector, T),
        zero for the reference
    moments : the moments used (image names, or positions)
    rvecs, tvecs : (M, 3) each moment's board pose, reference frame
    observations : (camera, moment index) per observation
    residuals : per observation (n, 2) px
    points_px : per observation (n, 2) the final observed centres, px
    graph : the :class:`CameraGraph`
    rounds : bias-free rounds
    covariance, parameters : of every free parameter of the joint adjustment
    sigma_px : residual standard deviation per coordinate
    target, notes : the target's name; what was done beside the adjustment
    dropped : "camera@moment" observations left out (their pose disagrees with the rig)
    ids : per observation the circle ids, in the order of its points
    skipped : "camera@moment" images left out because the target cannot be identified in them
    skipped_reasons : a :class:`~circlecal.detection.batch.SkippedImage` per entry of
        ``skipped`` (camera, moment, image, reason)
    """

    names: list[str]
    cameras: list[CameraModel]
    R: np.ndarray
    T: np.ndarray
    extrinsic_covariance: np.ndarray
    moments: list[str]
    rvecs: np.ndarray
    tvecs: np.ndarray
    observations: list[tuple[int, int]]
    residuals: list[np.ndarray]
    points_px: list[np.ndarray]
    graph: CameraGraph
    rounds: int
    covariance: np.ndarray
    parameters: list[str]
    sigma_px: float
    target: str = ""
    notes: list[str] = field(default_factory=list)
    dropped: list[str] = field(default_factory=list)
    ids: list[list[str]] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    skipped_reasons: list = field(default_factory=list)

    @property
    def rig(self):
        """The :class:`~circlecal.triangulate.MultiRig` (cameras and extrinsics) for
        positioning."""
        from ..triangulate import MultiRig, camera_covariance

        # the cameras' entries by their keys (matched whole, never by a prefix of the text)
        cov, keys = camera_covariance(self.covariance, self.parameters, self.names)
        return MultiRig(list(self.names), list(self.cameras), self.R.copy(), self.T.copy(),
                        cov, keys)

    def camera_rms_px(self) -> np.ndarray:
        """(N,) each camera's reprojection RMS, px."""
        out = np.full(len(self.names), np.nan)
        for c in range(len(self.names)):
            r = [res for (cc, _), res in zip(self.observations, self.residuals) if cc == c]
            if r:
                out[c] = float(np.sqrt(np.mean(np.sum(np.vstack(r) ** 2, axis=1))))
        return out

    @property
    def rms_px(self) -> float:
        """Reprojection RMS over every camera, px."""
        return float(np.sqrt(np.mean(np.sum(np.vstack(self.residuals) ** 2, axis=1))))

    @property
    def rotation_covariance(self) -> np.ndarray:
        """(N, 3, 3) covariance of each camera's rotation error as a small rotation ``w``
        with ``R_true = exp([w]) R`` (radians^2): the rotation vector's covariance through
        SO(3)'s left Jacobian, which matters for cameras turned far from the reference (the
        rotation vector of a half turn is not its perturbation)."""
        out = np.zeros((len(self.names), 3, 3))
        for c in range(1, len(self.names)):
            J = rotation_jacobian(rotation_vector(self.R[c]))
            out[c] = J @ self.extrinsic_covariance[c, :3, :3] @ J.T
        return out

    @property
    def rotation_std_deg(self) -> np.ndarray:
        """(N,) RMS angular standard deviation of each camera's rotation (sqrt of the trace
        of :attr:`rotation_covariance`), degrees."""
        return np.degrees(np.sqrt(np.einsum("nii->n", self.rotation_covariance)))

    @property
    def positions_mm(self) -> np.ndarray:
        """(N, 3) each camera's optical centre in the reference frame, ``-R_c^T T_c``, mm."""
        return -np.einsum("nji,nj->ni", self.R, self.T)

    @property
    def position_covariance(self) -> np.ndarray:
        """(N, 3, 3) covariance of each camera's optical centre, mm^2 (first order)."""
        out = np.zeros((len(self.names), 3, 3))
        for c in range(1, len(self.names)):
            J = position_jacobian(rotation_vector(self.R[c]), self.T[c])
            out[c] = J @ self.extrinsic_covariance[c] @ J.T
        return out

    @property
    def position_std_mm(self) -> np.ndarray:
        """(N, 3) standard deviations of each camera's optical centre, mm."""
        return np.sqrt(np.clip(np.einsum("nii->ni", self.position_covariance), 0, None))

    def triangulate(self, pixels, sigma_px: float = 0.05):
        """3-D points (reference frame, mm) from raw pixels in 2..N cameras: see
        :meth:`~circlecal.triangulate.MultiRig.triangulate`."""
        return self.rig.triangulate(pixels, sigma_px)

    def to_document(self) -> dict:
        """The ``circlecal.rig/2`` document (see :func:`circlecal.exports.rig2_document`)."""
        from ..exports import rig2_document

        return rig2_document(self)

    def save(self, path, format: str | None = None) -> str:
        """Write RIG.json (``json``, circlecal.rig/2), OpenCV FileStorage YAML (``opencv``),
        Kalibr's camchain YAML (``kalibr``) or mrcal's .cameramodel files into a folder
        (``mrcal``); by extension unless given. Returns the format written."""
        from ..exports import save_multirig

        return save_multirig(self, path, format)


def rotation_jacobian(rvec: np.ndarray, step: float = 1e-7) -> np.ndarray:
    """(3, 3) derivative of the small rotation ``w`` with ``R(rvec + d) = exp([w]) R(rvec)``
    with respect to ``d`` (SO(3)'s left Jacobian), by central differences.

    >>> np.allclose(rotation_jacobian(np.zeros(3)), np.eye(3))
    True
    """
    R = rotation_matrix(rvec)
    J = np.zeros((3, 3))
    for k in range(3):
        d = np.zeros(3)
        d[k] = step
        J[:, k] = (rotation_vector(rotation_matrix(rvec + d) @ R.T)
                   - rotation_vector(rotation_matrix(rvec - d) @ R.T)) / (2 * step)
    return J


def position_jacobian(rvec: np.ndarray, T: np.ndarray, step: float = 1e-7) -> np.ndarray:
    """(3, 6) derivative of the optical centre ``C = -R(rvec)^T T`` with respect to the
    adjustment's parameters (rotation vector, T): central differences in the rotation
    vector (whose exact derivative needs SO(3)'s left Jacobian), ``-R^T`` in T."""
    def centre(r):
        return -rotation_matrix(r).T @ T

    J = np.zeros((3, 6))
    for k in range(3):
        d = np.zeros(3)
        d[k] = step
        J[:, k] = (centre(rvec + d) - centre(rvec - d)) / (2 * step)
    J[:, 3:] = -rotation_matrix(rvec).T
    return J


@dataclass(frozen=True)
class _Observation:
    camera: int
    moment: int
    view: CalibrationView
    object_points: np.ndarray
    normals: np.ndarray


#: Relative poses of one rig that differ by less than this (degrees) at every moment are
#: not mis-ordered lists (which differ by the boards' own motion, tens of degrees): their
#: cause is a model that bends each pose a little, or a board that moved.
SLIGHT_DEG = 3.0


def _disagreement(camera: str, parent: str, pairing, rms_c: list[float],
                  rms_p: list[float]) -> str:
    """The refusal of two cameras whose relative pose disagrees at every moment, naming its
    likelier cause: lists in different orders (the poses differ by degrees; the typical
    board motion), or, where they differ only slightly, a camera whose own pose fits are
    poor (its lens model cannot fit its images: the pose fits' median RMS, px)."""
    a = float(np.median(pairing.rotation_deg))
    t = float(np.median(pairing.translation_mm))
    V = len(pairing.rotation_deg)
    # check_pairing gives up when the typical moment disagrees with the most central one:
    # no majority agrees, which is not "every moment" (6 of 10 mis-paired is this too)
    head = (f"the images of {camera} and {parent} disagree on their relative pose: no "
            f"majority of their {V} common moments agrees on one (median {a:.2f} deg and "
            f"{t:.1f} mm from the most central moment's)")
    if a >= SLIGHT_DEG:
        return (head + ": are the moments paired right (the same file name for the same "
                "moment in every camera's folder, nothing renamed or shifted)?")
    mc, mp = float(np.median(rms_c)), float(np.median(rms_p))
    worse, rms, other = (camera, mc, mp) if mc >= mp else (parent, mp, mc)
    return (head + f"; slightly, as a lens model that cannot fit a camera bends each pose "
            f"(the {worse} camera's pose fits have a median RMS of {rms:.3f} px against "
            f"{other:.3f} px): try a richer --model (brown5, auto), or check that the board "
            "did not move between the cameras' exposures")


def calibrate_cameras(cameras: list[CameraModel], names: list[str],
                      views: list[list[CalibrationView | None]], moment_names: list[str],
                      free: list[tuple[str, ...]], centers: str = "exact",
                      tol_px: float = 1e-4, max_rounds: int = 8, board=None) -> RigCalibration:
    """Calibrate a rig of N cameras from their views of the same board placements.

    Parameters
    ----------
    cameras : each camera's model (from its own calibration; the starting values)
    names : camera names, the reference first (of the safe set of :mod:`circlecal.names`)
    views : (N, M) per camera per moment a :class:`CalibrationView`, or None where the
        camera missed the board
    moment_names : (M,) names of the moments
    free : per camera, the intrinsics the joint adjustment refines (() holds them)
    centers : ``exact`` (bias-free rounds) or ``conic-center``
    board : optional :class:`~circlecal.calibration.board.BoardShape`, held fixed

    Raises
    ------
    InputError for a name outside the safe set or repeated, cameras the views do not link,
    too few views, or a camera that stands at another's place (the same images given twice).
    """
    from ..names import check_camera_names

    N = len(cameras)
    if not 2 <= N <= MAX_CAMERAS:
        raise InputError(f"a rig has 2 to {MAX_CAMERAS} cameras, not {N}")
    names = check_camera_names(names)
    if len(names) != N:
        raise InputError(f"{N} cameras need {N} names, not {len(names)}")
    mode = "conic-center" if centers == "conic-center" else "exact"
    obs: list[_Observation] = []
    for c in range(N):
        for mo, v in enumerate(views[c]):
            if v is None or len(v.ids) < MIN_COMMON:
                continue
            P = v.object_points if board is None else board.lift(v.ids, v.object_points)
            nrm = (np.tile([0.0, 0.0, 1.0], (len(v.ids), 1)) if board is None else
                   board.normals_of(v.ids))
            obs.append(_Observation(c, mo, v, P, nrm))
    seen = np.zeros((N, len(moment_names)), bool)
    for o in obs:
        seen[o.camera, o.moment] = True
    graph = camera_graph(names, seen)

    # each camera's own poses of the moments it sees, from bias-free centres under its model
    centres, poses, pose_rms = {}, {}, {}
    for c in range(N):
        mine = [o for o in obs if o.camera == c]
        start = [_start_centers(o.view, mode) for o in mine]
        try:
            if mode == "exact" and mine:
                est = [solve_pose(cameras[c], o.object_points, s) for o, s in zip(mine, start)]
                start, _ = bias_free_centers(
                    cameras[c], np.array([rotation_vector(e.R) for e in est]),
                    np.array([e.t for e in est]), [o.view.edge_points for o in mine],
                    [o.view.edge_weights for o in mine], normals=[o.normals for o in mine])
            for o, s in zip(mine, start):
                centres[c, o.moment] = s
                e = solve_pose(cameras[c], o.object_points, s)
                poses[c, o.moment] = (e.R, e.t)
                pose_rms[c, o.moment] = e.rms_px
        except InputError as exc:  # e.g. a lens model that folds over at its own points
            raise InputError(f"camera {names[c]} ({cameras[c].model} model): {exc}") from None
    # pairs whose relative pose disagrees with their link's others (a wrong file, a board
    # moved between exposures) are left out, camera by camera along the tree
    dropped = []
    for c in range(1, N):
        p = int(graph.parent[c])
        common = [mo for mo in range(len(moment_names)) if (c, mo) in poses and (p, mo) in poses]
        if len(common) < 3:
            continue
        lp = (np.array([rotation_vector(poses[p, mo][0]) for mo in common]),
              np.array([poses[p, mo][1] for mo in common]))
        cp = (np.array([rotation_vector(poses[c, mo][0]) for mo in common]),
              np.array([poses[c, mo][1] for mo in common]))
        pairing = check_pairing(lp, cp)
        if pairing.disagree.all():
            raise InputError(_disagreement(names[c], names[p], pairing,
                                           [pose_rms[c, mo] for mo in common],
                                           [pose_rms[p, mo] for mo in common]))
        for k in np.flatnonzero(pairing.disagree):
            dropped.append(f"{names[c]}@{moment_names[common[k]]}")
            del poses[c, common[k]]
            del centres[c, common[k]]
    if dropped:
        obs = [o for o in obs if (o.camera, o.moment) in poses]
        seen[:] = False
        for o in obs:
            seen[o.camera, o.moment] = True
        graph = camera_graph(names, seen)
    R, T = initial_extrinsics(graph, poses)
    # moments nobody sees any more are dropped; the others renumbered
    used = sorted({o.moment for o in obs})
    index = {mo: k for k, mo in enumerate(used)}
    moment_poses = {(c, index[mo]): p for (c, mo), p in poses.items()}
    rvecs, tvecs = initial_moment_poses(R, T, moment_poses, len(used))
    obs_c = [o.camera for o in obs]
    obs_m = [index[o.moment] for o in obs]
    points = [centres[o.camera, o.moment] for o in obs]
    cams, rounds = list(cameras), 0
    for _ in range(max_rounds if mode == "exact" else 1):
        adj = adjust_rig(cams, names, R, T, rvecs, tvecs, obs_c, obs_m,
                         [o.object_points for o in obs], points, free)
        cams, R, T, rvecs, tvecs = adj.cameras, adj.R, adj.T, adj.rvecs, adj.tvecs
        if mode != "exact":
            break
        new = list(points)
        for c in range(N):
            ks = [k for k, cc in enumerate(obs_c) if cc == c]
            Rm = [R[c] @ rotation_matrix(rvecs[obs_m[k]]) for k in ks]
            rv = np.array([rotation_vector(x) for x in Rm])
            tv = np.array([R[c] @ tvecs[obs_m[k]] + T[c] for k in ks])
            got, _ = bias_free_centers(cams[c], rv, tv, [obs[k].view.edge_points for k in ks],
                                       [obs[k].view.edge_weights for k in ks],
                                       normals=[obs[k].normals for k in ks])
            for k, g in zip(ks, got):
                new[k] = g
        move = max(float(np.abs(a - b).max()) for a, b in zip(new, points))
        points = new
        rounds += 1
        if move < tol_px:
            break
    ext_cov = np.array([adj.extrinsic_covariance(c) for c in range(N)])
    res = RigCalibration(list(names), cams, R, T, ext_cov, [moment_names[mo] for mo in used],
                         rvecs, tvecs, list(zip(obs_c, obs_m)), adj.residuals, points, graph,
                         rounds, adj.covariance, adj.parameters, adj.sigma_px, dropped=dropped,
                         ids=[list(o.view.ids) for o in obs])
    _check_apart(res)
    return res


def _check_apart(res: RigCalibration) -> None:
    """Refuse a rig where two cameras stand at one place (within 5 sigma, or 1e-4 of the
    board's distance): the same camera's images given twice."""
    C, cov = res.positions_mm, res.position_covariance
    distance = float(np.median(np.linalg.norm(res.tvecs, axis=1)))
    N = len(res.names)
    for i in range(N):
        for j in range(i + 1, N):
            d = float(np.linalg.norm(C[i] - C[j]))
            s = float(np.sqrt(np.trace(cov[i] + cov[j])))
            if d <= 5 * s or d < 1e-4 * distance:
                raise InputError(f"cameras {res.names[i]} and {res.names[j]} stand at one "
                                 f"place ({d:.4f} mm apart, sigma {s:.4f} mm, the board at "
                                 f"{distance:.0f} mm): are their images the same camera's?")
