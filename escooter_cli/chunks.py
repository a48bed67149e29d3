"""The unit of work of a study: one chunk of runs through the engine, and how a batch of
runs is cut into chunks.

Kept free of pandas, scipy and plotting so that worker processes (local or on a Dask
cluster) import only numpy, numba and the engine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import engine
from .engine import P
from .errors import ScenarioError

NOISE_KEY = 1  # spawn-key prefix of the per-run noise streams (see uncertainty.py)

#: Largest number of runs in an automatic chunk (the engine's speed rises with the chunk
#: size up to about 800 runs and stays flat beyond).
MAX_CHUNK = 2048


def noise_stream(seed: int, run: int, controller: int) -> np.random.Generator:
    """The noise generator of one run and controller: ``SeedSequence(seed).spawn(2)[1]
    .spawn(runs)[run].spawn(n)[controller]``, rebuilt from its spawn key alone."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(NOISE_KEY, int(run), int(controller))))


NOMINAL_KEY = 3  # spawn-key prefix of the nominal run's noise (see uncertainty.py)


def nominal_noise_stream(seed: int, controller: int) -> np.random.Generator:
    """The nominal run's noise of one controller (a scenario without uncertainty, or run -1)."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(NOMINAL_KEY, int(controller))))


@dataclass
class Plan:
    """Read-only data shared by all chunks of one batch of runs."""

    grid: engine.InputGrid
    seed: int
    noisy: np.ndarray            # (n_ctrl,) bool: the controller draws noise
    n_updates: np.ndarray        # (n_ctrl,) noise samples per run
    record_every: int
    noise_ids: np.ndarray | None = None  # (n_ctrl,) controller index of the noise streams
    nominal: bool = False        # draw the nominal run's noise streams (deterministic studies)

    def stream(self, run: int, controller: int) -> np.random.Generator:
        if self.nominal:
            return nominal_noise_stream(self.seed, controller)
        return noise_stream(self.seed, run, controller)


@dataclass
class Task:
    plan: Plan
    start: int                   # position of the chunk's first row in its batch
    params: np.ndarray           # (n_ctrl, n, N_PARAMS)
    reservoir: np.ndarray        # positions in [start, start + n) whose series are kept
    tag: int = 0                 # which batch of a study the chunk belongs to (sweeps)
    run_ids: np.ndarray | None = None  # (n,) run index of each row for the noise streams;
    #                                    None: start, start + 1, ... (a plain Monte Carlo)


@dataclass
class ChunkResult:
    tag: int
    start: int
    summary: np.ndarray          # (n, n_ctrl, N_SUMMARY)
    records: np.ndarray          # (n_ctrl, n_reservoir, n_rec, N_RECORD)
    record_len: np.ndarray       # (n_ctrl, n_reservoir)
    reservoir: np.ndarray


def run_chunk(task: Task) -> ChunkResult:
    """Integrate one chunk of runs for every controller (a pure function of the task).

    A noisy controller's runs get their own noise generators; the engine draws from them
    in blocks as it integrates, so a chunk holds O(runs x block) samples, not O(runs x steps).
    """
    plan = task.plan
    n_ctrl, n, _ = task.params.shape
    summary = np.empty((n, n_ctrl, engine.N_SUMMARY))
    slot = np.full(n, -1, dtype=np.int64)
    slot[task.reservoir - task.start] = np.arange(task.reservoir.size)
    n_rec = plan.grid.n_steps // plan.record_every + 1
    records = np.zeros((n_ctrl, task.reservoir.size, n_rec if task.reservoir.size else 0, engine.N_RECORD))
    record_len = np.zeros((n_ctrl, task.reservoir.size), dtype=np.int64)
    run_ids = task.run_ids if task.run_ids is not None else np.arange(task.start, task.start + n)
    ctrl_ids = plan.noise_ids if plan.noise_ids is not None else np.arange(n_ctrl)
    for j in range(n_ctrl):
        noise = None
        if plan.noisy[j]:
            noise = [plan.stream(int(run_ids[i]), int(ctrl_ids[j])) for i in range(n)]
        res = engine.run_batch(plan.grid, task.params[j], slot, plan.record_every, noise)
        summary[:, j] = res.summary
        if task.reservoir.size:
            records[j] = res.records
            record_len[j] = res.record_len
    return ChunkResult(task.tag, task.start, summary, records, record_len, task.reservoir)


def run_chunk_timed(task: Task) -> ChunkResult:
    """:func:`run_chunk`, its result carrying ``engine_cpu_s``: the CPU seconds of the
    process that ran it (the engine's own time, which benchmarks/bench_stream.py compares
    a whole command with)."""
    import time

    t0 = time.process_time()
    res = run_chunk(task)
    res.engine_cpu_s = time.process_time() - t0
    return res


# ----------------------------------------------------------------------------- cutting a batch into chunks

#: Parameter columns of the noise standard deviations.
NOISE_COLUMNS = [P[name] for name in engine.NOISE_PARAMS]


def default_chunk_size(runs: int, workers: int) -> int:
    """Chunks of up to MAX_CHUNK runs in a number that is a multiple of the workers, so that
    none sits idle at the end. Noise does not limit the size: the engine draws it in blocks."""
    n_chunks = max(1, workers) * max(1, math.ceil(runs / (max(1, workers) * MAX_CHUNK)))
    return max(16, math.ceil(runs / n_chunks))


def noisy_controllers(params: np.ndarray) -> np.ndarray:
    """(n_ctrl,) bool: the controller's runs (params (n_ctrl, runs, NP)) draw sensor noise."""
    return np.array([bool(np.any(p[:, NOISE_COLUMNS] > 0)) for p in params])


def batch_plan(grid, params: np.ndarray, seed: int, record_every: int, noise_ids=None, nominal: bool = False) -> Plan:
    """The shared data of a batch of runs (params (n_ctrl, runs, NP)) on one input grid:
    which controllers draw noise, and how many samples a run draws."""
    n_upd = np.array([max(engine.noise_updates(grid.n_steps, int(u)) for u in np.unique(p[:, P["update_steps"]]))
                      for p in params])
    return Plan(grid, seed, noisy_controllers(params), n_upd, record_every, noise_ids=noise_ids, nominal=nominal)


def make_tasks(plan: Plan, params: np.ndarray, reservoir: np.ndarray, chunk_size: int | None = None, executor=None,
               tag: int = 0, run_ids: np.ndarray | None = None) -> list[Task]:
    """The chunks of a batch: chunk_size runs each, or automatic (from the runs and the
    workers); each with the reservoir runs it holds."""
    if chunk_size is not None and (isinstance(chunk_size, bool) or int(chunk_size) != chunk_size or chunk_size < 1):
        raise ScenarioError([("--chunk-size", f"must be a whole number of runs >= 1, got {chunk_size}")])
    runs = params.shape[1]
    chunk = int(chunk_size or default_chunk_size(runs, getattr(executor, "workers", 1)))
    tasks = []
    for start in range(0, runs, chunk):
        stop = min(runs, start + chunk)
        res = reservoir[(reservoir >= start) & (reservoir < stop)]
        tasks.append(Task(plan, start, np.ascontiguousarray(params[:, start:stop]), res, tag,
                          None if run_ids is None else run_ids[start:stop]))
    return tasks
