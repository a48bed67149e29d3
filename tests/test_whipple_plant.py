"""The whipple plant in the batched engine (escooter_cli/plants/whipple_plant.py) against
independent references: the paper's corrected equation in the collapse limit, the first row
of the benchmark equations of Meijaard et al. (2007), a solve_ivp reference, the signs of
the README, and the refusal of inputs it cannot take."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from escooter_cli import engine, plants, scenario_from_dict, simulate
from escooter_cli.errors import ScenarioError
from escooter_cli.plants import whipple, whipple_plant
from escooter_cli.plants.params import WhipplePlant, engine_columns, parameter_vector
from escooter_cli.simulation import prepare

from .conftest import study_dict, write_yaml
from .test_whipple import BENCH_C1, BENCH_K0, BENCH_K2, BENCH_M

pytestmark = pytest.mark.slow   # the whipple kernel compiles in a minute or two the first time


def _table(plant: WhipplePlant, gravity=9.81, alpha=1.0, **options):
    """The plant's constant table (one run) for a plant section."""
    cols = engine_columns(plant, gravity)
    cols.update({"gravity": gravity, "alpha": alpha})
    return plants.constant_table(plants.Entry("t", "", {"module": whipple_plant, **options}),
                                 lambda name: np.array([cols[name]]))


def _state(P, theta, theta_dot, delta, delta_dot, delta_ddot, v, v_dot, tau):
    """The plant's theta'' and steer torque at a state, through its interface functions
    called as plain Python (the pitch guess from a converged solve)."""
    T = math.tan(delta)
    u = (v, v_dot, T, delta_dot * (1 + T * T), delta_ddot * (1 + T * T) + 2 * T * (1 + T * T) * delta_dot**2, 0.0)
    c = whipple_plant.coefficients(P, 0, u[:5])
    p = P[:27, 0]
    pitch = whipple.solve_pitch(math.sin(theta), math.cos(theta), -math.sin(delta), math.cos(delta), 0.0, p)[0]
    out = whipple_plant.acceleration(P, 0, c, math.sin(theta), math.cos(theta), theta_dot,
                                     (math.tan(0.5 * pitch),), tau)
    return out[0], out[3], out[1]


@pytest.mark.parametrize("v", [0.5, 3.0, 8.0])
def test_kernel_plant_roll_row_is_the_first_benchmark_row(v):
    """Small motions of the engine plant's roll equation follow row 1 of
    M q'' + v C1 q' + (g K0 + v^2 K2) q = f (project signs), delta'' and v delta' terms included,
    and its steer torque row 2."""
    P = _table(WhipplePlant(type="whipple"))
    S = np.diag([1.0, -1.0])
    M, C, K = (S @ np.asarray(x) @ S for x in (BENCH_M, v * np.asarray(BENCH_C1),
                                                  9.81 * np.asarray(BENCH_K0) + v * v * np.asarray(BENCH_K2)))
    rng = np.random.default_rng(int(v * 10) + 1)
    for _ in range(4):
        th, thd, d, dd, ddd, tau = rng.normal(size=6)
        eps = 1e-5
        hi = _state(P, eps * th, eps * thd, eps * d, eps * dd, eps * ddd, v, 0.0, eps * tau)
        lo = _state(P, -eps * th, -eps * thd, -eps * d, -eps * dd, -eps * ddd, v, 0.0, -eps * tau)
        thdd, torque = (hi[0] - lo[0]) / (2 * eps), (hi[1] - lo[1]) / (2 * eps)
        q, qd = np.array([th, d]), np.array([thd, dd])
        assert thdd == pytest.approx((tau - M[0, 1] * ddd - C[0] @ qd - K[0] @ q) / M[0, 0], rel=1e-6, abs=1e-7)
        assert torque == pytest.approx(M[1, 0] * thdd + M[1, 1] * ddd + C[1] @ qd + K[1] @ q, rel=1e-6, abs=1e-7)


