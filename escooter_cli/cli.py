"""The ``escooter`` command line: parse, call the library, write, set the exit code.

No numerics here. Errors a user can fix print one line per problem and exit with code 2;
Ctrl-C exits with 130 and leaves no partial output.
"""

from __future__ import annotations

import os
import shutil
import sys
import time
from enum import Enum
from importlib import resources
from pathlib import Path
from typing import Annotated, Optional

import numpy as np
import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from . import __version__
from .errors import EscooterError

app = typer.Typer(
    name="escooter",
    help="Balance of riderless e-scooters: simulate the paper's model, check its bounds, study uncertainty.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)
studies_app = typer.Typer(help="The example studies shipped with escooter.", no_args_is_help=True)
app.add_typer(studies_app, name="studies")
sweep_app = typer.Typer(help="Sweeps: K_p x K_d gain maps, or any scalar scenario key.", no_args_is_help=True)
app.add_typer(sweep_app, name="sweep")

_WIDTH = max(100, shutil.get_terminal_size((120, 24)).columns)
out_console = Console(highlight=False, width=_WIDTH)
err_console = Console(stderr=True, highlight=False, width=_WIDTH)


def fail(lines: list[str] | str, code: int = 2) -> None:
    for line in [lines] if isinstance(lines, str) else lines:
        err_console.print(f"error: {line}", markup=False, soft_wrap=True)
    raise typer.Exit(code)


def run_guarded(fn, engine: bool = False):
    """Call fn(); turn EscooterError into exit 2, Ctrl-C into exit 130, an OSError into one line.

    Ctrl-C is handled by :mod:`escooter_cli.interrupt` for the whole call; with ``engine``,
    a first compile of the simulation engine is announced (and Ctrl-C held until it ends).
    """
    from . import interrupt, outputs

    del outputs.written[:]  # what this command writes (a Ctrl-C's message says so)
    with interrupt.handling():
        try:
            interrupt.check()  # a Ctrl-C during the imports, swallowed on its way
            if engine:
                with interrupt.CompileNotice(lambda msg: err_console.print(f"note: {msg}", markup=False)):
                    return fn()
            return fn()
        except EscooterError as exc:
            lines = exc.lines() if hasattr(exc, "lines") else [str(exc)]
            fail(lines)
        except KeyboardInterrupt:
            interrupt.acknowledge()
            err_console.print(_interrupted_words(outputs.written), markup=False)
            raise typer.Exit(130) from None
        except OSError as exc:  # a file the command reads or writes, outside the checked paths
            where = f"{exc.filename}: " if exc.filename else ""
            fail(f"{where}{exc.strerror or exc}")


def _interrupted_words(written, got: str = "") -> str:
    if written:
        return f"interrupted{got}; {', '.join(str(p) for p in written)} had been written whole"
    return f"interrupted{got}; nothing was written"


def _note(msg: str) -> None:
    err_console.print(f"note: {msg}", markup=False)


def _open_output(target: Path, force: bool):
    """The study's output directory, checked and locked before any run; notes said at once."""
    from . import outputs

    od = outputs.OutputDir(target, force)
    for note in od.notes:
        _note(note)
    od.notes = []
    return od


def _version(value: bool):
    if value:
        out_console.print(f"escooter {__version__}")
        raise typer.Exit()


@app.callback()
def main_callback(
    version: Annotated[Optional[bool], typer.Option("--version", callback=_version, is_eager=True,
                                                    help="Print the version and exit.")] = None,
):
    """escooter command line."""


class Executor(str, Enum):
    local = "local"
    dask = "dask"


class ImageFormat(str, Enum):
    png = "png"
    svg = "svg"
    pdf = "pdf"


# Options shared by simulate and the sweeps: one declaration each, so their names and help agree.
ScenarioArg = Annotated[Path, typer.Argument(help="Scenario YAML file.")]
ForceOpt = Annotated[bool, typer.Option("--force", help="Replace an earlier escooter output in --out.")]
SeedOpt = Annotated[Optional[int], typer.Option("--seed", help="Seed (overrides uncertainty.seed).")]
WorkersOpt = Annotated[Optional[int], typer.Option("--workers", help="Worker processes (default: all cores).")]
ChunkOpt = Annotated[Optional[int], typer.Option("--chunk-size", help="Runs per chunk (default: automatic).")]
SchedulerOpt = Annotated[Optional[str], typer.Option("--scheduler", help="Dask scheduler address (tcp://host:8786).")]
ExecutorOpt = Annotated[Optional[Executor], typer.Option(
    "--executor", help="local processes, or dask (a local Dask cluster without --scheduler).")]
MaxTorqueOpt = Annotated[Optional[float], typer.Option(
    "--max-torque-nm", help="Limit on the 95 % quantile of peak |tau| [N m].")]
MaxRollOpt = Annotated[Optional[float], typer.Option(
    "--max-roll-deg", help="Limit on the 95 % quantile of max |theta| [deg].")]
SweepOutOpt = Annotated[Optional[Path], typer.Option("--out", "-o", help="Output directory.")]
ExtraFormatOpt = Annotated[list[ImageFormat], typer.Option("--format", help="Extra figure formats.")]
SweepRunsOpt = Annotated[Optional[int], typer.Option("--runs", help="Runs per grid point (uncertainty section).")]

def _fmt(x, digits=4):
    import math

    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.{digits}g}"


