"""The compiled step loop of the batched engine: one source for every kind of run.

Every run of a batch is integrated with the classical fourth-order Runge-Kutta method on
the same step h. The runs sit in the innermost loop (one step of every run, then the
next step), each run's constants in a column of a table, so that the loop vectorises and
the latency of one run's chain of operations is hidden behind the others.

One source covers every feature: continuous or sampled-data control (zero-order hold),
a per-run sensing delay (a ring buffer of past states, so runs with different delays
share a batch), per-run sensor noise, torque limits, an actuator lag, a momentum wheel,
the lean-into-turns reference, the route's disturbances, a handlebar shimmy, and any plant
of :mod:`escooter_cli.plants`. Each feature
is a compile-time constant below (``SAMPLED``, ``DELAY``, ...); the engine compiles the
functions of this module once per combination a batch needs
(:func:`specialise`), so the paper's case (continuous control, ideal actuator, upright)
compiles none of the rest and pays nothing for it. A feature that is compiled in but
unused by a run (a zero delay, no noise, an unlimited actuator, the upright reference in
a batch that also leans) gives that run exactly the numbers it gets without the feature:
results never depend on which runs share a batch.

Arithmetic is strict IEEE (no fast-math), with explicit fused multiply-adds (:func:`fma`)
and branch-free selections (:func:`select`), so every run gets the same bits in every
process, on every core and in every batch.
"""

from __future__ import annotations

import functools
import hashlib
import math
import sys
import types
from pathlib import Path

import llvmlite.binding as _llvm
import numba
import numpy as np
from numba import types as nbtypes
from numba.extending import intrinsic, overload, register_jitable

from . import layout as _layout
from . import model
from . import plants as _plants
from .layout import Layout
from .plants import one_body

# ----------------------------------------------------------------------------- layouts

#: Rows of the per-run constant table K (see :func:`escooter_cli.engine.run_constants`).
CONSTANTS = Layout("CONSTANTS", (
    # the linearised upright loop (the plant's M, G; the controller's G^ and gains)
    "total_inertia", "gravity_torque", "g_hat", "kp", "kd", "fl",
    # the controller's model: its estimates, the planner's steering factor, the model's sign
    "est_mass", "est_com_height", "est_com_distance", "curvature_per_input", "alpha", "sign",
    "est_total_inertia", "est_gravity_torque",
    # measurement: scale, biases and noise standard deviations
    "speed_scale", "speed_bias", "steering_bias", "steering_rate_bias", "roll_bias", "roll_rate_bias",
    "noise_roll", "noise_roll_rate", "noise_speed", "noise_steering", "noise_steering_rate", "noisy",
    "bias_angle", "bias_const",
    # analysis and initial state
    "settle_step", "fall_angle", "theta0", "theta_dot0",
    # actuator, sensing delay, reference
    "actuator", "torque_max", "lag_time_constant", "wheel_inertia", "wheel_speed_max", "wheel_speed0",
    "delay_steps", "lean", "reference_omega",
    # disturbances of the route (DISTURB): the road's cross-slope beta (sin, cos), the curb's
    # half-sine torque pulse (start [s], duration [s], peak [N m]) and the gust's (1 - cos)
    # force times its height (start [s], duration [s], peak moment F h [N m])
    "camber_sin", "camber_cos", "pulse_start", "pulse_duration", "pulse_peak",
    "gust_start", "gust_duration", "gust_moment",
    # the handlebar shimmy (SHIMMY): delta_s = A sin(omega t + phi) added to the plant's steering
    # (amplitude [rad], angular frequency [rad/s], phase [rad])
    "shimmy_amplitude", "shimmy_omega", "shimmy_phase",
    # a momentum wheel's motor curve (motor > 0): the torque it can drive with at |wheel speed| w is
    # motor_torque_0 + sum_k clip((w - motor_speed_k) motor_inv_width_k, 0, 1) motor_torque_step_k
    "motor", "motor_torque_0",
    *(f"motor_{name}_{k}" for k in range(model.MOTOR_KNOTS - 1) for name in ("speed", "inv_width", "torque_step")),
), __name__)
C = CONSTANTS.rows

#: Rows of the per-run state between steps (and between the calls of one batch).
STATE = Layout("STATE", (
    "theta", "theta_dot",
    "lag_torque",        # the lagging actuator's torque [N m]
    "wheel_speed",       # the momentum wheel's speed relative to the frame [rad/s]
    "ref_angle", "ref_rate",   # the lean reference filter's output theta_f, theta_f'
    "lean_target",       # theta_d: at the step's start (continuous control) or held since the last update
    "torque_held", "c_hat_held",   # sampled-data control: the command and C^ held since the last update
    # measurement offsets of the moment (bias plus the noise sample of the update)
    "roll_offset", "roll_cos", "roll_sin", "rate_offset", "speed_offset", "steer_tan_offset", "steer_rate_offset",
    # the law's C^ = e1 + e2 sin(theta^) at the step's start (the controller's coefficients
    # times fl: 0 for PD)
    "e1", "e2",
), __name__)

#: Rows of the per-run summary table; the kernel fills those up to ``c_hat_prior_sup`` and
#: from ``e_max`` on, the engine derives the rest after the run.
SUMMARY = Layout("SUMMARY", (
    "fallen", "fall_time", "nonfinite", "end_time",
    "theta_max", "theta_max_time", "theta_dot_max", "theta_dot_max_time",
    "theta_max_all", "tau_peak", "tau_sq_integral",
    # suprema of C~^2 and C^^2 along the run, and of the a priori terms (model.apriori_terms);
    # those of C^ only for a run with a measurement offset (else 0: they enter the bounds
    # through a roll bias alone)
    "c_tilde_sq_sup", "c_hat_sq_sup", "c_tilde_prior_sup", "c_hat_prior_sup",
    # derived after the run from the suprema above
    "u_sup", "w_sup", "u_prior", "w_prior",
    # the regulated error e = theta - theta_ref (e = theta for the upright reference), and the
    # disturbance of its comparison system (the lean reference; 0 for the upright)
    "e_max", "e_max_time", "e_dot_max", "e_dot_max_time", "e_dist_sup",
    # actuators; the impulse of the torque on the frame and the change of the wheel's
    # angular momentum for a momentum wheel (0 otherwise)
    "wheel_speed_max", "torque_limit_time", "wheel_limit_time", "impulse", "wheel_momentum_change",
    # the lean reference's largest |theta_ref| and its value at t = 0
    "lean_max", "theta_ref0",
    # the steer servo's torque of a plant with one (STEER_TORQUE; 0 otherwise): peak |.| and integral of its square
    "steer_torque_peak", "steer_torque_sq_integral",
    # a momentum wheel's power and energy (0 otherwise): peak |I_w (w + theta')| of the wheel's angular
    # momentum; the motor's mechanical power p = t_m w (w relative to the frame): peak |p|, the integrals of
    # p^2, p (the net energy, regeneration included) and max(p, 0) (the energy it drives with); and the time
    # |tau| spends in each fifth of torque_max (duty_0: below 20 %, ..., duty_4: 80 % and above)
    "wheel_momentum_peak", "power_peak", "power_sq_integral", "energy", "energy_drive",
    *(f"duty_{k}" for k in range(5)),
), __name__)

#: Signals recorded for runs with a recording slot.
RECORD = Layout("RECORD", ("theta", "theta_dot", "tau", "c_true", "c_tilde", "u_eff", "wheel_speed",
                           "theta_ref", "steer_torque"), __name__)

#: Order of the standard-normal noise samples of one update (the noise array's last axis).
NOISE_SAMPLES = Layout("NOISE_SAMPLES", ("roll", "roll_rate", "speed", "steering", "steering_rate"), __name__)
Z_NOISE = NOISE_SAMPLES.rows

