"""Hostile input: every bad option, file or size is one line naming what is wrong, exit
code 2, no traceback and nothing written; inputs that would block, hang or exhaust memory
are refused before they can."""

from __future__ import annotations

import copy
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml

from escooter_cli.errors import ScenarioError
from escooter_cli.scenario import load_scenario, scenario_from_dict

from .conftest import STUDIES, study_dict, write_yaml


def short(name: str = "steady_circle", duration: float = 2.0) -> dict:
    """A shipped study cut to a few seconds (an explicit settle time, so any gain settles)."""
    d = study_dict(name)
    d["duration"] = duration
    d.setdefault("analysis", {})["settle_time"] = 0.5 * duration
    d.pop("sweep", None)
    return d


def one_error_line(res, *words: str) -> str:
    """The run failed with exit code 2 and exactly one line on stderr holding every word."""
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, res.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert lines[0].startswith("error: ")
    return lines[0]


@pytest.fixture
def scen(tmp_path) -> Path:
    return write_yaml(tmp_path / "s.yaml", short())


# ============================================================================ sweeps


@pytest.mark.slow
@pytest.mark.parametrize("kp, kd", [("100:400:4", "80"), ("300", "80"), ("300", "log:10:200:5")])
def test_a_gain_line_is_an_ordinary_sweep_drawn_as_lines(cli, scen, tmp_path, kp, kd):
    out = tmp_path / "g"
    res = cli("sweep", "gains", scen, "--kp", kp, "--kd", kd, "--controller", "PD", "--workers", "1", "--out", out)
    assert res.exit_code == 0, res.output
    for name in ("sweep_PD.png", "pareto.png", "sweep.csv"):
        assert (out / name).stat().st_size > 0


@pytest.mark.slow
def test_a_one_value_parameter_sweep_is_drawn(cli, scen, tmp_path):
    out = tmp_path / "p"
    res = cli("sweep", "param", scen, "--key", "scooter.mass", "--values", "14", "--controller", "PD", "--workers",
              "1", "--out", out)
    assert res.exit_code == 0, res.output
    assert (out / "sweep_PD.png").stat().st_size > 0


def test_gain_line_figure_plots_the_swept_gain_on_x():
    from escooter_cli import plots
    from escooter_cli.sweep import sweep_gains

    sc = scenario_from_dict(short())
    kd = np.array([40.0, 80.0, 160.0])
    res = sweep_gains(sc, np.array([300.0]), kd, ["PD"])
    fig = plots.sweep_gain_line_figure(res, "PD")
    ax = fig.axes[0]
    assert ax.get_xlabel() == "K_d [N m s/rad]"
    measured = [ln for ln in ax.get_lines() if ln.get_label() == "measured, 95 % quantile"][0]
    np.testing.assert_array_equal(measured.get_xdata(), kd)
    expected = res.table.sort_values("kd_Nms_rad")["theta_max_q95_rad"].to_numpy() * 180 / np.pi
    np.testing.assert_allclose(measured.get_ydata(), expected)
    assert "K_d sweep at K_p = 300" in fig._suptitle.get_text()


@pytest.mark.parametrize("args, words", [
    (("--kp", "1:100:100000000000", "--kd", "80"), ("--kp: '1:100:100000000000'", "count 100,000,000,000", "10,000")),
    (("--kp", "log:1:100:100000000000", "--kd", "80"), ("--kp", "count", "10,000")),
    (("--kp", "1:100:10000", "--kd", "1:100:10000"), ("--kp x --kd", "100,000,000 grid points", "1,000,000")),
    (("--kp", "1:100:0", "--kd", "80"), ("--kp", "count must be at least 1")),
    (("--kp", "nan:100:3", "--kd", "80"), ("--kp", "finite")),
    (("--kp", "100,200,100", "--kd", "80"), ("--kp", "100 is given more than once")),
    (("--kp", "100", "--kd", "-5"), ("--kd", "gains must be > 0, got -5")),
])
def test_grid_specs_are_checked_before_anything_is_allocated(cli, scen, tmp_path, args, words):
    res = cli("sweep", "gains", scen, *args, "--workers", "1", "--out", tmp_path / "o")
    one_error_line(res, *words)
    assert not (tmp_path / "o").exists()


