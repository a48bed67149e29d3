"""The engine's two kernels as they were before the unified kernel (escooter_cli.kernel).

Kept, unchanged but for the imports, so that benchmarks/bench_engine.py can measure the
unified kernel against them in the same run. Not part of the package.

Fixed-step batched integrator.

All runs of a batch share the input series (on the half-step grid t_k = k h / 2, so that
every RK4 stage time is a grid point) and differ in a row of per-run parameters. The
kernel integrates each run with the classical fourth-order Runge-Kutta method, keeps only
running summaries (peaks, their times, integrals, disturbance suprema) and, for runs that
have a recording slot, the state every ``record_every`` steps. Memory is therefore
O(runs) for summaries plus O(recorded runs x recorded samples), never O(runs x steps).

The kernel calls the functions of :mod:`escooter_cli.model`, compiled with numba; there is
no second copy of the model. Runs sit in the innermost loop (one step of every run, then
the next step), with per-run constants in contiguous rows, so the loops vectorise and the
latency of one run's chain of operations is hidden behind the others.
"""

from __future__ import annotations

import math
import types
from dataclasses import dataclass

import llvmlite.binding as _llvm
import numba
import numpy as np
from numba import types as nbtypes
from numba.extending import intrinsic

from escooter_cli import kernel as _kernel  # noqa: F401 - registers the fused multiply-add of model.fma
from escooter_cli import model

# ----------------------------------------------------------------------------- compiled model

# inline='always' lets LLVM vectorise the loops over runs that call these
_jit = numba.njit(nogil=True, inline="always", error_model="numpy")
yaw_rates = _jit(model.yaw_rates)
kinematic_curvature = _jit(model.kinematic_curvature)
centrifugal_torque = _jit(model.centrifugal_torque)
roll_acceleration = _jit(model.roll_acceleration)
pd_torque = _jit(model.pd_torque)
linearizing_torque = _jit(model.linearizing_torque)

# The loops over runs read and write some thirty arrays; LLVM's loop vectoriser gives up
# beyond 8 runtime alias checks by default ("too many memory checks needed"). The checks
# cost a few comparisons per loop, nothing against its body, so allow more of them.
_llvm.set_option("", "-runtime-memory-check-threshold=4096")
_llvm.set_option("", "-memory-check-merge-threshold=4096")
_llvm.set_option("", "-vectorize-memory-check-threshold=4096")

#: Floating-point licence for the kernel: fused multiply-add, reciprocal division,
#: reassociation and signed-zero freedom, but no assumptions about NaN or infinity, so a
#: diverging run is still seen. Every run goes through the same vectorised instructions
#: (batches are padded, see PAD), so the results do not depend on the chunking.
FASTMATH = False

# ----------------------------------------------------------------------------- layouts

#: Columns of the per-run parameter matrix.
PARAMS = (
    "mass", "com_height", "com_distance", "roll_inertia", "wheelbase", "gravity", "sign",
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
)
P = {name: i for i, name in enumerate(PARAMS)}

#: actuator codes of the parameter column "actuator"
ACT_IDEAL, ACT_SATURATED, ACT_LAG, ACT_WHEEL = 0.0, 1.0, 2.0, 3.0
N_PARAMS = len(PARAMS)

#: Order of the standard-normal noise samples per update (the noise array's last axis).
NOISE = ("roll", "roll_rate", "speed", "steering", "steering_rate")
N_NOISE = len(NOISE)

#: Columns of the per-run summary matrix.
SUMMARY = (
    "fallen", "fall_time", "nonfinite", "end_time",
    "theta_max", "theta_max_time", "theta_dot_max", "theta_dot_max_time",
    "theta_max_all", "tau_peak", "tau_sq_integral",
    "c_tilde_sq_sup", "c_hat_sq_sup", "c_tilde_prior_sup", "c_hat_prior_sup",
    # derived after the run from the suprema above (run_batch)
    "u_sup", "w_sup", "u_prior", "w_prior",
    # the regulated error e = theta - theta_ref (e = theta for the upright reference)
    "e_max", "e_max_time", "e_dot_max", "e_dot_max_time", "e_dist_sup",
    # actuators
    "wheel_speed_max", "torque_limit_time", "wheel_limit_time", "impulse", "wheel_momentum_change",
    "lean_max", "theta_ref0",
)
S = {name: i for i, name in enumerate(SUMMARY)}
N_SUMMARY = len(SUMMARY)

#: Signals recorded for runs with a recording slot.
RECORD = ("theta", "theta_dot", "tau", "c_true", "c_tilde", "u_eff", "wheel_speed", "theta_ref")
R = {name: i for i, name in enumerate(RECORD)}
N_RECORD = len(RECORD)

LAW_PD, LAW_FL = 0.0, 1.0

#: Rows of the per-run constant table the kernel reads (one contiguous row per constant).
CONSTANTS = (
    "M", "G", "g_hat", "kp", "kd", "fl",
    "mass", "com_height", "com_distance", "q_plant", "sign",
    "est_mass", "est_com_height", "est_com_distance", "q_ctrl", "alpha",
    "speed_scale", "speed_bias", "steering_bias", "steering_rate_bias", "roll_bias", "roll_rate_bias",
    "noise_roll", "noise_roll_rate", "noise_speed", "noise_steering", "noise_steering_rate",
    "settle_step", "fall_angle", "theta0", "theta_dot0", "bias_angle", "bias_const",
    "actuator", "torque_max", "lag_time_constant", "wheel_inertia", "wheel_speed_max", "wheel_speed0",
    "lean", "reference_omega", "g_ref", "M_hat",
)
K = {name: i for i, name in enumerate(CONSTANTS)}
(K_M, K_G, K_GHAT, K_KP, K_KD, K_FL, K_MASS, K_H, K_R, K_QP, K_SIGN, K_EM, K_EH, K_ER, K_QC, K_ALPHA,
 K_VSCALE, K_VBIAS, K_SBIAS, K_SRBIAS, K_RBIAS, K_RRBIAS, K_NROLL, K_NRATE, K_NSPEED, K_NSTEER, K_NSRATE,
 K_SETTLE, K_FALL, K_TH0, K_OM0, K_BANGLE, K_BCONST,
 K_ACT, K_TMAX, K_LAG, K_WI, K_WMAX, K_W0, K_LEAN, K_REFW, K_GREF, K_MHAT) = range(len(CONSTANTS))

(S_FALLEN, S_FALLT, S_NONFIN, S_ENDT, S_THMAX, S_THMAXT, S_OMMAX, S_OMMAXT, S_THALL,
 S_TAUPEAK, S_TAUSQ, S_C2SUP, S_CH2SUP, S_PCSUP, S_PESUP, S_USUP, S_WSUP, S_UPRI, S_WPRI,
 S_EMAX, S_EMAXT, S_EDMAX, S_EDMAXT, S_EDIST, S_WMAX, S_TSAT, S_TWLIM, S_IMP, S_DHW, S_LEAN,
 S_TREF0) = range(N_SUMMARY)
N_KERNEL_SUMMARY = S_USUP


