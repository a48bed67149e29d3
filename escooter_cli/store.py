"""Per-run rows of a Monte Carlo study streamed to a Parquet dataset, chunk by chunk.

A study of many runs never holds its runs table at once. As each chunk of runs finishes,
its rows are built (:func:`escooter_cli.montecarlo.runs_frame`), written to a part file
of the dataset ``runs/`` and reduced to mergeable statistics; the chunk's engine output is
then dropped. The tables are computed from the stream:

* counts (falls, bound violations, runs without a value) and their Wilson intervals are
  exact: integers added up chunk by chunk;
* means, standard deviations and standard errors come from a mergeable accumulator of
  count, mean and sum of squared deviations (Chan, Golub and LeVeque 1979, the pairwise
  update of Welford's algorithm), per chunk and per replicate, merged in chunk order, so
  they are the same for any number of workers and agree with the two-pass values of a
  study held in memory to rounding (relative 1e-12, checked by the tests);
* quantiles are exact: a second pass reads one column at a time from the dataset;
* the rank correlations read, per controller, the sampled inputs and the two outputs only.

Part files are named by the first run they hold (``part-0000000000.parquet``) and written
whole under a temporary name, then renamed, so a chunk that is run again (a resubmitted
task) replaces its own part and a reader never sees half a file. On a Dask cluster each
worker writes its own parts into the output's temporary directory, which must then be on
storage every worker mounts at the same path (see README, "Cluster studies").
"""

from __future__ import annotations

import dataclasses
import errno
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from .errors import OutputError, SimulationError

# pandas, pyarrow and the statistics are imported where they are used: local worker
# processes import this module for run_stream_task alone and should load the engine only

#: rows (runs x controllers) above which a study streams its runs to Parquet by default
STREAM_ROWS = 100_000
#: the dataset's directory inside a study's output
RUNS_DIR = "runs"
#: rows the main process gathers (in run order) before it writes one part file
PART_ROWS = 32_768
#: runs per block of the check that precedes a streamed study (parameter rows built, checked, dropped)
CHECK_RUNS = 32_768
#: most runs per controller a scatter figure draws (every k-th run beyond; the counts use all)
FIGURE_POINTS = 50_000
#: rows of ranks the rank correlations multiply at a time (their cross products are summed block by block)
GRAM_ROWS = 65_536
#: scratch files of a streamed study in its dataset's directory (removed when it is done):
#: the sampled values of every run, and one controller's ranks
DESIGN_FILE = ".design-values.tmp"
RANKS_FILE = ".ranks.tmp"


def streams(runs_format: str | None, rows: int, saltelli: bool) -> bool:
    """Whether a study streams its rows: ``--format parquet``, or more than
    :data:`STREAM_ROWS` rows (a CSV of them is then written from the dataset at the end).
    A Saltelli design keeps its rows in memory (its indices need every row at once)."""
    if saltelli:
        return False
    return runs_format == "parquet" or rows > STREAM_ROWS


def output_format(runs_format: str | None, rows: int) -> str:
    """The per-run table's format: as asked, else CSV up to :data:`STREAM_ROWS` rows and Parquet beyond."""
    if runs_format in ("csv", "parquet"):
        return runs_format
    return "csv" if rows <= STREAM_ROWS else "parquet"


# ----------------------------------------------------------------------------- accumulators


@dataclass
class Moments:
    """Count, mean and sum of squared deviations of a sample, mergeable (Chan et al. 1979)."""

    n: int = 0
    mean: float = 0.0
    m2: float = 0.0

    @classmethod
    def of(cls, x: np.ndarray) -> "Moments":
        x = np.asarray(x, float)
        if x.size == 0:
            return cls()
        m = float(x.mean())
        return cls(int(x.size), m, float(np.sum((x - m) ** 2)))

    def merge(self, other: "Moments") -> "Moments":
        if other.n == 0:
            return self
        if self.n == 0:
            return other
        n = self.n + other.n
        delta = other.mean - self.mean
        return Moments(n, self.mean + delta * (other.n / n), self.m2 + other.m2 + delta * delta * (self.n * other.n / n))

    @property
    def std(self) -> float:
        """Sample standard deviation (ddof 1) [unit of x]."""
        return math.sqrt(max(self.m2, 0.0) / (self.n - 1)) if self.n > 1 else float("nan")


@dataclass
class ColumnStats:
    """One column of one controller's computed runs in a block of rows."""

    rows: int = 0                # computed runs
    known: int = 0               # of them, with a value (finite number, or a known flag)
    count: int = 0               # of them, flags set (binary columns)
    moments: Moments = field(default_factory=Moments)
    replicates: dict = field(default_factory=dict)   # replicate -> Moments

    def merge(self, o: "ColumnStats") -> "ColumnStats":
        reps = dict(self.replicates)
        for r, m in o.replicates.items():
            reps[r] = reps[r].merge(m) if r in reps else m
        return ColumnStats(self.rows + o.rows, self.known + o.known, self.count + o.count,
                           self.moments.merge(o.moments), reps)


def summary_columns(columns) -> tuple[list[str], list[tuple[str, str]]]:
    """The continuous columns and the (flag column, label) pairs mc_summary.csv describes,
    as :func:`escooter_cli.montecarlo.summary_frame` lists them."""
    from . import bounds as bnd
    from .montecarlo import METRICS, POWER_METRICS, bound_columns

    cont = [m[0] for m in METRICS] + ["tau_rms_Nm", "e_max_rad", "wheel_speed_max_rpm", "torque_limit_time_s"] + \
        [bound_columns(q, f, "a_posteriori")[i] for q in bnd.QUANTITIES for f in bnd.FAMILIES for i in (0, 1)] + \
        POWER_METRICS
    binaries = [("fallen", "fell")]
    for q in bnd.QUANTITIES:
        for f in bnd.FAMILIES:
            for sup in bnd.SUPREMA:
                binaries.append((bound_columns(q, f, sup)[2], f"{q} {f} bound ({sup}) violated"))
    return [c for c in cont if c in columns], binaries


