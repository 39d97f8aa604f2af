"""The lens model and the board's shape chosen by held-out evidence (``--model auto``,
``--board auto``).

A richer model always fits the views it was fitted to at least as well, so the RMS of the
fit cannot choose between models. Each candidate is judged instead on views it has not seen:

1. **k-fold over views**: the views are split into ``folds`` groups (view k in fold k mod F);
   each group is left out in turn, the model is fitted to the rest, and every left-out view
   is measured with the fitted camera and board: its own pose is solved, its bias-free
   centres computed under that camera (each circle at the height and tilt the fit gave it),
   the pose refined, and the reprojection RMS taken. A model that fits noise or a straining
   polynomial predicts left-out views worse; a board model that leaves a real per-circle
   print pattern out predicts them worse too, since that pattern repeats in every view.
2. **Fold spread** (mrcal's projection difference): how far the fold fits' lens maps lie from
   the full fit's, after fitting the frames' rotation (px, RMS over a pixel grid). A model the
   data do not pin down moves between folds.

The simplest candidate whose mean held-out error is within one standard error of the best
one's is chosen (the one-standard-error rule), except one whose fold fits spread more than
twice as far as the steadiest of those candidates': it predicts the views as well, but the
views do not pin its lens map down (a fisheye polynomial in theta extrapolating a rational
lens). Coefficients that strain are named in warnings.

**Lens and board together.** The lens models are judged with the board model that absorbs
the most (``free``, one height per circle, with :data:`MIN_FREE_VIEWS` views or more; else
``warp``, else ``flat``), so that a board's own errors are not read as a lens; then the board
models are judged with the chosen lens (flat, warp, free: simplest first). The table holds
every pair judged.

**Every fit starts from a fit.** Each fold fit starts from the candidate's fit to all views
(:class:`~circlecal.calibration.mono.WarmStart`: its camera, those views' poses and bias-free
centres), and every candidate's fit to all views from the fitted :data:`BASE` (brown5; the
rational model brings its denominator in from there by damped continuation): the same
optimum, reached in a few steps, and the same on every CPU.

**Pruning.** A fit to the views it is judged on is at least as good as a prediction of them,
so a candidate whose fit RMS is over :data:`PRUNE_RATIO` times the best candidate's cannot
come within a standard error of the best held-out error: its folds are not fitted. The
premise is checked after the choice: a pruned model whose fit comes within
:data:`PRUNE_CHECK` times the chosen limit is judged on its folds after all. When no judged
candidate could be fitted to every fold, the pruned ones are judged too: selection ends with
nothing only when every candidate fails, and then the error names each one's failure.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from ..camera import CameraModel
from ..errors import InputError

#: Candidate models, simplest first (by their number of coefficients: 0, 2, 4, 5, 8).
CANDIDATES = ("pinhole", "radial2", "fisheye", "brown5", "rational8")
#: Board models, simplest first.
BOARD_CANDIDATES = ("flat", "warp", "free")
#: The lens model fitted first: every other candidate's fit to all views starts from it
#: (its poses, bias-free centres and board; the coefficients the two share).
BASE = "brown5"
#: A model within one standard error is passed over when its fold fits spread more than this
#: many times the steadiest such model's.
SPREAD_RATIO = 2.0
#: A candidate whose fit RMS to all views exceeds this many times the best candidate's is
#: not judged on folds (see the module's description).
PRUNE_RATIO = 2.0
#: ... unless its fit RMS comes within this many times the one-standard-error limit of the
#: judged candidates' held-out errors: then its folds are fitted after all.
PRUNE_CHECK = 1.5
#: Most bias-free rounds of each fold fit (fewer where the observations stop moving by more
#: than :data:`FOLD_TOL_PX`; the final fit of the chosen model runs them all).
FOLD_ROUNDS = 2
FOLD_TOL_PX = 1e-3
#: Fewest views for held-out evidence: three to fit, one to leave out.
MIN_VIEWS = 4
#: Fewest views for judging one height per circle (``free``): each fold fit then keeps at
#: least 8 views, so that every circle's height is seen from several directions.
MIN_FREE_VIEWS = 10


@dataclass(frozen=True)
class ModelEvidence:
    """One candidate's evidence.

    Attributes
    ----------
    model : the lens model's name
    fit_rms_px : RMS of the fit to all views
    heldout_rms_px : mean over left-out views of their reprojection RMS, px (NaN when a fold
        fit failed)
    heldout_se_px : its standard error (the spread over left-out views / sqrt(count))
    fold_spread_px : RMS over folds and a pixel grid of the fold fits' difference from the
        full fit (rotation fitted), px
    failed_folds : folds where the model could not be fitted or could not predict a
        left-out view (a model the views do not determine): such a model is not chosen
    judged : False for a candidate not judged on folds because its fit to all views is over
        :data:`PRUNE_RATIO` times worse than the best fit (its held-out numbers are NaN)
    invertible : False where the fit to all views cannot be inverted at some of the views'
        own edge points (their outermost and a sample, :func:`_inverts`; a rational model
        whose numerator and denominator nearly cancel folds over between them): no pixel
        there has one ray, so a pose, a bias-free centre or a rig cannot be computed with
        it, and it is not chosen
    board : the board model it was judged with (``""`` in files written before boards were
        judged)
    error : why a fit failed (the first failure), or ``""``
    """

    model: str
    fit_rms_px: float
    heldout_rms_px: float
    heldout_se_px: float
    fold_spread_px: float
    failed_folds: int = 0
    judged: bool = True
    invertible: bool = True
    board: str = ""
    error: str = ""

    @property
    def usable(self) -> bool:
        """Judged on every fold and invertible: a candidate that can be chosen."""
        return bool(np.isfinite(self.heldout_rms_px) and self.invertible)

    @property
    def label(self) -> str:
        return self.model + (f" / {self.board}" if self.board else "")


@dataclass(frozen=True)
class FitResult:
    """One fit of :func:`_fold_task`: the camera (None where the fit failed), its RMS, the
    reprojection RMS of each left-out view, why it failed, and (a fit to all views) the
    whole :class:`~circlecal.calibration.mono.Calibration`, whose final state later fits
    start from."""

    camera: CameraModel | None
    rms_px: float
    heldout_px: list[float]
    error: str = ""
    calibration: object | None = None

    @property
    def warm(self):
        """The :class:`~circlecal.calibration.mono.WarmStart` later fits start from (a fit
        to all views), or None."""
        return None if self.calibration is None else self.calibration.warm


@dataclass(frozen=True)
class ModelSelection:
    """The choice of :func:`select_model`.

    Attributes
    ----------
    candidates : :class:`ModelEvidence` per (model, board) judged: the lens models with the
        board they were compared on, simplest first, then the other boards with the chosen
        lens
    chosen : the lens model chosen
    reason : why, in one sentence computed from the numbers
    folds : number of folds
    warnings : coefficients of the chosen model that strain
    fits : per (model, board), (the fit to every view, [the fit without each fold]) (None
        where a fit failed); not stored in files: the jackknife of the projection uses them
    board : the board model chosen (``""``: not chosen here)
    board_reason : why
    requested : ``auto``, or the lens model named (its folds then judged the board only)
    calibrations : per (model, board), the fit to every view (a whole calibration with every
        bias-free round: the final one of the chosen pair); not stored in files
    """

    candidates: list[ModelEvidence]
    chosen: str
    reason: str
    folds: int
    warnings: list[str] = field(default_factory=list)
    fits: dict = field(default_factory=dict, repr=False, compare=False)
    board: str = ""
    board_reason: str = ""
    requested: str = "auto"
    calibrations: dict = field(default_factory=dict, repr=False, compare=False)

    def warm_start(self, model: str, board: str):
        """The fit to every view of ``model`` on ``board`` as a
        :class:`~circlecal.calibration.mono.WarmStart` (a final fit starts there), or None
        where it was not fitted or failed."""
        cal = self.calibrations.get((model, board))
        return None if cal is None else cal.warm

    def chosen_fits(self):
        """(full fit, [fold fits]) cameras of the chosen model and board, or None."""
        return self.fits.get((self.chosen, self.board))

    def table(self) -> str:
        """The comparison as text, one (model, board) per line."""
        lines = [f"{'model':<10} {'board':<6} {'fit RMS px':>11} {'held-out px':>12} "
                 f"{'+- se':>8} {'fold spread px':>15}"]
        for e in self.candidates:
            chosen = e.model == self.chosen and (e.board == self.board or not self.board)
            mark = "  <- chosen" if chosen else ""
            head = f"{e.model:<10} {e.board or '-':<6} {e.fit_rms_px:11.4f}"
            if not np.isfinite(e.fit_rms_px):
                lines.append(f"{e.model:<10} {e.board or '-':<6}   not determined: its fit to "
                             "all views failed" + (f" ({e.error})" if e.error else ""))
            elif not e.judged:
                lines.append(f"{head}   not judged on folds: its fit is over {PRUNE_RATIO:g}x "
                             "the best fit")
            elif e.failed_folds:
                lines.append(f"{head}   not determined: failed in {e.failed_folds} of "
                             f"{self.folds} folds" + (f" ({e.error})" if e.error else ""))
            elif not e.invertible:
                lines.append(f"{head}   not invertible at some of the views' edge points: its "
                             "fit folds over there")
            else:
                lines.append(f"{head} {e.heldout_rms_px:12.4f} {e.heldout_se_px:8.4f} "
                             f"{e.fold_spread_px:15.4f}{mark}")
        return "\n".join(lines)

    def to_document(self) -> dict:
        """The ``model_selection`` entry of CAMERA.json (null where a model has no number)."""
        def finite(v):
            return None if isinstance(v, float) and not np.isfinite(v) else v

        doc = {"requested": self.requested, "chosen": self.chosen, "reason": self.reason,
               "folds": self.folds, "warnings": list(self.warnings),
               "candidates": [{k: finite(v) for k, v in e.__dict__.items()}
                              for e in self.candidates]}
        if self.board:
            doc["board"] = self.board
            doc["board_reason"] = self.board_reason
        return doc


def one_standard_error_choice(evidence: list[ModelEvidence], what: str = "lens model"
                              ) -> tuple[ModelEvidence, str]:
    """The simplest candidate within one standard error of the best held-out error, and why.

    >>> ev = [ModelEvidence("pinhole", 1.0, 0.9, 0.02, 0.1),
    ...       ModelEvidence("radial2", 0.1, 0.105, 0.01, 0.01),
    ...       ModelEvidence("brown5", 0.09, 0.100, 0.01, 0.02)]
    >>> one_standard_error_choice(ev)[0].model
    'radial2'

    A model as good on the views but whose fold fits disagree elsewhere is passed over:

    >>> ev = [ModelEvidence("fisheye", 0.1, 0.100, 0.01, 0.21),
    ...       ModelEvidence("brown5", 0.1, 0.100, 0.01, 0.04)]
    >>> one_standard_error_choice(ev)[0].model
    'brown5'

    A model whose fit folds over at some of the views' edge points is never chosen (here it
    would be: as good, and steadier):

    >>> ev = [ModelEvidence("brown5", 0.1, 0.101, 0.01, 0.50),
    ...       ModelEvidence("rational8", 0.1, 0.100, 0.01, 0.10, invertible=False)]
    >>> one_standard_error_choice(ev)[0].model
    'brown5'

    With none usable, the error names each candidate's failure:

    >>> try:
    ...     one_standard_error_choice([ModelEvidence("brown5", 0.1, np.nan, np.nan, np.nan,
    ...                                              5, error="diverged")])
    ... except InputError as exc:
    ...     print(str(exc).split(": ", 1)[1])
    brown5: failed in 5 folds (diverged)
    """
    usable = [e for e in evidence if e.usable]
    if not usable:
        raise InputError(f"no {what} could be fitted to every fold of these views: "
                         + "; ".join(_failure(e) for e in evidence))
    best = min(usable, key=lambda e: e.heldout_rms_px)
    limit = best.heldout_rms_px + best.heldout_se_px
    within = [e for e in usable if e.heldout_rms_px <= limit]
    # candidates that predict the views equally well may still disagree where the views are
    # not: one whose fold fits spread over SPREAD_RATIO times the steadiest one's is not
    # pinned down by these views (mrcal's projection difference), and is passed over
    spreads = [e.fold_spread_px for e in within if np.isfinite(e.fold_spread_px)]
    steady = min(spreads) if spreads else np.nan
    unsteady = [e for e in within if np.isfinite(steady) and
                not e.fold_spread_px <= SPREAD_RATIO * steady]
    chosen = next(e for e in within if e not in unsteady)
    name = chosen.board if what == "board model" else chosen.model
    best_name = best.board if what == "board model" else best.model
    if chosen is best:
        reason = (f"{name} predicts left-out views best ({best.heldout_rms_px:.4f} px "
                  f"+- {best.heldout_se_px:.4f})")
    else:
        reason = (f"{name} is the simplest {what} within one standard error of the best "
                  f"held-out error ({chosen.heldout_rms_px:.4f} px against {best_name}'s "
                  f"{best.heldout_rms_px:.4f} +- {best.heldout_se_px:.4f} px)")
    skipped = within[:within.index(chosen)]
    if skipped:
        reason += ("; passed over: " + ", ".join(
            f"{e.label} (its fold fits spread {e.fold_spread_px:.3f} px, over "
            f"{SPREAD_RATIO:g}x the steadiest {steady:.3f} px)" for e in skipped))
    return chosen, reason


def _failure(e: ModelEvidence) -> str:
    """One candidate's failure, for the error when none could be chosen."""
    if not e.invertible:
        return f"{e.label}: not invertible at some of the views' edge points"
    if not np.isfinite(e.fit_rms_px):
        return f"{e.label}: its fit to all views failed" + (f" ({e.error})" if e.error else "")
    return f"{e.label}: failed in {e.failed_folds} folds" + (f" ({e.error})" if e.error else "")


