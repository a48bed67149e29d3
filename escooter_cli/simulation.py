"""Deterministic simulation of a scenario: every controller, one run each.

``simulate(scenario)`` is the library call behind ``escooter simulate``; it returns a
:class:`SimulationResult` whose tables are pandas DataFrames.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd

from . import bounds as bnd
from . import engine, model, plants
from . import margins, stepcheck
from .status import STATUS_FELL, STATUS_NOT_COMPUTED, STATUS_OK  # noqa: F401 - re-exported
from .engine import P, S, noise_updates
from .errors import ScenarioError
from .inputs import Planner
# the conversion between scenario and engine rows, moved to params; re-exported for its importers
from .params import build_params, controller_params, final_values, plant_linear_terms, settle_on_lattice  # noqa: F401
from .scenario import Controller, Scenario, shimmy_steps_text, shimmy_too_fast
from .units import DEG, RPM  # noqa: F401 - RPM re-exported


@dataclass(frozen=True)
class LoopInfo:
    """The linearised upright loop M s^2 + K_d s + K_eff of one controller on the true plant."""

    total_inertia: float
    g_true: float
    g_hat: float
    k_eff: float
    poles: np.ndarray
    damping_ratio: float
    stable: bool
    settle_time: float


def loop_info(scenario: Scenario, ctrl: Controller) -> LoopInfo:
    sc, est = scenario.scooter, scenario.estimates(ctrl)
    M = model.total_roll_inertia(sc.roll_inertia, sc.mass, sc.com_height)
    G = model.gravity_torque(sc.mass, sc.com_height, scenario.gravity)
    if scenario.plant.type == "whipple":
        # the plant's own linearised upright loop (the scooter section is the controllers' nominal model)
        M, G = plant_linear_terms(scenario)
    g_hat = model.gravity_torque(est.mass, est.com_height, scenario.gravity) if ctrl.law == "pd_fl" else 0.0
    k_eff = model.upright_stiffness(ctrl.kp, G, g_hat)
    stable = bool(k_eff > 0)
    poles = model.linear_poles(M, ctrl.kd, k_eff)
    if scenario.analysis.settle_time == "auto":
        settle = model.default_settle_time(M, ctrl.kd, k_eff)
    else:
        settle = float(scenario.analysis.settle_time)
    settle = float(settle_on_lattice(scenario, settle))
    return LoopInfo(M, G, g_hat, k_eff, poles, model.damping_ratio(M, ctrl.kd, k_eff), stable, settle)


def tau_rms(summary: np.ndarray) -> np.ndarray:
    """RMS |tau| [N m] over each run's time, from summary rows (..., N_SUMMARY); the peak for
    a run that ended at once."""
    s = np.asarray(summary)
    t_run = s[..., S["end_time"]]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(t_run > 0, np.sqrt(s[..., S["tau_sq_integral"]] / np.where(t_run > 0, t_run, 1.0)),
                        np.abs(s[..., S["tau_peak"]]))


# ----------------------------------------------------------------------------- numerical trust


def run_status(summary: np.ndarray) -> np.ndarray:
    """Status of each run from engine summary rows (..., N_SUMMARY): ``not computed`` when
    the state became non-finite (a numerical failure, not a fall: the engine stops such a
    run and flags it as fallen and non-finite), ``fell`` when |theta| passed the fall
    angle, else ``ok``."""
    s = np.asarray(summary)
    return np.where(s[..., S["nonfinite"]] > 0, STATUS_NOT_COMPUTED,
                    np.where(s[..., S["fallen"]] > 0, STATUS_FELL, STATUS_OK)).astype(object)


def model_checks(params: np.ndarray) -> list[tuple[str, np.ndarray, object]]:
    """The derived quantities the model needs, checked per run.

    Floors on single fields cannot say whether a combination can be computed (a massless
    part is fine as long as M = I + m h^2 > 0); these checks can. Returns (field, bad mask
    (n,), describe(i) -> str) for: M finite and > 0, G and G^ finite, K_eff finite, the
    linearised loop's poles finite, the settle time finite and >= 0.
    """
    p = np.atleast_2d(np.asarray(params, float))
    M, G, g_hat = engine.loop_constants(p)
    kp, kd, settle = p[:, P["kp"]], p[:, P["kd"]], p[:, P["settle_time"]]
    with np.errstate(all="ignore"):
        k_eff = model.upright_stiffness(kp, G, g_hat)
        ev, present = stepcheck._modes(p)
    bad_m = ~(np.isfinite(M) & (M > 0))
    bad_g = ~(np.isfinite(G) & np.isfinite(g_hat)) & ~bad_m
    bad_k = ~np.isfinite(k_eff) & ~bad_m & ~bad_g
    ok_so_far = ~(bad_m | bad_g | bad_k)
    bad_p = np.any(present & ~np.isfinite(ev), axis=1) & ok_so_far
    bad_s = ~(np.isfinite(settle) & (settle >= 0)) & ok_so_far & ~bad_p

    def col(name, i):
        return p[i, P[name]]

    return [
        ("scooter", bad_m, lambda i: (
            f"the total roll inertia M = I_theta + m h^2 = {M[i]:.4g} kg m^2 (roll_inertia {col('roll_inertia', i):.4g}"
            f" kg m^2, mass {col('mass', i):.4g} kg, com_height {col('com_height', i):.4g} m) must be finite and > 0")),
        ("scooter", bad_g, lambda i: (
            f"the gravity torque G = m g h = {G[i]:.4g} N m (the controller's G^ = {g_hat[i]:.4g} N m) is not finite")),
        ("kp", bad_k, lambda i: f"K_eff = K_p - G + G^ = {k_eff[i]:.4g} N m/rad is not finite"),
        ("scooter", bad_p, lambda i: (
            f"the poles of the linearised loop cannot be computed (not finite): M = {M[i]:.4g} kg m^2 is too small "
            f"against K_d = {kd[i]:.4g} N m s/rad and K_eff = {k_eff[i]:.4g} N m/rad")),
        ("analysis.settle_time", bad_s, lambda i: (
            f"the settle time comes out as {settle[i]:.4g} s, not a finite time: the linearised loop M s^2 + K_d s "
            f"+ K_eff (M = {M[i]:.4g} kg m^2, K_d = {kd[i]:.4g} N m s/rad, K_eff = {k_eff[i]:.4g} N m/rad) cannot be "
            f"evaluated in floating point")),
    ]


def check_rows(names: list[str], params: np.ndarray, h: float, unit: str | None = None,
               label=None) -> list[stepcheck.StepCheck]:
    """Refuse what cannot be computed before anything runs; return the step check per controller.

    Parameters
    ----------
    names : controller names, one per first axis of params
    params : (n_ctrl, n, N_PARAMS) engine parameter rows
    h : the time step [s]
    unit : None for one deterministic run per controller, else what a row is ("sampled
        run", "grid point") for messages that count them
    label : label(j, i) -> str naming row i of controller j in a message (``run 12``)

    Raises
    ------
    ScenarioError
        One line per controller and problem: a derived quantity the model cannot compute
        (:func:`model_checks`), or a step beyond RK4's stability limit for some mode
        (:func:`escooter_cli.stepcheck.check_step`), naming the pole, the step and the
        largest stable step.
    """
    label = label or (lambda j, i: f"row {i}")
    problems = []
    checks = []
    for j, name in enumerate(names):
        rows = params[j]
        n = rows.shape[0]
        bad_any = np.zeros(n, bool)
        for fld, bad, describe in model_checks(rows):
            if bad.any():
                i = int(np.argmax(bad))
                where = "" if unit is None else f" in {int(bad.sum())} of {n} {unit}s (first: {label(j, i)})"
                problems.append((fld, f"controller {name}{where}: {describe(i)}"))
            bad_any |= bad
        # a sampled shimmy must keep the scenario's SHIMMY_STEPS time steps per period
        freq = rows[:, P["shimmy_omega"]] / (2 * np.pi)
        fast = (rows[:, P["shimmy_amplitude"]] != 0) & shimmy_too_fast(freq, h)
        if fast.any():
            i = int(np.argmax(fast))
            where = "" if unit is None else f" in {int(fast.sum())} of {n} {unit}s (first: {label(j, i)})"
            problems.append(("disturbances.shimmy_frequency_hz", f"controller {name}{where}: "
                             f"{freq[i]:.6g} Hz {shimmy_steps_text(h)}"))
        if bad_any.any():
            checks.append(None)
            continue
        ck = stepcheck.check_step(rows, h)
        checks.append(ck)
        if not ck.stable.all():
            bad = np.nonzero(~ck.stable)[0]
            i = int(bad[0])
            h_max = float(np.min(ck.largest_stable_step(bad)))
            what = stepcheck.describe(ck, i, rows[i])
            if unit is None:
                msg = f"controller {name}: RK4 is unstable at time_step {h:g} s for {what}; the largest stable step is"
            else:
                msg = (f"controller {name}: RK4 is unstable at time_step {h:g} s in {bad.size} of {n} {unit}s "
                       f"(first: {label(j, i)}: {what}); the largest step stable for all of them is")
            problems.append(("time_step", f"{msg} {h_max:.4g} s (set time_step below it, or make the pole slower)"))
    if problems:
        raise ScenarioError(problems)
    return checks


def accuracy_note(name: str, check: stepcheck.StepCheck, params: np.ndarray, unit: str, label) -> str | None:
    """A sentence about the rows of one controller that the step check flags as inaccurate
    (|lambda h| >= 1 but stable), or None."""
    bad = np.nonzero(~check.accurate)[0]
    if not bad.size:
        return None
    i = int(bad[np.argmax(check.lambda_h[bad])])
    h_acc = float(np.min(check.accurate_step(bad)))
    return (f"step check: controller {name}: {bad.size} of {check.lambda_h.size} {unit}s have |lambda h| >= "
            f"{stepcheck.ACCURACY_LIMIT:g} at time_step {check.h:g} s (largest: {label(i)}, "
            f"{stepcheck.describe(check, i, params[i])}): RK4 is stable but not accurate there, so their bounds are "
            f"not judged; time_step <= {h_acc:.3g} s keeps |lambda h| < {stepcheck.ACCURACY_LIMIT:g}")


@dataclass
class Prepared:
    """Everything the engine needs, checked before any run starts.

    Attributes
    ----------
    step : the step check of each controller's run (:func:`escooter_cli.stepcheck.check_step`)
    discrete : per controller, its sampled-data loop at the control rate (None for
        continuous-time control)
    """

    scenario: Scenario
    planner: Planner
    grid: engine.InputGrid
    params: np.ndarray
    loops: list[LoopInfo]
    step: stepcheck.StepCheck | None = None
    discrete: list | None = None




def prepare(scenario: Scenario) -> Prepared:
    """Build inputs and parameter rows; raise :class:`ScenarioError` for undrivable inputs,
    for a model that cannot be computed and for a step beyond RK4's stability limit."""
    if scenario.time_step == "auto":
        from .autostep import resolve

        scenario = resolve(scenario)[0]
    scenario = scenario.resolved()
    planner = Planner(scenario.inputs)
    planner.check(scenario.duration, scenario.time_step)
    params = np.stack([controller_params(scenario, c, planner) for c in scenario.controllers])
    names = [c.name for c in scenario.controllers]
    check_rows(names, params[:, None, :], scenario.time_step)
    loops = [loop_info(scenario, c) for c in scenario.controllers]
    problems = []
    for c, info in zip(scenario.controllers, loops):
        if info.settle_time >= scenario.duration:
            problems.append((
                "analysis.settle_time",
                f"the automatic settle time for controller {c.name} is {info.settle_time:.4g} s, not shorter "
                f"than the duration {scenario.duration} s; lengthen the run or set settle_time",
            ))
    if problems:
        raise ScenarioError(problems)
    step = stepcheck.check_step(params, scenario.time_step)
    discrete = stepcheck.discrete_loops(params, scenario.time_step)
    loops = [replace(info, stable=loop_stable(info, row, dl)) for info, row, dl in zip(loops, params, discrete)]
    grid = engine.InputGrid.from_planner(planner, scenario.duration, scenario.time_step,
                                         getattr(plants.PLANTS[scenario.plant.type].module, "STEER_ACCELERATION", False))
    return Prepared(scenario, planner, grid, params, loops, step, discrete)


def loop_stable(info: LoopInfo, row: np.ndarray, discrete) -> bool:
    """Is the upright stable in the loop as implemented? Sampled-data control: the discrete
    loop at the control rate (:func:`escooter_cli.stepcheck.discrete_loops`); continuous
    control: every mode of the closed roll loop, with the actuator lag where there is one
    (for an ideal actuator that is K_eff > 0)."""
    if discrete is not None and discrete.stable is not None:
        return bool(discrete.stable)
    if row[P["actuator"]] == engine.ACT_LAG and row[P["update_steps"]] == 0:
        return bool(stepcheck.roll_loop_stable(row[None, :])[0])
    return bool(info.stable)


@dataclass
class SimulationResult:
    """Result of :func:`simulate`.

    Attributes
    ----------
    scenario : the resolved scenario
    summary : one row per controller (peaks after the settle time, torque, linear loop, falls)
    timeseries : tidy time series, one row per output time and controller
    bounds : measured peaks against every bound family (see :mod:`escooter_cli.bounds`)
    warnings : plausibility warnings (kind, controller, time_s, value, limit, message)
    trajectories : per controller, travelled x, y [m] on the output time grid
    path_xy : the planned path's x, y [m] over the travelled distance (None for direct steering)
    """

    scenario: Scenario
    summary: pd.DataFrame
    timeseries: pd.DataFrame
    warnings: pd.DataFrame
    bounds: pd.DataFrame
    trajectories: dict[str, tuple[np.ndarray, np.ndarray]]
    path_xy: tuple[np.ndarray, np.ndarray] | None
    notes: list[str] = field(default_factory=list)
    prepared: Prepared | None = None
    batch: engine.BatchResult | None = None

    def to_pandas(self) -> pd.DataFrame:
        """The tidy time series (like python-control's ``TimeResponseData.to_pandas``)."""
        return self.timeseries


def _summary_frame(prep: Prepared, batch: engine.BatchResult) -> pd.DataFrame:
    sc = prep.scenario
    rows = []
    status = run_status(batch.summary)
    ck = prep.step
    h_max = ck.largest_stable_step()
    loop_margins = margins.loop_margins(prep.params, sc.time_step)  # gain, phase and delay margins
    for j, (c, info) in enumerate(zip(sc.controllers, prep.loops)):
        s = batch.summary[j]
        fallen = status[j] == STATUS_FELL  # a non-finite state is a numerical failure, not a fall
        rms = float(tau_rms(s))
        p_slow, p_fast = info.poles
        dl = prep.discrete[j]
        rows.append({
            "controller": c.name, "law": c.law, "kp_Nm_rad": c.kp, "kd_Nms_rad": c.kd,
            "settle_time_s": info.settle_time,
            "theta_max_rad": s[S["theta_max"]], "theta_max_deg": s[S["theta_max"]] / DEG,
            "theta_max_time_s": s[S["theta_max_time"]],
            "theta_dot_max_rad_s": s[S["theta_dot_max"]], "theta_dot_max_time_s": s[S["theta_dot_max_time"]],
            "tau_peak_Nm": s[S["tau_peak"]], "tau_rms_Nm": rms,
            "k_eff_Nm_rad": info.k_eff,
            "pole_slow_re_1_s": p_slow.real, "pole_slow_im_1_s": abs(p_slow.imag),
            "pole_fast_re_1_s": p_fast.real, "pole_fast_im_1_s": -abs(p_fast.imag),
            "damping_ratio": info.damping_ratio, "upright_stable": info.stable,
            "fallen": fallen, "fall_time_s": s[S["fall_time"]] if fallen else np.nan,
            "nonfinite": bool(s[S["nonfinite"]]),
            **hardware_columns(c, s),
            **power_columns(c, s, prep.planner.speed.distance(s[S["end_time"]]), prep.params[j][P["efficiency"]]),
            **steer_columns(sc, s),
            "status": status[j],
            "nonfinite_time_s": s[S["fall_time"]] if status[j] == STATUS_NOT_COMPUTED else np.nan,
            "step_lambda_h": ck.lambda_h[j], "step_amplification": ck.amplification[j],
            "max_stable_step_s": h_max[j],
            "step_check": "ok" if ck.trusted[j] else ("inaccurate" if ck.stable[j] else "unstable"),
            "discrete_spectral_radius": dl.spectral_radius if dl is not None else np.nan,
            "discrete_poles": dl.poles_text() if dl is not None else "",
            **margins.margin_columns(loop_margins[j]),
        })
    return pd.DataFrame(rows)


def trust_reason(status: str, step_check: str, fail_time: float = np.nan) -> str:
    """Why a run's numbers are not results ('' when they are)."""
    if status == STATUS_NOT_COMPUTED:
        return (f"not computed: the state became non-finite at t = {fail_time:.4g} s (a numerical failure, not "
                f"a fall)")
    if step_check != "ok":
        return "not judged: the step check flags the integration as inaccurate (|lambda h| >= 1; see summary.csv)"
    return ""


def steer_torque_rms(summary: np.ndarray) -> np.ndarray:
    """RMS steer servo torque [N m] over each run's time, from summary rows (..., N_SUMMARY)."""
    s = np.asarray(summary)
    t_run = s[..., S["end_time"]]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(t_run > 0, np.sqrt(s[..., S["steer_torque_sq_integral"]] / np.where(t_run > 0, t_run, 1.0)),
                        np.abs(s[..., S["steer_torque_peak"]]))


def steer_columns(scenario: Scenario, s: np.ndarray) -> dict:
    """The steer servo's peak and RMS torque [N m] of summary rows s, for a plant with a
    steer servo (whipple; none otherwise)."""
    if not getattr(plants.PLANTS[scenario.plant.type].module, "STEER_TORQUE", False):
        return {}
    return {"steer_torque_peak_Nm": s[..., S["steer_torque_peak"]], "steer_torque_rms_Nm": steer_torque_rms(s)}


def hardware_columns(c: Controller, s: np.ndarray) -> dict:
    """Reference, actuator and delay columns of one controller's run (summary row s)."""
    out = {"reference": c.reference, "actuator": c.actuator.type, "delay_s": c.delay,
           "torque_limit_time_s": s[S["torque_limit_time"]]}
    if c.reference == "lean":
        out.update({"e_max_rad": s[S["e_max"]], "e_max_time_s": s[S["e_max_time"]],
                    "e_dot_max_rad_s": s[S["e_dot_max"]], "lean_ref_max_deg": s[S["lean_max"]] / DEG})
    if c.actuator.type == "momentum_wheel":
        out.update({"wheel_speed_max_rpm": s[S["wheel_speed_max"]] / RPM,
                    "wheel_limit_time_s": s[S["wheel_limit_time"]]})
    return out


#: Joules per watt-hour.
J_PER_WH = 3600.0
#: The duty bins of |tau|: fifths of the torque limit (kernel.SUMMARY duty_0 .. duty_4).
DUTY_BINS = tuple((20 * k, 20 * (k + 1)) for k in range(5))


def duty_columns() -> list[str]:
    """The names of the duty columns: the share of a run's time |tau| spends in each fifth
    of the torque limit (``duty_0_20pct_frac``: below 20 %, ..., ``duty_80_100pct_frac``)."""
    return [f"duty_{lo}_{hi}pct_frac" for lo, hi in DUTY_BINS]


def power_columns(c: Controller, s: np.ndarray, distance_m, efficiency) -> dict:
    """A momentum wheel's angular momentum, power, energy and duty columns of summary rows s
    (one run or (n, N_SUMMARY)); {} for another actuator.

    The motor's mechanical power is p = t_m w (motor torque on the wheel times the wheel's
    speed relative to the frame). With the drive's efficiency eta (per run: the
    ``efficiency`` parameter column, which a Monte Carlo study may sample), the energy drawn from
    the battery is the driving energy / eta (``energy_drawn_*``, no regeneration) and the
    net energy returns eta times the braking energy (``energy_*``, with regeneration);
    per kilometre of the distance travelled ``distance_m`` (to the end of the run, or
    its fall). The duty columns need a torque limit (absent for an unlimited wheel).
    """
    if c.actuator.type != "momentum_wheel":
        return {}
    eta = np.asarray(efficiency, float)
    t_run = s[..., S["end_time"]]
    with np.errstate(invalid="ignore", divide="ignore"):
        p_rms = np.where(t_run > 0, np.sqrt(s[..., S["power_sq_integral"]] / np.where(t_run > 0, t_run, 1.0)),
                         s[..., S["power_peak"]])
        drive = s[..., S["energy_drive"]]
        brake = s[..., S["energy"]] - drive            # <= 0: the energy the wheel gives back
        drawn = drive / eta
        net = drawn + eta * brake
        km = np.asarray(distance_m, float) / 1000.0
        out = {"wheel_momentum_peak_Nms": s[..., S["wheel_momentum_peak"]], "power_peak_W": s[..., S["power_peak"]],
               "power_rms_W": p_rms, "energy_J": net, "energy_Wh": net / J_PER_WH,
               "energy_drawn_J": drawn, "energy_drawn_Wh": drawn / J_PER_WH, "distance_m": distance_m,
               "energy_Wh_per_km": np.where(km > 0, net / J_PER_WH / np.where(km > 0, km, 1.0), np.nan),
               "energy_drawn_Wh_per_km": np.where(km > 0, drawn / J_PER_WH / np.where(km > 0, km, 1.0), np.nan)}
        if c.actuator.peak_torque is not None:
            time = np.stack([s[..., S[f"duty_{k}"]] for k in range(len(DUTY_BINS))])
            total = time.sum(axis=0)
            for k, name in enumerate(duty_columns()):
                out[name] = np.where(total > 0, time[k] / np.where(total > 0, total, 1.0), np.nan)
    if np.ndim(t_run) == 0:
        out = {k: float(v) for k, v in out.items()}
    return out


def assumption_problems(scenario: Scenario, ctrl: Controller, stable: bool = True,
                        noisy: bool | None = None, limits: dict[str, float] | None = None) -> dict[str, list[str]]:
    """Unmet assumptions of each bound family for one controller (empty list: all met).

    The bounds assume continuous-time control without delay, sensor noise of unbounded
    size or actuator limits (an actuator whose limit is never reached behaves as ideal);
    the paper's and the tight bound assume a stable upright (the L1 bound does not:
    |C cos theta + G sin theta| <= sqrt(C^2 + G^2) for every theta). ``limits`` gives the
    time [s] the torque and wheel-speed limits were active.
    """
    common: list[str] = []
    if scenario.plant.type == "whipple":
        common.append("plant: whipple, not the one-body roll equation the bounds are built on")
    if noisy if noisy is not None else ctrl.measurement.has_noise():
        common.append("unbounded (Gaussian) sensor noise")
    if ctrl.control_rate_hz is not None:
        common.append(f"sampled-data control at {ctrl.control_rate_hz:g} Hz, not continuous-time")
    if ctrl.delay > 0:
        common.append(f"sensing delay {ctrl.delay:g} s")
    act = ctrl.actuator
    if act.type == "lag":
        common.append(f"actuator lag (time constant {act.time_constant:g} s)")
    limits = limits or {}
    if limits.get("torque", 0.0) > 0:
        common.append(f"torque limit reached for {limits['torque']:.3g} s")
    if limits.get("wheel", 0.0) > 0:
        common.append(f"wheel at its speed limit for {limits['wheel']:.3g} s")
    out = {"paper": list(common), "l1": list(common), "tight": list(common)}
    if not stable:
        out["paper"].append("upright unstable in the linearised loop")
        out["tight"].append("upright unstable in the linearised loop")
    return out


def bound_inputs(params: np.ndarray, summary: np.ndarray) -> bnd.BoundInputs:
    """Per-run inputs of :func:`escooter_cli.bounds.evaluate` from parameter rows and summaries.

    For the lean reference the bounds are on e = theta - theta_ref, with the disturbance
    of its comparison system measured exactly along the run; the a priori and the tight
    bounds are not available there (both are built around the upright).
    """
    p, s = params, summary
    M, G, g_hat = engine.loop_constants(p)
    fallen = s[:, S["fallen"]] > 0
    lean = p[:, P["lean"]] > 0
    e_meas = np.where(fallen, np.maximum(s[:, S["e_max"]], p[:, P["fall_angle"]]), s[:, S["e_max"]])
    t_end = s[:, S["end_time"]]
    e_dist = s[:, S["e_dist_sup"]]
    # e(0) = theta(0) - theta_ref(0); the reference starts at rest where theta_d starts
    th0 = p[:, P["theta0"]] - np.where(lean, s[:, S["theta_ref0"]], 0.0)
    return bnd.BoundInputs(
        M=M, kp=p[:, P["kp"]], kd=p[:, P["kd"]], g_tilde=np.where(lean, np.nan, G - g_hat),
        theta0=th0, theta_dot0=p[:, P["theta_dot0"]],
        t_start=np.minimum(p[:, P["settle_time"]], t_end), t_end=t_end,
        u_post=np.where(lean, e_dist, s[:, S["u_sup"]]), w_post=np.where(lean, np.nan, s[:, S["w_sup"]]),
        u_prior=np.where(lean, np.nan, s[:, S["u_prior"]]), w_prior=np.where(lean, np.nan, s[:, S["w_prior"]]),
        theta_meas=e_meas, theta_dot_meas=s[:, S["e_dot_max"]], lean=lean,
    )


RIGOROUS = {"paper": False, "l1": True, "tight": True}


def _bounds_frame(prep: Prepared, batch: engine.BatchResult) -> pd.DataFrame:
    res = bnd.evaluate(bound_inputs(prep.params, batch.summary))
    rows = []
    sc = prep.scenario
    status = run_status(batch.summary)
    for j, (c, info) in enumerate(zip(sc.controllers, prep.loops)):
        srow = batch.summary[j]
        unmet = assumption_problems(sc, c, info.stable, limits={"torque": srow[S["torque_limit_time"]],
                                                                 "wheel": srow[S["wheel_limit_time"]]})
        # a run whose numbers are not trustworthy never "violates" (or "holds") a bound
        untrusted = trust_reason(status[j], "ok" if prep.step.trusted[j] else "inaccurate", srow[S["fall_time"]])
        for q in bnd.QUANTITIES:
            for fam in bnd.FAMILIES:
                for sup in bnd.SUPREMA:
                    r = res[(q, fam, sup)]
                    avail = bool(r["available"][j])
                    problems = unmet[fam]
                    if untrusted:
                        verdict = untrusted
                    elif not avail:
                        verdict = str(r["status"][j])
                    else:
                        verdict = "violated" if r["violated"][j] else "held"
                        if problems:
                            verdict += " (assumptions not met)"
                    rows.append({
                        "controller": c.name, "quantity": q, "unit": "rad" if q == "theta" else "rad/s",
                        "signal": ("theta" if q == "theta" else "theta_dot") if c.reference == "upright"
                        else ("theta - theta_ref" if q == "theta" else "theta_dot - theta_ref_dot"),
                        "family": fam, "supremum": sup,
                        "disturbance_sup_Nm": r["disturbance"][j],
                        # an untrusted run's bound is built from its own (untrusted) disturbance suprema
                        "ultimate_bound": r["ultimate"][j] if avail and not untrusted else np.nan,
                        "free_response": r["free"][j] if avail and not untrusted else np.nan,
                        "bound": r["total"][j] if avail and not untrusted else np.nan,
                        "measured": r["measured"][j] if status[j] != STATUS_NOT_COMPUTED else np.nan,
                        "ratio": r["ratio"][j] if avail and not untrusted else np.nan,
                        "violated": bool(r["violated"][j]) if avail and not untrusted else pd.NA,
                        "rigorous": RIGOROUS[fam],
                        "assumptions_met": not problems,
                        "guarantee": bool(avail and RIGOROUS[fam] and not problems and not untrusted),
                        "assumptions": "; ".join(problems) if problems else "met",
                        "verdict": verdict,
                    })
    frame = pd.DataFrame(rows)
    frame["violated"] = frame["violated"].astype("boolean")
    return frame


def timeseries_frame(sc: Scenario, grid: engine.InputGrid, row: np.ndarray, name: str, rec: np.ndarray,
                     every: int) -> pd.DataFrame:
    """Tidy time series of one recorded run: the recorded state plus the inputs it saw."""
    n = rec.shape[0]
    t = np.arange(n) * every * grid.h
    k = 2 * every * np.arange(n)
    alpha = row[P["alpha"]]
    v, vd = grid.v[k], grid.v_dot[k]
    tan_d = alpha * grid.x[k]
    delta = np.arctan(tan_d)
    ddot = alpha * grid.y[k] / (1.0 + tan_d * tan_d)
    tan_rate = alpha * grid.y[k]
    if row[P["shimmy_amplitude"]] != 0:
        # the handlebar's angle: the planner's plus the shimmy (what the plant steers)
        ds, ds_rate, ds_acc = model.shimmy_angle(row[P["shimmy_amplitude"]], row[P["shimmy_omega"]],
                                                 row[P["shimmy_phase"]], t)
        delta, ddot = delta + ds, ddot + ds_rate
        tan_d, tan_rate, _ = model.steering_with_shimmy(tan_d, tan_rate, 0.0 * t, ds, ds_rate, ds_acc)
    wb = row[P["wheelbase"]]
    psid, psidd = model.yaw_rates(v, vd, model.kinematic_curvature(tan_d, wb),
                                  model.kinematic_curvature(tan_rate, wb))
    G = float(engine.loop_constants(row[None, :])[1][0])   # the plant's G (m g h for the one-body plants)
    c_true = rec[:, engine.R["c_true"]]
    steer = {}
    if getattr(plants.PLANTS[sc.plant.type].module, "STEER_TORQUE", False):
        steer = {"steer_torque_Nm": rec[:, engine.R["steer_torque"]]}
    return pd.DataFrame({
        "time_s": t, "controller": name,
        "theta_rad": rec[:, engine.R["theta"]], "theta_dot_rad_s": rec[:, engine.R["theta_dot"]],
        "tau_Nm": rec[:, engine.R["tau"]],
        "delta_rad": delta, "delta_dot_rad_s": ddot, "v_m_s": v, "v_dot_m_s2": vd,
        "psi_dot_rad_s": psid, "psi_ddot_rad_s2": psidd,
        "C_Nm": c_true, "U_Nm": np.sqrt(c_true**2 + G**2),
        "C_tilde_Nm": rec[:, engine.R["c_tilde"]], "U_tilde_Nm": rec[:, engine.R["u_eff"]],
        "theta_ref_rad": rec[:, engine.R["theta_ref"]],
        "wheel_speed_rpm": rec[:, engine.R["wheel_speed"]] / RPM,
        **steer,
    })


def _timeseries_frame(prep: Prepared, batch: engine.BatchResult) -> pd.DataFrame:
    sc = prep.scenario
    frames = [timeseries_frame(sc, prep.grid, prep.params[j], c.name,
                               batch.records[j, : int(batch.record_len[j])], batch.record_every)
              for j, c in enumerate(sc.controllers)]
    return pd.concat(frames, ignore_index=True)


def _trajectory(t, v, psi_dot, heading):
    """Travelled x, y by the trapezoidal rule on a fine grid (for plots only)."""
    dt = np.diff(t)
    psi = heading + np.concatenate([[0.0], np.cumsum(0.5 * (psi_dot[1:] + psi_dot[:-1]) * dt)])
    vx, vy = v * np.cos(psi), v * np.sin(psi)
    x = np.concatenate([[0.0], np.cumsum(0.5 * (vx[1:] + vx[:-1]) * dt)])
    y = np.concatenate([[0.0], np.cumsum(0.5 * (vy[1:] + vy[:-1]) * dt)])
    return x, y


def _geometry(prep: Prepared):
    sc, grid, planner = prep.scenario, prep.grid, prep.planner
    t = np.arange(2 * grid.n_steps + 1) * 0.5 * grid.h
    trajectories = {}
    path_xy = None
    heading = 0.0
    if planner.path is not None:
        s = planner.speed.distance(t)
        x0, y0 = planner.path.position(np.array([0.0, 1e-6]))
        heading = float(np.arctan2(y0[1] - y0[0], x0[1] - x0[0]))
        path_xy = planner.path.position(np.linspace(0.0, s[-1], 4000))
        start = (float(x0[0]), float(y0[0]))
    else:
        start = (0.0, 0.0)
    for j, c in enumerate(sc.controllers):
        psid = _plant_yaw_rate(prep, prep.params[j, P["alpha"]])
        x, y = _trajectory(t, grid.v, psid, heading)
        trajectories[c.name] = (x[::20] + start[0], y[::20] + start[1])
    return trajectories, path_xy


def _plant_yaw_rate(prep: Prepared, alpha: float) -> np.ndarray:
    """The plant's yaw rate [rad/s] on the half-step grid when the planner's steering factor
    is alpha (tan(delta) = alpha x; the true wheelbase turns it into curvature)."""
    sc, g = prep.scenario, prep.grid
    return model.yaw_rates(g.v, g.v_dot, model.kinematic_curvature(alpha * g.x, sc.scooter.wheelbase),
                           model.kinematic_curvature(alpha * g.y, sc.scooter.wheelbase))[0]


def _warnings(prep: Prepared, batch: engine.BatchResult, summary: pd.DataFrame) -> pd.DataFrame:
    sc, grid = prep.scenario, prep.grid
    lim = sc.plausibility
    t = np.arange(2 * grid.n_steps + 1) * 0.5 * grid.h
    rows = []
    seen_alpha = {}
    for j, c in enumerate(sc.controllers):
        alpha = prep.params[j, P["alpha"]]
        if alpha in seen_alpha:
            continue
        seen_alpha[alpha] = c.name
        tan_d = alpha * grid.x
        psid = _plant_yaw_rate(prep, alpha)
        lat = np.abs(grid.v * psid)
        limit = lim.friction_coefficient * sc.gravity
        if lat.max() > limit:
            i = int(np.argmax(lat))
            rows.append(("lateral_acceleration", c.name, t[i], lat[i], limit,
                         f"lateral acceleration |v psi_dot| reaches {lat[i]:.3g} m/s^2 at t = {t[i]:.3g} s, above "
                         f"mu g = {limit:.3g} m/s^2 (friction_coefficient {lim.friction_coefficient}): the tyres "
                         f"would slide"))
        delta = np.abs(np.arctan(tan_d))
        if delta.max() > lim.steering_limit_deg * DEG:
            i = int(np.argmax(delta))
            where = ""
            if prep.planner.path is not None:
                s_i = float(prep.planner.speed.distance(t[i]))
                x_i, y_i = prep.planner.path.position(np.array([s_i]))
                where = (f" (the path's curvature {abs(grid.x[i]):.3g} 1/m at (x, y) = ({float(x_i[0]):.4g}, "
                         f"{float(y_i[0]):.4g}) m, arc length {s_i:.4g} m, is beyond what the steering can follow)")
            rows.append(("steering_limit", c.name, t[i], delta[i] / DEG, lim.steering_limit_deg,
                         f"steering angle reaches {delta[i] / DEG:.3g} deg at t = {t[i]:.3g} s, beyond the "
                         f"steering limit {lim.steering_limit_deg} deg{where}"))
    for j, c in enumerate(sc.controllers):
        th_all = float(batch.summary[j, S["theta_max_all"]])
        if th_all > lim.ground_strike_deg * DEG:
            rows.append(("ground_strike", c.name, np.nan, th_all / DEG, lim.ground_strike_deg,
                         f"controller {c.name}: |theta| reaches {th_all / DEG:.3g} deg, beyond the ground-strike "
                         f"angle {lim.ground_strike_deg} deg (the deck would touch the ground)"))
        row = summary.iloc[j]
        if row["fallen"]:
            rows.append(("fall", c.name, row["fall_time_s"], np.nan, sc.analysis.fall_angle_deg,
                         f"controller {c.name}: the scooter fell (|theta| > {sc.analysis.fall_angle_deg} deg) "
                         f"at t = {row['fall_time_s']:.4g} s"))
        if row["status"] == STATUS_NOT_COMPUTED:
            rows.append(("not_computed", c.name, row["nonfinite_time_s"], np.nan, np.nan,
                         f"controller {c.name}: NOT COMPUTED: the state became non-finite at t = "
                         f"{row['nonfinite_time_s']:.4g} s; this is a numerical failure, not a fall, and the run's "
                         f"numbers are not results (a smaller time_step may resolve it)"))
        dl = prep.discrete[j]
        if not row["upright_stable"]:
            if dl is not None and dl.stable is not None:
                why = (f"in the sampled-data loop at {1.0 / dl.period:g} Hz (zero-order hold"
                       f"{f', delay {dl.delay:g} s' if dl.delay > 0 else ''}): discrete poles {dl.poles_text()}, "
                       f"spectral radius {dl.spectral_radius:.6g} > 1; this is the physics of the sampled loop, "
                       f"not a numerical failure")
                value = dl.spectral_radius
            elif row["k_eff_Nm_rad"] <= 0:
                why = f"in the linearised loop (K_eff = {row['k_eff_Nm_rad']:.4g} N m/rad <= 0: K_p must exceed G - G^)"
                value = row["k_eff_Nm_rad"]
            else:
                why = "in the linearised loop with the actuator lag (a root of T M s^3 + M s^2 + (K_d - G T) s + K_eff " \
                      "has Re >= 0)"
                value = row["k_eff_Nm_rad"]
            rows.append(("unstable_upright", c.name, np.nan, value, 1.0 if dl is not None else 0.0,
                         f"controller {c.name}: the upright is unstable {why}"))
        ck = prep.step
        if not ck.accurate[j]:
            rows.append(("step_accuracy", c.name, np.nan, ck.lambda_h[j], stepcheck.ACCURACY_LIMIT,
                         f"controller {c.name}: time_step {sc.time_step:g} s is stable but not accurate for "
                         f"{stepcheck.describe(ck, j, prep.params[j])} (RK4 is stable up to "
                         f"{row['max_stable_step_s']:.3g} s; |lambda h| < {stepcheck.ACCURACY_LIMIT:g} needs "
                         f"time_step <= {float(ck.accurate_step([j])[0]):.3g} s): the bounds are not judged"))
    fall = sc.analysis.fall_angle_deg
    if abs(sc.initial.roll_deg) > fall:
        rows.append(("fall_angle", "", 0.0, abs(sc.initial.roll_deg), fall, fall_angle_message(sc)))
    return pd.DataFrame(rows, columns=["kind", "controller", "time_s", "value", "limit", "message"])


def fall_angle_message(sc: Scenario) -> str:
    """The warning for a fall angle below the initial roll (a units mix-up, usually)."""
    return (f"analysis.fall_angle_deg {sc.analysis.fall_angle_deg:g} deg is below the initial roll "
            f"{abs(sc.initial.roll_deg):g} deg (initial.roll_deg): every controller falls at t = 0")


def _identical_notes(prep: Prepared, batch: engine.BatchResult) -> list[str]:
    """Say when two controllers produced the same trajectory, and why when PD ignored a
    difference in model estimates."""
    notes = []
    sc = prep.scenario
    estimate_cols = {P[k] for k in ("est_mass", "est_com_height", "est_com_distance", "est_roll_inertia",
                                    "speed_scale", "speed_bias", "steering_bias", "steering_rate_bias",
                                    "noise_speed", "noise_steering", "noise_steering_rate")}
    for i, a in enumerate(sc.controllers):
        for j in range(i):
            b = sc.controllers[j]
            n_a, n_b = int(batch.record_len[i]), int(batch.record_len[j])
            if n_a == 0 or n_a != n_b or not np.array_equal(batch.records[i, :n_a, :3], batch.records[j, :n_b, :3]):
                continue
            differ = set(np.nonzero(prep.params[i] != prep.params[j])[0])
            if a.law == b.law == "pd" and differ and differ <= estimate_cols | {P["alpha"]}:
                why = ("PD uses no model parameter, so errors in the estimated mass, heights or speed do not "
                       "change its response")
            else:
                why = "their differences did not change the run"
            notes.append(f"{a.name} and {b.name} have identical trajectories: {why}")
    return notes


def nominal_noise(prep: Prepared) -> np.ndarray | None:
    """Noise of the nominal run of each noisy controller, from its own stream of the seed
    (``uncertainty.seed``, 0 without an uncertainty section); None when nobody is noisy."""
    from .chunks import nominal_noise_stream

    sc = prep.scenario
    noisy = [c.measurement.has_noise() for c in sc.controllers]
    if not any(noisy):
        return None
    seed = sc.uncertainty.seed if sc.uncertainty is not None else 0
    n_upd = max(noise_updates(prep.grid.n_steps, int(r[P["update_steps"]])) for r in prep.params)
    out = np.zeros((len(sc.controllers), n_upd, engine.N_NOISE))
    for j, is_noisy in enumerate(noisy):
        if is_noisy:
            out[j] = nominal_noise_stream(seed, j).standard_normal((n_upd, engine.N_NOISE))
    return out


def simulate(scenario: Scenario) -> SimulationResult:
    """Simulate every controller of a scenario (one deterministic run each).

    Parameters
    ----------
    scenario : Scenario
        As returned by :func:`escooter_cli.load_scenario`.

    Returns
    -------
    SimulationResult
    """
    prep = prepare(scenario)
    sc = prep.scenario
    every = int(round(sc.analysis.output_interval / sc.time_step))
    slots = np.arange(len(sc.controllers), dtype=np.int64)
    batch = engine.run_batch(prep.grid, prep.params, slots, every, nominal_noise(prep))
    summary = _summary_frame(prep, batch)
    timeseries = _timeseries_frame(prep, batch)
    warnings = _warnings(prep, batch, summary)
    bounds = _bounds_frame(prep, batch)
    trajectories, path_xy = _geometry(prep)
    notes = _identical_notes(prep, batch)
    if sc._step_choice is not None:
        notes.insert(0, sc._step_choice.note())
    return SimulationResult(sc, summary, timeseries, warnings, bounds, trajectories, path_xy, notes, prep, batch)
