"""Path types: each kind's scenario model, its geometry and its words, registered in PATHS.

A kind is one block: the geometry (a :class:`Path`: curvature and its arc-length
derivative from closed forms or exact spline derivatives, never from differencing samples,
and the position in the world frame) and its validation model, registered with
``@PATHS.register(name, description, part="model")``. The model's ``build()`` returns the
geometry and ``describe(num)`` the path in words (``num`` formats a number for people).
The scenario's ``inputs.path`` is the union of the registered models
(:meth:`~escooter_cli.registry.Registry.union`), so a new path type is added here alone.
"""

from __future__ import annotations

from typing import Any, Callable, ClassVar, Literal

import numpy as np
from pydantic import Field, ValidationInfo, field_validator, model_validator

from .._fields import MAX_TABLE_ROWS, F, StrictModel
from ..registry import Registry
from ._base import DEG, Num, smoothstep

PATHS = Registry("path type")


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

    def defects(self, s_max: float, reached: Callable[[float], float]) -> list[str]:
        """Why the path cannot be driven up to arc length s_max [m], one message per place
        (none for a path that can); ``reached(s)`` is the time [s] the scooter gets to s."""
        return []

    def breakpoints(self) -> list[float]:
        """Arc lengths [m] (within one period of a closed path) where dkappa/ds jumps."""
        return []


def _rotate(x, y, angle):
    c, s = np.cos(angle), np.sin(angle)
    return c * x - s * y, s * x + c * y


class _ArcLengthTable:
    """Arc length s(u) of a parametric curve and its inverse u(s).

    s is accumulated by 8-point Gauss-Legendre quadrature on each of n cells (error far
    below 1e-12 m for smooth curves); the inverse is a cubic Hermite spline that uses the
    exact derivative du/ds = 1 / |r'(u)|.
    """

    def __init__(self, speed, u0: float, u1: float, n: int = 20000):
        from scipy import interpolate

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


# ----------------------------------------------------------------------------- lemniscate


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
        from scipy import special

        self._ellipkinc = special.ellipkinc
        self.a = float(a)
        self.heading = float(heading)
        self.u0 = -np.pi / 2
        self._s_u0 = self.a * special.ellipkinc(self.u0, -1.0)
        self.period = 4.0 * self.a * special.ellipk(-1.0)
        self.length = np.inf

    def arc_length(self, u):
        return self.a * self._ellipkinc(np.asarray(u, float), -1.0) - self._s_u0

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


@PATHS.register("lemniscate", "a lemniscate of Bernoulli (the paper's figure eight)", part="model")
class LemniscatePath(StrictModel):
    """Lemniscate of Bernoulli r^2 = a^2 cos 2phi, from the crossing, first lobe counter-clockwise."""

    type: Literal["lemniscate"] = Field(description="selects this kind: lemniscate")
    a: float = F(15.0, "m", "half-width a of the lemniscate (vertex curvature 3/a)", gt=0)
    heading_deg: float = F(0.0, "deg", "heading psi(0) at the start")

    def build(self) -> Path:
        return Lemniscate(self.a, self.heading_deg * DEG)

    def describe(self, num: Num) -> str:
        return f"a lemniscate of Bernoulli of half-width a = {num(self.a)} m"


# ----------------------------------------------------------------------------- circle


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


@PATHS.register("circle", "a circle", part="model")
class CirclePath(StrictModel):
    type: Literal["circle"] = Field(description="selects this kind: circle")
    radius: float = F(10.0, "m", "radius", gt=0)
    direction: Literal["left", "right"] = Field("left", description="left: counter-clockwise (delta > 0)")
    heading_deg: float = F(0.0, "deg", "heading psi(0) at the start")

    def build(self) -> Path:
        return Circle(self.radius, self.direction == "left", self.heading_deg * DEG)

    def describe(self, num: Num) -> str:
        return f"a circle of radius {num(self.radius)} m to the {self.direction}"


# ----------------------------------------------------------------------------- straight


class Straight(Path):
    def __init__(self, heading: float = 0.0):
        self.heading = float(heading)

    def curvature(self, s):
        s = np.asarray(s, dtype=float)
        return np.zeros_like(s), np.zeros_like(s)

    def position(self, s):
        s = np.asarray(s, dtype=float)
        return _rotate(s, np.zeros_like(s), self.heading)


