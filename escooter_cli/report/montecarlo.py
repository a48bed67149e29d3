"""The section of a Monte Carlo study: probabilities with Wilson intervals, quantiles of
the peaks, figures, the worst runs and the sensitivity ranking of the sampled inputs."""

from __future__ import annotations

import math
from typing import Iterable

import pandas as pd

from .. import labels
from .common import _controllers, _figure, _lean_controllers, _notes
from .document import Builder, Details, Inline, P, Strong, Table, cell
from .formatting import DASH, DEG, _float, as_bool, event_label, fdeg, fint, fnum, fpct, input_label, metric_label
from .loading import Study
from .rare import glance as rare_glance, rare_blocks
from .sobol import sobol_blocks
from .trust import FELL, NOT_COMPUTED, not_computed, status_words, step_flagged


def _mc(st: Study) -> pd.DataFrame:
    return st.tables["mc_summary.csv"]


def probability_tables(st: Study) -> list:
    """Falls and bound exceedances with Wilson intervals; a priori bounds folded away."""
    s = _mc(st)
    pr = s[s["kind"].astype(str) == "probability"]
    if pr.empty:
        return []
    names = list(dict.fromkeys(pr["controller"]))
    metrics = list(dict.fromkeys(pr["metric"]))
    heads = ["event"] + [f"{n}\nruns · probability [95 % interval]" for n in names]
    runs = _base_rows(st)
    per_ctrl = {n: runs[runs["controller"] == n] for n in names}
    failed = {n: int(not_computed(g).sum()) for n, g in per_ctrl.items()}
    judged = {n: int((~not_computed(g) & ~step_flagged(g)).sum()) for n, g in per_ctrl.items()}

    def make(ms: list[str], caption: str, notes: bool) -> Table:
        rows = []
        if notes and any(failed.values()):
            rows.append([cell([Strong("runs not computed"), " (non-finite state: a numerical failure, not a fall; "
                               "excluded from every row below)"])]
                        + [cell(f"{fint(failed[n])} of {fint(len(per_ctrl[n]))}", "bad" if failed[n] else "",
                                num=True) for n in names])
        for met in ms:
            g = pr[pr["metric"] == met]
            note = g["note"].iloc[0] if "note" in g.columns else None
            r = [cell(event_label(met, note))]
            for n in names:
                x = g[g["controller"] == n]
                if x.empty:
                    r.append(cell(DASH, "na"))
                    continue
                x = x.iloc[0]
                nn, k = _float(x.get("n")), _float(x.get("count"))
                if not nn:
                    bound_event = met != "P(fallen)" and met.endswith("_violated)")
                    if bound_event and not judged[n] and len(per_ctrl[n]) > failed[n]:
                        r.append(cell("n/a (not judged: the step check flags every computed run)", "warn"))
                    else:
                        r.append(cell("n/a (no run had this bound)", "na"))
                    continue
                p = _float(x.get("mean"))
                lo, hi = _float(x.get("ci_low")), _float(x.get("ci_high"))
                cls = "bad" if p and p > 0 else ""
                r.append(cell(f"{fint(k)} of {fint(nn)} · {fpct(p)} [{fpct(lo)}, {fpct(hi)}]", cls, num=True))
            rows.append(r)
        interval = str(pr["interval"].iloc[0]) if "interval" in pr.columns else "Wilson 95 %"
        nt = [[f"Intervals: {interval} score interval for a proportion (zero counts still give a positive upper "
               "limit). A posteriori: each run's bound with the disturbance supremum of that run; a priori: with "
               "|sin θ| ≤ 1."]] if notes else []
        if notes and any(failed.values()):
            nt.append(["Runs not computed are neither falls nor bound violations: each probability is over the "
                       "computed runs (its first number), and a fall is counted only where |θ| passed the fall "
                       "angle."])
        if notes and any(judged[n] < len(per_ctrl[n]) - failed[n] for n in names):
            nt.append(["Runs the step check flags (|λh| ≥ 1) have no bound verdict: the bound rows count the other "
                       "runs."])
        return Table(heads, rows, caption, nt)

    prior = [m for m in metrics if "_prior_" in m]
    main = [m for m in metrics if m not in prior]
    out: list = [make(main, "Probabilities over the runs: falls and each bound being exceeded (a posteriori "
                            "suprema)", True)]
    lean = _lean_controllers(st)
    if lean:
        out[0].notes.append([f"For {', '.join(lean)} (lean reference) the bounds are on θ − θ_ref and "
                             f"dθ/dt − dθ_ref/dt: read |θ| and |dθ/dt| in the bound rows as these."])
    if prior:
        t = make(prior, "Probabilities of exceeding the bounds with a priori suprema", False)
        out.append(Details(f"Bounds with a priori suprema exceeded ({len(prior)} rows)", [t]))
    return out


