"""Numerical trust: a numerical failure is never reported as physics.

RK4's stability function against independent facts; the step check on the linearised
system the integrator sees, and what happens beyond and near its limit; sampled-data loops
at their control rate (physics, never refused); non-finite runs as "not computed"; derived
quantities the model cannot compute; paths a scooter cannot follow; falls as results.
"""

from __future__ import annotations

import copy

import numpy as np
import pandas as pd
import pytest
import yaml
from scipy import signal
from scipy.optimize import brentq

from escooter_cli import engine, model
from escooter_cli import stepcheck as sc_
from escooter_cli.errors import ScenarioError
from escooter_cli.montecarlo import run_montecarlo
from escooter_cli.scenario import scenario_from_dict
from escooter_cli.simulation import build_params, prepare, simulate
from escooter_cli.sweep import smallest_sufficient, sweep_gains, sweep_param

from .conftest import study_dict, write_yaml

DEG = np.pi / 180
R = sc_.rk4_amplification

# the paper's scooter (Table I)
M_PAPER = model.total_roll_inertia(0.54, 14.0, 0.34)
G_PAPER = model.gravity_torque(14.0, 0.34, 9.81)


def straight(duration=2.0, **top):
    d = {"duration": duration, "initial": {"roll_deg": 5.0},
         "inputs": {"path": {"type": "straight"}, "speed": {"type": "constant", "speed": 2.0}},
         "analysis": {"settle_time": 0.5}}
    d.update(top)
    return d


def pd_ctrl(name="PD", kp=300.0, kd=80.0, **kw):
    return {"name": name, "law": "pd", "kp": kp, "kd": kd, **kw}


def rows_of(d):
    s = scenario_from_dict(d).resolved()
    return np.stack([build_params(s, c, True, 1)[0] for c in s.controllers]), s


# ----------------------------------------------------------------------------- the stability function


def test_real_axis_limit_is_where_r_returns_to_one():
    # R(x) - 1 = x (1 + x/2 + x^2/6 + x^3/24): the limit is the real root of x^3 + 4x^2 + 12x + 24
    x = brentq(lambda x: R(-x) - 1.0, 2.0, 3.0, xtol=1e-15)
    cubic = np.roots([1.0, 4.0, 12.0, 24.0])
    real = cubic[np.abs(cubic.imag) < 1e-12].real
    assert x == pytest.approx(-real[0], rel=1e-13)
    assert x == pytest.approx(2.7853, abs=1e-4)
    assert sc_.REAL_AXIS_LIMIT == pytest.approx(x, rel=1e-13)
    assert float(sc_.stability_radius(np.array([-1.0 + 0j]))[0]) == pytest.approx(x, rel=1e-10)
    # R stays positive on the real axis, so |R| = 1 happens only there
    xs = np.linspace(-4, 0, 4001)
    assert np.all(R(xs) > 0)


def test_imaginary_axis_limit_and_closed_form():
    y = np.linspace(0, 3.2, 321)
    assert np.abs(R(1j * y)) ** 2 == pytest.approx(1 - y**6 / 72 + y**8 / 576, rel=1e-12, abs=1e-14)
    assert float(sc_.stability_radius(np.array([1j]))[0]) == pytest.approx(2 * np.sqrt(2), rel=1e-10)


def test_boundary_for_complex_directions_against_the_boundary_locus():
    """The boundary of RK4's region is where R(z) = e^{i t} for some t: solving that quartic
    for many t (numpy.roots, an independent method) traces it; along each ray the nearest
    locus point is the bisection's r*."""
    t = np.linspace(0, 2 * np.pi, 40001)
    pts = np.concatenate([np.roots([1 / 24, 1 / 6, 1 / 2, 1, 1 - np.exp(1j * tt)]) for tt in t])
    for phi_deg in (100.0, 122.76, 135.0, 150.0, 170.0):
        phi = phi_deg * DEG
        near = pts[np.abs(np.angle(pts) - phi) < 2e-4]
        r_locus = np.min(np.abs(near[np.abs(near) > 1.0]))
        r_star = float(sc_.stability_radius(np.array([np.exp(1j * phi)]))[0])
        assert r_star == pytest.approx(r_locus, rel=2e-3), phi_deg
        assert abs(abs(complex(R(r_star * np.exp(1j * phi)))) - 1.0) < 1e-10
    # damped complex poles: the limit drops to about 2.6 (least 2.6156 near 123 deg, zeta = 0.54)
    phi = np.linspace(np.pi / 2, np.pi, 2001)
    r = sc_.stability_radius(np.exp(1j * phi))
    assert 2.61 < r.min() < 2.62 and 120 < phi[np.argmin(r)] / DEG < 126


