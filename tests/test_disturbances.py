"""The route's disturbances (docs/model.md, section 5.7): a curb's impulse, a crosswind gust
and road camber, each against a closed form, and the bounds with them.

Closed forms are independent of the engine: the linearised loop's response to a known
torque by quadrature of its impulse response, the gust's torque integral through the
loop's static gain, the camber's equilibrium by root finding.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy import integrate, optimize

from escooter_cli import bounds as bnd
from escooter_cli import engine, scenario_from_dict, simulate
from escooter_cli.errors import ScenarioError
from escooter_cli.params import build_params
from escooter_cli.simulation import bound_inputs, prepare

from .conftest import assert_bounds_hold

DEG = np.pi / 180
# the paper's scooter (docs/model.md, section 4)
M_TOT = 0.54 + 14.0 * 0.34**2        # M = I + m h^2 [kg m^2]
G_TORQUE = 14.0 * 9.81 * 0.34        # G = m g h [N m]


def straight(disturbances, controllers=None, duration=3.0, **extra):
    """A straight run at constant speed (C = 0), upright at rest, recorded every step."""
    return {"duration": duration, "time_step": 0.001, "initial": {"roll_deg": 0.0},
            "inputs": {"path": {"type": "straight"}, "speed": {"type": "constant", "speed": 3.0}},
            "analysis": {"output_interval": 0.001, "settle_time": 0.0},
            "disturbances": disturbances,
            "controllers": controllers or [{"name": "PD", "law": "pd", "kp": 300.0, "kd": 10.0}], **extra}


def theta_of(result, name="PD"):
    ts = result.timeseries[result.timeseries.controller == name]
    return ts.time_s.to_numpy(), ts.theta_rad.to_numpy()


def linear_response(torque, t, kp, kd, support):
    """theta(t) of M theta'' + K_d theta' + (K_p - G) theta = torque(t) from rest, by
    quadrature of the impulse response over the torque's support [a, b]."""
    k = kp - G_TORQUE
    lam = np.roots([M_TOT, kd, k])

    def h(s):   # impulse response of 1 / (M s^2 + K_d s + k), underdamped
        wd = abs(lam[0].imag)
        return np.where(s > 0, np.exp(lam[0].real * s) * np.sin(wd * s) / (M_TOT * wd), 0.0)

    a, b = support
    return np.array([integrate.quad(lambda s: h(ti - s) * torque(s), a, min(b, ti), limit=200, epsabs=1e-14)[0]
                     if ti > a else 0.0 for ti in t])


def test_impulse_is_a_damped_oscillation_of_the_linearised_loop():
    """A small curb impulse J: theta(t) is the convolution of the half-sine pulse with the
    loop's impulse response, and (the pulse being short) close to J h(t - t0), the
    damped oscillator J e^(-zeta w t) sin(w_d t) / (M w_d)."""
    J, t0, T = 1e-3, 0.5, 0.02
    res = simulate(scenario_from_dict(straight({"impulse": J, "impulse_time": t0, "impulse_duration": T})))
    t, th = theta_of(res)
    peak = np.pi * J / (2 * T)
    ref = linear_response(lambda s: peak * np.sin(np.pi * (s - t0) / T), t[::20], 300.0, 10.0, (t0, t0 + T))
    scale = np.abs(ref).max()
    # theta ~ 1e-4 rad: the neglected sin(theta) - theta is ~1e-9 of theta
    assert np.abs(th[::20] - ref).max() < 1e-6 * scale
    assert th[t < t0].max() == 0.0 and th[t < t0].min() == 0.0
    # the damped oscillator of the ideal impulse, J h(t - t0 - T/2): a pulse of 20 ms is short
    lam = np.roots([M_TOT, 10.0, 300.0 - G_TORQUE])[0]
    late = t > t0 + T
    tau = t[late] - t0 - T / 2
    osc = J * np.exp(lam.real * tau) * np.sin(abs(lam.imag) * tau) / (M_TOT * abs(lam.imag))
    assert np.abs(th[late] - osc).max() < 0.01 * scale
    # positive J pushes theta up first
    assert th[np.argmax(np.abs(th))] > 0


