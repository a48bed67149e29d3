"""Parameter sweeps: K_p x K_d maps and one-dimensional sweeps of any scalar key.

Every grid point is evaluated for every selected controller. With an uncertainty section,
all points use the same sampled runs (common random numbers: one design, and each run's
noise stream depends on the run, not on the point), so differences between points come
from the swept values alone. Without one, each point is one deterministic run. All
points go through the batched engine and the same executor as a Monte Carlo study.
"""

from __future__ import annotations

import copy
import math
import re
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from . import bounds as bnd
from . import engine, model
from . import stats as st
from .chunks import run_chunk
from .engine import P, S
from .errors import ScenarioError, SimulationError
from .executor import SerialExecutor
from .montecarlo import batch_plan, make_tasks
from .scenario import MAX_SWEEP_RUNS, Scenario, key_field, scenario_from_dict, scenario_to_dict
from . import autostep, margins, stepcheck
from .params import build_params, final_values
from .simulation import STATUS_NOT_COMPUTED, bound_inputs, check_rows, prepare, run_status, tau_rms
from .uncertainty import check_sampled_ranges, make_design, with_runs_and_seed
from .units import DEG, RPM

# ----------------------------------------------------------------------------- specs and keys


#: most values on one axis of a sweep
MAX_AXIS_VALUES = 10_000
#: most grid points of a sweep (K_p values x K_d values); a sweep holds every run of every
#: point in memory, so points x runs per point is limited to the most runs of a study
MAX_GRID_POINTS = MAX_SWEEP_RUNS


def parse_spec(text: str, option: str) -> np.ndarray:
    """Grid values from ``start:stop:count`` (linear), ``log:start:stop:count`` or ``a,b,c``.

    The count is checked before anything is allocated: at most :data:`MAX_AXIS_VALUES`
    values, finite, each given once.
    """
    t = str(text).strip()

    def bad(why: str):
        shown = t if len(t) <= 60 else t[:57] + "..."
        raise ScenarioError([(option, f"{shown!r}: {why}; use start:stop:count, log:start:stop:count or a,b,c")])

    def number(x: str) -> float:
        v = float(x)
        if not math.isfinite(v):
            bad("values must be finite")
        return v

    def count(x: str) -> int:
        n = int(x)
        if n < 1:
            bad("count must be at least 1")
        if n > MAX_AXIS_VALUES:
            bad(f"count {n:,} is more than the {MAX_AXIS_VALUES:,} values allowed per axis")
        return n

    try:
        if t.startswith("log:"):
            parts = t[4:].split(":")
            if len(parts) != 3:
                bad("a log spec has three fields after log:")
            a, b, n = number(parts[0]), number(parts[1]), count(parts[2])
            if a <= 0 or b <= 0:
                bad("log spacing needs positive start and stop")
            values = np.geomspace(a, b, n)
        elif ":" in t:
            parts = t.split(":")
            if len(parts) != 3:
                bad("a linear spec has three fields")
            a, b, n = number(parts[0]), number(parts[1]), count(parts[2])
            values = np.linspace(a, b, n)
        else:
            items = t.split(",")
            if len(items) > MAX_AXIS_VALUES:
                bad(f"{len(items):,} values; at most {MAX_AXIS_VALUES:,} per axis")
            values = np.array([number(x) for x in items if x.strip() != ""])
    except ValueError:
        bad("not numbers")
    return grid_values(values, option, t)


def grid_values(values, option: str, shown: str | None = None) -> np.ndarray:
    """Check the values of one sweep axis (from a spec or a scenario's list): at least one,
    at most :data:`MAX_AXIS_VALUES`, finite, each once. Returns them as floats."""
    v = np.asarray(values, dtype=float).ravel()
    label = f"{shown!r}: " if shown is not None else ""
    if v.size == 0:
        raise ScenarioError([(option, f"{label}no values")])
    if v.size > MAX_AXIS_VALUES:
        raise ScenarioError([(option, f"{label}{v.size:,} values; at most {MAX_AXIS_VALUES:,} per axis")])
    if not np.all(np.isfinite(v)):
        raise ScenarioError([(option, f"{label}values must be finite")])
    uniq, counts = np.unique(v, return_counts=True)
    if (counts > 1).any():
        raise ScenarioError([(option, f"{label}the value {uniq[counts > 1][0]:g} is given more than once; "
                                      f"give each value once")])
    return v


