"""Validated scenario files.

A scenario is a YAML mapping validated by the frozen pydantic models below. Every key
is SI except angles, which are degrees under keys ending in ``_deg`` (rates ``_deg_s``).
Unknown keys, wrong types, non-finite numbers and out-of-range values are rejected with
one message per field path. :func:`load_scenario` returns a *resolved* scenario: every
default filled in, controller estimates defaulting to the true scooter, and CSV tables
read into inline lists, so that :func:`dump_scenario` writes a self-contained file that
loads again to an equal scenario.

The reference printed by ``escooter schema`` is generated from these models
(:func:`schema_reference`), so it cannot drift from what is validated.
"""

from __future__ import annotations

import csv
import io
import math
import re
import reprlib
import types
import typing
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import yaml
from pydantic import (BaseModel, Field, PrivateAttr, ValidationError, ValidationInfo, field_validator,
                      model_serializer, model_validator)

from . import readers
from ._fields import MAX_TABLE_ROWS, F, StrictModel  # shared with the input kinds and the plant models
from .control import ACTUATORS, LAWS, applies_to
from .errors import ScenarioError
# the kinds' models are importable from here too (scenario.TableSpeed, ...)
from .inputs.paths import (PATHS, CirclePath, LaneChangePath, LemniscatePath, StraightPath,  # noqa: F401
                           WaypointsPath)
from .inputs.speeds import SPEEDS, ConstantSpeed, SinusoidSpeed, TableSpeed, TrapezoidSpeed  # noqa: F401
from .inputs.steering import (STEERING, ChirpSteering, ConstantSteering, RampSteering, SineSteering,  # noqa: F401
                              StepSteering, TableSteering, TriangleSteering)
from .plants.params import KarnoppPlant, PaperPlant, Plant, WhipplePlant

# ----------------------------------------------------------------------------- helpers

Name = Annotated[str, Field(pattern=r"^[A-Za-z][A-Za-z0-9_\-]*$", max_length=40)]


#: most runs of a Monte Carlo study: beyond 100,000 rows its rows are streamed to a
#: Parquet dataset (escooter_cli.store), so this process holds a few values per run
MAX_RUNS = 10_000_000
#: most grid points x runs of a sweep: every run's summary and parameters are held in
#: memory until the tables are written
MAX_SWEEP_RUNS = 1_000_000
#: most integration steps of a run (duration / time_step): the input series and the
#: recorded time series are held in memory
MAX_STEPS = 10_000_000


def _quote(text: str, limit: int = 40) -> str:
    """A short, printable rendering of text taken from a user's file."""
    text = str(text)
    if text.isprintable() and len(text) <= limit:
        return text
    return repr(text[:limit]) + ("..." if len(text) > limit else "")


def _short_repr(text: str, limit: int = 20) -> str:
    return repr(text) if len(text) <= limit else repr(text[:limit]) + "..."


def _read_csv_columns(path: Path, columns: tuple[str, ...]) -> dict[str, list[float]]:
    """Read named numeric columns of a CSV table (header row required).

    Only a regular file of at most :data:`readers.MAX_CSV_BYTES` is read (a FIFO or a device
    would block), UTF-8 with or without a byte-order mark. Nothing of a file that is not a
    table (a header of at least two fields, every row as long) is quoted in a message.
    """
    need = ", ".join(columns)
    try:
        text = readers.read_text(path, readers.MAX_CSV_BYTES)
    except UnicodeDecodeError as exc:
        raise ValueError(f"CSV file {path} is not UTF-8 text (at byte {exc.start}); need a table with columns "
                         f"{need}") from None
    except OSError as exc:
        raise ValueError(f"cannot read CSV file {path}: {exc.strerror or exc}") from None
    try:
        reader = csv.reader(io.StringIO(text, newline=""), skipinitialspace=True)
        rows, lines = [], []
        for r in reader:
            if r:
                rows.append(r)
                lines.append(reader.line_num)
    except csv.Error as exc:
        raise ValueError(f"CSV file {path} is not a CSV table ({exc}); need columns {need}") from None
    header = [h.strip() for h in rows[0]] if rows else []
    if len(header) < 2 or any(len(r) != len(header) for r in rows[1:]):
        raise ValueError(f"CSV file {path} is not a CSV table (a header row naming the columns, then rows "
                         f"with as many comma-separated fields); need columns {need}")
    missing = [c for c in columns if c not in header]
    if missing:
        shown = ", ".join(_quote(h) for h in header[:12]) + (f" and {len(header) - 12} more" if len(header) > 12 else "")
        raise ValueError(f"CSV file {path} lacks column(s) {', '.join(missing)}; it has {shown}")
    if len(rows) - 1 > MAX_TABLE_ROWS:
        raise ValueError(f"CSV file {path} has {len(rows) - 1:,} rows; at most {MAX_TABLE_ROWS:,} are allowed")
    index = [header.index(c) for c in columns]
    out: dict[str, list[float]] = {c: [] for c in columns}
    for lineno, row in zip(lines[1:], rows[1:]):
        for c, i in zip(columns, index):
            try:
                value = float(row[i])
            except ValueError:
                raise ValueError(f"CSV file {path} line {lineno}: {c}={_short_repr(row[i])} is not a number") \
                    from None
            if not math.isfinite(value):
                raise ValueError(f"CSV file {path} line {lineno}: {c}={_short_repr(row[i])} is not finite")
            out[c].append(value)
    return out


def _inline_csv(data: Any, info: ValidationInfo, columns: tuple[str, ...]) -> Any:
    """Before-validator: replace ``file: x.csv`` by the listed columns read from it."""
    if not isinstance(data, dict) or "file" not in data:
        return data
    data = dict(data)
    name = data.pop("file")
    if not isinstance(name, str):
        raise ValueError(f"file must be a path string, got {name!r}")
    if any(c in data for c in columns):
        raise ValueError("give either file or the inline columns, not both")
    base = Path((info.context or {}).get("base_dir", "."))
    path = Path(name) if Path(name).is_absolute() else base / name
    data.update(_read_csv_columns(path, columns))
    return data


# ----------------------------------------------------------------------------- scooter


class Scooter(StrictModel):
    """The true scooter (plant). Defaults: the paper's Table I (Segway ES4)."""

    mass: float = F(14.0, "kg", "total mass m", gt=0)
    com_height: float = F(0.34, "m", "height h of the centre of mass above the ground", gt=0)
    com_distance: float = F(
        0.63, "m", "distance r of the centre of mass ahead of the rear contact point", ge=0
    )
    roll_inertia: float = F(0.54, "kg m^2", "roll moment of inertia I_theta about the centre of mass", ge=0)
    wheelbase: float = F(0.84, "m", "wheelbase w_b between the wheels' contact points", gt=0)


class Estimates(StrictModel):
    """The controller's beliefs about the scooter; an omitted key means the true value."""

    mass: float | None = F(None, "kg", "estimated mass m^", gt=0)
    com_height: float | None = F(None, "m", "estimated COM height h^", gt=0)
    com_distance: float | None = F(None, "m", "estimated COM distance r^", ge=0)
    roll_inertia: float | None = F(None, "kg m^2", "estimated roll inertia I^", ge=0)
    wheelbase: float | None = F(
        None, "m", "estimated wheelbase w^ (also used by the planner to turn curvature into steering)", gt=0
    )


class Measurement(StrictModel):
    """Errors of the signals the controller measures: measured = scale * true + bias + noise.

    Noise is white and Gaussian, one independent sample per control update (per integration
    step for continuous control) and held in between; the std values are per sample. Rates
    measured by the controller are the derivatives of the measured signals where those
    exist (a speed scale scales dv/dt too); the steering rate has its own bias and noise.
    """

    speed_scale: float = F(1.0, "1", "measured speed = speed_scale * v + speed_bias (+ noise)", gt=0)
    speed_bias: float = F(0.0, "m/s", "additive speed error")
    speed_noise_std: float = F(0.0, "m/s", "standard deviation of the speed noise", ge=0)
    steering_bias_deg: float = F(0.0, "deg", "additive steering-angle error", ge=-45, le=45)
    steering_noise_std_deg: float = F(0.0, "deg", "standard deviation of the steering-angle noise", ge=0, le=45)
    steering_rate_bias_deg_s: float = F(0.0, "deg/s", "additive steering-rate error")
    steering_rate_noise_std_deg_s: float = F(0.0, "deg/s", "standard deviation of the steering-rate noise", ge=0)
    roll_bias_deg: float = F(0.0, "deg", "additive roll-angle error", ge=-45, le=45)
    roll_noise_std_deg: float = F(0.0, "deg", "standard deviation of the roll-angle noise", ge=0, le=45)
    roll_rate_bias_deg_s: float = F(0.0, "deg/s", "additive roll-rate error")
    roll_rate_noise_std_deg_s: float = F(0.0, "deg/s", "standard deviation of the roll-rate noise", ge=0)

    def has_noise(self) -> bool:
        return any(getattr(self, k) > 0 for k in type(self).model_fields if "noise_std" in k)


