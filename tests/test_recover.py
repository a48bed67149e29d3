"""The largest recoverable lean against closed forms: the unlimited PD, the saturated
inverted pendulum linearised, and the energy argument for the nonlinear pendulum.

References (derived in escooter_cli/recover.py and here):

* PD, tau = -K_p theta - K_d theta_dot, on M theta'' = G sin theta + tau with K_p > G: the
  energy E = M theta_dot^2 / 2 + V(theta), V = K_p theta^2 / 2 - G (1 - cos theta), has
  dE/dt = -K_d theta_dot^2 <= 0 and V' = K_p theta - G sin theta > 0 for theta > 0, so from rest
  |theta| never exceeds |theta_0|: every lean short of (and at) the fall angle recovers.
* |tau| <= tau_max on M theta'' = G theta + tau (linearised): the unstable mode z = theta_dot +
  a theta, a = sqrt(G/M), obeys z' = a z + tau / M, so no torque can bring it back once
  |z| >= tau_max / (M a): recoverable iff |theta_dot_0 + a theta_0| < tau_max / sqrt(M G); from
  rest iff |theta_0| < tau_max / G, from upright iff |theta_dot_0| < tau_max / sqrt(M G).
* Nonlinear, with the full push-back torque: M theta_dot^2 / 2 + G cos theta + tau_max theta
  is conserved, so a state moving outward stops short of the saturated equilibrium theta*
  (G sin theta* = tau_max) iff M theta_dot_0^2 / 2 < G (cos theta* - cos theta_0) +
  tau_max (theta* - theta_0); from rest iff G sin theta_0 < tau_max.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.optimize import brentq

from escooter_cli import model
from escooter_cli.recover import recoverable_region
from escooter_cli.scenario import scenario_from_dict
from escooter_cli.simulation import simulate

from .conftest import write_yaml

DEG = math.pi / 180
M = model.total_roll_inertia(0.54, 14.0, 0.34)
G = model.gravity_torque(14.0, 0.34, 9.81)
A = math.sqrt(G / M)


def scenario(controllers, fall=90.0, duration=6.0, **top):
    d = {"duration": duration, "inputs": {"path": {"type": "lemniscate", "a": 15.0}, "speed": {"type": "sinusoid"}},
         "analysis": {"fall_angle_deg": fall}, "controllers": controllers}
    d.update(top)
    return scenario_from_dict(d)


def pd(name="PD", kp=300.0, kd=80.0, **kw):
    return {"name": name, "law": "pd", "kp": kp, "kd": kd, **kw}


def saturated(name, tmax, **kw):
    return pd(name, actuator={"type": "saturated", "torque_max": tmax}, **kw)


@pytest.mark.parametrize("fall", [90.0, 60.0])
def test_an_unlimited_stable_loop_recovers_from_every_lean_up_to_the_fall_angle(fall):
    sc = scenario([pd("PD"), pd("WEAKPD", kp=60.0, kd=20.0),
                   {"name": "FLU", "law": "pd_fl", "kp": 300.0, "kd": 80.0, "estimates": {"mass": 11.2}},
                   pd("UNSTABLE", kp=30.0)], fall=fall)
    r = recoverable_region(sc, resolution_deg=0.5, directions=4, max_rate_deg_s=100.0)
    s = r.summary.set_index("controller")
    for name in ("PD", "WEAKPD", "FLU"):
        assert s.loc[name, "lean_censored_pos"] and s.loc[name, "lean_censored_neg"]
        assert s.loc[name, "largest_recoverable_lean_deg"] == fall
    assert not s.loc["UNSTABLE", "upright_stable"]
    assert s.loc["UNSTABLE", "largest_recoverable_lean_deg"] < 0.5  # K_p < G: any lean falls
    # and a start at the fall angle indeed stays below it and settles (a separate run)
    one = scenario([pd("WEAKPD", kp=60.0, kd=20.0)], fall=fall, duration=25.0, initial={"roll_deg": fall - 1e-6},
                   inputs={"steering": {"type": "constant", "angle_deg": 0.0}, "speed": {"type": "sinusoid"}},
                   analysis={"fall_angle_deg": fall, "settle_time": 12.0})
    res = simulate(one).summary.iloc[0]
    assert not res["fallen"] and res["theta_max_deg"] < 0.5


def test_a_saturated_pd_against_the_linearised_closed_form():
    """tau_max = G x 2 deg (in rad): linearised, a lean from rest recovers iff it is below 2 deg,
    a push from upright iff below a x 2 deg = 9.30 deg/s; sin theta = theta within 4e-4 deg here."""
    theta_lim = 2.0 * DEG
    tmax = G * theta_lim
    res = 0.005
    r = recoverable_region(scenario([saturated("SAT", tmax)], fall=30.0, duration=8.0), resolution_deg=res,
                           directions=4, max_rate_deg_s=60.0)
    s = r.summary.iloc[0]
    lin_err = (math.asin(tmax / G) - theta_lim) / DEG
    assert 0 < lin_err < 5e-4
    for side in ("pos", "neg"):
        ok, bad = s[f"lean_ok_{side}_deg"], s[f"lean_fail_{side}_deg"]
        assert bad - ok <= res
        assert ok - 1e-9 <= 2.0 + lin_err and bad + 1e-9 >= 2.0
        rate_lim = A * theta_lim / DEG  # deg/s
        ok_r, bad_r = s[f"rate_ok_{side}_deg_s"], s[f"rate_fail_{side}_deg_s"]
        assert bad_r - ok_r <= res * A * (1 + 1e-12)
        assert ok_r <= rate_lim * (1 + 1e-3) and bad_r >= rate_lim * (1 - 1e-3)
    assert s["lean_limit_linear_deg"] == pytest.approx(2.0, rel=1e-12)


def energy_radius(phi, tmax):
    """The radius along the ray phi (theta_0 = r cos phi, theta_dot_0 = a r sin phi, r in deg)
    where M theta_dot_0^2 / 2 = G (cos theta* - cos theta_0) + tau_max (theta* - theta_0)."""
    ts = math.asin(tmax / G)
    if math.sin(phi) == 0.0:  # from rest: the curve touches the axis at theta* itself
        return ts / DEG

    def gap(r):
        th, om = r * math.cos(phi) * DEG, A * r * math.sin(phi) * DEG
        return 0.5 * M * om * om - (G * (math.cos(ts) - math.cos(th)) + tmax * (ts - th))

    return brentq(gap, 1e-9, ts / DEG / max(math.cos(phi), 1e-3) * 1.0000001 if math.cos(phi) > 0.2 else 200.0,
                  xtol=1e-13)


@pytest.mark.slow
def test_the_nonlinear_boundary_is_the_energy_curve_for_outward_states():
    """A saturated PD recovers exactly the outward-moving states (theta_0 >= 0, theta_dot_0 >= 0)
    that the full push-back torque can stop short of theta*: the energy curve lies in every
    ray's bracket, at 20 N m (theta* = 25.36 deg) where sin theta is far from theta."""
    tmax = 20.0
    res = 0.02
    r = recoverable_region(scenario([saturated("SAT", tmax)], fall=60.0, duration=10.0), resolution_deg=res,
                           directions=16, max_rate_deg_s=400.0)
    b = r.boundary.set_index("direction_deg")
    assert r.summary.iloc[0]["lean_limit_nonlinear_deg"] == pytest.approx(math.asin(tmax / G) / DEG, rel=1e-12)
    for deg in (0.0, 22.5, 45.0, 67.5, 90.0, 180.0, 202.5, 247.5, 270.0):
        row = b.loc[deg]
        want = energy_radius(math.radians(deg % 180.0), tmax)
        assert not row["censored"] and row["interior_ok"]
        assert row["radius_fail_deg"] - row["radius_ok_deg"] <= res
        assert row["radius_ok_deg"] - 1e-9 <= want <= row["radius_fail_deg"] + 1e-9, deg


