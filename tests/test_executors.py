"""Executors: a local worker that dies loses no run, bad executor options are one line
(README: Many runs)."""

from __future__ import annotations

import copy
import json
import os
import signal

import pandas as pd
import pytest
import yaml

from escooter_cli.errors import SimulationError
from escooter_cli.executor import ProcessExecutor, make_executor
from escooter_cli.montecarlo import run_montecarlo
from escooter_cli.scenario import scenario_from_dict

from .conftest import study_dict
from .procs import alive, run


def small(runs=64, duration=4.0) -> dict:
    d = copy.deepcopy(study_dict("paper_montecarlo"))
    d["duration"] = duration
    d["uncertainty"].update({"runs": runs, "reservoir": 4})
    return d


def die_on_three(x):
    """A task function that kills its own worker (as the out-of-memory killer would) for 3."""
    if x == 3:
        os.kill(os.getpid(), signal.SIGKILL)
    return x * x


def square(x):
    return x * x


class DieOnce:
    """fn, except that the worker running the first chunk (start 0) is killed, once."""

    def __init__(self, fn, marker):
        self.fn = fn
        self.marker = str(marker)

    def __call__(self, task):
        if getattr(task, "start", task) == 0 and not os.path.exists(self.marker):
            open(self.marker, "w").close()
            os.kill(os.getpid(), signal.SIGKILL)
        return self.fn(task)


@pytest.mark.slow
def test_a_killed_worker_loses_no_run_and_is_said(tmp_path):
    sc = scenario_from_dict(small())
    serial = run_montecarlo(sc, chunk_size=8)
    ex = ProcessExecutor(2)
    notes = []
    ex.notify = notes.append
    real_map = ex.map
    ex.map = lambda fn, tasks, on_done=None: real_map(DieOnce(fn, tmp_path / "died"), tasks, on_done)
    try:
        mc = run_montecarlo(sc, executor=ex, chunk_size=8)
    finally:
        ex.close()
    assert (tmp_path / "died").exists()
    pd.testing.assert_frame_equal(mc.runs, serial.runs, check_exact=True)
    pd.testing.assert_frame_equal(mc.timeseries, serial.timeseries, check_exact=True)
    assert len(notes) == 1 and notes == ex.events
    assert notes[0] == ("a worker process running chunk 1 of 8 was killed by SIGKILL (as the out-of-memory killer "
                        "does); resubmitting the chunk on a fresh worker (retry 1 of 3)")


@pytest.mark.slow
def test_a_chunk_that_always_kills_its_worker_stops_the_study_with_one_line():
    ex = ProcessExecutor(2, retries=2)
    try:
        with pytest.raises(SimulationError, match=r"chunk 4 of 6 lost its worker process 3 time\(s\), the last one "
                                                  r"was killed by SIGKILL"):
            ex.map(die_on_three, list(range(6)))
        assert ex.map(square, list(range(6))) == [x * x for x in range(6)]  # the executor is usable again
    finally:
        ex.close()


def test_a_worker_has_its_next_chunk_before_the_results_of_its_last_are_taken_in():
    """The main process's work on a chunk's results (a streamed study's rows, bounds and
    Parquet encoding) does not keep the worker that ran it waiting: when on_done is called
    for the first result, the worker that sent it is already running the next chunk."""
    ex = ProcessExecutor(2)
    busy = []
    try:
        out = ex.map(square, list(range(6)), lambda i, res: busy.append(
            (i, sorted(w.task for w in ex._pool if w.task is not None))))
    finally:
        ex.close()
    assert out == [x * x for x in range(6)]
    first, running = busy[0]
    assert first in (0, 1) and 2 in running, busy   # chunk 2: the first of the queue, given on its result


def wait_for_file(path):
    """A job that runs until the test stops it (or the file appears)."""
    import time

    while not os.path.exists(path):
        time.sleep(0.05)
    return path


