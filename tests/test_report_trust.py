"""escooter report on numerical trust: runs not computed (non-finite states) and time steps
the step check flags (README, "Numerical trust: the step check").

Small real studies, written once for the module: a deterministic run of four controllers
(PD; STIFF, whose 0.5 ms time step the step check flags; SAMPLED, a 10 Hz loop unstable
at its control rate; BIASED, whose roll-rate sensor reads 1e8 deg/s so that its state
becomes non-finite), a 16-run Monte Carlo study of the first three with roll rates up to
1.8e5 deg/s (some runs not computed), and a parameter sweep with every run of one point
not computed. Every expected count is read from the study's own CSV tables.
"""

from __future__ import annotations

import html
import re
import shutil
from pathlib import Path

import pandas as pd
import pytest

from escooter_cli.report import build_report
from escooter_cli.report.formatting import fnum

from .conftest import study_dict, write_yaml
from .test_report import _run


def _trust_scenario(runs: int | None = None, roll_deg_high: float = 40.0) -> dict:
    d = {
        "title": "Numerical trust check",
        "duration": 1.5, "time_step": 0.0005,
        "initial": {"roll_deg": 5.0},
        "inputs": {"path": {"type": "straight"}, "speed": {"type": "constant", "speed": 2.0}},
        "analysis": {"settle_time": 0.5, "fall_angle_deg": 30.0},
        "controllers": [
            {"name": "PD", "law": "pd", "kp": 300.0, "kd": 80.0},
            {"name": "STIFF", "law": "pd", "kp": 3.0e6, "kd": 1.0e4},
            {"name": "SAMPLED", "law": "pd", "kp": 300.0, "kd": 80.0, "control_rate_hz": 10.0},
        ],
    }
    if runs is None:
        d["controllers"].append({"name": "BIASED", "law": "pd", "kp": 300.0, "kd": 80.0,
                                 "measurement": {"roll_rate_bias_deg_s": 1.0e8}})
    else:
        d["uncertainty"] = {"runs": runs, "seed": 5, "reservoir": 4, "parameters": {
            "initial.roll_rate_deg_s": {"distribution": "uniform", "low": 0.0, "high": 1.8e5},
            "initial.roll_deg": {"distribution": "uniform", "low": 0.0, "high": roll_deg_high}}}
    return d


