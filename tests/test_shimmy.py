"""Handlebar shimmy (docs/model.md, section 5.7): a sinusoid added to the plant's steering.

Each piece against something independent: the steering's tangent and its derivatives
against sympy's differentiation of tan(atan(T0(t)) + A sin(omega t + phi)); the kernel's C
on a straight road at constant speed against the paper's C written out with numpy; a
straight road with shimmy against the same scooter steered by the planner's own sinusoid
(on the one-body and the multibody plant, whose handlebar then needs delta'' from a
difference quotient of the planner's series rather than from the closed form); the
supremum of C against a fine grid of phases; and the bounds on a sampled Monte Carlo.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pandas as pd
import pytest
import sympy as sp

from escooter_cli import bounds as bnd
from escooter_cli import engine, model, scenario_from_dict, simulate
from escooter_cli.errors import ScenarioError
from escooter_cli.params import build_params
from escooter_cli.simulation import bound_inputs, prepare

from .conftest import assert_bounds_hold

DEG = np.pi / 180
# the paper's scooter (docs/model.md, section 4)
MASS, HEIGHT, DIST, WB = 14.0, 0.34, 0.63, 0.84


def straight(shimmy, controllers=None, duration=2.0, speed=3.0, **extra):
    """A straight run at constant speed, upright at rest, recorded every step."""
    return {"duration": duration, "time_step": 0.001, "initial": {"roll_deg": 0.0},
            "inputs": {"path": {"type": "straight"}, "speed": {"type": "constant", "speed": speed}},
            "analysis": {"output_interval": 0.001, "settle_time": 0.0},
            "disturbances": shimmy,
            "controllers": controllers or [{"name": "PD", "law": "pd", "kp": 300.0, "kd": 10.0}], **extra}


def test_steering_with_shimmy_against_sympy():
    """tan(delta + delta_s), its rate and acceleration: model.steering_with_shimmy from the
    planner's tan(delta) and its two rates and model.shimmy_angle, against sympy's
    derivatives of the composite function."""
    t = sp.symbols("t", real=True)
    A, w, ph = 3.0 * DEG, 2 * sp.pi * 7.0, 40.0 * DEG
    tan0 = sp.Rational(1, 5) + sp.Rational(3, 10) * sp.sin(sp.Rational(7, 10) * t) * sp.exp(-t / 5)
    shim = A * sp.sin(w * t + ph)
    total = sp.tan(sp.atan(tan0) + shim)
    exact = [sp.lambdify(t, e, "mpmath") for e in (total, sp.diff(total, t), sp.diff(total, t, 2))]
    base = [sp.lambdify(t, e) for e in (tan0, sp.diff(tan0, t), sp.diff(tan0, t, 2))]
    for tk in (0.0, 0.37, 1.1, 2.9, 7.3):
        ds = model.shimmy_angle(A, float(w), ph, tk)
        assert ds[0] == pytest.approx(A * np.sin(float(w) * tk + ph), rel=1e-14, abs=1e-16)
        assert ds[1] == pytest.approx(A * float(w) * np.cos(float(w) * tk + ph), rel=1e-14, abs=1e-14)
        assert ds[2] == pytest.approx(-A * float(w) ** 2 * np.sin(float(w) * tk + ph), rel=1e-14, abs=1e-12)
        got = model.steering_with_shimmy(*(f(tk) for f in base), *ds)
        for g, e in zip(got, exact):
            assert g == pytest.approx(float(e(tk)), rel=1e-12, abs=1e-12)


def test_kernel_C_on_a_straight_road_is_the_closed_form():
    """On a straight road at constant speed v the plant steers delta_s = A sin(omega t + phi)
    alone: psi' = v tan(delta_s) / w_b, psi'' = v (1 + tan^2 delta_s) delta_s' / w_b and
    C = m h (r psi'' + psi' (v + h psi' sin theta)) (docs/model.md, section 3), recorded
    every step; the time series' delta is the handlebar's angle, the shimmy itself."""
    A, f, phi, v = 2.0, 5.0, 30.0, 3.0
    res = simulate(scenario_from_dict(straight({"shimmy_amplitude_deg": A, "shimmy_frequency_hz": f,
                                                "shimmy_phase_deg": phi}, speed=v)))
    ts = res.timeseries
    t, th = ts.time_s.to_numpy(), ts.theta_rad.to_numpy()
    arg = 2 * np.pi * f * t + phi * DEG
    ds, ds_rate = A * DEG * np.sin(arg), A * DEG * 2 * np.pi * f * np.cos(arg)
    tan = np.tan(ds)
    psi_dot = v * tan / WB
    psi_ddot = v * (1 + tan**2) * ds_rate / WB
    c_ref = MASS * HEIGHT * (DIST * psi_ddot + psi_dot * (v + HEIGHT * psi_dot * np.sin(th)))
    scale = np.abs(c_ref).max()
    assert scale > 10.0   # the shimmy's C: about 12 N m at 2 deg, 5 Hz, 3 m/s
    np.testing.assert_allclose(ts.C_Nm.to_numpy(), c_ref, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(ts.delta_rad.to_numpy(), ds, rtol=0, atol=1e-15)
    np.testing.assert_allclose(ts.delta_dot_rad_s.to_numpy(), ds_rate, rtol=0, atol=1e-13)
    np.testing.assert_allclose(ts.psi_dot_rad_s.to_numpy(), psi_dot, rtol=0, atol=1e-14)
    # the shimmy leans the scooter: a roll of order C / (K_p - G) ~ 0.01 rad
    assert np.abs(th).max() > 5e-3


@pytest.mark.parametrize("plant", ["paper", pytest.param("whipple", marks=pytest.mark.slow)])
def test_shimmy_on_a_straight_road_is_the_planner_steering_the_same_sinusoid(plant):
    """The straight road with shimmy A sin(2 pi f t + phi) and the planner's steering sine of
    the same A, f, phi give PD (which uses no steering) the same roll: on the one-body plant
    to rounding, on the multibody plant to the difference quotient of its steer
    acceleration (engine.series_rate), which the shimmy's closed form does not need."""
    A, f, phi = 1.5, 4.0, 75.0
    extra = {}
    ctrl = [{"name": "PD", "law": "pd", "kp": 300.0, "kd": 40.0}]
    if plant == "whipple":
        extra = {"plant": {"type": "whipple"},
                 "scooter": {"mass": 85.0, "com_height": 0.9, "com_distance": 0.3, "roll_inertia": 9.2,
                             "wheelbase": 1.02}}
        ctrl = [{"name": "PD", "law": "pd", "kp": 2000.0, "kd": 300.0}]
    d = straight({"shimmy_amplitude_deg": A, "shimmy_frequency_hz": f, "shimmy_phase_deg": phi}, ctrl,
                 duration=3.0, speed=4.0, **extra)
    sine = copy.deepcopy(d)
    del sine["disturbances"]
    sine["inputs"] = {"steering": {"type": "sine", "amplitude_deg": A, "frequency_hz": f, "phase_deg": phi},
                      "speed": {"type": "constant", "speed": 4.0}}
    a = simulate(scenario_from_dict(d)).timeseries
    b = simulate(scenario_from_dict(sine)).timeseries
    th_a, th_b = a.theta_rad.to_numpy(), b.theta_rad.to_numpy()
    scale = np.abs(th_b).max()
    assert scale > 1e-3
    tol = 1e-11 if plant == "paper" else 1e-8
    np.testing.assert_allclose(th_a, th_b, rtol=0, atol=tol * scale)
    np.testing.assert_allclose(a.C_Nm.to_numpy(), b.C_Nm.to_numpy(), rtol=0, atol=tol * np.abs(b.C_Nm).max())


