"""Running a study's chunks on a Dask cluster (the optional ``escooter[dask]`` extra).

Each chunk is one task: a pure function of its inputs, so Dask may run it anywhere and
run it again. A worker that dies takes its running tasks with it; the scheduler
reschedules them on the other workers, and tasks that fail are retried (``retries``).
The study checks that every run came back before it writes anything.
"""

from __future__ import annotations

from typing import Callable, Sequence

from .errors import SimulationError


def _ignore_sigint() -> None:  # pragma: no cover - runs in the workers
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


class DaskExecutor:
    """Chunks as Dask tasks, on the cluster at ``address`` or on a local one started here.

    Parameters
    ----------
    address : scheduler address (``tcp://host:8786``); None starts a local cluster of
        single-threaded worker processes (one per core) on loopback
    retries : times a failed task is resubmitted before the study fails
    """

    name = "dask"

    def __init__(self, address: str | None = None, retries: int = 3, n_workers: int | None = None):
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError:  # pragma: no cover - depends on the installation
            raise SimulationError("the Dask executor needs the dask extra: pip install 'escooter[dask]'") from None
        from .executor import default_workers

        self.retries = int(retries)
        self._cluster = None
        if address is None:
            self._cluster = LocalCluster(n_workers=n_workers or default_workers(), threads_per_worker=1,
                                         processes=True, host="127.0.0.1", dashboard_address=None)
            self.client = Client(self._cluster)
        else:
            try:
                self.client = Client(address, timeout="10s")
            except (OSError, TimeoutError) as exc:
                raise SimulationError(f"--scheduler {address}: cannot reach the Dask scheduler ({exc})") from None
        self.address = self.client.scheduler.address

    @property
    def workers(self) -> int:
        return max(1, sum(self.client.nthreads().values()))

    def map(self, fn: Callable, tasks: Sequence, on_done: Callable[[int, object], None] | None = None) -> list:
        from dask.distributed import as_completed

        futures = [self.client.submit(fn, t, retries=self.retries, pure=False) for t in tasks]
        index = {f.key: i for i, f in enumerate(futures)}
        results: list = [None] * len(tasks)
        try:
            for fut in as_completed(futures):
                i = index[fut.key]
                if fut.status != "finished":
                    raise SimulationError(f"chunk {i} failed on the cluster after {self.retries} retries: "
                                          f"{fut.exception()!r}")
                results[i] = fut.result()
                fut.release()
                if on_done:
                    on_done(i, results[i])
        except BaseException:
            self.client.cancel(futures)
            raise
        missing = [i for i, r in enumerate(results) if r is None]
        if missing:
            raise SimulationError(f"{len(missing)} chunk(s) never came back from the cluster")
        return results

    def close(self, wait: bool = True) -> None:
        try:
            self.client.close()
        finally:
            if self._cluster is not None:
                self._cluster.close()
                self._cluster = None
