"""Input pipeline: the check values of docs/model.md (section 2), curvature against symbolic geometry, profiles."""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import quad

from escooter_cli import inputs as ip
from escooter_cli import scenario as sc

DEG = np.pi / 180


def planner(path=None, speed=None, steering=None):
    data = {"speed": speed or {"type": "sinusoid"}}
    if path is not None:
        data["path"] = path
    if steering is not None:
        data["steering"] = steering
    return ip.Planner(sc.Inputs.model_validate(data))


@pytest.fixture(scope="module")
def paper_signals():
    p = planner({"type": "lemniscate", "a": 15.0})
    t = np.linspace(0.0, 30.0, 600001)  # 50 us grid
    sig = p.signals(t)
    delta, delta_dot = sig.steering(0.84)
    return p, t, delta, delta_dot


def test_lemniscate_check_values(paper_signals):
    p, t, delta, delta_dot = paper_signals
    assert p.path.period == pytest.approx(78.662, abs=5e-4)
    # curvature at the vertices is +-3/a
    k1, _ = p.path.curvature(np.array([p.path.period / 4, 3 * p.path.period / 4]))
    assert k1 == pytest.approx([0.2, -0.2], abs=1e-12)
    # |delta| = 9.537 deg at both vertices, at t = 7.085 s and 21.63 s
    first = t < 14
    i = np.argmax(np.abs(delta) * first)
    j = np.argmax(np.abs(delta) * ~first)
    assert np.degrees(delta[i]) == pytest.approx(9.537, abs=5e-4)
    assert np.degrees(delta[j]) == pytest.approx(-9.537, abs=5e-4)
    assert t[i] == pytest.approx(7.085, abs=5e-4)
    assert t[j] == pytest.approx(21.63, abs=5e-3)
    # delta > 0 until the scooter is back at the crossing at 17.20 s
    crossing = t[np.argmax(delta < 0)]
    assert crossing == pytest.approx(17.20, abs=5e-3)
    assert np.all(delta[(t > 0.01) & (t < crossing - 0.01)] > 0)
    # max |delta_dot| = 3.128 deg/s, at t = 18.47 s
    k = np.argmax(np.abs(delta_dot))
    assert np.degrees(abs(delta_dot[k])) == pytest.approx(3.128, abs=5e-4)
    assert t[k] == pytest.approx(18.47, abs=5e-3)


def _lemniscate_steering(t: float, a: float = 15.0, wheelbase: float = 0.84) -> tuple[float, float]:
    """delta [rad] and delta_dot [rad/s] of the paper's lemniscate input at time t from the closed
    forms of docs/model.md, section 2: s(t) = 2.5 t - 5 sin(t/2) (the integral of v), u(s) from
    the arc length s(u) = a (F(pi/2 | -1) - F(u | -1)) (the start at the crossing u = pi/2, u
    decreasing along the first lobe), kappa(u) = 3 cos u / (a sqrt(1 + sin^2 u)) and
    delta = atan(wheelbase kappa)."""
    from scipy.optimize import brentq
    from scipy.special import ellipkinc

    f0 = ellipkinc(np.pi / 2, -1.0)
    s = 2.5 * t - 5.0 * np.sin(t / 2)
    v = 2.5 - 2.5 * np.cos(t / 2)
    u = brentq(lambda x: a * (f0 - ellipkinc(x, -1.0)) - s, np.pi / 2 - 20.0, np.pi / 2 + 1.0, xtol=1e-15)
    kappa = lambda x: 3.0 * np.cos(x) / (a * np.sqrt(1.0 + np.sin(x) ** 2))  # noqa: E731
    h = 1e-6
    dkappa_du = (kappa(u + h) - kappa(u - h)) / (2 * h)
    du_dt = -v * np.sqrt(1.0 + np.sin(u) ** 2) / a  # ds/du = -a / sqrt(1 + sin^2 u)
    k = kappa(u)
    return float(np.arctan(wheelbase * k)), float(wheelbase * dkappa_du * du_dt / (1.0 + (wheelbase * k) ** 2))