def test_the_controller_does_not_see_the_shimmy():
    """FL-PD cancels the C^ of the planner's command: on a straight road C^ = 0 with shimmy,
    so C~ = C (the time series' C_tilde), and its torque is PD's plus G^ sin(theta) alone."""
    ctrl = [{"name": "FL", "law": "pd_fl", "kp": 300.0, "kd": 40.0}]
    ts = simulate(scenario_from_dict(straight({"shimmy_amplitude_deg": 2.0}, ctrl))).timeseries
    np.testing.assert_array_equal(ts.C_tilde_Nm.to_numpy(), ts.C_Nm.to_numpy())
    assert np.abs(ts.C_Nm).max() > 5.0
    th, om = ts.theta_rad.to_numpy(), ts.theta_dot_rad_s.to_numpy()
    g_hat = MASS * 9.81 * HEIGHT
    np.testing.assert_allclose(ts.tau_Nm.to_numpy(), -300.0 * th - 40.0 * om - g_hat * np.sin(th), rtol=0,
                               atol=1e-12)


@pytest.mark.parametrize("f, midway", [(5.0, False), (25.0, True)])
def test_supremum_of_C_covers_the_closed_form(f, midway):
    """PD on a straight road: the bounds' U is sqrt(sup C^2 + G^2) (docs/model.md, section 5)
    with sup |C| taken at the step points and divided by cos(omega h / 2); against the
    closed form's maximum over a fine grid of phases (the shimmy's C is periodic; its
    sin(theta) term is below 1e-3 of it). At 25 Hz the step points (40 per period, the
    same phases every period) straddle the peak: the samples miss 1 - cos(pi / 40) of it,
    which the division restores."""
    A, v, h = 1.0, 3.0, 0.001
    w = 2 * np.pi * f
    psi = np.linspace(0, 2 * np.pi, 2_000_001)

    def c_of(phase):
        ds, rate = A * DEG * np.sin(phase), A * DEG * w * np.cos(phase)
        return MASS * HEIGHT * v * (DIST * (1 + np.tan(ds) ** 2) * rate + v * np.tan(ds)) / WB

    c = np.abs(c_of(psi))
    ref = c.max()
    phi = (psi[np.argmax(c)] - np.pi / 40) / DEG if midway else 0.0
    sc = scenario_from_dict(straight({"shimmy_amplitude_deg": A, "shimmy_frequency_hz": f, "shimmy_phase_deg": phi},
                                     speed=v, duration=1.0))
    res = simulate(sc)
    G = MASS * 9.81 * HEIGHT
    c_sup = np.sqrt(res.bounds.disturbance_sup_Nm.iloc[0] ** 2 - G**2)
    cover = 1 / np.cos(0.5 * w * h)
    assert ref * (1 - 1e-3) <= c_sup <= ref * cover * (1 + 1e-3)
    sampled = np.abs(res.timeseries.C_Nm.to_numpy()).max()
    assert c_sup == pytest.approx(sampled * cover, rel=1e-12)
    if midway:
        assert sampled < ref * (1 - 2e-3)
    # and the small-angle form m h v A sqrt((r omega)^2 + v^2) / w_b
    assert ref == pytest.approx(MASS * HEIGHT * v * A * DEG * np.hypot(DIST * w, v) / WB, rel=1e-3)


