"""Stability margins of the linearised roll loop, opened at the actuator input.

A designer asks how far the loop is from instability: by how much the loop gain may fall
or rise (a motor's torque constant, a wrong mass), how much phase it may lose and how
much extra delay it tolerates. The loop is linearised about the upright in straight
running (C = 0), as :mod:`escooter_cli.stepcheck` does, and broken at the torque command
(the actuator input):

* the plant M theta'' = tau + G theta (poles +-sqrt(G/M): one in the right half-plane),
  with the actuator lag T tau' = u - tau where there is one (a saturated actuator or a
  momentum wheel below its limits passes the command on: the frame receives it whole);
* the controller's return y = K x with K = (K_p + G^, K_d): PD (G^ = 0) and FL-PD, whose
  cancellation -G^ sin theta linearises to -G^ theta and so adds G^ to the proportional
  gain; the loop closes as u = -y. Broken at the actuator input the cancellation is inside
  the loop, so the open loop keeps the plant's unstable pole for both laws;
* continuous-time control: L(s) = K (s I - A)^-1 B = (K_d s + K_p + G^) / ((M s^2 - G)(T s + 1));
* sampled-data control (``control_rate_hz``, or a delay, which the engine implements as an
  update every integration step): the command is held over each period T_s (zero-order
  hold) and computed from measurements D old. With D = q T_s + r (0 <= r < T_s),
  x_{k+1} = Phi x_k + Gamma_a u_{k-q-1} + Gamma_b u_{k-q} (as
  :func:`escooter_cli.stepcheck.discrete_loops`), so
  L(z) = z^-q K (z I - Phi)^-1 (Gamma_b + Gamma_a z^-1).

The margins follow from the Nyquist criterion. With P open-loop poles in the right
half-plane (outside the unit circle for a sampled loop) the closed loop with the loop gain
scaled by k > 0 is stable iff the Nyquist curve of L encircles -1/k counter-clockwise P
times. Because the plant is unstable, k is bounded below as well as (with a lag, sampling
or delay) above: the loop stays stable for k in (k_low, k_high), k_low < 1 < k_high, and
both bounds are reported (``gain_margin_low_db`` = 20 log10 k_low <= 0, the gain reduction
the loop tolerates; ``gain_margin_high_db`` = 20 log10 k_high >= 0, inf when none). The
phase margin is 180 deg + arg L at the gain crossover |L| = 1 (the crossover with the
smallest |margin| when there are several); the delay margin is the smallest extra sensing
delay that destabilises the loop: min over the crossovers of PM_i / omega_i for a
continuous loop (exact: a delay turns the curve by omega tau and leaves |L| alone), and
for a sampled loop the exact extra delay at which the lifted closed loop's spectral
radius reaches 1 (a delay that is not a whole number of periods changes the hold's
discretisation, so PM / omega_c is only close to it there).

Plain numpy and scipy (scipy.linalg.expm for the hold, :func:`ss2tf` for the transfer
function: scipy.signal.ss2tf's computation, without the half second that importing
scipy.signal adds to every command; scipy.optimize.brentq to refine crossings found on a frequency grid).
python-control's ``stability_margins`` gives one gain margin per loop (the crossing
nearest to -1), no delay margin and no hold with a fractional delay, so it is not used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.optimize

from . import engine
from .engine import P

#: a pole within this relative distance of the stability boundary counts as on it
BOUNDARY_TOL = 1e-9
#: grid points per decade of frequency on the logarithmic part of the grid
POINTS_PER_DECADE = 120
#: the frequency grid spans the loop's characteristic frequencies by this factor each way
SPAN = 1e4
#: most control periods a sampled loop's delay may span (its lifted loop has as many states)
MAX_DELAY_PERIODS = 500


@dataclass(frozen=True)
class RollLoop:
    """The linearised roll loop of one controller, opened at the actuator input.

    Attributes
    ----------
    A : (k, k) state matrix of the plant and actuator, x = (theta, theta_dot[, tau]) [SI]
    B : (k,) input vector of the torque command [per N m]
    K : (k,) the controller's return y = K x [N m per state unit]
    period : control period T_s [s]; 0 for continuous-time control
    delay : sensing delay D [s] (sampled loops only)
    """

    A: np.ndarray
    B: np.ndarray
    K: np.ndarray
    period: float = 0.0
    delay: float = 0.0

    @property
    def sampled(self) -> bool:
        return self.period > 0.0


@dataclass(frozen=True)
class Margins:
    """Stability margins of one :class:`RollLoop`.

    Attributes
    ----------
    stable : the closed loop at the nominal gain is stable (None: not computed, see note)
    unstable_poles : open-loop poles in the right half-plane (outside the unit circle)
    gain_low, gain_high : the loop is stable for gain factors k in (gain_low, gain_high)
        [1]; gain_high is inf when no upper bound exists; nan when not stable
    phase_crossover_low, phase_crossover_high : frequency [rad/s] at which the Nyquist
        curve passes through -1/gain_low and -1/gain_high (nan where no bound)
    phase_margin : [deg], at the gain crossover ``crossover`` [rad/s]
    delay_margin : the smallest extra sensing delay that destabilises the loop [s]
    stable_range : the gain factors for which the loop is stable, as intervals (when the
        nominal gain is not among them, where it could be)
    note : what was not computed, and why ('' otherwise)
    """

    stable: bool | None
    unstable_poles: int = 0
    gain_low: float = math.nan
    gain_high: float = math.nan
    phase_crossover_low: float = math.nan
    phase_crossover_high: float = math.nan
    phase_margin: float = math.nan
    crossover: float = math.nan
    delay_margin: float = math.nan
    stable_range: tuple = ()
    note: str = ""

    @property
    def gain_margin_low_db(self) -> float:
        """20 log10 gain_low [dB] (<= 0: the gain reduction the loop tolerates)."""
        return _db(self.gain_low)

    @property
    def gain_margin_high_db(self) -> float:
        """20 log10 gain_high [dB] (>= 0; inf when the gain may rise without bound)."""
        return _db(self.gain_high)


def _db(k: float) -> float:
    if not math.isfinite(k) and not math.isnan(k):
        return math.inf
    if k == 0.0:
        return -math.inf
    return 20.0 * math.log10(k) if k > 0 else math.nan


# ----------------------------------------------------------------------------- the loop


def roll_loop(row: np.ndarray, h: float) -> RollLoop:
    """The :class:`RollLoop` of one engine parameter row (as the engine runs it) at step h [s]."""
    row = np.asarray(row, float)
    M, G, g_hat = (float(x[0]) for x in engine.loop_constants(row[None, :]))
    kp, kd = float(row[P["kp"]]), float(row[P["kd"]])
    lag = row[P["actuator"]] == engine.ACT_LAG
    if lag:
        T = float(row[P["lag_time_constant"]])
        A = np.array([[0.0, 1.0, 0.0], [G / M, 0.0, 1.0 / M], [0.0, 0.0, -1.0 / T]])
        B = np.array([0.0, 0.0, 1.0 / T])
        K = np.array([kp + g_hat, kd, 0.0])
    else:
        A = np.array([[0.0, 1.0], [G / M, 0.0]])
        B = np.array([0.0, 1.0 / M])
        K = np.array([kp + g_hat, kd])
    n_upd = int(round(row[P["update_steps"]]))
    period = n_upd * h if n_upd > 0 else 0.0
    delay = float(np.round(row[P["delay_steps"]])) * h if n_upd > 0 else 0.0
    return RollLoop(A, B, K, period, delay)


def _zoh(A: np.ndarray, B: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """e^{A t} and int_0^t e^{A s} ds B [SI].

    By the modes of A where it has distinct, well separated eigenvalues (the roll loop's
    +-sqrt(G/M) and -1/T): e^{A t} = V diag(e^{lambda t}) V^-1 and the integral with
    (e^{lambda t} - 1) / lambda = t expm1(lambda t) / (lambda t); otherwise by the
    exponential of [[A, B], [0, 0]] t (Van Loan), which costs some twenty times as much.
    """
    modal = _modes_of(A)
    if modal is not None:
        lam, V, Vi = modal
        lt = lam * t
        e = np.exp(lt)
        with np.errstate(invalid="ignore", divide="ignore"):
            g = np.where(lt != 0, t * np.expm1(lt) / np.where(lt != 0, lt, 1.0), t)
        Phi = (V * e) @ Vi
        Gam = (V * g) @ (Vi @ B)
        return Phi.real, Gam.real
    k = A.shape[0]
    big = np.zeros((k + 1, k + 1))
    big[:k, :k] = A * t
    big[:k, k] = B * t
    E = scipy.linalg.expm(big)
    return E[:k, :k], E[:k, k]


_MODES: dict[bytes, tuple | None] = {}


def _modes_of(A: np.ndarray):
    """(eigenvalues, V, V^-1) of A when it is safely diagonalisable (eigenvalues apart by more
    than 1e-6 of their size, V well conditioned), else None; cached by matrix."""
    key = A.tobytes() + bytes(str(A.shape), "ascii")
    if key in _MODES:
        return _MODES[key]
    lam, V = np.linalg.eig(A)
    out = None
    scale = max(float(np.max(np.abs(lam))), 1e-300)
    gaps = np.abs(lam[:, None] - lam[None, :]) + np.eye(lam.size) * scale
    if np.all(np.isfinite(V)) and gaps.min() > 1e-6 * scale and np.linalg.cond(V) < 1e6:
        out = (lam, V, np.linalg.inv(V))
    if len(_MODES) > 4096:
        _MODES.clear()
    _MODES[key] = out
    return out


def _split_delay(delay: float, period: float) -> tuple[int, float]:
    """D = q T_s + r with 0 <= r < T_s (r snapped to 0 within round-off of a whole period)."""
    q = math.floor(delay / period + 1e-12)
    r = delay - q * period
    if r < 1e-12 * period:
        r = 0.0
    return q, r


def _hold(loop: RollLoop, delay: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, float]:
    """Phi, Gamma_b, Gamma_a, q and r of the sampled loop with total sensing delay ``delay``."""
    T = loop.period
    q, r = _split_delay(delay, T)
    Phi, _ = _zoh(loop.A, loop.B, T)
    Phi_b, Gb = _zoh(loop.A, loop.B, T - r)
    Ga = np.zeros_like(Gb)
    if r > 0:
        _, Gr = _zoh(loop.A, loop.B, r)
        Ga = Phi_b @ Gr
    return Phi, Gb, Ga, q, r


def lifted_matrix(loop: RollLoop, gain: float = 1.0, extra_delay: float = 0.0) -> np.ndarray:
    """The one-period map of the sampled closed loop (plant states, then the stored commands
    u_{k-1}, ..., u_{k-m}) with the loop gain scaled by ``gain`` and ``extra_delay`` [s]
    added to the sensing delay; its eigenvalues are the discrete closed-loop poles."""
    Phi, Gb, Ga, q, r = _hold(loop, loop.delay + extra_delay)
    k = Phi.shape[0]
    m = q + 1 if r > 0 else q
    Kg = gain * loop.K
    F = np.zeros((k + m, k + m))
    F[:k, :k] = Phi
    if q == 0:
        F[:k, :k] -= np.outer(Gb, Kg)
    else:
        F[:k, k + q - 1] += Gb
    if r > 0:
        F[:k, k + q] += Ga
    if m > 0:
        F[k, :k] = -Kg
        for j in range(1, m):
            F[k + j, k + j - 1] = 1.0
    return F


def closed_loop_poles(loop: RollLoop, gain: float = 1.0, extra_delay: float = 0.0) -> np.ndarray:
    """Closed-loop poles with the loop gain scaled by ``gain``: eigenvalues of A - gain B K [1/s]
    for a continuous loop; of :func:`lifted_matrix` for a sampled one [1] (with
    ``extra_delay`` [s], sampled loops only)."""
    if loop.sampled:
        return np.linalg.eigvals(lifted_matrix(loop, gain, extra_delay))
    if extra_delay:
        raise ValueError("a continuous loop with a delay has infinitely many poles; use a sampled loop")
    return np.linalg.eigvals(loop.A - gain * np.outer(loop.B, loop.K))


def is_stable(loop: RollLoop, gain: float = 1.0, extra_delay: float = 0.0) -> bool:
    """Every closed-loop pole strictly inside the stability region (left half-plane or unit disc)."""
    ev = closed_loop_poles(loop, gain, extra_delay)
    return bool(np.all(np.abs(ev) < 1.0) if loop.sampled else np.all(ev.real < 0.0))


def spectral_radius(loop: RollLoop, gain: float = 1.0, extra_delay: float = 0.0) -> float:
    """Largest |pole| of the sampled closed loop [1]."""
    return float(np.max(np.abs(closed_loop_poles(loop, gain, extra_delay))))


def ss2tf(A: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Transfer function c (sI - A)^-1 b of a single-input, single-output system without
    feedthrough: (num of shape (1, n + 1), den), the characteristic polynomials
    num = det(sI - A + b c) - det(sI - A) and den = det(sI - A), as numpy.poly gives them
    from the eigenvalues; the same operations, hence the same bits, as
    ``scipy.signal.ss2tf(A, b[:, None], c[None, :], 0)``."""
    A = np.asarray(A, float)
    den = np.poly(A)
    num = np.empty((1, A.shape[0] + 1))
    num[0] = np.poly(A - np.outer(b, c)) + (-1.0) * den
    return num, den