MAIN_METRICS = ("theta_max_rad", "theta_dot_max_rad_s", "e_max_rad", "e_dot_max_rad_s", "tau_peak_Nm", "tau_rms_Nm",
                "torque_limit_time_s", "wheel_speed_max_rpm", "wheel_limit_time_s")


def quantile_table(st: Study, metrics: Iterable[str] | None, caption: str, exclude: Iterable[str] = ()) -> Table | None:
    s = _mc(st)
    co = s[s["kind"].astype(str) == "continuous"]
    if metrics is not None:
        co = co[co["metric"].isin(list(metrics))]
    co = co[~co["metric"].isin(list(exclude))]
    if co.empty:
        return None
    heads = ["controller", "quantity", "unit", "mean\n[95 % interval]", "std", "5 %", "median", "95 %", "99 %", "runs"]
    rows = []
    order = list(dict.fromkeys(co["controller"]))
    for n in order:
        g = co[co["controller"] == n]
        if metrics is not None:
            g = g.set_index("metric").reindex([m for m in metrics if m in set(g["metric"])]).reset_index()
        for _, r in g.iterrows():
            lab, scale, unit = metric_label(str(r["metric"]))

            def v(c, sig=4):
                x = _float(r.get(c))
                return DASH if x is None or math.isnan(x) else fnum(x / scale, sig)

            rows.append([cell(Strong(n)), cell(lab), cell(unit or "-"),
                         cell(f"{v('mean')} [{v('ci_low')}, {v('ci_high')}]", num=True), cell(v("std", 3), num=True),
                         cell(v("q05"), num=True), cell(v("q50"), num=True), cell(v("q95"), num=True),
                         cell(v("q99"), num=True), cell(fint(r.get("n")), num=True)])
    interval = str(co["interval"].iloc[0]).replace("+-", "±") if "interval" in co.columns else ""
    notes = [[f"Interval of the mean: {interval}."]] if interval and interval != "nan" else []
    if "not_computed" in co.columns:
        nc = {n: int(pd.to_numeric(g["not_computed"], errors="coerce").fillna(0).max())
              for n, g in co.groupby("controller", sort=False)}
        if any(nc.values()):
            notes.append(["Runs not computed are excluded (runs: the computed runs with a value): "
                          + ", ".join(f"{n} {fint(k)}" for n, k in nc.items() if k) + "."])
    return Table(heads, rows, caption, notes)


def sensitivity_tables(st: Study) -> list:
    s = st.tables["sensitivity.csv"]
    if s.empty:
        return [P("No sensitivity table: the study samples no inputs with a measurable effect.")]
    out: list = []
    # max |θ| and peak |τ| (as the figure); a Saltelli design's further outputs are in the Sobol table
    varied = [o for o in dict.fromkeys(s["output"])
              if pd.to_numeric(s.loc[s["output"] == o, "spearman"], errors="coerce").notna().any()]
    outputs = [o for o in ("theta_max_rad", "tau_peak_Nm") if o in varied] or varied
    if not outputs:
        return [P("No rank correlations: no output varies over the computed runs.")]
    saltelli = st.manifest.get("sobol_base_runs")
    for n in dict.fromkeys(s["controller"]):
        g = s[s["controller"] == n]
        first = outputs[0]
        ref = g[g["output"] == first].copy()
        ref["_order"] = pd.to_numeric(ref["spearman"], errors="coerce").abs().fillna(-1.0)
        inputs = list(ref.sort_values("_order", ascending=False)["input"])
        inputs += [i for i in dict.fromkeys(g["input"]) if i not in inputs]
        heads = ["rank", "sampled input"]
        for o in outputs:
            lab = metric_label(o)[0].replace(" after the settle time", "")
            heads += [f"Spearman ρ with\n{lab} [95 % interval]", f"PRCC with\n{lab} [95 % interval]"]
        rows = []
        for k, inp in enumerate(inputs, 1):
            r = [cell(str(k), num=True), cell(input_label(inp, n))]
            for o in outputs:
                x = g[(g["output"] == o) & (g["input"] == inp)]
                if x.empty:
                    r += [cell(DASH, "na"), cell(DASH, "na")]
                    continue
                x = x.iloc[0]
                rho = _float(x.get("spearman"))
                strong = rho is not None and not math.isnan(rho) and abs(rho) >= 0.3
                r.append(cell(f"{fnum(rho, 2)} [{fnum(x.get('spearman_low'), 2)}, {fnum(x.get('spearman_high'), 2)}]",
                              "warn" if strong else "", num=True))
                r.append(cell(f"{fnum(x.get('prcc'), 2)} [{fnum(x.get('prcc_low'), 2)}, {fnum(x.get('prcc_high'), 2)}]"
                              if "prcc" in x else DASH, num=True))
            rows.append(r)
        out.append(Table(heads, rows, f"{n}: sensitivity ranking of the sampled inputs (by |Spearman ρ| with "
                                      f"{metric_label(first)[0]})",
                         [["Spearman ρ: rank correlation of the input with the output over "
                           + (f"the {fint(2 * saltelli)} independent rows A and B of the Saltelli design"
                              if saltelli else "all computed runs")
                           + " (−1 to 1); PRCC: partial rank correlation, the effect of one input with the others "
                             "held fixed in rank. |ρ| ≥ 0.3 highlighted."]]))
    return out