def test_lemniscate_steering_against_the_elliptic_arc_length(paper_signals):
    """The steering angle and rate along the paper's lemniscate equal their closed forms at any
    time, and the largest |delta_dot| is where the closed form puts it (t = 18.4699 s)."""
    from scipy.optimize import minimize_scalar

    _, t, delta, delta_dot = paper_signals
    for when in (1.0, 5.0, 7.085, 12.0, 17.2, 18.47, 21.63, 26.0, 29.5):
        i = int(round(when / (t[1] - t[0])))
        d_ref, dd_ref = _lemniscate_steering(t[i])
        assert delta[i] == pytest.approx(d_ref, abs=1e-14)
        assert delta_dot[i] == pytest.approx(dd_ref, abs=1e-10)  # the reference differentiates numerically
    k = np.argmax(np.abs(delta_dot))
    best = minimize_scalar(lambda x: -abs(_lemniscate_steering(x)[1]), bounds=(18.3, 18.6), method="bounded",
                           options={"xatol": 1e-9})
    assert t[k] == pytest.approx(best.x, abs=t[1] - t[0])
    assert abs(delta_dot[k]) == pytest.approx(-best.fun, rel=1e-8)


def test_lemniscate_geometry_against_sympy():
    """kappa(s), dkappa/ds and positions against the symbolic parametric curve."""
    a = 15.0
    u = sp.symbols("u")
    x = a * sp.cos(u) / (1 + sp.sin(u) ** 2)
    y = a * sp.sin(u) * sp.cos(u) / (1 + sp.sin(u) ** 2)
    xd, yd = sp.diff(x, u), sp.diff(y, u)
    speed = sp.sqrt(xd**2 + yd**2)
    kappa = (xd * sp.diff(y, u, 2) - yd * sp.diff(x, u, 2)) / speed**3
    dkds = sp.diff(kappa, u) / speed
    f = sp.lambdify(u, (kappa, dkds, speed, x, y), "numpy")
    path = ip.Lemniscate(a, heading=0.0)
    for uu in np.linspace(-np.pi / 2 + 0.05, 3 * np.pi / 2 - 0.05, 37):
        s = quad(lambda q: f(q)[2], -np.pi / 2, uu, limit=200, epsabs=1e-13, epsrel=1e-13)[0]
        k, dk = path.curvature(np.array([s]))
        ks, dks, _, xs, ys = f(uu)
        assert k[0] == pytest.approx(ks, abs=1e-10)
        assert dk[0] == pytest.approx(dks, abs=1e-10)
        px, py = path.position(np.array([s]))
        c, sn = np.cos(np.pi / 4), np.sin(np.pi / 4)
        assert px[0] == pytest.approx(c * xs - sn * ys, abs=1e-9)
        assert py[0] == pytest.approx(sn * xs + c * ys, abs=1e-9)


def test_circle_and_straight():
    c = ip.Circle(8.0, left=False)
    k, dk = c.curvature(np.array([0.0, 10.0]))
    assert k == pytest.approx([-1 / 8, -1 / 8]) and np.all(dk == 0)
    x, y = c.position(np.array([2 * np.pi * 8.0]))
    assert x[0] == pytest.approx(0, abs=1e-12) and y[0] == pytest.approx(0, abs=1e-12)
    k, dk = ip.Straight().curvature(np.array([3.0]))
    assert k[0] == 0 and dk[0] == 0


