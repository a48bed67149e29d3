"""Theoretical bounds on |theta| and |theta_dot| and their comparison with measured peaks.

The closed loop is compared with the linear system M x'' + K_d x' + K x = d(t). Three
families of ultimate bounds, each computed with the disturbance supremum taken along the
simulated run (a posteriori) or with |sin theta| <= 1 (a priori, no simulation needed):

``paper``
    Lemma 1, |theta_dot| <= U / K_d, and Theorem 1,
    |theta| <= U (K_d + sqrt(Delta)) / (2 K_d K_p), Delta = K_d^2 + 4 K_p M
    (Lin, Jafari, Liu 2024). Not worst-case bounds: the Lyapunov argument does not make
    the strip invariant.
``l1``
    The least bounds valid for every |d| <= U on the comparison system with K = K_p:
    U ||h_theta||_1 and U ||h_theta_dot||_1, the L1 norms of the impulse responses of
    1 / (M s^2 + K_d s + K_p) and s / (M s^2 + K_d s + K_p) (closed forms below).
``tight``
    Gravity's linear part moved into the loop: K = K_p - G~ (G~ = G for PD), the rest
    bounded by W + |G~| |theta|^3 / 6 with W = sup |C~| (+ bias terms); the bound b on
    |theta| is the smallest fixed point of b = f + ||h'||_1 (W + |G~| b^3 / 6).

Every bound is an *ultimate* bound; over the analysis window [t_s, T] the rigorous
statement adds the free response of the linear part from theta(0), theta_dot(0), whose
supremum over the window is computed in closed form. A bound is violated when the
measured peak exceeds ultimate + free by more than a relative 1e-6.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .model import damping_discriminant

REL_TOL = 1e-6

# ----------------------------------------------------------------------------- L1 norms


def _arr(*xs):
    return [np.asarray(x, dtype=float) for x in xs]


def l1_norm_position(M, D, K):
    """||h||_1 of h = impulse response of 1 / (M s^2 + D s + K), K > 0, D > 0.

    .. math:: \\|h\\|_1 = 1/K \\ (\\zeta \\ge 1), \\quad
              \\coth\\left(\\frac{\\pi\\zeta}{2\\sqrt{1-\\zeta^2}}\\right) / K \\ (\\zeta < 1),

    zeta = D / (2 sqrt(K M)) (docs/model.md, section 5.2). [s^2 / kg m^2 * ... = rad / (N m)]
    """
    M, D, K = _arr(M, D, K)
    zeta = D / (2.0 * np.sqrt(K * M))
    under = zeta < 1.0
    z = np.where(under, zeta, 0.5)
    coth = 1.0 / np.tanh(np.pi * z / (2.0 * np.sqrt(1.0 - z * z)))
    return np.where(under, coth, 1.0) / K


def l1_norm_rate(M, D, K):
    """||h'||_1 for the impulse response h of 1 / (M s^2 + D s + K): the L1 norm of s / (...).

    h(0) = 0 and h decays, so ||h'||_1 is the total variation of h, twice the sum of |h| at
    its extrema: underdamped (sigma = D/2M, omega = sqrt(K/M - sigma^2), beta = atan2(omega, sigma))
    2 exp(-sigma beta / omega) / (M omega_n (1 - exp(-sigma pi / omega))); otherwise twice the
    single maximum of h.
    """
    M, D, K = _arr(M, D, K)
    sigma = D / (2.0 * M)
    wn = np.sqrt(K / M)
    disc = damping_discriminant(M, D, K)
    crit = np.abs(disc) <= 1e-12 * D * D
    under = (disc < 0) & ~crit
    over = (disc > 0) & ~crit
    # underdamped
    w = np.sqrt(np.where(under, -disc, 1.0)) / (2.0 * M)
    beta = np.arctan2(w, sigma)
    val_u = 2.0 * np.exp(-sigma * beta / w) / (M * wn * (1.0 - np.exp(-sigma * np.pi / w)))
    # overdamped: h = (e^{p1 t} - e^{p2 t}) / (M (p1 - p2)), maximum at ln(p2/p1) / (p1 - p2)
    # (elsewhere rd = D/2 keeps both poles negative, so the unused branch stays finite)
    rd = np.sqrt(np.where(over, disc, 0.25 * D * D))
    p1 = (-D + rd) / (2.0 * M)
    p2 = (-D - rd) / (2.0 * M)
    ts = np.log(p2 / p1) / (p1 - p2)
    val_o = 2.0 * (np.exp(p1 * ts) - np.exp(p2 * ts)) / (M * (p1 - p2))
    # critical: h = t e^{-sigma t} / M, maximum e^{-1} / (M sigma)
    val_c = 2.0 / (np.e * M * sigma)
    out = np.where(under, val_u, np.where(over, val_o, val_c))
    return out


# ----------------------------------------------------------------------------- free response


def free_response(M, D, K, x0, v0, t):
    """x(t), x'(t) of M x'' + D x' + K x = 0 from x(0) = x0, x'(0) = v0 (closed form, K > 0)."""
    M, D, K, x0, v0, t = _arr(M, D, K, x0, v0, t)
    kind, (xa, xb), (va, vb), par = _free_terms(M, D, K, x0, v0)
    return _eval_terms(kind, xa, xb, par, t), _eval_terms(kind, va, vb, par, t)