@PATHS.register("straight", "a straight line", part="model")
class StraightPath(StrictModel):
    type: Literal["straight"] = Field(description="selects this kind: straight")
    heading_deg: float = F(0.0, "deg", "heading")

    def build(self) -> Path:
        return Straight(self.heading_deg * DEG)

    def describe(self, num: Num) -> str:
        return "a straight line"


# ----------------------------------------------------------------------------- lane change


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

    def breakpoints(self):
        return [self.start, self.start + self._tab.total]


@PATHS.register("lane_change", "a lane change: straight, a minimum-jerk lateral shift, straight", part="model")
class LaneChangePath(StrictModel):
    """Straight lead-in, a minimum-jerk lateral shift y = offset (10 q^3 - 15 q^4 + 6 q^5), then straight."""

    RATE_JUMPS: ClassVar[str] = ("a lane change is not twice differentiable in time (its curvature rate jumps "
                                 "where the shift begins and ends)")

    type: Literal["lane_change"] = Field(description="selects this kind: lane_change")
    offset: float = F(3.0, "m", "lateral shift, positive to the left")
    length: float = F(20.0, "m", "longitudinal length of the shift", gt=0)
    start: float = F(10.0, "m", "straight distance before the shift begins", ge=0)
    heading_deg: float = F(0.0, "deg", "heading psi(0) at the start")

    @model_validator(mode="after")
    def _nonzero(self) -> "LaneChangePath":
        if self.offset == 0:
            raise ValueError("offset must not be 0 (use type: straight)")
        return self

    def build(self) -> Path:
        return LaneChange(self.offset, self.length, self.start, self.heading_deg * DEG)

    def describe(self, num: Num) -> str:
        return (f"a lane change of {num(abs(self.offset))} m to the {'left' if self.offset >= 0 else 'right'} over "
                f"{num(self.length)} m, after {num(self.start)} m of straight road")


# ----------------------------------------------------------------------------- waypoints


class Waypoints(Path):
    """Parametric smoothing spline of degree 5 through waypoints (scipy splprep)."""

    def __init__(self, x, y, smoothing: float, closed: bool):
        from scipy import interpolate

        self._splev = interpolate.splev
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
        return self._splev(u, self.tck, der=k)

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
        x, y = self._splev(self._u(s), self.tck)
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
            xs, ys = self._splev(u[j], self.tck)
            reverses = (j < dots.size and dots[j] < 0) or (j > 0 and dots[j - 1] < 0)
            what = "reverses direction" if reverses else "stops (its tangent vanishes)"
            out.append((float(s_nodes[j]), float(xs), float(ys), what))
        return out

    def defects(self, s_max: float, reached: Callable[[float], float]) -> list[str]:
        return [f"the waypoint path {what} at (x, y) = ({x_c:.4g}, {y_c:.4g}) m, arc length {s_c:.4g} m (reached "
                f"at t = {reached(s_c):.3g} s): a scooter cannot follow a path that turns back on itself or has a "
                f"cusp; add waypoints that round the turn, or a larger smoothing"
                for s_c, x_c, y_c, what in self.cusps(s_max)]


@PATHS.register("waypoints", "waypoints through a smoothing spline of degree 5", part="model")
class WaypointsPath(StrictModel):
    """Waypoints through a parametric smoothing spline of degree 5 (curvature rate continuous).

    CSV columns x_m, y_m. The scooter starts at the first waypoint along the spline's tangent.
    """

    #: the columns a ``file:`` key may give instead (read by the scenario loader)
    CSV_COLUMNS: ClassVar[tuple[str, ...]] = ("x_m", "y_m")

    type: Literal["waypoints"] = Field(description="selects this kind: waypoints")
    x_m: list[float] = F(..., "m", "x coordinates", max_length=MAX_TABLE_ROWS)
    y_m: list[float] = F(..., "m", "y coordinates", max_length=MAX_TABLE_ROWS)
    smoothing: float = F(
        0.05, "m", "allowed RMS distance of the spline from the waypoints (0: interpolate)", ge=0
    )
    closed: bool = Field(False, description="true: a closed loop driven repeatedly")

    @model_validator(mode="after")
    def _check(self) -> "WaypointsPath":
        if len(self.x_m) != len(self.y_m):
            raise ValueError(f"x_m has {len(self.x_m)} entries but y_m has {len(self.y_m)}")
        if len(self.x_m) < 6:
            raise ValueError(f"a degree-5 spline needs at least 6 waypoints, got {len(self.x_m)}")
        for i in range(1, len(self.x_m)):
            if self.x_m[i] == self.x_m[i - 1] and self.y_m[i] == self.y_m[i - 1]:
                raise ValueError(f"waypoints {i} and {i + 1} coincide")
        return self

    def build(self) -> Path:
        return Waypoints(self.x_m, self.y_m, self.smoothing, self.closed)

    def describe(self, num: Num) -> str:
        return f"a smoothed spline through {len(self.x_m)} waypoints" + (" (a closed loop)" if self.closed else "")