def print_summary(result) -> None:
    s = result.summary
    table = Table(title=f"{result.scenario.title or 'simulation'}\nmeasured after the settle time")
    heads = ("controller", "settle\n[s]", "max |θ|\n[deg]", "at\n[s]", "max |θ'|\n[deg/s]",
             "peak |τ|\n[N m]", "RMS τ\n[N m]", "upright", "fell")
    for col in heads:
        table.add_column(escape(col), justify="left" if col == "controller" else "right")
    for _, r in s.iterrows():
        table.add_row(
            escape(r["controller"]), _fmt(r["settle_time_s"], 3), _fmt(r["theta_max_deg"]), _fmt(r["theta_max_time_s"]),
            _fmt(r["theta_dot_max_rad_s"] * 57.29577951308232), _fmt(r["tau_peak_Nm"]), _fmt(r["tau_rms_Nm"]),
            "stable" if r["upright_stable"] else "UNSTABLE",
            f"{r['fall_time_s']:.3f} s" if r["fallen"] else "no",
        )
    out_console.print(table)
    print_bounds(result.bounds)
    for note in result.notes:
        out_console.print(f"note: {note}", markup=False)
    for msg in result.warnings["message"]:
        err_console.print(f"warning: {msg}", markup=False)


FAMILY_NAMES = {"paper": "paper (Thm 1 / Lemma 1)", "l1": "L1 worst case", "tight": "tight"}


def print_bounds(bounds) -> None:
    """Measured peaks against each bound family (a posteriori suprema), then the verdict in words."""
    if bounds is None or bounds.empty:
        return
    post = bounds[bounds["supremum"] == "a_posteriori"]
    table = Table(title="measured / bound (a posteriori disturbance supremum; free response included)")
    table.add_column("controller")
    table.add_column("quantity")
    table.add_column("measured", justify="right")
    for fam in ("paper", "l1", "tight"):
        table.add_column(escape(FAMILY_NAMES[fam]), justify="right")
    for (ctrl, q), g in post.groupby(["controller", "quantity"], sort=False):
        unit = g["unit"].iloc[0]
        cells = []
        for fam in ("paper", "l1", "tight"):
            r = g[g["family"] == fam].iloc[0]
            if pd_isna(r["bound"]):
                cells.append("n/a")
                continue
            word = "VIOLATED" if r["violated"] else "held"
            mark = "*" if not r["assumptions_met"] else ""
            cells.append(f"{word}{mark} {_fmt(r['ratio'], 3)} of {_fmt(r['bound'], 3)}")
        table.add_row(escape(ctrl), "|θ|" if q == "theta" else "|θ'|", f"{_fmt(g['measured'].iloc[0], 4)} {unit}",
                      *cells)
    out_console.print(table)
    bad = post[post["violated"].fillna(False).astype(bool)]
    if not bounds["violated"].fillna(False).astype(bool).any():
        out_console.print("every bound held for every controller, with a posteriori and a priori suprema "
                          "(bounds.csv)", markup=False)
    else:
        for _, r in bad.iterrows():
            q = "|theta|" if r["quantity"] == "theta" else "|theta_dot|"
            out_console.print(
                f"VIOLATED: {r['controller']} {q} exceeds the {FAMILY_NAMES[r['family']]} bound: measured "
                f"{r['measured']:.4g} {r['unit']} > {r['bound']:.4g} (ratio {r['ratio']:.3g})", markup=False)
    na = post[post["bound"].isna()]
    for _, r in na.drop_duplicates(["controller", "family"]).iterrows():
        out_console.print(f"{r['controller']} {r['family']}: {r['verdict']}", markup=False)
    if (~post["assumptions_met"]).any():
        out_console.print("* assumptions not met (see the assumptions column of bounds.csv): not a guarantee",
                          markup=False)


