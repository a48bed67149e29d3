"""Ctrl-C for the command line: noticed in every phase, acted on within a second.

Python turns SIGINT into a ``KeyboardInterrupt`` raised wherever the main thread happens
to be, and that exception is not always allowed to travel: raised inside a weak-reference
callback or a finaliser (which run during imports and garbage collection) it is printed
as "Exception ignored" and dropped, and C extensions that clear errors drop it silently.
A study interrupted in such a moment would run to the end. And a main thread blocked in a
system call does not see a signal that the kernel delivered to one of its other threads
(numpy's BLAS threads, a progress bar's refresh thread) until that call returns.

So the command line installs :func:`handling`: its handler records the interrupt before
raising, and until the command has caught it (:func:`acknowledge`), a watchdog thread
sends SIGINT to the main thread again every half second (a dropped KeyboardInterrupt is
not printed). :func:`check` raises for a recorded interrupt at the points where a study
moves from one phase to the next.

Two steps are not cut short: compiling the engine (numba would lose the half-made
kernels) and renaming an output into place. Within :func:`deferred` an interrupt is
recorded and acted on as soon as the step ends.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from contextlib import contextmanager
from typing import Callable, Iterator

REPEAT_S = 0.5  # interval of the watchdog's repeated SIGINT [s]


class _State:
    installed = False
    previous = None
    previous_hook = None
    requested = False     # a SIGINT arrived
    acknowledged = False  # the command has caught the KeyboardInterrupt and is stopping
    defer_depth = 0
    defer_reason = ""
    announced = False
    requested_again = False
    stop = threading.Event()
    watchdog: threading.Thread | None = None


S = _State()


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def _say(text: str) -> None:
    try:
        sys.stderr.write(text + "\n")
        sys.stderr.flush()
    except (OSError, ValueError):  # pragma: no cover - stderr closed
        pass


def _watch(main_ident: int, stop: threading.Event) -> None:
    while not stop.wait(REPEAT_S):
        if S.acknowledged or not S.installed:
            return
        if S.defer_depth == 0:
            try:
                signal.pthread_kill(main_ident, signal.SIGINT)
            except (OSError, ValueError):  # pragma: no cover - main thread gone
                return


def _handler(signum, frame) -> None:
    if S.acknowledged:
        # Ctrl-C pressed again while the command is already stopping (the second one after
        # that: a watchdog signal may cross the acknowledgement once): stop at once; a
        # temporary sibling left behind is cleaned up by the next run that writes there
        if S.requested_again:
            _say("interrupted again: stopping now")
            os._exit(130)
        S.requested_again = True
        return
    S.requested = True
    if S.defer_depth:
        if not S.announced:
            S.announced = True
            _say(f"interrupt: stopping as soon as {S.defer_reason} has finished")
        return
    _start_watchdog()
    raise KeyboardInterrupt


def _start_watchdog() -> None:
    if S.watchdog is None and S.installed:
        S.watchdog = threading.Thread(target=_watch, args=(threading.main_thread().ident, S.stop), daemon=True,
                                      name="escooter-interrupt-watchdog")
        S.watchdog.start()


def _unraisable(info) -> None:
    # a KeyboardInterrupt raised inside a finaliser or a C callback (numba's object cache)
    # cannot propagate; the watchdog raises it again: do not print it as a traceback
    if info.exc_type is not None and issubclass(info.exc_type, KeyboardInterrupt):
        return
    (S.previous_hook or sys.__unraisablehook__)(info)


def install() -> bool:
    """Install the handler (main thread only); True when this call installed it."""
    if S.installed or not _main_thread():
        return False
    S.previous = signal.signal(signal.SIGINT, _handler)
    S.previous_hook = sys.unraisablehook
    sys.unraisablehook = _unraisable
    S.installed = True
    S.requested = S.acknowledged = S.announced = S.requested_again = False
    S.defer_depth = 0
    S.stop = threading.Event()
    S.watchdog = None
    return True


def uninstall() -> None:
    if not S.installed:
        return
    S.stop.set()
    S.installed = False
    signal.signal(signal.SIGINT, S.previous if S.previous is not None else signal.default_int_handler)
    S.previous = None
    if sys.unraisablehook is _unraisable:
        sys.unraisablehook = S.previous_hook or sys.__unraisablehook__
    S.previous_hook = None


@contextmanager
def handling() -> Iterator[None]:
    """Install the handler for the duration of a command (nested uses are no-ops)."""
    mine = install()
    try:
        yield
    finally:
        if mine:
            uninstall()


def requested() -> bool:
    """True once a SIGINT has arrived."""
    return S.requested


def acknowledge() -> None:
    """The KeyboardInterrupt has been caught: stop repeating it (cleanup runs undisturbed)."""
    if S.requested:
        S.acknowledged = True
        S.stop.set()


def check() -> None:
    """Raise KeyboardInterrupt for an interrupt that arrived but was swallowed on its way."""
    if S.requested and not S.acknowledged and S.defer_depth == 0:
        if _main_thread():
            _start_watchdog()  # in case this one is dropped too
        raise KeyboardInterrupt


@contextmanager
def deferred(reason: str) -> Iterator[None]:
    """Hold a Ctrl-C until the block ends, then raise it (outside the main thread: no-op)."""
    if not (S.installed and _main_thread()):
        yield
        return
    S.defer_depth += 1
    if S.defer_depth == 1:
        S.defer_reason = reason
    ok = False
    try:
        yield
        ok = True
    finally:
        S.defer_depth -= 1
    if ok and S.defer_depth == 0:
        check()


class CompileNotice:
    """Say when numba compiles the engine (the first run after installing or updating), and
    hold Ctrl-C until the compiling ends. A context manager; numba is imported on entry."""

    MODULE = "escooter_cli."

    def __init__(self, say: Callable[[str], None]):
        self.say = say
        self.depth = 0
        self.announced = False
        self._defer = None

    def __enter__(self):
        from numba.core import event

        listener = self

        class _Listener(event.Listener):
            def on_start(self, ev):
                listener._start(ev)

            def on_end(self, ev):
                listener._end(ev)

        self._listener = _Listener()
        event.register("numba:compile", self._listener)
        return self

    def __exit__(self, *exc):
        from numba.core import event

        event.unregister("numba:compile", self._listener)
        if self._defer is not None:  # an exception left a compile unfinished
            S.defer_depth = max(0, S.defer_depth - 1)
            self._defer = None
        return False

    def _ours(self, ev) -> bool:
        disp = (ev.data or {}).get("dispatcher")
        mod = getattr(getattr(disp, "py_func", None), "__module__", "") or ""
        return mod.startswith(self.MODULE)

    def _start(self, ev) -> None:
        self.depth += 1
        if self.depth == 1 and self._ours(ev):
            if not self.announced:
                self.announced = True
                self.say("compiling the simulation engine (once after installing or updating escooter; about a "
                         "minute; Ctrl-C takes effect when it has finished)")
            if S.installed and _main_thread():
                S.defer_depth += 1
                if S.defer_depth == 1:
                    S.defer_reason = "the engine's compiling"
                self._defer = True

    def _end(self, ev) -> None:
        self.depth -= 1
        if self.depth == 0 and self._defer is not None:
            self._defer = None
            S.defer_depth = max(0, S.defer_depth - 1)
            check()
