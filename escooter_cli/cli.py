"""The ``escooter`` command line: parse, call the library, write, set the exit code.

No numerics here. Errors a user can fix print one line per problem and exit with code 2;
Ctrl-C exits with 130 and leaves no partial output.
"""

from __future__ import annotations

import os
import shutil
import sys
import time
import warnings
from contextlib import contextmanager
from enum import Enum
from importlib import resources
from pathlib import Path
from typing import Annotated, Optional

import numpy as np
import typer
from typer.core import TyperGroup
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from . import __version__, labels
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

_WIDTH = max(100, shutil.get_terminal_size((120, 24)).columns)
# no emoji codes: ":100:" in a grid spec must print as typed
out_console = Console(highlight=False, width=_WIDTH, emoji=False)
err_console = Console(stderr=True, highlight=False, width=_WIDTH, emoji=False)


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

def _fmt(x, digits=4):
    import math

    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.{digits}g}"


def _not_computed_lines(s) -> list[str]:
    """Lines stating the runs that are not results (non-finite states), for the top of a table."""
    if "status" not in s:
        return []
    bad = s[s["status"] == "not computed"]
    return [f"NOT COMPUTED: controller {r['controller']}: the state became non-finite at t = "
            f"{r['nonfinite_time_s']:.4g} s, a numerical failure, not a fall; its row is not a result"
            for _, r in bad.iterrows()]


