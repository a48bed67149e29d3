"""The section of a deterministic simulation (also the nominal run of a Monte Carlo study):
results per controller, hardware, figures, the bounds with their verdicts, and warnings."""

from __future__ import annotations

import math
import re

import pandas as pd

from .. import labels
from .common import _figure, _lean_controllers
from .document import Br, Builder, Cell, Details, Inline, P, Strong, Table, Tag, cell
from .formatting import (
    DASH, FAMILY, LAW, SUPREMUM, _angle_unit, _float, _sentence_join, as_bool, fdeg, fnum, signal_label,
)
from .loading import Study
from .trust import FELL, NOT_COMPUTED, OK, accurate_step, not_computed, status_words, verdict_prefix


def _poles(r: pd.Series) -> str:
    out = []
    for which in ("slow", "fast"):
        re_, im = _float(r.get(f"pole_{which}_re_1_s")), _float(r.get(f"pole_{which}_im_1_s"))
        if re_ is None or math.isnan(re_):
            continue
        if im is not None and not math.isnan(im) and abs(im) > 1e-12:
            out.append(f"{fnum(re_, 3)} ± {fnum(abs(im), 3)}i")
        else:
            out.append(fnum(re_, 3))
    if len(out) == 2 and out[0] == out[1] and "±" in out[0]:
        out = out[:1]
    return ", ".join(out) if out else DASH


_POLE = re.compile(r"(-?[\d.]+(?:e[-+]?\d+)?)(?:([+-])([\d.]+(?:e[-+]?\d+)?)j)?")


def discrete_poles_text(text: object) -> str:
    """summary.csv's discrete_poles ('z1; z2', complex as 0.5+0.3j) as the report writes
    numbers (−, i); text that is not a list of poles (a note) stays as it is."""
    t = str(text or "").strip()
    if not t or t == "nan":
        return ""
    out = []
    for part in t.split("; "):
        m = _POLE.fullmatch(part.strip())
        if not m:
            return t
        re_, sign, im = m.groups()
        out.append(fnum(float(re_), 4) + (f" {'+' if sign == '+' else '−'} {fnum(float(im), 4)}i" if im else ""))
    return ", ".join(out)


def _status_cell(r: pd.Series, status: str, time_step: float | None) -> Cell:
    """ok, fell (at t) or NOT COMPUTED (non-finite at t), and a time step the step check
    flags; the fallen column for outputs written before the status column existed."""
    if status == NOT_COMPUTED:
        parts: list[Inline] = [Tag("NOT COMPUTED", "bad"), Br(), "non-finite at",
                               Br(), f"t = {fnum(r.get('nonfinite_time_s'))} s"]
        cls = "bad"
    elif (status == FELL) if status else as_bool(r.get("fallen")):
        parts, cls = [Tag("fell", "bad"), Br(), f"at t = {fnum(r.get('fall_time_s'))} s"], "bad"
    elif status and status != OK:
        parts, cls = [Tag(status, "warn")], "warn"
    elif status == OK or as_bool(r.get("fallen")) is False:
        parts, cls = ["ok"], "ok"
    else:
        parts, cls = [DASH], "na"
    words = str(r.get("step_check", "") or "").strip()
    if words not in ("", "nan", OK):
        lh = _float(r.get("step_lambda_h"))
        need = accurate_step(r, time_step)
        parts += [Br(), Tag(f"step {words}", "warn")]
        if lh is not None and math.isfinite(lh):
            parts += [Br(), f"|λh| = {fnum(lh, 3)}" + (" ≥ 1" if words == "inaccurate" else "")]
        if need:
            parts += [Br(), f"(h ≤ {fnum(need, 3)} s)"]
        cls = cls if cls == "bad" else "warn"
    return Cell(parts, "" if cls == "ok" and len(parts) > 1 else cls)


def _upright_cell(r: pd.Series) -> Cell:
    stable = as_bool(r.get("upright_stable"))
    rho = _float(r.get("discrete_spectral_radius"))
    words = "stable" if stable else ("UNSTABLE" if stable is False else DASH)
    cls = "ok" if stable else ("bad" if stable is False else "na")
    if rho is None or math.isnan(rho):
        return cell(words, cls)
    return Cell([Tag(words, cls) if cls != "ok" else words, Br(), f"ρ = {fnum(rho, 4)}"], cls)


