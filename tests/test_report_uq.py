"""escooter report of Sobol indices (a Saltelli design) and rare-event probabilities
(subset simulation).

Two small real studies, written once for the module: the paper's Sobol study with 8 base
samples over 3 s (88 runs per controller), and PD on a steady circle with a normal mass,
two rare events (one resolved, one a fall that two levels of 100 runs cannot reach) for
one of its two controllers. Every expected value is read from the study's own tables.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pandas as pd
import pytest

from escooter_cli.errors import OutputError
from escooter_cli.report import build_report
from escooter_cli.report.formatting import fint, fnum

from .conftest import study_dict, write_yaml
from .test_report import _run
from .test_report_trust import _cells, _plain, _section


def _rare_scenario() -> dict:
    return {
        "title": "PD on a steady circle, rare events",
        "duration": 8.0, "time_step": 0.01,
        "initial": {"roll_deg": 0.0},
        "inputs": {"path": {"type": "circle", "radius": 10.0}, "speed": {"type": "constant", "speed": 4.0}},
        "analysis": {"settle_time": 6.0},
        "controllers": [{"name": "PD", "law": "pd", "kp": 300.0, "kd": 80.0},
                        {"name": "PDB", "law": "pd", "kp": 400.0, "kd": 80.0}],
        "uncertainty": {
            "runs": 16, "seed": 3, "reservoir": 2,
            "parameters": {"scooter.mass": {"distribution": "normal", "mean": 14.0, "std": 1.5}},
            "rare_events": {"runs_per_level": 100, "max_levels": 2, "controllers": ["PD"],
                            "events": [{"metric": "theta_max_deg", "above": 2.55}, {"metric": "fall"}]},
        },
    }


@pytest.fixture(scope="module")
def uq(tmp_path_factory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("uq_studies")
    sobol = study_dict("paper_sobol")
    sobol["duration"] = 3.0
    sobol["uncertainty"]["sobol_indices"] = {"base_runs": 8}
    sobol["uncertainty"]["reservoir"] = 4
    out = {"sobol": base / "sobol", "rare": base / "rare"}
    _run("simulate", write_yaml(base / "sobol.yaml", sobol), "--out", out["sobol"], "--workers", "1")
    _run("simulate", write_yaml(base / "rare.yaml", _rare_scenario()), "--out", out["rare"], "--workers", "1")
    return out


@pytest.fixture(scope="module")
def uq_report(uq, tmp_path_factory) -> str:
    out = tmp_path_factory.mktemp("uq_report") / "r.html"
    build_report([uq["sobol"], uq["rare"]], out)
    return out.read_text(encoding="utf-8")


# ----------------------------------------------------------------------------- Sobol indices


@pytest.mark.slow
def test_a_saltelli_study_is_reported_with_its_sobol_indices(uq, uq_report):
    from escooter_cli.report.formatting import input_label
    from escooter_cli.report.sobol import fixed

    s = pd.read_csv(uq["sobol"] / "sensitivity.csv")
    assert {"S1", "S1_low", "S1_high", "ST", "ST_low", "ST_high", "sobol_interval", "sobol_note"} <= set(s.columns)
    sec = _section(uq_report, 1)
    sob = sec[sec.index('id="s1-sobol"'):sec.index('id="s1-results"')]
    text = _plain(sob)
    labels = {"theta_max_rad": "max |θ|", "theta_dot_max_rad_s": "max |dθ/dt|", "tau_peak_Nm": "peak |τ|",
              "fallen": "fall indicator (1: fell)"}
    for n in ("PD", "PDFLU"):
        assert f"{n}: Sobol indices of each sampled input" in text
        table = sob[sob.index(f"{n}: Sobol indices"):]
        table = table[:table.index("</table>")]
        heads = [_plain(h).strip() for h in re.findall(r"<th>(.*?)</th>", table, re.S)]
        g = s[s["controller"] == n]
        assert len(heads) == 1 + g["output"].nunique()
        for _, r in g.iterrows():
            row = dict(zip(heads, _cells(table, input_label(r["input"], n))[0]))
            shown = next(v for k, v in row.items() if k.startswith(labels[r["output"]] + " S1"))
            if pd.isna(r["S1"]):
                assert shown == "not computed", (n, r["output"], r["input"], shown)
                continue
            for c in ("S1", "S1_low", "S1_high", "ST", "ST_low", "ST_high"):
                assert fixed(r[c]) in shown, (n, r["output"], r["input"], c, shown)
    # the notes: an output without variance, negative estimates shown as estimated
    notes = set(s["sobol_note"].dropna())
    assert any(x.startswith("not computed") for x in notes)
    assert any("estimated below 0" in x for x in notes)
    assert "no run fell, so the fall indicator has no variance to apportion" in text
    assert "S1 estimated below 0, shown as estimated, not clipped" in text
    neg = s[s["S1"] < 0].iloc[0]
    assert fixed(neg["S1"]).startswith("−") and fixed(neg["S1"]) in text
    assert 'alt="Sobol indices"' in sob


@pytest.mark.slow
def test_a_saltelli_study_says_its_design_in_the_glance_and_provenance(uq, uq_report):
    m = json.loads((uq["sobol"] / "manifest.json").read_text())
    assert m["plan"] == "saltelli" and m["sobol_base_runs"] == 8 and m["runs"] == 8 * (9 + 2)
    sec = _plain(_section(uq_report, 1))
    assert "88 Monte Carlo runs (Saltelli design" in sec and "the 16 computed rows of A and B" in sec
    prov = sec[sec.index("Provenance (as recorded"):]
    assert "Sobol base samples 8" in prov and "Saltelli design (matrices A, B and AB_i" in prov


@pytest.mark.slow
def test_the_worst_runs_of_a_saltelli_study_are_rows_of_a_and_b(uq, uq_report):
    r = pd.read_csv(uq["sobol"] / "runs.csv")
    sec = _section(uq_report, 1)
    worst = sec[sec.index("Worst runs"):sec.index('id="s1-sensitivity"')]
    assert "of matrices A and B (the independent rows of the Saltelli design)" in _plain(worst)
    for n in ("PD", "PDFLU"):
        table = worst[worst.index(f"{n}: the 5 computed runs"):]
        table = table[:table.index("</table>")]
        shown = [int(x) for x in re.findall(r'<tr><td class="num">(\d+)</td>', table)]
        g = r[r["controller"] == n].set_index("run")
        assert len(shown) == 5 and set(g.loc[shown, "sobol_matrix"]) <= {"A", "B"}
        ab = g[g["sobol_matrix"].isin(["A", "B"])]
        assert shown == list(ab.sort_values("theta_max_rad", ascending=False, kind="stable").index[:5])


def _edited(src: Path, tmp: Path, name: str) -> Path:
    return shutil.copytree(src, tmp / name)


@pytest.mark.slow
def test_the_rows_of_a_saltelli_design_are_checked(uq, tmp_path):
    # each base sample once in A, B and every AB_i: a row of AB_9 turned into a second A row
    d = _edited(uq["sobol"], tmp_path, "twice")
    r = pd.read_csv(d / "runs.csv")
    i = r.index[(r["controller"] == "PD") & (r["sobol_matrix"] == "AB_9")][0]
    r.loc[i, "sobol_matrix"] = "A"
    r.to_csv(d / "runs.csv", index=False)
    with pytest.raises(OutputError, match=r"runs\.csv: corrupt: the row of PD A \d+ appears twice"):
        build_report([d], tmp_path / "r.html")
    # the run count of the manifest against base samples x (inputs + 2)
    d = _edited(uq["sobol"], tmp_path, "base")
    m = json.loads((d / "manifest.json").read_text())
    m["sobol_base_runs"] = 16
    (d / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(OutputError, match=r"runs is 88, but a Saltelli design of 16 base samples and 9 sampled "
                                          r"inputs has 16 × \(9 \+ 2\) = 176 runs"):
        build_report([d], tmp_path / "r.html")
    # the Sobol columns a Saltelli design has
    d = _edited(uq["sobol"], tmp_path, "columns")
    s = pd.read_csv(d / "sensitivity.csv").drop(columns=["ST_high"])
    s.to_csv(d / "sensitivity.csv", index=False)
    with pytest.raises(OutputError, match=r"sensitivity\.csv: .*missing column\(s\) ST_high"):
        build_report([d], tmp_path / "r.html")
    # the four outputs of every input: the last rows (PDFLU's fall indicator) cut
    d = _edited(uq["sobol"], tmp_path, "cut")
    lines = (d / "sensitivity.csv").read_text().splitlines(keepends=True)
    (d / "sensitivity.csv").write_text("".join(lines[:-9]))
    with pytest.raises(OutputError, match=r"sensitivity\.csv: incomplete: PDFLU has 27 of its 36 rows"):
        build_report([d], tmp_path / "r.html")
    assert not (tmp_path / "r.html").exists()


# ----------------------------------------------------------------------------- rare events


@pytest.mark.slow
def test_rare_events_are_reported_with_probability_interval_runs_and_levels(uq, uq_report):
    ev = pd.read_csv(uq["rare"] / "rare_events.csv")
    lv = pd.read_csv(uq["rare"] / "rare_levels.csv")
    assert list(ev["controller"]) == ["PD", "PD"] and ev["resolved"].tolist() == [True, False]
    sec = _section(uq_report, 2)
    rare = sec[sec.index('id="s2-rare"'):sec.index('id="s2-results"')]
    table = rare[:rare.index("</table>")]
    heads = [_plain(h).strip() for h in re.findall(r"<th>(.*?)</th>", table, re.S)]
    rows = [dict(zip(heads, c)) for c in _cells(table, "PD")]
    assert len(rows) == 2
    ok, below = rows
    r = ev.iloc[0]
    assert ok["event"] == "max |θ| after the settle time > 2.55 deg"
    p = ok["probability [95 % interval]"]
    assert f"{fnum(r['probability'], 3)}" in p and f"[{fnum(r['ci_low'], 3)}, {fnum(r['ci_high'], 3)}]" in p
    assert ok["CoV [-]"].startswith(fnum(r["cov"], 2)) and ok["runs"] == fint(r["runs"])
    assert ok["levels"] == fint(r["levels"]) and ok["intermediate thresholds"] == f"{r['intermediate_thresholds']} deg"
    r = ev.iloc[1]
    assert below["event"] == "fall (|θ| passes 90 deg)"
    assert (f"not resolved below what {fint(r['runs'])} runs can resolve: P < {fnum(r['probability_below'], 3)}"
            == below["probability [95 % interval]"])
    # every level, and the figure
    levels = rare[rare.index("Levels of the subset simulations (rare_levels.csv)"):]
    assert len(_cells(levels, "PD")) == len(lv) == int(ev["levels"].sum())
    assert 'alt="rare events"' in rare
    glance = _plain(re.search(r'<ul class="glance">(.*?)</ul>', sec, re.S).group(1))
    assert "Rare events (subset simulation): PD, max |θ| after the settle time > 2.55 deg: P = " in glance
    assert f"PD, fall (|θ| passes 90 deg): P < {fnum(ev.iloc[1]['probability_below'], 3)} (not resolved" in glance
    m = json.loads((uq["rare"] / "manifest.json").read_text())
    prov = _plain(sec[sec.index("Provenance (as recorded"):])
    assert f"rare-event runs (subset simulation) {fint(m['rare_event_runs'])}" in prov


@pytest.mark.slow
@pytest.mark.parametrize("change, words", [
    ("drop a level", r"rare_levels\.csv: incomplete: PD has 3 of its 4 rows"),
    ("runs", r"rare_events\.csv: incomplete or corrupt: its runs add up to 381, manifest\.json records "
             r"rare_event_runs 380"),
    ("another controller", r"rare_events\.csv: corrupt: a row of PDB has fall, not one of the 2 event"),
    ("no levels", r"rare_levels\.csv: missing \(the scenario asks for rare events"),
])
def test_the_rows_of_the_rare_event_tables_are_checked(uq, tmp_path, change, words):
    d = _edited(uq["rare"], tmp_path, "edited")
    ev = pd.read_csv(d / "rare_events.csv")
    if change == "drop a level":
        lines = (d / "rare_levels.csv").read_text().splitlines(keepends=True)
        (d / "rare_levels.csv").write_text("".join(lines[:-1]))
    elif change == "runs":
        ev.loc[0, "runs"] += 1
        ev.to_csv(d / "rare_events.csv", index=False)
    elif change == "another controller":
        extra = ev.iloc[[1]].assign(controller="PDB")
        pd.concat([ev, extra]).to_csv(d / "rare_events.csv", index=False)
    else:
        (d / "rare_levels.csv").unlink()
        m = json.loads((d / "manifest.json").read_text())
        m["files"] = [f for f in m["files"] if f != "rare_levels.csv"]
        (d / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(OutputError, match=words):
        build_report([d], tmp_path / "r.html")
    assert not (tmp_path / "r.html").exists()


def wrong_type_outcomes(d: Path, out: Path) -> dict[str, int]:
    """Each manifest entry and each scenario section of the study ``d`` replaced by a value of
    another type (or removed), one at a time: the report is built, or refused with a one-line
    OutputError; nothing else escapes. Returns how often each happened."""
    import yaml

    outcomes = {"built": 0, "refused": 0}
    for name, load, dump in (("manifest.json", json.loads, json.dumps),
                             ("scenario.resolved.yaml", yaml.safe_load, yaml.safe_dump)):
        original = (d / name).read_text()
        data = load(original)
        for key in data:
            for v in ("x", [], "__removed__"):
                changed = {k: x for k, x in data.items() if k != key or v != "__removed__"}
                if v != "__removed__":
                    changed[key] = v
                (d / name).write_text(dump(changed))
                try:
                    build_report([d], out, force=True)
                    outcomes["built"] += 1
                except OutputError as exc:
                    assert len(str(exc).splitlines()) == 1
                    outcomes["refused"] += 1
        (d / name).write_text(original)
    return outcomes


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["sobol", "rare"])
def test_wrong_types_in_a_sobol_or_rare_event_study_are_reported_or_refused(uq, tmp_path, kind):
    d = _edited(uq[kind], tmp_path, kind)
    outcomes = wrong_type_outcomes(d, tmp_path / "r.html")
    assert outcomes["built"] > 0 and outcomes["refused"] > 0, outcomes