#: the registered actuator types and control laws (escooter_cli.control)
ActuatorType = ACTUATORS.literal()
LawName = LAWS.literal()


def _actuator_key(default: Any, unit: str, meaning: str, key: str, **constraints: Any) -> Any:
    """A key of the actuator section; its description says which actuator types need or accept it."""
    return F(default, unit, f"{meaning} ({applies_to(key)})", **constraints)


#: most rows of a motor's torque-speed table (the engine holds this many knots per run)
MAX_MOTOR_ROWS = 8


class Motor(StrictModel):
    """A momentum wheel's motor: the torque it can deliver falls with the wheel's speed.

    Either a DC or BLDC motor at its voltage limit, the line T_stall (1 - |w| / w_noload)
    (`stall_torque`, `no_load_speed_rpm`), or a table of the torque it can drive with at
    each speed (`speed_rpm`, `torque_Nm`: piecewise linear, held beyond its last row), w
    the wheel's speed relative to the frame. The curve limits the torque where the motor
    drives the wheel (its power t_m w > 0); braking, the back EMF helps the supply and the
    current limit binds instead: the curve's largest torque (the stall torque) at any
    speed. `scale` multiplies every torque: a motor of the same family, larger or smaller
    (the size a sizing sweep varies). The limit of the actuator is the curve's largest
    torque times `scale`: `torque_max` is not given with a motor.
    """

    stall_torque: float | None = F(None, "N m", "torque at standstill (with no_load_speed_rpm: the linear motor)",
                                   gt=0)
    no_load_speed_rpm: float | None = F(None, "rpm", "speed at which the driving torque reaches 0 (with "
                                                     "stall_torque)", gt=0)
    speed_rpm: list[float] | None = F(None, "rpm", "table: speeds, from 0, strictly increasing (with torque_Nm; "
                                                   f"2 to {MAX_MOTOR_ROWS} rows)")
    torque_Nm: list[float] | None = F(None, "N m", "table: the torque the motor can drive with at each speed, >= 0, "
                                                   "the first > 0")
    scale: float = F(1.0, "1", "factor on every torque of the curve (the motor's size)", gt=0)

    @model_validator(mode="after")
    def _one_curve(self) -> "Motor":
        line = (self.stall_torque, self.no_load_speed_rpm)
        table = (self.speed_rpm, self.torque_Nm)
        if any(v is not None for v in line) and any(v is not None for v in table):
            raise ValueError("give either stall_torque and no_load_speed_rpm (a linear motor) or the table "
                             "speed_rpm, torque_Nm, not both")
        if any(v is not None for v in table):
            if self.speed_rpm is None or self.torque_Nm is None:
                raise ValueError("a motor table needs both speed_rpm and torque_Nm")
            sp, tq = self.speed_rpm, self.torque_Nm
            if len(sp) != len(tq):
                raise ValueError(f"speed_rpm has {len(sp)} rows, torque_Nm {len(tq)}: they must have as many")
            if not 2 <= len(sp) <= MAX_MOTOR_ROWS:
                raise ValueError(f"speed_rpm: {len(sp)} rows; a motor table has 2 to {MAX_MOTOR_ROWS}")
            if sp[0] != 0:
                raise ValueError(f"speed_rpm: the first speed is {sp[0]:g}; it must be 0 (the stall torque)")
            bad = next((k for k in range(1, len(sp)) if not sp[k] > sp[k - 1]), None)
            if bad is not None:
                raise ValueError(f"speed_rpm: {sp[bad]:g} after {sp[bad - 1]:g}; speeds must be strictly increasing")
            if min(tq) < 0:
                raise ValueError(f"torque_Nm: {min(tq):g}; torques must be >= 0")
            if not tq[0] > 0:
                raise ValueError(f"torque_Nm: the torque at speed 0 is {tq[0]:g}; it must be > 0")
            return self
        missing = [k for k, v in zip(("stall_torque", "no_load_speed_rpm"), line) if v is None]
        if missing:
            raise ValueError(f"a linear motor needs stall_torque and no_load_speed_rpm (missing: "
                             f"{', '.join(missing)}); or give the table speed_rpm, torque_Nm")
        return self

    def knots(self) -> tuple[list[float], list[float]]:
        """The curve's knots, speeds [rpm] and torques [N m] before ``scale``."""
        if self.speed_rpm is not None:
            return list(self.speed_rpm), list(self.torque_Nm)
        return [0.0, self.no_load_speed_rpm], [self.stall_torque, 0.0]

    @property
    def peak_torque(self) -> float:
        """The largest torque [N m] of the curve times ``scale``: the actuator's torque limit."""
        return max(self.knots()[1]) * self.scale


class Actuator(StrictModel):
    """What turns the commanded torque into torque on the frame.

    The types, the keys that apply to each and their meaning are registered in
    :data:`escooter_cli.control.ACTUATORS`. For a momentum wheel, the scooter's mass, COM
    and roll_inertia include the wheel's mass and its inertia about the roll axis as if it
    did not spin; its spin inertia about its own axis is `inertia` here.
    """

    type: ActuatorType = Field("ideal", description="actuator model: " + "; ".join(
        f"{a.name}: {a.description}" for a in ACTUATORS))
    torque_max: float | None = _actuator_key(None, "N m", "torque limit", "torque_max", gt=0)
    time_constant: float | None = _actuator_key(None, "s", "first-order time constant", "time_constant", gt=0)
    inertia: float | None = _actuator_key(None, "kg m^2", "spin inertia of the wheel about its axis", "inertia",
                                          gt=0)
    speed_max_rpm: float | None = _actuator_key(None, "rpm", "largest wheel speed relative to the frame, omitted: "
                                                             "unlimited", "speed_max_rpm", gt=0)
    initial_speed_rpm: float = _actuator_key(0.0, "rpm", "wheel speed relative to the frame at t = 0",
                                             "initial_speed_rpm")
    motor: Motor | None = Field(None, description="the wheel motor's torque-speed curve (" + applies_to("motor")
                                + "; replaces torque_max: the limit falls with the wheel's speed)")
    efficiency: float = _actuator_key(1.0, "1", "the drive's efficiency, motor and electronics: energy drawn = "
                                                "mechanical / efficiency while driving, returned = mechanical x "
                                                "efficiency while braking; in (0, 1]", "efficiency", gt=0, le=1)

    @model_validator(mode="after")
    def _fields_fit_the_type(self) -> "Actuator":
        kind = ACTUATORS[self.type]
        given = {k for k, f in type(self).model_fields.items() if k != "type" and getattr(self, k) != f.default}
        extra = sorted(given - set(kind.keys))
        if extra:
            raise ValueError(f"{', '.join(extra)} do(es) not apply to an actuator of type {self.type}")
        missing = sorted(set(kind.required) - given)
        if missing:
            raise ValueError(f"an actuator of type {self.type} needs {', '.join(missing)}")
        if self.speed_max_rpm is not None and abs(self.initial_speed_rpm) > self.speed_max_rpm:
            raise ValueError(f"initial_speed_rpm {self.initial_speed_rpm} exceeds speed_max_rpm {self.speed_max_rpm}")
        if self.motor is not None and self.torque_max is not None:
            raise ValueError(f"torque_max {self.torque_max:g} and motor: give one; with a motor the torque limit is "
                             f"its curve's largest torque times scale ({self.motor.peak_torque:g} N m)")
        return self

    @property
    def peak_torque(self) -> float | None:
        """The largest torque [N m] the actuator can deliver: torque_max, or the motor's
        peak; None when unlimited."""
        return self.motor.peak_torque if self.motor is not None else self.torque_max