def _free_terms(M, D, K, x0, v0):
    """Coefficients of x and v in one of three forms, selected per element by ``kind``:

    0 underdamped: e^{-s t} (a cos w t + b sin w t), par = (s, w)
    1 overdamped:  a e^{p1 t} + b e^{p2 t},           par = (p1, p2)
    2 critical:    (a + b t) e^{p t},                  par = (p, p)
    """
    disc = damping_discriminant(M, D, K)
    crit = np.abs(disc) <= 1e-12 * D * D
    under = (disc < 0) & ~crit
    over = (disc > 0) & ~crit
    kind = np.where(under, 0, np.where(over, 1, 2))
    s = D / (2.0 * M)
    w = np.sqrt(np.where(under, -disc, 1.0)) / (2.0 * M)
    rd = np.sqrt(np.where(over, disc, 1.0))
    p1 = (-D + rd) / (2.0 * M)
    p2 = (-D - rd) / (2.0 * M)
    kr = K / M
    # underdamped
    xa_u, xb_u = x0, (v0 + s * x0) / w
    va_u, vb_u = v0, -(s * v0 + kr * x0) / w
    # overdamped
    c1 = (v0 - p2 * x0) / (p1 - p2)
    c2 = (p1 * x0 - v0) / (p1 - p2)
    # critical, p = -s
    p = -s
    xa_c, xb_c = x0, v0 - p * x0
    va_c, vb_c = v0, p * (v0 - p * x0)
    xa = np.where(kind == 0, xa_u, np.where(kind == 1, c1, xa_c))
    xb = np.where(kind == 0, xb_u, np.where(kind == 1, c2, xb_c))
    va = np.where(kind == 0, va_u, np.where(kind == 1, c1 * p1, va_c))
    vb = np.where(kind == 0, vb_u, np.where(kind == 1, c2 * p2, vb_c))
    par1 = np.where(kind == 0, s, np.where(kind == 1, p1, p))
    par2 = np.where(kind == 0, w, np.where(kind == 1, p2, p))
    return kind, (xa, xb), (va, vb), (par1, par2)


def _eval_terms(kind, a, b, par, t):
    p1, p2 = par
    with np.errstate(all="ignore"):  # each branch is only used where its kind applies
        u = np.exp(-p1 * t) * (a * np.cos(p2 * t) + b * np.sin(p2 * t))
        o = a * np.exp(p1 * t) + b * np.exp(p2 * t)
        c = (a + b * t) * np.exp(p1 * t)
    return np.where(kind == 0, u, np.where(kind == 1, o, c))


def _first_stationary(kind, a, b, par, t0):
    """First t >= t0 where the derivative of the term vanishes (inf if none)."""
    p1, p2 = par
    with np.errstate(all="ignore"):  # inf/nan candidates are discarded below
        # underdamped: f = R e^{-s t} cos(w t - phi); f' = 0 where w t - phi - beta = pi/2 + k pi
        phi = np.arctan2(b, a)
        beta = np.arctan2(p2, p1)
        base = phi + beta + 0.5 * np.pi
        k = np.ceil((p2 * t0 - base) / np.pi)
        t_u = (base + k * np.pi) / p2
        # overdamped: a p1 e^{p1 t} + b p2 e^{p2 t} = 0 -> e^{(p1 - p2) t} = -b p2 / (a p1)
        ratio = -b * p2 / (a * p1)
        t_o = np.where(ratio > 0, np.log(ratio) / (p1 - p2), np.inf)
        # critical: (b + p a + p b t) = 0 -> t = -(b + p a) / (p b)
        t_c = np.where(b != 0, -(b + p1 * a) / (p1 * b), np.inf)
    t_star = np.where(kind == 0, t_u, np.where(kind == 1, t_o, t_c))
    t_star = np.where(np.isfinite(t_star) & (t_star >= t0), t_star, np.inf)
    return t_star


