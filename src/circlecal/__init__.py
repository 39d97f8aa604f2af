"""circlecal: bias-free camera calibration and binocular positioning from circle targets.

The public API is flat: ``import circlecal`` and call, for example,
``circlecal.calibrate(images, "cumcm2008")``. Names are loaded on first use, so importing the
package stays cheap. The subpackages hold the stages (:mod:`circlecal.detection`,
:mod:`circlecal.calibration`, :mod:`circlecal.simulate`, ...) for those who need them.
"""

from __future__ import annotations

import importlib

__version__ = "0.2.0"

#: public name -> (module, attribute), with one line of purpose each
_EXPORTS = {
    # targets
    "Target": ("targets", "Target"),  # a planar circle target (ids, centres, radii, mm)
    "load_target": ("targets", "load_target"),  # a built-in name or a YAML/JSON target file
    # cameras
    "Camera": ("camera", "CameraModel"),  # a lens model: project, undistort, K, dist
    "load_camera": ("api", "load_camera"),  # the Camera of a CAMERA.json
    # the tasks
    "detect": ("api", "detect"),  # one image -> identified circles and their centre images
    "detect_views": ("api", "detect_views"),  # many images of many cameras, in worker processes
    "calibrate": ("api", "calibrate"),  # images of one camera -> Calibration
    "calibrate_rig": ("api", "calibrate_rig"),  # images of 2..16 cameras -> RigCalibration
    "calibrate_stereo": ("api", "calibrate_stereo"),  # image pairs of two cameras -> StereoResult
    "render": ("api", "render"),  # a target seen by a camera, with exact ground truth
    # results and models
    "Detection": ("detection.pipeline", "Detection"),  # ids, ellipses, centres of one image
    "Calibration": ("calibration.mono", "Calibration"),  # camera + covariance; save, load
    "CalibrationOptions": ("calibration.mono", "CalibrationOptions"),  # model, fix, ...
    "RigCalibration": ("calibration.multirig", "RigCalibration"),  # N cameras; save, triangulate
    "StereoResult": ("calibration.stereo", "StereoResult"),  # two cameras + diagnostics; save
    "Rig": ("triangulate", "Rig"),  # two cameras and X_right = R X_left + T; triangulate, load
    "load_rig": ("api", "load_rig"),  # the Rig of a two-camera RIG.json
    "MultiRig": ("triangulate", "MultiRig"),  # N cameras and extrinsics; triangulate, load
    "load_multirig": ("api", "load_multirig"),  # the MultiRig of any RIG.json (rig/1 or rig/2)
    "Rendering": ("simulate.render", "Rendering"),  # a rendered image and its truth
    # errors
    "InputError": ("errors", "InputError"),  # bad input: a file, a parameter, a scene
    "TargetNotFound": ("errors", "TargetNotFound"),  # the image does not show the target
    "ViewRefused": ("errors", "ViewRefused"),  # circles found, but which ones cannot be told
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        module, attr = _EXPORTS[name]
        value = getattr(importlib.import_module(f".{module}", __name__), attr)
        globals()[name] = value  # later lookups skip this function
        return value
    raise AttributeError(f"module 'circlecal' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