def _stats(x: np.ndarray, ok: np.ndarray, rep: np.ndarray | None, flags: bool) -> ColumnStats:
    v = x[ok]
    reps = {}
    if rep is not None:
        r = rep[ok]
        for k in np.unique(r):
            reps[int(k)] = Moments.of(v[r == k])
    return ColumnStats(int(x.size), int(ok.sum()), int(v.sum()) if flags else 0, Moments.of(v), reps)


@dataclass
class BlockStats:
    """The mergeable statistics of a block of runs, per controller."""

    failed: dict            # controller -> runs not computed
    columns: dict           # (controller, column) -> ColumnStats
    limits: dict            # controller -> {"torque": s, "wheel": s} longest time at a limit

    def merge(self, o: "BlockStats") -> "BlockStats":
        cols = dict(self.columns)
        for k, v in o.columns.items():
            cols[k] = cols[k].merge(v) if k in cols else v
        lim = {c: {k: max(v, o.limits.get(c, {}).get(k, -math.inf)) for k, v in d.items()}
               for c, d in self.limits.items()}
        for c, d in o.limits.items():
            lim.setdefault(c, dict(d))
        failed = {c: self.failed.get(c, 0) + o.failed.get(c, 0) for c in dict.fromkeys([*self.failed, *o.failed])}
        return BlockStats(failed, cols, lim)


def block_stats(names: list[str], frame: pd.DataFrame, summary: np.ndarray, replicated: bool) -> BlockStats:
    """Statistics of one chunk's rows (``frame``) and engine summaries ((n, n_ctrl, N_SUMMARY))."""
    from .engine import S
    from .status import STATUS_NOT_COMPUTED

    cont, binaries = summary_columns(frame.columns)
    failed, cols, limits = {}, {}, {}
    for j, name in enumerate(names):
        g_all = frame[frame["controller"] == name]
        bad = (g_all["status"] == STATUS_NOT_COMPUTED).to_numpy()
        failed[name] = int(bad.sum())
        g = g_all[~bad]
        rep = g["replicate"].to_numpy() if replicated else None
        for c in cont:
            x = g[c].to_numpy(dtype=float)
            cols[(name, c)] = _stats(x, np.isfinite(x), rep, False)
        for c, _ in binaries:
            known = g[c].notna().to_numpy()
            x = np.zeros(len(g))
            x[known] = g[c][known].astype(bool).to_numpy(dtype=float)
            cols[(name, c)] = _stats(x, known, rep, True)
        limits[name] = {"torque": float(summary[:, j, S["torque_limit_time"]].max(initial=-math.inf)),
                        "wheel": float(summary[:, j, S["wheel_limit_time"]].max(initial=-math.inf))}
    return BlockStats(failed, cols, limits)


def _se(s: ColumnStats, replicated: bool) -> float:
    """Standard error of the mean, as :func:`escooter_cli.stats.mean_standard_error`."""
    reps = [m for _, m in sorted(s.replicates.items()) if m.n]
    if not replicated or len(reps) < 2:
        return s.moments.std / math.sqrt(s.known) if s.known > 1 else float("nan")
    means = np.array([m.mean for m in reps])
    return float(np.std(means, ddof=1) / np.sqrt(means.size))


# ----------------------------------------------------------------------------- the dataset


def _arrow():
    """pyarrow, allocating from the C library's heap: its default pool (mimalloc) keeps
    the pages of every column read, so this process's memory would grow with each pass."""
    import pyarrow as pa

    if pa.default_memory_pool().backend_name != "system":
        pa.set_memory_pool(pa.system_memory_pool())
    return pa


def _libc_function(name: str):
    """The C library's function ``name`` (ctypes; glibc's mallopt and malloc_trim), or None
    where there is none (not Linux, another C library)."""
    if name not in _LIBC:
        import ctypes
        import sys

        fn = None
        if sys.platform.startswith("linux"):
            try:
                fn = getattr(ctypes.CDLL(None), name)
            except (OSError, AttributeError):
                pass
        _LIBC[name] = fn
    return _LIBC[name]


_LIBC: dict = {}


def _return_large_blocks() -> None:
    """Let the C library's heap give large blocks back to the system when they are freed.

    glibc serves a block of more than the mmap threshold from mmap, and returns it on free;
    but the threshold rises to the size of every such block freed (up to 32 MiB), after which
    the columns, ranks and masks of a large study (a few MiB each, read and dropped pass
    after pass) come from the heap, whose freed pages stay resident: the process's memory
    then grows with the run count although what it holds does not. Fixing the threshold at
    1 MiB keeps every such array in pages of its own. Elsewhere (another C library) this
    does nothing."""
    import ctypes

    mallopt = _libc_function("mallopt")
    if mallopt is not None:
        M_MMAP_THRESHOLD = -3   # malloc.h
        mallopt(ctypes.c_int(M_MMAP_THRESHOLD), ctypes.c_int(1 << 20))


def _trim() -> None:
    """Give the freed pages of the C library's heaps back to the system (glibc's
    ``malloc_trim``): Arrow reads a column's batches on its own threads, each allocating
    from a heap (arena) of its own, whose freed blocks below the mmap threshold stay
    resident, so that the process grows pass after pass with the size of the columns read
    unless they are handed back. Elsewhere (another C library) this does nothing."""
    malloc_trim = _libc_function("malloc_trim")
    if malloc_trim is not None:
        malloc_trim(0)


