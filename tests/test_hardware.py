"""Real hardware: actuators, the momentum wheel's momentum balance, delay, the lean reference."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from escooter_cli import engine, model
from escooter_cli.scenario import scenario_from_dict
from escooter_cli.simulation import simulate

from .conftest import study_dict

DEG = np.pi / 180
S = engine.S


def paper(duration=12.0, **top):
    d = copy.deepcopy(study_dict("paper"))
    d["duration"] = duration
    d["analysis"]["output_interval"] = 0.001
    d.update(top)
    return d


def ctrl(name, law="pd_fl", **kw):
    c = {"name": name, "law": law, "kp": 300.0, "kd": 80.0}
    c.update(kw)
    return c


def theta(r, name):
    ts = r.timeseries
    return ts.loc[ts.controller == name, "theta_rad"].to_numpy()


def test_unlimited_actuators_reproduce_the_ideal_results_exactly():
    d = paper(controllers=[
        ctrl("IDEAL"),
        ctrl("WHEEL", actuator={"type": "momentum_wheel", "inertia": 0.04}),             # no torque, no speed limit
        ctrl("SAT", actuator={"type": "saturated", "torque_max": 1e9}),                  # never reached
        ctrl("WHEEL_PD", law="pd", actuator={"type": "momentum_wheel", "inertia": 0.02}),
        ctrl("PD", law="pd"),
    ])
    r = simulate(scenario_from_dict(d))
    assert np.array_equal(theta(r, "WHEEL"), theta(r, "IDEAL"))
    assert np.array_equal(theta(r, "SAT"), theta(r, "IDEAL"))
    assert np.array_equal(theta(r, "WHEEL_PD"), theta(r, "PD"))
    s = r.summary.set_index("controller")
    for col in ("theta_max_rad", "theta_dot_max_rad_s", "tau_peak_Nm", "tau_rms_Nm"):
        assert s.loc["WHEEL", col] == s.loc["IDEAL", col]
    b = r.bounds.set_index(["controller", "quantity", "family", "supremum"])
    assert b.loc[("WHEEL", "theta", "paper", "a_posteriori"), "assumptions"] == "met"  # no limit was reached


def test_wheel_angular_momentum_balance():
    """The impulse the frame receives equals minus the change of the wheel's momentum.

    No limit is reached here, so the torque is smooth and the trapezoidal rule on the
    recorded torque is an independent second-order check of the impulse.
    """
    wheel = {"type": "momentum_wheel", "inertia": 0.04}
    d = paper(duration=10.0, controllers=[ctrl("W", actuator=wheel)])
    r = simulate(scenario_from_dict(d))
    s = r.batch.summary[0]
    impulse, dh = s[S["impulse"]], s[S["wheel_momentum_change"]]
    assert abs(impulse) > 1.0  # a real test: the wheel did work
    assert impulse == pytest.approx(-dh, rel=1e-10)
    ts = r.timeseries
    # independent check: Simpson's rule (fourth order) on the 1 ms torque record
    from scipy.integrate import simpson

    assert simpson(ts["tau_Nm"], x=ts["time_s"]) == pytest.approx(impulse, rel=1e-8)
    h_w = 0.04 * (ts["theta_dot_rad_s"] + ts["wheel_speed_rpm"] * 2 * np.pi / 60)
    assert h_w.iloc[-1] - h_w.iloc[0] == pytest.approx(dh, rel=1e-9)


def test_wheel_respects_its_limits_and_the_bounds_say_so():
    wheel = {"type": "momentum_wheel", "inertia": 0.04, "torque_max": 20.0, "speed_max_rpm": 3000.0}
    d = paper(duration=12.0, controllers=[ctrl("W", actuator=wheel)])
    d["analysis"]["fall_angle_deg"] = 30.0
    r = simulate(scenario_from_dict(d))
    ts = r.timeseries
    assert ts["tau_Nm"].abs().max() <= 20.0 + 1e-12
    assert ts["wheel_speed_rpm"].abs().max() <= 3000.0 * (1 + 1e-3)  # RK4 overshoot at the switch, no more
    s = r.summary.iloc[0]
    assert s["wheel_limit_time_s"] > 0 and s["torque_limit_time_s"] > 0
    b = r.bounds
    assert (~b["assumptions_met"]).all() and not b["guarantee"].any()
    assert b["assumptions"].str.contains("wheel at its speed limit").all()


def _lag_reference(torque_max, tc=0.03):
    m, h, rr, g = 14.0, 0.34, 0.63, 9.81
    M, G = model.total_roll_inertia(0.54, m, h), model.gravity_torque(m, h, g)
    psid, psidd = 3.0 / 8.0, 0.0

    def f(t, y):
        th, om, ta = y
        cmd = np.clip(model.pd_torque(th, om, 300.0, 80.0), -torque_max, torque_max)
        C = model.centrifugal_torque(m, h, rr, psid, psidd, 3.0, np.sin(th), 1.0)
        return [om, model.roll_acceleration(np.cos(th), np.sin(th), ta, M, C, G), (cmd - ta) / tc]

    t = np.arange(0, 3.0 + 1e-9, 0.01)
    return solve_ivp(f, (0, 3.0), [12 * DEG, 0.0, 0.0], t_eval=t, rtol=1e-12, atol=1e-14, max_step=1e-3)


@pytest.mark.slow
@pytest.mark.parametrize("torque_max,tol", [(1e9, 1e-8), (40.0, 1e-6)])
def test_lag_and_saturation_against_an_independent_integration(torque_max, tol):
    """PD through a first-order lag (30 ms) of its command, limited or not, against solve_ivp
    on (theta, theta_dot, tau). Unlimited, everything is smooth and RK4 is accurate to 1e-8 rad;
    the limit's kinks cost accuracy (RK4 assumes a smooth right-hand side)."""
    d = {"duration": 3.0, "initial": {"roll_deg": 12.0},
         "inputs": {"path": {"type": "circle", "radius": 8.0}, "speed": {"type": "constant", "speed": 3.0}},
         "analysis": {"output_interval": 0.01, "settle_time": 0.0},
         "controllers": [ctrl("L", law="pd", actuator={"type": "lag", "time_constant": 0.03,
                                                      "torque_max": torque_max})]}
    r = simulate(scenario_from_dict(d))
    ref = _lag_reference(torque_max)
    assert np.max(np.abs(theta(r, "L") - ref.y[0])) < tol
    tau = r.timeseries["tau_Nm"].to_numpy()
    assert np.max(np.abs(tau)) <= min(torque_max, 1e9)
    if torque_max < 1e9:
        assert r.summary.iloc[0]["torque_limit_time_s"] > 0  # the command was limited