class Controller(StrictModel):
    """One balancing controller. PD uses only roll and roll rate; FL-PD uses everything."""

    name: Name = Field(description="unique name, used in tables, plots and keys such as controllers.NAME.kp")
    law: LawName = Field(description="; ".join(f"{law.name}: {law.description}" for law in LAWS))
    kp: float = F(300.0, "N m/rad", "proportional gain K_p", gt=0)
    kd: float = F(80.0, "N m s/rad", "derivative gain K_d", gt=0)
    estimates: Estimates = Field(default_factory=Estimates, description="the controller's parameter estimates")
    measurement: Measurement = Field(default_factory=Measurement, description="measurement errors")
    control_rate_hz: float | None = F(
        None, "Hz", "sampled-data control: update rate with zero-order hold (omitted: continuous-time control)", gt=0
    )
    delay: float = F(0.0, "s", "sensing and computation delay: each update uses measurements this old "
                               "(a multiple of time_step)", ge=0)
    reference: Literal["upright", "lean"] = Field(
        "upright", description="upright: regulate theta to 0 (the paper); lean: lean into turns, regulating "
                               "e = theta - theta_d with theta_d from the estimates and measured inputs")
    reference_bandwidth_hz: float = F(
        4.0, "Hz", "lean: natural frequency of the critically damped filter that smooths theta_d and gives its "
                   "rates", gt=0)
    actuator: Actuator = Field(default_factory=Actuator, description="actuator model")


# ----------------------------------------------------------------------------- inputs

#: the registered kinds (escooter_cli.inputs: paths, speeds, steering), one model each
Speed = SPEEDS.union()
Path_ = PATHS.union()
Steering = STEERING.union()
_INPUT_KINDS = {"path": PATHS, "steering": STEERING, "speed": SPEEDS}


class Inputs(StrictModel):
    """The planner's commands: a path and a speed profile, or steering and speed directly."""

    path: Path_ | None = Field(None, description="path to follow (give path or steering, not both)")
    steering: Steering | None = Field(None, description="steering angle as a function of time")
    speed: Speed = Field(description="speed profile")

    @field_validator("path", "steering", "speed", mode="before")
    @classmethod
    def _file(cls, data: Any, info: ValidationInfo) -> Any:
        """A kind that declares CSV_COLUMNS may give them as ``file: x.csv`` instead."""
        kind = data.get("type") if isinstance(data, dict) else None
        if kind in _INPUT_KINDS[info.field_name]:
            columns = getattr(_INPUT_KINDS[info.field_name][kind].model, "CSV_COLUMNS", None)
            if columns:
                return _inline_csv(data, info, columns)
        return data

    @model_validator(mode="after")
    def _one_of(self) -> "Inputs":
        if (self.path is None) == (self.steering is None):
            raise ValueError("give exactly one of path or steering")
        return self


# ----------------------------------------------------------------------------- the rest


class Initial(StrictModel):
    roll_deg: float = F(10.0, "deg", "initial roll angle theta(0)", gt=-90, lt=90)
    roll_rate_deg_s: float = F(0.0, "deg/s", "initial roll rate")


#: Time steps a shimmy's period must span at least: the bounds take C's supremum at the step
#: points, which can miss a sinusoid's peak by at most 1 - cos(pi / 40) = 0.31 % of it.
SHIMMY_STEPS = 40


def shimmy_too_fast(frequency_hz, h: float):
    """Whether a shimmy of this frequency [Hz] (a float or an array) spans fewer than
    SHIMMY_STEPS steps of h [s] per period."""
    return frequency_hz * SHIMMY_STEPS * h > 1 + 1e-9


def shimmy_steps_text(h: float) -> str:
    """What a shimmy too fast for the step h [s] needs (the message's tail)."""
    return (f"needs at least {SHIMMY_STEPS} time steps per period, at most {1 / (SHIMMY_STEPS * h):.6g} Hz at the "
            f"time step of {h} s")


class Disturbances(StrictModel):
    """Disturbances of the route (docs/model.md, section 5.7); each is off at its default.

    A curb or pothole is a roll impulse delivered as a half-sine torque pulse, a crosswind
    gust a lateral force at a height with the (1 - cos) profile, road camber a constant
    cross-slope. Positive values push the scooter to the right of its heading (theta > 0).
    The bounds include each through its supremum.
    """

    camber_deg: float = F(
        0.0, "deg", "road camber: the road's cross-slope beta; theta is the roll from the road's normal, gravity "
        "acts on theta - beta (beta > 0: the road falls to the left, so an upright-on-the-road scooter leans left)",
        gt=-30, lt=30)
    impulse: float = F(0.0, "N m s", "curb or pothole: the roll impulse J about the contact line (> 0 pushes "
                                     "theta up), a half-sine torque pulse of peak pi J / (2 impulse_duration)")
    impulse_time: float = F(1.0, "s", "start of the impulse's pulse", ge=0)
    impulse_duration: float = F(0.02, "s", "length of the impulse's pulse (at least 4 time steps)", gt=0)
    gust_force: float = F(0.0, "N", "crosswind gust: the peak lateral force F (> 0 pushes to the right of the "
                                    "heading); roll torque F(t) gust_height cos(theta - beta)")
    gust_height: float = F(1.0, "m", "height above the road of the gust force's line of action", ge=0)
    gust_start: float = F(1.0, "s", "start of the gust", ge=0)
    gust_duration: float = F(1.0, "s", "length of the gust: F(t) = F (1 - cos(2 pi (t - start) / duration)) / 2",
                             gt=0)
    shimmy_amplitude_deg: float = F(
        0.0, "deg", "handlebar shimmy: the amplitude A of delta_s = A sin(2 pi f t + phi), added to the plant's "
        "steering angle (the controllers see the planner's command only)", ge=0, le=20)
    shimmy_frequency_hz: float = F(6.0, "Hz", "the shimmy's frequency f (at least 40 time steps per period)", gt=0)
    shimmy_phase_deg: float = F(0.0, "deg", "the shimmy's phase phi at t = 0, of the nominal run and of every "
                                            "Monte Carlo run unless shimmy_random_phase")
    shimmy_random_phase: bool = Field(
        True, description="a Monte Carlo study draws every run's shimmy phase uniformly on [0, 360) deg as a sampled "
        "key of its design (runs.csv: disturbances.shimmy_phase_deg), unless the uncertainty section samples "
        "disturbances.shimmy_phase_deg itself")

    def active(self) -> list[str]:
        """The disturbances this section turns on (keys, in scenario order)."""
        out = []
        if self.camber_deg != 0:
            out.append("camber_deg")
        if self.impulse != 0:
            out.append("impulse")
        if self.gust_force != 0 and self.gust_height != 0:
            out.append("gust_force")
        if self.shimmy_amplitude_deg != 0:
            out.append("shimmy_amplitude_deg")
        return out


class Analysis(StrictModel):
    settle_time: Literal["auto"] | Annotated[float, Field(ge=0)] = F(
        "auto",
        "s",
        "start of the window in which measured bounds are taken; auto: five time constants of "
        "the slowest pole of the linearised upright loop M s^2 + K_d s + K_eff",
    )
    fall_angle_deg: float = F(90.0, "deg", "a run whose |theta| exceeds this has fallen and stops", gt=0, le=180)
    output_interval: float = F(
        0.01, "s", "interval of the rows of timeseries.csv (a multiple of time_step)", gt=0
    )
    step_tolerance_rad: float = F(
        1e-6, "rad", "time_step: auto: how far max |theta| [rad], max |theta_dot| [rad/s] and every bound may "
        "lie from a converged reference", gt=0
    )


class Plausibility(StrictModel):
    """Limits that produce warnings (not errors) when the inputs or the motion exceed them."""

    friction_coefficient: float = F(0.8, "1", "tyre friction: warn when |v psi_dot| > mu g", gt=0)
    steering_limit_deg: float = F(35.0, "deg", "warn when |delta| exceeds this", gt=0, le=90)
    ground_strike_deg: float = F(
        40.0, "deg", "warn when |theta| exceeds this (deck touches the ground)", gt=0, le=90
    )


# ----------------------------------------------------------------------------- uncertainty


class _Dist(StrictModel):
    relative: bool = Field(
        False, description="true: the sampled number multiplies the nominal value (e.g. mean 1.0, std 0.1)"
    )


