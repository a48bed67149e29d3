"""Plants side by side: outputs of one scenario run on different plants (the model-form gap).

Outputs are comparable when their scenarios agree in every key but ``plant``, ``title`` and
``description`` (path, speeds, controllers, estimates, initial state, analysis): then the
planned path and handlebar schedule are the same and any difference is the plant's. For
each such group of two or more outputs with a table of peaks (``summary.csv``), the report
adds a section: the measured peaks and torques side by side with their change from the
one-body (``paper``) plant, and every |θ| bound's verdict on each plant.
"""

from __future__ import annotations

import json
import math

from ..modelform import plant_comparison
from .deterministic import _verdict
from .document import Builder, Code, P, Table, cell
from .formatting import DASH, _float, _key_unit, as_bool, fnum, fpct
from .loading import Study
from .sweep import fall_rate_text

_IGNORED = ("plant", "title", "description")
FAMILIES = (("paper", "paper (Theorem 1)"), ("l1", "L1"), ("tight", "tight"))


def plant_of(st: Study) -> str:
    """The plant an output was computed with: the manifest's record, else its scenario's
    ``plant.type`` (``paper`` when the scenario has none: the default)."""
    p = st.manifest.get("plant")
    if isinstance(p, str) and p:
        return p
    sc = st.scenario or {}
    plant = sc.get("plant")
    if isinstance(plant, dict) and plant.get("type"):
        return str(plant["type"])
    return "paper"


def _key(st: Study) -> str | None:
    if st.scenario is None or st.table("summary.csv") is None or st.kind not in ("deterministic", "montecarlo"):
        return None
    rest = {k: v for k, v in st.scenario.items() if k not in _IGNORED and k != "uncertainty"}
    return json.dumps(rest, sort_keys=True, default=str)


def comparable_groups(studies: list[Study]) -> list[list[int]]:
    """Indices of the outputs that differ in their plant only, in groups of two or more
    whose plant sections are not all the same."""
    groups: dict[str, list[int]] = {}
    for i, st in enumerate(studies):
        k = _key(st)
        if k is not None:
            groups.setdefault(k, []).append(i)
    out = []
    for idx in groups.values():
        plants = {json.dumps((studies[i].scenario or {}).get("plant"), sort_keys=True, default=str) for i in idx}
        if len(idx) >= 2 and len(plants) >= 2:
            out.append(idx)
    return out


def _labels(studies: list[Study], idx: list[int]) -> list[str]:
    types = [plant_of(studies[i]) for i in idx]
    return [t if types.count(t) == 1 else f"{t} ({studies[i].path.name})" for t, i in zip(types, idx)]


def _fmt(v) -> str:
    x = _float(v)
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return DASH
    return fnum(x)


def comparison_section(studies: list[Study], idx: list[int], number: int, b: Builder) -> None:
    """The side-by-side section of one group of outputs (indices into ``studies``, 1-based
    section numbers of the outputs in the report are ``i + 1``)."""
    labels = _labels(studies, idx)
    order = sorted(range(len(idx)), key=lambda k: (plant_of(studies[idx[k]]) != "paper", k))
    idx, labels = [idx[k] for k in order], [labels[k] for k in order]
    ref = labels[0]
    a = f"plants{number}"
    b.heading(2, f"{number}. Plants compared: {studies[idx[0]].title}", a)
    b.add(P("These outputs share every scenario key but the plant (path, speed profile, controllers and their "
            "estimates, initial state, analysis settings): the planned path and the handlebar schedule are held "
            "equal, so every difference below is the plant's. Outputs: "
            + "; ".join(f"{lab}: section {i + 1} ({studies[i].path.name})" for lab, i in zip(labels, idx))
            + f". Changes are relative to {ref}."
            + (" A Monte Carlo output enters with its nominal run (the scenario's own values)."
               if any(studies[i].kind == "montecarlo" for i in idx) else "")))
    summaries = {lab: studies[i].tables["summary.csv"] for lab, i in zip(labels, idx)}
    t = plant_comparison(summaries, ref)
    if not t.empty:
        heads = ["controller", "quantity"] + labels + [f"{lab} vs {ref}" for lab in labels[1:]]
        rows = []
        for _, r in t.iterrows():
            row = [cell(str(r["controller"])), cell(str(r["quantity"]))]
            row += [cell(_fmt(r[lab])) for lab in labels]
            for lab in labels[1:]:
                x = _float(r.get(f"{lab} vs {ref} [%]"))
                row.append(cell(DASH if x is None or math.isnan(x) else
                                "0.0 %" if abs(x) < 0.05 else f"{x:+.1f} %"))      # no "-0.0 %"
            rows.append(row)
        b.add(Table(heads, rows, f"Measured peaks after the settle time and torques, per plant (summary.csv of each "
                                 f"output)."))
    bounds_rows = []
    for fam, fam_words in FAMILIES:
        for ctrl in dict.fromkeys(studies[idx[0]].tables["summary.csv"]["controller"]):
            row = [cell(str(ctrl)), cell(fam_words)]
            found = False
            for i in idx:
                bt = studies[i].table("bounds.csv")
                sel = None if bt is None else bt[(bt["controller"].astype(str) == str(ctrl))
                                                 & (bt["quantity"].astype(str) == "theta")
                                                 & (bt["family"].astype(str) == fam)
                                                 & (bt["supremum"].astype(str) == "a_posteriori")]
                if sel is None or sel.empty:
                    row.append(cell(DASH, "na", True))
                    continue
                found = True
                r = sel.iloc[0]
                words, cls = _verdict(r)
                row.append(cell(f"{words}: {_fmt(r['measured'])} of {_fmt(r['bound'])} rad", cls))
            if found:
                bounds_rows.append(row)
    if bounds_rows:
        b.add(Table(["controller", "|θ| bound"] + labels, bounds_rows,
                    "The one-body model's |θ| bounds (a posteriori supremum) checked on each plant: the measured "
                    "peak of |θ| after the settle time against the bound, with the verdict of each output's "
                    "bounds.csv. On a multibody plant the bounds were derived for another plant, so bounds.csv "
                    "says whether their assumptions are met."))
    b.add(P("Each output's own section has its figures and every bound; ", Code("escooter report"),
            " makes this comparison whenever it is given outputs that differ in the plant only."))