def _write_part(directory: Path, start: int, frame: pd.DataFrame) -> Path:
    """Write one part file whole: a temporary name, then a rename."""
    pa = _arrow()
    import pyarrow.parquet as pq

    final = Path(directory) / f"part-{start:010d}.parquet"
    tmp = final.with_name(f".{final.name}.{os.getpid()}.tmp")
    table = pa.Table.from_pandas(frame, preserve_index=False)
    try:
        pq.write_table(table, tmp)
        os.replace(tmp, final)
    except BaseException:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise
    return final


def store_error(directory: Path, exc: OSError) -> OutputError:
    """One line for a dataset that cannot be written (a full disk, no permission)."""
    why = exc.strerror or (os.strerror(exc.errno) if exc.errno else str(exc).strip().splitlines()[0])
    if exc.errno in (errno.ENOSPC, errno.EDQUOT) and "space" not in why.lower():
        why = f"{why} (no space left)"
    return OutputError(f"--out {Path(directory).parent}: cannot write the runs dataset {RUNS_DIR}/ ({why}); "
                       f"nothing was written")


def _ranges(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The runs of True in a boolean array: (starts, stops), so that the rows selected are
    ``concatenate([x[a:b] for a, b in zip(starts, stops)])``."""
    edges = np.diff(np.concatenate([[0], np.asarray(mask, np.int8), [0]]))
    return np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)


class RunTable:
    """The per-run rows of a streamed study: a directory of Parquet part files, read a
    few columns at a time.

    Parameters
    ----------
    directory : the dataset directory [path]
    controllers : controller names, in the scenario's order
    """

    def __init__(self, directory: str | Path, controllers: Sequence[str]):
        self.directory = Path(directory)
        self.controllers = list(controllers)
        self._ds = None
        # per part file: its footer and, per (controller, computed), the row ranges that
        # column() takes (a few ranges a part: each chunk's rows are a block per controller)
        self._parts: list[tuple[Path, object, dict]] | None = None

    def __getstate__(self) -> dict:
        # for the worker processes that draw a study's figures: the path and the part
        # files' footers and selections (read once, here), not the Arrow dataset object
        return {**self.__dict__, "_ds": None}

    def files(self) -> list[Path]:
        return sorted(self.directory.glob("part-*.parquet"))

    def _dataset(self):
        _arrow()
        import pyarrow.dataset as ds

        if self._ds is None:
            self._ds = ds.dataset([str(p) for p in self.files()], format="parquet")
        return self._ds

    def moved(self, directory: str | Path) -> "RunTable":
        """The same dataset at its new place (the output directory, once committed)."""
        return RunTable(directory, self.controllers)

    @property
    def columns(self) -> list[str]:
        parts = self._part_files()
        return list(parts[0][1].schema.to_arrow_schema().names) if parts else []

    def __len__(self) -> int:
        return sum(int(meta.num_rows) for _, meta, _ in self._part_files())

    def _part_files(self) -> list:
        """Each part file with its footer and its rows' selections (read once: the
        ``controller`` and ``status`` columns, a part at a time)."""
        if self._parts is None:
            _arrow()   # the system heap
            import pyarrow.parquet as pq

            from .status import STATUS_NOT_COMPUTED

            parts = []
            for path in self.files():
                f = pq.ParquetFile(path)
                meta = f.metadata
                t = f.read(columns=["controller", "status"], use_threads=False)
                ctrl = t.column("controller").to_numpy(zero_copy_only=False)
                ok = t.column("status").to_numpy(zero_copy_only=False) != STATUS_NOT_COMPUTED
                del t
                f.close()
                sel = {(None, False): None, (None, True): _ranges(ok)}
                for name in np.unique(ctrl):
                    mine = ctrl == name
                    sel[(str(name), False)] = _ranges(mine)
                    sel[(str(name), True)] = _ranges(mine & ok)
                parts.append((path, meta, sel))
                del ctrl, ok
            self._parts = parts
        return self._parts

    def _where(self, computed: bool, controller: str | None):
        """The dataset filter of :meth:`column` and :meth:`read` (None: every row)."""
        import pyarrow.dataset as ds

        from .status import STATUS_NOT_COMPUTED

        where = None
        if computed:
            where = ds.field("status") != STATUS_NOT_COMPUTED
        if controller is not None:
            one = ds.field("controller") == controller
            where = one if where is None else where & one
        return where

    def column(self, name: str, controller: str | None = None, computed: bool = False) -> np.ndarray:
        """One column, in file order (float and flag columns as float64, nulls nan):
        of every row, or (``controller``) of that controller's rows only, which are then in
        run order; ``computed``: without the runs that were not computed. Read a part file
        at a time, each part's selected rows cut out by their ranges, so that only the
        column's selected values are ever held whole (a scan of the whole dataset reads
        ahead several parts and keeps pages of them; this reads one column chunk a part)."""
        pa = _arrow()
        import pyarrow.compute as pc
        import pyarrow.parquet as pq

        parts = [(path, meta, sel.get((controller, computed), (np.zeros(0, np.int64),) * 2))
                 for path, meta, sel in self._part_files()]
        sizes = [int(meta.num_rows) if ranges is None else int(np.sum(ranges[1] - ranges[0]))
                 for _, meta, ranges in parts]
        # filled in place, a part at a time: a numpy array of its own (not a view of Arrow's
        # buffers, which then go), and no second copy of the column to join the parts
        text = self._is_text(name)
        out = np.empty(sum(sizes), object if text else np.float64)
        at = 0
        for (path, meta, ranges), size in zip(parts, sizes):
            if not size:
                continue
            f = pq.ParquetFile(path, metadata=meta)
            col = f.read(columns=[name], use_threads=False).column(0)
            f.close()
            values = col.to_numpy(zero_copy_only=False) if text else \
                pc.cast(col, pa.float64()).to_numpy(zero_copy_only=False)
            del col
            if ranges is None:
                out[at:at + size] = values
            else:
                k = at
                for a, b in zip(*ranges):
                    out[k:k + b - a] = values[a:b]
                    k += b - a
            at += size
            del values
        _trim()
        return out

    def _is_text(self, name: str) -> bool:
        import pyarrow as pa

        parts = self._part_files()
        if not parts:
            return False
        t = parts[0][1].schema.to_arrow_schema().field(name).type
        return pa.types.is_string(t) or pa.types.is_large_string(t)

    def read(self, columns: Sequence[str] | None = None, computed: bool = False,
             controller: str | None = None) -> pd.DataFrame:
        """The rows with the given columns (all: the whole table, for small studies), in the
        order of runs.csv (controller by controller, then by run); ``computed``: without the
        runs that were not computed; ``controller``: that controller's rows only."""
        cols = None if columns is None else list(dict.fromkeys(["run", "controller"] + list(columns)))
        table = self._dataset().to_table(columns=cols, filter=self._where(computed, controller))
        if controller is not None:
            # one controller's rows: ordered by run in Arrow, so pandas makes one frame, not a
            # frame and its sorted copies (a figure of a large study reads a million rows)
            run = table.column("run").to_numpy()
            if run.size > 1 and not np.all(run[1:] > run[:-1]):
                table = table.take(np.argsort(run, kind="stable"))
            del run
            return table.to_pandas()
        frame = table.to_pandas()
        del table
        order = {c: i for i, c in enumerate(self.controllers)}
        frame = frame.assign(_c=frame["controller"].map(order)).sort_values(["_c", "run"], kind="stable")
        return frame.drop(columns="_c").reset_index(drop=True)

    def to_pandas(self) -> pd.DataFrame:
        return self.read()

    def write_csv(self, path: str | Path) -> None:
        """runs.csv from the dataset, controller by controller and a part at a time (bounded memory)."""
        import pyarrow.parquet as pq

        from .outputs import write_csv

        first = True
        with open(path, "w", encoding="utf-8", newline="") as fh:
            for name in self.controllers:
                for p in self.files():
                    frame = pq.read_table(p).to_pandas()
                    frame = frame[frame["controller"] == name]
                    if not len(frame):
                        continue
                    write_csv(fh, frame, header=first)
                    first = False


