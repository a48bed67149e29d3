"""The section of a tuning (``escooter tune``): the question, the certificate of each
controller, the chosen gains against the scenario's and the LQR design, the path of the
search over the map of its grid, the chosen scenario and the search's designs."""

from __future__ import annotations

import pandas as pd

from .. import labels
from .common import _figure, _notes
from .document import Builder, Bullets, Details, Inline, P, Pre, Strong, Table, Tag, cell
from .formatting import DASH, _float, as_bool, fdeg, fint, fnum
from .loading import Study

OBJECTIVE_WORDS = {"q95-peak-torque": ("the 95 % quantile of peak |τ|", "q95 peak |τ|"),
                   "rms-torque": ("the 95 % quantile of RMS τ", "q95 RMS τ")}


def _question(st: Study) -> dict:
    """The request as the manifest records it (numbers checked by the loader), with words."""
    m = st.manifest
    obj = str(m.get("objective", ""))
    long, short = OBJECTIVE_WORDS.get(obj, (obj or "the objective", obj or "objective"))
    return {"X": _float(m.get("roll_limit_deg")), "eps": _float(m.get("epsilon")), "conf": _float(m.get("confidence")),
            "objective": long, "short": short, "settle": _float(m.get("settle_time_s")),
            "origin": str(m.get("settle_time_origin", "")), "runs": _float(m.get("runs")),
            "verify": _float(m.get("verify_runs")), "seed": m.get("seed"), "verify_seed": m.get("verify_seed"),
            **_level(m)}


def _level(m: dict) -> dict:
    """The design's aim f epsilon and its quantile in words (f from the manifest, default 1/2)."""
    eps, f = _float(m.get("epsilon")), _float(m.get("design_fraction"))
    f = 0.5 if f is None or not 0 < f < 1 else f
    if eps is None or not 0 < eps < 1:
        return {"aim": DASH, "aim_words": "f ε", "quantile": "the constraint's quantile", "qcol": "quantile"}
    words = "ε/2" if f == 0.5 else f"{fnum(f)} ε"
    return {"aim": fnum(f * eps), "aim_words": words,
            "quantile": f"(1 − {words}) = {fnum(1 - f * eps, 6)} quantile", "qcol": f"{fnum(1 - f * eps, 6)} quantile"}


def question_text(st: Study) -> list:
    q = _question(st)
    eps = fnum(q["eps"])
    return [
        P(f"The question: which K_p and K_d minimise {q['objective']} over the uncertain runs while "
          f"P(max |θ| > {fnum(q['X'])}° or a fall) ≤ ε = {eps}, and with what evidence? max |θ| is taken in the "
          f"analysis window from {fnum(q['settle'])} s, the same for every design ({q['origin'] or DASH}); a run "
          f"that was not computed (a numerical failure) counts as a violation."),
        P(f"The design: every candidate gain pair runs the same {fint(q['runs'])} sampled runs (common random "
          f"numbers, seed {q['seed']}); the constraint is on the {q['quantile']} of max |θ| − X, which moves "
          f"continuously with the gains, so that the design aims at a violation probability of {q['aim_words']} = "
          f"{q['aim']} and leaves the certificate room to succeed. A coarse log-spaced grid maps the gains; a "
          f"pattern search in (ln K_p, ln K_d) refines its best feasible point."),
        P(f"The certificate: the chosen gains run {fint(q['verify'])} fresh runs, independent of the design sample "
          f"(seed {q['verify_seed']}, independent random sampling); k violations give the one-sided Clopper–Pearson "
          f"upper bound on the violation probability at confidence {fnum(q['conf'], 6)}; the gains are certified "
          f"when it is at most ε."),
    ]