def _sizing_key(st: Study) -> str | None:
    """What two sizing sweeps must share to be compared: the scenario but its plant (and
    the uncertain parameters, which name the plant's keys), the swept key, runs and seed."""
    if st.kind != "sweep" or st.scenario is None or st.table("sizing.csv") is None:
        return None
    rest = {k: v for k, v in st.scenario.items() if k not in _IGNORED and k != "uncertainty"}
    unc = {k: v for k, v in (st.scenario.get("uncertainty") or {}).items() if k != "parameters"}
    same = {k: st.manifest.get(k) for k in ("key", "runs", "seed", "controllers")}
    return json.dumps([rest, unc, same], sort_keys=True, default=str)


def sizing_groups(studies: list[Study]) -> list[list[int]]:
    """Indices of the sizing sweeps (sweep outputs with a sizing.csv) that differ in their
    plant only, in groups of two or more on different plants."""
    groups: dict[str, list[int]] = {}
    for i, st in enumerate(studies):
        k = _sizing_key(st)
        if k is not None:
            groups.setdefault(k, []).append(i)
    return [idx for idx in groups.values() if len({plant_of(studies[i]) for i in idx}) >= 2]


def sizing_section(studies: list[Study], idx: list[int], number: int, b: Builder) -> None:
    """The sizing answers of one group of sweeps side by side, one column per plant."""
    labels = _labels(studies, idx)
    order = sorted(range(len(idx)), key=lambda k: (plant_of(studies[idx[k]]) != "paper", k))
    idx, labels = [idx[k] for k in order], [labels[k] for k in order]
    key = str(studies[idx[0]].manifest.get("key", ""))
    unit = _key_unit(key)
    u = f" {unit}" if unit else ""
    b.heading(2, f"{number}. Sizing compared: {key}", f"plants{number}")
    b.add(P("These sweeps share every scenario key but the plant (and the uncertain parameters that name it), "
            "the swept key, the runs and the seed: ", Code(key), " sized on each plant. Outputs: "
            + "; ".join(f"{lab}: section {i + 1} ({studies[i].path.name})" for lab, i in zip(labels, idx)) + "."))
    tables = {lab: studies[i].tables["sizing.csv"] for lab, i in zip(labels, idx)}
    rows = []
    for ctrl in dict.fromkeys(c for t in tables.values() for c in t["controller"].astype(str)):
        row = [cell(str(ctrl))]
        for lab in labels:
            sel = tables[lab][tables[lab]["controller"].astype(str) == ctrl]
            if sel.empty:
                row.append(cell(DASH, "na"))
                continue
            r = sel.iloc[0]
            if not as_bool(r.get("found")):
                row.append(cell("none on the grid", "bad"))
                continue
            shown = as_bool(r.get("demonstrated_95"))
            row.append(cell(f"{fnum(r.get('value'))}{u}: P(fall) {fall_rate_text(r)} of "
                            f"{fnum(r.get('runs'))} runs{'' if shown else ', not demonstrated'}",
                            "ok" if shown else "warn"))
        rows.append(row)
    level = fpct(tables[labels[0]]["max_fall_probability"].iloc[0])
    b.add(Table(["controller"] + labels, rows,
                f"The smallest swept value keeping P(fall) ≤ {level} on each plant (sizing.csv of each output), "
                f"with the fall rate there and its 95 % Wilson interval; demonstrated when the interval stays "
                f"within the level."))
