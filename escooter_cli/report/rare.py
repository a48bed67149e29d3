"""Rare-event probabilities of a Monte Carlo study with ``uncertainty.rare_events``
(subset simulation): per controller and event the probability, its coefficient of
variation and interval, the runs and levels used, and every level."""

from __future__ import annotations

import math
import re

import pandas as pd

from .common import _figure
from .document import Br, Builder, Cell, Details, Inline, P, Strong, Table, Tag, cell
from .formatting import DASH, _float, as_bool, fint, fnum, metric_label
from .loading import Study


METRIC_WORDS = {
    "theta_max_deg": ("max |θ| after the settle time", "deg"),
    "theta_dot_max_deg_s": ("max |dθ/dt| after the settle time", "deg/s"),
    "tau_peak_Nm": ("peak |τ|", "N m"),
}


def has_rare(st: Study) -> bool:
    return "rare_events.csv" in st.tables


def event_words(r: pd.Series) -> str:
    """The event as the report says it: 'fall (|θ| passes 30 deg)', 'peak |τ| > 15 N m'."""
    metric = str(r.get("metric", "") or r.get("event", ""))
    unit = str(r.get("threshold_unit", "") or "")
    unit = "" if unit in ("1", "nan") else unit
    thr = fnum(r.get("threshold"))
    if metric == "fall":
        return f"fall (|θ| passes {thr} {unit or 'deg'})"
    if metric in METRIC_WORDS:
        words, u = METRIC_WORDS[metric]
        return f"{words} > {thr} {unit or u}"
    if metric.endswith("_ratio"):
        return f"{metric_label(metric)[0]} > {thr}"
    return str(r.get("event", metric))


def quantity_words(text: object) -> str:
    """rare_levels.csv's quantity ('max |theta| over the run [deg]') with the report's symbols."""
    t = str(text or "")
    for a, b in (("theta_dot", "dθ/dt"), ("theta", "θ"), ("tau", "τ")):
        t = t.replace(a, b)
    return t


def _unit_of_levels(st: Study, controller: str, event: str) -> str:
    lv = st.tables["rare_levels.csv"]
    q = lv.loc[(lv["controller"] == controller) & (lv["event"].astype(str) == event), "quantity"] \
        if "quantity" in lv.columns else pd.Series([], dtype=object)
    m = re.search(r"\[([^\]]*)\]\s*$", str(q.iloc[0])) if not q.empty else None
    return "" if m is None or m.group(1) in ("-", "1") else m.group(1)


def _p(x) -> str:
    return fnum(x, 3)


def rare_table(st: Study) -> Table:
    ev = st.tables["rare_events.csv"]
    rows = []
    below = False
    for _, r in ev.iterrows():
        resolved = as_bool(r.get("resolved"))
        if resolved is False:
            below = True
            p_cell = Cell([Tag("not resolved", "warn"), Br(),
                           f"below what {fint(r.get('runs'))} runs can resolve:", Br(),
                           f"P < {_p(r.get('probability_below'))}"], "warn")
        else:
            p_cell = Cell([Strong(_p(r.get("probability"))), Br(),
                           f"[{_p(r.get('ci_low'))}, {_p(r.get('ci_high'))}]"], num=True)
        cov = [fnum(r.get("cov"), 2)]
        ab, jk = _float(r.get("cov_au_beck")), _float(r.get("cov_jackknife"))
        if ab is not None and not math.isnan(ab):
            cov += [Br(), f"Au–Beck {fnum(ab, 2)}"]
        if jk is not None and not math.isnan(jk):
            cov += [Br(), f"jackknife {fnum(jk, 2)}"]
        thresholds = str(r.get("intermediate_thresholds", "") or "")
        unit = _unit_of_levels(st, str(r["controller"]), str(r.get("event")))
        thresholds = (DASH if thresholds in ("", "nan") else
                      thresholds.replace("; ", ", ") + (f" {unit}" if unit else ""))
        rows.append([cell(Strong(str(r["controller"]))), cell(event_words(r)), p_cell,
                     Cell(cov, num=True) if resolved is not False else cell(DASH, "na"),
                     cell(fnum(r.get("effective_ancestors"), 3), num=True),
                     cell(fint(r.get("runs")), num=True), cell(fint(r.get("levels")), num=True),
                     cell(thresholds)])
    notes: list[list[Inline]] = [[
        "Subset simulation (Au and Beck 2001): the first level is plain Monte Carlo, each further level samples "
        "the inputs conditional on the level before by Markov chains; P is the product of the levels' conditional "
        "probabilities. CoV: the larger of Au and Beck's coefficient of variation and a jackknife over the "
        "first-level ancestors of the samples; the 95 % interval is log-normal with the t quantile for the "
        "effective number of ancestors of the last level. A run that falls exceeds every threshold (also one "
        "whose state stopped being finite)."]]
    if below:
        notes.append([Strong("not resolved"), ": no run of the last level reached the threshold (within the levels "
                                              "allowed, or the metric stops growing): the probability is below that "
                                              "of the last level, a result, not an error."])
    for _, r in ev.iterrows():
        note = r.get("note")
        if isinstance(note, str) and note.strip():
            notes.append([Strong(f"{r['controller']}, {r.get('event')}"), f": {note.strip()}."])
    return Table(["controller", "event", "probability\n[95 % interval]", "CoV [-]", "effective\nancestors", "runs",
                  "levels", "intermediate thresholds"], rows,
                 "Rare events by subset simulation: probability, coefficient of variation and 95 % interval", notes)


