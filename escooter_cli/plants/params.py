"""The ``plant:`` section of a scenario: which equations are the truth.

* ``paper`` (default): the paper's one-body roll equation (:mod:`escooter_cli.model`).
* ``karnopp``: the same with Karnopp's yaw-pitch inertia term (I_yy - I_zz) psi'^2 sin cos.
* ``whipple``: the multibody Whipple-Carvallo model with the benchmark parameters of
  Meijaard, Papadopoulos, Ruina and Schwab (2007), in SI, with the benchmark's axes for
  positions and inertias (x forward, y to the right, z down; so a centre of mass 0.9 m above
  the ground has com_z = -0.9). Gravity is the scenario's ``gravity``.

Validated strictly: inertia tensors positive semi-definite with principal moments that
satisfy the triangle inequality, a massless part with no inertia, a wheel without radius
with no spin inertia, and a geometry whose front wheel touches the ground at every steer
angle up to 60 degrees. Defaults are the benchmark bicycle (Meijaard et al. 2007, Table 1).
"""

from __future__ import annotations

import math
from typing import Annotated, Literal, Union

import numpy as np
from pydantic import Field, ValidationError, model_validator

from .._fields import F, StrictModel
from ..units import DEG

#: relative slack of the inertia checks (rounding of published tensors)
_INERTIA_TOL = 1e-9

#: steer angles [deg] over which the front wheel must find the ground
STEER_RANGE_DEG = 60.0


def check_principal_moments(moments, what: str) -> None:
    """Raise ValueError unless the moments are >= 0 and each is at most the sum of the other two."""
    a, b, c = sorted(float(x) for x in moments)
    scale = max(c, 1e-300)
    if a < -_INERTIA_TOL * scale:
        raise ValueError(f"{what} is not positive semi-definite (principal moments "
                         f"{', '.join(f'{x:.6g}' for x in moments)} kg m^2)")
    if c > a + b + _INERTIA_TOL * scale:
        raise ValueError(f"{what}: principal moments {a:.6g}, {b:.6g}, {c:.6g} kg m^2 break the triangle "
                         f"inequality (the largest, {c:.6g}, exceeds the sum of the other two, {a + b:.6g})")


class Inertia(StrictModel):
    """Inertia tensor about the body's centre of mass, in the benchmark's axes (x forward,
    y right, z down). The body is symmetric about its x-z plane, so xy = yz = 0."""

    xx: float = F(0.0, "kg m^2", "I_xx, about the forward axis", ge=0)
    yy: float = F(0.0, "kg m^2", "I_yy, about the lateral axis", ge=0)
    zz: float = F(0.0, "kg m^2", "I_zz, about the downward axis", ge=0)
    xz: float = F(0.0, "kg m^2", "I_xz, the tensor element -integral of x z dm (positive when the mass lies "
                                 "along a line rising forward)")

    def principal_moments(self) -> np.ndarray:
        return np.linalg.eigvalsh(np.array([[self.xx, 0.0, self.xz], [0.0, self.yy, 0.0], [self.xz, 0.0, self.zz]]))

    @model_validator(mode="after")
    def _physical(self) -> "Inertia":
        check_principal_moments(self.principal_moments(), "the inertia tensor")
        return self

    def is_zero(self) -> bool:
        return self.xx == self.yy == self.zz == self.xz == 0.0


class Body(StrictModel):
    """A rigid body of the frame: mass, centre of mass in the upright, straight reference
    configuration (relative to the rear contact point) and central inertia tensor."""

    mass: float = F(..., "kg", "mass", ge=0)
    com_x: float = F(..., "m", "centre of mass ahead of the rear contact point")
    com_z: float = F(..., "m", "centre of mass below the ground (z down: negative above it)", le=0)
    inertia: Inertia = Field(default_factory=Inertia, description="central inertia tensor")

    @model_validator(mode="after")
    def _massless_has_no_inertia(self) -> "Body":
        if self.mass == 0 and not self.inertia.is_zero():
            raise ValueError("a massless body has no inertia: set inertia to zero or give the mass")
        return self


