"""Fixed-step batched integrator.

All runs of a batch share the input series (on the half-step grid t_k = k h / 2, so that
every RK4 stage time is a grid point) and differ in a row of per-run parameters. The
kernel integrates each run with the classical fourth-order Runge-Kutta method, keeps only
running summaries (peaks, their times, integrals, disturbance suprema) and, for runs that
have a recording slot, the state every ``record_every`` steps. Memory is therefore
O(runs) for summaries plus O(recorded runs x recorded samples), never O(runs x steps).

The kernel calls the functions of :mod:`escooter_cli.model`, compiled with numba; there is
no second copy of the model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from . import model

# ----------------------------------------------------------------------------- compiled model

_jit = numba.njit(cache=True, nogil=True, fastmath=False)
yaw_rate = _jit(model.yaw_rate)
yaw_acceleration = _jit(model.yaw_acceleration)
centrifugal_torque = _jit(model.centrifugal_torque)
roll_acceleration = _jit(model.roll_acceleration)
pd_torque = _jit(model.pd_torque)
linearizing_torque = _jit(model.linearizing_torque)

# ----------------------------------------------------------------------------- layouts

#: Columns of the per-run parameter matrix.
PARAMS = (
    "mass", "com_height", "com_distance", "roll_inertia", "wheelbase", "gravity", "sign",
    "theta0", "theta_dot0",
    "law", "kp", "kd",
    "est_mass", "est_com_height", "est_com_distance", "est_roll_inertia", "est_wheelbase", "alpha",
    "speed_scale", "speed_bias", "steering_bias", "roll_bias", "roll_rate_bias",
    "settle_time", "fall_angle",
)
P = {name: i for i, name in enumerate(PARAMS)}
N_PARAMS = len(PARAMS)

#: Columns of the per-run summary matrix.
SUMMARY = (
    "fallen", "fall_time", "nonfinite", "end_time",
    "theta_max", "theta_max_time", "theta_dot_max", "theta_dot_max_time",
    "theta_max_all", "theta_dot_max_all",
    "tau_peak", "tau_sq_integral",
    "u_sup", "w_sup", "c_sup", "window_samples",
)
S = {name: i for i, name in enumerate(SUMMARY)}
N_SUMMARY = len(SUMMARY)

#: Signals recorded for runs with a recording slot.
RECORD = ("theta", "theta_dot", "tau", "c_true", "c_tilde", "u_eff")
R = {name: i for i, name in enumerate(RECORD)}
N_RECORD = len(RECORD)

LAW_PD, LAW_FL = 0.0, 1.0

# ----------------------------------------------------------------------------- kernel


@numba.njit(cache=True, nogil=True)
def run_constants(p):
    """Per-run constants from a parameter row (a tuple the stage function unpacks)."""
    m = p[0]; hh = p[1]; r = p[2]; inertia = p[3]; wb = p[4]; g = p[5]; sign = p[6]
    law = p[9]; kp = p[10]; kd = p[11]
    em = p[12]; eh = p[13]; er = p[14]; ewb = p[16]; alpha = p[17]
    vscale = p[18]; vbias = p[19]; tb = math.tan(p[20]); rbias = p[21]; rrbias = p[22]
    M = inertia + m * hh * hh
    G = m * g * hh
    Ghat = em * g * eh if law == LAW_FL else 0.0
    return (m, hh, r, wb, sign, M, G, law, kp, kd, em, eh, er, ewb, alpha,
            vscale, vbias, tb, rbias, rrbias, Ghat)


@numba.njit(cache=True, nogil=True)
def stage(v, vd, x, y, th, om, c):
    """Roll acceleration [rad/s^2], torque [N m], C and C^ [N m] for inputs (v, dv/dt, X, Y),
    state (theta, theta_dot) and per-run constants ``c`` from :func:`run_constants`.

    This is the closed loop's right-hand side, used by the batched kernel and by the
    solve_ivp reference alike.
    """
    (m, hh, r, wb, sign, M, G, law, kp, kd, em, eh, er, ewb, alpha,
     vscale, vbias, tb, rbias, rrbias, Ghat) = c
    tan_d = alpha * x
    dd = alpha * y / (1.0 + tan_d * tan_d)
    psid = yaw_rate(v, tan_d, wb)
    psidd = yaw_acceleration(v, vd, tan_d, dd, wb)
    sn = math.sin(th)
    cs = math.cos(th)
    c_true = centrifugal_torque(m, hh, r, psid, psidd, v, sn, sign)
    thm = th + rbias
    omm = om + rrbias
    if rbias == 0.0:
        snm, csm = sn, cs
    else:
        snm = math.sin(thm)
        csm = math.cos(thm)
    if law == LAW_FL:
        vm = vscale * v + vbias
        vdm = vscale * vd
        tan_m = (tan_d + tb) / (1.0 - tan_d * tb)
        psidm = yaw_rate(vm, tan_m, ewb)
        psiddm = yaw_acceleration(vm, vdm, tan_m, dd, ewb)
        c_hat = centrifugal_torque(em, eh, er, psidm, psiddm, vm, snm, sign)
        tau = pd_torque(thm, omm, kp, kd) + linearizing_torque(csm, snm, c_hat, Ghat)
    else:
        c_hat = 0.0
        tau = pd_torque(thm, omm, kp, kd)
    acc = roll_acceleration(cs, sn, tau, M, c_true, G)
    return acc, tau, c_true, c_hat


@numba.njit(cache=True, nogil=True)
def simulate_runs(h, n_steps, v_a, vd_a, x_a, y_a, params, rec_slot, rec_every, rec, rec_len, out):
    """Integrate every row of ``params``; write summaries to ``out`` and recordings to ``rec``.

    Parameters
    ----------
    h : step [s]; n_steps : number of steps
    v_a, vd_a, x_a, y_a : input series on the half-step grid, length 2 n_steps + 1
    params : (n_runs, N_PARAMS) per-run parameters (columns ``PARAMS``)
    rec_slot : (n_runs,) recording slot of each run or -1
    rec_every : record every this many steps
    rec : (n_slots, n_steps // rec_every + 1, N_RECORD) recordings; rec_len : (n_slots,) filled rows
    out : (n_runs, N_SUMMARY) summaries (columns ``SUMMARY``)
    """
    n_runs = params.shape[0]
    for i in range(n_runs):
        p = params[i]
        c = run_constants(p)
        kp = c[8]; kd = c[9]; rbias = c[18]; rrbias = c[19]; Ghat = c[20]; G = c[6]
        th = p[7]; om = p[8]
        settle = p[23]; fall = p[24]
        g_tilde = G - Ghat
        bias_const = kp * abs(rbias) + kd * abs(rrbias)
        bias_angle = 2.0 * abs(math.sin(0.5 * rbias))
        n_settle = int(math.ceil(settle / h - 1e-9))
        slot = rec_slot[i]

        fallen = 0.0; fall_time = np.nan; nonfinite = 0.0
        th_max = 0.0; t_th_max = np.nan; om_max = 0.0; t_om_max = np.nan
        th_all = 0.0; om_all = 0.0
        tau_peak = 0.0; tau_sq = 0.0
        u_sup = 0.0; w_sup = 0.0; c_sup = 0.0; n_window = 0.0
        end_time = 0.0
        nrec = 0
        hh2 = 0.5 * h
        for n in range(n_steps + 1):
            k = 2 * n
            t = n * h
            a1, tau, c_true, c_hat = stage(v_a[k], vd_a[k], x_a[k], y_a[k], th, om, c)
            # ---- summaries at the step point
            if not (math.isfinite(th) and math.isfinite(om) and math.isfinite(a1)):
                nonfinite = 1.0
                fallen = 1.0
                fall_time = t
                break
            ath = abs(th)
            aom = abs(om)
            if ath > fall:
                fallen = 1.0
                fall_time = t
                break
            end_time = t
            c_tilde = c_true - c_hat
            u_hat = math.sqrt(c_hat * c_hat + Ghat * Ghat)
            beta = u_hat * bias_angle + bias_const
            u_eff = math.sqrt(c_tilde * c_tilde + g_tilde * g_tilde) + beta
            w = abs(c_tilde) + beta
            if u_eff > u_sup:
                u_sup = u_eff
            if w > w_sup:
                w_sup = w
            if abs(c_true) > c_sup:
                c_sup = abs(c_true)
            if ath > th_all:
                th_all = ath
            if aom > om_all:
                om_all = aom
            if n >= n_settle:
                n_window += 1.0
                if ath > th_max or n == n_settle:
                    th_max = ath
                    t_th_max = t
                if aom > om_max or n == n_settle:
                    om_max = aom
                    t_om_max = t
            atau = abs(tau)
            if atau > tau_peak:
                tau_peak = atau
            if n < n_steps:
                tau_sq += tau * tau * h
            if slot >= 0 and n % rec_every == 0:
                row = rec[slot, nrec]
                row[0] = th; row[1] = om; row[2] = tau
                row[3] = c_true; row[4] = c_tilde; row[5] = u_eff
                nrec += 1
            if n == n_steps:
                break
            # ---- RK4 step
            th2 = th + hh2 * om
            om2 = om + hh2 * a1
            a2 = stage(v_a[k + 1], vd_a[k + 1], x_a[k + 1], y_a[k + 1], th2, om2, c)[0]
            th3 = th + hh2 * om2
            om3 = om + hh2 * a2
            a3 = stage(v_a[k + 1], vd_a[k + 1], x_a[k + 1], y_a[k + 1], th3, om3, c)[0]
            th4 = th + h * om3
            om4 = om + h * a3
            a4 = stage(v_a[k + 2], vd_a[k + 2], x_a[k + 2], y_a[k + 2], th4, om4, c)[0]
            th = th + h / 6.0 * (om + 2.0 * om2 + 2.0 * om3 + om4)
            om = om + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        o = out[i]
        o[0] = fallen; o[1] = fall_time; o[2] = nonfinite; o[3] = end_time
        o[4] = th_max; o[5] = t_th_max; o[6] = om_max; o[7] = t_om_max
        o[8] = th_all; o[9] = om_all
        o[10] = tau_peak; o[11] = tau_sq
        o[12] = u_sup; o[13] = w_sup; o[14] = c_sup; o[15] = n_window
        if slot >= 0:
            rec_len[slot] = nrec


@numba.njit(cache=True, nogil=True)
def apriori_suprema(n_steps, v_a, vd_a, x_a, y_a, params, out):
    """Suprema of the disturbance over the run with |sin theta| <= 1: no simulation needed.

    C = c1 + c2 sin(theta) is affine in sin(theta) (likewise C^ in sin(theta^)), so with
    |sin theta - sin theta^| <= 2 |sin(b/2)| for a roll bias b,
    |C - C^| <= |c1 - c1^| + |c2 - c2^| + |c2^| 2 |sin(b/2)|.  Writes, per run, the
    suprema of U_eff and of W (see :mod:`escooter_cli.bounds`) to out[:, 0] and out[:, 1].
    """
    n_runs = params.shape[0]
    for i in range(n_runs):
        (m, hh, r, wb, sign, M, G, law, kp, kd, em, eh, er, ewb, alpha,
         vscale, vbias, tb, rbias, rrbias, Ghat) = run_constants(params[i])
        g_tilde = G - Ghat
        bias_angle = 2.0 * abs(math.sin(0.5 * rbias))
        bias_const = kp * abs(rbias) + kd * abs(rrbias)
        u_sup = 0.0
        w_sup = 0.0
        for n in range(n_steps + 1):
            k = 2 * n
            v = v_a[k]
            vd = vd_a[k]
            tan_d = alpha * x_a[k]
            dd = alpha * y_a[k] / (1.0 + tan_d * tan_d)
            psid = yaw_rate(v, tan_d, wb)
            psidd = yaw_acceleration(v, vd, tan_d, dd, wb)
            c1 = centrifugal_torque(m, hh, r, psid, psidd, v, 0.0, sign)
            c2 = centrifugal_torque(m, hh, r, psid, psidd, v, 1.0, sign) - c1
            if law == LAW_FL:
                vm = vscale * v + vbias
                vdm = vscale * vd
                tan_m = (tan_d + tb) / (1.0 - tan_d * tb)
                psidm = yaw_rate(vm, tan_m, ewb)
                psiddm = yaw_acceleration(vm, vdm, tan_m, dd, ewb)
                e1 = centrifugal_torque(em, eh, er, psidm, psiddm, vm, 0.0, sign)
                e2 = centrifugal_torque(em, eh, er, psidm, psiddm, vm, 1.0, sign) - e1
            else:
                e1 = 0.0
                e2 = 0.0
            cmax = abs(c1 - e1) + abs(c2 - e2) + abs(e2) * bias_angle
            uhat = math.sqrt((abs(e1) + abs(e2)) ** 2 + Ghat * Ghat)
            beta = uhat * bias_angle + bias_const
            u = math.sqrt(cmax * cmax + g_tilde * g_tilde) + beta
            w = cmax + beta
            if u > u_sup:
                u_sup = u
            if w > w_sup:
                w_sup = w
        out[i, 0] = u_sup
        out[i, 1] = w_sup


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


def run_batch(grid: InputGrid, params: np.ndarray, record_slot: np.ndarray | None = None,
              record_every: int = 1) -> BatchResult:
    """Integrate a batch of runs sharing one input grid.

    Parameters
    ----------
    grid : InputGrid
    params : (n_runs, N_PARAMS) float array, columns :data:`PARAMS`
    record_slot : (n_runs,) int array, slot index for runs whose time series is kept, else -1
    record_every : keep every this many steps
    """
    params = np.ascontiguousarray(params, dtype=np.float64)
    n_runs = params.shape[0]
    if record_slot is None:
        record_slot = np.full(n_runs, -1, dtype=np.int64)
    record_slot = np.ascontiguousarray(record_slot, dtype=np.int64)
    n_slots = int(record_slot.max()) + 1 if n_runs and record_slot.max() >= 0 else 0
    n_rec = grid.n_steps // record_every + 1
    rec = np.zeros((n_slots, n_rec if n_slots else 0, N_RECORD))
    rec_len = np.zeros(n_slots, dtype=np.int64)
    out = np.empty((n_runs, N_SUMMARY))
    simulate_runs(grid.h, grid.n_steps, grid.v, grid.v_dot, grid.x, grid.y, params,
                  record_slot, int(record_every), rec, rec_len, out)
    return BatchResult(out, rec, rec_len, int(record_every))


def apriori(grid: InputGrid, params: np.ndarray) -> np.ndarray:
    """(n_runs, 2) a priori suprema of U_eff and W for each parameter row."""
    params = np.ascontiguousarray(params, dtype=np.float64)
    out = np.empty((params.shape[0], 2))
    apriori_suprema(grid.n_steps, grid.v, grid.v_dot, grid.x, grid.y, params, out)
    return out
