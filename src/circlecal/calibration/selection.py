"""The lens model chosen by held-out evidence (``--model auto``).

A richer lens model always fits the views it was fitted to at least as well, so the RMS of the
fit cannot choose between models. Each candidate is judged instead on views it has not seen:

1. **k-fold over views**: the views are split into ``folds`` groups (view k in fold k mod F);
   each group is left out in turn, the model is fitted to the rest, and every left-out view
   is measured with the fitted camera: its own pose is solved, its bias-free centres computed
   under that camera, the pose refined, and the reprojection RMS taken. A model that fits
   noise or a straining polynomial predicts left-out views worse.
2. **Fold spread** (mrcal's projection difference): how far the fold fits' lens maps lie from
   the full fit's, after fitting the frames' rotation (px, RMS over a pixel grid). A model the
   data do not pin down moves between folds.

The simplest model whose mean held-out error is within one standard error of the best one's
is chosen (the one-standard-error rule), except one whose fold fits spread more than twice as
far as the steadiest of those models': it predicts the views as well, but the views do not
pin its lens map down (a fisheye polynomial in theta extrapolating a rational lens).
Coefficients that strain (a standard deviation larger than the value, or large high-order
terms of opposite signs) are named in warnings.

Every candidate is first fitted to all views. A fit to the views it is judged on is at least
as good as a prediction of them, so a candidate whose fit RMS is over :data:`PRUNE_RATIO`
times the best candidate's fit cannot come within a standard error of the best held-out error:
its folds are not fitted (half the work where a lens is strongly distorted). The premise is
checked after the choice: a pruned model whose fit comes within :data:`PRUNE_CHECK` times the
chosen limit is judged on its folds after all, and the choice made again.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..camera import CameraModel
from ..errors import InputError

#: Candidate models, simplest first (by their number of coefficients: 0, 2, 4, 5, 8).
CANDIDATES = ("pinhole", "radial2", "fisheye", "brown5", "rational8")
#: A model within one standard error is passed over when its fold fits spread more than this
#: many times the steadiest such model's.
SPREAD_RATIO = 2.0


#: A candidate whose fit RMS to all views exceeds this many times the best candidate's is
#: not judged on folds (see the module's description).
PRUNE_RATIO = 2.0
#: ... unless its fit RMS comes within this many times the one-standard-error limit of the
#: judged candidates' held-out errors: then its folds are fitted after all.
PRUNE_CHECK = 1.5
#: Bias-free rounds of each fold fit (the final fit of the chosen model runs them all).
FOLD_ROUNDS = 2
#: Fewest views for held-out evidence: three to fit, one to leave out.
MIN_VIEWS = 4


@dataclass(frozen=True)
class ModelEvidence:
    """One candidate's evidence.

    Attributes
    ----------
    model : the model's name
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
        own edge points (a rational model whose numerator and denominator nearly cancel
        folds over between them): no pixel there has one ray, so a pose, a bias-free centre
        or a rig cannot be computed with it, and it is not chosen
    """

    model: str
    fit_rms_px: float
    heldout_rms_px: float
    heldout_se_px: float
    fold_spread_px: float
    failed_folds: int = 0
    judged: bool = True
    invertible: bool = True


@dataclass(frozen=True)
class ModelSelection:
    """The choice of :func:`select_model`.

    Attributes
    ----------
    candidates : :class:`ModelEvidence` per model, simplest first
    chosen : the model chosen
    reason : why, in one sentence computed from the numbers
    folds : number of folds
    warnings : coefficients of the chosen model that strain
    fits : per model, (the fit to every view, [the fit without each fold]) (None where a fit
        failed); not stored in files: the jackknife of the projection uses them
    """

    candidates: list[ModelEvidence]
    chosen: str
    reason: str
    folds: int
    warnings: list[str] = field(default_factory=list)
    fits: dict = field(default_factory=dict, repr=False, compare=False)

    def table(self) -> str:
        """The comparison as text, one model per line."""
        lines = [f"{'model':<10} {'fit RMS px':>11} {'held-out px':>12} {'+- se':>8} "
                 f"{'fold spread px':>15}"]
        for e in self.candidates:
            mark = "  <- chosen" if e.model == self.chosen else ""
            if not e.judged:
                lines.append(f"{e.model:<10} {e.fit_rms_px:11.4f}   not judged on folds: its "
                             f"fit is over {PRUNE_RATIO:g}x the best fit")
                continue
            if e.failed_folds:
                lines.append(f"{e.model:<10} {e.fit_rms_px:11.4f}   not determined: failed in "
                             f"{e.failed_folds} of {self.folds} folds")
                continue
            if not e.invertible:
                lines.append(f"{e.model:<10} {e.fit_rms_px:11.4f}   not invertible at some of "
                             "the views' edge points: its fit folds over there")
                continue
            lines.append(f"{e.model:<10} {e.fit_rms_px:11.4f} {e.heldout_rms_px:12.4f} "
                         f"{e.heldout_se_px:8.4f} {e.fold_spread_px:15.4f}{mark}")
        return "\n".join(lines)

    def to_document(self) -> dict:
        """The ``model_selection`` entry of CAMERA.json (null where a model has no number)."""
        def finite(v):
            return None if isinstance(v, float) and not np.isfinite(v) else v

        return {"requested": "auto", "chosen": self.chosen, "reason": self.reason,
                "folds": self.folds, "warnings": list(self.warnings),
                "candidates": [{k: finite(v) for k, v in e.__dict__.items()}
                               for e in self.candidates]}


def one_standard_error_choice(evidence: list[ModelEvidence]) -> tuple[str, str]:
    """The simplest model within one standard error of the best held-out error, and why.

    >>> ev = [ModelEvidence("pinhole", 1.0, 0.9, 0.02, 0.1),
    ...       ModelEvidence("radial2", 0.1, 0.105, 0.01, 0.01),
    ...       ModelEvidence("brown5", 0.09, 0.100, 0.01, 0.02)]
    >>> one_standard_error_choice(ev)[0]
    'radial2'

    A model as good on the views but whose fold fits disagree elsewhere is passed over:

    >>> ev = [ModelEvidence("fisheye", 0.1, 0.100, 0.01, 0.21),
    ...       ModelEvidence("brown5", 0.1, 0.100, 0.01, 0.04)]
    >>> one_standard_error_choice(ev)[0]
    'brown5'

    A model whose fit folds over at some of the views' edge points is never chosen (here it
    would be: as good, and steadier):

    >>> ev = [ModelEvidence("brown5", 0.1, 0.101, 0.01, 0.50),
    ...       ModelEvidence("rational8", 0.1, 0.100, 0.01, 0.10, invertible=False)]
    >>> one_standard_error_choice(ev)[0]
    'brown5'
    """
    usable = [e for e in evidence if np.isfinite(e.heldout_rms_px) and e.invertible]
    if not usable:
        raise InputError("no lens model could be fitted to the folds of these views")
    best = min(usable, key=lambda e: e.heldout_rms_px)
    limit = best.heldout_rms_px + best.heldout_se_px
    within = [e for e in usable if e.heldout_rms_px <= limit]
    # models that predict the views equally well may still disagree where the views are not:
    # one whose fold fits spread over SPREAD_RATIO times the steadiest one's is not pinned
    # down by these views (mrcal's projection difference), and is passed over
    spreads = [e.fold_spread_px for e in within if np.isfinite(e.fold_spread_px)]
    steady = min(spreads) if spreads else np.nan
    unsteady = [e for e in within if np.isfinite(steady) and
                not e.fold_spread_px <= SPREAD_RATIO * steady]
    chosen = next(e for e in within if e not in unsteady)
    if chosen is best:
        reason = (f"{best.model} predicts left-out views best ({best.heldout_rms_px:.4f} px "
                  f"+- {best.heldout_se_px:.4f})")
    else:
        reason = (f"{chosen.model} is the simplest model within one standard error of the best "
                  f"held-out error ({chosen.heldout_rms_px:.4f} px against {best.model}'s "
                  f"{best.heldout_rms_px:.4f} +- {best.heldout_se_px:.4f} px)")
    # the models before the chosen one within the standard error are the unsteady ones
    skipped = within[:within.index(chosen)]
    if skipped:
        reason += ("; passed over: " + ", ".join(
            f"{e.model} (its fold fits spread {e.fold_spread_px:.3f} px, over "
            f"{SPREAD_RATIO:g}x the steadiest {steady:.3f} px)" for e in skipped))
    return chosen.model, reason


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
    for n in names:
        sd = std.get(n)
        if sd is not None and values[n] != 0 and sd > abs(values[n]):
            out.append(f"{n} = {values[n]:.3g} has a standard deviation of {sd:.3g}: the "
                       "views do not determine it (fix it, or use a simpler model)")
    return out


def _heldout_rms(camera: CameraModel, view, exact: bool) -> float:
    """Reprojection RMS (px) of a view not used in the fit: its pose from its own centres,
    then its bias-free centres under this camera and the pose again."""
    from ..rotations import rotation_vector
    from .mono import _start_centers
    from .observations import bias_free_centers
    from .pose import solve_pose

    try:
        est = solve_pose(camera, view.object_points, _start_centers(view, "exact"))
        if exact:
            obs, _ = bias_free_centers(camera, rotation_vector(est.R)[None], est.t[None],
                                       [view.edge_points], [view.edge_weights])
            est = solve_pose(camera, view.object_points, obs[0])
    except (InputError, np.linalg.LinAlgError):
        return np.nan
    return float(est.rms_px)


def _fold_task(task):
    """One model fitted without one fold: the left-out views' RMS, the fitted camera and the
    fit's own RMS (None and NaN where the fit fails)."""
    from .mono import calibrate

    train, test, width, height, options = task
    try:
        cal = calibrate(train, width, height, options)
    except (InputError, np.linalg.LinAlgError):
        return [np.nan] * len(test), None, np.nan
    exact = options.centers == "exact"
    return [_heldout_rms(cal.camera, v, exact) for v in test], cal.camera, cal.rms_px


