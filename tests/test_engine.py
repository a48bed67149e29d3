"""The batched RK4 engine: order of convergence, agreement with solve_ivp, falls, closed forms."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from escooter_cli import engine, model
from escooter_cli.reference import solve_reference
from escooter_cli.scenario import scenario_from_dict
from escooter_cli.simulation import prepare, simulate

DEG = np.pi / 180


def variant(base: dict, **changes) -> dict:
    d = copy.deepcopy(base)
    for key, value in changes.items():
        node = d
        *head, last = key.split("__")
        for h in head:
            node = node.setdefault(h, {})
        node[last] = value
    return d


def linear_free_response(M, kd, k, x0, v0, t):
    """Closed form of M x'' + kd x' + k x = 0 (any damping), via the matrix exponential."""
    from scipy.linalg import expm

    A = np.array([[0.0, 1.0], [-k / M, -kd / M]])
    return np.array([(expm(A * ti) @ [x0, v0])[0] for ti in t])


def test_rk4_converges_at_fourth_order(paper_dict):
    base = variant(paper_dict, duration=4.0, analysis__output_interval=0.04, controllers=[paper_dict["controllers"][3]])
    sc = scenario_from_dict(base)
    prep = prepare(sc)
    t = np.arange(0, 4.0 + 1e-9, 0.04)
    ref = solve_reference(prep.planner, prep.params[0], 4.0, t_eval=t, rtol=1e-13, atol=1e-15, method="DOP853")
    errors = []
    for h in (0.01, 0.005, 0.0025, 0.00125):
        r = simulate(scenario_from_dict(variant(base, time_step=h)))
        errors.append(np.max(np.abs(r.batch.records[0, : len(t), 0] - ref.y[0])))
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    # h |lambda_fast| = 0.33 at the coarsest step; the observed order tends to 4 as h halves
    assert np.all(np.abs(orders[1:] - 4.0) < 0.15), (errors, orders)
    assert abs(orders[-1] - 4.0) <= abs(orders[0] - 4.0)


@pytest.mark.slow
def test_paper_scenario_agrees_with_solve_ivp(paper_dict):
    """Within 1e-6 rad everywhere on the output grid (solve_ivp rtol 1e-10, atol 1e-12)."""
    r = simulate(scenario_from_dict(paper_dict))
    t = np.arange(r.batch.record_len[0]) * 0.01
    for j in (0, 3):  # PD and PDFLU (PDU = PD; PDFL is checked against its closed form)
        ref = solve_reference(r.prepared.planner, r.prepared.params[j], 30.0, t_eval=t)
        assert np.max(np.abs(r.batch.records[j, :, 0] - ref.y[0])) < 1e-6
        assert np.max(np.abs(r.batch.records[j, :, 1] - ref.y[1])) < 1e-5


@pytest.mark.slow
@pytest.mark.parametrize("model_variant", ["corrected", "paper-as-printed"])
def test_perfect_fl_pd_follows_the_linear_free_response(paper_dict, model_variant):
    """The corollary: with exact estimates FL-PD cancels C and G; theta decays as the linear loop."""
    d = variant(paper_dict, model=model_variant, controllers=[paper_dict["controllers"][2]],
                analysis__output_interval=0.05)
    r = simulate(scenario_from_dict(d))
    M = model.total_roll_inertia(0.54, 14.0, 0.34)
    t = np.arange(r.batch.record_len[0]) * 0.05
    expected = linear_free_response(M, 80.0, 300.0, 10 * DEG, 0.0, t)
    assert np.max(np.abs(r.batch.records[0, :, 0] - expected)) < 1e-9
    assert np.max(np.abs(r.batch.records[0, :, 4])) < 1e-9  # C~ = 0


def test_roll_bias_gives_the_closed_form_equilibrium():
    """PD on a straight road with roll bias b settles where K_p (theta + b) = G sin theta."""
    d = {"duration": 10.0, "inputs": {"path": {"type": "straight"}, "speed": {"type": "constant", "speed": 3.0}},
         "initial": {"roll_deg": 0.0},
         "controllers": [{"name": "PD", "law": "pd", "measurement": {"roll_bias_deg": 1.0}}]}
    r = simulate(scenario_from_dict(d))
    G = model.gravity_torque(14.0, 0.34, 9.81)
    b = 1.0 * DEG
    theta_ss = brentq(lambda th: 300.0 * (th + b) - G * np.sin(th), -0.5, 0.5)
    assert r.timeseries["theta_rad"].iloc[-1] == pytest.approx(theta_ss, abs=1e-10)
    assert theta_ss == pytest.approx(-300 * b / (300 - G), rel=1e-3)


