"""Sweeps: identical numbers to individual runs, unstable points, common random numbers,
recommendations, and bad specs."""

from __future__ import annotations

import copy

import numpy as np
import pandas as pd
import pytest

from escooter_cli.errors import ScenarioError
from escooter_cli.montecarlo import run_montecarlo
from escooter_cli.scenario import scenario_from_dict
from escooter_cli.simulation import simulate
from escooter_cli.sweep import parse_spec, recommend, sweep_gains, sweep_param

from .conftest import STUDIES, study_dict, write_yaml

DEG = np.pi / 180


def short_paper(duration=6.0):
    d = copy.deepcopy(study_dict("paper"))
    d["duration"] = duration
    return d


def with_gains(d, name, kp, kd):
    d = copy.deepcopy(d)
    for c in d["controllers"]:
        if c["name"] == name:
            c["kp"], c["kd"] = kp, kd
    return d


@pytest.mark.slow
def test_three_by_three_grid_equals_individual_runs():
    d = short_paper()
    kp, kd = np.array([200.0, 300.0, 450.0]), np.array([40.0, 80.0, 120.0])
    res = sweep_gains(scenario_from_dict(d), kp, kd)
    t = res.table
    assert len(t) == 9 * 4
    for a in kp:
        for b in kd:
            for name in ("PD", "PDFLU"):
                single = simulate(scenario_from_dict(with_gains(d, name, a, b)))
                s = single.summary.set_index("controller").loc[name]
                row = t[(t.controller == name) & (t.kp_Nm_rad == a) & (t.kd_Nms_rad == b)].iloc[0]
                assert row["theta_max_max_rad"] == s["theta_max_rad"]        # identical, not close
                assert row["theta_dot_max_max_rad_s"] == s["theta_dot_max_rad_s"]
                assert row["tau_peak_max_Nm"] == s["tau_peak_Nm"]
                assert row["tau_rms_q95_Nm"] == s["tau_rms_Nm"]
                b_ = single.bounds.query("controller == @name and quantity == 'theta' and supremum == 'a_posteriori'")
                paper = b_.loc[b_.family == "paper", "bound"].iloc[0]
                tight = b_.loc[b_.family == "tight", "bound"].iloc[0]
                assert row["theta_paper_bound_q95_rad"] == paper and row["theta_tight_bound_q95_rad"] == tight
                assert row["damping_ratio"] == pytest.approx(s["damping_ratio"], rel=1e-12)


def test_unstable_points_are_reported_as_unstable_not_as_small_numbers():
    res = sweep_gains(scenario_from_dict(short_paper(4.0)), np.array([20.0, 40.0, 300.0]), np.array([80.0]),
                      controllers=["PD", "PDFLU"], max_torque_nm=1e6)
    t = res.table.set_index(["controller", "kp_Nm_rad"])
    # PD needs K_p > G = 46.7; FL-PD (G^ = 29.7) needs K_p > G - G^ = 17.0
    assert not t.loc[("PD", 20.0), "upright_stable"] and not t.loc[("PD", 40.0), "upright_stable"]
    assert t.loc[("PD", 20.0), "verdict"] == "unstable upright (linearised loop)"
    assert t.loc[("PDFLU", 20.0), "upright_stable"] and not t.loc[("PDFLU", 20.0), "k_eff_Nm_rad"] <= 0
    assert np.isnan(t.loc[("PD", 40.0), "theta_tight_bound_q95_rad"])
    rec = res.recommendation.set_index("controller")
    assert rec.loc["PD", "kp_Nm_rad"] == 300.0  # the unstable points are never recommended


def test_gain_sweep_with_uncertainty_uses_common_random_numbers():
    d = copy.deepcopy(study_dict("paper_montecarlo"))
    d["duration"] = 4.0
    d["uncertainty"].update({"runs": 24, "reservoir": 0})
    sc = scenario_from_dict(d)
    res = sweep_gains(sc, np.array([250.0, 300.0]), np.array([80.0]), controllers=["PDFLU"])
    mc = run_montecarlo(sc)
    runs = mc.runs[mc.runs.controller == "PDFLU"]
    row = res.table[res.table.kp_Nm_rad == 300.0].iloc[0]
    th = np.where(runs["fallen"], np.maximum(runs["theta_max_rad"], np.pi / 2), runs["theta_max_rad"])
    assert row["theta_max_q95_rad"] == np.quantile(th, 0.95)
    assert row["tau_peak_max_Nm"] == runs["tau_peak_Nm"].max()
    assert row["runs"] == 24