def pd_isna(x) -> bool:
    import pandas as pd

    return bool(pd.isna(x))


def _pct(p: float) -> str:
    """A probability as per cent with up to three significant figures (100, 0.95, 0)."""
    v = 100.0 * float(p)
    if v == 0.0 or v == 100.0:
        return f"{v:.0f}"
    return f"{v:.3g}" if v >= 0.01 else f"{v:.1e}"


def print_montecarlo(mc) -> None:
    s = mc.summary.set_index(["controller", "metric"])
    table = Table(title=f"{mc.scenario.title or 'Monte Carlo'}: {mc.design.runs} runs "
                        f"(probabilities in per cent, with 95 % Wilson intervals)")
    heads = ("controller", "P(fall)\n[%]", "P(|θ| > paper)\n[%]", "P(|θ| > L1)\n[%]", "P(|θ| > tight)\n[%]",
             "P(|θ'| > Lemma 1)\n[%]", "max |θ| q95\n[deg]", "peak |τ| q95\n[N m]")
    for h in heads:
        table.add_column(escape(h), justify="left" if h == "controller" else "right")

    def prob(ctrl, metric):
        try:
            r = s.loc[(ctrl, metric)]
        except KeyError:
            return "-"
        if not r["n"]:
            return "n/a"
        return _pct(r['mean']) + f" [{_pct(r['ci_low'])}, {_pct(r['ci_high'])}]"

    for ctrl in [c.name for c in mc.scenario.controllers]:
        q_th = s.loc[(ctrl, "theta_max_rad"), "q95"] * 57.29577951308232
        q_tau = s.loc[(ctrl, "tau_peak_Nm"), "q95"]
        table.add_row(escape(ctrl), prob(ctrl, "P(fallen)"), prob(ctrl, "P(theta_paper_post_violated)"),
                      prob(ctrl, "P(theta_l1_post_violated)"), prob(ctrl, "P(theta_tight_post_violated)"),
                      prob(ctrl, "P(theta_dot_paper_post_violated)"), _fmt(q_th), _fmt(q_tau))
    out_console.print(table)
    for note in mc.notes:
        out_console.print(f"note: {note}", markup=False)


def _progress_bar(what: str = "runs"):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, \
        TimeRemainingColumn

    return Progress(TextColumn(escape(what)), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    TextColumn("left"), TimeRemainingColumn(), console=err_console, transient=False)


class _PlainProgress:
    """Progress as lines, for a log (stderr is not a terminal): the start, every tenth, the end."""

    STEPS = 10

    def __init__(self, what: str):
        self.what = what
        self.shown = -1

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def add_task(self, what, total=None):
        return 0

    def update(self, task, completed=0, total=None):
        step = self.STEPS * completed // total if total else (1 if completed else 0)
        if step > self.shown:
            self.shown = step
            err_console.print(f"{self.what}: {completed} of {total if total else '?'}", markup=False)

    def stop(self):
        pass