class FixedDist(_Dist):
    """A fixed value (replaces the nominal one; not a sampling dimension)."""

    distribution: Literal["fixed"] = Field(description="selects this kind: fixed")
    value: float = F(..., "key unit", "the value, in the key's unit (or a factor if relative)")


class UniformDist(_Dist):
    distribution: Literal["uniform"] = Field(description="selects this kind: uniform")
    low: float = F(..., "key unit", "lower end, in the key's unit (or a factor if relative)")
    high: float = F(..., "key unit", "upper end, in the key's unit (or a factor if relative)")

    @model_validator(mode="after")
    def _order(self):
        if not self.high > self.low:
            raise ValueError(f"high ({self.high}) must exceed low ({self.low})")
        return self


class NormalDist(_Dist):
    distribution: Literal["normal"] = Field(description="selects this kind: normal")
    mean: float = F(..., "key unit", "mean, in the key's unit (or a factor if relative)")
    std: float = F(..., "key unit", "standard deviation", gt=0)


class TruncatedNormalDist(_Dist):
    distribution: Literal["truncated_normal"] = Field(description="selects this kind: truncated_normal")
    mean: float = F(..., "key unit", "mean of the untruncated normal")
    std: float = F(..., "key unit", "standard deviation of the untruncated normal", gt=0)
    low: float = F(..., "key unit", "lower truncation point")
    high: float = F(..., "key unit", "upper truncation point")

    @model_validator(mode="after")
    def _order(self):
        if not self.high > self.low:
            raise ValueError(f"high ({self.high}) must exceed low ({self.low})")
        return self


class LogNormalDist(_Dist):
    """exp(N(log median, sigma^2)): positive, skewed; natural for masses and inertias."""

    distribution: Literal["lognormal"] = Field(description="selects this kind: lognormal")
    median: float = F(..., "key unit", "median, in the key's unit (or a factor if relative)", gt=0)
    sigma: float = F(..., "1", "standard deviation of the natural logarithm", gt=0)


Distribution = Annotated[
    Union[FixedDist, UniformDist, NormalDist, TruncatedNormalDist, LogNormalDist],
    Field(discriminator="distribution"),
]


class SobolIndices(StrictModel):
    """Variance-based sensitivity: first-order and total Sobol indices from a Saltelli design.

    The study runs base_runs x (d + 2) runs for its d sampled (not fixed) parameters: two
    base samples A and B (the halves of one scrambled Sobol sequence in 2 d dimensions) and,
    for each parameter i, A with column i taken from B. It replaces `runs`; `plan` and
    `replicates` do not apply. S1 and ST of max |theta|, max |theta_dot|, peak |tau| and
    the fall indicator go to sensitivity.csv, with bootstrap 95 % intervals.
    """

    base_runs: int = F(..., "1", "N, the number of base samples: a power of two (the Sobol points keep their "
                                 "balance only then), e.g. 512", ge=8, le=2**16)
    bootstrap: int = F(1000, "1", "bootstrap resamples of the base samples for the 95 % intervals", ge=100,
                       le=100_000)

    @field_validator("base_runs")
    @classmethod
    def _power_of_two(cls, n: int) -> int:
        if n & (n - 1):
            lo = 1 << (n.bit_length() - 1)
            raise ValueError(f"base_runs must be a power of two (the Sobol points keep their balance only then), "
                             f"got {n}; use {lo} or {2 * lo}")
        return n


#: Per-run metrics a rare event can name: metric -> (unit of its threshold, meaning).
RARE_METRICS: dict[str, tuple[str, str]] = {
    "fall": ("", "the run falls: |theta| passes analysis.fall_angle_deg, or the state stops being finite"),
    "theta_max_deg": ("deg", "max |theta| after the settle time"),
    "theta_dot_max_deg_s": ("deg/s", "max |theta_dot| after the settle time"),
    "tau_peak_Nm": ("N m", "peak |tau| over the run"),
    **{f"{q}_{fam}_{sup}_ratio": ("1", f"measured max |{q}| / its {fam} bound (a {word} supremum)")
       for q in ("theta", "theta_dot") for fam in ("paper", "l1", "tight")
       for sup, word in (("post", "posteriori"), ("prior", "priori"))},
}
_RARE_STEMS = {"theta_max": "theta_max_deg", "theta_dot_max": "theta_dot_max_deg_s", "tau_peak": "tau_peak_Nm"}


class RareEvent(StrictModel):
    """One event: a fall, or a per-run metric above a threshold in the unit its name carries.

    A run that falls exceeds every threshold. A bound ratio whose bound is not available in
    a run (see bounds.csv) counts as exceeded there: without a bound there is no guarantee.
    """

    metric: str = Field(description=(
        "fall: |theta| passes analysis.fall_angle_deg (or the state stops being finite); theta_max_deg: max |theta| "
        "after the settle time [deg]; theta_dot_max_deg_s: max |theta_dot| after it [deg/s]; tau_peak_Nm: peak "
        "|tau| [N m]; a bound ratio, measured peak / bound as the *_ratio columns of runs.csv: "
        "theta[_dot]_{paper,l1,tight}_{post,prior}_ratio, e.g. theta_paper_post_ratio (above 1: the bound is "
        "exceeded). A run that falls exceeds every threshold; a ratio whose bound is not available counts as "
        "exceeded"))
    above: float | None = F(None, "metric unit", "the threshold: the event is metric > above (deg, deg/s, N m or "
                                                 "a ratio, as the metric's name says); omitted for fall", gt=0)

    @model_validator(mode="before")
    @classmethod
    def _unit_in_the_name(cls, data: Any) -> Any:
        if not isinstance(data, dict) or not isinstance(data.get("metric"), str):
            return data
        m = data["metric"]
        if m not in RARE_METRICS:
            stem = next((s for s in sorted(_RARE_STEMS, key=len, reverse=True) if m == s or m.startswith(s + "_")),
                        None)
            if stem is not None:
                want = _RARE_STEMS[stem]
                raise ValueError(f"metric {m!r}: wrong unit; thresholds on {stem} are given in "
                                 f"{RARE_METRICS[want][0]}: use metric {want}")
            raise ValueError(f"unknown metric {m!r}; use fall, theta_max_deg, theta_dot_max_deg_s, tau_peak_Nm or a "
                             f"bound ratio theta[_dot]_{{paper,l1,tight}}_{{post,prior}}_ratio")
        unit = RARE_METRICS[m][0]
        above = data.get("above")
        if m == "fall":
            if above is not None:
                raise ValueError("metric fall takes no threshold (above): the fall angle is analysis.fall_angle_deg")
        elif above is None:
            raise ValueError(f"metric {m} needs a threshold: above: VALUE (in {unit})")
        elif isinstance(above, str):
            raise ValueError(f"above: give a plain number in {unit}, the unit of {m}, got {above!r}")
        elif isinstance(above, (int, float)) and not isinstance(above, bool) and above <= 0:
            raise ValueError(f"above: {above!r} {unit}: must be > 0; {RARE_METRICS[m][1]} is never negative, so "
                             f"every run would exceed it")
        return data

    @property
    def label(self) -> str:
        """The event in words, e.g. ``theta_max_deg > 12``."""
        return "fall" if self.metric == "fall" else f"{self.metric} > {self.above:g}"


class RareEvents(StrictModel):
    """Rare-event probabilities by subset simulation (Au and Beck 2001).

    Each event of each controller gets its own estimate: runs_per_level runs sampled from
    the distributions, then levels of intermediate thresholds, each reached by the top
    conditional_probability share of the runs, whose next runs are Markov chains started
    there. Reported: the probability, its coefficient of variation, a 95 % interval, the
    runs used and every level. Sensor noise is not supported (every random input must be
    part of the sampled state).
    """

    events: list[RareEvent] = Field(min_length=1, description="the events to estimate, e.g. {metric: fall} or "
                                                               "{metric: theta_max_deg, above: 12}")
    controllers: list[Name] | None = Field(None, description="controllers to estimate for (omitted: all)")
    runs_per_level: int = F(2000, "1", "N, runs per level (the first level is plain Monte Carlo)", ge=100,
                            le=1_000_000)
    conditional_probability: float = F(0.1, "1", "p0: the share of a level's runs above its intermediate "
                                                 "threshold, the seeds of the next level", ge=0.02, le=0.5)
    max_levels: int = F(10, "1", "most levels; a threshold not reached within them is reported as below what the "
                                 "runs resolve", ge=1, le=40)

    @model_validator(mode="after")
    def _whole_chains(self) -> "RareEvents":
        chains = self.runs_per_level * self.conditional_probability
        if abs(chains - round(chains)) > 1e-9 * chains or round(chains) < 10:
            raise ValueError(f"runs_per_level x conditional_probability = {chains:g} must be a whole number of "
                             f"Markov chains, at least 10")
        return self


