"""Roll dynamics of the riderless scooter and the two balancing laws.

Plain functions of floats or numpy arrays, with no state. The engine compiles these very
functions with numba, so the simulator, the reference solutions used in tests and
benchmarks, and the post-processing share one implementation of the model.

Conventions (docs/model.md, section 1): theta > 0 leans the COM to the right of the heading; delta > 0
turns left; a left turn pushes the COM outward, C > 0.

.. math::

    M \\ddot\\theta = \\tau + C \\cos\\theta + G \\sin\\theta, \\quad M = I_\\theta + m h^2,
    \\quad G = m g h,

    C = m h r \\ddot\\psi + m h \\dot\\psi (v + \\sigma h \\dot\\psi \\sin\\theta),

with sigma = +1 for the corrected model (re-derived from the paper's COM kinematics) and
sigma = -1 for the equation as printed in the paper (Lin, Jafari, Liu 2024, eq. Dynamics).
"""

from __future__ import annotations

import numpy as np

CORRECTED = 1.0
PAPER_AS_PRINTED = -1.0


def fma(a, b, c):
    """a * b + c. Plain arithmetic here; the engine's compiled code evaluates it as one
    fused multiply-add (a single rounding), which is exact by definition and therefore
    gives the same bits in every process and on every core."""
    return a * b + c


def sin_cos(x):
    """sin x and cos x. The engine's compiled code evaluates them by a branch-free
    polynomial (accurate to about one unit in the last place), so that loops over runs
    vectorise."""
    return np.sin(x), np.cos(x)


def model_sign(variant: str) -> float:
    """sigma for a scenario's ``model`` key: +1 for ``corrected``, -1 for ``paper-as-printed``.

    Raises
    ------
    ValueError
        For any other name (an unknown variant is never taken for one of the two).
    """
    signs = {"corrected": CORRECTED, "paper-as-printed": PAPER_AS_PRINTED}
    try:
        return signs[variant]
    except KeyError:
        raise ValueError(f"unknown model variant {variant!r}; use one of {', '.join(signs)}") from None


def kinematic_curvature(tan_delta, wheelbase):
    """kappa = tan(delta) / w_b  [1/m]: the curvature the rear contact point follows."""
    return tan_delta / wheelbase


def yaw_rates(v, v_dot, curvature, curvature_rate):
    r"""Yaw rate and yaw acceleration of the rear contact point (paper eqs. Map1, Map2).

    .. math:: \dot\psi = v \kappa, \qquad \ddot\psi = v \dot\kappa + \dot v \kappa,
              \qquad \kappa = \tan\delta / w_b,

    which is the paper's Map1 and Map2, since
    d(tan delta)/dt = delta_dot (1 + tan^2 delta).

    Parameters
    ----------
    v : speed [m/s]; v_dot : dv/dt [m/s^2]
    curvature : tan(delta) / w_b [1/m]; curvature_rate : its time derivative [1/(m s)]

    Returns
    -------
    psi_dot [rad/s], psi_ddot [rad/s^2]
    """
    return v * curvature, fma(v, curvature_rate, v_dot * curvature)


def tan_rate(delta_dot, tan_delta):
    """d(tan delta)/dt = delta_dot (1 + tan^2 delta)  [1/s] from the steering rate [rad/s]."""
    return delta_dot * (1.0 + tan_delta * tan_delta)


def centrifugal_torque(mass, com_height, com_distance, psi_dot, psi_ddot, v, sin_theta, sign):
    """C = m h r psi_ddot + m h psi_dot (v + sign h psi_dot sin theta)  [N m].

    Parameters
    ----------
    mass [kg], com_height h [m], com_distance r [m], psi_dot [rad/s], psi_ddot [rad/s^2],
    v [m/s], sin_theta [1], sign: +1 corrected, -1 as printed in the paper.
    """
    return mass * com_height * fma(com_distance, psi_ddot, psi_dot * fma(sign * com_height * psi_dot, sin_theta, v))


def gravity_torque(mass, com_height, gravity):
    """G = m g h  [N m]."""
    return mass * gravity * com_height


def total_roll_inertia(roll_inertia, mass, com_height):
    """M = I_theta + m h^2  [kg m^2], roll inertia about the ground contact line."""
    return roll_inertia + mass * (com_height * com_height)


def roll_acceleration(cos_theta, sin_theta, tau, total_inertia, c_term, g_term):
    """theta_ddot = (tau + C cos theta + G sin theta) / M  [rad/s^2] (eq. DynPardef).

    Takes cos and sin of theta so that callers evaluating them once can share them.
    """
    # multiplied by the reciprocal: compiled code computes 1/M once for the four RK4 stages
    return fma(c_term, cos_theta, fma(g_term, sin_theta, tau)) * (1.0 / total_inertia)