def test_gust_response_and_its_torque_integral():
    """A gust F (1 - cos) at height h: theta(t) is the linear loop's response to
    F(t) h cos(theta) ~ F(t) h, and over a long run the loop's static gain turns the
    torque's integral F h T / 2 into the integral of theta: int theta dt = F h T / (2 K_eff)."""
    F, hg, t0, T = 0.02, 0.8, 0.5, 1.0   # theta ~ 6e-5 rad: cos(theta) = 1 to 2e-9
    kp, kd = 300.0, 40.0
    ctrl = [{"name": "PD", "law": "pd", "kp": kp, "kd": kd}]
    res = simulate(scenario_from_dict(straight({"gust_force": F, "gust_height": hg, "gust_start": t0,
                                                "gust_duration": T}, ctrl, duration=8.0)))
    t, th = theta_of(res)

    def torque(s):
        return 0.5 * F * hg * (1 - np.cos(2 * np.pi * (s - t0) / T))

    ref = linear_response(torque, t[::50], kp, kd, (t0, t0 + T))
    assert np.abs(th[::50] - ref).max() < 1e-6 * np.abs(ref).max()
    area = integrate.trapezoid(th, t)
    expected = F * hg * T / 2 / (kp - G_TORQUE)
    assert area == pytest.approx(expected, rel=1e-5)
    # a force to the right of the heading leans the scooter to the right (theta > 0)
    assert th[np.argmax(np.abs(th))] > 0


@pytest.mark.parametrize("beta_deg", [3.0, -5.0])
def test_camber_equilibrium(beta_deg):
    """On a cross-slope beta the plant's gravity acts on theta - beta: PD settles where
    K_p theta* = G sin(theta* - beta), FL-PD with exact estimates where
    K_p theta* + G sin theta* = G sin(theta* - beta) (it cancels gravity at the angle it
    measures); both found by brentq."""
    beta = beta_deg * DEG
    ctrls = [{"name": "PD", "law": "pd", "kp": 300.0, "kd": 80.0},
             {"name": "PDFL", "law": "pd_fl", "kp": 300.0, "kd": 80.0}]
    res = simulate(scenario_from_dict(straight({"camber_deg": beta_deg}, ctrls, duration=12.0)))
    for name, f in (("PD", lambda x: -300.0 * x + G_TORQUE * np.sin(x - beta)),
                    ("PDFL", lambda x: -300.0 * x - G_TORQUE * np.sin(x) + G_TORQUE * np.sin(x - beta))):
        star = optimize.brentq(f, -0.5, 0.5, xtol=1e-15)
        _, th = theta_of(res, name)
        assert th[-1] == pytest.approx(star, rel=1e-9, abs=1e-13)
        assert np.sign(star) == -np.sign(beta)


def test_camber_bounds_hold_and_need_their_terms():
    """On a straight cambered road the disturbances are PD's G sin(theta - beta) and
    FL-PD's G (sin(theta - beta) - sin theta): the L1 and tight bounds hold, and each
    fails without the camber's term (FL-PD's L1 without G 2 sin(beta/2), PD's tight
    bound without |G~| 2 sin(beta/2)), because the equilibrium theta* lies outside."""
    beta_deg = 3.0
    sc = scenario_from_dict(straight({"camber_deg": beta_deg}, [
        {"name": "PD", "law": "pd", "kp": 300.0, "kd": 80.0},
        {"name": "PDFL", "law": "pd_fl", "kp": 300.0, "kd": 80.0}], duration=6.0))
    prep = prepare(sc)
    term = G_TORQUE * 2 * np.sin(0.5 * beta_deg * DEG)
    for ctrl, field, family in ((sc.controllers[0], "w", "tight"), (sc.controllers[1], "u", "l1")):
        rows = build_params(sc, ctrl, True, 1)
        batch, res = _bounds(rows, prep.grid)
        assert_bounds_hold(res, ctrl.name)
        inp = bound_inputs(rows, batch.summary)
        bare = dataclasses.replace(inp, **{f"{field}_post": getattr(inp, f"{field}_post") - term,
                                           f"{field}_prior": getattr(inp, f"{field}_prior") - term})
        out = bnd.evaluate(bare)
        assert out[("theta", family, "a_posteriori")]["violated"].all(), ctrl.name
        assert out[("theta", family, "a_priori")]["violated"].all(), ctrl.name


