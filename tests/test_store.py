"""Streaming per-run rows to Parquet: the same tables as a study held in memory, for any
chunk size, number of workers and output format; bounded failure on a store that cannot
be written."""

from __future__ import annotations

import copy
import errno
import json

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as hs

from escooter_cli import store
from escooter_cli.montecarlo import run_montecarlo
from escooter_cli.scenario import scenario_from_dict
from escooter_cli.uncertainty import make_design

from .conftest import study_dict, write_yaml

#: columns of mc_summary.csv that are counts, flags or labels: equal, not close
EXACT = ["controller", "metric", "kind", "n", "count", "interval", "note", "not_computed", "q05", "q50", "q95", "q99"]
#: moments: the accumulator and numpy's two-pass mean agree to rounding
MOMENTS = ["mean", "std"]


def scenario_dict(runs=120, duration=4.0, plan=None):
    d = copy.deepcopy(study_dict("paper_montecarlo"))
    d["duration"] = duration
    d["uncertainty"].update({"runs": runs, "reservoir": 3})
    if plan is not None:
        d["uncertainty"]["plan"] = plan
    return d


def scenario(**kw):
    return scenario_from_dict(scenario_dict(**kw))


@pytest.fixture(scope="module")
def in_memory():
    return run_montecarlo(scenario(), chunk_size=32)


@pytest.fixture(scope="module")
def streamed(tmp_path_factory):
    d = tmp_path_factory.mktemp("stream") / "runs"
    return run_montecarlo(scenario(), chunk_size=17, store=d)


def assert_summaries_agree(a: pd.DataFrame, b: pd.DataFrame) -> None:
    """Counts, Wilson intervals and quantiles equal; moments within 1e-12 relative; the
    standard errors (a difference of nearly equal replicate means) within 1e-12 of the
    mean's magnitude, the rounding both computations carry."""
    assert list(a.columns) == list(b.columns)
    pd.testing.assert_frame_equal(a[EXACT], b[EXACT], check_exact=True)
    for c in ("ci_low", "ci_high"):  # Wilson intervals of probability rows: from the counts alone
        p = a["kind"] == "probability"
        np.testing.assert_array_equal(a.loc[p, c].to_numpy(float), b.loc[p, c].to_numpy(float))
    for c in MOMENTS:
        np.testing.assert_allclose(b[c].to_numpy(float), a[c].to_numpy(float), rtol=1e-12, atol=0)
    scale = np.abs(a["mean"].to_numpy(float))
    for c in ("mean_se", "ci_low", "ci_high"):
        x, y = a[c].to_numpy(float), b[c].to_numpy(float)
        assert np.array_equal(np.isnan(x), np.isnan(y))
        ok = ~np.isnan(x)
        assert np.all(np.abs(x[ok] - y[ok]) <= 1e-12 * np.maximum(scale[ok], np.abs(x[ok])))


# ----------------------------------------------------------------------------- the accumulator


@settings(max_examples=60, deadline=None)
@given(hs.lists(hs.floats(-1e6, 1e6), min_size=2, max_size=300), hs.lists(hs.integers(0, 300), max_size=8),
       hs.floats(-1e8, 1e8))
def test_merged_moments_equal_the_two_pass_moments_of_the_whole(values, cuts, shift):
    x = np.asarray(values) + shift
    edges = sorted({0, len(x), *[min(c, len(x)) for c in cuts]})
    m = store.Moments()
    for a, b in zip(edges[:-1], edges[1:]):
        m = m.merge(store.Moments.of(x[a:b]))
    assert m.n == x.size
    spread = np.max(np.abs(x - x.mean())) + 1e-300
    assert abs(m.mean - x.mean()) <= 1e-13 * max(abs(x.mean()), spread)
    # the variance of a shifted sample: exact to the rounding of the deviations' scale, the
    # values' own representation error eps max|x| (a sample whose spread is far below its
    # shift has a standard deviation known to no better; a merge that lost the between-chunk
    # term would be off by the spread itself)
    eps = np.finfo(float).eps
    assert abs(m.std - np.std(x, ddof=1)) <= 1e-9 * np.std(x, ddof=1) + 8 * eps * np.abs(x).max()


def test_moments_of_one_value_and_of_none():
    assert store.Moments.of(np.array([]).astype(float)).n == 0
    one = store.Moments.of(np.array([3.0]))
    assert (one.n, one.mean, one.m2) == (1, 3.0, 0.0) and np.isnan(one.std)
    assert store.Moments().merge(one) == one and one.merge(store.Moments()) == one


# ----------------------------------------------------------------------------- the study


def test_streamed_rows_are_the_rows_held_in_memory(in_memory, streamed):
    a = in_memory.runs
    b = streamed.runs.read()
    assert isinstance(streamed.runs, store.RunTable) and len(streamed.runs) == len(a)
    assert list(b.columns) == list(a.columns)
    for c in a.columns:
        x, y = a[c], b[c]
        if x.dtype.kind == "f":
            np.testing.assert_array_equal(y.to_numpy(float), x.to_numpy(float))
        else:
            assert [str(v) for v in y.astype(object)] == [str(v) for v in x.astype(object).where(x.notna(), None)], c


