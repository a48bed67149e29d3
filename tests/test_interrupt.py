"""Ctrl-C in every phase of a study: exit code 130, no traceback, nothing half-written, a
word on what was done (README: Ctrl-C).

The subprocess tests act on lines the program prints (never after a fixed time): the
import lines of ``python -X importtime`` for the imports, the progress lines for the
nominal run, the pool start and the runs, the note "writing ..." for the writing.
"""

from __future__ import annotations

import copy
import json
import os
import select
import signal
import subprocess
import sys
import time

import pytest
import yaml

from escooter_cli import outputs
from escooter_cli.executor import ProcessExecutor

from .conftest import STUDIES, study_dict
from .procs import Proc, alive

STUDY = STUDIES / "steady_circle.yaml"


def long_study(tmp_path, runs=40000, reservoir=0):
    d = copy.deepcopy(study_dict("paper_montecarlo"))
    d["uncertainty"].update({"runs": runs, "reservoir": reservoir})
    scen = tmp_path / "long.yaml"
    scen.write_text(yaml.safe_dump(d))
    return scen


def assert_stopped(code, err, tmp_path, out):
    assert code == 130, err
    assert "Traceback" not in err and "Exception ignored" not in err, err
    assert "nothing was written" in err, err
    assert not out.exists()
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")], "a temporary was left behind"


def imported(name):
    """A line of ``-X importtime`` for the module name."""
    return lambda line: line.startswith("import time:") and line.split("|")[-1].strip() == name


@pytest.mark.slow
def test_ctrl_c_during_the_imports(tmp_path):
    out = tmp_path / "o"
    p = Proc("simulate", long_study(tmp_path), "--out", out, "--workers", "2", python_flags=("-X", "importtime"))
    p.wait_for(imported("numpy"))  # the command line's imports are under way
    p.interrupt()
    code, _, err = p.finish()
    assert_stopped(code, err, tmp_path, out)


@pytest.mark.slow
@pytest.mark.parametrize("phase", ["nominal run", "pool start"])
def test_ctrl_c_in_the_nominal_run_and_the_pool_start(phase, tmp_path):
    out = tmp_path / "o"
    p = Proc("simulate", long_study(tmp_path), "--out", out, "--workers", "2", python_flags=("-X", "importtime"))
    if phase == "nominal run":
        p.wait_for("runs: 0 of 40000")  # printed before the nominal run
    else:
        # the fork server inherits -X importtime: its first import of this module, after
        # the main process's own, says it has started and now imports the engine (it is
        # started before the command's own imports, which go on beside it)
        p.wait_for(imported("multiprocessing.forkserver"))
        p.wait_for(imported("multiprocessing.forkserver"))
    p.interrupt()
    code, _, err = p.finish()
    assert_stopped(code, err, tmp_path, out)
    if phase == "nominal run":   # the study had begun: it says how far it got
        assert "interrupted after 0 of 40000 runs" in err


@pytest.mark.slow
def test_ctrl_c_during_the_runs(tmp_path):
    out = tmp_path / "o"
    p = Proc("simulate", long_study(tmp_path), "--out", out, "--workers", "2", "--chunk-size", "200")
    p.wait_for("runs: 4000 of 40000")  # a tenth done; the rest takes many times longer than stopping
    p.interrupt()
    code, _, err = p.finish()
    assert_stopped(code, err, tmp_path, out)
    assert "interrupted after" in err and "of 40000 runs" in err


@pytest.mark.slow
def test_ctrl_c_while_writing_leaves_nothing_half_written(tmp_path):
    out = tmp_path / "o"
    p = Proc("simulate", long_study(tmp_path, runs=400, reservoir=200), "--out", out, "--workers", "2")
    p.wait_for("note: writing")
    p.interrupt()
    code, _, err = p.finish()
    assert "Traceback" not in err and not [q for q in tmp_path.iterdir() if q.name.startswith(".")]
    if out.exists():  # the renames were under way: they are finished, and the output is whole
        assert code in (0, 130), err
        manifest = json.loads((out / "manifest.json").read_text())
        assert all((out / f).is_file() for f in manifest["files"])
        assert code == 0 or "had been written whole" in err
    else:
        assert code == 130 and "nothing was written" in err, err


