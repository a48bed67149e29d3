"""Shared fixtures. Studies are read from the installed package, as a user's wheel would."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from escooter_cli.cli import app

STUDIES = Path(str(resources.files("escooter_cli") / "studies"))


def study_path(name: str) -> Path:
    return STUDIES / f"{name}.yaml"


def study_dict(name: str) -> dict:
    return yaml.safe_load(study_path(name).read_text())


@pytest.fixture
def paper_dict():
    return study_dict("paper")


@pytest.fixture
def runner():
    return CliRunner()


@pytest.fixture
def cli(runner):
    """Invoke the CLI in-process; returns the click Result."""

    def invoke(*args):
        return runner.invoke(app, [str(a) for a in args], catch_exceptions=False)

    return invoke


def write_yaml(path: Path, data) -> Path:
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def assert_bounds_hold(res, label) -> None:
    """Every L1 and tight bound in ``res`` (the output of escooter_cli.bounds.evaluate) is
    available and holds on every run; ``label`` names the case in a failure."""
    from escooter_cli import bounds as bnd

    for q in bnd.QUANTITIES:
        for fam in ("l1", "tight"):
            for sup in bnd.SUPREMA:
                r = res[(q, fam, sup)]
                assert r["available"].all(), (label, q, fam, sup)
                assert not r["violated"].any(), (label, q, fam, sup)
