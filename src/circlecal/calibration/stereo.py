"""Two-camera (rig) calibration: the relative pose ``X_right = R X_left + T`` three ways.

``composition`` (seed 000)
    Each camera's pose of the same target view gives ``R_i = R_r R_l^T`` and
    ``T_i = t_r - R_i t_l``. The rotations are averaged properly: the chordal mean (the SVD
    projection of their sum onto SO(3)) refined to the geodesic (Karcher) mean by a few
    log/exp steps; then ``T`` is the mean of ``t_r - R t_l``.
``essential`` (seed 001)
    Hartley-normalised 8-point algorithm on the undistorted centre correspondences of all
    views pooled, the rank-2 projection with equal singular values, the four (R, t) candidates
    and the choice by cheirality; the scale comes from the target's known distances. Points on
    one plane make the 8-point system degenerate; that is detected and refused.
``joint`` (the default)
    One sparse least-squares problem over every view's target pose (left frame), the rig's
    R and T, and optionally both cameras' intrinsics, with the bias-free observation rounds of
    the mono calibration (:mod:`.observations`) for both cameras.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..camera import CameraModel, project, undistort
from ..errors import InputError
from ..linalg import normalizing_similarity, null_vector
from ..rotations import chordal_mean, rotation_matrix, rotation_vector
from ..triangulate import Rig, camera_covariance, right_poses, triangulate_linear
from .mono import CalibrationView, _start_centers
from .observations import bias_free_centers
from .pose import solve_pose

METHODS = ("joint", "composition", "essential")


# ---------------------------------------------------------------------- rotation averaging
def average_rotations(Rs: list[np.ndarray], iterations: int = 10) -> np.ndarray:
    """Geodesic (Karcher) mean of rotations, started from the chordal mean."""
    R = chordal_mean(Rs)
    for _ in range(iterations):
        w = np.mean([rotation_vector(R.T @ Ri) for Ri in Rs], axis=0)
        R = R @ rotation_matrix(w)
        if np.linalg.norm(w) < 1e-15:
            break
    return R


def relative_pose_composition(left_poses, right_poses) -> tuple[np.ndarray, np.ndarray]:
    """R, T from per-view poses (R_l, t_l), (R_r, t_r) of the same target placements."""
    if not left_poses or len(left_poses) != len(right_poses):
        raise InputError("composition needs the same views seen by both cameras")
    Rs = [Rr @ Rl.T for (Rl, _), (Rr, _) in zip(left_poses, right_poses)]
    R = average_rotations(Rs)
    T = np.mean([tr - R @ tl for (_, tl), (_, tr) in zip(left_poses, right_poses)], axis=0)
    return R, T


# ---------------------------------------------------------------------- essential matrix
def essential_eight_point(xl: np.ndarray, xr: np.ndarray) -> np.ndarray:
    """E with ``xr^T E xl = 0`` from >= 8 normalised-ray correspondences (N, 2).

    Raises
    ------
    InputError when the correspondences are degenerate (e.g. all on one plane).
    """
    if len(xl) < 8:
        raise InputError("the essential matrix needs at least 8 correspondences")
    Tl, Tr = normalizing_similarity(xl), normalizing_similarity(xr)
    a = np.c_[xl, np.ones(len(xl))] @ Tl.T
    b = np.c_[xr, np.ones(len(xr))] @ Tr.T
    A = np.einsum("ni,nj->nij", b, a).reshape(-1, 9)
    s, null = null_vector(A)
    # a plane (or too few general points) leaves more than one null vector
    if s[-2] < 1e-4 * s[0]:
        raise InputError("the centre correspondences are degenerate for the essential matrix "
                         "(points on one plane): pool several target poses")
    E = Tr.T @ null.reshape(3, 3) @ Tl
    U, _, Vt = np.linalg.svd(E)
    return U @ np.diag([1.0, 1.0, 0.0]) @ Vt


def decompose_essential(E: np.ndarray, xl: np.ndarray, xr: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray]:
    """The (R, t), |t| = 1, of the four candidates that puts the points in front of both."""
    U, _, Vt = np.linalg.svd(E)
    if np.linalg.det(U) < 0:
        U = -U
    if np.linalg.det(Vt) < 0:
        Vt = -Vt
    W = np.array([[0, -1.0, 0], [1.0, 0, 0], [0, 0, 1.0]])
    best, count = None, -1
    for R in (U @ W @ Vt, U @ W.T @ Vt):
        for t in (U[:, 2], -U[:, 2]):
            Pl = np.hstack([np.eye(3), np.zeros((3, 1))])
            Pr = np.hstack([R, t.reshape(3, 1)])
            X = triangulate_linear(Pl, Pr, xl, xr)
            front = int(np.sum((X[:, 2] > 0) & ((X @ R.T + t)[:, 2] > 0)))
            if front > count:
                best, count = (R, t), front
    if count < 0.9 * len(xl):
        raise InputError("no decomposition of the essential matrix puts the points in front "
                         "of both cameras")
    return best


def relative_pose_essential(left: CameraModel, right: CameraModel, views_l: list[np.ndarray],
                            views_r: list[np.ndarray], object_points: list[np.ndarray]
                            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """R, T (mm) and E from centre correspondences of several views (distorted pixels).

    The 8-point algorithm gives the direction of T; its length is the median, over all pairs of
    circles in every view, of the ratio of their true distance to their distance triangulated
    with a unit baseline.
    """
    xl, okl = undistort(left, np.vstack(views_l))
    xr, okr = undistort(right, np.vstack(views_r))
    if not (okl.all() and okr.all()):
        raise InputError("some centres lie outside the lens models' valid domains")
    E = essential_eight_point(xl, xr)
    R, t = decompose_essential(E, xl, xr)
    ratios, start = [], 0
    Pl = np.hstack([np.eye(3), np.zeros((3, 1))])
    Pr = np.hstack([R, t.reshape(3, 1)])
    for obj in object_points:
        n = len(obj)
        X = triangulate_linear(Pl, Pr, xl[start:start + n], xr[start:start + n])
        start += n
        i, j = np.triu_indices(n, 1)
        d_true = np.linalg.norm(obj[i] - obj[j], axis=1)
        d_tri = np.linalg.norm(X[i] - X[j], axis=1)
        ratios.append(d_true / d_tri)
    scale = float(np.median(np.concatenate(ratios)))
    T = scale * t
    return R, T, E * scale


# ---------------------------------------------------------------------- joint adjustment
@dataclass(frozen=True)
class RelativePose:
    """A rig's relative pose ``X_right = R X_left + T`` (mm)."""

    R: np.ndarray
    T: np.ndarray