def test_every_ray_of_the_left_half_plane_meets_the_region_in_one_interval():
    """What makes bisection along a ray (and on h) exact."""
    r = np.linspace(1e-4, 4.0, 8001)
    for phi in np.linspace(np.pi / 2, 3 * np.pi / 2, 721):
        stable = np.abs(R(r * np.exp(1j * phi))) <= 1 + 1e-12
        first_bad = np.argmin(stable) if not stable.all() else r.size
        assert stable[:first_bad].all() and not stable[first_bad:].any(), phi


def test_one_rk4_step_of_a_linear_system_multiplies_by_r():
    A = np.array([[0.0, 1.0], [-300.0 / M_PAPER, -80.0 / M_PAPER]])
    h = 0.01
    x = np.array([0.1, -0.3])
    k1 = A @ x
    k2 = A @ (x + h / 2 * k1)
    k3 = A @ (x + h / 2 * k2)
    k4 = A @ (x + h * k3)
    step = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    lam, V = np.linalg.eig(A)
    expected = (V @ np.diag(R(lam * h)) @ np.linalg.inv(V) @ x).real
    assert step == pytest.approx(expected, rel=1e-12)


# ----------------------------------------------------------------------------- the modes the integrator sees


def test_roll_loop_poles_are_the_closed_form_roots():
    d = straight(controllers=[pd_ctrl("A"), pd_ctrl("STIFF", kp=3e6, kd=1e4),
                              {"name": "FL", "law": "pd_fl", "kp": 500.0, "kd": 20.0,
                               "estimates": {"mass": 11.2}}])
    rows, _ = rows_of(d)
    ev = sc_.modes(rows)
    for i, (kp, kd, g_hat) in enumerate([(300, 80, 0.0), (3e6, 1e4, 0.0),
                                         (500, 20, model.gravity_torque(11.2, 0.34, 9.81))]):
        k_eff = kp - G_PAPER + g_hat
        exact = np.sort_complex(np.roots([M_PAPER, kd, k_eff]))
        assert np.sort_complex(ev[i, :2]) == pytest.approx(exact, rel=1e-12)
        assert np.all(np.isnan(ev[i, 2:]))
    # the check value: K_p = 3e6, K_d = 1e4 puts the fast pole at -4,311 1/s
    assert ev[1, :2].real.min() == pytest.approx(-4311, abs=0.5)


def test_lag_loop_poles_are_the_roots_of_the_cubic():
    T = 0.03
    d = straight(controllers=[pd_ctrl("L", actuator={"type": "lag", "time_constant": T})])
    rows, _ = rows_of(d)
    ev = sc_.modes(rows)[0]
    cubic = np.roots([T * M_PAPER, M_PAPER, 80.0 - G_PAPER * T, 300.0 - G_PAPER])
    assert np.sort_complex(ev[:3]) == pytest.approx(np.sort_complex(cubic), rel=1e-10)
    # a 10 us lag: the pole near -1/T dominates
    rows, _ = rows_of(straight(controllers=[pd_ctrl("L", actuator={"type": "lag", "time_constant": 1e-5})]))
    assert sc_.modes(rows)[0, :3].real.min() == pytest.approx(-1e5, rel=1e-3)