def straining_warnings(camera: CameraModel, std: dict[str, float]) -> list[str]:
    """Coefficients that strain: a standard deviation larger than the value, or high-order
    radial terms (k2, k3) both large (> 1) and of opposite signs, which cancel each other over
    the image and extrapolate badly beyond the views.

    >>> cam = CameraModel(640, 480, 500.0, 500.0, 320.0, 240.0,
    ...                   dist=[-0.3, -1.4, 0, 0, 3.5])
    >>> straining_warnings(cam, {"k1": 0.01, "k2": 0.1, "k3": 0.2})[0][:30]
    'k2 = -1.4 and k3 = 3.5 are lar'
    """
    out = []
    names = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
    values = dict(zip(names, camera.dist))
    k2, k3 = values["k2"], values["k3"]
    if abs(k2) > 1 and abs(k3) > 1 and np.sign(k2) != np.sign(k3):
        out.append(f"k2 = {k2:.3g} and k3 = {k3:.3g} are large and of opposite signs: the "
                   "polynomial strains (a rational model may fit with less)")
    # a rational model's denominator is held near zero by its prior where the views do not
    # determine it (circlecal.calibration.mono.DENOMINATOR_PRIOR_PX): its sigma is then the
    # prior's, by design, and says nothing about a strain
    held = ("k4", "k5", "k6") if camera.model == "rational8" else ()
    for n in names:
        sd = std.get(n)
        if n not in held and sd is not None and values[n] != 0 and sd > abs(values[n]):
            out.append(f"{n} = {values[n]:.3g} has a standard deviation of {sd:.3g}: the "
                       "views do not determine it (fix it, or use a simpler model)")
    return out


