"""Provenance of a study as its manifest records it: command, versions, seed, hashes,
timings and files."""

from __future__ import annotations

import json

from .document import Code, Table, row
from .formatting import DASH, fdate, fint, fnum
from .loading import Study


KNOWN_MANIFEST = {"tool", "format_version", "kind", "mode", "tool_version", "command", "created_utc", "wall_time_s",
                  "versions", "platform", "scenario_file", "scenario_sha256", "runs", "seed", "plan", "workers",
                  "simulation_wall_time_s", "reservoir_runs", "sweep_kind", "key", "axes", "controllers", "files",
                  "certificate", "bounds", "grids", "designs"}  # the tuning's: shown in its section


def provenance_table(st: Study) -> Table:
    m = st.manifest
    rows = [row("output directory", Code(str(st.path.resolve())))]
    rows.append(row("command", Code(str(m.get("command", DASH)))))
    mode = {"deterministic": "simulate (deterministic)", "montecarlo": "simulate (Monte Carlo)"}.get(
        str(m.get("mode")), f"{m.get('kind')} ({m.get('mode')})" if m.get("mode") else str(m.get("kind")))
    rows.append(row("kind", mode))
    rows.append(row("created", fdate(m.get("created_utc"))))
    rows.append(row("escooter version", f"{m.get('tool_version', DASH)} (output format {m.get('format_version')})"))
    rows.append(row("scenario file", Code(str(m.get("scenario_file", DASH)))))
    rows.append(row("scenario SHA-256", Code(str(m.get("scenario_sha256", DASH)))))
    if st.kind == "deterministic":
        rows.append(row("seed / runs", "none: one deterministic run per controller"))
    else:
        seed = m.get("seed")
        rows.append(row("seed", DASH + " (no random sampling)" if seed is None else str(seed)))
        if "runs" in m:
            rows.append(row("runs" + (" per grid point" if st.kind == "sweep" else ""), fint(m.get("runs"))))
    if m.get("plan"):
        rows.append(row("sampling plan", str(m.get("plan"))))
    if "reservoir_runs" in m:
        rows.append(row("runs stored for the envelope figure", fint(m.get("reservoir_runs"))))
    if "workers" in m:
        rows.append(row("worker processes", fint(m.get("workers"))))
    wt = [f"{fnum(m.get('wall_time_s'), 3)} s in total"] if m.get("wall_time_s") is not None else []
    if m.get("simulation_wall_time_s") is not None:
        wt.append(f"{fnum(m.get('simulation_wall_time_s'), 3)} s simulating")
    if wt:
        rows.append(row("wall time", ", ".join(wt)))
    v = m.get("versions")
    if isinstance(v, dict) and v:
        rows.append(row("Python and libraries", ", ".join(f"{k} {val}" for k, val in v.items())))
    if m.get("platform"):
        rows.append(row("platform", str(m.get("platform"))))
    for k in m:
        if k not in KNOWN_MANIFEST:
            val = m[k]
            rows.append(row(k.replace("_", " "), json.dumps(val, default=str) if isinstance(val, (dict, list))
                            else str(val)))
    files = m.get("files") or []
    if files:
        rows.append(row("files", ", ".join(files)))
    for r in rows:
        for c in r:
            c.num = False
    return Table(["", "from manifest.json"], rows, "Provenance (as recorded in manifest.json when the directory was "
                                                   "written)")
