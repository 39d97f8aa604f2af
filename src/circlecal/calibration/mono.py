"""Single-camera calibration from detected circle targets: initialisation, bias-free bundle
adjustment, outlier rejection, uncertainty and cross-validation.

Pipeline (:func:`calibrate`):

1. **Observations to start from**: per view, the pole-polar centres of the detected (distorted)
   ellipses with the vanishing line of their own homography (no lens known yet), or the conic
   centres when ``centers="conic-center"`` (the biased baseline, kept for comparison).
2. **Initialisation**: per-view homographies, Zhang's closed form (or its constrained variants
   for one or two views, see :mod:`.zhang`), or a known focal length; poses from the
   homographies, refined per view.
3. **Bundle adjustment** (:mod:`.bundle`) of the free intrinsics and all poses.
4. **Bias-free rounds** (``centers="exact"``): the observations are recomputed from the edge
   points under the current model and poses (:mod:`.observations`) and the bundle adjustment
   repeated, until no observation moves by more than ``tol_px``.
5. **Outliers**: centres whose residual exceeds ``outlier_sigma`` robust sigmas are dropped
   (and reported), and the adjustment repeated.

The board's shape (``board``, :mod:`.board`) is estimated with everything else: its heights
lift the target points in every adjustment, and its slopes tilt each circle's plane in the
bias-free rounds.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from ..camera import (
    DIST_NAMES,
    INTRINSIC_NAMES,
    MODELS,
    CameraModel,
    _radial,
    project,
    unproject,
)
from ..centers import pole_polar_centers
from ..conics import conic_center
from ..errors import InputError
from ..homography import fit_homography, pose_from_homography
from ..rotations import rotation_matrix, rotation_vector
from .board import BoardShape, basis_for_views, circle_index, heights_determined, resolve_board
from .bundle import BundleResult, bundle_adjust
from .observations import bias_free_centers
from .pose import refine_pose
from .zhang import initial_intrinsics

CENTER_MODES = ("exact", "conic-center")
#: The bias-free rounds stop on a predicted move only when they contract at least this fast.
CONTRACTION = 0.1
#: Residuals below this (px) are never called outliers, whatever the robust sigma.
MIN_OUTLIER_PX = 0.1


@dataclass(frozen=True)
class CalibrationView:
    """What calibration needs from one image's detection.

    Attributes
    ----------
    name : image name
    ids : circle ids found
    object_points : (N, 3) their target positions, mm (z = 0)
    edge_points : per circle (K, 2) edge points, px
    edge_weights : per circle (K,) relative inverse variances
    conics : per circle the fitted image conic (distorted pixels)
    size : (width, height) of the image, px, when known
    """

    name: str
    ids: list[str]
    object_points: np.ndarray
    edge_points: list[np.ndarray]
    edge_weights: list[np.ndarray]
    conics: list[np.ndarray]
    size: tuple[int, int] | None = None

    @classmethod
    def from_detection(cls, name: str, det, target) -> CalibrationView:
        idx = [target.index_of(i) for i in det.ids]
        return cls(name, list(det.ids), target.points3d[idx],
                   [e.edge_points for e in det.ellipses], [e.edge_weights for e in det.ellipses],
                   [e.conic for e in det.ellipses], (int(det.width), int(det.height)))


def model_parameters(model: str) -> tuple[str, ...]:
    """The intrinsics a lens model has: fx, fy, cx, cy, skew and its distortion terms."""
    return ("fx", "fy", "cx", "cy", "skew", *MODELS[model])


@dataclass(frozen=True)
class CalibrationOptions:
    """Settings of :func:`calibrate`.

    Attributes
    ----------
    model : lens model, one of :data:`~circlecal.camera.MODELS`
    fix : intrinsic names held at their starting values (e.g. ``("k3", "skew")``)
    free_skew : estimate the skew (fixed at 0 by default, as in every common tool)
    tie_fxfy : estimate one focal length (fx = fy)
    focal : known focal length (px): fixes fx and fy
    principal_point : known (cx, cy): fixes them
    centers : ``"exact"`` (bias-free rounds) or ``"conic-center"``
    loss, f_scale : robust loss of the adjustment (scale in px)
    outlier_sigma : drop centres beyond this many robust sigmas (None: keep all)
    tol_px : bias-free rounds stop when no observation moves by more than this
    max_rounds : most bias-free rounds
    global_search : initialise fx, fy, cx, cy by differential evolution instead of the closed form
    board : the board's shape model, one of :data:`~circlecal.calibration.board.BOARD_MODELS`
        (``auto``: a two-parameter warp with enough views, else flat)
    """

    model: str = "brown5"
    fix: tuple[str, ...] = ()
    free_skew: bool = False
    tie_fxfy: bool = False
    focal: float | None = None
    principal_point: tuple[float, float] | None = None
    centers: str = "exact"
    loss: str = "linear"
    f_scale: float = 1.0
    outlier_sigma: float | None = 5.0
    tol_px: float = 1e-4
    max_rounds: int = 8
    global_search: bool = False
    board: str = "auto"

    def for_model(self, model: str) -> CalibrationOptions:
        """These options for another lens model, holding only the fixed parameters that model
        has (``fix=("k3",)`` means nothing to radial2)."""
        own = model_parameters(model)
        return replace(self, model=model, fix=tuple(n for n in self.fix if n in own))

    def free_names(self) -> tuple[str, ...]:
        if self.model not in MODELS:
            raise InputError(f"unknown model {self.model!r}; expected one of "
                             + ", ".join(MODELS))
        unknown = [n for n in self.fix if n not in INTRINSIC_NAMES]
        if unknown:
            raise InputError("unknown parameter(s) to fix: " + ", ".join(unknown)
                             + "; names are " + ", ".join(INTRINSIC_NAMES))
        own = model_parameters(self.model)
        absent = [n for n in self.fix if n not in own]
        if absent:
            raise InputError(f"model {self.model} has no " + ", ".join(absent) + " to fix (its "
                             "parameters: " + ", ".join(own) + ")")
        if self.outlier_sigma is not None and not (np.isfinite(self.outlier_sigma)
                                                   and self.outlier_sigma > 0):
            raise InputError("the outlier sigma must be a positive number (or keep outliers)")
        if not (np.isfinite(self.f_scale) and 0 < self.f_scale <= 1e6):
            raise InputError("the robust loss scale must be a positive number of pixels")
        if self.loss not in ("linear", "soft_l1", "huber", "cauchy"):
            raise InputError(f"unknown loss {self.loss!r}")
        if self.centers not in CENTER_MODES:
            raise InputError(f"unknown centre mode {self.centers!r}; expected one of "
                             + ", ".join(CENTER_MODES))
        if not (np.isfinite(self.tol_px) and self.tol_px > 0) or int(self.max_rounds) != \
                self.max_rounds or self.max_rounds < 0:
            raise InputError("tol_px must be positive and max_rounds a whole number >= 0")
        if self.focal is not None and not (np.isfinite(self.focal) and 0 < self.focal <= 1e8):
            raise InputError("the focal length must be a positive number of pixels (at most "
                             "1e8)")
        if self.principal_point is not None and not (
                len(self.principal_point) == 2 and np.all(np.isfinite(self.principal_point))):
            raise InputError("the principal point must be two finite numbers")
        names = ["fx", "fy", "cx", "cy"] + (["skew"] if self.free_skew else [])
        names += list(MODELS[self.model])
        fixed = set(self.fix)
        if self.focal is not None:
            fixed |= {"fx", "fy"}
        if self.principal_point is not None:
            fixed |= {"cx", "cy"}
        return tuple(n for n in names if n not in fixed)


@dataclass(frozen=True)
class WarmStart:
    """Where a calibration starts instead of its closed form: a fitted camera, its views'
    poses and bias-free observations, and the board it found.

    Model selection starts every fold fit from the fit to all views (the optimum of a fold
    is near it, and its observations are bias-free for a camera near the fold's), and a
    rational fit from the fitted polynomial one (:data:`RATIONAL_BASE`).

    Attributes
    ----------
    camera : the fitted camera (its model may differ from the one to fit)
    rvecs, tvecs : (V, 3) the views' poses (radians, mm)
    observations : per view (N_v, 2) the observations of every circle, px
    conics : per view, per circle, the ideal conics of the last bias-free round (the Sampson
        fits' warm starts), or None
    board : the fitted :class:`~circlecal.calibration.board.BoardShape`, or None
    """

    camera: CameraModel
    rvecs: np.ndarray
    tvecs: np.ndarray
    observations: list[np.ndarray]
    conics: list | None = None
    board: BoardShape | None = None

    def subset(self, keep) -> WarmStart:
        """The start of the views ``keep`` (indices) only."""
        keep = list(keep)
        return replace(self, rvecs=self.rvecs[keep], tvecs=self.tvecs[keep],
                       observations=[self.observations[k] for k in keep],
                       conics=None if self.conics is None else [self.conics[k] for k in keep])


@dataclass(frozen=True)
class Holdout:
    """A refit without some views, compared with the full fit (:func:`holdout`).

    Attributes
    ----------
    left_out : names of the views left out
    rms_px, max_px : RMS and largest model difference over a 16x12 pixel grid, px, after
        fitting the two camera frames' rotation (:func:`model_difference`)
    """

    left_out: list[str]
    rms_px: float
    max_px: float
    expected_px: dict[str, float] = field(default_factory=dict)

    def expect(self, views: int, std_px: np.ndarray, source: str) -> Holdout:
        """This comparison with the RMS difference a projection sigma map predicts for it.

        Leaving K of V exchangeable views out, the refit's variance is V / (V - K) times the
        full fit's, and the two are nested, so their difference has variance K / (V - K)
        times the full fit's: the expected RMS difference is sqrt(K / (V - K)) times the RMS
        of ``std_px`` over the same 16x12 grid.
        """
        k = len(self.left_out)
        sd = np.asarray(std_px, float)
        sd = sd[np.isfinite(sd)]
        rms = float(np.sqrt(np.mean(sd**2) * k / (views - k))) if sd.size else float("nan")
        return replace(self, expected_px={**self.expected_px, source: rms})


@dataclass(frozen=True)
class UncertaintySummary:
    """Projection 1-sigma at the image centre and the worst of the corners (px)."""

    center_px: float
    worst_corner_px: float


#: Fewest views for the jackknife of the projection (5 groups, each fit on 4 views or more).
MIN_JACKKNIFE_VIEWS = 6


@dataclass(frozen=True)
class ProjectionJackknife:
    """The projection uncertainty from refits without groups of views (a grouped jackknife).

    The covariance's sigma assumes independent, equal pixel noise. Real residuals are not:
    a board's own errors, lighting and lens effects the model lacks repeat within a view and
    across views, and that sigma is then several times too small. Refitting without each of
    G groups of views and measuring how far the lens map moves (rotation fitted) gives the
    delete-a-group jackknife variance ``(G - 1) / G sum_g |d_g - mean d|^2`` per pixel,
    which holds under any correlation within views.

    Attributes
    ----------
    pixels : (N, 2) where it was evaluated: the 16x12 grid of :func:`pixel_grid`
    std_px : (N,) the 1-sigma radius there, px
    groups : G, the number of view groups
    center_px, worst_corner_px : the same at the image centre and the worst of the 3x3
        grid's corners and edges
    """

    pixels: np.ndarray
    std_px: np.ndarray
    groups: int
    center_px: float
    worst_corner_px: float


def summary_probe(width: int, height: int) -> np.ndarray:
    """(10, 2) pixels a sigma is summarised at: the image centre, then the 3x3 grid of
    :func:`pixel_grid` (corners, edges' middles and centre)."""
    return np.vstack([[(width - 1) / 2, (height - 1) / 2], pixel_grid(width, height, 3, 3)])


def jackknife_projection(full: CameraModel, group_fits: list[CameraModel]
                         ) -> ProjectionJackknife:
    """The grouped jackknife of the projection from the fits without each group of views
    (:class:`ProjectionJackknife`); ``full`` is the fit to every view."""
    if len(group_fits) < 2:
        raise InputError("a jackknife needs refits without at least 2 groups of views")
    grid = pixel_grid(*full.size)
    probe = np.vstack([grid, summary_probe(*full.size)])
    d = np.array([model_difference(full, cam, probe, fit_rotation=True, vectors=True)
                  for cam in group_fits])
    G = len(group_fits)
    var = (G - 1) / G * np.sum(np.sum((d - d.mean(axis=0)) ** 2, axis=2), axis=0)
    sd = np.sqrt(var)
    n = len(grid)
    edge = sd[n + 1:][np.isfinite(sd[n + 1:])]
    return ProjectionJackknife(probe[:n], sd[:n], G, float(sd[n]),
                               float(edge.max()) if edge.size else float("nan"))


@dataclass(frozen=True)
class Calibration:
    """A calibrated camera with its diagnostics, and what its uncertainty needs.

    A calibration keeps the covariance of all its free parameters (intrinsics and every
    view's pose) and the poses themselves, so :meth:`projection_std` can be recomputed from a
    saved CAMERA.json (:meth:`load`), as mrcal's models carry their optimisation inputs.

    Attributes
    ----------
    camera : the model
    views : names of the views used
    rvecs, tvecs : (V, 3) poses (radians, mm)
    residuals : per view (N_v, 2) predicted minus observed, px (inliers)
    ids : per view the circle ids used (inliers)
    dropped : list of (view name, circle id, residual px) removed as outliers
    bundle : the final :class:`~circlecal.calibration.bundle.BundleResult`
    rounds : bias-free rounds run; moves_px: the largest observation change of each round
    init : how the intrinsics were initialised
    observations : per view (N_v, 2) the final observed centres, px (inliers)
    options : the :class:`CalibrationOptions` used
    target : the target's name
    skipped : names of the images left out because the target cannot be identified in them
    holdout : the leave-out comparison, when one was run
    duplicates : (image, the earlier image it repeats) for views counted once
        (:func:`duplicate_views`)
    model_selection : the :class:`~circlecal.calibration.selection.ModelSelection` when the
        model was chosen by held-out evidence (``model="auto"``)
    warnings : coefficients that strain
        (:func:`~circlecal.calibration.selection.straining_warnings`)
    board : the estimated :class:`~circlecal.calibration.board.BoardShape` (None: the board
        was taken as flat)
    jackknife : the :class:`ProjectionJackknife` when refits without groups of views were
        run (:func:`circlecal.calibrate` with 6 views or more): the trusted uncertainty
    skipped_reasons : per image of ``skipped``, a
        :class:`~circlecal.detection.batch.SkippedImage` with the reason (empty for files
        older than this field)
    timings : seconds per stage of :func:`calibrate`: ``initialise``, ``adjustment``,
        ``bias-free rounds``
    warm : the final state as a :class:`WarmStart` for fits that start here (not stored in
        files)
    jackknife_missing : why the jackknife was not run where one was wanted ("" where it ran,
        or was not wanted): :func:`circlecal.calibrate` then trusts the covariance, and says
        so in ``warnings``
    cross_validation : the :class:`~circlecal.calibration.crossval.CrossValidation` of two
        halves of the views, when one was run (:func:`circlecal.calibrate` with
        ``cross_validate=True``; its summary only is stored in files)
    """

    camera: CameraModel
    views: list[str]
    rvecs: np.ndarray
    tvecs: np.ndarray
    residuals: list[np.ndarray]
    ids: list[list[str]]
    dropped: list[tuple[str, str, float]]
    bundle: BundleResult
    rounds: int
    moves_px: list[float] = field(default_factory=list)
    init: str = ""
    observations: list[np.ndarray] = field(default_factory=list)
    options: CalibrationOptions = field(default_factory=CalibrationOptions)
    target: str = ""
    skipped: list[str] = field(default_factory=list)
    holdout: Holdout | None = None
    duplicates: list[tuple[str, str]] = field(default_factory=list)
    model_selection: object | None = None
    warnings: list[str] = field(default_factory=list)
    board: BoardShape | None = None
    jackknife: ProjectionJackknife | None = None
    skipped_reasons: list = field(default_factory=list)
    timings: dict = field(default_factory=dict, compare=False, repr=False)
    warm: WarmStart | None = field(default=None, compare=False, repr=False)
    jackknife_missing: str = ""
    cross_validation: object | None = field(default=None, compare=False, repr=False)

    @property
    def trusted_uncertainty(self) -> str:
        """Which projection sigma to trust: ``jackknife`` when it was run (it holds under
        residuals correlated within views), else ``covariance``."""
        return "jackknife" if self.jackknife is not None else "covariance"

    @property
    def rms_px(self) -> float:
        return self.bundle.rms_px

    @property
    def std(self) -> dict[str, float]:
        return self.bundle.intrinsic_std

    def view_rms(self) -> list[float]:
        return [float(np.sqrt(np.mean(np.sum(r**2, axis=1)))) for r in self.residuals]

    def projection_std(self, pixels: np.ndarray, distance_mm: float | None = None
                       ) -> np.ndarray:
        """1-sigma radius (px) of the projection of points seen at ``pixels`` ((N, 2)), from
        the covariance of every free parameter: see :func:`projection_uncertainty`."""
        return projection_uncertainty(self, pixels, distance_mm)

    def uncertainty_summary(self) -> UncertaintySummary:
        """Projection 1-sigma at the image centre and at the worst of the 3x3 grid's corners
        and edges (px)."""
        unc = self.projection_std(summary_probe(*self.camera.size))
        return UncertaintySummary(float(unc[0]), float(np.nanmax(unc[1:])))

    def to_document(self) -> dict:
        """The ``circlecal.camera/1`` document (see :mod:`circlecal.exports`)."""
        from ..exports import calibration_document

        return calibration_document(self)

    def save(self, path, format: str | None = None) -> str:
        """Write the calibration: CAMERA.json (``json``), OpenCV YAML (``opencv``) or ROS
        camera_info (``ros``); the format comes from the extension unless given. Returns the
        format written."""
        from ..exports import save_calibration

        return save_calibration(self, path, format)

    @classmethod
    def load(cls, path) -> Calibration:
        """A calibration from its CAMERA.json. Files written before the covariance was stored
        load too; their :meth:`projection_std` is refused."""
        from ..exports import calibration_from_document
        from ..io import read_json

        return calibration_from_document(read_json(path, "calibration file"))


# ---------------------------------------------------------------------- duplicates
#: Two views whose common centres differ by less than this RMS (px) are one view: the same
#: image twice, or a board that did not move (their noise is independent, their geometry not).
DUPLICATE_PX = 0.25


def duplicate_views(views: list[CalibrationView], tol_px: float = DUPLICATE_PX
                    ) -> list[tuple[int, int]]:
    """Pairs (later, earlier) of views that show the target in the same place.

    Views are compared by the conic centres of the circles they share (at least 4): a view
    that repeats an earlier one adds no geometry, and counting it again would shrink every
    standard deviation by sqrt(2).
    """
    centers = [{i: conic_center(C) for i, C in zip(v.ids, v.conics)} for v in views]
    out = []
    for j in range(len(views)):
        for i in range(j):
            common = [c for c in centers[j] if c in centers[i]]
            if len(common) < 4:
                continue
            d = np.array([centers[j][c] - centers[i][c] for c in common])
            if float(np.sqrt(np.mean(np.sum(d**2, axis=1)))) < tol_px:
                out.append((j, i))
                break
    return out


# ---------------------------------------------------------------------- initialisation
def _start_centers(view: CalibrationView, mode: str) -> np.ndarray:
    if mode == "conic-center" or len(view.conics) < 4:
        return np.array([conic_center(C) for C in view.conics])
    return pole_polar_centers(view.conics, view.object_points[:, :2])[1]


def _poses_for(K: np.ndarray, camera: CameraModel, views, centers):
    rvecs, tvecs = [], []
    for v, c in zip(views, centers):
        H = fit_homography(v.object_points[:, :2], c)
        R, t = pose_from_homography(K, H)
        est = refine_pose(camera, v.object_points, c, R, t)
        rvecs.append(rotation_vector(est.R))
        tvecs.append(est.t)
    return np.array(rvecs), np.array(tvecs)


def _global_intrinsics(views, centers, width: int, height: int, square: bool,
                       seed: int = 0) -> np.ndarray:
    """fx, fy, cx, cy by differential evolution on the reprojection error (seed 001's way).

    For a candidate K, each view's pose comes from its homography in closed form, and the cost
    is the RMS of the reprojected centres. This needs no closed-form solution to exist, so it
    also works where Zhang's fails (near-fronto-parallel, noisy, or too few views).
    """
    from scipy.optimize import differential_evolution

    Hs = [fit_homography(v.object_points[:, :2], c) for v, c in zip(views, centers)]
    diag = float(np.hypot(width, height))

    def cost(p):
        f, g = (p[0], p[0]) if square else (p[0], p[1])
        cx, cy = p[-2], p[-1]
        K = np.array([[f, 0, cx], [0, g, cy], [0, 0, 1.0]])
        err = 0.0
        for v, c, H in zip(views, centers, Hs):
            R, t = pose_from_homography(K, H)
            X = v.object_points @ R.T + t
            if np.any(X[:, 2] <= 0):
                return 1e6
            uv = X[:, :2] / X[:, 2:3] * [f, g] + [cx, cy]
            err += float(np.sum((uv - c) ** 2))
        return np.sqrt(err / sum(len(c) for c in centers))

    fb = (0.2 * diag, 5.0 * diag)
    bounds = [fb] if square else [fb, fb]
    bounds += [(0.3 * width, 0.7 * width), (0.3 * height, 0.7 * height)]
    sol = differential_evolution(cost, bounds, seed=seed, tol=1e-10, maxiter=300,
                                 polish=True)
    p = sol.x
    f, g = (p[0], p[0]) if square else (p[0], p[1])
    return np.array([[f, 0, p[-2]], [0, g, p[-1]], [0, 0, 1.0]])


def initialise(views: list[CalibrationView], width: int, height: int,
               options: CalibrationOptions, centers: list[np.ndarray]
               ) -> tuple[CameraModel, np.ndarray, np.ndarray, str]:
    """Starting camera (no distortion) and poses."""
    square = options.tie_fxfy or ("fx" in options.fix) != ("fy" in options.fix)
    if options.focal is not None:
        f = float(options.focal)
        cx, cy = options.principal_point or ((width - 1) / 2.0, (height - 1) / 2.0)
        K, how = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]]), "focal length given"
    elif options.global_search:
        K = _global_intrinsics(views, centers, width, height, square)
        if options.principal_point is not None:
            K[0, 2], K[1, 2] = options.principal_point
        how = "differential evolution on the reprojection error"
    else:
        Hs = [fit_homography(v.object_points[:, :2], c) for v, c in zip(views, centers)]
        K, how = initial_intrinsics(Hs, width, height, options.principal_point, square)
    if square and options.focal is None:
        f = 0.5 * (K[0, 0] + K[1, 1])
        K[0, 0] = K[1, 1] = f
    camera = CameraModel.from_K(K, np.zeros(8), width, height, options.model)
    rvecs, tvecs = _poses_for(K, camera, views, centers)
    return camera, rvecs, tvecs, how