def test_parse_spec_refuses_a_huge_count_without_allocating():
    import tracemalloc

    from escooter_cli.sweep import parse_spec

    tracemalloc.start()
    try:
        with pytest.raises(ScenarioError, match="count 100,000,000,000"):
            parse_spec("1:100:100000000000", "--kp")
        with pytest.raises(ScenarioError, match="at most 10,000 per axis"):
            parse_spec(",".join(["1"] * 20_000), "--kp")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 10 * 2**20


def test_points_times_runs_is_limited(cli, tmp_path):
    d = short("paper_montecarlo")
    d["uncertainty"]["runs"] = 100
    p = write_yaml(tmp_path / "mc.yaml", d)
    res = cli("sweep", "param", p, "--key", "scooter.com_height", "--values", "0.2:0.6:2000",
              "--runs", "1000", "--out", tmp_path / "o")
    one_error_line(res, "--values", "2,000 grid points x 1,000 runs = 2,000,000 runs", "1,000,000")
    res = cli("sweep", "param", p, "--key", "scooter.com_height", "--values", "0.2:0.6:20000", "--out",
              tmp_path / "o")
    one_error_line(res, "--values", "count 20,000")


@pytest.mark.parametrize("cmd", [("simulate",), ("sweep", "gains"), ("sweep", "param")])
@pytest.mark.parametrize("chunk", ["0", "-1"])
def test_chunk_size_must_be_positive(cli, tmp_path, cmd, chunk):
    d = short("paper_montecarlo")
    d["uncertainty"]["runs"] = 8
    p = write_yaml(tmp_path / "mc.yaml", d)
    extra = {"simulate": (), "gains": ("--kp", "200,300", "--kd", "80"),
             "param": ("--key", "scooter.mass", "--values", "14,15")}[cmd[-1]]
    res = cli(*cmd, p, *extra, "--chunk-size", chunk, "--workers", "1", "--out", tmp_path / "o")
    one_error_line(res, "--chunk-size", f"got {chunk}", "greater than or equal to 1")
    assert not (tmp_path / "o").exists()


def test_chunk_size_is_checked_by_the_library_too():
    from escooter_cli.montecarlo import make_tasks

    for bad in (0, -1, 2.5):
        with pytest.raises(ScenarioError, match="--chunk-size"):
            make_tasks(None, np.zeros((1, 4, 3)), np.zeros(0, np.int64), chunk_size=bad)


@pytest.mark.parametrize("option, value, words", [
    ("--max-torque-nm", "-5", ("> 0",)), ("--max-torque-nm", "inf", ("finite",)),
    ("--max-torque-nm", "0", ("> 0",)), ("--max-roll-deg", "nan", ("finite",)),
    ("--max-roll-deg", "-1", ("> 0",)), ("--max-roll-deg", "200", ("<= 180",)),
])
def test_limits_of_the_recommendation_must_be_finite_and_positive(cli, scen, tmp_path, option, value, words):
    for cmd in (("sweep", "gains", scen, "--kp", "200,300", "--kd", "80"),
                ("sweep", "param", scen, "--key", "scooter.mass", "--values", "14,15")):
        res = cli(*cmd, option, value, "--workers", "1", "--out", tmp_path / "o")
        one_error_line(res, option, f"got {value}", *words)
        assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("value", ["nan", "inf", "2", "-0.1", "x"])
def test_max_fall_probability_is_a_probability(cli, scen, tmp_path, value):
    res = cli("sweep", "param", scen, "--key", "scooter.mass", "--values", "14,15", "--max-fall-probability", value,
              "--out", tmp_path / "o")
    one_error_line(res, "--max-fall-probability", value)


