"""Detection of many images in worker processes, in the order given.

Calibration detects every image once; the images are independent, so they are shared among
worker processes (``jobs``, default all cores). Each worker reads and detects one image at a
time and returns what calibration needs; the results come back in the input order and are the
same, bit for bit, as with ``jobs=1`` (the same code on the same data, nothing shared).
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


def detect_one(path: str | os.PathLike | np.ndarray, target: Target, name: str | None = None,
               method: str = "exact") -> ImageDetection:
    """Read and detect one image (a path or a grey array).

    Raises
    ------
    InputError for an unreadable image, and for any error but the target's absence (named by
    the image).
    """
    from ..calibration.mono import CalibrationView
    from ..io import read_image
    from .pipeline import detect_target

    if isinstance(path, np.ndarray):
        img, name = path, name or "image"
    else:
        img, name = read_image(path), name or Path(path).name
    size = (int(img.shape[1]), int(img.shape[0]))
    try:
        det = detect_target(img, target, method)
    except TargetNotFound as exc:
        return ImageDetection(name, size, None, str(exc))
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
    InputError for the first image (in input order) that cannot be read or detected.
    """
    images = list(images)
    names = [f"image {k}" if isinstance(img, np.ndarray) else Path(img).name
             for k, img in enumerate(images)]
    return parallel_map(_detect_task, [(img, target, method, nm) for img, nm in
                                       zip(images, names)], jobs, progress,
                        [f"detecting {nm}" for nm in names],
                        preload=["circlecal.detection.pipeline", "circlecal.calibration.mono"])
