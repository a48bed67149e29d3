"""Derived physics the engine calls (escooter_cli.model), each against something independent:
a root finder, a closed form, the amplitude of a sinusoid, the roots of a polynomial."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from escooter_cli import model


def test_lean_equilibrium_solves_the_balance():
    rng = np.random.default_rng(0)
    for _ in range(100):
        c1, c2, G = rng.normal(0, 30), rng.normal(0, 10), rng.uniform(20, 80)
        exact = brentq(lambda t: (c1 + c2 * np.sin(t)) * np.cos(t) + G * np.sin(t), -1.4, 1.4, xtol=1e-15)
        guess = model.lean_equilibrium_estimate(c1, G)
        assert model.lean_equilibrium(c1, c2, G, guess, 4) == pytest.approx(exact, abs=1e-12)
        assert model.lean_equilibrium_estimate(c1, G) == pytest.approx(
            brentq(lambda t: c1 * np.cos(t) + G * np.sin(t), -1.5, 1.5, xtol=1e-15), abs=1e-14)


def test_reference_filter_is_critically_damped():
    """theta_f'' = w^2 (theta_d - theta_f) - 2 w theta_f' from rest: theta_f = theta_d (1 - (1 + w t) e^{-w t})."""
    w, td = 2 * np.pi * 3.0, 0.3
    t = np.linspace(0, 2, 41)
    sol = solve_ivp(lambda _, y: [y[1], model.reference_acceleration(td, y[0], y[1], w)], (0, 2), [0, 0],
                    t_eval=t, rtol=1e-12, atol=1e-14)
    assert np.allclose(sol.y[0], td * (1 - (1 + w * t) * np.exp(-w * t)), atol=1e-10)


def test_wheel_torque_at_the_speed_limit_holds_the_wheel_speed():
    """With t_m from the formula, M theta'' = D - t_m and I_w (omega_w + theta')' = t_m give
    omega_w' = t_m / I_w - theta'' = 0."""
    rng = np.random.default_rng(1)
    D, M, Iw = rng.normal(0, 40, 50), rng.uniform(1, 3, 50), rng.uniform(0.01, 0.1, 50)
    tm = model.wheel_torque_at_speed_limit(D, M, Iw)
    assert np.allclose(tm / Iw - (D - tm) / M, 0.0, atol=1e-12)


def test_effective_disturbance_is_the_amplitude_of_the_uncancelled_torque():
    """sup over theta of |C~ cos theta + G~ sin theta| = sqrt(C~^2 + G~^2) (beta = 0), and
    the roll-bias terms bound the controller's sine and PD errors."""
    th = np.linspace(-np.pi, np.pi, 200001)
    for ct, gt in ((3.0, -4.0), (0.0, 2.5), (-7.0, 0.0)):
        assert model.effective_disturbance(ct * ct, gt, 0.0) == pytest.approx(
            np.max(np.abs(ct * np.cos(th) + gt * np.sin(th))), rel=1e-9)
    for b in (0.01, -0.2, 0.7):
        angle, const = model.measurement_bias_terms(300.0, 80.0, b, 0.05)
        assert angle == pytest.approx(np.max(np.abs(np.sin(th) - np.sin(th + b))), rel=1e-9)
        assert const == pytest.approx(300.0 * abs(b) + 80.0 * 0.05)
    assert model.bias_margin(9.0, 4.0, 0.1, 2.0) == pytest.approx(5.0 * 0.1 + 2.0)


def test_apriori_terms_bound_every_roll_angle():
    rng = np.random.default_rng(2)
    th = np.linspace(-np.pi, np.pi, 2001)
    for _ in range(50):
        c1, c2, e1, e2 = rng.normal(0, 20, 4)
        b = rng.normal(0, 0.05)
        angle, _ = model.measurement_bias_terms(0.0, 0.0, b, 0.0)
        cmax, ehat = model.apriori_terms(c1, c2, e1, e2, angle)
        assert np.all(np.abs((c1 + c2 * np.sin(th)) - (e1 + e2 * np.sin(th + b))) <= cmax * (1 + 1e-12))
        assert np.all(np.abs(e1 + e2 * np.sin(th)) <= ehat * (1 + 1e-12))


def test_damping_discriminant_tells_the_damping_case():
    for M, kd, k in ((1.5, 80.0, 300.0), (1.5, 10.0, 300.0), (1.0, 2.0, 1.0)):
        disc = model.damping_discriminant(M, kd, k)
        roots = np.roots([M, kd, k])
        if disc < 0:
            assert np.all(np.abs(roots.imag) > 0)
        elif disc > 0:
            assert np.all(roots.imag == 0) and roots[0] != roots[1]
        else:
            assert roots[0] == pytest.approx(roots[1])
