"""Stability margins of the roll loop against closed forms, brute force and the closed-loop poles.

Each margin is checked against something computed another way: the phase margin and
crossover of PD on the inverted pendulum and of two textbook loops in closed form; the
delay margin of a continuous loop (PM / omega_c) against the roots of the loop with a
Padé approximant of the delay; the sampled loop's frequency response against
scipy.signal.cont2discrete and a brute-force frequency sweep; every gain and delay bound
against escooter_cli.stepcheck.discrete_loops, whose closed-loop poles must cross the
unit circle there; the Nyquist count against the closed-loop poles over a dense scan of
gains.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from escooter_cli import margins as mg
from escooter_cli import model, stepcheck
from escooter_cli.engine import P
from escooter_cli.scenario import scenario_from_dict
from escooter_cli.simulation import build_params, simulate

M = model.total_roll_inertia(0.54, 14.0, 0.34)
G = model.gravity_torque(14.0, 0.34, 9.81)


def pendulum(kp, kd, lag=None, period=0.0, delay=0.0, g_hat=0.0, M=M, G=G):
    """The roll loop of PD / FL-PD on M theta'' = tau + G theta, opened at the torque command."""
    if lag is None:
        A, B, K = np.array([[0, 1], [G / M, 0]]), np.array([0, 1 / M]), np.array([kp + g_hat, kd])
    else:
        A = np.array([[0, 1, 0], [G / M, 0, 1 / M], [0, 0, -1 / lag]])
        B, K = np.array([0, 0, 1 / lag]), np.array([kp + g_hat, kd, 0.0])
    return mg.RollLoop(A.astype(float), B.astype(float), K.astype(float), period, delay)


def pd_crossover(kp, kd, M=M, G=G):
    """|K_d j w + K_p| = |M w^2 + G| for L = (K_d s + K_p) / (M s^2 - G): w^2 solves
    M^2 x^2 + (2 M G - K_d^2) x + G^2 - K_p^2 = 0 (one positive root when K_p > G)."""
    b = 2 * M * G - kd ** 2
    x = (-b + math.sqrt(b * b - 4 * M * M * (G * G - kp * kp))) / (2 * M * M)
    return math.sqrt(x)


# ----------------------------------------------------------------------------- continuous loops


@pytest.mark.parametrize("kp, kd", [(300.0, 80.0), (60.0, 5.0), (47.0, 200.0), (3000.0, 10.0), (100.0, 30.0)])
def test_pd_on_the_inverted_pendulum_in_closed_form(kp, kd):
    """arg L(jw) = atan(K_d w / K_p) - 180 deg, so PM = atan(K_d w_c / K_p); L(0) = -K_p / G, so the
    gain may fall to G / K_p and rise without bound; the delay margin is PM / w_c."""
    m = mg.margins(pendulum(kp, kd))
    wc = pd_crossover(kp, kd)
    pm = math.atan(kd * wc / kp)
    assert m.stable and m.unstable_poles == 1
    assert m.crossover == pytest.approx(wc, rel=1e-12)
    assert m.phase_margin == pytest.approx(math.degrees(pm), rel=1e-11)
    assert m.gain_low == pytest.approx(G / kp, rel=1e-12)
    assert m.gain_high == math.inf and m.gain_margin_high_db == math.inf
    assert m.gain_margin_low_db == pytest.approx(20 * math.log10(G / kp), rel=1e-12)
    assert m.delay_margin == pytest.approx(pm / wc, rel=1e-11)
    assert m.phase_crossover_low == 0.0


def test_feedback_linearisation_adds_its_g_hat_to_the_proportional_gain():
    """Broken at the actuator input the cancellation -G^ sin theta is inside the loop: FL-PD
    is PD with K_p + G^, and the open loop keeps the plant's unstable pole."""
    fl = mg.margins(pendulum(300.0, 80.0, g_hat=G))
    pd = mg.margins(pendulum(300.0 + G, 80.0))
    assert fl.unstable_poles == 1
    assert fl.gain_low == pytest.approx(G / (300.0 + G), rel=1e-12)
    assert fl.phase_margin == pytest.approx(pd.phase_margin, rel=1e-12)


