"""Bounds: L1 norms against quadrature and bang-bang worst cases, free responses, the tight
bound's fixed point, and the verdicts on real runs."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.integrate import quad
from scipy.linalg import expm
from scipy.optimize import brentq

from escooter_cli import bounds as bnd
from escooter_cli import model
from escooter_cli.scenario import load_scenario, scenario_from_dict
from escooter_cli.simulation import simulate

from .conftest import STUDIES

M_PAPER = 2.1584


def impulse(M, D, K):
    """h(t) and h'(t) of 1/(M s^2 + D s + K) via the matrix exponential (independent of bounds.py)."""
    A = np.array([[0.0, 1.0], [-K / M, -D / M]])

    def h(t):
        return (expm(A * t) @ [0.0, 1.0 / M])

    return h


def l1_by_quadrature(M, D, K, which):
    h = impulse(M, D, K)
    disc = D * D - 4 * M * K
    slowest = D / (2 * M) if disc <= 0 else (D - np.sqrt(disc)) / (2 * M)
    T = 40.0 / slowest  # many time constants of the slowest mode
    pts = None
    sigma = D / (2 * M)
    if disc < 0:  # kinks of |h| at its zeros k pi / w, of |h'| at (atan2(w, sigma) + k pi) / w
        w = np.sqrt(-disc) / (2 * M)
        shift = 0.0 if which == 0 else np.arctan2(w, sigma)
        pts = list((shift + np.arange(0, int(T * w / np.pi) + 1) * np.pi) / w)[:2000]
    elif which == 1 and disc > 0:
        p1, p2 = (-D + np.sqrt(disc)) / (2 * M), (-D - np.sqrt(disc)) / (2 * M)
        pts = [np.log(p2 / p1) / (p1 - p2)]
    elif which == 1:
        pts = [1 / sigma]
    val, _ = quad(lambda t: abs(h(t)[which]), 0, T, points=pts, limit=5000, epsabs=1e-14, epsrel=1e-10)
    return val


# the lightly damped and the nearly critical cases take seconds of quadrature: in the slow tier
@pytest.mark.parametrize("zeta", [pytest.param(0.05, marks=pytest.mark.slow), pytest.param(0.1, marks=pytest.mark.slow),
                                  0.268, 0.5, 0.9, 0.999, 1.0, pytest.param(1.001, marks=pytest.mark.slow), 1.5, 3.0,
                                  5.0])
def test_l1_norms_against_quadrature(zeta):
    M, K = M_PAPER, 300.0
    D = 2 * zeta * np.sqrt(K * M)
    assert bnd.l1_norm_position(M, D, K) == pytest.approx(l1_by_quadrature(M, D, K, 0), rel=1e-6)
    assert bnd.l1_norm_rate(M, D, K) == pytest.approx(l1_by_quadrature(M, D, K, 1), rel=1e-6)


def test_known_values_at_the_papers_gains():
    """docs/model.md, section 5.2: ||h_theta_dot||_1 = 0.0208 against 1/K_d = 0.0125 at K_p = 300, K_d = 80."""
    assert bnd.l1_norm_rate(M_PAPER, 80.0, 300.0) == pytest.approx(0.0208, abs=5e-5)
    assert bnd.l1_norm_position(M_PAPER, 80.0, 300.0) == pytest.approx(1 / 300)  # overdamped
    th, om = bnd.paper_bounds(1.0, M_PAPER, 300.0, 80.0)
    assert om == pytest.approx(1 / 80)
    assert th == pytest.approx((80 + np.sqrt(80**2 + 4 * 300 * M_PAPER)) / (2 * 80 * 300))


def test_lemma1_is_always_below_the_worst_case_and_theorem1_below_it_for_zeta_under_0268():
    M, K = M_PAPER, 300.0
    for zeta in np.geomspace(0.02, 20, 60):
        D = 2 * zeta * np.sqrt(K * M)
        assert bnd.l1_norm_rate(M, D, K) > 1 / D  # resonance gain of s/(...) is exactly 1/K_d

    def gap(zeta):
        D = 2 * zeta * np.sqrt(K * M)
        return bnd.l1_norm_position(M, D, K) - bnd.paper_bounds(1.0, M, K, D)[0]

    assert brentq(gap, 0.05, 0.9) == pytest.approx(0.268, abs=5e-4)


