"""A momentum wheel's power and energy, and its motor's torque-speed curve, against closed forms.

The runs below hold the frame almost still (a roll inertia of 10^9 kg m^2) with a command
far beyond the motor's torque, so the motor delivers its limit for the whole run and the
wheel's speed has a closed form: I_w w' = t_m, with t_m constant or falling with w.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
from scipy.integrate import simpson, solve_ivp

from escooter_cli import model
from escooter_cli.scenario import scenario_from_dict
from escooter_cli.simulation import J_PER_WH, simulate
from escooter_cli.units import RPM

from .conftest import study_dict

DEG = np.pi / 180


def still_frame(actuator: dict, duration: float = 2.0, step: float = 0.001) -> dict:
    """A frame that barely moves: PD at 5 deg commands -26 N m, far beyond the motor, whose
    torque on the wheel is then +its limit; straight running, no centrifugal torque."""
    return {"duration": duration, "time_step": step, "initial": {"roll_deg": 5.0},
            "scooter": {"roll_inertia": 1e9},
            "inputs": {"path": {"type": "straight"}, "speed": {"type": "constant", "speed": 3.0}},
            "analysis": {"output_interval": step, "settle_time": 0.0},
            "controllers": [{"name": "W", "law": "pd", "kp": 300.0, "kd": 80.0,
                             "actuator": {"type": "momentum_wheel", **actuator}}]}


def run(d):
    r = simulate(scenario_from_dict(d))
    return r, r.summary.iloc[0], r.timeseries


def test_constant_torque_from_rest_closed_form():
    """t_m = T from rest: w = T t / I, p = T w, E = T^2 t^2 / (2 I), p_rms = T^2 t / (I sqrt 3),
    the wheel's momentum T t; all the time at the torque limit (the top fifth of the duty)."""
    T, inertia, t = 2.0, 0.04, 2.0
    r, s, ts = run(still_frame({"inertia": inertia, "torque_max": T}, duration=t))
    assert s["status"] == "ok"
    assert ts["wheel_speed_rpm"].iloc[-1] * RPM == pytest.approx(T * t / inertia, rel=1e-8)
    energy = T**2 * t**2 / (2 * inertia)
    assert s["energy_J"] == pytest.approx(energy, rel=1e-8)
    assert s["energy_drawn_J"] == pytest.approx(energy, rel=1e-8)
    assert s["energy_Wh"] == pytest.approx(energy / 3600.0, rel=1e-8)
    # the peak is taken at step points: the last one is t
    assert s["power_peak_W"] == pytest.approx(T**2 * t / inertia, rel=1e-8)
    assert s["power_rms_W"] == pytest.approx(T**2 * t / (inertia * np.sqrt(3.0)), rel=1e-8)
    assert s["wheel_momentum_peak_Nms"] == pytest.approx(T * t, rel=1e-8)
    assert s["duty_80_100pct_frac"] == 1.0 and s["duty_0_20pct_frac"] == 0.0
    assert s["distance_m"] == pytest.approx(3.0 * t)
    assert s["energy_drawn_Wh_per_km"] == pytest.approx(energy / 3600.0 / (3.0 * t / 1000.0), rel=1e-8)


def test_regeneration_and_efficiency_closed_form():
    """From -w0 the constant torque T brakes the wheel to rest (giving back I w0^2 / 2) and
    then drives it: the drawn energy I w_end^2 / 2 / eta; net, eta times the braking
    energy comes back."""
    T, inertia, t, w0_rpm, eta = 2.0, 0.01, 2.0, -1500.0, 0.8
    r, s, ts = run(still_frame({"inertia": inertia, "torque_max": T, "initial_speed_rpm": w0_rpm,
                                "efficiency": eta}, duration=t))
    w0 = w0_rpm * RPM
    w_end = w0 + T * t / inertia
    assert w0 < 0 < w_end  # a braking phase, then a driving one
    brake = -0.5 * inertia * w0**2
    drive = 0.5 * inertia * w_end**2
    assert s["energy_drawn_J"] == pytest.approx(drive / eta, rel=1e-7)
    assert s["energy_J"] == pytest.approx(drive / eta + eta * brake, rel=1e-7)
    assert s["energy_drawn_Wh"] * J_PER_WH == pytest.approx(drive / eta, rel=1e-7)
    assert s["power_peak_W"] == pytest.approx(T * max(abs(w0), abs(w_end)), rel=1e-8)


