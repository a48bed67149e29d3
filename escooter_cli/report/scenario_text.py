"""The scenario in words (path, steering, speed, time step, model, analysis settings),
the parameter table like the paper's Table I, and the uncertainty of a Monte Carlo study."""

from __future__ import annotations

import math
from typing import Any

from .document import Br, Cell, Code, Inline, P, Para, Table, cell, row
from .formatting import DASH, LAW, _float, _key_unit, _unit_of, fint, fnum, split_unit


def _g(d: dict | None, key: str, default: Any = None) -> Any:
    return d.get(key, default) if isinstance(d, dict) else default


def describe_path(p: dict) -> str:
    t = _g(p, "type")
    if t == "lemniscate":
        s = f"a lemniscate of Bernoulli of half-width a = {fnum(_g(p, 'a'))} m"
    elif t == "circle":
        s = f"a circle of radius {fnum(_g(p, 'radius'))} m to the {_g(p, 'direction', 'left')}"
    elif t == "straight":
        s = "a straight line"
    elif t == "lane_change":
        off = _float(_g(p, "offset")) or 0.0
        s = (f"a lane change of {fnum(abs(off))} m to the {'left' if off >= 0 else 'right'} over "
             f"{fnum(_g(p, 'length'))} m, after {fnum(_g(p, 'start'))} m of straight road")
    elif t == "waypoints":
        n = len(_g(p, "x_m", []) or [])
        s = f"a smoothed spline through {n} waypoints" + (" (a closed loop)" if _g(p, "closed") else "")
    else:
        s = f"a path of type {t!r}"
    h = _float(_g(p, "heading_deg"))
    if h:
        s += f", starting at a heading of {fnum(h)}°"
    return s


def describe_steering(s: dict) -> str:
    t = _g(s, "type")
    if t == "constant":
        return f"a constant steering angle of {fnum(_g(s, 'angle_deg'))}°"
    if t == "step":
        return (f"a smooth step of the steering angle to {fnum(_g(s, 'angle_deg'))}° at t = {fnum(_g(s, 'time'))} s "
                f"(over {fnum(_g(s, 'transition_time'))} s)")
    if t == "ramp":
        return (f"a steering ramp to {fnum(_g(s, 'angle_deg'))}° between t = {fnum(_g(s, 'start_time'))} s and "
                f"{fnum(_g(s, 'end_time'))} s")
    if t == "sine":
        txt = (f"a sinusoidal steering angle of amplitude {fnum(_g(s, 'amplitude_deg'))}° at "
               f"{fnum(_g(s, 'frequency_hz'))} Hz")
        if _float(_g(s, "offset_deg")):
            txt += f" about {fnum(_g(s, 'offset_deg'))}°"
        if _float(_g(s, "phase_deg")):
            txt += f" (phase {fnum(_g(s, 'phase_deg'))}°)"
        return txt
    if t == "triangle":
        return (f"a triangle-wave steering angle of amplitude {fnum(_g(s, 'amplitude_deg'))}° and period "
                f"{fnum(_g(s, 'period'))} s")
    if t == "chirp":
        return (f"a steering chirp of amplitude {fnum(_g(s, 'amplitude_deg'))}° from "
                f"{fnum(_g(s, 'start_frequency_hz'))} Hz to {fnum(_g(s, 'end_frequency_hz'))} Hz over "
                f"{fnum(_g(s, 'sweep_time'))} s")
    if t == "table":
        v = [x for x in (_g(s, "steering_deg", []) or []) if _float(x) is not None]
        rng = f" between {fnum(min(v))}° and {fnum(max(v))}°" if v else ""
        return f"a steering angle from a table of {len(v)} samples{rng}"
    return f"a steering input of type {t!r}"


