"""The unified kernel: its layouts, the plant interface, batch composition, noise drawn in
blocks, sensing delay."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pandas as pd
import pytest
from scipy.integrate import solve_ivp

from escooter_cli import chunks, engine, kernel, model, plants
from escooter_cli.montecarlo import run_montecarlo
from escooter_cli.scenario import scenario_from_dict
from escooter_cli.simulation import prepare, simulate

from . import plant_with_heading
from .conftest import study_dict

DEG = np.pi / 180

# ----------------------------------------------------------------------------- layouts


def test_layouts_are_pinned():
    """The engine's tables, column by column: a change here must be deliberate (and the
    post-processing that reads them by name checked)."""
    assert engine.PARAMS.names == (
        "mass", "com_height", "com_distance", "roll_inertia", "wheelbase", "gravity", "pitch_inertia", "yaw_inertia",
        *(f"whipple_{n}" for n in ("w", "c", "slam", "clam", "rR", "rF", "mR", "IRxx", "kR", "mB", "xB", "zB", "IBxx",
                                   "IByy", "IBzz", "IBxz", "mH", "xH", "zH", "IHxx", "IHyy", "IHzz", "IHxz", "mF",
                                   "IFxx", "kF")),
        "sign", "theta0",
        "theta_dot0", "law", "kp", "kd", "est_mass", "est_com_height", "est_com_distance", "est_roll_inertia",
        "est_wheelbase", "alpha", "speed_scale", "speed_bias", "steering_bias", "roll_bias", "roll_rate_bias",
        "settle_time", "fall_angle", "steering_rate_bias", "noise_roll", "noise_roll_rate", "noise_speed",
        "noise_steering", "noise_steering_rate", "update_steps", "actuator", "torque_max", "lag_time_constant",
        "wheel_inertia", "wheel_speed_max", "wheel_speed0", "lean", "reference_omega", "delay_steps", "plant",
        "camber", "impulse", "impulse_time", "impulse_duration", "gust_force", "gust_height", "gust_start",
        "gust_duration", "shimmy_amplitude", "shimmy_omega", "shimmy_phase",
        "motor", "motor_scale", "efficiency", *(f"motor_knot_speed_{k}" for k in range(8)), *(f"motor_knot_torque_{k}" for k in range(8)))
    assert engine.SUMMARY.names == (
        "fallen", "fall_time", "nonfinite", "end_time", "theta_max", "theta_max_time", "theta_dot_max",
        "theta_dot_max_time", "theta_max_all", "tau_peak", "tau_sq_integral", "c_tilde_sq_sup", "c_hat_sq_sup",
        "c_tilde_prior_sup", "c_hat_prior_sup", "u_sup", "w_sup", "u_prior", "w_prior", "e_max", "e_max_time",
        "e_dot_max", "e_dot_max_time", "e_dist_sup", "wheel_speed_max", "torque_limit_time", "wheel_limit_time",
        "impulse", "wheel_momentum_change", "lean_max", "theta_ref0", "steer_torque_peak", "steer_torque_sq_integral",
        "wheel_momentum_peak", "power_peak", "power_sq_integral", "energy", "energy_drive",
        "duty_0", "duty_1", "duty_2", "duty_3", "duty_4")
    assert engine.RECORD.names == ("theta", "theta_dot", "tau", "c_true", "c_tilde", "u_eff", "wheel_speed",
                                   "theta_ref", "steer_torque")
    assert engine.NOISE.names == ("roll", "roll_rate", "speed", "steering", "steering_rate")
    assert kernel.STATE.names == (
        "theta", "theta_dot", "lag_torque", "wheel_speed", "ref_angle", "ref_rate", "lean_target", "torque_held",
        "c_hat_held", "roll_offset", "roll_cos", "roll_sin", "rate_offset", "speed_offset", "steer_tan_offset",
        "steer_rate_offset", "e1", "e2")
    assert kernel.CONSTANTS.names == (
        "total_inertia", "gravity_torque", "g_hat", "kp", "kd", "fl", "est_mass", "est_com_height",
        "est_com_distance", "curvature_per_input", "alpha", "sign", "est_total_inertia", "est_gravity_torque",
        "speed_scale", "speed_bias", "steering_bias", "steering_rate_bias", "roll_bias", "roll_rate_bias",
        "noise_roll", "noise_roll_rate", "noise_speed", "noise_steering", "noise_steering_rate", "noisy",
        "bias_angle", "bias_const", "settle_step", "fall_angle", "theta0", "theta_dot0", "actuator", "torque_max",
        "lag_time_constant", "wheel_inertia", "wheel_speed_max", "wheel_speed0", "delay_steps", "lean",
        "reference_omega", "camber_sin", "camber_cos", "pulse_start", "pulse_duration", "pulse_peak", "gust_start",
        "gust_duration", "gust_moment", "shimmy_amplitude", "shimmy_omega", "shimmy_phase",
        "motor", "motor_torque_0",
        *(f"motor_{q}_{k}" for k in range(7) for q in ("speed", "inv_width", "torque_step")))
    assert plants.one_body.CONSTANTS.names == ("total_inertia", "gravity_torque", "mass", "com_height",
                                               "com_distance", "curvature_per_input", "sign")
    # the public index maps are the layouts'
    assert engine.P == engine.PARAMS.index and engine.S == engine.SUMMARY.index and engine.R == engine.RECORD.index
    assert engine.N_PARAMS == len(engine.PARAMS) and engine.N_SUMMARY == len(engine.SUMMARY)


def test_layout_tuple_types_are_found_by_name():
    """numba's on-disk cache refers to the tuple types by module and name."""
    for lay in (engine.SUMMARY, kernel.STATE, kernel.CONSTANTS, plants.one_body.CONSTANTS):
        assert pickle.loads(pickle.dumps(lay.views_type)) is lay.views_type
        assert pickle.loads(pickle.dumps(lay.rows_type)) is lay.rows_type


