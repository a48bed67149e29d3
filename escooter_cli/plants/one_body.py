"""The paper's one-body roll model as a plant of the engine (Lin, Jafari, Liu 2024).

The scooter is one rigid body leaning about the line through its wheel contacts; the
steering sets the yaw rate kinematically (:mod:`escooter_cli.model`):

.. math:: M \\ddot\\theta = \\tau + C \\cos\\theta + G \\sin\\theta, \\quad
          C = c_1 + c_2 \\sin\\theta,

where c1 = m h (r psi'' + psi' v) and c2 = sigma m h^2 psi'^2 depend on the inputs only,
so the engine evaluates them once per stage time. sigma (the parameter column ``sign``,
set by the scenario's ``model``) is +1 for the corrected model and -1 for the equation as
printed in the paper.

The functions follow the plant interface of :mod:`escooter_cli.plants`. They are plain
functions; the engine compiles them.
"""

from __future__ import annotations

from .. import model
from ..layout import Layout

#: Parameter columns the plant reads (the true scooter, and gravity).
PARAMETERS = ("mass", "com_height", "com_distance", "roll_inertia", "wheelbase", "gravity")
# (and the engine's columns alpha, the planner's steering factor, and sign, the model's sign)

#: Rows of the plant's per-run constant table.
CONSTANTS = Layout("CONSTANTS", ("total_inertia", "gravity_torque", "mass", "com_height", "com_distance",
                                 "curvature_per_input", "sign"), __name__)
K = CONSTANTS.rows

#: The coefficients of C = c1 + c2 sin(theta) at a stage time.
COEFFICIENTS = ("c1", "c2")

#: States beyond theta and theta_dot: none.
STATES = ()


def constants(column) -> dict:
    """The plant's per-run constants from parameter columns (``column(name)`` -> array).

    ``curvature_per_input`` turns the planner's steering series into the curvature the
    rear wheel follows: tan(delta) = alpha x on the true wheelbase w_b, so
    kappa = kinematic_curvature(alpha, w_b) x.
    """
    M, G = linear_terms(column)
    return {"total_inertia": M, "gravity_torque": G, "mass": column("mass"), "com_height": column("com_height"),
            "com_distance": column("com_distance"),
            "curvature_per_input": model.kinematic_curvature(column("alpha"), column("wheelbase")),
            "sign": column("sign")}


def linear_terms(column):
    """M [kg m^2] and G [N m] of the linearised upright M theta'' = tau + G theta + ..."""
    return (model.total_roll_inertia(column("roll_inertia"), column("mass"), column("com_height")),
            model.gravity_torque(column("mass"), column("com_height"), column("gravity")))


def initial_states(P, i):
    """The states beyond theta, theta_dot at t = 0 (none)."""
    return ()


def coefficients(P, i, u):
    """(c1, c2) [N m] of C = c1 + c2 sin(theta) for run i at inputs u = (v, v_dot, x, y)."""
    v, v_dot, x, y = u
    q = P[K.curvature_per_input, i]
    psi_dot, psi_ddot = model.yaw_rates(v, v_dot, x * q, y * q)
    m = P[K.mass, i]
    h = P[K.com_height, i]
    r = P[K.com_distance, i]
    sign = P[K.sign, i]
    c1 = model.centrifugal_torque(m, h, r, psi_dot, psi_ddot, v, 0.0, sign)
    c2 = model.centrifugal_torque(m, h, r, psi_dot, psi_ddot, v, 1.0, sign) - c1
    return c1, c2


def acceleration(P, i, c, sin_theta, cos_theta, theta_dot, z, tau):
    """theta'' [rad/s^2], C [N m] and the rates of the further states (none) under the
    torque tau [N m] on the frame, with the coefficients c of the stage time."""
    c_true = c[0] + c[1] * sin_theta
    theta_ddot = model.roll_acceleration(cos_theta, sin_theta, tau, P[K.total_inertia, i], c_true,
                                         P[K.gravity_torque, i])
    return theta_ddot, c_true, ()


def disturbance_coefficients(P, i, c):
    """(c1, c2) [N m] with C = c1 + c2 sin(theta) at every roll angle (the a priori bounds)."""
    return c[0], c[1]


def roll_terms(P, i, c, sin_theta, cos_theta, theta_dot, z):
    """M [kg m^2] and D = C cos theta + G sin theta [N m] of M theta'' = tau + D, D the roll
    torque on the frame besides the actuator's."""
    return P[K.total_inertia, i], model.fma(model.fma(c[1], sin_theta, c[0]), cos_theta,
                                            P[K.gravity_torque, i] * sin_theta)


def acceleration_from(P, i, c, sin_theta, cos_theta, theta_dot, z, terms, tau):
    """:func:`acceleration` given its :func:`roll_terms` (evaluated as acceleration does, so
    that the two give the same bits; the terms cost nothing to recompute here)."""
    return acceleration(P, i, c, sin_theta, cos_theta, theta_dot, z, tau)