def pd_torque(theta_m, theta_dot_m, kp, kd):
    """tau = -K_d theta_dot - K_p theta  [N m] (eq. PD), on measured roll and roll rate."""
    return -fma(kd, theta_dot_m, kp * theta_m)


def linearizing_torque(cos_m, sin_m, c_hat, g_hat):
    """-C^ cos theta - G^ sin theta  [N m]: what FL-PD adds to the PD torque (eq. PD+FL).

    cos_m, sin_m are the cosine and sine of the measured roll; c_hat, g_hat the
    controller's C^ and G^ [N m]. FL-PD: tau = pd_torque(...) + linearizing_torque(...).
    """
    return -fma(c_hat, cos_m, g_hat * sin_m)


def measurement_bias_terms(kp, kd, roll_bias, roll_rate_bias):
    """The parts of the disturbance that roll-sensor biases add [1], [N m].

    With a roll bias b the controller's sine is off by at most
    |sin theta - sin(theta + b)| <= 2 |sin(b / 2)|, and its PD terms by K_p |b| + K_d |b_rate|.

    Returns
    -------
    bias_angle = 2 |sin(b / 2)| [1], bias_const = K_p |b| + K_d |b_rate| [N m]
    """
    return 2.0 * np.abs(np.sin(0.5 * roll_bias)), kp * np.abs(roll_bias) + kd * np.abs(roll_rate_bias)


def bias_margin(c_hat_sq, g_hat, bias_angle, bias_const):
    """beta = U^ 2|sin(b/2)| + K_p |b| + K_d |b_rate| [N m], U^ = sqrt(C^^2 + G^^2).

    What roll-sensor biases add to the disturbance of the bounds, from C^^2 [N^2 m^2],
    G^ [N m] and the terms of :func:`measurement_bias_terms`.
    """
    return np.sqrt(c_hat_sq + g_hat * g_hat) * bias_angle + bias_const


def half_sine_peak(impulse, duration):
    """The peak [N m] of a half-sine torque pulse of impulse J [N m s] over duration T [s].

    tau(t) = A sin(pi t / T) on [0, T] integrates to 2 A T / pi, so A = pi J / (2 T); no
    impulse (J = 0) gives A = 0 whatever T.
    """
    j, dur = np.broadcast_arrays(np.asarray(impulse, dtype=float), np.asarray(duration, dtype=float))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(j == 0, 0.0, 0.5 * np.pi * j / dur)


def shimmy_angle(amplitude, omega, phase, t):
    """The handlebar shimmy delta_s = A sin(omega t + phi) [rad] and its first two time
    derivatives [rad/s], [rad/s^2] (closed form, no differencing).

    Parameters
    ----------
    amplitude A [rad], omega [rad/s], phase phi [rad], t [s]
    """
    s, c = sin_cos(fma(omega, t, phase))
    return amplitude * s, amplitude * omega * c, -(amplitude * omega * omega * s)


def steering_with_shimmy(tan0, tan0_rate, tan0_acc, shimmy, shimmy_rate, shimmy_acc):
    """tan(delta + delta_s) and its first two time derivatives from those of the planner's
    tan(delta) and the shimmy delta_s (:func:`shimmy_angle`), |delta_s| <= pi/4.

    With T0 = tan(delta), delta' = T0' / (1 + T0^2) and
    delta'' = (T0'' - 2 T0 T0' delta') / (1 + T0^2); the sum's tangent is
    T = (T0 + tan delta_s) / (1 - T0 tan delta_s), and with w = delta' + delta_s',
    T' = (1 + T^2) w and T'' = (1 + T^2) (delta'' + delta_s'') + 2 T T' w.
    """
    sn, cs = sin_cos(shimmy)
    ts = sn / cs
    q = 1.0 / (1.0 + tan0 * tan0)
    d_rate = tan0_rate * q
    d_acc = (tan0_acc - 2.0 * tan0 * tan0_rate * d_rate) * q
    tan = (tan0 + ts) / (1.0 - tan0 * ts)
    sec2 = 1.0 + tan * tan
    w = d_rate + shimmy_rate
    tan_rate = sec2 * w
    tan_acc = fma(sec2, d_acc + shimmy_acc, 2.0 * tan * tan_rate * w)
    return tan, tan_rate, tan_acc


def effective_disturbance(c_tilde_sq, g_tilde, beta):
    """U~ = sqrt(C~^2 + G~^2) + beta [N m], the disturbance of the paper's and the L1 bounds.

    C~ = C - C^ and G~ = G - G^ are the parts of C cos theta + G sin theta that the
    controller does not cancel (C^ = G^ = 0 for PD); c_tilde_sq = C~^2 [N^2 m^2]; beta from
    :func:`bias_margin`. Given the supremum of C~^2 along a run (and of C^^2 in beta) it is
    an upper bound of sup U~ (sup(a + b) <= sup a + sup b; exact without a roll bias).
    The tight bound's W = |C~| + beta.
    """
    return np.sqrt(c_tilde_sq + g_tilde * g_tilde) + beta


