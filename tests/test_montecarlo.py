"""Monte Carlo: reproducibility across chunking and workers, sampling plans, intervals,
noise, sampled-data control, falls, flat memory."""

from __future__ import annotations

import copy

import numpy as np
import pandas as pd
import pytest
from scipy import stats
from scipy.integrate import solve_ivp

from escooter_cli import engine, model
from escooter_cli import stats as est
from escooter_cli.chunks import noise_stream
from escooter_cli.errors import ScenarioError
from escooter_cli.executor import ProcessExecutor
from escooter_cli.montecarlo import run_montecarlo
from escooter_cli.scenario import scenario_from_dict
from escooter_cli.simulation import simulate
from escooter_cli.uncertainty import make_design

from .conftest import STUDIES, study_dict

DEG = np.pi / 180


def small(study: str = "paper_montecarlo", duration: float = 5.0, runs: int = 40, **unc) -> dict:
    d = copy.deepcopy(study_dict(study))
    d["duration"] = duration
    d["uncertainty"].update({"runs": runs, "reservoir": 5, **unc})
    return d


@pytest.fixture(scope="module")
def mc_small():
    return run_montecarlo(scenario_from_dict(small()))


@pytest.mark.slow
def test_same_seed_same_numbers_for_any_chunk_size(mc_small):
    sc = scenario_from_dict(small())
    for chunk in (1, 7, 33):
        other = run_montecarlo(sc, chunk_size=chunk)
        pd.testing.assert_frame_equal(other.runs, mc_small.runs, check_exact=True)
        pd.testing.assert_frame_equal(other.timeseries, mc_small.timeseries, check_exact=True)
        pd.testing.assert_frame_equal(other.summary, mc_small.summary, check_exact=True)


@pytest.mark.slow
def test_noise_streams_do_not_depend_on_chunking():
    d = small("noisy_roll", duration=3.0, runs=12)
    sc = scenario_from_dict(d)
    a = run_montecarlo(sc, chunk_size=5)
    b = run_montecarlo(sc, chunk_size=12)
    pd.testing.assert_frame_equal(a.runs, b.runs, check_exact=True)
    # each run's stream is SeedSequence(seed).spawn(...)[run].spawn(...)[controller]
    root = np.random.SeedSequence(7).spawn(2)[1].spawn(12)[4].spawn(3)[1]
    assert np.array_equal(np.random.default_rng(root).standard_normal(5), noise_stream(7, 4, 1).standard_normal(5))


def test_workers_give_the_same_numbers(mc_small):
    ex = ProcessExecutor(2)
    try:
        other = run_montecarlo(scenario_from_dict(small()), executor=ex, chunk_size=9)
    finally:
        ex.close()
    pd.testing.assert_frame_equal(other.runs, mc_small.runs, check_exact=True)


@pytest.mark.slow
def test_zero_width_distributions_reproduce_the_deterministic_run():
    d = copy.deepcopy(study_dict("paper"))
    d["duration"] = 6.0
    d["uncertainty"] = {"runs": 5, "reservoir": 0, "parameters": {
        "scooter.mass": {"distribution": "fixed", "value": 14.0},
        "controllers.PDFLU.measurement.speed_scale": {"distribution": "fixed", "value": 1.0, "relative": True},
        "initial.roll_deg": {"distribution": "uniform", "low": 10.0, "high": 10.000000000001}}}
    sc = scenario_from_dict(d)
    mc = run_montecarlo(sc)
    det = simulate(sc)
    for _, row in det.summary.iterrows():
        g = mc.runs[mc.runs["controller"] == row["controller"]]
        # the nominal roll (10 deg) is reproduced to the last bit by the fixed values
        assert np.allclose(g["theta_max_rad"], row["theta_max_rad"], rtol=1e-9, atol=0)
    fixed_only = copy.deepcopy(d)
    fixed_only["uncertainty"]["parameters"].pop("initial.roll_deg")
    mc2 = run_montecarlo(scenario_from_dict(fixed_only))
    for _, row in det.summary.iterrows():
        g = mc2.runs[mc2.runs["controller"] == row["controller"]]
        assert (g["theta_max_rad"] == row["theta_max_rad"]).all()
        assert (g["tau_peak_Nm"] == row["tau_peak_Nm"]).all()