def test_wheel_at_its_speed_limit_feels_the_disturbances():
    """A momentum wheel at its speed limit may only slow down: the frame then gets
    tau = -D I_w / (M + I_w) with D every torque on it besides the actuator's, here
    G sin(theta - beta) + F(t) h cos(theta - beta) on a cambered straight road in a gust
    (docs/model.md, section 7). Checked on every recorded step at the limit, gust included."""
    beta, Iw, F, hg = 3.0 * DEG, 0.04, 20.0, 0.8
    ctrl = [{"name": "W", "law": "pd", "kp": 300.0, "kd": 80.0,
             "actuator": {"type": "momentum_wheel", "inertia": Iw, "torque_max": 50.0, "speed_max_rpm": 300.0}}]
    res = simulate(scenario_from_dict(straight({"camber_deg": 3.0, "gust_force": F, "gust_height": hg,
                                                "gust_start": 1.0, "gust_duration": 1.0}, ctrl)))
    ts = res.timeseries
    t, th, tau = ts.time_s.to_numpy(), ts.theta_rad.to_numpy(), ts.tau_Nm.to_numpy()
    s = np.clip(t - 1.0, 0.0, 1.0)
    gust = np.where((t >= 1.0) & (t <= 2.0), 0.5 * F * hg * (1 - np.cos(2 * np.pi * s)), 0.0)
    frame = G_TORQUE * np.sin(th - beta) + gust * np.cos(th - beta)
    at_limit = np.abs(ts.wheel_speed_rpm.to_numpy()) >= 300.0 * (1 - 1e-12)
    assert at_limit.sum() > 500 and (at_limit & (gust > 0)).sum() > 200
    np.testing.assert_allclose(tau[at_limit], -frame[at_limit] * Iw / (M_TOT + Iw), rtol=0, atol=1e-12)


def test_no_disturbance_changes_nothing_in_a_disturbed_batch():
    """A run without disturbances gets the same bits in a batch whose other run meets them
    (the DISTURB feature compiled in but unused by it)."""
    sc = scenario_from_dict(straight({"impulse": 0.5, "impulse_time": 0.2, "camber_deg": 2.0,
                                      "gust_force": 10.0, "gust_start": 0.1}, duration=1.0))
    plain = scenario_from_dict(straight(None, duration=1.0))
    prep = prepare(sc)
    rows = np.vstack([build_params(plain, plain.controllers[0], True, 1), build_params(sc, sc.controllers[0], True, 1)])
    grid = prep.grid
    both = engine.run_batch(grid, rows)
    alone = engine.run_batch(grid, rows[:1])
    assert engine.features(rows, False)["DISTURB"] and not engine.features(rows[:1], False)["DISTURB"]
    np.testing.assert_array_equal(both.summary[0], alone.summary[0])
    assert both.summary[1, engine.S["theta_max_all"]] != alone.summary[0, engine.S["theta_max_all"]]


def _bounds(rows, grid, strip=False):
    """Every bound of the runs in rows, and measured <= bound on every run; strip: with the
    route's disturbances taken out of the suprema (a bound that ignores them)."""
    batch = engine.run_batch(grid, rows)
    inp = bound_inputs(rows, batch.summary)
    if strip:
        route = engine.disturbance_sup(rows)
        inp = dataclasses.replace(inp, u_post=inp.u_post - route, u_prior=inp.u_prior - route,
                                  w_post=inp.w_post - route, w_prior=inp.w_prior - route)
    return batch, bnd.evaluate(inp)


