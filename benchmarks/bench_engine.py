"""Throughput, accuracy, memory and scaling of the engine.

First, the kernel on one core for three cases, as runs x controllers per second:
the paper's case (below), a noisy sampled case (studies/noisy_roll.yaml: 200 Hz, roll
noise and bias, three controllers) and a hardware case (studies/momentum_wheel.yaml: a
momentum wheel with torque and speed limits, upright and leaning), each beside the
paper's case as a ratio. A shared host's speed drifts, so the cases run in interleaved
rounds and the figures are medians over the rounds. The kernels as they were before the
unified kernel (benchmarks/_legacy_engine.py) run in the same rounds, when present.

The paper's case: FL-PD with uncertain estimates (the PDFLU controller of
studies/paper_montecarlo.yaml), no sensor noise, 30 s at a 1 ms step. Prints

* runs per second of the engine with default settings (all cores), from the executor's
  wall time (median and range of three repeats), and of the whole study call;
* the same runs through a straightforward per-run ``scipy.integrate.solve_ivp`` loop
  (RK45, rtol 1e-8, atol 1e-10, the planner's input functions) and the ratio;
* the largest difference in measured max |theta| between the engine and a solve_ivp
  reference at rtol 1e-10, atol 1e-12;
* peak resident memory of all processes together (this one and its workers, sampled
  from /proc) at 10,000 and 100,000 runs;
* wall time at 1x, 2x, 4x the runs and 1x, 2x the duration.

Usage: python benchmarks/bench_engine.py [--quick] [--kernel-only | --auto-step]
(--quick: smaller counts; --kernel-only: the one-core kernel comparison alone;
--auto-step: time_step: auto against each study's shipped step, accuracy and speed)
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import threading
import time
from importlib import resources
from pathlib import Path

import numpy as np

from _proc import proc_bytes, process_tree
from escooter_cli import engine, load_scenario
from escooter_cli.chunks import batch_plan, make_tasks, run_chunk
from escooter_cli.executor import default_workers, make_executor
from escooter_cli.montecarlo import run_montecarlo, study_params
from escooter_cli.reference import solve_reference
from escooter_cli.simulation import build_params, prepare
from escooter_cli.uncertainty import make_design, with_runs_and_seed

try:
    sys.path.insert(0, str(Path(__file__).parent))
    import _legacy_engine as legacy
except ImportError:  # deleted once the comparison is no longer wanted
    legacy = None

REPEATS = 3  # throughput measurements
STUDIES = Path(str(resources.files("escooter_cli") / "studies"))

#: The one-core kernel cases: (label, study, controllers (None: all), target ratio to the paper case)
KERNEL_CASES = (
    ("paper (PDFLU)", "paper_montecarlo", ["PDFLU"], None),
    ("sampled noisy", "noisy_roll", None, 0.5),
    ("wheel + lean", "momentum_wheel", None, 0.3),
)


def case(duration: float = 30.0, reservoir: int = 0):
    """The paper's Monte Carlo case with the FL-PD controller only and no noise."""
    path = Path(str(resources.files("escooter_cli") / "studies" / "paper_montecarlo.yaml"))
    sc = load_scenario(path)
    ctrl = sc.controller("PDFLU")
    assert not ctrl.measurement.has_noise()
    unc = sc.uncertainty.model_copy(update={"reservoir": reservoir})
    return sc.model_copy(update={"controllers": [ctrl], "uncertainty": unc, "duration": duration})


class MemorySampler:
    """Peak of the summed resident memory of this process and all its descendants.

    ``peak`` sums RSS (pages shared between the fork server and its workers count once
    per process); ``peak_pss`` sums PSS (shared pages divided among their sharers), which
    is what the machine actually holds.
    """

    def __init__(self, interval: float = 0.05):
        self.interval = interval
        self.peak = 0
        self.peak_pss = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        while not self._stop.is_set():
            tree = process_tree(os.getpid())
            self.peak = max(self.peak, sum(proc_bytes(p, "status", "VmRSS:") for p in tree))
            self.peak_pss = max(self.peak_pss, sum(proc_bytes(p, "smaps_rollup", "Pss:") for p in tree))
            time.sleep(self.interval)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()


