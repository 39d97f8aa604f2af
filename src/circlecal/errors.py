"""Error types. Every error a user can cause is an :class:`InputError`; the CLI turns it into
one line ``circlecal: error: ...`` and a non-zero exit.

Detection tells two kinds apart, so that a batch can leave out what a single image cannot
settle and still stop at what is wrong with the input itself:

- :class:`TargetNotFound` (and its :class:`ViewRefused`): this image does not let the target
  be identified. A calibration leaves such an image out and names it with the reason.
- any other :class:`InputError`: the input is wrong (an unreadable or truncated image, one
  too large, of the wrong size for the camera, a bad target spec). Always an error.
"""


class CirclecalError(Exception):
    """Base class of circlecal's own errors."""


class InputError(CirclecalError, ValueError):
    """Bad input: a malformed file, an impossible parameter, a target not in view."""


class TargetNotFound(InputError):
    """The image does not show the target (no circle could be identified)."""


class ViewRefused(TargetNotFound):
    """The image shows circles, but which circles of the target they are cannot be told: a
    grid only partly visible whose place on the target is ambiguous, a symmetric layout the
    view cannot orient, two copies of the target, or circles the rest of the image
    contradicts (not the target's size, a larger printed grid). A property of this view, not
    of the input: another view of the same target may be identified."""


class WorkerError(CirclecalError):
    """The worker processes could not start or broke (not a fault of the input): the same
    work runs in one process with ``jobs=1`` (``--jobs 1``)."""