def check_grid_size(n_points: int, runs: int, what: str = "the grid") -> None:
    """Refuse a sweep of more than :data:`MAX_GRID_POINTS` points, or more than
    :data:`MAX_SWEEP_RUNS` runs in all (points x runs per point), before anything is allocated."""
    if n_points > MAX_GRID_POINTS:
        raise ScenarioError([(what, f"{n_points:,} grid points; at most {MAX_GRID_POINTS:,} are allowed")])
    if n_points * runs > MAX_SWEEP_RUNS:
        raise ScenarioError([(what, f"{n_points:,} grid points x {runs:,} runs = {n_points * runs:,} runs; at most "
                                    f"{MAX_SWEEP_RUNS:,} are allowed (use fewer points or --runs)")])


def set_key(data: dict, key: str, value) -> None:
    """Set a dotted scenario key in a (resolved) scenario mapping; controllers by name."""
    parts = key.split(".")
    node = data
    for i, part in enumerate(parts[:-1]):
        if isinstance(node, list):
            match = [c for c in node if isinstance(c, dict) and c.get("name") == part]
            if not match:
                names = ", ".join(c.get("name", "?") for c in node)
                raise ScenarioError([("--key", f"{key}: no controller named {part!r} (have {names})")])
            node = match[0]
            continue
        if not isinstance(node, dict) or part not in node:
            where = ".".join(parts[: i + 1])
            raise ScenarioError([("--key", f"{key}: {where!r} is not a section of this scenario "
                                            f"(see `escooter schema`)")])
        node = node[part]
    last = parts[-1]
    if not isinstance(node, dict):
        raise ScenarioError([("--key", f"{key}: does not name a scalar key")])
    if last not in node:
        raise ScenarioError([("--key", f"{key}: {last!r} is not a key here; keys: {', '.join(sorted(node))}")])
    if isinstance(node[last], (dict, list)) or isinstance(node[last], bool):
        raise ScenarioError([("--key", f"{key}: is not a number (it holds {type(node[last]).__name__})")])
    node[last] = value


def with_value(scenario: Scenario, key: str, value: float) -> Scenario:
    """The scenario with one scalar key changed, validated again (so the value is checked)."""
    data = scenario_to_dict(scenario)
    set_key(data, key, float(value))
    try:
        return scenario_from_dict(data)
    except ScenarioError as exc:
        raise ScenarioError([("--values", f"{key} = {value:g}: {msg}" if not path else f"{key} = {value:g}: "
                                                                                     f"{path}: {msg}")
                             for path, msg in exc.problems]) from None


# ----------------------------------------------------------------------------- evaluation


@dataclass
class SweepResult:
    """Result of :func:`sweep_gains` or :func:`sweep_param`.

    Attributes
    ----------
    table : one row per grid point and controller (see the README for the columns)
    kind : ``gains`` or ``param``; key : the swept key (param sweeps)
    axes : the grid values, by column name
    recommendation : one row per controller (or empty), with the reason when nothing fits
    """

    scenario: Scenario
    kind: str
    table: pd.DataFrame
    axes: dict[str, np.ndarray]
    key: str | None = None
    runs: int = 1
    recommendation: pd.DataFrame | None = None
    notes: list[str] = field(default_factory=list)
    wall_time_s: float = 0.0
    workers: int = 1


def _selected(scenario: Scenario, names: list[str] | None) -> list[int]:
    all_names = [c.name for c in scenario.controllers]
    if not names:
        return list(range(len(all_names)))
    unknown = [n for n in names if n not in all_names]
    if unknown:
        raise ScenarioError([("--controller", f"no controller named {', '.join(map(repr, unknown))} "
                                              f"(have {', '.join(all_names)})")])
    return [all_names.index(n) for n in names]


def _point_rows(sc: Scenario, ctrl_idx: list[int], design, runs: int, path_mode: bool,
                overrides: dict[str, float] | None = None) -> np.ndarray:
    """(n_sel, runs, N_PARAMS) rows of one grid point."""
    out = []
    finals = {}
    for j in ctrl_idx:
        ctrl = sc.controllers[j]
        if design is None:
            values, factors = {}, {}
            mode = "fixed"
        else:
            values, factors = design.per_controller(ctrl.name)
            mode = sc.uncertainty.estimates
        values = dict(values)
        for k, v in (overrides or {}).items():
            values[k] = np.asarray(v, float)
        rows = build_params(sc, ctrl, path_mode, runs, values, factors, mode)
        out.append(rows)
        finals[ctrl.name] = final_values(sc, rows)
    if design is not None:
        check_sampled_ranges(sc, design, finals)
    return np.stack(out)


