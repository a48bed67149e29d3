"""Karnopp's roll equation against a symbolic derivation from the one-body Lagrangian.

The body's full central inertia tensor diag(I_theta, I_yy, I_zz) in its principal axes
(x forward, y lateral, z up when upright): the paper's model keeps only I_theta (and a
constant yaw inertia), Karnopp's (Vehicle Stability, 2004) keeps the yaw-pitch term.
"""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

from escooter_cli import model


@pytest.fixture(scope="module")
def residual():
    """tau = d/dt dL/dtheta_d - dL/dtheta for the paper's COM kinematics and the rotating tensor.

    COM: P = (p_x + r cos psi + h sin th sin psi, p_y + r sin psi - h sin th cos psi, h cos th),
    p_dot = v (cos psi, sin psi) (the rear contact follows the path). Angular velocity: yaw
    about the vertical, roll about the heading; in the body's axes (rolled by theta about
    x) omega = (th_d, psi_d sin th, psi_d cos th) up to the signs of y and z, which the
    squares below do not see.
    """
    t = sp.symbols("t")
    m, h, r, g, Ix, Iy, Iz = sp.symbols("m h r g I_x I_y I_z", positive=True)
    th, psi, v = (sp.Function(n)(t) for n in ("theta", "psi", "v"))
    px, py = sp.Function("p_x")(t), sp.Function("p_y")(t)
    X = px + r * sp.cos(psi) + h * sp.sin(th) * sp.sin(psi)
    Y = py + r * sp.sin(psi) - h * sp.sin(th) * sp.cos(psi)
    Z = h * sp.cos(th)
    sub_p = {px.diff(t): v * sp.cos(psi), py.diff(t): v * sp.sin(psi)}
    V = [c.diff(t).subs(sub_p) for c in (X, Y, Z)]
    # the body frame: R = Rz(psi) Rx(theta); omega in body axes from R^T R_dot
    Rz = sp.Matrix([[sp.cos(psi), -sp.sin(psi), 0], [sp.sin(psi), sp.cos(psi), 0], [0, 0, 1]])
    Rx = sp.Matrix([[1, 0, 0], [0, sp.cos(th), -sp.sin(th)], [0, sp.sin(th), sp.cos(th)]])
    R = Rz * Rx
    W = sp.simplify(R.T * R.diff(t))
    om = sp.Matrix([W[2, 1], W[0, 2], W[1, 0]])
    T = sp.Rational(1, 2) * m * sum(c**2 for c in V) + sp.Rational(1, 2) * (Ix * om[0]**2 + Iy * om[1]**2
                                                                           + Iz * om[2]**2)
    L = T - m * g * h * sp.cos(th)
    el = sp.diff(L.diff(th.diff(t)), t) - L.diff(th)
    el = el.subs({px.diff(t, 2): sp.diff(v * sp.cos(psi), t), py.diff(t, 2): sp.diff(v * sp.sin(psi), t)})
    el = el.subs(sub_p)
    s = sp.symbols("th thd thdd psi psid psidd v vd")
    el = el.subs({th.diff(t, 2): s[2], th.diff(t): s[1], psi.diff(t, 2): s[5], psi.diff(t): s[4],
                  v.diff(t): s[7]}).subs({th: s[0], psi: s[3], v: s[6]})
    return sp.lambdify((m, h, r, g, Ix, Iy, Iz) + s, sp.simplify(el), "numpy")


def test_karnopp_term_from_the_lagrangian_with_the_full_inertia_tensor(residual):
    """M th'' = tau + C cos th + G sin th + (I_yy - I_zz) psi'^2 sin th cos th (corrected C)."""
    rng = np.random.default_rng(11)
    for _ in range(200):
        m, h, r, g = rng.uniform(5, 30), rng.uniform(0.1, 1.0), rng.uniform(0, 1), rng.uniform(9, 10)
        Ix, Iy, Iz = rng.uniform(0.1, 2, 3)
        th, thd, thdd = rng.uniform(-1.3, 1.3), rng.normal(0, 2), rng.normal(0, 5)
        psi, psid, psidd, v, vd = rng.uniform(-3, 3), rng.normal(0, 2), rng.normal(0, 2), rng.uniform(0, 8), rng.normal()
        tau = residual(m, h, r, g, Ix, Iy, Iz, th, thd, thdd, psi, psid, psidd, v, vd)
        M = model.total_roll_inertia(Ix, m, h)
        C = model.centrifugal_torque(m, h, r, psid, psidd, v, np.sin(th), model.CORRECTED)
        G = model.gravity_torque(m, h, g)
        k = model.karnopp_torque(Iy, Iz, psid, np.sin(th), np.cos(th))
        assert model.roll_acceleration(np.cos(th), np.sin(th), tau + k, M, C, G) == pytest.approx(thdd, rel=1e-9,
                                                                                                  abs=1e-9)


def test_karnopp_term_vanishes_for_equal_moments_and_is_bounded():
    rng = np.random.default_rng(3)
    assert model.karnopp_torque(0.8, 0.8, 3.0, 0.5, 0.8) == 0.0
    for _ in range(100):
        iy, iz, psid, th = rng.uniform(0, 3), rng.uniform(0, 3), rng.normal(0, 3), rng.uniform(-3, 3)
        assert abs(model.karnopp_torque(iy, iz, psid, np.sin(th), np.cos(th))) <= \
            model.karnopp_torque_bound(iy, iz, psid) * (1 + 1e-12)
    # attained at 45 degrees
    assert model.karnopp_torque(2.0, 0.5, 2.0, np.sin(np.pi / 4), np.cos(np.pi / 4)) == pytest.approx(
        model.karnopp_torque_bound(2.0, 0.5, 2.0))