# ----------------------------------------------------------------------------- plants


@pytest.mark.parametrize("variant, sign", [("corrected", 1.0), ("paper-as-printed", -1.0)])
def test_the_paper_plants_are_the_paper_equations(paper_dict, variant, sign):
    """The kernel's closed loop against the roll equation written out here:
    M theta'' = tau + C cos theta + G sin theta, C = m h r psi'' + m h psi' (v + sigma h psi' sin theta),
    psi' = v kappa, psi'' = v kappa' + v' kappa, with sigma = +1 corrected, -1 as printed."""
    d = copy.deepcopy(paper_dict)
    d["model"] = variant
    d["controllers"] = [{"name": "PD", "law": "pd", "kp": 300.0, "kd": 80.0}]
    prep = prepare(scenario_from_dict(d))
    row = prep.params[0]
    assert plants.from_code(row[engine.P["plant"]]).name == "paper" and row[engine.P["sign"]] == sign
    rhs = engine.reference_rhs(row)
    m, h, r, wb, g, I = 14.0, 0.34, 0.63, 0.84, 9.81, 0.54
    rng = np.random.default_rng(3)
    for _ in range(50):
        v, vd, x, y = rng.uniform(0.5, 6), rng.normal(), rng.normal(0, 0.2), rng.normal(0, 0.3)
        th, om = rng.uniform(-0.8, 0.8), rng.normal(0, 1)
        kappa, kappa_dot = wb * x / wb, wb * y / wb   # path mode: tan(delta) = w^ x, on the true w_b
        psid, psidd = v * kappa, v * kappa_dot + vd * kappa
        C = m * h * r * psidd + m * h * psid * (v + sign * h * psid * np.sin(th))
        tau = -80.0 * om - 300.0 * th
        expected = (tau + C * np.cos(th) + m * g * h * np.sin(th)) / (I + m * h * h)
        acc, tau_k, c_k, c_hat = rhs((v, vd, x, y), th, om)
        assert acc == pytest.approx(expected, rel=1e-12, abs=1e-12)
        assert (tau_k, c_k, c_hat) == pytest.approx((tau, C, 0.0), rel=1e-12, abs=1e-12)


