"""Control laws and actuators: one registry each.

A controller's ``law`` and its ``actuator.type`` name an entry here. Each entry carries
the words people read (the description in the scenario reference; a law's ``label`` in
tables), ``engine_code``, the name of the engine's constant that selects the kind in the
parameter rows (:mod:`escooter_cli.engine` implements the dynamics), and for an actuator
the keys of the ``actuator`` section that apply to it (``keys``) and those it needs
(``required``). The scenario models (:class:`~escooter_cli.scenario.Controller`,
:class:`~escooter_cli.scenario.Actuator`) take their allowed names, field rules and
descriptions from here. Plain Python: the report reads the labels without importing the
numerics.
"""

from __future__ import annotations

from .registry import Registry

LAWS = Registry("control law")
LAWS.add("pd", "tau = -Kd dtheta - Kp theta", label="PD", engine_code="LAW_PD")
LAWS.add("pd_fl", "pd's torque - C^ cos theta - G^ sin theta (feedback linearisation)", label="FL-PD",
         engine_code="LAW_FL")

ACTUATORS = Registry("actuator")
ACTUATORS.add("ideal", "the paper's (any torque, instantly)", engine_code="ACT_IDEAL", keys=(), required=())
ACTUATORS.add("saturated", "|tau| <= torque_max", engine_code="ACT_SATURATED", keys=("torque_max",),
              required=("torque_max",))
ACTUATORS.add("lag", "a first-order lag, time constant time_constant, of the (limited) command",
              engine_code="ACT_LAG", keys=("time_constant", "torque_max"), required=("time_constant",))
ACTUATORS.add("momentum_wheel",
              "a rotor spinning about an axis parallel to the roll axis; the motor applies tau_m to the wheel and "
              "-tau_m to the frame, |tau_m| <= torque_max, and at |wheel speed relative to the frame| = "
              "speed_max_rpm the motor can only slow the wheel",
              engine_code="ACT_WHEEL", keys=("inertia", "torque_max", "speed_max_rpm", "initial_speed_rpm", "motor",
                                            "efficiency"),
              required=("inertia",))


def applies_to(key: str) -> str:
    """Which actuators need and which accept the actuator key ``key``, in words
    (``saturated: required; lag, momentum_wheel: optional``)."""
    required = [a.name for a in ACTUATORS if key in a.required]
    optional = [a.name for a in ACTUATORS if key in a.keys and key not in a.required]
    parts = [f"{', '.join(required)}: required"] if required else []
    parts += [f"{', '.join(optional)}: optional"] if optional else []
    return "; ".join(parts)