@pytest.mark.parametrize("plan", ["random", "latin_hypercube", "sobol"])
def test_sampling_plans_have_the_right_marginals(plan):
    d = small(runs=2560, plan=plan, replicates=10)
    d["uncertainty"]["parameters"] = {
        "scooter.mass": {"distribution": "uniform", "low": 12.0, "high": 16.0},
        "scooter.com_height": {"distribution": "normal", "mean": 0.34, "std": 0.02},
        "scooter.com_distance": {"distribution": "truncated_normal", "mean": 0.6, "std": 0.1, "low": 0.5, "high": 0.8},
        "scooter.roll_inertia": {"distribution": "lognormal", "median": 0.54, "sigma": 0.2},
        "controllers.PD.kp": {"distribution": "uniform", "low": 0.9, "high": 1.1, "relative": True},
    }
    design = make_design(scenario_from_dict(d))
    v = {dim.key: design.values[:, j] for j, dim in enumerate(design.dims)}
    refs = {
        "scooter.mass": stats.uniform(12.0, 4.0),
        "scooter.com_height": stats.norm(0.34, 0.02),
        "scooter.com_distance": stats.truncnorm((0.5 - 0.6) / 0.1, (0.8 - 0.6) / 0.1, loc=0.6, scale=0.1),
        "scooter.roll_inertia": stats.lognorm(0.2, scale=0.54),
        "controllers.PD.kp": stats.uniform(0.9, 0.2),
    }
    for key, ref in refs.items():
        assert stats.kstest(v[key], ref.cdf).pvalue > 0.01, key
    if plan == "latin_hypercube":  # every replicate puts exactly one point in each of its n strata
        for r in range(design.n_replicates):
            u = design.u[design.replicate == r]
            for j in range(u.shape[1]):
                assert np.array_equal(np.sort(np.floor(u[:, j] * len(u))), np.arange(len(u)))
    assert not design.warnings  # 256 per replicate: a power of two


def test_sobol_warns_unless_the_replicates_are_powers_of_two():
    d = small(runs=1000, plan="sobol", replicates=10)
    design = make_design(scenario_from_dict(d))
    assert any("power of two" in w for w in design.warnings)


def test_wilson_interval_against_published_values():
    """Newcombe (1998), Stat. Med. 17:857, Table I: 81/263 -> 0.2553-0.3662, 15/148 -> 0.0624-0.1605,
    0/20 -> 0-0.1611, 1/29 -> 0.0061-0.1718."""
    for k, n, lo, hi in ((81, 263, 0.2553, 0.3662), (15, 148, 0.0624, 0.1605), (0, 20, 0.0, 0.1611),
                         (1, 29, 0.0061, 0.1718)):
        a, b = est.wilson_interval(k, n)
        assert a == pytest.approx(lo, abs=5e-5) and b == pytest.approx(hi, abs=5e-5)


def test_rank_correlations():
    rng = np.random.default_rng(0)
    x1, x2 = rng.random(400), rng.random(400)
    y = np.exp(3 * x1) + 0.01 * rng.random(400)
    rho, lo, hi = est.spearman_with_ci(x1, y)
    assert rho == pytest.approx(stats.spearmanr(x1, y).statistic) and lo < rho < hi
    pr = est.prcc_with_ci(np.column_stack([x1, x2]), y)
    assert pr[0, 0] > 0.99 and abs(pr[1, 0]) < 0.15 and pr[1, 1] < 0 < pr[1, 2]


