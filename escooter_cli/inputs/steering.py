"""Steering profiles: each kind's scenario model, its numerics and its words, registered in STEERING.

A kind is one block: the profile (delta(t) [rad] and delta_dot(t) [rad/s], closed form or
an exact spline derivative) and its validation model, registered with
``@STEERING.register(name, description, part="model")``. The model's ``build()`` returns
the profile and ``describe(num)`` the profile in words (``num`` formats a number for
people). A kind whose steering rate jumps says why in ``RATE_JUMPS``: a plant whose
equations contain the steering acceleration refuses it. The scenario's ``inputs.steering``
is the union of the registered models (:meth:`~escooter_cli.registry.Registry.union`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import Field, model_validator

from .._fields import MAX_TABLE_ROWS, F, StrictModel
from ..registry import Registry
from ._base import DEG, Num, check_table, smoothstep

STEERING = Registry("steering profile")


class SteeringProfile:
    """delta(t) [rad] and delta_dot(t) [rad/s]."""

    def evaluate(self, t):  # pragma: no cover - interface
        raise NotImplementedError

    def breakpoints(self, duration: float) -> list[float]:
        """Times [s] in [0, duration] where a derivative of delta jumps (none: smooth)."""
        return []


# ----------------------------------------------------------------------------- constant


@dataclass(frozen=True)
class _Constant(SteeringProfile):
    angle: float

    def evaluate(self, t):
        t = np.asarray(t, dtype=float)
        return np.full_like(t, self.angle), np.zeros_like(t)


@STEERING.register("constant", "a constant steering angle", part="model")
class ConstantSteering(StrictModel):
    type: Literal["constant"] = Field(description="selects this kind: constant")
    angle_deg: float = F(5.0, "deg", "steering angle", gt=-60, lt=60)

    def build(self) -> SteeringProfile:
        return _Constant(self.angle_deg * DEG)

    def describe(self, num: Num) -> str:
        return f"a constant steering angle of {num(self.angle_deg)}°"


# ----------------------------------------------------------------------------- step


@dataclass(frozen=True)
class _Step(SteeringProfile):
    angle: float
    time: float
    transition: float

    def evaluate(self, t):
        s, ds, _ = smoothstep((np.asarray(t, dtype=float) - self.time) / self.transition)
        return self.angle * s, self.angle * ds / self.transition

    def breakpoints(self, duration):
        return [self.time, self.time + self.transition]


@STEERING.register("step", "a smooth (minimum-jerk) step of the steering angle", part="model")
class StepSteering(StrictModel):
    """A smooth step: delta = angle * S((t - time) / transition_time), S the quintic smoothstep."""

    type: Literal["step"] = Field(description="selects this kind: step")
    angle_deg: float = F(5.0, "deg", "final steering angle", gt=-60, lt=60)
    time: float = F(1.0, "s", "start of the transition", ge=0)
    transition_time: float = F(0.5, "s", "duration of the transition", gt=0)

    def build(self) -> SteeringProfile:
        return _Step(self.angle_deg * DEG, self.time, self.transition_time)

    def describe(self, num: Num) -> str:
        return (f"a smooth step of the steering angle to {num(self.angle_deg)}° at t = {num(self.time)} s "
                f"(over {num(self.transition_time)} s)")


# ----------------------------------------------------------------------------- ramp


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

    def breakpoints(self, duration):
        T = self.transition
        return [self.t0, self.t0 + T, self.t1, self.t1 + T]


@STEERING.register("ramp", "a steering ramp with smoothed corners", part="model")
class RampSteering(StrictModel):
    """A ramp from 0 to angle between start_time and end_time, corners smoothed over transition_time."""

    type: Literal["ramp"] = Field(description="selects this kind: ramp")
    angle_deg: float = F(5.0, "deg", "final steering angle", gt=-60, lt=60)
    start_time: float = F(1.0, "s", "start of the ramp", ge=0)
    end_time: float = F(5.0, "s", "end of the ramp", gt=0)
    transition_time: float = F(0.5, "s", "smoothing of each corner", gt=0)

    @model_validator(mode="after")
    def _order(self) -> "RampSteering":
        if self.end_time - self.start_time < self.transition_time:
            raise ValueError(
                f"end_time - start_time = {self.end_time - self.start_time} s must be at least "
                f"transition_time {self.transition_time} s"
            )
        return self

    def build(self) -> SteeringProfile:
        return _Ramp(self.angle_deg * DEG, self.start_time, self.end_time, self.transition_time)

    def describe(self, num: Num) -> str:
        return (f"a steering ramp to {num(self.angle_deg)}° between t = {num(self.start_time)} s and "
                f"{num(self.end_time)} s")


# ----------------------------------------------------------------------------- sine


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


@STEERING.register("sine", "a sinusoidal steering angle", part="model")
class SineSteering(StrictModel):
    type: Literal["sine"] = Field(description="selects this kind: sine")
    amplitude_deg: float = F(5.0, "deg", "amplitude", ge=0, lt=60)
    frequency_hz: float = F(0.2, "Hz", "frequency", gt=0)
    phase_deg: float = F(0.0, "deg", "phase at t = 0")
    offset_deg: float = F(0.0, "deg", "mean steering angle", gt=-60, lt=60)

    def build(self) -> SteeringProfile:
        return _Sine(self.amplitude_deg * DEG, self.frequency_hz, self.phase_deg * DEG, self.offset_deg * DEG)

    def describe(self, num: Num) -> str:
        txt = f"a sinusoidal steering angle of amplitude {num(self.amplitude_deg)}° at {num(self.frequency_hz)} Hz"
        if self.offset_deg:
            txt += f" about {num(self.offset_deg)}°"
        if self.phase_deg:
            txt += f" (phase {num(self.phase_deg)}°)"
        return txt


# ----------------------------------------------------------------------------- triangle


@dataclass(frozen=True)
class _Triangle(SteeringProfile):
    amplitude: float
    period: float

    def evaluate(self, t):
        p = np.mod(np.asarray(t, dtype=float) / self.period + 0.25, 1.0)  # 0.25: start at 0, rising
        tri = np.where(p < 0.5, 4.0 * p - 1.0, 3.0 - 4.0 * p)
        rate = np.where(p < 0.5, 4.0, -4.0) * self.amplitude / self.period
        return self.amplitude * tri, rate

    def breakpoints(self, duration):
        # the corners, at a quarter period and every half period after it
        return [(0.25 + 0.5 * k) * self.period for k in range(int(duration / (0.5 * self.period)) + 1)]


@STEERING.register("triangle", "a triangle-wave steering angle (its rate a square wave)", part="model")
class TriangleSteering(StrictModel):
    """Triangle wave starting at 0 and rising; its rate is a square wave (finite, discontinuous)."""

    RATE_JUMPS: ClassVar[str] = "a triangle wave is not twice differentiable (its rate jumps)"

    type: Literal["triangle"] = Field(description="selects this kind: triangle")
    amplitude_deg: float = F(5.0, "deg", "amplitude", ge=0, lt=60)
    period: float = F(4.0, "s", "period", gt=0)

    def build(self) -> SteeringProfile:
        return _Triangle(self.amplitude_deg * DEG, self.period)

    def describe(self, num: Num) -> str:
        return (f"a triangle-wave steering angle of amplitude {num(self.amplitude_deg)}° and period "
                f"{num(self.period)} s")


# ----------------------------------------------------------------------------- chirp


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


@STEERING.register("chirp", "a steering chirp (linear frequency sweep)", part="model")
class ChirpSteering(StrictModel):
    """delta = amplitude sin(2 pi (f0 t + (f1 - f0) t^2 / (2 sweep_time))), frequency held after the sweep."""

    type: Literal["chirp"] = Field(description="selects this kind: chirp")
    amplitude_deg: float = F(3.0, "deg", "amplitude", ge=0, lt=60)
    start_frequency_hz: float = F(0.05, "Hz", "frequency at t = 0", ge=0)
    end_frequency_hz: float = F(1.0, "Hz", "frequency at sweep_time", ge=0)
    sweep_time: float = F(30.0, "s", "duration of the sweep", gt=0)

    def build(self) -> SteeringProfile:
        return _Chirp(self.amplitude_deg * DEG, self.start_frequency_hz, self.end_frequency_hz, self.sweep_time)

    def describe(self, num: Num) -> str:
        return (f"a steering chirp of amplitude {num(self.amplitude_deg)}° from {num(self.start_frequency_hz)} Hz "
                f"to {num(self.end_frequency_hz)} Hz over {num(self.sweep_time)} s")


# ----------------------------------------------------------------------------- table


class _Table(SteeringProfile):
    def __init__(self, times, angles):
        from scipy import interpolate

        self._spl = interpolate.CubicSpline(np.asarray(times, float), np.asarray(angles, float))
        self._der = self._spl.derivative()

    def evaluate(self, t):
        t = np.asarray(t, dtype=float)
        return self._spl(t), self._der(t)

    def breakpoints(self, duration):
        return [float(x) for x in self._spl.x]  # the spline's knots (its third derivative jumps)


@STEERING.register("table", "a steering angle from a table (cubic spline)", part="model")
class TableSteering(StrictModel):
    """Steering from a table (cubic spline). CSV columns time_s, steering_deg."""

    #: the columns a ``file:`` key may give instead (read by the scenario loader)
    CSV_COLUMNS: ClassVar[tuple[str, ...]] = ("time_s", "steering_deg")

    type: Literal["table"] = Field(description="selects this kind: table")
    time_s: list[float] = F(..., "s", "sample times, strictly increasing, covering [0, duration]",
                            max_length=MAX_TABLE_ROWS)
    steering_deg: list[float] = F(..., "deg", "steering angles at the sample times", max_length=MAX_TABLE_ROWS)

    @model_validator(mode="after")
    def _check(self) -> "TableSteering":
        check_table(self.time_s, self.steering_deg, "time_s", "steering_deg")
        if max(abs(x) for x in self.steering_deg) >= 60:
            raise ValueError("steering angles must lie within (-60, 60) deg")
        return self

    def build(self) -> SteeringProfile:
        return _Table(self.time_s, np.asarray(self.steering_deg) * DEG)

    def describe(self, num: Num) -> str:
        v = self.steering_deg
        return f"a steering angle from a table of {len(v)} samples between {num(min(v))}° and {num(max(v))}°"


def make_steering(spec: Any) -> SteeringProfile:
    """The profile of a validated ``inputs.steering`` section, by its registered kind."""
    return STEERING[spec.type].model.build(spec)