# ----------------------------------------------------------------------------- clothoid track


class ClothoidTrack(Path):
    """Straights and circular arcs joined by clothoids (Euler spirals), as roads and tracks are laid out.

    The track is a chain of pieces, each with a curvature linear in arc length,
    kappa(s) = kappa_0 + c (s - s_0): straights (kappa_0 = c = 0), arcs (c = 0) and clothoids
    (c != 0). The heading is its integral, psi(s) = psi_0 + kappa_0 u + c u^2 / 2 with
    u = s - s_0, and the position the integral of (cos psi, sin psi), in closed form on every
    piece: straight and arc elementary, a clothoid by the Fresnel integrals. Completing the
    square, kappa_0 u + c u^2 / 2 = (c/2) (u + kappa_0/c)^2 - kappa_0^2 / (2c), and with
    t = (u + kappa_0/c) sqrt(|c| / pi),

        x + i y = x_0 + i y_0 + sqrt(pi / |c|) e^{i phi} [C(t) - C(t_0) + i sgn(c) (S(t) - S(t_0))],

    phi = psi_0 - kappa_0^2 / (2c), C and S the Fresnel integrals int_0^t cos(pi tau^2 / 2)
    and int_0^t sin(pi tau^2 / 2) (scipy.special.fresnel). Each piece starts where the one
    before ends, so position, heading and curvature are continuous; dkappa/ds = c jumps
    where a clothoid meets a straight or an arc.

    Parameters
    ----------
    pieces : list of (length [m], kappa_0 [1/m], c [1/m^2])
    heading : float
        Heading at the start [rad]; the track starts at the origin.
    closed : bool
        Driven repeatedly (arc length taken modulo the track's length).
    """

    def __init__(self, pieces, heading: float = 0.0, closed: bool = False):
        from scipy import special

        self._fresnel = special.fresnel
        L, k0, c = (np.array([p[i] for p in pieces], float) for i in range(3))
        n = L.size
        self.L, self.k0, self.c = L, k0, c
        self.s0 = np.concatenate([[0.0], np.cumsum(L)[:-1]])
        self.x0, self.y0, self.psi0 = np.zeros(n), np.zeros(n), np.zeros(n)
        x, y, psi = 0.0, 0.0, float(heading)
        for i in range(n):  # each piece starts at the end of the one before
            self.x0[i], self.y0[i], self.psi0[i] = x, y, psi
            xe, ye = self._local(np.array([L[i]]), np.array([i]))
            x, y = float(xe[0]), float(ye[0])
            psi = psi + k0[i] * L[i] + 0.5 * c[i] * L[i] ** 2
        self.end = (x, y, psi)
        self.total = float(np.sum(L))
        self.closed = bool(closed)
        self.length = np.inf if closed else self.total
        self.period = self.total if closed else np.inf

    def breakpoints(self):
        return [float(x) for x in self.s0] + [self.total]

    def _piece(self, s):
        """Piece index and arc length u within it [m] for track arc lengths s."""
        s = np.asarray(s, dtype=float)
        s = np.mod(s, self.total) if self.closed else np.clip(s, 0.0, self.total)
        i = np.clip(np.searchsorted(self.s0, s, side="right") - 1, 0, self.s0.size - 1)
        return i, np.minimum(s - self.s0[i], self.L[i])

    def _local(self, u, i):
        """Position [m] at arc length u into pieces i, from the closed forms of the class docstring."""
        k0, c, psi0 = self.k0[i], self.c[i], self.psi0[i]
        x, y = np.array(u * np.cos(psi0)), np.array(u * np.sin(psi0))  # straights
        arc = (c == 0) & (k0 != 0)
        if np.any(arc):
            k, p, ua = k0[arc], psi0[arc], u[arc]
            x[arc] = (np.sin(p + k * ua) - np.sin(p)) / k
            y[arc] = (np.cos(p) - np.cos(p + k * ua)) / k
        spiral = c != 0
        if np.any(spiral):
            k, cc, p, us = k0[spiral], c[spiral], psi0[spiral], u[spiral]
            a, sg = np.abs(cc), np.sign(cc)
            scale = np.sqrt(a / np.pi)
            s_0, c_0 = self._fresnel(k / cc * scale)
            s_1, c_1 = self._fresnel((us + k / cc) * scale)
            re, im = c_1 - c_0, sg * (s_1 - s_0)
            phi = p - k * k / (2.0 * cc)
            f = np.sqrt(np.pi / a)
            x[spiral] = f * (np.cos(phi) * re - np.sin(phi) * im)
            y[spiral] = f * (np.sin(phi) * re + np.cos(phi) * im)
        return x + self.x0[i], y + self.y0[i]

    def curvature(self, s):
        i, u = self._piece(s)
        return self.k0[i] + self.c[i] * u, self.c[i].copy()

    def heading(self, s):
        """psi(s) [rad], continuous (not wrapped)."""
        i, u = self._piece(s)
        return self.psi0[i] + self.k0[i] * u + 0.5 * self.c[i] * u * u

    def position(self, s):
        i, u = self._piece(s)
        return self._local(u, i)


