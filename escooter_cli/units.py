"""Units: the one table of conversions between the units people write and those the code uses.

A scenario is written in SI units except angles, which are in degrees (keys ``roll_deg``,
``roll_rate_deg_s``), rotation speeds in rpm (``speed_max_rpm``) and frequencies in Hz
(``reference_bandwidth_hz``); each field records its unit (``F(default, unit, ...)`` in
:mod:`escooter_cli._fields`). The engine computes in SI units with angles in radians and
angular speeds and frequencies in rad/s: :func:`internal` gives the unit it keeps a
scenario unit in and the factor between them. A CSV column carries its unit in its name
(``theta_max_rad``, ``tau_peak_Nm``, ``scooter.mass_kg``): :func:`column` appends it and
:func:`split_unit` reads it back. Angles are shown to people in degrees: :func:`shown`.

Plain Python: the report reads it without importing the numerics.
"""

from __future__ import annotations

import math

#: radians per degree
DEG = math.pi / 180.0
#: rad/s per revolution per minute
RPM = 2.0 * math.pi / 60.0
#: rad/s per hertz, for a frequency the engine uses as an angular frequency
HZ = 2.0 * math.pi

#: a scenario unit -> (the unit the engine keeps it in, the factor from one to the other);
#: every other unit is kept as it is. A frequency in Hz becomes an angular frequency (the
#: reference filter's bandwidth); a rate the engine counts in time steps (the control
#: rate) does not pass through here.
INTERNAL: dict[str, tuple[str, float]] = {
    "deg": ("rad", DEG),
    "deg/s": ("rad/s", DEG),
    "rpm": ("rad/s", RPM),
    "Hz": ("rad/s", HZ),
}


#: a unit the code keeps a value in -> (the unit people are shown it in, the factor from one
#: to the other): angles in degrees, whatever the unit of the CSV column
SHOWN: dict[str, tuple[str, float]] = {
    "rad": ("deg", DEG),
    "rad/s": ("deg/s", DEG),
}


def shown(unit: str) -> tuple[float, str]:
    """(factor, unit) a value kept in ``unit`` is shown in: ``value_shown = value / factor``;
    ``(1.0, unit)`` for a unit shown as it is."""
    to, factor = SHOWN.get(unit, (unit, 1.0))
    return factor, to


def internal(unit: str) -> tuple[str, float]:
    """The unit the engine keeps a value given in ``unit`` in, and the factor:
    ``value_internal = value * factor``; ``(unit, 1.0)`` for a unit kept as it is."""
    return INTERNAL.get(unit, (unit, 1.0))


#: a unit -> the suffix naming it at the end of a CSV column (``tau_peak`` + ``_Nm``);
#: a dimensionless value has none
SUFFIXES: dict[str, str] = {
    "1": "", "kg": "kg", "m": "m", "s": "s", "kg m^2": "kgm2", "m/s": "m_s", "N m": "Nm", "N m/rad": "Nm_rad",
    "N m s/rad": "Nms_rad", "rad": "rad", "rad/s": "rad_s", "deg": "deg", "deg/s": "deg_s", "Hz": "Hz",
    "rpm": "rpm", "m/s^2": "m_s2", "rad/s^2": "rad_s2", "1/s": "1_s", "N": "N", "N m s": "Nms",
}

# longest first, so that ``_Nm_rad`` is found before ``_rad`` and ``_deg_s`` before ``_s``
_BY_LENGTH = sorted(((s, u) for u, s in SUFFIXES.items() if s), key=lambda su: -len(su[0]))


def split_unit(name: str) -> tuple[str, str]:
    """(name without its unit suffix, the unit) of a CSV column or a key that ends in its
    unit (``theta_max_rad`` -> ``theta_max``, ``rad``; ``reference_bandwidth_hz`` ->
    ``reference_bandwidth``, ``Hz``: a key spells the suffix in lower case); ``(name, "")``
    when it ends in none."""
    for suffix, unit in _BY_LENGTH:
        for spelled in dict.fromkeys((suffix, suffix.lower())):
            if name.endswith("_" + spelled) and len(name) > len(spelled) + 1:
                return name[: -len(spelled) - 1], unit
    return name, ""


def column(name: str, unit: str) -> str:
    """The CSV column of a value named ``name`` in ``unit``: the name and the unit's suffix,
    unless the name ends in it already (``initial.roll_deg``, ``reference_bandwidth_hz``)."""
    suffix = SUFFIXES.get(unit, "")
    if not suffix or split_unit(name)[1] == unit:
        return name
    return f"{name}_{suffix}"
