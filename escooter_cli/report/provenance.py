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
                  "sobol_base_runs", "rare_event_runs", "plant", "speeds", "weave_speed_m_s", "capsize_speed_m_s",
                  "directions", "resolution_deg", "tolerance_deg", "rounds",
                  "certificate", "bounds", "grids", "designs"}  # the tuning's: shown in its section


PLANS = {"random": "random", "latin_hypercube": "Latin hypercube", "sobol": "scrambled Sobol sequence",
         "saltelli": "Saltelli design (matrices A, B and AB_i: Sobol indices)"}


def provenance_table(st: Study) -> Table:
    m = st.manifest
    rows = [row("output directory", Code(str(st.path.resolve())))]
    rows.append(row("command", Code(str(m.get("command", DASH)))))
    mode = {"deterministic": "simulate (deterministic)", "montecarlo": "simulate (Monte Carlo)",
            "stability": "stability (free-steer eigenvalues)"}.get(
        str(m.get("mode")), f"{m.get('kind')} ({m.get('mode')})" if m.get("mode") else str(m.get("kind")))
    rows.append(row("kind", mode))
    rows.append(row("created", fdate(m.get("created_utc"))))
    rows.append(row("escooter version", f"{m.get('tool_version', DASH)} (output format {m.get('format_version')})"))
    rows.append(row("scenario file", Code(str(m.get("scenario_file", DASH)))))
    rows.append(row("scenario SHA-256", Code(str(m.get("scenario_sha256", DASH)))))
    if st.kind == "deterministic":
        rows.append(row("seed / runs", "none: one deterministic run per controller"))
    elif st.kind == "stability":
        rows.append(row("seed / runs", "none: eigenvalues of the linearised plant, nothing simulated"))
    else:
        seed = m.get("seed")
        rows.append(row("seed", DASH + " (no random sampling)" if seed is None else str(seed)))
        if "runs" in m:
            rows.append(row("runs" + (" per grid point" if st.kind == "sweep" else ""), fint(m.get("runs"))))
    if m.get("plan"):
        rows.append(row("sampling plan", PLANS.get(str(m.get("plan")), str(m.get("plan")))
                        + (f" ({m.get('plan')})" if str(m.get("plan")) in PLANS else "")))
    if "sobol_base_runs" in m:
        rows.append(row("Sobol base samples", f"{fint(m.get('sobol_base_runs'))} (runs = base samples × (sampled "
                                              f"inputs + 2))"))
    if "rare_event_runs" in m:
        rows.append(row("rare-event runs (subset simulation)", fint(m.get("rare_event_runs"))))
    if m.get("plant"):
        rows.append(row("plant", str(m.get("plant"))))
    if isinstance(m.get("speeds"), list) and m["speeds"]:
        v = m["speeds"]
        rows.append(row("speeds", f"{len(v)} from {fnum(min(v))} to {fnum(max(v))} m/s"))
    for k, words in (("weave_speed_m_s", "weave speed"), ("capsize_speed_m_s", "capsize speed")):
        if k in m:
            rows.append(row(words, f"{fnum(m.get(k), 8)} m/s" if fnum(m.get(k)) != DASH else
                        "none in the speed range"))
    if st.kind == "recover":
        rows.append(row("bisection", f"{fint(m.get('directions'))} rays, {fint(m.get('rounds'))} rounds, brackets at "
                                     f"most {fnum(m.get('resolution_deg'))} deg; settled within "
                                     f"{fnum(m.get('tolerance_deg'))} deg"))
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
