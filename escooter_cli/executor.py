"""Running chunks of a study: in this process, in local worker processes, or on Dask.

A study is cut into chunks of runs; each chunk is an independent call of
:func:`escooter_cli.montecarlo.run_chunk` on a shared, read-only plan. Results are put
back in chunk order, so the tables never depend on which worker finished first.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Callable, Sequence

from .errors import SimulationError

_WORKER_PLAN = None


def default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _init_worker(plan) -> None:
    global _WORKER_PLAN
    _WORKER_PLAN = plan


def _call_in_worker(fn, task):
    return fn(_WORKER_PLAN, task)


class SerialExecutor:
    """Chunks one after another in this process."""

    name = "serial"
    workers = 1

    def map(self, fn: Callable, plan, tasks: Sequence, on_done: Callable[[int, object], None] | None = None) -> list:
        out = []
        for i, task in enumerate(tasks):
            res = fn(plan, task)
            out.append(res)
            if on_done:
                on_done(i, res)
        return out


class ProcessExecutor:
    """Chunks in local worker processes (``forkserver`` on Linux: clean, thread-free children)."""

    name = "processes"

    def __init__(self, workers: int):
        self.workers = int(workers)

    def map(self, fn: Callable, plan, tasks: Sequence, on_done: Callable[[int, object], None] | None = None) -> list:
        methods = mp.get_all_start_methods()
        ctx = mp.get_context("forkserver" if "forkserver" in methods else "spawn")
        results: list = [None] * len(tasks)
        pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx, initializer=_init_worker,
                                   initargs=(plan,))
        try:
            pending = {pool.submit(_call_in_worker, fn, t): i for i, t in enumerate(tasks)}
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    i = pending.pop(fut)
                    results[i] = fut.result()
                    if on_done:
                        on_done(i, results[i])
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        pool.shutdown(wait=True)
        return results


def make_executor(workers: int | None = None, scheduler: str | None = None, executor: str | None = None):
    """Serial for one worker, local processes for several, Dask for a scheduler address."""
    if scheduler is not None or executor == "dask":
        from .distributed import DaskExecutor

        return DaskExecutor(scheduler)
    if executor not in (None, "local"):
        raise SimulationError(f"--executor {executor!r}: use local or dask")
    n = default_workers() if workers is None else int(workers)
    if n < 1:
        raise SimulationError(f"--workers {n}: must be at least 1")
    return SerialExecutor() if n == 1 else ProcessExecutor(n)