def select_model(views: list, width: int, height: int, options, candidates=CANDIDATES,
                 folds: int = 5, jobs: int | None = None, progress=None) -> ModelSelection:
    """Choose the lens model by held-out evidence (see the module's description).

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
    InputError with fewer than :data:`MIN_VIEWS` views: held-out evidence needs views to
    leave out.
    """
    return select_models([(views, width, height)], options, candidates, folds, jobs,
                         progress)[0]


def select_models(cameras: list[tuple], options, candidates=CANDIDATES, folds: int = 5,
                  jobs: int | None = None, progress=None,
                  labels: list[str] | None = None) -> list[ModelSelection]:
    """:func:`select_model` for several cameras at once, each ``(views, width, height)``:
    every stage's fits of all cameras share the worker processes (a rig's cameras keep the
    cores full to the end of each stage). ``labels`` prefix each camera's errors."""
    from ..parallel import parallel_map

    def refuse(c, message):
        raise InputError(message if labels is None else f"{labels[c]}: {message}")

    for c, (views, _, _) in enumerate(cameras):
        if len(views) < MIN_VIEWS:
            refuse(c, f"--model auto needs at least {MIN_VIEWS} views to judge models on views "
                      f"they were not fitted to ({len(views)} given); name a model")
    F = [int(min(folds, len(views))) for views, _, _ in cameras]
    groups = [[[k for k in range(len(views)) if k % f_ == f] for f in range(f_)]
              for (views, _, _), f_ in zip(cameras, F)]

    def options_for(m):
        # the evidence compares models, so each fit stops earlier than the final one: two
        # bias-free rounds move the observations by well under the held-out differences
        return replace(options.for_model(m), max_rounds=min(options.max_rounds, FOLD_ROUNDS),
                       tol_px=max(options.tol_px, 1e-3))

    def task(c, m, f):
        views, width, height = cameras[c]
        if f is None:
            return [*views], [], width, height, options_for(m)
        out = groups[c][f]
        return ([v for k, v in enumerate(views) if k not in out], [views[k] for k in out],
                width, height, options_for(m))

    def run(keys, start, share):
        report = None if progress is None else \
            (lambda label, fraction: progress(label, start + share * fraction))
        steps = [(f"camera {c}, " if len(cameras) > 1 else "") +
                 (f"model {m}, fold {f}" if f is not None else f"model {m}")
                 for c, m, f in keys]
        return dict(zip(keys, parallel_map(_fold_task, [task(*k) for k in keys], jobs, report,
                                           steps,
                                           preload=["circlecal.calibration.selection"])))

    def folds_of(c, models):
        return [(c, m, f) for m in models for f in range(F[c])]

    # every candidate's fit to all views first; the folds of those that can compete
    results = run([(c, m, None) for c in range(len(cameras)) for m in candidates], 0.0, 0.2)
    fit_rms = [{m: results[c, m, None][2] for m in candidates} for c in range(len(cameras))]
    pruned = []
    for c in range(len(cameras)):
        best_fit = min((r for r in fit_rms[c].values() if np.isfinite(r)), default=np.nan)
        pruned.append([m for m in candidates if np.isfinite(best_fit) and
                       fit_rms[c][m] > PRUNE_RATIO * best_fit])
    results.update(run([k for c in range(len(cameras)) for k in
                        folds_of(c, [m for m in candidates if m not in pruned[c]])], 0.2, 0.8))
    # the premise of pruning: a pruned model's held-out error would be at least its fit RMS,
    # so above the limit of the one-standard-error rule; where it is not clearly, judge it
    found = [_evidence(candidates, results, c, pruned[c], F[c], *cameras[c])
             for c in range(len(cameras))]
    doubt = []
    for c, (evidence, _) in enumerate(found):
        judged = [e for e in evidence if e.judged and np.isfinite(e.heldout_rms_px)]
        if pruned[c] and judged:
            best = min(judged, key=lambda e: e.heldout_rms_px)
            limit = best.heldout_rms_px + best.heldout_se_px
            doubt.append([m for m in pruned[c] if fit_rms[c][m] <= PRUNE_CHECK * limit])
        else:
            doubt.append([])
    if any(doubt):
        results.update(run([k for c in range(len(cameras)) for k in folds_of(c, doubt[c])],
                           0.2, 0.8))
    out = []
    for c in range(len(cameras)):
        kept = [m for m in pruned[c] if m not in doubt[c]]
        # the evidence again only where doubted models were judged after all
        evidence, fits = _evidence(candidates, results, c, kept, F[c], *cameras[c]) \
            if doubt[c] else found[c]
        try:
            chosen, reason = one_standard_error_choice(evidence)
        except InputError as exc:
            refuse(c, str(exc))
        if kept:
            reason += (f"; not judged on folds, their fits to all views over {PRUNE_RATIO:g}x "
                       "the best fit: " + ", ".join(f"{m} ({fit_rms[c][m]:.4f} px)"
                                                   for m in kept))
        folded = [e.model for e in evidence if not e.invertible]
        if folded:
            reason += ("; not invertible at some of the views' edge points (the fit folds over "
                       "there): " + ", ".join(folded))
        out.append(ModelSelection(evidence, chosen, reason, F[c], fits=fits))
    return out