# ----------------------------------------------------------------------------- the study


def design_rows(design, start: int, stop: int):
    """The rows start:stop of a sampling design, as a design of their own."""
    return dataclasses.replace(
        design, runs=stop - start, u=None if design.u is None else design.u[start:stop],
        values=design.values[start:stop],
        replicate=design.replicate[start:stop],
        noise_runs=None if design.noise_runs is None else design.noise_runs[start:stop])


@dataclass
class StreamTask:
    """A chunk of a streamed study, with what a worker needs to write its rows itself."""

    task: object                 # escooter_cli.chunks.Task
    scenario: object
    design: object               # design_rows of the chunk
    directory: str | None        # write the part here (a cluster worker), or None (the main process does)


@dataclass
class StreamResult:
    """What comes back of a chunk whose rows were written where it ran."""

    start: int
    n: int
    stats: BlockStats
    engine_cpu_s: float
    reservoir: np.ndarray
    records: np.ndarray
    record_len: np.ndarray
    reservoir_params: np.ndarray     # (n_ctrl, n_reservoir, N_PARAMS)
    frame: pd.DataFrame | None = None


def finish_chunk(st_task: StreamTask, res) -> StreamResult:
    """Rows and statistics of a finished chunk; written to its part file where it ran when
    the task names a directory."""
    from .montecarlo import runs_frame

    task, sc, design = st_task.task, st_task.scenario, st_task.design
    frame = runs_frame(sc, design, task.params, res.summary, first_run=task.start)
    stats = block_stats([c.name for c in sc.controllers], frame, res.summary, design.plan != "random")
    local = task.reservoir - task.start
    out = StreamResult(task.start, res.summary.shape[0], stats, getattr(res, "engine_cpu_s", 0.0), res.reservoir,
                       res.records, res.record_len, task.params[:, local].copy(), None)
    if st_task.directory is None:
        out.frame = frame
    else:
        d = Path(st_task.directory)
        if not d.is_dir():
            import socket

            raise SimulationError(f"--out: the output's temporary directory {d} is not visible on the worker "
                                  f"{socket.gethostname()}: put --out on storage every worker mounts at the same path")
        try:
            _write_part(d, task.start, frame)
        except OSError as exc:
            raise store_error(d, exc) from None
    return out


def run_stream_task(st_task: StreamTask) -> StreamResult:
    """A chunk on a cluster worker: run it, write its rows, send back statistics only."""
    from .chunks import run_chunk_timed

    return finish_chunk(st_task, run_chunk_timed(st_task.task))


class _LazyTasks(Sequence):
    """The chunks of a streamed study, each built when an executor asks for it (so the
    parameter rows of the whole study never exist at once) and kept until it is done.
    ``remote``: the executor gets the whole :class:`StreamTask` (a cluster worker writes
    the rows), else the engine's task alone (a local worker needs nothing more)."""

    def __init__(self, make, starts: list[int], remote: bool):
        self._make = make
        self.starts = starts
        self.remote = remote
        self._cache: dict[int, object] = {}

    def __len__(self) -> int:
        return len(self.starts)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[k] for k in range(*i.indices(len(self)))]
        if i not in self._cache:
            self._cache[i] = self._make(i)
        return self._cache[i] if self.remote else self._cache[i].task

    def done(self, i: int):
        return self._cache.pop(i, None) or self._make(i)