def test_streamed_summary_sensitivity_notes_and_series_match(in_memory, streamed):
    assert_summaries_agree(in_memory.summary, streamed.summary)
    pd.testing.assert_frame_equal(streamed.sensitivity, in_memory.sensitivity, check_exact=False, rtol=1e-12,
                                  atol=1e-14)
    assert streamed.notes == in_memory.notes
    pd.testing.assert_frame_equal(streamed.timeseries, in_memory.timeseries, check_exact=True)


def test_the_second_pass_reads_one_column_at_a_time(streamed, monkeypatch):
    asked = []
    orig = store.RunTable.column

    def spy(self, name, **kw):
        asked.append(name)
        return orig(self, name, **kw)

    monkeypatch.setattr(store.RunTable, "column", spy)
    store.streamed_summary(streamed.scenario, streamed.design, _merged(streamed), streamed.runs)
    assert asked and all(isinstance(n, str) for n in asked)


def _merged(mc):
    """Statistics of a streamed result's rows, recomputed from its dataset (for the spy test)."""
    frame = mc.runs.read()
    from escooter_cli import engine

    summary = np.zeros((mc.design.runs, len(mc.scenario.controllers), engine.N_SUMMARY))
    return store.block_stats([c.name for c in mc.scenario.controllers], frame, summary, mc.design.plan != "random")


def test_chunk_sizes_and_random_plan_give_the_same_tables(tmp_path):
    sc = scenario(runs=90, plan="random")
    ref = run_montecarlo(sc, chunk_size=90)
    for k, chunk in enumerate((7, 45)):
        s = run_montecarlo(sc, chunk_size=chunk, store=tmp_path / f"r{k}")
        assert_summaries_agree(ref.summary, s.summary)
        assert s.notes == ref.notes


@pytest.mark.slow
def test_one_and_two_workers_stream_identical_numbers(tmp_path):
    from escooter_cli.executor import ProcessExecutor

    sc = scenario(runs=96)
    one = run_montecarlo(sc, chunk_size=12, store=tmp_path / "one")
    ex = ProcessExecutor(2)
    try:
        two = run_montecarlo(sc, chunk_size=12, executor=ex, store=tmp_path / "two")
    finally:
        ex.close()
    pd.testing.assert_frame_equal(two.summary, one.summary, check_exact=True)
    pd.testing.assert_frame_equal(two.sensitivity, one.sensitivity, check_exact=True)
    pd.testing.assert_frame_equal(two.runs.read(), one.runs.read(), check_exact=True)
    assert [p.name for p in two.runs.files()] == [p.name for p in one.runs.files()]


def test_parts_are_written_in_run_order_whatever_order_chunks_finish(tmp_path, monkeypatch):
    monkeypatch.setattr(store, "PART_ROWS", 50)
    mc = run_montecarlo(scenario(runs=60), chunk_size=10, store=tmp_path / "runs")
    files = mc.runs.files()
    assert len(files) > 1
    import pyarrow.parquet as pq

    starts = [int(pq.read_table(f, columns=["run"]).column(0)[0].as_py()) for f in files]
    assert starts == sorted(starts) and [f"part-{s:010d}.parquet" for s in starts] == [f.name for f in files]


# ----------------------------------------------------------------------------- the command line


@pytest.fixture(scope="module")
def study_file(tmp_path_factory):
    return write_yaml(tmp_path_factory.mktemp("study") / "mc.yaml", scenario_dict(runs=40))


def _run(cli_args, runner):
    from escooter_cli.cli import app

    return runner.invoke(app, [str(a) for a in cli_args])


def test_format_parquet_writes_the_dataset_and_report_reads_it(study_file, tmp_path, runner):
    csv_out, pq_out = tmp_path / "csv", tmp_path / "pq"
    r1 = _run(["simulate", study_file, "--out", csv_out, "--workers", 1], runner)
    r2 = _run(["simulate", study_file, "--out", pq_out, "--workers", 1, "--format", "parquet"], runner)
    assert r1.exit_code == 0 and r2.exit_code == 0, r1.output + r2.output
    assert (csv_out / "runs.csv").is_file() and not (csv_out / "runs").exists()
    assert not (pq_out / "runs.csv").exists() and list((pq_out / "runs").glob("part-*.parquet"))
    m = json.loads((pq_out / "manifest.json").read_text())
    assert m["runs_format"] == "parquet" and any(f.startswith("runs/part-") for f in m["files"])
    assert json.loads((csv_out / "manifest.json").read_text())["runs_format"] == "csv"
    # the tables agree: runs.csv keeps 10 significant digits, the dataset every bit
    a = pd.read_csv(csv_out / "runs.csv")
    b = store.RunTable(pq_out / "runs", ["PD", "PDFLU"]).read()
    for c in a.columns:
        if a[c].dtype.kind == "f":
            np.testing.assert_allclose(b[c].to_numpy(float), a[c].to_numpy(float), rtol=1e-9, atol=0)
    assert_summaries_agree(pd.read_csv(csv_out / "mc_summary.csv"), pd.read_csv(pq_out / "mc_summary.csv"))
    from escooter_cli.report.loading import load_study

    ra, rb = load_study(csv_out).tables["runs.csv"], load_study(pq_out).tables["runs.csv"]
    assert list(rb["run"]) == list(ra["run"]) and list(rb["controller"]) == list(ra["controller"])
    np.testing.assert_allclose(rb["theta_max_rad"], ra["theta_max_rad"], rtol=1e-9)
    rep = _run(["report", pq_out, "--out", tmp_path / "rep" / "r.html"], runner)
    assert rep.exit_code == 0, rep.output