def kernel_case(stem: str, controllers, runs: int):
    """(tasks for the unified kernel, tasks for the legacy kernels, number of controllers) of
    a Monte Carlo of ``runs`` runs of a shipped study, chunked as one worker would chunk it."""
    sc = load_scenario(STUDIES / f"{stem}.yaml")
    if controllers:
        sc = sc.model_copy(update={"controllers": [sc.controller(c) for c in controllers]})
    prep = prepare(with_runs_and_seed(sc, runs, None))
    design = make_design(prep.scenario)
    params = study_params(prep.scenario, design, prep.planner.path_mode)
    plan = batch_plan(prep.grid, params, design.seed, prep.grid.n_steps)
    none = np.zeros(0, np.int64)
    tasks = make_tasks(plan, params, none)
    old_tasks = []
    if legacy is not None:
        # today's chunking: noise memory capped a chunk at 64 MiB of samples
        per_run = int(sum(n * engine.N_NOISE * 8 for n, noisy in zip(plan.n_updates, plan.noisy) if noisy))
        size = tasks[0].params.shape[1]
        if per_run:
            size = max(1, min(size, (64 * 2**20) // per_run))
        old_tasks = make_tasks(plan, params, none, size)
    return tasks, old_tasks, len(prep.scenario.controllers)


def legacy_chunk(task) -> None:
    """What chunks.run_chunk did with the legacy kernels: each noisy controller's samples
    drawn whole, then one kernel call per controller."""
    plan = task.plan
    n_ctrl, n, _ = task.params.shape
    run_ids = np.arange(task.start, task.start + n)
    grid = legacy.InputGrid(plan.grid.h, plan.grid.n_steps, plan.grid.v, plan.grid.v_dot, plan.grid.x, plan.grid.y)
    for j in range(n_ctrl):
        rows = np.zeros((n, legacy.N_PARAMS))
        for name, col in legacy.P.items():
            rows[:, col] = task.params[j][:, engine.P[name]]
        noise = None
        if plan.noisy[j]:
            noise = np.empty((n, int(plan.n_updates[j]), legacy.N_NOISE))
            for i in range(n):
                noise[i] = plan.stream(int(run_ids[i]), j).standard_normal(noise.shape[1:])
        legacy.run_batch(grid, rows, None, plan.record_every, noise)


def kernel_comparison(runs: int, rounds: int) -> None:
    """Runs x controllers per second on one core, interleaved rounds, medians."""
    cases = [(label, *kernel_case(stem, ctrls, runs), target) for label, stem, ctrls, target in KERNEL_CASES]
    for label, tasks, old_tasks, n_ctrl, target in cases:  # compile or load every kernel first
        run_chunk(make_tasks(tasks[0].plan, tasks[0].params[:, :16], np.zeros(0, np.int64))[0])
        if old_tasks:
            legacy_chunk(make_tasks(old_tasks[0].plan, old_tasks[0].params[:, :16], np.zeros(0, np.int64))[0])
    rates = {(label, kind): [] for label, *_ in cases for kind in ("unified", "legacy")}
    for _ in range(rounds):
        for label, tasks, old_tasks, n_ctrl, target in cases:
            for kind, todo, fn in (("unified", tasks, run_chunk), ("legacy", old_tasks, legacy_chunk)):
                if not todo:
                    continue
                t0 = time.perf_counter()
                for t in todo:
                    fn(t)
                rates[(label, kind)].append(runs * n_ctrl / (time.perf_counter() - t0))
    med = {k: float(np.median(v)) if v else math.nan for k, v in rates.items()}
    paper = cases[0][0]
    # per round: each case against the paper case of the same round
    ratio = {k: float(np.median(np.array(v) / np.array(rates[(paper, "unified")]))) if v else math.nan
             for k, v in rates.items()}
    print(f"\n[kernel] runs x controllers per second on one core, {runs} runs per case, median of {rounds} "
          f"interleaved rounds (ratios: to the unified kernel's paper case in the same round)")
    print(f"  {'case':<16}{'unified':>10}{'ratio':>8}{'target':>9}{'legacy':>10}{'ratio':>8}{'unified/legacy':>16}")
    for label, tasks, old_tasks, n_ctrl, target in cases:
        u, o = med[(label, "unified")], med[(label, "legacy")]
        tgt = f">= {target:g}" if target is not None else ""
        print(f"  {label:<16}{u:>10,.0f}{ratio[(label, 'unified')]:>8.2f}{tgt:>9}{o:>10,.0f}"
              f"{ratio[(label, 'legacy')]:>8.2f}{u / o:>16.2f}")
    if legacy is not None:
        print(f"  the paper case, unified / legacy kernel: {med[(paper, 'unified')] / med[(paper, 'legacy')]:.3f} "
              f"(target >= 0.95)")


AUTO_STEP_STUDIES = ("paper", "paper_montecarlo", "steady_circle", "noisy_roll")


def auto_step_comparison(runs: int) -> None:
    """time_step: auto against the shipped step, per study: the chosen step, the largest
    deviation of max |theta|, max |theta_dot| and the bounds from the converged reference at
    each step, and the speed of a one-core Monte Carlo batch at each step."""
    from escooter_cli import autostep

    print(f"\n[auto step] time_step: auto against the shipped step (tolerance 1e-6; deviation: largest over "
          f"max |theta|, max |theta_dot| and every bound of every controller's nominal run, from the reference; "
          f"runs/s: {runs} runs of the study's controllers on one core)")
    print(f"  {'study':<18}{'shipped':>9}{'auto':>10}{'dev shipped':>13}{'dev auto':>11}{'runs/s shipped':>16}"
          f"{'runs/s auto':>13}{'speed-up':>10}")
    for stem in AUTO_STEP_STUDIES:
        sc = load_scenario(STUDIES / f"{stem}.yaml")
        shipped = float(sc.time_step)
        nominal = sc.model_copy(update={"time_step": "auto", "uncertainty": None})
        choice = autostep.choose_step(nominal)
        ref = autostep._quantities(nominal, choice.reference_step, choice.lattice)[0]
        dev = {}
        for label, h in (("shipped", shipped), ("auto", choice.time_step)):
            q = autostep._quantities(nominal, h, choice.lattice)  # the same window start at both steps
            dev[label] = float(np.max(autostep._deviation(q[0], ref))) if q is not None else math.nan
        rate = {}
        for label, h in (("shipped", shipped), ("auto", choice.time_step)):
            tasks, n_ctrl = _tasks_at(sc, h, runs)
            run_chunk(make_tasks(tasks[0].plan, tasks[0].params[:, :16], np.zeros(0, np.int64))[0])  # compile
            t0 = time.perf_counter()
            for t in tasks:
                run_chunk(t)
            rate[label] = runs * n_ctrl / (time.perf_counter() - t0)
        print(f"  {stem:<18}{shipped * 1e3:>7.4g}ms{choice.time_step * 1e3:>8.4g}ms{dev['shipped']:>13.2e}"
              f"{dev['auto']:>11.2e}{rate['shipped']:>16,.0f}{rate['auto']:>13,.0f}{rate['auto'] / rate['shipped']:>9.2f}x")


def _tasks_at(sc, h: float, runs: int):
    """The chunks of a Monte Carlo of ``runs`` runs of a study at step h (a noise-free copy
    of it when it has no uncertainty section: runs of the nominal)."""
    sc = sc.model_copy(update={"time_step": h})
    if sc.uncertainty is None:
        prep = prepare(sc)
        params = np.repeat(prep.params[:, None, :], runs, axis=1)
        plan = batch_plan(prep.grid, params, 0, prep.grid.n_steps)
        return make_tasks(plan, params, np.zeros(0, np.int64)), len(sc.controllers)
    prep = prepare(with_runs_and_seed(sc, runs, None))
    design = make_design(prep.scenario)
    params = study_params(prep.scenario, design, prep.planner.path_mode)
    plan = batch_plan(prep.grid, params, design.seed, prep.grid.n_steps)
    return make_tasks(plan, params, np.zeros(0, np.int64)), len(prep.scenario.controllers)


def study(sc, runs: int, executor):
    t0 = time.perf_counter()
    mc = run_montecarlo(sc, runs=runs, executor=executor)
    return mc, time.perf_counter() - t0


def engine_rate(sc, runs: int, executor) -> tuple[float, float]:
    """(runs/s from the executor's wall time, runs/s of the whole call)."""
    timings = {}
    orig_map = executor.map

    def timed_map(fn, tasks, on_done=None):
        t0 = time.perf_counter()
        out = orig_map(fn, tasks, on_done)
        timings["map"] = time.perf_counter() - t0
        return out

    executor.map = timed_map
    try:
        mc, wall = study(sc, runs, executor)
    finally:
        executor.map = orig_map
    return runs / timings["map"], runs / wall


def reference_runs(sc, n: int, rtol: float, atol: float, seed: int = 1):
    """Measured max |theta| after the settle time for n sampled runs, by solve_ivp."""
    from escooter_cli.uncertainty import make_design

    prep = prepare(sc)
    design = make_design(sc, runs=sc.uncertainty.runs)
    values, factors = design.per_controller(sc.controllers[0].name)
    rows = build_params(prep.scenario, prep.scenario.controllers[0], prep.planner.path_mode, design.runs,
                        values, factors, sc.uncertainty.estimates)
    idx = np.random.default_rng(seed).choice(design.runs, size=n, replace=False)
    t = np.arange(prep.grid.n_steps + 1) * prep.grid.h
    out, walls = {}, []
    for i in idx:
        t0 = time.perf_counter()
        sol = solve_reference(prep.planner, rows[i], sc.duration, rtol=rtol, atol=atol)
        walls.append(time.perf_counter() - t0)
        settle = rows[i][prep_index("settle_time")]
        th = sol.sol(t[t >= settle - 1e-12])[0]
        out[int(i)] = float(np.max(np.abs(th)))
    return out, float(np.mean(walls))


def prep_index(name):
    from escooter_cli.engine import P

    return P[name]


def cpu_model() -> str:
    """The processor's model name (Linux), else what platform knows."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown processor"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="smaller run counts (a smoke test of the script)")
    ap.add_argument("--kernel-only", action="store_true", help="the one-core kernel comparison alone")
    ap.add_argument("--auto-step", action="store_true", help="the time_step: auto comparison alone")
    args = ap.parse_args()
    base_runs = 2000 if args.quick else 10000
    workers = default_workers()
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs ({workers} usable), {cpu_model()}, "
          f"{platform.system()}")
    import numba

    print(f"python {platform.python_version()}, numpy {np.__version__}, numba {numba.__version__}")
    if args.auto_step:
        auto_step_comparison(256 if args.quick else 1024)
        return
    kernel_comparison(256 if args.quick else 2048, 3 if args.quick else 7)
    if args.kernel_only:
        return
    sc = case()
    executor = make_executor(None)
    print(f"case: {sc.controllers[0].name} (FL-PD, uncertain estimates, no noise), {sc.duration:g} s at "
          f"{sc.time_step * 1e3:g} ms, executor {executor.name} with {executor.workers} worker(s)")

    study(sc, 2 * 16 * workers, executor)  # warm-up: compile caches, worker start
    # a shared virtual machine's speed drifts by several per cent: repeat, report median and range
    rates = np.array([engine_rate(sc, base_runs, executor) for _ in range(REPEATS)])
    rate_map, rate_all = np.median(rates, axis=0)
    print(f"\n[throughput] {base_runs} runs, median of {REPEATS}: {rate_map:,.0f} runs/s in the engine (executor wall "
          f"time; range {rates[:, 0].min():,.0f}-{rates[:, 0].max():,.0f}), {rate_all:,.0f} runs/s for the whole "
          f"study call (design, nominal run, tables)")

    n_ref = 2 if args.quick else 3
    _, wall_fast = reference_runs(sc, n_ref, rtol=1e-8, atol=1e-10)
    ivp_rate = 1.0 / wall_fast
    print(f"[solve_ivp] per-run RK45 loop (rtol 1e-8, atol 1e-10), {n_ref} runs: {ivp_rate:.3f} runs/s; "
          f"engine / solve_ivp = {rate_map / ivp_rate:,.0f}x")

    n_acc = 3 if args.quick else 5
    ref, _ = reference_runs(sc, n_acc, rtol=1e-10, atol=1e-12, seed=2)
    mc = run_montecarlo(sc, runs=sc.uncertainty.runs, executor=executor)
    eng = mc.runs.set_index("run")["theta_max_rad"]
    diffs = [abs(eng.loc[i] - v) for i, v in ref.items()]
    print(f"[accuracy] max |theta| after the settle time, engine vs solve_ivp (rtol 1e-10, atol 1e-12), "
          f"{n_acc} runs: largest difference {max(diffs):.2e} rad")

    executor.close()
    for runs in ((base_runs, 10 * base_runs)):
        fresh = make_executor(None)
        with MemorySampler() as mem:
            study(sc, runs, fresh)
            fresh.close()
        print(f"[memory] {runs:,} runs: peak resident memory of all processes {mem.peak_pss / 2**20:,.0f} MiB "
              f"(sum of PSS; sum of RSS, counting shared pages once per process: {mem.peak / 2**20:,.0f} MiB)")
    executor = make_executor(None)
    study(sc, 2 * 16 * workers, executor)  # warm-up of the new pool, so x1 is not charged for it

    print("[scaling] wall time of the study call")
    for factor in (1, 2, 4):
        _, wall = study(sc, factor * base_runs // 2, executor)
        print(f"  runs x{factor} ({factor * base_runs // 2:,} runs, 30 s): {wall:.2f} s")
    for dur in (30.0, 60.0):
        _, wall = study(case(dur), base_runs // 2, executor)
        print(f"  duration {dur:g} s ({base_runs // 2:,} runs): {wall:.2f} s")
    executor.close()


if __name__ == "__main__":
    main()