def _run_with_progress(executor, what: str, total: int | None, call):
    """call(progress) under a progress display of ``what``; always closes the executor.
    Ctrl-C stops the workers at once, says how far the study got, and exits 130 with
    nothing written. The executor's notes (a worker that died, its chunk resubmitted) are
    printed as they come."""
    from . import interrupt, outputs

    if hasattr(executor, "notify"):
        executor.notify = _note
    done = [0, total]
    display = _progress_bar(what) if err_console.is_terminal else _PlainProgress(what)
    with display as bar:
        task = bar.add_task(what, total=total)

        def progress(n, total_):
            done[0], done[1] = n, total_
            bar.update(task, completed=n, total=total_)
            interrupt.check()

        try:
            if total:
                progress(0, total)
            return call(progress)
        except KeyboardInterrupt:
            interrupt.acknowledge()
            bar.stop()
            executor.close(wait=False)
            got = f" after {done[0]} of {done[1]} {what}" if done[1] else ""
            err_console.print(_interrupted_words(outputs.written, got), markup=False)
            raise typer.Exit(130) from None
        finally:
            executor.close()


@app.command()
def simulate(
    scenario: ScenarioArg,
    out: Annotated[Optional[Path], typer.Option("--out", "-o", help="Output directory (default: out/<scenario name>).")] = None,
    force: ForceOpt = False,
    fmt: Annotated[list[ImageFormat], typer.Option("--format", help="Figure formats (repeatable); png is always written.")] = [],  # noqa: B006
    runs: Annotated[Optional[int], typer.Option("--runs", help="Monte Carlo: number of runs (overrides uncertainty.runs).")] = None,
    seed: SeedOpt = None,
    workers: WorkersOpt = None,
    chunk_size: ChunkOpt = None,
    scheduler: SchedulerOpt = None,
    executor_name: ExecutorOpt = None,
):
    """Simulate every controller of SCENARIO; write CSV tables, figures and the resolved scenario.

    With an uncertainty section, run the Monte Carlo study it describes.
    """

    def body():
        from . import outputs, plots
        from .scenario import load_scenario
        from .simulation import simulate as run

        started = time.perf_counter()
        sc = load_scenario(scenario)
        target = out if out is not None else Path("out") / scenario.stem
        formats = ["png"] + [f.value for f in fmt if f.value != "png"]
        if sc.uncertainty is None:
            if runs is not None or seed is not None:
                fail("--runs and --seed need an uncertainty section in the scenario (see `escooter schema`)")
            with _open_output(target, force) as od:  # checked and locked before the run
                result = run(sc)
                with od.writing():
                    write_simulation(od, result, formats)
                od.commit(outputs.base_manifest("simulate", scenario, started, mode="deterministic",
                                                controllers=[c.name for c in result.scenario.controllers]))
            print_summary(result)
            out_console.print(f"wrote {target}/ (timeseries.csv, summary.csv, bounds.csv, warnings.csv, "
                              f"{', '.join(f'*.{f}' for f in formats)}, scenario.resolved.yaml, manifest.json)",
                              markup=False)
            return
        from .executor import make_executor
        from .montecarlo import run_montecarlo
        from .uncertainty import with_runs_and_seed

        sc = with_runs_and_seed(sc, runs, seed)  # checked before any worker starts
        total = runs if runs is not None else sc.uncertainty.runs
        with _open_output(target, force) as od:  # checked and locked before the runs
            executor = make_executor(workers, scheduler, executor_name.value if executor_name else None)
            mc = _run_with_progress(executor, "runs", total, lambda progress: run_montecarlo(
                sc, runs=runs, seed=seed, executor=executor, chunk_size=chunk_size, progress=progress))
            _note(f"writing {target}/")
            with od.writing():
                write_simulation(od, mc.nominal, formats, timeseries=mc.timeseries, figures=False)
                od.write_csv("runs.csv", mc.runs)
                od.write_csv("mc_summary.csv", mc.summary)
                od.write_csv("sensitivity.csv", mc.sensitivity)
                od.write_text("mc_notes.txt", "\n".join(mc.notes) + "\n")
                plots.montecarlo_figures(mc, od.tmp, formats, od.path)
            od.commit(outputs.base_manifest(
                "simulate", scenario, started, mode="montecarlo", runs=mc.design.runs, seed=mc.design.seed,
                plan=mc.design.plan, workers=mc.workers, simulation_wall_time_s=round(mc.wall_time_s, 3),
                reservoir_runs=int(mc.reservoir.size), executor_events=list(getattr(executor, "events", [])),
                controllers=[c.name for c in mc.scenario.controllers]))
        print_summary(mc.nominal)
        print_montecarlo(mc)
        out_console.print(f"{mc.design.runs} runs in {mc.wall_time_s:.1f} s on {mc.workers} worker(s); wrote "
                          f"{target}/ (runs.csv, mc_summary.csv, sensitivity.csv, timeseries.csv, figures, "
                          f"manifest.json)", markup=False)

    run_guarded(body, engine=True)


