"""Karnopp's one-body roll equation as a plant of the engine.

The paper's one-body model (:mod:`escooter_cli.plants.one_body`) with the body's full
central inertia tensor diag(I_theta, I_yy, I_zz) (principal axes x forward, y lateral, z up
when upright; Karnopp, "Vehicle Stability", 2004):

.. math:: M \\ddot\\theta = \\tau + C \\cos\\theta + G \\sin\\theta
          + (I_{yy} - I_{zz}) \\dot\\psi^2 \\sin\\theta \\cos\\theta .

Since the last term is (k sin theta) cos theta with k = (I_yy - I_zz) psi'^2
(:func:`escooter_cli.model.karnopp_coefficient`), it joins the centrifugal torque:

.. math:: C = c_1 + (c_2 + k) \\sin\\theta ,

so the equation keeps the paper's form, C (and with it U = sqrt(C^2 + G^2), the L1 and
the tight bounds, and the a priori bounds through disturbance_coefficients) includes the
term exactly, and every bound stays rigorous for this plant. With I_yy = I_zz, k = 0 and
the plant gives the paper plant's numbers bit for bit. The controllers keep the paper's
model (they do not know the term): that is the model-form error this plant measures.

The functions follow the plant interface of :mod:`escooter_cli.plants`.
"""

from __future__ import annotations

from .. import model
from ..layout import Layout
from . import one_body

#: Parameter columns the plant reads: the paper plant's, and the two further central moments.
PARAMETERS = one_body.PARAMETERS + ("pitch_inertia", "yaw_inertia")

#: Rows of the per-run constant table: the paper plant's rows (same indices, so that its
#: functions read them), then I_yy - I_zz.
CONSTANTS = Layout("CONSTANTS", one_body.CONSTANTS.names + ("inertia_difference",), __name__)
K = CONSTANTS.rows

#: The coefficients of C = c1 + c2 sin(theta) at a stage time (c2 includes Karnopp's k).
COEFFICIENTS = ("c1", "c2")

#: States beyond theta and theta_dot: none.
STATES = ()


def constants(column) -> dict:
    """The plant's per-run constants from parameter columns (``column(name)`` -> array)."""
    rows = one_body.constants(column)
    rows["inertia_difference"] = column("pitch_inertia") - column("yaw_inertia")
    return rows


def linear_terms(column):
    """M [kg m^2] and G [N m] of the linearised upright loop: the paper plant's (Karnopp's
    term is of second order in psi' and vanishes in straight running)."""
    return one_body.linear_terms(column)


def initial_states(P, i):
    """The states beyond theta, theta_dot at t = 0 (none)."""
    return ()


def coefficients(P, i, u):
    """(c1, c2 + k) [N m] of C = c1 + (c2 + k) sin(theta) for run i at inputs u = (v, v_dot, x, y)."""
    c1, c2 = one_body.coefficients(P, i, u)
    v, v_dot, x, y = u
    q = P[K.curvature_per_input, i]
    psi_dot, _ = model.yaw_rates(v, v_dot, x * q, y * q)
    k = model.karnopp_coefficient(P[K.inertia_difference, i], 0.0, psi_dot)
    return c1, c2 + k


def acceleration(P, i, c, sin_theta, cos_theta, theta_dot, z, tau):
    """theta'' [rad/s^2], C [N m] (Karnopp's term included) and the rates of the further
    states (none) under the torque tau [N m] on the frame."""
    return one_body.acceleration(P, i, c, sin_theta, cos_theta, theta_dot, z, tau)


def disturbance_coefficients(P, i, c):
    """(c1, c2 + k) [N m] with C = c1 + (c2 + k) sin(theta) at every roll angle."""
    return c[0], c[1]


def roll_terms(P, i, c, sin_theta, cos_theta, theta_dot, z):
    """M [kg m^2] and D = C cos theta + G sin theta [N m] of M theta'' = tau + D (Karnopp's
    term within C)."""
    return one_body.roll_terms(P, i, c, sin_theta, cos_theta, theta_dot, z)


def acceleration_from(P, i, c, sin_theta, cos_theta, theta_dot, z, terms, tau):
    """:func:`acceleration` given its :func:`roll_terms`."""
    return one_body.acceleration_from(P, i, c, sin_theta, cos_theta, theta_dot, z, terms, tau)
