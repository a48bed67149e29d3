"""Scenario values to engine parameter rows, and back.

:func:`build_params` turns one controller of a scenario (with per-run sampled values or
factors) into the engine's parameter rows (see :data:`escooter_cli.engine.P`);
:func:`final_values` reads the per-run values back from the rows, in scenario units, for
range checks and runs.csv. Every study (deterministic, Monte Carlo, sweep, rare events)
builds its runs here.
"""

from __future__ import annotations

import numpy as np

from . import engine, model, plants
from ._fields import field_unit
from .engine import P
from .control import ACTUATORS, LAWS
from .inputs import Planner
from .plants.params import engine_columns, run_columns, with_values
from .scenario import Controller, Disturbances, Scenario, key_field, plant_value
from .units import DEG, RPM, internal  # noqa: F401 - RPM re-exported


SCOOTER_KEYS = ("mass", "com_height", "com_distance", "roll_inertia", "wheelbase")
_MEASUREMENT_COLUMNS = {
    "speed_scale": "speed_scale", "speed_bias": "speed_bias", "steering_bias_deg": "steering_bias",
    "roll_bias_deg": "roll_bias", "roll_rate_bias_deg_s": "roll_rate_bias",
    "steering_rate_bias_deg_s": "steering_rate_bias", "speed_noise_std": "noise_speed",
    "steering_noise_std_deg": "noise_steering", "steering_rate_noise_std_deg_s": "noise_steering_rate",
    "roll_noise_std_deg": "noise_roll", "roll_rate_noise_std_deg_s": "noise_roll_rate",
}


