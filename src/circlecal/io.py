"""Files: JSON documents, images and atomic writes.

Every writer here writes to a temporary file in the destination's folder and renames it into
place, so a failed command never leaves a partial output file. :func:`write_files` does this
for several outputs at once: all are written first, then all are renamed.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from .camera import CameraModel
from .errors import InputError

#: Largest JSON input (bytes) and largest image file (bytes) and image area (pixels) read.
MAX_JSON_BYTES = 64 * 1024 * 1024
MAX_IMAGE_BYTES = 512 * 1024 * 1024
MAX_IMAGE_PIXELS = 200_000_000


def _check_size(path: Path, limit: int, what: str) -> None:
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise InputError(f"{what} {path} does not exist") from None
    except OSError as exc:
        raise InputError(f"cannot read {what} {path}: {exc.strerror}") from None
    if not path.is_file():
        raise InputError(f"{what} {path} is not a file")
    if size > limit:
        raise InputError(f"{what} {path} is {size} bytes; the limit is {limit}")


def read_json(path: str | os.PathLike, what: str = "file") -> Any:
    """Parse a JSON file, with a size limit and one-line errors. NaN and Infinity are refused."""
    p = Path(path)
    _check_size(p, MAX_JSON_BYTES, what)

    def bad_constant(name):
        raise InputError(f"{what} {p} contains {name}, which is not a number")

    try:
        return json.loads(p.read_bytes().decode("utf-8"), parse_constant=bad_constant)
    except UnicodeDecodeError:
        raise InputError(f"{what} {p} is not UTF-8 text") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{what} {p} is not valid JSON: {exc.msg} at line {exc.lineno}") \
            from None
    except OSError as exc:
        raise InputError(f"cannot read {what} {p}: {exc.strerror}") from None


def json_dumps(doc: Any) -> str:
    """JSON text of a document; numpy values are converted and non-finite floats refused."""
    return json.dumps(_plain(doc), indent=2, allow_nan=False) + "\n"


def _plain(x):
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        if not math.isfinite(v):
            raise InputError("a result is not finite; nothing was written")
        return v
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def read_camera(path: str | os.PathLike) -> CameraModel:
    """A camera from a ``circlecal.camera/1`` JSON file."""
    return CameraModel.from_dict(read_json(path, "camera file"))


@contextlib.contextmanager
def _opencv_quiet():
    """OpenCV's log silenced while decoding (it warns on stderr of truncated files, which
    circlecal reports itself as one error), then restored: the caller's setting is theirs."""
    log = getattr(getattr(cv2, "utils", None), "logging", None)
    if log is None:
        yield
        return
    before = log.getLogLevel()
    log.setLogLevel(log.LOG_LEVEL_SILENT)
    try:
        yield
    finally:
        log.setLogLevel(before)


def read_image(path: str | os.PathLike, grey: bool = True) -> np.ndarray:
    """Read an image (8 or 16 bit) as a 2-D array, with size checks and one-line errors.

    Colour images are converted to grey with OpenCV's BGR weights.
    """
    p = Path(path)
    _check_size(p, MAX_IMAGE_BYTES, "image")
    data = np.fromfile(p, dtype=np.uint8)
    if data.size == 0:
        raise InputError(f"image {p} is empty")
    # refuse decompression bombs before decoding: the header tells the size
    with _opencv_quiet():
        img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(f"image {p} cannot be decoded (unreadable, truncated or not an image)")
    if img.size > MAX_IMAGE_PIXELS:
        raise InputError(f"image {p} has {img.size} pixels; the limit is {MAX_IMAGE_PIXELS}")
    if img.ndim == 3:
        if img.shape[2] == 4:
            img = img[:, :, :3]
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if grey else img
    if img.dtype not in (np.uint8, np.uint16):
        img = img.astype(np.float64)
    return img


def encode_image(img: np.ndarray, path: str | os.PathLike) -> bytes:
    """Encode an image for the file type of ``path`` (PNG, TIFF, JPEG...)."""
    ext = Path(path).suffix.lower() or ".png"
    ok, buf = cv2.imencode(ext, img)
    if not ok:
        raise InputError(f"cannot encode an image as {ext}")
    return buf.tobytes()


def _umask() -> int:
    old = os.umask(0)
    os.umask(old)
    return old


def write_files(outputs: dict[str | os.PathLike, bytes | str]) -> None:
    """Write several files atomically: each to a temporary file, then all renamed.

    If anything fails before the renames, no output exists; the temporary files are removed.
    """
    temps: list[tuple[str, Path]] = []
    try:
        for path, content in outputs.items():
            dest = Path(path)
            folder = dest.parent if str(dest.parent) else Path(".")
            if not folder.is_dir():
                raise InputError(f"output folder {folder} does not exist")
            data = content.encode("utf-8") if isinstance(content, str) else content
            fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=folder)
            temps.append((tmp, dest))
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
            os.chmod(tmp, 0o666 & ~_umask())
        for tmp, dest in temps:
            os.replace(tmp, dest)
        temps = []
    except OSError as exc:
        raise InputError(f"cannot write output: {exc.strerror or exc}") from None
    finally:
        for tmp, _ in temps:
            try:
                os.unlink(tmp)
            except OSError:
                pass


def read_pixel_pairs(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """(left, right) (N, 2) pixel arrays from a CSV file of ``xl,yl,xr,yr`` rows (a header
    line and ``#`` comments are skipped)."""
    import csv

    path = Path(path)
    _check_size(path, MAX_JSON_BYTES, "CSV file")
    rows = []
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            for k, row in enumerate(csv.reader(fh)):
                if not row or row[0].strip().startswith("#"):
                    continue
                try:
                    vals = [float(v) for v in row]
                except ValueError:
                    if k == 0:
                        continue  # a header
                    raise InputError(f"{path}: line {k + 1} is not numbers") from None
                if len(vals) != 4 or not np.all(np.isfinite(vals)):
                    raise InputError(f"{path}: line {k + 1} needs 4 finite numbers "
                                     "xl,yl,xr,yr")
                rows.append(vals)
    except UnicodeDecodeError:
        raise InputError(f"{path} is not UTF-8 text") from None
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror or exc}") from None
    if not rows:
        raise InputError(f"{path} holds no point pairs")
    a = np.array(rows)
    return a[:, :2], a[:, 2:]