#: Codes of the parameter column "actuator" and of "law".
ACT_IDEAL, ACT_SATURATED, ACT_LAG, ACT_WHEEL = 0.0, 1.0, 2.0, 3.0
LAW_PD, LAW_FL = 0.0, 1.0

# ----------------------------------------------------------------------------- building blocks

# The loops over runs read and write some forty arrays; LLVM's loop vectoriser gives up
# beyond 8 runtime alias checks by default ("too many memory checks needed"). The checks
# cost a few comparisons per loop, nothing against its body, so allow more of them.
_llvm.set_option("", "-runtime-memory-check-threshold=4096")
_llvm.set_option("", "-memory-check-merge-threshold=4096")
_llvm.set_option("", "-vectorize-memory-check-threshold=4096")

#: No fast-math: floating-point operations are evaluated as written (strict IEEE, NaN and
#: infinity respected, so a diverging run is seen), and fused multiply-adds only where the
#: code asks for them (:func:`fma`). That is what makes the bits of a run the same in
#: scalar and vectorised code, in any batch and on any core.
FASTMATH = False

# The kernel's helpers (the law, the actuator, the plant's right-hand side, the RK4 stage)
# are compiled as functions of their own, and LLVM inlines them into the loops over runs,
# where the loop vectoriser needs them. Inlining them in numba's own IR instead
# (inline="always") types and lowers every call site's copy again: the first compile of a
# variant took two to three times longer (21 s of CPU against 11 s for the paper's, 35 s
# against 12 s with the momentum wheel), for the same machine code. LLVM's default
# threshold (225) leaves the larger helpers (the actuator with a momentum wheel) as calls,
# which stops the vectorisation of their loop (a quarter of the speed); a threshold above
# their size inlines them all.
_llvm.set_option("", "-inline-threshold=5000")
_inline = numba.njit(nogil=True, error_model="numpy", fastmath=FASTMATH)


@intrinsic
def fma(typingctx, a, b, c):
    """a * b + c with a single rounding (LLVM's llvm.fma), in compiled code only."""
    sig = nbtypes.float64(nbtypes.float64, nbtypes.float64, nbtypes.float64)

    def codegen(context, builder, signature, args):
        args = [context.cast(builder, v, t, nbtypes.float64) for v, t in zip(args, signature.args)]
        return builder.fma(*args)

    return sig, codegen


@overload(model.fma, inline="always")
def _model_fma(a, b, c):
    """Compiled code that calls model.fma gets the fused instruction."""
    if all(isinstance(x, (nbtypes.Float, nbtypes.Integer)) for x in (a, b, c)):
        return lambda a, b, c: fma(float(a), float(b), float(c))
    return None


@intrinsic
def select(typingctx, c, a, b):
    """c ? a : b as one LLVM select (no branch), in compiled code only."""
    sig = nbtypes.float64(nbtypes.boolean, nbtypes.float64, nbtypes.float64)

    def codegen(context, builder, signature, args):
        a, b = (context.cast(builder, v, t, nbtypes.float64) for v, t in zip(args[1:], signature.args[1:]))
        return builder.select(args[0], a, b)

    return sig, codegen


@_inline
def vmax(a, b):
    """max(a, b) as Python computes it for floats (b if b > a else a), branch-free."""
    return select(b > a, b, a)


@_inline
def vmin(a, b):
    """min(a, b) as Python computes it for floats (b if b < a else a), branch-free."""
    return select(b < a, b, a)


@_inline
def keep(x):
    """x + 0.0: the value x (-0.0 becomes +0.0), in a form LLVM cannot prove to be the value
    just loaded. Storing select(c, x, old) back where old came from is otherwise turned into
    a masked store (vmaskmovpd), slow on AMD Zen; with a dozen such updates the step loop
    ran at 810 instead of 928 runs/s on one core of the benchmark machine."""
    return x + 0.0


_TWO_OVER_PI = 2.0 / np.pi
_PIO2_HI = 1.57079632673412561417e+00   # Cody-Waite split of pi/2 (fdlibm)
_PIO2_LO = 6.07710050650619224932e-11
_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11


@_inline
def sincos_small(d):
    """sin d and cos d for |d| <= pi/4 (fdlibm's minimax polynomials, no reduction)."""
    z = d * d
    s = fma(d * z, fma(z, fma(z, fma(z, fma(z, fma(z, _S6, _S5), _S4), _S3), _S2), _S1), d)
    c = fma(z * z, fma(z, fma(z, fma(z, fma(z, fma(z, _C6, _C5), _C4), _C3), _C2), _C1), fma(-0.5, z, 1.0))
    return s, c


@_inline
def sincos(x):
    """sin x and cos x without branches (so loops over runs vectorise).

    Reduction by a two-part pi/2 (accurate to ~1 ulp for |x| < 1e5 rad, far beyond any roll
    angle), :func:`sincos_small` on [-pi/4, pi/4], and the quadrant applied by arithmetic
    instead of a branch.
    """
    k = np.rint(x * _TWO_OVER_PI)
    r = fma(-k, _PIO2_LO, fma(-k, _PIO2_HI, x))
    s, c = sincos_small(r)
    q = k - 4.0 * np.floor(0.25 * k)
    half = np.floor(0.5 * q)
    odd = q - 2.0 * half
    sign = 1.0 - 2.0 * half
    sn = sign * (odd * c + (1.0 - odd) * s)   # exact selections (odd is 0 or 1)
    cs = sign * (odd * -s + (1.0 - odd) * c)
    return sn, cs


@overload(model.sin_cos, inline="always")
def _model_sin_cos(x):
    """Compiled code that calls model.sin_cos gets the branch-free :func:`sincos`."""
    if isinstance(x, nbtypes.Float):
        return lambda x: sincos(x)
    return None


@_inline
def angle_sum(sn, cs, d):
    """sin and cos of theta + d from those of theta and a small d (|d| <= pi/4)."""
    sd, cd = sincos_small(d)
    return fma(sn, cd, cs * sd), fma(cs, cd, -(sn * sd))


#: Plain functions of :mod:`escooter_cli.model` that compiled code may call (inlined).
MODEL_FUNCTIONS = (
    model.kinematic_curvature, model.yaw_rates, model.tan_rate, model.centrifugal_torque, model.gravity_torque,
    model.total_roll_inertia, model.roll_acceleration, model.pd_torque, model.linearizing_torque,
    model.upright_stiffness, model.measurement_bias_terms, model.bias_margin, model.effective_disturbance,
    model.apriori_terms, model.lean_equilibrium_estimate, model.lean_equilibrium_step, model.reference_acceleration,
    model.wheel_torque_at_speed_limit, model.damping_discriminant, model.karnopp_coefficient,
    model.shimmy_angle, model.steering_with_shimmy,
)
_compiled_plain = set()


def compile_in_kernels(fn):
    """Let compiled code call the plain function ``fn``: numba compiles it once as a
    function of its own, which LLVM inlines into its callers where it is small enough (see
    ``_inline``). Returns fn unchanged (Python callers are not affected)."""
    if fn not in _compiled_plain:
        register_jitable(fn)
        _compiled_plain.add(fn)
    return fn


for _fn in MODEL_FUNCTIONS:
    compile_in_kernels(_fn)


def compile_plant(plant_module) -> None:
    """Let compiled code call a plant module's interface functions (see escooter_cli.plants)
    and the plain functions it declares in HELPERS."""
    for name in _plants.COMPILED:
        compile_in_kernels(getattr(plant_module, name))
    for fn in getattr(plant_module, "HELPERS", ()):
        compile_in_kernels(fn)


for _entry in _plants.PLANTS:
    compile_plant(_entry.module)


def _generate(name: str, args: str, body: str):
    """The function ``def name(args): return body`` (for tuple helpers of a given length)."""
    env: dict = {"fma": fma, "select": select}
    exec(f"def {name}({args}):\n    return {body}\n", env)  # noqa: S102 - generated from integers only
    return env[name]


