"""The section of a sweep (a K_p x K_d gain map or one scalar key): the grid, the
recommendation, outcomes per grid point, the non-dominated points, sizing and warnings."""

from __future__ import annotations

import math

import pandas as pd

from .. import labels
from ..pareto import pareto_front
from .common import _controllers, _figure, _notes
from .document import Builder, Bullets, Inline, P, Strong, Table, Tag, cell
from .formatting import DASH, _float, _key_unit, as_bool, fdeg, fint, fnum, fpct
from .loading import Study
from .trust import NOT_COMPUTED


def _sweep_axis(st: Study) -> tuple[str, list[str]]:
    m = st.manifest
    axes = m.get("axes") if isinstance(m.get("axes"), dict) else {}
    kind = m.get("sweep_kind") or ("gains" if "gains" in str(m.get("mode")) else "param")
    return kind, list(axes)


def _fmt_values(vals: list, unit: str) -> str:
    vals = [v for v in vals if _float(v) is not None]
    if not vals:
        return DASH
    u = f" {unit}" if unit else ""
    if len(vals) <= 8:
        return "{" + ", ".join(fnum(v) for v in vals) + "}" + u
    return f"{len(vals)} values from {fnum(vals[0])} to {fnum(vals[-1])}{u}"


def sweep_description(st: Study) -> list:
    m = st.manifest
    t = st.tables["sweep.csv"]
    kind, axes = _sweep_axis(st)
    ax = m.get("axes") if isinstance(m.get("axes"), dict) else {}
    n_pts = t["point"].nunique()
    n_ctrl = t["controller"].nunique()
    runs = _float(m.get("runs")) or _float(t["runs"].iloc[0]) if "runs" in t.columns else _float(m.get("runs"))
    per = (f"{fint(runs)} sampled runs per point (the same runs at every point: common random numbers, seed "
           f"{m.get('seed')})" if runs and runs > 1 else "one deterministic run of the nominal scenario per point")
    if kind == "gains":
        kp = _fmt_values(ax.get("kp_Nm_rad", []), "N m/rad")
        kd = _fmt_values(ax.get("kd_Nms_rad", []), "N m s/rad")
        txt = (f"K_p × K_d gain map: K_p ∈ {kp}, K_d ∈ {kd}; {n_pts} grid points × {n_ctrl} controller"
               f"{'s' if n_ctrl != 1 else ''}, {per}.")
    else:
        key = m.get("key") or (axes[0] if axes else "?")
        unit = _key_unit(str(key))
        vals = ax.get(key, [])
        txt = (f"Sweep of {key} over {_fmt_values(vals, unit)}; {n_pts} values × {n_ctrl} controller"
               f"{'s' if n_ctrl != 1 else ''}, {per}.")
    return [P(txt)]


def _point_label(st: Study, r: pd.Series) -> str:
    kind, axes = _sweep_axis(st)
    if kind == "gains":
        return f"K_p = {fnum(r.get('kp_Nm_rad'))}, K_d = {fnum(r.get('kd_Nms_rad'))}"
    key = st.manifest.get("key") or (axes[0] if axes else None)
    if key and key in r.index:
        unit = _key_unit(str(key))
        return f"{key} = {fnum(r.get(key))}{' ' + unit if unit else ''}"
    return f"point {fint(r.get('point'))}"