class Wheel(StrictModel):
    """A knife-edge wheel, axisymmetric about its axle."""

    radius: float = F(..., "m", "radius (0: a point contact, for massless wheels)", ge=0)
    mass: float = F(..., "kg", "mass", ge=0)
    inertia_xx: float = F(..., "kg m^2", "central moment of inertia about a diameter (I_xx = I_zz)", ge=0)
    inertia_yy: float = F(..., "kg m^2", "central moment of inertia about the axle (spin)", ge=0)

    @model_validator(mode="after")
    def _physical(self) -> "Wheel":
        check_principal_moments((self.inertia_xx, self.inertia_yy, self.inertia_xx), "the wheel's inertia")
        if self.mass == 0 and (self.inertia_xx or self.inertia_yy):
            raise ValueError("a massless wheel has no inertia: set inertia_xx and inertia_yy to zero or give the mass")
        if self.radius == 0 and self.inertia_yy:
            raise ValueError("a wheel of radius 0 (point contact) cannot spin: inertia_yy must be 0")
        return self


def _wheel(r, m, ixx, iyy):
    return lambda: Wheel(radius=r, mass=m, inertia_xx=ixx, inertia_yy=iyy)


def _body(m, x, z, xx, yy, zz, xz):
    return lambda: Body(mass=m, com_x=x, com_z=z, inertia=Inertia(xx=xx, yy=yy, zz=zz, xz=xz))


class PaperPlant(StrictModel):
    """The paper's one-body roll equation M theta'' = tau + C cos theta + G sin theta (the scooter section)."""

    type: Literal["paper"] = Field(description="selects this kind: paper")


class KarnoppPlant(StrictModel):
    """Karnopp's one-body roll equation: the paper's plus (I_yy - I_zz) psi'^2 sin theta cos theta.

    The body's central moments of inertia about its lateral (pitch) and vertical (yaw) axes;
    the roll moment is the scooter's roll_inertia, and the three must satisfy the triangle
    inequality.
    """

    type: Literal["karnopp"] = Field(description="selects this kind: karnopp")
    pitch_inertia: float = F(..., "kg m^2", "central moment of inertia I_yy about the lateral axis", ge=0)
    yaw_inertia: float = F(..., "kg m^2", "central moment of inertia I_zz about the vertical axis (upright)", ge=0)


class WhipplePlant(StrictModel):
    """The multibody Whipple-Carvallo model (Meijaard et al. 2007); defaults: their benchmark bicycle.

    The handlebar angle and the rear contact's speed follow the planner; roll is free. Axes
    of positions and inertias: x forward, y right, z down, origin at the rear contact point,
    upright with the steer straight.
    """

    type: Literal["whipple"] = Field(description="selects this kind: whipple")
    wheelbase: float = F(1.02, "m", "w, distance between the wheels' contact points", gt=0)
    trail: float = F(0.08, "m", "c, distance from the front contact back to where the steer axis meets the ground")
    steer_axis_tilt_deg: float = F(18.0, "deg", "lambda, angle of the steer axis from the vertical, top tilted back",
                                   gt=-90, lt=90)
    rear_wheel: Wheel = Field(default_factory=_wheel(0.3, 2.0, 0.0603, 0.12), description="rear wheel R")
    rear_frame: Body = Field(default_factory=_body(85.0, 0.3, -0.9, 9.2, 11.0, 2.8, 2.4),
                             description="rear frame B, including the rider or the deck and everything fixed to it")
    front_assembly: Body = Field(default_factory=_body(4.0, 0.9, -0.7, 0.05892, 0.06, 0.00708, -0.00756),
                                 description="front assembly H: fork, stem and handlebar, without the front wheel")
    front_wheel: Wheel = Field(default_factory=_wheel(0.35, 3.0, 0.1405, 0.28), description="front wheel F")

    @model_validator(mode="after")
    def _geometry(self) -> "WhipplePlant":
        from .whipple import front_contact_problem

        problem = front_contact_problem(parameter_vector(self, 9.81))
        if problem:
            raise ValueError(f"trail {self.trail} m and steer_axis_tilt_deg {self.steer_axis_tilt_deg}: {problem}")
        return self


Plant = Annotated[Union[PaperPlant, KarnoppPlant, WhipplePlant], Field(discriminator="type")]


