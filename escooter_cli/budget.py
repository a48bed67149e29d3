"""The memory a study needs, estimated before it starts and checked against what is free.

A study holds in memory its input series (one value per half step), the recorded time
series, and, unless it streams its rows (:mod:`escooter_cli.store`), one row of
parameters, summaries and table columns per run and controller; each worker process holds
one chunk of runs. A streamed Monte Carlo study holds one block of its sampling design
while it draws it (the values go to a file), a part file's rows being gathered, and,
after the runs (its workers stopped), one controller's column and its ranks at a time. The
coefficients below were measured (peak resident memory of ``escooter simulate`` and
``escooter sweep`` on x86_64 Linux, numpy 2.4, pandas 3.1) and rounded up; the script
``benchmarks/bench_memory.py`` prints the estimate next to the measured peak. A study
whose estimate exceeds the memory available is refused with one line saying what it would
need, what is available and what to change.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

from .errors import ScenarioError
from .scenario import Scenario

MiB = 2**20

#: the process with numpy, pandas, numba and matplotlib loaded, and the figures [bytes]
BASE_BYTES = 320 * MiB
#: input series and their intermediates, per integration step [bytes]
GRID_BYTES_PER_STEP = 250
#: one recorded time-series row of one controller: the engine's record, the table and its CSV [bytes]
RECORD_BYTES_PER_ROW = 400
#: one run of one controller in a Monte Carlo study: parameters, summary, the runs table and
#: its statistics [bytes], plus per sampled quantity
RUN_BYTES = 3_600
RUN_BYTES_PER_DIMENSION = 48
#: a streamed study, per run of the block of its design drawn at a time (a replicate of a
#: Latin hypercube or Sobol design, 65,536 rows of a random one): its unit-cube point and
#: value, per sampled quantity [bytes]
STREAM_DESIGN_BYTES_PER_DIMENSION = 16
#: a streamed study, per run: one controller's column, read from the dataset after the
#: runs, and its ranks or sorted copy, at their largest (75 bytes a run measured from
#: 100,000 to 500,000 runs of the paper's Monte Carlo, a single process) [bytes]
STREAM_READ_BYTES = 80
#: a streamed study: the rows gathered for one part file, and their Parquet encoding [bytes]
STREAM_PART_BYTES = 2 * 32_768 * 500
#: one run of one controller at one grid point of a sweep [bytes]
SWEEP_RUN_BYTES = 3_000
#: one standard-normal noise sample set (5 signals) of one update [bytes]
NOISE_BYTES_PER_UPDATE = 5 * 8
#: a worker process with the engine loaded [bytes]
WORKER_BASE_BYTES = 160 * MiB
#: one run of one controller inside a worker's chunk (parameters, summary, kernel state) [bytes]
WORKER_RUN_BYTES = 1_200
#: the estimate must fit in this share of the available memory (the rest is headroom for
#: the estimate's own error and for other programs)
HEADROOM = 0.9


def available_memory() -> int | None:
    """Bytes of memory this process may still use: the smaller of the system's available
    memory (``MemAvailable``) and the room left under a cgroup limit; None when unknown."""
    found = []
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    found.append(int(line.split()[1]) * 1024)
                    break
    except (OSError, ValueError, IndexError):
        pass
    for limit_file, usage_file in (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
                                   ("/sys/fs/cgroup/memory/memory.limit_in_bytes",
                                    "/sys/fs/cgroup/memory/memory.usage_in_bytes")):
        try:
            with open(limit_file) as fh:
                limit = fh.read().strip()
            with open(usage_file) as fh:
                usage = int(fh.read().strip())
        except (OSError, ValueError):
            continue
        if limit.isdigit() and int(limit) < 2**60:
            found.append(max(0, int(limit) - usage))
        break
    if not found and hasattr(os, "sysconf"):
        try:
            found.append(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        except (ValueError, OSError):  # pragma: no cover - not POSIX
            pass
    return min(found) if found else None


def _gib(n: float) -> str:
    return f"{n / 2**30:.1f} GiB" if n >= 2**30 else f"{n / MiB:.0f} MiB"


@dataclass
class Estimate:
    """The memory a study needs [bytes], by part."""

    parts: dict[str, float] = field(default_factory=dict)

    @property
    def total(self) -> float:
        return float(sum(self.parts.values()))

    def describe(self) -> str:
        big = [(k, v) for k, v in self.parts.items() if v >= 0.05 * self.total and k != "program"]
        return ", ".join(f"{k} {_gib(v)}" for k, v in big)


def _noise_updates(scenario: Scenario) -> list[int]:
    """Noise samples per run for each controller that draws noise (0 for one that does not)."""
    n = scenario.n_steps
    unc = scenario.uncertainty
    sampled = set(unc.parameters) if unc is not None else set()
    out = []
    for c in scenario.controllers:
        noisy = c.measurement.has_noise() or any(
            "noise_std" in k and (k.startswith(f"controllers.{c.name}.") or k.startswith("controllers.*."))
            for k in sampled)
        if not noisy:
            out.append(0)
        elif c.control_rate_hz is None:
            out.append(n + 1)
        else:
            out.append(n // max(1, round(1.0 / (c.control_rate_hz * scenario.time_step))) + 1)
    return out


def estimate(scenario: Scenario, runs: int | None = None, points: int = 1, controllers: int | None = None,
             workers: int = 1, chunk_size: int | None = None, sweep: bool = False,
             streamed: bool = False) -> Estimate:
    """The memory a study of ``scenario`` needs.

    Parameters
    ----------
    runs : runs per point (default: the scenario's ``uncertainty.runs``; 1 without one)
    points : grid points of a sweep (1 for simulate)
    controllers : controllers evaluated (default: all of the scenario's)
    workers : local worker processes (1: in this process; 0: remote workers only)
    chunk_size : runs per chunk (default: automatic, as the study chooses it)
    sweep : the study is a sweep (every point's runs held at once)
    streamed : the study streams its rows to a Parquet dataset (:func:`escooter_cli.store.streams`)
    """
    from .engine import NOISE_BUDGET
    from .montecarlo import default_chunk_size

    unc = scenario.uncertainty
    n_runs = int(runs if runs is not None else (unc.runs if unc is not None else 1))
    n_ctrl = int(controllers if controllers is not None else len(scenario.controllers))
    n_all = len(scenario.controllers)
    steps = scenario.n_steps
    every = max(1, round(scenario.analysis.output_interval / scenario.time_step))
    est = Estimate({"program": BASE_BYTES, "input series": GRID_BYTES_PER_STEP * steps})
    # the deterministic (nominal) run of every controller, recorded at the output interval
    est.parts["recorded series"] = RECORD_BYTES_PER_ROW * n_all * (steps // every + 1)
    updates = _noise_updates(scenario)
    est.parts["sensor noise"] = 2 * NOISE_BYTES_PER_UPDATE * sum(updates)
    if unc is None and not sweep:
        return est
    if sweep:
        rows = points * n_runs * n_ctrl
        est.parts["per-run tables"] = SWEEP_RUN_BYTES * rows
    elif streamed:
        from .uncertainty import DRAW_ROWS

        dims = sum(1 for d in unc.parameters.values() if getattr(d, "distribution", "") != "fixed")
        block = min(n_runs, DRAW_ROWS) if unc.plan == "random" else -(-n_runs // max(1, min(unc.replicates, n_runs)))
        est.parts["sampling design"] = STREAM_DESIGN_BYTES_PER_DIMENSION * dims * block
        est.parts["per-run tables"] = STREAM_READ_BYTES * n_runs
        est.parts["rows being written"] = STREAM_PART_BYTES
    else:
        dims = sum(1 for d in unc.parameters.values() if getattr(d, "distribution", "") != "fixed")
        est.parts["per-run tables"] = (RUN_BYTES + RUN_BYTES_PER_DIMENSION * dims) * n_runs * n_ctrl
        rev = max(1, round(unc.reservoir_interval / scenario.time_step))
        est.parts["reservoir series"] = RECORD_BYTES_PER_ROW * min(unc.reservoir, n_runs) * n_all * (steps // rev + 1)
    total_runs = points * n_runs
    noise_per_run = NOISE_BYTES_PER_UPDATE * sum(updates)
    chunk = int(chunk_size or default_chunk_size(total_runs, max(1, workers)))
    chunk = max(1, min(chunk, total_runs))
    # the engine holds a block of noise at a time (NOISE_BUDGET bytes, at least one update of every run)
    noise_block = min(chunk * noise_per_run, max(NOISE_BUDGET, chunk * NOISE_BYTES_PER_UPDATE)) if noise_per_run else 0
    per_chunk = chunk * WORKER_RUN_BYTES * n_ctrl + noise_block
    busy = min(workers, -(-total_runs // chunk))  # a pool starts no more workers than it has chunks
    if busy <= 1:
        est.parts["chunk in progress"] = per_chunk
    else:  # each worker: the engine, a copy of the input series (received and unpacked), one chunk
        est.parts["worker processes"] = busy * (WORKER_BASE_BYTES + 2 * 8 * 4 * (2 * steps + 1) + per_chunk)
    return est


def check(scenario: Scenario, where: str, runs: int | None = None, points: int = 1, controllers: int | None = None,
          workers: int = 1, chunk_size: int | None = None, sweep: bool = False, streamed: bool = False) -> Estimate:
    """Raise :class:`ScenarioError` (named ``where``: ``--runs``, ``uncertainty.runs``,
    ``duration``, ``--kp x --kd``) when the study's estimate does not fit in the memory
    available; return the estimate otherwise."""
    est = estimate(scenario, runs, points, controllers, workers, chunk_size, sweep, streamed)
    free = available_memory()
    if free is None or est.total <= HEADROOM * free:
        return est
    advice = _advice(scenario, est, free, runs, points, sweep)
    if streamed and "At most about" in advice:
        from .store import STREAM_ROWS

        fit = int(advice.split("At most about ")[1].split(" runs")[0].replace(",", ""))
        if fit * (controllers or len(scenario.controllers)) <= STREAM_ROWS:  # so few runs are held in memory
            advice = _advice(scenario, estimate(scenario, runs, points, controllers, workers, chunk_size, sweep),
                             free, runs, points, sweep)
    raise ScenarioError([(where, f"the study would need about {_gib(est.total)} of memory ({est.describe()}); "
                                 f"{_gib(free)} is available. {advice}")])


def _advice(scenario: Scenario, est: Estimate, free: float, runs, points: int, sweep: bool) -> str:
    per_run = est.parts.get("per-run tables", 0.0) + est.parts.get("sampling design", 0.0)
    fixed = est.total - per_run
    unc = scenario.uncertainty
    n_runs = int(runs if runs is not None else (unc.runs if unc is not None else 1))
    if per_run > 0 and fixed < HEADROOM * free:
        # 1 % below the linear share: the parts that are not quite linear in the runs (the
        # design block, the chunk) must not make the runs it names miss by a rounding
        fit = int(0.99 * (HEADROOM * free - fixed) / (per_run / (points * n_runs)))
        if sweep:
            return (f"At most about {max(fit, 0):,} runs in all fit (grid points x runs per point); use fewer "
                    f"grid points or runs, or a machine with more memory")
        return f"At most about {max(fit, 0):,} runs fit; use fewer (--runs), or a machine with more memory"
    return ("Shorten the run (duration), take a longer time_step or analysis.output_interval"
            + (" or uncertainty.reservoir_interval, or fewer reservoir runs" if unc is not None else "")
            + ", or use a machine with more memory")
