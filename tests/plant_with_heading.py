"""A plant for the tests of the plant interface: the paper's one-body roll model plus two
further states that do not act on the roll, the heading psi and the travelled distance s
(psi' = v kappa, s' = v), so that the engine's integration of a plant's own states can be
checked against closed forms."""

from __future__ import annotations

from escooter_cli.plants import one_body

PARAMETERS = one_body.PARAMETERS
CONSTANTS = one_body.CONSTANTS
K = one_body.K
COEFFICIENTS = ("c1", "c2", "speed", "yaw_rate")
STATES = ("heading", "distance")
constants = one_body.constants
linear_terms = one_body.linear_terms


def initial_states(P, i):
    return 0.0, 0.0


def coefficients(P, i, u):
    c1, c2 = one_body.coefficients(P, i, u)
    v, v_dot, x, y = u
    return c1, c2, v, v * (x * P[K.curvature_per_input, i])


def acceleration(P, i, c, sin_theta, cos_theta, theta_dot, z, tau):
    theta_ddot, c_true, _ = one_body.acceleration(P, i, (c[0], c[1]), sin_theta, cos_theta, theta_dot, (), tau)
    return theta_ddot, c_true, (c[3], c[2])


def disturbance_coefficients(P, i, c):
    return c[0], c[1]


def roll_terms(P, i, c, sin_theta, cos_theta, theta_dot, z):
    return one_body.roll_terms(P, i, (c[0], c[1]), sin_theta, cos_theta, theta_dot, ())


def acceleration_from(P, i, c, sin_theta, cos_theta, theta_dot, z, terms, tau):
    return acceleration(P, i, c, sin_theta, cos_theta, theta_dot, z, tau)