def test_param_sweep_points_equal_individual_runs():
    d = short_paper(5.0)
    res = sweep_param(scenario_from_dict(d), "scooter.com_height", np.array([0.30, 0.34]))
    single = simulate(scenario_from_dict(d)).summary.set_index("controller")
    t = res.table[res.table["scooter.com_height"] == 0.34].set_index("controller")
    for name in ("PD", "PDFL"):
        assert t.loc[name, "theta_max_max_rad"] == single.loc[name, "theta_max_rad"]
    res = sweep_param(scenario_from_dict(d), "inputs.speed.amplitude", np.array([1.5, 2.5]), controllers=["PDFLU"])
    t = res.table[res.table["inputs.speed.amplitude"] == 2.5].iloc[0]
    assert t["theta_max_max_rad"] == single.loc["PDFLU", "theta_max_rad"]
    res = sweep_param(scenario_from_dict(d), "controllers.PDFLU.kd", np.array([60.0, 80.0]), controllers=["PDFLU"])
    assert res.table[res.table["controllers.PDFLU.kd"] == 80.0]["theta_max_max_rad"].iloc[0] == \
        single.loc["PDFLU", "theta_max_rad"]


def test_recommendation_says_which_limit_binds():
    t = pd.DataFrame({
        "controller": ["A"] * 3, "point": [0, 1, 2], "kp_Nm_rad": [1.0, 2.0, 3.0], "kd_Nms_rad": [1.0] * 3,
        "upright_stable": [True] * 3, "settles_in_run": [True] * 3, "fall_rate": [0.0] * 3,
        "tau_peak_q95_Nm": [10.0, 20.0, 30.0], "theta_max_q95_rad": np.array([9.0, 6.0, 3.0]) * DEG})
    r = recommend(t, 25.0, 7.0).iloc[0]
    assert r["found"] and r["kp_Nm_rad"] == 2.0
    r = recommend(t, 5.0, 20.0).iloc[0]
    assert not r["found"] and "torque limit binds" in r["reason"]
    r = recommend(t, 50.0, 1.0).iloc[0]
    assert not r["found"] and "roll limit binds" in r["reason"]
    r = recommend(t, 15.0, 4.0).iloc[0]
    assert not r["found"] and "conflict" in r["reason"]
    r = recommend(t, None, None).iloc[0]
    assert r["found"] and r["kp_Nm_rad"] == 1.0
    # equal torques (the initial K_p theta_0 kick is common to many K_d): the least roll wins
    tie = t.assign(tau_peak_q95_Nm=[10.0, 10.0, 30.0])
    r = recommend(tie, None, None).iloc[0]
    assert r["found"] and r["kp_Nm_rad"] == 2.0


@pytest.mark.parametrize("spec,values", [("1:3:3", [1, 2, 3]), ("log:1:100:3", [1, 10, 100]), ("5, 7,9", [5, 7, 9])])
def test_specs(spec, values):
    assert parse_spec(spec, "--kp") == pytest.approx(values)


@pytest.mark.parametrize("spec", ["1:2", "a:b:c", "log:-1:10:3", "1:2:0", "", "log:1:2", "1,nan"])
def test_bad_specs(spec):
    with pytest.raises(ScenarioError, match="--kp"):
        parse_spec(spec, "--kp")


@pytest.mark.slow
def test_cli_sweep_gains_and_bad_input(cli, tmp_path):
    scen = write_yaml(tmp_path / "p.yaml", short_paper(3.0))
    out = tmp_path / "s"
    res = cli("sweep", "gains", scen, "--kp", "200,300", "--kd", "60:80:2", "--controller", "PDFL", "--out", out,
              "--workers", "1", "--max-torque-nm", "80", "--max-roll-deg", "5")
    assert res.exit_code == 0, res.output
    for f in ("sweep.csv", "recommended.csv", "sweep_PDFL.png", "pareto.png", "manifest.json"):
        assert (out / f).is_file(), f
    t = pd.read_csv(out / "sweep.csv")
    assert len(t) == 4 and set(t.controller) == {"PDFL"}
    assert "recommended" in res.stdout and "grid points" in res.stderr
    for args, words in ((("--kp", "1:2", "--kd", "80"), "--kp: '1:2'"),
                        (("--kp", "300", "--kd", "-5"), "--kd: gains must be > 0"),
                        (("--kp", "300", "--kd", "80", "--controller", "NOPE"), "no controller named 'NOPE'"),
                        (("--kd", "80",), "give --kp and --kd")):
        res = cli("sweep", "gains", scen, *args, "--out", tmp_path / "bad")
        assert res.exit_code == 2 and words in res.stderr, res.output
        assert not (tmp_path / "bad").exists()
    for key, words in (("scooter.colour", "'colour' is not a key here"), ("controllers.NOPE.kd", "no controller named"),
                       ("inputs", "inputs: is not a number"), ("scooter.mass", "greater than 0")):
        res = cli("sweep", "param", scen, "--key", key, "--values", "-1,2", "--out", tmp_path / "bad")
        assert res.exit_code == 2 and words in res.stderr, (key, res.output)
        assert "grid points" not in res.stderr  # refused before any run starts
        assert not (tmp_path / "bad").exists()


