"""Can the fixed-step integrator be trusted with a scenario? The step check.

The engine integrates every run with the classical fourth-order Runge-Kutta method at the
scenario's ``time_step`` h. On the linear system x' = A x, one RK4 step multiplies each
eigen-component by the stability function

.. math:: R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24, \\qquad z = \\lambda h,

so a decaying mode (Re lambda <= 0) stays bounded only where |R(lambda h)| <= 1. On the
negative real axis that is -2.7853 <= lambda h <= 0 (the real root of x^3 + 4 x^2 + 12 x
+ 24, where R returns to 1), on the imaginary axis |lambda h| <= 2 sqrt 2; for damped complex
poles the limit drops to 2.62 (least near 123 degrees from the positive real axis, damping
ratio 0.54). Beyond the limit the numerical solution
grows without bound although the exact one decays: the run then "falls" or turns
non-finite for numerical reasons alone. Well inside the limit the step is still
inaccurate from |lambda h| ~ 1 on: R(-1) = 0.375 against e^-1 = 0.368.

Which eigenvalues? Those of the linearisation, about the upright, of the system the
integrator actually sees (the centrifugal term C is an input here; its dependence on
theta, m h^2 psi_dot^2 sin theta, is a few per cent of G in practice and left out):

* continuous-time control: the closed roll loop M s^2 + K_d s + K_eff, K_eff = K_p - G + G^
  for FL-PD and K_p - G for PD; with an actuator lag (time constant T) the loop gains a
  state, T M s^3 + M s^2 + (K_d - G T) s + K_eff = 0;
* sampled-data control (``control_rate_hz``) and delayed control (``delay``, updated every
  step): between updates the command is held, so RK4 integrates the open-loop plant,
  poles +-sqrt(G/M), and the lag's own pole -1/T; the same holds for continuous control
  while the torque is at its limit;
* the lean reference filter (critically damped, omega = 2 pi ``reference_bandwidth_hz``),
  a double pole at -omega, driven by the inputs only;
* the momentum wheel's speed, which integrates the motor torque (pole 0).

A growing mode (Re lambda > 0) grows in the exact solution too: there the question is
accuracy alone, and |lambda h| >= 1 gives the accuracy warning.

:func:`check_step` does this for parameter rows of the engine (one per run, vectorised over
Monte Carlo and sweep rows); :func:`largest_stable_step` gives the step up to which every
decaying mode stays inside RK4's stability region. A sampled-data loop also has its own
stability at the control rate, which is physics, not numerics: :func:`discrete_loops`
gives the discrete closed-loop poles of the zero-order-hold loop with the delay as extra
states.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from . import engine
from .engine import P

#: |lambda h| from which the step is flagged as inaccurate (RK4's local error ~ z^5 / 120)
ACCURACY_LIMIT = 1.0
#: |R(lambda h)| above 1 + this is unstable (R(0) = 1 exactly; round-off stays far below)
STABILITY_TOL = 1e-12
#: the real-axis limit of RK4's stability region: the real root of x^3 + 4 x^2 + 12 x + 24
#: (where R(-x) returns to 1); kept as a documented number, checked by the test suite
REAL_AXIS_LIMIT = 2.785293563405282
#: the imaginary-axis limit: |R(i y)|^2 = 1 - y^6/72 + y^8/576 = 1 at y = 2 sqrt 2
IMAG_AXIS_LIMIT = 2.0 * np.sqrt(2.0)

#: what each column of :attr:`StepCheck.eigenvalues` is (the mode's origin)
SLOTS = ("roll loop", "roll loop", "roll loop", "open-loop plant", "open-loop plant", "actuator lag",
         "lean reference filter", "lean reference filter", "momentum wheel")
N_SLOTS = len(SLOTS)


def rk4_amplification(z):
    """RK4's stability function R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24 (Horner form).

    Parameters
    ----------
    z : complex or array, lambda h [1]
    """
    z = np.asarray(z)
    return 1.0 + z * (1.0 + z / 2.0 * (1.0 + z / 3.0 * (1.0 + z / 4.0)))


def stability_radius(direction) -> np.ndarray:
    """r* such that |R(r d)| <= 1 for 0 <= r <= r* along the unit direction d, Re d <= 0.

    In the closed left half-plane every ray from the origin meets RK4's stability region
    in one interval [0, r*] (the test suite checks this on a fine grid of directions), so
    bisection on |R| - 1 is exact up to the last bit; 2.7853 on the negative real axis,
    2 sqrt 2 on the imaginary axis. Directions with Re d > 0 (growing modes) give inf.

    Parameters
    ----------
    direction : complex array, |d| = 1
    """
    d = np.asarray(direction, dtype=complex)
    lo = np.zeros(d.shape)
    hi = np.full(d.shape, 4.0)  # |R(4 d)| > 1 for every d with Re d <= 0
    for _ in range(64):
        mid = 0.5 * (lo + hi)
        ok = np.abs(rk4_amplification(mid * d)) <= 1.0 + STABILITY_TOL
        lo = np.where(ok, mid, lo)
        hi = np.where(ok, hi, mid)
    # a growing mode (beyond round-off of the imaginary axis) has no stability limit
    return np.where(d.real > 1e-12, np.inf, lo)


def _quadratic_roots(a, b, c):
    """Roots of a s^2 + b s + c (arrays, a > 0, b >= 0) without cancellation: for real roots
    q = -(b + sqrt(b^2 - 4ac)) / 2 gives s1 = q / a and s2 = c / q (Numerical Recipes 5.6)."""
    a, b, c = (np.asarray(x, float) for x in (a, b, c))
    disc = b * b - 4.0 * a * c
    real = disc >= 0
    sq = np.sqrt(np.where(real, disc, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        q = -0.5 * (b + sq)
        r1 = np.where(real, q / a, -b / (2.0 * a))
        r2 = np.where(real, np.where(q != 0, c / q, 0.0), -b / (2.0 * a))
    im = np.sqrt(np.where(real, 0.0, -disc)) / (2.0 * a)
    return r1 + 1j * im, r2 - 1j * im


def modes(params: np.ndarray) -> np.ndarray:
    """Eigenvalues [1/s] of the linearised system the integrator sees, per run.

    Parameters
    ----------
    params : (n, engine.N_PARAMS) engine parameter rows

    Returns
    -------
    (n, N_SLOTS) complex, nan where a mode is absent (see :func:`present_modes`); column k
    is a mode of ``SLOTS[k]``
    """
    return _modes(params)[0]


def present_modes(params: np.ndarray) -> np.ndarray:
    """(n, N_SLOTS) bool: the modes the run has (whether or not they could be computed)."""
    return _modes(params)[1]


def _modes(params):
    p = np.atleast_2d(np.asarray(params, dtype=float))
    n = p.shape[0]
    col = lambda name: p[:, P[name]]  # noqa: E731
    M, G, g_hat = engine.loop_constants(p)
    kp, kd = col("kp"), col("kd")
    k_eff = kp - G + g_hat
    act = col("actuator")
    sampled = col("update_steps") > 0
    lag = act == engine.ACT_LAG
    T = col("lag_time_constant")
    limited = ((act == engine.ACT_SATURATED) | ((act == engine.ACT_LAG) & np.isfinite(col("torque_max")))
               | ((act == engine.ACT_WHEEL) & (np.isfinite(col("torque_max")) | np.isfinite(col("wheel_speed_max")))))
    out = np.full((n, N_SLOTS), np.nan + 0j)
    with np.errstate(all="ignore"):
        # the closed roll loop (continuous-time control)
        cont = ~sampled & ~lag
        s1, s2 = _quadratic_roots(M, kd, k_eff)
        out[:, 0] = np.where(cont, s1, out[:, 0])
        out[:, 1] = np.where(cont, s2, out[:, 1])
        cl = np.nonzero(~sampled & lag)[0]
        if cl.size:
            # state (theta, theta_dot, lag torque): M theta'' = tau_a + G theta,
            # T tau_a' = -(K_p + G^) theta - K_d theta' - tau_a
            J = np.zeros((cl.size, 3, 3))
            J[:, 0, 1] = 1.0
            J[:, 1, 0] = G[cl] / M[cl]
            J[:, 1, 2] = 1.0 / M[cl]
            J[:, 2, 0] = -(kp[cl] + g_hat[cl]) / T[cl]
            J[:, 2, 1] = -kd[cl] / T[cl]
            J[:, 2, 2] = -1.0 / T[cl]
            ok = np.all(np.isfinite(J), axis=(1, 2))
            ev = np.full((cl.size, 3), np.nan + 0j)
            if ok.any():
                ev[ok] = np.linalg.eigvals(J[ok])
            out[cl, 0:3] = ev
        # the plant with the torque held (between control updates, or at the torque limit)
        opn = sampled | limited
        root = np.sqrt((G / M).astype(complex))
        out[:, 3] = np.where(opn, -root, out[:, 3])
        out[:, 4] = np.where(opn, root, out[:, 4])
        out[:, 5] = np.where(lag & opn, -1.0 / T, out[:, 5])
        lean = col("lean") > 0
        w = col("reference_omega")
        out[:, 6] = np.where(lean, -w, out[:, 6])
        out[:, 7] = np.where(lean, -w, out[:, 7])
        out[:, 8] = np.where(act == engine.ACT_WHEEL, 0.0, out[:, 8])
    present = np.zeros((n, N_SLOTS), bool)
    present[:, 0:2] = ~sampled[:, None]
    present[:, 2] = ~sampled & lag
    present[:, 3:5] = (sampled | limited)[:, None]
    present[:, 5] = lag & (sampled | limited)
    present[:, 6:8] = lean[:, None]
    present[:, 8] = act == engine.ACT_WHEEL
    return out, present


def roll_loop_stable(params: np.ndarray) -> np.ndarray:
    """The upright of the continuous-time closed loop is stable (every roll-loop mode has
    Re < 0): K_eff > 0 for an ideal actuator, Routh-Hurwitz of the cubic with a lag. For
    sampled-data control see :func:`discrete_loops`."""
    ev, present = _modes(params)
    ev, present = ev[:, 0:3], present[:, 0:3]
    return np.all(~present | (ev.real < 0), axis=1) & present.any(axis=1)


@dataclass(frozen=True)
class StepCheck:
    """Result of :func:`check_step` for n runs.

    Attributes
    ----------
    h : the time step [s]
    eigenvalues : (n, N_SLOTS) complex [1/s], nan where absent (see :data:`SLOTS`)
    lambda_h : (n,) largest |lambda h| over the modes [1]
    amplification : (n,) largest |R(lambda h)| over the decaying modes [1]
    worst : (n,) column of the mode deciding the verdict (largest |R| if unstable, else
        largest |lambda h|)
    stable : (n,) every decaying mode inside RK4's stability region
    accurate : (n,) lambda_h below :data:`ACCURACY_LIMIT`
    """

    h: float
    eigenvalues: np.ndarray
    lambda_h: np.ndarray
    amplification: np.ndarray
    worst: np.ndarray
    stable: np.ndarray
    accurate: np.ndarray

    @property
    def trusted(self) -> np.ndarray:
        """(n,) stable and accurate."""
        return self.stable & self.accurate

    def pole(self, i: int) -> complex:
        """The deciding eigenvalue of run i [1/s]."""
        return complex(self.eigenvalues[i, self.worst[i]])

    def largest_stable_step(self, rows=None) -> np.ndarray:
        """:func:`largest_stable_step` of the given runs (all by default) [s]."""
        ev = self.eigenvalues if rows is None else self.eigenvalues[rows]
        return largest_stable_step(ev)

    def accurate_step(self, rows=None) -> np.ndarray:
        """The step [s] below which every mode has |lambda h| < ACCURACY_LIMIT."""
        ev = self.eigenvalues if rows is None else self.eigenvalues[rows]
        with np.errstate(divide="ignore", invalid="ignore"):
            return ACCURACY_LIMIT / np.nanmax(np.where(np.isfinite(ev), np.abs(ev), 0.0), axis=1)


def largest_stable_step(eigenvalues) -> np.ndarray:
    """The largest step [s] for which every decaying mode of a run (Re lambda <= 0,
    lambda != 0) has |R(lambda h)| <= 1; inf when there is none.

    Parameters
    ----------
    eigenvalues : (n, k) complex [1/s], nan where absent
    """
    ev = np.atleast_2d(np.asarray(eigenvalues, dtype=complex))
    mag = np.abs(ev)
    decaying = np.isfinite(ev) & (ev.real <= 1e-12 * mag) & (mag > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = np.where(decaying, ev / np.where(mag > 0, mag, 1.0), -1.0)
        h = np.where(decaying, stability_radius(d) / np.where(decaying, mag, 1.0), np.inf)
    return np.min(h, axis=1)


def check_step(params: np.ndarray, h: float) -> StepCheck:
    """RK4's stability and accuracy at step h [s] for engine parameter rows (n, N_PARAMS).

    One step check for every caller: simulate, Monte Carlo and sweeps refuse runs that are
    not :attr:`StepCheck.stable` and flag the inaccurate ones; a step chooser can use
    :func:`largest_stable_step` and :meth:`StepCheck.accurate_step`.
    """
    ev = modes(params)
    present = np.isfinite(ev)  # a mode that could not be computed is refused before (model checks)
    z = ev * h
    decaying = present & (ev.real <= 1e-12 * np.abs(ev))
    amp = np.where(decaying, np.abs(rk4_amplification(np.where(present, z, 0.0))), 0.0)
    lam_h = np.where(present, np.abs(z), 0.0)
    unstable = amp > 1.0 + STABILITY_TOL
    worst = np.where(unstable.any(axis=1), np.argmax(amp, axis=1), np.argmax(lam_h, axis=1))
    big = lam_h.max(axis=1) if ev.shape[0] else np.zeros(0)
    return StepCheck(float(h), ev, big, amp.max(axis=1) if ev.shape[0] else np.zeros(0), worst,
                     ~unstable.any(axis=1), big < ACCURACY_LIMIT)


def mode_name(params_row: np.ndarray, slot: int) -> str:
    """What the mode in column ``slot`` of a run is, in words."""
    row = np.asarray(params_row, float)
    kind = SLOTS[slot]
    sampled = row[P["update_steps"]] > 0
    lag = row[P["actuator"]] == engine.ACT_LAG
    if kind == "roll loop":
        return ("the closed roll loop with the actuator lag (T M s^3 + M s^2 + (K_d - G T) s + K_eff)" if lag
                else "the closed roll loop (M s^2 + K_d s + K_eff)")
    if kind == "open-loop plant":
        return ("the open-loop plant between control updates (+-sqrt(G/M))" if sampled
                else "the open-loop plant at the torque limit (+-sqrt(G/M))")
    if kind == "actuator lag":
        return "the actuator lag (-1/time_constant)"
    if kind == "lean reference filter":
        return "the lean reference filter (-2 pi reference_bandwidth_hz)"
    return "the momentum wheel's speed"


def describe(check: StepCheck, i: int, params_row: np.ndarray) -> str:
    """The deciding pole of run i in words: value, origin, lambda h and |R(lambda h)|."""
    lam = check.pole(i)
    z = lam * check.h
    val = f"{lam.real:.5g}" + (f"{lam.imag:+.4g}j" if abs(lam.imag) > 1e-12 * abs(lam) else "")
    return (f"the pole {val} 1/s of {mode_name(params_row, int(check.worst[i]))} (|lambda h| = {abs(z):.4g}, "
            f"|R(lambda h)| = {abs(complex(rk4_amplification(z))):.4g})")


# ----------------------------------------------------------------------------- sampled-data loops


@dataclass(frozen=True)
class DiscreteLoop:
    """The sampled-data roll loop of one run at its control rate.

    Attributes
    ----------
    period : control period N h [s]; delay : measurement delay d h [s]
    poles : discrete closed-loop poles (eigenvalues of the one-period map), largest
        modulus first; empty when not computed
    spectral_radius : largest |pole| (nan when not computed)
    stable : spectral radius < 1 (None when not computed)
    note : why the poles were not computed ('' otherwise)
    """

    period: float
    delay: float
    poles: np.ndarray
    spectral_radius: float
    stable: bool | None
    note: str = ""

    def poles_text(self, most: int = 4) -> str:
        """The poles of largest modulus as text, 'z1; z2; ...'."""
        if not self.poles.size:
            return self.note
        parts = [f"{z.real:.6g}{z.imag:+.4g}j" if abs(z.imag) > 1e-12 else f"{z.real:.6g}" for z in self.poles[:most]]
        more = self.poles.size - most
        return "; ".join(parts) + (f" (+{more} more)" if more > 0 else "")


#: largest dimension of the discrete closed loop (plant states + delayed commands) computed
MAX_DISCRETE_DIM = 1000


def _zoh(A: np.ndarray, B: np.ndarray, t: float):
    """Phi = e^{A t} and Gamma = int_0^t e^{A s} ds B of (n, k, k) and (n, k) arrays, via the
    exponential of the block matrix [[A, B], [0, 0]] t (Van Loan)."""
    n, k = A.shape[0], A.shape[1]
    big = np.zeros((n, k + 1, k + 1))
    big[:, :k, :k] = A * t
    big[:, :k, k] = B * t
    E = scipy.linalg.expm(big)
    return E[:, :k, :k], E[:, :k, k]


def discrete_loops(params: np.ndarray, h: float) -> list[DiscreteLoop | None]:
    """The discrete closed-loop poles of every sampled-data run (None for continuous control).

    The command is computed every N steps (``update_steps``) from the state d steps
    earlier (``delay_steps``) and held (zero-order hold); with d = q N + r (0 <= r < N) and
    sampling instants s_k = k N h - d h, the plant's linearisation x' = A x + B u gives over
    one control period

        x(s_{k+1}) = Phi x(s_k) + Gamma_a u_{k-q-1} + Gamma_b u_{k-q},   u_k = -K x(s_k),

    Phi = e^{A N h}, Gamma_b = int_0^{(N-r) h} e^{As} ds B, Gamma_a = e^{A (N-r) h}
    int_0^{r h} e^{As} ds B; the past commands are extra states. The plant is (theta,
    theta_dot) with M theta'' = tau + G theta (plus the lag torque for an actuator lag), K =
    (K_p + G^, K_d). The momentum wheel's speed (a pole at 1) and the lean reference
    (driven by the inputs) are not part of the loop.
    """
    p = np.atleast_2d(np.asarray(params, dtype=float))
    out: list[DiscreteLoop | None] = [None] * p.shape[0]
    N = np.round(p[:, P["update_steps"]]).astype(int)
    d = np.round(p[:, P["delay_steps"]]).astype(int)
    lag = p[:, P["actuator"]] == engine.ACT_LAG
    M, G, g_hat = engine.loop_constants(p)
    kp, kd, T = p[:, P["kp"]], p[:, P["kd"]], p[:, P["lag_time_constant"]]
    for key in sorted({(int(a), int(b), bool(c)) for a, b, c in zip(N, d, lag) if a > 0}):
        n_upd, n_del, has_lag = key
        idx = np.nonzero((N == n_upd) & (d == n_del) & (lag == has_lag))[0]
        q, r = divmod(n_del, n_upd)
        m = q + 1 if r > 0 else q          # stored past commands u_{k-1} .. u_{k-m}
        k = 3 if has_lag else 2
        dim = k + m
        if dim > MAX_DISCRETE_DIM:
            for i in idx:
                out[i] = DiscreteLoop(n_upd * h, n_del * h, np.zeros(0, complex), np.nan, None,
                                      f"not computed: the delay spans {q} control periods ({dim} states)")
            continue
        A = np.zeros((idx.size, k, k))
        B = np.zeros((idx.size, k))
        A[:, 0, 1] = 1.0
        A[:, 1, 0] = G[idx] / M[idx]
        if has_lag:
            A[:, 1, 2] = 1.0 / M[idx]
            A[:, 2, 2] = -1.0 / T[idx]
            B[:, 2] = 1.0 / T[idx]
        else:
            B[:, 1] = 1.0 / M[idx]
        Kg = np.zeros((idx.size, k))
        Kg[:, 0] = kp[idx] + g_hat[idx]
        Kg[:, 1] = kd[idx]
        ok = np.all(np.isfinite(A), axis=(1, 2)) & np.all(np.isfinite(B), axis=1)
        Phi = np.full((idx.size, k, k), np.nan)
        Gb = np.full((idx.size, k), np.nan)
        Ga = np.zeros((idx.size, k))
        if ok.any():
            Phi_all, _ = _zoh(A[ok], B[ok], n_upd * h)
            Phi_b, Gb_ok = _zoh(A[ok], B[ok], (n_upd - r) * h)
            Phi[ok] = Phi_all
            Gb[ok] = Gb_ok
            if r > 0:
                _, Gr = _zoh(A[ok], B[ok], r * h)
                Ga[ok] = np.einsum("nij,nj->ni", Phi_b, Gr)
        F = np.zeros((idx.size, dim, dim))
        F[:, :k, :k] = Phi
        # u_{k-q}: the newest command when q = 0 (feeds back at once), else a stored one
        if q == 0:
            F[:, :k, :k] -= np.einsum("ni,nj->nij", Gb, Kg)
        else:
            F[:, :k, k + q - 1] += Gb
        if r > 0:
            F[:, :k, k + q] += Ga
        if m > 0:
            F[:, k, :k] = -Kg                               # u_k = -K x(s_k), stored as u_{(k+1)-1}
            for j in range(1, m):
                F[:, k + j, k + j - 1] = 1.0                # shift the command history
        fin = np.all(np.isfinite(F), axis=(1, 2))
        ev = np.full((idx.size, dim), np.nan + 0j)
        if fin.any():
            ev[fin] = np.linalg.eigvals(F[fin])
        for row, i in enumerate(idx):
            if not fin[row]:
                out[i] = DiscreteLoop(n_upd * h, n_del * h, np.zeros(0, complex), np.nan, None,
                                      "not computed: the loop's matrices are not finite")
                continue
            z = ev[row]
            z = z[np.argsort(-np.abs(z), kind="stable")]
            rho = float(np.abs(z[0]))
            out[i] = DiscreteLoop(n_upd * h, n_del * h, z, rho, bool(rho < 1.0))
    return out
