"""The whole detection stage: image -> identified circles with centre estimates."""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from ..camera import CameraModel
from ..centers import CenterEstimate, estimate_centers
from ..errors import InputError, TargetNotFound
from ..targets import Target
from .blobs import is_noisy
from .ellipses import DetectedEllipse, EllipseConfig, detect_ellipses
from .identify import identify

#: Smallest image side (px) detection accepts: five circles of a few pixels need this much.
MIN_IMAGE_SIDE = 16


@dataclass(frozen=True)
class Detection:
    """Identified circles of one image.

    Attributes
    ----------
    ids : list of str, the circles found, in target order
    ellipses : list of :class:`DetectedEllipse`, same order
    centers : :class:`CenterEstimate`
    width, height : image size
    timings : seconds per stage ("blobs", "ellipses", "identify", "centers", "total")
    """

    ids: list[str]
    ellipses: list[DetectedEllipse]
    centers: CenterEstimate
    width: int
    height: int
    timings: dict = field(default_factory=dict, compare=False)

    def to_document(self, target: Target, image_name: str = "image",
                    camera: CameraModel | None = None) -> dict:
        """The ``circlecal.detection/1`` document (see :func:`detection_document`)."""
        return detection_document(self, target, image_name, camera)


def detect_target(img: np.ndarray, target: Target, method: str = "exact",
                  camera: CameraModel | None = None,
                  config: EllipseConfig | None = None) -> Detection:
    """Detect, identify and locate the target's circles in a grey image.

    Raises
    ------
    TargetNotFound when no circle of the target can be identified (its subclass ViewRefused
    when circles are found but which ones they are cannot be told); InputError for an image
    that is not grey or too small, or a camera of another size.
    """
    if img.ndim != 2:
        raise InputError("detection needs a single-channel (grey) image")
    H, W = img.shape
    if min(H, W) < MIN_IMAGE_SIDE:
        raise InputError(f"the image is {W}x{H}: too small to hold a target (at least "
                         f"{MIN_IMAGE_SIDE}x{MIN_IMAGE_SIDE} px)")
    if camera is not None and camera.size != (W, H):
        raise InputError(f"the camera is {camera.width}x{camera.height} but the image is "
                         f"{W}x{H}")
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    cfg = config or EllipseConfig()
    try:
        ellipses, assignment = _identified(img, target, cfg, timings)
    except TargetNotFound as exc:
        ellipses, assignment, failure = [], {}, exc
    if len(assignment) < len(target) and not cfg.blobs.smooth and is_noisy(img):
        # a second look at a noisy image (a thermal camera's): its circles' masks torn by
        # the noise are whole in the image smoothed by a pixel; the look that identifies
        # more of the target stands (the first, where both identify as many)
        second = replace(cfg, blobs=replace(cfg.blobs, smooth=True))
        try:
            more = _identified(img, target, second, timings)
        except TargetNotFound as exc:
            failure = exc if not assignment else None
        else:
            if len(more[1]) > len(assignment):
                ellipses, assignment = more
    if not assignment:
        raise failure
    ids = [i for i in target.ids if i in assignment]
    chosen = [ellipses[assignment[i]] for i in ids]
    t2 = time.perf_counter()
    centers = _estimate(ids, chosen, target, method, camera)
    t3 = time.perf_counter()
    timings["centers"] = t3 - t2
    timings["total"] = t3 - t0
    return Detection(ids, chosen, centers, W, H, timings)


def _identified(img, target: Target, config: EllipseConfig, timings: dict):
    """The ellipses of an image and the target's ids among them (id -> ellipse index).

    Raises
    ------
    TargetNotFound where there are none.
    """
    H, W = img.shape
    ellipses = detect_ellipses(img, target.dark_on_light, config, timings)
    if not ellipses:
        raise TargetNotFound("no target in view: no elliptic blob was found")
    t1 = time.perf_counter()
    assignment = identify(ellipses, target, (W, H))
    timings["identify"] = time.perf_counter() - t1
    if not assignment:
        raise TargetNotFound(f"no target in view: {len(ellipses)} ellipses found, but none "
                             f"could be identified as circles of {target.name!r}")
    return ellipses, assignment


def _estimate(ids, ellipses, target, method, camera):
    return estimate_centers(ids, [e.edge_points for e in ellipses], target, method, camera,
                            conics=[e.conic for e in ellipses],
                            weights=[e.edge_weights for e in ellipses])


def reestimate(det: Detection, target: Target, method: str,
               camera: CameraModel | None = None) -> CenterEstimate:
    """Centres of an existing detection by another method, without detecting again."""
    return _estimate(det.ids, det.ellipses, target, method, camera)


def detection_document(det: Detection, target: Target, image_name: str,
                       camera: CameraModel | None = None) -> dict:
    """The ``circlecal.detection/1`` JSON document (docs/FORMATS.md)."""
    from ..cumcm import problem_frame_mm

    circles = []
    for k, (cid, e) in enumerate(zip(det.ids, det.ellipses)):
        rec = {"id": cid, "target_mm": target.centers[target.index_of(cid)].tolist(),
               "center_px": det.centers.centers[k].tolist(),
               "ellipse": {"center_px": e.center.tolist(), "axes_px": e.axes.tolist(),
                           "angle_deg": float(np.degrees(e.angle))},
               "edge_points": len(e.edge_points), "fit_rms_px": e.fit_rms}
        if camera is not None and target.name == "cumcm2008":
            # the origin problem's frame needs its pixel size (3.78 px/mm): only its target
            rec["center_problem_mm"] = problem_frame_mm(det.centers.centers[k][None],
                                                        camera)[0].tolist()
        circles.append(rec)
    return {"schema": "circlecal.detection/1", "image": image_name, "width": det.width,
            "height": det.height, "target": target.name, "method": det.centers.method,
            "method_detail": det.centers.detail, "circles": circles}
