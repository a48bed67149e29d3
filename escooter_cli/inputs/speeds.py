"""Speed profiles: each kind's scenario model, its numerics and its words, registered in SPEEDS.

A kind is one block: the profile (v(t), dv/dt(t) and the distance s(t) = int_0^t v,
closed form where one exists) and its validation model, registered with
``@SPEEDS.register(name, description, part="model")``. The model's ``build()`` returns the
profile and ``describe(num)`` the profile in words (``num`` formats a number for people).
The scenario's ``inputs.speed`` is the union of the registered models
(:meth:`~escooter_cli.registry.Registry.union`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from .._fields import MAX_TABLE_ROWS, F, StrictModel
from ..registry import Registry
from ._base import DEG, Num, check_table, smoothstep

SPEEDS = Registry("speed profile")


class SpeedProfile:
    """v(t), dv/dt(t) and travelled distance s(t) = int_0^t v."""

    def evaluate(self, t):  # pragma: no cover - interface
        raise NotImplementedError

    def distance(self, t):  # pragma: no cover - interface
        raise NotImplementedError

    def breakpoints(self, duration: float) -> list[float]:
        """Times [s] in [0, duration] where a derivative of v jumps (none: smooth)."""
        return []


# ----------------------------------------------------------------------------- constant


@dataclass(frozen=True)
class ConstantSpeedProfile(SpeedProfile):
    speed: float

    def evaluate(self, t):
        t = np.asarray(t, dtype=float)
        return np.full_like(t, self.speed), np.zeros_like(t)

    def distance(self, t):
        return self.speed * np.asarray(t, dtype=float)


@SPEEDS.register("constant", "a constant speed", part="model")
class ConstantSpeed(StrictModel):
    type: Literal["constant"] = Field(description="selects this kind: constant")
    speed: float = F(3.0, "m/s", "speed v", ge=0)

    def build(self) -> SpeedProfile:
        return ConstantSpeedProfile(self.speed)

    def describe(self, num: Num) -> str:
        return f"a constant speed of {num(self.speed)} m/s"


# ----------------------------------------------------------------------------- sinusoid


@dataclass(frozen=True)
class SinusoidSpeedProfile(SpeedProfile):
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


@SPEEDS.register("sinusoid", "a sinusoidal speed (the paper's profile)", part="model")
class SinusoidSpeed(StrictModel):
    """v = mean + amplitude * sin(angular_frequency * t + phase); the paper's profile by default."""

    type: Literal["sinusoid"] = Field(description="selects this kind: sinusoid")
    mean: float = F(2.5, "m/s", "mean speed", ge=0)
    amplitude: float = F(2.5, "m/s", "amplitude of the speed oscillation", ge=0)
    angular_frequency_rad_s: float = F(0.5, "rad/s", "angular frequency", ge=0)
    phase_deg: float = F(270.0, "deg", "phase at t = 0")

    @model_validator(mode="after")
    def _non_negative(self) -> "SinusoidSpeed":
        if self.amplitude > self.mean:
            raise ValueError(
                f"amplitude {self.amplitude} m/s exceeds mean {self.mean} m/s: the speed would go negative"
            )
        return self

    def build(self) -> SpeedProfile:
        return SinusoidSpeedProfile(self.mean, self.amplitude, self.angular_frequency_rad_s, self.phase_deg * DEG)

    def describe(self, num: Num) -> str:
        mean, amp = self.mean, self.amplitude
        return (f"the sinusoidal speed v(t) = {num(mean)} + {num(amp)} sin({num(self.angular_frequency_rad_s)} "
                f"rad/s · t + {num(self.phase_deg)}°) m/s, between {num(mean - amp)} and {num(mean + amp)} m/s")


# ----------------------------------------------------------------------------- trapezoid


@dataclass(frozen=True)
class TrapezoidSpeedProfile(SpeedProfile):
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

    def breakpoints(self, duration):
        return [x for _, t0, T in self._terms() for x in (t0, t0 + T)]