class _Writer:
    """Parts in run order: finished chunks wait until every earlier one is in."""

    def __init__(self, directory: Path):
        self.directory = directory
        self.pending: dict[int, pd.DataFrame] = {}
        self.order: list[int] = []
        self.next = 0
        self.buffer: list[pd.DataFrame] = []
        self.rows = 0
        self.first = 0

    def add(self, i: int, frame: pd.DataFrame | None, start: int) -> None:
        self.pending[i] = (frame, start)
        while self.next in self.pending:
            frame, start = self.pending.pop(self.next)
            self.next += 1
            if frame is None:
                continue
            if not self.buffer:
                self.first = start
            self.buffer.append(frame)
            self.rows += len(frame)
            if self.rows >= PART_ROWS:
                self.flush()

    def flush(self) -> None:
        import pandas as pd

        if self.buffer:
            frame = pd.concat(self.buffer, ignore_index=True) if len(self.buffer) > 1 else self.buffer[0]
            self.buffer, self.rows = [], 0
            try:
                _write_part(self.directory, self.first, frame)
            except OSError as exc:
                raise store_error(self.directory, exc) from None


def _accuracy(sc, name: str, worst) -> str | None:
    """The step-check note of a streamed study (as :func:`escooter_cli.simulation.accuracy_note`)."""
    from . import stepcheck

    if worst is None or not worst["bad"]:
        return None
    chk = stepcheck.check_step(worst["row"][None], sc.time_step)
    return (f"step check: controller {name}: {worst['bad']} of {worst['n']} sampled runs have |lambda h| >= "
            f"{stepcheck.ACCURACY_LIMIT:g} at time_step {chk.h:g} s (largest: run {worst['run']}, "
            f"{stepcheck.describe(chk, 0, worst['row'])}): RK4 is stable but not accurate there, so their bounds are "
            f"not judged; time_step <= {worst['h_acc']:.3g} s keeps |lambda h| < {stepcheck.ACCURACY_LIMIT:g}")


def run_streamed(sc, design, nominal, executor, chunk_size, progress, directory, after_runs=None):
    """The Monte Carlo study of :func:`escooter_cli.montecarlo.run_montecarlo`, its rows
    streamed to ``directory``; a :class:`~escooter_cli.montecarlo.MonteCarloResult` whose
    ``runs`` is a :class:`RunTable`.

    ``design``: the study's design, or None: drawn here, its values written to a scratch
    file of the dataset's directory (:class:`escooter_cli.uncertainty.RowFile`, removed at
    the end) and read back a chunk at a time, so that the main process holds no array of
    the study's size."""
    directory = Path(directory)
    try:
        directory.mkdir(parents=False, exist_ok=True)
    except OSError as exc:
        raise store_error(directory, exc) from None
    values = None
    if design is None:
        from .uncertainty import make_design

        try:
            design = make_design(sc, keep_points=False, values_file=directory / DESIGN_FILE)
        except OSError as exc:
            raise store_error(directory, exc) from None
        values = design.values
    try:
        return _run_streamed(sc, design, nominal, executor, chunk_size, progress, directory, after_runs)
    finally:
        if values is not None:
            values.close()