def _poles_cell(r: pd.Series) -> Cell:
    z = discrete_poles_text(r.get("discrete_poles"))
    return Cell([_poles(r)] + ([Br(), f"z: {z}"] if z else []), num=True)


def _db(v) -> str:
    x = _float(v)
    if x is None or math.isnan(x):
        return DASH
    if math.isinf(x):
        return "+∞" if x > 0 else "−∞"
    return ("+" if x > 0 else "") + fnum(x, 3)


def _margins_cell(r: pd.Series) -> Cell:
    """The linearised loop's margins (margins columns of summary.csv): the gain factors the
    upright tolerates (down, up) in dB, the phase margin at the crossover, the delay margin."""
    pm = _float(r.get("phase_margin_deg"))
    note = str(r.get("margins_note", "") or "").strip()
    if note == "nan":
        note = ""
    if pm is None or math.isnan(pm):
        if _float(r.get("delay_margin_s")) is None or math.isnan(_float(r.get("delay_margin_s"))):
            return cell(note or DASH, "na")
    parts: list[Inline] = [f"gain {_db(r.get('gain_margin_low_db'))} to {_db(r.get('gain_margin_high_db'))} dB"]
    if pm is not None and not math.isnan(pm):
        parts += [Br(), f"phase {fnum(pm, 3)}° at {fnum(r.get('crossover_rad_s'), 3)} rad/s"]
    dm = _float(r.get("delay_margin_s"))
    if dm is not None and not math.isnan(dm):
        parts += [Br(), f"delay {fnum(1e3 * dm, 3)} ms" if math.isfinite(dm) else "delay: any"]
    if note:
        parts += [Br(), note]
    return Cell(parts, num=True)


def summary_table(st: Study, nominal: bool) -> Table:
    s = st.tables["summary.csv"]
    status = status_words(s)
    margins = "phase_margin_deg" in s.columns
    heads = ["controller", "status", "K_p, K_d\n[N m/rad,\nN m s/rad]", labels.label("k_eff", sep="\n")] + [
        "ζ\n[-]", "poles\n[1/s]", "upright"] + (["stability\nmargins"] if margins else []) + [
        "settle\ntime [s]", labels.label("theta_max", sep="\n"), "at t\n[s]",
        labels.label("theta_dot_max", sep="\n"), labels.label("tau_peak", sep="\n"), labels.label("tau_rms", sep="\n")]
    rows = []
    h = _float((st.scenario or {}).get("time_step"))
    for i, r in s.iterrows():
        failed = status[i] == NOT_COMPUTED

        def measured(text: str) -> Cell:
            # a run not computed has no measured value: its numbers are not results
            return cell(DASH, "na", True) if failed else cell(text, num=True)

        rows.append([
            cell([Strong(str(r["controller"])), Br(), LAW.get(r.get("law"), str(r.get("law", DASH))).split(" (")[0]]),
            _status_cell(r, status[i], h),
            cell(f"{fnum(r.get('kp_Nm_rad'))}, {fnum(r.get('kd_Nms_rad'))}", num=True),
            cell(fnum(r.get("k_eff_Nm_rad")), num=True), cell(fnum(r.get("damping_ratio"), 3), num=True),
            _poles_cell(r), _upright_cell(r), *([_margins_cell(r)] if margins else []),
            cell(fnum(r.get("settle_time_s"), 3), num=True),
            measured(fdeg(r.get("theta_max_rad"))), measured(fnum(r.get("theta_max_time_s"))),
            measured(fdeg(r.get("theta_dot_max_rad_s"))), measured(fnum(r.get("tau_peak_Nm"))),
            measured(fnum(r.get("tau_rms_Nm"))),
        ])
    what = "the nominal run (sampled quantities at their nominal values)" if nominal else "each controller"
    notes = [["K_eff = K_p − G + Ĝ is the effective stiffness of the linearised upright loop "
              "M θ̈ + K_d θ̇ + K_eff θ = d (G = m g h, Ĝ the controller's estimate of it for FL-PD, 0 for PD); "
              "ζ its damping ratio. Peaks of |θ| and |dθ/dt| are taken after the settle time; peak and RMS "
              "torque over the whole run."]]
    if margins:
        notes.append(["Stability margins of the linearised loop opened at the actuator input (with the lag, the "
                      "sampling and the delay; README, \u201cStability margins\u201d): the upright stays stable while "
                      "the whole loop gain changes by a factor between the two gain margins (the lower one below 0 dB "
                      "because the scooter alone is unstable; +∞: no upper bound); the phase margin at the gain "
                      "crossover; the extra sensing delay the loop tolerates."])
    if (status == NOT_COMPUTED).any():
        notes.append([Strong("NOT COMPUTED"), ": the state became non-finite (a numerical failure, not a fall); "
                      "such a run has no measured peaks (—) and its bounds are not computed. The loop columns come "
                      "from the linearisation and stand."])
    if "step_check" in s.columns and (s["step_check"].astype(str).str.strip() != OK).any():
        notes.append(["Step check: RK4 with the fixed time step h is stable for a decaying mode λ while "
                      "|R(λh)| ≤ 1 and accurate while |λh| < 1 (README, \u201cNumerical trust\u201d); a run flagged "
                      "inaccurate is made, but its bounds are not judged. In brackets: the time step from which on "
                      "|λh| < 1."])
    if "discrete_spectral_radius" in s.columns and pd.to_numeric(s["discrete_spectral_radius"],
                                                                  errors="coerce").notna().any():
        notes.append(["Sampled-data control: z are the poles of the discrete closed loop at the control rate "
                      "(zero-order hold, the delay as stored commands) and ρ their spectral radius; the upright is "
                      "stable at its control rate when ρ < 1. That is physics, not numerics."])
    return Table(heads, rows, f"Results of {what}: linearised upright loop, measured peaks and status", notes)