@SPEEDS.register("trapezoid", "speed up, cruise and brake, with minimum-jerk corners", part="model")
class TrapezoidSpeed(StrictModel):
    """Accelerate from start_speed to cruise_speed, cruise, and brake to final_speed.

    Corners are smoothed by a quintic (minimum-jerk) transition whose peak acceleration
    equals the given limit, so v, dv/dt and d2v/dt2 are continuous.
    """

    type: Literal["trapezoid"] = Field(description="selects this kind: trapezoid")
    start_speed: float = F(0.0, "m/s", "speed at t = 0", ge=0)
    cruise_speed: float = F(4.0, "m/s", "cruise speed", gt=0)
    acceleration: float = F(1.0, "m/s^2", "largest acceleration while speeding up", gt=0)
    deceleration: float = F(1.0, "m/s^2", "largest deceleration while braking", gt=0)
    start_time: float = F(0.0, "s", "time the acceleration begins", ge=0)
    brake_time: float | None = F(None, "s", "time braking begins; omitted: no braking", ge=0)
    final_speed: float = F(0.0, "m/s", "speed after braking", ge=0)

    def ramp_times(self) -> tuple[float, float]:
        up = 1.875 * abs(self.cruise_speed - self.start_speed) / self.acceleration
        down = 1.875 * abs(self.cruise_speed - self.final_speed) / self.deceleration
        return up, down

    @model_validator(mode="after")
    def _ordered(self) -> "TrapezoidSpeed":
        up, _ = self.ramp_times()
        if self.brake_time is not None and self.brake_time < self.start_time + up:
            raise ValueError(
                f"brake_time {self.brake_time} s is before the end of the acceleration phase "
                f"at {self.start_time + up:.4g} s"
            )
        return self

    def build(self) -> SpeedProfile:
        up, down = self.ramp_times()
        return TrapezoidSpeedProfile(self.start_speed, self.cruise_speed, self.start_time, up,
                                     self.brake_time, down, self.final_speed)

    def describe(self, num: Num) -> str:
        txt = (f"a speed rising from {num(self.start_speed)} m/s to {num(self.cruise_speed)} m/s "
               f"(acceleration up to {num(self.acceleration)} m/s²")
        if self.start_time:
            txt += f", from t = {num(self.start_time)} s"
        txt += ")"
        if self.brake_time is not None:
            txt += (f", braking from t = {num(self.brake_time)} s at up to {num(self.deceleration)} m/s² "
                    f"to {num(self.final_speed)} m/s")
        if self.start_speed == self.cruise_speed:
            txt = txt.replace(f"rising from {num(self.start_speed)} m/s to ", "of ")
        return txt


# ----------------------------------------------------------------------------- table


class TableSpeedProfile(SpeedProfile):
    """Cubic spline through (time, speed); its derivative and antiderivative are exact."""

    def __init__(self, times, speeds):
        from scipy import interpolate

        self._spl = interpolate.CubicSpline(np.asarray(times, float), np.asarray(speeds, float))
        self._der = self._spl.derivative()
        self._int = self._spl.antiderivative()
        self._int0 = float(self._int(0.0))

    def evaluate(self, t):
        t = np.asarray(t, dtype=float)
        return self._spl(t), self._der(t)

    def distance(self, t):
        return self._int(np.asarray(t, dtype=float)) - self._int0

    def breakpoints(self, duration):
        return [float(x) for x in self._spl.x]  # the spline's knots


@SPEEDS.register("table", "a speed from a table (cubic spline)", part="model")
class TableSpeed(StrictModel):
    """Speed from a table (cubic spline; its derivative gives dv/dt). CSV columns time_s, speed_m_s."""

    #: the columns a ``file:`` key may give instead (read by the scenario loader)
    CSV_COLUMNS: ClassVar[tuple[str, ...]] = ("time_s", "speed_m_s")

    type: Literal["table"] = Field(description="selects this kind: table")
    time_s: list[float] = F(..., "s", "sample times, strictly increasing, covering [0, duration]",
                            max_length=MAX_TABLE_ROWS)
    speed_m_s: list[float] = F(..., "m/s", "speeds at the sample times", max_length=MAX_TABLE_ROWS)

    @model_validator(mode="after")
    def _check(self) -> "TableSpeed":
        check_table(self.time_s, self.speed_m_s, "time_s", "speed_m_s")
        if min(self.speed_m_s) < 0:
            raise ValueError(f"speeds must be >= 0, got {min(self.speed_m_s)}")
        return self

    def build(self) -> SpeedProfile:
        return TableSpeedProfile(self.time_s, self.speed_m_s)

    def describe(self, num: Num) -> str:
        vals = self.speed_m_s
        return f"a speed from a table of {len(vals)} samples between {num(min(vals))} and {num(max(vals))} m/s"


def make_speed(spec: Any) -> SpeedProfile:
    """The profile of a validated ``inputs.speed`` section, by its registered kind."""
    return SPEEDS[spec.type].model.build(spec)