def apriori_terms(c1, c2, e1, e2, bias_angle):
    """|C - C^| <= cmax for every roll angle, and |C^| <= ehat [N m]: the a priori parts.

    With C = c1 + c2 sin(theta), C^ = e1 + e2 sin(theta^) and |sin theta - sin theta^| <=
    bias_angle (:func:`measurement_bias_terms`), for :func:`effective_disturbance`:
    |C - C^| <= |c1 - e1| + |c2 - e2| + |e2| bias_angle and |C^| <= |e1| + |e2|.

    Returns
    -------
    cmax, ehat [N m]
    """
    return np.abs(c1 - e1) + np.abs(c2 - e2) + np.abs(e2) * bias_angle, np.abs(e1) + np.abs(e2)


def lean_equilibrium_estimate(c1, gravity_term):
    """theta_d ~ -atan(c1 / G) [rad]: the lean balancing C = c1 (exact when C does not
    depend on the roll angle)."""
    return -np.arctan(c1 / gravity_term)


def lean_equilibrium_step(c1, c2, gravity_term, theta):
    """One Newton step towards the root of (c1 + c2 sin t) cos t + G sin t from theta [rad]."""
    s, c = sin_cos(theta)
    f = (c1 + c2 * s) * c + gravity_term * s
    df = c2 * c * c - (c1 + c2 * s) * s + gravity_term * c
    return theta - f / df


def lean_equilibrium(c1, c2, gravity_term, guess, iterations):
    """theta_d with (c1 + c2 sin theta_d) cos theta_d + G sin theta_d = 0 [rad].

    The lean at which the centrifugal torque C = c1 + c2 sin theta balances gravity
    G = gravity_term [N m] (the controller's estimates for the lean reference), by
    ``iterations`` steps of :func:`lean_equilibrium_step` from ``guess`` [rad]: the
    previous value (theta_d moves little in half a step, so two steps reach machine
    precision) or :func:`lean_equilibrium_estimate` with four.
    """
    th = guess
    for _ in range(iterations):
        th = lean_equilibrium_step(c1, c2, gravity_term, th)
    return th


def reference_acceleration(theta_d, theta_f, theta_f_dot, omega):
    """theta_f'' [rad/s^2] of the lean reference's critically damped second-order filter,
    theta_f'' = w^2 (theta_d - theta_f) - 2 w theta_f', natural frequency w = omega [rad/s]."""
    return omega * omega * (theta_d - theta_f) - 2.0 * omega * theta_f_dot


def wheel_torque_at_speed_limit(external_torque, total_inertia, wheel_inertia):
    """The motor torque on a momentum wheel that keeps its speed constant [N m].

    With the motor torque t_m on the wheel (the frame gets -t_m), M theta'' = -t_m + D and
    I_w (omega_w + theta')' = t_m, the wheel's speed relative to the frame is constant
    when t_m = D I_w / (M + I_w); D = C cos theta + G sin theta is the external torque.
    At its speed limit the motor may only slow the wheel, so t_m is limited to this value.
    """
    return external_torque * wheel_inertia / (total_inertia + wheel_inertia)


#: Knots of a motor's torque-speed curve the engine holds per run (a table has at most this many rows).
MOTOR_KNOTS = 8


def motor_drive_torque(speed, knot_speeds, knot_torques):
    """The torque [N m] a motor can deliver while it drives (accelerates) the wheel, at the
    wheel's speed relative to the frame ``speed`` [rad/s].

    The curve is piecewise linear through the knots (knot_speeds [rad/s] increasing from 0,
    knot_torques [N m] >= 0) and holds its last value beyond the last knot. A DC or BLDC
    motor at its voltage limit U has the line T_stall (1 - |w| / w_noload): the back EMF
    k_e |w| leaves (U - k_e |w|) / R of current, which reaches zero at the no-load speed
    w_noload = U / k_e; the knots (0, T_stall), (w_noload, 0) are that line. numpy's
    ``interp`` is the reference of the engine's branch-free evaluation.
    """
    return np.interp(np.abs(speed), knot_speeds, knot_torques)


