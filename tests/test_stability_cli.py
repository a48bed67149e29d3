"""`escooter stability` and the plant key as a user meets them."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from escooter_cli import ScenarioError, scenario_from_dict

from .conftest import STUDIES, study_dict, write_yaml


def test_stability_writes_eigenvalues_summary_figure_and_manifest(cli, tmp_path):
    out = tmp_path / "stab"
    res = cli("stability", STUDIES / "benchmark_bicycle.yaml", "--speeds", "0:10:101", "--out", out)
    assert res.exit_code == 0, res.output
    assert "weave speed:   4.2923825 m/s" in res.stdout and "capsize speed: 6.0242620 m/s" in res.stdout
    eig = pd.read_csv(out / "eigenvalues.csv", keep_default_na=False)
    assert list(eig.columns) == ["speed_m_s", "mode", "real_1_s", "imag_rad_s", "stable"]
    assert len(eig) == 4 * 101 and set(eig["mode"]) == {"weave", "capsize", "caster"}
    at5 = eig[eig["speed_m_s"] == 5.0]
    assert at5["stable"].all() and sorted(at5["mode"]) == ["capsize", "caster", "weave", "weave"]
    summ = pd.read_csv(out / "stability_summary.csv").set_index("quantity")["value"]
    assert summ["weave_speed_m_s"] == pytest.approx(4.292382536, abs=1e-9)
    assert summ["capsize_speed_m_s"] == pytest.approx(6.024262015, abs=1e-9)
    man = json.loads((out / "manifest.json").read_text())
    assert man["kind"] == "stability" and "eigenvalues.png" in man["files"]
    assert (out / "eigenvalues.png").stat().st_size > 10_000
    # a second run needs --force, and replaces the output
    assert cli("stability", STUDIES / "benchmark_bicycle.yaml", "--out", out).exit_code == 2
    assert cli("stability", STUDIES / "benchmark_bicycle.yaml", "--out", out, "--force", "--speeds", "1,2").exit_code == 0
    assert len(pd.read_csv(out / "eigenvalues.csv")) == 8


@pytest.mark.parametrize("speeds, words", [("-1:2:4", "speeds must be >= 0"), ("abc", "--speeds: 'abc'")])
def test_stability_bad_speeds(cli, tmp_path, speeds, words):
    res = cli("stability", STUDIES / "benchmark_bicycle.yaml", "--speeds", speeds, "--out", tmp_path / "o")
    assert res.exit_code == 2 and words in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_stability_needs_a_whipple_plant(cli, tmp_path):
    res = cli("stability", STUDIES / "paper.yaml", "--out", tmp_path / "o")
    assert res.exit_code == 2 and "plant.type: stability needs a whipple plant" in res.stderr
    assert not (tmp_path / "o").exists()


def test_tune_refuses_the_plants_it_does_not_design_for(cli, tmp_path):
    data = study_dict("paper")
    data["plant"] = {"type": "karnopp", "pitch_inertia": 0.6, "yaw_inertia": 0.3}
    path = write_yaml(tmp_path / "s.yaml", data)
    res = cli("tune", path, "--roll-limit-deg", 5, "--epsilon", 0.1, "--confidence", 0.9, "--out", tmp_path / "o")
    assert res.exit_code == 2
    assert "plant.type: karnopp is not supported by `escooter tune` (supported: paper)" in res.stderr.replace("\n", " ")
    assert not (tmp_path / "o").exists()


def test_the_default_plant_is_the_papers_and_the_karnopp_moments_are_checked():
    sc = scenario_from_dict(study_dict("paper"))
    assert sc.plant.type == "paper"
    data = study_dict("paper")
    data["plant"] = {"type": "karnopp", "pitch_inertia": 0.1, "yaw_inertia": 1.0}
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(data)
    assert err.value.lines() == [
        "plant: scooter.roll_inertia with plant.pitch_inertia and plant.yaw_inertia: principal moments 0.1, 0.54, 1 "
        "kg m^2 break the triangle inequality (the largest, 1, exceeds the sum of the other two, 0.64)"]
    data["plant"] = {"type": "whipple", "trail": "x"}
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(data)
    assert err.value.lines() == ["plant.trail: Input should be a valid number, got 'x'"]


def test_the_whipple_plant_refuses_triangle_steering():
    """Its roll equation contains delta''; a triangle wave's rate jumps. Smooth profiles pass."""
    data = study_dict("benchmark_bicycle")
    data["inputs"] = {"steering": {"type": "triangle", "amplitude_deg": 3.0, "period": 2.0},
                      "speed": {"type": "constant", "speed": 5.0}}
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(data)
    assert len(err.value.lines()) == 1 and err.value.lines()[0].startswith("inputs.steering: a triangle wave")
    for smooth in ({"type": "sine", "amplitude_deg": 3.0}, {"type": "step", "angle_deg": 3.0}):
        data["inputs"]["steering"] = smooth
        assert scenario_from_dict(data).plant.type == "whipple"