@pytest.fixture
def heading_plant(monkeypatch):
    """tests/plant_with_heading.py registered as a plant for the duration of a test."""
    entry = plants.Entry("with-heading", "the one-body plant with heading and distance", {
        "module": plant_with_heading})
    monkeypatch.setitem(plants.PLANTS._entries, entry.name, entry)
    return entry


def test_a_plant_with_further_states(heading_plant):
    """A second plant is one module and one registry entry. Its further states (here the
    heading and the distance, which do not act on the roll) are integrated with the roll:
    psi(T) = s(T) / R on a circle of radius R, s(T) the speed profile's exact distance; the
    roll itself is the one-body plant's, bit for bit."""
    d = study_dict("paper")
    d["duration"] = 6.0
    d["inputs"] = {"path": {"type": "circle", "radius": 12.0}, "speed": {"type": "sinusoid"}}
    prep = prepare(scenario_from_dict(d))
    rows = prep.params.copy()
    rows[:, engine.P["plant"]] = plants.code(heading_plant.name)
    slots = np.arange(len(rows))
    mine = engine.run_batch(prep.grid, rows, slots, 10)
    base = engine.run_batch(prep.grid, prep.params, slots, 10)
    assert np.array_equal(mine.records, base.records)
    assert np.array_equal(mine.summary, base.summary, equal_nan=True)
    s_end = float(prep.planner.speed.distance(6.0))
    assert base.plant_states.shape == (len(rows), 0)
    assert mine.plant_states.shape == (len(rows), 2)
    assert np.allclose(mine.plant_states[:, 1], s_end, rtol=1e-12, atol=0)
    assert np.allclose(mine.plant_states[:, 0], s_end / 12.0, rtol=1e-9, atol=0)


def test_specialisations_are_cached_under_their_sources():
    """numba's cache checks only the file that defines a function: the cached name carries a
    digest of the model, the plant and the kernel."""
    a = engine.compiled_kernel("paper", tuple(sorted({"LEAN": True}.items())))
    assert a.tag.startswith("one_body_lean_") and a.tag.endswith(kernel._source_digest(plants.one_body))
    assert kernel._source_digest(plants.one_body) != kernel._source_digest(plant_with_heading)
    with pytest.raises(ValueError, match="unknown kernel flags"):
        kernel.specialise(plants.one_body, {"FAST": True})


# ----------------------------------------------------------------------------- batch composition


def _hardware_scenario(duration=6.0):
    d = study_dict("paper")
    d["duration"] = duration
    d["analysis"]["output_interval"] = 0.01
    wheel = {"type": "momentum_wheel", "inertia": 0.04, "torque_max": 25.0, "speed_max_rpm": 2500.0}

    def c(name, law="pd_fl", **kw):
        return {"name": name, "law": law, "kp": 300.0, "kd": 80.0, **kw}

    d["controllers"] = [
        c("PD_BIAS", law="pd", measurement={"roll_bias_deg": 0.7, "roll_rate_bias_deg_s": -0.3}),
        c("FL_BIAS", measurement={"roll_bias_deg": 1.0}),
        c("FL_STEER", measurement={"steering_bias_deg": 0.4, "speed_scale": 0.9}),
        c("NOISY", measurement={"roll_noise_std_deg": 0.2, "speed_noise_std": 0.05, "steering_noise_std_deg": 0.1}),
        c("SAT", actuator={"type": "saturated", "torque_max": 30.0}),
        c("LAG", law="pd", actuator={"type": "lag", "time_constant": 0.02, "torque_max": 60.0}),
        c("WHEEL", actuator=wheel),
        c("LEAN", reference="lean", reference_bandwidth_hz=3.0),
        c("LEAN_WHEEL", reference="lean", actuator=wheel),
    ]
    return d


