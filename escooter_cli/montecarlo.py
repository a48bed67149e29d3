"""Monte Carlo studies: many sampled runs of every controller, summarised with intervals.

``run_montecarlo(scenario)`` draws the design once for all runs, cuts the runs into
chunks, integrates each chunk in the batched engine (in this process, in worker processes
or on a Dask cluster), and keeps per-run summaries only, plus the time series of the
nominal run and of a bounded reservoir of sampled runs. The results are identical for
any chunk size and any number of workers.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from . import bounds as bnd
from . import engine, model
from . import stats as st
from .engine import P, S
from .errors import ScenarioError, SimulationError
from .executor import SerialExecutor
from .scenario import Scenario
from . import stepcheck
from .params import build_params, final_values
from .inputs import make_speed
from .simulation import (STATUS_FELL, STATUS_NOT_COMPUTED, SimulationResult, accuracy_note, assumption_problems, duty_columns, power_columns,
                         bound_inputs, check_rows, prepare, run_status, simulate, steer_columns, tau_rms,
                         timeseries_frame)
from .chunks import (NOISE_COLUMNS, Plan, Task, batch_plan, default_chunk_size, make_tasks,  # noqa: F401
                     noisy_controllers, run_chunk, run_chunk_timed)
from .uncertainty import (Design, check_runs_option, check_sampled_ranges, plant_values, reservoir_runs,
                          study_design, with_runs_and_seed)
from .units import RPM

# ----------------------------------------------------------------------------- the result


@dataclass
class MonteCarloResult:
    """Result of :func:`run_montecarlo`.

    Attributes
    ----------
    nominal : the deterministic run of the nominal scenario (all its tables and figures)
    runs : one row per run and controller (sampled values, measured peaks, bounds, flags)
    summary : per controller and metric: mean, std, quantiles, standard errors, intervals
    sensitivity : Spearman and partial rank correlations of each sampled input with
        measured max |theta| and peak |tau|, with 95 % intervals
    timeseries : the nominal (run -1) and reservoir runs' time series
    design : the sampling design
    notes : statements for the reader (independence, identical controllers, Sobol sizes)
    """

    scenario: Scenario
    nominal: SimulationResult
    runs: pd.DataFrame
    summary: pd.DataFrame
    sensitivity: pd.DataFrame
    timeseries: pd.DataFrame
    design: Design
    reservoir: np.ndarray
    notes: list[str] = field(default_factory=list)
    wall_time_s: float = 0.0
    workers: int = 1
    engine_cpu_s: float | None = None   # CPU time of the engine in the chunks

    def to_pandas(self) -> pd.DataFrame:
        return self.runs


# ----------------------------------------------------------------------------- building


def study_params(scenario: Scenario, design: Design, path_mode: bool, first_run: int = 0) -> np.ndarray:
    """(n_ctrl, runs, N_PARAMS) parameter rows of every sampled run; checks the sampled ranges.

    ``first_run``: the study's index of the design's first row, for messages (a design cut
    into blocks, :func:`escooter_cli.store.design_rows`)."""
    unc = scenario.uncertainty
    out = []
    finals = {}
    for ctrl in scenario.controllers:
        values, factors = design.per_controller(ctrl.name)
        rows = build_params(scenario, ctrl, path_mode, design.runs, values, factors, unc.estimates)
        out.append(rows)
        finals[ctrl.name] = final_values(scenario, rows)
    check_sampled_ranges(scenario, design, finals)
    params = np.stack(out)
    long = params[:, :, P["settle_time"]] >= scenario.duration
    if long.any():
        j, i = np.argwhere(long)[0]
        raise ScenarioError([(
            "analysis.settle_time",
            f"the automatic settle time reaches {params[j, i, P['settle_time']]:.4g} s in {int(long.sum())} sampled "
            f"run(s) (first: run {i + first_run}, controller {scenario.controllers[j].name}), not shorter than the duration "
            f"{scenario.duration} s; set analysis.settle_time or lengthen the run",
        )])
    # what the model cannot compute, or RK4 cannot integrate at this step, is refused before any run
    check_rows([c.name for c in scenario.controllers], params, scenario.time_step, "sampled run",
               lambda j, i: f"run {i + first_run}")
    return params


def run_montecarlo(scenario: Scenario, runs: int | None = None, seed: int | None = None, executor=None,
                   chunk_size: int | None = None, progress=None, store=None, after_runs=None) -> MonteCarloResult:
    """Monte Carlo study of a scenario with an ``uncertainty`` section.

    Parameters
    ----------
    runs, seed : override ``uncertainty.runs`` and ``uncertainty.seed``
    executor : :mod:`escooter_cli.executor` executor (default: serial in this process)
    chunk_size : runs per chunk (default: from the run count, workers and noise memory)
    progress : callable(done_runs, total_runs), called as chunks complete
    store : directory [path]: stream the per-run rows to a Parquet dataset there, chunk by
        chunk, and compute the tables from it (:mod:`escooter_cli.store`); ``runs`` of the
        result is then a :class:`escooter_cli.store.RunTable`. A Saltelli design keeps its
        rows in memory (its indices need every row at once).
    after_runs : callable(partial), called once the runs are done, before the tables are
        made, with what there is of the result then (attributes ``scenario``, ``nominal``,
        ``design`` and, for a streamed study, ``runs``): what can start on them (the
        figures that read no more, :class:`escooter_cli.outputs.EarlyFigures`) goes on
        beside the tables
    """
    import time

    t0 = time.perf_counter()
    if scenario.uncertainty is None:
        raise SimulationError("the scenario has no uncertainty section: nothing to sample")
    check_runs_option(scenario, runs)
    scenario = with_runs_and_seed(scenario, runs, seed)
    unc = scenario.uncertainty
    nominal = simulate(scenario)
    prep = nominal.prepared
    sc = prep.scenario
    if store is not None and sc.uncertainty.sobol_indices is None:
        from .store import run_streamed

        # a streamed study draws its design itself, into a file read back a chunk at a time
        mc = run_streamed(sc, None, nominal, executor or SerialExecutor(), chunk_size, progress, store, after_runs)
        mc.wall_time_s = time.perf_counter() - t0
        mc.workers = getattr(executor, "workers", 1)
        return mc
    design = study_design(sc)
    params = study_params(sc, design, prep.planner.path_mode)
    every = int(round(unc.reservoir_interval / sc.time_step))
    reservoir = reservoir_runs(design.seed, design.runs, unc.reservoir)
    executor = executor or SerialExecutor()
    tasks = make_tasks(batch_plan(prep.grid, params, design.seed, every), params, reservoir, chunk_size, executor,
                       run_ids=design.noise_runs)
    done, cpu = [0], [0.0]

    def on_done(i, res):
        done[0] += res.summary.shape[0]
        cpu[0] += getattr(res, "engine_cpu_s", 0.0)
        if progress:
            progress(done[0], design.runs)

    results = executor.map(run_chunk_timed, tasks, on_done)
    results.sort(key=lambda r: r.start)
    got = sum(r.summary.shape[0] for r in results)
    if got != design.runs or [r.start for r in results] != [t.start for t in tasks]:
        raise SimulationError(f"the executor returned {got} of {design.runs} runs; refusing to write a partial study")
    if after_runs is not None:
        from types import SimpleNamespace

        after_runs(SimpleNamespace(scenario=sc, nominal=nominal, design=design))
    summary = np.concatenate([r.summary for r in results], axis=0)     # (runs, n_ctrl, N_SUMMARY)
    mc = _assemble(sc, design, params, summary, results, reservoir, nominal, every)
    if design.saltelli is not None:
        from .sobol import add_sobol_indices

        add_sobol_indices(mc)
    mc.wall_time_s = time.perf_counter() - t0
    mc.workers = getattr(executor, "workers", 1)
    mc.engine_cpu_s = cpu[0]
    return mc


# ----------------------------------------------------------------------------- tables

METRICS = (
    ("theta_max_rad", "theta_max", 1.0), ("theta_max_time_s", "theta_max_time", 1.0),
    ("theta_dot_max_rad_s", "theta_dot_max", 1.0), ("tau_peak_Nm", "tau_peak", 1.0),
)
SUP_LABEL = {"a_posteriori": "post", "a_priori": "prior"}
#: A momentum wheel's power and energy columns of runs.csv that mc_summary.csv describes (simulation.power_columns).
POWER_METRICS = ["wheel_momentum_peak_Nms", "power_peak_W", "power_rms_W", "energy_J", "energy_Wh", "energy_drawn_J",
                 "energy_drawn_Wh", "energy_Wh_per_km", "energy_drawn_Wh_per_km", *duty_columns()]


def bound_columns(q: str, fam: str, sup: str) -> tuple[str, str, str]:
    unit = "rad" if q == "theta" else "rad_s"
    stem = f"{q}_{fam}_{SUP_LABEL[sup]}"
    return f"{stem}_bound_{unit}", f"{stem}_ratio", f"{stem}_violated"


def runs_frame(sc: Scenario, design: Design, params: np.ndarray, summary: np.ndarray,
               first_run: int = 0) -> pd.DataFrame:
    """One row per run and controller: sampled values, measured peaks, every bound, flags
    (``first_run``: the run index of the design's first row, for a block of a study)."""
    frames = []
    speed = None   # the speed profile, for a momentum wheel's energy per kilometre (built once)
    for j, ctrl in enumerate(sc.controllers):
        s = summary[:, j]
        p = params[j]
        status = run_status(s)
        fallen = status == STATUS_FELL  # a non-finite state is a numerical failure, not a fall
        step_ok = stepcheck.check_step(p, sc.time_step).trusted
        trusted = (status != STATUS_NOT_COMPUTED) & step_ok
        rms = tau_rms(s)
        cols = {"run": np.arange(design.runs) + first_run, "controller": ctrl.name, "replicate": design.replicate}
        finals = {**final_values(sc, p), **plant_values(sc, design)}   # plant keys: the value, not a factor
        for d in design.dims:
            if d.controller is None or d.applies_to(ctrl.name):
                cols[d.column] = finals[d.rel_key] if d.rel_key in finals else design.values[:, design.dims.index(d)]
        for name, key, _ in METRICS:
            cols[name] = s[:, S[key]]
        cols["tau_rms_Nm"] = rms
        cols.update(steer_columns(sc, s))
        cols["settle_time_s"] = p[:, P["settle_time"]]
        M, G, g_hat = engine.loop_constants(p)
        cols["k_eff_Nm_rad"] = model.upright_stiffness(p[:, P["kp"]], G, g_hat)
        cols["upright_stable"] = cols["k_eff_Nm_rad"] > 0
        cols["fallen"] = fallen
        cols["fall_time_s"] = np.where(fallen, s[:, S["fall_time"]], np.nan)
        cols["nonfinite"] = s[:, S["nonfinite"]] > 0
        cols["torque_limit_time_s"] = s[:, S["torque_limit_time"]]
        if ctrl.reference == "lean":
            cols["e_max_rad"] = s[:, S["e_max"]]
            cols["e_dot_max_rad_s"] = s[:, S["e_dot_max"]]
        if ctrl.actuator.type == "momentum_wheel":
            cols["wheel_speed_max_rpm"] = s[:, S["wheel_speed_max"]] / RPM
            cols["wheel_limit_time_s"] = s[:, S["wheel_limit_time"]]
            speed = make_speed(sc.inputs.speed) if speed is None else speed
            cols.update(power_columns(ctrl, s, speed.distance(s[:, S["end_time"]]), p[:, P["efficiency"]]))
        res = bnd.evaluate(bound_inputs(p, s))
        for (q, fam, sup), r in res.items():
            b, ratio, viol = bound_columns(q, fam, sup)
            # an untrusted run's bound is built from its own (untrusted) disturbance suprema
            cols[b] = r["total"] if trusted.all() else np.where(trusted, r["total"], np.nan)
            cols[ratio] = r["ratio"] if trusted.all() else np.where(trusted, r["ratio"], np.nan)
            # no verdict on a run whose numbers are not trustworthy (see status and step_check)
            cols[viol] = pd.array(np.where(r["available"] & trusted, r["violated"], None), dtype="boolean")
        cols["M_kgm2"] = M
        cols["status"] = status
        cols["nonfinite_time_s"] = np.where(status == STATUS_NOT_COMPUTED, s[:, S["fall_time"]], np.nan)
        cols["step_check"] = np.where(step_ok, "ok", "inaccurate")
        frames.append(pd.DataFrame(cols))
    return pd.concat(frames, ignore_index=True)


def summary_table(rows: list[dict]) -> pd.DataFrame:
    """mc_summary.csv from its rows (one dict per controller and metric), its columns in
    order and its counts as integers; shared by the in-memory and the streamed study."""
    cols = ["controller", "metric", "kind", "n", "count", "mean", "std", "q05", "q50", "q95", "q99", "mean_se",
            "ci_low", "ci_high", "interval", "note", "not_computed"]
    df = pd.DataFrame(rows)
    for c in cols:
        if c not in df:
            df[c] = np.nan
    df["count"] = df["count"].astype("Int64")
    df["not_computed"] = df["not_computed"].astype("Int64")
    return df[cols]


def summary_frame(sc: Scenario, runs: pd.DataFrame, design: Design) -> pd.DataFrame:
    """Per controller and metric: statistics with Monte Carlo standard errors and intervals."""
    rows = []
    rep_for_se = design.replicate if design.plan != "random" else None
    cont = [m[0] for m in METRICS] + ["tau_rms_Nm", "steer_torque_peak_Nm", "steer_torque_rms_Nm", "e_max_rad", "wheel_speed_max_rpm", "torque_limit_time_s"] + \
        [bound_columns(q, f, "a_posteriori")[i] for q in bnd.QUANTITIES for f in bnd.FAMILIES for i in (0, 1)] + \
        POWER_METRICS
    for ctrl in sc.controllers:
        g_all = runs[runs["controller"] == ctrl.name]
        # runs that were not computed (non-finite states) are no results: excluded from every row
        failed = (g_all["status"] == STATUS_NOT_COMPUTED).to_numpy() if "status" in g_all else np.zeros(len(g_all), bool)
        n_failed = int(failed.sum())
        g = g_all[~failed]
        excluded = f"; {n_failed} not-computed runs excluded" if n_failed else ""
        rep = g["replicate"].to_numpy() if rep_for_se is not None else None
        first = len(rows)
        for col in cont:
            if col not in g:
                continue
            x = g[col].to_numpy(dtype=float)
            ok = np.isfinite(x)
            if not ok.any():
                rows.append({"controller": ctrl.name, "metric": col, "kind": "continuous", "n": 0,
                             "note": "not available in any run"})
                continue
            d = st.describe(x[ok], rep[ok] if rep is not None else None)
            rows.append({"controller": ctrl.name, "metric": col, "kind": "continuous", **d,
                         "interval": "mean +- 1.96 SE" + (" (replicates)" if rep is not None else ""),
                         "note": "" if ok.all() else f"{int((~ok).sum())} runs without a value"})
        binaries = [("fallen", "fell")]
        for q in bnd.QUANTITIES:
            for f in bnd.FAMILIES:
                for sup in bnd.SUPREMA:
                    binaries.append((bound_columns(q, f, sup)[2], f"{q} {f} bound ({sup}) violated"))
        for col, label in binaries:
            x = g[col]
            known = x.notna().to_numpy()
            k = int(x[known].astype(bool).sum())
            n = int(known.sum())
            if n == 0:
                rows.append({"controller": ctrl.name, "metric": f"P({col})", "kind": "probability", "n": 0,
                             "note": "bound not available in any run"})
                continue
            lo, hi = st.wilson_interval(k, n)
            xs = x[known].astype(float).to_numpy()
            se = st.mean_standard_error(xs, rep[known] if rep is not None else None) if n > 1 else float("nan")
            rows.append({"controller": ctrl.name, "metric": f"P({col})", "kind": "probability", "n": n,
                         "mean": k / n, "count": k, "ci_low": float(lo), "ci_high": float(hi), "mean_se": se,
                         "interval": "Wilson 95 %",
                         "note": label + ("" if n == len(x) else f"; {len(x) - n} runs without this bound")})
        for r in rows[first:]:
            r["not_computed"] = n_failed
            if n_failed:
                r["note"] = (r.get("note") or "") + excluded
    return summary_table(rows)


def sensitivity_frame(sc: Scenario, runs: pd.DataFrame, design: Design) -> pd.DataFrame:
    rows = []
    for ctrl in sc.controllers:
        g = runs[runs["controller"] == ctrl.name]
        if "status" in g:
            g = g[g["status"] != STATUS_NOT_COMPUTED]  # no results, no ranking
        dims = [d for d in design.dims if (d.controller is None or d.applies_to(ctrl.name)) and d.column in g]
        if not dims:
            continue
        X = np.column_stack([g[d.column].to_numpy(float) for d in dims])
        for out in ("theta_max_rad", "tau_peak_Nm"):
            y = g[out].to_numpy(float)
            pr = st.prcc_with_ci(X, y)
            for k, d in enumerate(dims):
                rho, lo, hi = st.spearman_with_ci(X[:, k], y)
                rows.append({"controller": ctrl.name, "output": out, "input": d.column,
                             "spearman": rho, "spearman_low": lo, "spearman_high": hi,
                             "prcc": pr[k, 0], "prcc_low": pr[k, 1], "prcc_high": pr[k, 2]})
    return pd.DataFrame(rows, columns=["controller", "output", "input", "spearman", "spearman_low",
                                       "spearman_high", "prcc", "prcc_low", "prcc_high"])


def _assemble(sc, design, params, summary, results, reservoir, nominal, every) -> MonteCarloResult:
    runs = runs_frame(sc, design, params, summary)
    summ = summary_frame(sc, runs, design)
    sens = sensitivity_frame(sc, runs, design)
    # reservoir time series
    frames = [nominal.timeseries.assign(run=-1)]
    for r in results:
        for s_idx, run in enumerate(r.reservoir):
            for j, ctrl in enumerate(sc.controllers):
                n = int(r.record_len[j, s_idx])
                frames.append(timeseries_frame(sc, nominal.prepared.grid, params[j, run], ctrl.name,
                                               r.records[j, s_idx, :n], every).assign(run=int(run)))
    ts = pd.concat(frames, ignore_index=True)
    ts = ts[["run"] + [c for c in ts.columns if c != "run"]]
    failed = runs[runs["status"] == STATUS_NOT_COMPUTED]
    per_failed = dict(failed.groupby("controller", sort=False).size().items())
    acc = [accuracy_note(ctrl.name, stepcheck.check_step(params[j], sc.time_step), params[j], "sampled run",
                         lambda i: f"run {i}") for j, ctrl in enumerate(sc.controllers)]
    limits = [{"torque": float(summary[:, j, S["torque_limit_time"]].max()),
               "wheel": float(summary[:, j, S["wheel_limit_time"]].max())} for j in range(len(sc.controllers))]
    notes = study_notes(sc, design, nominal, per_failed, len(runs), acc, noisy_controllers(params), limits, sens)
    return MonteCarloResult(sc, nominal, runs, summ, sens, ts, design, reservoir, notes)


def study_notes(sc, design, nominal, failed: dict, n_rows: int, accuracy: list, noisy: np.ndarray,
                limits: list[dict], sensitivity: pd.DataFrame | None = None) -> list[str]:
    """The statements of mc_notes.txt: the design, not-computed runs (``failed``: per
    controller, of ``n_rows`` rows), step-check notes (``accuracy``, one per controller or
    None), the bounds' unmet assumptions (``limits``: per controller, the longest time
    at the torque and wheel-speed limits [s]), and the outputs of ``sensitivity`` that no
    input ranks because they do not vary."""
    notes = [
        f"{design.runs} runs, plan {design.plan}"
        + (f" in {design.n_replicates} independent replicates" if design.plan != "random" else "")
        + f", seed {design.seed}; the {len(design.dims)} uncertain quantities are sampled independently"
        + (f" ({', '.join(d.key for d in design.dims)})" if design.dims else ""),
        f"estimates: {sc.uncertainty.estimates}",
    ] + list(design.warnings) + list(nominal.notes)
    n_failed = int(sum(failed.values()))
    if n_failed:
        per = ", ".join(f"{c}: {k}" for c, k in failed.items() if k)
        notes.insert(0, f"NOT COMPUTED: {n_failed} of {n_rows} runs ({per}) produced non-finite states, "
                        f"numerical failures, not falls; they are excluded from P(fall), every other probability, "
                        f"quantile and the sensitivity ranking (status column of runs.csv)")
    notes += [note for note in accuracy if note]
    for j, ctrl in enumerate(sc.controllers):
        unmet = assumption_problems(sc, ctrl, True, bool(noisy[j]), limits=limits[j])["l1"]
        if unmet:
            notes.append(f"{ctrl.name}: bounds are not guarantees here ({'; '.join(unmet)})")
    if sensitivity is not None and len(sensitivity) and design.runs >= 4:   # fewer: no correlations at all
        for (name, out), g in sensitivity.groupby(["controller", "output"], sort=False):
            if g["spearman"].isna().all():
                notes.append(f"{name}: {out} has one value in every computed run: no input ranks it "
                             f"(blank in sensitivity.csv)")
    return notes
