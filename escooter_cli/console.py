"""What the ``escooter`` command line prints: the tables and lines of each study's results.

Two consoles, ``out_console`` for results (stdout) and ``err_console`` for notes, warnings,
errors and progress (stderr); a ``print_*`` function for each result the commands show.
No numerics here: the tables are the library's, only rounded and laid out.
"""

from __future__ import annotations

import shutil

import numpy as np
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from . import labels
from .units import DEG

_WIDTH = max(100, shutil.get_terminal_size((120, 24)).columns)


class _LinesConsole(Console):
    """A console whose lines of text are wrapped to the width on a terminal but, to a file
    or a pipe (a log, another program), are one line each as written, so that a path in one
    is never broken and a line can be searched for. Tables are laid out to the width either
    way."""

    def print(self, *objects, soft_wrap=None, **kwargs):  # noqa: A003 - rich's name
        if soft_wrap is None:
            soft_wrap = not self.is_terminal and all(isinstance(o, str) for o in objects)
        super().print(*objects, soft_wrap=soft_wrap, **kwargs)


# no emoji codes: ":100:" in a grid spec must print as typed
out_console = _LinesConsole(highlight=False, width=_WIDTH, emoji=False)
err_console = _LinesConsole(stderr=True, highlight=False, width=_WIDTH, emoji=False)


def _fmt(x, digits=4):
    import math

    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.{digits}g}"


def _not_computed_lines(s) -> list[str]:
    """Lines stating the runs that are not results (non-finite states), for the top of a table."""
    if "status" not in s:
        return []
    bad = s[s["status"] == "not computed"]
    return [f"NOT COMPUTED: controller {r['controller']}: the state became non-finite at t = "
            f"{r['nonfinite_time_s']:.4g} s, a numerical failure, not a fall; its row is not a result"
            for _, r in bad.iterrows()]


def print_summary(result) -> None:
    s = result.summary
    for line in _not_computed_lines(s):
        out_console.print(line, markup=False)
    table = Table(title=f"{result.scenario.title or 'simulation'}\nmeasured after the settle time")
    heads = ("controller", "settle\n[s]", labels.label("theta_max", sep="\n"), "at\n[s]", "max |θ'|\n[deg/s]",
             labels.label("tau_peak", sep="\n"), labels.label("tau_rms", sep="\n"), "upright", "fell")
    for col in heads:
        table.add_column(escape(col), justify="left" if col == "controller" else "right")
    for _, r in s.iterrows():
        failed = r.get("status") == "not computed"
        peaks = ("-",) * 6 if failed else (
            _fmt(r["theta_max_deg"]), _fmt(r["theta_max_time_s"]), _fmt(r["theta_dot_max_rad_s"] / DEG),
            _fmt(r["tau_peak_Nm"]), _fmt(r["tau_rms_Nm"]), None)
        table.add_row(
            escape(r["controller"]), _fmt(r["settle_time_s"], 3), *peaks[:5],
            "stable" if r["upright_stable"] else "UNSTABLE",
            "NOT COMPUTED" if failed else (f"{r['fall_time_s']:.3f} s" if r["fallen"] else "no"),
        )
    out_console.print(table)
    print_bounds(result.bounds)
    for note in result.notes:
        out_console.print(f"note: {note}", markup=False)
    for msg in result.warnings["message"]:
        err_console.print(f"warning: {msg}", markup=False)


FAMILY_NAMES = {"paper": "paper (Thm 1 / Lemma 1)", "l1": "L1 worst case", "tight": "tight"}


