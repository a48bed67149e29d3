"""Figures. The only module that imports matplotlib (with the non-interactive Agg backend)."""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import Callable

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from . import labels  # noqa: E402
from .pareto import pareto_front  # noqa: E402
from .units import DEG  # noqa: E402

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


def save(fig, path_stem: Path, formats=("png",), register: Callable[[str], Path] | None = None,
         tight: bool = True) -> list[str]:
    """Save a figure as path_stem.<fmt> for each format; returns the file names.
    ``tight``: cropped to what is drawn (one more layout pass; a figure laid out by
    ``tight_layout``, with nothing outside its axes' layout, does without)."""
    names = []
    for fmt in formats:
        name = f"{path_stem.name}.{fmt}"
        target = register(name) if register else path_stem.with_suffix(f".{fmt}")
        fig.savefig(target, format=fmt, bbox_inches="tight" if tight else None)
        names.append(name)
    plt.close(fig)
    return names


def _controller_names(result) -> list[str]:
    """Every controller of a result, in scenario order, whether or not it has samples (a run
    that fell at t = 0 has none)."""
    return [c.name for c in result.scenario.controllers]


def _no_samples_label(result, name: str) -> str:
    """Legend text for a controller without samples: why there is nothing to draw."""
    s = result.summary.set_index("controller")
    if name in s.index and s.loc[name].get("status") == "not computed":
        return f"{name}: not computed (non-finite state), nothing to draw"
    if name in s.index and bool(s.loc[name, "fallen"]):
        return f"{name}: fell at t = {s.loc[name, 'fall_time_s']:.3g} s, no samples"
    return f"{name}: no samples"


def inputs_figure(result):
    """The paper's Fig. 2: path with the travelled trajectory, speed and steering angle."""
    ts = result.timeseries
    names = _controller_names(result)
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
        with_samples = [n for n in names if (ts["controller"] == n).any()]
        if with_samples:
            first = ts[ts["controller"] == with_samples[0]]
            ax_v.plot(first["time_s"], first["v_m_s"], color="k", lw=1.3)
        else:
            for ax in (ax_v, ax_d):
                ax.set_xlim(0, result.scenario.duration)
                ax.text(0.5, 0.5, "no samples: every run ended at t = 0", transform=ax.transAxes, ha="center",
                        va="center", fontsize=9, color="0.3")
        ax_v.set_ylabel("speed v [m/s]")
        dist = result.scenario.disturbances
        if dist is not None and dist.shimmy_amplitude_deg != 0:
            ax_v.set_title("(b) speed, and the planner's steering angle plus the shimmy")
        else:
            ax_v.set_title("(b) speed and steering angle commanded by the planner")
        seen = {}
        for n in with_samples:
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


ZERO_BOUND = 1e-12  # [rad or rad/s]: an ultimate bound below this is zero up to round-off


def _bound_lines(ax, bounds: pd.DataFrame | None, controller: str, quantity: str, color: str, scale: float,
                 t0: float, t1: float, center: tuple[np.ndarray, np.ndarray] | None = None):
    """Horizontal +-bound lines from the settle time, as the paper's |theta|max in its Fig. 3(a).

    The paper's bound is dashed, the tight bound dotted; both with the a posteriori
    disturbance supremum. Zero-width bounds (exact FL-PD) are not drawn. For the lean
    reference the bounds are on the tracking error, so they are drawn around ``center``
    (time, reference) instead of around zero.
    """
    if bounds is None or bounds.empty:
        return
    sel = bounds[(bounds["controller"] == controller) & (bounds["quantity"] == quantity)
                 & (bounds["supremum"] == "a_posteriori")]
    unit = "deg" if quantity == "theta" else "deg/s"
    for family, ls, label in (("paper", "--", "paper"), ("tight", ":", "tight")):
        row = sel[sel["family"] == family]
        # zero bounds (exact FL-PD) come out as round-off, ~1e-15: not drawn
        if row.empty or pd.isna(row["ultimate_bound"].iloc[0]) or row["ultimate_bound"].iloc[0] <= ZERO_BOUND:
            continue
        b = row["ultimate_bound"].iloc[0] / scale
        if center is None:
            ax.hlines([b, -b], t0, t1, colors=color, linestyles=ls, lw=1.1,
                      label=f"{controller} {label} bound ±{b:.3g} {unit}")
        else:
            t, c = center
            keep = t >= t0
            ax.plot(t[keep], c[keep] / scale + b, color=color, ls=ls, lw=1.1,
                    label=f"{controller} {label} bound: reference ±{b:.3g} {unit}")
            ax.plot(t[keep], c[keep] / scale - b, color=color, ls=ls, lw=1.1)


def response_figure(result, column: str, ylabel: str, scale: float, title: str, quantity: str | None = None):
    """One quantity over time for all controllers; bound lines for theta and theta_dot."""
    ts = result.timeseries
    names = _controller_names(result)
    colors = controller_colors(names)
    bounds = getattr(result, "bounds", None)
    summary = result.summary.set_index("controller")
    T = result.scenario.duration
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(10.5, 4.8))
        drawn: dict[bytes, str] = {}
        for n in names:
            d = ts[ts["controller"] == n]
            if d.empty:  # a run that ended at once: say so in the legend, draw nothing
                ax.plot([], [], lw=1.2, ls=":", color=colors[n], label=_no_samples_label(result, n))
                continue
            y = d[column].to_numpy()
            same = drawn.get(y.tobytes())
            if same is not None:  # identical trajectory (PD ignores model errors): say so, draw once
                ax.plot([], [], lw=1.2, color=colors[same], label=f"{n} (= {same})")
                continue
            drawn[y.tobytes()] = n
            ax.plot(d["time_s"], y / scale, lw=1.2, color=colors[n], label=n)
            center = None
            if (column in ("theta_rad", "theta_dot_rad_s") and "theta_ref_rad" in d
                    and np.any(d["theta_ref_rad"].to_numpy() != 0)):
                t = d["time_s"].to_numpy()
                ref = d["theta_ref_rad"].to_numpy()
                if column == "theta_dot_rad_s":
                    ref = np.gradient(ref, t)  # the reference's rate, for drawing only
                center = (t, ref)
                ax.plot(t, ref / scale, lw=0.8, ls="-.", color="0.25", zorder=3,
                        label=f"{n} lean reference" + (" rate" if column == "theta_dot_rad_s" else " theta_ref"))
            if quantity is not None and bool(summary.loc[n, "upright_stable"]):  # no bound for an unstable loop
                _bound_lines(ax, bounds, n, quantity, colors[n], scale, summary.loc[n, "settle_time_s"], T,
                             center)
        ax.set_xlabel("time t [s]")
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.set_xlim(0, T)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
        fig.tight_layout()
    return fig