def describe_speed(v: dict) -> str:
    t = _g(v, "type")
    if t == "constant":
        return f"a constant speed of {fnum(_g(v, 'speed'))} m/s"
    if t == "sinusoid":
        mean, amp = _float(_g(v, "mean")) or 0.0, _float(_g(v, "amplitude")) or 0.0
        return (f"the sinusoidal speed v(t) = {fnum(mean)} + {fnum(amp)} sin({fnum(_g(v, 'angular_frequency_rad_s'))} "
                f"rad/s · t + {fnum(_g(v, 'phase_deg'))}°) m/s, between {fnum(mean - amp)} and {fnum(mean + amp)} m/s")
    if t == "trapezoid":
        txt = (f"a speed rising from {fnum(_g(v, 'start_speed'))} m/s to {fnum(_g(v, 'cruise_speed'))} m/s "
               f"(acceleration up to {fnum(_g(v, 'acceleration'))} m/s²")
        if _float(_g(v, "start_time")):
            txt += f", from t = {fnum(_g(v, 'start_time'))} s"
        txt += ")"
        if _g(v, "brake_time") is not None:
            txt += (f", braking from t = {fnum(_g(v, 'brake_time'))} s at up to {fnum(_g(v, 'deceleration'))} m/s² "
                    f"to {fnum(_g(v, 'final_speed'))} m/s")
        if _float(_g(v, "start_speed")) == _float(_g(v, "cruise_speed")):
            txt = txt.replace(f"rising from {fnum(_g(v, 'start_speed'))} m/s to ", "of ")
        return txt
    if t == "table":
        vals = [x for x in (_g(v, "speed_m_s", []) or []) if _float(x) is not None]
        rng = f" between {fnum(min(vals))} and {fnum(max(vals))} m/s" if vals else ""
        return f"a speed from a table of {len(vals)} samples{rng}"
    return f"a speed profile of type {t!r}"


def scenario_sentences(sc: dict) -> list[Para]:
    out: list[Para] = []
    desc = str(sc.get("description") or "").strip()
    if desc:
        out.append(P(" ".join(desc.split())))
    inputs = sc.get("inputs") or {}
    speed = describe_speed(inputs.get("speed") or {})
    if inputs.get("path"):
        what = f"The scooter follows {describe_path(inputs['path'])} at {speed}."
    elif inputs.get("steering"):
        what = f"The steering angle is {describe_steering(inputs['steering'])}, at {speed}."
    else:
        what = f"The speed is {speed}."
    out.append(P(what))
    init = sc.get("initial") or {}
    model = sc.get("model")
    model_txt = {"corrected": "the corrected model (C = m h r ψ̈ + m h ψ̇ (v + h ψ̇ sin θ))",
                 "paper-as-printed": "the model as printed in the paper (v − h ψ̇ sin θ)"}.get(
        model, f"model {model!r}")
    out.append(P(f"Simulated for {fnum(sc.get('duration'))} s with a fixed time step of {fnum(sc.get('time_step'))} s "
                 f"(RK4), g = {fnum(sc.get('gravity'))} m/s², using {model_txt}; the run starts at a roll angle of "
                 f"{fnum(init.get('roll_deg'))}° and a roll rate of {fnum(init.get('roll_rate_deg_s'))}°/s."))
    an = sc.get("analysis") or {}
    st = an.get("settle_time")
    st_txt = ("the automatic settle time (five time constants of the slowest pole of the linearised upright loop, "
              "per controller)" if st == "auto" else f"a settle time of {fnum(st)} s")
    pl = sc.get("plausibility") or {}
    out.append(P(f"Peaks and bounds are measured after {st_txt}; a run whose |θ| exceeds "
                 f"{fnum(an.get('fall_angle_deg'))}° counts as a fall. Plausibility limits (warnings only): tyre "
                 f"friction μ = {fnum(pl.get('friction_coefficient'))}, steering limit "
                 f"{fnum(pl.get('steering_limit_deg'))}°, ground strike at {fnum(pl.get('ground_strike_deg'))}°."))
    return out


SCOOTER_ROWS = (
    ("mass", "mass m", "kg"),
    ("com_height", "COM height h", "m"),
    ("com_distance", "COM distance r (ahead of the rear contact)", "m"),
    ("roll_inertia", "roll inertia I_θ", "kg m²"),
    ("wheelbase", "wheelbase w_b", "m"),
)


MEASUREMENT_LABELS = {
    "speed_scale": ("measured speed scale", ""),
    "speed_bias": ("speed bias", "m/s"),
    "speed_noise_std": ("speed noise (std)", "m/s"),
    "steering_bias_deg": ("steering bias", "deg"),
    "steering_noise_std_deg": ("steering noise (std)", "deg"),
    "steering_rate_bias_deg_s": ("steering-rate bias", "deg/s"),
    "steering_rate_noise_std_deg_s": ("steering-rate noise (std)", "deg/s"),
    "roll_bias_deg": ("roll bias", "deg"),
    "roll_noise_std_deg": ("roll noise (std)", "deg"),
    "roll_rate_bias_deg_s": ("roll-rate bias", "deg/s"),
    "roll_rate_noise_std_deg_s": ("roll-rate noise (std)", "deg/s"),
}


