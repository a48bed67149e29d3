"""Plants: the equations of the true vehicle that the controllers balance.

The scenario's ``plant.type`` chooses the plant (the simulated truth); ``model``
(``corrected`` or ``paper-as-printed``) stays the controllers' model and the sign of the
speed term of the one-body equation, carried per run in the parameter column ``sign``.
The package holds numerics only (no yaml or matplotlib, so that the engine's workers can
import it cheaply), besides :mod:`~escooter_cli.plants.params`, the scenario's plant
models. Registered: ``paper`` (:mod:`~escooter_cli.plants.one_body`), ``karnopp``
(:mod:`~escooter_cli.plants.karnopp`) and ``whipple``
(:mod:`~escooter_cli.plants.whipple_plant`, on the equations of
:mod:`~escooter_cli.plants.whipple`).

The engine integrates every plant with the same kernel; it reaches a plant only through
the functions below. A plant is a module of plain functions plus one entry in
:data:`PLANTS` (``PLANTS.add(name, description, module=..., **options)``), named like the
scenario's ``plant.type``; nothing else changes when one is added.

The module declares

``PARAMETERS``
    the parameter columns it reads beyond the engine's (they join
    :data:`escooter_cli.engine.PARAMS`; ``column`` below also gives the engine's own, such
    as ``alpha``, the planner's steering factor);
``CONSTANTS``
    a :class:`~escooter_cli.layout.Layout` of its per-run constant table ``P``;
``COEFFICIENTS``
    the names of what it evaluates once per stage time from the inputs (so stages sharing
    a time share them);
``STATES``
    the names of its states beyond the roll angle theta and rate theta_dot (may be empty);

and defines, on numpy arrays (``column(name)`` gives a parameter column of every run),

``constants(column, **options) -> dict``
    the rows of ``P`` by name (``options`` are the registry entry's);
``linear_terms(column) -> (M, G)``
    the linearised upright loop M theta'' = tau + G theta + ... [kg m^2], [N m], for the
    bounds and the automatic settle time;

and, compiled by the engine (run ``i``, its constants in column ``i`` of ``P``):

``initial_states(P, i) -> tuple``
    the further states at t = 0 (``len(STATES)`` floats);
``coefficients(P, i, u) -> tuple``
    ``len(COEFFICIENTS)`` floats at the inputs u = (v [m/s], v_dot [m/s^2], x, y) of a stage
    time (see :class:`escooter_cli.engine.InputGrid`);
``acceleration(P, i, c, sin_theta, cos_theta, theta_dot, z, tau) -> (theta_ddot, C, z_dot)``
    theta'' [rad/s^2] under the actuator's roll torque tau [N m] on the frame, with the
    coefficients c of the stage time and the further states z; C [N m] is the torque the
    bounds call the centrifugal disturbance (C~ = C - C^ is tracked along the run);
    z_dot the rates of z;
``disturbance_coefficients(P, i, c) -> (c1, c2)``
    C = c1 + c2 sin(theta) at every roll angle at the stage time, the form the a priori
    bounds need [N m] (a plant whose C has no such form returns nan, nan: no a priori
    bound);
``roll_terms(P, i, c, sin_theta, cos_theta, theta_dot, z) -> (M, D, ...)``
    one evaluation of the plant's equations at a state, as a tuple: first M [kg m^2] and
    D [N m] of its roll equation M theta'' = tau + D, which every plant's is (affine in
    the actuator's torque tau on the frame, with the steer and the speed prescribed): D
    is the roll torque on the frame besides the actuator's, M the roll inertia it meets
    at this state; then whatever :func:`acceleration_from` needs of the evaluation. A
    momentum wheel at its speed limit may only slow down, which depends on M and D
    (:func:`escooter_cli.model.wheel_torque_at_speed_limit`);
``acceleration_from(P, i, c, sin_theta, cos_theta, theta_dot, z, terms, tau)``
    what ``acceleration`` returns, from the plant's ``roll_terms`` at the same state (no
    second evaluation of its equations), bit for bit ``acceleration``'s: the engine uses
    the pair where a momentum wheel needs M and D, ``acceleration`` elsewhere.

Optional declarations, for a multibody plant:

``STEER_ACCELERATION = True``
    its equations contain the steer acceleration: the input grid carries one more series,
    w = dy/dt (:func:`escooter_cli.engine.series_rate`), and ``coefficients`` receives
    u = (v, v_dot, x, y, w); the paper's plants do not declare it and pay nothing;
``STEER_TORQUE = True``
    ``acceleration`` returns a fourth value, the torque the steer servo supplies [N m],
    which the engine records (``steer_torque``) and summarises (peak and integral of the
    square);
``HELPERS``
    further plain functions its compiled functions call (compiled with them; their source
    files join the cache digest);
``VECTORISED = False``
    the engine's step loop does not vectorise across runs with it (a large stage with calls
    to the C library): its batches are not padded to the vector loop's size
    (:func:`escooter_cli.engine.padded_size`), since every run takes the same scalar path.

Every compiled function is compiled once, as a function of its own; LLVM inlines those
small enough into the kernel's loops (see :func:`escooter_cli.kernel.compile_in_kernels`).
"""

from __future__ import annotations

import numpy as np

from .. import model
from ..registry import Entry, Registry
from . import karnopp, one_body, whipple_plant

PLANTS = Registry("plant")
PLANTS.add("paper", "the paper's one-body roll equation M theta'' = tau + C cos theta + G sin theta; the "
           "scenario's model (corrected or paper-as-printed) sets the sign of the speed term", module=one_body)
PLANTS.add("karnopp", "the one-body equation with Karnopp's yaw-pitch inertia term (I_yy - I_zz) psi'^2 sin theta "
           "cos theta, carried in C", module=karnopp)
PLANTS.add("whipple", "the multibody Whipple-Carvallo model with the handlebar angle and the rear wheel's speed "
           "prescribed; roll free", module=whipple_plant)

#: The compiled plant interface (the engine compiles these functions of each plant module).
COMPILED = ("initial_states", "coefficients", "acceleration", "disturbance_coefficients", "roll_terms",
            "acceleration_from")


def engine_plant(plant_type: str) -> str:
    """The registry entry the engine integrates for the scenario's ``plant.type`` (the
    paper's plant for a type the engine does not run; every type of the scenario's
    ``plant`` section is registered today)."""
    return plant_type if plant_type in PLANTS else "paper"


def code(name: str) -> float:
    """The value of the parameter column ``plant`` for the plant ``name``."""
    return float(PLANTS.names().index(PLANTS[name].name))


def from_code(value: float) -> Entry:
    """The registry entry of a ``plant`` column value."""
    names = PLANTS.names()
    k = int(value)
    if k != value or not 0 <= k < len(names):
        raise ValueError(f"plant code {value!r} is not one of 0..{len(names) - 1}")
    return PLANTS[names[k]]


def parameter_names() -> tuple[str, ...]:
    """Every registered plant's parameter columns, each once, in registration order."""
    out: list[str] = []
    for entry in PLANTS:
        out += [p for p in entry.module.PARAMETERS if p not in out]
    return tuple(out)


def options(entry: Entry) -> dict:
    """The entry's options for its module's ``constants`` (all but ``module``)."""
    return {k: v for k, v in entry.impl.items() if k != "module"}


def constant_table(entry: Entry, column) -> np.ndarray:
    """The plant's (len(CONSTANTS), n) per-run constant table."""
    return entry.module.CONSTANTS.stack(entry.module.constants(column, **options(entry)))