def _batch(prep, idx, noise_of):
    rows = prep.params[idx]
    gens = [noise_of(j) for j in idx]
    return engine.run_batch(prep.grid, rows, np.arange(len(idx)), 10, gens if any(gens) else None)


@pytest.mark.parametrize("rate, delays", [(None, (0.0,)), (100.0, (0.0, 0.005, 0.012))])
def test_a_run_does_not_depend_on_the_runs_it_shares_a_batch_with(rate, delays):
    """Every feature compiled in for some run of a batch leaves the others' numbers alone:
    each run alone and all together give the same bits (summaries and records), for
    continuous control and for sampled-data control with different delays in one batch.
    Before, a controller's results could depend on the other controllers of a scenario:
    FL-PD with a roll bias, alone, took the fast kernel, and beside a leaning controller the
    per-run kernel, which evaluates the measured sine differently."""
    d = _hardware_scenario()
    ctrls = []
    for c in d["controllers"]:
        for k, delay in enumerate(delays):
            cc = copy.deepcopy(c)
            cc["name"] = f"{c['name']}_{k}"
            if rate:
                cc["control_rate_hz"] = rate
            cc["delay"] = delay
            ctrls.append(cc)
    d["controllers"] = ctrls
    prep = prepare(scenario_from_dict(d))
    noisy = [c.measurement.has_noise() for c in prep.scenario.controllers]

    def noise_of(j):
        return chunks.noise_stream(5, 0, j) if noisy[j] else None

    together = _batch(prep, list(range(len(ctrls))), noise_of)
    for j in range(len(ctrls)):
        alone = _batch(prep, [j], noise_of)
        assert np.array_equal(alone.summary[0], together.summary[j], equal_nan=True), ctrls[j]["name"]
        n = int(together.record_len[j])
        assert alone.record_len[0] == n
        assert np.array_equal(alone.records[0, :n], together.records[j, :n]), ctrls[j]["name"]


def test_summaries_of_features_a_run_does_not_use():
    """The upright reference has no comparison-system disturbance of its own and its error is
    theta; only a momentum wheel has an impulse and a change of momentum; no limit, no time
    at it."""
    r = simulate(scenario_from_dict(_hardware_scenario(3.0)))
    s = pd.DataFrame(r.batch.summary, columns=engine.SUMMARY.names, index=[c.name for c in r.scenario.controllers])
    upright = [n for n in s.index if not n.startswith("LEAN")]
    assert (s.loc[upright, "e_dist_sup"] == 0).all() and (s.loc[["LEAN", "LEAN_WHEEL"], "e_dist_sup"] > 0).all()
    assert (s.loc[upright, "e_max"] == s.loc[upright, "theta_max"]).all()
    no_wheel = [n for n in s.index if "WHEEL" not in n]
    assert (s.loc[no_wheel, ["impulse", "wheel_momentum_change", "wheel_speed_max", "wheel_momentum_peak", "power_peak",
                             "power_sq_integral", "energy", "energy_drive", "duty_0", "duty_4"]] == 0).all().all()
    assert (s.loc[["WHEEL", "LEAN_WHEEL"], ["energy_drive", "power_peak", "wheel_momentum_peak"]] > 0).all().all()
    assert (s.loc[["WHEEL", "LEAN_WHEEL"], "impulse"].abs() > 0).all()
    assert (s.loc[["PD_BIAS", "LEAN", "FL_STEER"], "torque_limit_time"] == 0).all()