def _as_tuple(items: list[str]) -> str:
    return "(" + "".join(f"{x}, " for x in items) + ")"


def values_at(rows, i):
    """(rows[0][i], ..., rows[-1][i]): entry i of each array of a tuple, as a tuple of floats."""
    return tuple(r[i] for r in rows)


@overload(values_at, inline="always")
def _values_at(rows, i):
    return _generate("values_at", "rows, i", _as_tuple([f"rows[{c}][i]" for c in range(len(rows))]))


def set_values_at(rows, i, values):
    """rows[c][i] = values[c] for every c (a tuple of floats into entry i of a tuple of arrays)."""
    for r, v in zip(rows, values):
        r[i] = v


@overload(set_values_at, inline="always")
def _set_values_at(rows, i, values):
    lines = "".join(f"    rows[{c}][i] = values[{c}]\n" for c in range(len(values))) or "    pass\n"
    env: dict = {}
    exec(f"def set_values_at(rows, i, values):\n{lines}", env)  # noqa: S102 - generated from integers only
    return env["set_values_at"]


def axpy(a, x, y):
    """The tuple (fma(a, x[c], y[c]) for every c): a stage's state y + a x."""
    return tuple(a * xc + yc for xc, yc in zip(x, y))


@overload(axpy, inline="always")
def _axpy(a, x, y):
    count = len(y)
    return _generate("axpy", "a, x, y", _as_tuple([f"fma(a, x[{c}], y[{c}])" for c in range(count)]))


def rk4_update(h6, y, k1, k2, k3, k4):
    """The RK4 step y + h/6 (k1 + 2 k2 + 2 k3 + k4) of a tuple of states (h6 = h / 6)."""
    return tuple(h6 * (a + 2 * (b + c) + d) + yc for yc, a, b, c, d in zip(y, k1, k2, k3, k4))


@overload(rk4_update, inline="always")
def _rk4_update(h6, y, k1, k2, k3, k4):
    count = len(y)
    terms = [f"fma(h6, fma(2.0, k2[{c}] + k3[{c}], k1[{c}] + k4[{c}]), y[{c}])" for c in range(count)]
    return _generate("rk4_update", "h6, y, k1, k2, k3, k4", _as_tuple(terms))


def select_tuple(cond, a, b):
    """(select(cond, a[c], b[c]) for every c)."""
    return tuple(x if cond else y for x, y in zip(a, b))


@overload(select_tuple, inline="always")
def _select_tuple(cond, a, b):
    count = len(a)
    return _generate("select_tuple", "cond, a, b", _as_tuple([f"select(cond, a[{c}], b[{c}])"
                                                              for c in range(count)]))


@_inline
def runs(X):
    """The run indices 0 .. n - 1, n the length of the state's rows (the constant tables may
    have more columns, see layout.widened), unsigned: a signed index is wrapped for
    negative values (i + n if i < 0), and LLVM did not always see through that select in
    the step loop, which then was not vectorised."""
    return range(np.uint64(X.theta.shape[0]))


# ----------------------------------------------------------------------------- compile-time constants

# The constants of a specialisation (see specialise). The values here are the paper's
# case: the corrected one-body plant, continuous control, no delay, no noise, no
# measurement offsets, an ideal actuator and the upright reference.
PLANT = one_body                  # the plant module
SAMPLED = False                   # control updates every update_steps steps, held in between
DELAY = False                     # some run senses the state of delay_steps steps ago
NOISY = False                     # runs draw a noise sample per control update (when given samples)
OFFSETS = False                   # some run has a bias or noise on roll, steering or steering rate
ACTUATOR = False                  # some run's actuator is not ideal (torque limit)
LAG = False                       # some run's actuator is a first-order lag
WHEEL = False                     # some run's actuator is a momentum wheel
LEAN = False                      # some run leans into turns (the lean reference)
DISTURB = False                   # some run meets a disturbance of the route (camber, curb, gust)
SHIMMY = False                    # some run's handlebar shimmies (a sinusoid added to the plant's steering)
# of the plant module (its declarations, see escooter_cli.plants):
STEER_ACCELERATION = False        # the inputs carry the steering series' second derivative w
STEER_TORQUE = False              # the plant returns the steer servo's torque

_PI_4 = 0.25 * np.pi

# Arrays the loops write are reached from the arguments directly (X.theta, acc.fall_time)
# or by indexing (ring[0]), never by unpacking a tuple (a, b = ring): numba's dead-code
# elimination does not follow tuple unpacking, and drops writes it takes for unobserved.

# ----------------------------------------------------------------------------- controller


def controller_coefficients(u, K, i, X):
    """(r1, r2) [N m] of the controller's C^ = r1 + r2 sin(theta^) at inputs u = (v, v_dot, x, y).

    The controller evaluates the paper's C with its estimates and its measurements: speed
    speed_scale v + speed_offset, steering angle delta + b with tan(b) = steer_tan_offset,
    steering rate delta_dot + steer_rate_offset (noise included in the offsets). The plant
    steers tan(delta) = alpha x (see inputs.py); by the tangent addition formula, with
    D = 1 - tan(delta) tan(b), tan(delta^) = (tan delta + tan b) / D and
    d(tan delta^)/dt = alpha y (1 + tan^2 b) / D^2 + steer_rate_offset (1 + tan^2 delta^).
    Without steering offsets (OFFSETS False) the division is skipped: same numbers.
    """
    v = u[0]
    v_dot = u[1]
    x = u[2]
    y = u[3]
    alpha = K[C.alpha, i]
    tan_delta = alpha * x
    if OFFSETS:
        toff = X.steer_tan_offset[i]
        inv_d = 1.0 / (1.0 - tan_delta * toff)
        tan_m = (tan_delta + toff) * inv_d
        tan_m_rate = alpha * y * (1.0 + toff * toff) * inv_d * inv_d + X.steer_rate_offset[i] * (1.0 + tan_m * tan_m)
    else:
        tan_m = tan_delta
        tan_m_rate = alpha * y
    scale = K[C.speed_scale, i]
    v_m = scale * v + X.speed_offset[i]
    q = K[C.curvature_per_input, i]
    psi_dot, psi_ddot = model.yaw_rates(v_m, scale * v_dot, tan_m * q, tan_m_rate * q)
    m = K[C.est_mass, i]
    h = K[C.est_com_height, i]
    r = K[C.est_com_distance, i]
    sign = K[C.sign, i]
    r1 = model.centrifugal_torque(m, h, r, psi_dot, psi_ddot, v_m, 0.0, sign)
    r2 = model.centrifugal_torque(m, h, r, psi_dot, psi_ddot, v_m, 1.0, sign) - r1
    return r1, r2


def scaled(r, K, i):
    """The law's share (fl r1, fl r2) of the controller's coefficients r: FL-PD cancels
    C^ (fl = 1), PD does not (fl = 0)."""
    fl = K[C.fl, i]
    return fl * r[0], fl * r[1]