@dataclass(frozen=True)
class StereoResult:
    """A calibrated rig and its diagnostics.

    Attributes
    ----------
    rig : cameras, R, T
    method : how R, T were found
    views : the view names used (pairs seen by both cameras)
    skipped : pairs left out: ``left|right`` where the target cannot be identified in one
        camera's image (or both), then the left names of pairs without 4 common circles
    rvecs, tvecs : (V, 3) target poses in the left frame
    residuals_left, residuals_right : per view (N, 2) px
    rms_px : over both cameras
    rotation_std_deg : RMS angular standard deviation of R (sqrt of the trace), degrees
    translation_std_mm : (3,) standard deviations of T
    compared : method -> :class:`RelativePose` for every method that ran
    failed : method -> why it could not run
    rounds : bias-free rounds of the joint adjustment
    observations_left, observations_right : per view (N, 2) the final observed centres, px
    covariance : covariance of the joint adjustment's free parameters, named by
        ``parameters`` (``left.*``, ``right.*`` intrinsics, ``rig.rx..tz``, ``view{k}.*``)
    target : the target's name; notes : what was done beside the adjustment
    mispaired : view names left out because their pair's relative pose disagrees with the
        others' (see :func:`check_pairing`)
    skipped_reasons : a :class:`~circlecal.detection.batch.SkippedImage` per image that
        failed (its camera, its pair's name in ``skipped``, the reason)
    """

    rig: Rig
    method: str
    views: list[str]
    skipped: list[str]
    rvecs: np.ndarray
    tvecs: np.ndarray
    residuals_left: list[np.ndarray]
    residuals_right: list[np.ndarray]
    rms_px: float
    rotation_std_deg: float
    translation_std_mm: np.ndarray
    compared: dict[str, RelativePose] = field(default_factory=dict)
    failed: dict[str, str] = field(default_factory=dict)
    rounds: int = 0
    observations_left: list = field(default_factory=list)
    observations_right: list = field(default_factory=list)
    covariance: np.ndarray | None = None
    parameters: list[str] = field(default_factory=list)
    target: str = ""
    notes: list[str] = field(default_factory=list)
    mispaired: list[str] = field(default_factory=list)
    skipped_reasons: list = field(default_factory=list)

    @property
    def rotation_deg(self) -> float:
        """The rig's rotation angle, degrees."""
        from ..rotations import rotation_angle_deg

        return rotation_angle_deg(self.rig.R)

    @property
    def rotation_vector_deg(self) -> np.ndarray:
        """The rig's rotation as an axis-angle vector, degrees."""
        return np.degrees(rotation_vector(self.rig.R))

    @property
    def baseline_mm(self) -> float:
        """|T|, mm."""
        return float(np.linalg.norm(self.rig.T))

    def differences(self) -> dict[str, tuple[float, float]]:
        """Per other method that ran: how far its R (degrees) and T (mm) are from the rig's."""
        from ..rotations import rotation_angle_deg

        return {name: (rotation_angle_deg(p.R @ self.rig.R.T),
                       float(np.linalg.norm(p.T - self.rig.T)))
                for name, p in self.compared.items() if name != self.method}

    def triangulate(self, left_px: np.ndarray, right_px: np.ndarray, sigma_px: float = 0.05):
        """3-D points (left camera frame, mm) from raw pixel pairs: see
        :meth:`~circlecal.triangulate.Rig.triangulate`."""
        return self.rig.triangulate(left_px, right_px, sigma_px)

    def to_document(self) -> dict:
        """The ``circlecal.rig/1`` document (see :func:`circlecal.exports.rig_document`)."""
        from ..exports import rig_document

        return rig_document(self)

    def save(self, path, format: str | None = None) -> str:
        """Write RIG.json (``json``) or OpenCV's stereo YAML (``opencv``), by extension unless
        given. Returns the format written."""
        from ..exports import save_rig

        return save_rig(self, path, format)