def recommendation_table(st: Study) -> Table | None:
    rec = st.tables["recommended.csv"]
    if rec.empty:
        return None
    kind, axes = _sweep_axis(st)
    t = st.tables["sweep.csv"]
    rows = []
    for _, r in rec.iterrows():
        found = as_bool(r.get("found"))
        lim = []
        if _float(r.get("max_torque_Nm")) is not None and not math.isnan(_float(r.get("max_torque_Nm"))):
            lim.append(f"peak |τ| ≤ {fnum(r['max_torque_Nm'])} N m")
        if _float(r.get("max_roll_deg")) is not None and not math.isnan(_float(r.get("max_roll_deg"))):
            lim.append(f"max |θ| ≤ {fnum(r['max_roll_deg'])}°")
        if found:
            pt = _float(r.get("point"))
            src = t[(t["controller"] == r["controller"]) & (t["point"] == pt)] if pt is not None else t.iloc[0:0]
            if kind == "gains":
                what = f"K_p = {fnum(r.get('kp_Nm_rad'))} N m/rad, K_d = {fnum(r.get('kd_Nms_rad'))} N m s/rad"
            elif not src.empty:
                what = _point_label(st, src.iloc[0])
            else:
                what = f"point {fint(pt)}"
            rows.append([cell(Strong(str(r["controller"]))), cell("; ".join(lim) or "none (least peak torque)"),
                         cell(what, "ok"), cell(fnum(r.get("tau_peak_q95_Nm")), num=True),
                         cell(fnum(r.get("theta_max_q95_deg")), num=True), cell(str(r.get("reason", "")))])
        else:
            rows.append([cell(Strong(str(r["controller"]))), cell("; ".join(lim) or "none"),
                         cell("none found", "bad"), cell(DASH, "na"), cell(DASH, "na"),
                         cell(str(r.get("reason", "")))])
    return Table(["controller", "limits\n(95 % quantiles)", "recommended", labels.label("tau_peak", " q95", sep="\n"),
                  labels.label("theta_max", " q95", sep="\n"), "reason"], rows,
                 "Recommendation per controller: the stable, settling, fall-free grid point "
                 "meeting the limits with the least peak torque",
                 [["Quantiles are over the runs of a point (one run: its value)."]])


def _counts(g: pd.DataFrame, column: str) -> pd.Series:
    """A count column of sweep.csv (not_computed, step_inaccurate), 0 where the file has none."""
    if column not in g.columns:
        return pd.Series(0, index=g.index)
    return pd.to_numeric(g[column], errors="coerce").fillna(0)


def _no_result(g: pd.DataFrame) -> pd.Series:
    """Grid points none of whose runs was computed: their verdict says so (no fall rate, no peaks)."""
    words = g["verdict"].astype(str).str.startswith(NOT_COMPUTED) if "verdict" in g.columns else False
    runs = pd.to_numeric(g["runs"], errors="coerce") if "runs" in g.columns else pd.Series(1, index=g.index)
    return pd.Series(words, index=g.index) | ((_counts(g, "not_computed") >= runs) & (_counts(g, "not_computed") > 0))


def _trusted(g: pd.DataFrame) -> pd.Series:
    """Points whose every run was computed and trusted by the step check (as the recommendation asks)."""
    return (_counts(g, "not_computed") == 0) & (_counts(g, "step_inaccurate") == 0)


def sweep_verdict_table(st: Study) -> Table:
    t = st.tables["sweep.csv"]
    rows = []
    trust_cols = "not_computed" in t.columns or "step_inaccurate" in t.columns
    for n in dict.fromkeys(t["controller"]):
        g = t[t["controller"] == n]
        none = _no_result(g)
        stable = [as_bool(x) for x in g["upright_stable"]]
        n_uns = sum(1 for x, z in zip(stable, none) if x is False and not z)
        fall = pd.to_numeric(g["fall_rate"], errors="coerce").fillna(0)
        n_fall = int(((fall > 0) & pd.Series([x is not False for x in stable], index=g.index) & ~none).sum())
        settles = g["settles_in_run"].map(as_bool) if "settles_in_run" in g.columns else None
        n_nosettle = (int(sum(1 for x, z in zip(settles, none) if x is False and not z))
                      if settles is not None else 0)
        viol = []
        for fam in ("paper", "l1", "tight"):
            c = f"theta_{fam}_violation_rate"
            if c in g.columns:
                viol.append(int((pd.to_numeric(g[c], errors="coerce").fillna(0) > 0).sum()))
            else:
                viol.append(None)
        n_none = int(none.sum())
        ok = len(g) - n_uns - n_fall - n_nosettle - n_none
        partial = (_counts(g, "not_computed") > 0) & ~none
        part = int(partial.sum())
        flagged = int((_counts(g, "step_inaccurate") > 0).sum())
        extra = ([cell(str(n_none), "bad" if n_none else "", num=True),
                  cell(f"{part} ({fint(_counts(g, 'not_computed')[partial].sum())} runs)" if part else "0",
                       "bad" if part else "", num=True),
                  cell(str(flagged), "warn" if flagged else "", num=True)] if trust_cols else [])
        rows.append([cell(Strong(n)), cell(str(len(g)), num=True), cell(str(max(ok, 0)), "ok", num=True),
                     cell(str(n_fall), "bad" if n_fall else "", num=True),
                     cell(str(n_uns), "bad" if n_uns else "", num=True),
                     cell(str(n_nosettle), "warn" if n_nosettle else "", num=True)] + extra
                    + [cell(DASH if v is None else str(v), "bad" if v else "", num=True) for v in viol])
    heads = ["controller", "points", "stay up", "fall", "unstable\nupright", "do not settle\nin the run"]
    if trust_cols:
        heads += ["not computed\n(every run)", "some runs not\ncomputed", "step check:\ninaccurate"]
    heads += ["exceeding the\npaper bound on |θ|", "… the L1\nbound", "… the tight\nbound"]
    notes = []
    if trust_cols:
        notes.append(["Runs not computed (non-finite states) are numerical failures, not falls: a point's fall rate "
                      "and quantiles are over its computed runs, a point none of whose runs was computed has no "
                      "result and is counted apart; points with runs not computed or flagged by the step check "
                      "(bounds not judged) are never recommended."])
    return Table(heads, rows, "Grid points by outcome (unstable uprights in the linearised loop are not scored)", notes)