def build_params(scenario: Scenario, ctrl: Controller, path_mode: bool, n: int = 1,
                 values: dict[str, np.ndarray] | None = None, factors: dict[str, np.ndarray] | None = None,
                 estimates_mode: str = "fixed") -> np.ndarray:
    """Engine parameter rows for ``n`` runs of one controller.

    Parameters
    ----------
    path_mode : the inputs come from a path (the planner steers with the estimated wheelbase)
    values : absolute per-run values overriding the scenario, keyed ``scooter.mass``,
        ``initial.roll_deg`` (scenario level) or ``kp``, ``estimates.mass``,
        ``measurement.roll_bias_deg`` (this controller); scenario units (degrees), which
        the rows hold in the engine's (radians: see :func:`escooter_cli.units.internal`)
    factors : per-run multipliers applied after ``values`` (relative distributions)
    estimates_mode : ``fixed`` (estimates as the scenario says) or ``relative_to_truth``
        (each estimate keeps its nominal ratio to the run's true value)
    """
    values = values or {}
    factors = factors or {}

    def get(key, default):
        """Per-run values of a key: sampled (values), else default (a scalar or per-run
        array), times its relative factors."""
        v = values.get(key)
        out = np.broadcast_to(np.asarray(default if v is None else v, float), (n,)).copy()
        f = factors.get(key)
        return out if f is None else out * np.asarray(f, float)

    def si(key, default):
        """:func:`get` in the unit the engine keeps the key in (radians for degrees)."""
        out = get(key, default)
        return out if _TO_ENGINE[key] == 1.0 else out * _TO_ENGINE[key]

    sc, nominal_est, meas = scenario.scooter, scenario.estimates(ctrl), ctrl.measurement
    truth = {k: get(f"scooter.{k}", getattr(sc, k)) for k in SCOOTER_KEYS}
    est = {}
    for k in SCOOTER_KEYS:
        base = getattr(nominal_est, k)
        if estimates_mode == "relative_to_truth" and getattr(sc, k) != 0:
            base = truth[k] * (base / getattr(sc, k))
        est[k] = get(f"estimates.{k}", base)
    kp, kd = get("kp", ctrl.kp), get("kd", ctrl.kd)
    delay = get("delay", ctrl.delay)
    g = scenario.gravity
    M = model.total_roll_inertia(truth["roll_inertia"], truth["mass"], truth["com_height"])
    G = model.gravity_torque(truth["mass"], truth["com_height"], g)
    # the plant section's columns, per run where the uncertainty section samples its keys
    # (plant.trail): each run's plant model, validated, then its engine columns
    sampled = [k for k in dict.fromkeys((*values, *factors)) if k.startswith("plant.")]
    if sampled:
        plant_cols = run_columns(with_values(scenario.plant, {k: get(k, plant_value(scenario.plant, k))
                                                              for k in sampled}, n, validate=False), g)
    else:
        plant_cols = engine_columns(scenario.plant, g)
    if scenario.plant.type == "whipple":
        if sampled:
            M, G = plants.PLANTS["whipple"].module.linear_terms(
                lambda name: np.full(n, g) if name == "gravity" else plant_cols[name])
        else:
            M, G = (np.full(n, x) for x in plant_linear_terms(scenario))
    fl = ctrl.law == "pd_fl"
    g_hat = model.gravity_torque(est["mass"], est["com_height"], g) if fl else np.zeros(n)
    k_eff = model.upright_stiffness(kp, G, g_hat)
    if scenario.analysis.settle_time == "auto":
        with np.errstate(all="ignore"):  # a degenerate loop is refused by model_checks
            settle = np.asarray(model.default_settle_time(M, kd, k_eff), float) * np.ones(n)
    else:
        settle = np.full(n, float(scenario.analysis.settle_time))
    settle = settle_on_lattice(scenario, settle)
    rows = np.zeros((n, engine.N_PARAMS))
    cols = {
        "mass": truth["mass"], "com_height": truth["com_height"], "com_distance": truth["com_distance"],
        "roll_inertia": truth["roll_inertia"], "wheelbase": truth["wheelbase"], "gravity": g,
        "sign": model.model_sign(scenario.model), "plant": plants.code(plants.engine_plant(scenario.plant.type)),
        "theta0": si("initial.roll_deg", scenario.initial.roll_deg),
        "theta_dot0": si("initial.roll_rate_deg_s", scenario.initial.roll_rate_deg_s),
        "law": getattr(engine, LAWS[ctrl.law].engine_code), "kp": kp, "kd": kd,
        "est_mass": est["mass"], "est_com_height": est["com_height"], "est_com_distance": est["com_distance"],
        "est_roll_inertia": est["roll_inertia"], "est_wheelbase": est["wheelbase"],
        "alpha": est["wheelbase"] if path_mode else 1.0,
        "settle_time": settle, "fall_angle": scenario.analysis.fall_angle_deg * DEG,
        "update_steps": _update_steps(scenario, ctrl, delay),
        "delay_steps": np.round(delay / scenario.time_step),
        "lean": 1.0 if ctrl.reference == "lean" else 0.0,
        "reference_omega": si("reference_bandwidth_hz", ctrl.reference_bandwidth_hz),
    }
    dist = scenario.disturbances or Disturbances()
    cols.update({col: si(f"disturbances.{key}", getattr(dist, key)) for key, col in _DISTURBANCE_COLUMNS.items()})
    cols.update(plant_cols)
    act = ctrl.actuator
    code = getattr(engine, ACTUATORS[act.type].engine_code)
    cols.update({
        "actuator": code,
        "torque_max": get("actuator.torque_max", act.torque_max if act.torque_max is not None else np.inf),
        "lag_time_constant": get("actuator.time_constant", act.time_constant or 1.0),
        "wheel_inertia": get("actuator.inertia", act.inertia or 1.0),
        "wheel_speed_max": si("actuator.speed_max_rpm",
                              act.speed_max_rpm if act.speed_max_rpm is not None else np.inf),
        "wheel_speed0": si("actuator.initial_speed_rpm", act.initial_speed_rpm),
    })
    cols.update(motor_columns(act))
    cols["efficiency"] = get("actuator.efficiency", act.efficiency)
    for key, col in _MEASUREMENT_COLUMNS.items():
        cols[col] = si(f"measurement.{key}", getattr(meas, key))
    for k, v in cols.items():
        rows[:, P[k]] = v
    return rows


def motor_columns(act) -> dict[str, float]:
    """The parameter columns of a momentum wheel's motor curve (``motor`` 0 without one):
    its knots in the engine's units (rad/s, N m), the last one repeated 1 rad/s apart
    beyond the table's end, and its scale; torque_max is the curve's peak times the scale."""
    cols = {"motor": 0.0, "motor_scale": 1.0, "efficiency": act.efficiency}
    cols.update({f"motor_knot_{q}_{k}": 0.0 for q in ("speed", "torque") for k in range(model.MOTOR_KNOTS)})
    if act.motor is None:
        return cols
    speeds, torques = act.motor.knots()
    w = [x * RPM for x in speeds]
    while len(w) < model.MOTOR_KNOTS:
        w.append(w[-1] + 1.0)
        torques.append(torques[-1])
    cols.update({"motor": 1.0, "motor_scale": act.motor.scale, "torque_max": act.motor.peak_torque})
    cols.update({f"motor_knot_speed_{k}": w[k] for k in range(model.MOTOR_KNOTS)})
    cols.update({f"motor_knot_torque_{k}": torques[k] for k in range(model.MOTOR_KNOTS)})
    return cols