def board_candidates(requested: str, views: int, seen=None) -> tuple[tuple[str, ...], str]:
    """The board models to judge for ``requested`` (``auto``: flat, warp and free as the
    views allow) with this many views, and the one the lens models are compared on. Given
    the views themselves (``seen``), ``auto`` leaves out a model whose heights the target's
    circles cannot determine (:func:`~circlecal.calibration.board.heights_determined`).

    >>> board_candidates("auto", 12)
    (('flat', 'warp', 'free'), 'free')
    >>> board_candidates("auto", 7)
    (('flat', 'warp'), 'warp')
    >>> board_candidates("free", 5)
    (('free',), 'free')
    """
    from .board import MIN_WARP_VIEWS, resolve_board

    if requested != "auto":
        return (resolve_board(requested, views),), resolve_board(requested, views)
    if views >= MIN_FREE_VIEWS:
        models = BOARD_CANDIDATES
    elif views >= MIN_WARP_VIEWS:
        models = ("flat", "warp")
    else:
        models = ("flat",)
    if seen is not None:
        from .board import basis_for_views, heights_determined

        models = tuple(m for m in models if m == "flat" or
                       heights_determined(basis_for_views(m, seen)))
    return models, models[-1]


def _heldout_rms(camera: CameraModel, view, exact: bool, board, pose=None) -> float:
    """Reprojection RMS (px) of a view not used in the fit: its pose from its own centres
    (or refined from ``pose``, ``(rvec, tvec)``, e.g. the fit to all views' pose of it),
    then its bias-free centres under this camera and board and the pose again. Circles the
    fit's board does not cover (never seen in its views) stay on the nominal plane."""
    from ..rotations import rotation_matrix, rotation_vector
    from .mono import _start_centers
    from .observations import bias_free_centers
    from .pose import refine_pose, solve_pose

    points, normals = view.object_points, None
    if board is not None and board.basis.size:
        known = [i in board.basis.ids for i in view.ids]
        rows = [board.basis.ids.index(i) if k else 0 for i, k in zip(view.ids, known)]
        z = np.where(known, board.heights_mm[rows], 0.0)
        points = view.object_points + np.column_stack([np.zeros((len(z), 2)), z])
        normals = np.where(np.array(known)[:, None],
                           board.basis.normals(board.parameters, rows), [0.0, 0.0, 1.0])
    try:
        if pose is not None and exact:
            # the bias-free centres under this camera at the start pose, and the pose
            # refined from them
            R0, t0 = rotation_matrix(pose[0]), np.asarray(pose[1], float)
            obs, _ = bias_free_centers(camera, np.asarray(pose[0], float)[None], t0[None],
                                       [view.edge_points], [view.edge_weights], None,
                                       None if normals is None else [normals])
            return float(refine_pose(camera, points, obs[0], R0, t0).rms_px)
        est = solve_pose(camera, points, _start_centers(view, "exact"))
        if exact:
            obs, _ = bias_free_centers(camera, rotation_vector(est.R)[None], est.t[None],
                                       [view.edge_points], [view.edge_weights], None,
                                       None if normals is None else [normals])
            est = solve_pose(camera, points, obs[0])
    except (InputError, np.linalg.LinAlgError):
        return np.nan
    return float(est.rms_px)


