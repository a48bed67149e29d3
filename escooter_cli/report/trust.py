"""Numerical trust as the study's files record it: runs not computed (the state became
non-finite: a numerical failure, not a fall) and steps the step check flags as
inaccurate (README, "Numerical trust: the step check"). Each study section starts with
what this module finds (its kind's ``*_headline`` function), before any number is read as a result."""

from __future__ import annotations

import math

import pandas as pd

from .document import Inline, Tag
from .formatting import _float, fint, fnum
from .loading import Study


# the words of the status and step_check columns (escooter_cli.simulation.STATUS_*; the
# engine is not imported for them)
OK, FELL, NOT_COMPUTED = "ok", "fell", "not computed"


def status_words(frame: pd.DataFrame) -> pd.Series:
    """The status column (ok, fell, not computed) as text; empty where the file has none."""
    if "status" not in frame.columns:
        return pd.Series("", index=frame.index, dtype=object)
    return frame["status"].map(lambda x: "" if x is None or (isinstance(x, float) and math.isnan(x))
                               else str(x).strip())


def not_computed(frame: pd.DataFrame) -> pd.Series:
    """Rows whose run was not computed (summary.csv, runs.csv)."""
    return status_words(frame) == NOT_COMPUTED


def step_flagged(frame: pd.DataFrame) -> pd.Series:
    """Rows the step check flags (step_check other than ok: inaccurate)."""
    if "step_check" not in frame.columns:
        return pd.Series(False, index=frame.index)
    return frame["step_check"].map(lambda x: isinstance(x, str) and x.strip() not in ("", OK))


def verdict_prefix(text: object) -> str:
    """'not computed' or 'not judged' when a bound's verdict says the run is no result, else ''."""
    low = str(text or "").strip().lower()
    for p in ("not computed", "not judged"):
        if low.startswith(p):
            return p
    return ""


def accurate_step(r: pd.Series, time_step: float | None) -> float | None:
    """The time step [s] from which on |λh| < 1: h / |λh| of the flagged mode."""
    lh = _float(r.get("step_lambda_h"))
    if time_step is None or lh is None or not math.isfinite(lh) or lh <= 0:
        return None
    return time_step / lh


def _per(counts: dict[str, int], of: dict[str, int] | None = None) -> str:
    return ", ".join(f"{n}: {k}" + (f" of {of[n]}" if of else "") for n, k in counts.items() if k)


def _time_step(st: Study) -> float | None:
    return _float((st.scenario or {}).get("time_step"))


def deterministic_headline(st: Study, nominal: bool) -> list[list[Inline]]:
    s = st.tables["summary.csv"]
    items: list[list[Inline]] = []
    what = " (nominal run)" if nominal else ""
    nc = s[not_computed(s)]
    if not nc.empty:
        who = "; ".join(f"{r['controller']} (non-finite at t = {fnum(r.get('nonfinite_time_s'))} s)"
                        for _, r in nc.iterrows())
        items.append([Tag(f"NOT COMPUTED{what}: {len(nc)} of {len(s)} controller{'s' if len(s) != 1 else ''}", "bad"),
                      f": {who}. The state became non-finite: a numerical failure, not a fall. None of "
                      f"{'its' if len(nc) == 1 else 'their'} numbers is a result and "
                      f"{'its' if len(nc) == 1 else 'their'} bounds are not computed."])
    fl = s[step_flagged(s)]
    if not fl.empty:
        h = _time_step(st)
        parts = []
        for _, r in fl.iterrows():
            need = accurate_step(r, h)
            parts.append(f"{r['controller']} (|λh| = {fnum(r.get('step_lambda_h'), 4)}"
                         + (f"; |λh| < 1 needs a time step ≤ {fnum(need, 3)} s" if need else "") + ")")
        items.append([Tag(f"STEP CHECK{what}: {len(fl)} of {len(s)} controller{'s' if len(s) != 1 else ''} "
                          f"flagged inaccurate", "warn"),
                      f": {'; '.join(parts)}. RK4 is stable at the time step {fnum(h)} s but not accurate for "
                      f"{'this' if len(fl) == 1 else 'these'} loop{'s' if len(fl) != 1 else ''}: "
                      "the run is made, its bounds are not judged."])
    return items


