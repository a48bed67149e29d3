"""Figures. The only module that imports matplotlib (with the non-interactive Agg backend)."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

DEG = np.pi / 180.0
STYLE = {
    "figure.dpi": 110,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "legend.fontsize": 8,
    "axes.titlesize": 10,
    "axes.labelsize": 9,
}


def controller_colors(names) -> dict[str, str]:
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    return {n: cycle[i % len(cycle)] for i, n in enumerate(names)}


def save(fig, path_stem: Path, formats=("png",), register: Callable[[str], Path] | None = None) -> list[str]:
    """Save a figure as path_stem.<fmt> for each format; returns the file names."""
    names = []
    for fmt in formats:
        name = f"{path_stem.name}.{fmt}"
        target = register(name) if register else path_stem.with_suffix(f".{fmt}")
        fig.savefig(target, format=fmt, bbox_inches="tight")
        names.append(name)
    plt.close(fig)
    return names


def inputs_figure(result):
    """The paper's Fig. 2: path with the travelled trajectory, speed and steering angle."""
    ts = result.timeseries
    names = list(dict.fromkeys(ts["controller"]))
    colors = controller_colors(names)
    with plt.rc_context(STYLE):
        fig = plt.figure(figsize=(10, 6.2))
        gs = fig.add_gridspec(2, 2, width_ratios=[1.05, 1.0])
        ax_p = fig.add_subplot(gs[:, 0])
        ax_v = fig.add_subplot(gs[0, 1])
        ax_d = fig.add_subplot(gs[1, 1], sharex=ax_v)
        if result.path_xy is not None:
            ax_p.plot(*result.path_xy, color="0.6", lw=4, alpha=0.5, label="planned path")
        drawn = {}
        for n in names:
            x, y = result.trajectories[n]
            key = (round(float(x[-1]), 6), round(float(y[-1]), 6))
            if key in drawn:
                continue
            drawn[key] = n
            ax_p.plot(x, y, lw=1.2, color=colors[n], label=f"travelled ({n})")
        x0, y0 = result.trajectories[names[0]]
        ax_p.plot(x0[0], y0[0], "ko", ms=5, label="start")
        ax_p.set_aspect("equal", adjustable="datalim")
        ax_p.set_xlabel("x [m]")
        ax_p.set_ylabel("y [m]")
        ax_p.set_title("(a) path and travelled trajectory")
        ax_p.legend(loc="best")
        first = ts[ts["controller"] == names[0]]
        ax_v.plot(first["time_s"], first["v_m_s"], color="k", lw=1.3)
        ax_v.set_ylabel("speed v [m/s]")
        ax_v.set_title("(b) speed and steering angle commanded by the planner")
        seen = {}
        for n in names:
            d = ts[ts["controller"] == n]
            key = tuple(np.round(d["delta_rad"].to_numpy()[::50], 12))
            if key in seen:
                continue
            seen[key] = n
            ax_d.plot(d["time_s"], d["delta_rad"] / DEG, lw=1.2, color=colors[n],
                      label=f"delta ({n})" if len(names) > 1 else "delta")
        ax_d.set_ylabel("steering angle delta [deg]")
        ax_d.set_xlabel("time t [s]")
        if len(seen) > 1:
            ax_d.legend(loc="best")
        fig.suptitle(result.scenario.title or "inputs", fontsize=11)
        fig.tight_layout()
    return fig


def _bound_lines(ax, bounds: pd.DataFrame | None, controller: str, quantity: str, color: str, scale: float,
                 t0: float, t1: float):
    """Horizontal +-bound lines from the settle time, as the paper's |theta|max in its Fig. 3(a).

    The paper's bound is dashed, the tight bound dotted; both with the a posteriori
    disturbance supremum. Zero-width bounds (exact FL-PD) are not drawn.
    """
    if bounds is None or bounds.empty:
        return
    sel = bounds[(bounds["controller"] == controller) & (bounds["quantity"] == quantity)
                 & (bounds["supremum"] == "a_posteriori")]
    unit = "deg" if quantity == "theta" else "deg/s"
    for family, ls, label in (("paper", "--", "paper"), ("tight", ":", "tight")):
        row = sel[sel["family"] == family]
        if row.empty or pd.isna(row["ultimate_bound"].iloc[0]) or row["ultimate_bound"].iloc[0] <= 0:
            continue
        b = row["ultimate_bound"].iloc[0] / scale
        ax.hlines([b, -b], t0, t1, colors=color, linestyles=ls, lw=1.1,
                  label=f"{controller} {label} bound ±{b:.3g} {unit}")


def response_figure(result, column: str, ylabel: str, scale: float, title: str, quantity: str | None = None):
    """One quantity over time for all controllers; bound lines for theta and theta_dot."""
    ts = result.timeseries
    names = list(dict.fromkeys(ts["controller"]))
    colors = controller_colors(names)
    bounds = getattr(result, "bounds", None)
    summary = result.summary.set_index("controller")
    T = result.scenario.duration
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(10.5, 4.8))
        drawn: dict[bytes, str] = {}
        for n in names:
            d = ts[ts["controller"] == n]
            y = d[column].to_numpy()
            same = drawn.get(y.tobytes())
            if same is not None:  # identical trajectory (PD ignores model errors): say so, draw once
                ax.plot([], [], lw=1.2, color=colors[same], label=f"{n} (= {same})")
                continue
            drawn[y.tobytes()] = n
            ax.plot(d["time_s"], y / scale, lw=1.2, color=colors[n], label=n)
            if quantity is not None:
                _bound_lines(ax, bounds, n, quantity, colors[n], scale, summary.loc[n, "settle_time_s"], T)
        ax.set_xlabel("time t [s]")
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.set_xlim(0, T)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
        fig.tight_layout()
    return fig


def simulation_figures(result, stem_dir: Path, formats=("png",), register=None) -> list[str]:
    """All figures of a deterministic simulation; returns the file names written."""
    files = []
    files += save(inputs_figure(result), stem_dir / "inputs", formats, register)
    files += save(response_figure(result, "theta_rad", "roll angle theta [deg]", DEG,
                                  "Roll angle (dashed: paper's Theorem 1 bound, dotted: tight bound)", "theta"),
                  stem_dir / "roll", formats, register)
    files += save(response_figure(result, "theta_dot_rad_s", "roll rate dtheta/dt [deg/s]", DEG,
                                  "Roll rate (dashed: paper's Lemma 1 bound, dotted: tight bound)", "theta_dot"),
                  stem_dir / "roll_rate", formats, register)
    files += save(response_figure(result, "tau_Nm", "balancing torque tau [N m]", 1.0, "Balancing torque"),
                  stem_dir / "torque", formats, register)
    return files