def test_a_textbook_stable_second_order_loop():
    """L = K / ((s + a)(s + b)): w_c from (w^2 + a^2)(w^2 + b^2) = K^2, PM = 180 - atan(w_c/a) -
    atan(w_c/b) deg; the closed loop s^2 + (a + b) s + ab + kK is stable for every k > 0."""
    a, b, K = 1.0, 4.0, 30.0
    loop = mg.RollLoop(np.array([[-a, 1.0], [0.0, -b]]), np.array([0.0, 1.0]), np.array([K, 0.0]))
    m = mg.margins(loop)
    x = (-(a * a + b * b) + math.sqrt((a * a + b * b) ** 2 - 4 * (a * a * b * b - K * K))) / 2
    wc = math.sqrt(x)
    assert m.unstable_poles == 0 and m.stable
    assert m.crossover == pytest.approx(wc, rel=1e-12)
    assert m.phase_margin == pytest.approx(180 - math.degrees(math.atan(wc / a) + math.atan(wc / b)), rel=1e-11)
    assert m.gain_low == 0.0 and m.gain_margin_low_db == -math.inf and m.gain_high == math.inf


def test_a_textbook_third_order_loop_has_an_upper_gain_margin():
    """L = K / (s + 1)^3: the phase is -180 deg at w = sqrt 3, where |L| = K / 8, so k_high = 8 / K,
    and the closed-loop poles cross the imaginary axis there at +-j sqrt 3."""
    K = 2.0
    A = np.array([[-1.0, 1.0, 0.0], [0.0, -1.0, 1.0], [0.0, 0.0, -1.0]])
    loop = mg.RollLoop(A, np.array([0.0, 0.0, 1.0]), np.array([K, 0.0, 0.0]))
    m = mg.margins(loop)
    wc = math.sqrt(K ** (2 / 3) - 1)
    assert m.gain_high == pytest.approx(8 / K, rel=1e-12)
    assert m.phase_crossover_high == pytest.approx(math.sqrt(3), rel=1e-12)
    assert m.phase_margin == pytest.approx(180 - 3 * math.degrees(math.atan(wc)), rel=1e-11)
    ev = mg.closed_loop_poles(loop, m.gain_high)
    on_axis = ev[np.argmin(np.abs(ev.real))]
    assert abs(on_axis.real) < 1e-9 and abs(on_axis.imag) == pytest.approx(math.sqrt(3), rel=1e-9)


def test_the_lag_loop_against_routh_hurwitz():
    """T M s^3 + M s^2 + (k K_d - G T) s + k K_p - G: stable iff k K_p > G and K_d > T K_p
    (the Hurwitz determinant M (k K_d - G T) - T M (k K_p - G) = k M (K_d - T K_p))."""
    for kp, kd, T in ((300.0, 80.0, 0.02), (300.0, 80.0, 0.25), (100.0, 20.0, 0.19), (100.0, 20.0, 0.21)):
        m = mg.margins(pendulum(kp, kd, lag=T))
        if kd > T * kp:
            assert m.stable and m.gain_low == pytest.approx(G / kp, rel=1e-10) and m.gain_high == math.inf
        else:
            assert m.stable is False and m.stable_range == () and "no gain factor" in m.note