HARDWARE_COLUMNS = (
    # column, header, formatter, shown when
    ("reference", "reference", str, lambda v: v not in ("upright", "", "nan")),
    ("actuator", "actuator", lambda v: str(v).replace("_", " "), lambda v: v not in ("ideal", "", "nan")),
    ("delay_s", "delay\n[s]", fnum, lambda v: (_float(v) or 0) > 0),
    ("e_max_rad", "max |θ − θ_ref|\n[deg]", fdeg, lambda v: _float(v) is not None and not math.isnan(_float(v))),
    ("e_dot_max_rad_s", "max |dθ/dt −\ndθ_ref/dt| [deg/s]", fdeg,
     lambda v: _float(v) is not None and not math.isnan(_float(v))),
    ("lean_ref_max_deg", "max lean\nreference [deg]", fnum,
     lambda v: _float(v) is not None and not math.isnan(_float(v))),
    ("torque_limit_time_s", "time at the\ntorque limit [s]", fnum, lambda v: (_float(v) or 0) > 0),
    ("wheel_speed_max_rpm", "max wheel\nspeed [rpm]", fnum,
     lambda v: _float(v) is not None and not math.isnan(_float(v))),
    ("wheel_limit_time_s", "time at the wheel-\nspeed limit [s]", fnum, lambda v: (_float(v) or 0) > 0),
)


def hardware_table(st: Study) -> Table | None:
    """Reference, actuator and delay results (summary.csv), when any controller has them."""
    s = st.tables["summary.csv"]
    cols = [(c, h, f) for c, h, f, shown in HARDWARE_COLUMNS
            if c in s.columns and any(shown(v if not isinstance(v, float) or not math.isnan(v) else "nan")
                                      for v in s[c])]
    if not cols:
        return None
    rows = []
    failed = not_computed(s)
    for i, r in s.iterrows():
        vals = []
        for c, _, f in cols:
            v = r.get(c)
            missing = v is None or (isinstance(v, float) and math.isnan(v))
            # settings stand; what a run not computed measured is no result
            missing = missing or (bool(failed[i]) and c not in ("reference", "actuator", "delay_s"))
            vals.append(cell(DASH, "na") if missing else cell(f(v), num=f in (fnum, fdeg)))
        rows.append([cell(Strong(str(r["controller"])))] + vals)
    return Table(["controller"] + [h for _, h, _ in cols], rows,
                 "Reference, actuator and sensing delay of each controller, and what they did in the run",
                 [["θ_ref: the lean reference the controller tracks (the paper's controllers keep θ_ref = 0); for "
                   "such a controller the bounds below are on θ − θ_ref. Times at a limit count how long the "
                   "actuator's torque or wheel-speed limit was active."]])