def test_the_bracket_ends_are_what_single_runs_do():
    """The lean that the bisection found recovering does so as a simulation of its own (the
    scenario's initial roll), the one that did not falls."""
    res = 0.05
    sc = scenario([saturated("SAT", 20.0)], fall=45.0, duration=6.0)
    r = recoverable_region(sc, resolution_deg=res, directions=4, max_rate_deg_s=200.0)
    s = r.summary.iloc[0]
    assert s["lean_fail_pos_deg"] - s["lean_ok_pos_deg"] <= res
    straight = {"steering": {"type": "constant", "angle_deg": 0.0}, "speed": {"type": "sinusoid"}}
    for lean, recovers in ((s["lean_ok_pos_deg"], True), (s["lean_fail_pos_deg"], False)):
        one = scenario([saturated("SAT", 20.0)], fall=45.0, duration=6.0, initial={"roll_deg": float(lean)},
                       inputs=straight, analysis={"fall_angle_deg": 45.0, "settle_time": 3.0})
        row = simulate(one).summary.iloc[0]
        assert (not row["fallen"] and row["theta_max_deg"] <= 0.5) == recovers
        assert row["fallen"] == (not recovers)


def test_recover_command_writes_its_outputs(tmp_path, cli):
    src = write_yaml(tmp_path / "s.yaml", {
        "duration": 4.0, "inputs": {"path": {"type": "straight"}, "speed": {"type": "constant", "speed": 2.0}},
        "analysis": {"fall_angle_deg": 40.0}, "controllers": [saturated("SAT", 20.0), pd("PD")]})
    out = tmp_path / "rec"
    res = cli("recover", src, "--out", out, "--directions", "8", "--resolution-deg", "0.5", "--workers", "1")
    assert res.exit_code == 0, res.output
    assert "SAT: recovers from rest from a lean of +25" in " ".join(res.output.split())
    man = json.loads((out / "manifest.json").read_text())
    assert man["kind"] == "recover" and man["controllers"] == ["SAT", "PD"] and man["directions"] == 8
    assert {"recover.csv", "recover_summary.csv", "recover.png", "recover_notes.txt",
            "scenario.resolved.yaml"} <= set(man["files"])