ALWAYS_MEASUREMENT = ("speed_scale", "speed_bias")


def _num_cell(v: Any, true: Any = None) -> Cell:
    """A parameter value; an estimate differing from the true value is marked with its error."""
    if v is None:
        return cell(DASH, "na", True)
    fv, ft = _float(v), _float(true)
    if fv is None:
        return cell(str(v))
    txt = fnum(fv)
    if ft is not None and not math.isclose(fv, ft, rel_tol=1e-9, abs_tol=1e-12):
        if ft != 0:
            txt += f" ({'+' if fv > ft else '−'}{fnum(abs(fv / ft - 1.0) * 100, 2)} %)"
        return cell(txt, "warn", True)
    return cell(txt, "", True)


def parameter_table(sc: dict) -> Table:
    """The paper's Table I: true values and each controller's estimates side by side."""
    ctrls = [c for c in (sc.get("controllers") or []) if isinstance(c, dict)]
    names = [str(c.get("name", f"#{i + 1}")) for i, c in enumerate(ctrls)]
    scooter = sc.get("scooter") or {}
    heads = ["parameter", "unit", "true"] + [f"{n}" for n in names]
    rows: list[list[Cell]] = []
    keys = [k for k, _, _ in SCOOTER_ROWS] + [k for k in scooter if k not in {r[0] for r in SCOOTER_ROWS}]
    labels = {k: (lab, u) for k, lab, u in SCOOTER_ROWS}
    for k in keys:
        lab, unit = labels.get(k, (k.replace("_", " "), _unit_of("Scooter", k)))
        true = scooter.get(k)
        r = [cell(lab), cell(unit), _num_cell(true)]
        for c in ctrls:
            est = (c.get("estimates") or {}).get(k, true)
            r.append(_num_cell(true if est is None else est, true))
        rows.append(r)
    meas_keys: list[str] = []
    for c in ctrls:
        for k in (c.get("measurement") or {}):
            if k not in meas_keys:
                meas_keys.append(k)
    omitted = []
    for k in meas_keys:
        default = 1.0 if k.endswith("_scale") else 0.0
        vals = [(c.get("measurement") or {}).get(k, default) for c in ctrls]
        if k not in ALWAYS_MEASUREMENT and "_bias" not in k and all(_float(v) == default for v in vals):
            omitted.append(MEASUREMENT_LABELS.get(k, (k, ""))[0])
            continue
        lab, unit = MEASUREMENT_LABELS.get(k, (k.replace("_", " "), _unit_of("Measurement", k)))
        rows.append([cell(lab), cell(unit), _num_cell(default)] + [_num_cell(v, default) for v in vals])
    rows.append([cell("control law"), cell(""), cell(DASH, "na")] + [cell(LAW.get(c.get("law"), str(c.get("law"))))
                                                                    for c in ctrls])
    rows.append([cell("K_p"), cell("N m/rad"), cell(DASH, "na")] + [_num_cell(c.get("kp")) for c in ctrls])
    rows.append([cell("K_d"), cell("N m s/rad"), cell(DASH, "na")] + [_num_cell(c.get("kd")) for c in ctrls])
    extra_scalars: list[str] = []
    for c in ctrls:
        for k, v in c.items():
            if k in ("name", "law", "kp", "kd", "estimates", "measurement") or k in extra_scalars:
                continue
            if isinstance(v, (dict, str)) or v is None or _float(v) is not None:
                extra_scalars.append(k)
    for k in extra_scalars:
        vals = [c.get(k) for c in ctrls]
        if all(v is None or v == {} for v in vals):
            continue
        if any(isinstance(v, dict) for v in vals):
            cells = []
            for v in vals:
                if not isinstance(v, dict):
                    cells.append(cell(DASH, "na"))
                    continue
                parts: list[Inline] = [str(v.get("type")).replace("_", " ")] if "type" in v else []
                for kk, vv in v.items():
                    if kk == "type" or vv is None:
                        continue
                    base, u = split_unit(kk)
                    u = _unit_of(k.capitalize(), kk) or u
                    if parts:
                        parts.append(Br())
                    parts.append(f"{base.replace('_', ' ')} {fnum(vv) if _float(vv) is not None else vv}"
                                 f"{' ' + u if u else ''}")
                cells.append(Cell(parts) if parts else cell(DASH))
            rows.append([cell(k.replace("_", " ")), cell(""), cell(DASH, "na")] + cells)
            continue
        if any(isinstance(v, str) for v in vals):
            rows.append([cell(k.replace("_", " ")), cell(""), cell(DASH, "na")]
                        + [cell(DASH, "na") if v is None else cell(str(v)) for v in vals])
            continue
        if all(_float(v) in (None, 0.0) for v in vals):
            omitted.append(k.replace("_", " "))
            continue
        label = {"control_rate_hz": "control rate (sampled-data)", "delay": "sensing/computation delay"}.get(
            k, split_unit(k)[0].replace("_", " "))
        unit = _unit_of("Controller", k)
        rows.append([cell(label), cell(unit), cell(DASH, "na")]
                    + [cell("continuous", "na") if v is None else _num_cell(v) for v in vals])
    notes: list[list[Inline]] = [["The true column is the plant; each controller's column holds what it believes "
                                  "(estimates) and how it measures. Values that differ from the truth are "
                                  "highlighted with their relative error."]]
    if omitted:
        notes.append([f"Zero for every controller (not shown): {', '.join(omitted)}."])
    return Table(heads, rows, "Parameters (cf. the paper's Table I): true values and each controller's "
                              "estimates, measurement errors and gains", notes)


