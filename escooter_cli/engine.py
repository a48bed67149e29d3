"""Fixed-step batched integrator: parameter rows in, per-run summaries and records out.

All runs of a batch share the input series (on the half-step grid t_k = k h / 2, so that
every RK4 stage time is a grid point) and differ in a row of per-run parameters. The
compiled kernel (:mod:`escooter_cli.kernel`) integrates each run with the classical
fourth-order Runge-Kutta method, keeps only running summaries (peaks, their times,
integrals, disturbance suprema) and, for runs that have a recording slot, the state every
``record_every`` steps. Memory is therefore O(runs) for summaries plus O(recorded runs x
recorded samples), never O(runs x steps); sensor noise is drawn in blocks of updates as
the integration proceeds, so it adds O(runs x block).

This module turns parameter rows into the kernel's tables, picks the kernel's
specialisation for the features a batch uses, drives it over the blocks, and derives the
summaries that follow from the suprema after the run.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numba.typed import List

from . import kernel, model, plants
from .kernel import (ACT_IDEAL, ACT_LAG, ACT_SATURATED, ACT_WHEEL, CONSTANTS, LAW_FL, LAW_PD,  # noqa: F401
                     RECORD, STATE, SUMMARY, keep, select, vmax)
from .kernel import NOISE_SAMPLES as NOISE
from .layout import Layout, staggered, widened

#: Columns of the per-run parameter matrix: the plants' parameters, then the engine's.
PARAMS = Layout("PARAMS", plants.parameter_names() + (
    "sign",                                   # the controllers' model: +1 corrected, -1 as printed
    "theta0", "theta_dot0",
    "law", "kp", "kd",
    "est_mass", "est_com_height", "est_com_distance", "est_roll_inertia", "est_wheelbase", "alpha",
    "speed_scale", "speed_bias", "steering_bias", "roll_bias", "roll_rate_bias",
    "settle_time", "fall_angle",
    "steering_rate_bias",
    "noise_roll", "noise_roll_rate", "noise_speed", "noise_steering", "noise_steering_rate",
    "update_steps",
    "actuator", "torque_max", "lag_time_constant", "wheel_inertia", "wheel_speed_max", "wheel_speed0",
    "lean", "reference_omega", "delay_steps",
    "plant",                                  # the plant's entry in plants.PLANTS (plants.code)
    # disturbances of the route (docs/model.md, section 5.7): the cross-slope beta [rad], the
    # curb's roll impulse J [N m s] at impulse_time over impulse_duration [s], the gust's peak
    # lateral force [N] at gust_height [m] from gust_start over gust_duration [s]
    "camber", "impulse", "impulse_time", "impulse_duration",
    "gust_force", "gust_height", "gust_start", "gust_duration",
    # the handlebar shimmy: delta_s = A sin(omega t + phi) added to the plant's steering, A [rad],
    # omega [rad/s], phi [rad] (docs/model.md, section 5.7)
    "shimmy_amplitude", "shimmy_omega", "shimmy_phase",
    # a momentum wheel's motor curve: 1 with one; its knots (speed [rad/s] from 0, increasing; torque [N m]),
    # the last one repeated beyond the curve's end, and the factor on its torques
    "motor", "motor_scale",
    "efficiency",                             # a momentum wheel's drive (not integrated: applied to the energies)
    *(f"motor_knot_speed_{k}" for k in range(model.MOTOR_KNOTS)),
    *(f"motor_knot_torque_{k}" for k in range(model.MOTOR_KNOTS)),
), __name__)
P = PARAMS.index
N_PARAMS = len(PARAMS)

S = SUMMARY.index
N_SUMMARY = len(SUMMARY)
R = RECORD.index
N_RECORD = len(RECORD)
N_NOISE = len(NOISE)

#: Parameter columns of the noise standard deviations, in the order of NOISE.
NOISE_PARAMS = tuple(f"noise_{k}" for k in NOISE)

#: Bytes of noise samples a batch holds at a time: it draws the samples of this many
#: bytes' worth of control updates, integrates over them, and draws the next block.
NOISE_BUDGET = 2 * 2**20

# ----------------------------------------------------------------------------- tables


def _columns(params: np.ndarray):
    p = np.atleast_2d(np.asarray(params, dtype=np.float64))
    return p, (lambda name: p[:, P[name]])


def plant_of(params: np.ndarray):
    """The plant (registry entry) of parameter rows; they must all name the same one."""
    p, col = _columns(params)
    codes = np.unique(col("plant"))
    if codes.size != 1:
        raise ValueError(f"parameter rows of {codes.size} plants in one batch")
    return plants.from_code(float(codes[0]))


def loop_constants(params: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """M [kg m^2] and G [N m] of the plant's linearised upright loop, and the controller's
    G^ [N m] (0 for PD), of parameter rows (n, N_PARAMS)."""
    p, col = _columns(params)
    M = np.empty(p.shape[0])
    G = np.empty(p.shape[0])
    for code in np.unique(col("plant")):
        sel = col("plant") == code
        M[sel], G[sel] = plants.from_code(float(code)).module.linear_terms(lambda name: p[sel, P[name]])
    fl = (col("law") == LAW_FL).astype(np.float64)
    g_hat = model.gravity_torque(col("est_mass"), col("est_com_height"), col("gravity")) * fl
    return M, G, g_hat


def run_constants(params: np.ndarray, h: float) -> np.ndarray:
    """The kernel's (len(CONSTANTS), n_runs) table of per-run constants from parameter rows."""
    p, col = _columns(params)
    M, G, g_hat = loop_constants(p)
    # the plant sees theta - beta where the controller sees theta + b (roll bias b, cross-slope
    # beta): their sines differ by at most 2 |sin((b + beta) / 2)|
    bias_angle, _ = model.measurement_bias_terms(col("kp"), col("kd"), col("roll_bias") + col("camber"), 0.0)
    _, bias_const = model.measurement_bias_terms(col("kp"), col("kd"), col("roll_bias"), col("roll_rate_bias"))
    rows = {
        "total_inertia": M, "gravity_torque": G, "g_hat": g_hat, "kp": col("kp"), "kd": col("kd"),
        "fl": (col("law") == LAW_FL).astype(np.float64),
        "est_mass": col("est_mass"), "est_com_height": col("est_com_height"),
        "est_com_distance": col("est_com_distance"),
        # the controller divides its own tan(delta^) by its estimated wheelbase
        "curvature_per_input": model.kinematic_curvature(1.0, col("est_wheelbase")),
        "alpha": col("alpha"), "sign": col("sign"),
        # the lean reference uses the estimates whatever the law; FL-PD's feedforward M^ theta_f''
        "est_total_inertia": model.total_roll_inertia(col("est_roll_inertia"), col("est_mass"),
                                                      col("est_com_height")),
        "est_gravity_torque": model.gravity_torque(col("est_mass"), col("est_com_height"), col("gravity")),
        "speed_scale": col("speed_scale"), "speed_bias": col("speed_bias"), "steering_bias": col("steering_bias"),
        "steering_rate_bias": col("steering_rate_bias"), "roll_bias": col("roll_bias"),
        "roll_rate_bias": col("roll_rate_bias"),
        **{name: col(name) for name in NOISE_PARAMS},
        "noisy": np.any(p[:, [P[name] for name in NOISE_PARAMS]] > 0, axis=1).astype(np.float64),
        "bias_angle": bias_angle, "bias_const": bias_const,
        "settle_step": np.ceil(col("settle_time") / h - 1e-9), "fall_angle": col("fall_angle"),
        "theta0": col("theta0"), "theta_dot0": col("theta_dot0"),
        **{name: col(name) for name in ("actuator", "torque_max", "lag_time_constant", "wheel_inertia",
                                        "wheel_speed_max", "wheel_speed0", "delay_steps", "lean",
                                        "reference_omega")},
        "camber_sin": np.sin(col("camber")), "camber_cos": np.cos(col("camber")),
        "pulse_start": col("impulse_time"), "pulse_duration": col("impulse_duration"),
        "pulse_peak": model.half_sine_peak(col("impulse"), col("impulse_duration")),
        "gust_start": col("gust_start"), "gust_duration": col("gust_duration"),
        "gust_moment": col("gust_force") * col("gust_height"),
        "shimmy_amplitude": col("shimmy_amplitude"), "shimmy_omega": col("shimmy_omega"),
        "shimmy_phase": col("shimmy_phase"),
    }
    rows.update(motor_constants(p))
    return CONSTANTS.stack(rows)


