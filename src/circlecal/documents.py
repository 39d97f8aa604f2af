"""Strict JSON documents: one parser for every JSON file circlecal reads, and typed access to
their fields.

Every reader of a document (CAMERA.json, RIG.json of schema rig/1 and rig/2, POSE.json, a
target spec in JSON) parses it with :func:`parse_json` and takes its values through the
accessors here, so that one set of rules holds everywhere:

- a key repeated in one object is refused (``json`` would keep the last one silently, so a
  typo'd duplicate would change the file's meaning without a word);
- arrays and objects nested deeper than :data:`MAX_DEPTH` are refused before parsing (the
  parser recurses, and a file nested 100,000 deep would exhaust the interpreter's stack);
- an integer literal of more than :data:`MAX_INT_DIGITS` digits, ``NaN`` and ``Infinity``
  are refused by the parser; a float literal beyond a double's range (``1e999``) parses as
  infinity, which every accessor here refuses (checked at the field, not by a parser hook:
  a hook per float doubles the parsing time of a rig's covariance);
- a bool is not a number and a text is not a number: ``true`` is not a width and ``"500"``
  not a focal length (``numpy.asarray`` would take both);
- an array has the shape its field needs, and a number lies in its field's range.

Each refusal is an :class:`~circlecal.errors.InputError` naming the file or field.

>>> parse_json('{"width": 640}', "camera file")
{'width': 640}
>>> array([[1, 0], [0, 1]], "R", (2, 2)).tolist()
[[1.0, 0.0], [0.0, 1.0]]
"""

from __future__ import annotations

import json
import math
import re
from typing import Any

import numpy as np

from .errors import InputError

#: The deepest nesting of arrays and objects a document may have (circlecal's own go five
#: deep: a rig's observations, each a list of points of two numbers).
MAX_DEPTH = 32
#: The most digits an integer literal may have (no field needs more than an image side or a
#: count; 20 digits hold every 64-bit integer).
MAX_INT_DIGITS = 20

# a JSON string literal (escapes included), and any character that is not a bracket: what
# the depth check skips
_STRING = re.compile(r'"[^"\\]*(?:\\.[^"\\]*)*"', re.S)
_NOT_BRACKET = re.compile(r"[^\[\]{}]+")
_JSON_NUMBERS = {int, float}  # bool is a type of its own: type(True) is bool


def nesting_depth(text: str) -> int:
    """The deepest nesting of arrays and objects in JSON text (brackets inside strings do
    not count); linear in the text, without recursion.

    >>> nesting_depth('{"a": [[1, 2], "]]]"], "b": {}}')
    3
    """
    brackets = _NOT_BRACKET.sub("", _STRING.sub("", text))
    if not brackets:
        return 0
    codes = np.frombuffer(brackets.encode("ascii"), np.uint8)
    steps = np.where((codes == ord("[")) | (codes == ord("{")), 1, -1)
    return int(np.cumsum(steps).max())


def parse_json(text: str, what: str) -> Any:
    """A JSON document from its text, under the rules of this module.

    Parameters
    ----------
    text : the document
    what : how errors name it, e.g. ``"camera file cam.json"``

    Raises
    ------
    InputError for text that is not JSON, a repeated key, nesting beyond :data:`MAX_DEPTH`,
    an integer of more than :data:`MAX_INT_DIGITS` digits, NaN or Infinity. (A float beyond
    a double's range is infinity here, refused by the accessor that reads it.)
    """
    depth = nesting_depth(text)
    if depth > MAX_DEPTH:
        raise InputError(f"{what} nests arrays and objects {depth} deep; the limit is "
                         f"{MAX_DEPTH}")

    def unique(pairs):
        seen = set()
        for key, _ in pairs:
            if key in seen:
                raise InputError(f"{what} has a duplicate key {key!r} in one object")
            seen.add(key)
        return dict(pairs)

    def integer(literal: str) -> int:
        digits = len(literal.lstrip("-"))
        if digits > MAX_INT_DIGITS:
            raise InputError(f"{what} holds an integer of {digits} digits; the limit is "
                             f"{MAX_INT_DIGITS}")
        return int(literal)

    def constant(name: str):
        raise InputError(f"{what} contains {name}, which is not a number")

    try:
        return json.loads(text, object_pairs_hook=unique, parse_int=integer,
                          parse_constant=constant)
    except json.JSONDecodeError as exc:
        raise InputError(f"{what} is not valid JSON: {exc.msg} at line {exc.lineno}") \
            from None
    except RecursionError:  # beyond the depth check's reach (it counts brackets only)
        raise InputError(f"{what} nests too deeply to be read") from None