def _inverts(camera: CameraModel | None, views) -> bool:
    """Whether a fitted camera undistorts every edge point of the views (see
    :attr:`ModelEvidence.invertible`)."""
    from ..camera import undistort

    if camera is None:
        return True
    return bool(undistort(camera, np.vstack([p for v in views for p in v.edge_points]))[1].all())


def _evidence(candidates, results, camera, pruned, F, views, width, height):
    """One camera's :class:`ModelEvidence` per candidate from the fit results keyed
    (camera, model, fold) (fold None: the fit to all views), and the fits per model."""
    from .mono import model_difference, pixel_grid

    grid = pixel_grid(width, height, 8, 6)
    evidence, fits = [], {}
    for m in candidates:
        _, full, fit = results[camera, m, None]
        if m in pruned:
            evidence.append(ModelEvidence(m, float(fit), np.nan, np.nan, np.nan, judged=False))
            fits[m] = (full, [None] * F)
            continue
        fits[m] = (full, [results[camera, m, f][1] for f in range(F)])
        errs, spread, failed = [], [], 0
        for f in range(F):
            rms, cam, _ = results[camera, m, f]
            errs += rms
            failed += int(cam is None or not np.all(np.isfinite(rms)))
            if cam is not None and full is not None:
                spread.append(np.nanmean(model_difference(full, cam, grid, True) ** 2))
        e = np.array(errs, float)
        ok = np.isfinite(e)
        held = float(np.mean(e)) if ok.all() else np.nan
        se = float(np.std(e[ok], ddof=1) / np.sqrt(ok.sum())) if ok.sum() > 1 else np.nan
        evidence.append(ModelEvidence(m, float(fit), held, se,
                                      float(np.sqrt(np.mean(spread))) if spread else np.nan,
                                      failed, invertible=_inverts(full, views)))
    return evidence, fits