def motor_constants(params: np.ndarray) -> dict[str, np.ndarray]:
    """The kernel's rows of the motor curve (see kernel.CONSTANTS) from parameter rows: the
    scaled torque at speed 0 and, per knot interval, its start, 1 / its width and its torque
    step (0 for a run without a motor curve, and for the intervals beyond the last knot)."""
    p, col = _columns(params)
    on = col("motor") > 0
    scale = np.where(on, col("motor_scale"), 0.0)
    speeds = np.stack([col(f"motor_knot_speed_{k}") for k in range(model.MOTOR_KNOTS)])
    torques = np.stack([col(f"motor_knot_torque_{k}") for k in range(model.MOTOR_KNOTS)]) * scale
    width = np.diff(speeds, axis=0)
    with np.errstate(divide="ignore"):
        inv = np.where(on & (width > 0), 1.0 / np.where(width > 0, width, 1.0), 0.0)
    step = np.where(width > 0, np.diff(torques, axis=0), 0.0)
    out = {"motor": on.astype(np.float64), "motor_torque_0": torques[0]}
    for k in range(model.MOTOR_KNOTS - 1):
        out[f"motor_speed_{k}"] = speeds[k]
        out[f"motor_inv_width_{k}"] = inv[k]
        out[f"motor_torque_step_{k}"] = step[k]
    return out


