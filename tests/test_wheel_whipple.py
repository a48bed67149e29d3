"""The momentum wheel on the whipple plant (docs/model.md, "The momentum wheel on the
multibody plant") against independent references: the paper plant's wheel in the collapse
limit, the wheel's angular-momentum balance under a known torque history, and the motor
torque at the speed limit against D I_w / (M + I_w) with M and D found by finite
differences of the plant's roll acceleration in the roll torque."""

from __future__ import annotations

import math

import numpy as np
import pytest

from escooter_cli import engine, plants, scenario_from_dict
from escooter_cli.plants import whipple, whipple_plant
from escooter_cli.plants.params import WhipplePlant, parameter_vector
from escooter_cli.simulation import prepare
from escooter_cli.units import RPM

from .conftest import study_dict
from .test_whipple_plant import _one_body_plant_dict, _table, ground_entry  # noqa: F401 (a fixture)

WHEEL = {"type": "momentum_wheel", "inertia": 0.04}


def _roll_row_by_differences(accel, tau=10.0):
    """M [kg m^2] and D [N m] of M theta'' = tau + D from theta'' at tau = 0 and tau (the
    equation is affine in tau: the differences are exact up to rounding)."""
    a0, a1 = accel(0.0), accel(tau)
    m = tau / (a1 - a0)
    return m, a0 * m


@pytest.mark.parametrize("ground_steering", [False, True])
def test_roll_terms_are_the_roll_equation_of_the_plants_acceleration(ground_steering):
    """whipple_plant.roll_terms (one evaluation of the equations) against M and D found from
    two evaluations of its acceleration at different roll torques, at random states of the
    e-scooter (plain Python, no compile); acceleration_from gives acceleration's bits."""
    sc = scenario_from_dict(study_dict("model_form"))
    P = _table(sc.plant, ground_steering=ground_steering)
    rng = np.random.default_rng(3 + ground_steering)
    for _ in range(6):
        th, om = rng.uniform(-0.5, 0.5), rng.normal()
        T, Td, Tdd = rng.uniform(-0.4, 0.4), rng.normal(0, 0.5), rng.normal(0, 2)
        v, vd = rng.uniform(0.5, 6.0), rng.normal()
        c = whipple_plant.coefficients(P, 0, (v, vd, T, Td, Tdd))
        s, k = math.sin(th), math.cos(th)
        p = P[:27, 0]
        s_d, c_d = whipple_plant.handlebar(P, 0, c, s, k, om)[:2]
        pitch = whipple.solve_pitch(s, k, whipple.STEER_SIGN * s_d, c_d, 0.0, p)[0]
        z = (math.tan(0.5 * pitch),)
        terms = whipple_plant.roll_terms(P, 0, c, s, k, om, z)
        m, d = _roll_row_by_differences(lambda tau: whipple_plant.acceleration(P, 0, c, s, k, om, z, tau)[0])
        assert terms[0] == pytest.approx(m, rel=1e-10) and terms[1] == pytest.approx(d, rel=1e-9, abs=1e-9)
        tau = rng.normal(0, 20)
        assert (tau + terms[1]) / terms[0] == pytest.approx(whipple_plant.acceleration(P, 0, c, s, k, om, z, tau)[0],
                                                            rel=1e-11, abs=1e-11)
        a = whipple_plant.acceleration(P, 0, c, s, k, om, z, tau)
        b = whipple_plant.acceleration_from(P, 0, c, s, k, om, z, terms, tau)
        assert a[0] == b[0] and a[1] == b[1] and a[2] == b[2] and a[3] == b[3]
    if ground_steering:
        # the coupling of a handlebar angle given in the ground plane changes the inertia
        # the roll torque meets (it would not without it)
        c = whipple_plant.coefficients(P, 0, (3.0, 0.0, 0.3, 0.0, 0.0))
        plain = _table(sc.plant)
        m_ground = whipple_plant.roll_terms(P, 0, c, math.sin(0.3), math.cos(0.3), 0.0, (0.0,))[0]
        m_held = whipple_plant.roll_terms(plain, 0, c, math.sin(0.3), math.cos(0.3), 0.0, (0.0,))[0]
        assert abs(m_ground / m_held - 1) > 1e-3


