"""Sobol indices of a Monte Carlo study with ``uncertainty.sobol_indices`` (a Saltelli
design): per controller, each sampled input's first-order (S1) and total (ST) index for
each output, with their bootstrap intervals and the study's notes (outputs that do not
vary, negative estimates shown as estimated)."""

from __future__ import annotations

import math
import re

import pandas as pd

from .common import _figure
from .document import Br, Builder, Cell, Inline, P, Strong, Table, cell
from .formatting import DASH, _float, fint, input_label, metric_label
from .loading import Study


#: the outputs of escooter_cli.sobol.OUTPUTS, in its order, as the report names them
OUTPUT_WORDS = {"fallen": "fall indicator (1: fell)"}


HIGHLIGHT = 0.1  # an index from which on an input counts as a driver of the output


def has_sobol(st: Study) -> bool:
    return "S1" in st.tables["sensitivity.csv"].columns


def output_label(output: str) -> str:
    if output in OUTPUT_WORDS:
        return OUTPUT_WORDS[output]
    return metric_label(output)[0].replace(" after the settle time", "")


def fixed(x, digits: int = 3) -> str:
    """An index in fixed point (indices are shares of a variance: 0 to about 1); a negative
    estimate keeps its sign, also when it rounds to zero."""
    v = _float(x)
    if v is None or math.isnan(v):
        return DASH
    t = f"{v:.{digits}f}"
    if v < 0 and not t.startswith("-"):
        t = "-" + t
    return t.replace("-", "−")


def _generic(note: str) -> str:
    """A note without the estimate it quotes (the cell shows it): 'S1 estimated below 0
    (-0.0255), shown as ...' -> 'S1 estimated below 0, shown as ...'."""
    return re.sub(r"^((?:S1|ST) estimated below 0) \([^)]*\)", r"\1", note.strip())


def _marker(k: int) -> str:
    return "abcdefghijklmnopqrstuvwxyz"[k] if k < 26 else str(k + 1)


def sobol_tables(st: Study) -> list:
    s = st.tables["sensitivity.csv"]
    if not has_sobol(st):
        return []
    from ..sobol import OUTPUTS

    out: list = []
    for n in dict.fromkeys(s["controller"]):
        g = s[s["controller"] == n]
        outputs = [o for o in OUTPUTS if o in set(g["output"])] + [o for o in dict.fromkeys(g["output"])
                                                                  if o not in OUTPUTS]
        inputs = list(dict.fromkeys(g["input"]))
        heads = ["sampled input"] + [f"{output_label(o)}\nS1 · ST [95 % interval]" for o in outputs]
        markers: dict[str, str] = {}
        whole: dict[str, str] = {}  # output -> the note every one of its rows carries (no indices)
        for o in outputs:
            notes = {str(x) for x in g.loc[g["output"] == o, "sobol_note"] if isinstance(x, str) and x.strip()}
            rows_o = g[g["output"] == o]
            if len(notes) == 1 and pd.to_numeric(rows_o["S1"], errors="coerce").isna().all():
                whole[o] = notes.pop()
        rows = []
        for inp in inputs:
            r: list[Cell] = [cell(input_label(inp, n))]
            for o in outputs:
                x = g[(g["output"] == o) & (g["input"] == inp)]
                if x.empty:
                    r.append(cell(DASH, "na"))
                    continue
                x = x.iloc[0]
                if o in whole:
                    r.append(cell(whole[o].split(":")[0], "na"))
                    continue
                note = x.get("sobol_note")
                mark = ""
                if isinstance(note, str) and note.strip():
                    key = _generic(note)
                    markers.setdefault(key, _marker(len(markers)))
                    mark = f" ({markers[key]})"
                s1, st_ = _float(x.get("S1")), _float(x.get("ST"))
                parts: list[Inline] = [f"S1 {fixed(s1)} [{fixed(x.get('S1_low'))}, {fixed(x.get('S1_high'))}]{mark}",
                                       Br(), f"ST {fixed(st_)} [{fixed(x.get('ST_low'))}, {fixed(x.get('ST_high'))}]"]
                big = any(v is not None and not math.isnan(v) and v >= HIGHLIGHT for v in (s1, st_))
                r.append(Cell(parts, "warn" if big else "", True))
            rows.append(r)
        interval = next((str(x) for x in g["sobol_interval"] if isinstance(x, str) and x.strip()), "")
        notes: list[list[Inline]] = [[
            "S1: the share of the output's variance the input explains alone (Saltelli et al. 2010); ST: its share "
            "with all its interactions (Jansen 1999). " + (f"Intervals: {interval}. " if interval else "")
            + f"S1 or ST ≥ {HIGHLIGHT:g} highlighted. Negative estimates are shown as estimated, never clipped."]]
        for o, note in whole.items():
            notes.append([Strong(output_label(o)), f": {note}."])
        for key, m in markers.items():
            notes.append([f"({m}) {key}."])
        out.append(Table(heads, rows, f"{n}: Sobol indices of each sampled input (first order S1, total ST)", notes))
    return out


def sobol_blocks(st: Study, idx: int, b: Builder) -> None:
    """The Sobol part of a Monte Carlo section (nothing without a Saltelli design)."""
    if not has_sobol(st):
        return
    m = st.manifest
    base = m.get("sobol_base_runs")
    b.heading(3, "Sobol indices", f"s{idx}-sobol")
    if base is not None:
        d = (_float(m.get("runs")) or 0) / base - 2 if m.get("runs") else None
        b.add(P(f"Saltelli design of {fint(base)} base samples: the matrices A and B and, for each of the "
                f"{fint(d)} sampled inputs, AB_i (A with input i taken from B), {fint(m.get('runs'))} runs per "
                f"controller. The indices use every row; the probabilities, quantiles and rank correlations above "
                f"use the {fint(2 * base)} independent rows of A and B."))
    b.add(*sobol_tables(st))
    f = _figure(st, idx, "mc_sobol.png", "Sobol indices per controller (rows) and output (columns): first-order S1 "
                                         "and total ST index [-] of each sampled input as bars with their 95 % "
                                         "bootstrap intervals; hatched: an estimate below 0, drawn as estimated; "
                                         "an output that does not vary (no run fell) has no indices.",
                "Sobol indices")
    if f is not None:
        b.add(f)