# ---------------------------------------------------------------------- the calibration
def _robust_sigma(norms: np.ndarray) -> float:
    # |r| of a 2-D Gaussian residual is Rayleigh: median = sigma sqrt(2 ln 2)
    return float(np.median(norms) / np.sqrt(2 * np.log(2)))


#: A rational model's fit starts from the fitted polynomial model of the same views: the
#: ratio of two polynomials is nearly unchanged when both are multiplied by one factor
#: (1 + a r^2), so from zero a fit can run along that valley to huge cancelling coefficients
#: (k1 = 200 against k4 = 200) where the denominator vanishes, and where it ends depends on
#: rounding (the CPU's BLAS kernel).
RATIONAL_BASE = {"rational8": "brown5"}
#: The denominator's terms k4, k5, k6 carry a Gaussian prior centred on 0 whose sigma is this
#: many pixels of displacement at the largest radius the views reach (sigma_k4 =
#: DENOMINATOR_PRIOR_PX / (f r^3), r^5 for k5, r^7 for k6): a real rational lens moves its
#: outer circles by tens to a few hundred px through these terms, and the data pin that; the
#: valley above is thousands of px of cancelling terms, which the prior closes. It makes the
#: fit well posed (one optimum on any CPU) and keeps the denominator near 1.
DENOMINATOR_PRIOR_PX = 100.0
#: The denominator is brought in by damped continuation: fits with these tighter priors
#: (px, as above) first, each starting from the one before.
CONTINUATION_PX = (1.0, 10.0)
DENOMINATOR = ("k4", "k5", "k6")


