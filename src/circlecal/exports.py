"""Camera files: the ``circlecal.camera/1`` document of a calibration, and exports to OpenCV's
YAML (read by ``cv2.FileStorage``) and ROS's ``camera_info`` YAML.

Numbers are written with ``repr`` (17 significant digits), so a file round-trips exactly.
"""

from __future__ import annotations

import numpy as np

from .camera import CameraModel
from .errors import InputError

FORMATS = ("json", "opencv", "ros")


def format_for(path: str, explicit: str | None = None) -> str:
    """The export format of an output path: ``explicit`` if given, else by extension
    (``.json`` circlecal, ``.yaml``/``.yml`` OpenCV's YAML).

    >>> format_for("cam.yml"), format_for("cam.yaml", "ros")
    ('opencv', 'ros')
    """
    if explicit:
        if explicit not in FORMATS:
            raise InputError(f"unknown format {explicit!r}; expected one of "
                             + ", ".join(FORMATS))
        return check_extension(path, explicit)
    low = path.lower()
    if low.endswith(".json"):
        return "json"
    if low.endswith((".yaml", ".yml")):
        return "opencv"
    raise InputError(f"cannot tell the format of {path!r}: use .json, .yaml or --format")


#: The extensions a file of each output format is written under: a format given by
#: ``--format`` must agree with the path's extension, so that no file's extension lies
#: about its content (YAML in a .json, JSON in a .png).
EXTENSIONS = {"json": (".json",), "opencv": (".yaml", ".yml"), "ros": (".yaml", ".yml"),
              "kalibr": (".yaml", ".yml")}


def check_extension(path, fmt: str) -> str:
    """``fmt`` when ``path`` ends in one of its :data:`EXTENSIONS` (any case; a format
    without a listed extension, a folder's, passes); else an InputError naming both.

    >>> check_extension("cam.YAML", "ros")
    'ros'
    """
    from pathlib import Path

    allowed = EXTENSIONS.get(fmt)
    if allowed and Path(str(path)).suffix.lower() not in allowed:
        raise InputError(f"output {Path(str(path)).name!r} does not end in "
                         f"{' or '.join(allowed)}, the extension of the {fmt} format")
    return fmt


def _num(v: float) -> str:
    v = float(v)
    if not np.isfinite(v):
        raise InputError("a camera parameter is not finite; nothing was written")
    return repr(v)


def _matrix_cv(name: str, M: np.ndarray) -> str:
    M = np.atleast_2d(np.asarray(M, float))
    data = ", ".join(_num(v) for v in M.ravel())
    return (f"{name}: !!opencv-matrix\n   rows: {M.shape[0]}\n   cols: {M.shape[1]}\n"
            f"   dt: d\n   data: [ {data} ]\n")


def opencv_yaml(camera: CameraModel, rms_px: float | None = None) -> str:
    """OpenCV's calibration YAML: image_width, image_height, camera_matrix,
    distortion_coefficients (5 or 8) and avg_reprojection_error."""
    out = "%YAML:1.0\n---\n"
    out += f"image_width: {int(camera.width)}\nimage_height: {int(camera.height)}\n"
    out += _matrix_cv("camera_matrix", camera.K)
    out += _matrix_cv("distortion_coefficients", camera.dist_opencv()[None, :])
    if camera.model == "fisheye":  # cv2.fisheye's D = (k1, k2, k3, k4)
        out += "distortion_model: fisheye\n"
    if rms_px is not None:
        out += f"avg_reprojection_error: {_num(rms_px)}\n"
    return out


def _matrix_ros(name: str, M: np.ndarray) -> str:
    M = np.atleast_2d(np.asarray(M, float))
    data = ", ".join(_num(v) for v in M.ravel())
    return f"{name}:\n  rows: {M.shape[0]}\n  cols: {M.shape[1]}\n  data: [{data}]\n"


def ros_camera_info(camera: CameraModel, name: str = "camera") -> str:
    """ROS ``camera_info`` YAML (camera_calibration_parsers layout): plumb_bob for up to 5
    coefficients, rational_polynomial for 8, equidistant for fisheye (its k1..k4); identity
    rectification; P = [K | 0]."""
    d = camera.dist_opencv()
    model = "equidistant" if camera.model == "fisheye" else \
        "rational_polynomial" if len(d) == 8 else "plumb_bob"
    P = np.hstack([camera.K, np.zeros((3, 1))])
    safe = "".join(c if c.isalnum() or c in "_-" else "_" for c in name) or "camera"
    out = f"image_width: {int(camera.width)}\nimage_height: {int(camera.height)}\n"
    out += f"camera_name: {safe}\n"
    out += _matrix_ros("camera_matrix", camera.K)
    out += f"distortion_model: {model}\n"
    out += _matrix_ros("distortion_coefficients", d[None, :])
    out += _matrix_ros("rectification_matrix", np.eye(3))
    out += _matrix_ros("projection_matrix", P)
    return out


def pose_parameter_names(views: int) -> list[str]:
    """Names of the pose parameters in a covariance: ``view{k}.r{x,y,z}`` (Rodrigues vector,
    radians) and ``view{k}.t{x,y,z}`` (mm) per view, in order."""
    return [f"view{k}.{c}" for k in range(views)
            for c in ("rx", "ry", "rz", "tx", "ty", "tz")]


def _options_document(options) -> dict:
    return {"model": options.model, "centers": options.centers, "fix": list(options.fix),
            "free_skew": options.free_skew, "tie_fxfy": options.tie_fxfy,
            "focal": options.focal,
            "principal_point": None if options.principal_point is None else
            list(options.principal_point), "loss": options.loss, "f_scale": options.f_scale,
            "outlier_sigma": options.outlier_sigma, "tol_px": options.tol_px,
            "max_rounds": options.max_rounds, "global_search": options.global_search,
            "board": options.board}