def _verdict(r: pd.Series) -> tuple[str, str]:
    """(words, css class) of one bound row: held, VIOLATED, assumptions not met, not available,
    or the engine's words for a run that is no result ("not computed", "not judged").

    The verdict's prefix decides first: a run not computed or not judged has neither held nor
    violated its bound, whatever the other columns say (violated and bound are empty there).
    """
    bound = _float(r.get("bound"))
    raw = str(r.get("verdict", "") or "")
    if verdict_prefix(raw):
        return raw.strip(), "warn"
    if bound is None or math.isnan(bound):
        return (raw or "not available"), "na"
    violated = as_bool(r.get("violated"))
    if violated is None:
        violated = raw.startswith("violated")
    met = as_bool(r.get("assumptions_met"))
    if met is None:
        met = "assumptions not met" not in raw
    if met:
        return ("VIOLATED", "bad") if violated else ("held", "ok")
    return ("violated; assumptions not met" if violated else "held; assumptions not met"), "warn"


FAMILY_HEAD = {
    "paper": "paper: Theorem 1 / Lemma 1\n(not a worst case)",
    "l1": "L1 worst case\n(a guarantee if assumptions met)",
    "tight": "tight\n(a guarantee if assumptions met)",
}


def _bound_cell(r: pd.Series) -> Cell:
    scale, unit = _angle_unit(r.get("unit", "rad" if r.get("quantity") == "theta" else "rad/s"))
    u = f" {unit}" if unit else ""
    bound, meas = _float(r.get("bound")), _float(r.get("measured"))
    words, cls = _verdict(r)
    if verdict_prefix(words) or bound is None or math.isnan(bound):
        head, _, rest = words.partition(":")
        parts: list[Inline] = [Tag(head.strip() or "not available", cls)]
        if rest.strip():
            parts += [Br(), rest.strip()]
        if bound is not None and not math.isnan(bound):
            parts += [Br(), f"(bound {fnum(bound / scale)}{u}, not judged)"]
        return Cell(parts, cls)
    ratio = _float(r.get("ratio"))
    if (ratio is None or math.isnan(ratio)) and bound and meas is not None:
        ratio = meas / bound
    parts = [Tag(words, cls), Br(), f"bound {fnum(bound / scale)}{u}"]
    if meas is not None and not math.isnan(meas):
        parts += [Br(), f"margin {fnum((bound - meas) / scale, 3)}{u}"]
    if ratio is not None and not math.isnan(ratio):
        parts += [Br(), f"ratio {fnum(ratio, 3)}"]
    return Cell(parts, cls if cls in ("bad", "warn") else "")


def bounds_table(b: pd.DataFrame, supremum: str, caption: str) -> Table:
    """One row per controller and quantity; per bound family its verdict, bound, margin, ratio."""
    sel = b[b["supremum"].astype(str) == supremum]
    fams = list(dict.fromkeys(sel["family"].astype(str)))
    fams = [f for f in ("paper", "l1", "tight") if f in fams] + [f for f in fams if f not in FAMILY_HEAD]
    heads = ["controller", "quantity", "measured peak"] + [FAMILY_HEAD.get(f, f) for f in fams]
    rows = []
    for (ctrl, q), g in sel.groupby(["controller", "quantity"], sort=False):
        scale, unit = _angle_unit(g["unit"].iloc[0] if "unit" in g.columns else
                                  ("rad" if q == "theta" else "rad/s"))
        meas = _float(g["measured"].iloc[0])
        shown = meas is not None and not math.isnan(meas)
        r = [cell(Strong(str(ctrl))), cell(signal_label(g["signal"].iloc[0] if "signal" in g.columns else None, q)),
             cell(f"{fnum(meas / scale)} {unit}" if shown else DASH, "" if shown else "na", num=True)]
        for f in fams:
            x = g[g["family"].astype(str) == f]
            r.append(_bound_cell(x.iloc[0]) if not x.empty else cell(DASH, "na"))
        rows.append(r)
    notes: list[list[Inline]] = [["Margin = bound − measured peak (negative: violated by that much); ratio = "
                                  "measured / bound (above 1: violated). Angles in degrees."]]
    if "verdict" in sel.columns:
        prefixes = {verdict_prefix(v) for v in sel["verdict"]}
        if "not computed" in prefixes:
            notes.append([Strong("not computed"), ": the run's state became non-finite (a numerical failure, not a "
                                                  "fall); it has no measured peak, so no bound is held or violated."])
        if "not judged" in prefixes:
            notes.append([Strong("not judged"), ": the step check flags the run's time step as inaccurate "
                                                "(|λh| ≥ 1): the run is made, but its peaks are not trusted "
                                                "against a bound, held or violated."])
    if "assumptions" in sel.columns:
        unmet = sel[sel["assumptions"].astype(str) != "met"]
        for ctrl, g in unmet.groupby("controller", sort=False):
            why = "; ".join(dict.fromkeys(str(x) for x in g["assumptions"] if str(x) != "nan"))
            fam = _sentence_join([FAMILY.get(f, f) for f in dict.fromkeys(g["family"])])
            notes.append([Strong(str(ctrl)), f": assumptions not met for the {fam} bounds ({why}); they are "
                                             f"reported but are not guarantees."])
    return Table(heads, rows, caption, notes)


