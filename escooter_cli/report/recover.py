"""The section of an ``escooter recover`` output: per controller the largest lean it recovers
from at rest and the largest push from upright, each as the bracket the bisection left
(recovered, did not), against what any controller under the torque limit could do; the
region figure and the notes of the study."""

from __future__ import annotations

import math

import pandas as pd

from .common import _figure, _notes
from .document import Builder, Cell, Inline, P, Strong, Table, Tag, cell
from .formatting import DASH, LAW, _float, as_bool, fnum
from .loading import Study


def _bracket(r: pd.Series, ok: str, bad: str, censored: str, unit: str, bound: float | None) -> Cell:
    lo, hi = _float(r.get(ok)), _float(r.get(bad))
    if as_bool(r.get(censored)):
        return cell(f"every value up to {fnum(bound)} {unit} (the bound of the search)", "ok")
    if lo is None or math.isnan(lo):
        return cell(DASH, "na")
    return cell(f"{fnum(lo, 4)} (not {fnum(hi, 4)}) {unit}", num=True)


def _limit(v) -> str:
    x = _float(v)
    return "no torque limit" if x is None or math.isinf(x) or math.isnan(x) else f"{fnum(x, 4)} deg"


def recover_table(st: Study) -> Table:
    s = st.tables["recover_summary.csv"]
    rows = []
    for _, r in s.iterrows():
        fall = _float(r.get("fall_angle_deg"))
        top = _float(r.get("max_rate_deg_s"))
        stable = as_bool(r.get("upright_stable"))
        name: list[Inline] = [Strong(str(r["controller"]))]
        law = LAW.get(r.get("law"), str(r.get("law", DASH))).split(" (")[0]
        head = [cell(name + [f" ({law})"]), cell(str(r.get("actuator", DASH)).replace("_", " ")),
                cell(fnum(r.get("torque_max_Nm")) if math.isfinite(_float(r.get("torque_max_Nm")) or math.inf)
                     else "none", num=True)]
        if stable is False:
            rows.append(head + [Cell([Tag("upright unstable", "bad"), ": no lean is recoverable"], "bad")]
                        + [cell(DASH, "na")] * 3 + [cell(_limit(r.get("lean_limit_nonlinear_deg")), num=True)])
            continue
        rows.append(head + [
            _bracket(r, "lean_ok_pos_deg", "lean_fail_pos_deg", "lean_censored_pos", "deg", fall),
            _bracket(r, "lean_ok_neg_deg", "lean_fail_neg_deg", "lean_censored_neg", "deg", fall),
            _bracket(r, "rate_ok_pos_deg_s", "rate_fail_pos_deg_s", "rate_censored_pos", "deg/s", top),
            _bracket(r, "rate_ok_neg_deg_s", "rate_fail_neg_deg_s", "rate_censored_neg", "deg/s", top),
            cell(_limit(r.get("lean_limit_nonlinear_deg")), num=True),
        ])
    res = _float(s["resolution_deg"].iloc[0]) if "resolution_deg" in s else None
    heads = ["controller", "actuator", "torque limit\n[N m]", "lean from rest,\nright (θ₀ > 0)",
             "lean from rest,\nleft (θ₀ < 0)", "push from upright,\nrightward (dθ/dt₀ > 0)",
             "push from upright,\nleftward (dθ/dt₀ < 0)", "no controller\nbeyond (from rest)"]
    return Table(heads, rows, "Largest recoverable initial states (recover_summary.csv): the largest run that "
                              "recovered and, in brackets, the nearest that did not",
                 [[f"Bisection brackets at most {fnum(res)} deg wide along each ray. A run recovers when it never "
                   "passes the fall angle and settles within the tolerance of upright (recover_notes.txt says how "
                   "long). No controller with |τ| ≤ τ_max recovers from rest beyond the saturated equilibrium, "
                   "G sin θ = τ_max; a momentum wheel's speed limit, a lag, sampling or delay can keep a controller "
                   "below it."]])


def recover_glance(st: Study) -> list[list[Inline]]:
    s = st.tables["recover_summary.csv"]
    m = st.manifest
    items: list[list[Inline]] = [[f"Bisection on {fnum(m.get('runs'))} runs in straight running, "
                                  f"{fnum(m.get('directions'))} rays in the (θ₀, dθ/dt₀) plane, {fnum(m.get('rounds'))} "
                                  f"rounds: how far each controller can be pushed and still recover."]]
    for _, r in s.iterrows():
        if as_bool(r.get("upright_stable")) is False:
            items.append([Strong(str(r["controller"])), ": ", Tag("upright unstable", "bad"), ", no lean recoverable."])
            continue
        if as_bool(r.get("lean_censored_pos")) and as_bool(r.get("lean_censored_neg")):
            lean = f"every lean up to the fall angle ({fnum(r.get('fall_angle_deg'))} deg)"
        else:
            lean = f"a lean of {fnum(r.get('largest_recoverable_lean_deg'), 4)} deg from rest"
        items.append([Strong(str(r["controller"])), f": recovers from {lean}; from upright, a roll rate of "
                                                    f"{fnum(r.get('largest_recoverable_rate_deg_s'), 4)} deg/s."])
    return items


def recover_section(st: Study, idx: int, b: Builder) -> None:
    a = f"s{idx}"
    b.heading(3, "Recoverable lean", f"{a}-recover")
    b.add(P("Each controller starts the scooter in straight running (no steering) from an initial roll angle θ₀ "
            "and roll rate dθ/dt₀ on rays from the upright at rest, under its torque and wheel-speed limits, lag, "
            "sampling and delay; the rays' boundaries are found by bisection, one batch of runs per round."))
    b.add(recover_table(st))
    f = _figure(st, idx, "recover.png", "The recoverable region of initial states (θ₀ [deg], dθ/dt₀ [deg/s]) per "
                                        "controller: green, the largest run on each ray that recovered; red dashed, "
                                        "the nearest that did not; dotted, the limit of any controller under the "
                                        "torque limit (the energy the full push-back torque absorbs before the "
                                        "saturated equilibrium); grey, the fall angle.", "recoverable region")
    if f is not None:
        b.add(f)
    b.add(*_notes(st, "recover_notes.txt"))
