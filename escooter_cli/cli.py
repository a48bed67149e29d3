"""The ``escooter`` command line: parse, call the library, write, set the exit code.

No numerics here. Errors a user can fix print one line per problem and exit with code 2;
Ctrl-C exits with 130 and leaves no partial output.
"""

from __future__ import annotations

import os
import sys
import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass
from enum import Enum
from importlib import resources
from pathlib import Path
from typing import Annotated, Optional

import numpy as np
import typer
from typer.core import TyperGroup

from . import __version__, labels
from .console import (_PlainProgress, _progress_bar, announce_study, err_console, out_console, print_montecarlo,
                      print_rare_events, print_recommendation, print_recover, print_sizing, print_sobol,
                      print_stability, print_summary, print_tune, print_written)
from .errors import EscooterError


def _option_name(param) -> str:
    """How the user wrote a parameter: ``--runs``, or ``SCENARIO`` for an argument."""
    opts = [o for o in (getattr(param, "opts", None) or []) if o.startswith("--")] or list(
        getattr(param, "opts", None) or [])
    if getattr(param, "param_type_name", "") == "argument" or not opts:
        return str(getattr(param, "name", None) or "argument").upper()
    return max(opts, key=len)


def _as_typed(value) -> str:
    """A command-line value as the user typed it (quoted only when that would be unclear)."""
    text = str(value)
    return text if text and text.strip() == text and text.isprintable() and " " not in text else repr(text)


def usage_error_line(exc) -> str:
    """One line for a command-line usage error (Typer's are three): the command, the option
    or argument, the value given and what is allowed, and where to read more."""
    ctx = getattr(exc, "ctx", None)
    command = ctx.command_path if ctx is not None else "escooter"
    param = getattr(exc, "param", None)
    kind = type(exc).__name__
    cause = exc.__cause__
    if kind == "MissingParameter":
        name = _option_name(param) if param is not None else "a parameter"
        what = "argument" if getattr(param, "param_type_name", "") == "argument" else "option"
        line = f"missing {what} {name}"
    elif param is not None:
        msg = exc.message
        if cause is not None and hasattr(cause, "errors"):  # pydantic's error behind Typer's conversion
            err = cause.errors(include_url=False)[0]
            msg = str(err["msg"])
            if msg.startswith("Value error, "):
                msg = msg[len("Value error, "):]
            msg = msg.split(", unable to parse")[0]
            if "input" in err and not msg.startswith(repr(err["input"])):
                msg = f"{msg}, got {_as_typed(err['input'])}"
        line = f"{_option_name(param)}: {msg.rstrip('.')}"
    elif kind == "NoSuchOption":
        line = exc.format_message().replace("No such option: ", "no such option ").replace("(Possible options:", "(options:")
    else:
        text = exc.format_message()
        line = text[:1].lower() + text[1:]
    line = " ".join(line.split()).rstrip(".")
    return f"{command}: {line} (see `{command} --help`)"


# Typer's usage errors: its own vendored click's exceptions (recent Typer) or click's
_USAGE_ERRORS: tuple[type, ...] = tuple(t for t in (getattr(typer, "TyperException", None),) if t is not None)
try:
    import click as _click

    _USAGE_ERRORS += (_click.ClickException,)
except ImportError:  # pragma: no cover - recent Typer without click installed
    pass


class _OneLineErrors(TyperGroup):
    """The top-level group: usage errors (a bad value, a missing argument, an unknown
    option) are one line, exit code 2, like every other error of the tool."""

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        # the command line each manifest records: the arguments this command was given (not
        # sys.argv, which is another program's when the command is invoked in-process)
        from . import outputs

        outputs.COMMAND_LINE = [prog_name or Path(sys.argv[0]).name,
                                *(sys.argv[1:] if args is None else [str(a) for a in args])]
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except _USAGE_ERRORS as exc:
            if type(exc).__name__ == "NoArgsIsHelpError":  # no arguments at all: the help text
                exc.show()
            else:
                err_console.print(f"error: {usage_error_line(exc)}", markup=False, soft_wrap=True)
            sys.exit(getattr(exc, "exit_code", 2))
        except typer.Abort:
            err_console.print("error: aborted", markup=False)
            sys.exit(1)
        sys.exit(rv if isinstance(rv, int) else 0)


