"""Running a study's chunks on a Dask cluster (the optional ``escooter[dask]`` extra).

Each chunk is one task: a pure function of its inputs, so Dask may run it anywhere and
run it again. A worker that dies takes its running tasks with it; the scheduler
reschedules them on the other workers, and tasks that fail are retried (``retries``).
The study checks that every run came back before it writes anything.
"""

from __future__ import annotations

from typing import Callable, Sequence

from .errors import SimulationError


def _start_local_cluster(n_workers: int):
    """A local cluster and its client, started in a thread of their own whose SIGINT is
    blocked: its event loop, and the worker processes it spawns, inherit the mask, so a
    Ctrl-C that reaches the whole process group is left to this process (no traceback from
    the workers). This thread waits interruptibly. The workers' own logging is silenced:
    what goes wrong in a task comes back as its exception, and a worker that loses its
    scheduler when this process stops would log tracebacks."""
    import threading

    from dask.distributed import Client, LocalCluster

    from . import interrupt
    from .executor import _sigint_blocked

    import logging
    from multiprocessing import resource_tracker

    box: dict = {}
    resource_tracker.ensure_running()  # starting it later would unblock SIGINT in the starting thread

    def start():
        with _sigint_blocked():
            try:
                cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                                       dashboard_address=None, silence_logs=logging.CRITICAL)
                box["cluster"] = cluster
                box["client"] = Client(cluster)
            except BaseException as exc:  # noqa: BLE001 - handed to the waiting thread
                box["error"] = exc

    t = threading.Thread(target=start, daemon=True, name="escooter-dask-start")
    t.start()
    while t.is_alive():
        t.join(0.2)
        interrupt.check()
    if "error" in box:
        if "cluster" in box:
            box["cluster"].close()
        raise SimulationError(f"--executor dask: the local Dask cluster did not start ({box['error']})")
    return box["cluster"], box["client"]


class DaskExecutor:
    """Chunks as Dask tasks, on the cluster at ``address`` or on a local one started here.

    Parameters
    ----------
    address : scheduler address (``tcp://host:8786``); None starts a local cluster of
        single-threaded worker processes (one per core) on loopback
    retries : times a failed task is resubmitted before the study fails
    n_workers : workers of a local cluster (default: one per core)
    """

    name = "dask"

    def __init__(self, address: str | None = None, retries: int = 3, n_workers: int | None = None):
        try:
            from dask.distributed import Client
        except ImportError:  # pragma: no cover - depends on the installation
            raise SimulationError("the Dask executor needs the dask extra: pip install 'escooter[dask]'") from None
        from .executor import check_workers, default_workers

        self.retries = int(retries)
        self.notify = None
        self.events: list[str] = []
        self._cluster = None
        self._closed = False
        if address is None:
            n = check_workers(n_workers if n_workers is not None else default_workers())
            self._cluster, self.client = _start_local_cluster(n)
        else:
            _check_address(address)
            try:
                self.client = Client(address, timeout="10s")
            except (OSError, TimeoutError) as exc:
                raise SimulationError(f"--scheduler {address}: cannot reach the Dask scheduler ({exc})") from None
            except (ValueError, TypeError) as exc:
                raise SimulationError(f"--scheduler {address!r}: not a Dask scheduler address ({exc}); give "
                                      f"tcp://HOST:PORT") from None
        self.address = self.client.scheduler.address

    @property
    def workers(self) -> int:
        return max(1, sum(self.client.nthreads().values()))

    def map(self, fn: Callable, tasks: Sequence, on_done: Callable[[int, object], None] | None = None) -> list:
        from dask.distributed import as_completed

        from . import interrupt
        from .errors import EscooterError

        # a bounded number of chunks in flight: a chunk's parameter rows are built when it is
        # submitted (a streamed study's tasks are lazy), so the client never holds them all
        window = max(4, 4 * self.workers)
        futures: list = []
        index: dict = {}

        def submit(i):
            f = self.client.submit(fn, tasks[i], retries=self.retries, pure=False)
            index[f.key] = i
            futures.append(f)
            return f

        results: list = [None] * len(tasks)
        pending = iter(range(len(tasks)))
        first = [submit(i) for _, i in zip(range(window), pending)]
        try:
            flow = as_completed(first)
            for fut in flow:  # waits in steps of 0.1 s: Ctrl-C is seen at once
                interrupt.check()
                nxt = next(pending, None)
                if nxt is not None:
                    flow.add(submit(nxt))
                i = index[fut.key]
                if fut.status != "finished":
                    exc = fut.exception()
                    if isinstance(exc, EscooterError):
                        raise exc
                    raise SimulationError(f"chunk {i + 1} of {len(tasks)} failed on the cluster after "
                                          f"{self.retries} retries: {exc!r}")
                results[i] = fut.result()
                fut.release()
                if on_done:
                    on_done(i, results[i])
        except BaseException as exc:
            if isinstance(exc, KeyboardInterrupt):
                interrupt.acknowledge()
            self.client.cancel(futures)
            raise
        missing = [i for i, r in enumerate(results) if r is None]
        if missing:
            raise SimulationError(f"{len(missing)} chunk(s) never came back from the cluster")
        return results

    def close(self, wait: bool = True) -> None:
        """Close the client (and a local cluster). Without ``wait`` (Ctrl-C, the process is
        about to end): a local cluster is left to end with this process (its workers exit
        when it does), a remote one's client gets a second to say goodbye."""
        if self._closed:
            return
        self._closed = True
        if not wait and self._cluster is not None:
            self._cluster = None
            return
        timeout = 30 if wait else 1
        try:
            self.client.close(timeout=timeout)
        except Exception:  # noqa: BLE001 - closing: the study's outcome is decided already
            pass
        finally:
            if self._cluster is not None:
                try:
                    self._cluster.close(timeout=timeout)
                except Exception:  # noqa: BLE001
                    pass
                self._cluster = None


def _check_address(address: str) -> None:
    """Refuse what cannot be a scheduler address before connecting (one line, not a traceback)."""
    from distributed.comm.addressing import parse_address, parse_host_port

    try:
        scheme, loc = parse_address(address.strip())
        if scheme in ("tcp", "tls", "ws", "wss"):
            parse_host_port(loc)
    except (ValueError, TypeError) as exc:
        raise SimulationError(f"--scheduler {address!r}: not a Dask scheduler address ({exc}); give "
                              f"tcp://HOST:PORT") from None