def write_simulation(od, result, formats, timeseries=None, figures=True) -> None:
    """The deterministic tables (and figures) of a result into an output directory."""
    from . import plots
    from .scenario import dump_scenario

    od.write_csv("timeseries.csv", result.timeseries if timeseries is None else timeseries)
    od.write_csv("summary.csv", result.summary)
    od.write_csv("bounds.csv", result.bounds)
    od.write_csv("warnings.csv", result.warnings)
    od.write_text("scenario.resolved.yaml", dump_scenario(result.scenario))
    if figures:
        plots.simulation_figures(result, od.tmp, formats, od.path)


def _sweep_common(kind, scenario, out, force, fmt, runs, seed, workers, chunk_size, controller, max_torque_nm,
                  max_roll_deg, make_grid, scheduler=None, executor_name=None, max_fall_probability=None):
    from . import outputs, plots
    from .executor import make_executor
    from .scenario import dump_scenario, load_scenario
    from .uncertainty import with_runs_and_seed

    started = time.perf_counter()
    sc = load_scenario(scenario)
    target = out if out is not None else Path("out") / f"{scenario.stem}_sweep_{kind}"
    outputs.check_output_dir(target, force)
    if sc.uncertainty is None and (runs is not None or seed is not None):
        fail("--runs and --seed need an uncertainty section in the scenario (see `escooter schema`)")
    sc = with_runs_and_seed(sc, runs, seed)  # checked before any worker starts
    spec = sc.sweep
    ctrl = controller or (spec.controllers if spec is not None else None)
    max_t = max_torque_nm if max_torque_nm is not None else (spec.max_torque_nm if spec else None)
    max_r = max_roll_deg if max_roll_deg is not None else (spec.max_roll_deg if spec else None)
    call = make_grid(sc)
    formats = ["png"] + [f.value for f in fmt if f.value != "png"]
    with _open_output(target, force) as od:  # checked and locked before the runs
        executor = make_executor(workers, scheduler, executor_name.value if executor_name else None)
        result = _run_with_progress(executor, "grid points", None, lambda progress: call(
            sc, ctrl, runs, seed, executor, chunk_size, progress, max_t, max_r))
        sizing = None
        if max_fall_probability is not None:
            from .sweep import smallest_sufficient

            sizing = smallest_sufficient(result, max_fall_probability)
        _note(f"writing {target}/")
        with od.writing():
            od.write_csv("sweep.csv", result.table)
            od.write_csv("recommended.csv", result.recommendation)
            if sizing is not None:
                od.write_csv("sizing.csv", sizing)
            od.write_text("scenario.resolved.yaml", dump_scenario(result.scenario))
            od.write_text("sweep_notes.txt", "\n".join(result.notes) + "\n")
            plots.sweep_figures(result, od.tmp, formats, od.path)
        od.commit(outputs.base_manifest(
            "sweep", scenario, started, mode=f"sweep {kind}", sweep_kind=kind, key=result.key,
            axes={k: [float(x) for x in v] for k, v in result.axes.items()}, runs=result.runs,
            seed=sc.uncertainty.seed if sc.uncertainty is not None and seed is None else seed,
            workers=result.workers, simulation_wall_time_s=round(result.wall_time_s, 3),
            executor_events=list(getattr(executor, "events", [])),
            controllers=sorted(set(result.table["controller"]))))
    print_recommendation(result)
    if sizing is not None:
        print_sizing(sizing)
    n_pts = result.table["point"].nunique()
    out_console.print(f"{n_pts} grid points x {result.table['controller'].nunique()} controller(s) x "
                      f"{result.runs} run(s) in {result.wall_time_s:.1f} s on {result.workers} worker(s); wrote "
                      f"{target}/ (sweep.csv, recommended.csv, sweep_*.png, pareto.png, manifest.json)",
                      markup=False)