def certificate_table(st: Study) -> Table:
    c = st.tables["certificate.csv"]
    q = _question(st)
    rows = []
    for _, r in c.iterrows():
        found, ok = as_bool(r.get("found")), as_bool(r.get("certified"))
        gains = (f"K_p = {fnum(r.get('kp_Nm_rad'))} N m/rad, K_d = {fnum(r.get('kd_Nms_rad'))} N m s/rad" if found
                 else "none (no design meets the constraint)")
        if found:
            k = f"{fint(r.get('violations'))} of {fint(r.get('verify_runs'))} (certified with ≤ {fint(r.get('allowed_violations'))})"
            ub = fnum(r.get("upper_bound"))
        else:
            k, ub = DASH, DASH
        rows.append([cell(Strong(str(r["controller"]))), cell(gains, "ok" if found else "bad"), cell(k, num=True),
                     cell(ub, "ok" if ok else ("bad" if found else "na"), num=True),
                     cell(Tag("certified" if ok else "not certified", "ok" if ok else "bad")),
                     cell(fnum(r.get("power"), 3), num=True), cell(str(r.get("verdict", "")))])
    return Table(["controller", "chosen gains", "violations k\nin the verification runs",
                  "upper bound on\nP(violation) [-]", "verdict", f"power at\n{q['aim_words']} [-]", "in words"], rows,
                 f"The certificate: the chosen gains on the independent verification sample (ε = {fnum(q['eps'])}, "
                 f"confidence {fnum(q['conf'], 6)})",
                 [["Upper bound: one-sided Clopper–Pearson at the stated confidence. Power: the probability that a "
                   f"design whose true violation probability is the design's aim, {q['aim_words']} = {q['aim']}, is "
                   f"certified by a sample of this size."]])


def comparison_table(st: Study) -> Table:
    t = st.tables["tune.csv"]
    q = _question(st)
    rows = []
    for n in dict.fromkeys(t["controller"]):
        g = t[t["controller"] == n]
        for phase, label in (("scenario", "scenario's gains"), ("lqr", "LQR on the linearised loop"),
                             ("chosen", "chosen")):
            sel = g[[as_bool(x) is True for x in g["chosen"]]] if phase == "chosen" else g[g["phase"] == phase]
            for _, r in sel.iterrows():
                ran = str(r.get("step_check")) == "ok"
                feas = as_bool(r.get("feasible"))
                rows.append([cell(Strong(n)), cell(label), cell(fnum(r.get("kp_Nm_rad")), num=True),
                             cell(fnum(r.get("kd_Nms_rad")), num=True), cell(fnum(r.get("damping_ratio"), 3), num=True),
                             cell(fnum(r.get("objective_Nm")) if ran else DASH, num=True),
                             cell(fdeg(r.get("theta_max_quantile_rad")) if ran else DASH, num=True),
                             cell(f"{fint(r.get('violations'))} of {fint(r.get('runs'))}" if ran else
                                  f"refused by the step check ({r.get('step_check')})", num=ran),
                             cell("yes" if feas else "no", "ok" if feas else "bad")])
    return Table(["controller", "design", labels.label("kp", sep="\n"), labels.label("kd", sep="\n"),
                  "damping ratio\n(nominal) [-]", f"{q['short']}\n[N m]", f"max |θ|, {q['qcol']}\n[deg]",
                  "violations in the\ndesign runs", "meets the\nconstraint"], rows,
                 "The chosen gains against the scenario's and the LQR design, on the design sample")


def path_table(st: Study, name: str) -> Table:
    t = st.tables["tune.csv"]
    on_path = [as_bool(x) is True for x in t["on_path"]]
    g = t[(t["controller"] == name).to_numpy() & pd.Series(on_path, index=t.index).to_numpy()].copy()
    g = g.sort_values("path_step")
    rows = [[cell(fint(r.get("path_step")), num=True), cell(str(r.get("phase"))), cell(fint(r.get("iteration")), num=True),
             cell(fnum(r.get("kp_Nm_rad")), num=True), cell(fnum(r.get("kd_Nms_rad")), num=True),
             cell(fnum(r.get("objective_Nm")), num=True), cell(fdeg(r.get("theta_max_quantile_rad")), num=True),
             cell("yes" if as_bool(r.get("feasible")) else "no")] for _, r in g.iterrows()]
    q = _question(st)
    return Table(["step", "from", "poll", labels.label("kp", sep="\n"), labels.label("kd", sep="\n"),
                  "objective\n[N m]", f"max |θ|, {q['qcol']}\n[deg]", "feasible"], rows,
                 f"{name}: the path of the search (its incumbents, from the best grid point to the chosen gains)")