def _run_streamed(sc, design, nominal, executor, chunk_size, progress, directory, after_runs=None):
    import pandas as pd

    from . import stepcheck
    from .chunks import Plan, Task
    from .engine import P
    from .montecarlo import NOISE_COLUMNS, MonteCarloResult, default_chunk_size, study_notes, study_params
    from .simulation import noise_updates, timeseries_frame
    from .uncertainty import reservoir_runs

    # the unit-cube points are needed only to draw the values (and by a Saltelli design,
    # which is not streamed): 8 bytes per run and sampled quantity less to hold
    design = dataclasses.replace(design, u=None)
    _return_large_blocks()
    prep = nominal.prepared
    names = [c.name for c in sc.controllers]
    n_ctrl = len(names)
    unc = sc.uncertainty
    every = int(round(unc.reservoir_interval / sc.time_step))
    path_mode = prep.planner.path_mode

    # every parameter row is built and checked before any run, a block at a time
    noisy = np.zeros(n_ctrl, bool)
    updates = [set() for _ in names]
    worst = [None] * n_ctrl
    for a in range(0, design.runs, CHECK_RUNS):
        b = min(design.runs, a + CHECK_RUNS)
        p = study_params(sc, design_rows(design, a, b), path_mode, first_run=a)
        for j in range(n_ctrl):
            noisy[j] |= bool(np.any(p[j][:, NOISE_COLUMNS] > 0))
            updates[j].update(int(u) for u in np.unique(p[j][:, P["update_steps"]]))
            chk = stepcheck.check_step(p[j], sc.time_step)
            bad = np.nonzero(~chk.accurate)[0]
            w = worst[j] or {"bad": 0, "n": 0, "lam": -1.0, "h_acc": math.inf}
            w["n"] += b - a
            if bad.size:
                i = int(bad[np.argmax(chk.lambda_h[bad])])
                w["bad"] += int(bad.size)
                w["h_acc"] = min(w["h_acc"], float(np.min(chk.accurate_step(bad))))
                if chk.lambda_h[i] > w["lam"]:
                    w.update(lam=float(chk.lambda_h[i]), run=a + i, row=p[j][i].copy())
            worst[j] = w
        del p
    n_upd = np.array([max(noise_updates(prep.grid.n_steps, u) for u in ups) for ups in updates])
    plan = Plan(prep.grid, design.seed, noisy, n_upd, every)
    reservoir = reservoir_runs(design.seed, design.runs, unc.reservoir)
    if chunk_size is not None and (isinstance(chunk_size, bool) or int(chunk_size) != chunk_size or chunk_size < 1):
        from .errors import ScenarioError

        raise ScenarioError([("--chunk-size", f"must be a whole number of runs >= 1, got {chunk_size}")])
    chunk = int(chunk_size or default_chunk_size(design.runs, getattr(executor, "workers", 1)))
    starts = list(range(0, design.runs, chunk))
    remote = getattr(executor, "name", "") == "dask"

    def make(i):
        a = starts[i]
        b = min(design.runs, a + chunk)
        rows = design_rows(design, a, b)
        params = study_params(sc, rows, path_mode, first_run=a)
        res = reservoir[(reservoir >= a) & (reservoir < b)]
        task = Task(plan, a, np.ascontiguousarray(params), res, 0,
                    None if design.noise_runs is None else design.noise_runs[a:b])
        return StreamTask(task, sc, rows, str(directory) if remote else None)

    tasks = _LazyTasks(make, starts, remote)
    writer = _Writer(directory)
    blocks: dict[int, BlockStats] = {}   # finished chunks not yet merged (an earlier one is still out)
    merged = {"next": 0, "total": None}
    kept: dict[int, StreamResult] = {}
    done, cpu = [0], [0.0]

    def on_done(i, res):
        if not remote:
            raw = res
            res = finish_chunk(tasks.done(i), raw)
            raw.summary = raw.records = None   # the executor keeps its results: drop what was consumed
            writer.add(i, res.frame, res.start)
            res.frame = None
            _trim()   # the chunk's rows and their Parquet encoding: freed, handed back
        else:
            tasks.done(i)
        blocks[i] = res.stats
        while merged["next"] in blocks:  # merged in chunk order: the same numbers for any worker count
            b = blocks.pop(merged["next"])
            merged["total"] = b if merged["total"] is None else merged["total"].merge(b)
            merged["next"] += 1
        if res.reservoir.size:
            kept[i] = res
        done[0] += res.n
        cpu[0] += res.engine_cpu_s
        if progress:
            progress(done[0], design.runs)

    from .chunks import run_chunk_timed

    fn = run_stream_task if remote else run_chunk_timed
    results = executor.map(fn, tasks, on_done)
    got = done[0]
    del results
    release = getattr(executor, "release", None)
    if release is not None:   # local workers: idle from here on, their memory is the passes'
        release()
    if got != design.runs or blocks or merged["next"] != len(starts):
        raise SimulationError(f"the executor returned {got} of {design.runs} runs; refusing to write a partial study")
    writer.flush()
    total = merged["total"]
    table = RunTable(directory, names)
    if after_runs is not None:   # (the footers read first: every reader of the dataset needs them)
        from types import SimpleNamespace

        table._part_files()
        after_runs(SimpleNamespace(scenario=sc, nominal=nominal, design=design, runs=table))
    summary = streamed_summary(sc, design, total, table)
    sens = streamed_sensitivity(sc, design, table)
    frames = [nominal.timeseries.assign(run=-1)]
    for i in sorted(kept):
        r = kept[i]
        for s_idx, run in enumerate(r.reservoir):
            for j, name in enumerate(names):
                n = int(r.record_len[j, s_idx])
                frames.append(timeseries_frame(sc, prep.grid, r.reservoir_params[j, s_idx], name,
                                               r.records[j, s_idx, :n], every).assign(run=int(run)))
    ts = pd.concat(frames, ignore_index=True)
    ts = ts[["run"] + [c for c in ts.columns if c != "run"]]
    failed = {c: k for c, k in total.failed.items() if k}
    acc = [_accuracy(sc, name, worst[j]) for j, name in enumerate(names)]
    notes = study_notes(sc, design, nominal, failed, design.runs * n_ctrl, acc, noisy,
                        [total.limits[n] for n in names], sens)
    mc = MonteCarloResult(sc, nominal, table, summary, sens, ts, design, reservoir, notes)
    mc.engine_cpu_s = cpu[0]
    return mc


def streamed_summary(sc, design, total: BlockStats, table: RunTable) -> pd.DataFrame:
    """mc_summary.csv of a streamed study: counts and moments from the merged statistics,
    quantiles by a pass over the dataset, one column at a time."""
    from . import stats as st
    from .montecarlo import summary_table

    cont, binaries = summary_columns(table.columns)
    replicated = design.plan != "random"
    rows = []
    for name in [c.name for c in sc.controllers]:
        n_failed = total.failed.get(name, 0)
        excluded = f"; {n_failed} not-computed runs excluded" if n_failed else ""
        first = len(rows)
        for col in cont:
            s = total.columns[(name, col)]
            if s.known == 0:
                rows.append({"controller": name, "metric": col, "kind": "continuous", "n": 0,
                             "note": "not available in any run"})
                continue
            x = table.column(col, controller=name, computed=True)
            finite = np.isfinite(x)
            if not finite.all():
                x = x[finite]
            del finite
            q = np.quantile(x, st.QUANTILES, overwrite_input=True)   # the same values, no sorted copy
            del x
            m = s.moments.mean
            se = _se(s, replicated)
            rows.append({"controller": name, "metric": col, "kind": "continuous", "n": s.known, "mean": m,
                         "std": s.moments.std if s.known > 1 else 0.0, "q05": float(q[0]), "q50": float(q[1]),
                         "q95": float(q[2]), "q99": float(q[3]), "mean_se": se, "ci_low": m - st.Z95 * se,
                         "ci_high": m + st.Z95 * se,
                         "interval": "mean +- 1.96 SE" + (" (replicates)" if replicated else ""),
                         "note": "" if s.known == s.rows else f"{s.rows - s.known} runs without a value"})
        for col, label in binaries:
            s = total.columns[(name, col)]
            k, n = s.count, s.known
            if n == 0:
                rows.append({"controller": name, "metric": f"P({col})", "kind": "probability", "n": 0,
                             "note": "bound not available in any run"})
                continue
            lo, hi = st.wilson_interval(k, n)
            se = _se(s, replicated) if n > 1 else float("nan")
            rows.append({"controller": name, "metric": f"P({col})", "kind": "probability", "n": n,
                         "mean": k / n, "count": k, "ci_low": float(lo), "ci_high": float(hi), "mean_se": se,
                         "interval": "Wilson 95 %",
                         "note": label + ("" if n == s.rows else f"; {s.rows - n} runs without this bound")})
        for r in rows[first:]:
            r["not_computed"] = n_failed
            if n_failed:
                r["note"] = (r.get("note") or "") + excluded
    return summary_table(rows)


