"""The section of an ``escooter stability`` output: the free-steer eigenvalues of a
``whipple`` plant against speed, its weave and capsize speeds, a compact eigenvalue table
at a few speeds and the eigenvalue figure."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from .common import _figure
from .document import Builder, Cell, Code, Inline, P, Strong, Table, Tag, cell
from .formatting import DASH, _float, fnum
from .loading import Study
from .scenario_text import plant_blocks


MODES = ("weave", "capsize", "caster")


def _speeds(st: Study) -> tuple[float | None, float | None]:
    s = st.tables["stability_summary.csv"].set_index("quantity")["value"]

    def get(q):
        v = _float(s.get(q))
        return None if v is None or math.isnan(v) else v

    return get("weave_speed_m_s"), get("capsize_speed_m_s")


def _f7(v: float) -> str:
    """A weave or capsize speed [m/s] to 7 decimals (as the command prints it)."""
    return f"{v:.7f}"


def _range_text(st: Study) -> str:
    v = st.tables["eigenvalues.csv"]["speed_m_s"]
    return f"{fnum(v.min())} to {fnum(v.max())} m/s"


def stability_glance(st: Study) -> list[list[Inline]]:
    e = st.tables["eigenvalues.csv"]
    n = e["speed_m_s"].nunique()
    weave, capsize = _speeds(st)
    items: list[list[Inline]] = [[f"Free-steer eigenvalues of the whipple plant, linearised about upright straight "
                                  f"running, at {n} speeds from {_range_text(st)}; nothing is simulated."]]
    items.append([Strong("Weave speed "), f"{_f7(weave)} m/s" if weave is not None else
                  f"none in {_range_text(st)} (no weave pair falling through zero)",
                  "; ", Strong("capsize speed "), f"{_f7(capsize)} m/s" if capsize is not None else
                  f"none in {_range_text(st)} (no capsize eigenvalue rising through zero)", "."])
    if weave is not None and capsize is not None and weave < capsize:
        items.append([Tag(f"Self-stable from {fnum(weave, 5)} to {fnum(capsize, 5)} m/s", "ok"),
                      " (every eigenvalue in the left half-plane): in that range the plant balances by itself with "
                      "the steer free."])
    elif "stable" in e.columns and not e["stable"].map(lambda x: str(x).strip().lower() == "true").any():
        items.append([Tag(f"Not self-stable at any speed from {_range_text(st)}", "bad"), "."])
    return items


def _pick_speeds(speeds: np.ndarray, weave: float | None, capsize: float | None, most: int = 6) -> list[float]:
    """A few grid speeds: evenly spread over the range, and the first grid speed past the
    weave and the capsize speed (the self-stable range shows)."""
    speeds = np.unique(speeds)
    if speeds.size <= most + 2:
        return list(speeds)
    picked = set(speeds[np.unique(np.round(np.linspace(0, speeds.size - 1, most)).astype(int))])
    for x in (weave, capsize):
        if x is not None:
            after = speeds[speeds >= x]
            if after.size:
                picked.add(after[0])
    return sorted(picked)


def _eig_text(vals: pd.DataFrame) -> str:
    """Eigenvalues of one mode at one speed: a complex pair as a ± bi, reals as a list."""
    out, used = [], set()
    rows = list(vals.itertuples(index=False))
    for i, r in enumerate(rows):
        if i in used:
            continue
        re_, im = float(r.real_1_s), float(r.imag_rad_s)
        if abs(im) > 1e-12:
            for j in range(i + 1, len(rows)):
                if j not in used and math.isclose(float(rows[j].real_1_s), re_, rel_tol=1e-9, abs_tol=1e-12) \
                        and math.isclose(float(rows[j].imag_rad_s), -im, rel_tol=1e-9, abs_tol=1e-12):
                    used.add(j)
                    break
            out.append(f"{fnum(re_, 4)} ± {fnum(abs(im), 4)}i")
        else:
            out.append(fnum(re_, 4))
        used.add(i)
    return ", ".join(out)


def eigenvalue_table(st: Study) -> Table:
    e = st.tables["eigenvalues.csv"]
    weave, capsize = _speeds(st)
    speeds = _pick_speeds(e["speed_m_s"].to_numpy(float), weave, capsize)
    mode = e["mode"].map(lambda x: str(x).strip() if isinstance(x, str) and x.strip() else "")
    others = [m for m in dict.fromkeys(mode) if m not in MODES]
    cols = [m for m in MODES if (mode == m).any()] + others
    rows = []
    for v in speeds:
        at = e[np.isclose(e["speed_m_s"].to_numpy(float), v, rtol=1e-12, atol=1e-12)]
        stable = at["real_1_s"].astype(float).lt(0).all()
        r: list[Cell] = [cell(fnum(v), num=True)]
        for m in cols:
            sel = at[mode[at.index] == m]
            r.append(cell(_eig_text(sel) if not sel.empty else DASH, "" if not sel.empty else "na", num=True))
        r.append(cell("yes", "ok") if stable else cell("no", "bad"))
        rows.append(r)
    heads = ["speed v\n[m/s]"] + [f"{m or 'unnamed'}\n[1/s]" for m in cols] + ["self-stable"]
    return Table(heads, rows, f"Free-steer eigenvalues at {len(rows)} of the {e['speed_m_s'].nunique()} speeds "
                              f"(eigenvalues.csv has them all)",
                 [["Eigenvalues λ of M q̈ + v C₁ q̇ + (g K₀ + v² K₂) q = 0 (q: roll and steer angle), real part "
                   "[1/s] ± imaginary part [rad/s] i; the modes as eigenvalues.csv names them (weave: the "
                   "oscillating pair; capsize and caster: the two real eigenvalues, the lower the caster, carried "
                   "to other speeds by continuity). Self-stable: every real part below zero."]])


def speeds_table(st: Study) -> Table:
    s = st.tables["stability_summary.csv"]
    rows = []
    for _, r in s.iterrows():
        q = str(r["quantity"])
        v = _float(r.get("value"))
        rows.append([cell(q.replace("_m_s", "").replace("_", " ")),
                     cell(_f7(v) if v is not None and not math.isnan(v) else "none in the speed range",
                          "" if v is not None and not math.isnan(v) else "na", num=True),
                     cell(str(r.get("meaning", "") or ""))])
    return Table(["", "speed [m/s]", "meaning"], rows,
                 "Weave and capsize speeds (stability_summary.csv), refined between grid speeds by Brent's method")


def stability_scenario(sc: dict) -> list:
    """What of the scenario a stability analysis uses: the plant and gravity."""
    desc = str(sc.get("description") or "").strip()
    out: list = [P(" ".join(desc.split()))] if desc else []
    out.append(P(f"Gravity g = {fnum(sc.get('gravity'))} m/s². The analysis uses the plant alone: the scenario's "
                 "inputs, controllers and run settings are not part of it (", Code("escooter simulate"),
                 " rides them)."))
    out += plant_blocks(sc, controllers=False)
    return out


def stability_section(st: Study, idx: int, b: Builder) -> None:
    a = f"s{idx}"
    b.heading(3, "Free-steer stability", f"{a}-stability")
    b.add(P("Linearised about upright straight running at each speed v, with the steer free (no steer torque) and "
            "the speed held, the plant is M q̈ + v C₁ q̇ + (g K₀ + v² K₂) q = 0 (Meijaard et al. 2007). The weave "
            "speed is where the weave pair's real part falls through zero, the capsize speed where the capsize "
            "eigenvalue rises through zero; between them the plant balances by itself."))
    b.add(speeds_table(st))
    b.add(eigenvalue_table(st))
    f = _figure(st, idx, "eigenvalues.png", "Free-steer eigenvalues against the forward speed v [m/s]: real part "
                                            "[1/s] (top) and imaginary part [rad/s] (bottom) by mode (weave, capsize, "
                                            "caster); dashed: the weave and capsize speeds; shaded: the self-stable "
                                            "range.", "eigenvalues")
    if f is not None:
        b.add(f)