@dataclass(frozen=True)
class JointAdjustment:
    """Result of :func:`joint_adjust`.

    Attributes
    ----------
    left, right : the refined cameras
    R, T : the rig, ``X_right = R X_left + T`` (mm)
    rvecs, tvecs : (V, 3) the target poses in the left frame
    residuals_left, residuals_right : per view (N, 2) predicted minus observed, px
    covariance : (n, n) of every free parameter, named by ``parameters``
    parameters : ``left.<name>``, ``right.<name>``, ``rig.rx..rz, rig.tx..tz``, then
        ``view{k}.rx..tz``
    sigma_px : residual standard deviation per coordinate
    """

    left: CameraModel
    right: CameraModel
    R: np.ndarray
    T: np.ndarray
    rvecs: np.ndarray
    tvecs: np.ndarray
    residuals_left: list[np.ndarray]
    residuals_right: list[np.ndarray]
    covariance: np.ndarray
    parameters: list[str]
    sigma_px: float

    @property
    def rig_covariance(self) -> np.ndarray:
        """(6, 6) covariance of the rig's (rotation vector, T)."""
        k = self.parameters.index("rig.rx")
        return self.covariance[k:k + 6, k:k + 6]


def joint_adjust(left: CameraModel, right: CameraModel, R0: np.ndarray, T0: np.ndarray,
                 rvecs: np.ndarray, tvecs: np.ndarray, object_points: list[np.ndarray],
                 obs_l: list[np.ndarray], obs_r: list[np.ndarray],
                 free_left: tuple[str, ...] = (), free_right: tuple[str, ...] = ()):
    """Least squares over (free intrinsics of both cameras, rig rvec and T, view poses): the
    two-camera case of :func:`~circlecal.calibration.multirig.adjust_rig`, every view seen
    by both cameras.

    Returns
    -------
    :class:`JointAdjustment`
    """
    from .multirig import adjust_rig

    V = len(object_points)
    adj = adjust_rig([left, right], ["left", "right"], np.stack([np.eye(3), R0]),
                     np.stack([np.zeros(3), np.asarray(T0, float)]), rvecs, tvecs,
                     [0, 1] * V, np.repeat(np.arange(V), 2),
                     [p for p in object_points for _ in (0, 1)],
                     [o for pair in zip(obs_l, obs_r) for o in pair], [free_left, free_right])
    names = [("rig." + p[6:]) if p[6:] in ("rx", "ry", "rz", "tx", "ty", "tz") and
             p.startswith("right.") else p for p in adj.parameters]
    return JointAdjustment(adj.cameras[0], adj.cameras[1], adj.R[1], adj.T[1], adj.rvecs,
                           adj.tvecs, adj.residuals[0::2], adj.residuals[1::2],
                           adj.covariance, names, adj.sigma_px)


