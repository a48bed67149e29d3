"""The one label table (escooter_cli.labels) against what the tables and the schema say."""

from __future__ import annotations

from escooter_cli import labels
from escooter_cli.scenario import Controller

# the column each quantity is written in, with the unit its name ends in
COLUMNS = {"theta_max": "theta_max_rad", "theta_dot_max": "theta_dot_max_rad_s", "tau_peak": "tau_peak_Nm",
           "tau_rms": "tau_rms_Nm", "kp": "kp_Nm_rad", "kd": "kd_Nms_rad", "k_eff": "k_eff_Nm_rad"}
# angles are shown in degrees, whatever the column holds
SHOWN = {"rad": "deg", "rad_s": "deg/s", "Nm": "N m", "Nm_rad": "N m/rad", "Nms_rad": "N m s/rad"}


def test_each_label_has_the_unit_of_its_column():
    for name, column in COLUMNS.items():
        assert column.startswith(name + "_")
        assert labels.QUANTITIES[name].unit == SHOWN[column[len(name) + 1:]], name


def test_the_gains_have_the_units_of_the_scenario_schema():
    for name in ("kp", "kd"):
        assert labels.QUANTITIES[name].unit == Controller.model_fields[name].json_schema_extra["unit"]


def test_figure_text_is_ascii_and_says_the_same():
    greek = {"θ": "theta", "τ": "tau"}
    for name, q in labels.QUANTITIES.items():
        assert q.plain.isascii(), name
        text = q.text.replace("dθ/dt", "theta_dot")
        for g, word in greek.items():
            text = text.replace(g, word)
        assert text == q.plain, name


def test_a_label_joins_name_qualifier_and_unit():
    assert labels.label("theta_max") == "max |θ| [deg]"
    assert labels.label("tau_peak", ", 95 % quantile", plain=True) == "peak |tau|, 95 % quantile [N m]"
    assert labels.label("kd", sep="\n") == "K_d\n[N m s/rad]"
    assert labels.label("theta_dot", plain=True, unit=False) == "|theta_dot|"