def _fold_task(task) -> FitResult:
    """One model fitted to some views (from a warm start, if given): the left-out views'
    RMS, the fitted camera, the fit's own RMS and its final state."""
    from .mono import calibrate

    train, test, width, height, options, start, test_poses = task
    try:
        cal = calibrate(train, width, height, options, start=start)
    except (InputError, np.linalg.LinAlgError) as exc:
        return FitResult(None, np.nan, [np.nan] * len(test), str(exc))
    exact = options.centers == "exact"
    poses = test_poses or [None] * len(test)
    return FitResult(cal.camera, cal.rms_px,
                     [_heldout_rms(cal.camera, v, exact, cal.board, p)
                      for v, p in zip(test, poses)],
                     calibration=None if test else cal)


def select_model(views: list, width: int, height: int, options, candidates=CANDIDATES,
                 folds: int = 5, jobs: int | None = None, progress=None) -> ModelSelection:
    """Choose the lens model (and, with ``options.board == "auto"``, the board model) by
    held-out evidence (see the module's description).

    Parameters
    ----------
    views : the detected views (at least :data:`MIN_VIEWS`)
    width, height : image size, px
    options : :class:`~circlecal.calibration.mono.CalibrationOptions`; its ``model`` is
        replaced by each candidate in turn
    candidates : model names, simplest first
    folds : number of folds (at most the number of views)
    jobs : worker processes for the fold fits (default all cores)

    Raises
    ------
    InputError with fewer than :data:`MIN_VIEWS` views (held-out evidence needs views to
    leave out), or when no candidate can be fitted to every fold (naming each failure).
    """
    return select_models([(views, width, height)], options, candidates, folds, jobs,
                         progress)[0]


