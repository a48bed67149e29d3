"""The memory estimate that guards a study against what the study really takes.

    python benchmarks/bench_memory.py            # the standard cases (a few minutes on 2 cores)
    python benchmarks/bench_memory.py --large    # adds 1,000,000 Monte Carlo runs and 10,000,000 steps

Each case runs ``escooter`` in a child process on one worker (so the whole study is in
that process), measures the child's peak resident memory (``wait4``'s ``ru_maxrss``) and
prints it next to :func:`escooter_cli.budget.estimate`. The estimate should lie above
the measured peak, by not much: a study is refused when its estimate exceeds the memory
available.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from importlib import resources
from pathlib import Path

import yaml

STUDIES = Path(str(resources.files("escooter_cli") / "studies"))


def study(name: str, **changes) -> dict:
    d = yaml.safe_load((STUDIES / f"{name}.yaml").read_text())
    for key, value in changes.items():
        node = d
        *parts, last = key.split(".")
        for p in parts:
            node = node.setdefault(p, {})
        node[last] = value
    return d


def cases(large: bool):
    short_mc = dict(duration=1.0, **{"analysis.settle_time": 0.5})
    out = [
        ("simulate paper, 30 s", study("paper"), []),
        ("simulate paper, 1,200 s", study("paper", duration=1200.0), []),
        ("simulate paper, 600 s, output every step", study("paper", duration=600.0,
                                                             **{"analysis.output_interval": 0.001}), []),
        ("Monte Carlo paper_montecarlo (1 s runs), 20,000 runs", study("paper_montecarlo", **short_mc),
         ["--runs", "20000"]),
        ("Monte Carlo paper_montecarlo (1 s runs), 200,000 runs", study("paper_montecarlo", **short_mc),
         ["--runs", "200000"]),
        ("sweep gains paper (1 s runs), 100 x 100", study("paper", duration=1.0, **{"analysis.settle_time": 0.5}),
         ["--kp", "100:800:100", "--kd", "10:200:100"]),
    ]
    if large:
        out += [
            ("Monte Carlo paper_montecarlo (1 s runs), 1,000,000 runs", study("paper_montecarlo", **short_mc),
             ["--runs", "1000000"]),
            ("simulate paper, 10,000 s (10,000,000 steps)", study("paper", duration=10000.0), []),
        ]
    return out


def measure(command: list[str]) -> tuple[int, float, int]:
    """(peak resident memory of the child [bytes], wall time [s], exit code)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
    if proc.returncode != 0:
        print(f"    failed ({proc.returncode}): {err.strip().splitlines()[-1] if err.strip() else ''}")
    return usage.ru_maxrss * 1024, time.perf_counter() - t0, proc.returncode


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--large", action="store_true", help="also the documented maxima (needs about 9 GiB)")
    args = ap.parse_args()
    from escooter_cli import budget
    from escooter_cli.scenario import scenario_from_dict
    from escooter_cli.uncertainty import with_runs_and_seed

    exe = [sys.executable, "-m", "escooter_cli.cli"]
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, {platform.system()}; python "
          f"{platform.python_version()}; available now: {budget._gib(budget.available_memory() or 0)}")
    print(f"{'case':<58} {'estimate':>10} {'measured':>10} {'est/meas':>8} {'wall':>8}")
    with tempfile.TemporaryDirectory() as tmp:
        for name, data, extra in cases(args.large):
            scen = Path(tmp) / "s.yaml"
            scen.write_text(yaml.safe_dump(data))
            sc = scenario_from_dict(data, base_dir=STUDIES)
            if extra[:1] == ["--kp"]:
                from escooter_cli.sweep import parse_spec

                points = parse_spec(extra[1], "--kp").size * parse_spec(extra[3], "--kd").size
                est = budget.estimate(sc, points=points, workers=1, sweep=True)
                cmd = exe + ["sweep", "gains", str(scen)] + extra
            else:
                runs = int(extra[1]) if extra[:1] == ["--runs"] else None
                est = budget.estimate(with_runs_and_seed(sc, runs, None) if runs else sc, workers=1)
                cmd = exe + ["simulate", str(scen)] + extra
            peak, wall, rc = measure(cmd + ["--workers", "1", "--out", str(Path(tmp) / "out"), "--force"])
            print(f"{name:<58} {budget._gib(est.total):>10} {budget._gib(peak):>10} {est.total / peak:>8.2f} "
                  f"{wall:>7.0f}s" + ("" if rc == 0 else "  (failed)"))


if __name__ == "__main__":
    main()