def plant_constants(params: np.ndarray) -> np.ndarray:
    """The plant's (len(plant CONSTANTS), n_runs) table of per-run constants."""
    p, col = _columns(params)
    return plants.constant_table(plant_of(p), col)


#: Parameter columns of the measurement offsets the kernel's OFFSETS feature handles.
OFFSET_PARAMS = ("roll_bias", "noise_roll", "steering_bias", "noise_steering", "steering_rate_bias",
                 "noise_steering_rate")
#: Parameter columns of the route's disturbances (the kernel's DISTURB feature). A cross-slope
#: also turns on OFFSETS' tracking of C^ (the plant and the controller see different angles).


def has_disturbances(params: np.ndarray) -> np.ndarray:
    """(n,) bool: the run meets a cross-slope, a curb impulse or a gust."""
    _, col = _columns(params)
    return (col("camber") != 0) | (col("impulse") != 0) | ((col("gust_force") != 0) & (col("gust_height") != 0))


def has_shimmy(params: np.ndarray) -> np.ndarray:
    """(n,) bool: the run's handlebar shimmies (the kernel's SHIMMY feature)."""
    _, col = _columns(params)
    return col("shimmy_amplitude") != 0


def shimmy_cover(params: np.ndarray, h: float) -> np.ndarray | None:
    """(n,) factors 1 / cos(omega h / 2) >= 1 of the shimmying runs' step-point suprema (1 for
    the others), or None for a batch without shimmy: a sinusoid of angular frequency omega
    [rad/s] sampled every h [s] reaches at least cos(omega h / 2) of its peak at a sample."""
    _, col = _columns(params)
    on = has_shimmy(params)
    if not on.any():
        return None
    return np.where(on, 1.0 / np.cos(0.5 * col("shimmy_omega") * h), 1.0)


