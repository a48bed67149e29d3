"""The Dask executor: same tables as a local run, and a killed worker's chunks come back."""

from __future__ import annotations

import copy
import os
import signal

import pandas as pd
import pytest

from escooter_cli.montecarlo import run_montecarlo
from escooter_cli.scenario import scenario_from_dict

from .conftest import study_dict

pytest.importorskip("dask.distributed")


def scenario(runs=48, duration=4.0):
    d = copy.deepcopy(study_dict("paper_montecarlo"))
    d["duration"] = duration
    d["uncertainty"].update({"runs": runs, "reservoir": 4})
    return scenario_from_dict(d)


@pytest.fixture(scope="module")
def dask_executor():
    from escooter_cli.distributed import DaskExecutor

    ex = DaskExecutor(None, n_workers=2)
    assert ex.address.startswith("tcp://127.0.0.1")
    yield ex
    ex.close()


@pytest.mark.slow
def test_dask_gives_the_local_tables(dask_executor):
    sc = scenario()
    local = run_montecarlo(sc, chunk_size=8)
    remote = run_montecarlo(sc, executor=dask_executor, chunk_size=8)
    pd.testing.assert_frame_equal(remote.runs, local.runs, check_exact=True)
    pd.testing.assert_frame_equal(remote.timeseries, local.timeseries, check_exact=True)
    pd.testing.assert_frame_equal(remote.summary, local.summary, check_exact=True)


@pytest.mark.slow
def test_a_killed_worker_is_survived_without_missing_runs(dask_executor):
    sc = scenario(runs=96, duration=8.0)
    local = run_montecarlo(sc, chunk_size=8)
    pids = dask_executor.client.run(os.getpid)
    killed = []

    def progress(done, total):
        if not killed:  # after the first chunk, kill a worker that is busy with the next ones
            victim = sorted(pids.values())[0]
            os.kill(victim, signal.SIGKILL)
            killed.append(victim)

    remote = run_montecarlo(sc, executor=dask_executor, chunk_size=8, progress=progress)
    assert killed
    assert len(remote.runs) == len(local.runs)
    pd.testing.assert_frame_equal(remote.runs, local.runs, check_exact=True)
    # the nanny brought a fresh worker back
    dask_executor.client.wait_for_workers(2, timeout=60)
    assert killed[0] not in dask_executor.client.run(os.getpid).values()


@pytest.mark.slow
def test_unreachable_scheduler_is_a_clear_error(cli, tmp_path):
    import yaml

    d = copy.deepcopy(study_dict("paper_montecarlo"))
    d["duration"] = 2.0
    d["uncertainty"]["runs"] = 4
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(d))
    res = cli("simulate", p, "--out", tmp_path / "o", "--scheduler", "tcp://127.0.0.1:1")
    assert res.exit_code == 2 and "cannot reach the Dask scheduler" in res.stderr
    assert not (tmp_path / "o").exists()
