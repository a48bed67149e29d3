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