def bounds_blocks(st: Study) -> list:
    b = st.tables["bounds.csv"]
    blocks: list = []
    blocks.append(P("Each bound is an ultimate bound plus the supremum of the free response of the linear part "
                    "over the analysis window (after the settle time). The paper's bounds (Theorem 1 for |θ|, "
                    "Lemma 1 for |dθ/dt|) are not worst-case bounds; the L1 and tight bounds are (for "
                    "|disturbance| ≤ its supremum). A bound is violated when the measured peak exceeds it. "
                    "Margin = bound − measured: positive means it held with that much room."))
    sups = list(dict.fromkeys(b["supremum"].astype(str)))
    if "a_posteriori" in sups:
        blocks.append(bounds_table(b, "a_posteriori", "Bounds with the a posteriori disturbance supremum (taken "
                                                      "along the simulated run) against the measured peaks"))
    others = [s for s in sups if s != "a_posteriori"]
    for s in others:
        t = bounds_table(b, s, f"Bounds with the {SUPREMUM.get(s, s)} disturbance supremum"
                               + (" (|sin θ| ≤ 1: known before the run)" if s == "a_priori" else ""))
        if "a_posteriori" in sups:
            blocks.append(Details(f"Bounds with the {SUPREMUM.get(s, s)} supremum ({len(t.rows)} rows)", [t]))
        else:
            blocks.append(t)
    return blocks


def warnings_blocks(st: Study) -> list:
    w = st.tables["warnings.csv"]
    blocks: list = []
    if w.empty:
        sc = st.scenario or {}
        pl = sc.get("plausibility") or {}
        blocks.append(P("No warnings: the inputs stay within the plausibility limits (friction μ = "
                        f"{fnum(pl.get('friction_coefficient'))}, steering limit "
                        f"{fnum(pl.get('steering_limit_deg'))}°, ground strike {fnum(pl.get('ground_strike_deg'))}°), "
                        "no controller fell and every upright is "
                        "stable in the linearised loop.", cls="ok"))
        return blocks
    kinds = {"lateral_acceleration": "tyres would slide", "steering_limit": "steering limit",
             "ground_strike": "ground strike", "fall": "fall", "unstable_upright": "unstable upright",
             "not_computed": "NOT COMPUTED", "step_accuracy": "step check: inaccurate",
             "fall_angle": "fall angle below the initial roll"}
    rows = []
    for _, r in w.iterrows():
        k = str(r.get("kind"))
        t = _float(r.get("time_s"))
        rows.append([cell(kinds.get(k, k.replace("_", " ")),
                          "bad" if k in ("fall", "unstable_upright", "not_computed") else "warn"),
                     cell(Strong(str(r.get("controller"))) if str(r.get("controller") or "") else
                          cell("every controller", "na")),
                     cell(f"{fnum(t)} s" if t is not None and not math.isnan(t) else DASH, num=True),
                     cell(str(r.get("message", "")))])
    blocks.append(Table(["warning", "controller", "at t", "message"], rows,
                        "Warnings: plausibility limits exceeded, falls, unstable uprights, runs not computed and "
                        "time steps the step check flags"))
    return blocks