def command(th, om, sn, cs, e, ref, K, i, X):
    """The commanded torque [N m] and C^ [N m] of PD or FL-PD at the state (th, om) with
    sin, cos (sn, cs), the law's coefficients e (:func:`scaled`) and the reference
    ref = (theta_f, theta_f', theta_f'').

    The law acts on the measured roll th + roll_offset (its sine and cosine by the
    angle-sum identities) and rate om + rate_offset; with the lean reference on the error
    theta^ - theta_f, and FL-PD adds the feedforward M^ theta_f''. FL-PD cancels
    C^ cos theta^ + G^ sin theta^ (fl = 1; PD: fl = 0, G^ = 0).
    """
    th_m = th
    om_m = om + X.rate_offset[i]
    sn_m = sn
    cs_m = cs
    if OFFSETS:
        co = X.roll_cos[i]
        so = X.roll_sin[i]
        th_m = th + X.roll_offset[i]
        sn_m = fma(sn, co, cs * so)
        cs_m = fma(cs, co, -(sn * so))
    if LEAN:
        th_m = th_m - ref[0]
        om_m = om_m - ref[1]
    c_hat = e[0] + e[1] * sn_m
    tau = model.pd_torque(th_m, om_m, K[C.kp, i], K[C.kd, i]) + model.linearizing_torque(cs_m, sn_m, c_hat,
                                                                                          K[C.g_hat, i])
    if LEAN:
        tau = fma(K[C.fl, i] * K[C.est_total_inertia, i], ref[2], tau)
    return tau, c_hat


def lean_equilibrium(r, guess, iterations, K, i):
    """model.lean_equilibrium with the controller's coefficients r and estimated gravity,
    its Newton steps written out (a loop inlined into numba's IR trips one of its checks)."""
    g = K[C.est_gravity_torque, i]
    td = model.lean_equilibrium_step(r[0], r[1], g, guess)
    td = model.lean_equilibrium_step(r[0], r[1], g, td)
    if iterations == 4:
        td = model.lean_equilibrium_step(r[0], r[1], g, td)
        td = model.lean_equilibrium_step(r[0], r[1], g, td)
    return td


def lean_target(r, guess, K, i):
    """theta_d [rad] of a leaning run from the controller's coefficients r (two Newton steps
    from the previous value); 0 for an upright run."""
    return select(K[C.lean, i] > 0.0, lean_equilibrium(r, guess, 2, K, i), 0.0)


# ----------------------------------------------------------------------------- actuator and stage


def motor_segment(aw, t, K, i, base):
    """t plus the share of knot interval ``base`` (the row of its motor_speed_k) that the
    speed aw [rad/s] has covered, times the interval's torque step."""
    s = vmin(vmax((aw - K[base, i]) * K[base + 1, i], 0.0), 1.0)
    return fma(s, K[base + 2, i], t)


def motor_drive(ww, K, i):
    """The torque [N m] run i's motor can drive the wheel with at its speed ww [rad/s]
    relative to the frame: its piecewise linear curve (model.motor_drive_torque), one
    clipped segment per knot interval, written out (no loop, no branch)."""
    aw = abs(ww)
    t = K[C.motor_torque_0, i]
    t = motor_segment(aw, t, K, i, C.motor_speed_0)
    t = motor_segment(aw, t, K, i, C.motor_speed_1)
    t = motor_segment(aw, t, K, i, C.motor_speed_2)
    t = motor_segment(aw, t, K, i, C.motor_speed_3)
    t = motor_segment(aw, t, K, i, C.motor_speed_4)
    t = motor_segment(aw, t, K, i, C.motor_speed_5)
    t = motor_segment(aw, t, K, i, C.motor_speed_6)
    return t


def actuate(tau_cmd, ta, ww, m_frame, d_frame, K, i):
    """The torque on the frame [N m] from the command, and the actuator's state rates.

    Saturated: the command limited to +-torque_max. Lag: the torque is the state ta, which
    follows the limited command with time constant lag_time_constant. Momentum wheel: the
    motor's torque on the wheel is minus the limited command; at its speed limit the motor
    may only slow the wheel (:func:`escooter_cli.model.wheel_torque_at_speed_limit`); with a
    motor curve the limit is the curve's torque at the wheel's speed where the motor drives
    the wheel and torque_max (its peak) where it brakes (:func:`escooter_cli.model.motor_torque_limit`).
    Ideal (torque_max = inf): the command itself. m_frame [kg m^2] and d_frame [N m] are the
    plant's M and D of M theta'' = tau + D at the stage (:func:`derivatives`; read by the
    momentum wheel only), D including the route's disturbance torque.

    Returns (tau, ta_dot, motor torque, at the torque limit, at the speed limit).
    """
    if not ACTUATOR:
        return tau_cmd, 0.0, 0.0, False, False
    tmax = K[C.torque_max, i]
    tau_lim = vmin(vmax(tau_cmd, -tmax), tmax)
    limited = abs(tau_cmd) > tmax
    tau = tau_lim
    ta_dot = 0.0
    motor = 0.0
    at_speed = False
    if LAG:
        is_lag = K[C.actuator, i] == ACT_LAG
        tau = select(is_lag, ta, tau)
        ta_dot = select(is_lag, (tau_lim - ta) / K[C.lag_time_constant, i], 0.0)
    if WHEEL:
        is_wheel = K[C.actuator, i] == ACT_WHEEL
        w_max = K[C.wheel_speed_max, i]
        at_limit = model.wheel_torque_at_speed_limit(d_frame, m_frame, K[C.wheel_inertia, i])
        # the motor drives where the frame's torque -t_m opposes the wheel's speed
        lim_w = select((K[C.motor, i] > 0.0) & (tau_cmd * ww < 0.0), motor_drive(ww, K, i), tmax)
        tau_w = vmin(vmax(tau_cmd, -lim_w), lim_w)   # tau_lim itself without a motor curve (lim_w = tmax)
        limited = (is_wheel & (abs(tau_cmd) > lim_w)) | ((not is_wheel) & limited)
        motor = -tau_w
        at_speed = is_wheel & (((ww >= w_max) & (motor > at_limit)) | ((ww <= -w_max) & (motor < at_limit)))
        motor = select(at_speed, at_limit, motor)
        tau = select(is_wheel, -motor, tau)
    return tau, ta_dot, motor, limited, at_speed


def plant_inputs(u, t, K, i):
    """The inputs u = (v, v_dot, x, y[, w]) at time t [s] as run i's plant steers them.

    Without SHIMMY: u itself. With it the handlebar turns by delta_s = A sin(omega t + phi)
    beyond the planner's delta (tan(delta) = alpha x, its rates alpha y, alpha w): the plant
    gets x, y, w of tan(delta + delta_s) (:func:`escooter_cli.model.steering_with_shimmy`),
    the controllers keep the planner's command (they do not measure the disturbance). A run
    without shimmy (A = 0) gets u exactly (a select, no arithmetic on it).
    """
    if not SHIMMY:
        return u
    alpha = K[C.alpha, i]
    amp = K[C.shimmy_amplitude, i]
    ds, ds_rate, ds_acc = model.shimmy_angle(amp, K[C.shimmy_omega, i], K[C.shimmy_phase, i], t)
    w = u[4] if STEER_ACCELERATION else 0.0
    tan, tan_rate, tan_acc = model.steering_with_shimmy(alpha * u[2], alpha * u[3], alpha * w, ds, ds_rate, ds_acc)
    on = amp != 0.0
    x = select(on, tan / alpha, u[2])
    y = select(on, tan_rate / alpha, u[3])
    if STEER_ACCELERATION:
        return u[0], u[1], x, y, select(on, tan_acc / alpha, u[4])
    return u[0], u[1], x, y


def disturbance_torque(t, cs_p, K, i):
    """The route's roll torque [N m] on run i at time t [s] (DISTURB), cs_p the cosine of the
    roll from the vertical (theta - beta on a cross-slope beta).

    A curb or pothole: a half-sine pulse of peak pulse_peak = pi J / (2 T) over
    [pulse_start, pulse_start + T], of impulse J. A gust: a lateral force F (1 - cos(2 pi s)) / 2,
    s = (t - gust_start) / gust_duration in [0, 1], at height h: the moment F h times
    cos(theta - beta) (its lever arm above the contact line). Both are 0 outside their
    intervals; branch-free, so the loop over runs vectorises.
    """
    sp = (t - K[C.pulse_start, i]) / K[C.pulse_duration, i]
    in_pulse = (sp >= 0.0) & (sp <= 1.0)
    pulse_sin, _ = sincos(np.pi * vmin(vmax(sp, 0.0), 1.0))
    sg = (t - K[C.gust_start, i]) / K[C.gust_duration, i]
    in_gust = (sg >= 0.0) & (sg <= 1.0)
    _, gust_cos = sincos(2.0 * np.pi * vmin(vmax(sg, 0.0), 1.0))
    pulse = select(in_pulse, K[C.pulse_peak, i] * pulse_sin, 0.0)
    gust = select(in_gust, 0.5 * K[C.gust_moment, i] * (1.0 - gust_cos), 0.0)
    return fma(gust, cs_p, pulse)