def _update_steps(scenario: Scenario, ctrl: Controller, delay: np.ndarray) -> np.ndarray:
    """Integration steps per control update, per run (0: continuous-time control; a delayed
    continuous controller updates every step)."""
    if ctrl.control_rate_hz is None:
        return np.where(np.asarray(delay) > 0, 1.0, 0.0)
    return np.full(np.shape(delay), float(round(1.0 / (ctrl.control_rate_hz * scenario.time_step))))


#: Parameter columns of the route's disturbances: key of the disturbances section -> column.
_DISTURBANCE_COLUMNS = {
    "camber_deg": "camber", "impulse": "impulse", "impulse_time": "impulse_time",
    "impulse_duration": "impulse_duration", "gust_force": "gust_force", "gust_height": "gust_height",
    "gust_start": "gust_start", "gust_duration": "gust_duration",
    "shimmy_amplitude_deg": "shimmy_amplitude", "shimmy_frequency_hz": "shimmy_omega", "shimmy_phase_deg": "shimmy_phase",
}

#: Parameter columns of the per-controller scalar keys and sections: relative key ->
#: column; what build_params writes and final_values reads back.
_KEY_COLUMNS = {
    **{f"scooter.{k}": k for k in SCOOTER_KEYS},
    "initial.roll_deg": "theta0", "initial.roll_rate_deg_s": "theta_dot0",
    "kp": "kp", "kd": "kd",
    "reference_bandwidth_hz": "reference_omega",
    **{f"estimates.{k}": f"est_{k}" for k in SCOOTER_KEYS},
    **{f"measurement.{k}": c for k, c in _MEASUREMENT_COLUMNS.items()},
    "actuator.torque_max": "torque_max", "actuator.time_constant": "lag_time_constant",
    "actuator.inertia": "wheel_inertia", "actuator.speed_max_rpm": "wheel_speed_max",
    "actuator.initial_speed_rpm": "wheel_speed0", "actuator.efficiency": "efficiency",
    **{f"disturbances.{k}": c for k, c in _DISTURBANCE_COLUMNS.items()},
}


def key_unit(key: str) -> str:
    """The unit the scenario records for a relative key (``scooter.mass``: kg, ``kp``,
    ``actuator.speed_max_rpm``: rpm; see :func:`escooter_cli.scenario.key_field`)."""
    full = key if key.split(".")[0] in ("scooter", "initial", "disturbances") else f"controllers.NAME.{key}"
    return field_unit(key_field(full)[0])


#: engine units per scenario unit of each key of _KEY_COLUMNS, from the unit its field records
_TO_ENGINE = {k: internal(key_unit(k))[1] for k in _KEY_COLUMNS}


def final_values(scenario: Scenario, params: np.ndarray) -> dict[str, np.ndarray]:
    """Per-run values in scenario units, by relative key (``scooter.mass``, ``kp``,
    ``actuator.inertia``, ...), read back from engine parameter rows: what each run was
    simulated with, for range checks and runs.csv. The delay is the simulated one (whole
    integration steps)."""
    out = {k: params[:, engine.P[c]] / _TO_ENGINE[k] for k, c in _KEY_COLUMNS.items()}
    out["delay"] = params[:, engine.P["delay_steps"]] * scenario.time_step
    return out


def controller_params(scenario: Scenario, ctrl: Controller, planner: Planner) -> np.ndarray:
    """The engine's parameter row for one controller on the scenario's true scooter."""
    return build_params(scenario, ctrl, planner.path_mode, 1)[0]

def settle_on_lattice(scenario: Scenario, settle):
    """The settle time [s] as it is, or with ``time_step: auto`` rounded up to the study's
    time lattice (see :mod:`escooter_cli.autostep`), so that the window of the measured
    peaks starts at the same time at every step the choice compares."""
    lattice = scenario._step_lattice
    if lattice is None:
        return settle
    with np.errstate(all="ignore"):
        return np.ceil(np.asarray(settle, float) / lattice - 1e-9) * lattice


def plant_linear_terms(scenario: Scenario) -> tuple[float, float]:
    """M [kg m^2] and G [N m] of the linearised upright loop of a scenario's whipple plant."""
    cols = engine_columns(scenario.plant, scenario.gravity)
    cols["gravity"] = scenario.gravity
    M, G = plants.PLANTS["whipple"].module.linear_terms(lambda name: np.array([cols[name]]))
    return float(M[0]), float(G[0])