def print_sizing(sizing) -> None:
    for _, r in sizing.iterrows():
        head = f"smallest {r['key']} with P(fall) <= {r['max_fall_probability']:g} ({r['runs']} runs)"
        if r["found"]:
            out_console.print(f"{head}: {r['controller']}: {r['value']:.4g} (P(fall) = {r['fall_rate']:.3g}, 95 % "
                              f"interval {r['fall_rate_low']:.3g}-{r['fall_rate_high']:.3g}; {r['reason']})",
                              markup=False)
        else:
            out_console.print(f"{head}: {r['controller']}: none on the grid; {r['reason']}", markup=False)


def print_recommendation(result) -> None:
    t = result.table
    unstable = t[~t["upright_stable"]]
    for n, g in unstable.groupby("controller"):
        out_console.print(f"{n}: {len(g)} of {t[t['controller'] == n].shape[0]} grid points have an unstable "
                          f"upright (linearised loop); they are hatched, not scored", markup=False)
    rec = result.recommendation
    if rec is None or rec.empty:
        return
    lim = []
    if rec["max_torque_Nm"].notna().any():
        lim.append(f"q95 peak |τ| <= {rec['max_torque_Nm'].iloc[0]:g} N m")
    if rec["max_roll_deg"].notna().any():
        lim.append(f"q95 max |θ| <= {rec['max_roll_deg'].iloc[0]:g} deg")
    head = "recommended (" + (", ".join(lim) if lim else "no limits given: least peak torque") + ")"
    for _, r in rec.iterrows():
        if r["found"]:
            what = (f"K_p = {r['kp_Nm_rad']:.4g} N m/rad, K_d = {r['kd_Nms_rad']:.4g} N m s/rad"
                    if result.kind == "gains" else f"{result.key} = "
                    f"{result.table.loc[result.table['point'] == r['point'], list(result.axes)[0]].iloc[0]:.4g}")
            out_console.print(f"{head}: {r['controller']}: {what} (q95 peak |τ| {r['tau_peak_q95_Nm']:.4g} N m, "
                              f"q95 max |θ| {r['theta_max_q95_deg']:.4g} deg)", markup=False)
        else:
            out_console.print(f"{head}: {r['controller']}: none; {r['reason']}", markup=False)
    for note in result.notes:
        out_console.print(f"note: {note}", markup=False)