class _Response:
    """L on the imaginary axis (continuous) or the unit circle (sampled), as a function of
    the frequency omega [rad/s]; built once per loop from its transfer function."""

    def __init__(self, loop: RollLoop):
        self.loop = loop
        if loop.sampled:
            Phi, Gb, Ga, q, _ = _hold(loop, loop.delay)
            nb, den = ss2tf(Phi, Gb, loop.K)
            na, _ = ss2tf(Phi, Ga, loop.K)
            # L(z) = z^-q (N_b(z) z + N_a(z)) / (z det(zI - Phi))
            self.num = np.polyadd(np.polymul(nb[0], [1.0, 0.0]), na[0])
            self.den = np.polymul(den, [1.0, 0.0])
            self.q = q
            self.poles = np.linalg.eigvals(Phi)
        else:
            num, den = ss2tf(loop.A, loop.B, loop.K)
            self.num, self.den, self.q = num[0], den, 0
            self.poles = np.linalg.eigvals(loop.A)

    def __call__(self, w):
        w = np.asarray(w, float)
        if self.loop.sampled:
            th = w * self.loop.period
            z = np.exp(1j * th)
            return np.polyval(self.num, z) / np.polyval(self.den, z) * np.exp(-1j * self.q * th)
        s = 1j * w
        return np.polyval(self.num, s) / np.polyval(self.den, s)