def montecarlo_headline(st: Study) -> list[list[Inline]]:
    r = st.tables["runs.csv"]
    items: list[list[Inline]] = []
    # every row is a run (also the AB_i rows of a Saltelli design): all count here
    n_runs = r.groupby("controller", sort=False).size().to_dict()
    nc = r[not_computed(r)].groupby("controller", sort=False).size().to_dict()
    if nc:
        total = sum(nc.values())
        items.append([Tag(f"NOT COMPUTED: {fint(total)} of {fint(len(r))} runs", "bad"),
                      f" ({_per(nc, n_runs)}): the state became non-finite, a numerical failure, not a fall. They "
                      "are excluded from P(fall), every other probability, every quantile and the sensitivity "
                      "ranking below, and counted apart from the falls."])
    fl = r[step_flagged(r)].groupby("controller", sort=False).size().to_dict()
    if fl:
        items.append([Tag(f"STEP CHECK: {fint(sum(fl.values()))} of {fint(len(r))} runs flagged inaccurate", "warn"),
                      f" ({_per(fl, n_runs)}): RK4 is stable at the time step {fnum(_time_step(st))} s but not "
                      "accurate for their loops (|λh| ≥ 1); their bounds are not judged (neither held nor "
                      "violated)."])
    return items + deterministic_headline(st, nominal=True)


def sweep_headline(st: Study) -> list[list[Inline]]:
    t = st.tables["sweep.csv"]
    items: list[list[Inline]] = []
    if "not_computed" in t.columns:
        k = pd.to_numeric(t["not_computed"], errors="coerce").fillna(0)
        runs = pd.to_numeric(t["runs"], errors="coerce").fillna(1) if "runs" in t.columns else pd.Series(1, t.index)
        if (k > 0).any():
            per = {n: int(k[t["controller"] == n].sum()) for n in dict.fromkeys(t["controller"])}
            whole = t[(k > 0) & (k >= runs)]
            items.append([Tag(f"NOT COMPUTED: {fint(k.sum())} of {fint(runs.sum())} runs", "bad"),
                          f" ({_per(per)}) became non-finite, numerical failures, not falls; fall rates, quantiles, "
                          "the recommendation and the sizing exclude them"
                          + (f"; at {len(whole)} grid point(s) every run failed: "
                             f"{', '.join(f'{r.controller} point {fint(r.point)}' for r in whole.head(6).itertuples())}"
                             f"{' …' if len(whole) > 6 else ''} (no result there)" if not whole.empty else "")
                          + "."])
    if "step_inaccurate" in t.columns:
        k = pd.to_numeric(t["step_inaccurate"], errors="coerce").fillna(0)
        if (k > 0).any():
            per = {n: int(((k > 0) & (t["controller"] == n)).sum()) for n in dict.fromkeys(t["controller"])}
            items.append([Tag(f"STEP CHECK: {int((k > 0).sum())} of {len(t)} grid points flagged inaccurate", "warn"),
                          f" ({_per(per)}): some of their runs have |λh| ≥ 1 at the time step "
                          f"{fnum(_time_step(st))} s; their bounds are not judged and they are never recommended."])
    return items


def flag(headline: list[list[Inline]]) -> list[Inline]:
    """A short mark for the list of studies at the top of the report, from what the top of a
    study's section says first (its kind's ``headline``: :data:`escooter_cli.report.build.KINDS`)."""
    out: list[Inline] = []
    for item in headline:
        head = item[0]
        if isinstance(head, Tag):
            word = "runs not computed" if head.text.startswith("NOT COMPUTED") else "steps flagged inaccurate"
            if not any(isinstance(x, Tag) and x.text == word for x in out):
                out += [" — " if not out else ", ", Tag(word, head.cls)]
    return out