class _Judge:
    """The fits of a selection over several cameras, keyed (camera, model, board, fold);
    fold None is the fit to all views. Every stage's fits of all cameras share the worker
    processes."""

    def __init__(self, cameras, options, folds, jobs, progress):
        self.cameras, self.options, self.jobs, self.progress = cameras, options, jobs, progress
        self.F = [int(min(folds, len(views))) for views, _, _ in cameras]
        self.groups = [[[k for k in range(len(views)) if k % f_ == f] for f in range(f_)]
                       for (views, _, _), f_ in zip(cameras, self.F)]
        self.results: dict = {}
        self.done = 0.0
        self.base = None
        self.candidates: tuple = ()
        self.lens_board: list = []

    def options_for(self, model, board, full: bool = False):
        # a fit to all views is the final calibration of its model and board (it runs every
        # bias-free round); the fold fits compare models, so each stops earlier: the
        # bias-free rounds stop once the observations move by under FOLD_TOL_PX, far under
        # the held-out differences
        if full:
            return replace(self.options.for_model(model), board=board)
        return replace(self.options.for_model(model), board=board,
                       max_rounds=min(self.options.max_rounds, FOLD_ROUNDS),
                       tol_px=max(self.options.tol_px, FOLD_TOL_PX))

    def task(self, key):
        c, m, b, f = key
        views, width, height = self.cameras[c]
        # the first fit (the base model's, or the one model named) on the board the lenses
        # are compared on is most often the final calibration: it runs every bias-free round
        first = self.base or (self.candidates[0] if len(self.candidates) == 1 else None)
        opts = self.options_for(m, b, full=f is None and m == first and b == self.lens_board[c])
        if f is None:
            # every lens model from the base model fitted to the same views on the same board
            # (its poses and bias-free centres; a rational model brings its denominator in
            # from there), and a board model from the chosen lens on another board
            start = None
            for k in [(c, self.base, b, None), *[(c, m, bb, None) for bb in BOARD_CANDIDATES]]:
                r = self.results.get(k)
                if k[1] is not None and r is not None and r.warm is not None and k != key:
                    start = r.warm
                    break
            return [*views], [], width, height, opts, start, None
        out = self.groups[c][f]
        full = self.results.get((c, m, b, None))
        keep = [k for k in range(len(views)) if k not in out]
        warm = None if full is None else full.warm
        start = None if warm is None else warm.subset(keep)
        # the left-out views' poses of the fit to all views start their own (a start only:
        # each is solved again under the fold's camera)
        poses = None if warm is None else [(warm.rvecs[k], warm.tvecs[k]) for k in out]
        return ([views[k] for k in keep], [views[k] for k in out], width, height, opts, start,
                poses)

    def run(self, keys, share=0.25):
        from ..parallel import parallel_map

        # the fits to all views first: they run longest (every bias-free round), and the
        # folds then fill the cores to the end instead of waiting behind them
        keys = sorted((k for k in keys if k not in self.results), key=lambda k: k[3] is not None)
        if not keys:
            return
        start, self.done = self.done, min(0.95, self.done + share)
        report = None if self.progress is None else \
            (lambda label, fraction: self.progress(label, start + (self.done - start)
                                                   * fraction))
        steps = [(f"camera {c}, " if len(self.cameras) > 1 else "") +
                 f"model {m}, board {b}" + (f", fold {f}" if f is not None else "")
                 for c, m, b, f in keys]
        got = parallel_map(_fold_task, [self.task(k) for k in keys], self.jobs, report, steps,
                           preload=["circlecal.calibration.selection", "circlecal.calibration.mono",
                                    "circlecal.calibration.pose", "circlecal.sampson"])
        self.results.update(zip(keys, got))

    def folds_of(self, c, models, board):
        """The fold fits of these models on this board (none where the fit to all views
        failed: the candidate has failed)."""
        return [(c, m, board, f) for m in models for f in range(self.F[c])
                if self.results[c, m, board, None].camera is not None]

    def evidence(self, c, model, board, judged=True) -> ModelEvidence:
        """One candidate's evidence from its fits."""
        from .mono import model_difference, pixel_grid

        views, width, height = self.cameras[c]
        full = self.results[c, model, board, None]
        if not judged:
            return ModelEvidence(model, float(full.rms_px), np.nan, np.nan, np.nan,
                                 judged=False, board=board, error=full.error)
        if full.camera is None:
            return ModelEvidence(model, np.nan, np.nan, np.nan, np.nan, self.F[c], True, True,
                                 board, full.error)
        grid = pixel_grid(width, height, 8, 6)
        errs, spread, failed, error = [], [], 0, ""
        for f in range(self.F[c]):
            r = self.results[c, model, board, f]
            errs += r.heldout_px
            bad = r.camera is None or not np.all(np.isfinite(r.heldout_px))
            failed += int(bad)
            if bad and not error:
                error = r.error or "a left-out view could not be predicted"
            if r.camera is not None:
                spread.append(np.nanmean(model_difference(full.camera, r.camera, grid, True)
                                         ** 2))
        e = np.array(errs, float)
        ok = np.isfinite(e)
        held = float(np.mean(e)) if ok.all() else np.nan
        se = float(np.std(e, ddof=1) / np.sqrt(len(e))) if ok.all() and len(e) > 1 else np.nan
        return ModelEvidence(model, float(full.rms_px), held, se,
                             float(np.sqrt(np.mean(spread))) if spread else np.nan, failed,
                             invertible=_inverts(full.camera, views), board=board,
                             error=error)

    def fits(self, c, model, board):
        full = self.results.get((c, model, board, None))
        if full is None:
            return None
        return full.camera, [self.results[c, model, board, f].camera
                             if (c, model, board, f) in self.results else None
                             for f in range(self.F[c])]