def disturbance_sup(params: np.ndarray) -> np.ndarray:
    """sup_t |d_route(t)| [N m], the route's roll torque's supremum over the run (closed form).

    The curb's half-sine pulse peaks at pi |J| / (2 T); the gust's moment at |F| h (times
    |cos(theta - beta)| <= 1). Where their intervals overlap the two add, else the larger
    counts (docs/model.md, section 5.7).
    """
    p, col = _columns(params)
    pulse = np.abs(model.half_sine_peak(col("impulse"), col("impulse_duration")))
    gust = np.abs(col("gust_force") * col("gust_height"))
    t0, t1 = col("impulse_time"), col("impulse_time") + col("impulse_duration")
    g0, g1 = col("gust_start"), col("gust_start") + col("gust_duration")
    overlap = (t0 <= g1) & (g0 <= t1)
    return np.where(overlap, pulse + gust, np.maximum(pulse, gust))


def has_offsets(params: np.ndarray) -> np.ndarray:
    """(n,) bool: the run's roll, steering or steering-rate measurement has a bias or noise."""
    p, _ = _columns(params)
    return np.any(p[:, [P[name] for name in OFFSET_PARAMS]] != 0, axis=1) | (p[:, P["camber"]] != 0)


def features(params: np.ndarray, noisy: bool) -> dict[str, bool]:
    """The kernel features that parameter rows (of one control rate) use.

    noisy: the batch draws noise samples (a run draws them when one of its noise
    standard deviations is positive).
    """
    p, col = _columns(params)
    act = col("actuator")
    return {
        "SAMPLED": bool(np.any(col("update_steps") > 0)),
        "DELAY": bool(np.any(col("delay_steps") > 0)),
        "NOISY": bool(noisy and np.any(p[:, [P[name] for name in NOISE_PARAMS]] > 0)),
        "OFFSETS": bool(np.any(has_offsets(p))),
        "ACTUATOR": bool(np.any(act != ACT_IDEAL)),
        "LAG": bool(np.any(act == ACT_LAG)),
        "WHEEL": bool(np.any(act == ACT_WHEEL)),
        "LEAN": bool(np.any(col("lean") > 0)),
        "DISTURB": bool(np.any(has_disturbances(p))),
        "SHIMMY": bool(np.any(has_shimmy(p))),
    }


#: Features compiled together: a batch that uses one feature of a group gets the kernel
#: with the whole group. Fewer specialisations to compile (each takes 10-20 s of CPU the
#: first time) for a little unused arithmetic; the paper's case uses none of them, and a
#: feature compiled in but unused never changes a run's numbers (see escooter_cli.kernel).
FEATURE_GROUPS = (("SAMPLED",), ("DELAY",), ("OFFSETS", "NOISY"), ("ACTUATOR", "LAG", "WHEEL", "LEAN"),
                  ("DISTURB",), ("SHIMMY",))


def kernel_flags(used: dict[str, bool]) -> dict[str, bool]:
    """The kernel flags for the features a batch uses: each used feature's whole group."""
    flags = dict.fromkeys(kernel.FLAGS, False)
    for group in FEATURE_GROUPS:
        on = any(used.get(f, False) for f in group)
        flags.update(dict.fromkeys(group, on))
    return flags


@functools.lru_cache(maxsize=None)
def compiled_kernel(plant_name: str, flags: tuple[tuple[str, bool], ...]):
    """The kernel's specialisation for a plant and feature flags (compiled on first use,
    then loaded from numba's on-disk cache)."""
    return kernel.specialise(plants.PLANTS[plant_name].module, dict(flags))


def kernel_for(params: np.ndarray, noisy: bool):
    """The compiled kernel for parameter rows."""
    flags = kernel_flags(features(params, noisy))
    return compiled_kernel(plant_of(params).name, tuple(sorted(flags.items())))


def noise_updates(n_steps: int, update_steps: int) -> int:
    """Number of noise samples a run draws: one per control update (per step if continuous)."""
    return n_steps + 1 if update_steps == 0 else n_steps // update_steps + 1


# ----------------------------------------------------------------------------- python side