def _base_rows(st: Study) -> pd.DataFrame:
    """runs.csv, in a Saltelli design its independent rows A and B only (the AB_i rows
    repeat all but one input of an A row), as mc_summary.csv counts them."""
    r = st.tables["runs.csv"]
    if "sobol_matrix" in r.columns:
        return r[r["sobol_matrix"].astype(str).isin(("A", "B"))]
    return r


def _sampled_columns(r: pd.DataFrame, n: str, g: pd.DataFrame) -> list[str]:
    sampled = [c for c in r.columns if c.startswith(("scooter.", "initial.", "controllers.", "inputs."))]
    own = [c for c in sampled if not c.startswith("controllers.") or c.startswith(f"controllers.{n}.")]
    return [c for c in own if g[c].notna().any()]


def _input_heads(own: list[str], n: str) -> list[str]:
    heads = []
    for c in own:
        lab = input_label(c, n)
        heads.append(lab.replace(" [", "\n[", 1) if " [" in lab else lab)
    return heads


def worst_runs_tables(st: Study, top: int = 5) -> list[Table]:
    """Per controller, the computed runs with the largest max |θ| and their sampled inputs
    (runs.csv; of a Saltelli design its rows A and B), and the first runs not computed."""
    r = st.tables["runs.csv"]
    base = _base_rows(st)
    saltelli = len(base) != len(r)
    out = []
    for n in dict.fromkeys(r["controller"]):
        every = base[base["controller"] == n]
        status = status_words(every)
        ok = every[status != NOT_COMPUTED]
        g = ok.sort_values("theta_max_rad", ascending=False, kind="stable").head(top)
        own = _sampled_columns(r, n, every)
        heads = ["run", labels.label("theta_max", sep="\n"), labels.label("tau_peak", sep="\n"), "status"]
        heads += _input_heads(own, n)
        rows = []
        for _, x in g.iterrows():
            word = status.get(x.name, "")
            fell = word == FELL if word else bool(as_bool(x.get("fallen")))
            flagged = bool(step_flagged(x.to_frame().T).iloc[0])
            text = ("fell" if fell else (word or "no fall")) + ("; step inaccurate" if flagged else "")
            rows.append([cell(fint(x["run"]), num=True), cell(fdeg(x["theta_max_rad"]), num=True),
                         cell(fnum(x.get("tau_peak_Nm")), num=True),
                         cell(text, "bad" if fell else ("warn" if flagged else ""))]
                        + [cell(fnum(x[c]), num=True) for c in own])
        of = " of matrices A and B (the independent rows of the Saltelli design)" if saltelli else ""
        out.append(Table(heads, rows, f"{n}: the {len(rows)} computed runs{of} with the largest max |θ| and their "
                                      f"sampled values"))
        failed = every[status == NOT_COMPUTED]
        if not failed.empty:
            rows = [[cell(fint(x["run"]), num=True), cell(fnum(x.get("nonfinite_time_s")), num=True)]
                    + [cell(fnum(x[c]), num=True) for c in own] for _, x in failed.head(top).iterrows()]
            out.append(Table(["run", "non-finite\nat t [s]"] + _input_heads(own, n), rows,
                             f"{n}: {'the first ' + str(len(rows)) + ' of ' if len(failed) > top else ''}"
                             f"{len(failed)} runs{of} not computed (non-finite state) and their sampled values"))
    return out