def calibration_document(cal) -> dict:
    """The ``circlecal.camera/1`` document of a :class:`~circlecal.calibration.mono.Calibration`:
    the camera's core keys, then standard deviations, options, per-view poses and residuals,
    the covariance of every free parameter (intrinsics, then each view's pose) and the
    projection uncertainty on a 16x12 pixel grid."""
    from .calibration.mono import pixel_grid
    from .rotations import rotation_matrix

    doc = cal.camera.to_dict()
    doc["rms_px"] = cal.rms_px
    doc["sigma_px"] = cal.bundle.sigma_px
    doc["std"] = dict(cal.std)
    doc["free"] = list(cal.bundle.free)
    doc["target"] = cal.target
    doc["images"] = list(cal.views)
    doc["options"] = _options_document(cal.options)
    doc["initialisation"] = cal.init
    doc["bias_free_rounds"] = cal.rounds
    pose_std = cal.bundle.pose_std
    views = []
    for v, name in enumerate(cal.views):
        views.append({"image": name, "R": rotation_matrix(cal.rvecs[v]).tolist(),
                      "rvec": cal.rvecs[v].tolist(), "t": cal.tvecs[v].tolist(),
                      "rvec_std": pose_std[v, :3].tolist(), "t_std": pose_std[v, 3:].tolist(),
                      "rms_px": cal.view_rms()[v], "ids": cal.ids[v],
                      "points_px": (cal.observations[v].tolist() if cal.observations else []),
                      "residuals_px": cal.residuals[v].tolist()})
    doc["views"] = views
    doc["dropped"] = [{"image": i, "id": c, "residual_px": e} for i, c, e in cal.dropped]
    board_names = [] if cal.board is None else [f"board.{n}" for n in cal.board.basis.names]
    if cal.board is not None:
        doc["board"] = cal.board.to_document()
    if cal.bundle.covariance is not None:
        doc["covariance"] = {
            "parameters": list(cal.bundle.free) + pose_parameter_names(len(cal.views))
            + board_names,
            "matrix": np.asarray(cal.bundle.covariance).tolist()}
        grid = pixel_grid(*cal.camera.size, 16, 12)
        doc["projection_std_px"] = {"pixels": grid.tolist(), "shape": [16, 12],
                                    "std_px": cal.projection_std(grid).tolist()}
    doc["skipped"] = list(cal.skipped)
    doc["skipped_reasons"] = _skipped_document(cal.skipped_reasons)
    if cal.duplicates:
        doc["duplicates"] = [{"image": a, "same_as": b} for a, b in cal.duplicates]
    if cal.model_selection is not None:
        doc["model_selection"] = cal.model_selection.to_document()
    if cal.warnings:
        doc["warnings"] = list(cal.warnings)
    unc = cal.uncertainty_summary() if cal.bundle.covariance is not None else None
    doc["uncertainty"] = {"trusted": cal.trusted_uncertainty}
    if cal.jackknife_missing:
        doc["uncertainty"]["jackknife_not_run"] = cal.jackknife_missing
    if unc is not None:
        doc["uncertainty"]["covariance"] = {"center_px": unc.center_px,
                                            "worst_corner_px": unc.worst_corner_px}
    if cal.jackknife is not None:
        j = cal.jackknife
        doc["uncertainty"]["jackknife"] = {"center_px": j.center_px,
                                           "worst_corner_px": j.worst_corner_px,
                                           "groups": j.groups}
        doc["projection_std_jackknife_px"] = {"pixels": j.pixels.tolist(), "shape": [16, 12],
                                              "std_px": j.std_px.tolist(), "groups": j.groups}
    if cal.holdout is not None:
        doc["holdout"] = {"left_out": list(cal.holdout.left_out),
                          "rms_px": cal.holdout.rms_px, "max_px": cal.holdout.max_px,
                          "expected_rms_px": dict(cal.holdout.expected_px)}
    if cal.cross_validation is not None:
        doc["cross_validation"] = cal.cross_validation.to_document()
    return doc


def _skipped_document(skipped) -> list[dict]:
    """``skipped_reasons``: per image left out ``{image, reason}`` (a rig's also name its
    ``camera`` and ``moment``). ``skipped`` beside it stays a list of names, as older readers
    expect."""
    return [s.to_document() for s in skipped]


def _skipped_from(doc: dict) -> list:
    """The :class:`~circlecal.detection.batch.SkippedImage` entries of a document's
    ``skipped_reasons`` (none in files older than the key)."""
    from .detection.batch import SkippedImage

    entries = doc.get("skipped_reasons", [])
    if not isinstance(entries, list):
        raise InputError("skipped_reasons must be a list")
    return [SkippedImage.from_document(e) for e in entries]


def _get(doc: dict, key: str, what: str = "calibration file"):
    if key not in doc:
        raise InputError(f"{what} lacks {key!r}")
    return doc[key]