@pytest.mark.parametrize("zeta,which", [(0.1, 0), (0.1, 1), (0.4, 0), (0.4, 1), (2.0, 1)])
def test_bang_bang_disturbance_attains_the_l1_bound(zeta, which):
    """d(t) = U sign(h(T - t)) drives x(T) (or x'(T)) to U ||h||_1: the bound is the least one."""
    from scipy import signal

    M, K, U = M_PAPER, 300.0, 2.0
    D = 2 * zeta * np.sqrt(K * M)
    sys_ = signal.lti([1.0, 0.0] if which else [1.0], [M, D, K])
    disc = D * D - 4 * M * K
    slowest = D / (2 * M) if disc <= 0 else (D - np.sqrt(disc)) / (2 * M)
    T = 30.0 / slowest
    t = np.linspace(0.0, T, 100001)
    _, h = sys_.impulse(T=t)
    d = U * np.sign(h[::-1])  # d(t) = U sign(h(T - t)) on the same grid
    _, y, _ = signal.lsim(sys_, d, t, interp=False)
    norm = bnd.l1_norm_position(M, D, K) if which == 0 else bnd.l1_norm_rate(M, D, K)
    assert abs(y[-1]) <= U * norm * (1 + 1e-6)
    assert abs(y[-1]) == pytest.approx(U * norm, rel=2e-3)


@settings(max_examples=60, deadline=None)
@given(zeta=st.floats(0.05, 5.0), U=st.floats(0.1, 100.0), seed=st.integers(0, 2**32 - 1),
       hold=st.floats(0.005, 0.5))
def test_l1_bounds_hold_for_random_bounded_disturbances(zeta, U, seed, hold):
    """Piecewise-constant random |d| <= U (often near +-U) on the comparison system from rest."""
    from scipy import signal

    M, K = M_PAPER, 300.0
    D = 2 * zeta * np.sqrt(K * M)
    rng = np.random.default_rng(seed)
    n_hold = 500
    u = rng.uniform(-1, 1, n_hold)
    levels = U * np.sign(u) * np.abs(u) ** rng.choice([1.0, 0.1], n_hold)
    d = np.repeat(levels, 8)
    t = np.arange(d.size) * (hold / 8)
    ss = signal.StateSpace([[0.0, 1.0], [-K / M, -D / M]], [[0.0], [1.0 / M]], np.eye(2), np.zeros((2, 1)))
    _, y, _ = signal.lsim(ss, d, t, interp=False)
    peak = np.max(np.abs(y), axis=0)
    assert peak[0] <= U * bnd.l1_norm_position(M, D, K) * (1 + 1e-9)
    assert peak[1] <= U * bnd.l1_norm_rate(M, D, K) * (1 + 1e-9)


@settings(max_examples=80, deadline=None)
@given(zeta=st.one_of(st.floats(0.02, 8.0), st.just(1.0)), x0=st.floats(-1, 1), v0=st.floats(-5, 5),
       t0=st.floats(0, 3), span=st.floats(0.01, 10))