class TrackSegment(StrictModel):
    """A segment of a clothoid track: a straight (length) or a turn (radius, angle_deg, transition).

    A turn is a clothoid from the straight into a circular arc, the arc, and a clothoid back
    to the straight.
    """

    length: float | None = F(None, "m", "straight: its length", gt=0)
    radius: float | None = F(None, "m", "turn: the radius of its circular arc", gt=0)
    angle_deg: float | None = F(None, "deg", "turn: the change of heading over the whole turn, its clothoids "
                                             "included; > 0 turns left", ge=-360, le=360)
    transition: float | None = F(None, "m", "turn: the length of each of its two clothoids (over which the "
                                            "curvature changes linearly between 0 and 1/radius); at most "
                                            "radius x |angle|", gt=0)

    @model_validator(mode="after")
    def _straight_or_turn(self) -> "TrackSegment":
        turn = [k for k in ("radius", "angle_deg", "transition") if getattr(self, k) is not None]
        if self.length is not None and turn:
            raise ValueError(f"give length (a straight) or radius, angle_deg and transition (a turn), not both "
                             f"(got length and {', '.join(turn)})")
        if self.length is None and len(turn) < 3:
            missing = [k for k in ("radius", "angle_deg", "transition") if getattr(self, k) is None]
            raise ValueError(f"a turn needs radius, angle_deg and transition; {', '.join(missing)} missing (a "
                             f"straight: give length alone)")
        if self.angle_deg == 0:
            raise ValueError("angle_deg must not be 0 (a straight: give length)")
        return self

    @field_validator("transition")
    @classmethod
    def _fits_the_turn(cls, transition: float | None, info: ValidationInfo) -> float | None:
        radius, angle = info.data.get("radius"), info.data.get("angle_deg")
        if transition is not None and radius is not None and angle:
            most = radius * abs(angle) * DEG  # the two clothoids alone turn by transition / radius
            if transition > most * (1.0 + 1e-12):
                raise ValueError(f"two clothoids of {transition:g} m into an arc of radius {radius:g} m turn the "
                                 f"heading by {transition / radius / DEG:.4g} deg, more than the turn's "
                                 f"{abs(angle):g} deg; at most {most:.4g} m (radius x |angle|)")
        return transition

    def pieces(self) -> list[tuple[float, float, float]]:
        """(length [m], kappa_0 [1/m], dkappa/ds [1/m^2]) of its straight, or of its turn's
        clothoid, arc (omitted when the clothoids make the whole turn) and clothoid."""
        if self.length is not None:
            return [(self.length, 0.0, 0.0)]
        kappa = np.copysign(1.0 / self.radius, self.angle_deg)
        lt = self.transition
        arc = self.radius * abs(self.angle_deg) * DEG - lt
        out = [(lt, 0.0, kappa / lt)]
        if arc > 1e-12 * lt:
            out.append((arc, kappa, 0.0))
        return out + [(lt, kappa, -kappa / lt)]


