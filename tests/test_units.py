"""The one table of unit conversions, and the scenario-to-engine rows that use it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from escooter_cli import units
from escooter_cli._fields import field_unit
from escooter_cli.engine import P
from escooter_cli.params import _KEY_COLUMNS, build_params, final_values, key_unit
from escooter_cli.scenario import key_field, sampleable_keys, scenario_from_dict
from escooter_cli.uncertainty import Dimension

from .conftest import study_dict


def test_conversion_factors():
    # a degree is pi/180 rad; 60 rpm is one revolution (2 pi rad) per second; 1 Hz is 2 pi rad/s
    assert units.internal("deg") == ("rad", np.deg2rad(1.0))
    assert units.internal("deg/s") == ("rad/s", np.deg2rad(1.0))
    unit, f = units.internal("rpm")
    assert unit == "rad/s" and 60.0 * f == pytest.approx(2.0 * math.pi, rel=1e-15)
    unit, f = units.internal("Hz")
    assert unit == "rad/s" and f == pytest.approx(2.0 * math.pi, rel=1e-15)
    for si in ("kg", "m", "s", "kg m^2", "N m", "N m/rad", "N m s/rad", "m/s", "1"):
        assert units.internal(si) == (si, 1.0)


@pytest.mark.parametrize("name, expected", [
    ("theta_max_rad", ("theta_max", "rad")), ("theta_dot_max_rad_s", ("theta_dot_max", "rad/s")),
    ("kp_Nm_rad", ("kp", "N m/rad")), ("kd_Nms_rad", ("kd", "N m s/rad")), ("M_kgm2", ("M", "kg m^2")),
    ("tau_peak_Nm", ("tau_peak", "N m")), ("speed_bias_m_s", ("speed_bias", "m/s")),
    ("fall_time_s", ("fall_time", "s")), ("initial.roll_rate_deg_s", ("initial.roll_rate", "deg/s")),
    ("wheel_speed_max_rpm", ("wheel_speed_max", "rpm")), ("controllers.PD.reference_bandwidth_hz",
                                                          ("controllers.PD.reference_bandwidth", "Hz")),
    ("fallen", ("fallen", "")), ("_s", ("_s", "")),
])
def test_split_unit(name, expected):
    assert units.split_unit(name) == expected


def test_every_sampleable_key_has_a_unit_the_tables_know():
    for key in sampleable_keys():
        unit = field_unit(key_field(key.replace("NAME", "PD"))[0])
        assert unit in units.SUFFIXES, (key, unit)


def test_every_sampled_key_carries_its_unit_in_its_column():
    # runs.csv and sensitivity.csv name a sampled input by its column: scooter.mass_kg, the
    # delay as controllers.PD.delay_s, a key that ends in its unit (initial.roll_deg) as it is
    for key in sampleable_keys():
        k = key.replace("NAME", "PD")
        field, name, rel = key_field(k)
        unit = field_unit(field)
        col = Dimension(k, name, rel, None, unit).column
        if unit == "1":
            assert col == k
        else:
            assert col.startswith(k) and units.split_unit(col)[1] == unit, (key, unit, col)
    assert units.column("controllers.PD.delay", "s") == "controllers.PD.delay_s"
    assert units.column("controllers.PD.reference_bandwidth_hz", "Hz") == "controllers.PD.reference_bandwidth_hz"
    assert units.column("scooter.roll_inertia", "kg m^2") == "scooter.roll_inertia_kgm2"


def _by_name(key: str, value: float) -> float:
    """The engine's value of a scenario value, from the unit its key's name says (a check of
    the unit its field records)."""
    if key.endswith(("_deg", "_deg_s")):
        return float(np.deg2rad(value))
    if key.endswith("_rpm"):
        return value * 2.0 * math.pi / 60.0
    if key.endswith("_hz"):
        return value * 2.0 * math.pi
    return value


@pytest.mark.parametrize("key", sorted(_KEY_COLUMNS))
def test_build_params_converts_each_key_and_final_values_reads_it_back(key):
    sc = scenario_from_dict(study_dict("momentum_wheel")).resolved()
    ctrl = sc.controllers[0]
    value = np.array([0.37, 2.5])
    rows = build_params(sc, ctrl, True, 2, values={key: value})
    col = rows[:, P[_KEY_COLUMNS[key]]]
    assert col == pytest.approx([_by_name(key, v) for v in value], rel=1e-15, abs=0), key_unit(key)
    assert final_values(sc, rows)[key] == pytest.approx(value, rel=1e-15, abs=0)


def test_angles_are_shown_in_degrees():
    # the factor divides a value kept in rad (rad/s) into degrees (deg/s), as numpy converts it
    for unit, to in (("rad", "deg"), ("rad/s", "deg/s")):
        factor, shown = units.shown(unit)
        assert shown == to
        assert 0.7 / factor == np.degrees(0.7)
    assert units.shown("N m") == (1.0, "N m")
    assert units.shown("m/s") == (1.0, "m/s")