def normalised_reach(points: np.ndarray) -> float:
    """The largest normalised radius |(x, y) / z| of camera-frame points or rays ((N, 3);
    0 for none)."""
    P = np.asarray(points, float).reshape(-1, 3)
    return float(np.max(np.hypot(P[:, 0], P[:, 1]) / P[:, 2], initial=0.0))


def views_reach(camera: CameraModel, rvecs: np.ndarray, tvecs: np.ndarray,
                views: list[CalibrationView]) -> float:
    """The largest normalised radius (ideal, camera frame) of any target point of the views
    at their poses."""
    return max(normalised_reach(v.object_points @ rotation_matrix(rv).T + tv)
               for v, rv, tv in zip(views, rvecs, tvecs))


def denominator_prior(camera: CameraModel, free: tuple[str, ...], reach: float,
                      sigma_px: float) -> dict[str, tuple[float, float]]:
    """The Gaussian prior ``{name: (0, sigma)}`` of a rational model's free denominator terms
    (see :data:`DENOMINATOR_PRIOR_PX`)."""
    f = float(np.sqrt(camera.fx * camera.fy))
    r = max(float(reach), 0.05)
    return {n: (0.0, sigma_px / (f * r ** (2 * j + 3)))
            for j, n in enumerate(DENOMINATOR) if n in free}