def rank_correlations(ranks: np.ndarray, k: int, n_dims: int, z: float | None = None,
                      overwrite: bool = False) -> np.ndarray:
    """Spearman and partial rank correlations of ``k`` inputs with each output, from the
    ranks alone.

    ``ranks`` (n, k + n_out): the rank of every run's value of each input, then of each
    output. Spearman's rho is the Pearson correlation of the ranks; the partial rank
    correlation of input j with output y, the others held fixed, is
    ``-P[j, y] / sqrt(P[j, j] P[y, y])`` with P the inverse of the rank correlation matrix
    of the live inputs and y (the correlation of the residuals of j and y regressed on the
    other inputs, which :func:`escooter_cli.stats.prcc_with_ci` computes by least squares).
    Only the (k + n_out)^2 cross products are formed, so the memory is the ranks'. Returns
    (n_out, k, 6): rho, its interval, prcc, its interval (Fisher z, as in
    :mod:`escooter_cli.stats`); nan where those are (constant columns, too few runs).
    ``n_dims``: the inputs the in-memory computation counts (live or not), for its
    minimum number of runs. ``overwrite``: centre ``ranks`` in place (no second array of
    the ranks' size; the numbers are the same).
    """
    n, m = ranks.shape
    if n == 0:
        return np.full((m - k, k, 6), np.nan)
    spread = np.ptp(ranks, axis=0) > 0
    mean = ranks.mean(axis=0)
    if overwrite:
        centred = ranks
        centred -= mean
    else:
        centred = ranks - mean
    gram = centred.T @ centred
    del centred
    return gram_correlations(gram, spread, n, k, n_dims, z)


def gram_correlations(gram: np.ndarray, spread: np.ndarray, n: int, k: int, n_dims: int,
                      z: float | None = None) -> np.ndarray:
    """The correlations of :func:`rank_correlations` from the cross products of the centred
    ranks (``gram``, (m, m)), which columns vary (``spread``, (m,) bool) and the number of
    runs ``n``."""
    from . import stats as st

    z = st.Z95 if z is None else z
    m = gram.shape[0]
    n_out = m - k
    out = np.full((n_out, k, 6), np.nan)
    if n == 0:
        return out
    live = [j for j in range(k) if spread[j]]
    for o in range(n_out):
        y = k + o
        if n >= 4 and spread[y]:
            for j in live:
                rho = float(gram[j, y] / np.sqrt(gram[j, j] * gram[y, y]))
                r = np.clip(rho, -0.999999, 0.999999)
                se = 1.03 / np.sqrt(n - 3)
                out[o, j, 0:3] = rho, np.tanh(np.arctanh(r) - z * se), np.tanh(np.arctanh(r) + z * se)
        if n < n_dims + 4 or not spread[y] or not live:
            continue
        idx = live + [y]
        d = np.sqrt(np.diag(gram)[idx])
        corr = gram[np.ix_(idx, idx)] / np.outer(d, d)
        partial = _partial_correlations(corr)
        for a, j in enumerate(live):
            rho = partial[a]
            if not np.isfinite(rho):
                continue
            se = 1.0 / np.sqrt(max(n - 3 - (len(live) - 1), 1))
            zr = np.arctanh(np.clip(rho, -0.999999, 0.999999))
            out[o, j, 3:6] = rho, np.tanh(zr - z * se), np.tanh(zr + z * se)
    return out


def _partial_correlations(corr: np.ndarray) -> np.ndarray:
    """Partial correlation of each of the first columns of the correlation matrix ``corr``
    with its last, the others held fixed (nan where a residual has no variance).

    From the precision matrix when ``corr`` is well conditioned; otherwise (ranks that are
    collinear, as a perfect rank correlation of a few runs) from the Schur complements with
    a pseudo-inverse, which is what least squares on the residuals gives
    (:func:`escooter_cli.stats.prcc_with_ci`)."""
    m = corr.shape[0] - 1
    out = np.full(m, np.nan)
    if np.linalg.cond(corr) < 1e10:
        prec = np.linalg.inv(corr)
        for a in range(m):
            denom = prec[a, a] * prec[-1, -1]
            if denom > 0:
                out[a] = float(np.clip(-prec[a, -1] / np.sqrt(denom), -1.0, 1.0))
        return out
    for a in range(m):
        keep = [a, m]
        others = [i for i in range(m) if i != a]
        s = corr[np.ix_(keep, keep)]
        if others:
            c = corr[np.ix_(keep, others)]
            s = s - c @ np.linalg.pinv(corr[np.ix_(others, others)]) @ c.T
        tol = 1e-12 * max(1.0, float(np.abs(corr).max()))
        if s[0, 0] > tol and s[1, 1] > tol:
            out[a] = float(np.clip(s[0, 1] / np.sqrt(s[0, 0] * s[1, 1]), -1.0, 1.0))
    return out


