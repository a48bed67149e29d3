"""Memory and time of a whole Monte Carlo command, streamed to Parquet or held in memory.

The case: ``escooter simulate studies/paper_montecarlo.yaml`` (the paper's Monte Carlo: two
controllers, 30 s at a 1 ms step, Latin hypercube), run as a user runs it, in a process of
its own. Prints for each run count

* the wall time of the whole command (from start to exit: loading, the runs, the tables,
  the figures, the output written);
* its CPU time: user and system seconds of the command and every process it started,
  sampled from /proc/PID/stat (on a shared host the wall time grows with the other
  programs' load, the CPU time much less);
* its engine time: the CPU seconds the engine spent integrating the chunks in the worker
  processes, divided by the workers (what the runs alone would take with every core
  busy), and for runs held in memory the executor's wall time of the same runs; the
  ratios whole / engine in wall time and in CPU time (CPU of the command / CPU of the
  engine);
* the peak memory of the command: the PSS (shared pages divided among their sharers)
  summed over the command and all its descendant processes, sampled from
  /proc/PID/smaps_rollup every 0.05 s (a pass over the dataset of 100,000 runs lasts a
  fraction of a second; sampled every 0.1 s, its peak was missed one time in two);
* the size of the per-run output (runs.csv or the runs/ dataset).

The times and the memory come from two runs of the same command: reading smaps_rollup
costs the kernel about 2 ms a process, so sampling the PSS of five processes 20 times a
second takes a sixth of a core from a command that has every core busy (measured: the
10,000-run command took 14.1 s under the memory sampler, 12.1-12.9 s without it). The
timed run reads only /proc/PID/stat (the CPU ticks), every 0.1 s. ``--no-memory`` skips
the memory runs.

Usage::

    python benchmarks/bench_stream.py                   # 1e4 (CSV and Parquet) and 1e5 runs
    python benchmarks/bench_stream.py --runs 1000000    # one run count, streamed
    python benchmarks/bench_stream.py --duration 3 --runs 1000000   # a shorter run, same count
    python benchmarks/bench_stream.py --runs 1000000 --no-memory    # the times only (one run, not two)
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from importlib import resources
from pathlib import Path

from _proc import proc_bytes, process_tree

STUDY = Path(str(resources.files("escooter_cli") / "studies" / "paper_montecarlo.yaml"))


def _cpu_ticks(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return int(fields[11]) + int(fields[12])   # utime, stime (fields 14 and 15 of stat)


def command(runs: int, workers: int, fmt: str | None, duration: float | None, out: Path,
            memory: bool = False) -> dict:
    """Run the command in a process of its own; its wall time, CPU time, manifest and (with
    ``memory``, sampled every 0.05 s) peak PSS."""
    study = STUDY
    if duration is not None:
        import yaml

        data = yaml.safe_load(STUDY.read_text())
        data["duration"] = float(duration)
        study = out.parent / f"paper_montecarlo_{duration:g}s.yaml"
        study.write_text(yaml.safe_dump(data))
    cmd = [sys.executable, "-m", "escooter_cli", "simulate", str(study), "--runs", str(runs), "--workers",
           str(workers), "-o", str(out), "--force"] + (["--format", fmt] if fmt else [])
    peak = [0]
    ticks: dict[int, int] = {}   # pid -> user + system clock ticks, as last seen
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    stop = threading.Event()

    def sample():
        while not stop.is_set():
            tree = process_tree(proc.pid)
            if memory:
                peak[0] = max(peak[0], sum(proc_bytes(p, "smaps_rollup", "Pss:") for p in tree))
            for p in tree:
                t = _cpu_ticks(p)
                if t is not None:
                    ticks[p] = max(ticks.get(p, 0), t)
            stop.wait(0.05 if memory else 0.1)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    _, err = proc.communicate()
    wall = time.perf_counter() - t0
    # every process of the tree as last sampled (the workers are not children of the
    # command, so getrusage of the children would miss them)
    cpu = sum(ticks.values()) / os.sysconf("SC_CLK_TCK")
    stop.set()
    th.join()
    if proc.returncode != 0:
        raise SystemExit(f"the command failed ({proc.returncode}):\n{err}")
    manifest = json.loads((out / "manifest.json").read_text())
    size = sum(f.stat().st_size for f in ([out / "runs.csv"] if (out / "runs.csv").exists()
                                          else list((out / "runs").glob("*.parquet"))))
    return {"wall": wall, "cpu": cpu, "pss": peak[0], "manifest": manifest, "bytes": size}


def engine_wall(runs: int, workers: int, duration: float | None) -> float:
    """The executor's wall time of the runs held in memory (no rows streamed)."""
    from escooter_cli import load_scenario
    from escooter_cli.executor import make_executor
    from escooter_cli.montecarlo import run_montecarlo

    sc = load_scenario(STUDY)
    if duration is not None:
        sc = sc.model_copy(update={"duration": float(duration)})
    ex = make_executor(workers)
    timings = {}
    orig = ex.map

    def timed(fn, tasks, on_done=None):
        t0 = time.perf_counter()
        out = orig(fn, tasks, on_done)
        timings["map"] = time.perf_counter() - t0
        return out

    ex.map = timed
    try:
        run_montecarlo(sc, runs=runs, executor=ex)
    finally:
        ex.close()
    return timings["map"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, action="append", help="run counts (repeatable; default 1e4 and 1e5)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--duration", type=float, default=None, help="shorten the runs to this duration [s]")
    ap.add_argument("--no-memory-reference", action="store_true",
                    help="skip the in-memory engine-time reference (it holds every row)")
    ap.add_argument("--no-memory", action="store_true",
                    help="skip the runs that measure the peak memory (the times come from runs of their own)")
    args = ap.parse_args(argv)
    counts = args.runs or [10_000, 100_000]
    print(f"case: {STUDY.name}{'' if args.duration is None else f' at duration {args.duration:g} s'}, "
          f"{args.workers} workers, {os.cpu_count()} cores")
    head = (f"{'runs':>9} {'format':>8} {'whole [s]':>10} {'engine [s]':>11} {'ratio':>6} {'engine ref [s]':>15} "
            f"{'CPU [s]':>9} {'CPU ratio':>10} {'peak PSS [MiB]':>15} {'output [MB]':>12}")
    print(head)
    with tempfile.TemporaryDirectory() as tmp:
        for n in counts:
            fmts = ["csv", "parquet"] if n <= 10_000 else ["parquet"]
            ref = None
            if n <= 10_000 and not args.no_memory_reference:
                ref = engine_wall(n, args.workers, args.duration)
            for fmt in fmts:
                r = command(n, args.workers, fmt, args.duration, Path(tmp) / f"out_{n}_{fmt}")
                r["pss"] = float("nan") if args.no_memory else command(
                    n, args.workers, fmt, args.duration, Path(tmp) / f"out_{n}_{fmt}", memory=True)["pss"]
                cpu = r["manifest"].get("engine_cpu_s")
                eng = cpu / args.workers if cpu else None
                base = eng if eng else ref
                ratio = f"{r['wall'] / base:6.2f}" if base else "     -"
                cpu_ratio = f"{r['cpu'] / cpu:10.2f}" if cpu else "         -"
                print(f"{n:>9} {fmt:>8} {r['wall']:>10.1f} {eng if eng else float('nan'):>11.1f} {ratio} "
                      f"{ref if ref else float('nan'):>15.1f} {r['cpu']:>9.1f} {cpu_ratio} {r['pss'] / 2**20:>15.0f} "
                      f"{r['bytes'] / 1e6:>12.1f}", flush=True)
    print("engine: CPU seconds of the engine in the chunks / workers (streamed runs); engine ref: the executor's "
          "wall time of the same runs held in memory; ratio: whole / engine (engine ref where there is no engine "
          "figure); whole, engine and CPU from one run, peak PSS from a second run under the memory sampler")
    return 0


if __name__ == "__main__":
    sys.exit(main())