def test_kernel_plant_signs():
    """theta > 0 leans right, delta > 0 steers left (README): a left handlebar throws an
    upright scooter to the right (C > 0), gravity rolls a right lean further right, a
    positive roll torque rolls right; the mirrored state mirrors theta'' and the steer torque."""
    P = _table(WhipplePlant(type="whipple"))
    a, _, c_one_body = _state(P, 0.0, 0.0, 0.05, 0.0, 0.0, 5.0, 0.0, 0.0)
    assert a > 0 and c_one_body > 0
    assert _state(P, 0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)[0] > 0
    assert _state(P, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0)[0] > 0
    x = (0.2, -0.3, 0.1, 0.4, -0.5, 4.0, 0.7, 3.0)
    a = _state(P, *x)
    b = _state(P, -x[0], -x[1], -x[2], -x[3], -x[4], x[5], x[6], -x[7])
    np.testing.assert_allclose(b[:2], [-a[0], -a[1]], rtol=1e-12, atol=1e-13)
    # the plant's functions agree with whipple.roll_dynamics, which tests/test_whipple.py
    # checks against the benchmark
    ref = whipple.roll_dynamics(*x, 0.0, P[:27, 0])
    np.testing.assert_allclose(a[:2], ref[:2], rtol=1e-12)


def _one_body_plant_dict(s):
    """Zero trail, vertical steer axis, massless front assembly and point wheels, I_xz = 0 and
    I_yy = I_zz: the whipple plant of the paper's one-body scooter s."""
    point = {"radius": 0.0, "mass": 0.0, "inertia_xx": 0.0, "inertia_yy": 0.0}
    return {"type": "whipple", "wheelbase": s["wheelbase"], "trail": 0.0, "steer_axis_tilt_deg": 0.0,
            "rear_wheel": point, "front_wheel": point, "front_assembly": {"mass": 0.0, "com_x": 0.5, "com_z": 0.0},
            "rear_frame": {"mass": s["mass"], "com_x": s["com_distance"], "com_z": -s["com_height"],
                           "inertia": {"xx": s["roll_inertia"], "yy": 0.8, "zz": 0.8, "xz": 0.0}}}


@pytest.fixture(scope="module")
def ground_entry():
    """The whipple plant with the planner's angle in the ground plane (a registry option)."""
    if "whipple-ground" not in plants.PLANTS:
        plants.PLANTS.add("whipple-ground", "whipple, steering given in the ground plane", module=whipple_plant,
                          ground_steering=True)
    return plants.PLANTS["whipple-ground"]