def _scales(loop: RollLoop) -> np.ndarray:
    """Characteristic frequencies of the loop [rad/s]: its open- and closed-loop poles and
    the controller's zero."""
    ev = np.concatenate([np.linalg.eigvals(loop.A), np.linalg.eigvals(loop.A - np.outer(loop.B, loop.K))])
    w = np.abs(ev[np.abs(ev) > 0])
    kz = loop.K[loop.K != 0]
    if kz.size >= 2:
        w = np.append(w, abs(kz[0] / kz[1]))
    w = w[np.isfinite(w) & (w > 0)]
    return w if w.size else np.array([1.0])


def _grid(loop: RollLoop, q: int) -> np.ndarray:
    """Frequencies [rad/s] at which L is sampled to find its crossings: logarithmic over the
    loop's characteristic frequencies, and (sampled loops) linear up to the Nyquist
    frequency pi / T_s, dense enough for the delay's phase turn of q periods."""
    sc = _scales(loop)
    lo = sc.min() / SPAN
    if loop.sampled:
        top = math.pi / loop.period
        lo = min(lo, top * 1e-6)
        n_log = int(POINTS_PER_DECADE * math.log10(top / lo)) + 2
        w = np.concatenate([np.geomspace(lo, top, n_log), np.linspace(0.0, top, 1024 + 64 * (q + 2))[1:]])
    else:
        hi = sc.max() * SPAN
        w = np.geomspace(lo, hi, int(POINTS_PER_DECADE * math.log10(hi / lo)) + 2)
    return np.unique(w)