@sweep_app.command("gains")
def sweep_gains_cmd(
    scenario: ScenarioArg,
    kp: Annotated[Optional[str], typer.Option("--kp", help="K_p grid: start:stop:count, log:start:stop:count or a,b,c [N m/rad].")] = None,
    kd: Annotated[Optional[str], typer.Option("--kd", help="K_d grid, same forms [N m s/rad].")] = None,
    controller: Annotated[Optional[list[str]], typer.Option("--controller", help="Controller(s) to sweep (default: all).")] = None,
    out: SweepOutOpt = None,
    force: ForceOpt = False,
    fmt: ExtraFormatOpt = [],  # noqa: B006
    runs: SweepRunsOpt = None,
    seed: SeedOpt = None,
    workers: WorkersOpt = None,
    chunk_size: ChunkOpt = None,
    max_torque_nm: MaxTorqueOpt = None,
    max_roll_deg: MaxRollOpt = None,
    scheduler: SchedulerOpt = None,
    executor_name: ExecutorOpt = None,
):
    """Map every controller over a K_p x K_d grid; recommend the least-torque pair within limits."""

    def make_grid(sc):
        from .sweep import check_gains, parse_spec, sweep_gains

        spec = sc.sweep
        kp_s = kp if kp is not None else (spec.kp if spec is not None else None)
        kd_s = kd if kd is not None else (spec.kd if spec is not None else None)
        if kp_s is None or kd_s is None:
            fail("give --kp and --kd (or a sweep section with kp and kd in the scenario)")
        kp_v = parse_spec(kp_s, "--kp") if isinstance(kp_s, str) else np.asarray(kp_s, float)
        kd_v = parse_spec(kd_s, "--kd") if isinstance(kd_s, str) else np.asarray(kd_s, float)
        check_gains(sc, kp_v, kd_v, controller or (spec.controllers if spec is not None else None))

        def call(sc, ctrl, runs, seed, executor, chunk_size, progress, max_t, max_r):
            return sweep_gains(sc, kp_v, kd_v, ctrl, runs, seed, executor, chunk_size, progress, max_t, max_r)

        return call

    run_guarded(lambda: _sweep_common("gains", scenario, out, force, fmt, runs, seed, workers, chunk_size,
                                      controller, max_torque_nm, max_roll_deg, make_grid, scheduler, executor_name),
                engine=True)


@sweep_app.command("param")
def sweep_param_cmd(
    scenario: ScenarioArg,
    key: Annotated[str, typer.Option("--key", help="Scalar scenario key, e.g. scooter.com_height or controllers.PD.kd.")],
    values: Annotated[str, typer.Option("--values", help="Values: start:stop:count, log:start:stop:count or a,b,c (the key's units).")],
    controller: Annotated[Optional[list[str]], typer.Option("--controller", help="Controller(s) to evaluate (default: all).")] = None,
    out: SweepOutOpt = None,
    force: ForceOpt = False,
    fmt: ExtraFormatOpt = [],  # noqa: B006
    runs: Annotated[Optional[int], typer.Option("--runs", help="Runs per value (uncertainty section).")] = None,
    seed: SeedOpt = None,
    workers: WorkersOpt = None,
    chunk_size: ChunkOpt = None,
    max_torque_nm: MaxTorqueOpt = None,
    max_roll_deg: MaxRollOpt = None,
    scheduler: SchedulerOpt = None,
    executor_name: ExecutorOpt = None,
    max_fall_probability: Annotated[Optional[float], typer.Option("--max-fall-probability", min=0.0, max=1.0, help="Report the smallest value (of a limit: more is better) keeping P(fall) at or below this.")] = None,
):
    """Sweep one scalar scenario key (controllers by name) and show its effect on balance."""

    def make_grid(sc):
        from .sweep import check_param, parse_spec, sweep_param

        vals = parse_spec(values, "--values")
        check_param(sc, key, vals, controller)

        def call(sc, ctrl, runs, seed, executor, chunk_size, progress, max_t, max_r):
            return sweep_param(sc, key, vals, ctrl, runs, seed, executor, chunk_size, progress, max_t, max_r)

        return call

    run_guarded(lambda: _sweep_common("param", scenario, out, force, fmt, runs, seed, workers, chunk_size,
                                      controller, max_torque_nm, max_roll_deg, make_grid, scheduler, executor_name,
                                      max_fall_probability), engine=True)



