"""Ctrl-C during a long study: exit code 130, nothing half-written, a word on what was done."""

from __future__ import annotations

import copy
import os
import signal
import subprocess
import sys
import time

import pytest
import yaml

from .conftest import study_dict


@pytest.mark.slow
def test_ctrl_c_stops_cleanly(tmp_path):
    d = copy.deepcopy(study_dict("paper_montecarlo"))
    d["uncertainty"].update({"runs": 40000, "reservoir": 0})
    scen = tmp_path / "long.yaml"
    scen.write_text(yaml.safe_dump(d))
    out = tmp_path / "o"
    proc = subprocess.Popen([sys.executable, "-m", "escooter_cli.cli", "simulate", str(scen), "--out", str(out),
                             "--workers", "2"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    time.sleep(9.0)  # imports, the nominal run, worker start-up; the runs take far longer than this
    assert proc.poll() is None, proc.communicate()
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does: the whole process group
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, (stdout, stderr)
    assert "Traceback" not in stderr
    assert "interrupted after" in stderr and "nothing was written" in stderr
    assert not out.exists()
    assert not list(tmp_path.glob(".o*"))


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


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie waiting for its parent to reap it counts as gone
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads process states from /proc")
def test_workers_exit_when_the_main_process_is_killed(tmp_path):
    script = tmp_path / "killed.py"
    script.write_text(KILLED_MAIN)
    res = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert res.returncode == -signal.SIGKILL, res.stderr
    workers = [int(p) for p in res.stdout.split()]
    assert workers and os.getpid() not in workers
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline and any(_alive(p) for p in workers):
        time.sleep(0.2)
    assert not [p for p in workers if _alive(p)], "worker processes outlived the killed main process"