def test_a_large_study_asked_for_csv_writes_the_same_runs_csv(study_file, tmp_path, runner, monkeypatch):
    mem = tmp_path / "mem"
    assert _run(["simulate", study_file, "--out", mem, "--workers", 1], runner).exit_code == 0
    monkeypatch.setattr(store, "STREAM_ROWS", 10)  # 80 rows: streamed
    big = tmp_path / "big"
    r = _run(["simulate", study_file, "--out", big, "--workers", 1, "--format", "csv"], runner)
    assert r.exit_code == 0, r.output
    assert not (big / "runs").exists()
    assert (big / "runs.csv").read_bytes() == (mem / "runs.csv").read_bytes()
    assert (big / "sensitivity.csv").read_bytes() == (mem / "sensitivity.csv").read_bytes()
    auto = tmp_path / "auto"
    assert _run(["simulate", study_file, "--out", auto, "--workers", 1], runner).exit_code == 0
    assert (auto / "runs").is_dir() and not (auto / "runs.csv").exists()


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EACCES])
def test_a_store_that_cannot_be_written_is_one_line_and_nothing_is_left(study_file, tmp_path, runner, monkeypatch,
                                                                        code):
    import os

    def full(directory, start, frame):
        raise OSError(code, os.strerror(code))

    monkeypatch.setattr(store, "_write_part", full)
    out = tmp_path / "o"
    r = _run(["simulate", study_file, "--out", out, "--workers", 1, "--format", "parquet"], runner)
    assert r.exit_code == 2
    lines = [x for x in r.output.splitlines() if x.startswith("error:")]
    assert len(lines) == 1 and os.strerror(code) in lines[0] and "nothing was written" in lines[0], r.output
    assert "Traceback" not in r.output
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] == []


def test_both_table_formats_at_once_are_refused(study_file, tmp_path, runner):
    r = _run(["simulate", study_file, "--out", tmp_path / "o", "--format", "csv", "--format", "parquet"], runner)
    assert r.exit_code == 2 and "not both" in r.output


# ----------------------------------------------------------------------------- a cluster


@pytest.mark.slow
def test_dask_workers_write_their_own_parts_and_give_the_local_tables(tmp_path):
    pytest.importorskip("dask.distributed")
    from escooter_cli.distributed import DaskExecutor

    sc = scenario(runs=48)
    local = run_montecarlo(sc, chunk_size=8, store=tmp_path / "local")
    ex = DaskExecutor(None, n_workers=2)
    try:
        pids = set(ex.client.run(lambda: __import__("os").getpid()).values())
        remote = run_montecarlo(sc, chunk_size=8, executor=ex, store=tmp_path / "remote")
    finally:
        ex.close()
    # one part per chunk, each written by the worker that ran it (their temporary names carry its pid)
    assert [p.name for p in remote.runs.files()] == [f"part-{s:010d}.parquet" for s in range(0, 48, 8)]
    assert len(local.runs.files()) == 1  # the main process gathers chunks into parts of PART_ROWS rows
    assert pids and os_getpid() not in pids
    pd.testing.assert_frame_equal(remote.runs.read(), local.runs.read(), check_exact=True)
    pd.testing.assert_frame_equal(remote.summary, local.summary, check_exact=True)
    pd.testing.assert_frame_equal(remote.sensitivity, local.sensitivity, check_exact=True)
    pd.testing.assert_frame_equal(remote.timeseries, local.timeseries, check_exact=True)
    assert remote.notes == local.notes


def os_getpid():
    import os

    return os.getpid()


def test_a_worker_that_cannot_see_the_output_directory_says_so(tmp_path):
    from escooter_cli.chunks import run_chunk
    from escooter_cli.errors import SimulationError

    sc = scenario(runs=4)
    mc = run_montecarlo(sc, chunk_size=4, store=tmp_path / "runs")  # a chunk to hand over
    missing = tmp_path / "not-mounted" / "runs"
    design = make_design(mc.scenario)   # a streamed study's own design is read from a file it has removed
    task = _first_task(mc, design)
    with pytest.raises(SimulationError, match="not visible on the worker .*mounts at the same path"):
        store.finish_chunk(store.StreamTask(task, mc.scenario, store.design_rows(design, 0, 4), str(missing)),
                           run_chunk(task))