def derivatives(i, K, P, X, c, e, x, sn, cs, held, td, t):
    """The state rates of run i at an RK4 stage, and what the step point records.

    x = (theta, theta_dot, lag torque, wheel speed, theta_f, theta_f', plant states) at
    the stage, (sn, cs) the sine and cosine of its theta; c the plant's and e the law's
    coefficients (:func:`scaled`) at the stage time; held the command and C^ held by
    sampled-data control; td the lean target theta_d; t the stage time [s] (read only by
    DISTURB).

    On a cross-slope beta (DISTURB) theta is the roll from the road's normal, which the
    controller measures and the fall angle refers to, and the plant's gravity, centrifugal
    and wheel terms see the roll from the vertical, theta - beta (their sine and cosine by
    the angle-difference identities; beta = 0 gives sn, cs exactly).

    Returns ((theta'', lag torque rate, wheel acceleration, theta_f'', plant state rates),
    (tau, C, C^, at the torque limit, at the speed limit, steer torque)).
    """
    th, om, ta, ww, tf, tfd, z = x
    tfdd = 0.0
    if LEAN:
        tfdd = model.reference_acceleration(td, tf, tfd, K[C.reference_omega, i])
    if SAMPLED:
        tau_cmd, c_hat = held
    else:
        tau_cmd, c_hat = command(th, om, sn, cs, e, (tf, tfd, tfdd), K, i, X)
    sn_p = sn
    cs_p = cs
    d_ext = 0.0
    if DISTURB:
        sb = K[C.camber_sin, i]
        cb = K[C.camber_cos, i]
        sn_p = fma(sn, cb, -(cs * sb))
        cs_p = fma(cs, cb, sn * sb)
        d_ext = disturbance_torque(t, cs_p, K, i)
    if WHEEL:
        # the wheel at its speed limit needs M and D of the plant's M theta'' = tau + D at this
        # state; one evaluation of the plant's equations gives them, and theta'' from them
        terms = PLANT.roll_terms(P, i, c, sn_p, cs_p, om, z)
        d_frame = terms[1]
        if DISTURB:
            d_frame = d_frame + d_ext
        tau, ta_dot, motor, limited, at_speed = actuate(tau_cmd, ta, ww, terms[0], d_frame, K, i)
    else:
        tau, ta_dot, motor, limited, at_speed = actuate(tau_cmd, ta, ww, 0.0, 0.0, K, i)
    tau_frame = tau
    if DISTURB:
        tau_frame = tau + d_ext
    if WHEEL:
        out = PLANT.acceleration_from(P, i, c, sn_p, cs_p, om, z, terms, tau_frame)
    else:
        out = PLANT.acceleration(P, i, c, sn_p, cs_p, om, z, tau_frame)
    a = out[0]
    c_true = out[1]
    z_dot = out[2]
    steer = 0.0
    if STEER_TORQUE:
        steer = out[3]
    ww_dot = 0.0
    if WHEEL:
        ww_dot = select(K[C.actuator, i] == ACT_WHEEL, motor / K[C.wheel_inertia, i] - a, 0.0)
    return (a, ta_dot, ww_dot, tfdd, z_dot), (tau, c_true, c_hat, limited, at_speed, steer)


def step_point(i, K, P, X, PC, Z, t):
    """Run i's state at the step point (time t [s]) and its first RK4 stage.

    Returns (x, sn, cs, c, e, held, td, rates, outputs) with x, rates and outputs as in
    :func:`derivatives`, c and e the coefficients carried from the end of the last step.
    """
    th = X.theta[i]
    om = X.theta_dot[i]
    ta = X.lag_torque[i] if LAG else 0.0
    ww = X.wheel_speed[i] if WHEEL else 0.0
    tf = X.ref_angle[i] if LEAN else 0.0
    tfd = X.ref_rate[i] if LEAN else 0.0
    td = X.lean_target[i] if LEAN else 0.0
    z = values_at(Z, i)
    x = (th, om, ta, ww, tf, tfd, z)
    c = values_at(PC, i)
    e = (X.e1[i], X.e2[i])
    held = (X.torque_held[i], X.c_hat_held[i]) if SAMPLED else (0.0, 0.0)
    sn, cs = sincos(th)
    rates, outputs = derivatives(i, K, P, X, c, e, x, sn, cs, held, td, t)
    return x, sn, cs, c, e, held, td, rates, outputs


def is_bad(x, a):
    """A non-finite state or acceleration at the step point."""
    ok = np.isfinite(x[0]) & np.isfinite(x[1]) & np.isfinite(a)
    if WHEEL:
        ok = ok & np.isfinite(x[3])
    return not ok


def apriori_update(i, c, e, K, P, acc):
    """Fold the a priori terms of the coefficients c, e of a step point into the suprema
    (they do not depend on the state: accumulated over the whole run)."""
    c1, c2 = PLANT.disturbance_coefficients(P, i, c)
    cmax, ehat = model.apriori_terms(c1, c2, e[0], e[1], K[C.bias_angle, i])
    acc.c_tilde_prior_sup[i] = vmax(keep(acc.c_tilde_prior_sup[i]), cmax)
    if OFFSETS:
        # C^ only matters with a roll offset (bias_angle = 0 otherwise)
        acc.c_hat_prior_sup[i] = vmax(keep(acc.c_hat_prior_sup[i]), ehat)


def raise_max(arr, i, cond, value):
    """arr[i] = max(arr[i], value) where cond: both sides computed, no branch, and never the
    loaded value itself stored back (LLVM would turn that into a masked store; see keep)."""
    old = keep(arr[i])
    arr[i] = select(cond, vmax(old, value), old)


def raise_peak(peak, peak_time, i, window, first, value, t):
    """The peak of |value| over the analysis window and its time: the first window step
    sets it, later steps raise it."""
    old = keep(peak[i])
    up = window & (first | (value > old))
    peak[i] = select(up, value, old)
    peak_time[i] = select(up, t, keep(peak_time[i]))


# ----------------------------------------------------------------------------- loops over runs