def wheel_figure_wanted(result) -> bool:
    """Whether a simulation has a momentum wheel's speed to draw (and its torque-speed figure)."""
    return any(c.actuator.type == "momentum_wheel" for c in result.scenario.controllers) and \
        "wheel_speed_rpm" in result.timeseries


def wheel_figure(result):
    """Momentum-wheel speed relative to the frame, with each wheel's speed limit."""
    ts = result.timeseries
    wheels = [c for c in result.scenario.controllers if c.actuator.type == "momentum_wheel"]
    if not wheel_figure_wanted(result):
        return None
    colors = controller_colors([c.name for c in result.scenario.controllers])
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(10.5, 4.6))
        for c in wheels:
            d = ts[ts["controller"] == c.name]
            ax.plot(d["time_s"], d["wheel_speed_rpm"], lw=1.2, color=colors[c.name], label=c.name)
            if c.actuator.speed_max_rpm is not None:
                ax.axhline(c.actuator.speed_max_rpm, color=colors[c.name], ls="--", lw=0.9,
                           label=f"{c.name} limit +-{c.actuator.speed_max_rpm:g} rpm")
                ax.axhline(-c.actuator.speed_max_rpm, color=colors[c.name], ls="--", lw=0.9)
        ax.set_xlabel("time t [s]")
        ax.set_ylabel("wheel speed relative to the frame [rpm]")
        ax.set_title("Momentum wheel speed (the wheel stores the impulse the frame receives)")
        ax.set_xlim(0, result.scenario.duration)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
        fig.tight_layout()
    return fig


def motor_envelope(actuator, speed_max_rpm: float):
    """(speeds [rpm], driving limit [N m], braking limit [N m]) of a momentum wheel's
    actuator up to speed_max_rpm: its motor's curve times its scale, or the flat
    torque_max (None for an unlimited wheel)."""
    if actuator.motor is not None:
        sp, tq = actuator.motor.knots()
        w = np.unique(np.concatenate([np.linspace(0.0, speed_max_rpm, 200), [x for x in sp if x <= speed_max_rpm]]))
        drive = np.interp(w, sp, np.asarray(tq) * actuator.motor.scale)
        return w, drive, np.full_like(w, actuator.motor.peak_torque)
    if actuator.torque_max is None:
        return None
    w = np.array([0.0, speed_max_rpm])
    return w, np.full(2, actuator.torque_max), np.full(2, actuator.torque_max)


def torque_speed_figure(scenario, ts: pd.DataFrame, what: str = "the run"):
    """|tau| against |wheel speed| of every recorded point of each momentum wheel, over its
    envelope: the motor's curve where it drives the wheel (p = t_m w > 0), its peak torque
    where it brakes, the speed limit."""
    wheels = [c for c in scenario.controllers if c.actuator.type == "momentum_wheel"]
    if not wheels or "wheel_speed_rpm" not in ts:
        return None
    rows, cols = _grid(len(wheels))
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(rows, cols, figsize=(6.2 * cols, 4.4 * rows), squeeze=False)
        for ax, c in zip(axes.ravel(), wheels):
            d = ts[ts["controller"] == c.name]
            w, tau = d["wheel_speed_rpm"].to_numpy(), d["tau_Nm"].to_numpy()
            if w.size > 200_000:   # a readable cloud: every k-th point
                k = -(-w.size // 200_000)
                w, tau = w[::k], tau[::k]
            drive = -tau * w > 0    # the motor's power t_m w, t_m = -tau
            ax.plot(np.abs(w[~drive]), np.abs(tau[~drive]), ".", ms=1.5, color="tab:blue", alpha=0.4,
                    label="braking (p <= 0)", rasterized=True)
            ax.plot(np.abs(w[drive]), np.abs(tau[drive]), ".", ms=1.5, color="tab:red", alpha=0.4,
                    label="driving (p > 0)", rasterized=True)
            top = max(float(np.abs(w).max(initial=0.0)), 1.0) * 1.1
            lim = c.actuator.speed_max_rpm
            env = motor_envelope(c.actuator, lim if lim is not None else top)
            if env is not None:
                ax.plot(env[0], env[1], "k-", lw=1.3, label="limit, driving")
                ax.plot(env[0], env[2], "k--", lw=1.0, label="limit, braking")
            if lim is not None:
                ax.axvline(lim, color="k", ls=":", lw=1.0, label=f"speed limit {lim:g} rpm")
            ax.set_xlim(0, max(top, lim * 1.05 if lim is not None else 0.0))
            ax.set_ylim(bottom=0)
            ax.set_xlabel("|wheel speed relative to the frame| [rpm]")
            ax.set_ylabel("|motor torque| [N m]")
            ax.set_title(f"{c.name}: operating points of {what}", fontsize=10)
            ax.legend(loc="center right", fontsize=8, markerscale=6)
        for ax in axes.ravel()[len(wheels):]:
            ax.set_visible(False)
        fig.suptitle("Momentum wheel: torque against speed, on the motor's envelope")
        fig.tight_layout()
    return fig


def simulation_figure_list(result) -> list[tuple[str, Callable]]:
    """The figures of a deterministic simulation: (file stem, a callable making the figure,
    or None when there is nothing to draw), in the order they are written."""
    def torque_speed():
        return torque_speed_figure(result.scenario, result.timeseries) if wheel_figure_wanted(result) else None

    return [
        ("wheel_speed", lambda: wheel_figure(result)),
        ("torque_speed", torque_speed),
        ("inputs", lambda: inputs_figure(result)),
        ("roll", lambda: response_figure(result, "theta_rad", "roll angle theta [deg]", DEG,
                                         "Roll angle (dashed: paper's Theorem 1 bound, dotted: tight bound)",
                                         "theta")),
        ("roll_rate", lambda: response_figure(result, "theta_dot_rad_s", "roll rate dtheta/dt [deg/s]", DEG,
                                              "Roll rate (dashed: paper's Lemma 1 bound, dotted: tight bound)",
                                              "theta_dot")),
        ("torque", lambda: response_figure(result, "tau_Nm", "balancing torque tau [N m]", 1.0, "Balancing torque")),
    ]


def render(figures: list[tuple[str, Callable]], stem_dir: Path, formats=("png",), register=None) -> list[str]:
    """Make and save each figure of a list of (file stem, maker): a simulation's or a Monte
    Carlo study's, each laid out by ``tight_layout`` (saved without the extra cropping
    pass); returns the file names written."""
    files = []
    for name, make in figures:
        fig = make()
        if fig is not None:
            files += save(fig, stem_dir / name, formats, register, tight=False)
    return files


def simulation_figures(result, stem_dir: Path, formats=("png",), register=None) -> list[str]:
    """All figures of a deterministic simulation; returns the file names written."""
    return render(simulation_figure_list(result), stem_dir, formats, register)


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


def _thin(n: int, log: bool = False) -> np.ndarray:
    """Indices of at most FIGURE_POINTS of n points to draw (all of them for a smaller study)."""
    from .store import FIGURE_POINTS

    if n <= FIGURE_POINTS:
        return np.arange(n)
    pts = np.geomspace(1, n, FIGURE_POINTS) if log else np.linspace(1, n, FIGURE_POINTS)
    return np.unique(np.round(pts).astype(np.int64)) - 1


def mc_ecdf_figure(mc):
    """ECDF of measured max |theta| per controller, with ECDFs of the per-run bounds."""
    from .store import figure_column

    names = [c.name for c in mc.scenario.controllers]
    colors = controller_colors(names)
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(9.5, 4.8))
        for n in names:
            for col, ls, label in (("theta_max_rad", "-", "measured"),
                                   ("theta_paper_post_bound_rad", "--", "paper bound"),
                                   ("theta_tight_post_bound_rad", ":", "tight bound")):
                x = figure_column(mc.runs, col, n)   # one column at a time
                x = np.sort(x[~np.isnan(x)]) / DEG
                if x.size:
                    k = _thin(x.size)  # a large study's ECDF at evenly spaced ranks
                    ax.step(x[k], (k + 1) / x.size, where="post", color=colors[n], ls=ls, lw=1.2,
                            label=f"{n} {label}")
        ax.set_xlabel(labels.label("theta_max", " after the settle time", plain=True))
        ax.set_ylabel("fraction of runs [-]")
        ax.set_title(f"ECDF over {mc.design.runs} runs: measured peak (solid), per-run paper (dashed) and tight "
                     f"(dotted) bounds")
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
        fig.tight_layout()
    return fig