def test_no_shimmy_changes_nothing_in_a_shimmy_batch():
    """A run without shimmy gets the same bits in a batch whose other run shimmies (the
    SHIMMY feature compiled in but unused by it)."""
    sc = scenario_from_dict(straight({"shimmy_amplitude_deg": 2.0, "shimmy_frequency_hz": 7.0}, duration=1.0))
    plain = scenario_from_dict(straight(None, duration=1.0))
    prep = prepare(sc)
    rows = np.vstack([build_params(plain, plain.controllers[0], True, 1), build_params(sc, sc.controllers[0], True, 1)])
    both = engine.run_batch(prep.grid, rows)
    alone = engine.run_batch(prep.grid, rows[:1])
    assert engine.features(rows, False)["SHIMMY"] and not engine.features(rows[:1], False)["SHIMMY"]
    assert not engine.features(rows, False)["DISTURB"]
    np.testing.assert_array_equal(both.summary[0], alone.summary[0])
    assert both.summary[1, engine.S["theta_max_all"]] > 1e-3


def lemniscate(controllers, shimmy, duration=6.0, uncertainty=None):
    d = {"duration": duration, "time_step": 0.002, "initial": {"roll_deg": 0.0},
         "inputs": {"path": {"type": "lemniscate", "a": 15.0},
                    "speed": {"type": "sinusoid", "mean": 2.5, "amplitude": 2.5, "angular_frequency_rad_s": 0.5,
                              "phase_deg": 270.0}},
         "analysis": {"settle_time": 0.0},
         "disturbances": shimmy, "controllers": controllers}
    if uncertainty:
        d["uncertainty"] = uncertainty
    return d