app = typer.Typer(
    cls=_OneLineErrors,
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


class SimulateFormat(str, Enum):
    """Figure formats, and the per-run table's (csv or parquet) of a Monte Carlo study."""

    png = "png"
    svg = "svg"
    pdf = "pdf"
    csv = "csv"
    parquet = "parquet"


# Options shared by simulate and the sweeps: one declaration each, so their names and help agree.
ScenarioArg = Annotated[Path, typer.Argument(help="Scenario YAML file.")]
ForceOpt = Annotated[bool, typer.Option("--force", help="Replace an earlier escooter output in --out.")]
SeedOpt = Annotated[Optional[int], typer.Option("--seed", help="Seed (overrides uncertainty.seed).")]
WorkersOpt = Annotated[Optional[int], typer.Option("--workers", help="Worker processes (default: all cores).")]
ChunkOpt = Annotated[Optional[int], typer.Option("--chunk-size", min=1,
                                                 help="Runs per chunk, at least 1 (default: automatic).")]
SchedulerOpt = Annotated[Optional[str], typer.Option("--scheduler", help="Dask scheduler address (tcp://host:8786).")]
ExecutorOpt = Annotated[Optional[Executor], typer.Option(
    "--executor", help="local processes, or dask (a local Dask cluster without --scheduler).")]


def _finite_in(low: float, high: float | None, low_open: bool, unit: str):
    """A Typer callback accepting None or a finite number in the range (low, high]."""
    import math

    def check(value):
        if value is None:
            return value
        above = value > low if low_open else value >= low
        if not (math.isfinite(value) and above and (high is None or value <= high)):
            lo = f"> {low:g}" if low_open else f">= {low:g}"
            rng = f"{lo} and <= {high:g}" if high is not None else lo
            raise typer.BadParameter(f"must be a finite number {rng}{unit}, got {value:g}")
        return value

    return check


MaxTorqueOpt = Annotated[Optional[float], typer.Option(
    "--max-torque-nm", callback=_finite_in(0.0, None, True, " [N m]"),
    help=f"Limit on the 95 % quantile of {labels.label('tau_peak', plain=True)}, > 0.")]
MaxRollOpt = Annotated[Optional[float], typer.Option(
    "--max-roll-deg", callback=_finite_in(0.0, 180.0, True, " [deg]"),
    help=f"Limit on the 95 % quantile of {labels.label('theta_max', plain=True)}, > 0 and <= 180.")]
SweepOutOpt = Annotated[Optional[Path], typer.Option("--out", "-o", help="Output directory.")]
ExtraFormatOpt = Annotated[list[ImageFormat], typer.Option("--format", help="Extra figure formats.")]
SweepRunsOpt = Annotated[Optional[int], typer.Option("--runs", help="Runs per grid point (uncertainty section).")]


@contextmanager
def numerical_warnings():
    """Collect numpy's RuntimeWarnings (overflow, division by zero, invalid values) raised
    while a study is computed, instead of letting them print as Python warnings: the list
    yielded receives one sentence saying what happened and where, which the caller puts
    into the tables (warnings.csv, the notes). Other warnings pass through unchanged."""
    found: list[str] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)
        try:
            yield found
        finally:
            kinds: dict[str, None] = {}
            places: dict[str, None] = {}
            for w in caught:
                if not issubclass(w.category, RuntimeWarning):
                    warnings.warn_explicit(w.message, w.category, w.filename, w.lineno, source=w.source)
                    continue
                text = " ".join(str(w.message).split())
                kind = ("overflow" if text.startswith("overflow") else "division by zero" if text.startswith("divide")
                        else "invalid values (nan)" if text.startswith("invalid value") else text)
                kinds[kind] = None
                places[Path(w.filename).stem.lstrip("_")] = None
            if kinds:
                found.append(f"numerical: numpy reported {', '.join(kinds)} (in {', '.join(places)}): some "
                             f"values of the tables (bounds, ratios, quantiles) may be inf or nan; the scenario's "
                             f"magnitudes (gains, masses, lengths) are beyond what float64 arithmetic resolves there")


def with_numerical_warnings(frame, messages: list[str]):
    """A warnings table with one ``numerical`` row per message of :func:`numerical_warnings`."""
    if not messages:
        return frame
    import pandas as pd

    rows = pd.DataFrame({"kind": "numerical", "controller": "", "time_s": np.nan, "value": np.nan,
                         "limit": np.nan, "message": messages})
    return pd.concat([frame, rows], ignore_index=True) if len(frame) else rows[list(frame.columns)]


def _run_with_progress(executor, what: str, total: int | None, call, close: bool = True):
    """call(progress) under a progress display of ``what``; closes the executor (``close``:
    always; else on Ctrl-C or an error, the caller closing it after the outputs its workers
    write). Ctrl-C stops the workers at once, says how far the study got, and exits 130
    with nothing written. The executor's notes (a worker that died, its chunk resubmitted)
    are printed as they come."""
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

        ok = False
        try:
            if total:
                progress(0, total)
            out = call(progress)
            ok = True
            return out
        except KeyboardInterrupt:
            interrupt.acknowledge()
            bar.stop()
            executor.close(wait=False)
            got = f" after {done[0]} of {done[1]} {what}" if done[1] else ""
            err_console.print(_interrupted_words(outputs.written, got), markup=False)
            raise typer.Exit(130) from None
        finally:
            if close or not ok:
                executor.close()