def step_runs(clock, u1, u2, K, P, X, PC, Z, acc, ring):
    """One step of every run: the step point (falls, peaks, suprema) and an RK4 step.

    clock = (step, t, h, do_step); u1, u2 the inputs at the half step and at the step's
    end; X the STATE rows; PC the plant's coefficients carried from the step's start and
    Z the plant's further states, one array each (separate arrays, so that LLVM can
    vectorise the loop: rows of one 2-d array written in one loop defeat its dependence
    analysis); acc the SUMMARY rows; ring the delay ring buffers of theta and theta_dot,
    which get the state at the next step point.

    A run is alive while its fall_time is nan; a fallen run stays where it fell. The
    stage angles differ from the step point's by d = O(h theta_dot), so their sines come
    from the angle-sum identities (:func:`angle_sum`); a step with |d| > pi/4 (far too
    coarse for RK4 anyway) makes theta nan, which the next step point reports as a
    non-finite fall. Statements are ordered so that few values are live at once (fewer
    register spills in the vectorised loop).
    """
    step, t, h, do_step = clock
    hh2 = 0.5 * h
    h6 = h / 6.0
    slot = (step + 1) % ring[0].shape[0]
    for i in runs(X):
        x, sn, cs, ca, ea, held, td1, rates1, out1 = step_point(i, K, P, X, PC, Z, t)
        th, om, ta, ww, tf, tfd, z = x
        a1, tad1, wd1, tfdd1, zd1 = rates1
        tau1, c_true, c_hat, lim1, wl1, steer1 = out1
        # ---- coefficients at the half step and the end; the lean targets there
        cb = PLANT.coefficients(P, i, plant_inputs(u1, t + hh2, K, i))
        eb = ea
        td2 = td1
        if not SAMPLED:
            rb = controller_coefficients(u1, K, i, X)
            eb = scaled(rb, K, i)
            if LEAN:
                td2 = lean_target(rb, td1, K, i)
        # ---- RK4 stages 2 and 3 (the last step only evaluates its step point)
        d2 = hh2 * om
        s2, k2 = angle_sum(sn, cs, d2)
        x2 = (th + d2, fma(hh2, a1, om), fma(hh2, tad1, ta), fma(hh2, wd1, ww), fma(hh2, tfd, tf),
              fma(hh2, tfdd1, tfd), axpy(hh2, zd1, z))
        rates2, out2 = derivatives(i, K, P, X, cb, eb, x2, s2, k2, held, td2, t + hh2)
        a2, tad2, wd2, tfdd2, zd2 = rates2
        d3 = hh2 * x2[1]
        s3, k3 = angle_sum(sn, cs, d3)
        x3 = (th + d3, fma(hh2, a2, om), fma(hh2, tad2, ta), fma(hh2, wd2, ww), fma(hh2, x2[5], tf),
              fma(hh2, tfdd2, tfd), axpy(hh2, zd2, z))
        rates3, out3 = derivatives(i, K, P, X, cb, eb, x3, s3, k3, held, td2, t + hh2)
        a3, tad3, wd3, tfdd3, zd3 = rates3
        cc = PLANT.coefficients(P, i, plant_inputs(u2, t + h, K, i))
        rc = controller_coefficients(u2, K, i, X)
        ec = scaled(rc, K, i)
        td4 = td1
        if LEAN and not SAMPLED:
            td4 = lean_target(rc, td2, K, i)
        d4 = h * x3[1]
        s4, k4 = angle_sum(sn, cs, d4)
        x4 = (th + d4, fma(h, a3, om), fma(h, tad3, ta), fma(h, wd3, ww), fma(h, x3[5], tf), fma(h, tfdd3, tfd),
              axpy(h, zd3, z))
        rates4, out4 = derivatives(i, K, P, X, cc, ec, x4, s4, k4, held, td4, t + h)
        a4, tad4, wd4, tfdd4, zd4 = rates4
        # ---- the step point
        bad = is_bad(x, a1)
        ath = abs(th)
        aom = abs(om)
        fell = bad | (ath > K[C.fall_angle, i])
        alive = np.isnan(acc.fall_time[i])
        newly = alive & fell
        live = alive & (not fell)
        acc.fall_time[i] = select(newly, t, keep(acc.fall_time[i]))
        acc.nonfinite[i] = select(newly & bad, 1.0, keep(acc.nonfinite[i]))
        c_til = c_true - c_hat
        # suprema of squares: U~ and W follow after the run, without a root per step
        raise_max(acc.c_tilde_sq_sup, i, live, c_til * c_til)
        if OFFSETS:
            raise_max(acc.c_hat_sq_sup, i, live, c_hat * c_hat)
        raise_max(acc.theta_max_all, i, live, ath)
        raise_max(acc.tau_peak, i, live, abs(tau1))
        counted = live & do_step
        acc.tau_sq_integral[i] = acc.tau_sq_integral[i] + select(counted, tau1 * tau1 * h, 0.0)
        if STEER_TORQUE:
            raise_max(acc.steer_torque_peak, i, live, abs(steer1))
            acc.steer_torque_sq_integral[i] = acc.steer_torque_sq_integral[i] + select(counted, steer1 * steer1 * h,
                                                                                       0.0)
        settle = K[C.settle_step, i]
        window = live & (step >= settle)
        first = step == settle
        raise_peak(acc.theta_max, acc.theta_max_time, i, window, first, ath, t)
        raise_peak(acc.theta_dot_max, acc.theta_dot_max_time, i, window, first, aom, t)
        if LEAN:
            e = th - tf
            e_dot = om - tfd
            raise_peak(acc.e_max, acc.e_max_time, i, window, first, abs(e), t)
            raise_peak(acc.e_dot_max, acc.e_dot_max_time, i, window, first, abs(e_dot), t)
            # the comparison system of e: M e'' + K_d e' + K_p e = d_e (exact at the step point)
            d_e = fma(K[C.total_inertia, i], a1 - tfdd1, fma(K[C.kd, i], e_dot, K[C.kp, i] * e))
            raise_max(acc.e_dist_sup, i, live, abs(d_e))
            raise_max(acc.lean_max, i, live, abs(tf))
        if ACTUATOR:
            acc.torque_limit_time[i] = acc.torque_limit_time[i] + select(counted & lim1, h, 0.0)
        if WHEEL:
            raise_max(acc.wheel_speed_max, i, live, abs(ww))
            acc.wheel_limit_time[i] = acc.wheel_limit_time[i] + select(counted & wl1, h, 0.0)
        apriori_update(i, ca, ea, K, P, acc)
        # ---- the RK4 update
        coarse = vmax(abs(d2), vmax(abs(d3), abs(d4))) > _PI_4
        moving = counted & (not coarse)
        th_new = fma(h6, fma(2.0, x2[1] + x3[1], om + x4[1]), th)
        X.theta[i] = select(counted, select(coarse, np.nan, th_new), keep(th))
        X.theta_dot[i] = select(moving, fma(h6, fma(2.0, a2 + a3, a1 + a4), om), keep(om))
        if LAG:
            X.lag_torque[i] = select(moving, fma(h6, fma(2.0, tad2 + tad3, tad1 + tad4), ta), keep(ta))
        if WHEEL:
            X.wheel_speed[i] = select(moving, fma(h6, fma(2.0, wd2 + wd3, wd1 + wd4), ww), keep(ww))
            tau_mean = h6 * (tau1 + 2.0 * (out2[0] + out3[0]) + out4[0])
            acc.impulse[i] = acc.impulse[i] + select(moving, tau_mean, 0.0)
            # the motor's power t_m w = -tau w at the four stages, integrated with the step's own
            # weights (as the impulse), so the energy is that of the integrated trajectory
            p1 = -tau1 * ww
            p2 = -out2[0] * x2[3]
            p3 = -out3[0] * x3[3]
            p4 = -out4[0] * x4[3]
            e_net = h6 * (p1 + 2.0 * (p2 + p3) + p4)
            e_drive = h6 * (vmax(p1, 0.0) + 2.0 * (vmax(p2, 0.0) + vmax(p3, 0.0)) + vmax(p4, 0.0))
            e_sq = h6 * (p1 * p1 + 2.0 * (p2 * p2 + p3 * p3) + p4 * p4)
            acc.energy[i] = acc.energy[i] + select(moving, e_net, 0.0)
            acc.energy_drive[i] = acc.energy_drive[i] + select(moving, e_drive, 0.0)
            acc.power_sq_integral[i] = acc.power_sq_integral[i] + select(moving, e_sq, 0.0)
            raise_max(acc.power_peak, i, live, abs(p1))
            raise_max(acc.wheel_momentum_peak, i, live, abs(K[C.wheel_inertia, i] * (ww + om)))
            # duty: the step's time in its fifth of the torque limit (inf: every step in the first)
            f = 5.0 * abs(tau1) / K[C.torque_max, i]
            acc.duty_0[i] = acc.duty_0[i] + select(counted & (f < 1.0), h, 0.0)
            acc.duty_1[i] = acc.duty_1[i] + select(counted & (f >= 1.0) & (f < 2.0), h, 0.0)
            acc.duty_2[i] = acc.duty_2[i] + select(counted & (f >= 2.0) & (f < 3.0), h, 0.0)
            acc.duty_3[i] = acc.duty_3[i] + select(counted & (f >= 3.0) & (f < 4.0), h, 0.0)
            acc.duty_4[i] = acc.duty_4[i] + select(counted & (f >= 4.0), h, 0.0)
        if LEAN:
            X.ref_angle[i] = select(moving, fma(h6, fma(2.0, x2[5] + x3[5], tfd + x4[5]), tf), keep(tf))
            X.ref_rate[i] = select(moving, fma(h6, fma(2.0, tfdd2 + tfdd3, tfdd1 + tfdd4), tfd), keep(tfd))
            if not SAMPLED:
                X.lean_target[i] = select(moving, td4, keep(td1))
        z_new = rk4_update(h6, z, zd1, zd2, zd3, zd4)
        set_values_at(Z, i, select_tuple(moving, z_new, z))
        set_values_at(PC, i, cc)
        X.e1[i] = ec[0]
        X.e2[i] = ec[1]
        if DELAY:
            ring[0][slot, i] = X.theta[i]
            ring[1][slot, i] = X.theta_dot[i]


