"""escooter report of the plant: an `escooter stability` output (free-steer eigenvalues of a
whipple plant, weave and capsize speeds) and the plant of a scenario in the scenario text.

The stability output is the shipped benchmark bicycle at 21 speeds; its weave and capsize
speeds are checked against the published values (Meijaard, Papadopoulos, Ruina and Schwab
2007: 4.292382 and 6.024262 m/s), its eigenvalues against eigenvalues.csv.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from escooter_cli.errors import OutputError
from escooter_cli.report import build_report

from .conftest import study_dict, study_path, write_yaml
from .test_report import CHROMIUM, _chromium, _run, self_containment_problems
from .test_report_trust import _cells, _plain, _report, _section


@pytest.fixture(scope="module")
def plant(tmp_path_factory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("plant_studies")
    out = {"stab": base / "bicycle", "det": base / "det"}
    _run("stability", study_path("benchmark_bicycle"), "--speeds", "0:10:21", "--out", out["stab"])
    paper = study_dict("paper")
    paper.update(duration=2.0, controllers=paper["controllers"][:2])
    _run("simulate", write_yaml(base / "det.yaml", paper), "--out", out["det"])
    return out


@pytest.mark.slow
def test_a_stability_output_is_reported_not_refused(plant, tmp_path):
    m = json.loads((plant["stab"] / "manifest.json").read_text())
    assert m["kind"] == "stability"
    text = _report([plant["stab"]], tmp_path)
    sec = _plain(_section(text))
    assert "free-steer stability" in sec
    # the benchmark's published weave and capsize speeds, to the digits the command prints
    assert "Weave speed 4.2923825 m/s; capsize speed 6.0242620 m/s" in sec
    assert abs(m["weave_speed_m_s"] - 4.292382) < 1e-6 and abs(m["capsize_speed_m_s"] - 6.024262) < 1e-6
    assert "Self-stable from 4.2924 to 6.0243 m/s" in sec
    assert 'alt="eigenvalues"' in text and self_containment_problems(text) == []
    prov = sec[sec.index("Provenance (as recorded"):]
    assert "stability (free-steer eigenvalues)" in prov and "speeds 21 from 0 to 10 m/s" in prov


def _numbers(text: str) -> list[complex]:
    """The eigenvalues a cell lists: 'a ± bi' (a pair) or reals, separated by commas."""
    out = []
    for part in text.replace("−", "-").split(", "):
        m = re.fullmatch(r"(-?[\d.]+) ± ([\d.]+)i", part.strip())
        if m:
            re_, im = float(m.group(1)), float(m.group(2))
            out += [complex(re_, im), complex(re_, -im)]
        elif part.strip() != "—":
            out.append(complex(float(part), 0.0))
    return out


@pytest.mark.slow
def test_the_compact_eigenvalue_table_shows_the_eigenvalues_of_its_speeds(plant, tmp_path):
    e = pd.read_csv(plant["stab"] / "eigenvalues.csv")
    sec = _section(_report([plant["stab"]], tmp_path))
    table = sec[sec.index("Free-steer eigenvalues at"):]
    table = table[:table.index("</table>")]
    heads = [_plain(h).strip() for h in re.findall(r"<th>(.*?)</th>", table, re.S)]
    rows = [dict(zip(heads, c)) for c in _cells(table, "")]
    speeds = [float(r["speed v [m/s]"]) for r in rows]
    assert 5 <= len(rows) <= 8 and speeds[0] == 0 and speeds[-1] == 10
    assert 4.5 in speeds and 6.5 in speeds  # the first grid speeds past the weave and the capsize speed
    for r in rows:
        at = e[np.isclose(e["speed_m_s"], float(r["speed v [m/s]"]))]
        for mode in ("weave", "capsize", "caster"):
            key = (lambda z: (z.real, z.imag))
            want = sorted((complex(a, b) for a, b in zip(at.loc[at["mode"] == mode, "real_1_s"],
                                                         at.loc[at["mode"] == mode, "imag_rad_s"])), key=key)
            got = sorted(_numbers(r[f"{mode} [1/s]"]), key=key)
            assert len(got) == len(want), (r, mode)
            for g, w in zip(got, want):
                assert abs(g - w) <= 5e-4 * max(1.0, abs(w)), (mode, g, w)  # 4 significant digits
        stable = bool((at["real_1_s"] < 0).all())
        assert r["self-stable"] == ("yes" if stable else "no")
    # the self-stable range of the grid lies within the weave and capsize speeds
    yes = [s for s, r in zip(speeds, rows) if r["self-stable"] == "yes"]
    assert yes and all(4.2923825 < s < 6.0242620 for s in yes)


@pytest.mark.slow
@pytest.mark.parametrize("change, words", [
    ("cut", r"eigenvalues\.csv: incomplete: 3 of the 4 eigenvalues at 10 m/s"),
    ("speed", r"eigenvalues\.csv: corrupt: line 2 is at 0\.05 m/s, not one of the 21 speeds in manifest\.json"),
    ("weave", r"stability_summary\.csv: corrupt: weave_speed_m_s is 4\.3, manifest\.json records 4\.29238"),
    ("no capsize", r"stability_summary\.csv: incomplete: no row of capsize_speed_m_s"),
])
def test_the_rows_of_a_stability_output_are_checked(plant, tmp_path, change, words):
    d = shutil.copytree(plant["stab"], tmp_path / "edited")
    if change == "cut":
        lines = (d / "eigenvalues.csv").read_text().splitlines(keepends=True)
        (d / "eigenvalues.csv").write_text("".join(lines[:-1]))
    elif change == "speed":
        e = pd.read_csv(d / "eigenvalues.csv")
        e.loc[0, "speed_m_s"] = 0.05
        e.to_csv(d / "eigenvalues.csv", index=False)
    else:
        s = pd.read_csv(d / "stability_summary.csv")
        if change == "weave":
            s.loc[s["quantity"] == "weave_speed_m_s", "value"] = 4.3
        else:
            s = s[s["quantity"] != "capsize_speed_m_s"]
        s.to_csv(d / "stability_summary.csv", index=False)
    with pytest.raises(OutputError, match=words):
        build_report([d], tmp_path / "r.html")
    assert not (tmp_path / "r.html").exists()


@pytest.mark.slow
def test_the_plant_table_has_the_benchmark_parameters(plant, tmp_path):
    sc = yaml.safe_load((plant["stab"] / "scenario.resolved.yaml").read_text())["plant"]
    sec = _section(_report([plant["stab"]], tmp_path))
    scen = sec[sec.index('id="s1-scenario"'):sec.index('id="s1-stability"')]
    text = _plain(scen)
    assert "multibody Whipple–Carvallo model" in text and "wheelbase w = 1.02 m, trail c = 0.08 m" in text
    assert "steer-axis tilt λ = 18°" in text
    table = scen[scen.index("Plant parameters (whipple"):]
    heads = [_plain(h).strip() for h in re.findall(r"<th>(.*?)</th>", table[:table.index("</thead>")], re.S)]
    mass = dict(zip(heads, _cells(table, "mass")[0]))
    assert mass["rear frame B"] == "85" and mass["front assembly H"] == "4" and mass["rear wheel R"] == "2"
    ixz = dict(zip(heads, _cells(table, "I_xz")[0]))
    assert float(ixz["rear frame B"]) == sc["rear_frame"]["inertia"]["xz"]
    assert float(ixz["front assembly H"].replace("−", "-")) == sc["front_assembly"]["inertia"]["xz"]


def _with_plant(src: Path, tmp: Path, plant_section: dict) -> Path:
    d = shutil.copytree(src, tmp / f"with_{plant_section['type']}")
    p = d / "scenario.resolved.yaml"
    sc = yaml.safe_load(p.read_text())
    sc["plant"] = plant_section
    p.write_text(yaml.safe_dump(sc, sort_keys=False))
    return d


@pytest.mark.slow
def test_the_scenario_text_and_parameter_table_say_which_plant(plant, tmp_path):
    paper = _plain(_section(_report([plant["det"]], tmp_path, "paper.html")))
    assert "Plant (the truth integrated): the paper's one-body roll equation" in paper
    d = _with_plant(plant["det"], tmp_path, {"type": "karnopp", "pitch_inertia": 0.9, "yaw_inertia": 0.4})
    sec = _section(_report([d], tmp_path, "karnopp.html"))
    text = _plain(sec)
    assert "Karnopp's one-body roll equation" in text and "(I_yy − I_zz) ψ̇² sin θ cos θ" in text
    assert "pitch inertia I_yy = 0.9 kg m² and yaw inertia I_zz = 0.4 kg m²" in text
    params = sec[sec.index("Parameters (cf. the paper"):]
    assert _cells(params, "pitch inertia I_yy (plant: karnopp)")[0][1:4] == ["kg m²", "0.9", "—"]
    assert _cells(params, "yaw inertia I_zz (plant: karnopp)")[0][2] == "0.4"
    whipple = yaml.safe_load((plant["stab"] / "scenario.resolved.yaml").read_text())["plant"]
    d = _with_plant(plant["det"], tmp_path, whipple)
    text = _plain(_section(_report([d], tmp_path, "whipple.html")))
    assert "Plant parameters (whipple" in text and "one-body model the controllers' estimates default to" in text


@pytest.mark.slow
@pytest.mark.skipif(not CHROMIUM.exists(), reason="chromium not installed (the CI installs Debian's chromium)")
def test_a_stability_report_renders_with_its_figure(plant, tmp_path):
    out = tmp_path / "r.html"
    build_report([plant["stab"], plant["det"]], out)
    n_img = out.read_text(encoding="utf-8").count("<img ")
    res = _chromium("--virtual-time-budget=5000", "--run-all-compositor-stages-before-draw", "--dump-dom",
                    out.resolve().as_uri())
    body = re.search(r"<body([^>]*)>", res.stdout)
    assert body, res.stderr[-2000:]
    attrs = dict(re.findall(r'(data-[a-z-]+)="([^"]*)"', body.group(1)))
    assert attrs.get("data-report-ready") == "1" and int(attrs["data-images"]) == n_img >= 5
    assert int(attrs["data-images-loaded"]) == n_img


@pytest.mark.slow
def test_wrong_types_in_a_stability_output_are_reported_or_refused(plant, tmp_path):
    from .test_report_uq import wrong_type_outcomes

    d = shutil.copytree(plant["stab"], tmp_path / "stab")
    outcomes = wrong_type_outcomes(d, tmp_path / "r.html")
    assert outcomes["built"] > 0 and outcomes["refused"] > 0, outcomes