def _sup_terms(kind, a, b, par, t0, t1):
    f0 = np.abs(_eval_terms(kind, a, b, par, t0))
    f1 = np.abs(_eval_terms(kind, a, b, par, t1))
    ts = _first_stationary(kind, a, b, par, t0)
    inside = ts <= t1
    fs = np.abs(_eval_terms(kind, a, b, par, np.where(inside, ts, t0)))
    return np.maximum(np.maximum(f0, f1), np.where(inside, fs, 0.0))


def free_response_sup(M, D, K, x0, v0, t0, t1):
    """sup over [t0, t1] of |x| and of |x'| for the free response (closed form).

    |x| peaks at an end of the window or at a stationary point; for an underdamped response
    successive extrema shrink by exp(-sigma pi / omega), so only the first stationary
    point after t0 matters; sums of two real exponentials have at most one.
    """
    M, D, K, x0, v0, t0, t1 = _arr(M, D, K, x0, v0, t0, t1)
    kind, xab, vab, par = _free_terms(M, D, K, x0, v0)
    return _sup_terms(kind, *xab, par, t0, t1), _sup_terms(kind, *vab, par, t0, t1)


# ----------------------------------------------------------------------------- bound families


def paper_bounds(U, M, kp, kd):
    """Theorem 1 (|theta|) and Lemma 1 (|theta_dot|) of the paper [rad, rad/s]."""
    U, M, kp, kd = _arr(U, M, kp, kd)
    delta = kd * kd + 4.0 * kp * M
    return U * (kd + np.sqrt(delta)) / (2.0 * kd * kp), U / kd


def tight_fixed_point(A, B):
    """Smallest b >= 0 with b = A + B b^3 (A, B >= 0), or nan where none exists.

    It is the limit of the fixed-point iteration b_{k+1} = A + B b_k^3 from b_0 = A (an
    increasing sequence). A fixed point exists iff A <= (2/3) b*, b* = 1 / sqrt(3 B), the
    minimum of A + B b^3 - b; otherwise the iteration diverges. Found by bisection on
    [A, b*], where A + B b^3 - b changes sign.
    """
    A, B = _arr(A, B)
    A, B = np.broadcast_arrays(A, B)
    pos = B > 0
    with np.errstate(divide="ignore"):
        bstar = np.where(pos, 1.0 / np.sqrt(3.0 * np.where(pos, B, 1.0)), np.inf)
    exists = ~pos | (A <= (2.0 / 3.0) * bstar)
    lo = A.copy()
    hi = np.where(pos & exists, bstar, A)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        g = A + B * mid**3 - mid
        lo = np.where(g > 0, mid, lo)
        hi = np.where(g > 0, hi, mid)
    out = np.where(pos, hi, A)
    return np.where(exists, out, np.nan)


@dataclass
class BoundInputs:
    """Per-run quantities the bounds need (arrays of equal shape; scalars broadcast).

    Attributes
    ----------
    M : total roll inertia [kg m^2]; kp [N m/rad]; kd [N m s/rad]
    g_tilde : G - G^ [N m] (G for PD)
    theta0 [rad], theta_dot0 [rad/s] : initial state
    t_start, t_end : analysis window [s]
    u_post, w_post, u_prior, w_prior : disturbance suprema [N m] (U and W, a posteriori/a priori)
    theta_meas [rad], theta_dot_meas [rad/s] : measured peaks over the window
    lean : the run regulates e = theta - theta_ref (lean reference): a priori and tight
        bounds are not available (nan suprema there are expected)
    """

    M: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    g_tilde: np.ndarray
    theta0: np.ndarray
    theta_dot0: np.ndarray
    t_start: np.ndarray
    t_end: np.ndarray
    u_post: np.ndarray
    w_post: np.ndarray
    u_prior: np.ndarray
    w_prior: np.ndarray
    theta_meas: np.ndarray
    theta_dot_meas: np.ndarray
    lean: np.ndarray | bool = False


FAMILIES = ("paper", "l1", "tight")
SUPREMA = ("a_posteriori", "a_priori")
QUANTITIES = ("theta", "theta_dot")

STATUS_OK = "ok"
STATUS_NO_FIXED_POINT = "no fixed point: the tight bound's iteration diverges"
STATUS_UNSTABLE = "not available: K_p <= G~, the linear part is unstable"
STATUS_LEAN = "not available for the lean reference (built around the upright)"