def calibration_from_document(doc: dict):
    """A :class:`~circlecal.calibration.mono.Calibration` from its ``circlecal.camera/1``
    document. A document without ``covariance`` (older files) loads with none."""
    from .calibration.board import BoardShape
    from .calibration.bundle import BundleResult
    from .calibration.mono import Calibration, CalibrationOptions, Holdout, ProjectionJackknife
    from .documents import array, integer, listing, number

    if not isinstance(doc, dict) or doc.get("schema") != "circlecal.camera/1":
        raise InputError("not a circlecal.camera/1 file")
    camera = CameraModel.from_dict(doc)
    try:
        # the numbers typed strictly (circlecal.documents): "1" and true are not numbers
        views = listing(_get(doc, "views"), "calibration file's views")
        rvecs = array([v["rvec"] for v in views], "a view's rvec", (None, 3), 1e3
                      ).reshape(-1, 3)
        tvecs = array([v["t"] for v in views], "a view's t", (None, 3), 1e7).reshape(-1, 3)
        residuals = [array(v["residuals_px"], "a view's residuals_px", (None, 2))
                     for v in views]
        observations = [array(v.get("points_px", []), "a view's points_px", (None, 2))
                        for v in views]
        ids = [list(v["ids"]) for v in views]
        names = [str(v["image"]) for v in views]
        free = tuple(str(n) for n in _get(doc, "free"))
        std = {str(k): number(x, f"calibration file's std of {str(k)[:20]}", 0)
               for k, x in _get(doc, "std").items()}
        cov, board = None, None
        nb = 0
        if doc.get("board") is not None:
            board = BoardShape.from_document(doc["board"])
            nb = board.basis.size
        if "covariance" in doc:
            n = len(free) + 6 * len(views) + nb
            cov = array(doc["covariance"]["matrix"], "calibration file's covariance", (n, n))
        o = doc.get("options", {})
        known = CalibrationOptions.__dataclass_fields__
        opts = {k: v for k, v in o.items() if k in known}
        for k in ("fix",):
            if k in opts:
                opts[k] = tuple(opts[k])
        if opts.get("principal_point") is not None:
            opts["principal_point"] = tuple(opts["principal_point"])
        options = CalibrationOptions(**opts)
        dropped = [(str(d["image"]), str(d["id"]), number(d["residual_px"],
                                                          "a dropped residual_px", 0))
                   for d in doc.get("dropped", [])]
        h = doc.get("holdout")
        hold = None if h is None else Holdout(
            list(h["left_out"]), number(h["rms_px"], "holdout rms_px", 0),
            number(h["max_px"], "holdout max_px", 0),
            {str(k): number(v, "holdout expected_rms_px", 0)
             for k, v in h.get("expected_rms_px", {}).items()})
        jack = None
        if doc.get("projection_std_jackknife_px") is not None:
            jd, ju = doc["projection_std_jackknife_px"], doc["uncertainty"]["jackknife"]
            jack = ProjectionJackknife(
                array(jd["pixels"], "jackknife pixels", (None, 2)),
                array(jd["std_px"], "jackknife std_px", (None,)),
                integer(jd["groups"], "jackknife groups", 1, 10**6),
                number(ju["center_px"], "jackknife center_px", 0),
                number(ju["worst_corner_px"], "jackknife worst_corner_px", 0))
        if board is not None and cov is not None:
            board = BoardShape(board.basis, board.parameters, cov[n - nb:, n - nb:])
        bundle = BundleResult(camera, rvecs, tvecs, residuals,
                              number(_get(doc, "rms_px"), "calibration file's rms_px", 0),
                              number(_get(doc, "sigma_px"), "calibration file's sigma_px", 0),
                              free, cov, std,
                              np.zeros(0) if board is None else board.parameters)
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        if isinstance(exc, InputError):
            raise
        raise InputError(f"calibration file has a malformed value: {exc}") from None
    return Calibration(camera, names, rvecs, tvecs, residuals, ids, dropped, bundle,
                       int(doc.get("bias_free_rounds", 0)), [], str(doc.get("initialisation",
                                                                            "")),
                       observations, options, str(doc.get("target", "")),
                       list(doc.get("skipped", [])), hold,
                       [(str(d["image"]), str(d["same_as"])) for d in doc.get("duplicates", [])],
                       _selection_from(doc.get("model_selection")),
                       [str(w) for w in doc.get("warnings", [])], board, jack,
                       _skipped_from(doc), jackknife_missing=_jackknife_missing_from(doc))


def _jackknife_missing_from(doc: dict) -> str:
    """``uncertainty.jackknife_not_run``: why the calibration has no jackknife ("": it has
    one, or the file is older than this entry)."""
    u = doc.get("uncertainty", {})
    why = u.get("jackknife_not_run", "") if isinstance(u, dict) else ""
    if not isinstance(why, str):
        raise InputError("calibration file's uncertainty.jackknife_not_run must be a text")
    return why


def _selection_from(d):
    """A :class:`~circlecal.calibration.selection.ModelSelection` from its document, every
    entry checked (an InputError names the first malformed one)."""
    if d is None:
        return None
    from .calibration.selection import BOARD_CANDIDATES, ModelEvidence, ModelSelection
    from .camera import MODELS

    def bad(what):
        raise InputError(f"calibration file's model_selection has a malformed {what}")

    if not isinstance(d, dict):
        bad("entry (not an object)")
    names = {*MODELS}
    boards = {"", *BOARD_CANDIDATES}

    def text(v, what, allowed=None):
        if not isinstance(v, str) or (allowed is not None and v not in allowed):
            bad(what)
        return v

    def number(v, what):
        if v is None:
            return np.nan
        if isinstance(v, bool) or not isinstance(v, (int, float)) or \
                not (np.isfinite(v) and 0 <= v <= 1e6):
            bad(what)
        return float(v)

    def flag(v, what):
        if not isinstance(v, bool):
            bad(what)
        return v

    folds = d.get("folds")
    if isinstance(folds, bool) or not isinstance(folds, int) or not 2 <= folds <= 1000:
        bad("folds (a whole number of at least 2)")
    candidates = d.get("candidates")
    if not isinstance(candidates, list) or not candidates:
        bad("candidates (a list)")
    evidence = []
    for e in candidates:
        if not isinstance(e, dict) or not isinstance(e.get("model"), str):
            bad("candidate")
        failed = e.get("failed_folds", 0)
        if isinstance(failed, bool) or not isinstance(failed, int) or not 0 <= failed <= folds:
            bad("candidate's failed_folds")
        evidence.append(ModelEvidence(
            text(e["model"], "candidate's model", names),
            *(number(e.get(k), f"candidate's {k}") for k in
              ("fit_rms_px", "heldout_rms_px", "heldout_se_px", "fold_spread_px")),
            failed, flag(e.get("judged", True), "candidate's judged"),
            flag(e.get("invertible", True), "candidate's invertible"),
            text(e.get("board", ""), "candidate's board", boards),
            text(e.get("error", ""), "candidate's error")))
    warnings = d.get("warnings", [])
    if not isinstance(warnings, list) or not all(isinstance(w, str) for w in warnings):
        bad("warnings (a list of texts)")
    if d.get("chosen") not in {e.model for e in evidence}:
        bad("chosen model (not one of its candidates)")
    return ModelSelection(evidence, text(d.get("chosen"), "chosen model", names),
                          text(d.get("reason"), "reason"), folds, list(warnings),
                          board=text(d.get("board", ""), "board", boards),
                          board_reason=text(d.get("board_reason", ""), "board_reason"),
                          requested=text(d.get("requested", "auto"), "requested model",
                                         {"auto", *names}))