@pytest.mark.parametrize("kp, kd, lag", [(300.0, 80.0, None), (300.0, 80.0, 0.05), (80.0, 12.0, 0.02)])
def test_continuous_delay_margin_against_a_pade_approximant(kp, kd, lag):
    """With e^{-s tau} replaced by its (10, 10) Padé approximant the loop's characteristic
    polynomial has a root on the imaginary axis at tau = the delay margin, at j w_c, and
    is stable just below it and unstable just above."""
    loop = pendulum(kp, kd, lag=lag)
    m = mg.margins(loop)
    num, den = signal.ss2tf(loop.A, loop.B[:, None], loop.K[None, :], np.zeros((1, 1)))
    num = num[0]

    n = 10
    # the (n, n) Padé approximant of e^{-x}: p_k = (-1)^k (2n - k)! n! / ((2n)! k! (n - k)!), q_k = |p_k|
    c = np.array([math.factorial(2 * n - k) * math.factorial(n) / (math.factorial(2 * n) * math.factorial(k)
                                                                 * math.factorial(n - k)) for k in range(n + 1)])
    sign = (-1.0) ** np.arange(n + 1)

    def roots(tau):
        p = (sign * c * tau ** np.arange(n + 1))[::-1]  # in s, highest power first
        q = (c * tau ** np.arange(n + 1))[::-1]
        return np.roots(np.polyadd(np.polymul(den, q), np.polymul(num, p)))

    tau = m.delay_margin
    assert np.all(roots(tau * (1 - 1e-4)).real < 0)
    assert np.any(roots(tau * (1 + 1e-4)).real > 0)
    r = roots(tau)
    on_axis = r[np.argmin(np.abs(r.real))]
    assert abs(on_axis.real) < 1e-6 * m.crossover
    assert abs(on_axis.imag) == pytest.approx(m.crossover, rel=1e-6)


# ----------------------------------------------------------------------------- sampled loops


def brute_force_response(loop: mg.RollLoop, n=400_001):
    """L(e^{j w T}) on a dense grid from scipy's zero-order hold, for a delay of whole periods."""
    q = round(loop.delay / loop.period)
    assert abs(q * loop.period - loop.delay) < 1e-12
    Ad, Bd, Cd, Dd, _ = signal.cont2discrete((loop.A, loop.B[:, None], loop.K[None, :], np.zeros((1, 1))),
                                             loop.period, method="zoh")
    th = np.linspace(1e-6, np.pi, n)
    z = np.exp(1j * th)
    k = len(loop.B)
    x = np.linalg.solve(z[:, None, None] * np.eye(k) - Ad, np.broadcast_to(Bd[:, 0], (n, k))[..., None])[..., 0]
    return th / loop.period, (x @ loop.K) * z ** -q


@pytest.mark.slow
@pytest.mark.parametrize("T, D, lag", [(0.005, 0.0, None), (0.02, 0.02, None), (0.01, 0.01, 0.02)])
def test_sampled_margins_against_a_brute_force_frequency_sweep(T, D, lag):
    loop = pendulum(300.0, 80.0, lag=lag, period=T, delay=D)
    m = mg.margins(loop)
    assert m.stable
    w, L = brute_force_response(loop)
    i = np.argmin(np.abs(np.abs(L) - 1))
    dw = w[1] - w[0]
    assert m.crossover == pytest.approx(w[i], abs=dw)
    assert m.phase_margin == pytest.approx(math.degrees(np.angle(L[i])) + 180.0, abs=0.01)
    # the real-axis crossing left of -1 that bounds the gain from above
    neg = np.nonzero((np.sign(L.imag[:-1]) != np.sign(L.imag[1:])) & (L.real[:-1] < 0))[0]
    x = np.append(L.real[neg], L.real[-1])  # and at the Nyquist frequency, where L is real
    x = x[x < 0]
    bound = -1 / x[(x > -1)].min() if np.any(x > -1) else np.inf
    assert m.gain_high == pytest.approx(bound, rel=1e-4)


def paper_row(law="pd", **ctrl):
    d = {"duration": 2.0, "inputs": {"path": {"type": "straight"}, "speed": {"type": "constant", "speed": 2.0}},
         "analysis": {"settle_time": 0.5},
         "controllers": [{"name": "C", "law": law, "kp": 300.0, "kd": 80.0, **ctrl}]}
    s = scenario_from_dict(d).resolved()
    return build_params(s, s.controllers[0], True, 1)[0]


def scaled(row, k):
    """The row with the whole controller (K_p, K_d and the cancellation's G^) scaled by k."""
    r = row.copy()
    r[P["kp"]] *= k
    r[P["kd"]] *= k
    r[P["est_mass"]] *= k
    return r


