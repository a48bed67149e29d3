"""escooter report of an `escooter recover` output, and the margins in the results table."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from escooter_cli.errors import OutputError
from escooter_cli.report import build_report

from .conftest import write_yaml
from .test_report import _run, self_containment_problems
from .test_report_trust import _cells, _plain, _report, _section


def _scenario(controllers, **top):
    d = {"duration": 4.0, "inputs": {"path": {"type": "straight"}, "speed": {"type": "constant", "speed": 2.0}},
         "analysis": {"fall_angle_deg": 40.0, "settle_time": 1.0}, "controllers": controllers}
    d.update(top)
    return d


@pytest.fixture(scope="module")
def outputs(tmp_path_factory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("recover_studies")
    out = {"rec": base / "rec", "det": base / "det"}
    ctrls = [{"name": "SAT", "law": "pd", "kp": 300.0, "kd": 80.0,
              "actuator": {"type": "saturated", "torque_max": 20.0}},
             {"name": "PD", "law": "pd", "kp": 300.0, "kd": 80.0},
             {"name": "WEAK", "law": "pd", "kp": 30.0, "kd": 80.0}]
    _run("recover", write_yaml(base / "rec.yaml", _scenario(ctrls)), "--out", out["rec"], "--directions", "8",
         "--resolution-deg", "0.5", "--workers", "1")
    det = _scenario([ctrls[1], {"name": "S100", "law": "pd", "kp": 300.0, "kd": 80.0, "control_rate_hz": 100.0}])
    _run("simulate", write_yaml(base / "det.yaml", det), "--out", out["det"])
    return out


def test_a_recover_output_is_reported(outputs, tmp_path):
    m = json.loads((outputs["rec"] / "manifest.json").read_text())
    assert m["kind"] == "recover"
    text = _report([outputs["rec"]], tmp_path)
    sec = _section(text)
    plain = _plain(sec)
    assert "recoverable lean" in plain and 'alt="recoverable region"' in text
    assert self_containment_problems(text) == []
    s = pd.read_csv(outputs["rec"] / "recover_summary.csv").set_index("controller")
    row = _cells(sec, "SAT")[0]
    want = f"{s.loc['SAT', 'lean_ok_pos_deg']:.4g} (not {s.loc['SAT', 'lean_fail_pos_deg']:.4g}) deg"
    assert row[3] == want
    assert "25.36 deg" in row[-1]  # asin(20 N m / G): no controller recovers beyond it from rest
    assert "every value up to 40 deg" in _cells(sec, "PD")[0][3]
    assert "upright unstable" in _cells(sec, "WEAK")[0][3]
    prov = plain[plain.index("Provenance (as recorded"):]
    assert "bisection 8 rays" in prov


def test_a_recover_table_cut_short_is_refused(outputs, tmp_path):
    import shutil

    d = tmp_path / "cut"
    shutil.copytree(outputs["rec"], d)
    lines = (d / "recover.csv").read_text().splitlines(keepends=True)
    (d / "recover.csv").write_text("".join(lines[:-1]))
    with pytest.raises(OutputError, match="recover.csv: incomplete: WEAK has 7 of its 8 rows"):
        build_report([d], tmp_path / "r.html")


def test_the_results_table_shows_the_margins(outputs, tmp_path):
    s = pd.read_csv(outputs["det"] / "summary.csv").set_index("controller")
    sec = _section(_report([outputs["det"]], tmp_path))
    for name in ("PD", "S100"):
        cells = " ".join(_cells(sec, name)[0])
        assert f"phase {s.loc[name, 'phase_margin_deg']:.3g}° at {s.loc[name, 'crossover_rad_s']:.3g} rad/s" in cells
        assert f"delay {1e3 * s.loc[name, 'delay_margin_s']:.3g} ms" in cells
    assert "gain −" in " ".join(_cells(sec, "PD")[0]) and "to +∞ dB" in " ".join(_cells(sec, "PD")[0])