CONTROLLERS = [{"name": "PD", "law": "pd", "kp": 300.0, "kd": 80.0},
               {"name": "PDFLU", "law": "pd_fl", "kp": 300.0, "kd": 80.0,
                "estimates": {"mass": 11.2, "com_height": 0.27, "com_distance": 0.5},
                "measurement": {"speed_scale": 0.8}}]


def _sampled_shimmies(rng, n):
    """n sampled shimmies: amplitude 0.5-3 deg, frequency 2-9 Hz, any phase."""
    return {"disturbances.shimmy_amplitude_deg": rng.uniform(0.5, 3.0, n),
            "disturbances.shimmy_frequency_hz": rng.uniform(2.0, 9.0, n),
            "disturbances.shimmy_phase_deg": rng.uniform(0.0, 360.0, n)}


def test_monte_carlo_bounds_hold_with_shimmy_and_fail_without_it():
    """Sampled shimmies (amplitude, frequency, phase) on the paper's lemniscate: the L1 and
    tight bounds (a posteriori and a priori) hold on every run; the same bounds built from
    the suprema of the runs without shimmy (what a bound ignoring it would take) are
    violated by the shimmying runs' peaks on some runs (so this test can fail)."""
    sc = scenario_from_dict(lemniscate(CONTROLLERS, {"shimmy_amplitude_deg": 1.0}))
    prep = prepare(sc)
    rng = np.random.default_rng(5)
    n = 32
    values = _sampled_shimmies(rng, n)
    ignored = 0
    for ctrl in sc.controllers:
        rows = build_params(sc, ctrl, True, n, values)
        bare_rows = rows.copy()
        bare_rows[:, engine.P["shimmy_amplitude"]] = 0.0
        batch = engine.run_batch(prep.grid, rows)
        bare = engine.run_batch(prep.grid, bare_rows)
        assert not batch.summary[:, engine.S["fallen"]].any()
        inp = bound_inputs(rows, batch.summary)
        res = bnd.evaluate(inp)
        assert_bounds_hold(res, ctrl.name)
        # the shimmy-free runs' suprema against the shimmying runs' measured peaks
        free = bound_inputs(bare_rows, bare.summary)
        ignoring = dataclasses.replace(inp, **{k: getattr(free, k) for k in ("u_post", "w_post", "u_prior", "w_prior")})
        out = bnd.evaluate(ignoring)
        ignored += sum(int(out[(q, fam, "a_posteriori")]["violated"].sum())
                       for q in bnd.QUANTITIES for fam in ("l1", "tight"))
    assert ignored > 0


def test_random_phase_per_run_is_a_design_key_and_independent_of_chunks():
    """shimmy_random_phase (the default): each Monte Carlo run draws its phase on [0, 360)
    deg as a key of the design (runs.csv names it), the same for every controller of a run
    and for any chunk size; with it off every run has the scenario's phase."""
    from escooter_cli.montecarlo import run_montecarlo

    unc = {"runs": 12, "seed": 4, "reservoir": 0, "parameters": {
        "disturbances.shimmy_amplitude_deg": {"distribution": "uniform", "low": 0.5, "high": 2.0}}}
    d = straight({"shimmy_amplitude_deg": 1.0, "shimmy_frequency_hz": 6.0, "shimmy_phase_deg": 10.0},
                 [{"name": "PD", "law": "pd", "kp": 300.0, "kd": 40.0},
                  {"name": "FL", "law": "pd_fl", "kp": 300.0, "kd": 40.0}], duration=0.6, uncertainty=unc)
    sc = scenario_from_dict(d)
    a = run_montecarlo(sc, chunk_size=5).runs
    b = run_montecarlo(copy.deepcopy(sc), chunk_size=12).runs
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    phase = a["disturbances.shimmy_phase_deg"]
    assert phase.between(0.0, 360.0).all() and phase[a.controller == "PD"].nunique() == 12
    by_run = a.pivot(index="run", columns="controller", values="disturbances.shimmy_phase_deg")
    np.testing.assert_array_equal(by_run["PD"], by_run["FL"])
    # the phase matters: runs of equal amplitude and different phase lean differently
    assert a.theta_max_rad.nunique() == len(a)
    assert any("every run draws its own shimmy phase" in n for n in run_montecarlo(sc, chunk_size=12).notes)
    d["disturbances"]["shimmy_random_phase"] = False
    fixed = run_montecarlo(scenario_from_dict(d))
    assert "disturbances.shimmy_phase_deg" not in fixed.runs.columns
    assert not any("shimmy phase" in n for n in fixed.notes)