@pytest.mark.parametrize("ctrl", [
    {"control_rate_hz": 200.0},
    {"control_rate_hz": 50.0, "delay": 0.013},
    {"delay": 0.012},                                             # updated every step
    {"control_rate_hz": 100.0, "delay": 0.025, "actuator": {"type": "lag", "time_constant": 0.01}},
    {"control_rate_hz": 100.0, "law": "pd_fl", "estimates": {"mass": 12.0}},
])
def test_gain_bounds_put_a_discrete_pole_on_the_unit_circle(ctrl):
    """At k_low and k_high the spectral radius of stepcheck.discrete_loops' closed loop (its
    own lifting, from the engine's parameter row) is 1; just inside it is below 1, just
    outside above."""
    ctrl = dict(ctrl)
    law = ctrl.pop("law", "pd")
    row = paper_row(law, **ctrl)
    h = 0.001
    m = mg.loop_margins(row[None, :], h)[0]
    assert m.stable
    rho = lambda k: stepcheck.discrete_loops(scaled(row, k)[None, :], h)[0].spectral_radius  # noqa: E731
    for k, inside in ((m.gain_low, 1 + 1e-6), (m.gain_high, 1 - 1e-6)):
        assert math.isfinite(k)
        assert rho(k) == pytest.approx(1.0, abs=1e-8)
        assert rho(k * inside) < 1.0 < rho(k / inside)


@pytest.mark.parametrize("ctrl", [
    {"control_rate_hz": 200.0},
    {"control_rate_hz": 50.0, "delay": 0.013},
    {"control_rate_hz": 100.0, "delay": 0.025, "actuator": {"type": "lag", "time_constant": 0.01}},
])
def test_the_delay_margin_brackets_discrete_loops_on_a_fine_step(ctrl):
    """The same sampled loop on a step of T_s / 4000: with the sensing delay rounded down to
    the step below (delay + margin) it is stable, one step more and it is not."""
    row = paper_row(**ctrl)
    h = 0.001
    m = mg.loop_margins(row[None, :], h)[0]
    n = int(row[P["update_steps"]])
    T, D = n * h, row[P["delay_steps"]] * h
    fine = T / 4000
    total = (D + m.delay_margin) / fine
    r = row.copy()
    r[P["update_steps"]] = 4000
    radii = []
    for d in (math.floor(total), math.floor(total) + 1):
        r[P["delay_steps"]] = d
        radii.append(stepcheck.discrete_loops(r[None, :], fine)[0].spectral_radius)
    assert radii[0] < 1.0 < radii[1]
    # and the phase-margin estimate PM / w_c is close to it (the hold's fractional delay aside)
    assert math.radians(m.phase_margin) / m.crossover == pytest.approx(m.delay_margin, rel=0.02)


@pytest.mark.parametrize("T, D, kp, kd, lag", [
    (0.005, 0.0, 300.0, 80.0, None), (0.02, 0.03, 300.0, 80.0, None), (0.01, 0.047, 150.0, 25.0, 0.01),
    (0.05, 0.0, 300.0, 80.0, None),     # stable up to a gain factor of 1.08
    (0.005, 0.06, 300.0, 80.0, None),   # unstable at the nominal gain, stable at lower ones
    (0.01, 0.0, 40.0, 10.0, None),      # K_p < G: unstable, stable at higher gains
    (0.002, 0.011, 900.0, 40.0, 0.004),
])
def test_the_nyquist_count_agrees_with_the_closed_loop_poles_at_every_gain(T, D, kp, kd, lag):
    """The gain factors the Nyquist criterion calls stable are those whose closed-loop poles
    lie inside the unit circle, on a dense logarithmic scan of k."""
    scan_gains(pendulum(kp, kd, lag=lag, period=T, delay=D))