@app.command()
def simulate(
    scenario: ScenarioArg,
    out: Annotated[Optional[Path], typer.Option("--out", "-o", help="Output directory (default: out/<scenario name>).")] = None,
    force: ForceOpt = False,
    fmt: Annotated[list[SimulateFormat], typer.Option("--format", help=(
        "Figure formats (repeatable); png is always written. Monte Carlo: csv or parquet for the per-run table "
        "(default: runs.csv up to 100,000 rows, else the Parquet dataset runs/, streamed as the runs finish)."))] = [],  # noqa: B006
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

    started = time.perf_counter()
    _start_workers_early(scenario, workers, scheduler, executor_name, runs,
                         next((f.value for f in fmt if f.value in ("csv", "parquet")), None))

    def body():
        from . import outputs
        from .scenario import load_scenario
        from .simulation import simulate as run

        sc = load_scenario(scenario)
        refuse_plant(sc, "simulate")
        sc = chosen_step(sc)
        target = out if out is not None else Path("out") / scenario.stem
        tables = list(dict.fromkeys(f.value for f in fmt if f.value in ("csv", "parquet")))
        formats = ["png"] + [f.value for f in fmt if f.value not in ("png", "csv", "parquet")]
        if len(tables) > 1:
            fail("--format: give csv or parquet for the per-run table, not both")
        if sc.uncertainty is None:
            if tables:
                fail(f"--format {tables[0]}: the per-run table is a Monte Carlo output; this scenario has no "
                     f"uncertainty section")
            if runs is not None or seed is not None:
                fail("--runs and --seed need an uncertainty section in the scenario (see `escooter schema`)")
            check_memory(sc, scenario, "duration")
            with _open_output(target, force) as od:  # checked and locked before the run
                with numerical_warnings() as numeric:
                    result = run(sc)
                result.warnings = with_numerical_warnings(result.warnings, numeric)
                with od.writing():
                    outputs.write_simulation(od, result, formats)
                od.commit(outputs.base_manifest("simulate", scenario, started, mode="deterministic",
                                                plant=result.scenario.plant.type,
                                                controllers=[c.name for c in result.scenario.controllers]))
            print_summary(result)
            print_written(target, [*outputs.TABLES["simulation"], *(f"*.{f}" for f in formats), outputs.RESOLVED,
                                   outputs.MANIFEST])
            return
        from .executor import make_executor
        from .study import design_runs, run_study
        from .uncertainty import check_runs_option, with_runs_and_seed

        check_runs_option(sc, runs)
        sc = with_runs_and_seed(sc, runs, seed)  # checked before any worker starts
        total = design_runs(sc, runs)
        from . import store

        streamed = store.streams(tables[0] if tables else None, total * len(sc.controllers),
                                 sc.uncertainty.sobol_indices is not None)
        check_memory(sc, scenario, "--runs" if runs is not None else "uncertainty.runs", workers=workers,
                     chunk_size=chunk_size, scheduler=scheduler, runs=total, streamed=streamed)
        announce_study(sc, total)

        with _open_output(target, force) as od:  # checked and locked before the runs
            executor = make_executor(workers, scheduler, executor_name.value if executor_name else None)
            runs_dir = od.tmp / store.RUNS_DIR if streamed else None
            # the figures and larger tables: written by the workers, side by side, the first
            # figures while this process makes the tables (closing the executor stops them)
            early = outputs.early_figures(od, formats, executor, sc, total * len(sc.controllers), streamed)
            try:
                with numerical_warnings() as numeric:
                    mc, rare = _run_with_progress(executor, "runs", total, lambda progress: run_study(
                        sc, runs=runs, seed=seed, executor=executor, chunk_size=chunk_size, progress=progress,
                        store=runs_dir, after_runs=early), close=False)
                mc.nominal.warnings = with_numerical_warnings(mc.nominal.warnings, numeric)
                mc.notes += numeric
                _note(f"writing {target}/")
                extra = {}
                with od.writing():
                    runs_written = outputs.write_montecarlo(od, mc, rare, formats, tables[0] if tables else None,
                                                            executor=executor, early=early)
            finally:
                executor.close()
            if rare is not None:
                extra["rare_event_runs"] = rare.runs
            if mc.design.saltelli is not None:
                extra["sobol_base_runs"] = mc.design.saltelli.base_runs
            od.commit(outputs.base_manifest(
                "simulate", scenario, started, mode="montecarlo", runs=mc.design.runs, seed=mc.design.seed,
                plan=mc.design.plan, workers=mc.workers, simulation_wall_time_s=round(mc.wall_time_s, 3),
                runs_format="csv" if runs_written == "runs.csv" else "parquet", engine_cpu_s=mc.engine_cpu_s,
                reservoir_runs=int(mc.reservoir.size), executor_events=list(getattr(executor, "events", [])),
                controllers=[c.name for c in mc.scenario.controllers], plant=mc.scenario.plant.type, **extra))
        print_summary(mc.nominal)
        print_montecarlo(mc)
        print_sobol(mc)
        print_rare_events(rare)
        rare_runs = f" and {rare.runs} rare-event runs" if rare is not None else ""
        print_written(target, [runs_written, *outputs.TABLES["montecarlo"][1:],
                               *(outputs.TABLES["rare"] if rare is not None else ()),
                               outputs.TABLES["simulation"][0], "figures", outputs.MANIFEST],
                      f"{mc.design.runs} runs{rare_runs} in {mc.wall_time_s + (rare.wall_time_s if rare else 0):.1f}"
                      f" s on {mc.workers} worker(s)")

    run_guarded(body, engine=True)


def _start_workers_early(scenario: Path, workers, scheduler, executor_name, runs, runs_format) -> None:
    """For a Monte Carlo study on local workers: start their fork server now, so that its
    imports (the engine and its kernels; for a study whose figures and larger tables the
    workers write, Matplotlib and the figure data's modules too) run beside this process's
    own and the workers are ready when the runs are. Anything
    unusual (a file that does not read, a worker count out of range) is left to the checks
    that follow."""
    try:
        if scheduler is not None or (executor_name is not None and executor_name.value != "local"):
            return
        import yaml

        from .executor import MAX_WORKERS_PER_CORE, default_workers, start_fork_server
        from .outputs import drawn_by_workers
        from .store import streams

        n = default_workers() if workers is None else int(workers)
        with open(scenario, encoding="utf-8") as fh:
            data = yaml.safe_load(fh)
        unc = data.get("uncertainty") if isinstance(data, dict) else None
        if not (1 < n <= MAX_WORKERS_PER_CORE * default_workers() and isinstance(unc, dict)):
            return
        rows = int(runs if runs is not None else unc.get("runs", 0)) * max(1, len(data.get("controllers") or []))
        streamed = streams(runs_format, rows, unc.get("sobol_indices") is not None)
        start_fork_server(figures=drawn_by_workers(rows, streamed))
    except Exception:  # noqa: BLE001 - what is wrong is reported by the checks that follow
        return


def check_memory(sc, source, where, workers=None, chunk_size=None, scheduler=None, **study) -> None:
    """Refuse, before it starts, a study that would need more memory than is available."""
    from .budget import check
    from .errors import ScenarioError
    from .executor import default_workers

    local = 0 if scheduler is not None else (workers if workers is not None else default_workers())
    try:
        check(sc, where, workers=local, chunk_size=chunk_size, **study)
    except ScenarioError as exc:
        exc.source = str(source)
        raise


@dataclass(frozen=True)
class SweepOptions:
    """The options ``sweep gains`` and ``sweep param`` share, as given (None: not given)."""

    kind: str                      # "gains" or "param"
    scenario: Path
    out: Path | None
    force: bool
    fmt: list[ImageFormat]
    runs: int | None
    seed: int | None
    workers: int | None
    chunk_size: int | None
    controller: list[str] | None
    max_torque_nm: float | None    # [N m]
    max_roll_deg: float | None     # [deg]
    scheduler: str | None = None
    executor_name: Executor | None = None
    max_fall_probability: float | None = None


def _sweep_common(opts: SweepOptions, make_grid) -> None:
    """Run a sweep of the grid ``make_grid(scenario)`` gives, write its directory, print its results."""
    from . import outputs
    from .executor import make_executor
    from .scenario import load_scenario
    from .uncertainty import with_runs_and_seed

    started = time.perf_counter()
    sc = load_scenario(opts.scenario)
    refuse_plant(sc, f"sweep {opts.kind}")
    sc = chosen_step(sc)
    target = opts.out if opts.out is not None else Path("out") / f"{opts.scenario.stem}_sweep_{opts.kind}"
    outputs.check_output_dir(target, opts.force)
    if sc.uncertainty is None and (opts.runs is not None or opts.seed is not None):
        fail("--runs and --seed need an uncertainty section in the scenario (see `escooter schema`)")
    sc = with_runs_and_seed(sc, opts.runs, opts.seed)  # checked before any worker starts
    spec = sc.sweep
    ctrl = opts.controller or (spec.controllers if spec is not None else None)
    max_t = opts.max_torque_nm if opts.max_torque_nm is not None else (spec.max_torque_nm if spec else None)
    max_r = opts.max_roll_deg if opts.max_roll_deg is not None else (spec.max_roll_deg if spec else None)
    call = make_grid(sc)
    formats = ["png"] + [f.value for f in opts.fmt if f.value != "png"]
    with _open_output(target, opts.force) as od:  # checked and locked before the runs
        executor = make_executor(opts.workers, opts.scheduler, opts.executor_name.value if opts.executor_name else None)
        with numerical_warnings() as numeric:
            result = _run_with_progress(executor, "grid points", None, lambda progress: call(
                sc, ctrl, opts.runs, opts.seed, executor, opts.chunk_size, progress, max_t, max_r))
        result.notes += numeric
        sizing = None
        if opts.max_fall_probability is not None:
            from .sweep import smallest_sufficient

            sizing = smallest_sufficient(result, opts.max_fall_probability)
        _note(f"writing {target}/")
        with od.writing():
            outputs.write_sweep(od, result, sizing, formats)
        od.commit(outputs.base_manifest(
            "sweep", opts.scenario, started, mode=f"sweep {opts.kind}", sweep_kind=opts.kind, key=result.key,
            plant=sc.plant.type,
            axes={k: [float(x) for x in v] for k, v in result.axes.items()}, runs=result.runs,
            seed=sc.uncertainty.seed if sc.uncertainty is not None and opts.seed is None else opts.seed,
            workers=result.workers, simulation_wall_time_s=round(result.wall_time_s, 3),
            executor_events=list(getattr(executor, "events", [])),
            controllers=sorted(set(result.table["controller"]))))
    print_recommendation(result)
    if sizing is not None:
        print_sizing(sizing)
    n_pts = result.table["point"].nunique()
    print_written(target, [*outputs.TABLES["sweep"], "sweep_*.png", "pareto.png", outputs.MANIFEST],
                  f"{n_pts} grid points x {result.table['controller'].nunique()} controller(s) x "
                  f"{result.runs} run(s) in {result.wall_time_s:.1f} s on {result.workers} worker(s)")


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
        from .sweep import check_gains, grid_values, parse_spec, sweep_gains

        spec = sc.sweep
        axes = []
        for opt, given in (("kp", kp), ("kd", kd)):
            value, where = (given, f"--{opt}") if given is not None else (
                getattr(spec, opt) if spec is not None else None, f"sweep.{opt}")
            if value is None:
                fail("give --kp and --kd (or a sweep section with kp and kd in the scenario)")
            axes.append(parse_spec(value, where) if isinstance(value, str) else grid_values(value, where))
        kp_v, kd_v = axes
        chosen = controller or (spec.controllers if spec is not None else None)
        check_gains(sc, kp_v, kd_v, chosen)
        check_memory(sc, scenario, "--kp x --kd", workers, chunk_size, scheduler, points=kp_v.size * kd_v.size,
                     controllers=len(chosen) if chosen else None, sweep=True)

        def call(sc, ctrl, runs, seed, executor, chunk_size, progress, max_t, max_r):
            return sweep_gains(sc, kp_v, kd_v, ctrl, runs, seed, executor, chunk_size, progress, max_t, max_r)

        return call

    opts = SweepOptions("gains", scenario, out, force, fmt, runs, seed, workers, chunk_size, controller, max_torque_nm,
                        max_roll_deg, scheduler, executor_name)
    run_guarded(lambda: _sweep_common(opts, make_grid), engine=True)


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
    max_fall_probability: Annotated[Optional[float], typer.Option("--max-fall-probability", callback=_finite_in(0.0, 1.0, False, ""), help="Report the smallest value (of a limit: more is better) keeping P(fall) at or below this (0 to 1).")] = None,
):
    """Sweep one scalar scenario key (controllers by name) and show its effect on balance."""

    def make_grid(sc):
        from .sweep import check_param, parse_spec, sweep_param

        vals = parse_spec(values, "--values")
        check_param(sc, key, vals, controller)
        check_memory(sc, scenario, "--values", workers, chunk_size, scheduler, points=vals.size,
                     controllers=len(controller) if controller else None, sweep=True)

        def call(sc, ctrl, runs, seed, executor, chunk_size, progress, max_t, max_r):
            return sweep_param(sc, key, vals, ctrl, runs, seed, executor, chunk_size, progress, max_t, max_r)

        return call

    opts = SweepOptions("param", scenario, out, force, fmt, runs, seed, workers, chunk_size, controller, max_torque_nm,
                        max_roll_deg, scheduler, executor_name, max_fall_probability)
    run_guarded(lambda: _sweep_common(opts, make_grid), engine=True)


