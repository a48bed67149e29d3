"""Running chunks of a study: in this process, in local worker processes, or on Dask.

A study is cut into chunks of runs; each chunk is an independent, self-contained call of
:func:`escooter_cli.chunks.run_chunk`. Results are put back in chunk order, so the tables
never depend on which worker finished first.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import threading
from contextlib import contextmanager
from typing import Callable, Iterator, Sequence

from . import interrupt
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


_FORK_SERVER: list[bool] = []


def start_fork_server(figures: bool = False):
    """The multiprocessing context of local workers: the fork server, started (once per
    process) if it is not running, without waiting for it. It imports the engine and loads
    its kernels (:mod:`escooter_cli._warm`) and, with ``figures``, Matplotlib and the study
    result's modules (:mod:`escooter_cli._warm_outputs`) for workers that write a study's
    figures and larger tables, so that
    every worker forks with them already in (shared) memory. Called early by a command that
    will need workers, the imports run beside the command's own."""
    if "forkserver" not in mp.get_all_start_methods():  # pragma: no cover - not Linux
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    from multiprocessing import forkserver, resource_tracker

    if not _FORK_SERVER:   # its preloads are set once, by the first call of this process
        ctx.set_forkserver_preload(["escooter_cli._warm"] + (["escooter_cli._warm_outputs"] if figures else []))
        _FORK_SERVER.append(figures)
    # the fork server, and every worker forked from it, is started with SIGINT blocked, so
    # a Ctrl-C cannot interrupt its imports with a traceback. The resource tracker first:
    # starting it unblocks SIGINT again.
    resource_tracker.ensure_running()
    with _sigint_blocked():
        forkserver.ensure_running()
    return ctx


class SerialExecutor:
    """Chunks one after another in this process."""

    name = "serial"
    workers = 1

    def __init__(self, notify: Callable[[str], None] | None = None):
        self.notify = notify
        self.events: list[str] = []

    def map(self, fn: Callable, tasks: Sequence, on_done: Callable[[int, object], None] | None = None) -> list:
        out = []
        for i, task in enumerate(tasks):
            interrupt.check()
            res = fn(task)
            out.append(res)
            if on_done:
                on_done(i, res)
        return out

    def close(self, wait: bool = True) -> None:
        pass


def _signal_words(code: int | None) -> str:
    """How a worker process ended, in words (negative exit codes are signals)."""
    if code is None:
        return "ended"
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:  # pragma: no cover - unnamed signal
            name = f"signal {-code}"
        extra = " (as the out-of-memory killer does)" if -code == signal.SIGKILL else ""
        return f"was killed by {name}{extra}"
    return f"exited with code {code}"


class _RemoteError(Exception):
    """The traceback of an exception raised in a worker process (attached as __cause__)."""


class _Cancelled(Exception):
    """The jobs of :meth:`ProcessExecutor.start` were cancelled (their workers are stopped)."""


class Pending:
    """Jobs that local workers run while this process goes on with its own work
    (:meth:`ProcessExecutor.start`): a thread of this process hands them out and collects
    what comes back, as :meth:`ProcessExecutor.map` does."""

    def __init__(self, executor: "ProcessExecutor", fn: Callable, tasks: Sequence):
        self._executor = executor
        self._out: list | None = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, args=(fn, tasks), daemon=True, name="escooter-beside")
        self._thread.start()

    def _run(self, fn: Callable, tasks: Sequence) -> None:
        try:
            self._out = self._executor.map(fn, tasks)
        except BaseException as exc:  # noqa: BLE001 - raised again by result()
            self._error = exc

    def done(self) -> bool:
        return not self._thread.is_alive()

    def result(self) -> list:
        """Wait for the jobs (a Ctrl-C still acted on within a poll); their results in
        order, or the exception that stopped them."""
        while self._thread.is_alive():
            self._thread.join(ProcessExecutor.POLL_S)
            interrupt.check()
        if self._error is not None:
            raise self._error
        return self._out

    def cancel(self) -> None:
        """Stop the jobs (their workers are killed within a poll) and wait for the thread."""
        if self._thread.is_alive():
            self._executor._cancel.set()
            self._thread.join()
        self._executor._cancel.clear()


def _worker_main(conn, parent_pid: int | None) -> None:  # pragma: no cover - runs in the workers
    """A worker's loop: receive ``(index, fn, task)``, send back ``(index, ok, value)``.

    ``None`` (or a closed pipe) ends it. Exceptions are sent back with their traceback.
    """
    import traceback

    _warm_worker(parent_pid)
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            os._exit(0)
        if msg is None:
            os._exit(0)
        i, fn, task = msg
        try:
            out = (i, True, fn(task))
        except BaseException as exc:  # noqa: BLE001 - sent back to the main process
            text = traceback.format_exc()
            try:
                import pickle

                pickle.dumps(exc)
                out = (i, False, (exc, text))
            except Exception:
                out = (i, False, (None, text))
        try:
            conn.send(out)
        except (OSError, EOFError):
            os._exit(0)
        except Exception:  # an unpicklable result
            conn.send((i, False, (None, traceback.format_exc())))