def save_calibration(cal, path, format: str | None = None) -> str:
    """Write a calibration as CAMERA.json, OpenCV YAML or ROS camera_info (see
    :func:`format_for`); returns the format written."""
    from pathlib import Path

    from .io import json_dumps, write_files

    fmt = format_for(str(path), format)
    if fmt == "json":
        content = json_dumps(calibration_document(cal))
    elif fmt == "opencv":
        content = opencv_yaml(cal.camera, cal.rms_px)
    else:
        content = ros_camera_info(cal.camera, Path(path).stem)
    write_files({path: content})
    return fmt


def rig_document(res) -> dict:
    """The ``circlecal.rig/1`` document of a :class:`~circlecal.calibration.stereo.StereoResult`:
    both cameras, R, T (X_right = R X_left + T, mm), E, F (ideal pixels), the RMS, standard
    deviations, the per-method comparison, and the covariance of the joint adjustment's free
    parameters."""
    rig = res.rig
    doc = {"schema": "circlecal.rig/1", "left": rig.left.to_dict(), "right": rig.right.to_dict(),
           "R": rig.R.tolist(), "T": rig.T.tolist(), "E": rig.E.tolist(), "F": rig.F.tolist(),
           "rms_px": res.rms_px, "method": res.method,
           "rotation_std_deg": res.rotation_std_deg,
           "translation_std_mm": list(res.translation_std_mm),
           "baseline_mm": float(np.linalg.norm(rig.T)), "views": list(res.views),
           "skipped": list(res.skipped),
           "skipped_reasons": _skipped_document(res.skipped_reasons),
           "bias_free_rounds": res.rounds}
    methods = {name: {"R": p.R.tolist(), "T": np.asarray(p.T).tolist()}
               for name, p in res.compared.items()}
    methods.update({name: {"error": why} for name, why in res.failed.items()})
    doc["methods"] = methods
    doc["residuals_px"] = {"left": [r.tolist() for r in res.residuals_left],
                           "right": [r.tolist() for r in res.residuals_right]}
    doc["points_px"] = {"left": [np.asarray(o).tolist() for o in res.observations_left],
                        "right": [np.asarray(o).tolist() for o in res.observations_right]}
    if res.covariance is not None:
        doc["covariance"] = {"parameters": list(res.parameters),
                             "matrix": np.asarray(res.covariance).tolist()}
        sd = np.sqrt(np.clip(np.diag(res.covariance), 0, None))
        for side in ("left", "right"):  # each camera's refined intrinsics' sigma
            doc[f"{side}_std"] = {n.split(".", 1)[1]: float(v) for n, v in
                                  zip(res.parameters, sd) if n.startswith(f"{side}.")}
    doc["target"] = res.target
    doc["notes"] = list(res.notes)
    return doc


def stereo_format_for(path, format: str | None = None) -> str:
    """The format of a two-camera rig output (``json`` or ``opencv``, see
    :func:`format_for`): checked before any work and again when writing."""
    fmt = format_for(str(path), format)
    if fmt == "ros":
        raise InputError("a rig has no ROS camera_info format; use .json or .yaml")
    return fmt


def save_rig(res, path, format: str | None = None) -> str:
    """Write a rig calibration as RIG.json or OpenCV's stereo YAML; returns the format."""
    from .io import json_dumps, write_files

    fmt = stereo_format_for(path, format)
    content = json_dumps(rig_document(res)) if fmt == "json" else \
        rig_opencv_yaml(res.rig, res.rms_px)
    write_files({path: content})
    return fmt


def rig_from_document(doc: dict):
    """A :class:`~circlecal.triangulate.Rig` from a ``circlecal.rig/1`` document, with the
    cameras' block of its ``covariance`` (``left.*``, ``right.*``, ``rig.rx..tz``) where it
    has one; values typed strictly (:mod:`circlecal.documents`)."""
    from .documents import array
    from .simulate.poses import check_rotation
    from .triangulate import Rig

    if not isinstance(doc, dict) or doc.get("schema") != "circlecal.rig/1":
        raise InputError("not a circlecal.rig/1 file")
    for key in ("left", "right", "R", "T"):
        if key not in doc:
            raise InputError(f"rig file lacks {key!r}")
    R = check_rotation(array(doc["R"], "rig R", (3, 3)), "rig R")
    T = array(doc["T"], "rig T", (3,))
    baseline = float(np.linalg.norm(T)) if np.abs(T).max() <= 1e7 else np.inf
    if not 1e-6 < baseline <= 1e7:
        raise InputError(f"the rig's baseline |T| = {baseline:g} mm is not a rig: the cameras "
                         "must stand apart (and within 10 km)")
    cameras = [_named_camera(doc[side], f"the rig file's {side} camera")
               for side in ("left", "right")]
    # the right camera's extrinsics are the rig's: its covariance names them rig.rx..tz
    cov, keys = _camera_covariance(doc.get("covariance"), ["left", "right"], {"rig": 1})
    return Rig(*cameras, R, T, cov, keys)


def _named_camera(doc, what: str) -> CameraModel:
    """A camera document's core keys as a :class:`CameraModel`, its errors naming ``what``."""
    try:
        return CameraModel.from_dict({k: v for k, v in doc.items()
                                      if k in ("schema", "width", "height", "model", "K",
                                               "dist")} if isinstance(doc, dict) else doc)
    except InputError as exc:
        raise InputError(f"{what}: {exc}") from None


#: The most parameters a rig file's covariance may name (16 cameras of 19 parameters and
#: the board poses of 3000 moments).
MAX_COVARIANCE_PARAMETERS = 18_304