@PATHS.register("clothoid_track", "straights and circular arcs joined by clothoid transitions", part="model")
class ClothoidTrackPath(StrictModel):
    """A track of straights and turns joined by clothoids (Euler spirals), as roads are laid out.

    Each turn eases in and out: its curvature rises linearly with arc length from 0 to
    1/radius over `transition` metres, stays there on the arc, and falls back to 0 over
    another `transition` metres, so position, heading and curvature are continuous and a
    turn of radius R, angle A and transition T is R |A| + T long. The steering rate jumps
    where a clothoid begins or ends (dkappa/ds does). The track starts at the origin;
    an open track ends after its last segment.
    """

    RATE_JUMPS: ClassVar[str] = ("a clothoid track is not twice differentiable in time (its curvature rate, "
                                 "and so the steering rate, jumps where a clothoid begins or ends)")

    type: Literal["clothoid_track"] = Field(description="selects this kind: clothoid_track")
    segments: list[TrackSegment] = Field(min_length=1, max_length=MAX_TABLE_ROWS, description=(
        "the straights and turns in order, e.g. {length: 20} then {radius: 10, angle_deg: 90, transition: 6}"))
    heading_deg: float = F(0.0, "deg", "heading psi(0) at the start")
    closed: bool = Field(False, description="true: a closed loop driven repeatedly; it must end where it starts, "
                                            "at its start heading")

    @field_validator("closed")
    @classmethod
    def _closes(cls, closed: bool, info: ValidationInfo) -> bool:
        segments = info.data.get("segments")
        if not closed or not segments:
            return closed
        turned = sum(seg.angle_deg or 0.0 for seg in segments)
        if abs(turned - 360.0 * round(turned / 360.0)) > 1e-9 * max(1.0, abs(turned)):
            raise ValueError(f"the turns' angle_deg add up to {turned:g} deg, not a whole number of turns (a "
                             f"multiple of 360): the track cannot end at its start heading")
        track = ClothoidTrack([p for seg in segments for p in seg.pieces()])
        gap = float(np.hypot(*track.end[:2]))
        if gap > 1e-6 * max(1.0, track.total):
            x, y = (float(np.round(q, 9)) + 0.0 for q in track.end[:2])  # to the nanometre, no -0
            raise ValueError(f"the track ends at (x, y) = ({x:.6g}, {y:.6g}) m relative to its start, {gap:.4g} m "
                             f"away from it: a closed track must end where it starts")
        return closed

    def build(self) -> Path:
        return ClothoidTrack([p for seg in self.segments for p in seg.pieces()], self.heading_deg * DEG, self.closed)

    def describe(self, num: Num) -> str:
        turns = [seg for seg in self.segments if seg.length is None]
        length = sum(seg.length if seg.length is not None else seg.radius * abs(seg.angle_deg) * DEG + seg.transition
                     for seg in self.segments)

        def span(values, unit):
            lo, hi = min(values), max(values)
            return f"{num(lo)} {unit}" if lo == hi else f"{num(lo)}–{num(hi)} {unit}"

        what = f"a track of {len(self.segments) - len(turns)} straight(s) and {len(turns)} turn(s)"
        if turns:
            what += (f" of radius {span([t.radius for t in turns], 'm')}, each entered and left by clothoids of "
                     f"{span([t.transition for t in turns], 'm')}")
        return what + f", {num(length)} m long" + (" (a closed loop)" if self.closed else "")


def make_path(spec: Any) -> Path:
    """The geometry of a validated ``inputs.path`` section, by its registered kind."""
    return PATHS[spec.type].model.build(spec)