def pareto_table(st: Study, limit: int = 12) -> Table | None:
    t = st.tables["sweep.csv"]
    rows = []
    for n in dict.fromkeys(t["controller"]):
        g = t[(t["controller"] == n)]
        g = g[[as_bool(x) is True for x in g["upright_stable"]]]
        g = g[(pd.to_numeric(g["fall_rate"], errors="coerce").fillna(1) == 0) & ~_no_result(g)]
        # by increasing torque; a point lacking either value is never on the front
        front = [g.iloc[i] for i in pareto_front(g["tau_peak_q95_Nm"].to_numpy(float),
                                                 g["theta_max_q95_rad"].to_numpy(float))]
        for r in front[:limit]:
            trust = []
            if _counts(r.to_frame().T, "not_computed").iloc[0]:
                trust.append(f"{fint(r.get('not_computed'))} runs not computed")
            if _counts(r.to_frame().T, "step_inaccurate").iloc[0]:
                trust.append(f"{fint(r.get('step_inaccurate'))} runs step-inaccurate")
            rows.append([cell(Strong(n)), cell(_point_label(st, r)), cell(fnum(r["tau_peak_q95_Nm"]), num=True),
                         cell(fdeg(r["theta_max_q95_rad"]), num=True),
                         cell(fnum(r.get("ratio_measured_paper_q95"), 3), num=True),
                         cell(str(r.get("verdict", DASH)) + (f" ({'; '.join(trust)}: not recommended)" if trust
                                                              else ""), "warn" if trust else "")])
        if len(front) > limit:
            rows.append([cell(Strong(n)), cell(f"… and {len(front) - limit} more non-dominated points"), cell(""),
                         cell(""), cell(""), cell("")])
    if not rows:
        return None
    grid = (f"grid point\n({labels.label('kp')}, {labels.label('kd')})" if _sweep_axis(st)[0] == "gains"
            else "grid point")
    return Table(["controller", grid, labels.label("tau_peak", " q95", sep="\n"),
                  labels.label("theta_max", " q95", sep="\n"), "measured / paper\nbound, q95 [-]", "verdict"], rows,
                 "Non-dominated grid points (no other stable, fall-free point has both less "
                 "torque and less roll), by increasing torque")


def _runs_text(r: pd.Series) -> str:
    failed = _float(r.get("not_computed"))
    if failed is None or math.isnan(failed) or not failed:
        return fint(r.get("runs"))
    return f"{fint(r.get('runs'))} ({fint(failed)} not computed)"


def fall_rate_text(r) -> str:
    """A sizing row's fall rate with its 95 % Wilson interval: ``1.5 % [0.3 %, 4.3 %]``."""
    return f"{fpct(r.get('fall_rate'))} [{fpct(r.get('fall_rate_low'))}, {fpct(r.get('fall_rate_high'))}]"