def _camera_covariance(section, names: list[str], aliases: dict[str, int] | None = None
                       ) -> tuple[np.ndarray | None, tuple]:
    """The cameras' block of a rig file's ``covariance`` section (``parameters``, ``matrix``)
    and its keys ``(camera position, parameter)``, each parameter matched whole against the
    cameras' names (:func:`circlecal.names.covariance_keys`); (None, ()) without one. The
    board poses' rows are left out."""
    from .documents import array, listing, mapping
    from .triangulate import camera_covariance

    if section is None:
        return None, ()
    mapping(section, "the rig file's covariance")
    params = listing(section.get("parameters"), "the rig file's covariance parameters",
                     MAX_COVARIANCE_PARAMETERS)
    M = array(section.get("matrix"), "the rig file's covariance matrix",
              (len(params), len(params)))
    cov, keys = camera_covariance(M, params, names, aliases)
    # every camera's pose but the reference's is estimated by a rig calibration: a file whose
    # covariance leaves one out would give that camera's pose as exact, and every sigma
    # located through it would say "the calibration's covariance" while holding none of it
    from .names import EXTRINSIC_NAMES
    from .triangulate import check_covariance

    if cov is not None:
        check_covariance(cov, keys, names)  # (a matrix that is no covariance named first)
    held = set(keys)
    for c in range(1, len(names)):
        missing = [n for n in EXTRINSIC_NAMES if (c, n) not in held]
        if cov is not None and missing:
            raise InputError(f"the rig file's covariance leaves out camera {names[c]}'s pose "
                             f"({', '.join(missing)}); a rig calibration estimates it")
    return cov, keys


def rig_opencv_yaml(rig, rms_px: float | None = None) -> str:
    """OpenCV-style stereo YAML: K1, D1, K2, D2, R, T, E, F, image size."""
    out = "%YAML:1.0\n---\n"
    out += f"image_width: {int(rig.left.width)}\nimage_height: {int(rig.left.height)}\n"
    out += _matrix_cv("K1", rig.left.K) + _matrix_cv("D1", rig.left.dist_opencv()[None, :])
    out += _matrix_cv("K2", rig.right.K) + _matrix_cv("D2", rig.right.dist_opencv()[None, :])
    out += _matrix_cv("R", rig.R) + _matrix_cv("T", rig.T.reshape(3, 1))
    out += _matrix_cv("E", rig.E) + _matrix_cv("F", rig.F)
    if rms_px is not None:
        out += f"rms_px: {_num(rms_px)}\n"
    return out


# ---------------------------------------------------------------------- rigs of N cameras
RIG_FORMATS = ("json", "opencv", "kalibr", "mrcal")


def rig2_document(res) -> dict:
    """The ``circlecal.rig/2`` document of a
    :class:`~circlecal.calibration.multirig.RigCalibration`: every camera (a camera document
    with its ``name``), every camera's ``extrinsics`` (``X_cam = R X_ref + T``, mm; the
    reference first, the identity) with their covariance, the camera graph, each
    observation's residuals, and the covariance of the joint adjustment."""
    from .names import EXTRINSIC_NAMES, covariance_keys
    from .rotations import rotation_vector

    sd = np.sqrt(np.clip(np.diag(res.covariance), 0, None))
    keys = covariance_keys(res.parameters, res.names)  # by position, not by the name's text
    rms = res.camera_rms_px()
    cams = []
    for c, (name, cam) in enumerate(zip(res.names, res.cameras)):
        d = cam.to_dict()
        d.update(name=name, rms_px=float(rms[c]),
                 views=int(sum(1 for cc, _ in res.observations if cc == c)),
                 std={key[1]: float(v) for key, v in zip(keys, sd)
                      if key is not None and key[0] == c and key[1] not in EXTRINSIC_NAMES})
        cams.append(d)
    ext = []
    for c, name in enumerate(res.names):
        ext.append({"name": name, "R": res.R[c].tolist(), "T": res.T[c].tolist(),
                    "rvec": rotation_vector(res.R[c]).tolist(),
                    "covariance": res.extrinsic_covariance[c].tolist(),
                    "rotation_std_deg": float(res.rotation_std_deg[c]),
                    "position_mm": res.positions_mm[c].tolist(),
                    "position_std_mm": res.position_std_mm[c].tolist()})
    g = res.graph
    return {"schema": "circlecal.rig/2", "reference": res.names[0], "cameras": cams,
            "extrinsics": ext, "rms_px": res.rms_px, "sigma_px": res.sigma_px,
            "moments": list(res.moments), "bias_free_rounds": res.rounds,
            "graph": {"links": [{"cameras": [g.names[i], g.names[j]], "shared": k}
                                for i, j, k in g.links()],
                      "tree": {g.names[c]: g.names[int(p)] for c, p in enumerate(g.parent)
                               if p >= 0}},
            "observations": [{"camera": res.names[c], "moment": res.moments[m],
                              "ids": list(ids), "points_px": np.asarray(p).tolist(),
                              "residuals_px": np.asarray(r).tolist()}
                             for (c, m), ids, p, r in zip(res.observations, res.ids,
                                                          res.points_px, res.residuals)],
            "board_poses": {"rvecs": np.asarray(res.rvecs).tolist(),
                            "tvecs": np.asarray(res.tvecs).tolist()},
            "covariance": {"parameters": list(res.parameters),
                           "matrix": np.asarray(res.covariance).tolist()},
            "dropped": list(res.dropped), "skipped": list(res.skipped),
            "skipped_reasons": _skipped_document(res.skipped_reasons), "target": res.target,
            "notes": list(res.notes)}


def multirig_from_document(doc: dict):
    """A :class:`~circlecal.triangulate.MultiRig` from a ``circlecal.rig/2`` document, or
    from a ``circlecal.rig/1`` document (cameras ``left`` and ``right``, with the covariance
    of its cameras' parameters).

    A rig/2 document is checked whole first (:func:`check_rig2_document`): a file
    inconsistent within itself is refused, never read in part.
    """
    from .triangulate import MultiRig

    if isinstance(doc, dict) and doc.get("schema") == "circlecal.rig/1":
        return MultiRig.from_rig(rig_from_document(doc))
    names, models, Rs, Ts = check_rig2_document(doc)
    cov, keys = _camera_covariance(doc.get("covariance"), names)
    return MultiRig(names, models, np.array(Rs), np.array(Ts), cov, keys)