def select_models(cameras: list[tuple], options, candidates=CANDIDATES, folds: int = 5,
                  jobs: int | None = None, progress=None,
                  labels: list[str] | None = None, shared_board: bool = False
                  ) -> list[ModelSelection]:
    """:func:`select_model` for several cameras at once, each ``(views, width, height)``:
    every stage's fits of all cameras share the worker processes (a rig's cameras keep the
    cores full to the end of each stage). ``labels`` prefix each camera's errors.

    ``shared_board``: the cameras see one board (a rig), so one board model is chosen from
    all their evidence: the simplest whose held-out error, averaged over the cameras, is
    within one standard error of the best.
    """
    def refuse(c, message):
        raise InputError(message if labels is None else f"{labels[c]}: {message}")

    for c, (views, _, _) in enumerate(cameras):
        if len(views) < MIN_VIEWS:
            refuse(c, f"--model auto needs at least {MIN_VIEWS} views to judge models on views "
                      f"they were not fitted to ({len(views)} given); name a model")
    # a candidate whose free parameters are an earlier one's (radial2 with k1, k2 fixed is
    # the pinhole) is that candidate again: judged once
    kept, same, seen = [], [], {}
    for m in candidates:
        names = options.for_model(m).free_names()
        key = (names, m == "fisheye" and any(n.startswith("k") for n in names))
        if key in seen:
            same.append(f"{m} (with these fixed parameters, the {seen[key]} model)")
        else:
            seen[key] = m
            kept.append(m)
    candidates = tuple(kept)
    judge = _Judge(cameras, options, folds, jobs, progress)
    C = range(len(cameras))
    boards = [board_candidates(options.board, len(cameras[c][0]), cameras[c][0]) for c in C]
    if shared_board:  # the cameras' common choices: those the fewest views allow
        fewest = min(C, key=lambda c: len(boards[c][0]))
        boards = [boards[fewest]] * len(cameras)
    lens_board = [b0 for _, b0 in boards]

    # 1. the base model's fit to all views on the board the lenses are compared on; then
    # every other candidate's from it, beside the base's folds (and, with one lens model
    # named, the other boards' fits to all views)
    known = len(candidates) == 1
    judge.base = BASE if BASE in candidates and not known else None
    judge.candidates, judge.lens_board = candidates, lens_board
    others = [[b for b in boards[c][0] if b != lens_board[c]] for c in C]
    first = [judge.base] if judge.base else list(candidates)
    judge.run([(c, m, lens_board[c], None) for c in C for m in first], 0.15)
    judge.run([(c, m, lens_board[c], None) for c in C for m in candidates if m not in first] +
              [k for c in C for k in judge.folds_of(c, [judge.base] if judge.base else
                                                    list(candidates) if known else [],
                                                    lens_board[c])] +
              ([(c, candidates[0], b, None) for c in C for b in others[c]] if known else []),
              0.35)

    def pruned_by(c, models):
        fits = {m: judge.results[c, m, lens_board[c], None].rms_px for m in models}
        best_fit = min((r for r in fits.values() if np.isfinite(r)), default=np.nan)
        return [m for m in models if np.isfinite(best_fit) and fits[m] > PRUNE_RATIO * best_fit]

    fit_rms = [{m: judge.results[c, m, lens_board[c], None].rms_px for m in candidates}
               for c in C]
    pruned = [[m for m in pruned_by(c, candidates) if
               not all((c, m, lens_board[c], f) in judge.results for f in range(judge.F[c]))]
              for c in C]
    judge.run([k for c in C for k in judge.folds_of(
        c, [m for m in candidates if m not in pruned[c]], lens_board[c])], 0.25)

    def lens_evidence(c, unjudged):
        return [judge.evidence(c, m, lens_board[c], m not in unjudged) for m in candidates]

    # 2. the premise of pruning: a pruned model's held-out error would be at least its fit
    # RMS, so above the limit of the one-standard-error rule; where it is not clearly, or
    # where no judged model could be fitted to every fold, judge the pruned ones after all
    extra = []
    for c in C:
        evidence = lens_evidence(c, pruned[c])
        judged = [e for e in evidence if e.judged and e.usable]
        if not pruned[c]:
            extra.append([])
        elif len(judged) < sum(e.judged for e in evidence):
            extra.append(list(pruned[c]))  # a judged candidate failed: judge them all
        else:
            best = min(judged, key=lambda e: e.heldout_rms_px)
            limit = best.heldout_rms_px + best.heldout_se_px
            extra.append([m for m in pruned[c] if fit_rms[c][m] <= PRUNE_CHECK * limit])
    judge.run([k for c in C for k in judge.folds_of(c, extra[c], lens_board[c])], 0.15)

    chosen, reasons, evidences = [], [], []
    for c in C:
        kept = [m for m in pruned[c] if m not in extra[c]]
        evidence = lens_evidence(c, kept)
        try:
            pick, reason = one_standard_error_choice(evidence)
        except InputError as exc:
            refuse(c, str(exc))
        if kept:
            reason += (f"; not judged on folds, their fits to all views over {PRUNE_RATIO:g}x "
                       "the best fit: " + ", ".join(f"{m} ({fit_rms[c][m]:.4f} px)"
                                                   for m in kept))
        if same:
            reason += "; not judged again: " + ", ".join(same)
        folded = [e.model for e in evidence if not e.invertible]
        if folded:
            reason += ("; not invertible at some of the views' edge points (the fit folds over "
                       "there): " + ", ".join(folded))
        chosen.append(pick.model)
        reasons.append(reason)
        evidences.append(evidence)

    # 3. the board models with the chosen lens, pruned as the lens models are: a board whose
    # fit to all views is over PRUNE_RATIO times the best board's cannot predict left-out
    # views within a standard error of it (a per-circle print pattern that warp and flat
    # leave out: their fits alone show it), unless its fit comes within PRUNE_CHECK times
    # the limit
    judge.run([(c, chosen[c], b, None) for c in C for b in others[c]], 0.1)

    def board_fit(c, b):
        return judge.results[c, chosen[c], b, None].rms_px

    lost = []
    for c in C:
        best_fit = min((board_fit(c, b) for b in boards[c][0] if np.isfinite(board_fit(c, b))),
                       default=np.nan)
        best = judge.evidence(c, chosen[c], lens_board[c])
        limit = best.heldout_rms_px + best.heldout_se_px if best.usable else np.inf
        lost.append([b for b in others[c] if np.isfinite(best_fit) and
                     board_fit(c, b) > PRUNE_RATIO * best_fit and
                     board_fit(c, b) > PRUNE_CHECK * limit])
    judge.run([k for c in C for b in others[c] if b not in lost[c]
               for k in judge.folds_of(c, [chosen[c]], b)], 0.15)
    board_evidence = [[judge.evidence(c, chosen[c], b, b not in lost[c])
                       for b in boards[c][0]] for c in C]
    board_pick = _choose_boards(board_evidence, shared_board, boards, refuse, options.board)
    out = []
    for c in C:
        b, b_reason = board_pick[c]
        if options.board == "auto" and "free" not in boards[c][0]:
            b_reason += (f"; free (one height per circle) not judged: it needs {MIN_FREE_VIEWS} "
                         f"views, {len(cameras[c][0])} given")
        if lost[c]:
            b_reason += (f"; not judged on folds, their fits to all views over "
                         f"{PRUNE_RATIO:g}x the best board's: " +
                         ", ".join(f"{x} ({board_fit(c, x):.4f} px)" for x in lost[c]))
        fits = {(m, bb): judge.fits(c, m, bb) for (cc, m, bb, f) in judge.results
                if cc == c and f is None}
        table = evidences[c] + [e for e in board_evidence[c] if e.board != lens_board[c]]
        cals = {(m, bb): judge.results[c, m, bb, None].calibration for (cc, m, bb, f) in
                judge.results if cc == c and f is None}
        out.append(ModelSelection(table, chosen[c], reasons[c], judge.F[c], fits=fits, board=b,
                                  board_reason=b_reason, calibrations=cals))
    return out