def print_bounds(bounds) -> None:
    """Measured peaks against each bound family (a posteriori suprema), then the verdict in words."""
    if bounds is None or bounds.empty:
        return
    post = bounds[bounds["supremum"] == "a_posteriori"]
    table = Table(title="measured / bound (a posteriori disturbance supremum; free response included)")
    table.add_column("controller")
    table.add_column("quantity")
    table.add_column("measured", justify="right")
    for fam in ("paper", "l1", "tight"):
        table.add_column(escape(FAMILY_NAMES[fam]), justify="right")
    for (ctrl, q), g in post.groupby(["controller", "quantity"], sort=False):
        unit = g["unit"].iloc[0]
        cells = []
        for fam in ("paper", "l1", "tight"):
            r = g[g["family"] == fam].iloc[0]
            if str(r["verdict"]).startswith(("not computed", "not judged")):
                cells.append(str(r["verdict"]).split(":")[0])
                continue
            if pd_isna(r["bound"]):
                cells.append("n/a")
                continue
            word = "VIOLATED" if r["violated"] else "held"
            mark = "*" if not r["assumptions_met"] else ""
            cells.append(f"{word}{mark} {_fmt(r['ratio'], 3)} of {_fmt(r['bound'], 3)}")
        table.add_row(escape(ctrl), "|θ|" if q == "theta" else "|θ'|", f"{_fmt(g['measured'].iloc[0], 4)} {unit}",
                      *cells)
    out_console.print(table)
    bad = post[post["violated"].fillna(False).astype(bool)]
    untrusted = post["verdict"].astype(str).str.startswith(("not computed", "not judged"))
    if not bounds["violated"].fillna(False).astype(bool).any():
        what = "every judged bound held" if untrusted.any() else "every bound held for every controller"
        out_console.print(f"{what}, with a posteriori and a priori suprema (bounds.csv)", markup=False)
    else:
        for _, r in bad.iterrows():
            q = labels.label(r["quantity"], plain=True, unit=False)
            out_console.print(
                f"VIOLATED: {r['controller']} {q} exceeds the {FAMILY_NAMES[r['family']]} bound: measured "
                f"{r['measured']:.4g} {r['unit']} > {r['bound']:.4g} (ratio {r['ratio']:.3g})", markup=False)
    for _, r in post[untrusted].drop_duplicates(["controller"]).iterrows():
        out_console.print(f"{r['controller']}: bounds {r['verdict']}", markup=False)
    na = post[post["bound"].isna() & ~untrusted]
    for _, r in na.drop_duplicates(["controller", "family"]).iterrows():
        out_console.print(f"{r['controller']} {r['family']}: {r['verdict']}", markup=False)
    if (~post["assumptions_met"]).any():
        out_console.print("* assumptions not met (see the assumptions column of bounds.csv): not a guarantee",
                          markup=False)


def pd_isna(x) -> bool:
    import pandas as pd

    return bool(pd.isna(x))


def _pct(p: float) -> str:
    """A probability as per cent with up to three significant figures (100, 0.95, 0)."""
    v = 100.0 * float(p)
    if v == 0.0 or v == 100.0:
        return f"{v:.0f}"
    return f"{v:.3g}" if v >= 0.01 else f"{v:.1e}"


def print_montecarlo(mc) -> None:
    top = [n for n in mc.notes if n.startswith("NOT COMPUTED")]
    for note in top:  # a study with numerical failures says so before its numbers
        out_console.print(note, markup=False)
    s = mc.summary.set_index(["controller", "metric"])
    # a Saltelli design's summary is over its 2N independent rows of A and B
    n_runs = mc.design.runs if mc.design.saltelli is None else f"{2 * mc.design.saltelli.base_runs} (A and B)"
    table = Table(title=f"{mc.scenario.title or 'Monte Carlo'}: {n_runs} runs "
                        f"(probabilities in per cent, with 95 % Wilson intervals)")
    heads = ("controller", "P(fall)\n[%]", "P(|θ| > paper)\n[%]", "P(|θ| > L1)\n[%]", "P(|θ| > tight)\n[%]",
             "P(|θ'| > Lemma 1)\n[%]", labels.label("theta_max", " q95", sep="\n"),
             labels.label("tau_peak", " q95", sep="\n"))
    for h in heads:
        table.add_column(escape(h), justify="left" if h == "controller" else "right")

    def prob(ctrl, metric):
        try:
            r = s.loc[(ctrl, metric)]
        except KeyError:
            return "-"
        if not r["n"]:
            return "n/a"
        return _pct(r['mean']) + f" [{_pct(r['ci_low'])}, {_pct(r['ci_high'])}]"

    for ctrl in [c.name for c in mc.scenario.controllers]:
        q_th = s.loc[(ctrl, "theta_max_rad"), "q95"] / DEG
        q_tau = s.loc[(ctrl, "tau_peak_Nm"), "q95"]
        table.add_row(escape(ctrl), prob(ctrl, "P(fallen)"), prob(ctrl, "P(theta_paper_post_violated)"),
                      prob(ctrl, "P(theta_l1_post_violated)"), prob(ctrl, "P(theta_tight_post_violated)"),
                      prob(ctrl, "P(theta_dot_paper_post_violated)"), _fmt(q_th), _fmt(q_tau))
    out_console.print(table)
    for note in mc.notes:
        if note not in top:
            out_console.print(f"note: {note}", markup=False)