def test_lane_change_against_sympy():
    d, L, x0 = 3.5, 25.0, 10.0
    X = sp.symbols("x")
    q = X / L
    yexpr = d * (10 * q**3 - 15 * q**4 + 6 * q**5)
    y1 = sp.diff(yexpr, X)
    kappa = sp.diff(yexpr, X, 2) / (1 + y1**2) ** sp.Rational(3, 2)
    dkds = sp.diff(kappa, X) / sp.sqrt(1 + y1**2)
    f = sp.lambdify(X, (kappa, dkds, sp.sqrt(1 + y1**2), yexpr), "numpy")
    path = ip.LaneChange(d, L, x0)
    for xx in np.linspace(0.5, L - 0.5, 17):
        s = x0 + quad(lambda z: f(z)[2], 0, xx, epsabs=1e-13)[0]
        k, dk = path.curvature(np.array([s]))
        assert k[0] == pytest.approx(f(xx)[0], abs=1e-10)
        assert dk[0] == pytest.approx(f(xx)[1], abs=1e-10)
        px, py = path.position(np.array([s]))
        assert px[0] == pytest.approx(x0 + xx, abs=1e-8) and py[0] == pytest.approx(f(xx)[3], abs=1e-8)
    total = x0 + quad(lambda z: f(z)[2], 0, L, epsabs=1e-13)[0]
    k, dk = path.curvature(np.array([5.0, total + 5.0]))
    assert np.all(k == 0) and np.all(dk == 0)
    px, py = path.position(np.array([total + 5.0]))
    assert py[0] == pytest.approx(d) and px[0] == pytest.approx(x0 + L + 5.0, abs=1e-8)


def test_waypoints_on_a_circle_recover_its_curvature():
    R = 12.0
    phi = np.linspace(0, 2 * np.pi, 73)[:-1]
    wp = ip.Waypoints(R * np.cos(phi), R * np.sin(phi), smoothing=0.0, closed=True)
    assert wp.period == pytest.approx(2 * np.pi * R, rel=1e-6)
    s = np.linspace(0, wp.period, 200)
    k, dk = wp.curvature(s)
    assert k == pytest.approx(np.full_like(s, 1 / R), rel=1e-4)
    assert np.max(np.abs(dk)) < 1e-4


def test_waypoints_dkappa_ds_is_the_derivative_of_kappa():
    x = np.array([0, 5, 10, 15, 20, 25, 30, 35.0])
    y = np.array([0, 0.5, 2, 2.5, 2, 0, -1, -1.0])
    wp = ip.Waypoints(x, y, smoothing=0.05, closed=False)
    s = np.linspace(1, wp.length - 1, 50)
    _, dk = wp.curvature(s)
    for si, dki in zip(s, dk):
        hstep = 1e-3
        k2, _ = wp.curvature(np.array([si - hstep, si + hstep]))
        assert dki == pytest.approx((k2[1] - k2[0]) / (2 * hstep), abs=1e-5)


@pytest.mark.parametrize("spec", [
    {"type": "constant", "speed": 3.0},
    {"type": "sinusoid"},
    {"type": "sinusoid", "mean": 3.0, "amplitude": 1.0, "angular_frequency_rad_s": 0.0, "phase_deg": 30.0},
    {"type": "trapezoid", "cruise_speed": 4.0, "acceleration": 1.2, "deceleration": 0.9, "start_time": 1.0,
     "brake_time": 12.0, "final_speed": 1.0},
    {"type": "table", "time_s": [0, 5, 10, 20, 30], "speed_m_s": [0, 2, 3, 3.5, 2]},
])
def test_speed_profiles_distance_and_rate(spec):
    prof = ip.make_speed(sc.Inputs.model_validate({"speed": spec, "steering": {"type": "constant"}}).speed)
    # breakpoints: the trapezoid transitions and the table knots
    corners = (1.0, 1.0 + 1.875 * 4 / 1.2, 5.0, 10.0, 12.0, 12.0 + 1.875 * 3 / 0.9, 20.0)
    for t in (0.5, 3.0, 7.7, 14.0, 29.0):
        pts = [c for c in corners if c < t] or None
        integral = quad(lambda q: float(prof.evaluate(q)[0]), 0.0, t, limit=200, epsabs=1e-12, points=pts)[0]
        assert float(prof.distance(t)) == pytest.approx(integral, abs=1e-9)
        vd = float(prof.evaluate(t)[1])
        dv = quad(lambda q: float(prof.evaluate(q)[1]), 0.0, t, limit=200, epsabs=1e-12, points=pts)[0]
        assert float(prof.evaluate(t)[0]) - float(prof.evaluate(0.0)[0]) == pytest.approx(dv, abs=1e-9)
        assert np.isfinite(vd)