@app.command()
def report(
    dirs: Annotated[list[Path], typer.Argument(help="Output directories of escooter simulate and sweep.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="The HTML file to write (a Markdown twin goes beside it).")],
    force: Annotated[bool, typer.Option("--force", help="Overwrite an existing report.")] = False,
):
    """Write one self-contained HTML report (and a Markdown twin) of one or more study outputs."""

    def body():
        from .report import build_report

        written = build_report(dirs, out, force=force)
        out_console.print(f"wrote {', '.join(str(p) for p in written)}", markup=False)

    run_guarded(body)


@app.command()
def validate(scenario: Annotated[Path, typer.Argument(help="Scenario YAML file.")]):
    """Check SCENARIO (keys, types, ranges, inputs) without running it."""

    def body():
        from .scenario import load_scenario
        from .simulation import prepare

        sc = load_scenario(scenario)
        try:
            prep = prepare(sc)
        except EscooterError as exc:
            if hasattr(exc, "problems") and exc.source is None:
                exc.source = str(scenario)
            raise
        out_console.print(f"{scenario}: valid ({len(sc.controllers)} controller(s), {sc.n_steps} steps of "
                          f"{sc.time_step} s)", markup=False)
        for c, info in zip(sc.controllers, prep.loops):
            state = "stable" if info.stable else "UNSTABLE"
            out_console.print(f"  {c.name}: {c.law}, K_eff = {info.k_eff:.4g} N m/rad ({state} upright), "
                              f"settle time {info.settle_time:.3g} s", markup=False)

    run_guarded(body)


@app.command()
def schema(
    out: Annotated[Optional[Path], typer.Option("--out", "-o", help="Write to this file instead of printing.")] = None,
    force: Annotated[bool, typer.Option("--force", help="Overwrite an existing file.")] = False,
):
    """Print the scenario reference: every key with its unit, default and allowed range."""

    def body():
        from . import outputs
        from .scenario import schema_reference

        text = schema_reference()
        if out is None:
            sys.stdout.write(text)
            return
        for note in outputs.write_file(out, text, "--out", force):
            _note(note)

    run_guarded(body)


def _study_files():
    root = resources.files("escooter_cli") / "studies"
    return sorted((p for p in root.iterdir() if p.name.endswith(".yaml")), key=lambda p: p.name)


@studies_app.command("list")
def studies_list():
    """List the shipped studies with their titles."""
    import yaml

    for p in _study_files():
        try:
            title = (yaml.safe_load(p.read_text(encoding="utf-8")) or {}).get("title", "")
        except yaml.YAMLError:
            title = ""
        out_console.print(f"{p.name[:-5]:<22} {title}", markup=False)


@studies_app.command("copy")
def studies_copy(
    name: Annotated[str, typer.Argument(help="Study name (see `escooter studies list`).")],
    dest: Annotated[str, typer.Argument(help="Destination directory (an existing one, or ending in /) or file.")] = ".",
    force: Annotated[bool, typer.Option("--force", help="Overwrite an existing file.")] = False,
):
    """Copy a shipped study out, to edit and run."""

    def body():
        from . import outputs

        files = {p.name[:-5]: p for p in _study_files()}
        key = name[:-5] if name.endswith(".yaml") else name
        if key not in files:
            fail(f"no study named {name!r}; available: {', '.join(files)}")
        d = Path(dest)
        # a directory: one that exists (also through a link), ".", "..", or a name ending in a slash
        as_dir = dest in ("", ".", "..") or dest.endswith(("/", os.sep)) or os.path.isdir(d)
        target = d / f"{key}.yaml" if as_dir else d
        for note in outputs.write_file(target, files[key].read_bytes(), "", force):
            _note(note)
        out_console.print(f"copied {key} to {target}", markup=False)

    run_guarded(body)


def main() -> None:
    from . import interrupt

    try:
        app()
    except KeyboardInterrupt:  # pragma: no cover - outside a command body
        interrupt.acknowledge()
        err_console.print("interrupted", markup=False)
        _exit_now(130)
    except SystemExit as exc:
        if interrupt.requested():
            # stopped by Ctrl-C, and cleaned up (workers killed, temporaries removed): skip
            # the interpreter's teardown of pandas, scipy and numba, which takes seconds
            _exit_now(exc.code if isinstance(exc.code, int) else 130)
        raise
    finally:
        interrupt.acknowledge()  # no repeated SIGINT while the interpreter shuts down


def _exit_now(code: int) -> None:
    mp_util = sys.modules.get("multiprocessing.util")
    if mp_util is not None:  # release semaphores and pipes (else the resource tracker warns of leaks)
        try:
            mp_util._run_finalizers(0)
        except Exception:  # noqa: BLE001 - exiting anyway
            pass
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # pragma: no cover - closed
            pass
    os._exit(code)


if __name__ == "__main__":  # pragma: no cover
    main()