def test_sampled_control_sees_the_open_loop_plant_filter_and_wheel():
    d = straight(controllers=[
        pd_ctrl("S", kp=3e6, kd=1e4, control_rate_hz=200.0),
        pd_ctrl("D", delay=0.01),
        {"name": "LW", "law": "pd_fl", "reference": "lean", "reference_bandwidth_hz": 4.0,
         "actuator": {"type": "momentum_wheel", "inertia": 0.04}},
    ])
    rows, _ = rows_of(d)
    ev = sc_.modes(rows)
    w_open = np.sqrt(G_PAPER / M_PAPER)
    for i in (0, 1):  # updated every 5 ms / every step: the integrator sees no feedback within a step
        assert np.all(np.isnan(ev[i, :3]))
        assert np.sort(ev[i, 3:5].real) == pytest.approx([-w_open, w_open], rel=1e-12)
    assert ev[2, 6:8] == pytest.approx([-2 * np.pi * 4.0] * 2)
    assert ev[2, 8] == 0.0


# ----------------------------------------------------------------------------- beyond and near the limit


def test_the_step_check_predicts_the_engine():
    """Just inside the limit the engine's run decays, just outside it diverges."""
    kd = 1e4
    rows, s = rows_of(straight(duration=1.0, initial={"roll_deg": 0.5}, controllers=[pd_ctrl(kp=3e6, kd=kd)]))
    fast = sc_.modes(rows)[0, :2].real.min()
    h_lim = sc_.REAL_AXIS_LIMIT / -fast
    for factor, diverges in ((0.97, False), (1.03, True)):
        h = factor * h_lim
        assert bool(sc_.check_step(rows, h).stable[0]) is not diverges
        n = int(0.3 / h)
        t = np.arange(2 * n + 1) * 0.5 * h
        grid = engine.InputGrid(h, n, np.full(t.size, 2.0), np.zeros(t.size), np.zeros(t.size), np.zeros(t.size))
        out = engine.run_batch(grid, rows[:1]).summary[0]
        th = out[engine.S["theta_max_all"]]
        if diverges:
            assert out[engine.S["fallen"]] == 1  # numerically, not physically
        else:
            assert out[engine.S["fallen"]] == 0 and th <= 0.5 * DEG * (1 + 1e-9)


def test_largest_stable_step():
    rows, _ = rows_of(straight(controllers=[pd_ctrl(kp=3e6, kd=1e4)]))
    ck = sc_.check_step(rows, 0.001)
    fast = sc_.modes(rows)[0, :2].real.min()
    assert ck.largest_stable_step()[0] == pytest.approx(sc_.REAL_AXIS_LIMIT / -fast, rel=1e-9)
    assert not ck.stable[0]
    assert sc_.check_step(rows, 0.999 * ck.largest_stable_step()[0]).stable[0]


def _run(cli, tmp_path, d, *args):
    f = write_yaml(tmp_path / "s.yaml", d)
    return cli("simulate", f, "--out", tmp_path / "out", *args)


