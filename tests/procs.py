"""The ``escooter`` command in a subprocess, with its output read line by line.

Tests wait for lines the program prints (never for a fixed time) before they act.
"""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path


def escooter_command() -> list[str]:
    """The installed ``escooter`` script beside this interpreter (what a user runs), else
    ``python -m escooter_cli``."""
    script = Path(sys.executable).with_name("escooter")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "escooter_cli"]


def alive(pid: int) -> bool:
    """Whether a process runs (a zombie waiting for its parent to reap it counts as gone)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


class Proc:
    """A running command: ``wait_for`` a line on stderr, ``interrupt`` it like a terminal's Ctrl-C."""

    def __init__(self, *args, python_flags: tuple[str, ...] = (), env: dict | None = None, cwd=None):
        cmd = escooter_command()
        if python_flags:
            cmd = [sys.executable, *python_flags, "-m", "escooter_cli"]
        self.proc = subprocess.Popen([*cmd, *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, start_new_session=True, cwd=cwd,
                                     env={**os.environ, **(env or {})})
        self.err: list[str] = []
        self.out: list[str] = []
        self._lines: queue.Queue = queue.Queue()
        self._readers = [threading.Thread(target=self._read, args=(self.proc.stderr, self.err, True), daemon=True),
                         threading.Thread(target=self._read, args=(self.proc.stdout, self.out, False), daemon=True)]
        for t in self._readers:
            t.start()

    def _read(self, stream, store, tell):
        for line in stream:
            store.append(line)
            if tell:
                self._lines.put(line)
        if tell:
            self._lines.put(None)

    def wait_for(self, predicate, timeout: float = 600.0) -> str:
        """The first stderr line for which predicate(line) holds (a str: contained in it).

        ``timeout`` only bounds a broken run; nothing depends on how fast the line comes.
        """
        test = (lambda line: predicate in line) if isinstance(predicate, str) else predicate
        deadline = time.monotonic() + timeout
        while True:
            try:
                line = self._lines.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                self.kill()
                raise AssertionError(f"no line matching {predicate!r} on stderr:\n{''.join(self.err)}") from None
            if line is None:
                raise AssertionError(f"the command ended without a line matching {predicate!r}:\n{''.join(self.err)}")
            if test(line):
                return line

    def interrupt(self) -> None:
        """What a terminal's Ctrl-C does: SIGINT to the whole process group."""
        os.killpg(self.proc.pid, signal.SIGINT)

    def finish(self, timeout: float = 600.0) -> tuple[int, str, str]:
        try:
            code = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            raise
        for t in self._readers:
            t.join(timeout=10)
        return code, "".join(self.out), "".join(self.err)

    def kill(self) -> None:
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def run(*args, timeout: float = 600.0, **kw) -> tuple[int, str, str]:
    p = Proc(*args, **kw)
    return p.finish(timeout)


def dead_pid() -> int:
    """The pid of a process that has ended (for names of temporaries a killed run left)."""
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid
