"""The roll model against an independent symbolic derivation (Euler-Lagrange with sympy)."""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

from escooter_cli import model


def _symbolic_roll_equation():
    """Derive M theta_dd - (C cos theta + G sin theta) from the paper's COM kinematics.

    P_COM = (p_x + r cos psi + h sin theta sin psi, p_y + r sin psi - h sin theta cos psi,
    h cos theta), p_dot = v (cos psi, sin psi); T = 1/2 m |V|^2 + 1/2 I_theta theta_d^2
    + 1/2 I_psi psi_d^2, W = m g h cos theta; returns d/dt dL/dtheta_d - dL/dtheta, which
    equals the torque tau.
    """
    t = sp.symbols("t")
    m, h, r, g, I_th, I_psi = sp.symbols("m h r g I_theta I_psi", positive=True)
    th = sp.Function("theta")(t)
    psi = sp.Function("psi")(t)
    v = sp.Function("v")(t)
    px = sp.Function("p_x")(t)
    py = sp.Function("p_y")(t)
    X = px + r * sp.cos(psi) + h * sp.sin(th) * sp.sin(psi)
    Y = py + r * sp.sin(psi) - h * sp.sin(th) * sp.cos(psi)
    Z = h * sp.cos(th)
    subs_p = {px.diff(t): v * sp.cos(psi), py.diff(t): v * sp.sin(psi)}
    Vx, Vy, Vz = (c.diff(t).subs(subs_p) for c in (X, Y, Z))
    T = sp.Rational(1, 2) * m * (Vx**2 + Vy**2 + Vz**2) + sp.Rational(1, 2) * I_th * th.diff(t) ** 2 \
        + sp.Rational(1, 2) * I_psi * psi.diff(t) ** 2
    L = T - m * g * h * sp.cos(th)
    thd = th.diff(t)
    el = sp.diff(L.diff(thd), t) - L.diff(th)
    # after differentiating, the rear contact's acceleration enters through d/dt of p_dot
    el = el.subs({px.diff(t, 2): sp.diff(v * sp.cos(psi), t), py.diff(t, 2): sp.diff(v * sp.sin(psi), t)})
    el = el.subs(subs_p)
    syms = sp.symbols("th thd thdd psi psid psidd v vd")
    rep = {th.diff(t, 2): syms[2], thd: syms[1], psi.diff(t, 2): syms[5], psi.diff(t): syms[4],
           v.diff(t): syms[7]}
    el = el.subs(rep).subs({th: syms[0], psi: syms[3], v: syms[6]})
    f = sp.lambdify((m, h, r, g, I_th, I_psi) + syms, sp.simplify(el), "numpy")
    return f


@pytest.fixture(scope="module")
def el_residual():
    return _symbolic_roll_equation()


def test_euler_lagrange_matches_corrected_model(el_residual):
    """tau from the symbolic EL equation equals M thdd - C cos th - G sin th (corrected sign)."""
    rng = np.random.default_rng(7)
    for _ in range(200):
        m, h, r, g = rng.uniform(5, 30), rng.uniform(0.1, 1.0), rng.uniform(0.0, 1.0), rng.uniform(9, 10)
        I_th, I_psi = rng.uniform(0.1, 2), rng.uniform(0.1, 2)
        th, thd, thdd = rng.uniform(-1.2, 1.2), rng.normal(0, 2), rng.normal(0, 5)
        psi, psid, psidd, v, vd = rng.uniform(-3, 3), rng.normal(0, 1), rng.normal(0, 2), rng.uniform(0, 8), rng.normal()
        tau_symbolic = el_residual(m, h, r, g, I_th, I_psi, th, thd, thdd, psi, psid, psidd, v, vd)
        M = model.total_roll_inertia(I_th, m, h)
        C = model.centrifugal_torque(m, h, r, psid, psidd, v, np.sin(th), model.CORRECTED)
        G = model.gravity_torque(m, h, g)
        # M thdd = tau + C cos th + G sin th  =>  tau = M thdd - C cos th - G sin th
        tau_model = M * thdd - C * np.cos(th) - G * np.sin(th)
        assert tau_model == pytest.approx(tau_symbolic, rel=1e-10, abs=1e-9)
        # and roll_acceleration inverts it
        assert model.roll_acceleration(np.cos(th), np.sin(th), tau_symbolic, M, C, G) == pytest.approx(thdd, rel=1e-9,
                                                                                                       abs=1e-9)


def test_paper_as_printed_differs_by_the_sign_of_the_centrifugal_offset_term(el_residual):
    """The printed (v - h psi_d sin th) is off by 2 m h^2 psi_d^2 sin th cos th from the derivation."""
    m, h, r, g, I_th, I_psi = 14.0, 0.34, 0.63, 9.81, 0.54, 1.0
    th, thd, thdd, psi, psid, psidd, v, vd = 0.3, 0.1, 0.2, 0.0, 0.8, 0.1, 4.0, 0.5
    tau = el_residual(m, h, r, g, I_th, I_psi, th, thd, thdd, psi, psid, psidd, v, vd)
    M, G = model.total_roll_inertia(I_th, m, h), model.gravity_torque(m, h, g)
    C_printed = model.centrifugal_torque(m, h, r, psid, psidd, v, np.sin(th), model.PAPER_AS_PRINTED)
    tau_printed = M * thdd - C_printed * np.cos(th) - G * np.sin(th)
    assert tau_printed - tau == pytest.approx(2 * m * h**2 * psid**2 * np.sin(th) * np.cos(th), rel=1e-12)