@pytest.mark.parametrize("a0, a1, k1, k2", [(-2.0, 3.0, 10.0, 6.0), (-2.0, 3.0, 1.0, 8.0), (1.0, 1.0, 4.0, 3.0)])
def test_the_nyquist_count_with_two_unstable_open_loop_poles(a0, a1, k1, k2):
    """x'' = a1 x' + a0 x + u under u = -k (k1 x + k2 x'): with a0 = -2, a1 = 3 both open-loop
    poles (1 and 2) are unstable, and only a crossing away from omega = 0 (counted for
    +omega and -omega) can encircle -1/k twice; the closed loop s^2 + (k k2 - a1) s +
    k k1 - a0 is stable iff k k2 > a1 and k k1 > a0."""
    loop = mg.RollLoop(np.array([[0.0, 1.0], [a0, a1]]), np.array([0.0, 1.0]), np.array([k1, k2]))
    m = mg.margins(loop)
    assert m.unstable_poles == (2 if a0 < 0 else 1)
    assert m.gain_low == pytest.approx(max(a1 / k2, a0 / k1), rel=1e-10) and m.gain_high == math.inf
    scan_gains(loop)


def scan_gains(loop):
    m = mg.margins(loop)
    assert m.stable == mg.is_stable(loop)
    for k in np.geomspace(1e-2, 1e2, 801):
        near = any(min(abs(math.log(k / a)) if a > 0 else 9, abs(math.log(k / b)) if b < math.inf else 9) < 1e-3
                   for a, b in m.stable_range)
        if near:
            continue
        by_nyquist = any(a < k < b for a, b in m.stable_range)
        if loop.sampled:
            assert by_nyquist == (np.max(np.abs(mg.closed_loop_poles(loop, k))) < 1.0), k
        else:
            assert by_nyquist == bool(np.all(np.linalg.eigvals(loop.A - k * np.outer(loop.B, loop.K)).real < 0)), k


def test_the_delay_turns_the_crossover_point_clockwise():
    """e^{-j w tau} L: a point below the negative real axis (PM = +30 deg) reaches -1 after
    30 deg of turn, one just above it (PM = -30 deg) only after 330 deg."""
    w = 2.0
    for pm, turn in ((30.0, 30.0), (-30.0, 330.0), (90.0, 90.0), (179.0, 179.0)):
        value = np.exp(1j * math.radians(pm - 180.0))
        tau = mg.delay_to_minus_one(value, w)
        assert tau == pytest.approx(math.radians(turn) / w, rel=1e-12)
        assert value * np.exp(-1j * w * tau) == pytest.approx(-1.0, abs=1e-12)


@pytest.mark.parametrize("T, D, kp, kd, lag", [
    (0.005, 0.0, 300.0, 80.0, None), (0.02, 0.03, 300.0, 80.0, None), (0.01, 0.047, 150.0, 25.0, 0.01),
    (0.01, 0.0, 40.0, 10.0, None), (0.005, 0.06, 300.0, 80.0, None),
])
def test_every_crossing_is_counted_with_its_direction(T, D, kp, kd, lag):
    """The argument principle for L itself: the Nyquist curve winds about a point just left of
    the origin (counter-clockwise) as often as L has zeros minus poles inside the unit
    circle, z^-q included. Every crossing of the negative real axis enters that count,
    the ones at omega = 0 and pi / T_s with their own direction."""
    loop = pendulum(kp, kd, lag=lag, period=T, delay=D)
    L = mg._Response(loop)
    crossings = mg._real_axis_crossings(L, mg._grid(loop, L.q))
    zeros = np.roots(np.trim_zeros(L.num, "f"))
    poles = np.concatenate([np.roots(L.den), np.zeros(L.q)])
    assert mg._encirclements(crossings, -1e-12) == np.sum(np.abs(zeros) < 1) - np.sum(np.abs(poles) < 1)


def test_a_pole_on_the_boundary_is_said_not_computed():
    m = mg.margins(pendulum(300.0, 80.0, G=0.0))
    assert m.stable is None and "boundary" in m.note
    assert math.isnan(m.phase_margin) and math.isnan(m.gain_margin_low_db)


# ----------------------------------------------------------------------------- tables