@pytest.fixture(scope="module")
def trust(tmp_path_factory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("trust_studies")
    out = {k: base / k for k in ("det", "mc", "sw", "fall")}
    _run("simulate", write_yaml(base / "det.yaml", _trust_scenario()), "--out", out["det"])
    _run("simulate", write_yaml(base / "mc.yaml", _trust_scenario(16)), "--out", out["mc"], "--workers", "1")
    _run("sweep", "param", write_yaml(base / "sw.yaml", _trust_scenario(8, roll_deg_high=20.0)),
         "--key", "controllers.PD.measurement.roll_rate_bias_deg_s", "--values", "0,1e12", "--out", out["sw"],
         "--workers", "1", "--max-fall-probability", "0.5")
    fall = study_dict("paper")
    fall.update(duration=2.0, controllers=fall["controllers"][:1])
    fall["analysis"]["fall_angle_deg"] = 3.0  # below the initial roll of 5 deg: a warning about the scenario
    fall["initial"]["roll_deg"] = 5.0
    _run("simulate", write_yaml(base / "fall.yaml", fall), "--out", out["fall"])
    return out


def _report(dirs, tmp: Path, name: str = "r.html") -> str:
    out = tmp / name
    build_report(list(dirs), out, force=True)
    return out.read_text(encoding="utf-8")


def _section(text: str, i: int = 1) -> str:
    start = text.index(f'id="s{i}"')
    end = text.find(f'id="s{i + 1}"')
    return text[start:end if end > 0 else len(text)]


def _plain(fragment: str) -> str:
    """Text of an HTML fragment, tags as spaces, whitespace runs as one space."""
    return re.sub(r"\s+", " ", html.unescape(re.sub(r"<[^>]+>", " ", fragment)))


def _headline(sec: str) -> str:
    """The alert list right after the section's heading and directory line, before the glance."""
    m = re.search(r'<ul class="alert">(.*?)</ul>', sec, re.S)
    assert m, "no headline"
    assert sec.index('<ul class="alert">') < sec.index('<ul class="glance">')
    assert sec.index('<ul class="alert">') < sec.index('id="s1-scenario"')
    return _plain(m.group(1))


def _cells(sec: str, first: str) -> list[list[str]]:
    """The cells (as text) of the table rows of ``sec`` whose first cell starts with ``first``."""
    out = []
    for r in re.findall(r"<tr>(.*?)</tr>", sec, re.S):
        cells = [_plain(c).strip() for c in re.findall(r"<td[^>]*>(.*?)</td>", r, re.S)]
        if cells and cells[0].startswith(first):
            out.append(cells)
    assert out, first
    return out


def _row(sec: str, first: str) -> str:
    return " | ".join(" | ".join(c) for c in _cells(sec, first))


# ----------------------------------------------------------------------------- deterministic


@pytest.mark.slow
def test_a_controller_not_computed_heads_its_section_with_the_count(trust, tmp_path):
    s = pd.read_csv(trust["det"] / "summary.csv").set_index("controller")
    assert s.loc["BIASED", "status"] == "not computed" and not s.loc["BIASED", "fallen"]
    assert s.loc["STIFF", "step_check"] == "inaccurate" and s.loc["SAMPLED", "status"] == "fell"
    sec = _section(_report([trust["det"]], tmp_path))
    head = _headline(sec)
    assert "NOT COMPUTED: 1 of 4 controllers" in head and "BIASED" in head and "not a fall" in head
    assert "STEP CHECK: 1 of 4 controllers flagged inaccurate" in head and "STIFF" in head
    assert "|λh| = 2.155" in head  # step_lambda_h of summary.csv, rounded
    # the results table: the status per controller; a run not computed shows no measured number
    results = sec[sec.index('id="s1-results"'):sec.index('id="s1-bounds"')]
    biased = _row(results, "BIASED")
    assert "NOT COMPUTED" in biased and "non-finite at" in biased
    for col in ("tau_peak_Nm", "tau_rms_Nm"):
        assert s.loc["BIASED", col] > 1e5 and fnum(s.loc["BIASED", col]) not in biased, col
    assert biased.count("—") == 5  # max |θ| and its time, max |dθ/dt|, peak and RMS torque
    stiff = _row(results, "STIFF")
    assert "step inaccurate" in stiff and "|λh| = 2.16 ≥ 1" in stiff
    sampled = _row(results, "SAMPLED")
    assert "fell" in sampled and "UNSTABLE" in sampled and "ρ = 3.033" in sampled and "z: −3.033, 0.7037" in sampled
    assert "ok" in _row(results, "PD")
    # the list of studies at the top of the report flags it too
    assert "runs not computed" in _plain(_report([trust["det"]], tmp_path).split('id="contents"')[0])


@pytest.mark.slow
def test_bounds_not_computed_or_not_judged_are_never_held_or_violated(trust, tmp_path):
    d = shutil.copytree(trust["det"], tmp_path / "det")
    b = pd.read_csv(d / "bounds.csv")
    words = b["verdict"].astype(str)
    untrusted = words.str.startswith(("not computed", "not judged"))
    assert set(b.loc[untrusted, "controller"]) == {"STIFF", "BIASED"}
    assert b.loc[untrusted, "violated"].isna().all() and b.loc[untrusted, "bound"].isna().all()
    # a bound value beside such a verdict (as a newer engine might write, for information)
    # must not turn it into "held": the verdict's prefix decides
    b.loc[untrusted, "bound"] = 1.0
    b.to_csv(d / "bounds.csv", index=False)
    sec = _section(_report([d], tmp_path))
    bounds = sec[sec.index('id="s1-bounds"'):sec.index('id="s1-warnings"')]
    for ctrl, prefix in (("STIFF", "not judged"), ("BIASED", "not computed")):
        row = _row(bounds, ctrl)
        assert row.count(prefix) >= 6, (ctrl, row)  # 2 quantities x 3 families, a posteriori
        assert "held" not in row and "VIOLATED" not in row, (ctrl, row)
    assert "held" in _row(bounds, "PD")
    glance = _plain(re.search(r'<ul class="glance">(.*?)</ul>', sec, re.S).group(1))
    n_judged = int((~untrusted & pd.read_csv(trust["det"] / "bounds.csv")["bound"].notna()).sum())
    assert f"of {n_judged} judged bound checks violated" in glance
    assert "12 not computed (BIASED)" in glance and "12 not judged (STIFF)" in glance


@pytest.mark.slow
def test_the_warnings_of_numerical_trust_are_shown(trust, tmp_path):
    sec = _section(_report([trust["det"]], tmp_path))
    warn = _plain(sec[sec.index('id="s1-warnings"'):sec.index('id="s1-provenance"')])
    w = pd.read_csv(trust["det"] / "warnings.csv")
    assert {"not_computed", "step_accuracy", "unstable_upright"} <= set(w["kind"])
    assert "NOT COMPUTED" in warn and "step check: inaccurate" in warn
    msg = w.loc[(w["kind"] == "unstable_upright") & (w["controller"] == "SAMPLED"), "message"].iloc[0]
    assert "discrete poles" in msg and msg in warn


@pytest.mark.slow
def test_a_warning_about_the_whole_scenario_is_reported_not_refused(trust, tmp_path):
    """fall_angle (the fall angle below the initial roll) names no controller."""
    w = pd.read_csv(trust["fall"] / "warnings.csv")
    assert "fall_angle" in set(w["kind"]) and w.loc[w["kind"] == "fall_angle", "controller"].isna().all()
    sec = _plain(_section(_report([trust["fall"]], tmp_path)))
    assert "fall angle below the initial roll" in sec and "every controller" in sec
    assert w.loc[w["kind"] == "fall_angle", "message"].iloc[0] in sec


def test_the_status_words_are_the_engines():
    from escooter_cli import simulation
    from escooter_cli.report import trust

    assert (trust.OK, trust.FELL, trust.NOT_COMPUTED) == (simulation.STATUS_OK, simulation.STATUS_FELL,
                                                          simulation.STATUS_NOT_COMPUTED)


# ----------------------------------------------------------------------------- Monte Carlo


@pytest.mark.slow
def test_monte_carlo_counts_runs_not_computed_apart_from_falls(trust, tmp_path):
    r = pd.read_csv(trust["mc"] / "runs.csv")
    failed = r[r["status"] == "not computed"].groupby("controller").size()
    fell = r[r["status"] == "fell"].groupby("controller").size()
    flagged = r[r["step_check"] == "inaccurate"].groupby("controller").size()
    assert failed.sum() > 0 and fell.sum() > 0 and flagged.get("STIFF", 0) == 16
    sec = _section(_report([trust["mc"]], tmp_path))
    head = _headline(sec)
    assert f"NOT COMPUTED: {failed.sum()} of {len(r)} runs (" in head
    for n, k in failed.items():
        assert f"{n}: {k} of 16" in head
    assert "STEP CHECK: 16 of 48 runs flagged inaccurate (STIFF: 16 of 16)" in head
    stats = sec[sec.index('id="s1-mc"'):sec.index('id="s1-sensitivity"')]
    row = _row(stats, "runs not computed")
    for n in ("PD", "STIFF", "SAMPLED"):
        assert f"{failed.get(n, 0)} of 16" in row
    falls = _row(stats, "falls")
    s = pd.read_csv(trust["mc"] / "mc_summary.csv").set_index(["controller", "metric"])
    for n in ("PD", "STIFF", "SAMPLED"):
        p = s.loc[(n, "P(fallen)")]
        assert p["n"] == 16 - failed.get(n, 0) and p["count"] == fell.get(n, 0) and p["not_computed"] == failed.get(n, 0)
        assert f"{fell.get(n, 0)} of {16 - failed.get(n, 0)} ·" in falls
    # STIFF's bounds are not judged in any run: said so, not "no run had this bound"
    assert "not judged: the step check flags every computed run" in _row(stats, "|θ| exceeds the paper bound")
    # the worst runs are computed runs; the runs not computed are listed apart with their inputs
    worst = _plain(stats)
    for n in ("PD", "STIFF", "SAMPLED"):
        assert f"{n}: the 5 computed runs with the largest max |θ|" in worst
        assert "runs not computed (non-finite state) and their sampled values" in worst
    tables = re.findall(r'<p class="tcap">Table \d+\. PD: the 5 computed runs.*?</table>', stats, re.S)
    shown = {int(x) for x in re.findall(r'<tr><td class="num">(\d+)</td>', tables[0])}
    assert shown and not shown & set(r.loc[(r["controller"] == "PD") & (r["status"] == "not computed"), "run"])


@pytest.mark.slow
def test_the_nominal_run_of_a_monte_carlo_study_is_checked_too(trust, tmp_path):
    head = _headline(_section(_report([trust["mc"]], tmp_path)))
    assert "STEP CHECK (nominal run): 1 of 3 controllers flagged inaccurate" in head


# ----------------------------------------------------------------------------- sweeps


@pytest.mark.slow
def test_sweep_counts_runs_not_computed_and_points_without_a_result(trust, tmp_path):
    t = pd.read_csv(trust["sw"] / "sweep.csv")
    none = t[t["verdict"] == "not computed (numerical failure in every run)"]
    assert list(none["controller"]) == ["PD"] and (none["not_computed"] == none["runs"]).all()
    assert (t.loc[t["controller"] == "STIFF", "step_inaccurate"] > 0).all()
    assert t.loc[t["controller"] == "SAMPLED", "discrete_spectral_radius"].notna().all()
    sec = _section(_report([trust["sw"]], tmp_path))
    head = _headline(sec)
    assert f"NOT COMPUTED: {t['not_computed'].sum()} of {t['runs'].sum()} runs" in head
    assert "at 1 grid point(s) every run failed: PD point 1" in head
    assert "STEP CHECK: 2 of 6 grid points flagged inaccurate (STIFF: 2)" in head
    table = sec[sec.index("Grid points by outcome"):]
    heads = [_plain(h).strip() for h in re.findall(r"<th>(.*?)</th>", table[:table.index("</thead>")], re.S)]
    pd_row = dict(zip(heads, _cells(table, "PD")[0]))
    assert pd_row["not computed (every run)"] == "1"  # counted apart from the falls
    assert pd_row["fall"] == "1" and pd_row["points"] == "2"
    partial = t[(t["controller"] == "PD") & (t["not_computed"] > 0) & (t["not_computed"] < t["runs"])]
    assert pd_row["some runs not computed"] == f"{len(partial)} ({partial['not_computed'].sum()} runs)"
    warn = _plain(sec[sec.index('id="s1-warnings"'):])
    assert "have no result, every run not computed" in warn and "sampled loop: spectral radius 3.033" in warn
    size = pd.read_csv(trust["sw"] / "sizing.csv").set_index("controller")
    if "not_computed" in size.columns and size["not_computed"].notna().any():
        n = size["not_computed"].dropna().index[0]
        assert f"({int(size.loc[n, 'not_computed'])} not computed)" in _row(sec[sec.index("Sizing"):], n)
