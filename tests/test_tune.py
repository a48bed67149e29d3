"""escooter tune: the certificate's binomial arithmetic against scipy.stats.beta, LQR against
the closed form of its Riccati equation, the pattern search on constraints known in closed
form, and the whole tuner on PD on a steady circle, where the least K_p meeting the
constraint follows from the steady lean (the peak torque is the initial kick K_p theta_0)."""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pandas as pd
import pytest
from scipy import optimize, stats

from escooter_cli import certificate as cert
from escooter_cli import load_scenario, scenario_from_dict
from escooter_cli.engine import N_SUMMARY, P, S
from escooter_cli.executor import ProcessExecutor, SerialExecutor
from escooter_cli.montecarlo import run_montecarlo
from escooter_cli.report import build_report
from escooter_cli.tune import (GainSearch, TuneRequest, design_statistics, derived_verify_seed, lqr_gains, tune)
from escooter_cli.uncertainty import make_design

from .conftest import write_yaml

# ----------------------------------------------------------------------------- the certificate

CASES = [(1e-3, 1e-3), (0.01, 1e-3), (0.02, 0.05), (0.1, 0.01), (0.3, 0.2), (1e-4, 0.05)]


@pytest.mark.parametrize("epsilon, beta", CASES)
def test_zero_failure_runs_are_the_least_the_beta_quantile_allows(epsilon, beta):
    n = cert.zero_failure_runs(epsilon, beta)
    # with k = 0 the Clopper-Pearson bound is the (1 - beta) quantile of Beta(1, N)
    assert stats.beta.ppf(1 - beta, 1, n) <= epsilon < stats.beta.ppf(1 - beta, 1, n - 1)
    assert n == math.ceil(math.log(beta) / math.log(1 - epsilon)) or abs(
        math.log(beta) / math.log(1 - epsilon) - round(math.log(beta) / math.log(1 - epsilon))) < 1e-9


def test_the_issue_s_sample_size():
    assert cert.zero_failure_runs(1e-3, 1e-3) == 6905


@pytest.mark.parametrize("k, n, beta", [(0, 10, 0.05), (1, 10, 0.05), (3, 100, 0.001), (17, 1271, 0.05),
                                        (36, 58662, 1e-3), (0, 6905, 1e-3), (999, 1000, 0.01), (5, 5, 0.1),
                                        (250, 100_000, 1e-6)])
def test_clopper_pearson_upper_bound_matches_scipy_beta(k, n, beta):
    want = 1.0 if k == n else stats.beta.ppf(1 - beta, k + 1, n - k)
    assert cert.clopper_pearson_upper(k, n, beta) == pytest.approx(want, rel=1e-9, abs=1e-300)


@pytest.mark.parametrize("epsilon, beta", CASES[:4])
def test_allowed_violations_and_power_match_the_beta_form(epsilon, beta):
    n0 = cert.zero_failure_runs(epsilon, beta)
    for n in (n0 - 1, n0, 3 * n0 + 7, 10 * n0):
        k = cert.allowed_violations(n, epsilon, beta)
        ub = lambda j: stats.beta.ppf(1 - beta, j + 1, n - j)  # noqa: E731
        if k < 0:
            assert n < n0 and ub(0) > epsilon
            assert cert.certification_power(n, epsilon, beta) == 0.0
            continue
        assert ub(k) <= epsilon < ub(k + 1)
        assert cert.certification_power(n, epsilon, beta) == pytest.approx(stats.binom.cdf(k, n, epsilon / 2),
                                                                           rel=1e-12)
    # with no violation allowed the power is the chance of none: (1 - epsilon/2)^N
    assert cert.allowed_violations(n0, epsilon, beta) == 0
    assert cert.certification_power(n0, epsilon, beta) == pytest.approx((1 - epsilon / 2) ** n0, rel=1e-9)


