"""The command line as a user meets it: outputs, refusals, studies, version."""

from __future__ import annotations

import json
import subprocess
import sys

import pandas as pd
import pytest
import yaml

from escooter_cli import __version__
from escooter_cli.scenario import load_scenario

from .conftest import STUDIES, write_yaml


@pytest.fixture(scope="module")
def paper_out(tmp_path_factory):
    from typer.testing import CliRunner

    from escooter_cli.cli import app

    out = tmp_path_factory.mktemp("runs") / "paper"
    res = CliRunner().invoke(app, ["simulate", str(STUDIES / "paper.yaml"), "--out", str(out)],
                             catch_exceptions=False)
    assert res.exit_code == 0, res.output
    return out, res


@pytest.mark.slow
def test_simulate_writes_the_tables_figures_and_resolved_scenario(paper_out):
    out, res = paper_out
    for name in ("timeseries.csv", "summary.csv", "warnings.csv", "scenario.resolved.yaml", "manifest.json",
                 "inputs.png", "roll.png", "roll_rate.png", "torque.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    ts = pd.read_csv(out / "timeseries.csv")
    expected = ["time_s", "controller", "theta_rad", "theta_dot_rad_s", "tau_Nm", "delta_rad", "delta_dot_rad_s",
                "v_m_s", "v_dot_m_s2", "psi_dot_rad_s", "psi_ddot_rad_s2", "C_Nm", "U_Nm"]
    assert list(ts.columns[: len(expected)]) == expected
    assert set(ts["controller"]) == {"PD", "PDU", "PDFL", "PDFLU"}
    assert ts.notna().all().all()
    summary = pd.read_csv(out / "summary.csv")
    assert {"theta_max_rad", "theta_max_time_s", "theta_dot_max_rad_s", "tau_peak_Nm", "tau_rms_Nm",
            "damping_ratio", "upright_stable", "fallen", "pole_slow_re_1_s"} <= set(summary.columns)
    # the resolved scenario loads again to the same scenario
    assert load_scenario(out / "scenario.resolved.yaml") == load_scenario(STUDIES / "paper.yaml")
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["tool"] == "escooter" and manifest["kind"] == "simulate"
    assert set(manifest["files"]) >= {"timeseries.csv", "roll.png"}
    assert "PDU and PD have identical trajectories" in res.stdout
    assert "max |θ|" in res.stdout
    b = pd.read_csv(out / "bounds.csv")
    assert {"controller", "quantity", "family", "supremum", "ultimate_bound", "free_response", "bound", "measured",
            "ratio", "violated", "assumptions", "verdict"} <= set(b.columns)
    assert "every bound held for every controller" in res.stdout


@pytest.mark.slow
def test_violations_are_said_in_words(cli, tmp_path):
    res = cli("simulate", STUDIES / "bound_stress.yaml", "--out", tmp_path / "s")
    assert res.exit_code == 0
    assert "VIOLATED: LIGHT |theta_dot| exceeds the paper (Thm 1 / Lemma 1) bound" in res.stdout
    assert "VIOLATED: LIGHT |theta| exceeds the paper" in res.stdout
    b = pd.read_csv(tmp_path / "s" / "bounds.csv")
    light = b[(b.controller == "LIGHT") & (b.family != "paper")]
    assert not light["violated"].any()


@pytest.mark.slow
def test_existing_output_needs_force_and_stale_files_go(paper_out, cli, tmp_path):
    out = tmp_path / "o"
    assert cli("simulate", STUDIES / "steady_circle.yaml", "--out", out).exit_code == 0
    (out / "stale.csv").write_text("x\n")
    res = cli("simulate", STUDIES / "steady_circle.yaml", "--out", out)
    assert res.exit_code == 2 and "add --force" in res.stderr
    assert (out / "stale.csv").exists()
    res = cli("simulate", STUDIES / "steady_circle.yaml", "--out", out, "--force", "--format", "svg")
    assert res.exit_code == 0
    assert not (out / "stale.csv").exists() and (out / "roll.svg").exists() and (out / "roll.png").exists()
    assert not list(tmp_path.glob(".o.*"))


def test_foreign_directory_is_refused_even_with_force(cli, tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("precious")
    for extra in ([], ["--force"]):
        res = cli("simulate", STUDIES / "paper.yaml", "--out", out, *extra)
        assert res.exit_code == 2 and "not an earlier escooter output" in res.stderr
    assert [p.name for p in out.iterdir()] == ["thesis.tex"]


@pytest.mark.slow
def test_empty_existing_directory_is_used(cli, tmp_path):
    out = tmp_path / "empty"
    out.mkdir()
    assert cli("simulate", STUDIES / "lane_change_braking.yaml", "--out", out).exit_code == 0
    assert (out / "summary.csv").exists()


def test_validate_schema_version(cli, tmp_path):
    res = cli("validate", STUDIES / "paper.yaml")
    assert res.exit_code == 0 and "valid" in res.stdout and "PDFLU: pd_fl" in res.stdout
    res = cli("schema")
    assert res.exit_code == 0 and "`controllers[].kp`" in res.stdout
    res = cli("--version")
    assert res.exit_code == 0 and res.stdout.strip() == f"escooter {__version__}"


def test_studies_list_and_copy(cli, tmp_path):
    res = cli("studies", "list")
    assert res.exit_code == 0 and "paper" in res.stdout
    res = cli("studies", "copy", "paper", tmp_path)
    assert res.exit_code == 0
    assert (tmp_path / "paper.yaml").read_text() == (STUDIES / "paper.yaml").read_text()
    res = cli("studies", "copy", "paper", tmp_path)
    assert res.exit_code == 2 and "--force" in res.stderr
    res = cli("studies", "copy", "nosuch", tmp_path)
    assert res.exit_code == 2 and "no study named 'nosuch'" in res.stderr


@pytest.mark.slow
@pytest.mark.parametrize("study", sorted(p.stem for p in STUDIES.glob("*.yaml")))
def test_every_study_validates(study, cli):
    res = cli("validate", STUDIES / f"{study}.yaml")
    assert res.exit_code == 0, res.output


@pytest.mark.slow
def test_a_note_to_a_pipe_is_one_line_whatever_its_length(tmp_path):
    """Lines to a file or a pipe are not wrapped: a path longer than any terminal stays whole,
    on the line of its note (stderr) or of the files written (stdout); on a terminal rich
    wraps them to the width."""
    deep = tmp_path.joinpath(*(["a_folder_name_of_some_length"] * 6))
    deep.mkdir(parents=True)
    out = deep / "out"
    d = yaml.safe_load((STUDIES / "paper_montecarlo.yaml").read_text())
    d["duration"] = 2.0
    d["uncertainty"]["runs"] = 4
    study = write_yaml(tmp_path / "short.yaml", d)
    proc = subprocess.run([sys.executable, "-m", "escooter_cli.cli", "simulate", str(study), "--out", str(out),
                           "--workers", "1"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert len(f"note: writing {out}/") > 200
    assert f"note: writing {out}/" in proc.stderr.splitlines()
    last = proc.stdout.splitlines()[-1]
    assert f"; wrote {out}/ (runs.csv, " in last and last.endswith(", manifest.json)"), last


def test_a_finished_command_ends_without_the_interpreters_teardown(tmp_path):
    """Once a command is done (its outputs in place, its workers stopped) the process ends
    at once, its output flushed, with its exit code: the interpreter's teardown of the
    scientific stack (about a second after a study) is skipped, so an exit handler
    registered before the command does not run."""
    code = ("import atexit, sys; atexit.register(lambda: print('TEARDOWN', flush=True)); "
            "from escooter_cli.cli import main; sys.argv = ['escooter', *sys.argv[1:]]; main()")
    ok = subprocess.run([sys.executable, "-c", code, "--version"], capture_output=True, text=True)
    assert ok.returncode == 0 and ok.stdout.strip().startswith("escooter ") and "TEARDOWN" not in ok.stdout, ok
    bad = subprocess.run([sys.executable, "-c", code, "simulate", str(tmp_path / "missing.yaml")],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "TEARDOWN" not in bad.stdout, bad
    assert "missing.yaml" in bad.stderr and bad.stderr.strip().startswith("error:") and "Traceback" not in bad.stderr


@pytest.mark.slow
def test_real_process_exit_code_and_no_traceback(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text((STUDIES / "paper.yaml").read_text().replace("kd: 80.0", "kd: -1", 1))
    proc = subprocess.run([sys.executable, "-m", "escooter_cli.cli", "simulate", str(bad), "--out",
                           str(tmp_path / "o")], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr + proc.stdout
    assert "controllers.PD.kd: Input should be greater than 0, got -1" in proc.stderr
    assert not (tmp_path / "o").exists()
    proc = subprocess.run([sys.executable, "-m", "escooter_cli.cli", "simulate"], capture_output=True, text=True)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