def critical_delay(M, kp, kd, k_gravity):
    """Smallest delay making M s^2 - k_g + (K_d s + K_p) e^{-s tau} = 0 have a root on the imaginary axis."""
    w = brentq(lambda w: (M * w * w + k_gravity) ** 2 - (kp * kp + (kd * w) ** 2), 1e-3, 1e3)
    return np.arctan2(kd * w, kp) / w


def test_a_destabilising_delay_destabilises_the_simulation():
    M, G = model.total_roll_inertia(0.54, 14.0, 0.34), model.gravity_torque(14.0, 0.34, 9.81)
    tau_c = critical_delay(M, 300.0, 80.0, G)
    assert 0.02 < tau_c < 0.06
    h = 0.001
    below = round(0.7 * tau_c / h) * h
    above = round(1.3 * tau_c / h) * h
    d = {"duration": 8.0, "time_step": h, "initial": {"roll_deg": 2.0},
         "inputs": {"path": {"type": "straight"}, "speed": {"type": "constant", "speed": 3.0}},
         "analysis": {"fall_angle_deg": 60.0, "settle_time": 4.0},
         "controllers": [ctrl("SHORT", law="pd", delay=below), ctrl("LONG", law="pd", delay=above)]}
    r = simulate(scenario_from_dict(d)).summary.set_index("controller")
    assert not r.loc["SHORT", "fallen"] and r.loc["SHORT", "theta_max_rad"] < 1e-3
    assert r.loc["LONG", "fallen"]


def test_lean_reference_brings_the_steady_torque_to_zero():
    d = {"duration": 12.0, "initial": {"roll_deg": 0.0},
         "inputs": {"path": {"type": "circle", "radius": 8.0}, "speed": {"type": "constant", "speed": 4.0}},
         "analysis": {"output_interval": 0.01, "settle_time": 0.0},
         "controllers": [ctrl("UP"), ctrl("LEAN", reference="lean"), ctrl("LEAN_PD", law="pd", reference="lean")]}
    r = simulate(scenario_from_dict(d))
    ts = r.timeseries
    late = ts[ts.time_s > 10.0]
    up = late[late.controller == "UP"]["tau_Nm"].abs().min()
    assert up > 5.0  # upright: the actuator carries the centrifugal torque
    for name in ("LEAN", "LEAN_PD"):
        tau = late[late.controller == name]["tau_Nm"].abs().max()
        assert tau < 1e-9, (name, tau)
        th = late[late.controller == name]["theta_rad"].iloc[-1]
        # the scooter leans where C(theta) cos theta + G sin theta = 0 (docs/model.md, section 6), inward
        # (theta < 0), with C = m h psi_dot (v + h psi_dot sin theta) on a steady turn (psi_ddot = 0), written
        # out here rather than taken from the model module under test
        m, h, g, v = 14.0, 0.34, 9.81, 4.0
        psid = v / 8.0
        f = lambda x: m * h * psid * (v + h * psid * np.sin(x)) * np.cos(x) + m * g * h * np.sin(x)  # noqa: E731
        assert th == pytest.approx(brentq(f, -1.0, 0.0, xtol=1e-14), abs=1e-9)
        # the point mass's lean, tan theta = -v psi_dot / g, leaves out h psi_dot^2 sin theta: 1.6e-3 rad here
        assert th == pytest.approx(-np.arctan(v * psid / g), abs=2e-3)
    b = r.bounds
    lean = b[b.controller == "LEAN"]
    assert (lean.loc[lean.family == "tight", "verdict"].str.startswith("not available")).all()
    assert not lean["violated"].fillna(False).any()