def _first_task(mc, design):
    from escooter_cli.chunks import Task
    from escooter_cli.montecarlo import batch_plan, study_params

    prep = mc.nominal.prepared
    params = study_params(mc.scenario, design, prep.planner.path_mode)
    plan = batch_plan(prep.grid, params, design.seed, int(round(mc.scenario.uncertainty.reservoir_interval /
                                                                   mc.scenario.time_step)))
    return Task(plan, 0, params, np.array([], dtype=np.int64))


# ----------------------------------------------------------------------------- memory per run


@pytest.mark.parametrize("plan", ["random", "latin_hypercube", "sobol"])
def test_a_design_without_its_points_has_the_same_values_in_less_memory(plan):
    """The values drawn a replicate at a time, the unit-cube points dropped, are the values
    of the design that keeps its points; the peak is the values' and one replicate's, not
    the points', their blocks' and the values' at once."""
    import tracemalloc

    from escooter_cli.uncertainty import make_design

    d = scenario_dict(runs=50_000, plan=plan)
    d["uncertainty"]["parameters"]["scooter.com_distance"] = {"distribution": "truncated_normal", "mean": 0.6,
                                                              "std": 0.1, "low": 0.5, "high": 0.8}
    d["uncertainty"]["parameters"]["scooter.roll_inertia"] = {"distribution": "lognormal", "median": 0.54,
                                                              "sigma": 0.2}
    sc = scenario_from_dict(d)
    peaks = {}
    for keep in (True, False):
        tracemalloc.start()
        try:
            design = make_design(sc, keep_points=keep)
            peaks[keep] = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        if keep:
            kept = design
    lean = design
    assert lean.u is None and kept.u is not None
    np.testing.assert_array_equal(lean.values, kept.values)
    np.testing.assert_array_equal(lean.replicate, kept.replicate)
    assert lean.warnings == kept.warnings
    if plan != "random":  # one replicate of a random plan: its points are all of them
        assert lean.n_replicates == 10 and peaks[False] < 0.5 * peaks[True]


@pytest.mark.parametrize("plan", ["latin_hypercube", "sobol"])
def test_a_replicate_drawn_into_a_file_a_block_at_a_time_has_the_values_drawn_at_once(plan, tmp_path):
    """A streamed study's replicate of more than DRAW_ROWS runs is drawn a block at a time
    (a Latin hypercube's jitter and strata through scratch files): the values are those of
    the design drawn at once, bit for bit, and the memory does not grow with the
    replicate's size (4 x the runs: the same peak, within a fifth; drawn at once, 4 x)."""
    import tracemalloc

    from escooter_cli.uncertainty import DRAW_ROWS, make_design

    peaks = []
    for n_r in (DRAW_ROWS + 4_000, 4 * (DRAW_ROWS + 4_000)):
        d = scenario_dict(runs=2 * n_r, plan=plan)
        d["uncertainty"]["replicates"] = 2
        sc = scenario_from_dict(d)
        tracemalloc.start()
        try:
            lean = make_design(sc, keep_points=False, values_file=tmp_path / "values")
            peaks.append(tracemalloc.get_traced_memory()[1])
        finally:
            tracemalloc.stop()
        try:
            got = lean.values[0:len(lean.values)]
        finally:
            lean.values.close()
        assert got.tobytes() == make_design(sc, keep_points=True).values.tobytes()
        assert sorted(p.name for p in tmp_path.iterdir()) == []   # the scratch files are gone
    assert peaks[1] < 1.2 * peaks[0]


def test_a_streamed_study_holds_neither_its_points_nor_its_values(tmp_path, monkeypatch):
    """The design of a streamed study is drawn into a scratch file of the dataset's
    directory and read back a chunk at a time; the file is gone when the study is done."""
    from escooter_cli.uncertainty import ReplicateIndex, RowFile

    seen = []
    orig = store._run_streamed

    def spy(sc, design, *a):
        seen.append((design.u, type(design.values), type(design.replicate), (tmp_path / "runs" /
                                                                              store.DESIGN_FILE).exists()))
        return orig(sc, design, *a)

    monkeypatch.setattr(store, "_run_streamed", spy)
    mc = run_montecarlo(scenario(runs=20), store=tmp_path / "runs")
    assert seen == [(None, RowFile, ReplicateIndex, True)]
    assert not (tmp_path / "runs" / store.DESIGN_FILE).exists()
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == [p.name for p in mc.runs.files()]


def test_rank_correlations_centred_in_place_are_the_same_in_half_the_memory():
    import tracemalloc

    from scipy.stats import rankdata

    rng = np.random.default_rng(3)
    x = rng.normal(size=(100_000, 5))
    ranks = np.column_stack([rankdata(x[:, j]) for j in range(5)] + [rankdata(x @ np.arange(1.0, 6.0))])
    want = store.rank_correlations(ranks.copy(), 5, 5)
    tracemalloc.start()
    try:
        got = store.rank_correlations(ranks, 5, 5, overwrite=True)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    np.testing.assert_array_equal(got, want)
    assert peak < 0.5 * ranks.nbytes


