"""The worker processes under the input contract (issue 30): a termination signal ends them
and their server, and a pool that cannot start or breaks is one error line, never a silent
exit 141.
"""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import circlecal.parallel as parallel
from circlecal.cli import main
from circlecal.datasets import image_set
from circlecal.errors import WorkerError

SRC = str(Path(__file__).resolve().parents[1] / "src")
TARGET = "grid: {rows: 5, cols: 4, spacing: 30, radius: 10, layout: asymmetric}\n"


def group_members(pgid: int) -> list[int]:
    """The living processes of a process group, from /proc (zombies have ended)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            fields = (d / "stat").read_bytes().rsplit(b")", 1)[1].split()
        except OSError:
            continue
        if fields[0] != b"Z" and int(fields[3]) == pgid:
            out.append(int(d.name))
    return out


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP])
def test_a_termination_signal_ends_the_workers_and_their_server(tmp_path, signum):
    """``calibrate`` on the nine shipped photos, in its own session, gets the signal once its
    workers run: it exits 128 + N with one error line and no file, and 2 s later no process
    of its group (the forkserver, the workers, the resource tracker) is alive."""
    (tmp_path / "t.yaml").write_text(TARGET)
    out = tmp_path / "cam.json"
    with open(tmp_path / "out", "wb") as fo, open(tmp_path / "err", "wb") as fe:
        proc = subprocess.Popen(
            [sys.executable, "-m", "circlecal", "calibrate", *map(str, image_set(
                "boofcv-circle-asym")), "--target", "t.yaml", "-o", str(out), "--jobs", "2",
             "--quiet"], cwd=tmp_path, stdout=fo, stderr=fe, start_new_session=True,
            env={**os.environ, "PYTHONPATH": SRC})
    try:
        t0 = time.monotonic()
        # the command, the resource tracker, the forkserver and at least one worker
        while len(group_members(proc.pid)) < 4 and proc.poll() is None:
            assert time.monotonic() - t0 < 60, "no workers started"
            time.sleep(0.05)
        assert proc.poll() is None
        proc.send_signal(signum)
        rc = proc.wait(timeout=10)
        time.sleep(2.0)
        alive = group_members(proc.pid)
    finally:
        for pid in group_members(proc.pid):  # leave nothing behind, even on failure
            os.kill(pid, signal.SIGKILL)
        if proc.poll() is None:
            proc.kill()
    err = (tmp_path / "err").read_text()
    assert rc == 128 + signum, err
    assert err.splitlines() == [f"circlecal: error: stopped by {signal.Signals(signum).name}"]
    assert alive == [], alive
    assert not out.exists()


def test_the_workers_end_when_a_signal_comes_between_pools(tmp_path):
    """After a pool has finished, its forkserver still runs: ending the workers ends it too
    (the signal may come while the main process adjusts), and nothing else: a child process
    of the program that calls circlecal is left alone."""
    assert parallel.parallel_map(abs, [-1, -2, -3], jobs=2) == [1, 2, 3]
    from multiprocessing import forkserver

    pid = forkserver._forkserver._forkserver_pid
    assert pid is not None and parallel._alive(pid)
    own = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        parallel.end_workers()
        assert not parallel._alive(pid) and forkserver._forkserver._forkserver_pid is None
        assert own.poll() is None
    finally:
        own.kill()
        own.wait()
    # and a later pool starts a new server
    assert parallel.parallel_map(abs, [-4, -5], jobs=2) == [4, 5]


def _calibrate_args(tmp_path):
    (tmp_path / "t.yaml").write_text(TARGET)
    return ["calibrate", *map(str, image_set("boofcv-circle-asym")[:3]), "--target",
            str(tmp_path / "t.yaml"), "-o", str(tmp_path / "cam.json"), "--jobs", "2",
            "--quiet"]


@pytest.mark.parametrize("failure", [
    OSError(28, "No space left on device"),
    BrokenPipeError(32, "Broken pipe"),  # the resource tracker's pipe, not stdout's reader
    PermissionError(13, "Permission denied"),
])
def test_a_pool_that_cannot_start_is_one_error_line(tmp_path, capsys, monkeypatch, failure):
    """Where the pool cannot start, ``calibrate`` says so in one line, with the way round it,
    and exits 71; never 141 with nothing on stderr."""
    def refuse(*args, **kwargs):
        raise failure

    monkeypatch.setattr(parallel, "_start_pool", refuse)
    rc = main(_calibrate_args(tmp_path))
    _, err = capsys.readouterr()
    assert rc == 71, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(
        "circlecal: error: worker processes failed: "), err
    assert lines[0].endswith("; try --jobs 1") and type(failure).__name__ in lines[0]
    assert not (tmp_path / "cam.json").exists()


def test_a_pool_that_breaks_is_one_error_line(tmp_path, capsys, monkeypatch):
    """A pool whose workers die (BrokenProcessPool from every task) is the same one line."""
    from concurrent.futures import Future
    from concurrent.futures.process import BrokenProcessPool

    class Broken:
        def submit(self, fn, x):
            fut = Future()
            fut.set_exception(BrokenProcessPool("A child process terminated abruptly"))
            return fut

        def shutdown(self, wait=True, cancel_futures=False):
            pass

    monkeypatch.setattr(parallel, "_start_pool", lambda workers, ctx: Broken())
    rc = main(_calibrate_args(tmp_path))
    _, err = capsys.readouterr()
    assert rc == 71 and err.count("\n") == 1, err
    assert "worker processes failed: BrokenProcessPool: A child process terminated" in err
    with pytest.raises(WorkerError, match="try --jobs 1"):  # and through the API
        parallel.parallel_map(abs, [1, 2], jobs=2)


def test_an_internal_broken_pipe_is_not_taken_for_a_closed_stdout(tmp_path, capsys,
                                                                  monkeypatch):
    """A BrokenPipeError while stdout still has its reader is an internal error (one line,
    exit 70); the quiet exit 141 is for a stdout whose reader went away only."""
    import circlecal.api

    def broken(*args, **kwargs):
        raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr(circlecal.api, "calibrate", broken)
    rc = main(_calibrate_args(tmp_path))
    _, err = capsys.readouterr()
    assert rc == 70, err
    assert err.startswith("circlecal: error: internal error: BrokenPipeError") and \
        err.count("\n") == 1, err


def test_a_closed_stdout_is_still_a_quiet_exit(tmp_path):
    """``circlecal ... | head -1``: the reader goes away, the command ends quietly (141)."""
    import json

    (tmp_path / "s.py").write_text("import sys\nfrom circlecal.cli import main\n"
                                   "sys.exit(main(['locate', 'rig.json', '--csv', 'p.csv']))\n")
    rig = {"schema": "circlecal.rig/1", "R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
           "T": [-100, 0, 0],
           **{side: {"schema": "circlecal.camera/1", "width": 640, "height": 480,
                     "model": "pinhole", "K": [[800, 0, 319.5], [0, 800, 239.5], [0, 0, 1]],
                     "dist": [0, 0, 0, 0, 0]} for side in ("left", "right")}}
    (tmp_path / "rig.json").write_text(json.dumps(rig))
    (tmp_path / "p.csv").write_text("".join("400,240,320,240\n" for _ in range(20000)))
    r = subprocess.run(f'"{sys.executable}" s.py | head -c 10; echo "rc ${{PIPESTATUS[0]}}" >&2',
                       shell=True, cwd=tmp_path, capture_output=True, text=True, timeout=120,
                       env={**os.environ, "PYTHONPATH": SRC}, executable="/bin/bash")
    assert r.stderr == "rc 141\n", r.stderr
    assert len(r.stdout) == 10


def test_a_failing_resource_tracker_is_one_error_line(tmp_path, capsys, monkeypatch):
    """The real pool's start, with multiprocessing's resource tracker failing as it does for
    an unprivileged user in some containers (its pipe broken): one line, exit 71."""
    from multiprocessing import resource_tracker

    def broken():
        raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr(resource_tracker._resource_tracker, "ensure_running", broken)
    rc = main(_calibrate_args(tmp_path))
    _, err = capsys.readouterr()
    assert rc == 71, err
    assert err.startswith("circlecal: error: worker processes failed: BrokenPipeError") and \
        err.count("\n") == 1 and err.rstrip().endswith("try --jobs 1"), err