def streamed_sensitivity(sc, design, table: RunTable) -> pd.DataFrame:
    """sensitivity.csv of a streamed study: per controller, its sampled inputs and the two
    outputs are read one column at a time and replaced by their ranks, which go to a
    scratch file of the dataset's directory; the correlations come from the ranks' cross
    products (:func:`rank_correlations`), summed :data:`GRAM_ROWS` rows at a time, so that
    the memory is one column's, not the ranks' of every column."""
    import pandas as pd

    present = set(table.columns)
    outputs = ("theta_max_rad", "tau_peak_Nm")
    rows = []
    for ctrl in sc.controllers:
        dims = [d.column for d in design.dims if (d.controller is None or d.applies_to(ctrl.name)) and
                d.column in present]
        if not dims:
            continue
        cols = dims + list(outputs)
        gram, spread, n = _ranked_gram(table, ctrl.name, cols)
        res = gram_correlations(gram, spread, n, len(dims), len(dims))
        for o, out in enumerate(outputs):
            for j, col in enumerate(dims):
                r = res[o, j]
                rows.append({"controller": ctrl.name, "output": out, "input": col, "spearman": r[0],
                             "spearman_low": r[1], "spearman_high": r[2], "prcc": r[3], "prcc_low": r[4],
                             "prcc_high": r[5]})
    return pd.DataFrame(rows, columns=["controller", "output", "input", "spearman", "spearman_low",
                                       "spearman_high", "prcc", "prcc_low", "prcc_high"])


def _ranked_gram(table: RunTable, name: str, cols: list[str]):
    """The cross products of the centred ranks of ``cols`` over the controller's computed
    runs, which of them vary, and the number of runs: each column read and ranked alone,
    its ranks kept in a scratch file, the products summed :data:`GRAM_ROWS` rows at a time.

    The same numbers as :func:`rank_correlations` on the ranks held at once: a column's
    mean rank is (n + 1) / 2 exactly (ranks are half-integers, summed without rounding), the
    centred ranks are exact, and their products are sums of multiples of 1/4, exact while
    below 2^51 (up to about 300,000 runs; beyond, sums in another order, to rounding)."""
    from .stats import average_ranks
    from .uncertainty import RowFile

    spread, mean = [], []
    scratch = None
    try:
        for c, col in enumerate(cols):
            r = average_ranks(table.column(col, controller=name, computed=True))
            if scratch is None:
                n = r.size
                try:
                    # a row per column, its ranks of every run
                    scratch = RowFile(table.directory / RANKS_FILE, len(cols), n, what="the ranks")
                except OSError as exc:
                    raise store_error(table.directory, exc) from None
            spread.append(bool(np.ptp(r) > 0) if r.size else False)
            mean.append(r.mean() if r.size else np.nan)
            scratch.write(c, r[None, :])
            del r
        mean = np.array(mean)
        gram = None
        for a in range(0, n, GRAM_ROWS):
            centred = scratch.columns(a, min(n, a + GRAM_ROWS))
            centred -= mean
            g = centred.T @ centred
            del centred
            gram = g if gram is None else gram + g
        if gram is None:
            gram = np.zeros((len(cols), len(cols)))
    finally:
        if scratch is not None:
            scratch.close()
    return gram, np.array(spread, bool), n


def figure_column(runs, column: str, controller: str, computed: bool = True) -> np.ndarray:
    """One column of one controller's runs (``computed``: without the runs not computed),
    in run order, as float64 (flags 0 and 1, no value nan): from the table in memory, or
    read from a streamed study's dataset, so that a figure holds one column at a time."""
    from .status import STATUS_NOT_COMPUTED

    if isinstance(runs, RunTable):
        return runs.column(column, controller=controller, computed=computed)
    g = runs[runs["controller"] == controller]
    if computed and "status" in g:
        g = g[g["status"] != STATUS_NOT_COMPUTED]
    if not g["run"].is_monotonic_increasing:
        g = g.sort_values("run", kind="stable")
    return g[column].to_numpy(dtype=float, na_value=np.nan)


def write_runs(od, runs, runs_format: str | None) -> str:
    """The per-run table into a study's output directory ``od``
    (:class:`escooter_cli.outputs.OutputDir`): runs.csv, or the Parquet dataset runs/ (a
    streamed study's dataset is already there). Returns what was written, for messages."""
    import shutil

    n_rows = len(runs)
    fmt = output_format(runs_format, n_rows)
    with od.writing():
        if fmt == "csv":
            if isinstance(runs, RunTable):
                runs.write_csv(od.path("runs.csv"))
                shutil.rmtree(runs.directory)
            else:
                od.write_csv("runs.csv", runs)
            return "runs.csv"
        directory = od.tmp / RUNS_DIR
        if not isinstance(runs, RunTable):
            directory.mkdir(exist_ok=True)
            try:
                _write_part(directory, 0, runs)
            except OSError as exc:
                raise store_error(directory, exc) from None
            runs = RunTable(directory, list(dict.fromkeys(runs["controller"])))
        parts = runs.files()
        for p in parts:
            od.path(f"{RUNS_DIR}/{p.name}")
    return f"{RUNS_DIR}/ ({len(parts)} Parquet part file{'s' if len(parts) != 1 else ''}, {n_rows} rows)"