@pytest.mark.parametrize("shimmy, message", [
    ({"shimmy_amplitude_deg": 1.0, "shimmy_frequency_hz": 30.0},
     "disturbances.shimmy_frequency_hz 30.0 Hz needs at least 40 time steps per period, at most 25 Hz"),
    ({"shimmy_amplitude_deg": 25.0}, "disturbances.shimmy_amplitude_deg"),
    ({"shimmy_amplitude_deg": 1.0, "shimmy_frequency_hz": 0.0}, "disturbances.shimmy_frequency_hz"),
])
def test_bad_shimmy_is_refused(shimmy, message):
    with pytest.raises((ScenarioError, ValueError)) as err:
        scenario_from_dict(straight(shimmy, duration=1.0))
    assert message in str(err.value)


def test_whipple_takes_the_shimmy_but_not_camber():
    d = straight({"shimmy_amplitude_deg": 1.0, "camber_deg": 1.0}, duration=1.0)
    d["plant"] = {"type": "whipple"}
    with pytest.raises((ScenarioError, ValueError)) as err:
        scenario_from_dict(d)
    msg = str(err.value)
    assert "disturbances.camber_deg" in msg and "shimmy_amplitude" not in msg.split(":")[0]


def test_a_sampled_shimmy_too_fast_for_the_step_is_refused():
    from escooter_cli.montecarlo import run_montecarlo

    unc = {"runs": 8, "seed": 1, "reservoir": 0, "parameters": {
        "disturbances.shimmy_frequency_hz": {"distribution": "uniform", "low": 10.0, "high": 40.0}}}
    sc = scenario_from_dict(straight({"shimmy_amplitude_deg": 1.0}, duration=0.2, uncertainty=unc))
    with pytest.raises(ScenarioError) as err:
        run_montecarlo(sc)
    msg = str(err.value)
    assert "disturbances.shimmy_frequency_hz" in msg and "needs at least 40 time steps per period, at most 25 Hz" in msg


def test_lean_reference_bounds_hold_with_shimmy():
    """Leaning into turns the bounds are on e = theta - theta_ref with e's disturbance taken
    along the run (docs/model.md, section 6), the shimmy's share included: the L1 bounds
    hold on sampled shimmies, and are violated when built from the shimmy-free runs'."""
    lean = [{"name": "LEAN", "law": "pd_fl", "kp": 300.0, "kd": 80.0, "reference": "lean",
             "reference_bandwidth_hz": 2.0, "estimates": {"mass": 11.2, "com_height": 0.27, "com_distance": 0.5}}]
    sc = scenario_from_dict(lemniscate(lean, {"shimmy_amplitude_deg": 1.0}))
    prep = prepare(sc)
    rng = np.random.default_rng(8)
    n = 16
    values = _sampled_shimmies(rng, n)
    rows = build_params(sc, sc.controllers[0], True, n, values)
    bare_rows = rows.copy()
    bare_rows[:, engine.P["shimmy_amplitude"]] = 0.0
    batch, bare = engine.run_batch(prep.grid, rows), engine.run_batch(prep.grid, bare_rows)
    inp = bound_inputs(rows, batch.summary)
    assert inp.lean.all()
    res = bnd.evaluate(inp)
    for q in bnd.QUANTITIES:
        r = res[(q, "l1", "a_posteriori")]
        assert r["available"].all() and not r["violated"].any(), q
    ignoring = dataclasses.replace(inp, u_post=bound_inputs(bare_rows, bare.summary).u_post)
    out = bnd.evaluate(ignoring)
    assert sum(int(out[(q, "l1", "a_posteriori")]["violated"].sum()) for q in bnd.QUANTITIES) > 0


def test_time_step_auto_is_refused_with_shimmy():
    from escooter_cli.autostep import resolve

    d = straight({"shimmy_amplitude_deg": 1.0}, duration=1.0)
    d["time_step"] = "auto"
    with pytest.raises(ScenarioError) as err:
        resolve(scenario_from_dict(d))
    assert "time_step: auto: the bounds of a shimmying run take C's supremum at the step points" in str(err.value)
