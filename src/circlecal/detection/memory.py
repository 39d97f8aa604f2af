"""The C allocator's settings for detection's temporaries (glibc only).

Detection makes and frees hundreds of arrays of 0.1-30 MB per image (an edge pass's block of
band pixels, a whole image's local mean and ink mask). glibc's malloc serves such blocks by
``mmap`` above a threshold that it adapts as blocks are freed, and gives the top of its heap
back to the system once more than twice that threshold is free there: an image's working set
then moves between the two, and every fresh page faults on its first write. Measured on the
speed bench's scenes (``bench/detect_speed.py``): 760-2000 page faults per detection of 100
circles at 0.3 MP and 10 000-11 000 at 12 MP, 5-8 % of the time, with the same peak memory
either way.

:func:`keep_freed_memory` fixes the threshold at 32 MB (glibc's own largest adaptive value) and
keeps up to 128 MB free at the heap's top for the next image, for the whole process. It does
nothing where the C library is not glibc, where the user has set glibc's malloc settings in
the environment, or where ``CIRCLECAL_MALLOC=system`` asks to keep the system's defaults.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import os
import sys

#: glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
#: Blocks below this come from the heap (bytes): glibc's largest adaptive mmap threshold.
MMAP_THRESHOLD = 32 << 20
#: Free memory kept at the heap's top (bytes) before it is given back to the system.
TRIM_THRESHOLD = 128 << 20


def _user_settings() -> bool:
    """Whether the environment already chooses malloc's settings (or asks for none)."""
    env = os.environ
    return (env.get("CIRCLECAL_MALLOC", "").lower() == "system" or
            any(k.startswith("MALLOC_") for k in env) or
            "glibc.malloc" in env.get("GLIBC_TUNABLES", ""))


@functools.cache
def keep_freed_memory() -> bool:
    """Set glibc's mmap and trim thresholds for detection's temporaries, once per process.

    Returns whether they were set (False off glibc, or where the environment decides).
    """
    if not sys.platform.startswith("linux") or _user_settings():
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:
        return False
    # gnu_get_libc_version exists only in glibc (musl's mallopt does nothing)
    if not (hasattr(libc, "gnu_get_libc_version") and hasattr(libc, "mallopt")):
        return False
    return bool(libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and \
        bool(libc.mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD))