def check_denominator(camera: CameraModel, reach: float) -> None:
    """Refuse a rational fit whose denominator 1 + k4 r^2 + k5 r^4 + k6 r^6 is not positive
    out to the radius ``reach`` (the views' and the image corners')."""
    if camera.model != "rational8":
        return
    k4, k5, k6 = camera.dist[5:8]
    den = _radial(np.linspace(0.0, reach, 400) ** 2, camera.dist)[3]
    if not np.all(den > 0.05):
        raise InputError("the rational model's denominator vanishes within the field the "
                         f"views reach (k4..k6 = {k4:.3g}, {k5:.3g}, {k6:.3g}); use brown5")


def _start_camera(start: WarmStart, width: int, height: int, model: str) -> CameraModel:
    """The warm start's camera as a camera of ``model``: the coefficients it shares with the
    start, the others 0 (the fisheye model shares none with the others)."""
    c = start.camera
    own = MODELS[model]
    if (c.model == "fisheye") != (model == "fisheye"):
        dist = np.zeros(8)
    else:
        dist = np.array([d if n in own else 0.0 for n, d in zip(DIST_NAMES, c.dist)])
    return CameraModel(width, height, c.fx, c.fy, c.cx, c.cy, c.skew, dist, model)


def calibrate(views: list[CalibrationView], width: int, height: int,
              options: CalibrationOptions | None = None,
              progress: Callable[[str, float], None] | None = None,
              start: WarmStart | None = None) -> Calibration:
    """Calibrate one camera from detected views of a planar circle target.

    ``start`` (a :class:`WarmStart` of these views) replaces the closed-form initialisation.
    A rational model with no start is fitted from its polynomial base
    (:data:`RATIONAL_BASE`) fitted first.

    Raises
    ------
    InputError when the views cannot determine the free parameters.
    """
    opt = options or CalibrationOptions()
    if opt.centers not in CENTER_MODES:
        raise InputError(f"unknown centre mode {opt.centers!r}; expected one of "
                         + ", ".join(CENTER_MODES))
    if not views:
        raise InputError("no views to calibrate from")
    for v in views:
        if len(v.ids) < 4:
            raise InputError(f"view {v.name}: {len(v.ids)} circles found; a view needs >= 4")
    if len(views) == 1:
        # one view cannot separate the principal point from the pose, nor fx from fy: hold the
        # principal point (at the image centre unless given) and tie fx = fy, as the origin
        # problem does; with a known focal length only the pose remains
        opt = replace(opt, tie_fxfy=True, principal_point=opt.principal_point or
                      ((width - 1) / 2.0, (height - 1) / 2.0))
    free = opt.free_names()
    if len(views) == 1 and any(n not in ("fx", "fy", "cx", "cy", "skew") for n in free):
        raise InputError("too few views: one view cannot determine lens distortion; use "
                         "--model pinhole (with --focal if known) or add views")
    board_model = resolve_board(opt.board, len(views))
    basis = basis_for_views(board_model, views) if board_model != "flat" else None
    if opt.board == "auto" and basis is not None and not heights_determined(basis):
        board_model, basis = "flat", None  # (the target's circles cannot show a warp)
    index = None if basis is None else [circle_index(basis, v.ids) for v in views]
    report = progress or (lambda stage, frac: None)
    report("initialising", 0.0)
    clock = {"initialise": 0.0, "adjustment": 0.0, "bias-free rounds": 0.0}
    tick = time.perf_counter()
    active = [np.ones(len(v.ids), bool) for v in views]
    conics, shape0 = None, None
    if start is None and opt.model in RATIONAL_BASE:
        try:
            start = calibrate(views, width, height, opt.for_model(RATIONAL_BASE[opt.model]),
                              None).warm
        except InputError:
            start = None  # the rational model from the closed form, by continuation alone
    if start is not None:
        if len(start.rvecs) != len(views):
            raise InputError("a warm start needs one pose per view")
        camera = _start_camera(start, width, height, opt.model)
        rvecs, tvecs = np.array(start.rvecs, float), np.array(start.tvecs, float)
        obs = [np.array(o, float) for o in start.observations] if opt.centers == "exact" \
            else [_start_centers(v, opt.centers) for v in views]
        # the start's ideal conics warm-start the first round's ellipse fits only where
        # they are ideal for this camera too (the same distortion to start from)
        same_lens = np.array_equal(camera.dist, start.camera.dist) and \
            (camera.model == "fisheye") == (start.camera.model == "fisheye")
        conics = start.conics if opt.centers == "exact" and same_lens else None
        how = f"started from a fitted {start.camera.model} camera"
        if basis is not None and start.board is not None:
            # the start's board seen through this fit's shape model (its circles may differ)
            z = np.array([start.board.heights_mm[start.board.basis.ids.index(i)]
                          if i in start.board.basis.ids else 0.0 for i in basis.ids])
            shape0 = np.linalg.lstsq(basis.height, z, rcond=None)[0]
    else:
        obs = [_start_centers(v, opt.centers) for v in views]
        camera, rvecs, tvecs, how = initialise(views, width, height, opt, obs)
    clock["initialise"] = time.perf_counter() - tick
    dropped: list[tuple[str, str, float]] = []
    moves: list[float] = []
    rounds = 0
    # the rational model's denominator: a prior in px at the views' reach (see
    # DENOMINATOR_PRIOR_PX), brought in from the tightest of CONTINUATION_PX where it starts
    # at zero
    rational = [n for n in DENOMINATOR if n in free]
    reach = views_reach(camera, rvecs, tvecs, views) if rational else 0.0
    prior = denominator_prior(camera, free, reach, DENOMINATOR_PRIOR_PX) if rational else None

    def adjust(cam, rv, tv, shape=None, with_prior=None):
        t0 = time.perf_counter()
        out = bundle_adjust(cam, rv, tv, [v.object_points[a] for v, a in zip(views, active)],
                            [o[a] for o, a in zip(obs, active)], free, opt.tie_fxfy,
                            opt.loss, opt.f_scale, board=basis,
                            board_index=None if basis is None else
                            [i[a] for i, a in zip(index, active)], board_start=shape,
                            prior=with_prior or prior)
        clock["adjustment"] += time.perf_counter() - t0
        return out

    def normals(shape):
        if basis is None:
            return None
        return [basis.normals(shape, i) for i in index]

    if start is None and basis is not None and basis.model == "free":
        # from the closed form, the board flat first: its steps are cheaper (no per-circle
        # columns), and the heights then start where only they remain to be found
        t0 = time.perf_counter()
        pre = bundle_adjust(camera, rvecs, tvecs, [v.object_points for v in views], obs, free,
                            opt.tie_fxfy, opt.loss, opt.f_scale, prior=prior)
        clock["adjustment"] += time.perf_counter() - t0
        camera, rvecs, tvecs = pre.camera, pre.rvecs, pre.tvecs
    if rational and not np.any(camera.dist[5:8]):
        for px in CONTINUATION_PX:
            ba = adjust(camera, rvecs, tvecs, shape0,
                        denominator_prior(camera, free, reach, px))
            camera, rvecs, tvecs, shape0 = ba.camera, ba.rvecs, ba.tvecs, ba.board_parameters
    ba = adjust(camera, rvecs, tvecs, shape0)
    total = opt.max_rounds if opt.centers == "exact" else 1
    last = False
    rnd, readjusted = -1, 0
    while rnd < total:
        rnd += 1
        report("bundle adjustment", min(1.0, (rnd + 1) / (total + 1)))
        changed = False
        if opt.outlier_sigma is not None:
            norms = np.concatenate([np.linalg.norm(r, axis=1) for r in ba.residuals])
            # the floor keeps near-perfect data (sigma ~ 0.001 px) from losing good points
            limit = max(opt.outlier_sigma * _robust_sigma(norms), MIN_OUTLIER_PX)
            for v, (view, a) in enumerate(zip(views, active)):
                where = np.flatnonzero(a)
                bad = np.linalg.norm(ba.residuals[v], axis=1) > limit
                if bad.any() and a.sum() - bad.sum() >= 4:
                    for k in where[bad]:
                        e = float(np.linalg.norm(ba.residuals[v][list(where).index(k)]))
                        dropped.append((view.name, view.ids[k], e))
                    a[where[bad]] = False
                    changed = True
        dropped_now = changed  # so far only the outliers can have changed anything
        warm_round = opt.centers == "exact" and rnd < total and start is not None and \
            rounds == 0 and conics is not None
        if warm_round and dropped_now and readjusted < MAX_READJUST:
            # a warm start's observations are bias-free for a camera near this one: the
            # outliers' removal moves the camera and poses, so the fit is adjusted again
            # first, and the sampled move below is measured at the camera it gives (not a
            # round: the round's count starts again)
            ba = adjust(ba.camera, ba.rvecs, ba.tvecs, ba.board_parameters)
            readjusted += 1
            rnd -= 1
            continue
        if warm_round and not dropped_now:
            # a warm start's observations are bias-free for a camera near this one: the
            # first round is measured on a sample of circles first (each view's outermost
            # circle and every SAMPLE_EVERY-th), and where they moved by under
            # SAMPLE_MARGIN of the tolerance the observations stand as they are
            t0 = time.perf_counter()
            move = _sampled_move(ba, views, obs, conics, normals(ba.board_parameters))
            clock["bias-free rounds"] += time.perf_counter() - t0
            if move < SAMPLE_MARGIN * opt.tol_px:
                moves.append(move)
                rounds += 1
                break
        if opt.centers == "exact" and rnd < total:
            t0 = time.perf_counter()
            new, conics = bias_free_centers(ba.camera, ba.rvecs, ba.tvecs,
                                            [v.edge_points for v in views],
                                            [v.edge_weights for v in views], conics,
                                            normals(ba.board_parameters))
            clock["bias-free rounds"] += time.perf_counter() - t0
            move = max(float(np.abs(n - o).max()) for n, o in zip(new, obs))
            moves.append(move)
            obs = new
            rounds += 1
            if move > opt.tol_px:
                changed = True
                # the rounds converge geometrically (each move a small fraction of the one
                # before): when the next move, predicted from that ratio, is below the
                # tolerance, this round's adjustment is the last and no round is run only to
                # confirm it
                if len(moves) >= 2 and moves[-1] < CONTRACTION * moves[-2] and \
                        move * move / moves[-2] < opt.tol_px and not dropped_now:
                    last = True
        if not changed:
            break
        ba = adjust(ba.camera, ba.rvecs, ba.tvecs, ba.board_parameters)
        if last:
            break
    report("done", 1.0)
    if rational:
        check_denominator(ba.camera, max(reach, _corner_reach(ba.camera)))
    ids = [[i for i, keep in zip(v.ids, a) if keep] for v, a in zip(views, active)]
    shape = None if basis is None else BoardShape(basis, ba.board_parameters.copy(),
                                                  ba.board_covariance.copy())
    warm = WarmStart(ba.camera, ba.rvecs, ba.tvecs, obs, conics, shape)
    return Calibration(ba.camera, [v.name for v in views], ba.rvecs, ba.tvecs, ba.residuals,
                       ids, dropped, ba, rounds, moves, how,
                       [o[a] for o, a in zip(obs, active)], options or CalibrationOptions(),
                       board=shape, timings=clock, warm=warm)