@dataclass(frozen=True)
class InputGrid:
    """Input series on the half-step grid t_k = k h / 2, k = 0 .. 2 n_steps.

    v [m/s], v_dot [m/s^2]; x and y the planner's steering series: the plant steers
    tan(delta) = alpha x, d(tan delta)/dt = alpha y (see inputs.py); w = dy/dt, for a
    plant whose equations contain the steering acceleration (None otherwise).
    """

    h: float
    n_steps: int
    v: np.ndarray
    v_dot: np.ndarray
    x: np.ndarray
    y: np.ndarray
    w: np.ndarray | None = None

    @classmethod
    def from_planner(cls, planner, duration: float, h: float, steer_acceleration: bool = False) -> "InputGrid":
        """The grid of a planner; with steer_acceleration, w = dy/dt too (:func:`series_rate`)."""
        n_steps = int(round(duration / h))
        t = np.arange(2 * n_steps + 1) * (0.5 * h)
        sig = planner.signals(t)
        as_c = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
        w = as_c(series_rate(lambda tt: planner.signals(tt).y, t)) if steer_acceleration else None
        return cls(h, n_steps, as_c(sig.v), as_c(sig.v_dot), as_c(sig.x), as_c(sig.y), w)

    def series(self, steer_acceleration: bool = False) -> tuple[np.ndarray, ...]:
        """(v, v_dot, x, y), the kernel's inputs, and w with steer_acceleration."""
        if steer_acceleration:
            if self.w is None:
                raise ValueError("this plant needs the steering series' rate w: build the grid with "
                                 "steer_acceleration=True")
            return (self.v, self.v_dot, self.x, self.y, self.w)
        return (self.v, self.v_dot, self.x, self.y)


#: Half-width [s] of the difference stencil of :func:`series_rate`.
RATE_STEP = 1e-4


def series_rate(f, t: np.ndarray) -> np.ndarray:
    """df/dt at times t [s] by the fourth-order central difference
    (f(t - 2e) - 8 f(t - e) + 8 f(t + e) - f(t + 2e)) / (12 e), e = RATE_STEP.

    For the planner's steering series y (whose rate is the steering acceleration): its
    truncation error is e^4 / 30 |f^(5)| (1e-18 of f^(5) in seconds), its rounding error
    about 1e-12 of |f|; a function whose third derivative jumps (a cubic-spline table, a
    smooth step's ends) is off by at most about e |jump of f''| at the jump. Inputs are
    evaluated up to 2e outside [0, duration] (every profile and path extends smoothly).
    """
    e = RATE_STEP
    return (f(t - 2 * e) - 8.0 * f(t - e) + 8.0 * f(t + e) - f(t + 2 * e)) / (12.0 * e)


@dataclass
class BatchResult:
    summary: np.ndarray          # (n_runs, N_SUMMARY)
    records: np.ndarray          # (n_slots, n_rec, N_RECORD)
    record_len: np.ndarray       # (n_slots,)
    record_every: int
    plant_states: np.ndarray | None = None  # (n_runs, len(plant STATES)): at the end, or where the run fell


#: Batches are padded (with copies of their last run) to a multiple of PAD runs and to at
#: least PAD_MIN, so that every run goes through the same vectorised instructions (LLVM
#: runs a scalar copy of the loop for remainders and for trip counts below the cost of its
#: runtime alias checks, 44-48 runs here): the results cannot depend on the chunking
#: through the code path a run takes. A plant whose step loop LLVM does not vectorise
#: (it declares ``VECTORISED = False``, see :mod:`escooter_cli.plants`) has one code path
#: for every run already, and its batches are not padded: a study of a few runs of the
#: whipple plant simulated 128 runs for each before.
PAD = 16
PAD_MIN = 128