@pytest.mark.slow
def test_sweep_section_of_the_scenario(cli, tmp_path):
    d = short_paper(3.0)
    d["sweep"] = {"kp": "250:350:2", "kd": [80.0], "controllers": ["PDFLU"], "max_torque_nm": 100.0}
    scen = write_yaml(tmp_path / "p.yaml", d)
    res = cli("sweep", "gains", scen, "--out", tmp_path / "s", "--workers", "1")
    assert res.exit_code == 0, res.output
    t = pd.read_csv(tmp_path / "s" / "sweep.csv")
    assert sorted(t.kp_Nm_rad) == [250.0, 350.0] and set(t.controller) == {"PDFLU"}


def _sizing_table(rates, runs):
    """A param-sweep table with the given fall counts; Wilson bounds from their closed form."""
    z = 1.959963984540054
    rows = []
    for i, (p, n) in enumerate(zip(rates, runs)):
        centre = (p + z * z / (2 * n)) / (1 + z * z / n)
        half = z / (1 + z * z / n) * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
        rows.append({"point": i, "controllers.A.actuator.torque_max": float(i + 1), "controller": "A", "runs": n,
                     "fall_rate": p, "fall_rate_low": max(0.0, centre - half), "fall_rate_high": centre + half})
    return pd.DataFrame(rows)


def _sizing(table):
    from escooter_cli.sweep import SweepResult, smallest_sufficient

    res = SweepResult(scenario=None, kind="param", table=table,
                      axes={"controllers.A.actuator.torque_max": table.iloc[:, 1].to_numpy()},
                      key="controllers.A.actuator.torque_max")
    return smallest_sufficient(res, 0.01).iloc[0]


def test_smallest_sufficient_limit_and_what_the_runs_demonstrate():
    # 0 falls in n runs: the Wilson upper end z^2 / (n + z^2) is 0.071 at n = 50, 0.0095 at n = 400
    r = _sizing(_sizing_table([0.5, 0.1, 0.0, 0.0, 0.0], [400, 400, 50, 400, 400]))
    assert r["found"] and r["value"] == 3.0 and not r["demonstrated_95"]
    assert r["fall_rate_high"] == pytest.approx(1.959963984540054 ** 2 / (50 + 1.959963984540054 ** 2))
    assert r["smallest_demonstrated_value"] == 4.0 and "demonstrated with these runs is 4" in r["reason"]
    # a value that happens to pass below one that fails does not count: every larger value must pass too
    r = _sizing(_sizing_table([0.0, 0.2, 0.0, 0.0], [400] * 4))
    assert r["value"] == 3.0 and r["demonstrated_95"] and r["smallest_demonstrated_value"] == 3.0
    r = _sizing(_sizing_table([0.5, 1.0], [400, 400]))
    assert not r["found"] and "even controllers.A.actuator.torque_max = 2" in r["reason"]
    assert "falls in 100 % of the runs" in r["reason"] and r["not_computed"] == 0


def test_sizing_says_when_no_run_of_the_largest_value_was_computed():
    t = _sizing_table([0.5, np.nan], [400, 400])
    t["not_computed"] = [0, 400]
    r = _sizing(t)
    assert not r["found"] and "no run was computed (400 of 400 non-finite)" in r["reason"]
    assert "nan" not in r["reason"] and r["not_computed"] == 400


@pytest.mark.slow
def test_cli_actuator_sizing(cli, tmp_path):
    d = copy.deepcopy(study_dict("momentum_wheel"))
    d["duration"] = 8.0
    d["uncertainty"].update({"runs": 8, "reservoir": 0})
    scen = write_yaml(tmp_path / "w.yaml", d)
    out = tmp_path / "s"
    res = cli("sweep", "param", scen, "--key", "controllers.LEAN.actuator.torque_max", "--values", "1,20",
              "--controller", "LEAN", "--max-fall-probability", "0.05", "--out", out, "--workers", "1")
    assert res.exit_code == 0, res.output
    t = pd.read_csv(out / "sweep.csv").set_index("controllers.LEAN.actuator.torque_max")
    sizing = pd.read_csv(out / "sizing.csv").iloc[0]
    assert t.loc[1.0, "fall_rate"] > 0.05 and t.loc[20.0, "fall_rate"] == 0.0  # 1 N m cannot hold a 5 deg start
    assert sizing["found"] and sizing["value"] == 20.0
    assert "smallest controllers.LEAN.actuator.torque_max with P(fall) <= 0.05 (8 runs): LEAN: 20" in \
        res.stdout.replace("\n", " ")
    assert "wheel_speed_use_q95" in t.columns


@pytest.mark.parametrize("sampled", ["controllers.PD.kd", "controllers.*.kd"])
def test_param_sweep_refuses_a_key_the_uncertainty_section_samples(sampled):
    d = copy.deepcopy(study_dict("paper_montecarlo"))
    d["uncertainty"]["parameters"][sampled] = {"distribution": "uniform", "low": 60.0, "high": 90.0}
    with pytest.raises(ScenarioError, match=rf"--key: controllers.PD.kd is also sampled .*\(as {sampled.replace('*', '[*]')}\)"):
        sweep_param(scenario_from_dict(d), "controllers.PD.kd", np.array([40.0, 80.0]), runs=4)