# ----------------------------------------------------------------------------- in the engine (compiles)


@pytest.mark.slow
def test_collapsed_whipple_wheel_is_the_paper_plants_wheel(ground_entry):  # noqa: F811
    """The momentum-wheel study (upright: the wheel reaches its speed limit, then the scooter
    falls; lean: the wheel stays below it) on the whipple plant collapsed to the paper's
    one-body equation (steering in the ground plane) against the paper plant: every recorded
    sample of theta, theta', the frame's torque and the wheel's speed, and the time at the
    torque and the speed limit, agree to 1e-9."""
    data = study_dict("momentum_wheel")
    data.pop("uncertainty")
    data["duration"] = 8.0
    paper = prepare(scenario_from_dict(data))
    data["plant"] = _one_body_plant_dict(paper.scenario.scooter.model_dump())
    multi = prepare(scenario_from_dict(data))
    rows = multi.params.copy()
    rows[:, engine.P["plant"]] = plants.code(ground_entry.name)
    slots = np.arange(len(rows))
    a = engine.run_batch(paper.grid, paper.params, slots, 5)
    b = engine.run_batch(multi.grid, rows, slots, 5)
    assert np.array_equal(a.record_len, b.record_len)
    for name in ("theta", "theta_dot", "tau", "wheel_speed"):
        x, y = a.records[..., engine.R[name]], b.records[..., engine.R[name]]
        assert np.max(np.abs(x - y)) <= 1e-9 * (1.0 + np.max(np.abs(x))), name
    S = engine.S
    for name in ("fallen", "torque_limit_time", "wheel_limit_time"):
        np.testing.assert_array_equal(b.summary[:, S[name]], a.summary[:, S[name]], err_msg=name)
    for name in ("fall_time", "wheel_speed_max", "wheel_momentum_peak", "impulse", "energy"):
        np.testing.assert_allclose(b.summary[:, S[name]], a.summary[:, S[name]], rtol=1e-9, err_msg=name)
    upright, lean = a.summary[0], a.summary[1]
    assert upright[S["wheel_limit_time"]] > 0.1 and upright[S["fallen"]] == 1.0     # the case is exercised
    assert lean[S["wheel_limit_time"]] == 0.0 and lean[S["fallen"]] == 0.0


def _scooter_scenario(actuator, *, kp=300.0, kd=80.0, roll_deg=0.0, duration=3.0, h=0.002):
    """The e-scooter of studies/model_form.yaml on a sinusoidal handlebar angle (15 deg, 0.5
    Hz) at 3 +- 0.5 m/s, PD, the given actuator."""
    return scenario_from_dict({
        "duration": duration, "time_step": h, "plant": study_dict("model_form")["plant"],
        "initial": {"roll_deg": roll_deg},
        "inputs": {"speed": {"type": "sinusoid", "mean": 3.0, "amplitude": 0.5, "angular_frequency_rad_s": 1.0,
                             "phase_deg": 0.0},
                   "steering": {"type": "sine", "amplitude_deg": 15.0, "frequency_hz": 0.5}},
        "analysis": {"settle_time": 0.0, "fall_angle_deg": 30.0},
        "controllers": [{"name": "PD", "law": "pd", "kp": kp, "kd": kd, "actuator": actuator}],
    })


def _handlebar(t):
    """The scenario's handlebar angle [rad] and its first two rates at times t [s]."""
    amp, f = math.radians(15.0), 2 * math.pi * 0.5
    return amp * np.sin(f * t), amp * f * np.cos(f * t), -amp * f * f * np.sin(f * t)