def test_free_response_and_its_supremum(zeta, x0, v0, t0, span):
    M, K = M_PAPER, 300.0
    D = 2 * zeta * np.sqrt(K * M)
    A = np.array([[0.0, 1.0], [-K / M, -D / M]])
    t = np.linspace(t0, t0 + span, 4001)
    ref = np.array([expm(A * ti) @ [x0, v0] for ti in t[::400]])
    x, v = bnd.free_response(M, D, K, x0, v0, t[::400])
    assert x == pytest.approx(ref[:, 0], abs=1e-10)
    assert v == pytest.approx(ref[:, 1], abs=1e-9)
    xs, vs = bnd.free_response_sup(M, D, K, x0, v0, t0, t0 + span)
    from scipy.optimize import minimize_scalar

    for k, closed in ((0, xs), (1, vs)):
        # dense grid, then the exact maximum near the best grid point (independent of the closed form)
        f = lambda tt: abs(float((expm(A * tt) @ [x0, v0])[k]))  # noqa: E731
        vals = np.abs(bnd.free_response(M, D, K, x0, v0, t)[k])
        i = int(np.argmax(vals))
        lo, hi = t[max(i - 1, 0)], t[min(i + 1, t.size - 1)]
        best = max(vals[i], -minimize_scalar(lambda tt: -f(tt), bounds=(lo, hi), method="bounded",
                                             options={"xatol": 1e-13}).fun)
        assert float(closed) == pytest.approx(best, rel=1e-8, abs=1e-12)


def test_tight_fixed_point():
    A, B = 0.1, 0.5
    b = float(bnd.tight_fixed_point(A, B))
    it = A
    for _ in range(500):
        it = A + B * it**3
    assert b == pytest.approx(it, rel=1e-12)
    assert b == pytest.approx(A + B * b**3, rel=1e-12)
    # no fixed point: A > (2/3) / sqrt(3 B)
    assert np.isnan(bnd.tight_fixed_point(0.6, 1.0))
    assert float(bnd.tight_fixed_point(0.2, 0.0)) == 0.2


# ----------------------------------------------------------------------------- on simulations


@pytest.fixture(scope="module")
def paper_result():
    return simulate(load_scenario(STUDIES / "paper.yaml"))


def test_paper_study_bounds(paper_result):
    b = paper_result.bounds
    assert len(b) == 4 * 2 * 3 * 2
    assert not b["violated"].any()
    post = b[b["supremum"] == "a_posteriori"].set_index(["controller", "quantity", "family"])
    # the tight bound sits within a few per cent of the measured peak; the paper's is about twice it
    for c in ("PD", "PDFLU"):
        assert 0.9 < post.loc[(c, "theta", "tight"), "ratio"] < 1.0
        assert 0.4 < post.loc[(c, "theta", "paper"), "ratio"] < 0.65
    # a priori suprema never give smaller bounds than a posteriori ones
    prior = b[b["supremum"] == "a_priori"].set_index(["controller", "quantity", "family"])
    assert (prior["bound"] >= post["bound"] - 1e-15).all()
    assert (prior["disturbance_sup_Nm"] >= post["disturbance_sup_Nm"] - 1e-12).all()


def test_exact_fl_pd_has_zero_disturbance_and_no_violation_thanks_to_the_free_response(paper_result):
    b = paper_result.bounds
    fl = b[b["controller"] == "PDFL"]
    assert (fl["disturbance_sup_Nm"].abs() < 1e-9).all()
    assert (fl["ultimate_bound"].abs() < 1e-9).all()
    assert not fl["violated"].any()
    # without the free response the decaying transient alone would exceed the zero bound
    assert (fl["measured"] > 1e-4).all()
    assert (fl["free_response"] >= fl["measured"]).all()


def test_u_equals_sqrt_c2_g2_along_the_run_for_pd(paper_result):
    ts = paper_result.timeseries
    pd_ = ts[ts["controller"] == "PD"]
    G = model.gravity_torque(14.0, 0.34, 9.81)
    assert pd_["U_Nm"].to_numpy() == pytest.approx(np.hypot(pd_["C_Nm"], G).to_numpy(), rel=1e-12)
    assert pd_["U_tilde_Nm"].to_numpy() == pytest.approx(pd_["U_Nm"].to_numpy(), rel=1e-12)
    sup = paper_result.bounds.query("controller == 'PD' and supremum == 'a_posteriori'")["disturbance_sup_Nm"]
    # the supremum is over every step, the series is sampled at the output interval: at least its
    # maximum, and U varies slowly enough between samples to exceed it by less than 1e-5
    assert pd_["U_Nm"].max() <= sup.iloc[0] <= pd_["U_Nm"].max() * (1 + 1e-5)