def test_summary_has_the_margins_and_they_agree_with_the_loop_as_implemented():
    d = {"duration": 2.0, "inputs": {"path": {"type": "straight"}, "speed": {"type": "constant", "speed": 2.0}},
         "initial": {"roll_deg": 1.0}, "analysis": {"settle_time": 0.5},
         "controllers": [{"name": "PD", "law": "pd", "kp": 300.0, "kd": 80.0},
                         {"name": "SAMPLED", "law": "pd", "kp": 300.0, "kd": 80.0, "control_rate_hz": 200.0},
                         {"name": "SLOW", "law": "pd", "kp": 300.0, "kd": 80.0, "control_rate_hz": 10.0},
                         {"name": "LAG", "law": "pd_fl", "kp": 300.0, "kd": 80.0,
                          "actuator": {"type": "lag", "time_constant": 0.3}}]}
    s = simulate(scenario_from_dict(d)).summary.set_index("controller")
    for c in mg.COLUMNS:
        assert c in s.columns
    assert s.loc["PD", "phase_margin_deg"] == pytest.approx(math.degrees(math.atan(80 * pd_crossover(300, 80) / 300)))
    assert s.loc["PD", "gain_margin_high_db"] == math.inf
    assert 0 < s.loc["SAMPLED", "gain_margin_high_db"] < 40
    for name in ("SLOW", "LAG"):  # unstable as implemented: no margins, and the note says why
        assert not s.loc[name, "upright_stable"]
        assert math.isnan(s.loc[name, "phase_margin_deg"]) and "unstable" in s.loc[name, "margins_note"]
    assert "stable for loop-gain factors" in s.loc["SLOW", "margins_note"]
    assert s["margins_note"].loc[["PD", "SAMPLED"]].eq("").all()


def test_sweeps_carry_the_margins_and_draw_them():
    from escooter_cli import plots
    from escooter_cli.sweep import sweep_gains

    d = {"duration": 2.0, "inputs": {"path": {"type": "straight"}, "speed": {"type": "constant", "speed": 2.0}},
         "initial": {"roll_deg": 1.0}, "analysis": {"settle_time": 0.5},
         "controllers": [{"name": "S", "law": "pd", "kp": 300.0, "kd": 80.0, "control_rate_hz": 100.0}]}
    sc = scenario_from_dict(d)
    r = sweep_gains(sc, np.array([200.0, 400.0]), np.array([40.0, 80.0]))
    t = r.table
    for c in mg.COLUMNS:
        assert c in t.columns
    for _, row in t.iterrows():  # each point's margins are those of its own loop
        own = simulate(scenario_from_dict({**d, "controllers": [{**d["controllers"][0], "kp": row["kp_Nm_rad"],
                                                                 "kd": row["kd_Nms_rad"]}]})).summary.iloc[0]
        for c in ("phase_margin_deg", "gain_margin_high_db", "delay_margin_s"):
            assert row[c] == own[c]
    titles = [ax.get_title() for ax in plots.sweep_gain_figure(r, "S").axes]
    assert "phase margin [deg]" in titles and "delay margin [ms]" in titles
    line = sweep_gains(sc, np.array([200.0, 400.0]), np.array([80.0]))
    titles = [ax.get_title() for ax in plots.sweep_gain_line_figure(line, "S").axes]
    assert "Stability margins of the linearised loop" in titles


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_ss2tf_is_scipys_bit_for_bit(n):
    rng = np.random.default_rng(n)
    for _ in range(20):
        A, b, c = rng.normal(size=(n, n)) * 10.0 ** rng.integers(-3, 4), rng.normal(size=n), rng.normal(size=n)
        num, den = mg.ss2tf(A, b, c)
        ref_num, ref_den = signal.ss2tf(A, b[:, None], c[None, :], np.zeros((1, 1)))
        assert num.shape == ref_num.shape and num.tobytes() == ref_num.tobytes()
        assert den.tobytes() == np.asarray(ref_den, float).tobytes()


def test_the_commands_do_not_import_scipy_signal():
    """Importing scipy.signal costs about half a second of every command; the margins need
    only its ss2tf, computed here."""
    import subprocess
    import sys

    code = ("import sys, escooter_cli.cli, escooter_cli.simulation, escooter_cli.montecarlo, escooter_cli.outputs; "
            "print('scipy.signal' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"