def print_summary(result) -> None:
    s = result.summary
    for line in _not_computed_lines(s):
        out_console.print(line, markup=False)
    table = Table(title=f"{result.scenario.title or 'simulation'}\nmeasured after the settle time")
    heads = ("controller", "settle\n[s]", labels.label("theta_max", sep="\n"), "at\n[s]", "max |θ'|\n[deg/s]",
             labels.label("tau_peak", sep="\n"), labels.label("tau_rms", sep="\n"), "upright", "fell")
    for col in heads:
        table.add_column(escape(col), justify="left" if col == "controller" else "right")
    for _, r in s.iterrows():
        failed = r.get("status") == "not computed"
        peaks = ("-",) * 6 if failed else (
            _fmt(r["theta_max_deg"]), _fmt(r["theta_max_time_s"]), _fmt(r["theta_dot_max_rad_s"] * 57.29577951308232),
            _fmt(r["tau_peak_Nm"]), _fmt(r["tau_rms_Nm"]), None)
        table.add_row(
            escape(r["controller"]), _fmt(r["settle_time_s"], 3), *peaks[:5],
            "stable" if r["upright_stable"] else "UNSTABLE",
            "NOT COMPUTED" if failed else (f"{r['fall_time_s']:.3f} s" if r["fallen"] else "no"),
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
            if str(r["verdict"]).startswith(("not computed", "not judged")):
                cells.append(str(r["verdict"]).split(":")[0])
                continue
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
    untrusted = post["verdict"].astype(str).str.startswith(("not computed", "not judged"))
    if not bounds["violated"].fillna(False).astype(bool).any():
        what = "every judged bound held" if untrusted.any() else "every bound held for every controller"
        out_console.print(f"{what}, with a posteriori and a priori suprema (bounds.csv)", markup=False)
    else:
        for _, r in bad.iterrows():
            q = labels.label(r["quantity"], plain=True, unit=False)
            out_console.print(
                f"VIOLATED: {r['controller']} {q} exceeds the {FAMILY_NAMES[r['family']]} bound: measured "
                f"{r['measured']:.4g} {r['unit']} > {r['bound']:.4g} (ratio {r['ratio']:.3g})", markup=False)
    for _, r in post[untrusted].drop_duplicates(["controller"]).iterrows():
        out_console.print(f"{r['controller']}: bounds {r['verdict']}", markup=False)
    na = post[post["bound"].isna() & ~untrusted]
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
    top = [n for n in mc.notes if n.startswith("NOT COMPUTED")]
    for note in top:  # a study with numerical failures says so before its numbers
        out_console.print(note, markup=False)
    s = mc.summary.set_index(["controller", "metric"])
    # a Saltelli design's summary is over its 2N independent rows of A and B
    n_runs = mc.design.runs if mc.design.saltelli is None else f"{2 * mc.design.saltelli.base_runs} (A and B)"
    table = Table(title=f"{mc.scenario.title or 'Monte Carlo'}: {n_runs} runs "
                        f"(probabilities in per cent, with 95 % Wilson intervals)")
    heads = ("controller", "P(fall)\n[%]", "P(|θ| > paper)\n[%]", "P(|θ| > L1)\n[%]", "P(|θ| > tight)\n[%]",
             "P(|θ'| > Lemma 1)\n[%]", labels.label("theta_max", " q95", sep="\n"),
             labels.label("tau_peak", " q95", sep="\n"))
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
        if note not in top:
            out_console.print(f"note: {note}", markup=False)


def announce_study(sc, total: int) -> None:
    """Say before the runs start what a Saltelli design costs."""
    unc = sc.uncertainty
    if unc.sobol_indices is not None:
        d = total // unc.sobol_indices.base_runs - 2
        out_console.print(f"Sobol indices: {unc.sobol_indices.base_runs} base samples x ({d} sampled inputs + 2) = "
                          f"{total:,} runs", markup=False)


def _cell(v, lo, hi) -> str:
    import math

    if v is None or not math.isfinite(v):
        return "-"
    return f"{v:.2f} [{lo:.2f}, {hi:.2f}]"


def print_sobol(mc) -> None:
    """S1 and ST with their 95 % intervals, per controller: inputs by rows, outputs by columns."""
    s = mc.sensitivity
    if "S1" not in s.columns:
        return
    labels = {"theta_max_rad": "max |θ|", "theta_dot_max_rad_s": "max |θ'|", "tau_peak_Nm": "peak |τ|",
              "fallen": "fall"}
    for ctrl in dict.fromkeys(s["controller"]):
        g = s[s["controller"] == ctrl]
        # outputs without a single index (no run fell) are said in a line below, not as a column
        outs = [o for o in labels if g.loc[g["output"] == o, "S1"].notna().any()]
        table = Table(title=f"{ctrl}: Sobol indices S1 / ST [95 % interval] ({mc.design.saltelli.base_runs} base "
                            f"samples, {mc.design.runs} runs)")
        table.add_column("input")
        for o in outs:
            table.add_column(escape(labels[o]), justify="right")
        for inp in dict.fromkeys(g["input"]):
            cells = []
            for o in outs:
                r = g[(g["output"] == o) & (g["input"] == inp)]
                if r.empty or not np.isfinite(r["S1"].iloc[0]):
                    cells.append("-")
                    continue
                r = r.iloc[0]
                cells.append(f"S1 {_cell(r['S1'], r['S1_low'], r['S1_high'])}\n"
                             f"ST {_cell(r['ST'], r['ST_low'], r['ST_high'])}")
            table.add_row(escape(inp.replace(f"controllers.{ctrl}.", "")), *cells)
        out_console.print(table)
        notes = g[g["sobol_note"].fillna("").str.len() > 0]
        for o, gg in notes.groupby("output", sort=False):
            if gg["S1"].isna().all():
                out_console.print(f"{ctrl} {labels.get(o, o)}: {gg['sobol_note'].iloc[0]}", markup=False)
        neg = g[g["S1"] < 0]
        if not neg.empty:
            out_console.print(f"{ctrl}: {len(neg)} S1 estimate(s) below 0, shown as estimated (an effect too small "
                              f"for the base samples to resolve; see sobol_note in sensitivity.csv)", markup=False)


def print_rare_events(rare) -> None:
    """The rare-event estimates: probability, coefficient of variation, interval, runs, levels."""
    if rare is None:
        return
    t = rare.table
    table = Table(title=f"rare events by subset simulation ({int(t['runs_per_level'].iloc[0])} runs per level)")
    for h in ("controller", "event", "P", "CoV", "95 % interval", "runs", "levels (thresholds)"):
        table.add_column(escape(h), justify="left" if h in ("controller", "event", "levels (thresholds)") else "right")
    for _, r in t.iterrows():
        if r["resolved"]:
            p, cov, ci = f"{r['probability']:.3g}", f"{r['cov']:.2f}", f"{r['ci_low']:.3g} - {r['ci_high']:.3g}"
        else:
            p, cov, ci = f"< {r['probability_below']:.3g}", "-", "not resolved"
        unit = "" if r["threshold_unit"] == "1" else f" {r['threshold_unit']}"
        table.add_row(escape(r["controller"]), escape(r["event"]), p, cov, ci, f"{r['runs']:,}",
                      escape(f"{r['levels']}: {r['intermediate_thresholds'] or '-'}{unit}"))
    out_console.print(table)
    for _, r in t[~t["resolved"].astype(bool)].iterrows():
        out_console.print(f"{r['controller']} {r['event']}: {r['note']}", markup=False)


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
        refuse_plant(sc, "simulate")
        target = out if out is not None else Path("out") / scenario.stem
        formats = ["png"] + [f.value for f in fmt if f.value != "png"]
        if sc.uncertainty is None:
            if runs is not None or seed is not None:
                fail("--runs and --seed need an uncertainty section in the scenario (see `escooter schema`)")
            check_memory(sc, scenario, "duration")
            with _open_output(target, force) as od:  # checked and locked before the run
                with numerical_warnings() as numeric:
                    result = run(sc)
                result.warnings = with_numerical_warnings(result.warnings, numeric)
                with od.writing():
                    write_simulation(od, result, formats)
                od.commit(outputs.base_manifest("simulate", scenario, started, mode="deterministic",
                                                plant=result.scenario.plant.type,
                                                controllers=[c.name for c in result.scenario.controllers]))
            print_summary(result)
            out_console.print(f"wrote {target}/ (timeseries.csv, summary.csv, bounds.csv, warnings.csv, "
                              f"{', '.join(f'*.{f}' for f in formats)}, scenario.resolved.yaml, manifest.json)",
                              markup=False)
            return
        from .executor import make_executor
        from .study import design_runs, run_study
        from .uncertainty import check_runs_option, with_runs_and_seed

        check_runs_option(sc, runs)
        sc = with_runs_and_seed(sc, runs, seed)  # checked before any worker starts
        total = design_runs(sc, runs)
        check_memory(sc, scenario, "--runs" if runs is not None else "uncertainty.runs", workers=workers,
                     chunk_size=chunk_size, scheduler=scheduler, runs=total)
        announce_study(sc, total)

        with _open_output(target, force) as od:  # checked and locked before the runs
            executor = make_executor(workers, scheduler, executor_name.value if executor_name else None)
            with numerical_warnings() as numeric:
                mc, rare = _run_with_progress(executor, "runs", total, lambda progress: run_study(
                    sc, runs=runs, seed=seed, executor=executor, chunk_size=chunk_size, progress=progress))
            mc.nominal.warnings = with_numerical_warnings(mc.nominal.warnings, numeric)
            mc.notes += numeric
            _note(f"writing {target}/")
            extra = {}
            with od.writing():
                write_simulation(od, mc.nominal, formats, timeseries=mc.timeseries, figures=False)
                od.write_csv("runs.csv", mc.runs)
                od.write_csv("mc_summary.csv", mc.summary)
                od.write_csv("sensitivity.csv", mc.sensitivity)
                od.write_text("mc_notes.txt", "\n".join(mc.notes) + "\n")
                plots.montecarlo_figures(mc, od.tmp, formats, od.path)
                if rare is not None:
                    od.write_csv("rare_events.csv", rare.table)
                    od.write_csv("rare_levels.csv", rare.levels)
                    plots.rare_figures(rare, od.tmp, formats, od.path)
                    extra["rare_event_runs"] = rare.runs
            if mc.design.saltelli is not None:
                extra["sobol_base_runs"] = mc.design.saltelli.base_runs
            od.commit(outputs.base_manifest(
                "simulate", scenario, started, mode="montecarlo", runs=mc.design.runs, seed=mc.design.seed,
                plan=mc.design.plan, workers=mc.workers, simulation_wall_time_s=round(mc.wall_time_s, 3),
                reservoir_runs=int(mc.reservoir.size), executor_events=list(getattr(executor, "events", [])),
                controllers=[c.name for c in mc.scenario.controllers], plant=mc.scenario.plant.type, **extra))
        print_summary(mc.nominal)
        print_montecarlo(mc)
        print_sobol(mc)
        print_rare_events(rare)
        rare_files = ", rare_events.csv, rare_levels.csv" if rare is not None else ""
        rare_runs = f" and {rare.runs} rare-event runs" if rare is not None else ""
        out_console.print(f"{mc.design.runs} runs{rare_runs} in {mc.wall_time_s + (rare.wall_time_s if rare else 0):.1f}"
                          f" s on {mc.workers} worker(s); wrote {target}/ (runs.csv, mc_summary.csv, sensitivity.csv"
                          f"{rare_files}, timeseries.csv, figures, manifest.json)", markup=False)

    run_guarded(body, engine=True)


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
    refuse_plant(sc, f"sweep {kind}")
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
        with numerical_warnings() as numeric:
            result = _run_with_progress(executor, "grid points", None, lambda progress: call(
                sc, ctrl, runs, seed, executor, chunk_size, progress, max_t, max_r))
        result.notes += numeric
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
            "sweep", scenario, started, mode=f"sweep {kind}", sweep_kind=kind, key=result.key, plant=sc.plant.type,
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
    top = [n for n in result.notes if n.startswith("NOT COMPUTED")]
    for note in top:  # a study with numerical failures says so before its numbers
        out_console.print(note, markup=False)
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
        if note not in top:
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

    run_guarded(lambda: _sweep_common("param", scenario, out, force, fmt, runs, seed, workers, chunk_size,
                                      controller, max_torque_nm, max_roll_deg, make_grid, scheduler, executor_name,
                                      max_fall_probability), engine=True)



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
        from .scenario import dump_scenario, load_scenario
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
            from .stability_plots import stability_figures

            od.write_csv("eigenvalues.csv", stab.table(st))
            od.write_csv("stability_summary.csv", stab.summary(st))
            od.write_text("scenario.resolved.yaml", dump_scenario(sc))
            stability_figures(st, od.tmp, formats, od.path, title=sc.title)
            od.commit(outputs.base_manifest("stability", scenario, started, mode="stability", plant="whipple",
                                            speeds=[float(x) for x in v], weave_speed_m_s=st.weave_speed,
                                            capsize_speed_m_s=st.capsize_speed))

        def speed(x, what):
            return f"{x:.7f} m/s" if np.isfinite(x) else f"none in {v.min():g}-{v.max():g} m/s ({what})"

        out_console.print(f"weave speed:   {speed(st.weave_speed, 'no weave pair falling through zero')}",
                          markup=False)
        out_console.print(f"capsize speed: {speed(st.capsize_speed, 'no capsize eigenvalue rising through zero')}",
                          markup=False)
        if np.isfinite(st.weave_speed) and np.isfinite(st.capsize_speed):
            out_console.print(f"self-stable from {st.weave_speed:.4f} to {st.capsize_speed:.4f} m/s (every "
                              f"eigenvalue in the left half-plane)", markup=False)
        out_console.print(f"wrote {target}/ (eigenvalues.csv, stability_summary.csv, "
                          f"{', '.join(f'eigenvalues.{f}' for f in formats)}, scenario.resolved.yaml, manifest.json)",
                          markup=False)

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
        from . import outputs, plots
        from .executor import make_executor
        from .recover import check_options, recoverable_region
        from .scenario import dump_scenario, load_scenario

        started = time.perf_counter()
        sc = load_scenario(scenario)
        refuse_plant(sc, "recover")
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
                od.write_csv("recover.csv", result.boundary)
                od.write_csv("recover_summary.csv", result.summary)
                od.write_text("recover_notes.txt", "\n".join(result.notes) + "\n")
                od.write_text("scenario.resolved.yaml", dump_scenario(result.scenario))
                plots.recover_figures(result, od.tmp, formats, od.path)
            od.commit(outputs.base_manifest(
                "recover", scenario, started, mode="recover", controllers=list(result.summary["controller"]),
                plant=sc.plant.type,
                directions=directions, resolution_deg=resolution_deg, tolerance_deg=tolerance_deg,
                rounds=result.rounds, runs=result.runs, workers=result.workers,
                simulation_wall_time_s=round(result.wall_time_s, 3)))
        print_recover(result)
        out_console.print(f"{result.runs} runs in {result.rounds + 2} batches (the bound, {result.rounds} bisection rounds, "
                          f"the interior check; {result.wall_time_s:.1f} s on "
                          f"{result.workers} worker(s)); wrote {target}/ (recover.csv, recover_summary.csv, "
                          f"{', '.join(f'recover.{f}' for f in formats)}, recover_notes.txt, scenario.resolved.yaml, "
                          f"manifest.json)", markup=False)

    run_guarded(body, engine=True)


def print_recover(result) -> None:
    """Per controller, the largest recoverable lean from rest and push from upright, with their brackets."""
    for note in result.notes:
        if note.startswith("NOT COMPUTED"):
            out_console.print(note, markup=False)
    fall = result.scenario.analysis.fall_angle_deg

    def bracket(ok, bad, censored, unit, bound):
        if censored:
            return f"every value up to {bound:.4g} {unit} (the bound of the search)"
        return f"{ok:.4g} {unit} (did not: {bad:.4g})"

    for _, r in result.summary.iterrows():
        if not r["upright_stable"]:
            out_console.print(f"{r['controller']}: upright unstable in the linearised loop: no lean is recoverable",
                              markup=False)
            continue
        out_console.print(
            f"{r['controller']}: recovers from rest from a lean of +{bracket(r['lean_ok_pos_deg'], r['lean_fail_pos_deg'], r['lean_censored_pos'], 'deg', fall)}"
            f", -{bracket(r['lean_ok_neg_deg'], r['lean_fail_neg_deg'], r['lean_censored_neg'], 'deg', fall)}; "
            f"from upright, a roll rate of +{bracket(r['rate_ok_pos_deg_s'], r['rate_fail_pos_deg_s'], r['rate_censored_pos'], 'deg/s', r['max_rate_deg_s'])}"
            f", -{bracket(r['rate_ok_neg_deg_s'], r['rate_fail_neg_deg_s'], r['rate_censored_neg'], 'deg/s', r['max_rate_deg_s'])}",
            markup=False)
    for note in result.notes:
        if not note.startswith("NOT COMPUTED"):
            out_console.print(f"note: {note}", markup=False)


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

        sc = load_scenario(scenario)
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
        from .scenario import dump_scenario, load_scenario
        from .tune import TuneRequest, chosen_yaml, manifest_entries, parse_range, plan_text, plan_tuning
        from .tune import tune as run_tune
        from .tune_plots import tune_figures

        started = time.perf_counter()
        sc = load_scenario(scenario)
        refuse_plant(sc, "tune", supported=("paper",))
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
            od.write_csv("tune.csv", result.table)
            od.write_csv("certificate.csv", result.certificates)
            od.write_text("chosen.yaml", chosen_yaml(result, dump_scenario))
            od.write_text("scenario.resolved.yaml", dump_scenario(result.scenario))
            od.write_text("tune_notes.txt", "\n".join(result.notes) + "\n")
            tune_figures(result, od.tmp, formats, od.path)
            od.commit(outputs.base_manifest(
                "tune", scenario, started, mode="tune", controllers=list(result.certificates["controller"]),
                workers=result.workers, simulation_wall_time_s=round(result.wall_time_s, 3),
                **manifest_entries(result)))
        print_tune(result)
        out_console.print(f"{result.runs_simulated:,} runs in {result.wall_time_s:.1f} s on {result.workers} "
                          f"worker(s); wrote {target}/ (tune.csv, certificate.csv, chosen.yaml, tune_*.png, "
                          f"manifest.json)", markup=False)

    run_guarded(body)


def print_tune(result) -> None:
    """Per tuned controller: the scenario's gains, the LQR design and the chosen one on the
    design sample, then the certificate in words."""
    top = [n for n in result.notes if n.startswith("NOT COMPUTED")]
    for note in top:
        out_console.print(note, markup=False)
    req = result.request
    t = result.table
    obj = "q95 peak |τ|" if req.objective == "q95-peak-torque" else "q95 RMS τ"
    for _, c in result.certificates.iterrows():
        name = c["controller"]
        g = t[t["controller"] == name]
        table = Table(title=f"{name}: P(max |θ| > {req.roll_limit_deg:g} deg or fall) <= {req.epsilon:g}, least "
                            f"{obj} ({result.design_runs:,} design runs)")
        for h in ("design", "K_p\n[N m/rad]", "K_d\n[N m s/rad]", f"{obj}\n[N m]",
                  f"max |θ|, {1 - req.design_level:.6g}\nquantile [deg]", "violations\n(design)", "meets it"):
            table.add_column(escape(h), justify="left" if h == "design" else "right")
        for phase, label in (("scenario", "scenario's gains"), ("lqr", "LQR"), ("chosen", "chosen")):
            rows = g[g["chosen"]] if phase == "chosen" else g[g["phase"] == phase]
            for _, r in rows.iterrows():
                ran = r["step_check"] == "ok"
                table.add_row(escape(label), _fmt(r["kp_Nm_rad"]), _fmt(r["kd_Nms_rad"]),
                              _fmt(r["objective_Nm"]) if ran else "-",
                              _fmt(r["theta_max_quantile_rad"] * 57.29577951308232) if ran else "-",
                              f"{int(r['violations'])} of {int(r['runs'])}" if ran else f"step check: {r['step_check']}",
                              "yes" if r["feasible"] else "no")
        out_console.print(table)
        out_console.print(f"{name}: {c['verdict']}", markup=False)
    for note in result.notes:
        if note not in top:
            out_console.print(f"note: {note}", markup=False)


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