class Uncertainty(StrictModel):
    """Monte Carlo over parameter and measurement errors (`escooter simulate` then samples runs).

    Keys of `parameters` are scenario keys: `scooter.mass`, `initial.roll_deg`,
    `controllers.NAME.kp`, `controllers.NAME.estimates.com_height`,
    `controllers.NAME.measurement.roll_noise_std_deg`; `controllers.*.` applies one
    sampled value to every controller. "key unit" is the unit of the key sampled (a
    factor when relative). Quantities are sampled independently.
    """

    runs: int = F(1000, "1", "number of sampled runs (not with sobol_indices, whose design sets them; the memory a "
                             "study needs is checked before it starts)", ge=1, le=MAX_RUNS)
    seed: int = F(0, "1", "seed of numpy's SeedSequence: same seed, same numbers", ge=0)
    plan: Literal["random", "latin_hypercube", "sobol"] = Field(
        "random", description="sampling plan: independent random, Latin hypercube or scrambled Sobol (scipy.stats.qmc)"
    )
    replicates: int = F(
        10, "1", "independent randomised designs for the Monte Carlo standard errors of latin_hypercube and sobol",
        ge=2, le=1000,
    )
    estimates: Literal["fixed", "relative_to_truth"] = Field(
        "fixed",
        description="fixed: controller estimates stay as the scenario says while the truth is sampled; "
                    "relative_to_truth: each estimate keeps its nominal ratio to the run's true value",
    )
    reservoir: int = F(100, "1", "sampled runs whose time series are kept (envelopes, timeseries.csv)", ge=0, le=1000)
    reservoir_interval: float = F(0.05, "s", "interval of the kept time series (a multiple of time_step)", gt=0)
    parameters: dict[str, Distribution] = Field(
        default_factory=dict, description="distribution of each uncertain quantity, by scenario key"
    )
    sobol_indices: SobolIndices | None = Field(
        None, description="first-order and total Sobol indices from a Saltelli design of base_runs x (d + 2) runs "
                          "(replaces runs)")
    rare_events: RareEvents | None = Field(
        None, description="probabilities of rare events (falls, metrics above thresholds) by subset simulation, "
                          "after the Monte Carlo runs")

    @model_validator(mode="before")
    @classmethod
    def _runs_or_sobol(cls, data: Any) -> Any:
        if isinstance(data, dict) and data.get("sobol_indices") is not None and "runs" in data:
            raise ValueError("runs cannot be given together with sobol_indices: the Saltelli design runs base_runs "
                             "x (d + 2) runs for d sampled parameters; remove runs")
        return data

    @model_validator(mode="after")
    def _something_to_sample(self) -> "Uncertainty":
        sampled = [k for k, dist in self.parameters.items() if not isinstance(dist, FixedDist)]
        for key, section in (("sobol_indices", self.sobol_indices), ("rare_events", self.rare_events)):
            if section is not None and not sampled:
                raise ValueError(f"{key} needs at least one sampled (not fixed) parameter")
        return self

    @model_serializer(mode="wrap")
    def _without_derived_runs(self, handler):
        data = handler(self)
        if self.sobol_indices is not None and isinstance(data, dict):
            data.pop("runs", None)  # follows from base_runs; written, it would make the file invalid
        return data



class SweepSpec(StrictModel):
    """Defaults for `escooter sweep gains` (command-line options take precedence)."""

    kp: str | list[float] | None = F(None, "N m/rad", "K_p grid: start:stop:count, log:start:stop:count, a,b,c or a list")
    kd: str | list[float] | None = F(None, "N m s/rad", "K_d grid, same forms")
    controllers: list[Name] | None = Field(None, description="controllers to sweep (omitted: all)")
    max_torque_nm: float | None = F(None, "N m", "limit on the 95 % quantile of peak |tau|", gt=0)
    max_roll_deg: float | None = F(None, "deg", "limit on the 95 % quantile of max |theta|", gt=0)