def test_features_of_parameter_rows():
    d = _hardware_scenario()
    d["controllers"] += [{"name": "S", "law": "pd", "control_rate_hz": 50.0, "delay": 0.01}]
    prep = prepare(scenario_from_dict(d))
    names = [c.name for c in prep.scenario.controllers]
    row = {n: prep.params[[i]] for i, n in enumerate(names)}
    assert not any(engine.features(prepare(scenario_from_dict(study_dict("paper"))).params, False).values())
    assert engine.features(row["PD_BIAS"], False) == dict.fromkeys(kernel.FLAGS, False) | {"OFFSETS": True}
    assert engine.features(row["FL_STEER"], True)["OFFSETS"] and not engine.features(row["FL_STEER"], True)["NOISY"]
    assert engine.features(row["NOISY"], True)["NOISY"] and not engine.features(row["NOISY"], False)["NOISY"]
    assert engine.features(row["LAG"], False) == dict.fromkeys(kernel.FLAGS, False) | {"ACTUATOR": True, "LAG": True}
    assert engine.features(row["LEAN_WHEEL"], False) == dict.fromkeys(kernel.FLAGS, False) | {
        "ACTUATOR": True, "WHEEL": True, "LEAN": True}
    assert engine.features(row["S"], False) == dict.fromkeys(kernel.FLAGS, False) | {"SAMPLED": True, "DELAY": True}


# ----------------------------------------------------------------------------- noise


def test_noise_drawn_in_blocks_is_the_noise_drawn_at_once():
    """numpy's generators fill arrays sample after sample: the same stream in any blocks."""
    whole = chunks.noise_stream(7, 3, 1).standard_normal((6001, 5))
    gen = chunks.noise_stream(7, 3, 1)
    out = np.empty((6001, 5))
    for a, b in ((0, 1), (1, 101), (101, 1100), (1100, 6001)):
        gen.standard_normal(out=out[a:b])
    assert np.array_equal(whole, out)


@pytest.mark.parametrize("budget", [1, 40 * 128 * 7, 40 * 128 * 1000])
def test_results_do_not_depend_on_the_noise_block(monkeypatch, budget):
    """A batch draws its noise in blocks of updates (one update per block at budget 1):
    the numbers are those of the whole draw, for continuous and sampled-data control."""
    d = study_dict("noisy_roll")
    d.pop("uncertainty")
    d["duration"] = 2.0
    d["controllers"].append({"name": "CONT", "law": "pd_fl", "measurement": {
        "roll_noise_std_deg": 0.3, "speed_noise_std": 0.1, "steering_rate_noise_std_deg_s": 0.5}})
    prep = prepare(scenario_from_dict(d))
    for j, ctrl in enumerate(prep.scenario.controllers):
        if not ctrl.measurement.has_noise():
            continue
        rows = np.repeat(prep.params[[j]], 3, axis=0)
        rows[:, engine.P["theta0"]] = [0.1, -0.05, 0.2]
        u = int(rows[0, engine.P["update_steps"]])
        n_upd = engine.noise_updates(prep.grid.n_steps, u)
        whole = np.stack([chunks.noise_stream(1, i, j).standard_normal((n_upd, 5)) for i in range(3)])
        ref = engine.run_batch(prep.grid, rows, np.arange(3), 7, whole)
        monkeypatch.setattr(engine, "NOISE_BUDGET", budget)
        got = engine.run_batch(prep.grid, rows, np.arange(3), 7, [chunks.noise_stream(1, i, j) for i in range(3)])
        monkeypatch.undo()
        assert np.array_equal(ref.summary, got.summary, equal_nan=True), ctrl.name
        assert np.array_equal(ref.records, got.records), ctrl.name