@pytest.mark.parametrize("epsilon, beta, power", [(0.02, 0.05, 0.9), (0.05, 0.01, 0.8), (0.1, 0.001, 0.95)])
def test_verification_runs_are_the_least_with_the_power(epsilon, beta, power):
    n = cert.verification_runs(epsilon, beta, power)

    def power_of(m):  # from the beta form alone
        ks = np.arange(0, m)
        ok = ks[stats.beta.ppf(1 - beta, ks + 1, m - ks) <= epsilon]
        return stats.binom.cdf(ok.max(), m, epsilon / 2) if ok.size else 0.0

    assert power_of(n) >= power
    assert all(power_of(m) < power for m in range(cert.zero_failure_runs(epsilon, beta), n))


def test_the_verdict_in_words():
    ok, ub, words = cert.verdict(3, 5856, 0.01, 0.999)
    assert ok and ub <= 0.01 and words.startswith("P(violation) <= 0.01 with confidence 0.999")
    ok, ub, words = cert.verdict(40, 5856, 0.01, 0.999)
    assert not ok and ub > 0.01 and words.startswith("not certified: k = 40 violations in N = 5,856")


# ----------------------------------------------------------------------------- LQR


@pytest.mark.parametrize("M, g_tilde, x, w", [(2.158, 46.7, 0.05, 9.8), (2.158, 17.0, 0.1, 20.0),
                                              (1.0, 0.0, 0.02, 1.0), (3.0, -5.0, 0.2, 4.0)])
def test_lqr_gains_match_the_spectral_factorisation(M, g_tilde, x, w):
    """For M theta'' = G~ theta + u, Q = diag(q, 0), R = r the return-difference equality
    Delta(s) Delta(-s) = (s^2 - a)^2 + b^2 q / r (a = G~/M, b = 1/M) gives the closed-loop
    polynomial s^2 + c1 s + c0 with c0 = sqrt(a^2 + b^2 q / r), c1 = sqrt(2 (c0 + a)):
    K_p = G~ + sqrt(G~^2 + (W/X)^2) and K_d = sqrt(2 K_p M)."""
    kp, kd = lqr_gains(M, g_tilde, x, w)
    want_kp = g_tilde + math.sqrt(g_tilde**2 + (w / x) ** 2)
    assert kp == pytest.approx(want_kp, rel=1e-9)
    assert kd == pytest.approx(math.sqrt(2 * want_kp * M), rel=1e-9)
    # its quasi-static lean under the disturbance W is within X
    assert w / (kp - g_tilde) <= x * (1 + 1e-12)


# ----------------------------------------------------------------------------- the search


def _drive(search, stats_of):
    while not search.done:
        search.deliver([stats_of(kp, kd) for kp, kd in search.pending()])
    return search


def _curved(kp, kd, slope, centre):
    """min ln K_p - slope u  subject to  ln K_p >= ln 200 + ln(1 + u^2), u = ln(K_d / centre)."""
    u = math.log(kd / centre)
    q = math.log(200.0) + math.log1p(u * u) - math.log(kp)
    return {"feasible": q <= 0, "objective": math.log(kp) - slope * u, "roll_margin_rad": q, "step_check": "ok"}


@pytest.mark.parametrize("slope, centre", [(0.1, 50.0), (0.5, 81.0), (-0.3, 20.0), (0.0, 20.0)])
def test_the_search_follows_a_curved_constraint_boundary(slope, centre):
    """The optimum lies on a curved boundary that no grid direction follows; the search
    (turned poll directions, ties in the objective broken by the margin) reaches it within
    the tolerance. With the compass and diagonal directions alone it stalled on the boundary,
    9 % above the optimum for the first case."""
    s = _drive(GainSearch(0, (50.0, 5000.0), (5.0, 500.0), 7, 0.01, 2000),
               lambda kp, kd: _curved(kp, kd, slope, centre))
    best = s.chosen()
    res = optimize.minimize_scalar(lambda u: math.log(200.0) + math.log1p(u * u) - slope * u)
    assert best["feasible"]
    assert best["objective"] - res.fun < math.log1p(0.01)


def test_on_a_boundary_in_kp_alone_the_search_stops_within_the_tolerance():
    """Objective K_p, feasible for K_p >= 317: the chosen K_p is in [317, 317 (1 + tol)]."""
    for tol in (0.01, 0.001):
        s = _drive(GainSearch(0, (50.0, 5000.0), (5.0, 500.0), 6, tol, 2000),
                   lambda kp, kd: {"feasible": kp >= 317.0, "objective": kp, "roll_margin_rad": math.log(317.0 / kp),
                                   "step_check": "ok"})
        assert 317.0 <= s.chosen()["kp"] <= 317.0 * (1 + tol)


