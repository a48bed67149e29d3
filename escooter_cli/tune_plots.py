"""The figure of `escooter tune`: the path of the search over the map of its coarse grid.

Drawn with the style and the saving helper of :mod:`escooter_cli.plots` (which owns matplotlib).
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pandas as pd

from . import labels
from .plots import DEG, STYLE, _edges, plt, save

OBJECTIVE_LABELS = {
    "q95-peak-torque": labels.label("tau_peak", ", 95 % quantile over the design runs", plain=True),
    "rms-torque": labels.label("tau_rms", ", 95 % quantile over the design runs", plain=True),
}


def _grid_values(g: pd.DataFrame, kp: np.ndarray, kd: np.ndarray, column: str, scale: float = 1.0):
    z = np.full((kd.size, kp.size), np.nan)
    jj = np.abs(np.log(kp)[None, :] - np.log(g["kp_Nm_rad"].to_numpy(float))[:, None]).argmin(axis=1)
    ii = np.abs(np.log(kd)[None, :] - np.log(g["kd_Nms_rad"].to_numpy(float))[:, None]).argmin(axis=1)
    v = g[column].to_numpy(float) / scale
    z[ii, jj] = np.where(np.isfinite(v), v, np.nan)
    return z, ii, jj


def tune_figure(table: pd.DataFrame, controller: str, grid: dict, roll_limit_deg: float, objective: str,
                verdict: str = "", level: float | None = None):
    """Two maps over the coarse grid of one controller, the objective and the constraint's
    (1 - level) quantile of max |theta| (level = f epsilon), with every design the search
    evaluated and the path of its incumbents; infeasible grid cells hatched, cells the step
    check refuses crossed."""
    from matplotlib.colors import LogNorm
    from matplotlib.lines import Line2D
    from matplotlib.patches import Rectangle

    t = table[table["controller"] == controller]
    kp, kd = np.asarray(grid["kp_Nm_rad"], float), np.asarray(grid["kd_Nms_rad"], float)
    ex, ey = _edges(kp, True), _edges(kd, True)
    g = t[t["phase"] == "grid"]
    ran = g["step_check"] == "ok"
    q = f"{1.0 - level:.6g}" if level is not None else "constraint's"
    panels = (("objective_Nm", 1.0, OBJECTIVE_LABELS.get(objective, objective), "magma"),
              ("theta_max_quantile_rad", DEG, f"max |theta|, {q} quantile over the design runs [deg]", "viridis"))
    path = t[t["on_path"]].sort_values("path_step")
    with plt.rc_context(STYLE):
        fig, axes = plt.subplots(1, 2, figsize=(14.5, 6.2), constrained_layout=True)
        for ax, (col, scale, title, cmap) in zip(axes, panels):
            z, ii, jj = _grid_values(g[ran], kp, kd, col, scale)
            pos = z[np.isfinite(z) & (z > 0)]
            # both quantities span decades over a gain map: a logarithmic colour scale
            norm = LogNorm(vmin=pos.min(), vmax=max(pos.max(), pos.min() * 1.01)) if pos.size else None
            mesh = ax.pcolormesh(ex, ey, np.ma.masked_invalid(np.where(z > 0, z, np.nan)), cmap=cmap, norm=norm,
                                 shading="flat")
            fig.colorbar(mesh, ax=ax, shrink=0.9)
            zq, _, _ = _grid_values(g[ran], kp, kd, "theta_max_quantile_rad", DEG)
            if np.isfinite(zq).sum() >= 4 and np.nanmin(zq) < roll_limit_deg < np.nanmax(zq):
                try:
                    edge = "r"
                    cs = ax.contour(kp, kd, zq, levels=[roll_limit_deg], colors=edge, linewidths=1.4, linestyles="--")
                    ax.clabel(cs, fmt={roll_limit_deg: f"{roll_limit_deg:g} deg"}, fontsize=8)
                    boundary = Line2D([], [], color=edge, ls="--", lw=1.4,
                                      label="constraint boundary (interpolated on the grid)")
                    ax.add_artist(boundary)
                except ValueError:
                    pass
            _, gi, gj = _grid_values(g, kp, kd, "kp_Nm_rad")
            for (_, r), i, j in zip(g.iterrows(), gi, gj):
                if r["step_check"] != "ok":
                    ax.add_patch(Rectangle((ex[j], ey[i]), ex[j + 1] - ex[j], ey[i + 1] - ey[i], fill=False,
                                           hatch="xx", edgecolor="0.35", lw=0))
                elif not bool(r["feasible"]):
                    ax.add_patch(Rectangle((ex[j], ey[i]), ex[j + 1] - ex[j], ey[i + 1] - ey[i], fill=False,
                                           hatch="///", edgecolor="0.6", lw=0))
            ref = t[t["phase"] == "refine"]
            ax.plot(ref["kp_Nm_rad"], ref["kd_Nms_rad"], "o", color="w", mec="k", mew=0.6, ms=3.5,
                    label=f"designs of the refinement ({len(ref)})")
            if len(path):
                ax.plot(path["kp_Nm_rad"], path["kd_Nms_rad"], "-o", color="c", mec="k", ms=4, lw=2.0, zorder=5,
                        label="path of the search")
                ax.plot(path["kp_Nm_rad"].iloc[:1], path["kd_Nms_rad"].iloc[:1], "s", ms=9, color="c", mec="k",
                        zorder=5, ls="none", label="start of the refinement")
            for phase, marker, size, color, text in (("scenario", "*", 15, "w", "scenario's gains"),
                                                     ("lqr", "D", 8, "tab:orange", "LQR design")):
                p = t[t["phase"] == phase]
                if len(p):
                    ax.plot(p["kp_Nm_rad"], p["kd_Nms_rad"], marker, ms=size, color=color, mec="k", ls="none",
                            zorder=4, label=text)
            ch = t[t["chosen"]]
            if len(ch):
                ax.plot(ch["kp_Nm_rad"], ch["kd_Nms_rad"], "o", ms=13, mfc="none", mec="r", mew=2.2, ls="none",
                        zorder=6, label="chosen")
            ax.set_xscale("log")
            ax.set_yscale("log")
            lo_x = min(ex[0], t["kp_Nm_rad"].min() / 1.1)
            hi_x = max(ex[-1], t["kp_Nm_rad"].max() * 1.1)
            lo_y = min(ey[0], t["kd_Nms_rad"].min() / 1.1)
            hi_y = max(ey[-1], t["kd_Nms_rad"].max() * 1.1)
            ax.set_xlim(lo_x, hi_x)
            ax.set_ylim(lo_y, hi_y)
            ax.set_xlabel(labels.label("kp", plain=True))
            ax.set_ylabel(labels.label("kd", plain=True))
            ax.set_title(title)
        handles, texts = axes[0].get_legend_handles_labels()
        handles += [a for a in axes[0].artists if isinstance(a, Line2D)]
        texts += [a.get_label() for a in axes[0].artists if isinstance(a, Line2D)]
        fig.legend(handles, texts, loc="outside lower center", ncol=min(len(texts), 7), fontsize=8)
        n = int(t["runs"].max()) if len(t) else 0
        head = (f"{controller}: search over the coarse grid ({n:,} design runs per design); hatched: the {q} "
                f"quantile of max |theta| exceeds {roll_limit_deg:g} deg; crossed: refused by the step check")
        fig.suptitle(head + (f"\n{textwrap.fill(verdict, 160)}" if verdict else ""), fontsize=10)
    return fig


def tune_figures(result, stem_dir: Path, formats=("png",), register=None) -> list[str]:
    files = []
    cert = result.certificates.set_index("controller")
    for name in dict.fromkeys(result.table["controller"]):
        fig = tune_figure(result.table, name, result.grids[name], result.request.roll_limit_deg,
                          result.request.objective, str(cert.loc[name, "verdict"]), result.request.design_level)
        files += save(fig, stem_dir / f"tune_{name}", formats, register)
    return files