def test_ranks_summed_a_block_at_a_time_give_the_correlations_of_the_ranks_held_at_once(streamed, monkeypatch):
    """The cross products of the ranks summed over blocks of 7 rows are those of all the
    rows at once: the same sensitivity table, bit for bit (ranks are half-integers, their
    sums exact), and no scratch file left behind."""
    whole = store.streamed_sensitivity(streamed.scenario, streamed.design, streamed.runs)
    monkeypatch.setattr(store, "GRAM_ROWS", 7)
    blocks = store.streamed_sensitivity(streamed.scenario, streamed.design, streamed.runs)
    assert streamed.design.runs > 7 * 3
    pd.testing.assert_frame_equal(blocks, whole, check_exact=True)
    assert not (streamed.runs.directory / store.RANKS_FILE).exists()


def _wide_dataset(directory, n: int, k: int):
    """A dataset of one controller's n computed runs with k sampled inputs and the two
    outputs the sensitivity ranks, and a design naming those inputs."""
    from types import SimpleNamespace

    rng = np.random.default_rng(2)
    x = rng.random((n, k))
    frame = pd.DataFrame({"run": np.arange(n), "controller": "A", "status": "ok",
                          **{f"x{j}": x[:, j] for j in range(k)},
                          "theta_max_rad": x @ np.arange(1.0, k + 1), "tau_peak_Nm": x[:, 0] + rng.random(n)})
    directory.mkdir()
    for a in range(0, n, 50_000):
        store._write_part(directory, a, frame.iloc[a:a + 50_000])
    dims = [SimpleNamespace(column=f"x{j}", controller="*", applies_to=lambda name: True) for j in range(k)]
    return SimpleNamespace(controllers=[SimpleNamespace(name="A")]), SimpleNamespace(dims=dims), \
        store.RunTable(directory, ["A"])


def test_the_rank_correlations_hold_one_column_not_the_ranks_of_every_column(tmp_path):
    """The sensitivity of 200,000 runs of 9 inputs peaks (numpy's allocations) below half
    the 11 columns of ranks it correlates: a column and its ranks at a time."""
    import tracemalloc

    n, k = 200_000, 9
    sc, design, table = _wide_dataset(tmp_path / "runs", n, k)
    tracemalloc.start()
    try:
        sens = store.streamed_sensitivity(sc, design, table)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 0.5 * n * (k + 2) * 8
    assert sens.loc[sens["output"] == "theta_max_rad", "spearman"].is_monotonic_increasing  # y grows with j's weight


def test_one_controllers_rows_read_in_run_order_are_the_rows_held_in_memory(in_memory, streamed):
    from escooter_cli.simulation import STATUS_NOT_COMPUTED

    cols = ["theta_max_rad", "theta_paper_post_violated", "fallen"]
    for name in in_memory.runs["controller"].unique():
        a = in_memory.runs
        a = a[(a["controller"] == name) & (a["status"] != STATUS_NOT_COMPUTED)]
        b = streamed.runs.read(cols + ["status"], computed=True, controller=name)
        assert list(b.columns) == ["run", "controller"] + cols + ["status"]
        assert isinstance(b.index, pd.RangeIndex) and b.index.start == 0
        np.testing.assert_array_equal(b["run"].to_numpy(), a["run"].to_numpy())
        np.testing.assert_array_equal(b["theta_max_rad"].to_numpy(float), a["theta_max_rad"].to_numpy(float))
        assert [str(v) for v in b["theta_paper_post_violated"]] == \
            [str(v) for v in a["theta_paper_post_violated"].astype(object).where(a["theta_paper_post_violated"].notna(), None)]


def _parts_like_a_study(directory, seed=0):
    """Part files laid out as a study writes them (each chunk: a block of rows per
    controller, several chunks a part), with runs not computed (nulls in their values) and
    a controller absent from one part; and the same rows as one frame."""
    from escooter_cli.simulation import STATUS_NOT_COMPUTED

    rng = np.random.default_rng(seed)
    directory.mkdir()
    frames, run = [], 0
    for part, (chunks, names) in enumerate([(3, ("A", "B")), (1, ("B",)), (2, ("A", "B"))]):
        rows = []
        for _ in range(chunks):
            n = int(rng.integers(1, 9))
            for name in names:
                status = np.where(rng.random(n) < 0.3, STATUS_NOT_COMPUTED, "ok")
                x = rng.normal(size=n)
                rows.append(pd.DataFrame({"run": np.arange(run, run + n), "controller": name, "status": status,
                                          "x": np.where(status == "ok", x, np.nan),
                                          "flag": pd.array(np.where(status == "ok", x > 0, None), "boolean")}))
            run += n
        frame = pd.concat(rows, ignore_index=True)
        store._write_part(directory, int(frame["run"].min()), frame)
        frames.append(frame)
    return pd.concat(frames, ignore_index=True)