def test_karnopp_roll_model_with_zero_yaw_pitch_inertia_term():
    """Karnopp's 1-dof roll model (sign flipped to ours) with I3 - I2 = 0 is the corrected model."""
    m, h, a, g, I1 = 14.0, 0.34, 0.63, 9.81, 0.54
    rng = np.random.default_rng(1)
    for _ in range(50):
        th, psid, psidd, v, tau = rng.uniform(-1, 1), rng.normal(), rng.normal(), rng.uniform(0, 6), rng.normal(0, 20)
        # (I1 + m h^2) thdd - m h^2 psid^2 sin cos - m g h sin - m h cos (a psidd + v psid) = tau
        thdd_k = (tau + m * h**2 * psid**2 * np.sin(th) * np.cos(th) + m * g * h * np.sin(th)
                  + m * h * np.cos(th) * (a * psidd + v * psid)) / (I1 + m * h**2)
        C = model.centrifugal_torque(m, h, a, psid, psidd, v, np.sin(th), model.CORRECTED)
        thdd = model.roll_acceleration(np.cos(th), np.sin(th), tau, model.total_roll_inertia(I1, m, h), C,
                                       model.gravity_torque(m, h, g))
        assert thdd == pytest.approx(thdd_k, rel=1e-12)


def test_paper_check_values():
    """docs/model.md, section 4: M = 2.1584 kg m^2, G = 46.696 N m for Table I."""
    assert model.total_roll_inertia(0.54, 14.0, 0.34) == pytest.approx(2.1584, abs=5e-5)
    assert model.gravity_torque(14.0, 0.34, 9.81) == pytest.approx(46.696, abs=5e-4)


def test_yaw_maps_match_differentiation_of_map1():
    """psi_dd is the time derivative of psi_d (Map1) and equals the paper's Map2."""
    t = sp.symbols("t")
    wb = sp.Rational(84, 100)
    v = 2 + sp.sin(t)
    delta = sp.Rational(1, 10) * sp.cos(2 * t)
    psid = v * sp.tan(delta) / wb
    psidd = sp.diff(psid, t)
    map2 = v / wb * sp.diff(delta, t) * (1 + sp.tan(delta) ** 2) + sp.diff(v, t) / wb * sp.tan(delta)
    for tv in np.linspace(0, 5, 11):
        vv, vdv = float(v.subs(t, tv)), float(sp.diff(v, t).subs(t, tv))
        dv, ddv = float(delta.subs(t, tv)), float(sp.diff(delta, t).subs(t, tv))
        a, b = model.yaw_rates(vv, vdv, model.kinematic_curvature(np.tan(dv), 0.84),
                               model.kinematic_curvature(model.tan_rate(ddv, np.tan(dv)), 0.84))
        assert a == pytest.approx(float(psid.subs(t, tv)), rel=1e-12)
        assert b == pytest.approx(float(psidd.subs(t, tv)), rel=1e-10, abs=1e-12)
        assert b == pytest.approx(float(map2.subs(t, tv)), rel=1e-10, abs=1e-12)


def test_centrifugal_torque_is_affine_in_sin_theta():
    """The engine splits C = c1 + c2 sin(theta); this must stay exact if the model changes."""
    rng = np.random.default_rng(3)
    for _ in range(50):
        args = rng.uniform(0.1, 2, 6)
        s = rng.uniform(-1, 1)
        for sign in (model.CORRECTED, model.PAPER_AS_PRINTED):
            c0 = model.centrifugal_torque(*args, 0.0, sign)
            c1 = model.centrifugal_torque(*args, 1.0, sign)
            assert model.centrifugal_torque(*args, s, sign) == pytest.approx(c0 + s * (c1 - c0), rel=1e-12, abs=1e-12)


def test_pd_and_fl_pd_laws():
    assert model.pd_torque(0.1, -0.2, 300.0, 80.0) == pytest.approx(-300 * 0.1 + 80 * 0.2)
    th = 0.2
    tau = model.pd_torque(th, 0.0, 300.0, 80.0) + model.linearizing_torque(np.cos(th), np.sin(th), 5.0, 40.0)
    assert tau == pytest.approx(-60.0 - 5.0 * np.cos(th) - 40.0 * np.sin(th))


def test_linear_loop_helpers():
    M, kd, k = 2.1584, 80.0, 300.0
    p = model.linear_poles(M, kd, k)
    for s in p:
        assert abs(M * s * s + kd * s + k) < 1e-9
    assert p[0].real > p[1].real
    assert model.damping_ratio(M, kd, k) == pytest.approx(80 / (2 * np.sqrt(300 * M)))
    assert model.default_settle_time(M, kd, k) == pytest.approx(-5 / p[0].real)
    assert model.default_settle_time(M, kd, -1.0) == 0.0
    assert np.isnan(model.damping_ratio(M, kd, -1.0))


def test_model_sign_refuses_an_unknown_variant():
    assert model.model_sign("corrected") == 1.0 and model.model_sign("paper-as-printed") == -1.0
    for bad in ("paper", "Corrected", "", "paper as printed"):
        with pytest.raises(ValueError, match="unknown model variant"):
            model.model_sign(bad)