def check_rig2_document(doc) -> tuple[list[str], list[CameraModel], list, list]:
    """Check a ``circlecal.rig/2`` document whole: every value typed strictly
    (:mod:`circlecal.documents`), the camera names of the safe set (:mod:`circlecal.names`),
    and every cross-reference: ``extrinsics`` in the order of ``cameras``, ``reference`` the
    first camera, the ``graph``'s links and tree between cameras of the file (each camera
    linked to the reference), ``observations`` of its cameras and moments with one residual
    per point, ``board_poses`` of one length.

    Returns
    -------
    names, cameras (:class:`CameraModel`), R (3, 3) and T (3,) per camera

    Raises
    ------
    InputError naming the first inconsistency.
    """
    from .documents import array, integer, listing, mapping, number, text
    from .names import MAX_CAMERAS, check_camera_names
    from .simulate.poses import check_rotation

    if not isinstance(doc, dict) or doc.get("schema") != "circlecal.rig/2":
        raise InputError("not a circlecal.rig/1 or circlecal.rig/2 file")
    cams = listing(doc.get("cameras"), "a rig/2 file's cameras")
    ext = listing(doc.get("extrinsics"), "a rig/2 file's extrinsics")
    if len(cams) != len(ext) or not 2 <= len(cams) <= MAX_CAMERAS:
        raise InputError(f"a rig/2 file needs 2 to {MAX_CAMERAS} cameras and one extrinsics "
                         "entry each")
    raw = []
    for k, c in enumerate(cams):
        if not isinstance(c, dict) or "name" not in c:
            raise InputError(f"camera {k + 1} of the rig file has no name")
        raw.append(c["name"])
    names = check_camera_names(raw)
    models, Rs, Ts = [], [], []
    for name, cam, e in zip(names, cams, ext):
        if not isinstance(e, dict) or e.get("name", name) != name:
            raise InputError(f"the extrinsics of camera {name} are missing or out of order")
        models.append(_named_camera(cam, f"camera {name}"))
        for key in ("R", "T"):
            if key not in e:
                raise InputError(f"camera {name}'s extrinsics need R (3x3) and T (3)")
        Rs.append(check_rotation(array(e["R"], f"camera {name}'s R", (3, 3)),
                                 f"camera {name}'s R"))
        T = array(e["T"], f"camera {name}'s T", (3,))
        if np.abs(T).max() > 1e7:
            raise InputError(f"camera {name}'s T must be finite (and within 10 km)")
        Ts.append(T)
        for key in ("position_mm", "position_std_mm"):
            if key in e:
                array(e[key], f"camera {name}'s {key}", (3,))
        if "rotation_std_deg" in e:
            number(e["rotation_std_deg"], f"camera {name}'s rotation_std_deg", 0)
        if "rms_px" in cam:
            number(cam["rms_px"], f"camera {name}'s rms_px", 0)
        if "views" in cam:
            integer(cam["views"], f"camera {name}'s views", 0, 10**9)
        for p, v in mapping(cam.get("std", {}), f"camera {name}'s std").items():
            number(v, f"camera {name}'s std of {p[:20]}", 0)
    if not (np.allclose(Rs[0], np.eye(3), atol=1e-12) and np.allclose(Ts[0], 0, atol=1e-12)):
        raise InputError("the first camera of a rig/2 file is the reference: its extrinsics "
                         "must be the identity")
    C = [-R.T @ T for R, T in zip(Rs, Ts)]
    for i in range(len(C)):
        for j in range(i):
            if np.linalg.norm(C[i] - C[j]) <= 1e-6:
                raise InputError(f"cameras {names[j]} and {names[i]} stand at one place: not "
                                 "a rig")
    if "reference" in doc and doc["reference"] != names[0]:
        raise InputError(f"the rig file's reference {_quoted(doc['reference'])} is not its "
                         f"first camera {names[0]}")
    for key in ("rms_px", "sigma_px"):
        if key in doc:
            number(doc[key], f"the rig file's {key}", 0)
    if "bias_free_rounds" in doc:
        integer(doc["bias_free_rounds"], "the rig file's bias_free_rounds", 0, 10**6)
    if "target" in doc:
        text(doc["target"], "the rig file's target")
    for key in ("notes", "dropped", "skipped"):
        for v in listing(doc.get(key, []), f"the rig file's {key}"):
            text(v, f"an entry of the rig file's {key}")
    _skipped_from(doc)
    moments = [text(m, "a moment of the rig file")
               for m in listing(doc.get("moments", []), "the rig file's moments")]
    _check_graph(doc.get("graph"), names)
    _check_observations(doc.get("observations", []), names, moments if "moments" in doc
                        else None)
    poses = mapping(doc.get("board_poses", {}), "the rig file's board_poses")
    rv = array(poses.get("rvecs", []), "the rig file's board_poses rvecs", (None, 3), 1e3)
    tv = array(poses.get("tvecs", []), "the rig file's board_poses tvecs", (None, 3), 1e7)
    if len(rv) != len(tv):
        raise InputError("the rig file's board_poses need as many rvecs as tvecs")
    return names, models, Rs, Ts


def _quoted(value) -> str:
    return repr(value) if len(repr(value)) <= 40 else repr(value)[:37] + "..."


def _check_graph(graph, names: list[str]) -> None:
    """A rig/2 file's ``graph``: ``links`` between two of its cameras with a count of shared
    moments, and a ``tree`` that links every camera but the reference to it through cameras
    of the file (a camera left in the graph but removed from ``cameras`` is refused)."""
    from .documents import integer, listing, mapping

    if graph is None:
        return
    mapping(graph, "the rig file's graph")

    def camera(v, where):
        if not isinstance(v, str) or v not in names:
            raise InputError(f"the rig file's graph {where} names {_quoted(v)}, which is not "
                             "one of its cameras (" + ", ".join(names) + ")")
        return v

    for link in listing(graph.get("links", []), "the rig file's graph links"):
        mapping(link, "a link of the rig file's graph")
        pair = listing(link.get("cameras"), "a graph link's cameras")
        if len(pair) != 2:
            raise InputError("a link of the rig file's graph joins two cameras")
        a, b = (camera(v, "link") for v in pair)
        if a == b:
            raise InputError(f"a link of the rig file's graph joins camera {a} to itself")
        integer(link.get("shared"), "a graph link's shared moments", 0, 10**9)
    tree = mapping(graph.get("tree", {}), "the rig file's graph tree")
    parent = {camera(k, "tree"): camera(v, "tree") for k, v in tree.items()}
    if "tree" not in graph:
        return
    for name in names[1:]:  # every camera reaches the reference, without a loop
        seen, at = {name}, name
        while at != names[0]:
            if at not in parent or parent[at] in seen:
                raise InputError(f"the rig file's graph tree does not link camera {name} to "
                                 f"the reference {names[0]}")
            at = parent[at]
            seen.add(at)