def _dist_text(spec: dict, unit: str) -> str:
    d = spec.get("distribution")
    u = f" {unit}" if unit else ""
    rel = bool(spec.get("relative"))
    if rel:
        u = " × nominal"
    if d == "fixed":
        return f"fixed at {fnum(spec.get('value'))}{u}"
    if d == "uniform":
        return f"uniform on [{fnum(spec.get('low'))}, {fnum(spec.get('high'))}]{u}"
    if d == "normal":
        return f"normal, mean {fnum(spec.get('mean'))}{u}, std {fnum(spec.get('std'))}{u}"
    if d == "truncated_normal":
        return (f"normal, mean {fnum(spec.get('mean'))}{u}, std {fnum(spec.get('std'))}{u}, truncated to "
                f"[{fnum(spec.get('low'))}, {fnum(spec.get('high'))}]{u}")
    if d == "lognormal":
        return f"lognormal, median {fnum(spec.get('median'))}{u}, σ of the log {fnum(spec.get('sigma'))}"
    rest = ", ".join(f"{k} {v}" for k, v in spec.items() if k != "distribution")
    return f"{d}: {rest}"


def uncertainty_blocks(sc: dict, m: dict) -> list:
    u = sc.get("uncertainty")
    if not isinstance(u, dict):
        return []
    params = u.get("parameters") or {}
    rows = []
    for key, spec in params.items():
        if not isinstance(spec, dict):
            continue
        unit = _key_unit(key)
        rows.append(row(Code(key), _dist_text(spec, unit)))
    blocks: list = []
    est = u.get("estimates")
    est_txt = {"fixed": "the controllers keep their (possibly wrong) estimates while the truth varies",
               "relative_to_truth": "the controllers' estimates follow the sampled truth (relative errors kept)"}.get(
        est, f"estimates: {est}")
    plan = {"latin_hypercube": "Latin hypercube", "random": "independent random sampling",
            "sobol": "Sobol sequence"}.get(u.get("plan"), str(u.get("plan")))
    runs = m.get("runs", u.get("runs"))
    seed = m.get("seed", u.get("seed"))
    reps = u.get("replicates")
    blocks.append(P(f"{fint(runs)} runs, {plan}"
                    + (f" in {fint(reps)} independent replicates" if u.get("plan") != "random" and reps
                       and (_float(reps) or 0) > 1 else "")
                    + f", seed {seed}; {est_txt}."))
    if rows:
        blocks.append(Table(["sampled quantity", "distribution"], rows,
                            "Uncertain quantities of the Monte Carlo study (each sampled independently)"))
    return blocks