#: Most adjustments of a warm-started fit after outliers are dropped, before its first round.
MAX_READJUST = 3
#: The sampled first round of a warm-started fit (see :func:`calibrate`): every this many
#: circles of each view, and its outermost one ...
SAMPLE_EVERY = 8
#: ... and the fraction of the tolerance below which their largest move ends the rounds.
SAMPLE_MARGIN = 0.25


def _sampled_move(ba, views, obs, conics, normals) -> float:
    """The largest move of a bias-free round (px) over a sample of each view's circles: its
    outermost one (farthest from the principal point, where a lens change moves the
    observations most) and every :data:`SAMPLE_EVERY`-th."""
    pick = []
    for o in obs:
        r = np.hypot(o[:, 0] - ba.camera.cx, o[:, 1] - ba.camera.cy)
        pick.append(sorted({*range(0, len(o), SAMPLE_EVERY), int(np.argmax(r))}))
    new, _ = bias_free_centers(ba.camera, ba.rvecs, ba.tvecs,
                               [[v.edge_points[k] for k in ks] for v, ks in zip(views, pick)],
                               [[v.edge_weights[k] for k in ks] for v, ks in zip(views, pick)],
                               [[conics[v][k] for k in ks] for v, ks in enumerate(pick)],
                               None if normals is None else
                               [n[ks] for n, ks in zip(normals, pick)])
    return max(float(np.abs(n - o[ks]).max()) for n, o, ks in zip(new, obs, pick))


