"""Output directories: written whole into a temporary sibling, then renamed into place.

A study's directory is replaced in one step, so a failure (or Ctrl-C) leaves the previous
contents untouched and never a half-written CSV; stale files of an earlier run vanish with
it. Every directory carries ``manifest.json`` (format version, tool version, command,
scenario hash, seed, timings, files) that identifies it as ours and lets ``escooter
report`` read it without guessing.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import shutil
import sys
import time
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterator

from . import __version__
from .errors import OutputError

MANIFEST = "manifest.json"
FORMAT_VERSION = 1
TOOL = "escooter"


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 16), b""):
            h.update(chunk)
    return h.hexdigest()


def read_manifest(directory: str | Path) -> dict | None:
    """The manifest of an output directory, or None when there is none (or it is unreadable)."""
    p = Path(directory) / MANIFEST
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("tool") == TOOL else None


def check_output_dir(out: str | Path, force: bool) -> Path:
    """Refuse a directory we may not replace; return it as a Path.

    An absent or empty directory is fine. A non-empty one must hold an earlier escooter
    output (a manifest) and ``force`` must be given.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out}: exists and is not a directory")
    if out.is_dir() and any(out.iterdir()):
        if read_manifest(out) is None:
            raise OutputError(
                f"--out {out}: the directory is not empty and is not an earlier escooter output; "
                f"refusing to write into it (choose another directory)"
            )
        if not force:
            raise OutputError(f"--out {out}: holds an earlier escooter output; add --force to replace it")
    return out


def library_versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for name in ("numpy", "scipy", "pandas", "matplotlib", "numba", "pydantic", "typer", "pyyaml"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            pass
    return out


def temp_sibling(path: Path, tag: str) -> Path:
    """A hidden, unique sibling of path (".NAME.TAG-PID-NS") for writing before a rename."""
    return path.with_name(f".{path.name}.{tag}-{os.getpid()}-{time.monotonic_ns()}")


class OutputDir:
    """A directory being written; files go to a temporary sibling until :meth:`commit`."""

    def __init__(self, final: Path):
        self.final = final
        self.final.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = temp_sibling(final, "tmp")
        self.tmp.mkdir()
        self.files: list[str] = []

    def path(self, name: str) -> Path:
        self.files.append(name)
        return self.tmp / name

    def write_text(self, name: str, text: str) -> None:
        self.path(name).write_text(text, encoding="utf-8")

    def write_csv(self, name: str, frame) -> None:
        frame.to_csv(self.path(name), index=False, float_format="%.10g")

    def commit(self, manifest: dict[str, Any]) -> None:
        manifest = dict(manifest)
        manifest["files"] = sorted(set(self.files))
        (self.tmp / MANIFEST).write_text(json.dumps(manifest, indent=2, default=str) + "\n", encoding="utf-8")
        old = None
        if self.final.exists():
            old = temp_sibling(self.final, "old")
            os.replace(self.final, old)
        os.replace(self.tmp, self.final)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)

    def abort(self) -> None:
        shutil.rmtree(self.tmp, ignore_errors=True)


@contextmanager
def output_dir(out: str | Path, force: bool) -> Iterator[OutputDir]:
    """Context manager: yields an :class:`OutputDir`; aborts (removes the temporary) on error."""
    final = check_output_dir(out, force)
    od = OutputDir(final)
    try:
        yield od
    except BaseException:
        od.abort()
        raise


def base_manifest(kind: str, scenario_path: str | Path | None, started: float, **extra: Any) -> dict[str, Any]:
    m: dict[str, Any] = {
        "tool": TOOL,
        "format_version": FORMAT_VERSION,
        "kind": kind,
        "tool_version": __version__,
        "command": " ".join([Path(sys.argv[0]).name] + sys.argv[1:]),
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "wall_time_s": round(time.perf_counter() - started, 3),
        "versions": library_versions(),
        "platform": platform.platform(),
    }
    if scenario_path is not None:
        m["scenario_file"] = str(scenario_path)
        try:
            m["scenario_sha256"] = sha256_file(scenario_path)
        except OSError:
            pass
    m.update(extra)
    return m