def chosen_step(sc):
    """The scenario with ``time_step: auto`` replaced by its chosen step (the engine runs
    the nominal scenario a few times to choose it; see escooter_cli.autostep)."""
    if sc.time_step != "auto":
        return sc
    from .autostep import resolve

    return resolve(sc)[0]


def refuse_plant(sc, command: str, supported: tuple[str, ...] | None = None) -> None:
    """Refuse, with one line, a plant the command does not run (default: every plant the
    engine integrates, plants.PLANTS)."""
    from .plants import PLANTS

    allowed = tuple(PLANTS.names()) if supported is None else supported
    if sc.plant.type not in allowed:
        fail(f"plant.type: {sc.plant.type} is not supported by `escooter {command}` (supported: "
             f"{', '.join(allowed)})")


@app.command()
def stability(
    scenario: ScenarioArg,
    speeds: Annotated[str, typer.Option("--speeds", help="Forward speeds [m/s]: start:stop:count or a,b,c.")] = "0:10:101",
    out: Annotated[Optional[Path], typer.Option("--out", "-o", help="Output directory (default: out/<scenario name>_stability).")] = None,
    force: ForceOpt = False,
    fmt: ExtraFormatOpt = [],  # noqa: B006
):
    """Eigenvalues of the free-steer whipple plant of SCENARIO against speed; weave and capsize speeds."""

    def body():
        from . import outputs
        from .plants import stability as stab
        from .plants.params import parameter_vector
        from .scenario import load_scenario
        from .sweep import parse_spec

        started = time.perf_counter()
        sc = load_scenario(scenario)
        if sc.plant.type != "whipple":
            fail(f"{scenario}: plant.type: stability needs a whipple plant (the free-steer eigenvalues), "
                 f"this scenario has {sc.plant.type!r}")
        v = parse_spec(speeds, "--speeds")
        if (v < 0).any():
            fail(f"--speeds {speeds!r}: speeds must be >= 0 m/s, got {v.min():g}")
        target = out if out is not None else Path("out") / f"{scenario.stem}_stability"
        outputs.check_output_dir(target, force)
        p = parameter_vector(sc.plant, sc.gravity)
        from .plants.whipple import linear_matrices

        mass_matrix = linear_matrices(p)[0]
        cond = np.linalg.cond(mass_matrix)
        if not cond < 1e12:  # a steer without inertia has no free-steer dynamics to analyse
            fail(f"{scenario}: plant: the roll-steer mass matrix is singular (condition number {cond:.3g}): the "
                 f"steered parts (front assembly, front wheel) have no inertia about the steer axis, so the steer "
                 f"cannot be free; give them mass and inertia")
        st = stab.analyse(p, v)
        formats = ["png"] + [f.value for f in fmt if f.value != "png"]
        with outputs.output_dir(target, force) as od:
            outputs.write_stability(od, st, sc, formats)
            od.commit(outputs.base_manifest("stability", scenario, started, mode="stability", plant="whipple",
                                            speeds=[float(x) for x in v], weave_speed_m_s=st.weave_speed,
                                            capsize_speed_m_s=st.capsize_speed))
        print_stability(st, v)
        print_written(target, [*outputs.TABLES["stability"], *(f"eigenvalues.{f}" for f in formats),
                               outputs.RESOLVED, outputs.MANIFEST])

    run_guarded(body)