def _choose_boards(board_evidence, shared: bool, boards, refuse, requested: str
                   ) -> list[tuple[str, str]]:
    """Each camera's board model and why (one for all when ``shared``)."""
    C = range(len(board_evidence))
    if not shared or len(board_evidence) == 1:
        out = []
        for c in C:
            if len(boards[c][0]) == 1:
                out.append((boards[c][0][0], _only_board(boards[c][0][0], requested)))
                continue
            try:
                pick, reason = one_standard_error_choice(board_evidence[c], "board model")
            except InputError as exc:
                refuse(c, str(exc))
            out.append((pick.board, reason))
        return out
    names = boards[0][0]
    if len(names) == 1:
        return [(names[0], _only_board(names[0], requested))] * len(board_evidence)
    # the cameras' mean held-out error per board, its standard error from theirs
    pooled = []
    for k, b in enumerate(names):
        ev = [board_evidence[c][k] for c in C]
        ok = all(e.usable for e in ev)
        held = float(np.mean([e.heldout_rms_px for e in ev])) if ok else np.nan
        se = float(np.sqrt(np.sum([e.heldout_se_px ** 2 for e in ev])) / len(ev)) \
            if ok else np.nan
        spread = float(np.max([e.fold_spread_px for e in ev])) if ok else np.nan
        pooled.append(ModelEvidence("rig", np.nan, held, se, spread, 0 if ok else 1,
                                    board=b, error="" if ok else "a camera failed"))
    try:
        pick, reason = one_standard_error_choice(pooled, "board model")
    except InputError as exc:
        refuse(0, str(exc))
    reason += " (the held-out errors averaged over the cameras, which see one board)"
    return [(pick.board, reason)] * len(board_evidence)


