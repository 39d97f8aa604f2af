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
import sys
import tempfile
from dataclasses import dataclass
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


def check_image_files(items) -> None:
    """Refuse, before any image is decoded, an image path that does not exist, is no file,
    is empty or over :data:`MAX_IMAGE_BYTES` (items that are no path, such as arrays, are
    left to their own checks): a batch then fails in a moment, not after detecting every
    other image."""
    for item in items:
        if isinstance(item, (str, os.PathLike)):
            p = Path(item)
            _check_size(p, MAX_IMAGE_BYTES, "image")
            if p.stat().st_size == 0:
                raise InputError(f"image {p} is empty")


def read_json(path: str | os.PathLike, what: str = "file") -> Any:
    """Parse a JSON file, with a size limit and one-line errors, under the strict rules of
    :func:`circlecal.documents.parse_json` (no repeated keys, bounded nesting and numbers,
    no NaN or Infinity)."""
    from .documents import parse_json

    p = Path(path)
    _check_size(p, MAX_JSON_BYTES, what)
    try:
        text = p.read_bytes().decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{what} {p} is not UTF-8 text") from None
    except OSError as exc:
        raise InputError(f"cannot read {what} {p}: {exc.strerror}") from None
    return parse_json(text, f"{what} {p}")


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


def as_grey(img: np.ndarray) -> np.ndarray:
    """A grey (H, W) image from a grey, BGR or BGRA one (OpenCV's weights; alpha dropped).

    Raises
    ------
    InputError for an empty array or one of another shape, of a type that is not a number
    of grey levels (bool, complex, text, objects), or holding NaN or infinities (a grey
    level is a finite number: NaN would only surface later as "no target in view").
    """
    img = np.asarray(img)
    if img.dtype.kind not in "uif":
        raise InputError(f"an image must hold grey levels as integers or floats, not "
                         f"{img.dtype.name} values")
    if img.dtype.kind == "f":
        bad = int(np.count_nonzero(~np.isfinite(img)))
        if bad:
            raise InputError(f"an image's grey levels must be finite numbers; {bad} of its "
                             f"{img.size} values are NaN or infinite")
    if img.ndim == 3 and img.shape[2] in (3, 4):
        if img.dtype not in (np.uint8, np.uint16, np.float32):
            img = img.astype(np.float32)  # the types OpenCV's conversion takes
        img = cv2.cvtColor(img[:, :, :3], cv2.COLOR_BGR2GRAY)
    elif img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim != 2 or img.size == 0:
        raise InputError("an image must be a non-empty grey (H, W), BGR (H, W, 3) or BGRA "
                         f"(H, W, 4) array, not of shape {tuple(img.shape)}")
    return img


@contextlib.contextmanager
def _opencv_quiet():
    """OpenCV's log and the decoders' own messages silenced while decoding, then restored.

    A truncated file makes OpenCV log a warning and libpng or libjpeg print their own message
    straight to file descriptor 2; circlecal reports the failure itself as one error. The log
    level is the caller's again afterwards, and descriptor 2 points where it did.
    """
    log = getattr(getattr(cv2, "utils", None), "logging", None)
    before = log.getLogLevel() if log is not None else None
    if log is not None:
        log.setLogLevel(log.LOG_LEVEL_SILENT)
    saved = None
    try:
        sys.stderr.flush()
        saved = os.dup(2)
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, 2)
        os.close(null)
    except OSError:
        saved = None
    try:
        yield
    finally:
        if saved is not None:
            os.dup2(saved, 2)
            os.close(saved)
        if log is not None:
            log.setLogLevel(before)