def parameter_vector(plant: WhipplePlant, gravity: float) -> np.ndarray:
    """The parameter vector p of :mod:`escooter_cli.plants.whipple` (order ``PARAMETERS``)."""
    from .whipple import N_PARAMS, P

    lam = plant.steer_axis_tilt_deg * DEG
    rw, fw, b, h = plant.rear_wheel, plant.front_wheel, plant.rear_frame, plant.front_assembly
    values = {
        "w": plant.wheelbase, "c": plant.trail, "slam": math.sin(lam), "clam": math.cos(lam), "g": gravity,
        "rR": rw.radius, "rF": fw.radius,
        "mR": rw.mass, "IRxx": rw.inertia_xx, "kR": rw.inertia_yy / rw.radius**2 if rw.radius > 0 else 0.0,
        "mB": b.mass, "xB": b.com_x, "zB": b.com_z, "IBxx": b.inertia.xx, "IByy": b.inertia.yy,
        "IBzz": b.inertia.zz, "IBxz": b.inertia.xz,
        "mH": h.mass, "xH": h.com_x, "zH": h.com_z, "IHxx": h.inertia.xx, "IHyy": h.inertia.yy,
        "IHzz": h.inertia.zz, "IHxz": h.inertia.xz,
        "mF": fw.mass, "IFxx": fw.inertia_xx, "kF": fw.inertia_yy / fw.radius**2 if fw.radius > 0 else 0.0,
    }
    p = np.empty(N_PARAMS)
    for name, i in P.items():
        p[i] = values[name]
    return p


class PlantNotPhysical(ValueError):
    """Run ``run``'s values of the plant keys (``values``) make a plant that fails validation
    (``error``, pydantic's)."""

    def __init__(self, run: int, values: dict[str, float], error: ValidationError):
        super().__init__(f"run {run}: {error}")
        self.run, self.values, self.error = run, values, error


def with_values(plant, values: dict[str, np.ndarray], n: int, validate: bool = True) -> list:
    """The plant model of each of ``n`` runs: ``plant`` with the run's values of the
    ``plant.*`` keys in ``values`` (per-run arrays, the key's unit); equal rows share one model.

    validate: each model validated as a scenario's plant is (inertia tensors, the front
    contact's existence), raising :class:`PlantNotPhysical` for the first run whose plant is
    not; False only copies the values in (for the engine's rows, which the study's range
    checks have validated or will refuse before any run).
    """
    if not values:
        return [plant] * n
    columns = [np.broadcast_to(np.asarray(v, float), (n,)) for v in values.values()]
    paths = [key.split(".")[1:] for key in values]
    out, cache = [], {}
    for i in range(n):
        row = tuple(float(c[i]) for c in columns)
        if row not in cache:
            model = plant
            for parts, x in zip(paths, row):
                model = _replaced(model, parts, x)
            if validate:
                try:
                    model = type(plant).model_validate(model.model_dump())
                except ValidationError as exc:
                    raise PlantNotPhysical(i, dict(zip(values, row)), exc) from None
            cache[row] = model
        out.append(cache[row])
    return out


def _replaced(model, parts: list[str], x: float):
    """A copy of a (nested) model with the field at ``parts`` set to x (not validated)."""
    if len(parts) == 1:
        return model.model_copy(update={parts[0]: x})
    return model.model_copy(update={parts[0]: _replaced(getattr(model, parts[0]), parts[1:], x)})


def run_columns(models: list, gravity: float) -> dict[str, np.ndarray]:
    """:func:`engine_columns` of each run's plant model, as per-run arrays (one row per run)."""
    cache = {}
    rows = []
    for pl in models:
        if id(pl) not in cache:
            cache[id(pl)] = engine_columns(pl, gravity)
        rows.append(cache[id(pl)])
    return {name: np.array([r[name] for r in rows]) for name in (rows[0] if rows else {})}


def engine_columns(plant, gravity: float) -> dict[str, float]:
    """The engine's parameter columns of a plant section beyond the scooter's (by name;
    see the PARAMETERS of the plant modules): none for the paper plant, the central
    moments for karnopp, the parameter vector for whipple (gravity is the engine's own column)."""
    if isinstance(plant, KarnoppPlant):
        return {"pitch_inertia": plant.pitch_inertia, "yaw_inertia": plant.yaw_inertia}
    if isinstance(plant, WhipplePlant):
        from .whipple import PARAMETERS

        p = parameter_vector(plant, gravity)
        return {f"whipple_{name}": float(x) for name, x in zip(PARAMETERS, p) if name != "g"}
    return {}