def test_a_column_read_a_part_at_a_time_is_the_rows_pandas_selects(tmp_path):
    from escooter_cli.simulation import STATUS_NOT_COMPUTED

    whole = _parts_like_a_study(tmp_path / "runs")
    table = store.RunTable(tmp_path / "runs", ["A", "B"])
    assert len(table) == len(whole) and table.columns == list(whole.columns)
    for controller in (None, "A", "B", "C"):
        for computed in (False, True):
            rows = whole if controller is None else whole[whole["controller"] == controller]
            if computed:
                rows = rows[rows["status"] != STATUS_NOT_COMPUTED]
            np.testing.assert_array_equal(table.column("x", controller=controller, computed=computed),
                                          rows["x"].to_numpy(float))
            np.testing.assert_array_equal(table.column("flag", controller=controller, computed=computed),
                                          rows["flag"].astype("Float64").to_numpy(float, na_value=np.nan))
            assert list(table.column("status", controller=controller, computed=computed)) == list(rows["status"])
            assert table.column("run", controller=controller, computed=computed).dtype == np.float64


# ----------------------------------------------------------------------------- rank correlations


@settings(max_examples=40, deadline=None)
@given(hs.integers(0, 2**32 - 1), hs.integers(5, 400), hs.integers(1, 5), hs.booleans())
def test_rank_correlations_equal_the_least_squares_ones(seed, n, k, constant):
    """The Gram-matrix route gives what stats.spearman_with_ci and stats.prcc_with_ci
    (scipy's spearmanr, residuals of least-squares fits) give, also with a constant input."""
    from scipy.stats import rankdata

    from escooter_cli import stats as st

    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, k))
    if constant:
        X[:, 0] = 1.5
    y = X @ rng.normal(size=k) + rng.normal(size=n)
    ranks = np.column_stack([rankdata(X[:, j]) for j in range(k)] + [rankdata(y)])
    got = store.rank_correlations(ranks, k, k)[0]
    pr = st.prcc_with_ci(X, y)
    for j in range(k):
        want = list(st.spearman_with_ci(X[:, j], y)) + list(pr[j])
        np.testing.assert_allclose(got[j], want, rtol=1e-9, atol=1e-12, equal_nan=True)


def test_rank_correlations_of_collinear_ranks_are_results_not_errors():
    """Five runs whose output ranks follow the input's exactly (a singular 2 x 2 correlation
    matrix; hypothesis found it: seed 6, n 5, k 1) give rho = PRCC = 1, as least squares
    does; two identical inputs have no partial correlation with the output (nan), the third
    input keeps the least-squares value."""
    from scipy.stats import rankdata

    from escooter_cli import stats as st

    x = np.array([0.3, -1.2, 2.0, 0.7, -0.1])
    ranks = np.column_stack([rankdata(x), rankdata(2 * x + 1)])
    got = store.rank_correlations(ranks, 1, 1)[0][0]
    assert got[0] == pytest.approx(1.0) and got[3] == pytest.approx(1.0)
    assert st.prcc_with_ci(x[:, None], 2 * x + 1)[0][0] == pytest.approx(1.0)
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=50), rng.normal(size=50)
    X = np.column_stack([a, a, b])
    y = a + b
    ranks = np.column_stack([rankdata(X[:, j]) for j in range(3)] + [rankdata(y)])
    got = store.rank_correlations(ranks, 3, 3)[0]
    assert np.isnan(got[0, 3]) and np.isnan(got[1, 3])
    # the third input: the residual regression on the one independent other column
    want = st.prcc_with_ci(X[:, 1:], y)[1][0]
    assert got[2, 3] == pytest.approx(want, rel=1e-9)


def test_partial_rank_correlation_of_a_closed_form_case():
    """y = x1 + x2 with x1, x2 independent and uniform: ranks are the values' order, and
    x1's partial rank correlation is near 1 (x2 held fixed), its Spearman rho near 1/sqrt(2)
    (Pearson of two equal-variance independent parts); tolerance from n = 20,000 samples."""
    from scipy.stats import rankdata

    rng = np.random.default_rng(7)
    x = rng.uniform(size=(20_000, 2))
    y = x[:, 0] + x[:, 1]
    ranks = np.column_stack([rankdata(x[:, 0]), rankdata(x[:, 1]), rankdata(y)])
    r = store.rank_correlations(ranks, 2, 2)[0]
    assert abs(r[0, 0] - 1 / np.sqrt(2)) < 0.02 and r[0, 3] > 0.95


# ----------------------------------------------------------------------------- the limits