def announce_study(sc, total: int) -> None:
    """Say before the runs start what a Saltelli design costs."""
    unc = sc.uncertainty
    if unc.sobol_indices is not None:
        d = total // unc.sobol_indices.base_runs - 2
        out_console.print(f"Sobol indices: {unc.sobol_indices.base_runs} base samples x ({d} sampled inputs + 2) = "
                          f"{total:,} runs", markup=False)


def _cell(v, lo, hi) -> str:
    import math

    if v is None or not math.isfinite(v):
        return "-"
    return f"{v:.2f} [{lo:.2f}, {hi:.2f}]"


def print_sobol(mc) -> None:
    """S1 and ST with their 95 % intervals, per controller: inputs by rows, outputs by columns."""
    s = mc.sensitivity
    if "S1" not in s.columns:
        return
    labels = {"theta_max_rad": "max |θ|", "theta_dot_max_rad_s": "max |θ'|", "tau_peak_Nm": "peak |τ|",
              "fallen": "fall"}
    for ctrl in dict.fromkeys(s["controller"]):
        g = s[s["controller"] == ctrl]
        # outputs without a single index (no run fell) are said in a line below, not as a column
        outs = [o for o in labels if g.loc[g["output"] == o, "S1"].notna().any()]
        table = Table(title=f"{ctrl}: Sobol indices S1 / ST [95 % interval] ({mc.design.saltelli.base_runs} base "
                            f"samples, {mc.design.runs} runs)")
        table.add_column("input")
        for o in outs:
            table.add_column(escape(labels[o]), justify="right")
        for inp in dict.fromkeys(g["input"]):
            cells = []
            for o in outs:
                r = g[(g["output"] == o) & (g["input"] == inp)]
                if r.empty or not np.isfinite(r["S1"].iloc[0]):
                    cells.append("-")
                    continue
                r = r.iloc[0]
                cells.append(f"S1 {_cell(r['S1'], r['S1_low'], r['S1_high'])}\n"
                             f"ST {_cell(r['ST'], r['ST_low'], r['ST_high'])}")
            table.add_row(escape(inp.replace(f"controllers.{ctrl}.", "")), *cells)
        out_console.print(table)
        notes = g[g["sobol_note"].fillna("").str.len() > 0]
        for o, gg in notes.groupby("output", sort=False):
            if gg["S1"].isna().all():
                out_console.print(f"{ctrl} {labels.get(o, o)}: {gg['sobol_note'].iloc[0]}", markup=False)
        neg = g[g["S1"] < 0]
        if not neg.empty:
            out_console.print(f"{ctrl}: {len(neg)} S1 estimate(s) below 0, shown as estimated (an effect too small "
                              f"for the base samples to resolve; see sobol_note in sensitivity.csv)", markup=False)


def print_rare_events(rare) -> None:
    """The rare-event estimates: probability, coefficient of variation, interval, runs, levels."""
    if rare is None:
        return
    t = rare.table
    table = Table(title=f"rare events by subset simulation ({int(t['runs_per_level'].iloc[0])} runs per level)")
    for h in ("controller", "event", "P", "CoV", "95 % interval", "runs", "levels (thresholds)"):
        table.add_column(escape(h), justify="left" if h in ("controller", "event", "levels (thresholds)") else "right")
    for _, r in t.iterrows():
        if r["resolved"]:
            p, cov, ci = f"{r['probability']:.3g}", f"{r['cov']:.2f}", f"{r['ci_low']:.3g} - {r['ci_high']:.3g}"
        else:
            p, cov, ci = f"< {r['probability_below']:.3g}", "-", "not resolved"
        unit = "" if r["threshold_unit"] == "1" else f" {r['threshold_unit']}"
        table.add_row(escape(r["controller"]), escape(r["event"]), p, cov, ci, f"{r['runs']:,}",
                      escape(f"{r['levels']}: {r['intermediate_thresholds'] or '-'}{unit}"))
    out_console.print(table)
    for _, r in t[~t["resolved"].astype(bool)].iterrows():
        out_console.print(f"{r['controller']} {r['event']}: {r['note']}", markup=False)


