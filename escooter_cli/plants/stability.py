"""Eigenvalues of the free-steer Whipple model against speed, its modes, weave and capsize speeds.

The linearised roll and steer equations about upright straight running at speed v,
M q'' + v C1 q' + (g K0 + v^2 K2) q = 0 (:func:`escooter_cli.plants.whipple.linear_matrices`),
as the four-state system x' = A(v) x, x = (q, q'). The eigenvalues do not depend on the
sign conventions of q (a change of sign of the steer angle is a similarity transform).

Mode names (Meijaard et al. 2007, section 6): at a speed with one complex pair and two real
eigenvalues, the pair is the weave, the more negative real one the caster and the other
the capsize mode. From those speeds the names are carried to the neighbouring speeds by
matching each eigenvalue to the nearest one of the named neighbour; at speeds the matching
cannot reach (no named speed in the grid) the names stay empty.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq, linear_sum_assignment

from . import whipple

MODES = ("weave", "capsize", "caster")


def state_matrix(M, C1, K0, K2, g, v):
    """A(v) of x' = A x, x = (roll, steer, roll rate, steer rate)."""
    Minv = np.linalg.inv(M)
    A = np.zeros((4, 4))
    A[0:2, 2:4] = np.eye(2)
    A[2:4, 0:2] = -Minv @ (g * K0 + v * v * K2)
    A[2:4, 2:4] = -Minv @ (v * C1)
    return A


def eigenvalues(p, speeds):
    """Eigenvalues [1/s] of A(v) for each speed [m/s]: complex array (len(speeds), 4),
    each row sorted by real part, then imaginary part."""
    M, C1, K0, K2 = whipple.linear_matrices(p)
    g = float(p[whipple.P["g"]])
    out = np.empty((len(speeds), 4), complex)
    for i, v in enumerate(np.asarray(speeds, float)):
        lam = np.linalg.eigvals(state_matrix(M, C1, K0, K2, g, v))
        out[i] = lam[np.lexsort((lam.imag, lam.real))]
    return out


def _is_complex(lam):
    return np.abs(lam.imag) > 1e-9 * (1.0 + np.abs(lam))


def _anchor_names(lam):
    """Names at a speed with exactly one complex pair and two real eigenvalues, else None."""
    cplx = _is_complex(lam)
    if cplx.sum() != 2:
        return None
    names = np.empty(4, dtype=object)
    names[cplx] = "weave"
    real_idx = np.flatnonzero(~cplx)
    lo, hi = sorted(real_idx, key=lambda i: lam[i].real)
    names[lo], names[hi] = "caster", "capsize"
    return names


def mode_names(eigs):
    """Mode name of every eigenvalue of :func:`eigenvalues` ("" where it cannot be told)."""
    n = len(eigs)
    names = np.full((n, 4), "", dtype=object)
    named = np.zeros(n, bool)
    for i in range(n):
        a = _anchor_names(eigs[i])
        if a is not None:
            names[i], named[i] = a, True
    if not named.any():
        return names

    def carry(order, step):
        for i in order:
            j = i - step
            if named[i] or not (0 <= j < n) or not named[j]:
                continue
            cost = np.abs(eigs[i][:, None] - eigs[j][None, :])
            rows, cols = linear_sum_assignment(cost)
            names[i, rows] = names[j, cols]
            named[i] = True

    carry(range(n), 1)              # upwards in speed
    carry(range(n - 1, -1, -1), -1)  # downwards
    return names


def _weave_real(M, C1, K0, K2, g, v):
    lam = np.linalg.eigvals(state_matrix(M, C1, K0, K2, g, v))
    c = lam[_is_complex(lam)]
    return float(c.real.max()) if c.size else math.nan


def _capsize_real(M, C1, K0, K2, g, v):
    lam = np.linalg.eigvals(state_matrix(M, C1, K0, K2, g, v))
    r = lam[~_is_complex(lam)]
    return float(r.real.max()) if r.size else math.nan


@dataclass(frozen=True)
class Stability:
    """Eigenvalues on a speed grid and the self-stable range found on it.

    weave_speed, capsize_speed [m/s]: where the weave pair's real part falls through zero
    and where the capsize eigenvalue rises through zero (nan when not in the grid's range),
    refined by Brent's method to 1e-12 m/s.
    """

    speeds: np.ndarray
    eigenvalues: np.ndarray
    names: np.ndarray
    weave_speed: float
    capsize_speed: float

    @property
    def stable(self) -> np.ndarray:
        return (self.eigenvalues.real < 0).all(axis=1)


def analyse(p, speeds) -> Stability:
    """Eigenvalues, mode names and the weave and capsize speeds for parameter vector p."""
    speeds = np.asarray(speeds, float)
    eigs = eigenvalues(p, speeds)
    names = mode_names(eigs)
    M, C1, K0, K2 = whipple.linear_matrices(p)
    g = float(p[whipple.P["g"]])

    def crossing(mode, rising):
        fn = _weave_real if mode == "weave" else _capsize_real
        for i in range(len(speeds) - 1):
            a, b = speeds[i], speeds[i + 1]
            sel_a, sel_b = names[i] == mode, names[i + 1] == mode
            if not (sel_a.any() and sel_b.any()):
                continue
            ra, rb = eigs[i][sel_a].real.max(), eigs[i + 1][sel_b].real.max()
            if (ra < 0 <= rb) if rising else (ra > 0 >= rb):
                fa, fb = fn(M, C1, K0, K2, g, a), fn(M, C1, K0, K2, g, b)
                if np.isfinite(fa) and np.isfinite(fb) and fa * fb <= 0:
                    return brentq(lambda x: fn(M, C1, K0, K2, g, x), a, b, xtol=1e-13)
        return math.nan

    return Stability(speeds, eigs, names, crossing("weave", False), crossing("capsize", True))


def table(st: Stability):
    """eigenvalues.csv: one row per speed and eigenvalue."""
    import pandas as pd

    n = len(st.speeds)
    return pd.DataFrame({
        "speed_m_s": np.repeat(st.speeds, 4),
        "mode": st.names.reshape(-1),
        "real_1_s": st.eigenvalues.real.reshape(-1),
        "imag_rad_s": st.eigenvalues.imag.reshape(-1),
        "stable": np.repeat(st.stable, 4) if n else np.zeros(0, bool),
    })


def summary(st: Stability):
    """stability_summary.csv: the weave and capsize speeds and the self-stable range."""
    import pandas as pd

    rows = [("weave_speed_m_s", st.weave_speed, "the weave pair's real part falls through zero"),
            ("capsize_speed_m_s", st.capsize_speed, "the capsize eigenvalue rises through zero")]
    return pd.DataFrame(rows, columns=["quantity", "value", "meaning"])