def padded_size(n: int, vectorised: bool = True) -> int:
    """The number of runs a batch of n is integrated as (n itself for a plant whose step
    loop is scalar)."""
    if not vectorised:
        return n
    return max(PAD_MIN, -(-n // PAD) * PAD)


def _pad(a: np.ndarray, n: int, axis: int = 0, vectorised: bool = True) -> np.ndarray:
    return _pad_to(a, n, padded_size(n, vectorised), axis)


def _pad_to(a: np.ndarray, n: int, total: int, axis: int = 0) -> np.ndarray:
    """a (n entries along axis) with copies of its last entry up to total."""
    if total == n:
        return a
    idx = np.concatenate([np.arange(n), np.full(total - n, n - 1)])
    return np.take(a, idx, axis=axis)


def vectorised_plant(entry) -> bool:
    """Whether the engine's step loop vectorises across runs with the plant of this
    registry entry (its module's ``VECTORISED``, True unless it says otherwise)."""
    return bool(getattr(entry.module, "VECTORISED", True))


def run_batch(grid: InputGrid, params: np.ndarray, record_slot: np.ndarray | None = None,
              record_every: int = 1, noise=None) -> BatchResult:
    """Integrate a batch of runs sharing one input grid.

    Parameters
    ----------
    grid : InputGrid
    params : (n_runs, N_PARAMS) float array, columns :data:`PARAMS`, all of one plant
    record_slot : (n_runs,) int array, slot index for runs whose time series is kept, else -1
    record_every : keep every this many steps
    noise : the runs' standard-normal noise samples, one per control update (every step
        for continuous control), in the order of :data:`NOISE`: an (n_runs, n_updates,
        N_NOISE) array, or one generator per run (None for a run without noise) from which
        the samples are drawn in blocks as the integration proceeds (the same numbers as
        drawing them at once); None without noise
    """
    params = np.atleast_2d(np.asarray(params, dtype=np.float64))
    n_runs = params.shape[0]
    if record_slot is None:
        record_slot = np.full(n_runs, -1, dtype=np.int64)
    record_slot = np.ascontiguousarray(record_slot, dtype=np.int64)
    n_slots = int(record_slot.max()) + 1 if n_runs and record_slot.max() >= 0 else 0
    n_rec = grid.n_steps // record_every + 1
    rec = np.zeros((n_slots, n_rec if n_slots else 0, N_RECORD))
    rec_len = np.zeros(n_slots, dtype=np.int64)
    summary = np.empty((n_runs, N_SUMMARY))
    plant_states = np.empty((n_runs, len(plant_of(params).module.STATES) if n_runs else 0))
    # one kernel call per control rate (continuous control is rate 0)
    for u in np.unique(params[:, P["update_steps"]]):
        sel = np.flatnonzero(params[:, P["update_steps"]] == u)
        part = None
        if isinstance(noise, np.ndarray):
            part = noise[sel]
        elif noise is not None:
            part = [noise[i] for i in sel]
        summary[sel], plant_states[sel] = _run_rate(grid, params[sel], record_slot[sel], int(record_every), part,
                                                    int(u), rec, rec_len)
    return BatchResult(summary, rec, rec_len, int(record_every), plant_states)


def _noise_source(noise, n_runs: int, n_updates: int):
    """(block, fill(count)) for the noise of a batch padded to n_runs: the block is
    (runs, updates, N_NOISE); fill draws the next ``count`` updates of every run into it
    (None: the block holds every update already)."""
    n_real = len(noise)
    if isinstance(noise, np.ndarray):
        return np.ascontiguousarray(_pad_to(np.asarray(noise, dtype=np.float64), n_real, n_runs)), None
    block = np.zeros((n_runs, max(1, min(n_updates, NOISE_BUDGET // (n_runs * N_NOISE * 8))), N_NOISE))
    drawn = np.array([i for i, gen in enumerate(noise) if gen is not None], dtype=np.int64)
    generators = List([noise[i] for i in drawn])

    def fill(count: int) -> None:
        kernel.fill_noise(generators, drawn, block, count)
        block[n_real:, :count] = block[n_real - 1, :count]

    return block, fill


def _run_rate(grid: InputGrid, params: np.ndarray, slots: np.ndarray, every: int, noise, update_steps: int,
              rec: np.ndarray, rec_len: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Integrate runs of one control rate; returns their (n, N_SUMMARY) summaries and
    (n, n_plant_states) final plant states, and fills the records of their slots."""
    n = params.shape[0]
    entry = plant_of(params)
    vec = vectorised_plant(entry)
    n_pad = padded_size(n, vec)
    rows = _pad(params, n, vectorised=vec)
    constants = _pad(run_constants(params, grid.h), n, axis=1, vectorised=vec)
    K = widened(constants)
    Pt = widened(_pad(plant_constants(params), n, axis=1, vectorised=vec))
    slots = np.concatenate([slots, np.full(n_pad - n, -1, dtype=np.int64)])
    kern = kernel_for(params, noise is not None)
    noisy = bool(noise is not None and features(params, True)["NOISY"])
    X = STATE.views(STATE.table(n_pad))
    PC = tuple(staggered(np.zeros((len(entry.module.COEFFICIENTS), n_pad))))
    plant_states = staggered(np.zeros((len(entry.module.STATES), n_pad)))
    Z = tuple(plant_states)
    sm = SUMMARY.table(n_pad)
    acc = SUMMARY.views(sm)
    series = grid.series(bool(getattr(entry.module, "STEER_ACCELERATION", False)))
    # delay ring buffers: the last delay_steps + 1 step points' theta and theta_dot
    delay = int(rows[:, P["delay_steps"]].max()) if n else 0
    ring = (np.zeros((delay + 1, n_pad)), np.zeros((delay + 1, n_pad)))
    kern.start(series, K, Pt, X, PC, Z, acc, ring)
    recording = (slots, int(every), rec, rec_len)
    steps = grid.n_steps + 1
    n_updates = noise_updates(grid.n_steps, update_steps)
    per_update = max(update_steps, 1)
    if noisy:
        block, fill = _noise_source(noise, n_pad, n_updates)
    else:
        block, fill = np.zeros((n_pad, 0, N_NOISE)), None
    down = False
    first_update = 0
    while first_update < n_updates:
        count = block.shape[1] if fill is not None else n_updates
        count = min(count, n_updates - first_update)
        if fill is not None:
            fill(count)
        first = first_update * per_update
        stop = min(steps, (first_update + count) * per_update)
        run = (float(grid.h), int(grid.n_steps), int(update_steps), int(first_update), bool(down))
        down = kern.advance(first, stop, run, series, K, Pt, X, PC, Z, acc, block, ring, recording)
        first_update += count
    return _finish(grid, rows, constants, X, sm)[:n], plant_states.T[:n]


def _finish(grid: InputGrid, rows: np.ndarray, K: np.ndarray, X, sm: np.ndarray) -> np.ndarray:
    """The summaries derived after the run: falls, end times, the disturbance suprema, and
    the values of features a run does not use. Returns (n, N_SUMMARY)."""
    row = SUMMARY.index
    k = CONSTANTS.index
    fall_t = sm[row["fall_time"]]
    fallen = ~np.isnan(fall_t)
    sm[row["fallen"]] = np.where(fallen, 1.0, 0.0)
    sm[row["end_time"]] = np.where(fallen, np.maximum(fall_t - grid.h, 0.0), grid.n_steps * grid.h)
    lean = rows[:, P["lean"]] > 0
    if not lean.any():
        # the upright reference regulates theta itself
        for e, th in (("e_max", "theta_max"), ("e_max_time", "theta_max_time"), ("e_dot_max", "theta_dot_max"),
                      ("e_dot_max_time", "theta_dot_max_time")):
            sm[row[e]] = sm[row[th]]
    sm[row["e_dist_sup"]] = np.where(lean, sm[row["e_dist_sup"]], 0.0)
    # C^'s suprema are kept where a roll offset can make them count (bias_angle > 0)
    offsets = has_offsets(rows)
    for name in ("c_hat_sq_sup", "c_hat_prior_sup"):
        sm[row[name]] = np.where(offsets, sm[row[name]], 0.0)
    g_hat = K[k["g_hat"]]
    g_tilde = K[k["gravity_torque"]] - g_hat
    bias_angle, bias_const = K[k["bias_angle"]], K[k["bias_const"]]
    beta = model.bias_margin(sm[row["c_hat_sq_sup"]], g_hat, bias_angle, bias_const)
    # C~ is sampled at the step points, where a shimmy's sinusoid can hide up to a factor
    # cos(omega h / 2) of its peak: a shimmying run's suprema are divided by it (docs/model.md,
    # section 5.7); every other run's are taken as they are
    cover = shimmy_cover(rows, grid.h)
    c_sq = sm[row["c_tilde_sq_sup"]] if cover is None else sm[row["c_tilde_sq_sup"]] * cover**2
    sm[row["u_sup"]] = model.effective_disturbance(c_sq, g_tilde, beta)
    sm[row["w_sup"]] = np.sqrt(c_sq) + beta
    cmax, ehat = sm[row["c_tilde_prior_sup"]], sm[row["c_hat_prior_sup"]]
    if cover is not None:
        cmax = cmax * cover
        sm[row["e_dist_sup"]] = sm[row["e_dist_sup"]] * cover
    beta = model.bias_margin(ehat**2, g_hat, bias_angle, bias_const)
    sm[row["u_prior"]] = model.effective_disturbance(cmax**2, g_tilde, beta)
    sm[row["w_prior"]] = cmax + beta
    # the route's disturbances add their supremum to every bound's disturbance; a cross-slope
    # also leaves G~ (sin(theta - beta) - sin theta) when the tight bound moves G~ theta into
    # the loop (docs/model.md, section 5.7)
    route = disturbance_sup(rows)
    camber = rows[:, P["camber"]]
    tilt = np.where(camber != 0, np.abs(g_tilde) * 2.0 * np.abs(np.sin(0.5 * camber)), 0.0)
    for name, extra in (("u_sup", route), ("u_prior", route), ("w_sup", route + tilt), ("w_prior", route + tilt)):
        sm[row[name]] = sm[row[name]] + extra
    wheel = rows[:, P["actuator"]] == ACT_WHEEL
    w_i = rows[:, P["wheel_inertia"]]
    momentum = w_i * (X.theta_dot + X.wheel_speed) - w_i * (rows[:, P["theta_dot0"]] + rows[:, P["wheel_speed0"]])
    sm[row["wheel_momentum_change"]] = np.where(wheel, momentum, 0.0)
    sm[row["impulse"]] = np.where(wheel, sm[row["impulse"]], 0.0)
    for name in ("wheel_momentum_peak", "power_peak", "power_sq_integral", "energy", "energy_drive",
                 *(f"duty_{k}" for k in range(5))):
        sm[row[name]] = np.where(wheel, sm[row[name]], 0.0)
    return np.ascontiguousarray(sm.T)


def reference_rhs(row: np.ndarray):
    """f(u, theta, theta_dot) -> (theta'', tau, C, C^) of one parameter row under continuous
    control without noise, from the kernel's own functions (for solve_ivp references);
    u = (v, v_dot, x, y) at the time (and w for a plant with STEER_ACCELERATION). A plant
    with further states gets them at their initial values."""
    params = np.atleast_2d(np.asarray(row, dtype=np.float64))
    K = run_constants(params, 1.0)
    Pt = plant_constants(params)
    entry = plant_of(params)
    kern = compiled_kernel(entry.name, tuple(sorted(kernel_flags({"OFFSETS": True}).items())))
    X = STATE.views(STATE.table(1))
    PC = tuple(np.zeros((len(entry.module.COEFFICIENTS), 1)))
    Z = tuple(np.zeros((len(entry.module.STATES), 1)))
    zero = tuple(np.zeros(1) for _ in range(5 if getattr(entry.module, "STEER_ACCELERATION", False) else 4))
    ring = (np.zeros((1, 1)), np.zeros((1, 1)))
    kern.start(zero, K, Pt, X, PC, Z, SUMMARY.views(SUMMARY.table(1)), ring)

    def rhs(u, theta, theta_dot):
        return kern.closed_loop(tuple(float(x) for x in u), float(theta), float(theta_dot), K, Pt, X)

    return rhs
