"""The real images that ship with circlecal (``circlecal/data``; provenance and licences in its
README.md and each folder's README.txt).

>>> problem_image().name
'cumcm2008a.jpg'
>>> len(image_set("boofcv-circle-asym"))
9
"""

from __future__ import annotations

from pathlib import Path

from .errors import InputError

#: The folder of the shipped data.
DATA_DIR = Path(__file__).resolve().parent / "data"


def problem_image() -> Path:
    """The origin problem's own image (CUMCM 2008 A, Fig. 3; 1024x768)."""
    return DATA_DIR / "cumcm2008a" / "cumcm2008a.jpg"


def image_set(name: str) -> list[Path]:
    """The images of a shipped photo set, sorted: ``boofcv-circle-asym`` (9 photos of a 4x5
    asymmetric grid) or ``boofcv-circle-hexagonal`` (7 photos of a hexagonal grid)."""
    folder = DATA_DIR / name
    if name.startswith(".") or not folder.is_dir():
        raise InputError(f"no shipped image set {name!r}")
    return sorted(folder.glob("*.jpg"))
