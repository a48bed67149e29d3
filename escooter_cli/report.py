"""Study reports (HTML and Markdown). Being written."""

from __future__ import annotations

from pathlib import Path

from .errors import OutputError


def build_report(dirs: list[Path], out: Path, force: bool = False) -> list[Path]:
    raise OutputError("report: not implemented yet")
