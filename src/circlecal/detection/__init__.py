"""Detection: image -> candidate blobs -> sub-pixel edge points -> fitted ellipses -> ids.

Each stage is a small module with one config object: :mod:`.blobs` (local threshold),
:mod:`.edges` (sub-pixel edge points), :mod:`.ellipses` (robust conic fits),
:mod:`.identify` (assigning ellipses to target circles).
"""

from .ellipses import DetectedEllipse, EllipseConfig, detect_ellipses

__all__ = ["DetectedEllipse", "EllipseConfig", "detect_ellipses"]
