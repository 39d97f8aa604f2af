"""Error types. Every error a user can cause is an :class:`InputError`; the CLI turns it into
one line ``circlecal: error: ...`` and a non-zero exit."""


class CirclecalError(Exception):
    """Base class of circlecal's own errors."""


class InputError(CirclecalError, ValueError):
    """Bad input: a malformed file, an impossible parameter, a target not in view."""


class TargetNotFound(InputError):
    """The image does not show the target (no circle could be identified)."""