def _refine(f, a: float, b: float) -> float:
    """The root of f in [a, b] (a sign change), to round-off."""
    fa, fb = f(a), f(b)
    if fa == 0.0:
        return a
    if fb == 0.0:
        return b
    return scipy.optimize.brentq(f, a, b, xtol=1e-15 * max(abs(a), abs(b), 1e-300), rtol=8.9e-16, maxiter=200)


@dataclass(frozen=True)
class _Crossing:
    """A crossing of the real axis by the Nyquist curve: at x = Re L, frequency w [rad/s],
    counted ``weight`` times (the mirror image at -w too) with ``sign`` +1 when the curve
    passes downward (a counter-clockwise turn about points to its right)."""

    x: float
    w: float
    weight: int
    sign: int


def _real_axis_crossings(L: _Response, w: np.ndarray) -> list[_Crossing]:
    out = []
    vals = L(w)
    im = vals.imag
    # omega = 0: L is real there, and Im L is odd in omega, so the curve crosses downward
    # when Im L < 0 just above 0
    x0 = float(L(0.0).real)
    s0 = -1 if im[0] > 0 else 1
    out.append(_Crossing(x0, 0.0, 1, s0))
    if L.loop.sampled:
        # omega = pi / T_s (z = -1): real again; by symmetry downward when Im L > 0 just below
        wn = math.pi / L.loop.period
        xn = complex(L(wn)).real
        out.append(_Crossing(xn, wn, 1, 1 if im[-2] > 0 else -1))
        inner = slice(0, len(w) - 1)
    else:
        inner = slice(0, len(w))
    ww, ii = w[inner], im[inner]
    flips = np.nonzero(np.sign(ii[:-1]) * np.sign(ii[1:]) < 0)[0]
    f = lambda x: float(complex(L(x)).imag)  # noqa: E731
    for i in flips:
        wc = _refine(f, ww[i], ww[i + 1])
        out.append(_Crossing(float(complex(L(wc)).real), wc, 2, 1 if ii[i] > ii[i + 1] else -1))
    return out