def inputs_at(grid, k):
    """The inputs (v, v_dot, x, y) at grid point k, and w = y' for a plant that declares
    STEER_ACCELERATION."""
    if STEER_ACCELERATION:
        return grid[0][k], grid[1][k], grid[2][k], grid[3][k], grid[4][k]
    return grid[0][k], grid[1][k], grid[2][k], grid[3][k]


def draw_offsets(step, z, grid, K, X):
    """The measurement offsets of every run from its noise sample z[i] (bias plus noise), and
    the controller's coefficients at the step point with them (the measured inputs changed).
    With continuous control a leaning run's lean target moves with them too."""
    u = inputs_at(grid, 2 * step)
    for i in runs(X):
        s = z[i]
        X.roll_offset[i] = K[C.roll_bias, i] + K[C.noise_roll, i] * s[Z_NOISE.roll]
        X.rate_offset[i] = K[C.roll_rate_bias, i] + K[C.noise_roll_rate, i] * s[Z_NOISE.roll_rate]
        X.speed_offset[i] = K[C.speed_bias, i] + K[C.noise_speed, i] * s[Z_NOISE.speed]
        X.steer_rate_offset[i] = K[C.steering_rate_bias, i] + K[C.noise_steering_rate, i] * s[Z_NOISE.steering_rate]
        # without noise on them, tan and cos, sin of the biases stay as start() set them
        if K[C.noise_steering, i] != 0.0:
            X.steer_tan_offset[i] = math.tan(K[C.steering_bias, i] + K[C.noise_steering, i] * s[Z_NOISE.steering])
        if K[C.noise_roll, i] != 0.0:
            X.roll_cos[i] = math.cos(X.roll_offset[i])
            X.roll_sin[i] = math.sin(X.roll_offset[i])
        r = controller_coefficients(u, K, i, X)
        e = scaled(r, K, i)
        X.e1[i] = e[0]
        X.e2[i] = e[1]
        if LEAN and not SAMPLED:
            if K[C.noisy, i] > 0.0:
                X.lean_target[i] = lean_target(r, X.lean_target[i], K, i)


def hold(step, grid, K, X, ring):
    """The control update of sampled-data control: every run's command from the state it
    senses (delay_steps steps ago, the earliest at first) and the controller's
    coefficients at that time, held until the next update."""
    for i in runs(X):
        j = step
        th = X.theta[i]
        om = X.theta_dot[i]
        if DELAY:
            j = max(step - int(K[C.delay_steps, i]), 0)
            slot = j % ring[0].shape[0]
            th = ring[0][slot, i]
            om = ring[1][slot, i]
        r = (X.e1[i], X.e2[i])
        e = r
        if DELAY or LEAN:
            r = controller_coefficients(inputs_at(grid, 2 * j), K, i, X)
            e = scaled(r, K, i)
        # else the sensed time is the step point, whose law coefficients X holds already
        ref = (0.0, 0.0, 0.0)
        if LEAN:
            td = lean_target(r, X.lean_target[i], K, i)
            X.lean_target[i] = td
            tf = X.ref_angle[i]
            tfd = X.ref_rate[i]
            ref = (tf, tfd, model.reference_acceleration(td, tf, tfd, K[C.reference_omega, i]))
        sn, cs = sincos(th)
        tau, c_hat = command(th, om, sn, cs, e, ref, K, i, X)
        X.torque_held[i] = tau
        X.c_hat_held[i] = c_hat


def record(step, h, rec, K, P, X, PC, Z, acc):
    """Store the step-point values of the recorded runs that are still up (step h [s])."""
    slots = rec[0]
    n = step // rec[1]
    for i in range(slots.size):
        s = slots[i]
        if s < 0:
            continue
        x, sn, cs, c, r, held, td, rates, outputs = step_point(i, K, P, X, PC, Z, step * h)
        tau, c_true, c_hat, limited, at_speed, steer = outputs
        if is_bad(x, rates[0]) or abs(x[0]) > K[C.fall_angle, i] or not np.isnan(acc.fall_time[i]):
            continue
        g_hat = K[C.g_hat, i]
        c_til = c_true - c_hat
        beta = model.bias_margin(c_hat * c_hat, g_hat, K[C.bias_angle, i], K[C.bias_const, i])
        row = rec[2][s, n]
        row[0] = x[0]
        row[1] = x[1]
        row[2] = tau
        row[3] = c_true
        row[4] = c_til
        row[5] = model.effective_disturbance(c_til * c_til, K[C.gravity_torque, i] - g_hat, beta)
        row[6] = x[3]
        row[7] = x[4]
        row[8] = steer
        rec[3][s] = n + 1


def apriori_step(step, h, grid, K, P, X, acc):
    """The a priori suprema alone at one step (of h [s]; once every run has fallen)."""
    u = inputs_at(grid, 2 * step)
    for i in runs(X):
        c = PLANT.coefficients(P, i, plant_inputs(u, step * h, K, i))
        e = scaled(controller_coefficients(u, K, i, X), K, i)
        apriori_update(i, c, e, K, P, acc)


def all_down(acc):
    """Every run has fallen."""
    return not np.isnan(acc.fall_time).any()


# ----------------------------------------------------------------------------- entry points


def start(grid, K, P, X, PC, Z, acc, ring):
    """Every run's state at t = 0: initial values, the bias-only measurement offsets, the
    coefficients at t = 0, the plant's further states, and the lean reference at rest
    where theta_d starts; the delay ring buffers' first slot (step 0)."""
    u = inputs_at(grid, 0)
    for i in runs(X):
        X.theta[i] = K[C.theta0, i]
        X.theta_dot[i] = K[C.theta_dot0, i]
        X.wheel_speed[i] = K[C.wheel_speed0, i]
        X.roll_offset[i] = K[C.roll_bias, i]
        X.rate_offset[i] = K[C.roll_rate_bias, i]
        X.speed_offset[i] = K[C.speed_bias, i]
        X.steer_tan_offset[i] = math.tan(K[C.steering_bias, i])
        X.steer_rate_offset[i] = K[C.steering_rate_bias, i]
        X.roll_cos[i] = math.cos(K[C.roll_bias, i])
        X.roll_sin[i] = math.sin(K[C.roll_bias, i])
        set_values_at(PC, i, PLANT.coefficients(P, i, plant_inputs(u, 0.0, K, i)))
        set_values_at(Z, i, PLANT.initial_states(P, i))
        r1, r2 = controller_coefficients(u, K, i, X)
        e = scaled((r1, r2), K, i)
        X.e1[i] = e[0]
        X.e2[i] = e[1]
        tf = 0.0
        if LEAN:
            guess = model.lean_equilibrium_estimate(r1, K[C.est_gravity_torque, i])
            tf = select(K[C.lean, i] > 0.0, lean_equilibrium((r1, r2), guess, 4, K, i), 0.0)
        X.ref_angle[i] = tf
        X.lean_target[i] = tf
        acc.theta_ref0[i] = tf
        acc.lean_max[i] = abs(tf)
        acc.wheel_speed_max[i] = abs(K[C.wheel_speed0, i])
        acc.fall_time[i] = np.nan
        acc.theta_max_time[i] = np.nan
        acc.theta_dot_max_time[i] = np.nan
        acc.e_max_time[i] = np.nan
        acc.e_dot_max_time[i] = np.nan
        ring[0][0, i] = K[C.theta0, i]
        ring[1][0, i] = K[C.theta_dot0, i]


