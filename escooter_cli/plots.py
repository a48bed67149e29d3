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


# ----------------------------------------------------------------------------- Monte Carlo


def _grid(n: int):
    cols = min(2, n)
    rows = int(np.ceil(n / cols))
    return rows, cols


def mc_envelope_figure(mc):
    """theta(t): percentile bands of the reservoir runs, the nominal run, the nominal bounds."""
    ts = mc.timeseries
    names = [c.name for c in mc.scenario.controllers]
    colors = controller_colors(names)
    res = ts[ts["run"] >= 0]
    n_res = res["run"].nunique()
    rows, cols = _grid(len(names))
    T = mc.scenario.duration
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(rows, cols, figsize=(6.2 * cols, 3.4 * rows), squeeze=False, sharex=True)
        for ax, n in zip(axes.ravel(), names):
            d = res[res["controller"] == n]
            if not d.empty:
                wide = d.pivot_table(index="time_s", columns="run", values="theta_rad") / DEG
                t = wide.index.to_numpy()
                q = np.nanpercentile(wide.to_numpy(), [0, 5, 50, 95, 100], axis=1)
                ax.fill_between(t, q[0], q[4], color=colors[n], alpha=0.15, lw=0, label="min-max")
                ax.fill_between(t, q[1], q[3], color=colors[n], alpha=0.35, lw=0, label="5-95 %")
                ax.plot(t, q[2], color=colors[n], lw=1.0, label="median")
            nom = ts[(ts["run"] == -1) & (ts["controller"] == n)]
            ax.plot(nom["time_s"], nom["theta_rad"] / DEG, "k--", lw=0.9, label="nominal")
            settle = mc.nominal.summary.set_index("controller").loc[n, "settle_time_s"]
            _bound_lines(ax, mc.nominal.bounds, n, "theta", "0.3", DEG, settle, T)
            ax.set_title(n)
            ax.set_ylabel("roll angle theta [deg]")
            ax.set_xlim(0, T)
            ax.legend(loc="upper right", fontsize=7)
        for ax in axes[-1]:
            ax.set_xlabel("time t [s]")
        for ax in axes.ravel()[len(names):]:
            ax.set_visible(False)
        fig.suptitle(f"Roll angle envelope of {n_res} reservoir runs (of {mc.design.runs}); "
                     f"grey lines: nominal run's paper (dashed) and tight (dotted) bounds", fontsize=10)
        fig.tight_layout()
    return fig


def mc_ecdf_figure(mc):
    """ECDF of measured max |theta| per controller, with ECDFs of the per-run bounds."""
    runs = mc.runs
    names = [c.name for c in mc.scenario.controllers]
    colors = controller_colors(names)
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(9.5, 4.8))
        for n in names:
            g = runs[runs["controller"] == n]
            for col, ls, label in (("theta_max_rad", "-", "measured"),
                                   ("theta_paper_post_bound_rad", "--", "paper bound"),
                                   ("theta_tight_post_bound_rad", ":", "tight bound")):
                x = np.sort(g[col].dropna().to_numpy()) / DEG
                if x.size:
                    ax.step(x, np.arange(1, x.size + 1) / x.size, where="post", color=colors[n], ls=ls, lw=1.2,
                            label=f"{n} {label}")
        ax.set_xlabel("max |theta| after the settle time [deg]")
        ax.set_ylabel("fraction of runs [-]")
        ax.set_title(f"ECDF over {mc.design.runs} runs: measured peak (solid), per-run paper (dashed) and tight "
                     f"(dotted) bounds")
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
        fig.tight_layout()
    return fig


def mc_scatter_figure(mc):
    """Measured max |theta| against each bound family, per run; above y = x means violated."""
    runs = mc.runs
    names = [c.name for c in mc.scenario.controllers]
    colors = controller_colors(names)
    fams = (("paper", "paper (Theorem 1)"), ("l1", "L1 worst case"), ("tight", "tight"))
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(1, 3, figsize=(14, 4.6))
        for ax, (fam, title) in zip(axes, fams):
            col = f"theta_{fam}_post_bound_rad"
            vcol = f"theta_{fam}_post_violated"
            hi = 0.0
            n_viol = 0
            for n in names:
                g = runs[(runs["controller"] == n) & runs[col].notna()]
                x, y = g[col].to_numpy() / DEG, g["theta_max_rad"].to_numpy() / DEG
                ax.scatter(x, y, s=6, alpha=0.5, color=colors[n], label=n, lw=0)
                hi = max(hi, float(np.max(x, initial=0)), float(np.max(y, initial=0)))
                n_viol += int(g[vcol].fillna(False).astype(bool).sum())
            ax.plot([0, hi * 1.05], [0, hi * 1.05], "k-", lw=0.8, label="y = x")
            ax.set_xlim(0, hi * 1.05)
            ax.set_ylim(0, hi * 1.05)
            ax.set_xlabel(f"{title} bound (incl. free response) [deg]")
            ax.set_ylabel("measured max |theta| [deg]")
            ax.set_title(f"{title}: {n_viol} violation(s)")
        axes[0].legend(loc="upper left", fontsize=7)
        fig.suptitle(f"Measured peak against bound, one point per run and controller ({mc.design.runs} runs)",
                     fontsize=10)
        fig.tight_layout()
    return fig