def tune_warnings(st: Study) -> list:
    t = st.tables["tune.csv"]
    items: list[list[Inline]] = []
    for n in dict.fromkeys(t["controller"]):
        g = t[t["controller"] == n]
        refused = g[g["step_check"].astype(str) != "ok"]
        if len(refused):
            items.append([Tag(n, "warn"), f": {len(refused)} of {len(g)} designs are refused by the step check (RK4 "
                                          f"unstable or inaccurate at the time step for some run); they count as "
                                          f"infeasible and were not run."])
        nc = pd.to_numeric(g["not_computed"], errors="coerce").fillna(0)
        if (nc > 0).any():
            items.append([Tag(n, "bad"), f": {int(nc.sum())} design runs at {int((nc > 0).sum())} designs were not "
                                         f"computed (non-finite states); they count as violations."])
    c = st.tables["certificate.csv"]
    bounds = st.manifest.get("bounds") if isinstance(st.manifest.get("bounds"), dict) else {}
    for _, r in c.iterrows():
        n = str(r["controller"])
        if not as_bool(r.get("found")):
            items.append([Tag(n, "bad"), f": {r.get('reason', '')}."])
            continue
        if not as_bool(r.get("certified")):
            items.append([Tag(n, "bad"), f": {r.get('verdict', '')}. The design sample's quantile is an estimate, "
                                         f"and the search favours designs on which it is lucky: more design runs "
                                         f"(--design-runs) or a smaller --design-fraction make a design whose "
                                         f"violation probability exceeds the aim less likely to pass it."])
        b = bounds.get(n) if isinstance(bounds.get(n), dict) else {}
        for gain, col, key in (("K_p", "kp_Nm_rad", "kp_Nm_rad"), ("K_d", "kd_Nms_rad", "kd_Nms_rad")):
            v, ends = _float(r.get(col)), b.get(key)
            if v is None or not isinstance(ends, list) or len(ends) != 2:
                continue
            for end, x in zip(("lower", "upper"), ends):
                x = _float(x)
                if x and v > 0 and x > 0 and abs(v / x - 1.0) < 1e-9:
                    items.append([Tag(n, "warn"), f": the chosen {gain} sits at its {end} bound {fnum(x)}: the bound "
                                                  f"binds (a wider range may hold a better design)."])
    if not items:
        return [P("No warnings: every design the search evaluated was run, every run computed, and a design was "
                  "found and certified for every controller, within its gain bounds.", cls="ok")]
    return [Bullets(items)]


def _glance_tune(st: Study) -> list[list[Inline]]:
    q = _question(st)
    items: list[list[Inline]] = [[f"Tuning for the least {q['short']} under P(max |θ| > {fnum(q['X'])}° or a fall) "
                                  f"≤ {fnum(q['eps'])}; {fint(q['runs'])} design runs per design, "
                                  f"{fint(q['verify'])} verification runs."]]
    for _, r in st.tables["certificate.csv"].iterrows():
        if as_bool(r.get("found")):
            items.append([Strong(str(r["controller"])), f": K_p = {fnum(r.get('kp_Nm_rad'))} N m/rad, K_d = "
                                                        f"{fnum(r.get('kd_Nms_rad'))} N m s/rad; ",
                          Tag("certified" if as_bool(r.get("certified")) else "not certified",
                              "ok" if as_bool(r.get("certified")) else "bad"),
                          f" ({fint(r.get('violations'))} violations in {fint(r.get('verify_runs'))} runs, upper bound "
                          f"{fnum(r.get('upper_bound'))})."])
        else:
            items.append([Strong(str(r["controller"])), ": ", Tag("no design meets it", "bad"),
                          f"; {r.get('reason', '')}."])
    return items


def tune_section(st: Study, idx: int, b: Builder) -> None:
    a = f"s{idx}"
    b.heading(3, "Tuning", f"{a}-tune")
    b.add(*question_text(st))
    b.add(certificate_table(st))
    b.add(comparison_table(st))
    b.add(*_notes(st, "tune_notes.txt"))
    q = _question(st)
    for n in dict.fromkeys(st.tables["certificate.csv"]["controller"]):
        f = _figure(st, idx, f"tune_{n}.png",
                    f"{n}: the search over the map of its coarse grid. Left: {q['objective']} [N m]; right: the "
                    f"{q['quantile']} of max |θ| [deg]; both on the design sample. Hatched: grid points that do not "
                    f"meet the constraint; crossed: refused by the step check; dashed: the constraint boundary "
                    f"interpolated on the grid; dots: the designs of the refinement; line: the path of the search "
                    f"(square: its start); star: the scenario's gains; diamond: the LQR design; circle: the chosen "
                    f"gains.",
                    f"tuning path {n}")
        if f is not None:
            b.add(f)
        b.add(Details(f"{n}: the path of the search", [path_table(st, n)]))
    text = st.texts.get("chosen.yaml")
    if text:
        b.add(P("chosen.yaml is the scenario with the chosen gains and the fixed window; its uncertainty section is "
                "the verification sample, so that simulating it reruns the certificate's runs."))
        b.add(Details("chosen.yaml", [Pre(text)]))
    b.heading(3, "Warnings", f"{a}-warnings")
    b.add(*tune_warnings(st))