def test_a_streamed_million_run_study_is_estimated_within_a_gigabyte_and_ten_million_says_what_it_needs(
        monkeypatch):
    from escooter_cli import budget
    from escooter_cli.errors import ScenarioError
    from escooter_cli.uncertainty import with_runs_and_seed

    sc = scenario_from_dict(study_dict("paper_montecarlo"))
    held = budget.estimate(with_runs_and_seed(sc, 1_000_000, None), workers=2)
    streamed = budget.estimate(with_runs_and_seed(sc, 1_000_000, None), workers=2, streamed=True)
    assert streamed.total < 2**30 < held.total
    monkeypatch.setattr(budget, "available_memory", lambda: 1.5 * 2**30)
    budget.check(with_runs_and_seed(sc, 1_000_000, None), "--runs", workers=2, streamed=True)
    with pytest.raises(ScenarioError) as exc:
        budget.check(with_runs_and_seed(sc, 10_000_000, None), "--runs", workers=2, streamed=True)
    line = exc.value.lines()[0] if hasattr(exc.value, "lines") else str(exc.value)
    assert "would need about" in line and "1.5 GiB is available" in line and "At most about" in line
    fit = int(line.split("At most about ")[1].split(" runs")[0].replace(",", ""))
    assert 1_000_000 < fit < 10_000_000
    budget.check(with_runs_and_seed(sc, fit, None), "--runs", workers=2, streamed=True)


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_outputs_written_by_the_workers_are_the_files_one_process_writes(study_file, tmp_path, runner, fmt):
    """With several local workers, the figures and the larger tables are written by the
    workers side by side: every file is the one a single process writes, byte for byte."""
    outs = {}
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        r = _run(["simulate", study_file, "--out", out, "--workers", workers, "--format", fmt], runner)
        assert r.exit_code == 0, r.output
        outs[workers] = out
    one = sorted(p.relative_to(outs[1]) for p in outs[1].rglob("*") if p.is_file())
    two = sorted(p.relative_to(outs[2]) for p in outs[2].rglob("*") if p.is_file())
    assert one == two and any(p.suffix == ".png" for p in one)
    for rel in one:
        if rel.suffix != ".parquet" and rel.name != "manifest.json":
            assert (outs[1] / rel).read_bytes() == (outs[2] / rel).read_bytes(), rel
    if fmt == "parquet":   # the same rows; the chunks that wrote them (their order in a part) differ with the workers
        pd.testing.assert_frame_equal(*(store.RunTable(outs[w] / "runs", ["PD", "PDFLU"]).read() for w in (1, 2)),
                                      check_exact=True)
    files = [json.loads((outs[w] / "manifest.json").read_text())["files"] for w in (1, 2)]
    assert files[0] == files[1]
    assert not list(outs[2].rglob(".outputs*"))


def test_a_streamed_studys_figures_are_drawn_by_local_workers_from_its_pickled_dataset(streamed, monkeypatch):
    """A streamed study of up to STREAM_ROWS rows (--format parquet) has its figures drawn
    by the workers too (in_workers), its dataset pickled as its path and the footers already
    read: the worker's copy reads the same columns without reading the footers again. A
    larger one draws them in the main process (its memory is what matters)."""
    import pickle

    from escooter_cli import outputs
    from escooter_cli.executor import ProcessExecutor, SerialExecutor

    assert isinstance(streamed.runs, store.RunTable)
    assert outputs.in_workers(ProcessExecutor(2), streamed)
    assert not outputs.in_workers(ProcessExecutor(1), streamed) and not outputs.in_workers(SerialExecutor(), streamed)
    rows = len(streamed.runs)
    monkeypatch.setattr(store, "STREAM_ROWS", rows - 1)
    assert not outputs.in_workers(ProcessExecutor(2), streamed)
    assert outputs.workers_draw(ProcessExecutor(2), rows, streamed=False)
    monkeypatch.setattr(store, "STREAM_ROWS", rows)
    assert outputs.in_workers(ProcessExecutor(2), streamed)
    table = streamed.runs
    table._dataset()   # an Arrow dataset object: not sent
    copy = pickle.loads(pickle.dumps(table))
    assert copy._ds is None and copy._parts is not None and table._ds is not None
    for name in ("theta_max_rad", "controller"):
        for ctrl in (None, "PD"):
            a, b = table.column(name, ctrl, computed=True), copy.column(name, ctrl, computed=True)
            assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b)


