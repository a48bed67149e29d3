"""The Whipple-Carvallo plant: the multibody bicycle (or scooter) with prescribed steering and speed.

Plain functions of floats and one parameter vector ``p`` (order :data:`PARAMETERS`), built
on the generated equations of :mod:`escooter_cli.plants.whipple_generated` (derived with
sympy by :mod:`escooter_cli.plants.derive_whipple`); numba compiles them as they are.

Sign conventions. The generated equations use the benchmark's axes (Meijaard et al. 2007:
x forward, y right, z down; roll phi > 0 leans right, steer delta_b > 0 steers right, yaw
psi_b > 0 turns right). The project's (README "Sign conventions", :mod:`escooter_cli.model`)
are theta > 0 leaning the centre of mass to the right of the heading, delta > 0 steering
left and psi counter-clockwise seen from above. So theta = phi, delta = -delta_b,
psi = -psi_b, the roll torque is the same and the steer torque changes sign. The constants
below are the only place where this conversion is written.

The roll equation. With the handlebar angle delta(t) and the rear contact's speed v(t)
prescribed, roll is the one degree of freedom left:

    M11(q) theta'' = tau - M12(q) delta'' - M13(q) v' - F(q, theta', delta', v),

and the steer torque the servo must supply to follow delta(t) is the second row of the
same constrained equations. ``tau`` acts on the rear frame about the horizontal heading
axis (the roll axis), so its generalised force is exactly tau. The pitch of the rear frame
follows from the front contact: it is solved by Newton's method at each evaluation.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from ..units import DEG
from . import whipple_generated as gen

PARAMETERS = gen.PARAMETERS
N_PARAMS = len(PARAMETERS)
P = {name: i for i, name in enumerate(PARAMETERS)}

# ----------------------------------------------------------------------------- signs (the only place)

#: project theta = ROLL_SIGN * benchmark phi; the roll torque converts with the same sign
ROLL_SIGN = 1.0
#: project delta = STEER_SIGN * benchmark delta; the steer torque converts with the same sign
STEER_SIGN = -1.0
#: project psi = YAW_SIGN * benchmark psi
YAW_SIGN = -1.0

#: Newton steps of the pitch solve: at most this many, stopping at a step below PITCH_TOL
#: (in t = tan(pitch / 2)). From the previous stage's pitch it stops after two; from
#: straight ahead (pitch 0) it converges within five for pitches up to 0.3 rad
#: (tests/test_whipple.py). A kernel that evaluates runs in lock-step may prefer a fixed
#: count (three from the previous stage's pitch).
PITCH_ITERATIONS = 8
PITCH_TOL = 1e-13
#: a solution pitched further than this [rad] is another branch (the vehicle overturned
#: with its front wheel on the ground), not the one continued from the upright: nan
PITCH_MAX = math.pi / 4

#: Newton steps of the engine's pitch solve (:func:`pitch_newton`), a fixed count so that
#: the runs of a batch evaluate in lock-step (vectorised): from a guess within 0.02 rad the
#: error after three steps is below 1e-13 rad (quadratic convergence; tests/test_whipple_plant.py).
PITCH_STEPS = 3


def solve_pitch(sphi, cphi, sdel, cdel, guess, p):
    """Pitch [rad] of the rear frame that puts the front wheel on the ground, and its sine
    and cosine.

    Newton's method on the front contact height f(phi, pitch, delta) = 0 in
    t = tan(pitch / 2), so that sin = 2 t / (1 + t^2) and cos = (1 - t^2) / (1 + t^2)
    need no trigonometric call, from ``guess`` [rad] (0, or the previous solution).
    Returns (nan, nan, nan) when it does not converge in PITCH_ITERATIONS steps, or
    converges beyond PITCH_MAX (no front contact near the guess).
    """
    t = math.tan(0.5 * guess)
    for _ in range(PITCH_ITERATIONS):
        q = 1.0 / (1.0 + t * t)
        f, df = gen.pitch_residual(sphi, cphi, 2.0 * t * q, (1.0 - t * t) * q, sdel, cdel, p)
        step = f / (2.0 * q * df)       # d pitch / dt = 2 / (1 + t^2)
        t = t - step
        if abs(step) < PITCH_TOL:
            th = 2.0 * math.atan(t)
            if not abs(th) <= PITCH_MAX:
                break
            q = 1.0 / (1.0 + t * t)
            return th, 2.0 * t * q, (1.0 - t * t) * q
    return math.nan, math.nan, math.nan


def pitch_newton(sphi, cphi, sdel, cdel, t, p):
    """The pitch solve of :func:`solve_pitch` with PITCH_STEPS Newton steps and no branch.

    From t = tan(pitch / 2) of a guess; returns t, sin and cos of the pitch. The result is
    nan unless the last step is below 1e-9 (a solution near the guess) and the pitch
    within PITCH_MAX (the branch continued from the upright): a run whose front wheel
    cannot touch the ground is reported as non-finite, never integrated on.
    """
    step = 0.0
    for _ in range(PITCH_STEPS):
        q = 1.0 / (1.0 + t * t)
        f, df = gen.pitch_residual(sphi, cphi, 2.0 * t * q, (1.0 - t * t) * q, sdel, cdel, p)
        step = f / (2.0 * q * df)
        t = t - step
    # |t| <= tan(PITCH_MAX / 2); a nan step or t fails the comparisons and gives nan
    ok = (abs(step) < 1e-9) & (abs(t) <= _T_MAX)
    t = t if ok else math.nan
    q = 1.0 / (1.0 + t * t)
    return t, 2.0 * t * q, (1.0 - t * t) * q


_T_MAX = math.tan(0.5 * PITCH_MAX)


def constrained_terms(sphi, cphi, sth, cth, sdel, cdel, phid, delbd, v, p):
    """Everything the constrained equations need at one state (benchmark signs), the pitch
    solved already (its sine and cosine sth, cth).

    Returns the yaw rate u_psi, the pitch rate u_th, the non-trivial entries of the columns
    w_phi, w_del, w_v of the 5 x 3 partial-speed matrix (B_psiphi, B_thphi, B_psidel,
    B_thdel, B_psiv), the velocity parts a0_psi, a0_th of the dependent accelerations and
    the output of dynamics_terms (Mhat, N).
    """
    (fphi, fth, fdel, fpp, fpt, fpd, ftt, ftd, fdd,
     Lpsi, Lphi, Lth, Ldel, Lv,
     dLpsi_p, dLpsi_t, dLpsi_d, dLphi_p, dLphi_t, dLphi_d, dLth_p, dLth_t, dLth_d,
     dLdel_p, dLdel_t, dLdel_d, dLv_p, dLv_t, dLv_d) = gen.constraint_terms(sphi, cphi, sth, cth, sdel, cdel, p)
    # holonomic: theta' = B_thphi phi' + B_thdel delta'
    inv_fth = 1.0 / fth
    b_thphi = -fphi * inv_fth
    b_thdel = -fdel * inv_fth
    u_th = b_thphi * phid + b_thdel * delbd
    # lateral rolling of the front wheel: u_psi = B_psiphi phi' + B_psidel delta' + B_psiv v
    inv_lpsi = 1.0 / Lpsi
    b_psiphi = -(Lphi + Lth * b_thphi) * inv_lpsi
    b_psidel = -(Ldel + Lth * b_thdel) * inv_lpsi
    b_psiv = -Lv * inv_lpsi
    u_psi = b_psiphi * phid + b_psidel * delbd + b_psiv * v
    # velocity parts of the dependent accelerations (second time derivatives of the constraints)
    hq = (fpp * phid * phid + ftt * u_th * u_th + fdd * delbd * delbd
          + 2.0 * (fpt * phid * u_th + fpd * phid * delbd + ftd * u_th * delbd))
    a0_th = -hq * inv_fth
    d = ((dLpsi_p * phid + dLpsi_t * u_th + dLpsi_d * delbd) * u_psi
         + (dLphi_p * phid + dLphi_t * u_th + dLphi_d * delbd) * phid
         + (dLth_p * phid + dLth_t * u_th + dLth_d * delbd) * u_th
         + (dLdel_p * phid + dLdel_t * u_th + dLdel_d * delbd) * delbd
         + (dLv_p * phid + dLv_t * u_th + dLv_d * delbd) * v)
    a0_psi = -(Lth * a0_th + d) * inv_lpsi
    dyn = gen.dynamics_terms(sphi, cphi, sth, cth, sdel, cdel, u_psi, phid, u_th, delbd, v, p)
    return u_psi, u_th, b_psiphi, b_thphi, b_psidel, b_thdel, b_psiv, a0_psi, a0_th, dyn


def mhat_times(m, x0, x1, x2, x3, x4):
    """Rows psi, phi, th, del of Mhat x, from m: the 14 entries of dynamics_terms (upper
    triangle of the symmetric Mhat without its v-v entry, row by row)."""
    m00, m01, m02, m03, m04, m11, m12, m13, m14, m22, m23, m24, m33, m34 = m[0:14]
    return (m00 * x0 + m01 * x1 + m02 * x2 + m03 * x3 + m04 * x4,
            m01 * x0 + m11 * x1 + m12 * x2 + m13 * x3 + m14 * x4,
            m02 * x0 + m12 * x1 + m22 * x2 + m23 * x3 + m24 * x4,
            m03 * x0 + m13 * x1 + m23 * x2 + m33 * x3 + m34 * x4)


def equations_at(sphi, cphi, sth, cth, sdel, cdel, phid, delbd, v, p):
    """Rows of the constrained roll and steer equations (benchmark signs), the pitch solved:

    E_phi = mpp a_phi + mpd a_del + mpv v' + n_phi,  E_del = mpd a_phi + mdd a_del + mdv v' + n_del.
    Returns (mpp, mpd, mpv, n_phi, mdd, mdv, n_del, u_psi, u_th).
    """
    (u_psi, u_th, b_psiphi, b_thphi, b_psidel, b_thdel, b_psiv, a0_psi, a0_th,
     dyn) = constrained_terms(sphi, cphi, sth, cth, sdel, cdel, phid, delbd, v, p)
    n_psi, n_phi, n_th, n_del = dyn[14], dyn[15], dyn[16], dyn[17]
    # columns of the partial-speed matrix: speeds (psi, phi, th, del, v) per unit phi', del', v
    mw_phi = mhat_times(dyn, b_psiphi, 1.0, b_thphi, 0.0, 0.0)
    mw_del = mhat_times(dyn, b_psidel, 0.0, b_thdel, 1.0, 0.0)
    mw_v = mhat_times(dyn, b_psiv, 0.0, 0.0, 0.0, 1.0)
    ma0 = mhat_times(dyn, a0_psi, 0.0, a0_th, 0.0, 0.0)
    # w^T (Mhat a0 + N) for the roll and steer columns
    n_r = b_psiphi * (ma0[0] + n_psi) + (ma0[1] + n_phi) + b_thphi * (ma0[2] + n_th)
    n_s = b_psidel * (ma0[0] + n_psi) + b_thdel * (ma0[2] + n_th) + (ma0[3] + n_del)
    mpp = b_psiphi * mw_phi[0] + mw_phi[1] + b_thphi * mw_phi[2]
    mpd = b_psiphi * mw_del[0] + mw_del[1] + b_thphi * mw_del[2]
    mpv = b_psiphi * mw_v[0] + mw_v[1] + b_thphi * mw_v[2]
    mdd = b_psidel * mw_del[0] + b_thdel * mw_del[2] + mw_del[3]
    mdv = b_psidel * mw_v[0] + b_thdel * mw_v[2] + mw_v[3]
    return mpp, mpd, mpv, n_r, mdd, mdv, n_s, u_psi, u_th


def prescribed_steer(eq, tau, delta_ddot, v_dot, coupling=0.0):
    """theta'' [rad/s^2] and the steer torque [N m] (project signs) from the rows eq of
    :func:`equations_at` with the handlebar angle's acceleration and the speed's rate
    prescribed: the roll row solved for the roll acceleration under the roll torque tau,
    the steer row giving the torque that the servo supplies.

    The handlebar's acceleration is delta_ddot + coupling theta'' [rad/s^2]: coupling is
    0 for a handlebar angle given in time, nonzero when it follows from an angle given in
    the ground plane (it then depends on the roll).
    """
    mpp, mpd, mpv, n_r, mdd, mdv, n_s = eq[0], eq[1], eq[2], eq[3], eq[4], eq[5], eq[6]
    delbdd0 = STEER_SIGN * delta_ddot
    per_phi = STEER_SIGN * coupling * ROLL_SIGN      # d delta_b'' / d phi''
    a_phi = (ROLL_SIGN * tau - mpd * delbdd0 - mpv * v_dot - n_r) / (mpp + mpd * per_phi)
    t_del = mpd * a_phi + mdd * (delbdd0 + per_phi * a_phi) + mdv * v_dot + n_s
    return ROLL_SIGN * a_phi, STEER_SIGN * t_del


def roll_equation(eq, delta_ddot, v_dot, coupling=0.0):
    """M [kg m^2] and D [N m] of the roll equation M theta'' = tau + D (project signs) that
    :func:`prescribed_steer` solves, from the rows eq of :func:`equations_at`: with the
    handlebar's acceleration delta_ddot + coupling theta'' and the speed's rate prescribed,
    the roll row is affine in the roll torque tau,

        (mpp + mpd d delta_b''/d phi'') phi'' = tau - mpd delta_b0'' - mpv v' - n_phi,

    so M is the roll row's inertia (the coupling of a handlebar angle given in the ground
    plane included) and D every other torque on the roll coordinate at this state.
    prescribed_steer(eq, tau, ...)[0] is (tau + D) / M up to rounding.
    """
    mpp, mpd, mpv, n_r = eq[0], eq[1], eq[2], eq[3]
    per_phi = STEER_SIGN * coupling * ROLL_SIGN
    d_phi = -mpd * (STEER_SIGN * delta_ddot) - mpv * v_dot - n_r
    return mpp + mpd * per_phi, ROLL_SIGN * d_phi


def _equations(phi, phid, delb, delbd, v, pitch_guess, p):
    """:func:`equations_at` at angles (benchmark signs), the pitch solved from pitch_guess;
    returns its rows and the pitch [rad]."""
    sphi, cphi = math.sin(phi), math.cos(phi)
    sdel, cdel = math.sin(delb), math.cos(delb)
    th, sth, cth = solve_pitch(sphi, cphi, sdel, cdel, pitch_guess, p)
    return equations_at(sphi, cphi, sth, cth, sdel, cdel, phid, delbd, v, p), th


def roll_dynamics(theta, theta_dot, delta, delta_dot, delta_ddot, v, v_dot, tau, pitch_guess, p):
    """Roll acceleration with the handlebar angle and the rear contact's speed prescribed.

    Parameters
    ----------
    theta [rad], theta_dot [rad/s] : roll and its rate (theta > 0 leans right)
    delta [rad], delta_dot [rad/s], delta_ddot [rad/s^2] : handlebar angle about the steer
        axis and its rates (delta > 0 steers left)
    v [m/s], v_dot [m/s^2] : forward speed of the rear contact point and its rate
    tau [N m] : torque on the rear frame about the roll axis (theta > 0 direction)
    pitch_guess [rad] : start of the pitch solve (0, or the previous pitch)
    p : parameter vector (order PARAMETERS)

    Returns
    -------
    theta_ddot [rad/s^2], steer_torque [N m] (the torque the steer servo applies to the
    front assembly, positive turning it left), psi_dot [rad/s] (yaw rate, counter-clockwise
    positive), pitch [rad] (of the rear frame; nan when the front wheel cannot touch).
    """
    eq, th = _equations(ROLL_SIGN * theta, ROLL_SIGN * theta_dot, STEER_SIGN * delta, STEER_SIGN * delta_dot, v,
                        pitch_guess, p)
    thdd, torque = prescribed_steer(eq, tau, delta_ddot, v_dot)
    return thdd, torque, YAW_SIGN * eq[7], th


def free_steer_dynamics(theta, theta_dot, delta, delta_dot, v, tau, steer_torque, pitch_guess, p):
    """Roll and steer accelerations with the steer free under a given steer torque, v constant.

    Arguments as :func:`roll_dynamics` (project signs); returns theta_ddot [rad/s^2],
    delta_ddot [rad/s^2], psi_dot [rad/s], pitch [rad]. The speed is held constant by
    whatever drive force that takes (as in the benchmark's linearisation).
    """
    eq, th = _equations(ROLL_SIGN * theta, ROLL_SIGN * theta_dot, STEER_SIGN * delta, STEER_SIGN * delta_dot, v,
                        pitch_guess, p)
    mpp, mpd, mpv, n_r, mdd, mdv, n_s, u_psi, _ = eq
    r1 = ROLL_SIGN * tau - n_r
    r2 = STEER_SIGN * steer_torque - n_s
    det = mpp * mdd - mpd * mpd
    a_phi = (mdd * r1 - mpd * r2) / det
    a_del = (mpp * r2 - mpd * r1) / det
    return ROLL_SIGN * a_phi, STEER_SIGN * a_del, YAW_SIGN * u_psi, th


#: The plain functions above and the generated ones, which compiled code may call (each
#: compiled inline into its caller; :func:`build`).
FUNCTIONS = (gen.pitch_residual, gen.constraint_terms, gen.dynamics_terms, solve_pitch, pitch_newton,
             constrained_terms, mhat_times, equations_at, prescribed_steer, roll_equation, _equations, roll_dynamics,
             free_steer_dynamics)


def build(jit=None):
    """The plant's functions, compiled with ``jit`` (e.g. ``numba.njit(nogil=True)``) or, with
    None, plain Python. Returns a namespace with solve_pitch, roll_dynamics and
    free_steer_dynamics (and the generated pitch_residual, constraint_terms, dynamics_terms).
    One implementation serves both: numba compiles these very functions (the helpers
    inline, see :func:`escooter_cli.kernel.compile_in_kernels`).
    """
    fns = {f.__name__: f for f in FUNCTIONS}
    if jit is not None:
        from ..kernel import compile_in_kernels

        for f in FUNCTIONS:
            compile_in_kernels(f)
        fns = {name: jit(f) for name, f in fns.items()}
    return SimpleNamespace(**fns)


# ----------------------------------------------------------------------------- linearisation


def linear_matrices(p):
    """M, C1, K0, K2 [SI] of M q'' + v C1 q' + (g K0 + v^2 K2) q = f about upright straight
    running, in the benchmark's signs: q = (roll, steer to the right), f = (roll torque,
    steer torque to the right). Derived from the nonlinear equations (see derive_whipple).
    """
    x = gen.linear_matrices(p)
    return tuple(np.array([[x[4 * k], x[4 * k + 1]], [x[4 * k + 2], x[4 * k + 3]]]) for k in range(4))


def to_project_signs(matrix):
    """A 2 x 2 matrix of the benchmark's (roll, steer) coordinates in the project's signs.

    With q_project = S q_benchmark, S = diag(ROLL_SIGN, STEER_SIGN), and the forces converting
    alike, a matrix A of A q = f becomes S A S.
    """
    s = np.diag([ROLL_SIGN, STEER_SIGN])
    return s @ np.asarray(matrix, float) @ s


# ----------------------------------------------------------------------------- geometry check


def front_contact_problem(p, steer_range_deg=60.0, samples=121):
    """None when the front wheel touches the ground at every handlebar angle up to
    ``steer_range_deg`` upright (the pitch solve converges, continued from straight ahead,
    to a pitch below 45 degrees with a nonzero slope), else what fails, in words."""
    for sign in (1.0, -1.0):
        th = 0.0
        for d_deg in np.linspace(0.0, sign * steer_range_deg, samples):
            d = d_deg * DEG
            th_new = solve_pitch(0.0, 1.0, math.sin(d), math.cos(d), th, p)[0]
            if not math.isfinite(th_new):
                return (f"no front-contact solution at a handlebar angle of {d_deg:.3g} deg (the front wheel "
                        f"reaches the ground only with the rear frame pitched by more than 45 deg, or not at all)")
            th = th_new
    return None