def _loop_columns(rows: np.ndarray, h: float) -> dict[str, np.ndarray]:
    """Nominal linearised loop of each point (first run's parameters): rows (n_pts, NP).

    The upright is stable when the loop as implemented is: K_eff > 0 for continuous control
    with an ideal actuator, every mode of the loop with the lag for an actuator lag, and the
    discrete loop at the control rate for sampled-data or delayed control (its spectral
    radius is a column then). The gain, phase and delay margins of the loop
    (:mod:`escooter_cli.margins`) are columns too."""
    M, G, g_hat = engine.loop_constants(rows)
    k_eff = model.upright_stiffness(rows[:, P["kp"]], G, g_hat)
    zeta = model.damping_ratio(M, rows[:, P["kd"]], k_eff)
    stable = k_eff > 0
    lag = (rows[:, P["actuator"]] == engine.ACT_LAG) & (rows[:, P["update_steps"]] == 0)
    if lag.any():
        stable = np.where(lag, stepcheck.roll_loop_stable(rows), stable)
    out = {"damping_ratio": zeta, "k_eff_Nm_rad": k_eff, "upright_stable": stable}
    if np.any(rows[:, P["update_steps"]] > 0):
        loops = stepcheck.discrete_loops(rows, h)
        rho = np.array([dl.spectral_radius if dl is not None else np.nan for dl in loops])
        known = np.array([dl is not None and dl.stable is not None for dl in loops])
        out["upright_stable"] = np.where(known, rho < 1.0, stable)
        out["discrete_spectral_radius"] = rho
    out.update(margins.margin_arrays(margins.loop_margins(rows, h)))  # gain, phase and delay margins
    return out


def _summarise(rows: np.ndarray, summary: np.ndarray, n_pts: int, n_runs: int, h: float) -> dict[str, np.ndarray]:
    """Statistics over the runs of every point for one controller.

    rows: (n_pts * n_runs, NP) parameter rows; summary: (n_pts * n_runs, N_SUMMARY).
    Runs that were not computed (non-finite states: numerical failures, not falls) are
    excluded from every statistic, and counted in ``not_computed``; a point none of whose
    runs was computed has no statistics. Bounds are judged only on runs the step check
    trusts (``step_inaccurate`` counts the others).
    """
    s, p = summary, rows
    res = bnd.evaluate(bound_inputs(p, s))
    shape = (n_pts, n_runs)
    failed = (run_status(s) == STATUS_NOT_COMPUTED).reshape(shape)
    step_ok = stepcheck.check_step(p, h).trusted.reshape(shape)
    trusted = ~failed & step_ok
    n_ok = n_runs - failed.sum(axis=1)
    # with every run computed, the plain reductions (bit for bit the numbers of before);
    # otherwise the same statistics over the computed runs only
    any_failed = bool(failed.any())

    def kept(x):
        return np.where(failed, np.nan, x) if any_failed else x

    with np.errstate(all="ignore"):
        import warnings as _w

        with _w.catch_warnings():
            _w.simplefilter("ignore", RuntimeWarning)  # all-nan rows of points without computed runs
            mean = (lambda x: np.nanmean(kept(x), axis=1)) if any_failed else (lambda x: x.mean(axis=1))
            q95 = (lambda x: np.nanquantile(kept(x), 0.95, axis=1)) if any_failed else \
                (lambda x: np.quantile(x, 0.95, axis=1))
            vmax = (lambda x: np.nanmax(kept(x), axis=1)) if any_failed else (lambda x: x.max(axis=1))
            out = _summary_stats(res, s, p, shape, failed, trusted, n_ok, n_runs, mean, q95, vmax)
    out["not_computed"] = failed.sum(axis=1)
    out["step_inaccurate"] = (~step_ok).sum(axis=1)
    return out


