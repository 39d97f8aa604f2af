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


def _pool_failures() -> tuple:
    from concurrent.futures.process import BrokenProcessPool

    return (OSError, EOFError, BrokenProcessPool)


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

    Raises
    ------
    WorkerError where the pool cannot start or breaks (an OSError at its start, its resource
    tracker or a pipe failing, a worker ended abruptly); the workers and their server are
    ended first. On KeyboardInterrupt (and the command line's termination signals, raised as
    one) the queued tasks are dropped and the workers and their server ended before it
    propagates.
    """
    from .errors import InputError, WorkerError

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
    from concurrent.futures import as_completed
    from concurrent.futures.process import BrokenProcessPool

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
    pool = None
    try:
        pool = _start_pool(min(jobs, n), ctx)
        # a task defined in the caller's script needs that script in the workers
        hide = _main_module_hidden() if getattr(fn, "__module__", "") != "__main__" else \
            contextlib.nullcontext()
        with hide:
            futures = {pool.submit(fn, x): k for k, x in enumerate(items)}
        for done, fut in enumerate(as_completed(futures), start=1):
            k = futures[fut]
            try:
                results[k] = fut.result()
            except BrokenProcessPool:
                raise
            except Exception as exc:  # re-raised below, the first in input order
                errors[k] = exc
            if progress:
                progress(labels[k], done / n)
        pool.shutdown()  # its end may fail as its start may (a pipe, the resource tracker)
    except _pool_failures() as exc:
        # the pool itself failed (its processes could not start, its resource tracker or a
        # pipe broke, a worker died): not an error of any task, so one message that says so,
        # never the bare OSError (a BrokenPipeError would pass for "the reader of stdout
        # went away")
        _end_pool(pool)
        raise WorkerError(f"worker processes failed: {type(exc).__name__}: "
                          f"{' '.join(str(exc).split()) or 'no detail'}; try --jobs 1") \
            from exc
    except BaseException:
        # Ctrl-C, a termination signal (the command line raises it as KeyboardInterrupt):
        # drop the queued tasks and end the workers and their server now
        _end_pool(pool)
        raise
    if errors:
        raise errors[min(errors)]
    return results


def _start_pool(workers: int, ctx):
    """The process pool of ``workers`` workers on the multiprocessing context ``ctx``."""
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init,
                               initargs=(_warnings_are_errors(),))


def _end_pool(pool) -> None:
    """Drop a pool's queued tasks and end its workers and the worker server, at once."""
    if pool is not None:
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in list((getattr(pool, "_processes", None) or {}).values()):
            with contextlib.suppress(OSError, ValueError, AttributeError):
                proc.terminate()
    end_workers()


def end_workers(timeout: float = 1.0) -> None:
    """End the worker server (multiprocessing's forkserver) this process started and every
    worker it forked, within about ``timeout`` seconds.

    The forkserver outlives the pools it serves, and a worker is its child, not ours: after a
    termination signal both would otherwise keep running (and hold the caller's pipes). The
    workers are found through ``/proc`` (Linux) as the server's descendants before the server
    goes, since they are then re-parented out of reach. Nothing else is touched: not the
    resource tracker (it ends by itself when this process does, after it has freed the pools'
    semaphores), nor any other child of a program that calls circlecal. A pool running in
    another thread of this process loses its workers too (they share the server).
    """
    import signal
    import time

    server = _forkserver_pid()
    doomed = descendants(server) if server else []
    _stop_forkserver()
    for pid in doomed:
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGTERM)
    deadline = time.monotonic() + timeout
    while doomed and time.monotonic() < deadline:
        doomed = [pid for pid in doomed if _alive(pid)]
        if doomed:
            time.sleep(0.02)
    for pid in doomed:  # a worker that ignored SIGTERM (blocked in a native call)
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)


def _forkserver_pid() -> int | None:
    """The pid of the forkserver this process started, if it runs (multiprocessing's
    internals)."""
    from multiprocessing import forkserver

    return getattr(getattr(forkserver, "_forkserver", None), "_forkserver_pid", None)


def _stop_forkserver() -> None:
    """End multiprocessing's forkserver, if this process started one (its internals: the
    server's pid and the pipe whose closing tells it to stop)."""
    import signal
    from multiprocessing import forkserver

    server = getattr(forkserver, "_forkserver", None)
    pid = _forkserver_pid()
    if not pid:
        return
    with contextlib.suppress(OSError):
        os.kill(pid, signal.SIGTERM)  # it waits in select(), where SIGTERM ends it at once
    stop = getattr(server, "_stop", None)
    if stop is not None:  # reap it, close its pipe, remove its socket: a later pool starts anew
        with contextlib.suppress(OSError, ChildProcessError, AttributeError, TypeError):
            stop()


def descendants(pid: int) -> list[int]:
    """The living processes below ``pid`` (children, theirs, ...), from ``/proc``; empty where
    there is no ``/proc``."""
    parent: dict[int, int] = {}
    try:
        entries = os.listdir("/proc")
    except OSError:
        return []
    for name in entries:
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/stat", "rb") as fh:
                fields = fh.read().rsplit(b")", 1)[1].split()
        except (OSError, IndexError):
            continue  # ended meanwhile
        if fields and fields[0] != b"Z":  # a zombie has ended already
            parent[int(name)] = int(fields[1])
    out, frontier = [], [pid]
    while frontier:
        p = frontier.pop()
        kids = [c for c, pp in parent.items() if pp == p]
        out.extend(kids)
        frontier.extend(kids)
    return out


def _alive(pid: int) -> bool:
    """Whether a process runs (not a zombie)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            return fh.read().rsplit(b")", 1)[1].split()[0] != b"Z"
    except (OSError, IndexError):
        try:
            os.kill(pid, 0)
        except OSError:
            return False
        return not os.path.isdir("/proc/self")  # no /proc to tell a zombie apart