def test_beyond_the_limit_is_refused_naming_pole_step_and_largest_stable_step(cli, tmp_path):
    d = study_dict("paper")
    d["duration"] = 5.0
    d["controllers"] = [pd_ctrl("STIFF", kp=3e6, kd=1e4), pd_ctrl("PD")]
    r = _run(cli, tmp_path, d)
    assert r.exit_code == 2
    lines = [ln for ln in r.output.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1
    msg = lines[0]
    assert "STIFF" in msg and "-4310.6 1/s" in msg and "0.001 s" in msg and "0.0006461 s" in msg
    assert "Traceback" not in r.output and not (tmp_path / "out").exists()


@pytest.mark.parametrize("change, needle", [
    ({"scooter": {"mass": 0.001, "roll_inertia": 0.0}}, "-6.9204e+05 1/s"),
    ({"controllers": [pd_ctrl("LAG", actuator={"type": "lag", "time_constant": 1e-5})]}, "actuator lag"),
])
def test_light_scooter_and_fast_lag_are_refused(cli, tmp_path, change, needle):
    d = study_dict("paper")
    d["duration"] = 5.0
    d["controllers"] = d["controllers"][:1]
    for k, v in change.items():
        d[k] = {**d[k], **v} if isinstance(v, dict) else v
    r = _run(cli, tmp_path, d)
    assert r.exit_code == 2 and "RK4 is unstable" in r.output and needle in r.output, r.output


def test_monte_carlo_and_sweeps_name_how_many_runs_and_the_first():
    d = straight(controllers=[pd_ctrl()],
                 uncertainty={"runs": 40, "seed": 1, "reservoir": 0,
                              "parameters": {"controllers.PD.kd": {"distribution": "uniform", "low": 80.0,
                                                                   "high": 20000.0}}})
    with pytest.raises(ScenarioError) as exc:
        run_montecarlo(scenario_from_dict(d))
    msg = exc.value.lines()[0]
    assert "sampled runs (first: run" in msg and "RK4 is unstable" in msg and "largest step stable" in msg
    with pytest.raises(ScenarioError) as exc:
        sweep_gains(scenario_from_dict(straight(controllers=[pd_ctrl()])), np.array([300.0, 3e6]),
                    np.array([80.0, 1e4]))
    msg = exc.value.lines()[0]
    assert "in 2 of 4 grid points (first: grid point" in msg and "K_d = 1e+04" in msg


def test_near_the_limit_warns_and_no_bound_is_judged():
    d = straight(time_step=0.0005, analysis={"settle_time": 0.5, "output_interval": 0.001},
                 controllers=[pd_ctrl("STIFF", kp=3e6, kd=1e4), pd_ctrl("PD")])
    r = simulate(scenario_from_dict(d))
    s = r.summary.set_index("controller")
    assert s.loc["STIFF", "step_check"] == "inaccurate" and s.loc["PD", "step_check"] == "ok"
    assert s.loc["STIFF", "step_lambda_h"] == pytest.approx(4310.6 * 0.0005, rel=1e-4)
    w = r.warnings[r.warnings["kind"] == "step_accuracy"]
    assert list(w["controller"]) == ["STIFF"] and "0.000232 s" in w["message"].iloc[0]
    b = r.bounds
    stiff = b[b["controller"] == "STIFF"]
    assert stiff["violated"].isna().all() and not stiff["guarantee"].any()
    assert stiff["verdict"].str.startswith("not judged").all()
    assert b[b["controller"] == "PD"]["violated"].notna().all()


# ----------------------------------------------------------------------------- sampled-data loops


def _pd_plant(M, G):
    A = np.array([[0.0, 1.0], [G / M, 0.0]])
    B = np.array([[0.0], [1.0 / M]])
    return A, B


def test_zoh_poles_against_cont2discrete():
    for rate in (10.0, 50.0, 200.0):
        rows, _ = rows_of(straight(controllers=[pd_ctrl(control_rate_hz=rate)]))
        dl = sc_.discrete_loops(rows, 0.001)[0]
        A, B = _pd_plant(M_PAPER, G_PAPER)
        Phi, Gam, *_ = signal.cont2discrete((A, B, np.eye(2), np.zeros((2, 1))), 1.0 / rate, method="zoh")
        exact = np.linalg.eigvals(Phi - Gam @ np.array([[300.0, 80.0]]))
        assert np.sort_complex(dl.poles) == pytest.approx(np.sort_complex(exact), rel=1e-10, abs=1e-12)


@pytest.mark.parametrize("rate, delay", [(50.0, 0.04), (50.0, 0.013), (1000.0, 0.007), (None, 0.012)])
def test_delayed_loop_poles_against_lifting_at_the_step(rate, delay):
    """The modified-z construction (delay as stored commands) against a brute-force lifting:
    the one-period map built step by step from cont2discrete at h with the state history."""
    h = 0.001
    kw = {"delay": delay} | ({"control_rate_hz": rate} if rate else {})
    rows, _ = rows_of(straight(controllers=[pd_ctrl(**kw)]))
    dl = sc_.discrete_loops(rows, h)[0]
    N = int(round(1 / (rate * h))) if rate else 1
    d = int(round(delay / h))
    A, B = _pd_plant(M_PAPER, G_PAPER)
    Ph, Gh, *_ = signal.cont2discrete((A, B, np.eye(2), np.zeros((2, 1))), h, method="zoh")
    K = np.array([[300.0, 80.0]])
    dim = 2 * (d + 1) + 1  # x_j, x_{j-1}, ..., x_{j-d}, held command
    mono = np.eye(dim)
    for j in range(N):  # step j of a period; the update is at j = 0
        S = np.zeros((dim, dim))
        u_row = np.zeros(dim)
        if j == 0:
            u_row[2 * d: 2 * d + 2] = -K[0]      # u = -K x_{j-d}
        else:
            u_row[-1] = 1.0                      # held
        S[0:2, 0:2] = Ph
        S[0:2, :] += np.outer(Gh[:, 0], u_row)
        for k in range(1, d + 1):                # shift the history
            S[2 * k: 2 * k + 2, 2 * (k - 1): 2 * k] = np.eye(2)
        S[-1, :] = u_row
        mono = S @ mono
    lifted = np.linalg.eigvals(mono)
    rho = np.max(np.abs(lifted))
    assert dl.spectral_radius == pytest.approx(rho, rel=1e-8)
    big = lifted[np.abs(lifted) > 1e-6]
    for z in dl.poles[np.abs(dl.poles) > 1e-3]:
        assert np.min(np.abs(big - z)) < 1e-6 * max(1.0, abs(z))


def test_a_loop_unstable_at_its_control_rate_is_physics_not_refused():
    d = straight(duration=2.0, initial={"roll_deg": 1e-3}, analysis={"settle_time": 0.5, "output_interval": 0.1},
                 controllers=[pd_ctrl("SLOW", control_rate_hz=10.0), pd_ctrl("OK", control_rate_hz=50.0)])
    r = simulate(scenario_from_dict(d))
    s = r.summary.set_index("controller")
    assert not s.loc["SLOW", "upright_stable"] and s.loc["OK", "upright_stable"]
    rho = s.loc["SLOW", "discrete_spectral_radius"]
    assert rho == pytest.approx(3.0325, abs=1e-3)
    w = r.warnings[(r.warnings["kind"] == "unstable_upright") & (r.warnings["controller"] == "SLOW")]
    assert "discrete poles" in w["message"].iloc[0] and "physics" in w["message"].iloc[0]
    # the engine agrees: theta at the update instants grows by the dominant pole per period
    ts = r.timeseries[r.timeseries["controller"] == "SLOW"]["theta_rad"].to_numpy()
    assert ts[8] / ts[7] == pytest.approx(-rho, rel=2e-3)


# ----------------------------------------------------------------------------- non-finite runs


@pytest.mark.slow
def test_a_nonfinite_run_is_not_computed_not_a_fall(cli, tmp_path):
    d = straight(initial={"roll_deg": 5.0, "roll_rate_deg_s": 1e6}, controllers=[pd_ctrl("PD"), pd_ctrl("OK")])
    d["controllers"][1]["kd"] = 90.0
    d2 = copy.deepcopy(d)
    r = simulate(scenario_from_dict(d))
    s = r.summary.set_index("controller")
    assert s.loc["PD", "status"] == "not computed" and not s.loc["PD", "fallen"] and s.loc["PD", "nonfinite"]
    assert np.isnan(s.loc["PD", "fall_time_s"]) and s.loc["PD", "nonfinite_time_s"] >= 0
    kinds = r.warnings.groupby("controller")["kind"].apply(set)
    assert "not_computed" in kinds["PD"] and "fall" not in kinds["PD"]
    b = r.bounds[r.bounds["controller"] == "PD"]
    assert b["violated"].isna().all() and b["verdict"].str.startswith("not computed").all()
    out = _run(cli, tmp_path, d2)
    assert out.exit_code == 0
    head = out.output.splitlines()[0]
    assert head.startswith("NOT COMPUTED: controller PD") or head.startswith("NOT COMPUTED: controller OK")


def _nonfinite_mc(runs=60):
    return straight(duration=1.5, controllers=[pd_ctrl()],
                    uncertainty={"runs": runs, "seed": 5, "reservoir": 0,
                                 "parameters": {"initial.roll_rate_deg_s": {"distribution": "uniform", "low": 0.0,
                                                                            "high": 1.8e5},
                                                "initial.roll_deg": {"distribution": "uniform", "low": 0.0,
                                                                     "high": 40.0}}})


def test_monte_carlo_excludes_not_computed_runs_and_says_so():
    d = _nonfinite_mc()
    d["analysis"]["fall_angle_deg"] = 30.0
    mc = run_montecarlo(scenario_from_dict(d))
    r = mc.runs
    failed = r["status"] == "not computed"
    assert 0 < failed.sum() < len(r)
    assert not r.loc[failed, "fallen"].any() and r.loc[failed, "nonfinite"].all()
    ok = r[~failed]
    row = mc.summary.set_index(["controller", "metric"]).loc[("PD", "P(fallen)")]
    assert row["n"] == len(ok) and row["count"] == int(ok["fallen"].sum()) and row["not_computed"] == failed.sum()
    assert mc.notes[0].startswith(f"NOT COMPUTED: {int(failed.sum())} of {len(r)} runs")
    q = mc.summary.set_index(["controller", "metric"]).loc[("PD", "theta_max_rad")]
    assert q["n"] == len(ok)
    for col in [c for c in r if c.endswith("_violated")]:
        assert r.loc[failed, col].isna().all()


def test_sweep_fall_rates_and_sizing_exclude_not_computed_runs():
    d = _nonfinite_mc(runs=30)
    d["analysis"]["fall_angle_deg"] = 30.0
    res = sweep_param(scenario_from_dict(d), "controllers.PD.kd", np.array([60.0, 90.0]))
    t = res.table
    assert (t["not_computed"] > 0).all()
    n_ok = t["runs"] - t["not_computed"]
    assert (t["fall_rate"] * n_ok).round(9).apply(float.is_integer).all()
    assert res.notes[0].startswith("NOT COMPUTED")
    size = smallest_sufficient(res, 1.0).iloc[0]
    assert size["not_computed"] > 0 and "not computed" in size["reason"]


# ----------------------------------------------------------------------------- degenerate values


@pytest.mark.parametrize("scooter, field", [
    ({"mass": 1e-300, "roll_inertia": 0.0}, "analysis.settle_time"),
    ({"mass": 1e-320, "roll_inertia": 0.0, "com_height": 1e-3}, "scooter"),
    ({"mass": 1e300}, "scooter"),
])
def test_what_the_model_cannot_compute_is_refused(scooter, field):
    d = study_dict("paper")
    d["duration"] = 5.0
    d["controllers"] = d["controllers"][:1]
    d["scooter"].update(scooter)
    with pytest.raises(ScenarioError) as exc:
        prepare(scenario_from_dict(d))
    assert exc.value.problems[0][0] == field


def test_massless_parts_stay_possible():
    # a roll inertia of zero is fine when m h^2 carries M
    d = straight(scooter={"roll_inertia": 0.0}, controllers=[pd_ctrl()])
    r = simulate(scenario_from_dict(d))
    assert r.summary["status"].iloc[0] == "ok" and np.isfinite(r.summary["settle_time_s"].iloc[0])


# ----------------------------------------------------------------------------- paths


def test_a_reversing_waypoint_path_is_refused_naming_the_point():
    d = straight(duration=5.0, controllers=[pd_ctrl()])
    d["inputs"] = {"path": {"type": "waypoints", "x_m": [0, 2, 4, 6, 4, 2, 0, -2, -4], "y_m": [0] * 9,
                            "smoothing": 0.0},
                   "speed": {"type": "constant", "speed": 2.0}}
    with pytest.raises(ScenarioError) as exc:
        prepare(scenario_from_dict(d))
    field, msg = exc.value.problems[0]
    assert field == "inputs.path" and "reverses direction" in msg
    x = float(msg.split("(x, y) = (")[1].split(",")[0])
    assert x == pytest.approx(6.0, abs=0.01) and "arc length" in msg  # the waypoint, to the path's sampling


def test_a_path_too_tight_for_the_steering_names_the_point():
    d = straight(duration=2.0, controllers=[pd_ctrl()])
    d["inputs"] = {"path": {"type": "circle", "radius": 1.0}, "speed": {"type": "constant", "speed": 1.0}}
    w = simulate(scenario_from_dict(d)).warnings
    msg = w[w["kind"] == "steering_limit"]["message"].iloc[0]
    assert "(x, y) = (" in msg and "arc length" in msg and "curvature 1 1/m" in msg


# ----------------------------------------------------------------------------- falls are results


def _fall3():
    d = study_dict("paper")
    d["duration"] = 3.0
    d["analysis"]["fall_angle_deg"] = 3.0
    d["initial"]["roll_deg"] = 5.0
    return d


@pytest.mark.slow
def test_every_controller_falling_at_once_writes_tables_and_figures(cli, tmp_path):
    r = _run(cli, tmp_path, _fall3())
    assert r.exit_code == 0, r.output
    out = tmp_path / "out"
    for f in ("summary.csv", "bounds.csv", "warnings.csv", "inputs.png", "roll.png", "roll_rate.png", "torque.png"):
        assert (out / f).stat().st_size > 0, f
    s = pd.read_csv(out / "summary.csv")
    assert s["fallen"].all() and (s["fall_time_s"] == 0).all()
    assert "fall_angle" in set(pd.read_csv(out / "warnings.csv")["kind"])


@pytest.mark.slow
def test_every_run_falling_in_a_monte_carlo_study_writes_its_figures(cli, tmp_path):
    d = _fall3()
    d["uncertainty"] = {"runs": 16, "seed": 1, "reservoir": 4,
                        "parameters": {"scooter.mass": {"distribution": "uniform", "low": 12.0, "high": 16.0}}}
    r = _run(cli, tmp_path, d, "--workers", "1")
    assert r.exit_code == 0, r.output
    assert (tmp_path / "out" / "mc_envelope.png").stat().st_size > 0
    assert pd.read_csv(tmp_path / "out" / "runs.csv")["fallen"].all()


def test_validate_warns_about_a_fall_angle_below_the_initial_roll(cli, tmp_path):
    f = write_yaml(tmp_path / "s.yaml", _fall3())
    r = cli("validate", f)
    assert r.exit_code == 0
    assert "warning: analysis.fall_angle_deg 3 deg is below the initial roll 5 deg" in r.output
    d = _fall3()
    d["analysis"]["fall_angle_deg"] = 30.0
    assert "fall_angle_deg" not in cli("validate", write_yaml(tmp_path / "t.yaml", d)).output


@pytest.mark.slow
def test_the_shipped_studies_pass_the_step_check():
    from .conftest import STUDIES

    for p in sorted(STUDIES.glob("*.yaml")):
        d = yaml.safe_load(p.read_text())
        d.pop("uncertainty", None)
        prep = prepare(scenario_from_dict(d, base_dir=STUDIES))
        assert prep.step.trusted.all(), p.name


def test_validate_checks_the_sampled_runs(cli, tmp_path):
    d = straight(controllers=[pd_ctrl()],
                 uncertainty={"runs": 40, "seed": 1, "reservoir": 0,
                              "parameters": {"controllers.PD.kd": {"distribution": "uniform", "low": 80.0,
                                                                   "high": 20000.0}}})
    r = cli("validate", write_yaml(tmp_path / "s.yaml", d))
    assert r.exit_code == 2 and "sampled runs (first: run" in r.output and "RK4 is unstable" in r.output


@pytest.mark.slow
def test_a_monte_carlo_study_with_failures_says_so_above_its_table(cli, tmp_path):
    d = _nonfinite_mc(runs=30)
    d["title"] = "TITLE"
    r = _run(cli, tmp_path, d, "--workers", "1")
    assert r.exit_code == 0, r.output
    text = r.output
    assert text.index("NOT COMPUTED:") < text.index("TITLE: 30 runs")
    notes = (tmp_path / "out" / "mc_notes.txt").read_text().splitlines()
    assert notes[0].startswith("NOT COMPUTED:")
    assert pd.read_csv(tmp_path / "out" / "mc_summary.csv")["not_computed"].gt(0).all()