def output_folder(path: str | os.PathLike) -> Path:
    """Make (or keep) a folder for outputs, with a one-line error where a file stands in
    its way (the path itself, or one of its parents)."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise InputError(f"{p} is a file, not a folder for the outputs") from None
    except NotADirectoryError:
        raise InputError(f"{p}: a parent of the output folder is a file") from None
    except OSError as exc:
        raise InputError(f"cannot make the output folder {p}: {exc.strerror}") from None
    return p


def header_size(data: np.ndarray) -> tuple[int, int] | None:
    """(width, height) from a PNG's or a JPEG's header (None for other formats or a header
    that cannot be read): the size an image claims before a byte of it is decoded.

    >>> import cv2
    >>> img = np.zeros((3, 5), np.uint8)
    >>> [header_size(cv2.imencode(ext, img)[1].ravel()) for ext in (".png", ".jpg")]
    [(5, 3), (5, 3)]
    """
    b = data[:1 << 16].tobytes()
    if b[:8] == b"\x89PNG\r\n\x1a\n" and len(b) >= 24 and b[12:16] == b"IHDR":
        return int.from_bytes(b[16:20], "big"), int.from_bytes(b[20:24], "big")
    if b[:2] != b"\xff\xd8":
        return None
    k = 2
    while k + 9 < len(b):  # JPEG markers: FF xx, then a 2-byte length
        if b[k] != 0xFF:
            return None
        marker = b[k + 1]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            k += 2
            continue
        length = int.from_bytes(b[k + 2:k + 4], "big")
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):  # a start of frame
            return int.from_bytes(b[k + 7:k + 9], "big"), int.from_bytes(b[k + 5:k + 7], "big")
        k += 2 + length
    return None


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
    size = header_size(data)
    if size is not None and size[0] * size[1] > MAX_IMAGE_PIXELS:
        raise InputError(f"image {p} is {size[0]}x{size[1]} by its header: over the limit of "
                         f"{MAX_IMAGE_PIXELS} pixels")
    try:
        with _opencv_quiet():
            img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    except cv2.error:  # OpenCV's own limits (a header it refuses to allocate for)
        img = None
    if img is None:
        raise InputError(f"image {p} cannot be decoded (unreadable, truncated or not an image)")
    if img.size > MAX_IMAGE_PIXELS:
        raise InputError(f"image {p} has {img.size} pixels; the limit is {MAX_IMAGE_PIXELS}")
    if grey:
        img = as_grey(img)
    elif img.ndim == 3 and img.shape[2] == 4:
        img = img[:, :, :3]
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


def _real_path(path) -> Path:
    """The absolute path with every symlink, ``.`` and ``..`` resolved: the file itself."""
    return Path(os.path.abspath(path)).resolve()


def _identity(path: Path):
    """What makes two paths one file: the resolved path, and (device, inode) when it exists
    (hard links, bind mounts)."""
    resolved = _real_path(path)
    try:
        st = resolved.stat()
        return resolved, (st.st_dev, st.st_ino)
    except OSError:
        return resolved, None


def check_suffix(path, allowed: tuple[str, ...], what: str) -> None:
    """Refuse an output whose extension is not one of ``allowed`` (lower case, with the
    dot; compared ignoring case): a file is written in the format its name says or not at
    all. ``what`` names the output in the message."""
    if path is not None and Path(str(path)).suffix.lower() not in allowed:
        names = ", ".join(allowed[:-1]) + " or " + allowed[-1] if len(allowed) > 1 else \
            allowed[0]
        raise InputError(f"{what} must end in {names}, not {Path(str(path)).name!r}")


def check_outputs(outputs, inputs=()) -> None:
    """Refuse, before any work, outputs that would lose data or cannot be written.

    An output may not be one of the inputs (compared after resolving symlinks and ``./``, and
    by inode), two outputs may not share a path, an output may not be a folder, and each
    output's folder must exist and take a new file (tried, not guessed from the mode bits).

    Parameters
    ----------
    outputs : the paths to be written
    inputs : the paths read (None entries are skipped)

    Raises
    ------
    InputError naming the path.
    """
    ins = {}
    for p in inputs:
        if p is not None and not isinstance(p, np.ndarray):
            resolved, inode = _identity(Path(p))
            ins[resolved] = p
            if inode is not None:
                ins[inode] = p
    seen = {}
    for p in outputs:
        if p is None:
            continue
        resolved, inode = _identity(Path(p))
        for key in (resolved, inode):
            if key is not None and key in ins:
                raise InputError(f"output {p} is the input {ins[key]}: it would be "
                                 "overwritten; choose another output path")
        if resolved in seen:
            raise InputError(f"outputs {seen[resolved]} and {p} are the same file")
        seen[resolved] = p
        if resolved.is_dir():
            raise InputError(f"output {p} is a folder, not a file")
        folder = resolved.parent
        if not folder.is_dir():
            raise InputError(f"output folder {folder} of {p} does not exist")
        try:
            fd, tmp = tempfile.mkstemp(prefix=".circlecal-probe.", dir=folder)
            os.close(fd)
            os.unlink(tmp)
        except OSError as exc:
            raise InputError(f"cannot write {p}: {exc.strerror or exc}") from None


def write_files(outputs: dict[str | os.PathLike, bytes | str]) -> None:
    """Write several files atomically: each to a temporary file, then all renamed.

    If anything fails before the renames, no output exists; the temporary files are removed.
    A file that is replaced keeps its permission bits; a symlink keeps pointing where it did
    and the file it points to is replaced.
    """
    temps: list[tuple[str, Path]] = []
    current = None
    try:
        for path, content in outputs.items():
            current = path
            dest = _real_path(path)  # through symlinks, to the real file
            folder = dest.parent
            if not folder.is_dir():
                raise InputError(f"output folder {folder} of {path} does not exist")
            if dest.is_dir():
                raise InputError(f"output {path} is a folder, not a file")
            mode = dest.stat().st_mode & 0o7777 if dest.exists() else 0o666 & ~_umask()
            data = content.encode("utf-8") if isinstance(content, str) else content
            fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=folder)
            temps.append((tmp, dest))
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
            os.chmod(tmp, mode)
        for tmp, dest in temps:
            current = dest
            os.replace(tmp, dest)
        temps = []
    except OSError as exc:
        raise InputError(f"cannot write {current}: {exc.strerror or exc}") from None
    finally:
        for tmp, _ in temps:
            try:
                os.unlink(tmp)
            except OSError:
                pass


@dataclass(frozen=True)
class PixelPairs:
    """Pixel pairs read from a CSV file.

    Attributes
    ----------
    left, right : (N, 2) raw pixels of each camera
    lines : (N,) the file's line number of each pair (1-based)
    """

    left: np.ndarray
    right: np.ndarray
    lines: list[int]


def read_pixel_pairs(path: str | os.PathLike) -> PixelPairs:
    """Pixel pairs from a CSV file of ``xl,yl,xr,yr`` rows.

    A byte-order mark is accepted; ``#`` lines and blank lines are skipped; the first line is
    a header only when none of its fields is a number (a line of numbers is always data, and
    a bad line is an error naming its number, never dropped).
    """
    rows, lines = _read_pixel_rows(path, 2, "xl,yl,xr,yr", missing=False)
    return PixelPairs(rows[:, :2], rows[:, 2:], lines)


@dataclass(frozen=True)
class ViewPixels:
    """Pixels of points in the cameras of a rig, read from a CSV file.

    Attributes
    ----------
    pixels : (N, P, 2) raw pixels per camera per point, NaN where a camera did not see one
    lines : (P,) the file's line number of each point (1-based)
    """

    pixels: np.ndarray
    lines: list[int]


def read_view_pixels(path: str | os.PathLike, names: list[str]) -> ViewPixels:
    """Pixels of points in N cameras from a CSV file: per row ``x,y`` of each camera in the
    rig's order (``x_<name1>,y_<name1>,x_<name2>,...``, 2N fields), both fields empty (or
    ``nan``) where that camera did not see the point: ``xl,yl,xr,yr`` for a two-camera rig.

    The rows are read as :func:`read_pixel_pairs` reads its own (byte-order mark, ``#``
    lines, blank lines, an optional header line with no number).
    """
    cols = ",".join(f"x_{n},y_{n}" for n in names)
    rows, lines = _read_pixel_rows(path, len(names), cols, missing=True)
    return ViewPixels(rows.reshape(len(rows), len(names), 2).transpose(1, 0, 2), lines)


def _read_pixel_rows(path, cameras: int, columns: str, missing: bool
                     ) -> tuple[np.ndarray, list[int]]:
    """(P, 2 cameras) numbers of a CSV file's data rows and their line numbers; ``missing``:
    an empty field (or nan) is NaN, where a camera did not see the point."""
    import csv

    path = Path(path)
    _check_size(path, MAX_JSON_BYTES, "CSV file")
    width = 2 * cameras
    what = f"{width} numbers {columns}" if len(columns) <= 60 else f"{width} numbers (x,y " \
        f"per camera)"
    rows, lines = [], []
    first = True
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            for k, row in enumerate(csv.reader(fh)):
                if not row or not "".join(row).strip() or row[0].strip().startswith("#"):
                    continue
                try:
                    vals = [float(v) if (v.strip() or not missing) else np.nan for v in row]
                except ValueError:
                    if first and not any(_is_number(v) for v in row):
                        first = False
                        continue  # a header
                    raise InputError(f"{path}: line {k + 1} is not {what}") from None
                first = False
                # NaN only where a camera may be missing, never infinity
                bad = ~np.isfinite(vals) if not missing else np.isinf(vals)
                if len(vals) != width or np.any(bad):
                    raise InputError(f"{path}: line {k + 1} needs {width} finite numbers "
                                     f"{columns}" + (" (empty where a camera did not see "
                                                     "the point)" if missing else ""))
                gone = np.isnan(np.asarray(vals).reshape(-1, 2))
                if np.any(gone[:, 0] != gone[:, 1]):
                    raise InputError(f"{path}: line {k + 1} gives one coordinate of a pixel: "
                                     "give both, or leave both fields empty")
                rows.append(vals)
                lines.append(k + 1)
    except UnicodeDecodeError:
        raise InputError(f"{path} is not UTF-8 text") from None
    except csv.Error as exc:
        raise InputError(f"{path} is not a CSV file: {exc}") from None
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror or exc}") from None
    if not rows:
        raise InputError(f"{path} holds no point " + ("rows" if missing else "pairs"))
    return np.array(rows, float), lines


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