def test_without_a_feasible_grid_point_the_search_first_minimises_the_margin():
    s = _drive(GainSearch(0, (50.0, 5000.0), (5.0, 500.0), 5, 0.01, 2000),
               lambda kp, kd: _curved(kp, kd, 0.0, 45.0) | {"feasible": False,
                                                             "roll_margin_rad": abs(math.log(kd / 45.0)) + 1.0})
    assert s.chosen() is None
    assert s.evals[s.incumbent]["kd"] == pytest.approx(45.0, rel=0.02)


# ----------------------------------------------------------------------------- one design's statistics


def test_runs_not_computed_never_pass_and_falls_count_with_the_fall_angle():
    n = 10
    rows = np.zeros((n, len(P)))
    rows[:, P["fall_angle"]] = math.radians(30.0)
    s = np.zeros((n, N_SUMMARY))
    s[:, S["theta_max"]] = math.radians(1.0)
    s[:, S["end_time"]] = 1.0
    s[:, S["tau_peak"]] = 5.0
    x = math.radians(2.0)
    st = design_statistics(rows, s, x, 0.1, "q95-peak-torque")     # a = floor(10 * 0.1) = 1
    assert st["feasible"] and st["violations"] == 0
    s[3, S["nonfinite"]] = s[3, S["fallen"]] = 1.0                  # a numerical failure: no result
    st = design_statistics(rows, s, x, 0.1, "q95-peak-torque")
    assert st["violations"] == 1 and st["not_computed"] == 1 and st["falls"] == 0 and st["feasible"]
    st0 = design_statistics(rows, s, x, 0.05, "q95-peak-torque")    # a = 0: the largest margin, +inf
    assert not st0["feasible"] and st0["roll_margin_rad"] == math.inf
    s[5, S["fallen"]] = 1.0                                        # a fall before the window: theta_max 0
    s[5, S["theta_max"]] = 0.0
    st = design_statistics(rows, s, x, 0.2, "q95-peak-torque")      # a = 2
    assert st["violations"] == 2 and st["falls"] == 1 and st["feasible"]
    st = design_statistics(rows, s, x, 0.1, "q95-peak-torque")      # a = 1: the fall's margin decides
    assert not st["feasible"] and st["roll_margin_rad"] == pytest.approx(math.radians(28.0))


# ----------------------------------------------------------------------------- the steady circle

KD_RANGE = "8:800"
X_DEG, EPS, CONF, N_DESIGN = 3.0, 0.02, 0.95, 200
H, V, R, G0, KP0 = 0.34, 4.0, 10.0, 9.81, 300.0


def circle_dict() -> dict:
    """PD on a circle of 10 m at a constant 4 m/s from a 10 deg start, mass ~ N(14, 1.5) kg,
    settle time fixed at 6 s of 8 s."""
    return {
        "title": "PD on a steady circle, mass ~ N(14, 1.5) kg",
        "duration": 8.0, "time_step": 0.01,
        "initial": {"roll_deg": 10.0},
        "inputs": {"path": {"type": "circle", "radius": R}, "speed": {"type": "constant", "speed": V}},
        "analysis": {"settle_time": 6.0},
        "controllers": [{"name": "PD", "law": "pd", "kp": KP0, "kd": 80.0}],
        "uncertainty": {"runs": 100, "seed": 5,
                        "parameters": {"scooter.mass": {"distribution": "normal", "mean": 14.0, "std": 1.5}}},
    }


def steady_lean(m: float, kp: float) -> float:
    """theta [rad] with K_p theta = C cos theta + G sin theta, C = m h psi' (v + h psi' sin theta)."""
    wz = V / R
    f = lambda th: kp * th - m * H * (wz * (V + H * wz * math.sin(th)) * math.cos(th) + G0 * math.sin(th))  # noqa
    return optimize.brentq(f, 0.0, 0.5, xtol=1e-15)