def test_collapse_in_the_engine_is_the_papers_corrected_equation(ground_entry):
    """The paper's scenario (lemniscate, sinusoidal speed, its four controllers) on the
    collapsed whipple plant, steering in the ground plane, against the paper plant's run:
    every recorded sample of theta, theta', tau and C, and the summaries, agree to 1e-9."""
    data = study_dict("paper")
    data.pop("uncertainty", None)
    paper = prepare(scenario_from_dict(data))
    data["plant"] = _one_body_plant_dict(data["scooter"])
    multi = prepare(scenario_from_dict(data))
    rows = multi.params.copy()
    rows[:, engine.P["plant"]] = plants.code(ground_entry.name)
    n = len(rows)
    slots = np.arange(n)
    a = engine.run_batch(paper.grid, paper.params, slots, 10)
    b = engine.run_batch(multi.grid, rows, slots, 10)
    assert np.array_equal(a.record_len, b.record_len) and a.record_len.min() > 100
    for name in ("theta", "theta_dot", "tau", "c_true"):
        x, y = a.records[..., engine.R[name]], b.records[..., engine.R[name]]
        assert np.max(np.abs(x - y)) <= 1e-9 * (1.0 + np.max(np.abs(x))), name
    np.testing.assert_array_equal(b.records[..., engine.R["steer_torque"]], 0.0 * b.records[..., 0])
    for name in ("theta_max", "theta_dot_max", "tau_peak", "c_tilde_sq_sup"):
        np.testing.assert_allclose(b.summary[:, engine.S[name]], a.summary[:, engine.S[name]], rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(b.summary[:, engine.S["fallen"]], a.summary[:, engine.S["fallen"]])
    # holding the handlebar angle instead (the scenario's whipple plant) turns tighter when leaning
    c = engine.run_batch(multi.grid, multi.params, slots, 10)
    assert np.max(np.abs(c.records[..., engine.R["theta"]] - a.records[..., engine.R["theta"]])) > 1e-4


def _bicycle_scenario(h=0.005, duration=4.0):
    return scenario_from_dict({
        "duration": duration, "time_step": h, "plant": {"type": "whipple"},
        "scooter": {"mass": 85.0, "com_height": 0.9, "com_distance": 0.3, "roll_inertia": 9.2, "wheelbase": 1.02},
        "initial": {"roll_deg": 3.0, "roll_rate_deg_s": 0.0},
        "inputs": {"speed": {"type": "sinusoid", "mean": 4.0, "amplitude": 0.5, "angular_frequency_rad_s": 1.0,
                             "phase_deg": 0.0},
                   "steering": {"type": "sine", "amplitude_deg": 4.0, "frequency_hz": 0.5}},
        "analysis": {"settle_time": 0.0, "output_interval": 0.05},
        "controllers": [{"name": "PD", "law": "pd", "kp": 2000.0, "kd": 300.0}],
    })


def test_whipple_run_against_solve_ivp_of_the_roll_equation():
    """The benchmark bicycle under PD, sinusoidal handlebar angle and speed: the engine's run
    against DOP853 (rtol 1e-10) of whipple.roll_dynamics (its own iterative pitch solve,
    analytic handlebar rates); RK4's fourth order at 10 and 5 ms."""
    from scipy.integrate import solve_ivp

    p = parameter_vector(WhipplePlant(type="whipple"), 9.81)
    amp, f = math.radians(4.0), 2 * math.pi * 0.5

    def rhs(t, y):
        th, om = y
        v, vd = 4.0 + 0.5 * math.sin(t), 0.5 * math.cos(t)
        d, dd, ddd = amp * math.sin(f * t), amp * f * math.cos(f * t), -amp * f * f * math.sin(f * t)
        return [om, whipple.roll_dynamics(th, om, d, dd, ddd, v, vd, -2000.0 * th - 300.0 * om, 0.0, p)[0]]

    errs = []
    for h in (0.01, 0.005):
        res = simulate(_bicycle_scenario(h))
        ts = res.timeseries
        t = ts["time_s"].to_numpy()
        ref = solve_ivp(rhs, (0, t[-1]), [math.radians(3.0), 0.0], method="DOP853", rtol=1e-10, atol=1e-12,
                        t_eval=t).y
        errs.append(np.max(np.abs(ts["theta_rad"].to_numpy() - ref[0])))
        # the steer torque column: the reference's torque at the recorded states
        k = len(t) // 2
        v, vd = 4.0 + 0.5 * math.sin(t[k]), 0.5 * math.cos(t[k])
        d, dd, ddd = amp * math.sin(f * t[k]), amp * f * math.cos(f * t[k]), -amp * f * f * math.sin(f * t[k])
        th, om = ts["theta_rad"].iloc[k], ts["theta_dot_rad_s"].iloc[k]
        want = whipple.roll_dynamics(th, om, d, dd, ddd, v, vd, ts["tau_Nm"].iloc[k], 0.0, p)[1]
        assert ts["steer_torque_Nm"].iloc[k] == pytest.approx(want, rel=1e-8, abs=1e-9)
    assert errs[-1] < 1e-8 and 3.5 < math.log2(errs[0] / errs[1]) < 4.5, errs
    s = res.summary.iloc[0]
    assert s["steer_torque_peak_Nm"] >= abs(ts["steer_torque_Nm"]).max() * (1 - 1e-12)
    assert 0 < s["steer_torque_rms_Nm"] <= s["steer_torque_peak_Nm"]
    b = res.bounds
    assert b["assumptions"].str.contains("plant: whipple").all() and not b["guarantee"].any()


def test_the_steering_acceleration_series_against_the_closed_form():
    """w = dy/dt of the input grid (a fourth-order difference) against the sine's closed form."""
    from escooter_cli.inputs import Planner

    sc = _bicycle_scenario()
    grid = engine.InputGrid.from_planner(Planner(sc.inputs), sc.duration, sc.time_step, steer_acceleration=True)
    t = np.arange(grid.x.size) * 0.5 * sc.time_step
    amp, f = math.radians(4.0), 2 * math.pi * 0.5
    d, dd, ddd = amp * np.sin(f * t), amp * f * np.cos(f * t), -amp * f * f * np.sin(f * t)
    T = np.tan(d)
    want = ddd * (1 + T * T) + 2 * T * (1 + T * T) * dd * dd
    np.testing.assert_allclose(grid.w, want, rtol=0, atol=1e-10 * np.max(np.abs(want)))
    assert engine.InputGrid.from_planner(Planner(sc.inputs), sc.duration, sc.time_step).w is None


@pytest.mark.parametrize("change, field", [
    (lambda d: d["inputs"].update(steering={"type": "triangle", "amplitude_deg": 5.0, "period": 4.0}),
     "inputs.steering"),
    (lambda d: (d["inputs"].pop("steering"), d["inputs"].update(path={"type": "lane_change"})), "inputs.path"),
    # a momentum wheel is taken, but not with what the plant's equations cannot take
    (lambda d: (d["controllers"][0].update(actuator={"type": "momentum_wheel", "inertia": 0.02, "torque_max": 50.0}),
                d.update(disturbances={"camber_deg": 2.0})), "disturbances.camber"),
    (lambda d: (d["controllers"][0].update(actuator={"type": "momentum_wheel", "inertia": 0.02, "torque_max": 50.0}),
                d["inputs"].update(steering={"type": "triangle", "amplitude_deg": 5.0, "period": 4.0})),
     "inputs.steering"),
])
def test_inputs_the_whipple_plant_cannot_take_are_refused(cli, tmp_path, change, field):
    data = yaml.safe_load(yaml.safe_dump(_bicycle_scenario().model_dump(mode="json", exclude_none=True)))
    change(data)
    path = write_yaml(tmp_path / "s.yaml", data)
    res = cli("simulate", path, "--out", tmp_path / "o")
    assert res.exit_code == 2 and field in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert not (tmp_path / "o").exists()
    with pytest.raises(ScenarioError):
        scenario_from_dict(data)


def test_a_whipple_run_has_the_same_numbers_alone_and_in_a_long_batch():
    """The whipple plant's batches are not padded (its step loop is scalar, VECTORISED =
    False): a run integrated alone, in a batch of 3 and in a batch of 130 (beyond the padded
    vector loop's minimum, PAD_MIN) gives bit-identical summaries and time series."""
    entry = plants.PLANTS["whipple"]
    assert not engine.vectorised_plant(entry) and engine.padded_size(3, False) == 3
    prep = prepare(_bicycle_scenario(duration=1.0))
    base = prep.params[0]
    n = engine.PAD_MIN + 2
    rows = np.repeat(base[None, :], n, axis=0)
    rows[:, engine.P["theta0"]] = np.radians(np.linspace(1.0, 6.0, n))
    alone = [engine.run_batch(prep.grid, rows[k:k + 1], np.zeros(1, np.int64), 5) for k in (0, 7, n - 1)]
    three = engine.run_batch(prep.grid, rows[[0, 7, n - 1]], np.arange(3), 5)
    long = engine.run_batch(prep.grid, rows, np.where(np.isin(np.arange(n), [0, 7, n - 1]),
                                                     np.cumsum(np.isin(np.arange(n), [0, 7, n - 1])) - 1, -1), 5)
    for j, (k, one) in enumerate(zip((0, 7, n - 1), alone)):
        assert one.record_len[0] == 41   # 1 s at 5 ms, every 5th step and t = 0
        for other, row in ((three, j), (long, k)):
            np.testing.assert_array_equal(other.summary[row], one.summary[0])
        np.testing.assert_array_equal(three.records[j], one.records[0])
        np.testing.assert_array_equal(long.records[j], one.records[0])