@pytest.mark.parametrize("args, where", [
    (("--directions", "6"), "--directions"), (("--resolution-deg", "0"), "--resolution-deg"),
    (("--controller", "NOPE"), "--controller"), (("--tolerance-deg", "-1"), "--tolerance-deg"),
    (("--duration", "0"), "--duration"),
])
def test_recover_refuses_bad_options_in_one_line(tmp_path, runner, args, where):
    from escooter_cli.cli import app

    src = write_yaml(tmp_path / "s.yaml", {
        "duration": 2.0, "inputs": {"path": {"type": "straight"}, "speed": {"type": "constant", "speed": 2.0}},
        "controllers": [pd("PD")]})
    out = tmp_path / "rec"
    res = runner.invoke(app, ["recover", str(src), "--out", str(out), *args])
    assert res.exit_code == 2
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and where in lines[0] and "Traceback" not in res.output
    assert not out.exists()


def test_a_wheel_motor_reports_its_peak_torque_and_the_lean_no_controller_can_exceed():
    """A momentum wheel with a motor: the limit is the motor's peak (stall torque x scale), so
    torque_max_Nm and asin(tau_max / G) come from it rather than an unlimited actuator."""
    wheel = {"type": "momentum_wheel", "inertia": 0.04,
             "motor": {"stall_torque": 10.0, "no_load_speed_rpm": 3000.0, "scale": 2.0}}
    r = recoverable_region(scenario([pd("W", actuator=wheel)], fall=30.0, duration=2.0), resolution_deg=2.0,
                           directions=4, max_rate_deg_s=50.0)
    s = r.summary.set_index("controller").loc["W"]
    assert s["torque_max_Nm"] == 20.0
    assert s["lean_limit_nonlinear_deg"] == pytest.approx(math.asin(20.0 / G) / DEG, rel=1e-12)