@pytest.mark.slow
def test_ctrl_c_in_a_dask_run_prints_no_worker_traceback(tmp_path):
    pytest.importorskip("dask.distributed")
    out = tmp_path / "o"
    p = Proc("simulate", long_study(tmp_path), "--out", out, "--executor", "dask", "--workers", "2",
             "--chunk-size", "200")
    p.wait_for("runs: 4000 of 40000")
    p.interrupt()
    code, _, err = p.finish()
    assert_stopped(code, err, tmp_path, out)


SWALLOWING = """
import os, signal, sys
import escooter_cli.simulation as simulation

real = simulation.simulate

def swallowing(sc):
    try:  # a Ctrl-C whose KeyboardInterrupt is dropped on its way, as in a finaliser or a C callback
        signal.raise_signal(signal.SIGINT)
        while True:
            pass
    except KeyboardInterrupt:
        pass
    return real(sc)

simulation.simulate = swallowing
from escooter_cli.cli import main
sys.argv = ["escooter", "simulate", sys.argv[1], "--out", sys.argv[2]]
main()
"""


@pytest.mark.slow
def test_an_interrupt_dropped_on_its_way_still_stops_the_command(tmp_path):
    script = tmp_path / "swallow.py"
    script.write_text(SWALLOWING)
    out = tmp_path / "o"
    res = subprocess.run([sys.executable, str(script), str(STUDY), str(out)], capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 130, res.stderr
    assert "interrupted; nothing was written" in res.stderr and "Traceback" not in res.stderr
    assert not out.exists()


def test_an_interrupt_while_the_tables_are_written_leaves_nothing(cli, tmp_path, monkeypatch):
    calls = []
    real = outputs.OutputDir.write_csv

    def write_then_interrupt(self, name, frame):
        calls.append(name)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(self, name, frame)

    monkeypatch.setattr(outputs.OutputDir, "write_csv", write_then_interrupt)
    res = cli("simulate", STUDY, "--out", tmp_path / "o")
    assert res.exit_code == 130 and "interrupted; nothing was written" in res.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_an_interrupt_during_the_renames_is_held_until_the_output_is_whole(cli, tmp_path, monkeypatch):
    out = tmp_path / "o"
    assert cli("simulate", STUDY, "--out", out).exit_code == 0
    real = outputs.Staging._place

    def place_after_ctrl_c(self, target):
        signal.raise_signal(signal.SIGINT)  # Ctrl-C between moving the earlier output aside and the rename
        return real(self, target)

    monkeypatch.setattr(outputs.Staging, "_place", place_after_ctrl_c)
    res = cli("simulate", STUDY, "--out", out, "--force", "--format", "svg")
    assert res.exit_code == 130
    assert "stopping as soon as writing the output has finished" in res.stderr
    assert f"{out} had been written whole" in res.stderr
    assert (out / "roll.svg").is_file()
    manifest = json.loads((out / "manifest.json").read_text())
    assert all((out / f).is_file() for f in manifest["files"])
    assert [p.name for p in tmp_path.iterdir()] == ["o"]


@pytest.mark.slow
def test_ctrl_c_during_the_first_compile(tmp_path):
    """A fresh numba cache: the engine compiles, and says so; Ctrl-C then stops the command
    (held while a kernel compiles, at once between two compiles), without a traceback."""
    out = tmp_path / "o"
    p = Proc("simulate", STUDY, "--out", out, env={"NUMBA_CACHE_DIR": str(tmp_path / "cache")})
    p.wait_for("compiling the simulation engine")
    p.interrupt()
    code, _, err = p.finish()
    assert code == 130 and "Traceback" not in err and "nothing was written" in err, err
    held = err.find("stopping as soon as the engine's compiling has finished")
    assert held < err.find("interrupted;")
    assert not out.exists()


class _Kernel:
    """Stands for a dispatcher of the engine in a numba compile event."""

    def __init__(self):
        def kernel():
            pass

        kernel.__module__ = "escooter_cli.engine"
        self.py_func = kernel


def test_a_compile_of_the_engine_holds_ctrl_c_until_it_ends():
    from numba.core import event

    from escooter_cli import interrupt

    said, reached = [], []
    with interrupt.handling(), interrupt.CompileNotice(said.append):
        try:
            with event.trigger_event("numba:compile", data={"dispatcher": _Kernel()}):
                with event.trigger_event("numba:compile", data={"dispatcher": _Kernel()}):  # a nested one
                    signal.raise_signal(signal.SIGINT)  # Ctrl-C in the middle of compiling: held
                    reached.append("nested")
                reached.append("outer")
        except KeyboardInterrupt:
            interrupt.acknowledge()
            reached.append("raised when the compile ended")
    assert reached == ["nested", "outer", "raised when the compile ended"]
    assert len(said) == 1 and said[0].startswith("compiling the simulation engine")


KILLED_MAIN = """
import os, signal, sys
from escooter_cli.executor import ProcessExecutor

def pid(_):
    return os.getpid()

if __name__ == "__main__":
    ex = ProcessExecutor(2)
    print(" ".join(str(p) for p in set(ex.map(pid, range(8)))), flush=True)
    os.kill(os.getpid(), signal.SIGKILL)  # no cleanup at all: the pool is never shut down
"""


@pytest.mark.slow
@pytest.mark.skipif(not os.path.isdir("/proc") or not hasattr(os, "pidfd_open"),
                    reason="reads process states from /proc and waits on pidfds")
def test_workers_exit_when_the_main_process_is_killed(tmp_path):
    script = tmp_path / "killed.py"
    script.write_text(KILLED_MAIN)
    res = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert res.returncode == -signal.SIGKILL, res.stderr
    workers = [int(p) for p in res.stdout.split()]
    assert workers and os.getpid() not in workers
    _wait_for_exit(workers)
    assert not [p for p in workers if alive(p)], "worker processes outlived the killed main process"


def _wait_for_exit(pids: list[int], timeout: float = 600.0) -> None:
    """Return when every process of ``pids`` has exited: the kernel makes a process's pidfd
    readable then (no polling). ``timeout`` only bounds a broken run; nothing depends on how
    fast the workers go."""
    fds = []
    for pid in pids:
        try:
            fds.append(os.pidfd_open(pid))
        except ProcessLookupError:  # gone already
            pass
    try:
        deadline = time.monotonic() + timeout
        pending = list(fds)
        while pending and time.monotonic() < deadline:
            ready, _, _ = select.select(pending, [], [], deadline - time.monotonic())
            pending = [fd for fd in pending if fd not in ready]
    finally:
        for fd in fds:
            os.close(fd)


def _sigint_blocked_or_ignored(pid: int) -> bool:
    with open(f"/proc/{pid}/status") as f:
        fields = dict(line.split(":\t", 1) for line in f.read().splitlines() if ":\t" in line)
    blocked, ignored = int(fields["SigBlk"], 16), int(fields["SigIgn"], 16)
    return bool((blocked | ignored) >> (signal.SIGINT - 1) & 1)


@pytest.mark.slow
@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads signal masks from /proc")
def test_the_fork_server_and_the_workers_leave_ctrl_c_to_the_main_process():
    """A Ctrl-C reaches the whole process group: the fork server (while it imports the
    engine) and the workers must not turn it into a traceback of their own."""
    from multiprocessing import forkserver

    ex = ProcessExecutor(2)
    try:
        assert ex.map(abs, [-1, -2]) == [1, 2]
        server = forkserver._forkserver._forkserver_pid  # no public name for it
        assert _sigint_blocked_or_ignored(server)
        with open(f"/proc/{server}/status") as f:  # blocked, not only ignored after its imports
            fields = dict(line.split(":\t", 1) for line in f.read().splitlines() if ":\t" in line)
        assert int(fields["SigBlk"], 16) >> (signal.SIGINT - 1) & 1
        assert all(_sigint_blocked_or_ignored(pid) for pid in ex.worker_pids())
    finally:
        ex.close()