def _progress_bar(what: str = "runs"):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, \
        TimeRemainingColumn

    return Progress(TextColumn(escape(what)), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    TextColumn("left"), TimeRemainingColumn(), console=err_console, transient=False)


class _PlainProgress:
    """Progress as lines, for a log (stderr is not a terminal): the start, every tenth, the end."""

    STEPS = 10

    def __init__(self, what: str):
        self.what = what
        self.shown = -1

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def add_task(self, what, total=None):
        return 0

    def update(self, task, completed=0, total=None):
        step = self.STEPS * completed // total if total else (1 if completed else 0)
        if step > self.shown:
            self.shown = step
            err_console.print(f"{self.what}: {completed} of {total if total else '?'}", markup=False)

    def stop(self):
        pass


def print_sizing(sizing) -> None:
    for _, r in sizing.iterrows():
        head = f"smallest {r['key']} with P(fall) <= {r['max_fall_probability']:g} ({r['runs']} runs)"
        if r["found"]:
            out_console.print(f"{head}: {r['controller']}: {r['value']:.4g} (P(fall) = {r['fall_rate']:.3g}, 95 % "
                              f"interval {r['fall_rate_low']:.3g}-{r['fall_rate_high']:.3g}; {r['reason']})",
                              markup=False)
        else:
            out_console.print(f"{head}: {r['controller']}: none on the grid; {r['reason']}", markup=False)


def print_recommendation(result) -> None:
    top = [n for n in result.notes if n.startswith("NOT COMPUTED")]
    for note in top:  # a study with numerical failures says so before its numbers
        out_console.print(note, markup=False)
    t = result.table
    unstable = t[~t["upright_stable"]]
    for n, g in unstable.groupby("controller"):
        out_console.print(f"{n}: {len(g)} of {t[t['controller'] == n].shape[0]} grid points have an unstable "
                          f"upright (linearised loop); they are hatched, not scored", markup=False)
    rec = result.recommendation
    if rec is None or rec.empty:
        return
    lim = []
    if rec["max_torque_Nm"].notna().any():
        lim.append(f"q95 peak |τ| <= {rec['max_torque_Nm'].iloc[0]:g} N m")
    if rec["max_roll_deg"].notna().any():
        lim.append(f"q95 max |θ| <= {rec['max_roll_deg'].iloc[0]:g} deg")
    head = "recommended (" + (", ".join(lim) if lim else "no limits given: least peak torque") + ")"
    for _, r in rec.iterrows():
        if r["found"]:
            what = (f"K_p = {r['kp_Nm_rad']:.4g} N m/rad, K_d = {r['kd_Nms_rad']:.4g} N m s/rad"
                    if result.kind == "gains" else f"{result.key} = "
                    f"{result.table.loc[result.table['point'] == r['point'], list(result.axes)[0]].iloc[0]:.4g}")
            out_console.print(f"{head}: {r['controller']}: {what} (q95 peak |τ| {r['tau_peak_q95_Nm']:.4g} N m, "
                              f"q95 max |θ| {r['theta_max_q95_deg']:.4g} deg)", markup=False)
        else:
            out_console.print(f"{head}: {r['controller']}: none; {r['reason']}", markup=False)
    for note in result.notes:
        if note not in top:
            out_console.print(f"note: {note}", markup=False)