def _pose_vectors(camera: CameraModel, object_points, centers) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) rvecs and tvecs of each view's pose from its centres (solve_pose refines them)."""
    poses = [solve_pose(camera, o, c) for o, c in zip(object_points, centers)]
    return np.array([rotation_vector(p.R) for p in poses]), np.array([p.t for p in poses])


@dataclass(frozen=True)
class Pairing:
    """The agreement of each view pair's own relative pose with the others'.

    Attributes
    ----------
    rotation_deg, translation_mm : (V,) each pair's difference from the most central pair's
        relative pose (the medoid)
    disagree : (V,) bool, beyond the limits
    """

    rotation_deg: np.ndarray
    translation_mm: np.ndarray
    disagree: np.ndarray


def check_pairing(left_poses, right_poses) -> Pairing:
    """Whether the image pairs agree on the rig.

    Each pair gives its own relative pose from the two cameras' poses of one board placement
    (``R_i = R_r R_l^T``, ``T_i = t_r - R_i t_l``); pairs of one rig agree within their pose
    noise. A pair made of two different placements (lists in different orders, a wrong file)
    gives a pose off by degrees. The reference is the medoid pair; a pair disagrees beyond
    max(0.5 deg, 6 robust sigmas) in rotation or max(1 mm + 2 % of the baseline, 6 robust
    sigmas) in translation.

    Parameters
    ----------
    left_poses, right_poses : (rvecs (V, 3), tvecs (V, 3)) per camera
    """
    from ..rotations import rotation_angle_deg

    Rs, Ts = [], []
    for rl, tl, rr, tr in zip(*left_poses, *right_poses):
        R = rotation_matrix(rr) @ rotation_matrix(rl).T
        Rs.append(R)
        Ts.append(tr - R @ tl)
    V = len(Rs)
    ang = np.array([[rotation_angle_deg(Rs[i] @ Rs[j].T) for j in range(V)] for i in range(V)])
    dT = np.linalg.norm(np.array(Ts)[:, None] - np.array(Ts)[None], axis=2)
    base = float(np.median(np.linalg.norm(Ts, axis=1)))
    t_floor = 1.0 + 0.02 * base
    m = int(np.argmin(np.sum(ang / 0.5 + dT / t_floor, axis=1)))
    da, dt = ang[m], dT[m]
    others = np.arange(V) != m
    typical_a = float(np.median(da[others])) if others.any() else 0.0
    typical_t = float(np.median(dt[others])) if others.any() else 0.0
    if typical_a > 0.5 or typical_t > t_floor:
        # the typical pair disagrees with the most central one: no majority to trust
        return Pairing(da, dt, np.ones(V, bool))
    bad = (da > max(0.5, 6 * 1.4826 * typical_a)) | (dt > max(t_floor, 6 * 1.4826 * typical_t))
    return Pairing(da, dt, bad)


def views_fit_rms(camera: CameraModel, views: list[CalibrationView]) -> float:
    """Median over views of the reprojection RMS (px) of each view's own pose fit with this
    camera: how well a lens model explains these images."""
    rms = []
    for v in views:
        try:
            rms.append(solve_pose(camera, v.object_points, _start_centers(v, "exact")).rms_px)
        except InputError:
            rms.append(np.inf)
    return float(np.median(rms))