class _Worker:
    def __init__(self, process, conn):
        self.process = process
        self.conn = conn
        self.task: int | None = None

    def kill(self) -> None:
        try:
            if self.process.is_alive():
                self.process.kill()
        except (OSError, ValueError, AttributeError):  # pragma: no cover - already gone
            pass

    def reap(self, timeout: float | None = None) -> None:
        try:
            self.process.join(timeout)
        except (OSError, ValueError, AssertionError):  # pragma: no cover
            pass
        try:
            self.conn.close()
        except OSError:  # pragma: no cover
            pass


@contextmanager
def _sigint_blocked() -> Iterator[None]:
    """Block SIGINT in this thread while processes are spawned from it: the child inherits
    the mask, so a Ctrl-C that reaches the whole process group cannot interrupt it while it
    imports (it leaves Ctrl-C to the main process, which stops it)."""
    if not hasattr(signal, "pthread_sigmask"):  # pragma: no cover - not POSIX
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


class ProcessExecutor:
    """Chunks in local worker processes, kept alive between studies.

    ``forkserver`` on Linux: children fork from a clean server that has imported only the
    engine and loaded its compiled kernels (no threads, no pandas), so they start fast and
    share those pages. Each worker runs one chunk at a time. A worker that dies (the
    out-of-memory killer sends SIGKILL) is replaced by a fresh one and its chunk is
    resubmitted, up to ``retries`` times per chunk; the study has every run or fails with
    one line. Ctrl-C kills the workers at once.

    Parameters
    ----------
    workers : number of worker processes
    retries : times one chunk is resubmitted after its worker died
    notify : callable(message), told of each resubmission (the command line prints it)
    """

    name = "processes"
    #: seconds between the main process's looks at its workers (and at a pending Ctrl-C)
    POLL_S = 0.25

    def __init__(self, workers: int, retries: int = 3, notify: Callable[[str], None] | None = None):
        self.workers = int(workers)
        self.retries = int(retries)
        self.notify = notify
        self.events: list[str] = []
        self._pool: list[_Worker] = []
        self._ctx = None
        self._cancel = threading.Event()
        self._pending: Pending | None = None

    # ------------------------------------------------------------------ workers
    def _context(self):
        if self._ctx is None:
            self._ctx = start_fork_server()
        return self._ctx

    def _start_worker(self) -> _Worker:
        ctx = self._context()
        parent, child = ctx.Pipe(duplex=True)
        p = ctx.Process(target=_worker_main, args=(child, os.getpid()), daemon=True, name="escooter-worker")
        p.start()  # forked by the fork server, whose SIGINT is blocked: so is the worker's
        child.close()
        return _Worker(p, parent)

    def _fill(self) -> int:
        """Start workers up to the count (replacing idle ones that died); how many died idle."""
        alive = [w for w in self._pool if w.task is not None or w.process.is_alive()]
        died = len(self._pool) - len(alive)
        for w in self._pool:
            if w not in alive:
                w.reap(0.0)
        self._pool = alive
        while len(self._pool) < self.workers:
            self._pool.append(self._start_worker())
        return died

    def worker_pids(self) -> list[int]:
        """Process ids of the running workers (started by the first :meth:`map`)."""
        return [w.process.pid for w in self._pool if w.process.pid is not None]

    def _say(self, message: str) -> None:
        self.events.append(message)
        if self.notify is not None:
            self.notify(message)

    def _kill_all(self) -> None:
        for w in self._pool:
            w.kill()
        for w in self._pool:
            w.reap(5.0)
        self._pool = []

    # ------------------------------------------------------------------ map
    @staticmethod
    def _give(w: _Worker, queue, fn: Callable, tasks: Sequence) -> None:
        """Send an idle worker the next chunk of the queue, if there is one."""
        if w.task is None and queue:
            i = queue.popleft()
            w.task = i
            try:
                w.conn.send((i, fn, tasks[i]))
            except (OSError, EOFError):
                pass  # it died: its sentinel says so

    def map(self, fn: Callable, tasks: Sequence, on_done: Callable[[int, object], None] | None = None) -> list:
        from collections import deque
        from multiprocessing.connection import wait

        n = len(tasks)
        results: list = [None] * n
        queue = deque(range(n))
        lost = [0] * n           # times each chunk's worker died under it
        remaining = n
        budget = self.retries * max(1, self.workers) + self.retries  # deaths of any worker, in all
        try:
            budget -= self._fill()
            while remaining:
                interrupt.check()
                if self._cancel.is_set():
                    raise _Cancelled()
                if budget < 0:
                    raise SimulationError("worker processes keep dying before they take any work; stopping "
                                          "(nothing was written)")
                for w in self._pool:
                    self._give(w, queue, fn, tasks)
                busy = [w for w in self._pool if w.task is not None]
                handles = {}
                for w in busy:
                    handles[w.conn] = w
                    handles[w.process.sentinel] = w
                ready = wait(list(handles), timeout=self.POLL_S)
                dead: list[_Worker] = []
                for obj in ready:
                    w = handles[obj]
                    if w in dead or w.task is None:
                        continue
                    msg = None
                    try:
                        if w.conn.poll():
                            msg = w.conn.recv()
                    except (EOFError, OSError):
                        msg = None
                    if msg is None:
                        if not w.process.is_alive() or obj is w.conn:
                            dead.append(w)
                        continue
                    i, ok, value = msg
                    w.task = None
                    if not ok:
                        exc, text = value
                        if isinstance(exc, MemoryError):
                            raise SimulationError(f"a worker ran out of memory in chunk {i + 1} of {n}; use fewer "
                                                  f"--workers or a smaller --chunk-size") from None
                        if exc is None:
                            raise SimulationError(f"chunk {i + 1} of {n} failed in a worker process:\n{text}")
                        raise exc from _RemoteError(text)
                    results[i] = value
                    remaining -= 1
                    # the worker's next chunk first, then this one's results: the worker does
                    # not wait while this process takes them in (a streamed study's rows,
                    # bounds and Parquet encoding are a good part of a second a chunk)
                    self._give(w, queue, fn, tasks)
                    if on_done:
                        on_done(i, value)
                for w in dead:
                    i = w.task
                    w.kill()
                    w.reap(5.0)
                    how = _signal_words(w.process.exitcode)
                    self._pool.remove(w)
                    lost[i] += 1
                    budget -= 1
                    if lost[i] > self.retries or budget < 0:
                        raise SimulationError(
                            f"chunk {i + 1} of {n} lost its worker process {lost[i]} time(s), the last one "
                            f"{how}; stopping (nothing was written). If memory ran out, use fewer --workers or "
                            f"a smaller --chunk-size")
                    self._say(f"a worker process running chunk {i + 1} of {n} {how}; resubmitting the chunk on a "
                              f"fresh worker (retry {lost[i]} of {self.retries})")
                    queue.appendleft(i)
                if dead:
                    budget -= self._fill()
        except BaseException as exc:
            # (the jobs of start(), in a thread of their own, leave the Ctrl-C to the main
            # thread: the watchdog goes on interrupting it until it stops)
            if isinstance(exc, KeyboardInterrupt) and threading.current_thread() is threading.main_thread():
                interrupt.acknowledge()
            self._kill_all()
            raise
        return results

    def start(self, fn: Callable, tasks: Sequence) -> Pending:
        """Run ``fn`` on every task in the workers, as :meth:`map` does, while this process
        goes on (a study's first figures, drawn while it assembles its tables): the jobs'
        results come from :meth:`Pending.result`. The executor takes nothing else until
        they are done (``result``) or cancelled (``cancel``; :meth:`close` cancels them)."""
        if self._pending is not None and not self._pending.done():
            raise RuntimeError("the executor is already running jobs")
        self._pending = Pending(self, fn, tasks)
        return self._pending

    def release(self) -> None:
        """Stop the idle workers now, so that their memory is free for what follows the runs
        (a streamed study's passes over its dataset); the next :meth:`map` starts them again."""
        self.close()

    def close(self, wait: bool = True) -> None:
        if self._pending is not None:
            self._pending.cancel()
            self._pending = None
        pool, self._pool = self._pool, []
        for w in pool:
            try:
                if wait and w.process.is_alive():
                    w.conn.send(None)
            except (OSError, EOFError):
                pass
        for w in pool:
            if wait:
                w.reap(5.0)
            w.kill()
            w.reap(5.0)

    def __del__(self):  # pragma: no cover - interpreter shutdown order varies
        try:
            for w in self._pool:
                w.kill()
        except Exception:
            pass