def _glance_det(st: Study, nominal: bool = False) -> list[list[Inline]]:
    items: list[list[Inline]] = []
    s, b, w = st.tables["summary.csv"], st.tables["bounds.csv"], st.tables["warnings.csv"]
    names = list(dict.fromkeys(s["controller"]))
    items.append([f"{len(names)} controller{'s' if len(names) != 1 else ''}: {', '.join(names)}."])
    kinds = pd.Series([verdict_prefix(_verdict(r)[0]) for _, r in b.iterrows()], index=b.index, dtype=object)
    untrusted = kinds != ""  # not computed, not judged: no verdict at all
    avail = b[pd.to_numeric(b["bound"], errors="coerce").notna() & ~untrusted]
    viol = avail[[(_verdict(r)[0].lower().startswith("violated")) for _, r in avail.iterrows()]] \
        if not avail.empty else avail
    n_na = len(b) - len(avail) - int(untrusted.sum())
    apart = []
    for k in ("not computed", "not judged"):
        sel = b[kinds == k]
        if not sel.empty:
            apart.append(f"{len(sel)} {k} ({', '.join(dict.fromkeys(sel['controller']))})")
    if n_na:
        apart.append(f"{n_na} not available")
    rest = f"; {'; '.join(apart)}" if apart else ""
    if avail.empty:
        why = "; ".join(dict.fromkeys(map(str, b.loc[~untrusted, "verdict"]))) if "verdict" in b.columns else ""
        items.append([Tag("No bound is judged" if untrusted.any() else "No bound is available", "na"),
                      f" ({'; '.join(apart)}" + (f": {why}" if why and not untrusted.any() else "") + ")."])
    elif viol.empty:
        n_f, n_s = avail["family"].nunique(), avail["supremum"].nunique()
        items.append([Tag("Every judged bound held" if untrusted.any() else
                          "Every available bound held" if n_na else "Every bound held", "ok"),
                      f": {len(avail)} checks ({n_f} bound families × |θ| and |dθ/dt| × {n_s} disturbance suprema × "
                      f"{avail['controller'].nunique()} controllers{', nominal run' if nominal else ''}){rest}."])
    else:
        post = viol[viol["supremum"].astype(str) == "a_posteriori"]
        show = post if not post.empty else viol
        parts = []
        for _, r in show.head(6).iterrows():
            scale, unit = _angle_unit(r.get("unit", "rad"))
            parts.append(f"{r['controller']} {signal_label(r.get('signal'), r['quantity'])} > "
                         f"{FAMILY.get(r['family'], r['family'])} (measured {fnum(r['measured'] / scale)} {unit}, "
                         f"bound {fnum(r['bound'] / scale)} {unit})")
        more = f"; and {len(show) - 6} more" if len(show) > 6 else ""
        items.append([Tag(f"{len(viol)} of {len(avail)} judged bound checks violated"
                          f"{' in the nominal run' if nominal else ''}", "bad"),
                      f"{' (a posteriori shown)' if not post.empty else ''}: {'; '.join(parts)}{more}{rest}."])
    if "assumptions" in b.columns:
        unmet = b[b["assumptions"].astype(str) != "met"]
        if not unmet.empty:
            items.append([f"Assumptions not met (bounds are not guarantees) for "
                          f"{', '.join(dict.fromkeys(unmet['controller']))}."])
    status = status_words(s)
    failed = status == NOT_COMPUTED
    fell = pd.Series([st_ == FELL if st_ else bool(as_bool(x)) for st_, x in
                      zip(status, s.get("fallen", pd.Series(False, index=s.index)))], index=s.index)
    fallen = s[fell & ~failed]
    if fallen.empty:
        items.append(["No controller fell" + (" (runs not computed are no falls: see above)." if failed.any()
                                              else ".")])
    else:
        items.append([Strong("Fell: "), "; ".join(f"{r['controller']} at t = {fnum(r.get('fall_time_s'))} s"
                                                  for _, r in fallen.iterrows()) + "."])
    if "upright_stable" in s.columns:
        uns = s[[as_bool(x) is False for x in s["upright_stable"]]]
        if not uns.empty:
            def why(r):
                rho = _float(r.get("discrete_spectral_radius"))
                if rho is not None and not math.isnan(rho):
                    return f"{r['controller']} (sampled loop: spectral radius {fnum(rho, 4)})"
                return f"{r['controller']} (K_eff = {fnum(r.get('k_eff_Nm_rad'))} N m/rad)"
            items.append([Strong("Unstable upright"), " (linearised loop): "
                          + ", ".join(why(r) for _, r in uns.iterrows()) + "."])
    ok = s[~fell & ~failed]
    if not ok.empty:
        i = ok["theta_max_rad"].idxmax()
        j = ok["tau_peak_Nm"].idxmax()
        items.append([f"Largest max |θ| after settling {fdeg(ok.loc[i, 'theta_max_rad'])}° "
                      f"({ok.loc[i, 'controller']}); "
                      f"largest peak |τ| {fnum(ok.loc[j, 'tau_peak_Nm'])} N m ({ok.loc[j, 'controller']})"
                      + (" (computed runs that did not fall)." if failed.any() else ".")])
    items.append([f"{len(w)} warning{'s' if len(w) != 1 else ''}."])
    return items