def test_power_is_the_work_into_the_wheel_and_the_frame():
    """On the paper's path, no limit: int t_m w dt (w relative to the frame) equals the change
    of the wheel's kinetic energy I_w (w + theta')^2 / 2 plus the work int tau theta' dt of
    the torque tau = -t_m on the frame, from the 1 ms record (Simpson's rule)."""
    d = copy.deepcopy(study_dict("paper"))
    d["duration"] = 6.0
    d["analysis"]["output_interval"] = 0.001
    d["controllers"] = [{"name": "W", "law": "pd_fl", "kp": 300.0, "kd": 80.0,
                         "actuator": {"type": "momentum_wheel", "inertia": 0.04}}]
    r, s, ts = run(d)
    w_abs = ts["theta_dot_rad_s"] + ts["wheel_speed_rpm"] * RPM
    kinetic = 0.5 * 0.04 * (w_abs.iloc[-1] ** 2 - w_abs.iloc[0] ** 2)
    frame_work = simpson(ts["tau_Nm"] * ts["theta_dot_rad_s"], x=ts["time_s"])
    assert abs(kinetic) > 1.0  # the wheel did work
    assert s["energy_J"] == pytest.approx(kinetic + frame_work, rel=1e-7, abs=1e-9 * abs(kinetic))
    power = -ts["tau_Nm"] * ts["wheel_speed_rpm"] * RPM
    assert s["power_peak_W"] == pytest.approx(power.abs().max(), rel=1e-12)
    assert s["power_rms_W"] == pytest.approx(np.sqrt(simpson(power**2, x=ts["time_s"]) / 6.0), rel=1e-6)
    drive = simpson(np.maximum(power, 0.0), x=ts["time_s"])
    assert s["energy_drawn_J"] == pytest.approx(drive, rel=1e-6)


def test_motor_curve_closed_form():
    """The line T_stall (1 - |w| / w_nl) at speeds, and the engine's evaluation of a table
    (segments clipped and summed) against numpy's interpolation."""
    ts_, wn = 20.0, 4000.0 * RPM
    w = np.array([0.0, 0.25, 0.5, 1.0, 2.0]) * wn
    lin = model.motor_drive_torque(w, [0.0, wn], [ts_, 0.0])
    assert np.allclose(lin, ts_ * np.clip(1 - w / wn, 0, None), rtol=0, atol=1e-12)
    assert model.motor_drive_torque(-0.5 * wn, [0.0, wn], [ts_, 0.0]) == pytest.approx(10.0)
    # driving (t_m w > 0) the curve binds, braking the peak
    assert model.motor_torque_limit(1.0, 0.5 * wn, 10.0, 20.0) == 10.0
    assert model.motor_torque_limit(-1.0, 0.5 * wn, 10.0, 20.0) == 20.0
    assert model.motor_torque_limit(1.0, -0.5 * wn, 10.0, 20.0) == 20.0


def test_linear_motor_spins_up_as_its_closed_form():
    """Driving from rest, I w' = T_s (1 - w / w_nl): w = w_nl (1 - exp(-t / tau_m)),
    tau_m = I w_nl / T_s, and E = T_s w_nl tau_m ((1 - e^-x) - (1 - e^-2x) / 2), x = t / tau_m."""
    T, inertia, wn_rpm, t = 2.0, 0.04, 1000.0, 3.0
    r, s, ts = run(still_frame({"inertia": inertia, "motor": {"stall_torque": T, "no_load_speed_rpm": wn_rpm}},
                               duration=t))
    wn = wn_rpm * RPM
    tau_m = inertia * wn / T
    w = wn * (1 - np.exp(-ts["time_s"] / tau_m))
    assert np.max(np.abs(ts["wheel_speed_rpm"] * RPM - w)) < 1e-8 * wn
    # the torque on the frame is minus the curve's torque at the wheel's speed
    assert np.allclose(-ts["tau_Nm"], T * (1 - ts["wheel_speed_rpm"] / wn_rpm), rtol=0, atol=1e-9)
    x = t / tau_m
    energy = T * wn * tau_m * ((1 - np.exp(-x)) - 0.5 * (1 - np.exp(-2 * x)))
    assert s["energy_J"] == pytest.approx(energy, rel=1e-8)
    assert s["torque_limit_time_s"] == pytest.approx(t, rel=1e-9)