def test_stress_study_breaks_the_papers_bounds_not_the_worst_case_ones():
    r = simulate(load_scenario(STUDIES / "bound_stress.yaml"))
    b = r.bounds[r.bounds["supremum"] == "a_posteriori"].set_index(["controller", "quantity", "family"])
    assert b.loc[("LIGHT", "theta_dot", "paper"), "violated"]   # Lemma 1
    assert b.loc[("LIGHT", "theta", "paper"), "violated"]       # Theorem 1 (zeta = 0.157 < 0.268)
    for q in ("theta", "theta_dot"):
        for fam in ("l1", "tight"):
            assert not b.loc[("LIGHT", q, fam), "violated"]
            assert b.loc[("LIGHT", q, fam), "guarantee"]
    assert b.loc[("LIGHT", "theta", "paper"), "verdict"] == "violated"
    assert not b.loc[("PAPER", "theta", "paper"), "violated"]


def test_unstable_upright_has_no_tight_bound_and_says_so(paper_dict):
    d = copy.deepcopy(paper_dict)
    d["controllers"] = [{"name": "weak", "law": "pd", "kp": 40.0, "kd": 30.0}]
    d["analysis"]["settle_time"] = 5.0
    r = simulate(scenario_from_dict(d))
    b = r.bounds
    tight = b[b["family"] == "tight"]
    assert tight["bound"].isna().all()
    assert tight["violated"].isna().all()
    assert (tight["verdict"] == bnd.STATUS_UNSTABLE).all()
    paper = b[b["family"] == "paper"]
    assert (~paper["assumptions_met"]).all() and paper["assumptions"].str.contains("unstable").all()
    # the L1 family is rigorous here too (|d| <= sqrt(C^2 + G^2) for any theta)
    l1 = b[b["family"] == "l1"]
    assert not l1["violated"].any()


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(margin=st.floats(20.0, 600.0), kd=st.floats(10.0, 200.0), mass=st.floats(8.0, 30.0),
       h=st.floats(0.2, 0.6), r=st.floats(0.2, 0.8), m_err=st.floats(0.7, 1.3), h_err=st.floats(0.7, 1.3),
       v_scale=st.floats(0.7, 1.3), law=st.sampled_from(["pd", "pd_fl"]), roll0=st.floats(-15, 15))
def test_rigorous_bounds_hold_for_random_gains_and_parameters(margin, kd, mass, h, r, m_err, h_err, v_scale, law,
                                                               roll0):
    """Stated range: K_p = G~ + 20..600 N m/rad, K_d = 10..200 N m s/rad, m = 8..30 kg,
    h = 0.2..0.6 m, r = 0.2..0.8 m, estimates and speed scale within +-30 %, |theta(0)| <= 15 deg,
    on the paper's path and speed for 12 s, window from 4 s (the free response covers the rest)."""
    G = mass * 9.81 * h
    g_hat = mass * m_err * 9.81 * h * h_err if law == "pd_fl" else 0.0
    kp = (G - g_hat) + margin
    if kp <= 0:
        kp = margin
    d = {"duration": 12.0, "time_step": 0.002,
         "scooter": {"mass": mass, "com_height": h, "com_distance": r},
         "initial": {"roll_deg": roll0}, "analysis": {"settle_time": 4.0},
         "inputs": {"path": {"type": "lemniscate"}, "speed": {"type": "sinusoid"}},
         "controllers": [{"name": "C", "law": law, "kp": kp, "kd": kd,
                          "estimates": {"mass": mass * m_err, "com_height": h * h_err},
                          "measurement": {"speed_scale": v_scale}}]}
    res = simulate(scenario_from_dict(d))
    b = res.bounds
    rig = b[b["family"].isin(["l1", "tight"]) & b["bound"].notna()]
    assert not rig["violated"].any(), rig[["quantity", "family", "supremum", "bound", "measured"]]