def _summary_stats(res, s, p, shape, failed, trusted, n_ok, n_runs, mean, q95, vmax):
    """The statistics of :func:`_summarise` with its reductions over runs."""
    n_pts = shape[0]
    fallen = (s[:, S["fallen"]] > 0).reshape(shape) & ~failed
    rms = tau_rms(s).reshape(shape)
    th = np.where(s[:, S["fallen"]] > 0, np.maximum(s[:, S["theta_max"]], p[:, P["fall_angle"]]),
                  s[:, S["theta_max"]]).reshape(shape)
    om = s[:, S["theta_dot_max"]].reshape(shape)
    tau = s[:, S["tau_peak"]].reshape(shape)
    out: dict[str, np.ndarray] = {"runs": np.full(n_pts, n_runs)}
    for name, x, unit in (("theta_max", th, "rad"), ("theta_dot_max", om, "rad_s")):
        out[f"{name}_mean_{unit}"] = mean(x)
        out[f"{name}_q95_{unit}"] = q95(x)
        out[f"{name}_max_{unit}"] = vmax(x)
    for fam in bnd.FAMILIES:
        r = res[("theta", fam, "a_posteriori")]
        avail = r["available"].reshape(shape) & trusted
        total = np.where(avail, r["total"].reshape(shape), np.nan)
        with np.errstate(invalid="ignore"):
            q = np.nanquantile(np.where(avail.any(axis=1, keepdims=True), total, 0.0), 0.95, axis=1) \
                if avail.any() else np.full(n_pts, np.nan)
        out[f"theta_{fam}_bound_q95_rad"] = np.where(avail.any(axis=1), q, np.nan)
        out[f"theta_{fam}_available_share"] = avail.mean(axis=1)
        viol = r["violated"].reshape(shape)
        n_av = avail.sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            out[f"theta_{fam}_violation_rate"] = np.where(n_av > 0, (viol & avail).sum(axis=1) / n_av, np.nan)
    ratio = res[("theta", "paper", "a_posteriori")]["ratio"].reshape(shape)
    out["ratio_measured_paper_q95"] = q95(ratio)
    out["ratio_measured_paper_max"] = vmax(ratio)
    kf = fallen.sum(axis=1)
    # the fall rate among the computed runs (all of them, unless some failed numerically)
    lo, hi = st.wilson_interval(kf, np.maximum(n_ok, 1))
    wheel = s[:, S["wheel_speed_max"]].reshape(shape) / RPM
    if np.any(p[:, P["actuator"]] == engine.ACT_WHEEL):
        w_lim = p[::n_runs, P["wheel_speed_max"]] / RPM
        out["wheel_speed_max_q95_rpm"] = q95(wheel)
        out["wheel_speed_limit_rpm"] = w_lim
        with np.errstate(invalid="ignore", divide="ignore"):
            out["wheel_speed_use_q95"] = np.where(np.isfinite(w_lim), out["wheel_speed_max_q95_rpm"] / w_lim, 0.0)
        # the wheel's momentum, the motor's power and the energy drawn from the battery (no regeneration)
        drawn = s[:, S["energy_drive"]] / np.where(p[:, P["actuator"]] == engine.ACT_WHEEL, p[:, P["efficiency"]], 1.0)
        out["wheel_momentum_peak_q95_Nms"] = q95(s[:, S["wheel_momentum_peak"]].reshape(shape))
        out["power_peak_q95_W"] = q95(s[:, S["power_peak"]].reshape(shape))
        out["energy_drawn_q95_Wh"] = q95(drawn.reshape(shape)) / 3600.0
    out["torque_limit_time_q95_s"] = q95(s[:, S["torque_limit_time"]].reshape(shape))
    none = n_ok == 0
    out.update({"fall_rate": np.where(none, np.nan, kf / np.maximum(n_ok, 1)),
                "fall_rate_low": np.where(none, np.nan, np.atleast_1d(lo)),
                "fall_rate_high": np.where(none, np.nan, np.atleast_1d(hi)),
                "tau_peak_q95_Nm": q95(tau), "tau_peak_max_Nm": vmax(tau),
                "tau_rms_q95_Nm": q95(rms)})
    return out


def _gain_rows(base_rows: np.ndarray, sc: Scenario, kp: np.ndarray, kd: np.ndarray) -> np.ndarray:
    """Rows of every (K_p, K_d) point from one controller's sampled runs: (n_pts * runs, NP),
    the settle time recomputed where it is automatic (it depends on the gains)."""
    n_pts, n_runs = kp.size, base_rows.shape[0]
    rows = np.tile(base_rows, (n_pts, 1))
    rows[:, P["kp"]] = np.repeat(kp, n_runs)
    rows[:, P["kd"]] = np.repeat(kd, n_runs)
    if sc.analysis.settle_time == "auto":
        M, G, g_hat = engine.loop_constants(rows)
        k_eff = model.upright_stiffness(rows[:, P["kp"]], G, g_hat)
        with np.errstate(all="ignore"):  # a degenerate loop is refused by check_rows
            rows[:, P["settle_time"]] = np.asarray(model.default_settle_time(M, rows[:, P["kd"]], k_eff))
    return rows