def motor_torque_limit(motor_torque, speed, drive_torque, peak_torque):
    """The limit [N m] on |motor torque| of a momentum wheel's motor in its quadrant.

    Driving (the motor torque on the wheel has the sign of the wheel's speed relative to
    the frame, so the motor's mechanical power t_m w is positive) the voltage limit binds:
    ``drive_torque``, the curve at that speed (:func:`motor_drive_torque`). Braking (t_m w
    < 0) or at rest the back EMF adds to the supply instead of opposing it, so the voltage
    never limits the current: the current limit does, the one that gives the peak torque
    of the curve (the stall torque of a linear motor). A real drive brakes (regenerates or
    plugs) with up to that current at any speed, which is what this assumes; a drive that
    cannot would need a table of its own for the braking quadrant.
    """
    return np.where(motor_torque * speed > 0.0, drive_torque, peak_torque)


def damping_discriminant(total_inertia, kd, k_eff):
    """K_d^2 - 4 M K_eff: its sign says whether M s^2 + K_d s + K_eff is under- (< 0),
    critically (= 0) or overdamped (> 0)."""
    return kd * kd - 4.0 * total_inertia * k_eff


def upright_stiffness(kp, g_true, g_hat):
    """K_eff of the linearised upright loop M s^2 + K_d s + K_eff: K_p - G + G^ (G^ = 0 for PD)."""
    return kp - g_true + g_hat


def linear_poles(total_inertia, kd, k_eff):
    """Roots of M s^2 + K_d s + K_eff (complex array of two), ordered slowest first."""
    disc = complex(damping_discriminant(total_inertia, kd, k_eff))
    root = np.sqrt(disc)
    p = np.array([(-kd + root) / (2 * total_inertia), (-kd - root) / (2 * total_inertia)])
    return p[np.argsort(-p.real)]


def damping_ratio(total_inertia, kd, k_eff):
    """zeta = K_d / (2 sqrt(K_eff M)); nan when K_eff <= 0 (no oscillator). Scalars or arrays."""
    M, kd, k_eff = np.asarray(total_inertia, float), np.asarray(kd, float), np.asarray(k_eff, float)
    out = np.where(k_eff > 0, kd / (2.0 * np.sqrt(np.where(k_eff > 0, k_eff, 1.0) * M)), np.nan)
    return float(out) if out.ndim == 0 else out


def default_settle_time(total_inertia, kd, k_eff):
    """Five time constants of the slowest pole of M s^2 + K_d s + K_eff [s]; 0 if unstable.

    Works on scalars and arrays alike.
    """
    M, kd, k_eff = np.asarray(total_inertia, float), np.asarray(kd, float), np.asarray(k_eff, float)
    disc = damping_discriminant(M, kd, k_eff)
    slowest = np.where(disc >= 0, (-kd + np.sqrt(np.maximum(disc, 0.0))) / (2.0 * M), -kd / (2.0 * M))
    with np.errstate(divide="ignore"):
        out = np.where(k_eff > 0, 5.0 / -np.where(k_eff > 0, slowest, -1.0), 0.0)
    return float(out) if out.ndim == 0 else out


def karnopp_torque(pitch_inertia, yaw_inertia, psi_dot, sin_theta, cos_theta):
    """(I_yy - I_zz) psi_dot^2 sin theta cos theta  [N m]: Karnopp's yaw-pitch inertia term.

    The one-body roll equation with the body's full central inertia tensor (principal axes
    x forward, y lateral, z up in the upright; I_xz = 0) reads, in our signs,
    M theta_ddot = tau + C cos theta + G sin theta + (I_yy - I_zz) psi_dot^2 sin theta cos theta
    (Karnopp 2004, "Vehicle Stability"); the paper's model drops the last term, which is exact
    when I_yy = I_zz.

    Parameters
    ----------
    pitch_inertia : I_yy, central moment about the lateral axis [kg m^2]
    yaw_inertia : I_zz, central moment about the vertical axis of the upright body [kg m^2]
    psi_dot : yaw rate [rad/s]; sin_theta, cos_theta : of the roll angle [1]
    """
    return karnopp_coefficient(pitch_inertia, yaw_inertia, psi_dot) * (sin_theta * cos_theta)


def karnopp_coefficient(pitch_inertia, yaw_inertia, psi_dot):
    """k = (I_yy - I_zz) psi_dot^2  [N m]: Karnopp's term is k sin theta cos theta.

    Since k sin theta cos theta = (k sin theta) cos theta, the term joins the centrifugal
    torque as C = c1 + (c2 + k) sin theta: the one-body equation keeps its form, and with it
    the bounds built on |C cos theta + G sin theta| <= sqrt(C^2 + G^2).
    """
    return (pitch_inertia - yaw_inertia) * (psi_dot * psi_dot)


def karnopp_torque_bound(pitch_inertia, yaw_inertia, psi_dot):
    """|I_yy - I_zz| psi_dot^2 / 2  [N m]: the supremum of |karnopp_torque| over theta
    (|sin theta cos theta| <= 1/2), for the disturbance bound U of the Karnopp plant."""
    return 0.5 * abs(pitch_inertia - yaw_inertia) * (psi_dot * psi_dot)