def _check_observations(observations, names: list[str], moments: list[str] | None) -> None:
    """A rig/2 file's ``observations``: each of one of its cameras and moments, with texts
    for ids and one (x, y) point and residual per id."""
    from .documents import array, listing, mapping, text

    for k, o in enumerate(listing(observations, "the rig file's observations")):
        where = f"observation {k + 1} of the rig file"
        mapping(o, where)
        if o.get("camera") not in names:
            raise InputError(f"{where} is of camera {_quoted(o.get('camera'))}, which is not "
                             "one of its cameras")
        moment = text(o.get("moment"), f"{where}'s moment")
        if moments is not None and moment not in moments:
            raise InputError(f"{where} is of moment {_quoted(moment)}, which is not one of "
                             "its moments")
        ids = [text(i, f"{where}'s ids") for i in listing(o.get("ids"), f"{where}'s ids")]
        pts = array(o.get("points_px"), f"{where}'s points_px", (None, 2), 1e9)
        res = array(o.get("residuals_px"), f"{where}'s residuals_px", (None, 2), 1e9)
        if not len(ids) == len(pts) == len(res):
            raise InputError(f"{where} needs one point and one residual per id")


def yaml_quoted(value: str) -> str:
    r"""A text as a double-quoted YAML scalar that OpenCV's FileStorage reads back as it was:
    backslashes, quotes, newlines, tabs and carriage returns escaped, other control
    characters (which no escape of OpenCV's reader holds) as ``?``.

    >>> print(yaml_quoted('say "hi"\nto C:\\'))
    "say \"hi\"\nto C:\\"
    """
    out = value.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")
    out = out.replace("\t", "\\t").replace("\r", "\\r")
    return '"' + "".join("?" if ord(ch) < 32 or ord(ch) == 127 else ch for ch in out) + '"'


def multirig_opencv_yaml(rig, rms_px: float | None = None) -> str:
    """OpenCV FileStorage YAML of N cameras (as ``cv2.calibrateMultiview`` returns them):
    ``nb_cameras``, and per camera k ``camera_name_k``, ``image_size_k``, ``K_k``,
    ``dist_k`` and the extrinsics ``R_k``, ``T_k`` (``X_k = R_k X_0 + T_k``, mm)."""
    out = f"%YAML:1.0\n---\nnb_cameras: {len(rig.names)}\n"
    for k, (name, cam) in enumerate(zip(rig.names, rig.cameras)):
        out += f"camera_name_{k}: {yaml_quoted(name)}\n"
        out += f"image_size_{k}: [ {int(cam.width)}, {int(cam.height)} ]\n"
        if cam.model == "fisheye":
            out += f"distortion_model_{k}: fisheye\n"
        out += _matrix_cv(f"K_{k}", cam.K) + _matrix_cv(f"dist_{k}", cam.dist_opencv()[None, :])
        out += _matrix_cv(f"R_{k}", rig.R[k]) + _matrix_cv(f"T_{k}", rig.T[k].reshape(3, 1))
    if rms_px is not None:
        out += f"rms_px: {_num(rms_px)}\n"
    return out


def _plain_distortion(cam: CameraModel, name: str, tool: str) -> None:
    if cam.skew != 0:
        raise InputError(f"camera {name} has a skew, which {tool} cannot hold")


#: The lens models each rig export can hold, for the check before a calibration and for
#: ``--model auto``'s candidates: Kalibr's radtan has k1, k2, p1, p2 only (brown5 with k3
#: held at 0 is radtan too, when named), mrcal has no Kannala-Brandt (fisheye) model.
EXPORT_MODELS = {"kalibr": ("pinhole", "radial2", "fisheye"),
                 "mrcal": ("pinhole", "radial2", "brown5", "rational8")}


def check_export_options(fmt: str, model: str, fix=(), free_skew: bool = False) -> None:
    """Refuse, before any image is read, a rig export that the models to be fitted cannot
    be written in: ``kalibr`` with rational8, or brown5 without ``k3`` fixed; ``mrcal``
    with fisheye. ``auto`` is not refused: its candidates are the format's
    (:data:`EXPORT_MODELS`)."""
    if fmt not in EXPORT_MODELS or model == "auto":
        return
    if fmt == "kalibr" and model == "brown5" and "k3" in fix:
        return
    if model not in EXPORT_MODELS[fmt]:
        hint = " (or brown5 with --fix k3)" if fmt == "kalibr" else ""
        raise InputError(f"--format {fmt} cannot hold the {model} model"
                         + (" (its k3 or rational terms)" if fmt == "kalibr" else "")
                         + f": use --model {', '.join(EXPORT_MODELS[fmt])}{hint}, or auto")


def check_export_camera(fmt: str, name: str, cam: CameraModel) -> None:
    """Refuse a camera file given to a rig that ``fmt`` cannot write (a skew, Kalibr's k3 or
    rational terms, mrcal's fisheye), before any image is read."""
    if fmt not in EXPORT_MODELS:
        return
    tool = "Kalibr" if fmt == "kalibr" else "mrcal"
    _plain_distortion(cam, name, tool)
    if fmt == "kalibr" and cam.model != "fisheye" and np.any(cam.dist[4:] != 0):
        raise InputError(f"camera {name}'s {cam.model} model has k3 or rational terms, "
                         "which Kalibr's radtan (k1, k2, p1, p2) cannot hold; calibrate with "
                         "--model radial2, or export to OpenCV or mrcal")
    if fmt == "mrcal" and cam.model not in MRCAL_MODELS:
        raise InputError(f"camera {name}'s {cam.model} model has no mrcal lens model; export "
                         "to OpenCV or Kalibr instead")


