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
from pydantic import Field, model_validator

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


@PATHS.register("lane_change", "a lane change: straight, a minimum-jerk lateral shift, straight", part="model")
class LaneChangePath(StrictModel):
    """Straight lead-in, a minimum-jerk lateral shift y = offset (10 q^3 - 15 q^4 + 6 q^5), then straight."""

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


def make_path(spec: Any) -> Path:
    """The geometry of a validated ``inputs.path`` section, by its registered kind."""
    return PATHS[spec.type].model.build(spec)