def _gain_crossovers(L: _Response, w: np.ndarray) -> list[tuple[float, complex]]:
    mag = np.log(np.abs(L(w)))
    flips = np.nonzero(np.sign(mag[:-1]) * np.sign(mag[1:]) < 0)[0]
    f = lambda x: float(np.log(abs(complex(L(x)))))  # noqa: E731
    out = []
    for i in flips:
        wc = _refine(f, w[i], w[i + 1])
        out.append((wc, complex(L(wc))))
    return out


def _encirclements(crossings: list[_Crossing], p: float) -> int:
    """Counter-clockwise encirclements of the point p on the real axis by the Nyquist curve."""
    return sum(c.weight * c.sign for c in crossings if c.x < p)


def margins(loop: RollLoop) -> Margins:
    """Gain (lower and upper), phase and delay margins of a :class:`RollLoop` by the Nyquist
    criterion; the closed-loop poles confirm the stability at the nominal gain and at
    each gain bound (a disagreement is reported in ``note``, never as a margin)."""
    if not (np.all(np.isfinite(loop.A)) and np.all(np.isfinite(loop.B)) and np.all(np.isfinite(loop.K))):
        return Margins(None, note="not computed: the loop's matrices are not finite")
    if loop.sampled and loop.delay / loop.period > MAX_DELAY_PERIODS:
        return Margins(None, note=f"not computed: the delay spans {loop.delay / loop.period:.0f} control periods "
                                  f"(at most {MAX_DELAY_PERIODS} are)")
    L = _Response(loop)
    ol = L.poles
    if loop.sampled:
        dist = np.abs(np.abs(ol) - 1.0)
        outside = np.abs(ol) > 1.0
    else:
        dist = np.abs(ol.real) / np.maximum(np.abs(ol), 1.0)
        outside = ol.real > 0.0
    if np.any(dist < BOUNDARY_TOL):
        return Margins(None, note="not computed: an open-loop pole lies on the stability boundary (G = m g h = 0?)")
    n_unstable = int(np.count_nonzero(outside))
    w = _grid(loop, L.q)
    crossings = _real_axis_crossings(L, w)

    def unstable_count(k: float) -> int:
        return n_unstable - _encirclements(crossings, -1.0 / k)

    # between consecutive candidate gains -1/x the count is constant
    cand = sorted({-1.0 / c.x for c in crossings if c.x < 0.0 and math.isfinite(-1.0 / c.x)})
    edges = [0.0] + cand + [math.inf]
    intervals = []
    for a, b in zip(edges[:-1], edges[1:]):
        k = _inside(a, b)
        intervals.append((a, b, unstable_count(k) == 0))
    # merge neighbours of equal verdict (a candidate where the count does not change)
    merged: list[list] = []
    for a, b, ok in intervals:
        if merged and merged[-1][2] == ok:
            merged[-1][1] = b
        else:
            merged.append([a, b, ok])
    ranges = tuple((a, b) for a, b, ok in merged if ok)
    nyquist_stable = any(a < 1.0 < b for a, b in ranges)
    poles_stable = is_stable(loop)
    if nyquist_stable != poles_stable:
        return Margins(None, n_unstable, note=(
            f"not computed: the Nyquist count ({'stable' if nyquist_stable else 'unstable'}) disagrees with the "
            f"closed-loop poles ({'stable' if poles_stable else 'unstable'}) at the nominal gain"))
    if not poles_stable:
        return Margins(False, n_unstable, stable_range=ranges, note="upright unstable at the nominal gain: "
                       + stable_range_text(ranges))
    lo, hi = next((a, b) for a, b in ranges if a < 1.0 < b)
    for k in (lo, hi):
        if 0.0 < k < math.inf and (is_stable(loop, k * (1 - 1e-6)) and is_stable(loop, k * (1 + 1e-6))):
            return Margins(None, n_unstable, note=(
                f"not computed: the closed-loop poles do not change stability at the gain bound {k:.6g} the "
                f"Nyquist curve gives"))

    def crossing_at(k: float) -> float:
        if not (0.0 < k < math.inf):
            return math.nan
        near = min(crossings, key=lambda c: abs(c.x + 1.0 / k))
        return near.w

    gc = _gain_crossovers(L, w)
    pm, wc, dm = math.nan, math.nan, math.nan
    note = ""
    if gc:
        pms = [math.degrees(_wrap(np.angle(v) + math.pi)) for _, v in gc]
        i = int(np.argmin(np.abs(pms)))
        pm, wc = pms[i], gc[i][0]
        est = min(delay_to_minus_one(v, w_i) for w_i, v in gc)
        dm = est if not loop.sampled else _sampled_delay_margin(loop, est)
    else:
        note = "no gain crossover (|L| does not pass through 1): no phase margin"
        if loop.sampled:
            dm = _sampled_delay_margin(loop, 4.0 * loop.period)
    if not math.isfinite(dm) and not note:
        note = "no destabilising delay found up to 64 times the phase-margin estimate"
    return Margins(True, n_unstable, lo, hi, crossing_at(lo), crossing_at(hi), pm, wc, dm, ranges, note)