def _run_points(base: Scenario, columns: dict[str, np.ndarray], ctrl_idx: list[int], point_rows, group_of,
                runs: int | None, seed: int | None, executor, chunk_size: int | None, progress):
    """Evaluate all points: ``point_rows(group, j, design, n_runs)`` gives one controller's rows
    (n_pts_in_group * runs, NP) for a group of points sharing their inputs."""
    import time

    t0 = time.perf_counter()
    executor = executor or SerialExecutor()
    base = with_runs_and_seed(base, runs, seed)
    unc = base.uncertainty
    n_runs = unc.runs if unc is not None else 1
    design = make_design(base) if unc is not None else None
    seed_ = unc.seed if unc is not None else 0
    n_points = len(next(iter(columns.values())))
    groups = group_of(n_points)                  # list of (scenario, prep, point indices)
    tasks, layout = [], []
    for gi, (sc, prep, idx) in enumerate(groups):
        params = np.stack([point_rows(sc, prep, idx, j, design, n_runs) for j in ctrl_idx])
        # a loop too slow to settle within the run: judged on its last sample only, and said so
        params[:, :, P["settle_time"]] = np.minimum(params[:, :, P["settle_time"]], sc.duration)
        # what the model cannot compute, or RK4 cannot integrate at this step, is refused before any run

        def label(j, i, idx=idx):
            pt = int(np.asarray(idx)[i // n_runs])
            vals = ", ".join(f"{k} = {np.asarray(v)[pt]:.4g}" for k, v in columns.items() if k != "kp_grid")
            where = f"grid point {pt}" + (f" ({vals})" if vals else "")
            if "kp_grid" in columns:
                where += f" (K_p = {params[j, i, P['kp']]:.4g} N m/rad, K_d = {params[j, i, P['kd']]:.4g} N m s/rad)"
            return where + (f", run {i % n_runs}" if n_runs > 1 else "")

        check_rows([sc.controllers[j].name for j in ctrl_idx], params, sc.time_step,
                   "run" if n_runs > 1 else "grid point", label)
        plan = batch_plan(prep.grid, params, seed_, prep.grid.n_steps, noise_ids=np.array(ctrl_idx),
                          nominal=unc is None)
        tasks += make_tasks(plan, params, np.zeros(0, np.int64), chunk_size, executor, tag=gi,
                            run_ids=np.tile(np.arange(n_runs), len(idx)))
        layout.append((sc, idx, params))
    total_rows = sum(p.shape[1] for _, _, p in layout)
    done = [0]

    def on_done(i, res):
        done[0] += res.summary.shape[0]
        if progress:
            progress(int(done[0] * n_points // max(total_rows, 1)), n_points)

    results = executor.map(run_chunk, tasks, on_done)
    by_group: dict[int, list] = {}
    for r in results:
        by_group.setdefault(r.tag, []).append(r)
    frames = []
    for gi, (sc, idx, params) in enumerate(layout):
        res = sorted(by_group.get(gi, []), key=lambda r: r.start)
        summary = np.concatenate([r.summary for r in res], axis=0)
        if summary.shape[0] != params.shape[1]:
            raise SimulationError(f"the executor returned {summary.shape[0]} of {params.shape[1]} runs; refusing "
                                  f"to write a partial sweep")
        for k, j in enumerate(ctrl_idx):
            first = params[k][::n_runs]
            frame = {"point": np.asarray(idx)}
            frame.update({name: np.asarray(v)[idx] for name, v in columns.items()})
            frame["controller"] = sc.controllers[j].name
            frame["kp_Nm_rad"] = first[:, P["kp"]]
            frame["kd_Nms_rad"] = first[:, P["kd"]]
            frame.update(_loop_columns(first, sc.time_step))
            frame["settle_time_s"] = first[:, P["settle_time"]]
            frame["settles_in_run"] = first[:, P["settle_time"]] < sc.duration
            frame.update(_summarise(params[k], summary[:, k], len(idx), n_runs, sc.time_step))
            frames.append(pd.DataFrame(frame))
    table = pd.concat(frames, ignore_index=True).sort_values(["point", "controller"], kind="stable")
    table = table.reset_index(drop=True)
    table["verdict"] = np.where(
        table["not_computed"] >= table["runs"], "not computed (numerical failure in every run)",
        np.where(~table["upright_stable"], "unstable upright (linearised loop)",
                 np.where(~table["settles_in_run"], "does not settle within the run (automatic settle time >= duration)",
                          np.where(table["fall_rate"] > 0, "falls", "stays up"))))
    return table, n_runs, time.perf_counter() - t0


def trust_notes(table: pd.DataFrame) -> list[str]:
    """Statements about runs that are not results (non-finite states) and points the step
    check flags, for the top of a sweep's notes."""
    notes = []
    bad = table[table["not_computed"] > 0]
    if len(bad):
        per = ", ".join(f"{c}: {int(g['not_computed'].sum())} at {len(g)} point(s)"
                        for c, g in bad.groupby("controller", sort=False))
        notes.append(f"NOT COMPUTED: {int(bad['not_computed'].sum())} of {int(table['runs'].sum())} runs ({per}) "
                     f"produced non-finite states, numerical failures, not falls; fall rates, quantiles, the "
                     f"recommendation and sizing exclude them (column not_computed of sweep.csv)")
    flagged = table[table["step_inaccurate"] > 0]
    if len(flagged):
        notes.append(f"step check: {len(flagged)} of {len(table)} grid point(s) and controller(s) have runs with "
                     f"|lambda h| >= {stepcheck.ACCURACY_LIMIT:g} (column step_inaccurate): RK4 is stable there but "
                     f"not accurate, their bounds are not judged and they are not recommended")
    return notes


def recommend(table: pd.DataFrame, max_torque_nm: float | None, max_roll_deg: float | None) -> pd.DataFrame:
    """Per controller: the stable, settling, fall-free point meeting both limits (on the 95 %
    quantile over runs) with the least peak torque, or a row saying which limit binds."""
    rows = []
    for ctrl, g in table.groupby("controller", sort=False):
        ok = g[g["upright_stable"] & g["settles_in_run"] & (g["fall_rate"] == 0)]
        if "not_computed" in ok:  # only points whose every run is a trustworthy result
            ok = ok[(ok["not_computed"] == 0) & (ok["step_inaccurate"] == 0)]
        tq = ok["tau_peak_q95_Nm"]
        th = ok["theta_max_q95_rad"] / DEG
        meet_t = tq <= max_torque_nm if max_torque_nm is not None else pd.Series(True, index=ok.index)
        meet_r = th <= max_roll_deg if max_roll_deg is not None else pd.Series(True, index=ok.index)
        both = ok[meet_t & meet_r]
        base = {"controller": ctrl, "max_torque_Nm": max_torque_nm, "max_roll_deg": max_roll_deg}
        if not both.empty:
            # least torque; among equal torques (often the initial K_p theta_0 kick) the least roll
            best = both.sort_values(["tau_peak_q95_Nm", "theta_max_q95_rad"], kind="stable").iloc[0]
            rows.append({**base, "found": True, "point": int(best["point"]), "kp_Nm_rad": best["kp_Nm_rad"],
                         "kd_Nms_rad": best["kd_Nms_rad"], "tau_peak_q95_Nm": best["tau_peak_q95_Nm"],
                         "theta_max_q95_deg": best["theta_max_q95_rad"] / DEG,
                         "reason": "least peak torque (then least roll) among the gain pairs meeting both limits"})
            continue
        if ok.empty:
            why = "no grid point keeps the upright stable, settles within the run and avoids falls"
        elif not meet_t.any() and not meet_r.any():
            why = (f"both limits bind: least q95 peak torque {tq.min():.4g} N m > {max_torque_nm:g}, least q95 "
                   f"max roll {th.min():.4g} deg > {max_roll_deg:g}")
        elif not meet_t.any():
            why = f"the torque limit binds: the least q95 peak torque on the grid is {tq.min():.4g} N m"
        elif not meet_r.any():
            why = f"the roll limit binds: the least q95 max roll on the grid is {th.min():.4g} deg"
        else:
            why = (f"the limits conflict: gain pairs within {max_roll_deg:g} deg need at least "
                   f"{tq[meet_r].min():.4g} N m, those within {max_torque_nm:g} N m roll at least "
                   f"{th[meet_t].min():.4g} deg")
        rows.append({**base, "found": False, "reason": why})
    return pd.DataFrame(rows)


def _runs_per_point(scenario: Scenario, runs: int | None) -> int:
    if scenario.uncertainty is None:
        return 1
    return int(runs if runs is not None else scenario.uncertainty.runs)


def check_gains(scenario: Scenario, kp: np.ndarray, kd: np.ndarray, controllers: list[str] | None,
                runs: int | None = None) -> None:
    """Raise ScenarioError for gains outside the allowed range, a grid too large, or unknown
    controllers (before any run)."""
    from .scenario import Controller, field_limits

    for name, key, vals in (("--kp", "kp", grid_values(kp, "--kp")), ("--kd", "kd", grid_values(kd, "--kd"))):
        for op, lim in field_limits(Controller.model_fields[key]):
            bad = {"gt": vals <= lim, "ge": vals < lim, "lt": vals >= lim, "le": vals > lim}[op]
            if bad.any():
                sym = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}[op]
                raise ScenarioError([(name, f"gains must be {sym} {lim:g}, got {vals[bad][0]:g}")])
    check_grid_size(np.size(kp) * np.size(kd), _runs_per_point(scenario, runs), "--kp x --kd")
    _selected(scenario, controllers)


def check_param(scenario: Scenario, key: str, values: np.ndarray, controllers: list[str] | None,
                runs: int | None = None) -> None:
    """Raise ScenarioError for an unknown key, a value the key does not allow, a sweep too
    large, or unknown controllers."""
    values = grid_values(values, "--values")
    check_grid_size(values.size, _runs_per_point(scenario, runs), "--values")
    for v in values:
        with_value(scenario, key, v)
    _selected(scenario, controllers)


def sweep_gains(scenario: Scenario, kp: np.ndarray, kd: np.ndarray, controllers: list[str] | None = None,
                runs: int | None = None, seed: int | None = None, executor=None, chunk_size: int | None = None,
                progress=None, max_torque_nm: float | None = None, max_roll_deg: float | None = None) -> SweepResult:
    """Evaluate every selected controller at every (K_p, K_d) of the grid kp x kd."""
    scenario = autostep.resolve(scenario)[0]  # time_step: auto chosen once, for every grid point
    kp = np.asarray(kp, float)
    kd = np.asarray(kd, float)
    check_gains(scenario, kp, kd, controllers, runs)
    base = scenario.resolved()
    ctrl_idx = _selected(base, controllers)
    kp_pts = np.tile(kp, kd.size)
    kd_pts = np.repeat(kd, kp.size)

    def group_of(n_points):
        return [(base, prepare(base), np.arange(n_points))]

    def point_rows(sc, prep, idx, j, design, n_runs):
        rows = _point_rows(sc, [j], design, n_runs, prep.planner.path_mode)[0]
        return _gain_rows(rows, sc, kp_pts[idx], kd_pts[idx])

    table, n_runs, wall = _run_points(base, {"kp_grid": kp_pts}, ctrl_idx, point_rows, group_of, runs, seed,
                                      executor, chunk_size, progress)
    table = table.drop(columns=["kp_grid"])
    res = SweepResult(base, "gains", table, {"kp_Nm_rad": kp, "kd_Nms_rad": kd}, runs=n_runs,
                      recommendation=recommend(table, max_torque_nm, max_roll_deg), wall_time_s=wall,
                      workers=getattr(executor, "workers", 1))
    res.notes = trust_notes(table) + [_crn_note(base, n_runs)]
    return res


def _same_key(a: str, b: str) -> bool:
    """Two keys name the same quantity of some controller (``controllers.*.kp`` covers
    ``controllers.PD.kp``)."""
    try:
        (_, na, ra), (_, nb, rb) = key_field(a), key_field(b)
    except KeyError:
        return a == b
    return ra == rb and (na == nb or "*" in (na, nb))


def sweep_param(scenario: Scenario, key: str, values: np.ndarray, controllers: list[str] | None = None,
                runs: int | None = None, seed: int | None = None, executor=None, chunk_size: int | None = None,
                progress=None, max_torque_nm: float | None = None, max_roll_deg: float | None = None) -> SweepResult:
    """Evaluate every selected controller for each value of one scalar scenario key."""
    base = autostep.resolve(scenario)[0].resolved()  # time_step: auto chosen once, for every value
    sampled = [d for d in (base.uncertainty.parameters if base.uncertainty is not None else ()) if _same_key(d, key)]
    if sampled:
        raise ScenarioError([("--key", f"{key} is also sampled in the uncertainty section (as {sampled[0]}); "
                                        f"sweep another key or remove its distribution")])
    values = grid_values(values, "--values")
    check_grid_size(values.size, _runs_per_point(base, runs), "--values")
    variants = [with_value(base, key, v) for v in values]  # validates every value first
    ctrl_idx = _selected(base, controllers)
    col = re.sub(r"[^A-Za-z0-9_.]", "_", key)

    def group_of(n_points):
        groups: dict[tuple, list] = {}
        for i, sc in enumerate(variants):
            groups.setdefault((repr(sc.inputs.model_dump()), sc.duration, sc.time_step), []).append(i)
        out = []
        for idx in groups.values():
            out.append((variants[idx[0]], prepare(variants[idx[0]]), np.asarray(idx)))
        return out

    def point_rows(sc, prep, idx, j, design, n_runs):
        return np.concatenate([_point_rows(variants[i], [j], design, n_runs, prep.planner.path_mode)[0]
                               for i in idx])

    table, n_runs, wall = _run_points(base, {col: values}, ctrl_idx, point_rows, group_of, runs, seed, executor,
                                      chunk_size, progress)
    res = SweepResult(base, "param", table, {col: values}, key=key, runs=n_runs,
                      recommendation=recommend(table, max_torque_nm, max_roll_deg), wall_time_s=wall,
                      workers=getattr(executor, "workers", 1))
    res.notes = trust_notes(table) + [_crn_note(base, n_runs)]
    return res


def smallest_sufficient(result: SweepResult, level: float) -> pd.DataFrame:
    """Per controller, the smallest swept value from which on every larger value keeps the
    fall probability at or below ``level`` (for keys where more is better: a torque or
    speed limit, a wheel inertia), with the 95 % Wilson interval of that point's fall rate."""
    if result.kind != "param":
        raise ScenarioError([("--max-fall-probability", "applies to `escooter sweep param`")])
    col = list(result.axes)[0]
    rows = []
    for ctrl, g in result.table.groupby("controller", sort=False):
        g = g.sort_values(col)
        ok = (g["fall_rate"] <= level).to_numpy()
        # the smallest value whose fall rate stays within the level for it and every larger value
        tail = np.flip(np.cumprod(np.flip(ok))).astype(bool)
        base = {"controller": ctrl, "key": result.key, "max_fall_probability": level, "runs": int(g["runs"].iloc[0])}
        base["not_computed"] = 0
        if not tail.any():
            worst = g.iloc[-1]
            failed = int(worst["not_computed"]) if "not_computed" in worst else 0
            base["not_computed"] = failed
            if not np.isfinite(worst["fall_rate"]):
                why = (f"at {col} = {worst[col]:.4g} no run was computed ({failed} of {int(worst['runs'])} "
                       f"non-finite), so no fall probability can be stated")
            else:
                why = (f"even {col} = {worst[col]:.4g} falls in {100 * worst['fall_rate']:.3g} % of the runs (95 % "
                       f"interval {100 * worst['fall_rate_low']:.3g}-{100 * worst['fall_rate_high']:.3g} %)")
            rows.append({**base, "found": False, "reason": why})
            continue
        r = g.iloc[int(np.argmax(tail))]
        failed = int(r["not_computed"]) if "not_computed" in r else 0
        base["not_computed"] = failed
        demonstrated = bool(r["fall_rate_high"] <= level)
        # the smallest value whose interval's upper end stays below the level for it and every larger one
        ok95 = (g["fall_rate_high"] <= level).to_numpy()
        tail95 = np.flip(np.cumprod(np.flip(ok95))).astype(bool)
        demo_value = g[col].iloc[int(np.argmax(tail95))] if tail95.any() else np.nan
        if demonstrated:
            reason = "the 95 % interval lies below the level"
        else:
            reason = (f"the point estimate meets the level but the 95 % interval reaches {r['fall_rate_high']:.3g}: "
                      f"more runs would be needed to demonstrate it; ")
            reason += (f"the smallest value demonstrated with these runs is {demo_value:.4g}" if tail95.any() else
                       "no value on the grid is demonstrated with these runs")
        if failed:
            reason += (f"; {failed} of {int(r['runs'])} runs at this value were not computed (non-finite states) and "
                       f"are excluded: P(fall) is over the {int(r['runs']) - failed} computed runs")
        rows.append({**base, "found": True, "value": r[col], "fall_rate": r["fall_rate"],
                     "fall_rate_low": r["fall_rate_low"], "fall_rate_high": r["fall_rate_high"],
                     "demonstrated_95": demonstrated, "smallest_demonstrated_value": demo_value,
                     "reason": reason})
    return pd.DataFrame(rows)


def _crn_note(sc: Scenario, n_runs: int) -> str:
    if sc.uncertainty is None:
        return "each grid point is one deterministic run of the nominal scenario"
    return (f"every grid point uses the same {n_runs} sampled runs (common random numbers, seed "
            f"{sc.uncertainty.seed}): differences between points come from the swept values alone")