#: local worker processes per usable core, at most (more only adds memory)
MAX_WORKERS_PER_CORE = 4


def check_workers(n, option: str = "--workers") -> int:
    """A worker count from 1 to :data:`MAX_WORKERS_PER_CORE` per usable core, or one line."""
    limit = MAX_WORKERS_PER_CORE * default_workers()
    try:
        n = int(n)
    except (TypeError, ValueError):
        raise SimulationError(f"{option} {n!r}: give a whole number of worker processes") from None
    if n < 1:
        raise SimulationError(f"{option} {n}: must be at least 1")
    if n > limit:
        raise SimulationError(f"{option} {n}: at most {limit} on this machine ({MAX_WORKERS_PER_CORE} per usable "
                              f"core: more processes only add memory)")
    return n


def make_executor(workers: int | None = None, scheduler: str | None = None, executor: str | None = None):
    """Serial for one worker, local processes for several, Dask for a scheduler address
    (``executor="dask"`` without an address starts a local Dask cluster)."""
    if executor not in (None, "local", "dask"):
        raise SimulationError(f"--executor {executor!r}: use local or dask")
    if workers is not None:
        check_workers(workers)
    if scheduler is not None or executor == "dask":
        from .distributed import DaskExecutor

        return DaskExecutor(scheduler, n_workers=workers)
    n = default_workers() if workers is None else int(workers)
    return SerialExecutor() if n == 1 else ProcessExecutor(n)
