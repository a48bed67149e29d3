"""Numbers and labels as the report shows them: rounded values, angles in degrees, and
the words for laws, bound families, metrics, sampled inputs and their units."""

from __future__ import annotations

import math
import re
from datetime import datetime, timezone
from typing import Any

import pandas as pd

from .. import labels, units
from .._fields import field_unit
from ..control import LAWS
from ..units import DEG


DASH = "—"


def _float(x: Any) -> float | None:
    """x as a finite-or-not float, or None when it is missing or not a number."""
    if x is None or isinstance(x, bool):
        return float(x) if isinstance(x, bool) else None
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v


_SUP = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def fnum(x: Any, sig: int = 4) -> str:
    """A number rounded to about ``sig`` significant digits, for people.

    Trailing zeros are dropped, very small or large magnitudes use ``a × 10ⁿ``, a missing
    value is a dash.
    """
    v = _float(x)
    if v is None or math.isnan(v):
        return DASH
    if math.isinf(v):
        return "∞" if v > 0 else "−∞"
    if v == 0:
        return "0"
    a = abs(v)
    if a < 1e-3 or a >= 1e6:
        mant, exp = f"{v:.{max(sig - 1, 0)}e}".split("e")
        if "." in mant:
            mant = mant.rstrip("0").rstrip(".")
        return f"{mant} × 10{str(int(exp)).translate(_SUP)}".replace("-", "−")
    decimals = max(0, sig - 1 - math.floor(math.log10(a)))
    s = f"{v:.{decimals}f}"
    if "." in s:
        s = s.rstrip("0").rstrip(".")
    return s.replace("-", "−")


def fdeg(rad: Any, sig: int = 4) -> str:
    """An angle (or rate) given in radians, shown in degrees (no unit)."""
    v = _float(rad)
    return DASH if v is None else fnum(v / DEG, sig)


def fpct(p: Any, sig: int = 3) -> str:
    v = _float(p)
    if v is None or math.isnan(v):
        return DASH
    return f"{fnum(100.0 * v, sig)} %"


def fint(x: Any) -> str:
    v = _float(x)
    if v is None or math.isnan(v):
        return DASH
    if math.isfinite(v) and v == int(v):
        return f"{int(v):,}".replace(",", " ")
    return fnum(v)


def as_bool(x: Any) -> bool | None:
    """A CSV boolean (True/False, 1/0, true/false) or None when missing."""
    if x is None:
        return None
    if isinstance(x, bool):
        return x
    if isinstance(x, (int, float)):
        return None if isinstance(x, float) and math.isnan(x) else bool(x)
    try:
        if pd.isna(x):
            return None
    except (TypeError, ValueError):
        pass
    s = str(x).strip().lower()
    if s in ("true", "1", "yes"):
        return True
    if s in ("false", "0", "no"):
        return False
    return None


def fdate(text: Any) -> str:
    if not text:
        return DASH
    try:
        d = datetime.fromisoformat(str(text))
    except ValueError:
        return str(text)
    if d.tzinfo is not None:
        d = d.astimezone(timezone.utc)
        return d.strftime("%Y-%m-%d %H:%M:%S UTC")
    return d.strftime("%Y-%m-%d %H:%M:%S")


LAW = {law.name: law.label for law in LAWS}


FAMILY = {"paper": "paper", "l1": "L1 worst case", "tight": "tight"}


QUANTITY = {q: labels.label(q, unit=False) for q in ("theta", "theta_dot")}  # what the bounds are on


def signal_label(signal: Any, quantity: Any) -> str:
    """|θ|, |dθ/dt|, or for a lean reference |θ − θ_ref|, |dθ/dt − dθ_ref/dt|."""
    s = str(signal) if isinstance(signal, str) and signal.strip() else None
    if s is None or s in QUANTITY:
        return QUANTITY.get(s or str(quantity), str(quantity))
    t = s
    for a, b in (("theta_ref_dot", "dθ_ref/dt"), ("theta_dot", "dθ/dt"), ("theta_ref", "θ_ref"), ("theta", "θ"),
                 (" - ", " − ")):
        t = t.replace(a, b)
    return f"|{t}|"


SUPREMUM = {"a_posteriori": "a posteriori", "a_priori": "a priori"}


def _field_unit(f: Any) -> str:
    """The unit a scenario model's field records (empty for none or dimensionless)."""
    unit = field_unit(f)
    return "" if unit == "1" else _pretty_unit(unit)


def _unit_of(section: str, key: str) -> str:
    """The unit recorded in the scenario schema for a field of a section (empty when the
    section or the field is not one the schema has: a scenario of a newer engine)."""
    from ..scenario import Actuator, Controller, Measurement, Scooter

    models = {"Scooter": Scooter, "Measurement": Measurement, "Controller": Controller, "Actuator": Actuator}
    model = models.get(section)
    f = model.model_fields.get(key) if model is not None else None
    return "" if f is None else _field_unit(f)


