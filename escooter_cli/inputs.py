"""The path planner's commands: speed, steering and their rates as functions of time.

Two ways to command the scooter:

* a path and a speed profile: the planner drives the arc length s(t) = int v dt along the
  path and steers with delta = atan(w^ kappa(s)), where w^ is the controller's wheelbase
  estimate, so delta_dot = w^ kappa'(s) v / (1 + (w^ kappa)^2);
* steering angle and speed given directly as functions of time.

Curvature and its arc-length derivative always come from the geometry (closed forms, or
derivatives of a degree-5 spline), never from differencing samples.

Every signal is expressed through two planner-independent series X(t) and Y(t) such that

.. math::

    \\tan\\delta = \\alpha X, \\qquad \\dot\\delta\\,(1 + \\tan^2\\delta) = \\alpha Y,

with alpha = w^ for a path (X = kappa, Y = kappa' v) and alpha = 1 for direct steering
(X = tan delta, Y = delta_dot (1 + tan^2 delta)). The engine stores X, Y, v, dv/dt once
for all runs; each run supplies its own alpha.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import interpolate, special

from . import scenario as sc
from .errors import ScenarioError

DEG = np.pi / 180.0

# ----------------------------------------------------------------------------- smooth steps


def smoothstep(tau):
    """Quintic smoothstep S, its derivative S' and its integral int_0^tau S, clamped to [0, 1].

    S(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 has S' = S'' = 0 at both ends (minimum jerk).
    For tau > 1 the integral continues as tau - 1/2.
    """
    tau = np.asarray(tau, dtype=float)
    c = np.clip(tau, 0.0, 1.0)
    s = c**3 * (10.0 - 15.0 * c + 6.0 * c * c)
    ds = 30.0 * c * c * (1.0 - c) ** 2
    integral = np.where(tau > 1.0, tau - 0.5, c**4 * (2.5 - 3.0 * c + c * c))
    return s, ds, integral


# ----------------------------------------------------------------------------- speed


class SpeedProfile:
    """v(t), dv/dt(t) and travelled distance s(t) = int_0^t v."""

    def evaluate(self, t):  # pragma: no cover - interface
        raise NotImplementedError

    def distance(self, t):  # pragma: no cover - interface
        raise NotImplementedError


@dataclass(frozen=True)
class ConstantSpeed(SpeedProfile):
    speed: float

    def evaluate(self, t):
        t = np.asarray(t, dtype=float)
        return np.full_like(t, self.speed), np.zeros_like(t)

    def distance(self, t):
        return self.speed * np.asarray(t, dtype=float)


@dataclass(frozen=True)
class SinusoidSpeed(SpeedProfile):
    """v = mean + amplitude sin(omega t + phase)  [m/s]."""

    mean: float
    amplitude: float
    omega: float
    phase: float

    def evaluate(self, t):
        arg = self.omega * np.asarray(t, dtype=float) + self.phase
        return self.mean + self.amplitude * np.sin(arg), self.amplitude * self.omega * np.cos(arg)

    def distance(self, t):
        t = np.asarray(t, dtype=float)
        if self.omega == 0.0:
            return (self.mean + self.amplitude * np.sin(self.phase)) * t
        return self.mean * t - self.amplitude / self.omega * (np.cos(self.omega * t + self.phase) - np.cos(self.phase))


@dataclass(frozen=True)
class TrapezoidSpeed(SpeedProfile):
    """Smoothed trapezoid: two quintic transitions (start -> cruise, cruise -> final)."""

    start_speed: float
    cruise_speed: float
    start_time: float
    up_time: float
    brake_time: float | None
    down_time: float
    final_speed: float

    def _terms(self):
        terms = []
        if self.up_time > 0:
            terms.append((self.cruise_speed - self.start_speed, self.start_time, self.up_time))
        if self.brake_time is not None and self.down_time > 0:
            terms.append((self.final_speed - self.cruise_speed, self.brake_time, self.down_time))
        return terms

    def evaluate(self, t):
        t = np.asarray(t, dtype=float)
        v = np.full_like(t, self.start_speed)
        vd = np.zeros_like(t)
        for dv, t0, T in self._terms():
            s, ds, _ = smoothstep((t - t0) / T)
            v = v + dv * s
            vd = vd + dv * ds / T
        return v, vd

    def distance(self, t):
        t = np.asarray(t, dtype=float)
        d = self.start_speed * t
        for dv, t0, T in self._terms():
            d = d + dv * T * smoothstep((t - t0) / T)[2]
        return d


class TableSpeed(SpeedProfile):
    """Cubic spline through (time, speed); its derivative and antiderivative are exact."""

    def __init__(self, times, speeds):
        self._spl = interpolate.CubicSpline(np.asarray(times, float), np.asarray(speeds, float))
        self._der = self._spl.derivative()
        self._int = self._spl.antiderivative()
        self._int0 = float(self._int(0.0))

    def evaluate(self, t):
        t = np.asarray(t, dtype=float)
        return self._spl(t), self._der(t)

    def distance(self, t):
        return self._int(np.asarray(t, dtype=float)) - self._int0


def make_speed(spec) -> SpeedProfile:
    if isinstance(spec, sc.ConstantSpeed):
        return ConstantSpeed(spec.speed)
    if isinstance(spec, sc.SinusoidSpeed):
        return SinusoidSpeed(spec.mean, spec.amplitude, spec.angular_frequency_rad_s, spec.phase_deg * DEG)
    if isinstance(spec, sc.TrapezoidSpeed):
        up, down = spec.ramp_times()
        return TrapezoidSpeed(spec.start_speed, spec.cruise_speed, spec.start_time, up,
                              spec.brake_time, down, spec.final_speed)
    if isinstance(spec, sc.TableSpeed):
        return TableSpeed(spec.time_s, spec.speed_m_s)
    raise TypeError(f"unknown speed profile {spec!r}")


# ----------------------------------------------------------------------------- paths


class Path:
    """A planar path parametrised by arc length s [m] from its start."""

    length: float = np.inf  # finite for open paths that end
    closed: bool = False
    period: float = np.inf  # arc length after which a closed path repeats

    def curvature(self, s):
        """kappa(s) [1/m] and dkappa/ds [1/m^2]; kappa > 0 turns left."""
        raise NotImplementedError  # pragma: no cover

    def position(self, s):
        """x(s), y(s) [m] in the world frame (the start heading applied)."""
        raise NotImplementedError  # pragma: no cover


def _rotate(x, y, angle):
    c, s = np.cos(angle), np.sin(angle)
    return c * x - s * y, s * x + c * y


class Lemniscate(Path):
    """x = a cos u / (1 + sin^2 u), y = a sin u cos u / (1 + sin^2 u), from u = -pi/2.

    In this parameter ds/du = a / sqrt(1 + sin^2 u), so s(u) = a F(u | m = -1) (incomplete
    elliptic integral of the first kind) and the curvature is closed form:
    kappa = 3 cos u / (a sqrt(1 + sin^2 u)),  dkappa/ds = -6 sin u / (a^2 (1 + sin^2 u)).
    u from -pi/2 to pi/2 is the first lobe, counter-clockwise; the curve is rotated by
    45 deg + heading so that it leaves the crossing along the heading.
    """

    closed = True

    def __init__(self, a: float, heading: float = 0.0):
        self.a = float(a)
        self.heading = float(heading)
        self.u0 = -np.pi / 2
        self._s_u0 = self.a * special.ellipkinc(self.u0, -1.0)
        self.period = 4.0 * self.a * special.ellipk(-1.0)
        self.length = np.inf

    def arc_length(self, u):
        return self.a * special.ellipkinc(np.asarray(u, float), -1.0) - self._s_u0

    def parameter(self, s):
        """u(s) by Newton's method on s(u) (quadratic convergence, ds/du > a / sqrt 2)."""
        s = np.asarray(s, dtype=float)
        u = self.u0 + 2.0 * np.pi * s / self.period
        for _ in range(30):
            step = (self.arc_length(u) - s) * np.sqrt(1.0 + np.sin(u) ** 2) / self.a
            u = u - step
            if np.all(np.abs(step) < 1e-15 * (1.0 + np.abs(u))):
                break
        return u

    def curvature(self, s):
        u = self.parameter(s)
        su = np.sin(u)
        q = 1.0 + su * su
        return 3.0 * np.cos(u) / (self.a * np.sqrt(q)), -6.0 * su / (self.a**2 * q)

    def position(self, s):
        u = self.parameter(s)
        q = 1.0 + np.sin(u) ** 2
        x = self.a * np.cos(u) / q
        y = self.a * np.sin(u) * np.cos(u) / q
        return _rotate(x, y, np.pi / 4 + self.heading)


class Circle(Path):
    closed = True

    def __init__(self, radius: float, left: bool = True, heading: float = 0.0):
        self.radius, self.sign, self.heading = float(radius), (1.0 if left else -1.0), float(heading)
        self.period = 2 * np.pi * self.radius

    def curvature(self, s):
        s = np.asarray(s, dtype=float)
        return np.full_like(s, self.sign / self.radius), np.zeros_like(s)

    def position(self, s):
        phi = np.asarray(s, dtype=float) / self.radius
        x = self.radius * np.sin(phi)
        y = self.sign * self.radius * (1.0 - np.cos(phi))
        return _rotate(x, y, self.heading)


class Straight(Path):
    def __init__(self, heading: float = 0.0):
        self.heading = float(heading)

    def curvature(self, s):
        s = np.asarray(s, dtype=float)
        return np.zeros_like(s), np.zeros_like(s)

    def position(self, s):
        s = np.asarray(s, dtype=float)
        return _rotate(s, np.zeros_like(s), self.heading)


class _ArcLengthTable:
    """Arc length s(u) of a parametric curve and its inverse u(s).

    s is accumulated by 8-point Gauss-Legendre quadrature on each of n cells (error far
    below 1e-12 m for smooth curves); the inverse is a cubic Hermite spline that uses the
    exact derivative du/ds = 1 / |r'(u)|.
    """

    def __init__(self, speed, u0: float, u1: float, n: int = 20000):
        nodes, weights = np.polynomial.legendre.leggauss(8)
        u = np.linspace(u0, u1, n + 1)
        half = 0.5 * (u[1:] - u[:-1])
        mid = 0.5 * (u[1:] + u[:-1])
        pts = mid[:, None] + half[:, None] * nodes[None, :]
        cell = (speed(pts.ravel()).reshape(pts.shape) * weights[None, :]).sum(axis=1) * half
        s = np.concatenate([[0.0], np.cumsum(cell)])
        self.u_nodes, self.s_nodes = u, s
        self.total = float(s[-1])
        self._inv = interpolate.CubicHermiteSpline(s, u, 1.0 / speed(u))

    def parameter(self, s):
        return self._inv(np.clip(np.asarray(s, dtype=float), 0.0, self.total))


class LaneChange(Path):
    """Straight, then y = d S(x / L) over 0 <= x <= L (S the quintic smoothstep), then straight."""

    def __init__(self, offset: float, length: float, start: float, heading: float = 0.0):
        self.d, self.L, self.start, self.heading = float(offset), float(length), float(start), float(heading)
        self._tab = _ArcLengthTable(lambda x: np.sqrt(1.0 + self._dy(x)[0] ** 2), 0.0, self.L, n=4000)

    def _dy(self, x):
        q = np.clip(np.asarray(x, dtype=float) / self.L, 0.0, 1.0)
        d, L = self.d, self.L
        y1 = d * 30.0 * q * q * (1 - q) ** 2 / L
        y2 = d * 60.0 * q * (1 - q) * (1 - 2 * q) / L**2
        y3 = d * 60.0 * (1 - 6 * q + 6 * q * q) / L**3
        return y1, y2, y3

    def _split(self, s):
        s = np.asarray(s, dtype=float)
        inside = (s > self.start) & (s < self.start + self._tab.total)
        x = self._tab.parameter(s - self.start)
        return s, inside, x

    def curvature(self, s):
        s, inside, x = self._split(s)
        y1, y2, y3 = self._dy(x)
        g = 1.0 + y1 * y1
        kappa = y2 / g**1.5
        dk_dx = (y3 * g - 3.0 * y1 * y2 * y2) / g**2.5
        dk_ds = dk_dx / np.sqrt(g)
        return np.where(inside, kappa, 0.0), np.where(inside, dk_ds, 0.0)

    def position(self, s):
        s, inside, x = self._split(s)
        before = s <= self.start
        after_len = self.start + self._tab.total
        q = np.clip(x / self.L, 0.0, 1.0)
        y_in = self.d * smoothstep(q)[0]
        X = np.where(before, s, np.where(inside, self.start + x, self.start + self.L + (s - after_len)))
        Y = np.where(before, 0.0, np.where(inside, y_in, self.d))
        return _rotate(X, Y, self.heading)


class Waypoints(Path):
    """Parametric smoothing spline of degree 5 through waypoints (scipy splprep)."""

    def __init__(self, x, y, smoothing: float, closed: bool):
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        if closed and (x[0] != x[-1] or y[0] != y[-1]):
            x, y = np.append(x, x[0]), np.append(y, y[0])
        chord = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
        u = chord / chord[-1]
        s_param = len(x) * smoothing**2
        self.tck, _ = interpolate.splprep([x, y], u=u, k=5, s=s_param, per=1 if closed else 0, quiet=2)
        self.closed = closed
        self._tab = _ArcLengthTable(lambda uu: np.hypot(*self._der(uu, 1)), 0.0, 1.0, n=20000)
        self.length = np.inf if closed else self._tab.total
        self.period = self._tab.total if closed else np.inf

    def _der(self, u, k):
        return interpolate.splev(u, self.tck, der=k)

    def _u(self, s):
        s = np.asarray(s, dtype=float)
        if self.closed:
            s = np.mod(s, self._tab.total)
        return self._tab.parameter(s)

    def curvature(self, s):
        u = self._u(s)
        x1, y1 = self._der(u, 1)
        x2, y2 = self._der(u, 2)
        x3, y3 = self._der(u, 3)
        sp2 = x1 * x1 + y1 * y1
        cross = x1 * y2 - y1 * x2
        kappa = cross / sp2**1.5
        dk_du = ((x1 * y3 - y1 * x3) * sp2 - 3.0 * cross * (x1 * x2 + y1 * y2)) / sp2**2.5
        return kappa, dk_du / np.sqrt(sp2)

    def position(self, s):
        x, y = interpolate.splev(self._u(s), self.tck)
        return np.asarray(x), np.asarray(y)

    #: relative parametric speed |r'(u)| / mean below which the spline is taken to stop
    STOP_TOL = 1e-6

    def cusps(self, s_max: float = np.inf) -> list[tuple[float, float, float, str]]:
        """Points up to arc length s_max where the spline cannot be driven: (s, x, y, what).

        A scooter follows a path forwards, with finite curvature. The spline breaks that
        where its tangent reverses (a path that turns back along itself: x'(u) and y'(u)
        change sign together, so the heading jumps by 180 degrees and the curvature formula
        sees a straight line) or where its parametric speed |r'(u)| vanishes (a cusp). Both
        are found on the arc-length table's nodes: a reversal as a negative dot product of
        the tangents of neighbouring nodes (the tangent turns by more than 90 degrees within
        about 1/20000 of the path), a stop as |r'(u)| below STOP_TOL of its mean.
        """
        u, s_nodes = self._tab.u_nodes, self._tab.s_nodes
        x1, y1 = (np.asarray(a) for a in self._der(u, 1))
        speed = np.hypot(x1, y1)
        mean = self._tab.total / (u[-1] - u[0])
        dots = x1[:-1] * x1[1:] + y1[:-1] * y1[1:]
        bad = np.zeros(u.size, bool)
        bad[:-1] |= dots < 0
        bad |= speed < self.STOP_TOL * mean
        limit = s_max if not self.closed else min(s_max, self._tab.total)
        out = []
        idx = np.nonzero(bad & (s_nodes <= limit))[0]
        # one entry per place: consecutive flagged nodes belong to the same cusp
        starts = idx[np.concatenate([[True], np.diff(idx) > 1])] if idx.size else idx
        for i in starts:
            j = i + int(np.argmin(speed[i:i + 2]))  # the node with the smaller speed
            xs, ys = interpolate.splev(u[j], self.tck)
            reverses = (j < dots.size and dots[j] < 0) or (j > 0 and dots[j - 1] < 0)
            what = "reverses direction" if reverses else "stops (its tangent vanishes)"
            out.append((float(s_nodes[j]), float(xs), float(ys), what))
        return out


def make_path(spec) -> Path:
    if isinstance(spec, sc.LemniscatePath):
        return Lemniscate(spec.a, spec.heading_deg * DEG)
    if isinstance(spec, sc.CirclePath):
        return Circle(spec.radius, spec.direction == "left", spec.heading_deg * DEG)
    if isinstance(spec, sc.StraightPath):
        return Straight(spec.heading_deg * DEG)
    if isinstance(spec, sc.LaneChangePath):
        return LaneChange(spec.offset, spec.length, spec.start, spec.heading_deg * DEG)
    if isinstance(spec, sc.WaypointsPath):
        return Waypoints(spec.x_m, spec.y_m, spec.smoothing, spec.closed)
    raise TypeError(f"unknown path {spec!r}")


# ----------------------------------------------------------------------------- direct steering


class SteeringProfile:
    """delta(t) [rad] and delta_dot(t) [rad/s]."""

    def evaluate(self, t):  # pragma: no cover - interface
        raise NotImplementedError


@dataclass(frozen=True)
class _Constant(SteeringProfile):
    angle: float

    def evaluate(self, t):
        t = np.asarray(t, dtype=float)
        return np.full_like(t, self.angle), np.zeros_like(t)


@dataclass(frozen=True)
class _Step(SteeringProfile):
    angle: float
    time: float
    transition: float

    def evaluate(self, t):
        s, ds, _ = smoothstep((np.asarray(t, dtype=float) - self.time) / self.transition)
        return self.angle * s, self.angle * ds / self.transition


@dataclass(frozen=True)
class _Ramp(SteeringProfile):
    """delta_dot = rate [S((t - t0)/T) - S((t - t1)/T)], its integral delta rises by rate (t1 - t0)."""

    angle: float
    t0: float
    t1: float
    transition: float

    def evaluate(self, t):
        t = np.asarray(t, dtype=float)
        rate = self.angle / (self.t1 - self.t0)
        T = self.transition
        a0, _, i0 = smoothstep((t - self.t0) / T)
        a1, _, i1 = smoothstep((t - self.t1) / T)
        return rate * T * (i0 - i1), rate * (a0 - a1)


@dataclass(frozen=True)
class _Sine(SteeringProfile):
    amplitude: float
    frequency: float
    phase: float
    offset: float

    def evaluate(self, t):
        w = 2 * np.pi * self.frequency
        arg = w * np.asarray(t, dtype=float) + self.phase
        return self.offset + self.amplitude * np.sin(arg), self.amplitude * w * np.cos(arg)


@dataclass(frozen=True)
class _Triangle(SteeringProfile):
    amplitude: float
    period: float

    def evaluate(self, t):
        p = np.mod(np.asarray(t, dtype=float) / self.period + 0.25, 1.0)  # 0.25: start at 0, rising
        tri = np.where(p < 0.5, 4.0 * p - 1.0, 3.0 - 4.0 * p)
        rate = np.where(p < 0.5, 4.0, -4.0) * self.amplitude / self.period
        return self.amplitude * tri, rate


@dataclass(frozen=True)
class _Chirp(SteeringProfile):
    amplitude: float
    f0: float
    f1: float
    sweep: float

    def evaluate(self, t):
        t = np.asarray(t, dtype=float)
        k = (self.f1 - self.f0) / self.sweep
        tc = np.minimum(t, self.sweep)
        phase = 2 * np.pi * (self.f0 * tc + 0.5 * k * tc * tc + self.f1 * (t - tc))
        freq = np.where(t < self.sweep, self.f0 + k * t, self.f1)
        return self.amplitude * np.sin(phase), self.amplitude * 2 * np.pi * freq * np.cos(phase)


class _Table(SteeringProfile):
    def __init__(self, times, angles):
        self._spl = interpolate.CubicSpline(np.asarray(times, float), np.asarray(angles, float))
        self._der = self._spl.derivative()

    def evaluate(self, t):
        t = np.asarray(t, dtype=float)
        return self._spl(t), self._der(t)


def make_steering(spec) -> SteeringProfile:
    if isinstance(spec, sc.ConstantSteering):
        return _Constant(spec.angle_deg * DEG)
    if isinstance(spec, sc.StepSteering):
        return _Step(spec.angle_deg * DEG, spec.time, spec.transition_time)
    if isinstance(spec, sc.RampSteering):
        return _Ramp(spec.angle_deg * DEG, spec.start_time, spec.end_time, spec.transition_time)
    if isinstance(spec, sc.SineSteering):
        return _Sine(spec.amplitude_deg * DEG, spec.frequency_hz, spec.phase_deg * DEG, spec.offset_deg * DEG)
    if isinstance(spec, sc.TriangleSteering):
        return _Triangle(spec.amplitude_deg * DEG, spec.period)
    if isinstance(spec, sc.ChirpSteering):
        return _Chirp(spec.amplitude_deg * DEG, spec.start_frequency_hz, spec.end_frequency_hz, spec.sweep_time)
    if isinstance(spec, sc.TableSteering):
        return _Table(spec.time_s, np.asarray(spec.steering_deg) * DEG)
    raise TypeError(f"unknown steering profile {spec!r}")


# ----------------------------------------------------------------------------- the planner


@dataclass(frozen=True)
class Signals:
    """Planner-independent input series at times t (see the module docstring).

    Attributes
    ----------
    t : time [s]; v : speed [m/s]; v_dot : dv/dt [m/s^2]
    x, y : X and Y of the module docstring ([1/m], [1/m^2 * m/s] for a path)
    path_mode : True when X, Y come from a path (alpha = the planner's wheelbase)
    """

    t: np.ndarray
    v: np.ndarray
    v_dot: np.ndarray
    x: np.ndarray
    y: np.ndarray
    path_mode: bool

    def steering(self, alpha: float):
        """delta [rad] and delta_dot [rad/s] for planner factor alpha (wheelbase or 1)."""
        tan_d = alpha * self.x
        return np.arctan(tan_d), alpha * self.y / (1.0 + tan_d * tan_d)


class Planner:
    """Turns a scenario's ``inputs`` section into signals as functions of time."""

    def __init__(self, inputs: sc.Inputs):
        self.spec = inputs
        self.speed = make_speed(inputs.speed)
        self.path = make_path(inputs.path) if inputs.path is not None else None
        self.steer = make_steering(inputs.steering) if inputs.steering is not None else None

    @property
    def path_mode(self) -> bool:
        return self.path is not None

    def signals(self, t) -> Signals:
        """Evaluate all input series at times t [s] (scalar or array)."""
        t = np.asarray(t, dtype=float)
        v, vd = self.speed.evaluate(t)
        if self.path is not None:
            s = self.speed.distance(t)
            kappa, dkappa = self.path.curvature(s)
            return Signals(t, v, vd, kappa, dkappa * v, True)
        delta, delta_dot = self.steer.evaluate(t)
        tan_d = np.tan(delta)
        return Signals(t, v, vd, tan_d, delta_dot * (1.0 + tan_d * tan_d), False)

    def alpha(self, planner_wheelbase: float) -> float:
        return planner_wheelbase if self.path_mode else 1.0

    def check(self, duration: float, time_step: float) -> None:
        """Reject inputs that cannot be driven: negative speed, running off the path's end."""
        t = np.linspace(0.0, duration, int(round(duration / time_step)) * 2 + 1)
        v, _ = self.speed.evaluate(t)
        problems = []
        if np.min(v) < -1e-9:
            i = int(np.argmin(v))
            problems.append(("inputs.speed", f"speed goes negative ({v[i]:.4g} m/s at t = {t[i]:.4g} s)"))
        if self.path is not None and np.isfinite(self.path.length):
            travelled = float(self.speed.distance(duration))
            if travelled > self.path.length:
                problems.append(
                    ("inputs.path", f"the path is {self.path.length:.4g} m long but the speed profile travels "
                                    f"{travelled:.4g} m in {duration} s (shorten the run or set closed: true)")
                )
        if self.path is not None and hasattr(self.path, "cusps"):
            dist = self.speed.distance(t)
            for s_c, x_c, y_c, what in self.path.cusps(float(dist[-1]))[:1]:
                t_c = float(t[min(int(np.searchsorted(dist, s_c)), t.size - 1)])
                problems.append((
                    "inputs.path",
                    f"the waypoint path {what} at (x, y) = ({x_c:.4g}, {y_c:.4g}) m, arc length {s_c:.4g} m (reached "
                    f"at t = {t_c:.3g} s): a scooter cannot follow a path that turns back on itself or has a cusp; "
                    f"add waypoints that round the turn, or a larger smoothing"))
        if problems:
            raise ScenarioError(problems)
