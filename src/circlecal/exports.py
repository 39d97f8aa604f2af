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
    """The export format of an output path: ``--format`` if given, else by extension
    (``.json`` circlecal, ``.yaml``/``.yml``/``.xml`` OpenCV)."""
    if explicit:
        if explicit not in FORMATS:
            raise InputError(f"unknown format {explicit!r}; expected one of "
                             + ", ".join(FORMATS))
        return explicit
    low = path.lower()
    if low.endswith(".json"):
        return "json"
    if low.endswith((".yaml", ".yml")):
        return "opencv"
    raise InputError(f"cannot tell the format of {path!r}: use .json, .yaml or --format")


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
    if rms_px is not None:
        out += f"avg_reprojection_error: {_num(rms_px)}\n"
    return out


def _matrix_ros(name: str, M: np.ndarray) -> str:
    M = np.atleast_2d(np.asarray(M, float))
    data = ", ".join(_num(v) for v in M.ravel())
    return f"{name}:\n  rows: {M.shape[0]}\n  cols: {M.shape[1]}\n  data: [{data}]\n"


def ros_camera_info(camera: CameraModel, name: str = "camera") -> str:
    """ROS ``camera_info`` YAML (camera_calibration_parsers layout): plumb_bob for up to 5
    coefficients, rational_polynomial for 8; identity rectification; P = [K | 0]."""
    d = camera.dist_opencv()
    model = "rational_polynomial" if len(d) == 8 else "plumb_bob"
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


def calibration_document(cal, images: list[str], target_name: str, options,
                         extra: dict | None = None) -> dict:
    """The ``circlecal.camera/1`` document of a :class:`~circlecal.calibrate.mono.Calibration`:
    the camera's core keys, then standard deviations, options and per-view poses and
    residuals."""
    from .rotations import rotation_matrix

    doc = cal.camera.to_dict()
    doc["rms_px"] = cal.rms_px
    doc["sigma_px"] = cal.bundle.sigma_px
    doc["std"] = dict(cal.std)
    doc["free"] = list(cal.bundle.free)
    doc["target"] = target_name
    doc["images"] = list(images)
    doc["options"] = {"model": options.model, "centers": options.centers,
                      "fix": list(options.fix), "free_skew": options.free_skew,
                      "tie_fxfy": options.tie_fxfy, "focal": options.focal,
                      "principal_point": options.principal_point, "loss": options.loss,
                      "outlier_sigma": options.outlier_sigma}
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
    if extra:
        doc.update(extra)
    return doc


def rig_document(res, extra: dict | None = None) -> dict:
    """The ``circlecal.rig/1`` document of a :class:`~circlecal.calibrate.stereo.StereoResult`:
    both cameras, R, T (X_right = R X_left + T, mm), E, F (ideal pixels), the RMS, standard
    deviations and the per-method comparison."""
    rig = res.rig
    doc = {"schema": "circlecal.rig/1", "left": rig.left.to_dict(), "right": rig.right.to_dict(),
           "R": rig.R.tolist(), "T": rig.T.tolist(), "E": rig.E.tolist(), "F": rig.F.tolist(),
           "rms_px": res.rms_px, "method": res.method,
           "rotation_std_deg": res.rotation_std_deg,
           "translation_std_mm": list(res.translation_std_mm),
           "baseline_mm": float(np.linalg.norm(rig.T)), "views": list(res.views),
           "skipped": list(res.skipped), "bias_free_rounds": res.rounds}
    methods = {}
    for name, value in res.compared.items():
        if name.endswith("_error"):
            methods[name[:-6]] = {"error": value}
        else:
            methods[name] = {"R": np.asarray(value[0]).tolist(), "T": np.asarray(value[1]).tolist()}
    doc["methods"] = methods
    doc["residuals_px"] = {"left": [r.tolist() for r in res.residuals_left],
                           "right": [r.tolist() for r in res.residuals_right]}
    doc["points_px"] = {"left": [np.asarray(o).tolist() for o in res.observations_left],
                        "right": [np.asarray(o).tolist() for o in res.observations_right]}
    if extra:
        doc.update(extra)
    return doc


def rig_from_document(doc: dict):
    """A :class:`~circlecal.triangulate.Rig` from a ``circlecal.rig/1`` document."""
    from .simulate.poses import check_rotation
    from .triangulate import Rig

    if not isinstance(doc, dict) or doc.get("schema") != "circlecal.rig/1":
        raise InputError("not a circlecal.rig/1 file")
    for key in ("left", "right", "R", "T"):
        if key not in doc:
            raise InputError(f"rig file lacks {key!r}")
    try:
        R = check_rotation(np.asarray(doc["R"], dtype=float), "rig R")
        T = np.asarray(doc["T"], dtype=float).reshape(3)
    except (TypeError, ValueError):
        raise InputError("rig R must be 3x3 and T 3 numbers") from None
    if not np.all(np.isfinite(T)):
        raise InputError("rig T must be finite")
    return Rig(CameraModel.from_dict(doc["left"]), CameraModel.from_dict(doc["right"]), R, T)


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