def _corner_reach(camera: CameraModel) -> float:
    """The largest ideal normalised radius of the image's corners under ``camera`` (0 where
    none can be undistorted)."""
    w, h = camera.width - 1, camera.height - 1
    rays, ok = unproject(camera, np.array([[0.0, 0], [w, 0], [0, h], [w, h]]))
    return normalised_reach(rays[ok])


# ---------------------------------------------------------------------- diagnostics
def pixel_grid(width: int, height: int, nx: int = 16, ny: int = 12,
               margin: float = 0.02) -> np.ndarray:
    """(nx*ny, 2) pixels on a regular grid over the image (a small margin off the border)."""
    x = np.linspace(margin * (width - 1), (1 - margin) * (width - 1), nx)
    y = np.linspace(margin * (height - 1), (1 - margin) * (height - 1), ny)
    return np.stack(np.meshgrid(x, y), axis=-1).reshape(-1, 2)


def model_difference(a: CameraModel, b: CameraModel, pixels: np.ndarray | None = None,
                     fit_rotation: bool = False, vectors: bool = False) -> np.ndarray:
    """Per pixel, how far model b projects the ray that model a sees at that pixel (px):
    (N,) distances, or (N, 2) difference vectors with ``vectors``.

    Without ``fit_rotation``: the plain difference of the two lens maps in one camera frame.
    With it: the rotation between the two camera frames that best aligns the maps is fitted
    first (as mrcal's projection difference does): two calibrations of one lens may place its
    frame differently, e.g. a principal-point shift is almost a rotation, and only what no
    rotation explains is a difference of the lens models.
    """
    px = pixel_grid(a.width, a.height) if pixels is None else np.asarray(pixels, float)
    rays, ok = unproject(a, px)
    if fit_rotation:
        from scipy.optimize import least_squares

        def res(r):
            return (project(b, rays[ok] @ rotation_matrix(r).T) - px[ok]).ravel()

        r = least_squares(res, np.zeros(3), method="lm", xtol=1e-14, ftol=1e-14).x
        rays = rays @ rotation_matrix(r).T
    uv = project(b, rays[ok])
    if vectors:
        out = np.full((len(px), 2), np.nan)
        out[ok] = uv - px[ok]
        return out
    out = np.full(len(px), np.nan)
    out[ok] = np.linalg.norm(uv - px[ok], axis=1)
    return out


