"""The public Python API: each task in one call, images as paths or arrays.

The command line is argument parsing and printing over these functions, so a Python user and
the CLI get the same results and write the same files.

>>> import circlecal
>>> target = circlecal.load_target("cumcm2008")
>>> camera = circlecal.Camera(1024, 768, 1577.0, 1577.0, 511.5, 383.5, model="pinhole")
>>> shot = circlecal.render(target, camera, {"distance": 500, "tilt": 30}, blur=0.8,
...                         supersample=4)
>>> found = circlecal.detect(shot.image, target)
>>> found.ids
['A', 'B', 'C', 'D', 'E']
>>> truth = shot.centers_px()
>>> bool(abs(found.centers.centers - truth).max() < 0.02)
True
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .camera import MODELS, CameraModel
from .errors import InputError
from .targets import Target, load_target

Progress = Callable[[str, float], None]


def as_target(target) -> Target:
    """A :class:`Target` from itself, a built-in name, a YAML/JSON file or a dictionary."""
    if isinstance(target, Target):
        return target
    if isinstance(target, dict):
        from .targets import target_from_dict

        return target_from_dict(target)
    return load_target(target)


def as_camera(camera) -> CameraModel | None:
    """A :class:`CameraModel` from itself or a CAMERA.json path (None stays None)."""
    if camera is None or isinstance(camera, CameraModel):
        return camera
    from .io import read_camera

    return read_camera(camera)


def _image_array(image) -> np.ndarray:
    from .io import as_grey, read_image

    return as_grey(np.asarray(image)) if isinstance(image, np.ndarray) else read_image(image)


def detect(image, target, camera=None, method: str = "exact"):
    """Find the target's circles in one image and estimate the image of each centre.

    Parameters
    ----------
    image : path, or a grey (H, W) or BGR (H, W, 3) array
    target : :class:`Target`, built-in name or target file
    camera : optional :class:`CameraModel` or CAMERA.json: the edge points are undistorted
        first (the most accurate centres), and it must match the image size
    method : centre estimator: ``exact`` (default), ``conic-center``, ``tangent``,
        ``homography`` or ``pole-polar``

    Returns
    -------
    :class:`~circlecal.detection.pipeline.Detection` (ids, ellipses, centres in px)
    """
    from .detection.pipeline import detect_target

    return detect_target(_image_array(image), as_target(target), method, as_camera(camera))


@dataclass(frozen=True)
class CameraViews:
    """The detected views of one camera's images, in the input order.

    Attributes
    ----------
    views : per image, a :class:`~circlecal.calibration.mono.CalibrationView`, or None where
        the target cannot be identified
    names : the images' names
    size : (width, height), px, common to all images
    reasons : per image, why it has no view ("" where it has one)
    camera : the camera's name, when it is one of several ("" otherwise)
    """

    views: list
    names: list[str]
    size: tuple[int, int]
    reasons: list[str] = field(default_factory=list)
    camera: str = ""

    @property
    def found(self) -> list:
        return [v for v in self.views if v is not None]

    @property
    def missing(self) -> list[str]:
        return [n for n, v in zip(self.names, self.views) if v is None]

    @property
    def skipped(self) -> list:
        """A :class:`~circlecal.detection.batch.SkippedImage` per image without a view, in
        order."""
        from .detection.batch import SkippedImage

        reasons = self.reasons or [""] * len(self.views)
        return [SkippedImage(n, r or "no target in view", self.camera)
                for n, v, r in zip(self.names, self.views, reasons) if v is None]


def _as_view(item, target: Target, k: int):
    """An already detected input: a CalibrationView, an ImageDetection or a Detection, as
    (name, view or None, size, reason)."""
    from .calibration.mono import CalibrationView
    from .detection.batch import ImageDetection
    from .detection.pipeline import Detection

    if isinstance(item, CalibrationView):
        return item.name, item, item.size, ""
    if isinstance(item, ImageDetection):
        return item.name, item.view, item.size, item.reason
    if isinstance(item, Detection):
        name = f"image {k}"
        return name, CalibrationView.from_detection(name, item, target), (item.width,
                                                                          item.height), ""
    return None


def detect_views(cameras: Sequence[Sequence], target, jobs: int | None = None,
                 progress: Progress | None = None, names: Sequence[str] | None = None,
                 strict: bool = False) -> list[CameraViews]:
    """Detect the target in every image of every camera, all in one pool of worker
    processes (``jobs``, default all cores; the results do not depend on it).

    ``cameras`` holds one sequence per camera of image paths, arrays, or already detected
    views. One camera means one image size: another size is refused, naming the image and
    (given ``names``) the camera.

    An image where the target cannot be identified (absent, or refused as ambiguous) has no
    view and its reason (:attr:`CameraViews.skipped`); with ``strict`` it is an error
    ``IMAGE: reason`` instead (the first such image, camera by camera). An image that cannot
    be read, or of another size, is an error either way.
    """
    from .detection.batch import detect_images
    from .io import check_image_files

    target = as_target(target)
    known = {(c, k): _as_view(img, target, k) for c, group in enumerate(cameras)
             for k, img in enumerate(group)}
    todo = [(c, k, img) for c, group in enumerate(cameras) for k, img in enumerate(group)
            if known[c, k] is None]
    check_image_files(img for _, _, img in todo)
    found = detect_images([img for _, _, img in todo], target, jobs, progress)
    for (c, k, _), r in zip(todo, found):
        known[c, k] = (r.name, r.view, r.size, r.reason)
    out = []
    for c, group in enumerate(cameras):
        items = [known[c, k] for k in range(len(group))]
        who = f"camera {names[c]}: " if names is not None else ""
        if not items:
            raise InputError(f"{who}no images given")
        sizes = [s for _, _, s, _ in items if s is not None]
        # the size most images share is the camera's: the odd one out is named
        size = max(sizes, key=sizes.count) if sizes else None
        for name, _, s, _ in items:
            if s is not None and s != size:
                raise InputError(f"{who}{name} is {s[0]}x{s[1]} but the other images of this "
                                 f"camera are {size[0]}x{size[1]}; one camera, one image size")
        out.append(CameraViews([v for _, v, _, _ in items], [n for n, _, _, _ in items], size,
                               [r for _, _, _, r in items],
                               names[c] if names is not None else ""))
    if strict:
        for cam in out:
            if cam.skipped:
                first = cam.skipped[0]
                raise InputError(f"{first.label}: {first.reason}")
    return out


@contextmanager
def _naming_skipped(skipped: Sequence) -> Iterator[None]:
    """Add the images left out to any refusal of the calibration that follows: with too few
    views left, the images skipped are what the user must look at (named briefly, with
    their reasons)."""
    from .detection.batch import skipped_summary

    try:
        yield
    except InputError as exc:
        if not skipped:
            raise
        raise InputError(f"{exc}; {skipped_summary(skipped)}") from None


def _scaled(progress: Progress | None, start: float, share: float) -> Progress:
    if progress is None:
        return lambda label, fraction: None
    return lambda label, fraction: progress(label, start + share * fraction)


def calibrate(images: Sequence, target, *, strict: bool = False, skip_missing: bool = True,
              holdout: int = 0, cross_validate: bool = False, jobs: int | None = None,
              progress: Progress | None = None, **options):
    """Calibrate one camera from images of the target.

    Parameters
    ----------
    images : image paths or arrays (one camera, one size), or views already detected
        (:func:`detect` results, :class:`~circlecal.detection.batch.ImageDetection`)
    target : :class:`Target`, built-in name or target file
    strict : an image where the target cannot be identified (absent, only partly visible
        and ambiguous, or refused by the identification) is an error ``IMAGE: reason``; by
        default it is left out and named with its reason in ``skipped`` and
        ``skipped_reasons``, and the calibration goes on from the views that remain
    skip_missing : the former switch of that default, kept for old callers: True (now the
        default) changes nothing, False is ``strict=True``
    holdout : also refit without this many random views and record the model difference
    cross_validate : also calibrate two disjoint halves of the views (balanced in pose) with
        the chosen model and board, and compare their lens maps with the difference each
        projection sigma predicts (``cross_validation``, a
        :class:`~circlecal.calibration.crossval.CrossValidation`; at least 8 views)
    jobs : worker processes for detection (default all cores)
    progress : optional ``progress(label, fraction)``
    **options : :class:`~circlecal.calibration.mono.CalibrationOptions` fields: ``model``
        (``auto``, the default: chosen by held-out evidence among pinhole, radial2,
        fisheye, brown5 and rational8, see :mod:`circlecal.calibration.selection`; or one of
        them),
        ``fix``, ``focal``, ``principal_point``, ``centers``, ``loss``, ``outlier_sigma``, ...

    Returns
    -------
    :class:`~circlecal.calibration.mono.Calibration`, with ``save``, ``projection_std`` and
    the covariance of every free parameter.

    Raises
    ------
    InputError for an image that cannot be read or is of another size (always), an image
    where the target cannot be identified (with ``strict``), and too few views to calibrate
    from (naming the images left out and why).
    """
    from .calibration import crossval, mono

    images = list(images)
    _check_holdout(holdout, len(images))
    _check_jobs(jobs)
    target = as_target(target)
    opts, auto = _options(options)
    if not isinstance(cross_validate, bool):
        raise InputError("cross_validate must be True or False")
    [cam] = detect_views([images], target, jobs, _scaled(progress, 0.0, 0.5),
                         strict=strict or not skip_missing)
    skipped = cam.skipped
    with _naming_skipped(skipped):
        views = cam.found
        if not views:
            raise InputError("no image shows the target")
        # a view repeated (the same file twice, a board that did not move) is counted once
        dups = mono.duplicate_views(views)
        repeated = {j for j, _ in dups}
        duplicates = [(views[j].name, views[i].name) for j, i in dups]
        views = [v for k, v in enumerate(views) if k not in repeated]
        w, h = cam.size
        # (the checks that the views decide, before the calibration, not after it)
        _check_holdout(holdout, len(views))
        if cross_validate:
            crossval.check_view_count(len(views))
            crossval.check_board(opts.board, len(views))
        cal = _calibrate_views(views, w, h, opts, auto, jobs, _scaled(progress, 0.5, 0.45))[0]
        held = None
        if holdout:
            _scaled(progress, 0.95, 0.05)("leave-out refit", 0.0)
            held = mono.holdout(views, w, h, holdout, cal.options, cal)
            grid = mono.pixel_grid(w, h)
            held = held.expect(len(views), cal.projection_std(grid), "covariance")
            if cal.jackknife is not None:
                held = held.expect(len(views), cal.jackknife.std_px, "jackknife")
        checked = None
        if cross_validate:
            # each half with the model and board chosen on all views, and its own jackknife
            _scaled(progress, 0.95, 0.05)("cross-validation", 0.0)
            checked = crossval.cross_validate(
                cal, views, lambda half: _calibrate_views(half, w, h, cal.options, False, jobs,
                                                          None)[0])
    return replace(cal, target=target.name, skipped=[s.image for s in skipped],
                   skipped_reasons=skipped, holdout=held, duplicates=duplicates,
                   cross_validation=checked)


#: Fewest views a leave-K-out refit may keep: fewer do not determine a lens with distortion
#: (the halves of a cross-validation need as many).
MIN_REFIT_VIEWS = 4


def _check_holdout(holdout, images: int) -> None:
    """Refuse, before any image is read (and again once the views are known), a ``holdout``
    that is not a whole number of views from 0 (none) to as many as leave
    :data:`MIN_REFIT_VIEWS` for the refit."""
    if isinstance(holdout, bool) or not isinstance(holdout, (int, np.integer)):
        raise InputError(f"holdout must be a whole number of views, not "
                         f"{type(holdout).__name__} {str(holdout)[:20]!r}")
    if holdout and not 0 < holdout <= images - MIN_REFIT_VIEWS:
        raise InputError(f"--holdout K must leave {MIN_REFIT_VIEWS} views or more for the "
                         f"refit: 1 <= K <= {max(images - MIN_REFIT_VIEWS, 0)} with {images} "
                         f"views, not {holdout}")


def _check_jobs(jobs) -> None:
    """``jobs``: None (all cores) or a whole number of worker processes, at least 1."""
    if jobs is None:
        return
    if isinstance(jobs, bool) or not isinstance(jobs, (int, np.integer)) or jobs < 1:
        raise InputError(f"--jobs (jobs) must be a whole number of worker processes, at "
                         f"least 1, not {str(jobs)[:20]!r}")


def _fix_names(fix) -> tuple[str, ...]:
    """Parameter names to fix: a sequence of names, or one text ``"k3,p1"`` as on the
    command line (one name or several, never its characters).

    >>> _fix_names("k2"), _fix_names("k3, p1"), _fix_names(["k1"])
    (('k2',), ('k3', 'p1'), ('k1',))
    """
    if isinstance(fix, str):
        return tuple(n.strip() for n in fix.split(",") if n.strip())
    if fix is None:
        return ()
    try:
        names = tuple(fix)
    except TypeError:
        raise InputError(f"fix takes parameter names (a text or a list of texts), not "
                         f"{type(fix).__name__}") from None
    if not all(isinstance(n, str) for n in names):
        raise InputError("fix takes parameter names as texts, e.g. fix=\"k3\" or "
                         "fix=[\"k3\", \"p1\"]")
    return names


#: The types of calibration options a caller gives (others are refused in one line, not
#: carried into the arithmetic as a raw TypeError): numbers are int or float (not bool, not
#: text), switches bool, names text.
_NUMBER_OPTIONS = ("focal", "f_scale", "outlier_sigma", "tol_px")
_SWITCH_OPTIONS = ("free_skew", "tie_fxfy", "global_search")
_TEXT_OPTIONS = ("model", "centers", "loss", "board")


def _is_number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


def _check_option_types(options: dict) -> None:
    """Refuse an option of the wrong type, naming it: ``focal="700"``, ``max_rounds=2.5``,
    ``principal_point="320,240"``, ``free_skew="no"``."""
    for k in _NUMBER_OPTIONS:
        v = options.get(k)
        if v is not None and not _is_number(v):
            raise InputError(f"{k} must be a number, not {type(v).__name__} {str(v)[:20]!r}")
    for k in _SWITCH_OPTIONS:
        if k in options and not isinstance(options[k], (bool, np.bool_)):
            raise InputError(f"{k} must be True or False, not {str(options[k])[:20]!r}")
    for k in _TEXT_OPTIONS:
        if k in options and not isinstance(options[k], str):
            raise InputError(f"{k} must be a name (a text), not {str(options[k])[:20]!r}")
    mr = options.get("max_rounds")
    if mr is not None and (isinstance(mr, bool) or not isinstance(mr, (int, np.integer))):
        raise InputError(f"max_rounds must be a whole number, not {str(mr)[:20]!r}")
    pp = options.get("principal_point")
    if pp is not None:
        if isinstance(pp, str) or not hasattr(pp, "__len__") or len(pp) != 2 or \
                not all(_is_number(v) for v in pp):
            raise InputError(f"principal_point must be two numbers (cx, cy), not "
                             f"{str(pp)[:30]!r}")
        options["principal_point"] = (float(pp[0]), float(pp[1]))


def _options(options: dict):
    """CalibrationOptions from keyword options, validated before any work; ``model="auto"``
    (the default) is validated with the richest model and chosen later."""
    from .calibration.mono import CalibrationOptions

    options = dict(options)
    _check_option_types(options)
    if "fix" in options:
        options["fix"] = _fix_names(options["fix"])
    auto = options.get("model", "auto") == "auto"
    if auto:
        options["model"] = "rational8"
    try:
        opts = CalibrationOptions(**options)
    except TypeError as exc:
        raise InputError(f"unknown calibration option: {exc}") from None
    opts.free_names()  # refuse bad options before the slow part
    return opts, auto


def _calibrate_views(views, width, height, opts, auto: bool, jobs, progress,
                     jackknife: bool = True):
    """One camera from its views: the named model, or the one chosen by held-out evidence;
    with the warnings of coefficients that strain, and (``jackknife``) the jackknife of the
    projection (from the folds of the choice, or for a named model its own fold fits). The
    board model ``auto`` is chosen by the same folds where there are enough views."""
    from .calibration import mono

    opts, selection, folds, start, why = _chosen_model(views, width, height, opts, auto, jobs,
                                                       _scaled(progress, 0.0, 0.8), jackknife)
    # the selection's fit to all views of the chosen model and board is the calibration
    # (it ran every bias-free round with these options); else it is fitted here
    cal = None if selection is None else \
        selection.calibrations.get((selection.chosen, selection.board))
    if cal is None or cal.options != opts:
        cal = mono.calibrate(views, width, height, opts, _scaled(progress, 0.8, 0.2),
                             start=start)
    return _with_evidence(cal, views, selection, folds, why if jackknife else None)


def _chosen_model(views, width, height, opts, auto: bool, jobs, progress, jackknife: bool):
    """The options of the model to fit (chosen by held-out evidence when ``auto``, its board
    too when the board is ``auto``), the selection (or None), the fold fits for the
    jackknife (or None), the fit to all views the final fit starts from (or None), and why
    there are no fold fits for the jackknife ("" where there are, or may be)."""
    from .calibration import mono
    from .calibration.selection import select_model

    selection, folds, start, why = None, None, None, ""
    if auto:
        selection = select_model(views, width, height, opts, jobs=jobs, progress=progress)
    elif jackknife and len(views) < mono.MIN_JACKKNIFE_VIEWS:
        why = f"{len(views)} views; it needs {mono.MIN_JACKKNIFE_VIEWS} or more"
    elif jackknife:
        # the named model's refits without each fold, for the jackknife of the projection
        # (and the board's choice); where the folds cannot be fitted (a model the fewer
        # views do not determine), the calibration stands without them, and says so
        try:
            selection = select_model(views, width, height, opts, candidates=(opts.model,),
                                     jobs=jobs, progress=progress)
        except InputError as exc:
            selection = None
            why = (f"{opts.model} could not be refitted without each fold of views: "
                   + " ".join(str(exc).split())[:200])
    if selection is not None:
        opts = replace(opts.for_model(selection.chosen), board=selection.board)
        folds = selection.chosen_fits()
        start = selection.warm_start(selection.chosen, selection.board)
        if not auto:
            selection = replace(selection, requested=selection.chosen)
    return opts, selection, folds, start, why


def _with_evidence(cal, views, selection, folds, why: str | None = None):
    """A calibration from ``views`` with its model selection, the warnings a user
    needs (:func:`_calibration_warnings`) and the jackknife of the fold fits (where there
    are enough). ``why`` is None where no jackknife is wanted (a rig's own calibrations:
    the rig's adjustment gives the uncertainty), else why the folds are missing ("" where
    they are not); a jackknife wanted but not run is recorded with its reason."""
    from .calibration import mono
    from .calibration.diagnostics import jackknife_warning

    jack, missing = None, ""
    if why is not None:
        missing = why or _jackknife_missing(len(views), folds)
    if why is not None and not missing:
        jack = mono.jackknife_projection(folds[0], folds[1])
    # a model named by the user is checked for the tangential pattern it may leave (one
    # chosen by held-out evidence was already compared with brown5)
    named = selection is None or selection.requested != "auto"
    warnings = _calibration_warnings(cal, views if named else None)
    if missing:
        warnings.append(jackknife_warning(missing))
    if selection is not None:
        selection = replace(selection, warnings=warnings)
    return replace(cal, model_selection=selection, warnings=warnings, jackknife=jack,
                   jackknife_missing=missing), selection


def _jackknife_missing(n_views: int, folds) -> str:
    """Why the fold fits ``folds`` ((full fit, [fit without each fold]) or None) give no
    jackknife ("" where they give one)."""
    from .calibration import mono

    if n_views < mono.MIN_JACKKNIFE_VIEWS:
        return f"{n_views} views; it needs {mono.MIN_JACKKNIFE_VIEWS} or more"
    if folds is None or folds[0] is None:
        return "the chosen model's fits of the folds are not available"
    failed = sum(c is None for c in folds[1])
    if failed:
        return f"the refit without {failed} of the {len(folds[1])} folds of views failed"
    return ""


def _calibration_warnings(cal, views=None) -> list[str]:
    """What a user needs to know of a fit beside its numbers: coefficients that strain
    (:func:`~circlecal.calibration.selection.straining_warnings`), rational coefficients
    that cancel over the views' reach, and (given the ``views`` it was fitted to) a
    tangential pattern a model without tangential terms left in its residuals
    (:mod:`circlecal.calibration.diagnostics`)."""
    from .calibration.diagnostics import observed_reach, rational_cancellation, tangential_warning
    from .calibration.selection import straining_warnings

    out = straining_warnings(cal.camera, cal.std)
    found = [rational_cancellation(cal.camera, observed_reach(cal.camera, cal.observations))]
    if views is not None:
        found.append(tangential_warning(views, *cal.camera.size, cal))
    return out + [w for w in found if w]


def _mono_task(task):
    """One camera's calibration in a worker: (views, width, height, options, progress,
    warm start) -> Calibration, or the InputError that refused it."""
    from .calibration import mono

    try:
        return mono.calibrate(*task)
    except InputError as exc:
        return exc


def _mono_free(camera: CameraModel, fix: Sequence[str], hold: bool) -> tuple[str, ...]:
    """The intrinsics a rig adjustment refines: each camera's own model decides which
    coefficients may move; ``fix`` holds some, ``hold`` all."""
    if hold:
        return ()
    return tuple(n for n in ("fx", "fy", "cx", "cy", *MODELS[camera.model]) if n not in fix)


def calibrate_rig(cameras: Sequence, target=None, *args, **options):
    """Calibrate a rig of 2 to 16 cameras: ``calibrate_rig([cam0_images, cam1_images, ...],
    target)`` (see :func:`calibrate_cameras`, returns a
    :class:`~circlecal.calibration.multirig.RigCalibration`), or the two-camera form
    ``calibrate_rig(left, right, target)`` (see :func:`calibrate_stereo`, returns a
    :class:`~circlecal.calibration.stereo.StereoResult`)."""
    if isinstance(target, (list, tuple)):  # (left images, right images, target, ...)
        return calibrate_stereo(cameras, target, *args, **options)
    if args:
        raise InputError("calibrate_rig takes the cameras' image lists and the target")
    return calibrate_cameras(cameras, target, **options)


def calibrate_stereo(left: Sequence, right: Sequence, target, *, left_camera=None,
                     right_camera=None, method: str = "joint", hold_intrinsics: bool = False,
                     model: str = "auto", fix: Sequence[str] = (), centers: str = "exact",
                     board: str = "auto", strict: bool = False, jobs: int | None = None,
                     progress: Progress | None = None):
    """Calibrate a two-camera rig (``X_right = R X_left + T``, mm) from image pairs.

    Parameters
    ----------
    left, right : the two cameras' images (paths, arrays or detected views), in pairs
    target : :class:`Target`, built-in name or target file
    left_camera, right_camera : optional :class:`CameraModel` or CAMERA.json per camera;
        a camera not given is calibrated from its own images first (``model``, ``fix``,
        ``centers``)
    method : ``joint`` (default: one bundle adjustment of both cameras and every board
        pose), ``composition`` or ``essential``
    hold_intrinsics : hold both cameras' intrinsics (else refined jointly, and their
        uncertainty enters the rig's)
    board : the board's shape model for the cameras calibrated here (``auto``, ``flat``,
        ``warp``, ``free``, see :mod:`circlecal.calibration.board`); the better determined
        of their estimates is held in the rig adjustment
    strict : an image where the target cannot be identified is an error ``IMAGE (left
        camera): reason``; by default its pair is left out and named in ``skipped`` (as
        ``left|right``) with which camera's image failed and why (``skipped_reasons``)
    jobs, progress : as :func:`calibrate`

    Returns
    -------
    :class:`~circlecal.calibration.stereo.StereoResult` (``.rig`` is the
    :class:`~circlecal.triangulate.Rig`; ``save`` writes RIG.json)
    """
    from .calibration.stereo import calibrate_rig as adjust_rig
    from .detection.batch import SkippedImage

    _check_jobs(jobs)
    left, right = list(left), list(right)
    if len(left) != len(right):
        raise InputError(f"{len(left)} left images but {len(right)} right images; give them "
                         "in pairs, in the same order")
    target = as_target(target)
    given = {"left": as_camera(left_camera), "right": as_camera(right_camera)}
    fix = _fix_names(fix)
    opts, auto = _options({"model": model, "fix": fix, "centers": centers, "board": board})
    cams = detect_views([left, right], target, jobs, _scaled(progress, 0.0, 0.5),
                        ("left", "right"), strict=strict)
    pairs, moments, skipped = _stereo_pairs(cams)
    notes = [f"skipped the pair {m}: " + "; ".join(f"{s.label}: {s.reason}" for s in skipped
                                                   if s.moment == m) for m in moments]
    with _naming_skipped(skipped):
        if not pairs:
            raise InputError("no pair of images shows the target in both cameras")
        pairs, repeated = _distinct_pairs(pairs)
        if repeated:
            notes.append("counted once (a pair repeats an earlier one): " + ", ".join(repeated))
        models, boards = _own_calibrations(["left", "right"], cams, [given["left"],
                                           given["right"]], opts, auto, jobs, progress, notes)
        models = dict(zip(("left", "right"), models))
        if given["left"] is not None and given["right"] is not None:
            _check_sides(models["left"], models["right"], pairs)
        shape = _held_board(boards, notes)
        _scaled(progress, 0.8, 0.2)("rig adjustment", 0.0)
        res = adjust_rig(models["left"], models["right"], pairs, method,
                         _mono_free(models["left"], fix, hold_intrinsics),
                         _mono_free(models["right"], fix, hold_intrinsics), centers,
                         board=shape)
    if res.mispaired:
        notes.append("left out, their relative pose disagrees with the other pairs' "
                     "(mis-paired images?): " + ", ".join(res.mispaired))
    notes += _rms_warnings(["left", "right"], [_rms(res.residuals_left),
                                               _rms(res.residuals_right)])
    # the adjustment's own skips (pairs without 4 circles common to both images) keep their
    # names, the left image's, after the pairs left out here
    few = [SkippedImage(n, "fewer than 4 circles seen in both images of its pair", moment=n)
           for n in res.skipped]
    return replace(res, target=target.name, notes=notes, skipped=[*moments, *res.skipped],
                   skipped_reasons=[*skipped, *few])


def _rms(residuals: list) -> float:
    """The RMS (px) of per-view (N, 2) residuals (NaN for none)."""
    r = [np.asarray(x, float).reshape(-1, 2) for x in residuals if len(x)]
    return float(np.sqrt(np.mean(np.sum(np.vstack(r) ** 2, axis=1)))) if r else float("nan")


def _rms_warnings(names: Sequence[str], rms_px) -> list[str]:
    """The rig notes naming a camera whose fit RMS stands out from the others'
    (:func:`~circlecal.calibration.diagnostics.rms_outliers`), each marked a warning."""
    from .calibration.diagnostics import rms_outliers

    return [f"warning: {w}" for w in rms_outliers(list(names), np.asarray(rms_px, float))]


def _stereo_pairs(cams: Sequence[CameraViews]) -> tuple[list, list[str], list]:
    """The pairs of a stereo batch whose two images both show the target, and the others.

    Parameters
    ----------
    cams : the left and right cameras' :class:`CameraViews`, image k of each a pair

    Returns
    -------
    pairs : (left view, right view) of the pairs kept
    moments : the names ``left|right`` of the pairs left out
    skipped : a :class:`~circlecal.detection.batch.SkippedImage` per image that failed
        (both of a pair where both did), with its camera, its pair's name and the reason
    """
    from .detection.batch import SkippedImage

    pairs, moments, skipped = [], [], []
    sides = [(c.camera or side, c.names, c.views, c.reasons or [""] * len(c.views))
             for side, c in zip(("left", "right"), cams)]
    for k in range(len(cams[0].views)):
        got = [(cam, names[k], views[k], why[k]) for cam, names, views, why in sides]
        if all(v is not None for _, _, v, _ in got):
            pairs.append((got[0][2], got[1][2]))
            continue
        moment = f"{got[0][1]}|{got[1][1]}"
        moments.append(moment)
        skipped += [SkippedImage(name, why or "no target in view", cam, moment)
                    for cam, name, v, why in got if v is None]
    return pairs, moments, skipped


def _own_calibrations(names, cams, given, opts, auto, jobs, progress, notes,
                      candidates=None):
    """Each camera's model: given (its size checked against its images), or calibrated from
    its own images. Returns the models and {name: BoardShape} of the calibrated ones.

    The lens models of all cameras are chosen together (their fold fits share the worker
    processes), then the cameras' own calibrations run side by side."""
    from .calibration.board import MIN_WARP_VIEWS
    from .calibration.selection import select_models, shared_model
    from .parallel import parallel_map

    for name, found, cam in zip(names, cams, given):
        if cam is not None and cam.size != found.size:
            raise InputError(f"the {name} camera file is {cam.width}x{cam.height} but its "
                             f"images are {found.size[0]}x{found.size[1]}")
        if cam is None and not found.found:
            raise InputError(f"camera {name}: no image shows the target")
    todo = [k for k, cam in enumerate(given) if cam is None]
    chosen = {k: (opts, None, None) for k in todo}  # the options, the selection, the start
    judge_board = opts.board == "auto" and all(len(cams[k].found) >= MIN_WARP_VIEWS
                                               for k in todo)
    if (auto or judge_board) and todo:
        _scaled(progress, 0.5, 0.3)("choosing the cameras' lens models" if auto else
                                    "choosing the board model", 0.0)
        # one board for all the cameras (they see one board), chosen from all their folds;
        # the rig's own adjustment gives its uncertainty: no jackknife of the mono fits
        selections = select_models([(cams[k].found, *cams[k].size) for k in todo], opts,
                                   candidates=_candidates(candidates) if auto else
                                   (opts.model,),
                                   jobs=jobs, progress=_scaled(progress, 0.5, 0.3),
                                   labels=[f"the {names[k]} camera's own calibration"
                                           for k in todo], shared_board=True)
        common, why = shared_model(selections) if auto else (None, "")
        if common is not None:
            notes.append(why)
        for k, sel in zip(todo, selections):
            model = common or sel.chosen
            chosen[k] = (replace(opts.for_model(model), board=sel.board),
                         sel if auto else None, sel.warm_start(model, sel.board))
        notes.append(f"board model {selections[0].board} by held-out evidence: "
                     f"{selections[0].board_reason}")
    order = list(chosen)
    cals = parallel_map(_mono_task, [(cams[k].found, *cams[k].size, chosen[k][0], None,
                                      chosen[k][2]) for k in order], jobs,
                        preload=["circlecal.calibration.mono"])
    done = {}
    for k, cal in zip(order, cals):
        if isinstance(cal, InputError):
            raise InputError(f"the {names[k]} camera's own calibration: {cal}") from None
        done[k] = _with_evidence(cal, cams[k].found, chosen[k][1], None)
    models, boards = [], {}
    for k, (name, found, cam) in enumerate(zip(names, cams, given)):
        if cam is not None:
            models.append(cam)
            continue
        cal, selection = done[k]
        models.append(cal.camera)
        if cal.board is not None:
            boards[name] = cal.board
        notes.append(f"{name} camera calibrated from its {len(found.found)} images"
                     + (f"; model {selection.chosen} by held-out evidence: {selection.reason}"
                        if selection else ""))
        if selection is not None:
            notes.append(f"{name} camera's evidence:\n" + selection.table())
        notes += [f"warning: {name} camera: {w}" for w in cal.warnings]
    return models, boards