def test_trapezoid_respects_its_limits():
    spec = sc.TrapezoidSpeed(type="trapezoid", cruise_speed=5.0, acceleration=1.0, deceleration=0.95,
                             start_speed=0.0, brake_time=12.0)
    prof = ip.make_speed(spec)
    t = np.linspace(0, 30, 30001)
    v, vd = prof.evaluate(t)
    assert vd.max() == pytest.approx(1.0, rel=1e-6)
    assert vd.min() == pytest.approx(-0.95, rel=1e-6)
    assert v[t > 12 + 1.875 * 5 / 0.95 + 0.01].max() == pytest.approx(0.0, abs=1e-12)
    assert v[(t > 9.4) & (t < 12)] == pytest.approx(5.0)


@pytest.mark.parametrize("spec", [
    {"type": "constant", "angle_deg": 4.0},
    {"type": "step", "angle_deg": 6.0, "time": 2.0, "transition_time": 0.8},
    {"type": "ramp", "angle_deg": -5.0, "start_time": 1.0, "end_time": 4.0, "transition_time": 0.5},
    {"type": "sine", "amplitude_deg": 3.0, "frequency_hz": 0.3, "phase_deg": 20.0, "offset_deg": 1.0},
    {"type": "triangle", "amplitude_deg": 4.0, "period": 3.0},
    {"type": "chirp", "amplitude_deg": 2.0, "start_frequency_hz": 0.1, "end_frequency_hz": 1.0, "sweep_time": 8.0},
    {"type": "table", "time_s": [0, 2, 4, 6, 8, 10], "steering_deg": [0, 2, 5, 1, -3, 0]},
])
def test_steering_profiles_rate_integrates_to_angle(spec):
    prof = ip.make_steering(sc.Inputs.model_validate({"steering": spec, "speed": {"type": "constant"}}).steering)
    d0 = float(prof.evaluate(0.0)[0])
    for t in (0.3, 1.7, 3.3, 5.0, 9.2):
        integral = quad(lambda q: float(prof.evaluate(q)[1]), 0, t, limit=400, epsabs=1e-12)[0]
        assert float(prof.evaluate(t)[0]) - d0 == pytest.approx(integral, abs=1e-8)


def test_step_and_ramp_reach_their_angles_with_finite_rate():
    st = ip.make_steering(sc.StepSteering(type="step", angle_deg=6.0, time=2.0, transition_time=0.8))
    d, dd = st.evaluate(np.array([1.9, 2.81, 10.0]))
    assert d[0] == 0 and d[2] == pytest.approx(6 * DEG)
    assert np.max(np.abs(st.evaluate(np.linspace(0, 5, 5001))[1])) == pytest.approx(1.875 * 6 * DEG / 0.8, rel=1e-5)
    rp = ip.make_steering(sc.RampSteering(type="ramp", angle_deg=-5.0, start_time=1.0, end_time=4.0,
                                          transition_time=0.5))
    assert rp.evaluate(10.0)[0] == pytest.approx(-5 * DEG)
    assert rp.evaluate(2.5)[1] == pytest.approx(-5 * DEG / 3.0)


def test_table_spline_reproduces_its_data():
    times, speeds = [0, 5, 10, 20, 30], [0, 2, 3, 3.5, 2]
    prof = ip.TableSpeedProfile(times, speeds)
    assert prof.evaluate(np.array(times, float))[0] == pytest.approx(speeds, abs=1e-12)


def test_planner_check_rejects_negative_speed_and_running_off_the_path():
    p = planner({"type": "waypoints", "x_m": [0, 2, 4, 6, 8, 10], "y_m": [0, 0, 0.2, 0.2, 0, 0]},
                {"type": "constant", "speed": 3.0})
    with pytest.raises(Exception, match="path is .* m long"):
        p.check(30.0, 0.001)
    p = planner({"type": "straight"}, {"type": "table", "time_s": [0, 1, 2, 3, 30], "speed_m_s": [0, 0, 0, 3, 3]})
    with pytest.raises(Exception, match="speed goes negative"):
        p.check(30.0, 0.001)