def sizing_table(st: Study) -> Table | None:
    z = st.table("sizing.csv")
    if z is None or z.empty:
        return None
    rows = []
    for _, r in z.iterrows():
        key = str(r.get("key", st.manifest.get("key", "")))
        unit = _key_unit(key)
        u = f" {unit}" if unit else ""
        found = as_bool(r.get("found"))
        if found:
            shown = as_bool(r.get("demonstrated_95"))
            rows.append([cell(Strong(str(r["controller"]))), cell(f"P(fall) ≤ {fpct(r.get('max_fall_probability'))}"),
                         cell(f"{key} = {fnum(r.get('value'))}{u}", "ok" if shown else "warn"),
                         cell(fall_rate_text(r), num=True),
                         cell(_runs_text(r), "warn" if _float(r.get("not_computed")) else "", num=True),
                         cell(str(r.get("reason", ""))),
                         ])
        else:
            rows.append([cell(Strong(str(r["controller"]))), cell(f"P(fall) ≤ {fpct(r.get('max_fall_probability'))}"),
                         cell("none on the grid", "bad"), cell(DASH, "na"),
                         cell(_runs_text(r), "warn" if _float(r.get("not_computed")) else "", num=True),
                         cell(str(r.get("reason", "")))])
    return Table(["controller", "requirement", "smallest sufficient value", "P(fall) there\n[95 % interval]",
                  "runs", "reason"], rows, "Sizing: the smallest swept value from which on the fall probability stays "
                                           "within the requirement")


def _glance_sweep(st: Study) -> list[list[Inline]]:
    items: list[list[Inline]] = [sweep_description(st)[0].parts]
    t = st.tables["sweep.csv"]
    for n in dict.fromkeys(t["controller"]):
        g = t[t["controller"] == n]
        n_uns = sum(1 for x in g["upright_stable"] if as_bool(x) is False)
        if n_uns:
            items.append([Strong(n), f": {n_uns} of {len(g)} grid points have an unstable upright (not scored)."])
    rec = st.tables["recommended.csv"]
    kind, _ = _sweep_axis(st)
    for _, r in rec.iterrows():
        if as_bool(r.get("found")):
            if kind == "gains":
                what = f"K_p = {fnum(r.get('kp_Nm_rad'))} N m/rad, K_d = {fnum(r.get('kd_Nms_rad'))} N m s/rad"
            else:
                src = t[(t["controller"] == r["controller"]) & (t["point"] == _float(r.get("point")))]
                what = _point_label(st, src.iloc[0]) if not src.empty else f"point {fint(r.get('point'))}"
            items.append([Strong(str(r["controller"])), f": recommended {what} (peak |τ| q95 "
                                                        f"{fnum(r.get('tau_peak_q95_Nm'))} N m, max |θ| q95 "
                                                        f"{fnum(r.get('theta_max_q95_deg'))}°)."])
        else:
            items.append([Strong(str(r["controller"])), f": no recommendation; {r.get('reason', '')}."])
    return items