# ---------------------------------------------------------------------- typed access
def is_number(value) -> bool:
    """A JSON number: an int or a float, never a bool (``True`` is an ``int`` to Python).

    >>> [is_number(v) for v in (1, 2.5, True, "3", None)]
    [True, True, False, False, False]
    """
    return isinstance(value, (int, float, np.integer, np.floating)) and \
        not isinstance(value, (bool, np.bool_))


def number(value, what: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    """A finite number within ``[lo, hi]``.

    Raises
    ------
    InputError naming ``what``: a bool, a text, a non-finite number or one out of range.
    """
    if not is_number(value):
        raise InputError(f"{what} must be a number, not {_shown(value)}")
    try:
        v = float(value)
    except OverflowError:
        raise InputError(f"{what} is too large") from None
    if not math.isfinite(v):
        raise InputError(f"{what} must be a finite number")
    if not lo <= v <= hi:
        raise InputError(f"{what} must lie within {lo:g}..{hi:g}, not {v:g}")
    return v


def integer(value, what: str, lo: int, hi: int) -> int:
    """A whole number (an int, not a bool, not 640.0) within ``[lo, hi]``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise InputError(f"{what} must be a whole number, not {_shown(value)}")
    if not lo <= value <= hi:
        raise InputError(f"{what} must lie within {lo}..{hi}, not {value}")
    return int(value)


def text(value, what: str, max_length: int = 10_000) -> str:
    """A string of at most ``max_length`` characters."""
    if not isinstance(value, str):
        raise InputError(f"{what} must be a text, not {_shown(value)}")
    if len(value) > max_length:
        raise InputError(f"{what} is {len(value)} characters long; the limit is {max_length}")
    return value


def mapping(value, what: str) -> dict:
    """A JSON object."""
    if not isinstance(value, dict):
        raise InputError(f"{what} must be an object, not {_shown(value)}")
    return value


def listing(value, what: str, max_items: int | None = None) -> list:
    """A JSON array of at most ``max_items`` entries."""
    if not isinstance(value, list):
        raise InputError(f"{what} must be a list, not {_shown(value)}")
    if max_items is not None and len(value) > max_items:
        raise InputError(f"{what} has {len(value)} entries; the limit is {max_items}")
    return value


def array(value, what: str, shape: tuple[int | None, ...], bound: float = math.inf
          ) -> np.ndarray:
    """A float array from nested JSON arrays of numbers of ``shape`` (None: any length),
    every entry finite and within ``+-bound``.

    Raises
    ------
    InputError naming ``what`` and the shape it needs: a ragged or wrongly sized array, an
    entry that is a bool, a text or null.

    >>> array([1, 2, 3], "T", (3,)).tolist()
    [1.0, 2.0, 3.0]
    >>> array([1, "2", 3], "T", (3,))
    Traceback (most recent call last):
    ...
    circlecal.errors.InputError: T must be 3 finite numbers
    """
    def describe() -> str:
        if len(shape) == 1:
            return f"{shape[0] if shape[0] is not None else 'a list of'} finite numbers"
        return "a " + "x".join("N" if n is None else str(n) for n in shape) + \
            " array of finite numbers"

    def check(v, dims) -> bool:
        if isinstance(v, np.ndarray):  # from Python callers: a real array of the shape
            return v.dtype.kind in "iuf" and v.ndim == len(dims) and all(
                d is None or d == n for d, n in zip(dims, v.shape))
        if not isinstance(v, (list, tuple)) or (dims[0] is not None and len(v) != dims[0]):
            return False
        if len(dims) == 1:  # the common case first, at C speed: JSON's own ints and floats
            return set(map(type, v)) <= _JSON_NUMBERS or all(is_number(x) for x in v)
        return all(check(x, dims[1:]) for x in v)

    if not check(value, shape):
        raise InputError(f"{what} must be {describe()}")
    if len(value) == 0:
        return np.zeros((0, *(d or 0 for d in shape[1:])))
    try:
        out = np.array(value, dtype=float)
    except ValueError:  # ragged rows along a free dimension
        out = None
    if out is None or out.ndim != len(shape):
        raise InputError(f"{what} must be {describe()} (its rows differ in length)")
    if not np.all(np.isfinite(out)):
        raise InputError(f"{what} must hold finite numbers")
    if np.abs(out).max() > bound:
        raise InputError(f"{what} must hold numbers within +-{bound:g}")
    return out


def _shown(value) -> str:
    """A value as an error quotes it: short, one line."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "null"
    if isinstance(value, (dict, list)):
        return "an object" if isinstance(value, dict) else "a list"
    s = repr(value)
    return s if len(s) <= 40 else s[:37] + "..."