def advance(first, stop, run, grid, K, P, X, PC, Z, acc, noise, ring, rec):
    """Steps first .. stop - 1 of every run; returns True once every run has fallen.

    run = (h [s], n_steps, update_steps (sampled-data control), index of the first update
    in ``noise``, every run already down); grid: the input series (v, v_dot, x, y) on the
    half-step grid; noise (n_runs, n_updates, len(NOISE_SAMPLES)): the samples of the
    updates from that index on. Once every run has fallen only the a priori suprema are
    accumulated (they do not depend on the state).
    """
    h, n_steps, update_steps, first_update, down = run
    last = 2 * n_steps
    slots = rec[0]
    recording = slots.size > 0 and np.any(slots >= 0)
    for step in range(first, stop):
        update = True
        sample = step
        if SAMPLED:
            update = step % update_steps == 0
            sample = step // update_steps
        if NOISY and update and noise.shape[1] > 0:
            draw_offsets(step, noise[:, sample - first_update], grid, K, X)
        if down:
            apriori_step(step, h, grid, K, P, X, acc)
            continue
        if SAMPLED and update:
            hold(step, grid, K, X, ring)
        if recording and step % rec[1] == 0:
            record(step, h, rec, K, P, X, PC, Z, acc)
        k = 2 * step
        u1 = inputs_at(grid, min(k + 1, last))
        u2 = inputs_at(grid, min(k + 2, last))
        step_runs((step, step * h, h, step < n_steps), u1, u2, K, P, X, PC, Z, acc, ring)
        if step % 64 == 63 and all_down(acc):
            down = True
    return down


def closed_loop(u, theta, theta_dot, K, P, X):
    """theta'' [rad/s^2], tau, C and C^ [N m] of run 0 (continuous control, no noise) at
    inputs u: the right-hand side the solve_ivp reference integrates, from the kernel's own
    functions."""
    c = PLANT.coefficients(P, 0, u)
    e = scaled(controller_coefficients(u, K, 0, X), K, 0)
    sn, cs = sincos(theta)
    x = (theta, theta_dot, 0.0, 0.0, 0.0, 0.0, PLANT.initial_states(P, 0))
    rates, outputs = derivatives(0, K, P, X, c, e, x, sn, cs, (0.0, 0.0), 0.0, 0.0)
    return rates[0], outputs[0], outputs[1], outputs[2]


@numba.njit(cache=True, nogil=True)
def fill_noise(generators, rows, block, count):
    """block[rows[k], :count] = the next count x len(NOISE_SAMPLES) standard normals of
    generators[k] (a numba typed List of numpy Generators), drawn in order: numba's
    Generator.standard_normal is numpy's algorithm on the generator's own bit generator,
    so the numbers are numpy's and the generator goes on from where they end."""
    for k in range(len(generators)):
        gen = generators[k]
        i = rows[k]
        for u in range(count):
            for c in range(block.shape[2]):
                block[i, u, c] = gen.standard_normal()


# ----------------------------------------------------------------------------- specialisation

#: Functions of this module compiled per specialisation (they read its compile-time constants).
TEMPLATES = ("controller_coefficients", "scaled", "command", "lean_equilibrium", "lean_target", "motor_segment", "motor_drive", "actuate", "derivatives", "step_point", "is_bad",
             "disturbance_torque", "plant_inputs",
             "apriori_update", "raise_max", "raise_peak", "step_runs", "inputs_at", "draw_offsets",
             "hold", "record", "apriori_step", "all_down", "start", "advance", "closed_loop")
#: Their loops over runs are compiled as functions of their own, as is the rest (which LLVM inlines).
LOOPS = ("step_runs", "draw_offsets", "hold", "record", "apriori_step", "all_down")
#: The functions the engine calls; compiled once per specialisation and cached on disk.
ENTRY_POINTS = ("start", "advance", "closed_loop")

FLAGS = ("SAMPLED", "DELAY", "NOISY", "OFFSETS", "ACTUATOR", "LAG", "WHEEL", "LEAN", "DISTURB", "SHIMMY")


def _read_source(module) -> bytes:
    return Path(module.__file__).read_bytes()


#: The sources compiled into every specialisation, read when this module is imported (so
#: that they are those of the code that runs).
_SOURCES = b"".join(_read_source(m) for m in (model, _plants, _layout)) + Path(__file__).read_bytes()


@functools.lru_cache(maxsize=None)
def _source_digest(plant_module) -> str:
    """A digest of the sources compiled into a specialisation: numba's cache checks only the
    file that defines a function, so a change to the model or a plant must change the name
    under which the compiled code is cached."""
    files = [plant_module.__file__]
    for fn in getattr(plant_module, "HELPERS", ()):
        path = sys.modules[fn.__module__].__file__
        if path not in files:
            files.append(path)
    return hashlib.sha256(_SOURCES + b"".join(Path(f).read_bytes() for f in files)).hexdigest()[:12]


def specialise(plant_module, flags: dict[str, bool]) -> types.SimpleNamespace:
    """Compiled copies of this module's functions with the given plant and feature flags.

    Returns a namespace with the entry points ``start``, ``advance`` and ``closed_loop``.
    Each copy reads its globals from one dictionary: this module's, with PLANT, the
    plant's sizes and the flags replaced, so its branches on them are decided at compile
    time. The entry points are cached on disk under a name that encodes the plant, the
    flags and :func:`_source_digest`.
    """
    unknown = set(flags) - set(FLAGS)
    if unknown:
        raise ValueError(f"unknown kernel flags: {sorted(unknown)}")
    compile_plant(plant_module)
    env = dict(globals())
    env["PLANT"] = plant_module
    env.update({f: bool(flags.get(f, False)) for f in FLAGS})
    for name in ("STEER_ACCELERATION", "STEER_TORQUE"):
        env[name] = bool(getattr(plant_module, name, False))
    plant_tag = plant_module.__name__.rsplit(".", 1)[-1]
    tag = plant_tag + "".join(f"_{f.lower()}" for f in FLAGS if env[f]) + "_" + _source_digest(plant_module)
    out = {}
    for name in TEMPLATES:
        fn = globals()[name]
        copy = types.FunctionType(fn.__code__, env, name, fn.__defaults__, fn.__closure__)
        copy.__doc__ = fn.__doc__
        copy.__qualname__ = f"{name}__{tag}"
        if name in ENTRY_POINTS:
            jitted = numba.njit(cache=True, nogil=True, error_model="numpy", fastmath=FASTMATH)(copy)
        elif name in LOOPS:
            jitted = numba.njit(nogil=True, error_model="numpy", fastmath=FASTMATH)(copy)
        else:
            jitted = _inline(copy)
        env[name] = jitted
        out[name] = jitted
    return types.SimpleNamespace(**{name: out[name] for name in ENTRY_POINTS}, tag=tag)