def test_motor_brakes_with_its_stall_torque_and_a_table_drives():
    """From -w0 beyond the no-load speed the motor brakes with its peak torque (the current
    limit), then drives along its table; the wheel's speed against solve_ivp of
    I w' = limit(w) with numpy's interpolation of the table."""
    inertia, t = 0.01, 2.5
    table = {"speed_rpm": [0.0, 500.0, 1500.0, 2500.0], "torque_Nm": [1.5, 1.5, 0.5, 0.0], "scale": 2.0}
    r, s, ts = run(still_frame({"inertia": inertia, "initial_speed_rpm": -3000.0, "motor": table}, duration=t))
    knots_w = np.array(table["speed_rpm"]) * RPM
    knots_t = np.array(table["torque_Nm"]) * 2.0

    def f(_, y):
        w = y[0]
        drive = model.motor_drive_torque(w, knots_w, knots_t)
        return [float(model.motor_torque_limit(1.0, w, drive, knots_t.max())) / inertia]

    ref = solve_ivp(f, (0, t), [-3000.0 * RPM], t_eval=ts["time_s"].to_numpy(), rtol=1e-12, atol=1e-12,
                    max_step=1e-3)
    w = ts["wheel_speed_rpm"].to_numpy() * RPM
    assert w[0] < 0 < w[-1]
    assert np.max(np.abs(w - ref.y[0])) < 1e-5 * 3000 * RPM  # the curve's kinks cost RK4 its order
    brake = -0.5 * inertia * (3000.0 * RPM) ** 2
    assert s["energy_J"] - s["energy_drawn_J"] == pytest.approx(brake, rel=1e-6)


def test_the_envelope_holds_in_a_leaning_run():
    """On the momentum-wheel study's path with a small motor: every recorded |tau| within the
    curve where the motor drives and within the stall torque where it brakes."""
    d = copy.deepcopy(study_dict("momentum_wheel"))
    d.pop("uncertainty")
    d["duration"] = 8.0
    d["analysis"]["output_interval"] = 0.001
    motor = {"stall_torque": 8.0, "no_load_speed_rpm": 1200.0}
    d["controllers"] = [dict(d["controllers"][1], actuator={"type": "momentum_wheel", "inertia": 0.04,
                                                            "motor": motor})]
    r, s, ts = run(d)
    w, tau = ts["wheel_speed_rpm"].to_numpy(), ts["tau_Nm"].to_numpy()
    drive = -tau * w > 0
    curve = 8.0 * np.clip(1 - np.abs(w) / 1200.0, 0, None)
    assert drive.any() and (~drive).any() and s["torque_limit_time_s"] > 0
    assert np.all(np.abs(tau[drive]) <= curve[drive] + 1e-9)
    assert np.all(np.abs(tau) <= 8.0 + 1e-12)


@pytest.mark.parametrize("motor,words", [
    ({"stall_torque": 20.0}, "needs stall_torque and no_load_speed_rpm (missing: no_load_speed_rpm)"),
    ({"stall_torque": -1.0, "no_load_speed_rpm": 100.0}, "stall_torque"),
    ({"stall_torque": 2.0, "no_load_speed_rpm": 100.0, "speed_rpm": [0, 1], "torque_Nm": [1, 0]}, "not both"),
    ({"speed_rpm": [10.0, 20.0], "torque_Nm": [1.0, 0.0]}, "the first speed is 10; it must be 0"),
    ({"speed_rpm": [0.0, 20.0, 20.0], "torque_Nm": [1.0, 1.0, 0.0]}, "20 after 20; speeds must be strictly"),
    ({"speed_rpm": [0.0, 20.0], "torque_Nm": [1.0, -1.0]}, "torque_Nm: -1; torques must be >= 0"),
    ({"speed_rpm": [0.0, 20.0], "torque_Nm": [1.0]}, "speed_rpm has 2 rows, torque_Nm 1"),
    ({"speed_rpm": [float(k) for k in range(9)], "torque_Nm": [1.0] * 9}, "9 rows; a motor table has 2 to 8"),
    ({"stall_torque": 2.0, "no_load_speed_rpm": 100.0, "scale": 0.0}, "scale"),
])
def test_bad_motors_are_refused(cli, tmp_path, motor, words):
    import yaml

    d = still_frame({"inertia": 0.04, "motor": motor})
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(d))
    res = cli("validate", path)
    assert res.exit_code == 2
    assert "motor" in res.stderr and words in res.stderr
    assert "Traceback" not in res.stderr