def sweep_warnings(st: Study) -> list:
    t = st.tables["sweep.csv"]
    items: list[list[Inline]] = []
    for n in dict.fromkeys(t["controller"]):
        g = t[t["controller"] == n]
        label = (lambda r: _point_label(st, r))
        none = g[_no_result(g)]
        if not none.empty:
            items.append([Tag(n, "bad"), f": {len(none)} of {len(g)} grid points have no result, every run not "
                                         f"computed (non-finite states, a numerical failure): "
                                         + "; ".join(label(r) for _, r in none.head(8).iterrows())
                                         + (" …" if len(none) > 8 else "") + "."])
        some = g[(_counts(g, "not_computed") > 0) & ~_no_result(g)]
        if not some.empty:
            items.append([Tag(n, "bad"), f": runs not computed at {len(some)} grid point(s), excluded from their "
                                         f"statistics: "
                                         + "; ".join(f"{label(r)} ({fint(r['not_computed'])} of {fint(r.get('runs'))})"
                                                     for _, r in some.head(8).iterrows())
                                         + (" …" if len(some) > 8 else "") + "."])
        flagged = g[_counts(g, "step_inaccurate") > 0]
        if not flagged.empty:
            items.append([Tag(n, "warn"), f": the step check flags runs at {len(flagged)} grid point(s) as "
                                          f"inaccurate (|λh| ≥ 1; bounds not judged, not recommended): "
                                          + "; ".join(f"{label(r)} ({fint(r['step_inaccurate'])} of "
                                                      f"{fint(r.get('runs'))})" for _, r in flagged.head(8).iterrows())
                                          + (" …" if len(flagged) > 8 else "") + "."])
        uns = g[[as_bool(x) is False for x in g["upright_stable"]]]
        if not uns.empty:
            def why(r):
                rho = _float(r.get("discrete_spectral_radius"))
                return label(r) + (f" (sampled loop: spectral radius {fnum(rho, 4)})"
                                   if rho is not None and not math.isnan(rho) else "")
            items.append([Tag(n, "bad"), f": {len(uns)} of {len(g)} grid points have an unstable upright in the "
                                         f"linearised loop (not scored): "
                                         + "; ".join(why(r) for _, r in uns.head(8).iterrows())
                                         + (" …" if len(uns) > 8 else "") + "."])
        stable = g[pd.Series([as_bool(x) is not False for x in g["upright_stable"]], index=g.index) & ~_no_result(g)]
        falls = stable[pd.to_numeric(stable["fall_rate"], errors="coerce").fillna(0) > 0]
        if not falls.empty:
            items.append([Tag(n, "bad"), f": falls at {len(falls)} stable grid point(s): "
                                         + "; ".join(f"{label(r)} (fall rate {fpct(r['fall_rate'])})"
                                                     for _, r in falls.head(8).iterrows())
                                         + (" …" if len(falls) > 8 else "") + "."])
        if "settles_in_run" in g.columns:
            slow = stable[[as_bool(x) is False for x in stable["settles_in_run"]]]
            if not slow.empty:
                items.append([Tag(n, "warn"), f": {len(slow)} grid point(s) do not settle within the run (the "
                                              f"automatic settle time reaches the duration; not recommended): "
                                              + "; ".join(label(r) for _, r in slow.head(8).iterrows()) + "."])
    if not items:
        return [P("No warnings: every grid point has a stable upright, settles within the run and stays up.",
                  cls="ok")]
    return [Bullets(items)]


def sweep_section(st: Study, idx: int, b: Builder) -> None:
    a = f"s{idx}"
    kind, _ = _sweep_axis(st)
    b.heading(3, "Sweep", f"{a}-sweep")
    b.add(*sweep_description(st))
    b.add(*_notes(st, "sweep_notes.txt"))
    rt = recommendation_table(st)
    if rt is not None:
        b.add(rt)
    b.add(sweep_verdict_table(st))
    pt = pareto_table(st)
    if pt is not None:
        b.add(pt)
    zt = sizing_table(st)
    if zt is not None:
        b.add(zt)
    runs = _float(st.manifest.get("runs"))
    per = f"{fint(runs)} runs per point" if runs and runs > 1 else "one deterministic run per point"
    for n in _controllers(st):
        name = f"sweep_{n}.png"
        if kind == "gains":
            cap = (f"{n}: K_p × K_d maps ({per}) of the measured max |θ| (95 % quantile) [deg], the paper's "
                   "Theorem 1 bound [deg], the tight bound [deg], the ratio measured / paper bound [-] (contour "
                   "at 1), peak |τ| (95 % quantile) [N m] and the share of runs exceeding the paper's bound [-]. "
                   "Hatched cells: upright unstable in the linearised loop (not scored); star: the scenario's own "
                   "gains.")
        else:
            cap = (f"{n}: against the swept value ({per}): max |θ| measured and the three bounds [deg]; peak and RMS "
                   "torque [N m]; fall rate with its 95 % Wilson interval [-]; share of runs exceeding each bound on "
                   "|θ| [-]. Grey: upright unstable.")
        f = _figure(st, idx, name, cap, f"sweep map {n}")
        if f is not None:
            b.add(f)
    f = _figure(st, idx, "pareto.png", "Roll against torque over the sweep: 95 % quantile of max |θ| after the "
                                       "settle time [deg] against the 95 % quantile of peak |τ| [N m] for the "
                                       "stable, fall-free points of each controller; the non-dominated points are "
                                       "joined and labelled " + ("K_p/K_d." if kind == "gains" else
                                                                 "with the swept value."), "Pareto plot")
    if f is not None:
        b.add(f)
    b.heading(3, "Warnings", f"{a}-warnings")
    b.add(*sweep_warnings(st))