def least_kp(m: float, x: float) -> float:
    """The K_p whose steady lean for mass m is x: the steady-state equation solved for K_p."""
    wz = V / R
    return m * H * (wz * (V + H * wz * math.sin(x)) * math.cos(x) + G0 * math.sin(x)) / x


def mass_for_lean(kp: float, x: float) -> float:
    return kp / least_kp(1.0, x)


@pytest.fixture(scope="module")
def circle_run(tmp_path_factory):
    from typer.testing import CliRunner

    from escooter_cli.cli import app

    base = tmp_path_factory.mktemp("tune_circle")
    path = write_yaml(base / "circle.yaml", circle_dict())
    out = base / "out"
    res = CliRunner().invoke(app, ["tune", str(path), "--roll-limit-deg", str(X_DEG), "--epsilon", str(EPS),
                                   "--confidence", str(CONF), "--design-runs", str(N_DESIGN), "--kd-range", KD_RANGE,
                                   "--workers", "1", "--out", str(out)], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    return path, out, res.output


def test_the_tuner_finds_the_least_kp_of_the_closed_form(circle_run):
    """The steady lean falls with K_p and rises with the mass; the constraint holds when the
    (n - a)-th lightest design mass leans at most X, so the least K_p follows from the
    steady-state equation; the peak torque is the initial kick K_p theta_0, so the tuner
    must find that K_p, from above, within its tolerance (a factor 1 + 0.01)."""
    path, out, _ = circle_run
    sc = load_scenario(path)
    masses = np.sort(make_design(sc, runs=N_DESIGN, seed=5).values[:, 0])
    a = math.floor(N_DESIGN * EPS / 2)
    m_q = masses[N_DESIGN - a - 1]
    x = math.radians(X_DEG)
    k_star = least_kp(m_q, x)
    c = pd.read_csv(out / "certificate.csv").iloc[0]
    assert bool(c["found"])
    assert k_star <= c["kp_Nm_rad"] <= k_star * 1.01, (k_star, c["kp_Nm_rad"])
    t = pd.read_csv(out / "tune.csv")
    chosen = t[t["chosen"]].iloc[0]
    # the constraint's quantile is the steady lean of that mass (the start has decayed by 6 s)
    assert chosen["theta_max_quantile_rad"] == pytest.approx(steady_lean(m_q, chosen["kp_Nm_rad"]), abs=2e-5)
    assert chosen["objective_Nm"] == pytest.approx(chosen["kp_Nm_rad"] * math.radians(10.0), rel=1e-9)
    # every design of the table is judged by the same rule: feasible exactly where the
    # quantile is within X, and refused designs are infeasible results, not errors
    ran = t[t["step_check"] == "ok"]
    assert (ran["feasible"] == (ran["theta_max_quantile_rad"] <= x)).all()
    refused = t[t["step_check"] != "ok"]
    assert len(refused) > 0 and not refused["feasible"].any() and (refused["runs"] == 0).all()


def test_the_certificate_counts_the_masses_beyond_the_closed_form(circle_run):
    """The verification sample is independent random sampling with another seed; its
    violations are the runs whose mass exceeds m*(K_p) of the closed form, and the bound and
    verdict follow from k and N."""
    path, out, _ = circle_run
    c = pd.read_csv(out / "certificate.csv").iloc[0]
    n, seed = int(c["verify_runs"]), int(c["verify_seed"])
    assert seed == derived_verify_seed(5) and seed != 5
    assert n == cert.verification_runs(EPS, 1 - CONF, 0.9)
    d = circle_dict()
    d["uncertainty"]["plan"] = "random"
    masses = make_design(scenario_from_dict(d), runs=n, seed=seed).values[:, 0]
    m_star = mass_for_lean(c["kp_Nm_rad"], math.radians(X_DEG))
    near = np.abs(masses / m_star - 1.0) < 1e-4      # too close to tell from the residual transient
    k_closed = int((masses > m_star).sum())
    assert abs(int(c["violations"]) - k_closed) <= int(near.sum())
    assert c["upper_bound"] == pytest.approx(stats.beta.ppf(CONF, c["violations"] + 1, n - c["violations"]),
                                             rel=1e-9)
    assert bool(c["certified"]) == (c["upper_bound"] <= EPS)


def test_chosen_yaml_simulates_and_reruns_the_certificate_s_runs(circle_run):
    path, out, _ = circle_run
    c = pd.read_csv(out / "certificate.csv").iloc[0]
    chosen = load_scenario(out / "chosen.yaml")
    assert chosen.controllers[0].kp == pytest.approx(c["kp_Nm_rad"], rel=1e-9)
    assert chosen.controllers[0].kd == pytest.approx(c["kd_Nms_rad"], rel=1e-9)
    assert chosen.analysis.settle_time == 6.0
    mc = run_montecarlo(chosen)
    r = mc.runs
    k = int(((r["theta_max_rad"] > math.radians(X_DEG)) | r["fallen"] | (r["status"] == "not computed")).sum())
    assert len(r) == c["verify_runs"] and k == c["violations"]


def test_the_manifest_carries_the_certificate_and_the_report_shows_it(circle_run, tmp_path):
    path, out, output = circle_run
    m = json.loads((out / "manifest.json").read_text())
    assert m["kind"] == "tune" and m["epsilon"] == EPS and m["roll_limit_deg"] == X_DEG
    c = pd.read_csv(out / "certificate.csv").iloc[0]
    entry = m["certificate"]["PD"]
    assert entry["violations"] == c["violations"] and entry["certified"] == bool(c["certified"])
    assert entry["verdict"] == c["verdict"]
    assert " ".join(c["verdict"].split()[:6]) in " ".join(output.split())
    assert {"tune.csv", "certificate.csv", "chosen.yaml", "tune_PD.png", "tune_notes.txt"} <= set(m["files"])
    html = build_report([out], tmp_path / "r.html")[0].read_text()
    assert "The certificate" in html and "tuning path PD" in html and "chosen.yaml" in html
    assert ("certified" in html) and f"{int(c['violations'])} of" in html


def test_a_cut_certificate_table_is_refused_by_the_report(circle_run, tmp_path):
    import shutil

    from escooter_cli.errors import OutputError

    _, out, _ = circle_run
    d = tmp_path / "cut"
    shutil.copytree(out, d)
    lines = (d / "tune.csv").read_text().splitlines(keepends=True)
    (d / "tune.csv").write_text("".join(lines[:-2]))
    with pytest.raises(OutputError, match="tune.csv: incomplete"):
        build_report([d], tmp_path / "r.html")


def test_same_seed_same_numbers_for_any_chunk_size():
    sc = scenario_from_dict(circle_dict())
    req = TuneRequest(X_DEG, EPS, CONF, design_runs=60, verify_runs=400, grid=3, tolerance=0.05,
                      kd_range=(20.0, 200.0))
    a = tune(sc, req, SerialExecutor())
    b = tune(sc, req, SerialExecutor(), chunk_size=37)
    pd.testing.assert_frame_equal(a.table, b.table)
    pd.testing.assert_frame_equal(a.certificates, b.certificates)


@pytest.mark.slow
def test_same_numbers_on_two_worker_processes():
    sc = scenario_from_dict(circle_dict())
    req = TuneRequest(X_DEG, EPS, CONF, design_runs=60, verify_runs=400, grid=3, tolerance=0.05,
                      kd_range=(20.0, 200.0))
    a = tune(sc, req, SerialExecutor())
    ex = ProcessExecutor(2)
    try:
        b = tune(sc, req, ex)
    finally:
        ex.close()
    pd.testing.assert_frame_equal(a.table, b.table)
    pd.testing.assert_frame_equal(a.certificates, b.certificates)


# ----------------------------------------------------------------------------- the command line


def test_a_request_no_gain_can_meet_is_a_result(cli, tmp_path):
    path = write_yaml(tmp_path / "circle.yaml", circle_dict())
    out = tmp_path / "out"
    res = cli("tune", path, "--roll-limit-deg", "0.5", "--epsilon", "0.02", "--confidence", "0.95",
              "--design-runs", "100", "--kp-range", "60:400", "--kd-range", "20:200", "--grid", "4",
              "--workers", "1", "--out", out)
    assert res.exit_code == 0, res.output
    text = " ".join(res.output.split())
    assert "no design meets it; the roll limit binds at 0.5 deg" in text
    c = pd.read_csv(out / "certificate.csv").iloc[0]
    assert not c["found"] and not c["certified"] and "not certified" in c["verdict"]
    # the least quantile found is at the highest K_p the bounds allow
    assert "K_p = 400 N m/rad" in c["reason"]
    m = json.loads((out / "manifest.json").read_text())
    assert m["certificate"]["PD"]["certified"] is False
    # the scenario's gains stay in chosen.yaml, which still loads
    assert load_scenario(out / "chosen.yaml").controllers[0].kp == KP0
    build_report([out], tmp_path / "r.html")


BAD = [
    (["--epsilon", "0"], "--epsilon"), (["--epsilon", "1"], "--epsilon"), (["--epsilon", "-0.1"], "--epsilon"),
    (["--epsilon", "nan"], "--epsilon"), (["--confidence", "1.5"], "--confidence"),
    (["--confidence", "0"], "--confidence"), (["--roll-limit-deg", "-1"], "--roll-limit-deg"),
    (["--roll-limit-deg", "0"], "--roll-limit-deg"), (["--roll-limit-deg", "95"], "--roll-limit-deg"),
    (["--kp-range", "5"], "--kp-range"), (["--kp-range", "10:5"], "--kp-range"), (["--kd-range", "-1:5"], "--kd-range"),
    (["--grid", "1"], "--grid"), (["--design-runs", "0"], "--design-runs"), (["--verify-runs", "10"], "--verify-runs"),
    (["--power", "1"], "--power"), (["--tolerance", "0"], "--tolerance"), (["--objective", "max-torque"], "--objective"),
    (["--controller", "NOPE"], "--controller"), (["--settle-time-s", "8"], "--settle-time-s"),
    (["--epsilon", "1e-9"], "--epsilon"), (["--design-fraction", "1"], "--design-fraction"),
    (["--design-fraction", "0"], "--design-fraction"),
]


@pytest.mark.parametrize("extra, option", BAD)
def test_bad_options_are_one_line_exit_2_nothing_written(cli, tmp_path, extra, option):
    path = write_yaml(tmp_path / "circle.yaml", circle_dict())
    args = {"--roll-limit-deg": "3", "--epsilon": "0.02", "--confidence": "0.95"}
    for k, v in zip(extra[::2], extra[1::2]):
        args[k] = v
    flat = [x for kv in args.items() for x in kv]
    out = tmp_path / "out"
    res = cli("tune", path, *flat, "--workers", "1", "--out", out)
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and option in lines[0], res.output
    assert not out.exists()


@pytest.mark.parametrize("change, where", [
    (lambda d: d.pop("uncertainty"), "uncertainty"),
    (lambda d: d["uncertainty"]["parameters"].update({"controllers.PD.kd": {"distribution": "uniform", "low": 50.0,
                                                                              "high": 90.0}}),
     "uncertainty.parameters.controllers.PD.kd"),
])
def test_scenarios_the_tuner_cannot_use_are_refused(cli, tmp_path, change, where):
    d = circle_dict()
    change(d)
    path = write_yaml(tmp_path / "s.yaml", d)
    res = cli("tune", path, "--roll-limit-deg", "3", "--epsilon", "0.02", "--confidence", "0.95", "--out",
              tmp_path / "out")
    assert res.exit_code == 2
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and where in lines[0]
    assert not (tmp_path / "out").exists()


def test_the_rms_objective_is_the_95_percent_quantile_of_rms_torque():
    sc = scenario_from_dict(circle_dict())
    req = TuneRequest(X_DEG, EPS, CONF, objective="rms-torque", design_runs=60, verify_runs=400, grid=3,
                      tolerance=0.05, kd_range=(20.0, 200.0))
    res = tune(sc, req, SerialExecutor())
    ran = res.table[res.table["step_check"] == "ok"]
    assert np.array_equal(ran["objective_Nm"].to_numpy(), ran["tau_rms_q95_Nm"].to_numpy())
    assert (ran["tau_rms_q95_Nm"] < ran["tau_peak_q95_Nm"]).all()


def test_one_controller_of_several_with_sensor_noise_reruns_from_chosen_yaml():
    """Tune the second of two controllers, whose roll sensor is noisy: the first keeps its
    gains, and chosen.yaml simulated as a Monte Carlo study gives the certificate's count,
    noise streams included."""
    d = circle_dict()
    d["controllers"] = [{"name": "A", "law": "pd", "kp": 250.0, "kd": 60.0},
                        {"name": "B", "law": "pd", "kp": 300.0, "kd": 80.0,
                         "measurement": {"roll_noise_std_deg": 0.2}}]
    sc = scenario_from_dict(d)
    req = TuneRequest(X_DEG, EPS, CONF, controllers=("B",), design_runs=40, verify_runs=300, grid=3,
                      tolerance=0.05, kd_range=(20.0, 200.0))
    res = tune(sc, req, SerialExecutor())
    c = res.certificates.set_index("controller").loc["B"]
    assert list(res.certificates["controller"]) == ["B"] and bool(c["found"])
    assert res.chosen.controller("A").kp == 250.0 and res.chosen.controller("A").kd == 60.0
    assert res.chosen.controller("B").kp == c["kp_Nm_rad"]
    runs = run_montecarlo(res.chosen).runs
    b = runs[runs["controller"] == "B"]
    k = int(((b["theta_max_rad"] > math.radians(X_DEG)) | b["fallen"] | (b["status"] == "not computed")).sum())
    assert k == c["violations"]
    # run for run the same numbers: the (1 - epsilon/2) quantile of max |theta| bit for bit
    x = math.radians(X_DEG)
    theta = np.where(b["fallen"], np.maximum(b["theta_max_rad"], math.radians(90.0)), b["theta_max_rad"])
    a = math.floor(300 * EPS / 2)
    assert np.sort(theta - x)[300 - a - 1] + x == c["verify_theta_max_quantile_rad"]


def test_a_verification_sample_the_scenario_cannot_give_is_refused_before_any_run(cli, tmp_path):
    """A normal mass with a wide spread: the 20 design runs stay positive, some of the 3,000
    verification runs do not; the request is refused at once, not after the search."""
    d = circle_dict()
    d["uncertainty"]["parameters"]["scooter.mass"] = {"distribution": "normal", "mean": 14.0, "std": 5.0}
    sc = scenario_from_dict(d)
    d2 = copy.deepcopy(d)
    d2["uncertainty"]["plan"] = "random"
    assert (make_design(sc, runs=20, seed=5).values[:, 0] > 0).all()
    assert (make_design(scenario_from_dict(d2), runs=3000, seed=derived_verify_seed(5)).values[:, 0] <= 0).any()
    path = write_yaml(tmp_path / "wide.yaml", d)
    res = cli("tune", path, "--roll-limit-deg", "3", "--epsilon", "0.02", "--confidence", "0.95", "--design-runs",
              "20", "--verify-runs", "3000", "--workers", "1", "--out", tmp_path / "out")
    assert res.exit_code == 2
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and "uncertainty.parameters.scooter.mass" in lines[0], res.output
    assert not (tmp_path / "out").exists()


def test_a_smaller_design_fraction_aims_lower_and_sizes_the_certificate_there():
    sc = scenario_from_dict(circle_dict())
    req = TuneRequest(X_DEG, EPS, CONF, design_runs=200, grid=3, tolerance=0.05, kd_range=(20.0, 200.0),
                      design_fraction=0.25)
    res = tune(sc, req, SerialExecutor())
    assert (res.table["allowed_design_violations"] == 1).all()          # floor(200 * 0.25 * 0.02)
    c = res.certificates.iloc[0]
    n = cert.verification_runs(EPS, 1 - CONF, 0.9, p=0.25 * EPS)
    assert c["verify_runs"] == n < cert.verification_runs(EPS, 1 - CONF, 0.9)   # a lower aim is easier to certify
    assert c["power"] == pytest.approx(stats.binom.cdf(c["allowed_violations"], n, 0.25 * EPS), rel=1e-12)
    chosen = res.table[res.table["chosen"]].iloc[0]
    assert chosen["violations"] <= 1