def projection_uncertainty(cal: Calibration, pixels: np.ndarray,
                           distance_mm: float | None = None) -> np.ndarray:
    """1-sigma radius (px) of the projection of points seen at given pixels, propagated from
    the covariance of all parameters (intrinsics and poses), as mrcal does.

    The point seen at pixel q at ``distance_mm`` (default: the median distance of the views)
    is fixed in each view's target frame; its projection is the mean over the views of
    ``project(camera, R_v X_v + t_v)``. Its Jacobian J w.r.t. the intrinsics and every pose
    gives the radius ``sqrt(trace(J S J^T))`` with S the full covariance. The poses matter: a
    principal-point error is nearly a rotation of the camera frame, which the poses absorb, so
    intrinsics alone would overstate the uncertainty of where points project.
    """
    if cal.bundle.covariance is None:
        raise InputError("this calibration carries no covariance (a file written before "
                         "circlecal 0.2); calibrate again for the projection uncertainty")
    cam = cal.camera
    px = np.asarray(pixels, float).reshape(-1, 2)
    if not np.all(np.isfinite(px)):
        raise InputError("pixels must be finite")
    rays, ok = unproject(cam, px)
    Z = distance_mm or float(np.median(np.linalg.norm(cal.tvecs, axis=1)))
    X = np.nan_to_num(rays) * (Z / np.where(ok, np.nan_to_num(rays[:, 2], nan=1.0), 1.0))[:, None]
    names = cal.bundle.free
    ni = len(names)
    cols = [INTRINSIC_NAMES.index(n) for n in names]
    tied = "fy" not in names and "fx" in names and "fy" in cal.std
    V = len(cal.rvecs)
    S = cal.bundle.covariance
    out = np.full(len(px), np.nan)
    _, Jc = project(cam, X, jacobians=True)
    Ji = Jc["intrinsics"][:, :, cols]
    if tied:
        Ji[:, :, names.index("fx")] += (cam.fy / cam.fx) * Jc["intrinsics"][:, :, 1]
    # the board's shape parameters (after the poses) do not move a point fixed in the views'
    # target frames: their columns stay zero
    J = np.zeros((len(px), 2, len(S)))
    J[:, :, :ni] = Ji
    for v in range(V):
        R = rotation_matrix(cal.rvecs[v])
        Xt = (X - cal.tvecs[v]) @ R  # the point in view v's target frame
        _, Jv = project(cam, Xt, cal.rvecs[v], cal.tvecs[v], jacobians=True)
        J[:, :, ni + 6 * v:ni + 6 * v + 3] = Jv["rvec"] / V
        J[:, :, ni + 6 * v + 3:ni + 6 * v + 6] = Jv["tvec"] / V
    var = np.einsum("nij,jk,nik->n", J, S, J)
    out[ok] = np.sqrt(np.clip(var[ok], 0, None))
    return out


def holdout(views: list[CalibrationView], width: int, height: int, k: int,
            options: CalibrationOptions | None = None, full: Calibration | None = None,
            seed: int = 0) -> Holdout:
    """Refit without k views (chosen at random with ``seed``) and compare with the full fit
    over a 16x12 pixel grid, after fitting the frames' rotation (:func:`model_difference`).
    """
    if not 1 <= k < len(views):
        raise InputError(f"--holdout needs 1 <= K < {len(views)} views, not {k}")
    opt = options or CalibrationOptions()
    full = full or calibrate(views, width, height, opt)
    rng = np.random.default_rng(seed)
    out = set(rng.choice(len(views), size=k, replace=False).tolist())
    keep = [v for i, v in enumerate(views) if i not in out]
    part = calibrate(keep, width, height, opt)
    diff = model_difference(full.camera, part.camera, fit_rotation=True)
    return Holdout([views[i].name for i in sorted(out)], float(np.sqrt(np.nanmean(diff**2))),
                   float(np.nanmax(diff)))