def levels_table(st: Study) -> Table:
    lv = st.tables["rare_levels.csv"]
    rows = []
    for _, r in lv.iterrows():
        final = as_bool(r.get("final"))
        acc = _float(r.get("acceptance"))
        rows.append([cell(Strong(str(r["controller"]))), cell(str(r.get("event"))), cell(fint(r.get("level")), num=True),
                     cell(quantity_words(r.get("quantity", DASH))),
                     cell(fnum(r.get("threshold"), 6) + (" (the event's threshold)" if final else ""),
                          "ok" if final else "", num=True),
                     cell(_p(r.get("conditional_probability")), num=True), cell(_p(r.get("probability")), num=True),
                     cell(fnum(r.get("cov_au_beck"), 2), num=True),
                     cell(DASH if acc is None or math.isnan(acc) else f"{fnum(100 * acc, 3)} %", num=True),
                     cell(fnum(r.get("effective_ancestors"), 3), num=True), cell(fint(r.get("runs_so_far")), num=True)])
    return Table(["controller", "event", "level", "quantity of the levels", "threshold", "conditional\nprobability",
                  "probability", "CoV\n(Au–Beck)", "acceptance\nof the chains", "effective\nancestors",
                  "runs so far"], rows, "Levels of the subset simulations (rare_levels.csv)",
                 [["Level 0 is plain Monte Carlo; each level's threshold is the value its top share of runs exceeds, "
                   "until a level reaches the event's threshold."]])


def glance(st: Study) -> list[list[Inline]]:
    if not has_rare(st):
        return []
    parts = []
    for _, r in st.tables["rare_events.csv"].iterrows():
        if as_bool(r.get("resolved")) is False:
            parts.append(f"{r['controller']}, {event_words(r)}: P < {_p(r.get('probability_below'))} (not resolved "
                         f"by {fint(r.get('runs'))} runs in {fint(r.get('levels'))} levels)")
        else:
            parts.append(f"{r['controller']}, {event_words(r)}: P = {_p(r.get('probability'))} "
                         f"[{_p(r.get('ci_low'))}, {_p(r.get('ci_high'))}], CoV {fnum(r.get('cov'), 2)}, from "
                         f"{fint(r.get('runs'))} runs in {fint(r.get('levels'))} levels")
    return [[Strong("Rare events"), " (subset simulation): " + "; ".join(parts) + "."]]


def rare_blocks(st: Study, idx: int, b: Builder) -> None:
    """The rare-event part of a Monte Carlo section (nothing without rare_events.csv)."""
    if not has_rare(st):
        return
    b.heading(3, "Rare events", f"s{idx}-rare")
    runs = st.manifest.get("rare_event_runs")
    if runs is not None:
        b.add(P(f"{fint(runs)} further runs, after the Monte Carlo runs, estimate the probabilities of the events of "
                f"uncertainty.rare_events by subset simulation."))
    b.add(rare_table(st))
    lv = levels_table(st)
    b.add(Details(f"Levels of the subset simulations ({len(lv.rows)} rows)", [lv]))
    f = _figure(st, idx, "rare_events.png", "Subset simulation per event: P(metric > level) [-] at each level's "
                                            "threshold on a log scale (the quantity of the levels on the x axis, "
                                            "with its unit), and the estimate with its 95 % interval at the event's "
                                            "threshold (dashed).", "rare events")
    if f is not None:
        b.add(f)
