"""Rare events: subset simulation against closed-form probabilities (standard-normal limit
states, and PD on a steady circle whose steady lean rises with the mass), unresolved
thresholds as results, the scooter's metrics, and the scenario's keys."""

from __future__ import annotations

import copy
import importlib.util
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from escooter_cli import rare
from escooter_cli import stats as est
from escooter_cli.errors import ScenarioError
from escooter_cli.executor import ProcessExecutor, SerialExecutor
from escooter_cli.scenario import scenario_from_dict
from escooter_cli.study import run_study

from .conftest import study_dict, write_yaml

ROOT = Path(__file__).resolve().parents[1]


def _bench():
    spec = importlib.util.spec_from_file_location("bench_rare", ROOT / "benchmarks" / "bench_rare.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _repeat(g, d, threshold, truth, seeds, n):
    res = [rare.subset_simulation(g, d, threshold, n=n, rng=np.random.default_rng(s)) for s in range(seeds)]
    est = np.array([r.probability for r in res])
    cover = np.mean([r.ci_low <= truth <= r.ci_high for r in res])
    return res, float(np.median(est) / truth), float(cover)


def test_linear_limit_state():
    """P(Z1 > beta) = Phi(-beta) = 1e-5, N = 1000: median within 1.3, intervals cover."""
    beta = stats.norm.isf(1e-5)
    res, med, cover = _repeat(lambda z: z[:, 0], 1, beta, 1e-5, 60, 1000)
    assert 1 / 1.3 < med < 1.3, med
    assert cover >= 0.85, cover
    r = res[0]
    assert r.resolved and len(r.levels) in (5, 6)
    assert r.runs == 1000 + 900 * (len(r.levels) - 1)
    # the levels are the standard-normal quantiles of 1e-1, 1e-2, ... (to sampling error)
    for lv in r.levels[:-1]:
        assert abs(stats.norm.sf(lv.threshold) / lv.probability - 1) < 0.6


def test_two_failure_regions_in_five_dimensions():
    """P(|a . Z| > beta) = 2 Phi(-beta): the chains find both half-spaces."""
    a = np.ones(5) / np.sqrt(5)
    beta = stats.norm.isf(0.5e-5)
    res, med, cover = _repeat(lambda z: np.abs(z @ a), 5, beta, 1e-5, 40, 1000)
    assert 1 / 1.3 < med < 1.3, med
    assert cover >= 0.85, cover


def test_plain_monte_carlo_when_the_first_level_reaches_the_threshold():
    r = rare.subset_simulation(lambda z: z[:, 0], 2, 0.5, n=2000, rng=np.random.default_rng(0))
    assert len(r.levels) == 1 and r.runs == 2000 and r.resolved
    k = round(r.probability * 2000)
    assert (r.ci_low, r.ci_high) == pytest.approx(est.wilson_interval(k, 2000))
    assert abs(r.probability - stats.norm.sf(0.5)) < 0.03


def test_unreachable_threshold_is_a_result():
    # a metric that saturates at 3: the third level's top tenth ties there (P(Z > 3 | Z > 2.33) = 0.14),
    # no run gets past it, and the event lies beyond what the runs resolve: P < P(Y > b_2) ~ 0.01
    r = rare.subset_simulation(lambda z: np.minimum(z[:, 0], 3.0), 1, 4.0, n=1000, rng=np.random.default_rng(1))
    assert not r.resolved and np.isnan(r.probability)
    assert len(r.levels) == 3 and r.probability_below == pytest.approx(0.01, rel=1e-9)
    assert "below what 2800 runs resolve" in r.note and "stops growing" in r.note
    # the same in the first level: 0 of N plain Monte Carlo runs, Wilson's upper end
    r = rare.subset_simulation(lambda z: np.minimum(z[:, 0], 1.0), 1, 2.0, n=500, rng=np.random.default_rng(1))
    assert not r.resolved and r.probability_below == pytest.approx(est.wilson_interval(0, 500)[1])
    # too few levels for the threshold
    r = rare.subset_simulation(lambda z: z[:, 0], 1, stats.norm.isf(1e-9), n=500, max_levels=3,
                               rng=np.random.default_rng(2))
    assert not r.resolved and r.probability_below == pytest.approx(0.01, rel=1e-9) and len(r.levels) == 3


def test_same_seed_same_estimate():
    f = lambda z: z.sum(axis=1)  # noqa: E731
    a = rare.subset_simulation(f, 3, 6.0, n=500, rng=np.random.default_rng(4))
    b = rare.subset_simulation(f, 3, 6.0, n=500, rng=np.random.default_rng(4))
    assert a.probability == b.probability and [lv.threshold for lv in a.levels] == [lv.threshold for lv in b.levels]


# ----------------------------------------------------------------------------- the scooter


def test_steady_circle_against_the_closed_form():
    """PD on a steady circle, mass ~ N(14, 1.5) kg: P(max |theta| > x) = P(m > m*(x))."""
    bench = _bench()
    truth, x_deg, results = bench.run(seeds=1, runs_per_level=1000, probability=1e-4)
    r = results[0]
    assert truth == pytest.approx(1e-4, rel=1e-9)
    assert r.resolved and r.ci_low <= truth <= r.ci_high, (r.probability, r.ci_low, r.ci_high)
    assert 0.5 < r.probability / truth < 2.0


def test_metric_values_count_a_fall_above_every_threshold():
    d = copy.deepcopy(study_dict("steady_circle"))
    d["controllers"] = [{"name": "WEAK", "law": "pd", "kp": 60.0, "kd": 20.0}]   # K_eff = 13 N m/rad: falls
    d["duration"] = 4.0
    d["analysis"] = {"settle_time": 1.0, "fall_angle_deg": 20.0}
    d["uncertainty"] = {"runs": 10, "parameters": {"scooter.mass": {"distribution": "uniform", "low": 10.0,
                                                                     "high": 30.0}},
                        "rare_events": {"events": [{"metric": "fall"}, {"metric": "tau_peak_Nm", "above": 5.0}]}}
    sc = scenario_from_dict(d)
    ev = rare.Evaluator(sc)
    z = np.array([[-3.0], [3.0]])        # 10.0 kg (K_eff > 0) and 30 kg (K_eff < 0: falls)
    (rows, summary), = ev.run([(0, z)], SerialExecutor())
    fall = rare.metric_values(sc.uncertainty.rare_events.events[0], rows, summary)
    tau = rare.metric_values(sc.uncertainty.rare_events.events[1], rows, summary)
    assert summary[1, 0] == 1.0 and np.isinf(fall[1]) and np.isinf(tau[1])
    assert np.isfinite(fall[0]) and fall[0] < 20.0
    assert rows[0, 0] == pytest.approx(10.0 + 20.0 * stats.norm.cdf(-3.0))


@pytest.mark.slow
def test_acceptance_one_in_a_million():
    """50 seeds, P = 1e-6, at most 2e4 runs each: median within x1.3, >= 85 % coverage."""
    bench = _bench()
    ex = ProcessExecutor(2)
    try:
        truth, _, results = bench.run(seeds=50, runs_per_level=3000, probability=1e-6, executor=ex)
    finally:
        ex.close()
    s = bench.summarise(truth, results)
    assert s["max_runs"] <= 20_000, s
    assert 1 / 1.3 <= s["median_ratio"] <= 1.3, s
    assert s["covered"] >= 0.85 * 50, s


# ----------------------------------------------------------------------------- the study and its keys


def _circle(events, **rare_keys):
    bench = _bench()
    d = bench.scenario_dict(3.0, 500)
    d["uncertainty"]["rare_events"] = {"runs_per_level": 500, "events": events, **rare_keys}
    d["uncertainty"]["runs"] = 50
    return d


@pytest.mark.slow
def test_cli_rare_events(cli, tmp_path):
    d = _circle([{"metric": "theta_max_deg", "above": 2.4}, {"metric": "theta_max_deg", "above": 9.0}], max_levels=4)
    out = tmp_path / "o"
    res = cli("simulate", write_yaml(tmp_path / "s.yaml", d), "--out", out, "--workers", "1")
    assert res.exit_code == 0, res.output
    t = pd.read_csv(out / "rare_events.csv")
    lv = pd.read_csv(out / "rare_levels.csv")
    assert list(t["event"]) == ["theta_max_deg > 2.4", "theta_max_deg > 9"]
    bench = _bench()
    truth = stats.norm.sf((bench.mass_for_lean(np.radians(2.4)) - 14.0) / 1.5)
    assert t["ci_low"][0] <= truth <= t["ci_high"][0]
    # 9 deg needs m > 64 kg: 33 standard deviations, beyond any level
    assert not t["resolved"][1] and t["probability_below"][1] > 0
    assert set(lv["event"]) == set(t["event"]) and (lv.groupby("event")["final"].sum() <= 1).all()
    assert (out / "rare_events.png").is_file()
    assert "rare events by subset simulation" in res.stdout and "below what" in res.stdout


@pytest.mark.slow
def test_rare_events_use_the_seed_and_add_notes():
    sc = scenario_from_dict(_circle([{"metric": "theta_max_deg", "above": 2.4}]))
    mc, r1 = run_study(sc)
    _, r2 = run_study(sc)
    _, r3 = run_study(sc, seed=9)
    assert r1.table["probability"][0] == r2.table["probability"][0] != r3.table["probability"][0]
    assert any(n.startswith("rare events: subset simulation") for n in mc.notes)


@pytest.mark.parametrize("event, message", [
    ({"metric": "theta_max_rad", "above": 0.05},
     "metric 'theta_max_rad': wrong unit; thresholds on theta_max are given in deg: use metric theta_max_deg"),
    ({"metric": "roll_max_deg", "above": 5.0}, "unknown metric 'roll_max_deg'"),
    ({"metric": "tau_peak_Nm", "above": -5.0}, "above: -5.0 N m: must be > 0"),
    ({"metric": "theta_max_deg", "above": "5 deg"}, "above: give a plain number in deg, the unit of theta_max_deg"),
    ({"metric": "fall", "above": 30.0}, "metric fall takes no threshold"),
])
def test_bad_events_are_one_line_exit_2_nothing_written(cli, tmp_path, event, message):
    d = _circle([event])
    with pytest.raises(ScenarioError, match="uncertainty.rare_events.events.0"):
        scenario_from_dict(d)
    out = tmp_path / "o"
    res = cli("simulate", write_yaml(tmp_path / "s.yaml", d), "--out", out)
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "uncertainty.rare_events.events.0" in lines[0], lines
    assert not out.exists()


def test_noise_and_unknown_controllers_are_refused():
    d = _circle([{"metric": "fall"}], controllers=["NOPE"])
    with pytest.raises(ScenarioError, match="uncertainty.rare_events.controllers: no controller named 'NOPE'"):
        scenario_from_dict(d)
    d = _circle([{"metric": "fall"}])
    d["controllers"][0]["measurement"] = {"roll_noise_std_deg": 0.1}
    with pytest.raises(ScenarioError, match="sensor noise .*controllers.PD.measurement.* is not supported"):
        scenario_from_dict(d)


def test_lean_controllers_have_no_tight_bound_ratio():
    d = copy.deepcopy(study_dict("momentum_wheel"))
    d["uncertainty"]["rare_events"] = {"events": [{"metric": "theta_tight_post_ratio", "above": 1.0}]}
    sc = scenario_from_dict(d, base_dir=ROOT / "studies")
    with pytest.raises(ScenarioError, match="controller LEAN leans into turns"):
        rare.check_rare_events(sc)


def test_non_finite_runs_are_counted_apart_from_falls_and_said_so():
    """A run whose state goes non-finite (here a damping gain sampled so large that RK4 at
    1 ms is unstable) is a numerical failure: it counts as exceeding the threshold (so the
    estimate stays an upper bound) and the notes say how many there were."""
    d = copy.deepcopy(study_dict("steady_circle"))
    d["controllers"] = [{"name": "PD", "law": "pd", "kp": 300.0, "kd": 80.0}]
    d["duration"] = 2.0
    d["analysis"] = {"settle_time": 1.0}
    d["uncertainty"] = {"runs": 10, "parameters": {"controllers.PD.kd": {"distribution": "uniform", "low": 50.0,
                                                                         "high": 20000.0}},
                        "rare_events": {"runs_per_level": 100, "max_levels": 2,
                                        "events": [{"metric": "theta_max_deg", "above": 40.0}]}}
    sc = scenario_from_dict(d)
    ev = rare.Evaluator(sc)
    z = np.array([[-3.0], [3.0]])        # K_d = 77 and 19,973 N m s/rad (pole -9,200 1/s: unstable at 1 ms)
    (rows, summary), = ev.run([(0, z)], SerialExecutor())
    from escooter_cli.engine import S

    assert summary[0, S["nonfinite"]] == 0 and summary[1, S["nonfinite"]] == 1
    assert list(ev.not_computed) == [1]
    res = rare.run_rare_events(sc)
    assert any(n.startswith("NOT COMPUTED: PD:") and "upper bounds" in n for n in res.notes)