def test_noise_does_not_limit_the_chunk_size():
    """The engine draws noise in blocks, so a noisy study's chunks are as large as any
    (they were capped at 64 MiB of samples: 55 runs of continuous noise over 30 s)."""
    d = study_dict("noisy_roll")
    d["controllers"][1].pop("control_rate_hz")    # continuous-time noise, the largest draw
    sc = scenario_from_dict(d)
    prep = prepare(sc)
    params = np.repeat(prep.params[:, None, :], 1000, axis=1)
    plan = chunks.batch_plan(prep.grid, params, 0, 100)
    assert plan.noisy.tolist() == [False, True, True]
    tasks = chunks.make_tasks(plan, params, np.zeros(0, np.int64))
    assert [t.params.shape[1] for t in tasks] == [1000]
    assert chunks.default_chunk_size(10000, 2) == 1667


def test_a_priori_suprema_of_fallen_noisy_runs_do_not_depend_on_chunking():
    """After a run falls its a priori suprema go on over the whole run, with the noise the
    run's stream goes on giving. Before, a chunk whose runs had all fallen froze the noise
    where it was, so a fallen run's a priori bounds depended on the chunk it was in."""
    d = {"duration": 1.0, "inputs": {"path": {"type": "circle", "radius": 6.0},
                                     "speed": {"type": "constant", "speed": 4.0}},
         "analysis": {"fall_angle_deg": 30.0, "settle_time": 0.1},
         "controllers": [{"name": "FL", "law": "pd_fl", "estimates": {"mass": 12.0},
                          "measurement": {"speed_noise_std": 0.5, "steering_noise_std_deg": 1.0}}],
         "uncertainty": {"runs": 12, "seed": 4, "reservoir": 0,
                         "parameters": {"initial.roll_deg": {"distribution": "uniform", "low": 0.0, "high": 60.0}}}}
    sc = scenario_from_dict(d)
    a = run_montecarlo(sc, chunk_size=1)
    b = run_montecarlo(sc, chunk_size=12)
    assert 0 < a.runs["fallen"].sum() < 12
    pd.testing.assert_frame_equal(a.runs, b.runs, check_exact=True)


# ----------------------------------------------------------------------------- delay


def test_delayed_sampled_control_matches_a_piecewise_reference():
    """PD updated at 50 Hz on the state sensed 12 ms earlier (zero-order hold), against
    solve_ivp over each hold interval with the delayed state read from the earlier ones."""
    delay, period, n_upd = 0.012, 0.02, 100
    d = {"duration": n_upd * period, "time_step": 0.001, "initial": {"roll_deg": 8.0},
         "inputs": {"path": {"type": "circle", "radius": 10.0}, "speed": {"type": "constant", "speed": 3.0}},
         "analysis": {"output_interval": period, "settle_time": 0.0},
         "controllers": [{"name": "S", "law": "pd", "kp": 300.0, "kd": 40.0, "control_rate_hz": 50.0,
                          "delay": delay}]}
    r = simulate(scenario_from_dict(d))
    m, h, rr, g = 14.0, 0.34, 0.63, 9.81
    M, G = model.total_roll_inertia(0.54, m, h), model.gravity_torque(m, h, g)
    psid = 3.0 / 10.0
    pieces = []

    def state_at(t):
        if t <= 0.0:
            return np.array([8 * DEG, 0.0])
        k = min(int(t // period), len(pieces) - 1)
        return pieces[k].sol(t)

    y = np.array([8 * DEG, 0.0])
    out = [y[0]]
    for k in range(n_upd):
        t0 = k * period
        sensed = state_at(t0 - delay)
        tau = model.pd_torque(sensed[0], sensed[1], 300.0, 40.0)

        def f(t, s, tau=tau):
            C = model.centrifugal_torque(m, h, rr, psid, 0.0, 3.0, np.sin(s[0]), 1.0)
            return [s[1], model.roll_acceleration(np.cos(s[0]), np.sin(s[0]), tau, M, C, G)]

        sol = solve_ivp(f, (t0, t0 + period), y, rtol=1e-12, atol=1e-14, dense_output=True)
        pieces.append(sol)
        y = sol.y[:, -1]
        out.append(y[0])
    assert np.max(np.abs(r.timeseries["theta_rad"].to_numpy() - np.array(out))) < 1e-8
