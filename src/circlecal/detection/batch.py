"""Detection of many images in worker processes, in the order given.

Calibration detects every image once; the images are independent, so they are shared among
worker processes (``jobs``, default all cores). Each worker reads and detects one image at a
time and returns what calibration needs; the results come back in the input order and are the
same, bit for bit, as with ``jobs=1`` (the same code on the same data, nothing shared).

An image where the target cannot be identified (:class:`~circlecal.errors.TargetNotFound`:
absent, or refused as ambiguous) comes back without a view and with the reason, so that a
calibration can leave it out and say why (:class:`SkippedImage`); an image that cannot be read
or is otherwise wrong is an error.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError, TargetNotFound
from ..parallel import parallel_map
from ..targets import Target


@dataclass(frozen=True)
class ImageDetection:
    """One image's outcome.

    Attributes
    ----------
    name : the image's file name
    size : (width, height), px
    view : the :class:`circlecal.calibration.mono.CalibrationView`, or None when the target is
        not in view
    reason : why there is no view ("" when there is one)
    """

    name: str
    size: tuple[int, int]
    view: object | None
    reason: str = ""


@dataclass(frozen=True)
class SkippedImage:
    """An image left out of a calibration because the target cannot be identified in it.

    Attributes
    ----------
    image : the image's file name
    reason : why, one line (the detection's refusal)
    camera : the camera whose image it is, in a rig ("" for one camera)
    moment : the moment it belongs to, in a rig (a stereo pair ``left|right``, or the file
        name shared across cameras; "" for one camera)
    """

    image: str
    reason: str
    camera: str = ""
    moment: str = ""

    @property
    def label(self) -> str:
        """How messages name it: the image, and in a rig its camera."""
        return f"{self.image} ({self.camera} camera)" if self.camera else self.image

    def to_document(self) -> dict:
        """``{image, reason}``, with ``camera`` and ``moment`` in a rig (docs/FORMATS.md)."""
        doc = {"image": self.image, "reason": self.reason}
        if self.camera:
            doc["camera"] = self.camera
        if self.moment:
            doc["moment"] = self.moment
        return doc

    @classmethod
    def from_document(cls, doc) -> SkippedImage:
        """The entry of a ``skipped_reasons`` list.

        Raises
        ------
        InputError for an entry that is not an object of texts with an ``image``.
        """
        if not isinstance(doc, dict) or not isinstance(doc.get("image"), str) or \
                not all(isinstance(doc.get(k, ""), str) for k in ("reason", "camera", "moment")):
            raise InputError("a skipped_reasons entry must be {image, reason[, camera, "
                             "moment]} texts")
        return cls(doc["image"], doc.get("reason", ""), doc.get("camera", ""),
                   doc.get("moment", ""))


#: Skipped images a message names before it only counts the rest.
NAMED_SKIPPED = 3


def skipped_summary(skipped: Sequence[SkippedImage]) -> str:
    """One short clause naming the images left out and why: the first
    :data:`NAMED_SKIPPED` with their reasons, then how many more.

    >>> skipped_summary([SkippedImage("a.png", "no target in view")])
    '1 image left out: a.png (no target in view)'
    """
    named = "; ".join(f"{s.label} ({s.reason})" for s in skipped[:NAMED_SKIPPED])
    more = len(skipped) - NAMED_SKIPPED
    return (f"{len(skipped)} image{'s' if len(skipped) != 1 else ''} left out: {named}"
            + (f"; and {more} more" if more > 0 else ""))


def detect_one(path: str | os.PathLike | np.ndarray, target: Target, name: str | None = None,
               method: str = "exact") -> ImageDetection:
    """Read and detect one image (a path or a grey array).

    Returns
    -------
    :class:`ImageDetection`; without a view, and with the reason, where the target cannot be
    identified (:class:`~circlecal.errors.TargetNotFound`, :class:`~circlecal.errors.ViewRefused`)

    Raises
    ------
    InputError for an unreadable image (truncated, too large, not an image), and for any
    other error than the target's absence or refusal (named by the image).
    """
    from ..calibration.mono import CalibrationView
    from ..io import as_grey, read_image
    from .pipeline import detect_target

    if isinstance(path, np.ndarray):
        name = name or "image"
        try:
            img = as_grey(path)
        except InputError as exc:
            raise InputError(f"{name}: {exc}") from None
    else:
        img, name = read_image(path), name or Path(path).name
    size = (int(img.shape[1]), int(img.shape[0]))
    try:
        det = detect_target(img, target, method)
    except TargetNotFound as exc:  # ViewRefused too: this view, not the input, is at fault
        return ImageDetection(name, size, None, " ".join(str(exc).split()))
    except InputError as exc:
        raise InputError(f"{name}: {exc}") from None
    return ImageDetection(name, size, CalibrationView.from_detection(name, det, target))


def _detect_task(args) -> ImageDetection:
    image, target, method, name = args
    return detect_one(image, target, name, method)


def detect_images(images: Sequence, target: Target, jobs: int | None = None,
                  progress: Callable[[str, float], None] | None = None,
                  method: str = "exact") -> list[ImageDetection]:
    """Detect the target in every image, in worker processes.

    Parameters
    ----------
    images : paths (or grey arrays) of the images, in order
    target : the target
    jobs : worker processes (default: all cores; 1 = in this process)
    progress : optional ``progress(label, fraction)``
    method : centre estimator of the detections

    Returns
    -------
    One :class:`ImageDetection` per image, in the input order.

    Raises
    ------
    InputError for the first image (in input order) that cannot be read or is wrong in
    itself; an image where the target cannot be identified is no error (its
    :class:`ImageDetection` has no view, and the reason).
    """
    images = list(images)
    names = [f"image {k}" if isinstance(img, np.ndarray) else Path(img).name
             for k, img in enumerate(images)]
    return parallel_map(_detect_task, [(img, target, method, nm) for img, nm in
                                       zip(images, names)], jobs, progress,
                        [f"detecting {nm}" for nm in names],
                        preload=["circlecal.detection.pipeline", "circlecal.calibration.mono"])