@app.command()
def recover(
    scenario: ScenarioArg,
    controller: Annotated[Optional[list[str]], typer.Option("--controller", help="Controller(s) (default: all).")] = None,
    resolution_deg: Annotated[float, typer.Option("--resolution-deg", help="Width of the final bracket along each ray [deg], > 0.")] = 0.1,
    directions: Annotated[int, typer.Option("--directions", help="Rays in the (theta_0, theta_dot_0) plane, a multiple of 4.")] = 48,
    duration: Annotated[Optional[float], typer.Option("--duration", callback=_finite_in(0.0, None, True, " [s]"), help="Length of each run [s] (default: the scenario's duration).")] = None,
    tolerance_deg: Annotated[float, typer.Option("--tolerance-deg", help="A recovered run stays this close to upright over the second half of the run [deg].")] = 0.5,
    max_rate_deg_s: Annotated[Optional[float], typer.Option("--max-rate-deg-s", help="Bound of the search in the initial roll rate [deg/s] (default: 4 sqrt(G/M) x the fall angle).")] = None,
    out: Annotated[Optional[Path], typer.Option("--out", "-o", help="Output directory (default: out/<scenario name>_recover).")] = None,
    force: ForceOpt = False,
    fmt: ExtraFormatOpt = [],  # noqa: B006
    workers: WorkersOpt = None,
    chunk_size: ChunkOpt = None,
):
    """The largest lean (and roll rate) each controller recovers from, by bisection on runs in straight running."""

    def body():
        from . import outputs
        from .executor import make_executor
        from .recover import check_options, recoverable_region
        from .scenario import load_scenario

        started = time.perf_counter()
        sc = load_scenario(scenario)
        refuse_plant(sc, "recover")
        sc = chosen_step(sc)
        check_options(sc, controller, resolution_deg, directions, tolerance_deg, max_rate_deg_s)
        target = out if out is not None else Path("out") / f"{scenario.stem}_recover"
        formats = ["png"] + [f.value for f in fmt if f.value != "png"]
        with _open_output(target, force) as od:  # checked and locked before the runs
            executor = make_executor(workers)
            with numerical_warnings() as numeric:
                result = _run_with_progress(executor, "batches of runs", None, lambda progress: recoverable_region(
                    sc, controller, resolution_deg, directions, duration, tolerance_deg, max_rate_deg_s, executor,
                    chunk_size, progress))
            result.notes += numeric
            with od.writing():
                outputs.write_recover(od, result, formats)
            od.commit(outputs.base_manifest(
                "recover", scenario, started, mode="recover", controllers=list(result.summary["controller"]),
                plant=sc.plant.type,
                directions=directions, resolution_deg=resolution_deg, tolerance_deg=tolerance_deg,
                rounds=result.rounds, runs=result.runs, workers=result.workers,
                simulation_wall_time_s=round(result.wall_time_s, 3)))
        print_recover(result)
        print_written(target, [*outputs.TABLES["recover"], *(f"recover.{f}" for f in formats), outputs.NOTES["recover"],
                               outputs.RESOLVED, outputs.MANIFEST],
                      f"{result.runs} runs in {result.rounds + 2} batches (the bound, {result.rounds} bisection rounds, "
                      f"the interior check; {result.wall_time_s:.1f} s on {result.workers} worker(s))")

    run_guarded(body, engine=True)