def response_figures(st: Study, idx: int, b: Builder, nominal: bool) -> None:
    of = "the nominal run: " if nominal else ""
    figs = [
        ("inputs.png", f"Inputs ({of}cf. the paper's Fig. 2): (a) the planned path (grey, if the scenario gives one) "
                       "and the trajectory travelled with each controller [m]; (b) the speed v [m/s] and the "
                       "steering angle δ [deg] commanded by the planner against time t [s].", "inputs"),
        ("roll.png", f"Roll angle θ(t) [deg] of {of}every controller (cf. the paper's Fig. 3). From each controller's "
                     "settle time on, horizontal lines mark ±the paper's Theorem 1 bound (dashed) and ±the tight "
                     "bound (dotted), both with the a posteriori disturbance supremum. A controller whose trajectory "
                     "equals another's is drawn once (legend: '= …').", "roll angle"),
        ("roll_rate.png", f"Roll rate dθ/dt(t) [deg/s] of {of}every controller, with ±the paper's Lemma 1 bound "
                          "(dashed) and ±the tight bound (dotted) from the settle time.", "roll rate"),
        ("torque.png", f"Balancing torque τ(t) [N m] commanded by {of}every controller.", "torque"),
        ("wheel_speed.png", f"Momentum-wheel speed relative to the frame [rpm] of {of}every controller with a "
                            "momentum wheel, with its speed limit (dashed); the wheel stores the angular impulse "
                            "the frame receives.", "wheel speed"),
        ("torque_speed.png", f"Operating points of {of}every momentum wheel: |motor torque| [N m] against |wheel "
                             "speed relative to the frame| [rpm], driving (power > 0, red) and braking (blue), on "
                             "the motor's envelope: its curve while driving (solid), its peak torque while braking "
                             "(dashed), the speed limit (dotted).", "torque against speed"),
    ]
    if _lean_controllers(st):
        lean = ", ".join(_lean_controllers(st))
        figs[1] = (figs[1][0], figs[1][1] + f" {lean} tracks a lean reference θ_ref(t) (dash-dotted); its bounds are "
                                            "on θ − θ_ref and drawn around the reference.", figs[1][2])
        figs[2] = (figs[2][0], figs[2][1] + f" For {lean} the bounds are drawn around the reference's rate.",
                   figs[2][2])
    for name, cap, alt in figs:
        f = _figure(st, idx, name, cap, alt)
        if f is not None:
            b.add(f)


def deterministic_section(st: Study, idx: int, b: Builder, nominal: bool = False) -> None:
    a = f"s{idx}"
    b.heading(3, "Results", f"{a}-results")
    b.add(summary_table(st, nominal))
    hw = hardware_table(st)
    if hw is not None:
        b.add(hw)
    response_figures(st, idx, b, nominal)
    b.heading(3, "Theoretical bounds" + (" (nominal run)" if nominal else ""), f"{a}-bounds")
    b.add(*bounds_blocks(st))
    b.heading(3, "Warnings" + (" (nominal run)" if nominal else ""), f"{a}-warnings")
    b.add(*warnings_blocks(st))