@pytest.mark.parametrize("which", ["in_memory", "streamed"])
def test_each_figure_reads_only_the_parts_it_is_said_to_read(which, request, tmp_path):
    """outputs.FIGURE_PARTS says which parts of the result each figure reads (the early
    figures start on what there is after the runs): each is drawn from a view that has
    those parts only, and reads every one of them."""
    from escooter_cli import outputs, plots

    mc = request.getfixturevalue(which)
    parts = outputs.figure_data(mc)
    assert set(parts) == {"scenario", "nominal", "runs", "timeseries", "summary", "sensitivity", "design"}

    class Only:
        def __init__(self, allowed):
            self.allowed, self.read = allowed, set()

        def __getattr__(self, name):
            if name.startswith("_"):
                raise AttributeError(name)
            assert name in self.allowed, f"{stem} reads {name}"
            self.read.add(name)
            return parts[name]

    drawn = []
    for stem in outputs.MONTECARLO_FIGURES:
        view = Only(outputs.FIGURE_PARTS[stem])
        drawn += plots.render([(stem, dict(plots.montecarlo_figure_list(view))[stem])], tmp_path)
        if stem in drawn or f"{stem}.png" in drawn:
            assert view.read == set(outputs.FIGURE_PARTS[stem]), stem
    assert {"roll.png", "mc_envelope.png", "mc_max_roll_ecdf.png", "mc_sensitivity.png"} <= set(drawn)


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_the_first_figures_are_started_after_the_runs_before_the_tables(study_file, tmp_path, runner, monkeypatch,
                                                                        fmt):
    """With two local workers, the nominal run's figures (and a streamed study's figures of
    its dataset) are started once the runs are done, and are running or done when the
    tables are made; the files are those the later figures join (every figure written,
    every file in the manifest)."""
    from escooter_cli import montecarlo, outputs

    started, early = [], []
    real_call = outputs.EarlyFigures.__call__

    def call(self, partial):
        real_call(self, partial)
        started.append(list(self.stems))
        early.append(self)

    seen = []   # at each table of the summary: whether the early figures were out (started, not yet waited for)
    real_summary, real_streamed = montecarlo.summary_frame, store.streamed_summary

    def note():
        seen.append(early[-1]._pending is not None if early else None)

    monkeypatch.setattr(outputs.EarlyFigures, "__call__", call)
    monkeypatch.setattr(montecarlo, "summary_frame", lambda *a, **k: (note(), real_summary(*a, **k))[1])
    monkeypatch.setattr(store, "streamed_summary", lambda *a, **k: (note(), real_streamed(*a, **k))[1])
    out = tmp_path / "o"
    r = _run(["simulate", study_file, "--out", out, "--workers", 2, "--format", fmt], runner)
    assert r.exit_code == 0, r.output
    nominal = ["inputs", "roll", "roll_rate", "torque"]
    dataset = ["mc_max_roll_ecdf", "mc_measured_vs_bound", "mc_convergence"]
    want = [s for s in outputs.MONTECARLO_FIGURES if s in nominal + (dataset if fmt == "parquet" else [])]
    assert len(started) == 1 and [s for s in started[0] if s in nominal + dataset] == want, started
    assert not set(started[0]) & {"mc_envelope", "mc_sensitivity", "mc_torque_speed"}
    assert seen == [True], seen
    files = json.loads((out / "manifest.json").read_text())["files"]
    for stem in nominal + dataset + ["mc_envelope", "mc_sensitivity"]:
        assert (out / f"{stem}.png").is_file() and f"{stem}.png" in files, stem
    assert not list(out.rglob(".outputs*")) and not list(tmp_path.glob(".*"))


def test_a_large_streamed_study_draws_its_figures_in_the_main_process(study_file, tmp_path, runner, monkeypatch):
    """Beyond STREAM_ROWS rows no figure is started early and none is drawn by a worker
    (the main process draws them one at a time after the passes); they are all written."""
    from escooter_cli import outputs

    jobs = []
    monkeypatch.setattr(store, "STREAM_ROWS", 10)   # 80 rows: a large streamed study
    monkeypatch.setattr(outputs.EarlyFigures, "__call__", lambda self, partial: jobs.append("early"))
    monkeypatch.setattr(outputs, "_write_in_workers", lambda *a, **k: jobs.append("workers"))
    out = tmp_path / "o"
    r = _run(["simulate", study_file, "--out", out, "--workers", 2], runner)
    assert r.exit_code == 0, r.output
    assert jobs == [] and (out / "runs").is_dir()
    for stem in ("roll", "mc_envelope", "mc_max_roll_ecdf", "mc_sensitivity"):
        assert (out / f"{stem}.png").is_file(), stem


def test_a_study_that_fails_while_its_first_figures_are_drawn_leaves_nothing(study_file, tmp_path, runner,
                                                                            monkeypatch):
    """An error in the tables while the early figures are out: one line, nothing written,
    the workers drawing them stopped."""
    from escooter_cli import montecarlo, outputs
    from escooter_cli.errors import SimulationError

    pids = []
    real_call = outputs.EarlyFigures.__call__

    def call(self, partial):
        real_call(self, partial)
        pids.extend(self.executor.worker_pids())

    def fail(*a, **k):
        raise SimulationError("the tables could not be made")

    monkeypatch.setattr(outputs.EarlyFigures, "__call__", call)
    monkeypatch.setattr(montecarlo, "summary_frame", fail)
    out = tmp_path / "o"
    r = _run(["simulate", study_file, "--out", out, "--workers", 2], runner)
    assert r.exit_code != 0 and "the tables could not be made" in r.output and "Traceback" not in r.output
    assert pids and not out.exists() and [p.name for p in tmp_path.iterdir()] == []
    from .procs import alive

    assert not any(alive(pid) for pid in pids)


def test_the_figure_names_the_workers_are_given_are_the_figures_made(in_memory):
    from escooter_cli import outputs, plots

    assert [name for name, _ in plots.montecarlo_figure_list(in_memory)] == list(outputs.MONTECARLO_FIGURES)
