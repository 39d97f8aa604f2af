"""Independent tasks in worker processes, results in the input order.

Batch work (detecting many images, running studies) uses every core by default. A task is a
picklable top-level function and its argument; the results are those of running the tasks one
after another in this process, in the same order (nothing is shared between tasks).
"""

from __future__ import annotations

import contextlib
import os
import sys
import types
from collections.abc import Callable, Sequence


def default_jobs() -> int:
    """The cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


@contextlib.contextmanager
def _main_module_hidden():
    """Start workers without the caller's main module.

    The tasks are circlecal's own functions, so a worker needs none of the user's script. A
    new process would otherwise import the script again (as ``__mp_main__``): one without an
    ``if __name__ == "__main__":`` guard would run again in every worker, and one read from
    standard input or a notebook cell cannot be imported at all. While the workers start,
    ``__main__`` is a bare module, so the start-up data names no script. (A task function
    defined in the script itself needs the script, and keeps it: such a script needs the
    guard, as with any multiprocessing.)
    """
    main = sys.modules.get("__main__")
    sys.modules["__main__"] = types.ModuleType("__main__")
    try:
        yield
    finally:
        if main is not None:
            sys.modules["__main__"] = main


def _warnings_are_errors() -> bool:
    """Whether this process turns every warning into an error (the command line does)."""
    import warnings

    return bool(warnings.filters) and warnings.filters[0][0] == "error" and \
        warnings.filters[0][2] is Warning


def _worker_init(warnings_as_errors: bool = False) -> None:
    import signal
    import warnings

    import cv2

    if warnings_as_errors:  # as in the parent: the same failures, wherever the task runs
        warnings.simplefilter("error")
    # Ctrl-C is the parent's to handle: a worker stops when the parent ends it, silently
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # one task per worker at a time: OpenCV's own threads would only compete with the others
    cv2.setNumThreads(1)


def parallel_map(fn: Callable, items: Sequence, jobs: int | None = None,
                 progress: Callable[[str, float], None] | None = None,
                 labels: Sequence[str] | None = None, preload: Sequence[str] = ()) -> list:
    """``[fn(x) for x in items]``, in worker processes.

    Parameters
    ----------
    fn : a top-level function (picklable)
    items : its arguments
    jobs : worker processes (default: all cores; 1 or a single item: in this process)
    progress : optional ``progress(label, fraction)``, called as tasks start (one process)
        or finish (workers)
    labels : a label per item for the progress
    preload : modules the worker server imports once, before the workers start

    An exception of a task is raised in the caller: the first one in input order.
    """
    from .errors import InputError

    items = list(items)
    n = len(items)
    labels = list(labels) if labels is not None else [str(k) for k in range(n)]
    jobs = default_jobs() if jobs is None else int(jobs)
    if jobs < 1:
        raise InputError("--jobs must be at least 1")
    if min(jobs, n) <= 1:
        out = []
        for k, x in enumerate(items):
            if progress:
                progress(labels[k], k / n)
            out.append(fn(x))
        return out
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    # forkserver: workers start from a clean process, never from a copy of one whose threads
    # (OpenCV's, BLAS's) may hold locks
    # one BLAS thread per worker: the workers already fill the cores, and BLAS threads that
    # wait by spinning (OpenBLAS's) would take the cores from the other workers. Set before
    # the fork server starts, so every worker imports numpy with it; a user's own setting
    # stands.
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(list(preload))
    results: list = [None] * n
    errors: dict[int, BaseException] = {}
    pool = ProcessPoolExecutor(max_workers=min(jobs, n), mp_context=ctx,
                               initializer=_worker_init, initargs=(_warnings_are_errors(),))
    try:
        # a task defined in the caller's script needs that script in the workers
        hide = _main_module_hidden() if getattr(fn, "__module__", "") != "__main__" else \
            contextlib.nullcontext()
        with hide:
            futures = {pool.submit(fn, x): k for k, x in enumerate(items)}
        for done, fut in enumerate(as_completed(futures), start=1):
            k = futures[fut]
            try:
                results[k] = fut.result()
            except Exception as exc:  # re-raised below, the first in input order
                errors[k] = exc
            if progress:
                progress(labels[k], done / n)
    except BaseException:
        # Ctrl-C or a broken pool: drop the queued tasks and end the workers now
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in list((getattr(pool, "_processes", None) or {}).values()):
            proc.terminate()
        raise
    pool.shutdown()
    if errors:
        raise errors[min(errors)]
    return results