def _candidates(models) -> tuple[str, ...]:
    """The lens models ``auto`` chooses among: ``models`` (checked, in the selection's
    simplest-first order) or all of them."""
    from .calibration.selection import CANDIDATES

    if models is None:
        return CANDIDATES
    models = (models,) if isinstance(models, str) else tuple(models)
    unknown = [m for m in models if m not in CANDIDATES]
    if unknown or not models:
        raise InputError("candidates must be lens models among " + ", ".join(CANDIDATES)
                         + (f", not {unknown[0]!r}" if unknown else ""))
    return tuple(m for m in CANDIDATES if m in models)


def _held_board(boards: dict, notes: list):
    """The best determined of the cameras' own board estimates, held in the rig adjustment."""
    if not boards:
        return None
    name = min(boards, key=lambda k: boards[k].peak_to_valley()[1])
    shape = boards[name]
    ptv, sd = shape.peak_to_valley()
    notes.append(f"board shape ({shape.model}) from the {name} camera's calibration: "
                 f"peak-to-valley {ptv:.4f} +- {sd:.4f} mm, held in the rig adjustment")
    return shape


def camera_names(cameras: Sequence) -> list[str]:
    """Names of cameras given as folders or globs: the folders' names where they are distinct
    names of the safe set (:mod:`circlecal.names`), else cam0, cam1, ..."""
    from .names import check_camera_names

    out = []
    for k, spec in enumerate(cameras):
        if isinstance(spec, (str, os.PathLike)):
            p = Path(spec)
            # a folder names its camera; so does one that does not exist (its error then
            # names the camera as the user wrote it); a file or a glob, its folder
            pattern = any(ch in p.name for ch in "*?[")
            folder = p if p.is_dir() or not (p.is_file() or pattern) else p.parent
            while folder.name and any(ch in folder.name for ch in "*?["):
                folder = folder.parent
            out.append(folder.name or f"cam{k}")
        else:
            out.append(f"cam{k}")
    try:
        return check_camera_names(out)
    except InputError:  # folders named 0, 1, ... or with dots: the names by position
        return [f"cam{k}" for k in range(len(cameras))]