class Scenario(StrictModel):
    """A complete scenario."""

    title: str = Field("", description="short title used in outputs")
    description: str = Field("", description="free text")
    duration: float = F(30.0, "s", f"simulated time (at most {MAX_STEPS:,} time steps)", gt=0)
    time_step: Union[Annotated[float, Field(gt=0)], Literal["auto"]] = F(
        0.001, "s", "integration step (fixed-step RK4); auto: the largest step that keeps max |theta|, "
        "max |theta_dot| and every bound within analysis.step_tolerance_rad of a converged reference, dividing "
        "the output interval, control periods and delays and landing on the inputs' breakpoints")
    gravity: float = F(9.81, "m/s^2", "gravitational acceleration g", gt=0)
    model: Literal["corrected", "paper-as-printed"] = Field(
        "corrected",
        description="corrected: C = m h r psi_ddot + m h psi_dot (v + h psi_dot sin theta); "
        "paper-as-printed uses (v - h psi_dot sin theta); applied to plant and controllers",
    )
    scooter: Scooter = Field(default_factory=Scooter, description="the true scooter")
    plant: Plant = Field(
        default_factory=lambda: PaperPlant(type="paper"),
        description="the equations of the true scooter: paper (one body, the default), karnopp (one body with "
                    "its yaw-pitch inertia term) or whipple (multibody); `model` stays the controllers' model")
    initial: Initial = Field(default_factory=Initial, description="initial state")
    disturbances: Disturbances | None = Field(
        None, description="disturbances of the route: road camber, a curb's impulse, a crosswind gust, handlebar shimmy (omitted: none)")
    inputs: Inputs = Field(description="the planner's commands")
    analysis: Analysis = Field(default_factory=Analysis, description="analysis settings")
    plausibility: Plausibility = Field(default_factory=Plausibility, description="warning limits")
    controllers: list[Controller] = Field(min_length=1, description="the controllers to compare")
    uncertainty: Uncertainty | None = Field(None, description="Monte Carlo section (omitted: one deterministic run)")
    sweep: SweepSpec | None = Field(None, description="defaults for `escooter sweep gains`")
    #: the choice of ``time_step: auto`` (escooter_cli.autostep.StepChoice) once it is made
    _step_choice: Any = PrivateAttr(default=None)
    #: with time_step: auto, the study's time lattice [s] (every step is a whole fraction of it)
    _step_lattice: Any = PrivateAttr(default=None)

    @model_validator(mode="after")
    def _consistent(self) -> "Scenario":
        problems = []
        if self.time_step == "auto":
            pass  # the step is chosen by escooter_cli.autostep, on a grid that meets these conditions
        elif self.time_step >= self.duration:
            problems.append(f"time_step {self.time_step} s must be smaller than duration {self.duration} s")
        else:
            n = self.duration / self.time_step
            if abs(n - round(n)) > 1e-6 * max(1.0, n):
                problems.append(
                    f"duration {self.duration} s must be a whole number of time steps of {self.time_step} s"
                )
            elif round(n) > MAX_STEPS:
                problems.append(f"duration / time_step = {round(n):,} steps; at most {MAX_STEPS:,} are allowed "
                                f"(for example {MAX_STEPS * self.time_step:g} s at a time_step of {self.time_step:g} s)")
            k = self.analysis.output_interval / self.time_step
            if abs(k - round(k)) > 1e-6 * max(1.0, k) or round(k) < 1:
                problems.append(
                    f"analysis.output_interval {self.analysis.output_interval} s must be a whole "
                    f"multiple of time_step {self.time_step} s"
                )
        if isinstance(self.analysis.settle_time, float) and self.analysis.settle_time >= self.duration:
            problems.append(
                f"analysis.settle_time {self.analysis.settle_time} s must be smaller than duration {self.duration} s"
            )
        auto = self.time_step == "auto"
        for c in self.controllers:
            if c.delay > 0 and not auto and self.time_step < self.duration:
                k = c.delay / self.time_step
                if abs(k - round(k)) > 1e-6 * max(1.0, k):
                    problems.append(f"controllers.{c.name}.delay {c.delay} s must be a whole number of time steps "
                                    f"of {self.time_step} s")
                if c.delay >= self.duration:
                    problems.append(f"controllers.{c.name}.delay {c.delay} s must be shorter than the duration")
            if c.delay >= self.duration and auto:
                problems.append(f"controllers.{c.name}.delay {c.delay} s must be shorter than the duration")
            if c.control_rate_hz is not None and not auto and self.time_step < self.duration:
                k = 1.0 / (c.control_rate_hz * self.time_step)
                if abs(k - round(k)) > 1e-6 * max(1.0, k) or round(k) < 1:
                    problems.append(
                        f"controllers.{c.name}.control_rate_hz {c.control_rate_hz} Hz: the update period must be a "
                        f"whole number (>= 1) of time steps of {self.time_step} s"
                    )
        if self.uncertainty is not None:
            u = self.uncertainty
            k = 1.0 if auto else u.reservoir_interval / self.time_step
            if abs(k - round(k)) > 1e-6 * max(1.0, k) or round(k) < 1:
                problems.append(f"uncertainty.reservoir_interval {u.reservoir_interval} s must be a whole multiple "
                                f"of time_step {self.time_step} s")
            names_set = {c.name for c in self.controllers}
            for key, dist in u.parameters.items():
                msg = check_uncertain_key(key, names_set)
                if not msg and key.startswith("plant."):
                    msg = plant_key_problem(key, self.plant)
                if msg:
                    problems.append(f"uncertainty.parameters.{key}: {msg}")
            if u.rare_events is not None:
                for name in u.rare_events.controllers or []:
                    if name not in names_set:
                        problems.append(f"uncertainty.rare_events.controllers: no controller named {name!r} "
                                        f"(have {', '.join(sorted(names_set))})")
                chosen = set(u.rare_events.controllers or names_set)
                noisy = [f"controllers.{c.name}.measurement" for c in self.controllers
                         if c.name in chosen and c.measurement.has_noise()]
                noisy += [f"uncertainty.parameters.{k}" for k, dist in u.parameters.items() if "noise_std" in k
                          and not (isinstance(dist, FixedDist) and dist.value == 0)]
                if noisy:
                    problems.append(f"uncertainty.rare_events: sensor noise ({', '.join(noisy)}) is not supported: "
                                    f"subset simulation needs every random input in its sampled state; set the "
                                    f"noise to zero or leave its controllers out (rare_events.controllers)")
        for label, spec, instead in (("path", self.inputs.path, "another path type"),
                                     ("steering", self.inputs.steering, "sine, chirp, a table or a path")):
            why = getattr(spec, "RATE_JUMPS", None)  # declared by the kind (escooter_cli.inputs)
            if self.plant.type == "whipple" and why:
                problems.append(f"inputs.{label}: {why}, and the whipple plant's roll equation contains the steer "
                                f"acceleration; use {instead}")
        dist = self.disturbances or Disturbances()
        if dist.impulse != 0 and not auto and dist.impulse_duration < 4 * self.time_step * (1 - 1e-9):
            problems.append(f"disturbances.impulse_duration {dist.impulse_duration} s must span at least 4 time steps "
                            f"of {self.time_step} s (RK4 must resolve the pulse)")
        if dist.shimmy_amplitude_deg != 0 and not auto and shimmy_too_fast(dist.shimmy_frequency_hz, self.time_step):
            problems.append(f"disturbances.shimmy_frequency_hz {dist.shimmy_frequency_hz} Hz "
                            f"{shimmy_steps_text(self.time_step)} (RK4 and the step-point suprema of C must "
                            f"resolve the shimmy)")
        if self.plant.type == "whipple":
            sampled = [k for k in (self.uncertainty.parameters if self.uncertainty else {})
                       if k.startswith(("disturbances.camber", "disturbances.gust"))]
            unsupported = [f"disturbances.{k}" for k in dist.active() if k not in ("impulse", "shimmy_amplitude_deg")]
            unsupported += sampled
            if unsupported:
                problems.append(f"{', '.join(unsupported)}: not supported on the whipple plant (its equations take "
                                f"the actuator's roll torque only, not a lateral force or a tilted gravity); use the "
                                f"paper or karnopp plant, or only disturbances.impulse and the shimmy")
        if self.plant.type == "karnopp":
            from .plants.params import check_principal_moments

            try:
                check_principal_moments((self.scooter.roll_inertia, self.plant.pitch_inertia, self.plant.yaw_inertia),
                          "scooter.roll_inertia with plant.pitch_inertia and plant.yaw_inertia")
            except ValueError as exc:
                problems.append(f"plant: {exc}")
        names = [c.name for c in self.controllers]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            problems.append(f"controller names must be unique; repeated: {', '.join(dup)}")
        for label, spec in (("speed", self.inputs.speed), ("steering", self.inputs.steering)):
            if isinstance(spec, (TableSpeed, TableSteering)):
                if spec.time_s[0] > 0 or spec.time_s[-1] < self.duration:
                    problems.append(
                        f"inputs.{label}.time_s covers [{spec.time_s[0]}, {spec.time_s[-1]}] s but must cover "
                        f"[0, duration = {self.duration}] s"
                    )
        if problems:
            raise ValueError("; ".join(problems))
        return self

    # ------------------------------------------------------------------ conveniences
    @property
    def n_steps(self) -> int:
        if self.time_step == "auto":
            raise ValueError("time_step: auto is not chosen yet (escooter_cli.autostep.resolve)")
        return int(round(self.duration / self.time_step))

    def controller(self, name: str) -> Controller:
        for c in self.controllers:
            if c.name == name:
                return c
        raise KeyError(name)

    def estimates(self, controller: Controller) -> Scooter:
        """The controller's estimates with omitted values taken from the true scooter."""
        est = controller.estimates
        return Scooter(**{k: (getattr(est, k) if getattr(est, k) is not None else v)
                          for k, v in self.scooter.model_dump().items()})

    def resolved(self) -> "Scenario":
        """The same scenario with every controller's estimates made explicit."""
        ctrls = [
            c.model_copy(update={"estimates": Estimates(**self.estimates(c).model_dump())})
            for c in self.controllers
        ]
        return self.model_copy(update={"controllers": ctrls})



# ----------------------------------------------------------------------------- scenario keys

_SCALAR_SECTIONS = {"scooter": Scooter, "initial": Initial, "disturbances": Disturbances}
_CONTROLLER_SECTIONS = {"estimates": Estimates, "measurement": Measurement, "actuator": Actuator}
_CONTROLLER_SCALARS = ("kp", "kd", "delay", "reference_bandwidth_hz")


def _numeric(model, name: str) -> bool:
    """A field that holds a number (float or int, optionally None), so it can be sampled."""
    ann = model.model_fields[name].annotation
    return ann in (float, int) or set(typing.get_args(ann)) in ({float, type(None)}, {int, type(None)})


def key_field(key: str):
    """The pydantic field a sampleable key refers to, and whether it is per controller.

    Returns (FieldInfo, controller_name or None, relative_key) or raises KeyError with a
    message; relative_key is ``kp``/``estimates.mass`` for controller keys, else the key.
    Only numeric fields can be sampled (not ``actuator.type``).
    """
    parts = key.split(".")
    if len(parts) == 2 and parts[0] in _SCALAR_SECTIONS:
        model = _SCALAR_SECTIONS[parts[0]]
        if parts[1] in model.model_fields and _numeric(model, parts[1]):
            return model.model_fields[parts[1]], None, key
    if parts[0] == "plant" and len(parts) >= 2:
        field = _plant_field(parts[1:])
        if field is not None:
            return field, None, key
    if parts[0] == "controllers" and len(parts) in (3, 4):
        name = parts[1]
        if len(parts) == 3 and parts[2] in _CONTROLLER_SCALARS:
            return Controller.model_fields[parts[2]], name, parts[2]
        if len(parts) == 4 and parts[2] in _CONTROLLER_SECTIONS:
            model = _CONTROLLER_SECTIONS[parts[2]]
            if parts[3] in model.model_fields and _numeric(model, parts[3]):
                return model.model_fields[parts[3]], name, f"{parts[2]}.{parts[3]}"
    raise KeyError(key)


#: the plant models whose numeric keys can be sampled (``plant.trail``, ``plant.front_assembly.inertia.xx``)
_SAMPLEABLE_PLANTS = (WhipplePlant, KarnoppPlant)