def _glance_mc(st: Study) -> list[list[Inline]]:
    m = st.manifest
    s = _mc(st)
    items: list[list[Inline]] = []
    plan = {"latin_hypercube": "Latin hypercube", "random": "random", "sobol": "Sobol",
            "saltelli": "Saltelli design"}.get(m.get("plan"), m.get("plan"))
    over = "every computed run"
    if m.get("sobol_base_runs") is not None:
        over = (f"the {fint(2 * m['sobol_base_runs'])} computed rows of A and B ({fint(m['sobol_base_runs'])} base "
                f"samples; Sobol indices from all rows)")
    items.append([f"{fint(m.get('runs'))} Monte Carlo runs ({plan}, seed {m.get('seed')}) of "
                  f"{len(_controllers(st))} controller{'s' if len(_controllers(st)) != 1 else ''}; statistics over "
                  f"{over}"
                  + (f", envelope figure from {fint(m.get('reservoir_runs'))} stored runs" if m.get("reservoir_runs")
                     else "") + "."])
    # one row per controller and metric (load_study checked it), these among them
    rows = {(r["controller"], r["metric"]): r for _, r in s.iterrows()}
    base = _base_rows(st)
    failed = base[not_computed(base)].groupby("controller").size().to_dict()
    for n in dict.fromkeys(s["controller"]):
        parts = []
        for metric, label in (("P(fallen)", "P(fall)"), ("P(theta_paper_post_violated)", "P(|θ| > paper bound)"),
                              ("P(theta_tight_post_violated)", "P(|θ| > tight bound)")):
            r = rows[(n, metric)]
            if _float(r.get("n")):
                parts.append(f"{label} {fpct(r['mean'])} [{fpct(r.get('ci_low'))}, {fpct(r.get('ci_high'))}]"
                             + (f" over {fint(r.get('n'))} computed runs" if metric == "P(fallen)" and failed.get(n)
                                else ""))
        for metric, label, scale, unit in (("theta_max_rad", labels.label("theta_max", unit=False), DEG, "°"),
                                           ("tau_peak_Nm", labels.label("tau_peak", unit=False), 1.0, " N m")):
            q = _float(rows[(n, metric)].get("q95"))
            if q is not None:
                parts.append(f"95 % quantile of {label} {fnum(q / scale)}{unit}")
        if failed.get(n):
            parts.append(f"{fint(failed[n])} runs not computed (apart from the falls)")
        items.append([Strong(n), ": " + "; ".join(parts) + "."])
    return items + rare_glance(st)


def montecarlo_section(st: Study, idx: int, b: Builder) -> None:
    a = f"s{idx}"
    b.heading(3, "Monte Carlo statistics", f"{a}-mc")
    b.add(*_notes(st, "mc_notes.txt"))
    b.add(*probability_tables(st))
    qt = quantile_table(st, MAIN_METRICS, "Peaks over the runs: mean with its interval and quantiles")
    if qt is not None:
        b.add(qt)
    rest = quantile_table(st, None, "Per-run bounds and measured/bound ratios over the runs", exclude=MAIN_METRICS)
    if rest is not None:
        b.add(Details(f"Per-run bounds and ratios ({len(rest.rows)} rows)", [rest]))
    n_runs = fint(st.manifest.get("runs"))
    res = st.manifest.get("reservoir_runs")
    figs = [
        ("mc_envelope.png", f"Roll angle envelope θ(t) [deg] per controller over the {fint(res) if res else 'stored'} "
                            f"runs kept for plotting (of {n_runs}): shaded min–max and 5–95 % bands, the median "
                            "(solid) "
                            "and the nominal run (black dashed); grey lines: the nominal run's paper (dashed) and "
                            "tight (dotted) bounds.", "roll angle envelope"),
        ("mc_max_roll_ecdf.png", f"Empirical cumulative distribution over all {n_runs} runs of the measured max |θ| "
                                 "after the settle time (solid) and of each run's own paper (dashed) and tight "
                                 "(dotted) bound [deg]; y: fraction of runs [-].", "ECDF of max roll"),
        ("mc_measured_vs_bound.png", "Measured max |θ| against each run's bound [deg], one point per run and "
                                     "controller, for the paper (Theorem 1), L1 worst-case and tight bounds; points "
                                     "above the line y = x are violations (counted in each panel's title).",
         "measured against bound"),
        ("mc_convergence.png", "Convergence with the number of runs (log scale): running mean of max |θ| [deg] with "
                               "its 95 % interval (left); running probability of exceeding the paper's bound on |θ| "
                               "(and of falling, if any run fell) with 95 % Wilson intervals (right).", "convergence"),
    ]
    for name, cap, alt in figs:
        f = _figure(st, idx, name, cap, alt)
        if f is not None:
            b.add(f)
    worst = worst_runs_tables(st)
    if worst:
        b.add(Details(f"Worst runs ({', '.join(dict.fromkeys(t.caption.split(':')[0] for t in worst))})", worst))
    b.heading(3, "Sensitivity", f"{a}-sensitivity")
    b.add(*sensitivity_tables(st))
    f = _figure(st, idx, "mc_sensitivity.png", "Sensitivity ranking: Spearman rank correlation [-] of each sampled "
                                               "input with max |θ| (left) and with peak |τ| (right), per controller, "
                                               "with 95 % intervals; red: positive, blue: negative.", "sensitivity")
    if f is not None:
        b.add(f)
    sobol_blocks(st, idx, b)
    rare_blocks(st, idx, b)