def delay_to_minus_one(value: complex, w: float) -> float:
    """The delay [s] that carries a point L(j w) of the unit circle to -1: a delay tau turns
    it clockwise by w tau, so it needs the clockwise angle from arg L to -pi, which is the
    phase margin taken in [0, 360) deg (a point just above the negative real axis, PM = -10
    deg, needs 350 deg)."""
    clockwise = (float(np.angle(value)) + math.pi) % (2.0 * math.pi)
    return clockwise / w


def _inside(a: float, b: float) -> float:
    """A gain strictly between a and b (geometric midpoint, or a step beyond a finite end)."""
    if b == math.inf:
        return 2.0 * a if a > 0 else 1.0
    if a == 0.0:
        return 0.5 * b
    return math.sqrt(a * b)


def _wrap(x: float) -> float:
    """An angle [rad] into (-pi, pi]."""
    y = math.remainder(float(x), 2.0 * math.pi)
    return math.pi if y == -math.pi else y


def stable_range_text(ranges) -> str:
    """The gain factors with a stable loop, in words."""
    if not ranges:
        return "no gain factor makes it stable"
    parts = [f"{a:.4g} to {'inf' if b == math.inf else f'{b:.4g}'}" for a, b in ranges]
    return "stable for loop-gain factors " + ", ".join(parts)