def _plant_field(parts):
    """The field of a dotted key inside a plant model (numeric leaves only), or None."""
    for model in _SAMPLEABLE_PLANTS:
        m = model
        for i, name in enumerate(parts):
            if name not in m.model_fields or name == "type":
                break
            if i == len(parts) - 1:
                if _numeric(m, name):
                    return m.model_fields[name]
                break
            ann = m.model_fields[name].annotation
            if not (isinstance(ann, type) and issubclass(ann, BaseModel)):
                break
            m = ann
    return None


def plant_keys(model) -> list[str]:
    """Every sampleable key of a plant model: ``plant.`` and the dotted path of each numeric field."""
    out = []

    def walk(m, prefix):
        for name in m.model_fields:
            ann = m.model_fields[name].annotation
            if isinstance(ann, type) and issubclass(ann, BaseModel):
                walk(ann, f"{prefix}{name}.")
            elif name != "type" and _numeric(m, name):
                out.append(f"{prefix}{name}")

    walk(model, "plant.")
    return out


def plant_key_problem(key: str, plant) -> str | None:
    """Why a ``plant.*`` key cannot be sampled in a scenario with this plant (None: it can)."""
    if type(plant) not in _SAMPLEABLE_PLANTS:
        return f"the {plant.type} plant has no sampleable keys (the scooter's are under scooter.*)"
    keys = plant_keys(type(plant))
    if key not in keys:
        return f"not a key of the {plant.type} plant; use one of {', '.join(keys)}"
    return None


def plant_value(plant, key: str) -> float:
    """The scenario's value of a ``plant.*`` key."""
    node = plant
    for name in key.split(".")[1:]:
        node = getattr(node, name)
    return float(node)


def sampleable_keys() -> list[str]:
    keys = [f"{s}.{f}" for s, m in _SCALAR_SECTIONS.items() for f in m.model_fields if _numeric(m, f)]
    keys += [f"controllers.NAME.{f}" for f in _CONTROLLER_SCALARS]
    keys += [f"controllers.NAME.{s}.{f}" for s, m in _CONTROLLER_SECTIONS.items() for f in m.model_fields
             if _numeric(m, f)]
    keys += [k for m in _SAMPLEABLE_PLANTS for k in plant_keys(m) if k not in keys]
    return keys


def check_uncertain_key(key: str, controller_names: set[str]) -> str | None:
    try:
        _, name, _ = key_field(key)
    except KeyError:
        return ("not a sampleable key; use one of " + ", ".join(sampleable_keys())
                + " (NAME a controller name or *)")
    if name is not None and name != "*" and name not in controller_names:
        return f"no controller named {name!r} (have {', '.join(sorted(controller_names))})"
    return None


def field_limits(field) -> list[tuple[str, float]]:
    """(operator, value) constraints of a field, e.g. [('gt', 0)]."""
    out = []
    for meta in field.metadata:
        for attr in ("gt", "ge", "lt", "le"):
            v = getattr(meta, attr, None)
            if v is not None:
                out.append((attr, float(v)))
    return out


# ----------------------------------------------------------------------------- loading


#: schema tags pydantic puts into an error location for a member of a plain union
#: (``settle_time: auto | number`` gives ``literal['auto']`` and ``constrained-float``)
_MEMBER_TAG = re.compile(r"^(?:constrained-)?(?:str|int|float|bool|bytes|none|(?:list|dict|set|tuple|literal|nullable"
                         r"|union|tagged-union)\[.*\]|[A-Z][A-Za-z0-9]*)$")
#: tags of validator wrappers (not union members)
_WRAPPER_TAG = re.compile(r"^function-(?:after|before|wrap|plain)(?:\[.*\])?$")


def _loc_to_path(loc: tuple, data: Any) -> tuple[str, bool]:
    """Turn a pydantic error location into a dotted field path a user can find in the file.

    Discriminator tags that pydantic inserts (``inputs.path.lemniscate.a``) and the schema
    tags of union members and validators are dropped, and list positions of controllers are
    shown by name when the entry has one. Returns the path and whether the error concerns
    one member of a union (to be merged with its siblings into one message).
    """
    parts: list[str] = []
    member = False
    node = data
    for item in loc:
        if isinstance(node, dict) and item in node:
            node = node[item]
            parts.append(str(item))
        elif isinstance(node, dict) and isinstance(item, str) and item in (node.get("type"), node.get("distribution")):
            continue  # discriminator tag
        elif isinstance(node, list) and isinstance(item, int) and 0 <= item < len(node):
            entry = node[item]
            name = entry.get("name") if isinstance(entry, dict) else None
            parts.append(str(name) if isinstance(name, str) and name else str(item))
            node = entry
        elif isinstance(item, str) and _WRAPPER_TAG.match(item):
            continue
        elif isinstance(item, str) and _MEMBER_TAG.match(item) and not (isinstance(node, dict) and item in node):
            member = True
        else:
            parts.append(str(item))
            node = None
    return ".".join(parts), member


_REPR = reprlib.Repr()
_REPR.maxstring, _REPR.maxother, _REPR.maxlist, _REPR.maxdict, _REPR.maxset, _REPR.maxlevel = 40, 40, 4, 3, 4, 2


def _describe_input(value: Any) -> str:
    """A short rendering of a value from the file (never the whole of a large one)."""
    text = _REPR.repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def format_validation_error(exc: ValidationError, data: Any) -> list[tuple[str, str]]:
    """One ``(path, message)`` per problem, naming the value given where it helps.

    The errors pydantic reports for each member of a union (``auto`` or a number) become
    one message listing what is allowed.
    """
    problems: list[tuple[str, str]] = []
    unions: dict[str, tuple[int, list[str], Any]] = {}
    for err in exc.errors(include_url=False):
        path, member = _loc_to_path(tuple(err["loc"]), data)
        msg = err["msg"]
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, "):]
        etype = err["type"]
        if member:
            if path not in unions:
                unions[path] = (len(problems), [], err.get("input"))
                problems.append((path, ""))
            alt = msg[len("Input should be "):] if msg.startswith("Input should be ") else msg
            if alt not in unions[path][1]:
                unions[path][1].append(alt)
            continue
        if etype == "missing":
            msg = "required key is missing"
        elif etype == "extra_forbidden":
            msg = "unknown key (see `escooter schema` for the keys allowed here)"
        elif etype in ("model_type", "dict_type", "model_attributes_type"):
            msg = f"expected a mapping of keys, got {_describe_input(err.get('input'))}"
        elif etype == "union_tag_invalid" and err.get("ctx"):
            c = err["ctx"]
            key = str(c.get("discriminator", "type")).strip("'")
            msg = f"{_describe_input(c.get('tag'))} is not one of {c.get('expected_tags')}"
            path = f"{path}.{key}" if path else key
        elif etype == "union_tag_not_found" and err.get("ctx"):
            key = str(err["ctx"].get("discriminator", "type")).strip("'")
            msg = f"needs a {key} key saying which kind this is (see `escooter schema`)"
        elif etype == "invalid_key":
            msg = f"keys must be names (text), got {_describe_input(err.get('input'))}"
        elif "input" in err and etype not in ("value_error", "union_tag_invalid"):
            msg = f"{msg}, got {_describe_input(err['input'])}"
        problems.append((path, msg))
    for path, (i, alts, value) in unions.items():
        problems[i] = (path, f"Input should be {' or '.join(alts)}, got {_describe_input(value)}")
    return problems


def scenario_from_dict(data: Any, base_dir: str | Path = ".", source: str | None = None) -> Scenario:
    """Validate a mapping (as read from YAML) into a resolved :class:`Scenario`.

    Raises
    ------
    ScenarioError
        With one entry per invalid field.
    """
    if not isinstance(data, dict):
        raise ScenarioError([("", f"a scenario must be a mapping of keys, got {type(data).__name__}")], source)
    try:
        scenario = Scenario.model_validate(data, context={"base_dir": str(base_dir)})
    except ValidationError as exc:
        raise ScenarioError(format_validation_error(exc, data), source) from None
    return scenario.resolved()


