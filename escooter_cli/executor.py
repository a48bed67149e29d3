"""Running chunks of a study: in this process, in local worker processes, or on Dask.

A study is cut into chunks of runs; each chunk is an independent, self-contained call of
:func:`escooter_cli.chunks.run_chunk`. Results are put back in chunk order, so the tables
never depend on which worker finished first.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Callable, Sequence

from .errors import SimulationError

def default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _process_state(pid: int) -> tuple[str, str] | None:
    """(state, start time) of a process from /proc, or None if it does not exist."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except (FileNotFoundError, ProcessLookupError):
        return None
    return fields[0], fields[19]


def _parent_gone(pid: int, started: str | None) -> bool:
    if os.path.isdir("/proc"):
        st = _process_state(pid)
        # gone, a zombie its own parent has not reaped yet, or the pid reused by another process
        return st is None or st[0] in "ZX" or (started is not None and st[1] != started)
    try:  # pragma: no cover - not Linux
        os.kill(pid, 0)
    except ProcessLookupError:  # pragma: no cover
        return True
    except PermissionError:  # pragma: no cover
        return True
    return False  # pragma: no cover


def _watch_parent(pid: int, interval: float = 1.0) -> None:
    """Exit this worker once the process that started the pool is gone.

    A pool's workers wait on a queue whose write end they hold themselves, so a main process
    killed outright (SIGKILL, SIGTERM, a closed terminal) would leave them waiting forever.
    """
    import time

    st = _process_state(pid) if os.path.isdir("/proc") else None
    started = st[1] if st else None
    while not _parent_gone(pid, started):
        time.sleep(interval)
    os._exit(1)


def _warm_worker(parent_pid: int | None = None) -> None:
    """Import the engine in a fresh worker (its kernels come from numba's cache), leave
    Ctrl-C to the main process, which stops the pool and reports what was done, and exit
    if that process dies without stopping the pool."""
    import signal
    import threading

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if parent_pid is not None:
        threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True, name="escooter-parent-watch").start()
    from . import chunks  # noqa: F401


class SerialExecutor:
    """Chunks one after another in this process."""

    name = "serial"
    workers = 1

    def map(self, fn: Callable, tasks: Sequence, on_done: Callable[[int, object], None] | None = None) -> list:
        out = []
        for i, task in enumerate(tasks):
            res = fn(task)
            out.append(res)
            if on_done:
                on_done(i, res)
        return out

    def close(self) -> None:
        pass


class ProcessExecutor:
    """Chunks in local worker processes, kept alive between studies.

    ``forkserver`` on Linux: children fork from a clean server that has imported only the
    engine and loaded its compiled kernels (no threads, no pandas), so they start fast and
    share those pages.
    """

    name = "processes"

    def __init__(self, workers: int):
        self.workers = int(workers)
        self._pool = None

    def _get_pool(self):
        if self._pool is None:
            methods = mp.get_all_start_methods()
            if "forkserver" in methods:
                ctx = mp.get_context("forkserver")
                ctx.set_forkserver_preload(["escooter_cli._warm"])
            else:  # pragma: no cover - not Linux
                ctx = mp.get_context("spawn")
            self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx, initializer=_warm_worker,
                                             initargs=(os.getpid(),))
        return self._pool

    def map(self, fn: Callable, tasks: Sequence, on_done: Callable[[int, object], None] | None = None) -> list:
        pool = self._get_pool()
        results: list = [None] * len(tasks)
        pending = {pool.submit(fn, t): i for i, t in enumerate(tasks)}
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    i = pending.pop(fut)
                    results[i] = fut.result()
                    if on_done:
                        on_done(i, results[i])
        except BaseException:
            for fut in pending:
                fut.cancel()
            self.close(wait=False)
            raise
        return results

    def close(self, wait: bool = True) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=wait, cancel_futures=True)
            self._pool = None

    def __del__(self):  # pragma: no cover - interpreter shutdown order varies
        try:
            self.close(wait=False)
        except Exception:
            pass


def make_executor(workers: int | None = None, scheduler: str | None = None, executor: str | None = None):
    """Serial for one worker, local processes for several, Dask for a scheduler address
    (``executor="dask"`` without an address starts a local Dask cluster)."""
    if scheduler is not None or executor == "dask":
        from .distributed import DaskExecutor

        return DaskExecutor(scheduler, n_workers=workers)
    if executor not in (None, "local"):
        raise SimulationError(f"--executor {executor!r}: use local or dask")
    n = default_workers() if workers is None else int(workers)
    if n < 1:
        raise SimulationError(f"--workers {n}: must be at least 1")
    return SerialExecutor() if n == 1 else ProcessExecutor(n)