@pytest.mark.parametrize("args, words", [
    (("--runs", "abc"), ("escooter simulate: --runs:", "integer", "got abc", "--help")),
    (("--seed", "1.5"), ("--seed:", "integer", "got 1.5")),
    (("--workers", "two"), ("--workers:", "integer", "got two")),
    (("--format", "gif"), ("--format:", "'gif' is not one of 'png', 'svg', 'pdf'")),
    (("--executor", "ray"), ("--executor:", "'ray' is not one of 'local', 'dask'")),
    (("--bogus",), ("no such option --bogus",)),
])
def test_typer_parse_errors_are_one_line(cli, scen, tmp_path, args, words):
    res = cli("simulate", scen, *args, "--out", tmp_path / "o")
    one_error_line(res, *words)
    assert "Usage:" not in res.output and "Try '" not in res.output
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("args, words", [
    (("simulate",), ("escooter simulate: missing argument SCENARIO",)),
    (("studies", "copy"), ("escooter studies copy: missing argument NAME",)),
    (("report", "x"), ("escooter report: missing option --out",)),
    (("frobnicate",), ("no such command 'frobnicate'",)),
])
def test_missing_arguments_and_unknown_commands_are_one_line(cli, args, words):
    one_error_line(cli(*args), *words)


# ============================================================================ error wording


def test_a_union_field_gives_one_message_naming_what_is_allowed(tmp_path, cli):
    d = short()
    d["analysis"]["settle_time"] = "soon"
    res = cli("validate", write_yaml(tmp_path / "s.yaml", d))
    line = one_error_line(res, "analysis.settle_time: Input should be 'auto' or a valid number, got 'soon'")
    assert "constrained-float" not in line
    d["analysis"]["settle_time"] = -1
    res = cli("validate", write_yaml(tmp_path / "s.yaml", d))
    one_error_line(res, "analysis.settle_time: Input should be 'auto' or greater than or equal to 0, got -1")


def test_a_wrong_kind_tag_names_the_key_and_the_kinds(paper_dict):
    d = copy.deepcopy(paper_dict)
    d["inputs"]["speed"] = {"type": "warp"}
    with pytest.raises(ScenarioError) as exc:
        scenario_from_dict(d)
    assert exc.value.problems == [("inputs.speed.type",
                                   "'warp' is not one of 'constant', 'sinusoid', 'trapezoid', 'table'")]
    d["inputs"]["speed"] = {"speed": 3.0}
    with pytest.raises(ScenarioError) as exc:
        scenario_from_dict(d)
    assert exc.value.problems == [("inputs.speed", "needs a type key saying which kind this is (see `escooter schema`)")]


def test_large_values_are_quoted_short(paper_dict):
    d = copy.deepcopy(paper_dict)
    d["inputs"]["speed"] = list(range(100_000))
    d["title"] = ["x" * 1000] * 1000
    with pytest.raises(ScenarioError) as exc:
        scenario_from_dict(d)
    assert all(len(m) < 200 for _, m in exc.value.problems)


# ============================================================================ hostile YAML and JSON


def _scenario_text(extra: str = "") -> str:
    return yaml.safe_dump(short(), sort_keys=False) + extra


@pytest.mark.parametrize("text, words", [
    ("? [a, b]\n: 1\n", ("line", "a key must be a name or a number, not a sequence")),
    ("? {a: 1}\n: 1\n", ("a key must be a name or a number, not a mapping",)),
    ("note: 2001-13-45\n", ("line", "month must be in 1..12")),
    ("note: " + "9" * 5000 + "\n", ("line", "cannot read this value")),
    ("note: !!int 0x\n", ("cannot read this value",)),
    ("note: !!map 5\n", ("expected a mapping node",)),
    ("note: &a [1, *a]\n", ("alias *a refers to a node that contains it",)),
    ("note: !!python/object:os.system x\n", ("could not determine a constructor",)),
])
def test_hostile_yaml_values_are_one_line(tmp_path, cli, text, words):
    p = tmp_path / "h.yaml"
    p.write_text(_scenario_text(text))
    one_error_line(cli("validate", p), str(p), *words)


@pytest.mark.parametrize("style", ["flow", "block"])
def test_deep_nesting_is_refused_without_recursion(tmp_path, cli, style):
    if style == "flow":
        deep = "note: " + "[" * 5000 + "]" * 5000 + "\n"
    else:  # indentation grows with depth: 500 levels are 250 kB
        deep = "note:\n" + "".join("  " * (i + 1) + "- \n" for i in range(500))
    p = tmp_path / "deep.yaml"
    p.write_text(_scenario_text(deep))
    line = one_error_line(cli("validate", p), str(p), "nest")
    assert "Recursion" not in line