def _only_board(board: str, requested: str) -> str:
    """Why the one board model judged is the board: as requested, or too few views."""
    if requested == "auto":
        return "flat: too few views to judge a board warp on folds"
    return f"{board}: as requested"


def shared_model(selections: list[ModelSelection]) -> tuple[str | None, str]:
    """The one lens model for cameras of one rig whose evidence does not separate it from
    their own choices, and why; ``(None, "")`` where the cameras' choices agree or no model
    is within one standard error of every camera's best.

    A camera's acceptable models are those within one standard error of its best held-out
    error (and invertible, judged on every fold); the shared model is the simplest model
    acceptable to every camera.

    >>> ev = lambda m, h: ModelEvidence(m, h, h, 0.01, 0.01)
    >>> left = ModelSelection([ev("radial2", 0.100), ev("brown5", 0.095)], "radial2", "", 5)
    >>> right = ModelSelection([ev("radial2", 0.130), ev("brown5", 0.100)], "brown5", "", 5)
    >>> shared_model([left, right])[0]
    'brown5'
    """
    if len({s.chosen for s in selections}) <= 1:
        return None, ""
    acceptable = []
    for s in selections:
        lens = [e for e in s.candidates if e.usable and (not s.board or
                                                         e.board == s.candidates[0].board)]
        if not lens:
            return None, ""
        best = min(lens, key=lambda e: e.heldout_rms_px)
        limit = best.heldout_rms_px + best.heldout_se_px
        acceptable.append([e.model for e in lens if e.heldout_rms_px <= limit])
    order = [m for m in CANDIDATES if all(m in a for a in acceptable)]
    if not order:
        return None, ""
    m = order[0]
    own = ", ".join(s.chosen for s in selections)
    return m, (f"the cameras chose {own}, but {m} is within one standard error of every "
               f"camera's best held-out error: the rig uses {m} for all of them")


def _inverts(camera: CameraModel | None, views) -> bool:
    """Whether a fitted camera undistorts every edge point of the views (see
    :attr:`ModelEvidence.invertible`)."""
    from ..camera import undistort

    if camera is None:
        return True
    # each view's outermost edge points (the vertices of their convex hull: where the lens
    # map is stretched most, and past which a fold would first be met) and every
    # INVERT_SAMPLE-th of the rest
    picked = []
    for v in views:
        pts = np.vstack(v.edge_points).astype(float)
        hull = cv2.convexHull(pts.astype(np.float32), returnPoints=False).ravel()
        picked.append(pts[np.union1d(hull, np.arange(0, len(pts), INVERT_SAMPLE))])
    return bool(undistort(camera, np.vstack(picked))[1].all())


#: Every this many edge points (besides the outermost) are undistorted by :func:`_inverts`.
INVERT_SAMPLE = 16
