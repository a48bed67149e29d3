"""The scenario in words (path, steering, speed, time step, model, analysis settings),
the parameter table like the paper's Table I, and the uncertainty of a Monte Carlo study."""

from __future__ import annotations

import math
from typing import Any

from pydantic import ValidationError

from ..inputs import PATHS, SPEEDS, STEERING
from ..registry import Registry
from .document import Br, Cell, Code, Inline, P, Para, Table, cell, row
from .formatting import DASH, LAW, _float, _key_unit, _unit_of, fint, fnum, split_unit


def _g(d: dict | None, key: str, default: Any = None) -> Any:
    return d.get(key, default) if isinstance(d, dict) else default


def _describe(kinds: Registry, spec: Any, unknown: str) -> str:
    """A section of ``inputs`` in words, by its registered kind (the kind's ``describe``);
    ``unknown`` (with the type) for a kind this version does not know."""
    t = _g(spec, "type")
    if t in kinds:
        try:
            model = kinds[t].model.model_validate(spec)
        except ValidationError:  # the loader validated the scenario; only a section edited since lands here
            return f"{unknown} {t!r}"
        return model.describe(fnum)
    return f"{unknown} {t!r}"


def describe_path(p: dict) -> str:
    s = _describe(PATHS, p, "a path of type")
    h = _float(_g(p, "heading_deg"))
    if h:
        s += f", starting at a heading of {fnum(h)}°"
    return s


def describe_steering(s: dict) -> str:
    return _describe(STEERING, s, "a steering input of type")


def describe_speed(v: dict) -> str:
    return _describe(SPEEDS, v, "a speed profile of type")


def _plant(sc: dict) -> dict:
    p = sc.get("plant")
    return p if isinstance(p, dict) else {"type": "paper"}


def plant_sentence(sc: dict, controllers: bool = True) -> Para:
    """Which equations are the truth the run integrates (the scenario's plant); ``controllers``:
    say what the controllers' model is beside it."""
    p = _plant(sc)
    t = p.get("type", "paper")
    if t == "paper":
        return P("Plant (the truth integrated): the paper's one-body roll equation M θ̈ = τ + C cos θ + G sin θ, "
                 "with the true scooter parameters of the table below (", Code("plant: paper"), ").")
    if t == "karnopp":
        return P("Plant (the truth integrated): Karnopp's one-body roll equation, the paper's plus the yaw-pitch "
                 f"inertia term (I_yy − I_zz) ψ̇² sin θ cos θ, with the body's pitch inertia I_yy = "
                 f"{fnum(p.get('pitch_inertia'))} kg m² and yaw inertia I_zz = {fnum(p.get('yaw_inertia'))} kg m² "
                 "(in the table below)" + ("; the controllers keep the paper's model" if controllers else "")
                 + " (", Code("plant: karnopp"), ").")
    if t == "whipple":
        return P("Plant (the truth integrated): the multibody Whipple–Carvallo model of Meijaard, Papadopoulos, "
                 "Ruina and Schwab (2007): rear frame, front assembly and two knife-edge wheels rolling without "
                 f"slip, wheelbase w = {fnum(p.get('wheelbase'))} m, trail c = {fnum(p.get('trail'))} m, steer-axis "
                 f"tilt λ = {fnum(p.get('steer_axis_tilt_deg'))}°, with the parameters of the plant table (",
                 Code("plant: whipple"), ")." + (" The one-body scooter parameters are what the controllers' model "
                                                 "and estimates start from." if controllers else ""))
    return P("Plant (the truth integrated): ", Code(f"plant: {t}"), ".")


WHIPPLE_BODIES = (("rear_wheel", "rear wheel R"), ("rear_frame", "rear frame B"),
                  ("front_assembly", "front assembly H"), ("front_wheel", "front wheel F"))


WHIPPLE_ROWS = (
    # label, unit, key in a wheel, key in a body
    ("radius", "m", "radius", None),
    ("mass", "kg", "mass", "mass"),
    ("centre of mass x (forward of the rear contact)", "m", None, "com_x"),
    ("centre of mass z (down: negative above the ground)", "m", None, "com_z"),
    ("I_xx (wheel: about a diameter)", "kg m²", "inertia_xx", "inertia.xx"),
    ("I_yy (wheel: about the axle)", "kg m²", "inertia_yy", "inertia.yy"),
    ("I_zz", "kg m²", "inertia_xx", "inertia.zz"),  # a wheel: I_zz = I_xx (axisymmetric)
    ("I_xz", "kg m²", None, "inertia.xz"),
)


def whipple_table(p: dict) -> Table:
    """The whipple plant's parameters like the benchmark's Table 1: one column per body."""
    heads = ["parameter", "unit"] + [label for _, label in WHIPPLE_BODIES]
    rows: list[list[Cell]] = []
    for label, unit, wheel_key, body_key in WHIPPLE_ROWS:
        r = [cell(label), cell(unit)]
        for key, _ in WHIPPLE_BODIES:
            part = p.get(key) if isinstance(p.get(key), dict) else {}
            k = wheel_key if key.endswith("wheel") else body_key
            if k is None:
                r.append(cell(DASH, "na", True))
                continue
            v: Any = part
            for name in k.split("."):
                v = v.get(name) if isinstance(v, dict) else None
            r.append(_num_cell(v))
        rows.append(r)
    return Table(heads, rows, "Plant parameters (whipple; cf. Meijaard et al. 2007, Table 1): wheels, rear frame "
                              "and front assembly",
                 [[f"Wheelbase w = {fnum(p.get('wheelbase'))} m, trail c = {fnum(p.get('trail'))} m, steer-axis tilt "
                   f"λ = {fnum(p.get('steer_axis_tilt_deg'))}° (from the vertical, top tilted back). The benchmark's "
                   "axes: x forward, y right, z down, origin at the rear contact point, upright and straight ahead; "
                   "inertias about each body's centre of mass (a wheel is axisymmetric: I_zz = I_xx)."]])


def plant_blocks(sc: dict, controllers: bool = True) -> list:
    """The plant sentence and, for a multibody plant, its parameter table."""
    p = _plant(sc)
    out: list = [plant_sentence(sc, controllers)]
    if p.get("type") == "whipple":
        out.append(whipple_table(p))
    return out


def scenario_sentences(sc: dict) -> list:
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
    out += plant_blocks(sc)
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
    plant = _plant(sc)
    if plant.get("type") == "karnopp":
        for k, lab in (("pitch_inertia", "pitch inertia I_yy (plant: karnopp)"),
                       ("yaw_inertia", "yaw inertia I_zz (plant: karnopp)")):
            # the truth only: the controllers' model (the paper's) has no such term
            rows.append([cell(lab), cell("kg m²"), _num_cell(plant.get(k))] + [cell(DASH, "na", True) for _ in ctrls])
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
    if plant.get("type") == "whipple":
        notes[0] = ["The plant is the multibody whipple model (its parameters in their own table): the true column "
                    "is the scooter section, the one-body model the controllers' estimates default to; each "
                    "controller's column holds what it believes (estimates) and how it measures."]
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
