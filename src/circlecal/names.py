"""Camera names: the safe set every name of a rig's camera is checked against where it enters
(a rig calibration, a :class:`~circlecal.triangulate.MultiRig`, a rig file, the command
line), and the references that pick a camera by name or by position.

A camera name becomes part of files and of other tools' documents: mrcal's exporter writes
``<name>.cameramodel`` into the output folder, OpenCV's YAML and Kalibr's camchain quote it,
the covariance of a rig names its parameters ``<name>.<parameter>``, and the command line
picks cameras as ``NAME=`` or by their number. So a name is

- 1 to :data:`MAX_NAME_LENGTH` characters of letters, digits, ``_`` and ``-``, starting with
  a letter or ``_`` (no ``/``, ``..``, ``.``, spaces, quotes or newlines: never a path, never
  a break in a YAML or a parameter name; never all digits, which would read as a position);
- not ``view`` followed by digits: the covariance names the board poses ``view0.rx`` ...;
- unique in its rig, ignoring case (two files ``A.cameramodel`` and ``a.cameramodel`` are
  one file on a case-insensitive file system).

>>> check_camera_names(["cam0", "left-1", "_ir"])
['cam0', 'left-1', '_ir']
>>> camera_reference("2", ["a", "b", "c"]), camera_reference("c", ["a", "b", "c"])
(1, 2)
"""

from __future__ import annotations

import re
from collections.abc import Sequence

from .errors import InputError

#: The longest camera name, characters; the most cameras a rig may have (here, where every
#: reader of a rig can take it without loading the calibration's modules).
MAX_NAME_LENGTH = 32
MAX_CAMERAS = 16
NAME_RULE = (f"1 to {MAX_NAME_LENGTH} letters, digits, '_' or '-', starting with a letter or "
             "'_'")
_NAME = re.compile(rf"[A-Za-z_][A-Za-z0-9_-]{{0,{MAX_NAME_LENGTH - 1}}}")
_RESERVED = re.compile(r"view[0-9]+")


def check_camera_name(name) -> str:
    """A camera name of the safe set (see the module's description).

    Raises
    ------
    InputError naming the name (quoted, so a newline or a quote in it shows) and the rule.
    """
    if not isinstance(name, str):
        raise InputError(f"a camera name must be a text, not {type(name).__name__}")
    shown = repr(name) if len(name) <= 40 else repr(name[:37]) + "..."
    if not _NAME.fullmatch(name):
        hint = " (a number would read as a camera's position)" if name.isdigit() else ""
        raise InputError(f"camera name {shown} is not {NAME_RULE}{hint}")
    if _RESERVED.fullmatch(name):
        raise InputError(f"camera name {shown} is reserved: a rig's covariance names the "
                         "board poses view0, view1, ...")
    return name


def check_camera_names(names: Sequence) -> list[str]:
    """The names of a rig's cameras: each of the safe set, none repeated (ignoring case).

    Raises
    ------
    InputError for the first bad name, or the first repeated one.
    """
    if isinstance(names, str):
        raise InputError("camera names must be a list of texts, not one text")
    out = [check_camera_name(n) for n in names]
    seen: dict[str, str] = {}
    for n in out:
        if n.lower() in seen:
            same = "twice" if seen[n.lower()] == n else f"beside {seen[n.lower()]!r} (names " \
                "differing only in case would share a file)"
            raise InputError(f"camera name {n!r} is given {same}; each camera needs its own "
                             "name")
        seen[n.lower()] = n
    return out


def camera_reference(key: str, names: Sequence[str]) -> int:
    """The 0-based position of the camera a command-line reference means: a camera's number
    from 1 (all digits; no name is all digits), else its name.

    Raises
    ------
    InputError naming the reference with the rig's numbers and names, 1-based.
    """
    key = key.strip()
    if key.isascii() and key.isdigit():
        k = int(key) if len(key) <= 6 else 0
        if 1 <= k <= len(names):
            return k - 1
        raise InputError(f"there is no camera {key[:8]}: the cameras are 1 to {len(names)} ("
                         + ", ".join(names) + ")")
    if key in names:
        return list(names).index(key)
    raise InputError(f"no camera named {key!r} (cameras: " + ", ".join(names) + ")")


# ---------------------------------------------------------------------- covariance keys
#: The parameters of one camera a rig's covariance may hold: its intrinsics, then its
#: extrinsics (rotation vector, radians; translation, mm).
EXTRINSIC_NAMES = ("rx", "ry", "rz", "tx", "ty", "tz")
_BOARD_POSE = re.compile(r"view[0-9]+\.(rx|ry|rz|tx|ty|tz)")


def covariance_keys(parameters: Sequence[str], names: Sequence[str],
                    aliases: dict[str, int] | None = None) -> list[tuple[int, str] | None]:
    """Each covariance parameter's key ``(camera position, parameter)``, or None for a board
    pose (``view{k}.*``).

    A parameter text ``<camera>.<parameter>`` is matched whole against every camera name and
    parameter name, never split on ``.``: what a name holds cannot move an entry to another
    camera. ``aliases`` gives other prefixes of a camera's extrinsics (a rig/1 file names
    the right camera's ``rig.rx..tz``).

    Raises
    ------
    InputError for a parameter that is neither a camera's nor a board pose's, or one named
    twice.

    >>> covariance_keys(["a.fx", "b.rx", "view0.tz"], ["a", "b"])
    [(0, 'fx'), (1, 'rx'), None]
    >>> covariance_keys(["left.k1", "rig.tz"], ["left", "right"], {"rig": 1})
    [(0, 'k1'), (1, 'tz')]
    """
    from .camera import INTRINSIC_NAMES

    table = {f"{n}.{p}": (c, p) for c, n in enumerate(names)
             for p in (*INTRINSIC_NAMES, *EXTRINSIC_NAMES)}
    for prefix, c in (aliases or {}).items():
        table.update({f"{prefix}.{p}": (c, p) for p in EXTRINSIC_NAMES})
    out, seen = [], set()
    for p in parameters:
        if not isinstance(p, str):
            raise InputError("covariance parameter names must be texts")
        if p in seen:
            raise InputError(f"the covariance names the parameter {p[:60]!r} twice")
        seen.add(p)
        if p in table:
            out.append(table[p])
        elif _BOARD_POSE.fullmatch(p):
            out.append(None)
        else:
            raise InputError(f"the covariance names a parameter {p[:60]!r} of no camera of "
                             "the rig (expected <camera>.<parameter> or view<k>.<pose>)")
    return out