def test_monte_carlo_bounds_hold_with_disturbances_and_fail_without_them():
    """Sampled impulses, gusts and cross-slopes on the paper's lemniscate: the L1 and tight
    bounds (a posteriori and a priori) hold on every run; the same bounds without the
    disturbances' suprema are violated on some runs (so this test can fail)."""
    d = {"duration": 6.0, "time_step": 0.002, "initial": {"roll_deg": 0.0},
         "inputs": {"path": {"type": "lemniscate", "a": 15.0},
                    "speed": {"type": "sinusoid", "mean": 2.5, "amplitude": 2.5, "angular_frequency_rad_s": 0.5,
                              "phase_deg": 270.0}},
         "analysis": {"settle_time": 0.0},
         "disturbances": {"impulse": 1.0, "impulse_time": 2.0, "impulse_duration": 0.05,
                          "gust_force": 40.0, "gust_height": 0.8, "gust_start": 3.0, "gust_duration": 1.0,
                          "camber_deg": 2.0},
         "controllers": [{"name": "PD", "law": "pd", "kp": 300.0, "kd": 80.0},
                         {"name": "PDFLU", "law": "pd_fl", "kp": 300.0, "kd": 80.0,
                          "estimates": {"mass": 11.2, "com_height": 0.27, "com_distance": 0.5},
                          "measurement": {"speed_scale": 0.8}}]}
    sc = scenario_from_dict(d)
    prep = prepare(sc)
    rng = np.random.default_rng(3)
    n = 48
    values = {"disturbances.impulse": rng.uniform(-3.0, 3.0, n),
              "disturbances.impulse_time": rng.uniform(0.5, 5.0, n),
              "disturbances.gust_force": rng.uniform(-60.0, 60.0, n),
              "disturbances.gust_start": rng.uniform(0.0, 5.0, n),
              "disturbances.camber_deg": rng.uniform(-4.0, 4.0, n)}
    stripped_violations = 0
    for ctrl in sc.controllers:
        rows = build_params(sc, ctrl, True, n, values)
        batch, res = _bounds(rows, prep.grid)
        assert not batch.summary[:, engine.S["fallen"]].any()
        assert_bounds_hold(res, ctrl.name)
        _, bare = _bounds(rows, prep.grid, strip=True)
        stripped_violations += sum(int(bare[(q, fam, "a_posteriori")]["violated"].sum())
                                   for q in bnd.QUANTITIES for fam in ("l1", "tight"))
    assert stripped_violations > 0


def test_disturbance_keys_are_sampled_in_monte_carlo():
    """disturbances.* keys are scenario keys the uncertainty section samples; runs.csv
    names them with their units."""
    from escooter_cli.montecarlo import run_montecarlo

    d = straight({"impulse": 1.0, "impulse_time": 0.3, "impulse_duration": 0.02}, duration=1.0)
    d["uncertainty"] = {"runs": 6, "seed": 1, "reservoir": 0, "parameters": {
        "disturbances.impulse": {"distribution": "uniform", "low": 0.5, "high": 2.0},
        "disturbances.camber_deg": {"distribution": "uniform", "low": -2.0, "high": 2.0}}}
    res = run_montecarlo(scenario_from_dict(d), runs=6, seed=1)
    runs = res.runs
    assert "disturbances.impulse_Nms" in runs.columns and "disturbances.camber_deg" in runs.columns
    assert runs["disturbances.impulse_Nms"].between(0.5, 2.0).all()
    assert runs["disturbances.impulse_Nms"].nunique() == 6
    judged = runs.filter(regex="_(l1|tight)_.*_violated$")
    # the L1 bounds exist on every run; a tight bound may have no fixed point (then NA)
    assert judged.shape[1] == 8 and judged.filter(like="_l1_").notna().all().all()
    assert not judged.fillna(False).astype(bool).to_numpy().any()


def test_whipple_refuses_gust_and_camber():
    d = straight({"camber_deg": 1.0, "gust_force": 5.0}, duration=1.0)
    d["plant"] = {"type": "whipple"}
    with pytest.raises((ScenarioError, ValueError)) as err:
        scenario_from_dict(d)
    msg = str(err.value)
    assert "disturbances.camber_deg" in msg and "disturbances.gust_force" in msg and "whipple" in msg


def test_impulse_must_span_four_steps():
    with pytest.raises((ScenarioError, ValueError)) as err:
        scenario_from_dict(straight({"impulse": 1.0, "impulse_duration": 0.002}, duration=1.0))
    assert "disturbances.impulse_duration 0.002 s must span at least 4 time steps" in str(err.value)


def test_disturbance_sup_closed_form():
    """sup |d_route|: pi J / (2 T) for the pulse, F h for the gust; they add only where
    their intervals overlap."""
    cols = np.zeros((2, engine.N_PARAMS))
    for name, v in (("impulse", -2.0), ("impulse_duration", 0.04), ("gust_force", 30.0), ("gust_height", 0.5),
                    ("gust_duration", 1.0)):
        cols[:, engine.P[name]] = v
    cols[:, engine.P["gust_start"]] = (1.0, 3.0)
    cols[:, engine.P["impulse_time"]] = 1.5
    np.testing.assert_allclose(engine.disturbance_sup(cols), [np.pi * 2.0 / 0.08 + 15.0, np.pi * 2.0 / 0.08],
                               rtol=1e-15)