def test_unstable_gain_falls_at_the_time_solve_ivp_finds(paper_dict):
    d = variant(paper_dict, controllers=[{"name": "weak", "law": "pd", "kp": 20.0, "kd": 20.0}],
                analysis__settle_time=1.0)
    sc = scenario_from_dict(d)
    r = simulate(sc)
    row = r.summary.iloc[0]
    assert row["fallen"] and not row["upright_stable"]
    prep = r.prepared

    def event(t, y):
        return abs(y[0]) - np.pi / 2

    event.terminal = True
    from escooter_cli.reference import closed_loop_rhs

    sol = solve_ivp(closed_loop_rhs(prep.planner, prep.params[0]), (0, 30), [10 * DEG, 0.0], rtol=1e-11,
                    atol=1e-13, events=event)
    t_fall = sol.t_events[0][0]
    assert t_fall <= row["fall_time_s"] < t_fall + sc.time_step + 1e-12
    kinds = set(r.warnings["kind"])
    assert {"fall", "unstable_upright"} <= kinds
    # the time series stops at the fall, it is not padded
    assert r.timeseries["time_s"].max() < row["fall_time_s"]


def test_nonfinite_state_is_reported_as_a_fall(paper_dict):
    prep = prepare(scenario_from_dict(paper_dict))
    v = prep.grid.v.copy()
    v[2 * 5000:] = np.nan  # inputs break down at t = 5 s
    grid = engine.InputGrid(prep.grid.h, prep.grid.n_steps, v, prep.grid.v_dot, prep.grid.x, prep.grid.y)
    res = engine.run_batch(grid, prep.params[:1])
    s = res.summary[0]
    assert s[engine.S["nonfinite"]] == 1 and s[engine.S["fallen"]] == 1
    assert s[engine.S["fall_time"]] == pytest.approx(5.0, abs=1e-12)  # the first step with a nan speed


def test_summary_maxima_match_the_recorded_series(paper_dict):
    d = variant(paper_dict, analysis__output_interval=0.001, duration=12.0)
    r = simulate(scenario_from_dict(d))
    for j, row in r.summary.iterrows():
        ts = r.timeseries[r.timeseries["controller"] == row["controller"]]
        w = ts[ts["time_s"] >= row["settle_time_s"] - 1e-12]
        i = np.argmax(np.abs(w["theta_rad"].to_numpy()))
        assert row["theta_max_rad"] == pytest.approx(abs(w["theta_rad"].iloc[i]), rel=1e-15)
        assert row["theta_max_time_s"] == pytest.approx(w["time_s"].iloc[i], abs=1e-12)
        assert row["tau_peak_Nm"] == pytest.approx(ts["tau_Nm"].abs().max(), rel=1e-15)
    # PD's peak torque is the initial K_p theta(0)
    assert r.summary.loc[0, "tau_peak_Nm"] == pytest.approx(300.0 * 10 * DEG)


def test_pd_ignores_model_estimates_and_says_so(paper_dict):
    r = simulate(scenario_from_dict(variant(paper_dict, duration=5.0)))
    a = r.timeseries[r.timeseries["controller"] == "PD"]["theta_rad"].to_numpy()
    b = r.timeseries[r.timeseries["controller"] == "PDU"]["theta_rad"].to_numpy()
    assert np.array_equal(a, b)
    assert any("PDU and PD have identical trajectories" in n for n in r.notes)


def test_planner_uses_the_estimated_wheelbase_and_plant_the_true_one(paper_dict):
    d = variant(paper_dict, duration=8.0,
                controllers=[{"name": "A", "law": "pd"}, {"name": "B", "law": "pd", "estimates": {"wheelbase": 1.0}}])
    r = simulate(scenario_from_dict(d))
    ts = r.timeseries
    a, b = ts[ts["controller"] == "A"], ts[ts["controller"] == "B"]
    # delta = atan(w^ kappa): B steers tan(delta) 1/0.84 times harder; psi_dot uses the true 0.84 m
    assert np.tan(b["delta_rad"].to_numpy()) == pytest.approx(np.tan(a["delta_rad"].to_numpy()) / 0.84, rel=1e-9,
                                                               abs=1e-15)
    assert b["psi_dot_rad_s"].to_numpy() == pytest.approx(a["psi_dot_rad_s"].to_numpy() / 0.84, rel=1e-9, abs=1e-15)


def test_branch_free_helpers_match_python_semantics():
    """The kernel's select / vmax / keep (written to avoid masked stores) must be exactly
    Python's ternary, max(a, b) and the value itself, NaN and infinities included."""
    import numba

    @numba.njit
    def helpers(c, a, b):
        return engine.select(c, a, b), engine.vmax(a, b), engine.keep(a)

    values = [0.0, -0.0, 1.5, -2.0, np.inf, -np.inf, np.nan, 5e-324]
    for a in values:
        for b in values:
            for c in (True, False):
                sel, mx, kp = helpers(c, a, b)
                for got, want in ((sel, a if c else b), (mx, max(a, b))):
                    assert (np.isnan(got) and np.isnan(want)) or (got == want and np.signbit(got) == np.signbit(want))
                assert (np.isnan(kp) and np.isnan(a)) or kp == a