def mc_scatter_figure(mc):
    """Measured max |theta| against each bound family, per run; above y = x means violated."""
    from .store import FIGURE_POINTS, figure_column

    fams = (("paper", "paper (Theorem 1)"), ("l1", "L1 worst case"), ("tight", "tight"))
    names = [c.name for c in mc.scenario.controllers]

    colors = controller_colors(names)
    stride = max(1, -(-mc.design.runs // FIGURE_POINTS))  # every stride-th run of a large study is drawn
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(1, 3, figsize=(14, 4.6))
        for ax, (fam, title) in zip(axes, fams):
            col = f"theta_{fam}_post_bound_rad"
            vcol = f"theta_{fam}_post_violated"
            hi = 0.0
            n_viol = 0
            for n in names:
                # every run of the controller (computed or not), a column at a time
                x = figure_column(mc.runs, col, n, computed=False)
                known = ~np.isnan(x)
                x = x[known] / DEG
                y = figure_column(mc.runs, "theta_max_rad", n, computed=False)[known] / DEG
                hi = max(hi, float(np.max(x, initial=0)), float(np.max(y, initial=0)))
                x, y = x[::stride], y[::stride]
                ax.scatter(x, y, s=6, alpha=0.5, color=colors[n], label=n, lw=0)
                v = figure_column(mc.runs, vcol, n, computed=False)[known]
                n_viol += int(np.sum(v == 1.0))
                del x, y, v, known
            ax.plot([0, hi * 1.05], [0, hi * 1.05], "k-", lw=0.8, label="y = x")
            ax.set_xlim(0, hi * 1.05)
            ax.set_ylim(0, hi * 1.05)
            ax.set_xlabel(f"{title} bound (incl. free response) [deg]")
            ax.set_ylabel("measured " + labels.label("theta_max", plain=True))
            ax.set_title(f"{title}: {n_viol} violation(s)")
        axes[0].legend(loc="upper left", fontsize=7)
        shown = f"every {stride}th of {mc.design.runs} runs drawn, all counted" if stride > 1 else \
            f"{mc.design.runs} runs"
        fig.suptitle(f"Measured peak against bound, one point per run and controller ({shown})", fontsize=10)
        fig.tight_layout()
    return fig


def mc_convergence_figure(mc):
    """Running mean of max |theta| and running violation / fall probabilities with 95 % bands."""
    from .stats import Z95, wilson_interval

    from .store import figure_column

    names = [c.name for c in mc.scenario.controllers]
    colors = controller_colors(names)
    with plt.rc_context(STYLE):
        fig, (a1, a2) = plt.subplots(1, 2, figsize=(13, 4.4))
        for n in names:
            # one column at a time, in run order
            x = figure_column(mc.runs, "theta_max_rad", n) / DEG
            t = _thin(x.size, log=True)  # a large study's curves at log-spaced run counts
            # the running sums over every run, kept at the drawn counts only (a large study's
            # curves cost the drawn points, not arrays of the runs)
            k = np.arange(1, x.size + 1)[t]
            mean = np.cumsum(x)[t] / k
            var = np.maximum(np.cumsum(x * x)[t] / k - mean**2, 0.0) * k / np.maximum(k - 1, 1)
            half = Z95 * np.sqrt(var / k)
            a1.plot(k, mean, color=colors[n], lw=1.1, label=n)
            a1.fill_between(k, mean - half, mean + half, color=colors[n], alpha=0.2, lw=0)
            v = figure_column(mc.runs, "theta_paper_post_violated", n)
            v = np.cumsum(np.where(np.isnan(v), 0.0, v))[t]   # a run without a verdict: not a violation
            lo, hi = wilson_interval(v, k)
            a2.plot(k, v / k, color=colors[n], lw=1.1, label=f"{n}: paper bound on |theta| violated")
            a2.fill_between(k, lo, hi, color=colors[n], alpha=0.15, lw=0)
            f = figure_column(mc.runs, "fallen", n)
            if f.any():
                a2.plot(k, np.cumsum(f)[t] / k, color=colors[n], ls="--", lw=1.0, label=f"{n}: fell")
            del x, f
        for ax in (a1, a2):
            ax.set_xscale("log")
            ax.set_xlabel("number of runs [-]")
        a1.set_ylabel("running mean of " + labels.label("theta_max", plain=True))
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
        # each row: its bars, and room for its title and axis label (one input is one bar)
        fig, axes = plt.subplots(len(names), 2, figsize=(12, (0.45 * n_in + 1.1) * len(names) + 0.5), squeeze=False)
        for row, n in zip(axes, names):
            for ax, out, label in zip(row, ("theta_max_rad", "tau_peak_Nm"),
                                         (labels.label("theta_max", plain=True, unit=False),
                                          labels.label("tau_peak", plain=True, unit=False))):
                s = sens[(sens["controller"] == n) & (sens["output"] == out)].copy()
                if len(s) and s["spearman"].isna().all():
                    note = ax.text(0.5, 0.5, f"{label} has one value in every run: no input ranks it",
                                   ha="center", va="center", transform=ax.transAxes, fontsize=8, color="0.3",
                                   bbox={"facecolor": "white", "edgecolor": "0.8"})
                    note.set_in_layout(False)     # inside the axes; not a decoration to make room for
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


SOBOL_OUTPUTS = (("theta_max_rad", "max |theta|"), ("theta_dot_max_rad_s", "max |theta_dot|"),
                 ("tau_peak_Nm", "peak |tau|"), ("fallen", "fall indicator"))


def mc_sobol_figure(mc):
    """First-order (S1) and total (ST) Sobol indices with their 95 % intervals, per
    controller and output; estimates below 0 drawn as estimated, hatched."""
    sens = mc.sensitivity
    if "S1" not in sens.columns:
        return None
    names = [c.name for c in mc.scenario.controllers if c.name in set(sens["controller"])]
    if not names:
        return None
    n_in = int(sens.groupby("controller")["input"].nunique().max())
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(len(names), len(SOBOL_OUTPUTS), figsize=(16, (0.5 * n_in + 1.3) * len(names) + 1.0),
                                 squeeze=False, sharey="row")
        negative = False
        for row, n in zip(axes, names):
            g = sens[sens["controller"] == n]
            inputs = list(dict.fromkeys(g["input"]))
            y = np.arange(len(inputs))[::-1]
            for ax, (out, label) in zip(row, SOBOL_OUTPUTS):
                s = g[g["output"] == out].set_index("input").reindex(inputs)
                ax.set_title(f"{n}: {label}")
                ax.axvline(0, color="k", lw=0.6)
                if s["S1"].isna().all():
                    note = str(s["sobol_note"].dropna().iloc[0]) if s["sobol_note"].notna().any() else "not computed"
                    ax.text(0.5, 0.5, textwrap.fill(note, 34), transform=ax.transAxes, ha="center", va="center",
                            fontsize=8)
                    ax.set_xlim(-0.1, 1.05)
                else:
                    for off, col, colour, lab in ((0.18, "S1", "tab:blue", "S1 (first order)"),
                                                  (-0.18, "ST", "tab:orange", "ST (total)")):
                        v = s[col].to_numpy(float)
                        lo, hi = s[f"{col}_low"].to_numpy(float), s[f"{col}_high"].to_numpy(float)
                        err = np.vstack([np.maximum(v - lo, 0.0), np.maximum(hi - v, 0.0)])
                        bars = ax.barh(y + off, v, height=0.34, xerr=err, color=colour, alpha=0.8, capsize=2,
                                       label=lab, error_kw={"lw": 0.8})
                        for b, val in zip(bars, v):
                            if val < 0:
                                b.set_hatch("////")
                                b.set_edgecolor("k")
                                negative = True
                    lo = float(np.nanmin(s[["S1_low", "ST_low"]].to_numpy(float)))
                    hi = float(np.nanmax(s[["S1_high", "ST_high"]].to_numpy(float)))
                    ax.set_xlim(min(-0.05, lo - 0.03), max(1.0, hi + 0.03))
                ax.set_xlabel("Sobol index [-]")
                ax.set_yticks(y, [lab.replace(f"controllers.{n}.", "") for lab in inputs], fontsize=7)
            row[0].legend(loc="lower right", fontsize=7)
        runs = mc.design.runs
        base = mc.design.saltelli.base_runs if mc.design.saltelli is not None else runs
        title = (f"Sobol indices from {base} base samples ({runs} runs); bars: BCa bootstrap 95 % intervals; "
                 f"a fall enters max |theta| at the fall angle")
        if negative:
            title += "\nhatched: estimated below 0, shown as estimated (an effect too small to resolve)"
        fig.suptitle(title, fontsize=10)
        fig.tight_layout()
    return fig


def rare_event_figure(rare):
    """P(metric > b) at every level of each subset simulation, the estimate and its 95 %
    interval at the event's threshold; one panel per event."""
    lev, tab = rare.levels, rare.table
    if tab.empty:
        return None
    events = list(dict.fromkeys(tab["event"]))
    names = list(dict.fromkeys(tab["controller"]))
    colors = controller_colors([c.name for c in rare.scenario.controllers])
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(1, len(events), figsize=(5.6 * len(events), 4.4), squeeze=False)
        for ax, ev in zip(axes[0], events):
            for n in names:
                g = lev[(lev["controller"] == n) & (lev["event"] == ev)].sort_values("level")
                r = tab[(tab["controller"] == n) & (tab["event"] == ev)].iloc[0]
                inter = g[~g["final"].astype(bool)]
                ax.plot(inter["threshold"], inter["probability"], "o-", color=colors[n], ms=4, lw=1.0,
                        label=f"{n}: levels")
                if r["resolved"]:
                    p = r["probability"]
                    ax.errorbar([r["threshold"]], [p], yerr=[[p - r["ci_low"]], [r["ci_high"] - p]], fmt="s",
                                color=colors[n], capsize=4, ms=6,
                                label=f"{n}: P = {p:.3g} [{r['ci_low']:.3g}, {r['ci_high']:.3g}]")
                    if len(inter):
                        ax.plot([inter["threshold"].iloc[-1], r["threshold"]], [inter["probability"].iloc[-1], p],
                                ":", color=colors[n], lw=1.0)
                else:
                    ax.plot([r["threshold"]], [r["probability_below"]], "v", color=colors[n], ms=8,
                            label=f"{n}: P < {r['probability_below']:.3g} (not resolved)")
                ax.axvline(r["threshold"], color="0.4", lw=0.8, ls="--")
            ax.set_yscale("log")
            ax.set_xlabel(str(lev[lev["event"] == ev]["quantity"].iloc[0]))
            ax.set_ylabel("probability of exceeding [-]")
            ax.set_title(f"P({ev})", fontsize=9)
            ax.legend(fontsize=7, loc="lower left")
        per = int(tab["runs_per_level"].iloc[0])
        fig.suptitle(f"Subset simulation, {per} runs per level: each level's threshold and P(metric > it); "
                     f"dashed: the event's threshold", fontsize=10)
        fig.tight_layout()
    return fig


def rare_figures(rare, stem_dir: Path, formats=("png",), register=None) -> list[str]:
    fig = rare_event_figure(rare)
    return save(fig, stem_dir / "rare_events", formats, register) if fig is not None else []


def montecarlo_figure_list(mc) -> list[tuple[str, Callable]]:
    """The figures of a Monte Carlo study (its nominal run's first): (file stem, maker)."""
    return simulation_figure_list(mc.nominal) + [
        ("mc_envelope", lambda: mc_envelope_figure(mc)), ("mc_max_roll_ecdf", lambda: mc_ecdf_figure(mc)),
        ("mc_measured_vs_bound", lambda: mc_scatter_figure(mc)), ("mc_convergence", lambda: mc_convergence_figure(mc)),
        ("mc_sensitivity", lambda: mc_sensitivity_figure(mc)), ("mc_sobol", lambda: mc_sobol_figure(mc)),
        ("mc_torque_speed", lambda: torque_speed_figure(mc.scenario, mc.timeseries,
                                                        "the nominal and the kept sampled runs"))]


def montecarlo_figures(mc, stem_dir: Path, formats=("png",), register=None) -> list[str]:
    return render(montecarlo_figure_list(mc), stem_dir, formats, register)


# ----------------------------------------------------------------------------- sweeps


def _edges(values: np.ndarray, log: bool) -> np.ndarray:
    v = np.asarray(values, float)
    if v.size == 1:
        return np.array([v[0] * 0.9, v[0] * 1.1]) if v[0] else np.array([-0.5, 0.5])
    if log:
        lv = np.log(v)
        mid = 0.5 * (lv[1:] + lv[:-1])
        return np.exp(np.concatenate([[lv[0] - (mid[0] - lv[0])], mid, [lv[-1] + (lv[-1] - mid[-1])]]))
    mid = 0.5 * (v[1:] + v[:-1])
    return np.concatenate([[v[0] - (mid[0] - v[0])], mid, [v[-1] + (v[-1] - mid[-1])]])


def _is_log(v: np.ndarray) -> bool:
    v = np.asarray(v, float)
    if v.size < 3 or np.any(v <= 0):
        return False
    return np.allclose(np.diff(np.log(v)), np.diff(np.log(v))[0], rtol=1e-6) and not np.allclose(
        np.diff(v), np.diff(v)[0], rtol=1e-6)


GAIN_PANELS = (
    ("theta_max_q95_rad", DEG, "measured " + labels.label("theta_max", ", 95 % quantile", plain=True), "viridis"),
    ("theta_paper_bound_q95_rad", DEG, "paper's |theta|max (Theorem 1) [deg]", "viridis"),
    ("theta_tight_bound_q95_rad", DEG, "tight bound on |theta| [deg]", "viridis"),
    ("ratio_measured_paper_q95", 1.0, "measured / paper bound, 95 % quantile [-]", "coolwarm"),
    ("tau_peak_q95_Nm", 1.0, labels.label("tau_peak", ", 95 % quantile", plain=True), "magma"),
    ("theta_paper_violation_rate", 1.0, "share of runs exceeding the paper's bound [-]", "Reds"),
)
#: the linearised loop's stability margins, one map each (escooter_cli.margins)
MARGIN_PANELS = (
    ("phase_margin_deg", 1.0, "phase margin [deg]", "viridis"),
    ("delay_margin_s", 1e-3, "delay margin [ms]", "viridis"),
    ("gain_margin_nearer_db", 1.0, "gain margin: the smaller of the tolerated gain reduction and increase [dB]",
     "viridis"),
)


def _with_nearer_gain_margin(t: pd.DataFrame) -> pd.DataFrame:
    """The smallest change of the loop gain, down or up, that destabilises the upright [dB]."""
    if "gain_margin_low_db" not in t:
        return t
    return t.assign(gain_margin_nearer_db=np.minimum(-t["gain_margin_low_db"].to_numpy(float),
                                                     t["gain_margin_high_db"].to_numpy(float)))


def sweep_gain_figure(result, controller: str):
    """Six K_p x K_d maps for one controller; unstable-upright cells hatched, own gains starred."""
    from matplotlib.patches import Rectangle

    t = _with_nearer_gain_margin(result.table[result.table["controller"] == controller])
    panels = GAIN_PANELS + tuple(p for p in MARGIN_PANELS if p[0] in t)
    kp, kd = result.axes["kp_Nm_rad"], result.axes["kd_Nms_rad"]
    logx, logy = _is_log(kp), _is_log(kd)
    ex, ey = _edges(kp, logx), _edges(kd, logy)
    own = result.scenario.controller(controller)
    # the grid cell of every row, and the cells whose upright is unstable (the same for every panel)
    ii = np.abs(kd[None, :] - t["kd_Nms_rad"].to_numpy()[:, None]).argmin(axis=1)
    jj = np.abs(kp[None, :] - t["kp_Nm_rad"].to_numpy()[:, None]).argmin(axis=1)
    stable = t["upright_stable"].to_numpy(bool)
    unstable = np.zeros((kd.size, kp.size), bool)
    unstable[ii, jj] = ~stable
    with plt.rc_context(STYLE):
        n_rows = int(np.ceil(len(panels) / 3))
        fig, axes = plt.subplots(n_rows, 3, figsize=(15, 4.3 * n_rows), constrained_layout=True)
        for ax, (col, scale, label, cmap) in zip(axes.ravel(), panels):
            grid = np.full((kd.size, kp.size), np.nan)
            grid[ii[stable], jj[stable]] = t[col].to_numpy(float)[stable] / scale  # inf, nan: left blank
            norm = None
            if col == "ratio_measured_paper_q95":
                from matplotlib.colors import TwoSlopeNorm

                finite = grid[np.isfinite(grid)]
                hi = max(1.05, float(finite.max()) if finite.size else 2.0)
                lo = min(0.95, float(finite.min()) if finite.size else 0.0)
                norm = TwoSlopeNorm(vcenter=1.0, vmin=lo, vmax=hi)
            kw = {}
            if col.endswith("violation_rate"):
                kw = {"vmin": 0.0, "vmax": 1.0}  # a share: 0 is white, 1 is dark
            mesh = ax.pcolormesh(ex, ey, np.ma.masked_invalid(grid), cmap=cmap, norm=norm, shading="flat", **kw)
            fig.colorbar(mesh, ax=ax, shrink=0.9)
            if col == "ratio_measured_paper_q95" and np.isfinite(grid).sum() >= 4:
                try:
                    cs = ax.contour(kp, kd, grid, levels=[1.0], colors="k", linewidths=1.6)
                    ax.clabel(cs, fmt={1.0: "ratio = 1"}, fontsize=8)
                except ValueError:
                    pass
            for i in range(kd.size):
                for j in range(kp.size):
                    if unstable[i, j]:
                        ax.add_patch(Rectangle((ex[j], ey[i]), ex[j + 1] - ex[j], ey[i + 1] - ey[i], fill=False,
                                               hatch="///", edgecolor="0.4", lw=0))
            ax.plot(own.kp, own.kd, marker="*", ms=14, color="w", mec="k", ls="none", label="scenario's gains")
            if logx:
                ax.set_xscale("log")
            if logy:
                ax.set_yscale("log")
            ax.set_xlim(ex[0], ex[-1])
            ax.set_ylim(ey[0], ey[-1])
            ax.set_xlabel(labels.label("kp", plain=True))
            ax.set_ylabel(labels.label("kd", plain=True))
            ax.set_title(label)
        axes[0, 0].legend(loc="upper left", fontsize=7)
        runs = f"{result.runs} runs per point" if result.runs > 1 else "one deterministic run per point"
        fig.suptitle(f"{controller}: gain map ({runs}); hatched: upright unstable in the linearised loop", fontsize=11)
    return fig


def sweep_pareto_figure(result):
    """95 % max |theta| against 95 % peak |tau| for the stable, fall-free points; the
    non-dominated gain pairs (no other pair is better in both) are joined and labelled."""
    t = result.table
    names = list(dict.fromkeys(t["controller"]))
    colors = controller_colors(names)
    with plt.rc_context(STYLE):
        fig, ax = plt.subplots(figsize=(9.5, 6))
        for n in names:
            g = t[(t["controller"] == n) & t["upright_stable"] & (t["fall_rate"] == 0)]
            if g.empty:
                continue
            x = g["tau_peak_q95_Nm"].to_numpy()
            y = g["theta_max_q95_rad"].to_numpy() / DEG
            ax.scatter(x, y, s=10, color=colors[n], alpha=0.35, lw=0)
            f = pareto_front(x, y)
            ax.plot(x[f], y[f], "-o", color=colors[n], ms=4, lw=1.2, label=f"{n}: non-dominated")
            for i in f:
                lab = (f"{g['kp_Nm_rad'].iloc[i]:.4g}/{g['kd_Nms_rad'].iloc[i]:.4g}" if result.kind == "gains"
                       else f"{g[list(result.axes)[0]].iloc[i]:.4g}")
                ax.annotate(lab, (x[i], y[i]), textcoords="offset points", xytext=(4, 3), fontsize=7,
                            color=colors[n])
        ax.set_xlabel(labels.label("tau_peak", ", 95 % quantile over runs", plain=True))
        ax.set_ylabel(labels.label("theta_max", " after the settle time, 95 % quantile", plain=True))
        what = "K_p/K_d" if result.kind == "gains" else result.key
        ax.set_title(f"Roll against torque over the sweep (labels: {what})")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper right")
        else:  # every point unstable or falling: nothing to rank
            ax.text(0.5, 0.5, "no stable, fall-free grid point", transform=ax.transAxes, ha="center", va="center",
                    color="0.3")
        fig.tight_layout()
    return fig


def sweep_param_figure(result, controller: str):
    """Measured peaks, bounds, torque, falls and violations against the swept value."""
    col = list(result.axes)[0]
    t = result.table[result.table["controller"] == controller].sort_values(col)
    runs = f"{result.runs} runs per value" if result.runs > 1 else "one deterministic run per value"
    return _line_figure(t, col, f"{result.key} [scenario units]",
                        f"{controller}: sweep of {result.key} ({runs}); grey: upright unstable")


def sweep_gain_line_figure(result, controller: str):
    """A gain sweep along one axis (K_p at a fixed K_d, or K_d at a fixed K_p): the
    quantities of the gain maps as lines, the scenario's own gain marked."""
    kp, kd = result.axes["kp_Nm_rad"], result.axes["kd_Nms_rad"]
    along_kp = kp.size > 1 or kd.size == 1
    col, fixed = ("kp_Nm_rad", "kd_Nms_rad") if along_kp else ("kd_Nms_rad", "kp_Nm_rad")
    label = "K_p [N m/rad]" if along_kp else "K_d [N m s/rad]"
    fixed_text = (f"K_d = {kd[0]:.4g} N m s/rad" if along_kp else f"K_p = {kp[0]:.4g} N m/rad")
    t = result.table[result.table["controller"] == controller].sort_values(col)
    own = result.scenario.controller(controller)
    runs = f"{result.runs} runs per point" if result.runs > 1 else "one deterministic run per point"
    return _line_figure(t, col, label, f"{controller}: {label.split(' ')[0]} sweep at {fixed_text} ({runs}); "
                                       f"grey: upright unstable",
                        own=own.kp if along_kp else own.kd, log=_is_log(result.axes[col]))


def _line_figure(t, col: str, xlabel: str, title: str, own: float | None = None, log: bool = False):
    """Panels against one swept value: roll with the bounds, torque (and wheel speed), falls
    with their interval, the share of runs exceeding each bound and, where the table has
    them, the linearised loop's phase and delay margins and its gain margins."""
    x = t[col].to_numpy()
    stable = t["upright_stable"].to_numpy()
    style = "-o" if x.size > 1 else "o"
    margins = "phase_margin_deg" in t
    with plt.rc_context(STYLE):
        fig, grid = plt.subplots(2, 3 if margins else 2, figsize=(18.5 if margins else 12.5, 8),
                                 constrained_layout=True)
        axes = grid[:, :2]
        a = axes[0, 0]
        a.plot(x, t["theta_max_q95_rad"] / DEG, "k" + style, ms=3, label="measured, 95 % quantile")
        a.plot(x, t["theta_max_max_rad"] / DEG, "k:" if x.size > 1 else "kx", lw=1, label="measured, max over runs")
        for fam, ls in (("paper", "--"), ("l1", "-."), ("tight", ":")):
            a.plot(x, t[f"theta_{fam}_bound_q95_rad"] / DEG, ls if x.size > 1 else "s", lw=1.4, ms=4,
                   label=f"{fam} bound (95 % quantile)")
        a.set_ylabel(labels.label("theta_max", plain=True))
        a.set_title("Roll angle after the settle time")
        a.legend(fontsize=7)
        b = axes[0, 1]
        b.plot(x, t["tau_peak_q95_Nm"], style, ms=3,
               label=labels.label("tau_peak", ", 95 % quantile", plain=True, unit=False))
        b.plot(x, t["tau_rms_q95_Nm"], "-s" if x.size > 1 else "s", ms=3,
               label=labels.label("tau_rms", ", 95 % quantile", plain=True, unit=False))
        b.set_ylabel("torque [N m]")
        b.set_title("Balancing torque" + (" and wheel speed use" if "wheel_speed_use_q95" in t else ""))
        b.legend(fontsize=7, loc="upper left")
        if "wheel_speed_use_q95" in t:
            b2 = b.twinx()
            b2.plot(x, t["wheel_speed_use_q95"], "-^" if x.size > 1 else "^", ms=3, color="tab:green",
                    label="wheel speed / limit, 95 % quantile")
            b2.axhline(1.0, color="tab:green", ls=":", lw=0.9)
            b2.set_ylabel("wheel speed use [-]")
            b2.legend(fontsize=7, loc="upper right")
        c = axes[1, 0]
        c.plot(x, t["fall_rate"], style, ms=3, color="tab:red", label="fall rate")
        if x.size > 1:
            c.fill_between(x, t["fall_rate_low"], t["fall_rate_high"], color="tab:red", alpha=0.2, lw=0,
                           label="95 % Wilson interval")
        else:
            c.errorbar(x, t["fall_rate"], yerr=[t["fall_rate"] - t["fall_rate_low"], t["fall_rate_high"] -
                                                t["fall_rate"]], fmt="none", ecolor="tab:red",
                       label="95 % Wilson interval")
        c.set_ylabel("share of runs [-]")
        c.set_ylim(-0.02, 1.02)
        c.set_title("Falls")
        c.legend(fontsize=7)
        d = axes[1, 1]
        for fam in ("paper", "l1", "tight"):
            d.plot(x, t[f"theta_{fam}_violation_rate"], style, ms=3, label=f"{fam}")
        d.set_ylabel("share of runs exceeding the bound [-]")
        d.set_title("Violations of the bounds on |theta|")
        d.legend(fontsize=7)
        if margins:
            _margin_panels(grid[0, 2], grid[1, 2], t, x, style)
        for ax in grid.ravel():
            ax.set_xlabel(xlabel)
            if log:
                ax.set_xscale("log")
            if x.size == 1:  # one value: a narrow window around it, not matplotlib's +-0.05
                half = 0.1 * abs(x[0]) if x[0] else 0.5
                ax.set_xlim(x[0] - half, x[0] + half)
            if own is not None:
                ax.axvline(own, color="0.3", ls="--", lw=0.8, label="_scenario's gain")
            for xi, s in zip(x, stable):
                if not s:
                    ax.axvspan(xi, xi, color="0.5", alpha=0.6)
            if (~stable).any() and x.size > 1:
                ax.fill_between(x, 0, 1, where=~stable, transform=ax.get_xaxis_transform(), color="0.5",
                                alpha=0.25, lw=0, hatch="///")
        fig.suptitle(title + ("; dashed: the scenario's gain" if own is not None else ""), fontsize=11)
    return fig


def _margin_panels(e, f, t, x, style) -> None:
    """Phase margin (and delay margin on a second axis) and the two gain margins against the
    swept value; no upper gain bound is marked at the top of its panel."""
    e.plot(x, t["phase_margin_deg"], style, ms=3, color="tab:blue", label="phase margin")
    e.set_ylabel("phase margin [deg]", color="tab:blue")
    e.set_title("Stability margins of the linearised loop")
    e2 = e.twinx()
    e2.plot(x, t["delay_margin_s"] * 1e3, "-s" if x.size > 1 else "s", ms=3, color="tab:purple",
            label="delay margin")
    e2.set_ylabel("delay margin [ms]", color="tab:purple")
    e.legend(fontsize=7, loc="upper left")
    e2.legend(fontsize=7, loc="upper right")
    low = t["gain_margin_low_db"].to_numpy(float)
    high = t["gain_margin_high_db"].to_numpy(float)
    f.plot(x, low, style, ms=3, color="tab:orange", label="gain reduction tolerated (lower margin)")
    fin = np.isfinite(high)
    f.plot(x[fin], high[fin], "-^" if x.size > 1 else "^", ms=3, color="tab:brown",
           label="gain increase tolerated (upper margin)")
    if (~fin & np.isfinite(low)).any():
        f.plot(x[~fin & np.isfinite(low)], np.ones((~fin & np.isfinite(low)).sum()), "^", ms=6, color="tab:brown",
               mfc="none", transform=f.get_xaxis_transform(), clip_on=False)
        f.text(0.01, 0.02, "open triangles at the top: no upper gain bound (any increase is tolerated)",
               transform=f.transAxes,
               fontsize=7, color="tab:brown")
    f.axhline(0.0, color="0.4", lw=0.8)
    f.set_ylabel("gain margin [dB]")
    f.set_title("Gain margins (the loop stays stable between them)")
    f.legend(fontsize=7, loc="upper right")


def sweep_figures(result, stem_dir: Path, formats=("png",), register=None) -> list[str]:
    files = []
    for n in dict.fromkeys(result.table["controller"]):
        if result.kind != "gains":
            fig = sweep_param_figure(result, n)
        elif min(result.axes["kp_Nm_rad"].size, result.axes["kd_Nms_rad"].size) == 1:
            fig = sweep_gain_line_figure(result, n)  # a line of gains: an ordinary sweep, not a map
        else:
            fig = sweep_gain_figure(result, n)
        files += save(fig, stem_dir / f"sweep_{n}", formats, register)
    files += save(sweep_pareto_figure(result), stem_dir / "pareto", formats, register)
    return files


# ----------------------------------------------------------------------------- recoverable lean


def _energy_limit(theta_star: float, G: float, M: float, tau_max: float, theta: np.ndarray) -> np.ndarray:
    """theta_dot [rad/s] on the boundary of what any controller with |tau| <= tau_max can
    recover, through the saturated equilibrium theta* (G sin theta* = tau_max): under the
    full push-back torque the energy M theta_dot^2 / 2 + G cos theta + tau_max theta is
    conserved, and the states that just reach theta* at rest have its value there."""
    f = lambda x: G * np.cos(x) + tau_max * x  # noqa: E731
    gap = np.maximum(f(theta_star) - f(theta), 0.0)
    return np.sign(theta_star - theta) * np.sqrt(2.0 * gap / M)


def recover_figure(result):
    """The recoverable region in the (theta_0, theta_dot_0) plane, one panel per controller:
    the runs on the boundary that recovered (filled region) and the nearest that did not
    (dashed), with the limit of any controller under the torque limit."""
    sc = result.scenario
    b, s = result.boundary, result.summary.set_index("controller")
    names = list(dict.fromkeys(b["controller"]))
    n = len(names)
    cols = min(3, n)
    rows = int(np.ceil(n / cols))
    sco = sc.scooter
    M = sco.roll_inertia + sco.mass * sco.com_height ** 2
    G = sco.mass * sc.gravity * sco.com_height
    fall = sc.analysis.fall_angle_deg
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 4.6 * rows), squeeze=False, constrained_layout=True)
        for ax, name in zip(axes.ravel(), names):
            g = b[b["controller"] == name].sort_values("direction_deg")
            r = s.loc[name]
            x = np.append(g["theta0_ok_deg"].to_numpy(), g["theta0_ok_deg"].iloc[0])
            y = np.append(g["theta_dot0_ok_deg_s"].to_numpy(), g["theta_dot0_ok_deg_s"].iloc[0])
            ax.fill(x, y, color="tab:green", alpha=0.25, lw=0, label="recovers (largest run that did, per ray)")
            ax.plot(x, y, "-", color="tab:green", lw=1.2)
            fx = g["theta0_fail_deg"].to_numpy()
            fy = g["theta_dot0_fail_deg_s"].to_numpy()
            ax.plot(np.append(fx, fx[0]), np.append(fy, fy[0]), "--", color="tab:red", lw=1.0,
                    label="does not (nearest run that fell or did not settle)")
            cen = g["censored"].to_numpy(bool)
            if cen.any():
                ax.plot(g["theta0_ok_deg"][cen], g["theta_dot0_ok_deg_s"][cen], "o", mfc="none", color="tab:green",
                        ms=5, label="recovers at the bound of the search")
            tmax = float(r["torque_max_Nm"])
            if np.isfinite(tmax) and 0 < tmax < G:
                th_star = float(np.arcsin(tmax / G))
                th = np.linspace(-fall, fall, 601) * DEG
                for sign in (1.0, -1.0):
                    yd = sign * _energy_limit(th_star, G, M, tmax, sign * th)
                    ax.plot(th / DEG, yd / DEG, ":", color="0.25", lw=1.2,
                            label=f"limit of any controller with |tau| <= {tmax:.4g} N m" if sign > 0 else None)
            ax.axvline(fall, color="0.5", lw=0.8)
            ax.axvline(-fall, color="0.5", lw=0.8)
            ax.axhline(0, color="0.6", lw=0.6)
            ax.axvline(0, color="0.6", lw=0.6)
            if not bool(r["upright_stable"]):
                head = "upright unstable: no lean is recoverable"
            elif bool(r["lean_censored_pos"]) and bool(r["lean_censored_neg"]):
                head = f"from rest: every lean up to the fall angle ({fall:g} deg)"
            else:
                side = "pos" if r["lean_ok_pos_deg"] <= r["lean_ok_neg_deg"] else "neg"
                head = (f"from rest: a lean of {r[f'lean_ok_{side}_deg']:.4g} deg recovers, "
                        f"{r[f'lean_fail_{side}_deg']:.4g} deg does not")
            ax.set_title(f"{name} ({r['law']}, {r['actuator']})\n{head}")
            ax.set_xlabel("initial roll angle theta_0 [deg]")
            ax.set_ylabel("initial roll rate dtheta/dt_0 [deg/s]")
            lim = max(float(np.nanmax(np.abs(np.concatenate([g["theta_dot0_ok_deg_s"], fy[np.isfinite(fy)]])))), 1.0)
            ax.set_ylim(-1.1 * lim, 1.1 * lim)
            ax.set_xlim(-1.05 * fall, 1.05 * fall)
            ax.legend(fontsize=7, loc="upper right")
        for ax in axes.ravel()[n:]:
            ax.set_visible(False)
        fig.suptitle(f"Recoverable initial states, straight running ({len(b) // max(n, 1)} rays, bracket <= "
                     f"{result.resolution_deg:g} deg; grey lines: the fall angle)", fontsize=11)
    return fig


def recover_figures(result, stem_dir: Path, formats=("png",), register=None) -> list[str]:
    return save(recover_figure(result), stem_dir / "recover", formats, register)
