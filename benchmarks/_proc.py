"""Memory of a process tree from /proc (Linux), shared by the benchmarks that print it."""

from __future__ import annotations

import os


def process_tree(pid: int) -> list[int]:
    """pid and all its descendants (their threads' children, recursively)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        try:
            for task in os.listdir(f"/proc/{p}/task"):
                with open(f"/proc/{p}/task/{task}/children") as fh:
                    todo += [int(c) for c in fh.read().split()]
        except OSError:
            pass
    return out


def proc_bytes(pid: int, file: str, field: str) -> int:
    """A "Field:  N kB" line of /proc/PID/FILE in bytes (0 if the process is gone)."""
    try:
        with open(f"/proc/{pid}/{file}") as fh:
            for line in fh:
                if line.startswith(field):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0