def _pretty_unit(u: str) -> str:
    return u.replace("^2", "²").replace("^3", "³")


def _is_key(key: str) -> bool:
    """Whether ``key`` is a sampleable scenario key (scooter.mass, controllers.PD.kd, ...)."""
    from ..scenario import key_field

    try:
        key_field(key)
    except KeyError:  # key_field's answer for a key that is not one
        return False
    return True


def _key_unit(key: str) -> str:
    """Unit of a dotted scenario key (scooter.mass, controllers.PD.estimates.mass, ...)."""
    from ..scenario import key_field

    try:
        f, _, _ = key_field(key)
    except KeyError:
        return ""
    return _field_unit(f)


def split_unit(name: str) -> tuple[str, str]:
    """(name, unit as shown) of a CSV column whose name ends in its unit (see
    :func:`escooter_cli.units.split_unit`)."""
    base, unit = units.split_unit(name)
    return base, _pretty_unit(unit)


def input_label(name: str, controller: str | None = None) -> str:
    """A sampled input as a reader knows it: ``scooter.mass [kg]``, ``PDFLU estimate: mass [kg]``.

    Column names of runs.csv and sensitivity.csv are scenario keys, with the unit appended
    unless the key carries it already (``scooter.mass_kg`` but ``initial.roll_deg``).
    """
    unit = _key_unit(name)
    if unit or _is_key(name):
        base = name
    else:
        base, unit = split_unit(name)
    m = re.fullmatch(r"controllers\.([^.]+)\.(estimates|measurement|actuator)\.(.+)", base)
    if m:
        what = {"estimates": "estimate", "measurement": "measurement", "actuator": "actuator"}[m.group(2)]
        base = f"{m.group(1)} {what}: {m.group(3)}" if m.group(1) != controller else f"{what}: {m.group(3)}"
    else:
        m = re.fullmatch(r"controllers\.([^.]+)\.(.+)", base)
        if m:
            base = f"{m.group(1)}: {m.group(2)}" if m.group(1) != controller else m.group(2)
    return f"{base} [{unit}]" if unit else base


def _angle_unit(unit: str) -> tuple[float, str]:
    """Scale and displayed unit for a stored unit (angles in degrees, :func:`units.shown`)."""
    return units.shown(str(unit))


def metric_label(metric: str) -> tuple[str, float, str]:
    """(label, scale, unit) of a Monte Carlo metric; values are divided by scale."""
    base, unit = split_unit(metric)
    scale, unit = units.shown(unit)
    known = {
        "theta_max": labels.label("theta_max", " after the settle time", unit=False),
        "theta_max_time": f"time of {labels.label('theta_max', unit=False)}",
        "theta_dot_max": labels.label("theta_dot_max", " after the settle time", unit=False),
        "tau_peak": labels.label("tau_peak", unit=False),
        "tau_rms": labels.label("tau_rms", unit=False),
        "settle_time": "settle time",
        "k_eff": labels.label("k_eff", unit=False),
        "e_max": "max |θ − θ_ref| after the settle time",
        "e_max_time": "time of max |θ − θ_ref|",
        "e_dot_max": "max |dθ/dt − dθ_ref/dt| after the settle time",
        "lean_ref_max": "max lean reference θ_ref",
        "torque_limit_time": "time at the torque limit",
        "wheel_speed_max": "max wheel speed (relative to the frame)",
        "wheel_limit_time": "time at the wheel-speed limit",
    }
    if base in known:
        return known[base], scale, unit
    m = re.fullmatch(r"(theta|theta_dot)_(paper|l1|tight)_(post|prior)_(bound|ratio)", base)
    if m:
        q, fam, sup, what = m.groups()
        sup = "a posteriori" if sup == "post" else "a priori"
        if what == "bound":
            return f"{FAMILY[fam]} bound on {QUANTITY[q]} ({sup})", scale, unit
        return f"measured / {FAMILY[fam]} bound, {QUANTITY[q]} ({sup})", scale, unit or "-"
    return metric, scale, unit


def event_label(metric: str, note: Any) -> str:
    m = re.fullmatch(r"P\((.*)\)", str(metric))
    inner = m.group(1) if m else str(metric)
    if inner == "fallen":
        return "falls"
    m = re.fullmatch(r"(theta|theta_dot)_(paper|l1|tight)_(post|prior)_violated", inner)
    if m:
        q, fam, sup = m.groups()
        return f"{QUANTITY[q]} exceeds the {FAMILY[fam]} bound ({'a posteriori' if sup == 'post' else 'a priori'})"
    if isinstance(note, str) and note.strip():
        return note.strip()
    return inner


def _sentence_join(items: list[str]) -> str:
    items = [i for i in items if i]
    if len(items) <= 1:
        return "".join(items)
    return ", ".join(items[:-1]) + " and " + items[-1]