def kalibr_camchain(rig) -> str:
    """Kalibr's camchain YAML: per camera ``camera_model: pinhole``, ``intrinsics``
    [fu, fv, pu, pv], ``distortion_model`` (``radtan`` k1, k2, p1, p2; ``equidistant`` for
    fisheye), ``distortion_coeffs``, ``resolution``, ``cam_overlaps``, ``rostopic``, and from
    the second camera on ``T_cn_cnm1``: the 4x4 transform from camera n-1's frame to camera
    n's, in metres (ROS units). A camera whose model Kalibr cannot hold (k3 or rational
    terms) is refused by name."""
    import yaml

    doc = {}
    for k, (name, cam) in enumerate(zip(rig.names, rig.cameras)):
        _plain_distortion(cam, name, "Kalibr")
        d = cam.dist_opencv()
        if cam.model == "fisheye":
            model, coeffs = "equidistant", d
        else:
            if np.any(cam.dist[4:] != 0):
                raise InputError(f"camera {name}'s {cam.model} model has k3 or rational terms, "
                                 "which Kalibr's radtan (k1, k2, p1, p2) cannot hold; "
                                 "calibrate with --model radial2, or export to OpenCV or "
                                 "mrcal")
            model, coeffs = "radtan", cam.dist[:4]
        entry = {"camera_model": "pinhole",
                 "intrinsics": [float(cam.fx), float(cam.fy), float(cam.cx), float(cam.cy)],
                 "distortion_model": model,
                 "distortion_coeffs": [float(v) for v in coeffs],
                 "resolution": [int(cam.width), int(cam.height)],
                 "cam_overlaps": [j for j in range(len(rig.names)) if j != k],
                 "rostopic": f"/{name}/image_raw"}
        if k > 0:
            R = rig.R[k] @ rig.R[k - 1].T
            T = rig.T[k] - R @ rig.T[k - 1]
            M = np.eye(4)
            M[:3, :3], M[:3, 3] = R, T / 1000.0
            entry["T_cn_cnm1"] = [[float(v) for v in row] for row in M]
        doc[f"cam{k}"] = entry
    return yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)


MRCAL_MODELS = {"pinhole": ("LENSMODEL_PINHOLE", 0), "radial2": ("LENSMODEL_OPENCV4", 4),
                "brown5": ("LENSMODEL_OPENCV5", 5), "rational8": ("LENSMODEL_OPENCV8", 8)}


def mrcal_cameramodel(rig, camera) -> str:
    """mrcal's ``.cameramodel`` text of one camera: ``lensmodel`` (``LENSMODEL_PINHOLE``,
    ``OPENCV4``, ``OPENCV5``, ``OPENCV8``: OpenCV's coefficient order), ``intrinsics``
    [fx, fy, cx, cy, distortion...], ``extrinsics`` = mrcal's ``rt_cam_ref`` (rotation
    vector, then translation in metres) and ``imagersize``. mrcal has no Kannala-Brandt
    model: a fisheye camera is refused."""
    from .rotations import rotation_vector

    c = rig.index(camera)
    cam, name = rig.cameras[c], rig.names[c]
    _plain_distortion(cam, name, "mrcal")
    if cam.model not in MRCAL_MODELS:
        raise InputError(f"camera {name}'s {cam.model} model has no mrcal lens model; export "
                         "to OpenCV or Kalibr instead")
    lens, n = MRCAL_MODELS[cam.model]
    intr = [cam.fx, cam.fy, cam.cx, cam.cy, *cam.dist[:n]]
    rt = [*rotation_vector(rig.R[c]), *(rig.T[c] / 1000.0)]
    return ("# generated by circlecal; extrinsics are rt_cam_ref, metres\n"
            "{\n"
            f"    'lensmodel':  '{lens}',\n"
            f"    'intrinsics': [ {', '.join(_num(v) for v in intr)} ],\n"
            f"    'extrinsics': [ {', '.join(_num(v) for v in rt)} ],\n"
            f"    'imagersize': [ {int(cam.width)}, {int(cam.height)} ],\n"
            "}\n")


def rig_format_for(path: str, explicit: str | None = None) -> str:
    """The export format of a rig output: ``explicit``, else ``.json`` (rig/2) or
    ``.yaml``/``.yml`` (OpenCV FileStorage)."""
    if explicit:
        if explicit not in RIG_FORMATS:
            raise InputError(f"unknown rig format {explicit!r}; expected one of "
                             + ", ".join(RIG_FORMATS))
        from pathlib import Path

        if explicit == "mrcal" and Path(str(path)).is_file():
            raise InputError(f"output {path} is a file; --format mrcal writes a folder of "
                             "camera models")
        return check_extension(path, explicit)
    fmt = format_for(path)
    if fmt not in ("json", "opencv"):
        raise InputError(f"cannot tell the rig format of {path!r}: use .json, .yaml or "
                         "--format")
    return fmt


def multirig_outputs(res, path, format: str | None = None) -> tuple[str, dict]:
    """The files a rig export writes: (format, {path: content}). ``mrcal`` writes one
    ``<camera>.cameramodel`` per camera into the folder ``path``."""

    from .io import json_dumps

    fmt = rig_format_for(str(path), format)
    rig = res.rig
    if fmt == "json":
        return fmt, {path: json_dumps(rig2_document(res))}
    if fmt == "opencv":
        return fmt, {path: multirig_opencv_yaml(rig, res.rms_px)}
    if fmt == "kalibr":
        return fmt, {path: kalibr_camchain(rig)}
    return fmt, {mrcal_file(path, name): mrcal_cameramodel(rig, k)
                 for k, name in enumerate(rig.names)}


def mrcal_file(folder, name: str):
    """The path of camera ``name``'s ``.cameramodel`` in ``folder``: the name is checked
    against the safe set again (:mod:`circlecal.names`), so no name makes a path outside
    the folder."""
    from pathlib import Path

    from .names import check_camera_name

    file = Path(folder) / f"{check_camera_name(name)}.cameramodel"
    if file.parent != Path(folder):  # cannot happen for a safe name; checked all the same
        raise InputError(f"camera name {name!r} would write outside {folder}")
    return file


def save_multirig(res, path, format: str | None = None) -> str:
    """Write a rig of N cameras (see :func:`multirig_outputs`); returns the format."""
    from pathlib import Path

    from .io import write_files

    fmt, files = multirig_outputs(res, path, format)
    if fmt == "mrcal":
        Path(path).mkdir(parents=True, exist_ok=True)
    write_files(files)
    return fmt