def _bomb(levels: int, width: int = 9) -> str:
    """A "billion laughs": each level lists the previous one ``width`` times (width**levels
    strings once expanded)."""
    names = "abcdefghijklmnop"
    lines = [f"{names[0]}: &{names[0]} [{','.join(['lol'] * width)}]"]
    for i in range(1, levels):
        lines.append(f"{names[i]}: &{names[i]} [{','.join([f'*{names[i - 1]}'] * width)}]")
    return "\n".join(lines) + "\n"


def test_an_alias_bomb_is_refused_at_once(tmp_path, cli, monkeypatch):
    bomb = _bomb(9)
    assert len(bomb.encode()) < 400
    d = short()
    text = "bomb:\n" + "".join("  " + ln + "\n" for ln in bomb.splitlines())
    p = tmp_path / "bomb.yaml"
    # the bomb where a list is expected: controllers
    p.write_text(text + yaml.safe_dump({k: v for k, v in d.items() if k != "controllers"}) + "controllers: *i\n")
    # refused by the reader, before the expanded document (9^9 strings) reaches validation, where
    # the old reader spent 45 s of CPU: validation is never called
    import escooter_cli.scenario as scenario

    def never(*args, **kwargs):
        raise AssertionError("the alias bomb reached validation")

    monkeypatch.setattr(scenario, "scenario_from_dict", never)
    one_error_line(cli("validate", p), str(p), "aliases expand to more than 10,000 nodes")


def test_ordinary_anchors_and_merge_keys_still_load(tmp_path):
    d = short()
    text = yaml.safe_dump({k: v for k, v in d.items() if k != "controllers"}, sort_keys=False)
    text += ("controllers:\n"
             "  - &pd {name: PD, law: pd, kp: 300.0, kd: 80.0}\n"
             "  - {<<: *pd, name: FL, law: pd_fl}\n")
    p = tmp_path / "anchors.yaml"
    p.write_text(text)
    sc = load_scenario(p)
    assert [(c.name, c.law, c.kp) for c in sc.controllers] == [("PD", "pd", 300.0), ("FL", "pd_fl", 300.0)]


def test_resolved_scenarios_are_written_without_aliases():
    from escooter_cli import readers

    from escooter_cli.scenario import dump_scenario

    d = short()
    t = [0.0, 1.0, 2.0, 3.0]
    d["inputs"]["speed"] = {"type": "table", "time_s": t, "speed_m_s": t}
    sc = scenario_from_dict(d)
    text = dump_scenario(sc)
    assert "&id" not in text and "*id" not in text
    assert readers.load_yaml(text)["inputs"]["speed"]["speed_m_s"] == t


def test_yaml_larger_than_the_limit_is_refused(tmp_path, cli, monkeypatch):
    from escooter_cli import readers

    monkeypatch.setattr(readers, "MAX_YAML_BYTES", 4096)
    p = tmp_path / "big.yaml"
    p.write_text(_scenario_text("description: " + "x" * 5000 + "\n"))
    one_error_line(cli("validate", p), str(p), "more than the", "allowed")


def test_json_depth_and_size_are_bounded():
    from escooter_cli import readers

    with pytest.raises(ValueError, match="nested more than 32 levels"):
        readers.load_json("[" * 5000 + "]" * 5000)
    with pytest.raises(ValueError, match="nested more than 32 levels"):
        readers.load_json("[" * 40 + "]" * 40)
    assert readers.load_json('{"a": [[1]]}') == {"a": [[1]]}