def _run(sc):
    prep = prepare(sc)
    out = engine.run_batch(prep.grid, prep.params, np.arange(1), 1)
    n = int(out.record_len[0])
    rec = out.records[0, :n]
    t = np.arange(n) * sc.time_step
    return t, {name: rec[:, engine.R[name]] for name in ("theta", "theta_dot", "tau", "wheel_speed")}, out.summary[0]


@pytest.mark.slow
def test_wheel_angular_momentum_integrates_the_motor_torque():
    """A wheel whose motor is saturated from t = 0 to the fall (PD with a large gain, 1 N m):
    the frame gets -1 N m, the wheel +1 N m, and its angular momentum about the roll axis
    I_w (omega_w + theta') grows as I_w (omega_w0 + theta'_0) + 1 N m t (closed form), at
    every recorded step of the whipple e-scooter's run, whatever theta'' the plant gives."""
    sc = _scooter_scenario({**WHEEL, "torque_max": 1.0, "initial_speed_rpm": 300.0}, kp=3000.0, kd=1.0,
                           roll_deg=5.0)
    t, r, s = _run(sc)
    assert s[engine.S["fallen"]] == 1.0 and len(t) > 100          # falls under the saturated torque
    np.testing.assert_array_equal(r["tau"], -1.0)
    i_w, w0 = 0.04, 300.0 * RPM
    momentum = i_w * (r["wheel_speed"] + r["theta_dot"])
    np.testing.assert_allclose(momentum, i_w * w0 + 1.0 * t, rtol=1e-12, atol=1e-12)
    assert abs(r["theta_dot"][-1]) > 0.5                           # the frame's share is not negligible
    # the summary's impulse on the frame and the wheel's momentum change agree with it
    assert s[engine.S["wheel_momentum_change"]] == pytest.approx(-s[engine.S["impulse"]], rel=1e-10)


@pytest.mark.slow
def test_wheel_at_its_speed_limit_on_the_whipple_plant():
    """A wheel at its speed limit (100 rpm) on the whipple e-scooter: its speed relative to
    the frame stays where it reached the limit, and the frame's torque is
    -D I_w / (M + I_w), with M and D of the whipple roll equation at the recorded state
    found by finite differences of whipple.roll_dynamics in the roll torque (its own
    iterative pitch solve, the handlebar's rates in closed form). The upright loop's M
    instead of M(q) would miss by about 1e-3."""
    w_max = 100.0 * RPM
    sc = _scooter_scenario({**WHEEL, "torque_max": 50.0, "speed_max_rpm": 100.0})
    t, r, s = _run(sc)
    p = parameter_vector(sc.plant, sc.gravity)
    ww = r["wheel_speed"]
    at = (np.abs(ww) >= w_max)[:-1] & (ww[1:] == ww[:-1])           # at the limit and held there
    k = np.nonzero(at)[0]
    assert k.size > 100 and s[engine.S["wheel_limit_time"]] >= k.size * sc.time_step * 0.99
    # held within one step's change of the limit
    assert np.all(np.abs(ww[k]) - w_max < (50.0 / 0.04 + 100.0) * sc.time_step)
    d, dd, ddd = _handlebar(t)
    v, vd = 3.0 + 0.5 * np.sin(t), 0.5 * np.cos(t)
    miss_upright = []
    m0 = whipple.linear_matrices(p)[0][0, 0]          # the upright loop's M (engine's total_inertia)
    for j in k:
        m, dist = _roll_row_by_differences(
            lambda tau: whipple.roll_dynamics(r["theta"][j], r["theta_dot"][j], d[j], dd[j], ddd[j], v[j], vd[j],
                                              tau, 0.0, p)[0])
        assert r["tau"][j] == pytest.approx(-dist * 0.04 / (m + 0.04), rel=1e-7, abs=1e-9)
        miss_upright.append(abs(m0 / m - 1))
    assert max(miss_upright) > 1e-3          # M(q) differs from the upright loop's M here