@pytest.mark.parametrize("seed", range(6))
def test_average_ranks_are_scipys_rankdata(seed):
    """Ranks by the lean route equal scipy's average ranks exactly: without ties, with
    many ties (a few distinct values, a flag column), with -0.0 and +-inf, one value, none,
    and all nan when one value is nan."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 3000))
    cases = [rng.normal(size=n), rng.integers(0, 4, size=n).astype(float), (rng.random(n) < 0.02).astype(float),
             np.concatenate([[0.0, -0.0, np.inf, -np.inf, np.inf], rng.normal(size=n)]), np.array([2.5]),
             np.array([]), np.append(rng.normal(size=n), np.nan)]
    for x in cases:
        want = stats.rankdata(x)
        got = est.average_ranks(x)
        assert got.dtype == np.float64 and got.shape == want.shape
        np.testing.assert_array_equal(got, want)


def test_falls_are_counted_exactly():
    """Runs whose sampled initial roll exceeds the fall angle are down at t = 0; the others
    (overdamped PD on a straight road) never reach it: P(fall) is the share above 30 deg."""
    d = {"duration": 3.0, "inputs": {"path": {"type": "straight"}, "speed": {"type": "constant", "speed": 2.0}},
         "analysis": {"fall_angle_deg": 30.0, "settle_time": 1.0},
         "controllers": [{"name": "PD", "law": "pd"}],
         "uncertainty": {"runs": 200, "seed": 3, "reservoir": 0,
                         "parameters": {"initial.roll_deg": {"distribution": "uniform", "low": 0.0, "high": 40.0}}}}
    mc = run_montecarlo(scenario_from_dict(d))
    r = mc.runs
    assert (r["fallen"] == (r["initial.roll_deg"] > 30.0)).all()
    k = int(r["fallen"].sum())
    row = mc.summary.set_index(["controller", "metric"]).loc[("PD", "P(fallen)")]
    assert row["mean"] == k / 200 and row["count"] == k
    lo, hi = est.wilson_interval(k, 200)
    assert (row["ci_low"], row["ci_high"]) == pytest.approx((lo, hi))
    assert r.loc[r["fallen"], "fall_time_s"].eq(0.0).all()


def test_noise_makes_pd_and_pdu_differ_and_marks_the_bounds():
    mc = run_montecarlo(scenario_from_dict(small("noisy_roll", duration=4.0, runs=8)))
    r = mc.runs.set_index(["controller", "run"])
    assert not np.allclose(r.loc["PD", "theta_max_rad"], r.loc["PDU", "theta_max_rad"])
    assert any("PDU: bounds are not guarantees here" in n for n in mc.notes)
    b = mc.nominal.bounds
    assert (b.loc[b["controller"] == "PDU", "assumptions"].str.contains("Gaussian")).all()
    assert not b.loc[b["controller"] == "PDU", "guarantee"].any()
    assert b.loc[b["controller"] == "PD", "guarantee"].any()


def test_sampled_data_control_matches_a_piecewise_reference():
    """PD updated at 50 Hz with zero-order hold, against solve_ivp over each hold interval."""
    d = {"duration": 2.0, "time_step": 0.001, "initial": {"roll_deg": 8.0},
         "inputs": {"path": {"type": "circle", "radius": 10.0}, "speed": {"type": "constant", "speed": 3.0}},
         "analysis": {"output_interval": 0.02, "settle_time": 0.0},
         "controllers": [{"name": "S", "law": "pd", "kp": 300.0, "kd": 40.0, "control_rate_hz": 50.0}]}
    r = simulate(scenario_from_dict(d))
    m, h, rr, wb, g = 14.0, 0.34, 0.63, 0.84, 9.81
    M, G = model.total_roll_inertia(0.54, m, h), model.gravity_torque(m, h, g)
    kappa = 1 / 10.0
    psid, psidd = model.yaw_rates(3.0, 0.0, np.tan(np.arctan(wb * kappa)) / wb, 0.0)
    y = np.array([8 * DEG, 0.0])
    out = [y[0]]
    rate = [y[1]]
    for k in range(100):
        tau = model.pd_torque(y[0], y[1], 300.0, 40.0)

        def f(t, s):
            C = model.centrifugal_torque(m, h, rr, psid, psidd, 3.0, np.sin(s[0]), 1.0)
            return [s[1], model.roll_acceleration(np.cos(s[0]), np.sin(s[0]), tau, M, C, G)]

        y = solve_ivp(f, (0, 0.02), y, rtol=1e-12, atol=1e-14).y[:, -1]
        out.append(y[0])
        rate.append(y[1])
    assert np.max(np.abs(r.timeseries["theta_rad"].to_numpy() - np.array(out))) < 1e-9
    # the recorded torque is the one held from each update: PD on the state at that instant
    tau_rec = r.timeseries["tau_Nm"].to_numpy()
    tau_ref = model.pd_torque(np.array(out), np.array(rate), 300.0, 40.0)
    assert np.max(np.abs(tau_rec - tau_ref)) < 1e-6 * np.max(np.abs(tau_ref))


def test_kept_arrays_do_not_grow_with_runs_times_steps():
    a = run_montecarlo(scenario_from_dict(small(runs=16)))
    b = run_montecarlo(scenario_from_dict(small(runs=64)))
    assert len(a.timeseries) == len(b.timeseries)            # nominal + a fixed reservoir
    assert len(b.runs) == 4 * len(a.runs)                      # one row per run and controller
    n_steps = int(round(5.0 / 0.001))
    from escooter_cli.chunks import run_chunk
    from escooter_cli.montecarlo import make_tasks

    # the engine returns O(runs) summaries; recordings only for the reservoir, on its own grid
    res = run_chunk(make_tasks(_plan(), np.zeros((1, 64, engine.N_PARAMS)) + _row(), np.array([3]), 64)[0])
    assert res.summary.shape == (64, 1, engine.N_SUMMARY)
    assert res.records.shape[1] == 1 and res.records.shape[2] == n_steps // 50 + 1


def _plan():
    from escooter_cli.chunks import Plan
    from escooter_cli.simulation import prepare

    prep = prepare(scenario_from_dict(small(runs=4)))
    return Plan(prep.grid, 0, np.array([False]), np.array([1]), 50)


def _row():
    from escooter_cli.simulation import prepare

    return prepare(scenario_from_dict(small(runs=4))).params[1]


def test_sampled_values_outside_the_allowed_range_are_refused():
    d = small()
    d["uncertainty"]["parameters"]["scooter.mass"] = {"distribution": "normal", "mean": 14.0, "std": 10.0}
    with pytest.raises(ScenarioError, match=r"uncertainty.parameters.scooter.mass: \d+ of 40 sampled values"):
        run_montecarlo(scenario_from_dict(d))


@pytest.mark.slow
def test_every_sampleable_controller_key_reaches_the_runs():
    """A sampled delay, reference bandwidth or actuator limit is what the run is simulated
    with: each run equals the deterministic simulation with its values, and runs.csv shows
    them in scenario units."""
    d = copy.deepcopy(study_dict("paper"))
    d["duration"] = 4.0
    d["controllers"] = [c for c in d["controllers"] if c["name"] == "PDFLU"]
    c = d["controllers"][0]
    c["actuator"] = {"type": "momentum_wheel", "inertia": 0.04, "torque_max": 40.0, "speed_max_rpm": 8000.0}
    c["reference"] = "lean"
    d["uncertainty"] = {"runs": 3, "reservoir": 0, "plan": "random", "parameters": {
        "controllers.PDFLU.delay": {"distribution": "uniform", "low": 0.0, "high": 0.02},
        "controllers.PDFLU.reference_bandwidth_hz": {"distribution": "uniform", "low": 1.0, "high": 6.0},
        "controllers.PDFLU.actuator.torque_max": {"distribution": "uniform", "low": 20.0, "high": 60.0},
        "controllers.PDFLU.actuator.speed_max_rpm": {"distribution": "uniform", "low": 0.9, "high": 1.1,
                                                     "relative": True}}}
    mc = run_montecarlo(scenario_from_dict(d))
    cols = {"controllers.PDFLU.delay": "delay", "controllers.PDFLU.reference_bandwidth_hz": "reference_bandwidth_hz",
            "controllers.PDFLU.actuator.torque_max": "torque_max",
            "controllers.PDFLU.actuator.speed_max_rpm": "speed_max_rpm"}
    runs = mc.runs
    found = {k: [col for col in runs.columns if col.startswith(k)] for k in cols}
    assert all(len(v) == 1 for v in found.values()), found
    speeds = runs[found["controllers.PDFLU.actuator.speed_max_rpm"][0]]
    assert ((speeds > 0.9 * 8000.0 - 1e-9) & (speeds < 1.1 * 8000.0 + 1e-9)).all()  # values, not factors
    delays = runs[found["controllers.PDFLU.delay"][0]].to_numpy()
    assert np.allclose(delays / d["time_step"], np.round(delays / d["time_step"]))  # the simulated (whole-step) delay
    assert len(set(np.round(delays / d["time_step"]))) > 1
    for _, r in runs.iterrows():
        one = copy.deepcopy(d)
        one.pop("uncertainty")
        oc = one["controllers"][0]
        oc["delay"] = float(r[found["controllers.PDFLU.delay"][0]])
        oc["reference_bandwidth_hz"] = float(r[found["controllers.PDFLU.reference_bandwidth_hz"][0]])
        oc["actuator"]["torque_max"] = float(r[found["controllers.PDFLU.actuator.torque_max"][0]])
        oc["actuator"]["speed_max_rpm"] = float(r[found["controllers.PDFLU.actuator.speed_max_rpm"][0]])
        det = simulate(scenario_from_dict(one)).summary.iloc[0]
        assert r["theta_max_rad"] == pytest.approx(det["theta_max_rad"], rel=1e-12, abs=0)
        assert r["tau_peak_Nm"] == pytest.approx(det["tau_peak_Nm"], rel=1e-12, abs=0)


def test_sampled_actuator_values_outside_their_range_are_refused():
    d = small()
    for c in d["controllers"]:
        c["actuator"] = {"type": "saturated", "torque_max": 60.0}
    d["uncertainty"]["parameters"]["controllers.*.actuator.torque_max"] = {"distribution": "normal", "mean": 5.0,
                                                                          "std": 20.0}
    with pytest.raises(ScenarioError, match=r"actuator.torque_max: \d+ of 40 sampled values fall outside"):
        run_montecarlo(scenario_from_dict(d))


def test_actuator_type_is_not_sampleable():
    d = small()
    d["uncertainty"]["parameters"]["controllers.*.actuator.type"] = {"distribution": "fixed", "value": 1.0}
    with pytest.raises(ScenarioError, match="actuator.type: not a sampleable key"):
        scenario_from_dict(d)


def test_unknown_uncertain_key_is_refused(cli, tmp_path):
    d = small()
    d["uncertainty"]["parameters"]["scooter.colour"] = {"distribution": "fixed", "value": 1.0}
    d["uncertainty"]["parameters"]["controllers.NOPE.kp"] = {"distribution": "fixed", "value": 1.0}
    import yaml

    p = tmp_path / "u.yaml"
    p.write_text(yaml.safe_dump(d))
    res = cli("validate", p)
    assert res.exit_code == 2
    assert "uncertainty.parameters.scooter.colour: not a sampleable key" in res.stderr
    assert "no controller named 'NOPE'" in res.stderr


@pytest.mark.slow
def test_cli_monte_carlo_outputs(cli, tmp_path):
    import yaml

    p = tmp_path / "mc.yaml"
    p.write_text(yaml.safe_dump(small(runs=24)))
    out = tmp_path / "o"
    res = cli("simulate", p, "--out", out, "--workers", "1", "--runs", "20", "--seed", "5")
    assert res.exit_code == 0, res.output
    for f in ("runs.csv", "mc_summary.csv", "sensitivity.csv", "timeseries.csv", "summary.csv", "bounds.csv",
              "mc_envelope.png", "mc_max_roll_ecdf.png", "mc_measured_vs_bound.png", "mc_convergence.png",
              "mc_sensitivity.png", "roll.png", "manifest.json"):
        assert (out / f).is_file(), f
    runs = pd.read_csv(out / "runs.csv")
    assert len(runs) == 20 * 2 and set(runs["controller"]) == {"PD", "PDFLU"}
    ts = pd.read_csv(out / "timeseries.csv")
    assert ts["run"].min() == -1 and ts["run"].nunique() == 6
    s = pd.read_csv(out / "mc_summary.csv")
    assert {"P(fallen)", "P(theta_paper_post_violated)", "theta_max_rad"} <= set(s["metric"])
    assert "P(fall)" in res.stdout and "runs" in res.stderr  # the table, and the progress bar on stderr
    res2 = cli("simulate", p, "--out", tmp_path / "o2", "--workers", "1", "--runs", "20", "--seed", "5",
               "--chunk-size", "3")
    assert (out / "runs.csv").read_bytes() == (tmp_path / "o2" / "runs.csv").read_bytes()
    res = cli("simulate", STUDIES / "paper.yaml", "--out", tmp_path / "x", "--runs", "5")
    assert res.exit_code == 2 and "need an uncertainty section" in res.stderr


@pytest.mark.parametrize("args, message", [
    (("simulate", "--seed", "-1"), "error: --seed: Input should be greater than or equal to 0, got -1"),
    (("simulate", "--runs", "0"), "error: --runs: Input should be greater than or equal to 1, got 0"),
    (("sweep", "gains", "--kp", "100,200", "--kd", "50,80", "--runs", "0"),
     "error: --runs: Input should be greater than or equal to 1, got 0"),
    (("sweep", "param", "--key", "scooter.com_height", "--values", "0.3,0.4", "--seed", "-5"),
     "error: --seed: Input should be greater than or equal to 0, got -5"),
])
def test_bad_runs_or_seed_is_one_line_and_exit_2(cli, tmp_path, args, message):
    import yaml

    p = tmp_path / "mc.yaml"
    p.write_text(yaml.safe_dump(small(runs=8)))
    out = tmp_path / "o"
    cmd = args[:2] if args[0] == "sweep" else args[:1]
    res = cli(*cmd, p, *args[len(cmd):], "--out", out)
    assert res.exit_code == 2
    assert res.stderr.strip() == message
    assert not out.exists()


def test_an_output_that_does_not_vary_is_named_in_the_notes():
    """The peak torque of a PD controller is K_p theta_0 at t = 0 whatever the sampled mass:
    its rank correlations are blank, and the notes say why (max |theta| does vary)."""
    d = study_dict("paper")
    d.update(duration=3.0, controllers=[c for c in d["controllers"] if c["name"] == "PD"])
    d["uncertainty"] = {"runs": 8, "seed": 1, "plan": "random", "reservoir": 0,
                        "parameters": {"scooter.mass": {"distribution": "uniform", "low": 0.9, "high": 1.1,
                                                        "relative": True}}}
    mc = run_montecarlo(scenario_from_dict(d))
    assert mc.runs["tau_peak_Nm"].nunique() == 1 and mc.runs["theta_max_rad"].nunique() == 8
    assert mc.sensitivity.loc[mc.sensitivity.output == "tau_peak_Nm", "spearman"].isna().all()
    named = [n for n in mc.notes if "no input ranks it" in n]
    assert named == ["PD: tau_peak_Nm has one value in every computed run: no input ranks it "
                     "(blank in sensitivity.csv)"]


def test_the_z95_constant_is_the_normal_quantile():
    from scipy import stats as sps

    from escooter_cli import stats

    assert stats.Z95 == float(sps.norm.ppf(0.975))