def camera_position(key, names: Sequence[str]) -> int:
    """The 0-based position of a camera given by name or by 0-based position (an int).

    Raises
    ------
    InputError naming the key and the rig's cameras.
    """
    if isinstance(key, (int, np.integer)) and not isinstance(key, bool):
        if 0 <= key < len(names):
            return int(key)
        raise InputError(f"there is no camera at position {key} (0-based; the cameras: "
                         + ", ".join(names) + ")")
    if isinstance(key, str) and key in names:
        return list(names).index(key)
    raise InputError(f"no camera {str(key)[:40]!r} to give a model to (cameras: "
                     + ", ".join(names) + ")")


def image_files(spec) -> list[str]:
    """The images of one camera given as a folder (its image files, sorted by name), a glob
    pattern, or a list of paths or arrays (as given)."""
    from glob import glob

    if not isinstance(spec, (str, os.PathLike)):
        return list(spec)
    p = Path(spec)
    if p.is_dir():
        exts = {".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".pgm", ".ppm", ".webp"}
        return sorted(str(f) for f in p.iterdir() if f.suffix.lower() in exts and f.is_file())
    found = sorted(glob(str(spec)))
    return found if found else ([str(spec)] if p.exists() else [])


def _no_images(spec) -> str:
    """Why a camera's folder or glob ``spec`` gives no image, naming it."""
    p = Path(spec) if isinstance(spec, (str, os.PathLike)) else None
    if p is None:
        return "no images given"
    if p.is_dir():
        return (f"the folder {p} holds no image file (.png, .jpg, .jpeg, .tif, .tiff, .bmp, "
                ".pgm, .ppm, .webp)")
    if any(ch in str(p) for ch in "*?["):
        return f"the pattern {p} matches no file"
    return f"{p} does not exist"


def _check_distinct_cameras(names: Sequence[str], specs: Sequence, images: list[list]
                            ) -> None:
    """Refuse two cameras given the same images (the same folder twice, or two globs of one
    set of files): one camera's images cannot calibrate two cameras, and the refusal after
    the calibration ("a camera stands at another's place") would not say why."""
    def key(imgs):
        if not all(isinstance(i, (str, os.PathLike)) for i in imgs):
            return None
        return tuple(sorted(os.path.realpath(i) for i in imgs))

    seen = {}
    for name, spec, imgs in zip(names, specs, images):
        k = key(imgs)
        if k is None:
            continue
        if k in seen:
            other, other_spec = seen[k]
            where = (f"the same folder {spec}" if str(spec) == str(other_spec) else
                     f"the same images ({other_spec} and {spec})")
            raise InputError(f"cameras {other} and {name} are given {where}: give each camera "
                             "its own images")
        seen[k] = (name, spec)


def pair_moments(images: list[list], names: list[str]) -> tuple[list[str], list[list]]:
    """The moments of N cameras' image lists: images of the same file name are one moment
    (a camera may lack some); lists whose names pair nothing are paired by position, which
    needs lists of one length. Returns the moment names and (N, M) items, None where a camera
    has no image of a moment."""
    def key(item):
        return Path(item).name if isinstance(item, (str, os.PathLike)) else None

    keys = [[key(i) for i in imgs] for imgs in images]
    named = all(k is not None for ks in keys for k in ks)
    if named:
        for name, ks in zip(names, keys):
            if len(set(ks)) != len(ks):
                raise InputError(f"camera {name} has two images of one file name")
        sets = [set(ks) for ks in keys]
        if any(sets[i] & sets[j] for i in range(len(sets)) for j in range(i)):
            order = []
            for ks in keys:
                order += [k for k in ks if k not in order]
            table = [[dict(zip(ks, imgs)).get(m) for m in order]
                     for ks, imgs in zip(keys, images)]
            return order, table
    lengths = {len(imgs) for imgs in images}
    if len(lengths) != 1:
        counts = ", ".join(f"{n} {len(i)}" for n, i in zip(names, images))
        raise InputError(f"the cameras' image lists differ in length ({counts}) and no file "
                         "names are shared to pair them")
    M = lengths.pop()
    return [str(k) if not named else keys[0][k] for k in range(M)], [list(i) for i in images]


def calibrate_cameras(cameras: Sequence, target, *, names: Sequence[str] | None = None,
                      camera_models: Sequence | dict | None = None, model: str = "auto",
                      fix: Sequence[str] = (), centers: str = "exact", board: str = "auto",
                      hold_intrinsics: bool = False, strict: bool = False,
                      jobs: int | None = None, progress: Progress | None = None,
                      candidates: Sequence[str] | None = None):
    """Calibrate a rig of 2 to 16 cameras from images of the target.

    Parameters
    ----------
    cameras : per camera a folder, a glob, or a list of images (paths, arrays, detected
        views, or None where the camera has no image of a moment); the first camera is the
        reference. Images of the same file name across cameras are one moment; lists whose
        names pair nothing are paired by position.
    target : :class:`Target`, built-in name or target file
    names : camera names, each of the safe set of :mod:`circlecal.names` (1 to 32 letters,
        digits, ``_`` or ``-``, starting with a letter or ``_``; distinct ignoring case;
        default: the folders' names where they are such, else cam0, cam1, ...)
    camera_models : per camera (a list, or a dict by name or 0-based position) a
        :class:`CameraModel` or CAMERA.json held as its start; cameras not given are
        calibrated from their own images first (``model``, ``fix``, ``centers``, ``board``)
    hold_intrinsics : hold every camera's intrinsics in the joint adjustment
    candidates : the lens models ``model="auto"`` chooses among (default all of
        :data:`~circlecal.calibration.selection.CANDIDATES`; an export's own, e.g.
        :data:`~circlecal.exports.EXPORT_MODELS`)
    strict : an image where the target cannot be identified is an error ``IMAGE (CAMERA
        camera): reason``; by default that camera's observation of the moment is left out
        (the other cameras' stay) and named in ``skipped`` (``camera@moment``) with its
        reason (``skipped_reasons``)
    jobs, progress : as :func:`calibrate`

    Returns
    -------
    :class:`~circlecal.calibration.multirig.RigCalibration` (``save`` writes RIG.json,
    circlecal.rig/2; ``.rig`` triangulates from 2..N views)
    """
    from .calibration.multirig import MAX_CAMERAS, camera_graph
    from .calibration.multirig import calibrate_cameras as adjust_cameras
    from .names import check_camera_names

    _check_jobs(jobs)
    specs = list(cameras)
    if not 2 <= len(specs) <= MAX_CAMERAS:
        raise InputError(f"a rig has 2 to {MAX_CAMERAS} cameras, not {len(specs)}")
    names = check_camera_names(names) if names is not None else camera_names(specs)
    if len(names) != len(specs):
        raise InputError(f"{len(specs)} cameras need {len(specs)} names, not {len(names)}")
    target = as_target(target)
    images = [image_files(s) for s in specs]
    for name, spec, imgs in zip(names, specs, images):
        if not imgs:
            raise InputError(f"camera {name}: {_no_images(spec)}")
    _check_distinct_cameras(names, specs, images)
    moments, table = pair_moments(images, names)
    given = [None] * len(names)
    if camera_models is not None:
        items = camera_models.items() if isinstance(camera_models, dict) else \
            enumerate(camera_models)
        for key, cam in items:
            k = camera_position(key, names)
            if given[k] is not None:
                raise InputError(f"camera {names[k]} is given two camera files")
            given[k] = as_camera(cam)
    fix = _fix_names(fix)
    opts, auto = _options({"model": model, "fix": fix, "centers": centers, "board": board})
    candidates = _candidates(candidates)
    # None entries (no image of a moment) are not detected
    todo = [[img for img in row if img is not None] for row in table]
    cams = detect_views(todo, target, jobs, _scaled(progress, 0.0, 0.5), names, strict)
    views = []
    for row, cam in zip(table, cams):
        it = iter(cam.views)
        views.append([None if img is None else next(it) for img in row])
    skipped = _rig_skipped(table, cams, moments)
    notes = [f"skipped {s.label}: {s.reason}" for s in skipped]
    # a camera's view repeating its own earlier one (the same file twice) is counted once,
    # in its own calibration and in the rig, as calibrate does
    views, repeated = _distinct_moments(views, names, moments)
    if repeated:
        notes.append("counted once (the same view as an earlier image of the camera): "
                     + ", ".join(f"{a} = {b}" for a, b in repeated))
        # each camera's own calibration sees its views as the rig does
        cams = [replace(cam, views=[kept[m] for m in _given_moments(row)])
                for row, cam, kept in zip(table, cams, views)]
    with _naming_skipped(skipped):
        # cameras the moments do not link are refused before the slow part
        camera_graph(names, np.array([[v is not None and len(v.ids) >= 4 for v in row]
                                      for row in views]))
        _check_camera_files(names, cams, given)
        models, boards = _own_calibrations(names, cams, given, opts, auto, jobs, progress,
                                           notes, candidates)
        shape = _held_board(boards, notes)
        _scaled(progress, 0.8, 0.2)("rig adjustment", 0.0)
        free = [_mono_free(m, fix, hold_intrinsics) for m in models]
        res = adjust_cameras(models, names, views, moments, free, centers, board=shape)
    if res.dropped:
        notes.append("left out, their pose disagrees with the rest of the rig (mis-paired "
                     "images?): " + ", ".join(res.dropped))
    notes += _rms_warnings(res.names, res.camera_rms_px())
    return replace(res, target=target.name, notes=notes,
                   skipped=[f"{s.camera}@{s.moment}" for s in skipped], skipped_reasons=skipped)


def _given_moments(row: list) -> list[int]:
    """The moments (indices) a camera has an image of, in order: ``row`` holds per moment
    its image or None."""
    return [m for m, img in enumerate(row) if img is not None]


def _distinct_moments(views: list[list], names: Sequence[str], moments: Sequence[str]
                      ) -> tuple[list[list], list[tuple[str, str]]]:
    """Per camera, its views without those that repeat one of its earlier views (the same
    image twice, a board that did not move:
    :func:`~circlecal.calibration.mono.duplicate_views`), and the pairs
    ``(camera@moment, camera@earlier moment)`` left out.

    ``views`` holds per camera per moment a view or None."""
    from .calibration.mono import duplicate_views

    out, repeated = [], []
    for name, row in zip(names, views):
        seen = [m for m, v in enumerate(row) if v is not None]
        dups = dict(duplicate_views([row[m] for m in seen]))
        left_out = {seen[j] for j in dups}
        out.append([None if m in left_out else v for m, v in enumerate(row)])
        repeated += [(f"{name}@{moments[seen[j]]}", f"{name}@{moments[seen[i]]}")
                     for j, i in sorted(dups.items())]
    return out, repeated


def _rig_skipped(table: list[list], cams: Sequence[CameraViews], moments: list[str]) -> list:
    """The images of a rig's cameras where the target cannot be identified, each a
    :class:`~circlecal.detection.batch.SkippedImage` with its camera and moment, camera by
    camera. ``table`` holds per camera and moment the image given (None: none), ``cams``
    the detections of the images given, in the same order."""
    out = []
    for row, cam in zip(table, cams):
        given = [m for m, img in enumerate(row) if img is not None]
        lost = iter(cam.skipped)  # in the order of the views without one
        for m, view in zip(given, cam.views):
            if view is None:
                out.append(replace(next(lost), moment=moments[m]))
    return out


def _distinct_pairs(pairs: list) -> tuple[list, list[str]]:
    """Pairs without those whose left and right views both repeat one earlier pair."""
    from .calibration.mono import duplicate_views

    dl = dict(duplicate_views([p[0] for p in pairs]))
    dr = dict(duplicate_views([p[1] for p in pairs]))
    same = {j for j in dl if dr.get(j) == dl[j]}
    return ([p for k, p in enumerate(pairs) if k not in same],
            [f"{pairs[j][0].name}|{pairs[j][1].name}" for j in sorted(same)])


def _check_camera_files(names: Sequence[str], cams: Sequence[CameraViews],
                        given: Sequence) -> None:
    """Refuse camera files given to the wrong cameras of a rig: two cameras' files (of one
    image size) each of which explains the other camera's images far better than its own
    (pose-fit RMS, px: :func:`~circlecal.calibration.stereo.views_fit_rms`)."""
    from .calibration.stereo import views_fit_rms

    have = [k for k, cam in enumerate(given) if cam is not None and cams[k].found]
    fit = {}
    for i in have:
        for j in have:
            if given[i].size == cams[j].size:
                # three views tell a swap (the RMS differ by far more than views do), and
                # keep the N^2 pose fits of a large rig short
                fit[i, j] = views_fit_rms(given[i], cams[j].found[:3])
    for a in have:
        for b in have:
            if b <= a or not all(k in fit for k in ((a, a), (b, b), (a, b), (b, a))):
                continue  # another size: the size check names it
            own, crossed = fit[a, a] + fit[b, b], fit[a, b] + fit[b, a]
            if crossed < 0.5 * own:
                raise InputError(
                    f"the camera files of {names[a]} and {names[b]} look swapped: each "
                    f"explains the other camera's images better than its own (pose-fit RMS "
                    f"{crossed / 2:.3f} px against {own / 2:.3f} px); give each --camera-file "
                    "to its own camera")


def _check_sides(left: CameraModel, right: CameraModel, pairs: list) -> None:
    """Refuse camera files given on the wrong sides: each camera's model must explain its own
    images better than the other camera's images (pose-fit RMS, px)."""
    from .calibration.stereo import views_fit_rms

    lv, rv = [p[0] for p in pairs], [p[1] for p in pairs]
    own = views_fit_rms(left, lv) + views_fit_rms(right, rv)
    crossed = views_fit_rms(right, lv) + views_fit_rms(left, rv)
    if crossed < 0.5 * own:
        raise InputError(f"the camera files look swapped: the left images fit the right "
                         f"camera's model and the right images the left's (pose-fit RMS "
                         f"{crossed / 2:.3f} px against {own / 2:.3f} px); give "
                         "--left-camera and --right-camera on their own sides")


def render(target, camera, pose, *, surroundings=None, warp=None, **settings):
    """Render a target seen by a camera at a pose, with its exact ground truth.

    Parameters
    ----------
    target : :class:`Target`, built-in name or target file
    camera : :class:`CameraModel` or CAMERA.json
    pose : ``(R, t)`` (``X_cam = R X_target + t``, mm), a POSE.json path, or a dictionary:
        ``{"R", "t"}`` or a look-at ``{"distance" (mm), "tilt", "tilt_axis", "roll"
        (degrees), "look_at" [x, y] mm}``
    surroundings : optional :class:`~circlecal.simulate.surroundings.Surroundings`
    warp : optional ``(warp_x, warp_y)`` mm: the board bent to the paraboloid of
        :mod:`circlecal.calibration.board` (each at most 5 % of the pattern's half-extent)
    **settings : :class:`~circlecal.simulate.render.RenderSettings` fields (``blur`` is
        accepted for ``psf_sigma``, ``noise`` for ``read_noise``)

    Returns
    -------
    :class:`~circlecal.simulate.render.Rendering` (``image``, ``truth``, ``centers_px()``)
    """
    from .simulate.poses import pose_from_dict
    from .simulate.render import RenderSettings
    from .simulate.render import render as render_scene

    target, camera = as_target(target), as_camera(camera)
    if isinstance(pose, (str, os.PathLike)):
        from .io import read_json

        R, t = pose_from_dict(read_json(pose, "pose file"))
    elif isinstance(pose, (tuple, list)) and len(pose) == 2:
        try:
            R, t = pose_from_dict({"R": np.asarray(pose[0], float).tolist(),
                                   "t": np.asarray(pose[1], float).tolist()})
        except (TypeError, ValueError) as exc:
            if isinstance(exc, InputError):
                raise
            raise InputError("a pose (R, t) needs a 3x3 R and 3 numbers t") from None
    else:
        R, t = pose_from_dict(pose)
    aliases = {"blur": "psf_sigma", "noise": "read_noise"}
    settings = {aliases.get(k, k): v for k, v in settings.items()}
    try:
        rs = RenderSettings(**settings)
    except TypeError as exc:
        raise InputError(f"unknown render setting: {exc}") from None
    return render_scene(target, camera, R, t, rs, surroundings, _bent_board(target, warp))


def _bent_board(target, warp):
    """The :class:`~circlecal.calibration.board.BoardShape` of a render's ``warp``."""
    if warp is None:
        return None
    from .calibration.board import BoardShape, board_basis

    try:
        w = np.asarray(warp, float).reshape(2)
    except (TypeError, ValueError):
        raise InputError("the warp needs two numbers WX,WY (mm)") from None
    basis = board_basis("warp", target.ids, target.centers)
    limit = 0.05 * min(basis.extent[1], basis.extent[3])
    if not np.all(np.isfinite(w)) or np.abs(w).max() > limit:
        raise InputError(f"the warp must be finite and at most {limit:.3g} mm (5 % of the "
                         "pattern's half-extent) in each direction")
    return BoardShape(basis, w, np.zeros((2, 2)))


def load_rig(path):
    """The :class:`~circlecal.triangulate.Rig` of a two-camera RIG.json (circlecal.rig/1)."""
    from .triangulate import Rig

    return Rig.load(path)


def load_multirig(path):
    """The :class:`~circlecal.triangulate.MultiRig` of any RIG.json: circlecal.rig/2, or
    circlecal.rig/1 as cameras ``left`` and ``right``."""
    from .triangulate import MultiRig

    return MultiRig.load(path)


def load_any_rig(path):
    """The rig of any RIG.json, read once: a :class:`~circlecal.triangulate.Rig` for
    circlecal.rig/1 (two cameras, ``locate --left/--right``), a
    :class:`~circlecal.triangulate.MultiRig` for circlecal.rig/2."""
    from .exports import multirig_from_document, rig_from_document
    from .io import read_json

    doc = read_json(path, "rig file")
    if isinstance(doc, dict) and doc.get("schema") == "circlecal.rig/1":
        return rig_from_document(doc)
    return multirig_from_document(doc)


def load_camera(path) -> CameraModel:
    """The :class:`CameraModel` of a CAMERA.json (circlecal.camera/1)."""
    return as_camera(Path(path))