def evaluate(bi: BoundInputs) -> dict[tuple[str, str, str], dict[str, np.ndarray]]:
    """All bounds for all runs.

    Returns
    -------
    dict keyed by (quantity, family, supremum) with arrays ``ultimate``, ``free``, ``total``,
    ``measured``, ``ratio``, ``violated`` (bool), ``available`` (bool), ``status`` (str),
    ``disturbance`` (the supremum used [N m]).
    """
    b = {k: np.atleast_1d(np.asarray(getattr(bi, k), dtype=float)) for k in bi.__dataclass_fields__}
    b["lean"] = b["lean"] > 0
    shape = np.broadcast(*b.values()).shape
    b = {k: np.broadcast_to(v, shape) for k, v in b.items()}
    M, kp, kd = b["M"], b["kp"], b["kd"]
    lean = b["lean"]
    gt = np.where(lean, 0.0, b["g_tilde"])
    th0, om0, ts, te = b["theta0"], b["theta_dot0"], b["t_start"], b["t_end"]
    meas = {"theta": b["theta_meas"], "theta_dot": b["theta_dot_meas"]}

    # comparison system with the controller's K_p (paper and L1 families)
    free_th, free_om = free_response_sup(M, kd, kp, th0, om0, ts, te)
    l1_th, l1_om = l1_norm_position(M, kd, kp), l1_norm_rate(M, kd, kp)
    # tight: linear part K_p - G~
    k_eff = kp - gt
    lin_ok = k_eff > 0
    ke = np.where(lin_ok, k_eff, 1.0)
    tfree_th, tfree_om = free_response_sup(M, kd, ke, th0, om0, ts, te)
    tfree_all, _ = free_response_sup(M, kd, ke, th0, om0, np.zeros(shape), te)
    t_l1_th, t_l1_om = l1_norm_position(M, kd, ke), l1_norm_rate(M, kd, ke)

    results = {}
    for sup in SUPREMA:
        U = b["u_post"] if sup == "a_posteriori" else b["u_prior"]
        W = b["w_post"] if sup == "a_posteriori" else b["w_prior"]
        p_th, p_om = paper_bounds(U, M, kp, kd)
        has_u = np.isfinite(U)
        u_status = np.where(has_u, STATUS_OK, STATUS_LEAN)
        fams = {
            ("theta", "paper"): (p_th, free_th, U, has_u, u_status),
            ("theta_dot", "paper"): (p_om, free_om, U, has_u, u_status),
            ("theta", "l1"): (U * l1_th, free_th, U, has_u, u_status),
            ("theta_dot", "l1"): (U * l1_om, free_om, U, has_u, u_status),
        }
        # tight: b = f_all + L (W + |G~| b^3 / 6)
        Wf = np.where(lean, 0.0, W)
        bfix = tight_fixed_point(tfree_all + t_l1_th * Wf, t_l1_th * np.abs(gt) / 6.0)
        converged = lin_ok & np.isfinite(bfix) & ~lean
        forcing = Wf + np.abs(gt) * np.where(converged, bfix, 0.0) ** 3 / 6.0
        status = np.where(lean, STATUS_LEAN, np.where(~lin_ok, STATUS_UNSTABLE,
                                                      np.where(converged, STATUS_OK, STATUS_NO_FIXED_POINT)))
        fams[("theta", "tight")] = (t_l1_th * forcing, tfree_th, W, converged, status)
        fams[("theta_dot", "tight")] = (t_l1_om * forcing, tfree_om, W, converged, status)
        for (q, fam), (ult, free, dist, avail, stat) in fams.items():
            ult = np.where(avail, ult, np.nan)
            free = np.where(avail, free, np.nan)
            total = ult + free
            m = meas[q]
            with np.errstate(invalid="ignore", divide="ignore"):
                # a zero bound (exact FL-PD from rest) held exactly gives 0, exceeded gives inf
                ratio = np.where(total > 0, m / total, np.where(m > 0, np.inf, 0.0))
                ratio = np.where(avail, ratio, np.nan)
            violated = avail & (m > total * (1.0 + REL_TOL))
            results[(q, fam, sup)] = {
                "ultimate": ult, "free": free, "total": total, "measured": m, "ratio": ratio,
                "violated": violated, "available": np.asarray(avail, bool),
                "status": np.broadcast_to(np.asarray(stat, dtype=object), shape),
                "disturbance": dist,
            }
    return results
