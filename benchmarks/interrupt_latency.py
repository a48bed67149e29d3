"""How long Ctrl-C takes to stop ``escooter simulate``, phase by phase.

Runs a 40,000-run Monte Carlo study of the paper's scenario on two local workers (and,
with ``--dask``, on a local Dask cluster), sends SIGINT to the process group as a terminal
does when a line marking the phase appears on stderr, and prints the time from the signal
to the end of the process, with the exit code and whether a traceback was printed.

    python benchmarks/interrupt_latency.py [--repeat 3] [--dask]

The target (README): within about a second in every phase but the first compile of the
engine; exit code 130; no traceback.
"""

from __future__ import annotations

import argparse
import copy
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from importlib import resources
from pathlib import Path

import yaml


def imported(name):
    return lambda line: line.startswith("import time:") and line.split("|")[-1].strip() == name


PHASES = [
    ("imports", imported("numpy")),
    ("nominal run", lambda line: line.startswith("runs: 0 of")),
    ("pool start", imported("multiprocessing.forkserver")),
    ("runs", lambda line: line.startswith("runs: 4000 of")),
]


def once(scenario: Path, out: Path, test, extra: list[str]) -> tuple[float, int, bool]:
    cmd = [sys.executable, "-X", "importtime", "-m", "escooter_cli", "simulate", str(scenario), "--out", str(out),
           "--chunk-size", "200", *extra]
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    seen = threading.Event()
    lines: list[str] = []

    def read():
        for line in p.stderr:
            lines.append(line)
            if not seen.is_set() and test(line):
                seen.set()
        seen.set()

    t = threading.Thread(target=read, daemon=True)
    t.start()
    seen.wait()
    sent = time.perf_counter()
    try:
        os.killpg(p.pid, signal.SIGINT)
    except ProcessLookupError:
        pass
    code = p.wait()
    took = time.perf_counter() - sent
    t.join(10)
    return took, code, any("Traceback" in line for line in lines)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--dask", action="store_true", help="also with --executor dask")
    args = ap.parse_args()
    study = Path(str(resources.files("escooter_cli") / "studies" / "paper_montecarlo.yaml"))
    d = copy.deepcopy(yaml.safe_load(study.read_text()))
    d["uncertainty"].update({"runs": 40000, "reservoir": 0})
    runs = [("local", ["--workers", "2"])] + ([("dask", ["--executor", "dask", "--workers", "2"])] if args.dask else [])
    with tempfile.TemporaryDirectory() as tmp:
        scen = Path(tmp) / "long.yaml"
        scen.write_text(yaml.safe_dump(d))
        print(f"Ctrl-C to exit, {args.repeat} times each, 40,000 runs on 2 workers ({os.cpu_count()} CPUs)")
        for name, extra in runs:
            for phase, test in PHASES:
                if name == "dask" and phase == "pool start":
                    continue
                got = [once(scen, Path(tmp) / "o", test, extra) for _ in range(args.repeat)]
                times = sorted(g[0] for g in got)
                codes = sorted({g[1] for g in got})
                print(f"  {name:5s} {phase:12s} median {times[len(times) // 2]:.2f} s, max {times[-1]:.2f} s; "
                      f"exit {codes}; traceback: {'yes' if any(g[2] for g in got) else 'no'}")


if __name__ == "__main__":
    main()