def mc_convergence_figure(mc):
    """Running mean of max |theta| and running violation / fall probabilities with 95 % bands."""
    from .stats import Z95, wilson_interval

    runs = mc.runs
    names = [c.name for c in mc.scenario.controllers]
    colors = controller_colors(names)
    with plt.rc_context(STYLE):
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(13, 4.4))
        for n in names:
            g = runs[runs["controller"] == n].sort_values("run")
            x = g["theta_max_rad"].to_numpy() / DEG
            k = np.arange(1, x.size + 1)
            mean = np.cumsum(x) / k
            var = np.maximum(np.cumsum(x * x) / k - mean**2, 0.0) * k / np.maximum(k - 1, 1)
            half = Z95 * np.sqrt(var / k)
            a1.plot(k, mean, color=colors[n], lw=1.1, label=n)
            a1.fill_between(k, mean - half, mean + half, color=colors[n], alpha=0.2, lw=0)
            v = g["theta_paper_post_violated"].fillna(False).astype(float).to_numpy()
            p = np.cumsum(v) / k
            lo, hi = wilson_interval(np.cumsum(v), k)
            a2.plot(k, p, color=colors[n], lw=1.1, label=f"{n}: paper bound on |theta| violated")
            a2.fill_between(k, lo, hi, color=colors[n], alpha=0.15, lw=0)
            f = g["fallen"].astype(float).to_numpy()
            if f.any():
                a2.plot(k, np.cumsum(f) / k, color=colors[n], ls="--", lw=1.0, label=f"{n}: fell")
        for ax in (a1, a2):
            ax.set_xscale("log")
            ax.set_xlabel("number of runs [-]")
        a1.set_ylabel("running mean of max |theta| [deg]")
        a1.set_title("Running mean with 95 % interval (s / sqrt n)")
        a2.set_ylabel("running probability [-]")
        a2.set_title("Running probabilities with 95 % Wilson intervals")
        a1.legend(fontsize=7)
        a2.legend(fontsize=7)
        fig.tight_layout()
    return fig


def mc_sensitivity_figure(mc):
    """Spearman rank correlation of each sampled input with max |theta| and peak |tau|."""
    sens = mc.sensitivity
    names = [c.name for c in mc.scenario.controllers if c.name in set(sens["controller"])]
    if not names:
        return None
    with plt.rc_context(STYLE):
        n_in = max(sens.groupby("controller")["input"].nunique())
        fig, axes = plt.subplots(len(names), 2, figsize=(12, 0.45 * n_in * len(names) + 1.6), squeeze=False)
        for row, n in zip(axes, names):
            for ax, out, label in zip(row, ("theta_max_rad", "tau_peak_Nm"), ("max |theta|", "peak |tau|")):
                s = sens[(sens["controller"] == n) & (sens["output"] == out)].copy()
                s = s.assign(order=s["spearman"].abs().fillna(0)).sort_values("order")
                y = np.arange(len(s))
                rho = s["spearman"].fillna(0).to_numpy()
                lo = s["spearman_low"].fillna(s["spearman"]).fillna(0).to_numpy()
                hi = s["spearman_high"].fillna(s["spearman"]).fillna(0).to_numpy()
                err = np.vstack([np.maximum(rho - lo, 0.0), np.maximum(hi - rho, 0.0)])
                ax.barh(y, rho, xerr=err, color=["tab:red" if r > 0 else "tab:blue" for r in rho], alpha=0.7,
                        capsize=2)
                ax.set_yticks(y, [lab.replace(f"controllers.{n}.", "") for lab in s["input"]], fontsize=7)
                ax.axvline(0, color="k", lw=0.6)
                ax.set_xlim(-1, 1)
                ax.set_xlabel(f"Spearman rank correlation with {label} [-]")
                ax.set_title(f"{n}: {label}")
        fig.suptitle(f"Sensitivity ranking ({mc.design.runs} runs; bars: 95 % intervals)", fontsize=10)
        fig.tight_layout()
    return fig


def montecarlo_figures(mc, stem_dir: Path, formats=("png",), register=None) -> list[str]:
    files = simulation_figures(mc.nominal, stem_dir, formats, register)
    for name, make in (("mc_envelope", mc_envelope_figure), ("mc_max_roll_ecdf", mc_ecdf_figure),
                       ("mc_measured_vs_bound", mc_scatter_figure), ("mc_convergence", mc_convergence_figure),
                       ("mc_sensitivity", mc_sensitivity_figure)):
        fig = make(mc)
        if fig is not None:
            files += save(fig, stem_dir / name, formats, register)
    return files