@pytest.fixture(scope="module")
def study_out(tmp_path_factory):
    from typer.testing import CliRunner

    from escooter_cli.cli import app

    base = tmp_path_factory.mktemp("hostile_study")
    p = write_yaml(base / "s.yaml", short())
    out = base / "out"
    res = CliRunner().invoke(app, ["simulate", str(p), "--out", str(out)], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    return out


@pytest.mark.slow
@pytest.mark.parametrize("name, text, words", [
    ("manifest.json", "[" * 5000 + "]" * 5000, ("manifest.json", "nested more than 32 levels")),
    ("manifest.json", '{"tool": "escooter", "x": ' + "[" * 3000 + "]" * 3000 + "}", ("nested more than 32",)),
    ("scenario.resolved.yaml", "a: " + "[" * 5000 + "]" * 5000 + "\n", ("scenario.resolved.yaml", "nest")),
    ("scenario.resolved.yaml", _bomb(9), ("scenario.resolved.yaml", "aliases expand")),
])
def test_report_refuses_deep_or_exploding_study_files(cli, study_out, tmp_path, name, text, words):
    import shutil

    d = tmp_path / "study"
    shutil.copytree(study_out, d)
    (d / name).write_text(text)
    out = tmp_path / "r.html"
    one_error_line(cli("report", d, "--out", out), *words)
    assert not out.exists() and not list(tmp_path.glob(".r.html*"))


# ============================================================================ documented maxima


def test_the_documented_step_maximum_is_what_the_schema_allows(tmp_path, cli):
    d = short()
    d["duration"] = 50_000.0
    res = cli("validate", write_yaml(tmp_path / "s.yaml", d))
    one_error_line(res, "50,000,000 steps; at most 10,000,000")
    d["duration"] = 10_000.0
    assert scenario_from_dict(d).n_steps == 10_000_000


def test_the_documented_run_maximum_is_what_the_schema_allows():
    from escooter_cli.uncertainty import with_runs_and_seed

    sc = load_scenario(STUDIES / "paper_montecarlo.yaml")
    with pytest.raises(ScenarioError, match=r"--runs: Input should be less than or equal to 10000000, got 10000001"):
        with_runs_and_seed(sc, 10_000_001, None)
    assert with_runs_and_seed(sc, 10_000_000, None).uncertainty.runs == 10_000_000


def test_a_study_that_does_not_fit_in_memory_is_refused_up_front(cli, tmp_path, monkeypatch):
    from escooter_cli import budget

    # a streamed study of 1,000,000 runs needs about 450 MiB on one worker (budget.estimate)
    monkeypatch.setattr(budget, "available_memory", lambda: 450 * 2**20)
    res = cli("simulate", STUDIES / "paper_montecarlo.yaml", "--runs", "1000000", "--workers", "1",
              "--out", tmp_path / "o")
    line = one_error_line(res, "--runs: the study would need about", "of memory", "450 MiB is available",
                          "At most about")
    assert "━" not in res.stderr  # refused before the progress bar started
    assert not (tmp_path / "o").exists()
    fit = int(line.split("At most about ")[1].split(" runs")[0].replace(",", ""))
    assert 0 < fit < 1_000_000
    # the runs it names do fit
    sc = load_scenario(STUDIES / "paper_montecarlo.yaml")
    from escooter_cli.uncertainty import with_runs_and_seed

    from escooter_cli.store import streams

    budget.check(with_runs_and_seed(sc, fit, None), "--runs", workers=1,
                 streamed=streams(None, fit * len(sc.controllers), False))


def test_a_deterministic_run_too_long_for_memory_is_refused(cli, tmp_path, monkeypatch):
    from escooter_cli import budget

    monkeypatch.setattr(budget, "available_memory", lambda: 512 * 2**20)
    d = short()
    d["duration"] = 10_000.0
    d["analysis"]["output_interval"] = d.get("time_step", 0.001)
    p = write_yaml(tmp_path / "long.yaml", d)
    for cmd in (("simulate", p, "--out", tmp_path / "o"), ("validate", p)):
        one_error_line(cli(*cmd), f"{p}: duration: the study would need about", "512 MiB is available",
                       "output_interval")
    assert not (tmp_path / "o").exists()


def test_a_sweep_too_large_for_memory_is_refused(cli, scen, tmp_path, monkeypatch):
    from escooter_cli import budget

    monkeypatch.setattr(budget, "available_memory", lambda: 512 * 2**20)
    res = cli("sweep", "gains", scen, "--kp", "100:800:1000", "--kd", "10:200:1000", "--workers", "1", "--out",
              tmp_path / "o")
    one_error_line(res, "--kp x --kd: the study would need", "runs in all fit")


def test_the_memory_estimate_grows_with_what_a_study_holds():
    from escooter_cli import budget

    sc = load_scenario(STUDIES / "paper_montecarlo.yaml")
    from escooter_cli.uncertainty import with_runs_and_seed

    e1 = budget.estimate(with_runs_and_seed(sc, 10_000, None), workers=1).parts["per-run tables"]
    e2 = budget.estimate(with_runs_and_seed(sc, 20_000, None), workers=1).parts["per-run tables"]
    assert e2 == pytest.approx(2 * e1)
    d = short("paper")
    d["duration"] = 100.0
    a = budget.estimate(scenario_from_dict(d)).parts
    d["duration"] = 200.0
    b = budget.estimate(scenario_from_dict(d)).parts
    assert b["input series"] == pytest.approx(2 * a["input series"])
    assert b["recorded series"] == pytest.approx(2 * a["recorded series"], rel=1e-3)


# ============================================================================ inputs that block


def _run_cli(*args, timeout=120):
    """The installed command in a subprocess (a hang shows as a timeout, not a stuck suite)."""
    return subprocess.run([sys.executable, "-m", "escooter_cli.cli", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.slow
@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
def test_a_table_file_that_is_a_fifo_or_a_device_is_refused(tmp_path):
    fifo = tmp_path / "speed.csv"
    os.mkfifo(fifo)
    d = short()
    for target in ("speed.csv", "/dev/zero"):
        d["inputs"]["speed"] = {"type": "table", "file": target}
        p = write_yaml(tmp_path / "s.yaml", d)
        proc = _run_cli("validate", p)
        assert proc.returncode == 2, proc.stderr
        assert "not a regular file" in proc.stderr and "Traceback" not in proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.slow
@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
def test_a_scenario_that_is_a_fifo_or_a_device_is_refused(tmp_path):
    fifo = tmp_path / "s.yaml"
    os.mkfifo(fifo)
    for target in (fifo, "/dev/zero"):
        proc = _run_cli("validate", target)
        assert proc.returncode == 2 and "not a regular file" in proc.stderr, proc.stderr
        assert "Traceback" not in proc.stderr


def test_read_regular_file_does_not_read_past_the_limit(tmp_path):
    from escooter_cli import readers

    p = tmp_path / "f"
    p.write_bytes(b"x" * 100)
    assert readers.read_regular_file(p, 100) == b"x" * 100
    with pytest.raises(OSError, match="more than"):
        readers.read_regular_file(p, 99)


# ============================================================================ smaller


def test_a_file_that_is_not_a_table_is_not_quoted(tmp_path, cli):
    secret = tmp_path / "shadow"
    secret.write_text("root:$6$hunter2secret:19000:0:99999:7:::\ndaemon:*:19000:0:99999:7:::\n")
    d = short()
    d["inputs"]["speed"] = {"type": "table", "file": str(secret)}
    res = cli("validate", write_yaml(tmp_path / "s.yaml", d))
    line = one_error_line(res, "is not a CSV table", "time_s, speed_m_s")
    assert "hunter2" not in line and "$6$" not in line and "daemon" not in line


def test_a_table_quotes_only_its_header_and_a_short_cell(tmp_path, cli):
    d = short()
    d["inputs"]["speed"] = {"type": "table", "file": "v.csv"}
    p = write_yaml(tmp_path / "s.yaml", d)
    (tmp_path / "v.csv").write_text("t,v\n0,1\n")
    one_error_line(cli("validate", p), "lacks column(s) time_s, speed_m_s; it has t, v")
    (tmp_path / "v.csv").write_text("time_s,speed_m_s\n0,1\n1," + "z" * 500 + "\n")
    line = one_error_line(cli("validate", p), "line 3: speed_m_s='zzzz", "is not a number")
    assert "z" * 30 not in line


def test_only_the_needed_columns_of_a_table_reach_the_resolved_scenario(tmp_path):
    from escooter_cli.scenario import dump_scenario

    d = short()
    d["inputs"]["speed"] = {"type": "table", "file": "v.csv"}
    p = write_yaml(tmp_path / "s.yaml", d)
    (tmp_path / "v.csv").write_text("time_s,speed_m_s,password\n0,3,a1\n1,3,b2\n2,3,c3\n3,3,d4\n")
    text = dump_scenario(load_scenario(p))
    assert "password" not in text and "b2" not in text


def test_a_csv_with_a_byte_order_mark_loads(tmp_path):
    d = short()
    d["inputs"]["speed"] = {"type": "table", "file": "v.csv"}
    p = write_yaml(tmp_path / "s.yaml", d)
    (tmp_path / "v.csv").write_bytes(b"\xef\xbb\xbftime_s,speed_m_s\r\n0,3\r\n1,3\r\n2,3\r\n3,3\r\n")
    sc = load_scenario(p)
    assert list(sc.inputs.speed.time_s) == [0.0, 1.0, 2.0, 3.0]
    p.write_bytes(b"\xef\xbb\xbf" + p.read_bytes())  # and a scenario with one
    assert load_scenario(p) == sc


def test_a_binary_table_file_is_not_quoted(tmp_path, cli):
    d = short()
    d["inputs"]["speed"] = {"type": "table", "file": "v.csv"}
    p = write_yaml(tmp_path / "s.yaml", d)
    (tmp_path / "v.csv").write_bytes(b"time_s,speed_m_s\n0,1\n\xff\xfeSECRET\n")
    line = one_error_line(cli("validate", p), "not UTF-8 text (at byte 21)")
    assert "SECRET" not in line and "xff" not in line


def test_a_chain_of_aliases_is_bounded_in_depth_too():
    from escooter_cli import readers

    text = "a0: &a0 [1]\n" + "".join(f"a{i}: &a{i} [*a{i - 1}]\n" for i in range(1, 60))
    with pytest.raises(yaml.YAMLError, match="once its aliases are expanded"):
        readers.load_yaml(text)


def test_a_csv_table_has_a_row_limit(tmp_path, monkeypatch):
    from escooter_cli import scenario as scenario_module

    monkeypatch.setattr(scenario_module, "MAX_TABLE_ROWS", 10)
    d = short()
    d["inputs"]["speed"] = {"type": "table", "file": "v.csv"}
    p = write_yaml(tmp_path / "s.yaml", d)
    (tmp_path / "v.csv").write_text("time_s,speed_m_s\n" + "".join(f"{i},3\n" for i in range(11)))
    with pytest.raises(ScenarioError, match="has 11 rows; at most 10"):
        load_scenario(p)


def test_extreme_gains_are_refused_in_one_line_without_numpy_warnings(cli, tmp_path):
    """Gains the model cannot compute with are refused before any run (the step check and
    the derived-quantity checks), in one line, with no RuntimeWarning on the way."""
    p = write_yaml(tmp_path / "s.yaml", short())
    out = tmp_path / "g"
    res = cli("sweep", "gains", p, "--kp", "1e-300,1e300", "--kd", "1e-300,1e300", "--controller", "PD",
              "--workers", "1", "--out", out)
    assert res.exit_code == 2 and "RuntimeWarning" not in res.output
    assert "grid point" in res.stderr and "cannot be computed" in res.stderr
    assert not out.exists()
    d = short()
    d["controllers"][0]["kp"] = 1e300
    res = cli("simulate", write_yaml(tmp_path / "k.yaml", d), "--out", tmp_path / "s")
    assert res.exit_code == 2 and "RuntimeWarning" not in res.output
    assert "largest stable step" in res.stderr or "cannot be computed" in res.stderr
    assert not (tmp_path / "s").exists()


def test_numpy_warnings_during_a_study_become_rows_of_the_warnings_table():
    from escooter_cli.cli import numerical_warnings, with_numerical_warnings
    import pandas as pd

    with numerical_warnings() as found:
        np.float64(1e300) * np.float64(1e300)
        np.float64(1.0) / np.float64(0.0)
    assert len(found) == 1 and "overflow" in found[0] and "division by zero" in found[0]
    empty = pd.DataFrame(columns=["kind", "controller", "time_s", "value", "limit", "message"])
    table = with_numerical_warnings(empty, found)
    assert list(table["kind"]) == ["numerical"] and table["message"].iloc[0] == found[0]


def test_light_damping_raises_no_numpy_warning():
    from escooter_cli import bounds

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for kd in (0.5, 1e-3, 1.0, 3.0):
            assert np.isfinite(bounds.l1_norm_rate(2.16, kd, 300.0))