def calibrate_rig(left: CameraModel, right: CameraModel, pairs: list[tuple[CalibrationView,
                                                                          CalibrationView]],
                  method: str = "joint", free_left: tuple[str, ...] = (),
                  free_right: tuple[str, ...] = (), centers: str = "exact",
                  tol_px: float = 1e-4, max_rounds: int = 8, board=None) -> StereoResult:
    """Calibrate the rig from paired views (the same target placement in both cameras).

    Only circles seen in both images of a pair are used. ``board`` (a
    :class:`~circlecal.calibration.board.BoardShape`, e.g. from a camera's own calibration)
    is the board's estimated shape: it lifts the target points and tilts each circle's plane
    in the bias-free rounds, and is held fixed here. ``composition`` and ``essential``
    run always when they can (for comparison); ``method`` says which result is the rig.
    """
    if method not in METHODS:
        raise InputError(f"unknown stereo method {method!r}; expected one of "
                         + ", ".join(METHODS))
    if not pairs:
        raise InputError("no view is seen by both cameras")
    obj, el, er, wl, wr, names, normals = [], [], [], [], [], [], []
    cl0, cr0 = [], []
    for vl, vr in pairs:
        common = [i for i in vl.ids if i in set(vr.ids)]
        if len(common) < 4:
            continue
        il = [vl.ids.index(i) for i in common]
        ir = [vr.ids.index(i) for i in common]
        obj.append(vl.object_points[il] if board is None else
                   board.lift(common, vl.object_points[il]))
        el.append([vl.edge_points[k] for k in il])
        er.append([vr.edge_points[k] for k in ir])
        wl.append([vl.edge_weights[k] for k in il])
        wr.append([vr.edge_weights[k] for k in ir])
        sub_l = CalibrationView(vl.name, common, obj[-1], el[-1], wl[-1],
                                [vl.conics[k] for k in il])
        sub_r = CalibrationView(vr.name, common, obj[-1], er[-1], wr[-1],
                                [vr.conics[k] for k in ir])
        cl0.append(sub_l)
        cr0.append(sub_r)
        names.append(vl.name)
        normals.append(np.tile([0.0, 0.0, 1.0], (len(common), 1)) if board is None else
                       board.normals_of(common))
    if not obj:
        raise InputError("no view shows at least 4 common circles in both cameras")
    mode = "conic-center" if centers == "conic-center" else "exact"
    # starting observations and per-camera poses (bias-free under each mono model)
    obs_l = [_start_centers(v, mode) for v in cl0]
    obs_r = [_start_centers(v, mode) for v in cr0]
    lp = _pose_vectors(left, obj, obs_l)
    rp = _pose_vectors(right, obj, obs_r)
    if mode == "exact":
        obs_l, _ = bias_free_centers(left, *lp, el, wl, normals=normals)
        obs_r, _ = bias_free_centers(right, *rp, er, wr, normals=normals)
        lp = _pose_vectors(left, obj, obs_l)
        rp = _pose_vectors(right, obj, obs_r)
    pairing = check_pairing(lp, rp)
    mispaired = [names[k] for k in np.flatnonzero(pairing.disagree)]
    if mispaired:
        detail = ", ".join(f"{names[k]} ({pairing.rotation_deg[k]:.2f} deg, "
                           f"{pairing.translation_mm[k]:.1f} mm)"
                           for k in np.flatnonzero(pairing.disagree))
        if 2 * len(mispaired) >= len(names) or len(names) - len(mispaired) < 2:
            raise InputError(f"the image pairs disagree on the rig: {detail} differ from the "
                             "others' relative pose; are the left and right images given in "
                             "the same order, and the camera files on their sides?")
        keep = np.flatnonzero(~pairing.disagree)
        obj, el, er, wl, wr, normals = ([x[k] for k in keep]
                                        for x in (obj, el, er, wl, wr, normals))
        obs_l, obs_r = [obs_l[k] for k in keep], [obs_r[k] for k in keep]
        names = [names[k] for k in keep]
        lp = (lp[0][keep], lp[1][keep])
        rp = (rp[0][keep], rp[1][keep])
    compared = {"composition": RelativePose(*relative_pose_composition(
        [(rotation_matrix(r), t) for r, t in zip(*lp)],
        [(rotation_matrix(r), t) for r, t in zip(*rp)]))}
    failed = {}
    try:
        R_e, T_e, _ = relative_pose_essential(left, right, obs_l, obs_r, obj)
        compared["essential"] = RelativePose(R_e, T_e)
    except InputError as exc:
        if method == "essential":
            raise
        failed["essential"] = str(exc)
    R, T = compared["composition"].R, compared["composition"].T
    rvecs, tvecs = lp
    rounds = 0
    if method == "joint":
        cl, cr = left, right
        for _ in range(max_rounds if mode == "exact" else 1):
            adj = joint_adjust(cl, cr, R, T, rvecs, tvecs, obj, obs_l, obs_r, free_left,
                               free_right)
            cl, cr, R, T, rvecs, tvecs = adj.left, adj.right, adj.R, adj.T, adj.rvecs, \
                adj.tvecs
            res_l, res_r = adj.residuals_left, adj.residuals_right
            if mode != "exact":
                break
            new_l, _ = bias_free_centers(cl, rvecs, tvecs, el, wl, normals=normals)
            new_r, _ = bias_free_centers(cr, *right_poses(R, T, rvecs, tvecs), er, wr,
                                         normals=normals)
            move = max(max(float(np.abs(a - b).max()) for a, b in zip(new_l, obs_l)),
                       max(float(np.abs(a - b).max()) for a, b in zip(new_r, obs_r)))
            obs_l, obs_r = new_l, new_r
            rounds += 1
            if move < tol_px:
                break
        compared["joint"] = RelativePose(R, T)
        left, right = cl, cr
    else:
        R, T = compared[method].R, compared[method].T
        # residuals and covariance of the chosen R, T with intrinsics and poses held
        res_l, res_r, adj = _fixed_rig_residuals(left, right, R, T, rvecs, tvecs, obj,
                                                 obs_l, obs_r)
    rig_cov = adj.rig_covariance
    rms = float(np.sqrt(np.mean(np.concatenate([np.sum(r**2, axis=1)
                                                for r in res_l + res_r]))))
    rot_std = float(np.degrees(np.sqrt(np.trace(rig_cov[:3, :3]))))
    t_std = np.sqrt(np.clip(np.diag(rig_cov)[3:], 0, None))
    baseline, t_sigma = float(np.linalg.norm(T)), float(np.linalg.norm(t_std))
    distance = float(np.median(np.linalg.norm(tvecs, axis=1)))
    if baseline <= 5 * t_sigma or baseline < 1e-4 * distance:
        raise InputError(f"the baseline {baseline:.4f} mm is not significant (its sigma "
                         f"{t_sigma:.4f} mm, the board at {distance:.0f} mm): the left and right "
                         "images show the same camera's views, or the cameras stand at one "
                         "place")
    # the rig carries its cameras' covariance, as its file does, so that points located in
    # memory and from RIG.json carry one sigma
    cov, keys = camera_covariance(adj.covariance, adj.parameters, ["left", "right"],
                                  {"rig": 1})
    return StereoResult(Rig(left, right, R, T, cov, keys), method, names,
                        [vl.name for vl, _ in pairs
                         if vl.name not in names and vl.name not in mispaired], rvecs, tvecs,
                        res_l, res_r, rms, rot_std, t_std, compared, failed, rounds, obs_l,
                        obs_r, adj.covariance, adj.parameters, mispaired=mispaired)


def _fixed_rig_residuals(left, right, R, T, rvecs, tvecs, obj, obs_l, obs_r):
    """Residuals of a given rig: each view's pose (rvecs, tvecs) from the left camera alone, the
    right camera's predictions through the rig. The covariance is that of the joint adjustment
    on the same data (the precision the data support, not that of this estimator)."""
    adj = joint_adjust(left, right, R, T, rvecs, tvecs, obj, obs_l, obs_r)
    rv_r, tv_r = right_poses(R, T, rvecs, tvecs)
    res_l = [project(left, o, rv, tv) - c for o, c, rv, tv in zip(obj, obs_l, rvecs, tvecs)]
    res_r = [project(right, o, rv, tv) - c for o, c, rv, tv in zip(obj, obs_r, rv_r, tv_r)]
    return res_l, res_r, adj