def loop_constants(params: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """M = I + m h^2 [kg m^2], G = m g h [N m] and the controller's G^ [N m] (0 for PD) of
    parameter rows (n, N_PARAMS): the terms of the linearised upright loop, as the kernel uses them."""
    p = np.atleast_2d(np.asarray(params, dtype=np.float64))
    col = lambda name: p[:, P[name]]  # noqa: E731
    fl = (col("law") == LAW_FL).astype(np.float64)
    M = col("roll_inertia") + col("mass") * col("com_height") ** 2
    G = col("mass") * col("gravity") * col("com_height")
    g_hat = fl * col("est_mass") * col("gravity") * col("est_com_height")
    return M, G, g_hat


def run_constants(params: np.ndarray, h: float) -> np.ndarray:
    """(len(CONSTANTS), n_runs) table of per-run constants derived from parameter rows."""
    p = np.atleast_2d(np.asarray(params, dtype=np.float64))
    col = lambda name: p[:, P[name]]  # noqa: E731
    fl = (col("law") == LAW_FL).astype(np.float64)
    M, G, g_hat = loop_constants(p)
    rows = {
        "M": M, "G": G, "g_hat": g_hat, "kp": col("kp"), "kd": col("kd"), "fl": fl,
        "mass": col("mass"), "com_height": col("com_height"), "com_distance": col("com_distance"),
        # curvature per unit of the input series: the plant steers tan(delta) = alpha x on w_b,
        # the controller divides its own tan(delta^) by w^
        "q_plant": model.kinematic_curvature(col("alpha"), col("wheelbase")), "sign": col("sign"),
        "est_mass": col("est_mass"), "est_com_height": col("est_com_height"),
        "est_com_distance": col("est_com_distance"),
        "q_ctrl": model.kinematic_curvature(1.0, col("est_wheelbase")), "alpha": col("alpha"),
        "speed_scale": col("speed_scale"), "speed_bias": col("speed_bias"), "steering_bias": col("steering_bias"),
        "steering_rate_bias": col("steering_rate_bias"), "roll_bias": col("roll_bias"),
        "roll_rate_bias": col("roll_rate_bias"),
        "noise_roll": col("noise_roll"), "noise_roll_rate": col("noise_roll_rate"), "noise_speed": col("noise_speed"),
        "noise_steering": col("noise_steering"), "noise_steering_rate": col("noise_steering_rate"),
        "settle_step": np.ceil(col("settle_time") / h - 1e-9), "fall_angle": col("fall_angle"),
        "theta0": col("theta0"), "theta_dot0": col("theta_dot0"),
        # sensor-bias terms of the disturbance bound (see bounds.py)
        "bias_angle": 2.0 * np.abs(np.sin(0.5 * col("roll_bias"))),
        "bias_const": col("kp") * np.abs(col("roll_bias")) + col("kd") * np.abs(col("roll_rate_bias")),
        "actuator": col("actuator"), "torque_max": col("torque_max"), "lag_time_constant": col("lag_time_constant"),
        "wheel_inertia": col("wheel_inertia"), "wheel_speed_max": col("wheel_speed_max"),
        "wheel_speed0": col("wheel_speed0"), "lean": col("lean"), "reference_omega": col("reference_omega"),
        # the lean reference uses the estimates whatever the law; FL-PD's feedforward M^ theta_d''
        "g_ref": col("est_mass") * col("gravity") * col("est_com_height"),
        "M_hat": col("est_roll_inertia") + col("est_mass") * col("est_com_height") ** 2,
    }
    return np.ascontiguousarray(np.stack([rows[name] for name in CONSTANTS]))


# ----------------------------------------------------------------------------- building blocks


@intrinsic
def fma(typingctx, a, b, c):
    """a * b + c with a single rounding (LLVM's llvm.fma), in compiled code only."""
    sig = nbtypes.float64(nbtypes.float64, nbtypes.float64, nbtypes.float64)

    def codegen(context, builder, signature, args):
        args = [context.cast(builder, v, t, nbtypes.float64) for v, t in zip(args, signature.args)]
        return builder.fma(*args)

    return sig, codegen


@intrinsic
def select(typingctx, c, a, b):
    """c ? a : b as one LLVM select (no branch), in compiled code only."""
    sig = nbtypes.float64(nbtypes.boolean, nbtypes.float64, nbtypes.float64)

    def codegen(context, builder, signature, args):
        a, b = (context.cast(builder, v, t, nbtypes.float64) for v, t in zip(args[1:], signature.args[1:]))
        return builder.select(args[0], a, b)

    return sig, codegen


@numba.njit(nogil=True, inline="always", error_model="numpy")
def vmax(a, b):
    """max(a, b) as Python computes it for floats (b if b > a else a), branch-free."""
    return select(b > a, b, a)


@numba.njit(nogil=True, inline="always", error_model="numpy")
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


@numba.njit(nogil=True, inline="always", error_model="numpy")
def sincos(x):
    """sin x and cos x without branches (so loops over runs vectorise).

    Reduction by a two-part pi/2 (accurate to ~1 ulp for |x| < 1e5 rad, far beyond any roll
    angle) and fdlibm's minimax polynomials on [-pi/4, pi/4]; the quadrant is applied by
    arithmetic instead of a branch.
    """
    k = np.rint(x * _TWO_OVER_PI)
    r = fma(-k, _PIO2_LO, fma(-k, _PIO2_HI, x))
    z = r * r
    s = fma(r * z, fma(z, fma(z, fma(z, fma(z, fma(z, _S6, _S5), _S4), _S3), _S2), _S1), r)
    c = fma(z * z, fma(z, fma(z, fma(z, fma(z, fma(z, _C6, _C5), _C4), _C3), _C2), _C1), fma(-0.5, z, 1.0))
    q = k - 4.0 * np.floor(0.25 * k)
    half = np.floor(0.5 * q)
    odd = q - 2.0 * half
    sign = 1.0 - 2.0 * half
    sn = sign * (odd * c + (1.0 - odd) * s)   # exact selections (odd is 0 or 1)
    cs = sign * (odd * -s + (1.0 - odd) * c)
    return sn, cs


@numba.njit(nogil=True, inline="always", error_model="numpy")
def sincos_small(d):
    """sin d and cos d for |d| <= pi/4 (fdlibm's kernels, no reduction needed).

    Used for the RK4 stages, whose angles differ from the step point's by d = O(h theta_dot):
    sin(theta + d) and cos(theta + d) then follow by the angle-sum identities.
    """
    z = d * d
    s = fma(d * z, fma(z, fma(z, fma(z, fma(z, fma(z, _S6, _S5), _S4), _S3), _S2), _S1), d)
    c = fma(z * z, fma(z, fma(z, fma(z, fma(z, fma(z, _C6, _C5), _C4), _C3), _C2), _C1), fma(-0.5, z, 1.0))
    return s, c


@numba.njit(nogil=True, inline="always", error_model="numpy")
def input_coefficients(v, vd, x, y, mass, hh, r, q_plant, sign, em, eh, er, q_ctrl, alpha, vscale, vbias, toff, srb,
                       fl, offsets):
    """C = c1 + c2 sin(theta) of the plant and C^ = e1 + e2 sin(theta^) of the controller.

    C is affine in sin(theta) (model.centrifugal_torque); the coefficients depend on the
    inputs and the run's constants only, so they are computed once per stage time rather
    than once per stage. (v, vd, x, y): true inputs, tan(delta) = alpha x and
    d(tan delta)/dt = alpha y (see inputs.py); q_plant = kinematic_curvature(alpha, w_b)
    and q_ctrl = kinematic_curvature(1, w^) are per-run constants, so that
    kappa = tan(delta) / w_b costs a product, not a division, per stage time.

    ``offsets`` (a compile-time constant where it matters) may be False only when
    toff = srb = 0; it then skips arithmetic that gives exactly the same result.

    The controller measures speed vscale v + vbias, steering angle delta + b with
    toff = tan(b), and steering rate delta_dot + srb (noise included in vbias, b, srb). By
    the tangent addition formula, with D = 1 - tan(delta) toff,
    tan(delta^) = (tan delta + toff) / D and
    d(tan delta^)/dt = (delta_dot + srb) (1 + tan^2 delta^)
                     = d(tan delta)/dt (1 + toff^2) / D^2 + srb (1 + tan^2 delta^).
    """
    tn = alpha * x
    psid, psidd = yaw_rates(v, vd, x * q_plant, y * q_plant)
    c1 = centrifugal_torque(mass, hh, r, psid, psidd, v, 0.0, sign)
    c2 = centrifugal_torque(mass, hh, r, psid, psidd, v, 1.0, sign) - c1
    if offsets:
        inv_d = 1.0 / (1.0 - tn * toff)
        tm = (tn + toff) * inv_d
        tm_rate = alpha * y * (1.0 + toff * toff) * inv_d * inv_d + srb * (1.0 + tm * tm)
    else:  # toff = srb = 0: the same numbers, without the division
        tm = tn
        tm_rate = alpha * y
    vm = vscale * v + vbias
    psidm, psiddm = yaw_rates(vm, vscale * vd, tm * q_ctrl, tm_rate * q_ctrl)
    e1 = centrifugal_torque(em, eh, er, psidm, psiddm, vm, 0.0, sign)
    e2 = centrifugal_torque(em, eh, er, psidm, psiddm, vm, 1.0, sign) - e1
    return c1, c2, fl * e1, fl * e2


@numba.njit(nogil=True, inline="always", error_model="numpy")
def measured_torque(thm, omm, snm, csm, e1, e2, kp, kd, g_hat):
    """Torque [N m] and C^ [N m] of PD (e1 = e2 = g_hat = 0) or FL-PD from the measured roll
    thm [rad] (with snm, csm its sine and cosine) and measured rate omm [rad/s]."""
    c_hat = e1 + e2 * snm
    return pd_torque(thm, omm, kp, kd) + linearizing_torque(csm, snm, c_hat, g_hat), c_hat


@numba.njit(nogil=True, inline="always", error_model="numpy")
def controller_torque(th, om, sn, cs, e1, e2, kp, kd, off, co, so, rrb, g_hat):
    """:func:`measured_torque` for a roll sensor reading th + off (bias and noise) and rate
    om + rrb; the measured sine and cosine by the angle-sum identities, co = cos(off),
    so = sin(off)."""
    return measured_torque(th + off, om + rrb, sn * co + cs * so, cs * co - sn * so, e1, e2, kp, kd, g_hat)


@numba.njit(nogil=True, inline="always", error_model="numpy")
def plant_acceleration(sn, cs, tau, c1, c2, M, G):
    """Roll acceleration [rad/s^2] and the plant's C [N m] under torque tau."""
    c_true = c1 + c2 * sn
    return roll_acceleration(cs, sn, tau, M, c_true, G), c_true


@numba.njit(nogil=True, error_model="numpy")
def closed_loop_acceleration(v, vd, x, y, th, om, kc):
    """Right-hand side of one run (continuous control, no noise) for the solve_ivp reference.

    kc: the run's column of the constant table (:func:`run_constants`). Calls the very
    building blocks of the batched kernel. Returns (acceleration, tau, C, C^).
    """
    c1, c2, e1, e2 = input_coefficients(v, vd, x, y, kc[K_MASS], kc[K_H], kc[K_R], kc[K_QP], kc[K_SIGN],
                                        kc[K_EM], kc[K_EH], kc[K_ER], kc[K_QC], kc[K_ALPHA], kc[K_VSCALE],
                                        kc[K_VBIAS], math.tan(kc[K_SBIAS]), kc[K_SRBIAS], kc[K_FL], True)
    sn, cs = sincos(th)
    off = kc[K_RBIAS]
    tau, c_hat = controller_torque(th, om, sn, cs, e1, e2, kc[K_KP], kc[K_KD], off, math.cos(off), math.sin(off),
                                   kc[K_RRBIAS], kc[K_GHAT])
    acc, c_true = plant_acceleration(sn, cs, tau, c1, c2, kc[K_M], kc[K_G])
    return acc, tau, c_true, c_hat


# ----------------------------------------------------------------------------- kernel


@numba.njit(nogil=True, inline="always", error_model="numpy")
def run_coefficients(i, v, vd, x, y, KC, vb, toff, srb, fl, offsets):
    """:func:`input_coefficients` of run i (its constants from KC) with the measurement
    offsets vb, toff, srb of the moment; fl scales the controller's (0 for PD)."""
    return input_coefficients(v, vd, x, y, KC[K_MASS, i], KC[K_H, i], KC[K_R, i], KC[K_QP, i], KC[K_SIGN, i],
                              KC[K_EM, i], KC[K_EH, i], KC[K_ER, i], KC[K_QC, i], KC[K_ALPHA, i],
                              KC[K_VSCALE, i], vb, toff, srb, fl, offsets)


@numba.njit(nogil=True, inline="always", error_model="numpy")
def _run_coefficients(i, v, vd, x, y, KC, VB, TOFF, SRB, offsets):
    """run_coefficients for the batched kernel, written out rather than calling it: through
    the extra inlining level the step loop measured 0-5 % slower (same numbers)."""
    return input_coefficients(v, vd, x, y, KC[K_MASS, i], KC[K_H, i], KC[K_R, i], KC[K_QP, i], KC[K_SIGN, i],
                              KC[K_EM, i], KC[K_EH, i], KC[K_ER, i], KC[K_QC, i], KC[K_ALPHA, i],
                              KC[K_VSCALE, i], VB[i], TOFF[i], SRB[i], KC[K_FL, i], offsets)


@numba.njit(nogil=True, inline="always", error_model="numpy")
def apriori_terms(c1, c2, e1, e2, bias_angle):
    """|C - C^| <= cmax for every roll angle, and |e1| + |e2| >= |C^|: the a priori parts.

    With C = c1 + c2 sin(theta), C^ = e1 + e2 sin(theta^) and |sin theta - sin theta^| <=
    2 |sin(b/2)| = bias_angle for a roll bias b: |C - C^| <= |c1 - e1| + |c2 - e2| +
    |e2| bias_angle.
    """
    return abs(c1 - e1) + abs(c2 - e2) + abs(e2) * bias_angle, abs(e1) + abs(e2)


@numba.njit(nogil=True, inline="always", error_model="numpy")
def stage_torque(th, om, sn, cs, e1, e2, kp, kd, off, co, so, rrb, g_hat, offsets):
    """Torque and C^ at a state: :func:`controller_torque` with a roll offset, else
    :func:`measured_torque` (offsets False skips the arithmetic of a zero offset)."""
    if offsets:
        return controller_torque(th, om, sn, cs, e1, e2, kp, kd, off, co, so, rrb, g_hat)
    return measured_torque(th, om + rrb, sn, cs, e1, e2, kp, kd, g_hat)


@numba.njit(nogil=True, inline="always", error_model="numpy")
def stage_acceleration(th, sn, cs, d, om, tau_held, c1, c2, e1, e2, kp, kd, off, co, so, rrb, g_hat, M, G,
                       sampled, offsets):
    """Roll acceleration at an RK4 stage th + d with rate om: the stage's sine and cosine by
    the angle-sum identities from the step point's (sn, cs), the torque held (sampled) or
    evaluated at the stage, and the coefficients (c1, c2, e1, e2) at the stage time."""
    sd, cd = sincos_small(d)
    s = fma(sn, cd, cs * sd)
    k = fma(cs, cd, -(sn * sd))
    tau = tau_held
    if not sampled:
        tau = stage_torque(th + d, om, s, k, e1, e2, kp, kd, off, co, so, rrb, g_hat, offsets)[0]
    return plant_acceleration(s, k, tau, c1, c2, M, G)[0]


SAMPLED = False      # compile-time constants of each specialisation of _step_impl
OFFSETS = False
_PI_4 = 0.25 * np.pi


def _step_impl(step, t, h, do_step, v1, vd1, x1, y1, v2, vd2, x2, y2, KC, TH, OM, C1, C2, E1, E2,
               OFF, CO, SO, RRB, VB, TOFF, SRB, TAUH, CHH,
               FALLT, NONFIN, THMAX, THMAXT, OMMAX, OMMAXT, THALL, TAUPEAK, TAUSQ, C2SUP, CH2SUP, PCMAX, PEMAX):
    """One step of every run in a single loop: the step point (falls, peaks, suprema) and
    an RK4 step. (C1, C2, E1, E2) carry each run's coefficients at the step's start; those
    at the half step and the end (inputs 1 and 2) are computed here.

    Specialised at compile time: SAMPLED (sampled-data control holds TAUH; continuous
    control evaluates the torque at every stage) and OFFSETS (a bias or noise on the
    measured roll, steering angle or steering rate; without any, the arithmetic that
    would add exact zeros is skipped, so both give the same numbers). A run is alive while FALLT is
    nan. The stage angles differ from the step point's by d = O(h theta_dot), so their
    sines come from the angle-sum identities with :func:`sincos_small`; a step with
    |d| > pi/4 (far too coarse for RK4 anyway) poisons the state with nan, which the next
    step point reports as a non-finite fall.
    """
    hh2 = 0.5 * h
    h6 = h / 6.0
    for i in range(KC.shape[1]):
        th = TH[i]
        om = OM[i]
        kp = KC[K_KP, i]
        kd = KC[K_KD, i]
        M = KC[K_M, i]
        G = KC[K_G, i]
        g_hat = KC[K_GHAT, i]
        rrb = RRB[i]
        off, co, so = (OFF[i], CO[i], SO[i]) if OFFSETS else (0.0, 1.0, 0.0)  # unused without offsets
        c1a, c2a, e1a, e2a = C1[i], C2[i], E1[i], E2[i]
        sn, cs = sincos(th)
        if SAMPLED:
            tau1 = TAUH[i]
            c_hat = CHH[i]
        else:
            tau1, c_hat = stage_torque(th, om, sn, cs, e1a, e2a, kp, kd, off, co, so, rrb, g_hat, OFFSETS)
        a1, c_true = plant_acceleration(sn, cs, tau1, c1a, c2a, M, G)
        # ---- RK4 (the last step only evaluates its step point); statements are ordered so
        # that few values are live at once (fewer register spills in the vectorised loop)
        c1b, c2b, e1b, e2b = _run_coefficients(i, v1, vd1, x1, y1, KC, VB, TOFF, SRB, OFFSETS)
        d2 = hh2 * om
        om2 = fma(hh2, a1, om)
        a2 = stage_acceleration(th, sn, cs, d2, om2, tau1, c1b, c2b, e1b, e2b, kp, kd, off, co, so, rrb, g_hat, M, G,
                                SAMPLED, OFFSETS)
        d3 = hh2 * om2
        om3 = fma(hh2, a2, om)
        a3 = stage_acceleration(th, sn, cs, d3, om3, tau1, c1b, c2b, e1b, e2b, kp, kd, off, co, so, rrb, g_hat, M, G,
                                SAMPLED, OFFSETS)
        c1c, c2c, e1c, e2c = _run_coefficients(i, v2, vd2, x2, y2, KC, VB, TOFF, SRB, OFFSETS)
        d4 = h * om3
        om4 = fma(h, a3, om)
        a4 = stage_acceleration(th, sn, cs, d4, om4, tau1, c1c, c2c, e1c, e2c, kp, kd, off, co, so, rrb, g_hat, M, G,
                                SAMPLED, OFFSETS)
        # ---- the step point
        bad = not (np.isfinite(th) & np.isfinite(om) & np.isfinite(a1))
        ath = abs(th)
        aom = abs(om)
        fell = bad | (ath > KC[K_FALL, i])
        alive = np.isnan(FALLT[i])
        newly = alive & fell
        live = alive & (not fell)
        # Each update stores select(c, x, keep(old)): both sides computed, no branch, and
        # never the loaded value itself, which LLVM would turn into a masked store; see keep().
        FALLT[i] = select(newly, t, keep(FALLT[i]))
        NONFIN[i] = select(newly & bad, 1.0, keep(NONFIN[i]))
        c_til = c_true - c_hat
        # suprema of squares: U~ and W follow after the run, without a root per step
        old = keep(C2SUP[i])
        C2SUP[i] = select(live, vmax(old, c_til * c_til), old)
        if OFFSETS:
            old = keep(CH2SUP[i])
            CH2SUP[i] = select(live, vmax(old, c_hat * c_hat), old)
        old = keep(THALL[i])
        THALL[i] = select(live, vmax(old, ath), old)
        old = keep(TAUPEAK[i])
        TAUPEAK[i] = select(live, vmax(old, abs(tau1)), old)
        TAUSQ[i] = TAUSQ[i] + select(live & do_step, tau1 * tau1 * h, 0.0)
        settle = KC[K_SETTLE, i]
        in_win = live & (step >= settle)
        first = step == settle
        old = keep(THMAX[i])
        up_th = in_win & (first | (ath > old))
        THMAX[i] = select(up_th, ath, old)
        THMAXT[i] = select(up_th, t, keep(THMAXT[i]))
        old = keep(OMMAX[i])
        up_om = in_win & (first | (aom > old))
        OMMAX[i] = select(up_om, aom, old)
        OMMAXT[i] = select(up_om, t, keep(OMMAXT[i]))
        # a priori suprema (no dependence on the state: accumulated for the whole run);
        # the C^ terms only matter with a roll offset (bias_angle = 0 otherwise)
        pc, pe = apriori_terms(c1a, c2a, e1a, e2a, KC[K_BANGLE, i])
        PCMAX[i] = vmax(keep(PCMAX[i]), pc)
        if OFFSETS:
            PEMAX[i] = vmax(keep(PEMAX[i]), pe)
        coarse = vmax(abs(d2), vmax(abs(d3), abs(d4))) > _PI_4
        th_new = fma(h6, fma(2.0, om2 + om3, om + om4), th)
        om_new = fma(h6, fma(2.0, a2 + a3, a1 + a4), om)
        th_new = select(coarse, np.nan, th_new)
        TH[i] = select(live, th_new, keep(th))   # a fallen run stays where it fell
        OM[i] = select(live, om_new, keep(om))
        C1[i] = c1c
        C2[i] = c2c
        E1[i] = e1c
        E2[i] = e2c


def _specialise(fn, name: str, **constants):
    """A compiled copy of fn whose globals ``constants`` are compile-time constants."""
    env = dict(fn.__globals__)
    env.update(constants)
    copy = types.FunctionType(fn.__code__, env, name, fn.__defaults__, fn.__closure__)
    return numba.njit(nogil=True, fastmath=FASTMATH, error_model="numpy")(copy)


_step_continuous = _specialise(_step_impl, "_step_continuous", SAMPLED=False, OFFSETS=False)
_step_continuous_offset = _specialise(_step_impl, "_step_continuous_offset", SAMPLED=False, OFFSETS=True)



@numba.njit(nogil=True, fastmath=FASTMATH, error_model="numpy")
def _carry_coefficients(v, vd, x, y, KC, VB, TOFF, SRB, C1, C2, E1, E2):
    for i in range(KC.shape[1]):
        C1[i], C2[i], E1[i], E2[i] = _run_coefficients(i, v, vd, x, y, KC, VB, TOFF, SRB, True)


@numba.njit(nogil=True, fastmath=FASTMATH, error_model="numpy")
def _record_point(slots, rec_slot, nrec, KC, TH, OM, FALLT, C1, C2, E1, E2, OFF, CO, SO, RRB, TAUH, CHH,
                  sampled, rec, rec_len):
    """Store the step-point values of the recorded runs that are still up."""
    for i in slots:
        th = TH[i]
        sn, cs = sincos(th)
        g_hat = KC[K_GHAT, i]
        if sampled:
            tau, c_hat = TAUH[i], CHH[i]
        else:
            tau, c_hat = controller_torque(th, OM[i], sn, cs, E1[i], E2[i], KC[K_KP, i], KC[K_KD, i], OFF[i], CO[i],
                                           SO[i], RRB[i], g_hat)
        acc, c_true = plant_acceleration(sn, cs, tau, C1[i], C2[i], KC[K_M, i], KC[K_G, i])
        if not (math.isfinite(th) and math.isfinite(OM[i]) and math.isfinite(acc)) or abs(th) > KC[K_FALL, i]:
            continue
        if not np.isnan(FALLT[i]):
            continue
        g_til = KC[K_G, i] - g_hat
        c_til = c_true - c_hat
        beta = math.sqrt(c_hat * c_hat + g_hat * g_hat) * KC[K_BANGLE, i] + KC[K_BCONST, i]
        s = rec_slot[i]
        rec[s, nrec, 0] = th
        rec[s, nrec, 1] = OM[i]
        rec[s, nrec, 2] = tau
        rec[s, nrec, 3] = c_true
        rec[s, nrec, 4] = c_til
        rec[s, nrec, 5] = math.sqrt(c_til * c_til + g_til * g_til) + beta
        rec_len[s] = nrec + 1


@numba.njit(nogil=True, error_model="numpy")
def _draw_noise(noise, u, KC, OFF, CO, SO, RRB, VB, TOFF, SRB):
    """Measurement offsets of every run from its noise sample number u (biases plus noise)."""
    for i in range(KC.shape[1]):
        z = noise[i, u]
        OFF[i] = KC[K_RBIAS, i] + KC[K_NROLL, i] * z[0]
        RRB[i] = KC[K_RRBIAS, i] + KC[K_NRATE, i] * z[1]
        VB[i] = KC[K_VBIAS, i] + KC[K_NSPEED, i] * z[2]
        TOFF[i] = math.tan(KC[K_SBIAS, i] + KC[K_NSTEER, i] * z[3])
        SRB[i] = KC[K_SRBIAS, i] + KC[K_NSRATE, i] * z[4]
        CO[i] = math.cos(OFF[i])
        SO[i] = math.sin(OFF[i])



# ----------------------------------------------------------------------------- the general kernel
#
# Sampled-data control with delay, actuator models and the lean reference: each run is
# integrated on its own (runs in the outer loop, scalar code). The arithmetic of the theta
# path is the fast kernel's, step for step, so an unlimited wheel, an unreachable torque
# limit or a zero delay give exactly the ideal results.


@numba.njit(nogil=True, inline="always", error_model="numpy")
def lean_angle(r1, r2, g_ref, guess, iterations):
    """theta_d with (r1 + r2 sin theta_d) cos theta_d + g_ref sin theta_d = 0 [rad].

    The lean at which the estimated centrifugal torque C^ = r1 + r2 sin theta balances
    estimated gravity, by Newton's method from ``guess``: the previous stage time's value
    (theta_d moves little in half a step, so two steps reach machine precision), or
    -atan(r1 / g_ref) (MODEL.md's approximation, exact for r2 = 0) with more steps.
    """
    th = guess
    for _ in range(iterations):
        s, c = sincos(th)
        f = (r1 + r2 * s) * c + g_ref * s
        df = r2 * c * c - (r1 + r2 * s) * s + g_ref * c
        th = th - f / df
    return th


@numba.njit(nogil=True, inline="always", error_model="numpy")
def lean_start(r1, r2, g_ref):
    """theta_d without a previous value: from MODEL.md's approximation, four Newton steps."""
    return lean_angle(r1, r2, g_ref, -math.atan(r1 / g_ref), 4)


@numba.njit(nogil=True, inline="always", error_model="numpy")
def reference_acceleration(theta_d, tf, tfd, w):
    """theta_f'' of the critically damped reference filter (natural frequency w [rad/s])."""
    return w * w * (theta_d - tf) - 2.0 * w * tfd


@numba.njit(nogil=True, inline="always", error_model="numpy")
def command(th, om, sn, cs, off, co, so, rrb, e1, e2, kp, kd, g_hat, tf, tfd, tfdd, m_hat, fl):
    """Commanded torque [N m] and C^: PD / FL-PD on e = measured roll - theta_f, with
    FL-PD's cancellation at the measured roll and its feedforward M^ theta_f''."""
    snm = fma(sn, co, cs * so)
    csm = fma(cs, co, -(sn * so))
    tau, c_hat = measured_torque(th + off - tf, om + rrb - tfd, snm, csm, e1, e2, kp, kd, g_hat)
    return fma(fl * m_hat, tfdd, tau), c_hat


@numba.njit(nogil=True, inline="always", error_model="numpy")
def actuate(tau_cmd, ta, ww, sn, cs, c_true, M, G, act, tmax, lag, w_inertia, wmax):
    """Torque on the frame [N m] from the command, and the actuator's state rates.

    Returns (tau, ta_dot, tau_motor, at_torque_limit, at_speed_limit).
    """
    tau_lim = min(max(tau_cmd, -tmax), tmax)
    limited = abs(tau_cmd) > tmax
    if act == ACT_SATURATED:
        return tau_lim, 0.0, 0.0, limited, False
    if act == ACT_LAG:
        return ta, (tau_lim - ta) / lag, 0.0, limited, False
    if act == ACT_WHEEL:
        tm = -tau_lim  # the motor's torque on the wheel; the frame gets -tm
        # at its speed limit the motor may only slow the wheel: tm such that d(ww)/dt <= 0,
        # d(ww)/dt = tm / I_w - theta_dd and M theta_dd = -tm + D  =>  tm <= D I_w / (M + I_w)
        d_ext = fma(c_true, cs, G * sn)
        tstar = d_ext * w_inertia / (M + w_inertia)
        at_speed = False
        if ww >= wmax and tm > tstar:
            tm = tstar
            at_speed = True
        elif ww <= -wmax and tm < tstar:
            tm = tstar
            at_speed = True
        return -tm, 0.0, tm, limited, at_speed
    return tau_cmd, 0.0, 0.0, False, False


@numba.njit(nogil=True, inline="always", error_model="numpy")
def general_stage(th, sn, cs, d, om, ta, ww, tf, tfd, td, tau_c, c1, c2, r1, r2, ctl, plant, lean, refw, continuous):
    """One RK4 stage of :func:`simulate_general` at the roll angle th + d, with its rate om,
    lag torque ta, wheel speed ww and reference filter state (tf, tfd) towards the lean
    angle td. The stage's sine and cosine come from the step point's (sn, cs) by the
    angle-sum identities. The command is tau_c (held), or, with continuous control,
    evaluated at the stage. (c1, c2) and (r1, r2) are the plant's and the controller's
    coefficients at the stage time. ctl = (off, co, so, rrb, kp, kd, g_hat, m_hat, fl) and
    plant = (M, G, act, tmax, lag, wi, wmax).

    Returns the derivatives (theta'', lag torque rate, wheel acceleration, theta_f'') and
    the torque on the frame.
    """
    off, co, so, rrb, kp, kd, g_hat, m_hat, fl = ctl
    M, G, act, tmax, lag, wi, wmax = plant
    sd, cd = sincos_small(d)
    s = fma(sn, cd, cs * sd)
    k = fma(cs, cd, -(sn * sd))
    tfdd = reference_acceleration(td, tf, tfd, refw) if lean else 0.0
    if continuous:
        tau_c = command(th + d, om, s, k, off, co, so, rrb, fl * r1, fl * r2, kp, kd, g_hat, tf, tfd, tfdd, m_hat,
                        fl)[0]
    tau, tad, tm, _, _ = actuate(tau_c, ta, ww, s, k, fma(c2, s, c1), M, G, act, tmax, lag, wi, wmax)
    a = plant_acceleration(s, k, tau, c1, c2, M, G)[0]
    wd = tm / wi - a if act == ACT_WHEEL else 0.0
    return a, tad, wd, tfdd, tau


@numba.njit(cache=True, nogil=True, error_model="numpy")
def simulate_general(h, n_steps, v_a, vd_a, x_a, y_a, KC, update_steps, delay_steps, noise, rec_slot, rec_every, rec,
                     rec_len, SM):
    """Integrate every run with RK4, one run at a time: sampled-data control (zero-order hold,
    update_steps > 0) with a sensing delay of delay_steps, actuators (saturation, lag,
    momentum wheel), the lean reference, sensor noise. Arguments as for simulate_runs."""
    n = KC.shape[1]
    last = 2 * n_steps
    have_noise = noise.shape[1] > 0
    hh2 = 0.5 * h
    h6 = h / 6.0
    ku = update_steps
    d = delay_steps
    hist_th = np.zeros(d + 1)
    hist_om = np.zeros(d + 1)
    for i in range(n):
        kp = KC[K_KP, i]; kd = KC[K_KD, i]; M = KC[K_M, i]; G = KC[K_G, i]; g_hat = KC[K_GHAT, i]
        fl = KC[K_FL, i]; fall = KC[K_FALL, i]; settle = KC[K_SETTLE, i]
        act = KC[K_ACT, i]; tmax = KC[K_TMAX, i]; lag = KC[K_LAG, i]; wi = KC[K_WI, i]; wmax = KC[K_WMAX, i]
        plant = (M, G, act, tmax, lag, wi, wmax)
        lean = KC[K_LEAN, i] > 0.0; refw = KC[K_REFW, i]; g_ref = KC[K_GREF, i]; m_hat = KC[K_MHAT, i]
        s_roll = KC[K_NROLL, i]; s_rate = KC[K_NRATE, i]; s_speed = KC[K_NSPEED, i]
        s_steer = KC[K_NSTEER, i]; s_srate = KC[K_NSRATE, i]
        noisy = have_noise and (s_roll > 0 or s_rate > 0 or s_speed > 0 or s_steer > 0 or s_srate > 0)
        off = KC[K_RBIAS, i]; rrb = KC[K_RRBIAS, i]; vb = KC[K_VBIAS, i]
        toff = math.tan(KC[K_SBIAS, i]); srb = KC[K_SRBIAS, i]
        co = math.cos(off); so = math.sin(off)
        th = KC[K_TH0, i]; om = KC[K_OM0, i]; ta = 0.0; ww = KC[K_W0, i]
        slot = rec_slot[i]
        # the reference starts where theta_d starts, at rest
        _, _, r1a, r2a = run_coefficients(i, v_a[0], vd_a[0], x_a[0], y_a[0], KC, vb, toff, srb, 1.0, True)
        tf = lean_start(r1a, r2a, g_ref) if lean else 0.0
        td_a = tf  # theta_d at the step's start (continuous control), carried from the last step's end
        tref0 = tf
        tfd = 0.0
        td_hold = tf
        tau_hold = 0.0
        chat_hold = 0.0
        fall_t = np.nan; nonfin = 0.0
        th_max = 0.0; th_max_t = np.nan; om_max = 0.0; om_max_t = np.nan
        e_max = 0.0; e_max_t = np.nan; ed_max = 0.0; ed_max_t = np.nan
        th_all = 0.0; tau_peak = 0.0; tau_sq = 0.0; c2sup = 0.0; ch2sup = 0.0; pcmax = 0.0; pemax = 0.0
        e_dist = 0.0; w_max = abs(ww); t_sat = 0.0; t_wlim = 0.0; imp = 0.0; lean_max = abs(tf)
        h_w0 = wi * (om + ww)
        h_w = h_w0
        nrec = 0
        for step in range(n_steps + 1):
            k = 2 * step
            t = step * h
            if d > 0:
                hist_th[step % (d + 1)] = th
                hist_om[step % (d + 1)] = om
            is_update = ku == 0 or step % ku == 0
            if noisy and is_update:
                z = noise[i, step if ku == 0 else step // ku]
                off = KC[K_RBIAS, i] + s_roll * z[0]
                rrb = KC[K_RRBIAS, i] + s_rate * z[1]
                vb = KC[K_VBIAS, i] + s_speed * z[2]
                toff = math.tan(KC[K_SBIAS, i] + s_steer * z[3])
                srb = KC[K_SRBIAS, i] + s_srate * z[4]
                co = math.cos(off)
                so = math.sin(off)
            k1 = min(k + 1, last)
            k2 = min(k + 2, last)
            ca1, ca2, ra1, ra2 = run_coefficients(i, v_a[k], vd_a[k], x_a[k], y_a[k], KC, vb, toff, srb, 1.0, True)
            cb1, cb2, rb1, rb2 = run_coefficients(i, v_a[k1], vd_a[k1], x_a[k1], y_a[k1], KC, vb, toff, srb, 1.0, True)
            cc1, cc2, rc1, rc2 = run_coefficients(i, v_a[k2], vd_a[k2], x_a[k2], y_a[k2], KC, vb, toff, srb, 1.0, True)
            if ku > 0 and is_update:
                # the update at t uses the measurements of t - delay (the earliest ones at first)
                j = max(step - d, 0)
                if d > 0:
                    thm = hist_th[j % (d + 1)]
                    omm = hist_om[j % (d + 1)]
                else:
                    thm = th
                    omm = om
                kj = 2 * j
                _, _, rj1, rj2 = run_coefficients(i, v_a[kj], vd_a[kj], x_a[kj], y_a[kj], KC, vb, toff, srb, 1.0, True)
                td_hold = lean_angle(rj1, rj2, g_ref, td_hold, 2) if lean else 0.0
                sj, cj = sincos(thm)
                tfdd_h = reference_acceleration(td_hold, tf, tfd, refw) if lean else 0.0
                tau_hold, chat_hold = command(thm, omm, sj, cj, off, co, so, rrb, fl * rj1, fl * rj2, kp, kd, g_hat,
                                              tf, tfd, tfdd_h, m_hat, fl)
            # ---- stage 1, at the step point
            sn, cs = sincos(th)
            if lean:
                if ku == 0 and noisy and is_update:
                    td_a = lean_angle(ra1, ra2, g_ref, td_a, 2)  # the measured inputs changed with the noise
                td1 = td_a if ku == 0 else td_hold
                td_b = lean_angle(rb1, rb2, g_ref, td_a, 2) if ku == 0 else td_hold
                td_c = lean_angle(rc1, rc2, g_ref, td_b, 2) if ku == 0 else td_hold
                tfdd1 = reference_acceleration(td1, tf, tfd, refw)
            else:
                td_b = 0.0
                td_c = 0.0
                tfdd1 = 0.0
            if ku == 0:
                tau_c1, c_hat = command(th, om, sn, cs, off, co, so, rrb, fl * ra1, fl * ra2, kp, kd, g_hat, tf, tfd,
                                        tfdd1, m_hat, fl)
            else:
                tau_c1 = tau_hold
                c_hat = chat_hold
            c_true = fma(ca2, sn, ca1)
            tau1, tad1, tm1, lim1, wl1 = actuate(tau_c1, ta, ww, sn, cs, c_true, M, G, act, tmax, lag, wi, wmax)
            a1 = plant_acceleration(sn, cs, tau1, ca1, ca2, M, G)[0]
            wd1 = tm1 / wi - a1 if act == ACT_WHEEL else 0.0
            # ---- the step point: falls, peaks, suprema
            bad = not (math.isfinite(th) and math.isfinite(om) and math.isfinite(a1) and math.isfinite(ww))
            if bad or abs(th) > fall:
                fall_t = t
                nonfin = 1.0 if bad else 0.0
                break
            ath = abs(th)
            aom = abs(om)
            e = th - tf
            ed = om - tfd
            c_til = c_true - c_hat
            c2sup = max(c2sup, c_til * c_til)
            ch2sup = max(ch2sup, c_hat * c_hat)
            pc, pe = apriori_terms(ca1, ca2, fl * ra1, fl * ra2, KC[K_BANGLE, i])
            pcmax = max(pcmax, pc)
            pemax = max(pemax, pe)
            # the comparison system of e: M e'' + K_d e' + K_p e = d_e (exact at the step point)
            e_dist = max(e_dist, abs(fma(M, a1 - tfdd1, fma(kd, ed, kp * e))))
            th_all = max(th_all, ath)
            tau_peak = max(tau_peak, abs(tau1))
            w_max = max(w_max, abs(ww))
            lean_max = max(lean_max, abs(tf))
            if step < n_steps:
                tau_sq += tau1 * tau1 * h
                if lim1:
                    t_sat += h
                if wl1:
                    t_wlim += h
            if step >= settle:
                first = step == settle
                if first or ath > th_max:
                    th_max = ath
                    th_max_t = t
                if first or aom > om_max:
                    om_max = aom
                    om_max_t = t
                if first or abs(e) > e_max:
                    e_max = abs(e)
                    e_max_t = t
                if first or abs(ed) > ed_max:
                    ed_max = abs(ed)
                    ed_max_t = t
            if slot >= 0 and step % rec_every == 0:
                g_til = G - g_hat
                beta = math.sqrt(c_hat * c_hat + g_hat * g_hat) * KC[K_BANGLE, i] + KC[K_BCONST, i]
                row = rec[slot, nrec]
                row[0] = th; row[1] = om; row[2] = tau1; row[3] = c_true; row[4] = c_til
                row[5] = math.sqrt(c_til * c_til + g_til * g_til) + beta
                row[6] = ww; row[7] = tf
                nrec += 1
                rec_len[slot] = nrec
            if step == n_steps:
                break
            # ---- RK4 over (theta, theta_dot, lag torque, wheel speed, theta_f, theta_f')
            ctl = (off, co, so, rrb, kp, kd, g_hat, m_hat, fl)
            cont = ku == 0
            dth2 = hh2 * om
            om2 = fma(hh2, a1, om)
            ta2 = fma(hh2, tad1, ta)
            ww2 = fma(hh2, wd1, ww)
            tf2 = fma(hh2, tfd, tf)
            tfd2 = fma(hh2, tfdd1, tfd)
            a2, tad2, wd2, tfdd2, tau2 = general_stage(th, sn, cs, dth2, om2, ta2, ww2, tf2, tfd2, td_b, tau_hold,
                                                       cb1, cb2, rb1, rb2, ctl, plant, lean, refw, cont)
            dth3 = hh2 * om2
            om3 = fma(hh2, a2, om)
            ta3 = fma(hh2, tad2, ta)
            ww3 = fma(hh2, wd2, ww)
            tf3 = fma(hh2, tfd2, tf)
            tfd3 = fma(hh2, tfdd2, tfd)
            a3, tad3, wd3, tfdd3, tau3 = general_stage(th, sn, cs, dth3, om3, ta3, ww3, tf3, tfd3, td_b, tau_hold,
                                                       cb1, cb2, rb1, rb2, ctl, plant, lean, refw, cont)
            dth4 = h * om3
            om4 = fma(h, a3, om)
            ta4 = fma(h, tad3, ta)
            ww4 = fma(h, wd3, ww)
            tf4 = fma(h, tfd3, tf)
            tfd4 = fma(h, tfdd3, tfd)
            a4, tad4, wd4, tfdd4, tau4 = general_stage(th, sn, cs, dth4, om4, ta4, ww4, tf4, tfd4, td_c, tau_hold,
                                                       cc1, cc2, rc1, rc2, ctl, plant, lean, refw, cont)
            if max(abs(dth2), max(abs(dth3), abs(dth4))) > _PI_4:
                th = np.nan  # far too coarse a step: reported as non-finite at the next step point
                continue
            imp = imp + h6 * (tau1 + 2.0 * (tau2 + tau3) + tau4)
            th = fma(h6, fma(2.0, om2 + om3, om + om4), th)
            om = fma(h6, fma(2.0, a2 + a3, a1 + a4), om)
            ta = fma(h6, fma(2.0, tad2 + tad3, tad1 + tad4), ta)
            ww = fma(h6, fma(2.0, wd2 + wd3, wd1 + wd4), ww)
            tf_new = fma(h6, fma(2.0, tfd2 + tfd3, tfd + tfd4), tf)
            tfd = fma(h6, fma(2.0, tfdd2 + tfdd3, tfdd1 + tfdd4), tfd)
            tf = tf_new
            td_a = td_c
            h_w = wi * (om + ww)
        fallen = not math.isnan(fall_t)
        SM[S_FALLEN, i] = 1.0 if fallen else 0.0
        SM[S_FALLT, i] = fall_t
        SM[S_NONFIN, i] = nonfin
        SM[S_ENDT, i] = max(fall_t - h, 0.0) if fallen else n_steps * h
        SM[S_THMAX, i] = th_max; SM[S_THMAXT, i] = th_max_t; SM[S_OMMAX, i] = om_max; SM[S_OMMAXT, i] = om_max_t
        SM[S_THALL, i] = th_all; SM[S_TAUPEAK, i] = tau_peak; SM[S_TAUSQ, i] = tau_sq
        SM[S_C2SUP, i] = c2sup; SM[S_CH2SUP, i] = ch2sup; SM[S_PCSUP, i] = pcmax; SM[S_PESUP, i] = pemax
        SM[S_EMAX, i] = e_max; SM[S_EMAXT, i] = e_max_t; SM[S_EDMAX, i] = ed_max; SM[S_EDMAXT, i] = ed_max_t
        SM[S_EDIST, i] = e_dist; SM[S_WMAX, i] = w_max; SM[S_TSAT, i] = t_sat; SM[S_TWLIM, i] = t_wlim
        SM[S_IMP, i] = imp; SM[S_DHW, i] = h_w - h_w0; SM[S_LEAN, i] = lean_max; SM[S_TREF0, i] = tref0
        if fallen:
            # finish the a priori suprema over the whole run
            for step in range(int(round(fall_t / h)), n_steps + 1):
                k = 2 * step
                ca1, ca2, ra1, ra2 = run_coefficients(i, v_a[k], vd_a[k], x_a[k], y_a[k], KC, KC[K_VBIAS, i],
                                                      math.tan(KC[K_SBIAS, i]), KC[K_SRBIAS, i], 1.0, True)
                pc, pe = apriori_terms(ca1, ca2, fl * ra1, fl * ra2, KC[K_BANGLE, i])
                SM[S_PCSUP, i] = max(SM[S_PCSUP, i], pc)
                SM[S_PESUP, i] = max(SM[S_PESUP, i], pe)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def simulate_runs(h, n_steps, v_a, vd_a, x_a, y_a, KC, update_steps, noise, rec_slot, rec_every, rec, rec_len, SM):
    """Integrate every run (column of the constant table KC) with classical RK4: the fast
    kernel, for continuous control with an ideal actuator and the upright reference (the
    others go to :func:`simulate_general`).

    Parameters
    ----------
    h : step [s]; n_steps : number of steps
    v_a, vd_a, x_a, y_a : input series on the half-step grid, length 2 n_steps + 1
    KC : (len(CONSTANTS), n_runs) per-run constants (:func:`run_constants`)
    update_steps : steps per control update, the same for every run (0: continuous control)
    noise : (n_runs, n_updates, N_NOISE) standard normals, or (n_runs, 0, N_NOISE) without
        noise; sample u holds from update u (every step for continuous control)
    rec_slot : (n_runs,) recording slot or -1; rec_every : record every this many steps
    rec : (n_slots, n_steps // rec_every + 1, N_RECORD); rec_len : (n_slots,) rows filled
    SM : (N_SUMMARY, n_runs) summaries; rows up to N_KERNEL_SUMMARY are filled here
    """
    n = KC.shape[1]
    TH = KC[K_TH0].copy()
    OM = KC[K_OM0].copy()
    OFF = KC[K_RBIAS].copy()
    RRB = KC[K_RRBIAS].copy()
    VB = KC[K_VBIAS].copy()
    SRB = KC[K_SRBIAS].copy()
    TOFF = np.tan(KC[K_SBIAS])
    CO = np.cos(OFF)
    SO = np.sin(OFF)
    TAUH = np.zeros(n)
    CHH = np.zeros(n)
    C1 = np.zeros(n)
    C2 = np.zeros(n)
    E1 = np.zeros(n)
    E2 = np.zeros(n)
    # one array per summary: separate objects keep the fused loop vectorisable
    FALLT = np.full(n, np.nan); NONFIN = np.zeros(n)
    THMAX = np.zeros(n); THMAXT = np.full(n, np.nan); OMMAX = np.zeros(n); OMMAXT = np.full(n, np.nan)
    THALL = np.zeros(n); TAUPEAK = np.zeros(n); TAUSQ = np.zeros(n); C2SUP = np.zeros(n); CH2SUP = np.zeros(n)
    PCMAX = np.zeros(n); PEMAX = np.zeros(n)
    have_noise = noise.shape[1] > 0
    offsets = False
    for q in (K_RBIAS, K_NROLL, K_SBIAS, K_NSTEER, K_SRBIAS, K_NSRATE):
        offsets = offsets or bool(np.any(KC[q] != 0.0))
    slots = np.where(rec_slot >= 0)[0]
    sampled = update_steps > 0
    nrec = 0
    last = 2 * n_steps
    _carry_coefficients(v_a[0], vd_a[0], x_a[0], y_a[0], KC, VB, TOFF, SRB, C1, C2, E1, E2)
    for step in range(n_steps + 1):
        k = 2 * step
        t = step * h
        is_update = update_steps == 0 or step % update_steps == 0
        if have_noise and is_update:
            _draw_noise(noise, step if update_steps == 0 else step // update_steps, KC, OFF, CO, SO, RRB, VB, TOFF,
                        SRB)
            _carry_coefficients(v_a[k], vd_a[k], x_a[k], y_a[k], KC, VB, TOFF, SRB, C1, C2, E1, E2)
        if slots.size and step % rec_every == 0:
            _record_point(slots, rec_slot, nrec, KC, TH, OM, FALLT, C1, C2, E1, E2, OFF, CO, SO, RRB, TAUH, CHH,
                          sampled, rec, rec_len)
        if step % rec_every == 0:
            nrec += 1
        do_step = step < n_steps
        k1 = min(k + 1, last)
        k2 = min(k + 2, last)
        args = (step, t, h, do_step, v_a[k1], vd_a[k1], x_a[k1], y_a[k1], v_a[k2], vd_a[k2], x_a[k2], y_a[k2],
                KC, TH, OM, C1, C2, E1, E2, OFF, CO, SO, RRB, VB, TOFF, SRB, TAUH, CHH,
                FALLT, NONFIN, THMAX, THMAXT, OMMAX, OMMAXT, THALL, TAUPEAK, TAUSQ, C2SUP, CH2SUP, PCMAX, PEMAX)
        if offsets:
            _step_continuous_offset(*args)
        else:
            _step_continuous(*args)
        if step % 64 == 63 and not np.isnan(FALLT).any():
            # every run has fallen: finish the a priori suprema alone
            _apriori_accumulate(step + 1, n_steps, v_a, vd_a, x_a, y_a, KC, VB, TOFF, SRB, PCMAX, PEMAX)
            break
    fallen = ~np.isnan(FALLT)
    SM[S_FALLEN] = np.where(fallen, 1.0, 0.0)
    SM[S_FALLT] = FALLT
    SM[S_NONFIN] = NONFIN
    SM[S_ENDT] = np.where(fallen, np.maximum(FALLT - h, 0.0), n_steps * h)
    SM[S_THMAX] = THMAX
    SM[S_THMAXT] = THMAXT
    SM[S_OMMAX] = OMMAX
    SM[S_OMMAXT] = OMMAXT
    SM[S_THALL] = THALL
    SM[S_TAUPEAK] = TAUPEAK
    SM[S_TAUSQ] = TAUSQ
    SM[S_C2SUP] = C2SUP
    SM[S_CH2SUP] = CH2SUP
    SM[S_PCSUP] = PCMAX
    SM[S_PESUP] = PEMAX


@numba.njit(nogil=True, fastmath=FASTMATH, error_model="numpy")
def _apriori_accumulate(first, last, v_a, vd_a, x_a, y_a, KC, VB, TOFF, SRB, PCMAX, PEMAX):
    """Fold steps first..last (inclusive) into the a priori suprema (see apriori_terms)."""
    for step in range(first, last + 1):
        k = 2 * step
        v, vd, x, y = v_a[k], vd_a[k], x_a[k], y_a[k]
        for i in range(KC.shape[1]):
            c1, c2, e1, e2 = _run_coefficients(i, v, vd, x, y, KC, VB, TOFF, SRB, True)
            pc, pe = apriori_terms(c1, c2, e1, e2, KC[K_BANGLE, i])
            PCMAX[i] = max(PCMAX[i], pc)
            PEMAX[i] = max(PEMAX[i], pe)


# ----------------------------------------------------------------------------- python side


@dataclass(frozen=True)
class InputGrid:
    """Input series on the half-step grid t_k = k h / 2, k = 0 .. 2 n_steps."""

    h: float
    n_steps: int
    v: np.ndarray
    v_dot: np.ndarray
    x: np.ndarray
    y: np.ndarray

    @classmethod
    def from_planner(cls, planner, duration: float, h: float) -> "InputGrid":
        n_steps = int(round(duration / h))
        t = np.arange(2 * n_steps + 1) * (0.5 * h)
        sig = planner.signals(t)
        as_c = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
        return cls(h, n_steps, as_c(sig.v), as_c(sig.v_dot), as_c(sig.x), as_c(sig.y))


@dataclass
class BatchResult:
    summary: np.ndarray          # (n_runs, N_SUMMARY)
    records: np.ndarray          # (n_slots, n_rec, N_RECORD)
    record_len: np.ndarray       # (n_slots,)
    record_every: int


#: Batches are padded (with copies of their last run) to a multiple of PAD runs and to at
#: least PAD_MIN, so that every run is computed by the same vectorised instructions: LLVM
#: runs a scalar copy of the loop for remainders and for trip counts below the cost of its
#: runtime alias checks (44-48 runs here), and with fused multiply-adds the scalar and the
#: vector code may round differently. Padding makes the results independent of chunking.
PAD = 16
PAD_MIN = 128


def _pad(a: np.ndarray, n: int, axis: int = 0) -> np.ndarray:
    total = max(PAD_MIN, -(-n // PAD) * PAD)
    if total == n:
        return a
    idx = np.concatenate([np.arange(n), np.full(total - n, n - 1)])
    return np.take(a, idx, axis=axis)


def run_batch(grid: InputGrid, params: np.ndarray, record_slot: np.ndarray | None = None,
              record_every: int = 1, noise: np.ndarray | None = None) -> BatchResult:
    """Integrate a batch of runs sharing one input grid.

    Parameters
    ----------
    grid : InputGrid
    params : (n_runs, N_PARAMS) float array, columns :data:`PARAMS`; every run must have
        the same ``update_steps``
    record_slot : (n_runs,) int array, slot index for runs whose time series is kept, else -1
    record_every : keep every this many steps
    noise : (n_runs, n_updates, N_NOISE) standard normals (see :func:`simulate_runs`), or None
    """
    params = np.atleast_2d(np.asarray(params, dtype=np.float64))
    n_runs = params.shape[0]
    kinds = np.unique(params[:, [P["update_steps"], P["delay_steps"]]], axis=0)
    if kinds.shape[0] > 1:
        out = np.empty((n_runs, N_SUMMARY))
        n_slots = int(np.max(record_slot)) + 1 if record_slot is not None and np.max(record_slot) >= 0 else 0
        n_rec = grid.n_steps // record_every + 1
        rec = np.zeros((n_slots, n_rec if n_slots else 0, N_RECORD))
        rec_len = np.zeros(n_slots, dtype=np.int64)
        for u, dl in kinds:  # one kernel call per control rate and delay
            sel = np.where((params[:, P["update_steps"]] == u) & (params[:, P["delay_steps"]] == dl))[0]
            slot = None if record_slot is None else np.asarray(record_slot)[sel]
            res = run_batch(grid, params[sel], slot, record_every, None if noise is None else noise[sel])
            out[sel] = res.summary
            if slot is not None:
                for s in slot:
                    if s >= 0:
                        rec[s] = res.records[s]
                        rec_len[s] = res.record_len[s]
        return BatchResult(out, rec, rec_len, int(record_every))
    update_steps = int(kinds[0, 0]) if n_runs else 0
    delay_steps = int(kinds[0, 1]) if n_runs else 0
    if record_slot is None:
        record_slot = np.full(n_runs, -1, dtype=np.int64)
    record_slot = np.ascontiguousarray(record_slot, dtype=np.int64)
    n_slots = int(record_slot.max()) + 1 if n_runs and record_slot.max() >= 0 else 0
    n_rec = grid.n_steps // record_every + 1
    rec = np.zeros((n_slots, n_rec if n_slots else 0, N_RECORD))
    rec_len = np.zeros(n_slots, dtype=np.int64)
    kc = _pad(run_constants(params, grid.h), n_runs, axis=1)
    slots = _pad(record_slot, n_runs)
    if slots.size > n_runs:
        slots = slots.copy()
        slots[n_runs:] = -1
    if noise is None:
        noise = np.zeros((n_runs, 0, N_NOISE))
    noise = _pad(np.ascontiguousarray(noise, dtype=np.float64), n_runs)
    sm = np.zeros((N_SUMMARY, kc.shape[1]))  # rows after S_PESUP are derived below
    fast = (update_steps == 0 and delay_steps == 0 and np.all(params[:, P["actuator"]] == ACT_IDEAL)
            and np.all(params[:, P["lean"]] == 0))
    if fast:
        simulate_runs(grid.h, grid.n_steps, grid.v, grid.v_dot, grid.x, grid.y, kc, 0, noise, slots,
                      int(record_every), rec, rec_len, sm)
        # the upright reference regulates theta itself
        sm[S_EMAX], sm[S_EMAXT], sm[S_EDMAX], sm[S_EDMAXT] = sm[S_THMAX], sm[S_THMAXT], sm[S_OMMAX], sm[S_OMMAXT]
    else:
        simulate_general(grid.h, grid.n_steps, grid.v, grid.v_dot, grid.x, grid.y, kc, update_steps, delay_steps,
                         noise, slots, int(record_every), rec, rec_len, sm)
    sm[S_USUP], sm[S_WSUP] = disturbance_suprema(kc, sm[S_C2SUP], sm[S_CH2SUP])
    sm[S_UPRI], sm[S_WPRI] = prior_suprema(kc, sm[S_PCSUP], sm[S_PESUP])
    return BatchResult(np.ascontiguousarray(sm[:, :n_runs].T), rec, rec_len, int(record_every))


def disturbance_suprema(kc: np.ndarray, c_tilde_sq_sup, c_hat_sq_sup):
    """sup U~ and sup W from the suprema of C~^2 and C^^2 along the run.

    U~(t) = sqrt(C~^2 + G~^2) + beta(t) and W(t) = |C~| + beta(t), beta = U^ 2|sin(b/2)|
    + K_p |b| + K_d |b_rate| for roll-sensor biases b (U^ = sqrt(C^^2 + G^^2)). Without a
    roll bias beta is constant and these are the suprema exactly; with one, sup(a + b) <=
    sup a + sup b makes them upper bounds (still rigorous inputs to the bounds).
    """
    g_hat = kc[K_GHAT]
    g_til = kc[K_G] - g_hat
    beta = np.sqrt(c_hat_sq_sup + g_hat * g_hat) * kc[K_BANGLE] + kc[K_BCONST]
    return np.sqrt(c_tilde_sq_sup + g_til * g_til) + beta, np.sqrt(c_tilde_sq_sup) + beta


def prior_suprema(kc: np.ndarray, cmax_sup, ehat_sup):
    """A priori sup U~ and sup W from the suprema of the terms of :func:`apriori_terms`:
    U~ <= sqrt(cmax^2 + G~^2) + beta, W <= cmax + beta, beta <= sqrt(ehat^2 + G^^2) 2|sin(b/2)|
    + K_p |b| + K_d |b_rate| (sums of suprema bound the suprema of sums)."""
    g_hat = kc[K_GHAT]
    g_til = kc[K_G] - g_hat
    beta = np.sqrt(ehat_sup**2 + g_hat * g_hat) * kc[K_BANGLE] + kc[K_BCONST]
    return np.sqrt(cmax_sup**2 + g_til * g_til) + beta, cmax_sup + beta
