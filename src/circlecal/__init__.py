"""circlecal: bias-free camera calibration and binocular positioning from circle targets.

Stages, each callable on its own (data flows one way):
:mod:`circlecal.camera` (lens models), :mod:`circlecal.conics` (conic algebra),
:mod:`circlecal.targets` (target geometry), :mod:`circlecal.simulate` (ground-truth renderer).
"""

import os as _os

# OpenCV logs decoder warnings to stderr ("PNG input buffer is incomplete"); circlecal reports
# every failure itself as one line, so OpenCV's own log is switched off.
_os.environ.setdefault("OPENCV_LOG_LEVEL", "OFF")

__version__ = "0.1.0"
