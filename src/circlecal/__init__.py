"""circlecal: bias-free camera calibration and binocular positioning from circle targets.

Stages, each callable on its own (data flows one way):
:mod:`circlecal.camera` (lens models), :mod:`circlecal.conics` (conic algebra),
:mod:`circlecal.targets` (target geometry), :mod:`circlecal.simulate` (ground-truth renderer).
"""

__version__ = "0.1.0"