def print_recover(result) -> None:
    """Per controller, the largest recoverable lean from rest and push from upright, with their brackets."""
    for note in result.notes:
        if note.startswith("NOT COMPUTED"):
            out_console.print(note, markup=False)
    fall = result.scenario.analysis.fall_angle_deg

    def bracket(ok, bad, censored, unit, bound):
        if censored:
            return f"every value up to {bound:.4g} {unit} (the bound of the search)"
        return f"{ok:.4g} {unit} (did not: {bad:.4g})"

    for _, r in result.summary.iterrows():
        if not r["upright_stable"]:
            out_console.print(f"{r['controller']}: upright unstable in the linearised loop: no lean is recoverable",
                              markup=False)
            continue
        out_console.print(
            f"{r['controller']}: recovers from rest from a lean of +{bracket(r['lean_ok_pos_deg'], r['lean_fail_pos_deg'], r['lean_censored_pos'], 'deg', fall)}"
            f", -{bracket(r['lean_ok_neg_deg'], r['lean_fail_neg_deg'], r['lean_censored_neg'], 'deg', fall)}; "
            f"from upright, a roll rate of +{bracket(r['rate_ok_pos_deg_s'], r['rate_fail_pos_deg_s'], r['rate_censored_pos'], 'deg/s', r['max_rate_deg_s'])}"
            f", -{bracket(r['rate_ok_neg_deg_s'], r['rate_fail_neg_deg_s'], r['rate_censored_neg'], 'deg/s', r['max_rate_deg_s'])}",
            markup=False)
    for note in result.notes:
        if not note.startswith("NOT COMPUTED"):
            out_console.print(f"note: {note}", markup=False)


def print_tune(result) -> None:
    """Per tuned controller: the scenario's gains, the LQR design and the chosen one on the
    design sample, then the certificate in words."""
    top = [n for n in result.notes if n.startswith("NOT COMPUTED")]
    for note in top:
        out_console.print(note, markup=False)
    req = result.request
    t = result.table
    obj = "q95 peak |τ|" if req.objective == "q95-peak-torque" else "q95 RMS τ"
    for _, c in result.certificates.iterrows():
        name = c["controller"]
        g = t[t["controller"] == name]
        table = Table(title=f"{name}: P(max |θ| > {req.roll_limit_deg:g} deg or fall) <= {req.epsilon:g}, least "
                            f"{obj} ({result.design_runs:,} design runs)")
        for h in ("design", "K_p\n[N m/rad]", "K_d\n[N m s/rad]", f"{obj}\n[N m]",
                  f"max |θ|, {1 - req.design_level:.6g}\nquantile [deg]", "violations\n(design)", "meets it"):
            table.add_column(escape(h), justify="left" if h == "design" else "right")
        for phase, label in (("scenario", "scenario's gains"), ("lqr", "LQR"), ("chosen", "chosen")):
            rows = g[g["chosen"]] if phase == "chosen" else g[g["phase"] == phase]
            for _, r in rows.iterrows():
                ran = r["step_check"] == "ok"
                table.add_row(escape(label), _fmt(r["kp_Nm_rad"]), _fmt(r["kd_Nms_rad"]),
                              _fmt(r["objective_Nm"]) if ran else "-",
                              _fmt(r["theta_max_quantile_rad"] / DEG) if ran else "-",
                              f"{int(r['violations'])} of {int(r['runs'])}" if ran else f"step check: {r['step_check']}",
                              "yes" if r["feasible"] else "no")
        out_console.print(table)
        out_console.print(f"{name}: {c['verdict']}", markup=False)
    for note in result.notes:
        if note not in top:
            out_console.print(f"note: {note}", markup=False)


def print_stability(st, speeds) -> None:
    """The weave and capsize speeds of a whipple plant (``st``, from
    :func:`escooter_cli.plants.stability.analyse` at ``speeds`` [m/s]) and its self-stable range."""

    def speed(x, what):
        return f"{x:.7f} m/s" if np.isfinite(x) else f"none in {speeds.min():g}-{speeds.max():g} m/s ({what})"

    out_console.print(f"weave speed:   {speed(st.weave_speed, 'no weave pair falling through zero')}",
                      markup=False)
    out_console.print(f"capsize speed: {speed(st.capsize_speed, 'no capsize eigenvalue rising through zero')}",
                      markup=False)
    if np.isfinite(st.weave_speed) and np.isfinite(st.capsize_speed):
        out_console.print(f"self-stable from {st.weave_speed:.4f} to {st.capsize_speed:.4f} m/s (every "
                          f"eigenvalue in the left half-plane)", markup=False)


def print_written(target, names, done: str = "") -> None:
    """The last line of a command that wrote a study's directory: what was done (``done``),
    the directory and the files in it (``names``, from :data:`escooter_cli.outputs.TABLES`)."""
    head = f"{done}; " if done else ""
    out_console.print(f"{head}wrote {target}/ ({', '.join(names)})", markup=False)
