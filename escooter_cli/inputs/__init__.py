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

The kinds live in one module per family, each kind's validation model, numerics and
words together, registered in a :class:`~escooter_cli.registry.Registry`: path types in
:mod:`.paths` (``PATHS``), speed profiles in :mod:`.speeds` (``SPEEDS``), steering
profiles in :mod:`.steering` (``STEERING``). :func:`make_path`, :func:`make_speed` and
:func:`make_steering` look a validated section's kind up there.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..errors import ScenarioError
from ._base import DEG, smoothstep
from .paths import PATHS, Circle, LaneChange, Lemniscate, Path, Straight, Waypoints, make_path
from .speeds import (SPEEDS, ConstantSpeedProfile, SinusoidSpeedProfile, SpeedProfile, TableSpeedProfile,
                     TrapezoidSpeedProfile, make_speed)
from .steering import STEERING, SteeringProfile, make_steering

if TYPE_CHECKING:  # the scenario models import this package
    from .. import scenario as sc

__all__ = ["DEG", "PATHS", "SPEEDS", "STEERING", "Circle", "ConstantSpeedProfile", "LaneChange", "Lemniscate",
           "Path", "Planner", "Signals", "SinusoidSpeedProfile", "SpeedProfile", "SteeringProfile", "Straight",
           "TableSpeedProfile", "TrapezoidSpeedProfile", "Waypoints", "make_path", "make_speed", "make_steering",
           "smoothstep"]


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

    def breakpoints(self, duration: float) -> list[float]:
        """The sorted times [s] in (0, duration) where an input's derivative jumps: the
        corners of steering and speed profiles, and the times the path's breakpoints are
        reached (a closed path's each time round)."""
        times = list(self.speed.breakpoints(duration))
        if self.steer is not None:
            times += self.steer.breakpoints(duration)
        if self.path is not None:
            marks = np.asarray(self.path.breakpoints(), float)
            if marks.size:
                t = np.linspace(0.0, duration, 20001)
                s = self.speed.distance(t)
                laps = np.arange(int(s[-1] // self.path.period) + 1 if np.isfinite(self.path.period) else 1)
                period = self.path.period if np.isfinite(self.path.period) else 0.0
                targets = (marks[None, :] + period * laps[:, None]).ravel()
                targets = targets[(targets > s[0]) & (targets < s[-1])]
                times += [self._time_at(float(x), t, s) for x in targets]
        return sorted({float(x) for x in times if 0.0 < x < duration})

    def _time_at(self, s_target: float, t, s) -> float:
        """The first time [s] the travelled distance reaches s_target (bracketed on t, s)."""
        from scipy import optimize

        k = int(np.searchsorted(s, s_target))
        lo, hi = float(t[max(k - 1, 0)]), float(t[min(k, t.size - 1)])
        if hi <= lo:
            return hi
        return float(optimize.brentq(lambda x: float(self.speed.distance(x)) - s_target, lo, hi, xtol=1e-12))

    def alpha(self, planner_wheelbase: float) -> float:
        return planner_wheelbase if self.path_mode else 1.0

    def check(self, duration: float, time_step: float) -> None:
        """Reject inputs that cannot be driven: negative speed, running off the path's end, a place
        the path cannot be driven (:meth:`Path.defects`)."""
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
        if self.path is not None:
            dist = self.speed.distance(t)

            def reached(s_c: float) -> float:
                return float(t[min(int(np.searchsorted(dist, s_c)), t.size - 1)])

            problems += [("inputs.path", msg) for msg in self.path.defects(float(dist[-1]), reached)[:1]]
        if problems:
            raise ScenarioError(problems)