def read_yaml(path: str | Path) -> Any:
    """Read a YAML file, turning I/O, syntax and limit errors into :class:`ScenarioError`.

    The file must be a regular file of at most :data:`readers.MAX_YAML_BYTES`; nesting,
    aliases, keys and values are bounded as :func:`readers.load_yaml` says.
    """
    p = Path(path)
    try:
        text = readers.read_text(p, readers.MAX_YAML_BYTES)
    except FileNotFoundError:
        raise ScenarioError([("", "file not found")], str(p)) from None
    except IsADirectoryError:
        raise ScenarioError([("", "is a directory, not a scenario file")], str(p)) from None
    except UnicodeDecodeError as exc:
        raise ScenarioError([("", f"cannot read file: not UTF-8 text (at byte {exc.start})")], str(p)) from None
    except OSError as exc:
        raise ScenarioError([("", f"cannot read file: {exc.strerror or exc}")], str(p)) from None
    try:
        return readers.load_yaml(text)
    except yaml.YAMLError as exc:
        raise ScenarioError([("", _yaml_problem(exc))], str(p)) from None


def _yaml_problem(exc: yaml.YAMLError) -> str:
    """One line for a YAML error: where, and what."""
    mark = getattr(exc, "problem_mark", None)
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
    problem = " ".join(str(getattr(exc, "problem", None) or exc).split())
    kind = "YAML error" if isinstance(exc, readers.LimitError) else "YAML syntax error"
    return f"{kind}{where}: {problem}"


def load_scenario(path: str | Path) -> Scenario:
    """Load and validate a scenario file; relative CSV paths are taken from its folder.

    Examples
    --------
    >>> from escooter_cli import load_scenario, simulate   # doctest: +SKIP
    >>> result = simulate(load_scenario("studies/paper.yaml"))  # doctest: +SKIP
    """
    p = Path(path)
    data = read_yaml(p)
    return scenario_from_dict(data, base_dir=p.parent, source=str(p))


def scenario_to_dict(scenario: Scenario) -> dict:
    """A plain mapping that :func:`scenario_from_dict` turns back into an equal scenario."""
    return scenario.resolved().model_dump(mode="json", exclude_none=True)


def dump_scenario(scenario: Scenario) -> str:
    """The resolved scenario as YAML text (every default explicit, tables inline)."""
    header = (
        "# Resolved scenario written by escooter: every default is explicit and tables are inline.\n"
        "# It loads again to the same scenario (escooter validate / simulate accept it as is).\n"
    )
    return header + yaml.dump(scenario_to_dict(scenario), Dumper=_PlainDumper, sort_keys=False, allow_unicode=True,
                              width=100)


class _PlainDumper(yaml.SafeDumper):
    """SafeDumper that writes every value out (no anchors and aliases: the file must load
    again within the alias budget of :mod:`readers`)."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


# ----------------------------------------------------------------------------- reference


def _constraints(field) -> str:
    names = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}
    out = []
    for meta in field.metadata:
        for attr, sym in names.items():
            v = getattr(meta, attr, None)
            if v is not None:
                out.append(f"{sym} {v}")
        if getattr(meta, "min_length", None):
            out.append(f"at least {meta.min_length} entries")
        if getattr(meta, "max_length", None):
            what = "entries" if typing.get_origin(field.annotation) is list else "characters"
            out.append(f"at most {meta.max_length:,} {what}")
        if getattr(meta, "pattern", None):
            out.append(f"matches {meta.pattern}")
    return ", ".join(out)


def _tag_field(model) -> str | None:
    for name in ("type", "distribution"):
        if name in model.model_fields and typing.get_origin(model.model_fields[name].annotation) is Literal:
            return name
    return None


def _tag(model) -> str | None:
    f = _tag_field(model)
    return typing.get_args(model.model_fields[f].annotation)[0] if f else None


def _type_text(annotation: Any) -> tuple[str, list[type[BaseModel]]]:
    """Human-readable type and the nested models to document below this key."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin is Annotated:
        inner, *meta = args
        text, models = _type_text(inner)
        cons = []
        flat = [x for m in meta for x in (getattr(m, "metadata", None) or [m])]
        for m in flat:
            for attr, sym in {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}.items():
                if getattr(m, attr, None) is not None:
                    cons.append(f"{sym} {getattr(m, attr)}")
            if getattr(m, "pattern", None):
                cons.append(f"matches {m.pattern}")
        return (f"{text} ({', '.join(cons)})" if cons else text), models
    if origin is Literal:
        return " or ".join(repr(a) for a in args), []
    if origin in (Union, types.UnionType):
        texts, models = [], []
        for a in args:
            if a is type(None):
                continue
            t, m = _type_text(a)
            texts.append(t)
            models += m
        tags = [_tag(m) for m in models if _tag(m)]
        if tags and len(tags) == len(texts):
            return f"mapping with {_tag_field(models[0])}: " + ", ".join(tags), models
        return " or ".join(texts), models
    if origin is dict:
        t, m = _type_text(args[1])
        return f"mapping of scenario key to ({t})", m
    if origin is list:
        t, m = _type_text(args[0])
        return f"list of {t}", m
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return "mapping", [annotation]
    if annotation is float:
        return "number", []
    if annotation is int:
        return "integer", []
    if annotation is bool:
        return "true | false", []
    if annotation is str:
        return "text", []
    return getattr(annotation, "__name__", str(annotation)), []


def _default_text(field) -> str:
    if field.is_required():
        return "required"
    if field.default_factory is not None:
        return "(section)"
    if field.default is None:
        return "omitted"
    return repr(field.default) if isinstance(field.default, str) else str(field.default)


def _document(model: type[BaseModel], heading: str, prefix: str, lines: list[str]) -> None:
    rows, children = [], []
    for name, field in model.model_fields.items():
        key = f"{prefix}{name}"
        ttext, models = _type_text(field.annotation)
        cons = _constraints(field)
        extra = field.json_schema_extra if isinstance(field.json_schema_extra, dict) else {}
        rows.append((key, ttext + (f" ({cons})" if cons else ""), extra.get("unit", ""),
                     _default_text(field), field.description or ""))
        origin = typing.get_origin(field.annotation)
        for m in models:
            if origin is list:
                children.append((f"{key}[]", f"{key}[].", m))
            elif origin is dict:
                children.append((f"{key}.KEY ({_tag_field(m)}: {_tag(m)})", f"{key}.KEY.", m))
            elif _tag(m):
                children.append((f"{key} ({_tag_field(m)}: {_tag(m)})", f"{key}.", m))
            else:
                children.append((key, f"{key}.", m))
    lines.append(f"\n### `{heading}`\n")
    doc = (model.__doc__ or "").strip().split("\n\n")[0].replace("\n", " ")
    if doc and model is not Scenario:
        lines.append(doc + "\n")
    lines.append("| key | type and allowed values | unit | default | meaning |")
    lines.append("|---|---|---|---|---|")
    def cell(text: str) -> str:
        return text.replace("|", "\\|")

    for key, t, unit, default, desc in rows:
        lines.append(f"| `{key}` | {cell(t)} | {unit} | {cell(default)} | {cell(desc)} |")
    for sub_heading, sub_prefix, m in children:
        _document(m, sub_heading, sub_prefix, lines)


def schema_reference() -> str:
    """The scenario reference (Markdown), generated from the validation models."""
    lines = [
        "# Scenario reference",
        "",
        "Generated by `escooter schema` from the validation models; do not edit by hand.",
        "Values are SI units; angles are in degrees under keys ending in `_deg` (rates `_deg_s`).",
        "Unknown keys are errors. `omitted` estimates mean the true scooter's value.",
        "A `file:` key in a table or waypoints section reads the columns from a CSV file",
        "(path relative to the scenario file); the resolved scenario holds the values inline.",
        "",
        f"Limits: a run has at most {MAX_STEPS:,} time steps (duration / time_step), a table at most",
        f"{MAX_TABLE_ROWS:,} rows, a Monte Carlo study at most {MAX_RUNS:,} runs, a sweep {MAX_SWEEP_RUNS:,} (grid",
        "points x runs);",
        f"a scenario file is at most {readers.MAX_YAML_BYTES // 2**20} MiB, a CSV file {readers.MAX_CSV_BYTES // 2**20} "
        f"MiB, nested at most {readers.MAX_DEPTH} levels deep.",
        "The memory a study needs (input series, recorded series, one row per run and controller) is",
        "estimated before it starts; a study that would not fit in the memory available is refused,",
        "saying what it would need.",
    ]
    _document(Scenario, "top level", "", lines)
    return "\n".join(lines) + "\n"