@pytest.mark.parametrize("actuator,words", [
    ({"type": "momentum_wheel", "inertia": 0.04, "torque_max": 5.0,
      "motor": {"stall_torque": 2.0, "no_load_speed_rpm": 100.0}}, "torque_max 5 and motor: give one"),
    ({"type": "saturated", "torque_max": 5.0, "motor": {"stall_torque": 2.0, "no_load_speed_rpm": 100.0}},
     "do(es) not apply to an actuator of type saturated"),
    ({"type": "momentum_wheel", "inertia": 0.04, "efficiency": 1.5}, "efficiency"),
])
def test_bad_actuators_are_refused(cli, tmp_path, actuator, words):
    import yaml

    d = still_frame({})
    d["controllers"][0]["actuator"] = actuator
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(d))
    res = cli("validate", path)
    assert res.exit_code == 2 and words in res.stderr and "Traceback" not in res.stderr


def test_sweeping_the_motor_size_scales_its_torque():
    """sweep param on actuator.motor.scale: each point's torque limit is scale x the stall
    torque (the command exceeds it at every point)."""
    from escooter_cli.sweep import sweep_param

    d = still_frame({"inertia": 0.04, "motor": {"stall_torque": 2.0, "no_load_speed_rpm": 1000.0}}, duration=0.5)
    res = sweep_param(scenario_from_dict(d), "controllers.W.actuator.motor.scale", np.array([0.5, 1.0, 3.0]))
    t = res.table
    assert np.allclose(t["tau_peak_max_Nm"], [1.0, 2.0, 6.0], rtol=1e-12)
    # the drawn energy grows with the motor: E of the spin-up (closed form) at each size
    T = np.array([1.0, 2.0, 6.0])
    wn = 1000.0 * RPM
    x = 0.5 / (0.04 * wn / T)
    energy = T * wn * (0.04 * wn / T) * ((1 - np.exp(-x)) - 0.5 * (1 - np.exp(-2 * x)))
    assert np.allclose(t["energy_drawn_q95_Wh"] * 3600.0, energy, rtol=1e-7)


def test_torque_speed_figure_draws_the_motor_envelope():
    """The figure's envelope is the motor's curve times its scale (drive) and its peak (brake)."""
    import matplotlib

    matplotlib.use("Agg")
    from escooter_cli import plots

    d = still_frame({"inertia": 0.04, "speed_max_rpm": 1500.0,
                     "motor": {"stall_torque": 2.0, "no_load_speed_rpm": 1000.0, "scale": 1.5}}, duration=0.2)
    r, s, ts = run(d)
    fig = plots.torque_speed_figure(r.scenario, ts)
    lines = {ln.get_label(): ln for ln in fig.axes[0].get_lines()}
    w, drive = lines["limit, driving"].get_data()
    assert np.allclose(drive, 3.0 * np.clip(1 - np.asarray(w) / 1000.0, 0, None), atol=1e-12)
    assert np.allclose(lines["limit, braking"].get_data()[1], 3.0)
    assert w.max() == 1500.0
    pts = lines["driving (p > 0)"].get_data()
    assert len(pts[0]) == len(ts) - 1  # every point but the first (at rest: no power) drives


def test_a_sampled_efficiency_applies_to_each_run():
    """actuator.efficiency sampled in a Monte Carlo study: each run's drawn energy is the
    closed-form mechanical energy over its own efficiency."""
    from escooter_cli.montecarlo import run_montecarlo

    T, inertia, t = 2.0, 0.04, 0.5
    d = still_frame({"inertia": inertia, "torque_max": T}, duration=t)
    d["uncertainty"] = {"runs": 6, "seed": 3, "parameters": {
        "controllers.W.actuator.efficiency": {"distribution": "uniform", "low": 0.5, "high": 1.0}}}
    res = run_montecarlo(scenario_from_dict(d))
    runs = res.runs
    col = next(c for c in runs.columns if "efficiency" in c)
    eta = runs[col].to_numpy()
    assert eta.min() >= 0.5 and eta.max() <= 1.0 and np.ptp(eta) > 0.05
    mech = T**2 * t**2 / (2 * inertia)
    assert np.allclose(runs["energy_drawn_J"], mech / eta, rtol=1e-8)
    assert np.allclose(runs["energy_J"], mech / eta, rtol=1e-8)  # no braking: nothing comes back