def _sampled_delay_margin(loop: RollLoop, estimate: float) -> float:
    """The smallest extra sensing delay [s] at which the sampled closed loop's spectral radius
    reaches 1: scanned from 0 in steps of a 32nd of the range, the range growing from
    1.5 x the estimate (PM / omega_c) plus a period, then refined by Brent's method."""
    f = lambda tau: spectral_radius(loop, 1.0, tau) - 1.0  # noqa: E731
    top = 1.5 * estimate + loop.period
    lo = 0.0
    for _ in range(4):
        taus = np.linspace(lo, top, 33)[1:]
        for t in taus:
            if f(t) >= 0.0:
                return _refine(f, lo, t)
            lo = t
        top *= 4.0
    return math.inf


# ----------------------------------------------------------------------------- tables


def loop_margins(params: np.ndarray, h: float) -> list[Margins]:
    """:func:`margins` of every engine parameter row (n, N_PARAMS) at step h [s]; rows with the
    same loop are computed once."""
    p = np.atleast_2d(np.asarray(params, float))
    cols = [P[c] for c in ("mass", "com_height", "roll_inertia", "gravity", "law", "kp", "kd", "est_mass",
                           "est_com_height", "actuator", "lag_time_constant", "update_steps", "delay_steps")]
    seen: dict[bytes, Margins] = {}
    out = []
    for row in p:
        key = np.ascontiguousarray(row[cols]).tobytes()
        if key not in seen:
            with np.errstate(all="ignore"):
                seen[key] = margins(roll_loop(row, h))
        out.append(seen[key])
    return out


#: the columns :func:`margin_columns` writes (summary.csv, sweep.csv), with their meaning
COLUMNS = {
    "gain_margin_low_db": "20 log10 of the least loop-gain factor that keeps the upright stable (<= 0 dB)",
    "gain_margin_high_db": "20 log10 of the largest loop-gain factor that keeps it stable (inf: none)",
    "phase_margin_deg": "180 deg + arg L at the gain crossover",
    "crossover_rad_s": "gain crossover frequency, |L| = 1",
    "delay_margin_s": "the smallest extra sensing delay that destabilises the upright",
    "phase_crossover_low_rad_s": "where the Nyquist curve passes -1/k_low",
    "phase_crossover_high_rad_s": "where the Nyquist curve passes -1/k_high",
    "margins_note": "why a margin is missing",
}


def margin_columns(m: Margins) -> dict:
    """The margins of one loop as table columns (units in the names)."""
    return {
        "gain_margin_low_db": m.gain_margin_low_db, "gain_margin_high_db": m.gain_margin_high_db,
        "phase_margin_deg": m.phase_margin, "crossover_rad_s": m.crossover, "delay_margin_s": m.delay_margin,
        "phase_crossover_low_rad_s": m.phase_crossover_low, "phase_crossover_high_rad_s": m.phase_crossover_high,
        "margins_note": m.note,
    }


def margin_arrays(ms: list[Margins]) -> dict[str, np.ndarray]:
    """:func:`margin_columns` of many loops, column by column."""
    rows = [margin_columns(m) for m in ms]
    return {k: np.array([r[k] for r in rows], dtype=object if k == "margins_note" else float) for k in COLUMNS}