@app.command()
def report(
    dirs: Annotated[list[Path], typer.Argument(help="Output directories of escooter simulate, sweep and stability.")],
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

        sc = chosen_step(load_scenario(scenario))
        check_memory(sc, scenario, "uncertainty.runs" if sc.uncertainty is not None else "duration")
        try:
            prep = prepare(sc)
        except EscooterError as exc:
            if hasattr(exc, "problems") and exc.source is None:
                exc.source = str(scenario)
            raise
        notes = []
        if sc.uncertainty is not None:
            notes = _validate_sampled_runs(prep)
        out_console.print(f"{scenario}: valid ({len(sc.controllers)} controller(s), {sc.n_steps} steps of "
                          f"{sc.time_step} s)", markup=False)
        for j, (c, info) in enumerate(zip(sc.controllers, prep.loops)):
            state = "stable" if info.stable else "UNSTABLE"
            dl = prep.discrete[j]
            loop = (f", discrete loop at {1.0 / dl.period:g} Hz: spectral radius {dl.spectral_radius:.6g}"
                    if dl is not None and dl.stable is not None else "")
            out_console.print(f"  {c.name}: {c.law}, K_eff = {info.k_eff:.4g} N m/rad ({state} upright{loop}), "
                              f"settle time {info.settle_time:.3g} s, |lambda h| "
                              f"{prep.step.lambda_h[j]:.3g} (RK4 stable up to {prep.step.largest_stable_step([j])[0]:.3g} s)",
                              markup=False)
        from .simulation import fall_angle_message

        warnings = []
        if abs(sc.initial.roll_deg) > sc.analysis.fall_angle_deg:
            warnings.append(fall_angle_message(sc))
        for j, c in enumerate(sc.controllers):
            if not prep.step.accurate[j]:
                warnings.append(f"controller {c.name}: the step check flags time_step {sc.time_step:g} s as "
                                f"inaccurate (|lambda h| = {prep.step.lambda_h[j]:.3g} >= 1); its bounds will not "
                                f"be judged; time_step <= {prep.step.accurate_step([j])[0]:.3g} s avoids it")
        for msg in warnings + notes:
            err_console.print(f"warning: {msg}", markup=False)

    run_guarded(body)


#: sampled runs `escooter validate` draws and checks (model and step checks, no simulation)
VALIDATE_MAX_RUNS = 200_000


def _validate_sampled_runs(prep) -> list[str]:
    """Draw a Monte Carlo scenario's design and check every sampled run as the study would
    (model checks and step check; no simulation); returns the step-accuracy notes."""
    from .montecarlo import study_params
    from .simulation import accuracy_note
    from .stepcheck import check_step
    from .uncertainty import make_design

    sc = prep.scenario
    if sc.uncertainty.runs > VALIDATE_MAX_RUNS:  # the study itself checks them before it runs
        return [f"the {sc.uncertainty.runs} sampled runs are not checked here (more than {VALIDATE_MAX_RUNS}); "
                f"simulate checks them before the first run"]
    params = study_params(sc, make_design(sc), prep.planner.path_mode)
    notes = []
    for j, c in enumerate(sc.controllers):
        note = accuracy_note(c.name, check_step(params[j], sc.time_step), params[j], "sampled run",
                             lambda i: f"run {i}")
        if note:
            notes.append(note)
    return notes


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


@app.command()
def tune(
    scenario: ScenarioArg,
    roll_limit_deg: Annotated[float, typer.Option("--roll-limit-deg", help="Roll limit X [deg]: a run violates when its max |θ| in the analysis window exceeds it (or it falls).")],
    epsilon: Annotated[float, typer.Option("--epsilon", help="Allowed probability of a violation, 0 < epsilon < 1.")],
    confidence: Annotated[float, typer.Option("--confidence", help="Confidence of the certificate, 0 < confidence < 1 (beta = 1 - confidence).")],
    controller: Annotated[Optional[list[str]], typer.Option("--controller", help="Controller(s) to tune (default: all).")] = None,
    objective: Annotated[str, typer.Option("--objective", help="q95-peak-torque (95 % quantile of peak |τ|) or rms-torque (95 % quantile of RMS τ).")] = "q95-peak-torque",
    kp_range: Annotated[Optional[str], typer.Option("--kp-range", help="K_p bounds LOW:HIGH [N m/rad] (default: from stability).")] = None,
    kd_range: Annotated[Optional[str], typer.Option("--kd-range", help="K_d bounds LOW:HIGH [N m s/rad] (default: a tenth to ten times the scenario's).")] = None,
    grid: Annotated[int, typer.Option("--grid", help="Points per axis of the coarse grid.")] = 7,
    tolerance: Annotated[float, typer.Option("--tolerance", help="Relative step at which the local refinement stops.")] = 0.01,
    design_runs: Annotated[Optional[int], typer.Option("--design-runs", help="Runs of the design sample (default: ceil(10 / (F epsilon))).")] = None,
    verify_runs: Annotated[Optional[int], typer.Option("--verify-runs", help="Runs of the verification sample (default: the least with --power).")] = None,
    power: Annotated[float, typer.Option("--power", help="Wanted chance of certifying a design whose violation probability is the design's aim, F epsilon.")] = 0.9,
    design_fraction: Annotated[float, typer.Option("--design-fraction", help="F: the design sample may violate in a fraction F epsilon of its runs (the (1 - F epsilon) quantile), 0 < F < 1.")] = 0.5,
    settle_time_s: Annotated[Optional[float], typer.Option("--settle-time-s", help="Start of the fixed analysis window [s] (default: the scenario's, or the automatic one of its own gains).")] = None,
    seed: SeedOpt = None,
    verify_seed: Annotated[Optional[int], typer.Option("--verify-seed", help="Seed of the verification sample (default: derived from the seed).")] = None,
    max_designs: Annotated[int, typer.Option("--max-designs", help="Most designs evaluated per controller.")] = 400,
    out: Annotated[Optional[Path], typer.Option("--out", "-o", help="Output directory (default: out/<scenario name>_tune).")] = None,
    force: ForceOpt = False,
    fmt: ExtraFormatOpt = [],  # noqa: B006
    workers: WorkersOpt = None,
    chunk_size: ChunkOpt = None,
    scheduler: SchedulerOpt = None,
    executor_name: ExecutorOpt = None,
):
    """Tune K_p and K_d for the least actuator torque under P(max |θ| > X or fall) <= epsilon; certify them."""

    def body():
        from . import outputs
        from .executor import make_executor
        from .scenario import load_scenario
        from .tune import TuneRequest, manifest_entries, parse_range, plan_text, plan_tuning
        from .tune import tune as run_tune

        started = time.perf_counter()
        sc = load_scenario(scenario)
        refuse_plant(sc, "tune", supported=("paper",))
        sc = chosen_step(sc)
        target = out if out is not None else Path("out") / f"{scenario.stem}_tune"
        outputs.check_output_dir(target, force)
        req = TuneRequest(roll_limit_deg, epsilon, confidence, objective, tuple(controller) if controller else None,
                          parse_range(kp_range, "--kp-range"), parse_range(kd_range, "--kd-range"), grid, tolerance,
                          design_runs, verify_runs, power, settle_time_s, seed, verify_seed, max_designs,
                          design_fraction=design_fraction)
        plan = plan_tuning(sc, req)  # every option, both samples, before a worker starts
        formats = ["png"] + [f.value for f in fmt if f.value != "png"]
        out_console.print(plan_text(req), markup=False)
        executor = make_executor(workers, scheduler, executor_name.value if executor_name else None)
        result = _run_with_progress(executor, "runs", None, lambda progress: run_tune(
            sc, req, executor=executor, chunk_size=chunk_size, progress=progress, plan=plan))
        with outputs.output_dir(target, force) as od:
            outputs.write_tune(od, result, formats)
            od.commit(outputs.base_manifest(
                "tune", scenario, started, mode="tune", controllers=list(result.certificates["controller"]),
                workers=result.workers, simulation_wall_time_s=round(result.wall_time_s, 3),
                **manifest_entries(result)))
        print_tune(result)
        print_written(target, [*outputs.TABLES["tune"], outputs.CHOSEN, "tune_*.png", outputs.MANIFEST],
                      f"{result.runs_simulated:,} runs in {result.wall_time_s:.1f} s on {result.workers} worker(s)")

    run_guarded(body)


def _study_files():
    root = resources.files("escooter_cli") / "studies"
    return sorted((p for p in root.iterdir() if p.name.endswith(".yaml")), key=lambda p: p.name)


@studies_app.command("list")
def studies_list():
    """List the shipped studies with their titles."""
    import yaml

    width = max([22] + [len(p.name) - 5 for p in _study_files()])
    for p in _study_files():
        try:
            title = (yaml.safe_load(p.read_text(encoding="utf-8")) or {}).get("title", "")
        except yaml.YAMLError:
            title = ""
        out_console.print(f"{p.name[:-5]:<{width}} {title}", markup=False)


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
            # stopped by Ctrl-C, and cleaned up (workers killed, temporaries removed)
            _exit_now(exc.code if isinstance(exc.code, int) else 130)
        if exc.code is None or isinstance(exc.code, int):
            # the command is done: its outputs are in place, its workers stopped, its
            # executor closed
            _exit_now(exc.code or 0)
        raise
    finally:
        interrupt.acknowledge()  # no repeated SIGINT while the interpreter shuts down


def _exit_now(code: int) -> None:
    """End the process now, once the command has cleaned up after itself: skip the
    interpreter's teardown of pandas, scipy, numba and Matplotlib (half a second after the
    imports alone, about a second after a Monte Carlo study of 10,000 runs, measured),
    after the multiprocessing finalisers and with stdout and stderr flushed."""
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