def test_jobs_started_beside_this_process_give_what_map_gives_and_stop_when_cancelled(tmp_path):
    """ProcessExecutor.start: the jobs run in the workers while this process goes on; their
    results come back in order. Cancelled (or closed) while they run, the workers are
    stopped and the executor takes new work."""
    import time

    from escooter_cli.executor import _Cancelled

    ex = ProcessExecutor(2)
    try:
        pending = ex.start(square, list(range(7)))
        assert pending.result() == [x * x for x in range(7)] and pending.done()
        never = str(tmp_path / "never")
        pending = ex.start(wait_for_file, [never, never])
        with pytest.raises(RuntimeError, match="already running"):
            ex.start(square, [1])
        pids = []
        while len(pids) < 2 or any(w.task is None for w in ex._pool):  # until both workers have their job
            time.sleep(0.01)
            pids = ex.worker_pids()
        pending.cancel()
        assert pending.done() and not any(alive(pid) for pid in pids)
        with pytest.raises(_Cancelled):
            pending.result()
        assert ex.map(square, [3, 4]) == [9, 16]    # usable again
        pending = ex.start(wait_for_file, [never])
        while not ex._pool or ex._pool[0].task is None:
            time.sleep(0.01)
        pids = ex.worker_pids()
    finally:
        ex.close()   # cancels what is still running
    assert pending.done() and not any(alive(pid) for pid in pids)


@pytest.mark.slow
def test_killed_idle_workers_are_replaced(tmp_path):
    ex = ProcessExecutor(2)
    try:
        assert ex.map(square, [1, 2]) == [1, 4]
        first = ex.worker_pids()
        for pid in first:
            os.kill(pid, signal.SIGKILL)
        assert ex.map(square, list(range(5))) == [x * x for x in range(5)]
        assert not set(first) & set(ex.worker_pids())
    finally:
        ex.close()


@pytest.mark.slow
def test_a_dying_worker_in_the_command_is_said_and_recorded(cli, tmp_path, monkeypatch):
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(small(runs=48)))
    real_map = ProcessExecutor.map

    def map_and_kill_once(self, fn, tasks, on_done=None):
        return real_map(self, DieOnce(fn, tmp_path / "died"), tasks, on_done)

    monkeypatch.setattr(ProcessExecutor, "map", map_and_kill_once)
    res = cli("simulate", p, "--out", tmp_path / "o", "--workers", "2", "--chunk-size", "8")
    assert res.exit_code == 0, res.stderr
    assert "note: a worker process running chunk 1 of 6 was killed by SIGKILL" in res.stderr
    manifest = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert len(manifest["executor_events"]) == 1 and "resubmitting" in manifest["executor_events"][0]
    assert pd.read_csv(tmp_path / "o" / "runs.csv")["run"].nunique() == 48


@pytest.mark.parametrize("workers", ["0", "-1", "1000"])
@pytest.mark.parametrize("executor", ["local", "dask"])
def test_worker_counts_out_of_range_are_one_line(workers, executor, cli, tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(small(runs=4)))
    res = cli("simulate", p, "--out", tmp_path / "o", "--workers", workers, "--executor", executor)
    assert res.exit_code == 2 and f"--workers {workers}:" in res.stderr, res.stderr
    assert not list(tmp_path.glob("*o*"))


@pytest.mark.slow
def test_dask_with_minus_one_workers_does_not_hang(tmp_path):
    pytest.importorskip("dask.distributed")
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(small(runs=4)))
    code, _, err = run("simulate", p, "--out", tmp_path / "o", "--executor", "dask", "--workers", "-1", timeout=120)
    assert code == 2 and "--workers -1: must be at least 1" in err and "Traceback" not in err


@pytest.mark.parametrize("address", ["not a url", "tcp://", "http://127.0.0.1:1", "", "tcp://127.0.0.1:port"])
def test_a_bad_scheduler_address_is_one_line(address, cli, tmp_path):
    pytest.importorskip("dask.distributed")
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(small(runs=4)))
    res = cli("simulate", p, "--out", tmp_path / "o", "--scheduler", address)
    assert res.exit_code == 2 and "not a Dask scheduler address" in res.stderr, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert not list(tmp_path.glob("*o*"))


def test_make_executor_checks_before_it_starts_anything():
    for bad in (dict(workers=0), dict(workers=-3, executor="dask"), dict(executor="threads")):
        with pytest.raises(SimulationError):
            make_executor(**bad)
