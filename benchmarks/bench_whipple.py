"""Speed of the karnopp and whipple plants against the paper's one-body plant.

    python benchmarks/bench_whipple.py [--runs 200] [--duration 10] [--engine-runs 256] [--rounds 3]

First, the batched engine on one core (the unit of issue 15: runs x controllers per
second): a Monte Carlo of the paper's case (the PDFLU controller of
studies/paper_montecarlo.yaml, 30 s at 1 ms) on the paper plant, on the karnopp plant and
on a scooter-sized whipple plant (SCOOTER_WHIPPLE), in interleaved rounds, medians and
the ratios to the paper plant of the same round (targets: karnopp >= 0.9, whipple >= 0.1).

Then the equations alone:
Both plants are compiled with numba and integrated by the same scalar RK4 loop (PD roll
torque, a sinusoidal handlebar angle and speed, 1 ms steps), so the ratio of their stage
rates is the ratio of the equations' costs; the engine's batched kernel, which vectorises
the paper plant across runs, is not what is timed here. Also printed: the operation counts
of the generated functions (static: arithmetic operators in their source) and the time of
one evaluation of each part.
"""

from __future__ import annotations

import argparse
import inspect
import math
import platform
import re
import time

import numba
import numpy as np

from escooter_cli import engine, model  # noqa: F401  (engine: compiles model.fma as one fused multiply-add)
from escooter_cli.plants import whipple, whipple_generated
from escooter_cli.plants.params import WhipplePlant, parameter_vector

JIT = numba.njit(nogil=True, error_model="numpy")


def op_counts():
    out = {}
    for name in ("pitch_residual", "constraint_terms", "dynamics_terms"):
        src = inspect.getsource(getattr(whipple_generated, name))
        body = src.split('"""', 2)[2]
        out[name] = (len(re.findall(r"[-+*/]", body)), body.count("math.sqrt"))
    return out


def build_loops():
    W = whipple.build(JIT)
    roll = W.roll_dynamics
    cent, racc, yaw = JIT(model.centrifugal_torque), JIT(model.roll_acceleration), JIT(model.yaw_rates)

    @JIT
    def inputs(t):
        # handlebar 0.1 sin(0.5 t) [rad] and its rates; speed 4 + sin(0.3 t) [m/s]
        return (0.1 * math.sin(0.5 * t), 0.05 * math.cos(0.5 * t), -0.025 * math.sin(0.5 * t),
                4.0 + math.sin(0.3 * t), 0.3 * math.cos(0.3 * t))

    @JIT
    def whipple_run(p, theta0, n, h, kp, kd):
        th, om, pitch, peak = theta0, 0.0, 0.0, 0.0
        for k in range(n):
            t = k * h
            d0, dd0, ddd0, v0, vd0 = inputs(t)
            a1, _, _, pitch = roll(th, om, d0, dd0, ddd0, v0, vd0, -kp * th - kd * om, pitch, p)
            d1, dd1, ddd1, v1, vd1 = inputs(t + 0.5 * h)
            th2, om2 = th + 0.5 * h * om, om + 0.5 * h * a1
            a2, _, _, pitch = roll(th2, om2, d1, dd1, ddd1, v1, vd1, -kp * th2 - kd * om2, pitch, p)
            th3, om3 = th + 0.5 * h * om2, om + 0.5 * h * a2
            a3, _, _, pitch = roll(th3, om3, d1, dd1, ddd1, v1, vd1, -kp * th3 - kd * om3, pitch, p)
            d2, dd2, ddd2, v2, vd2 = inputs(t + h)
            th4, om4 = th + h * om3, om + h * a3
            a4, _, _, pitch = roll(th4, om4, d2, dd2, ddd2, v2, vd2, -kp * th4 - kd * om4, pitch, p)
            th += h / 6.0 * (om + 2.0 * om2 + 2.0 * om3 + om4)
            om += h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
            peak = max(peak, abs(th))
        return peak

    @JIT
    def paper_stage(th, om, d, dd, v, vd, tau, m, hh, r, wb, M, G):
        td = math.tan(d)
        psid, psidd = yaw(v, vd, td / wb, dd * (1.0 + td * td) / wb)
        c = cent(m, hh, r, psid, psidd, v, math.sin(th), 1.0)
        return racc(math.cos(th), math.sin(th), tau, M, c, G)

    @JIT
    def paper_run(theta0, n, h, kp, kd, m, hh, r, wb, M, G):
        th, om, peak = theta0, 0.0, 0.0
        for k in range(n):
            t = k * h
            d0, dd0, _, v0, vd0 = inputs(t)
            a1 = paper_stage(th, om, d0, dd0, v0, vd0, -kp * th - kd * om, m, hh, r, wb, M, G)
            d1, dd1, _, v1, vd1 = inputs(t + 0.5 * h)
            th2, om2 = th + 0.5 * h * om, om + 0.5 * h * a1
            a2 = paper_stage(th2, om2, d1, dd1, v1, vd1, -kp * th2 - kd * om2, m, hh, r, wb, M, G)
            th3, om3 = th + 0.5 * h * om2, om + 0.5 * h * a2
            a3 = paper_stage(th3, om3, d1, dd1, v1, vd1, -kp * th3 - kd * om3, m, hh, r, wb, M, G)
            d2, dd2, _, v2, vd2 = inputs(t + h)
            th4, om4 = th + h * om3, om + h * a3
            a4 = paper_stage(th4, om4, d2, dd2, v2, vd2, -kp * th4 - kd * om4, m, hh, r, wb, M, G)
            th += h / 6.0 * (om + 2.0 * om2 + 2.0 * om3 + om4)
            om += h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
            peak = max(peak, abs(th))
        return peak

    return W, whipple_run, paper_run


#: A whipple plant the size of the paper's scooter (14 kg, COM 0.34 m high and 0.63 m
#: ahead of the rear contact, wheelbase 0.84 m), with small wheels and a light stem, so
#: that the paper's gains balance it.
SCOOTER_WHIPPLE = {
    "type": "whipple", "wheelbase": 0.84, "trail": 0.04, "steer_axis_tilt_deg": 15.0,
    "rear_wheel": {"radius": 0.1, "mass": 1.0, "inertia_xx": 0.0025, "inertia_yy": 0.005},
    "front_wheel": {"radius": 0.1, "mass": 1.0, "inertia_xx": 0.0025, "inertia_yy": 0.005},
    "rear_frame": {"mass": 10.0, "com_x": 0.6, "com_z": -0.3,
                   "inertia": {"xx": 0.4, "yy": 0.9, "zz": 0.6, "xz": 0.05}},
    "front_assembly": {"mass": 2.0, "com_x": 0.8, "com_z": -0.6,
                       "inertia": {"xx": 0.08, "yy": 0.08, "zz": 0.01, "xz": 0.0}},
}

#: The engine cases: (label, the scenario's plant section, target ratio to the paper plant)
ENGINE_CASES = (
    ("paper", {"type": "paper"}, None),
    ("karnopp", {"type": "karnopp", "pitch_inertia": 0.9, "yaw_inertia": 0.5}, 0.9),
    ("whipple", SCOOTER_WHIPPLE, 0.1),
)


def engine_tasks(plant: dict, runs: int):
    """The tasks of a Monte Carlo of ``runs`` runs of the paper's case on ``plant``, chunked
    as one worker would chunk them."""
    from importlib import resources
    from pathlib import Path

    import yaml

    from escooter_cli import scenario_from_dict
    from escooter_cli.chunks import batch_plan, make_tasks
    from escooter_cli.montecarlo import study_params
    from escooter_cli.simulation import prepare
    from escooter_cli.uncertainty import make_design, with_runs_and_seed

    studies = Path(str(resources.files("escooter_cli") / "studies"))
    data = yaml.safe_load((studies / "paper_montecarlo.yaml").read_text(encoding="utf-8"))
    data["controllers"] = [c for c in data["controllers"] if c["name"] == "PDFLU"]
    data["plant"] = plant
    sc = scenario_from_dict(data, base_dir=studies)
    prep = prepare(with_runs_and_seed(sc, runs, None))
    design = make_design(prep.scenario)
    params = study_params(prep.scenario, design, prep.planner.path_mode)
    plan = batch_plan(prep.grid, params, design.seed, prep.grid.n_steps)
    return make_tasks(plan, params, np.zeros(0, np.int64))


def engine_comparison(runs: int, rounds: int) -> dict[str, float]:
    """Runs per second of each plant on one core (median of interleaved rounds), and the
    median per-round ratio to the paper plant; prints the table, returns the ratios."""
    from escooter_cli.chunks import make_tasks, run_chunk
    from escooter_cli.plants import PLANTS

    cases = [(label, engine_tasks(plant, runs), target) for label, plant, target in ENGINE_CASES
             if plant["type"] in PLANTS]
    t0 = time.perf_counter()
    for _, tasks, _ in cases:  # compile or load every kernel first
        run_chunk(make_tasks(tasks[0].plan, tasks[0].params[:, :16], np.zeros(0, np.int64))[0])
    print(f"[engine] kernels compiled or loaded in {time.perf_counter() - t0:.1f} s")
    rates = {label: [] for label, _, _ in cases}
    falls = {}
    for _ in range(rounds):
        for label, tasks, _ in cases:
            t0 = time.perf_counter()
            out = [run_chunk(t) for t in tasks]
            rates[label].append(runs / (time.perf_counter() - t0))
            falls[label] = out
    paper = np.array(rates["paper"])
    print(f"[engine] runs per second on one core, {runs} runs of the paper's Monte Carlo case (PDFLU, 30 s at "
          f"1 ms), median of {rounds} interleaved rounds; ratio to the paper plant in the same round")
    from escooter_cli import engine
    if runs < engine.PAD_MIN:
        print(f"  (below {engine.PAD_MIN} runs the paper and karnopp plants' batches are padded to {engine.PAD_MIN} "
              f"runs for their vectorised loop and the whipple plant's are not: the ratios flatter the whipple plant; "
              f"use --engine-runs {engine.PAD_MIN} or more)")
    print(f"  {'plant':<10}{'runs/s':>10}{'ratio':>8}{'target':>10}")
    ratios = {}
    for label, _, target in cases:
        ratios[label] = float(np.median(np.array(rates[label]) / paper))
        tgt = f">= {target:g}" if target is not None else ""
        print(f"  {label:<10}{np.median(rates[label]):>10,.0f}{ratios[label]:>8.3f}{tgt:>10}")
    return ratios


def best_of(fn, repeat=3):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=100, help="runs per timing")
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run")
    ap.add_argument("--engine-runs", type=int, default=256, help="runs per plant of the engine comparison")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds of the engine comparison")
    ap.add_argument("--engine-only", action="store_true", help="the engine comparison alone")
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, {platform.processor() or platform.platform()}; numba {numba.__version__}")
    engine_comparison(args.engine_runs, args.rounds)
    if args.engine_only:
        return
    for name, (ops, sq) in op_counts().items():
        print(f"[ops] {name}: {ops} arithmetic operators, {sq} square root(s)")

    p = parameter_vector(WhipplePlant(type="whipple"), 9.81)
    t0 = time.perf_counter()
    W, whipple_run, paper_run = build_loops()
    h, n = 0.001, int(round(args.duration / 0.001))
    kp, kd = 2000.0, 300.0          # stabilises the benchmark bicycle's roll (M11 = 80.8 kg m^2)
    m, hh, r, wb = 14.0, 0.34, 0.63, 0.84
    M, G = model.total_roll_inertia(0.54, m, hh), model.gravity_torque(m, hh, 9.81)
    whipple_run(p, 0.01, 10, h, kp, kd)
    paper_run(0.01, 10, h, 300.0, 80.0, m, hh, r, wb, M, G)
    print(f"[compile] both plants' loops: {time.perf_counter() - t0:.1f} s")

    th0 = np.linspace(0.01, 0.2, args.runs)

    def run_whipple():
        for x in th0:
            whipple_run(p, x, n, h, kp, kd)

    def run_paper():
        for x in th0:
            paper_run(x, n, h, 300.0, 80.0, m, hh, r, wb, M, G)

    tw, tp = best_of(run_whipple), best_of(run_paper)
    stages = 4 * n * args.runs
    print(f"[stages] {args.runs} runs x {n} steps x 4 stages, best of 3 (one core, scalar loop):")
    print(f"  paper plant:   {stages / tp / 1e6:8.2f} M stages/s ({tp / stages * 1e9:7.1f} ns a stage)")
    print(f"  whipple plant: {stages / tw / 1e6:8.2f} M stages/s ({tw / stages * 1e9:7.1f} ns a stage)")
    print(f"  whipple / paper stage rate: {tp / tw:.3f} (target of the engine: >= 0.1 of the paper plant's runs/s)")

    # the parts of one evaluation
    sphi, cphi, sdel, cdel = math.sin(0.1), math.cos(0.1), math.sin(-0.05), math.cos(-0.05)
    solve, cons, dyn, roll = W.solve_pitch, W.constraint_terms, W.dynamics_terms, W.roll_dynamics
    parts = {
        "pitch solve (from the previous pitch)": JIT(lambda q: solve(sphi, cphi, sdel, cdel, -1e-4, q)),
        "constraint_terms": JIT(lambda q: cons(sphi, cphi, 0.0, 1.0, sdel, cdel, q)),
        "dynamics_terms": JIT(lambda q: dyn(sphi, cphi, 0.0, 1.0, sdel, cdel, 0.1, 0.2, 0.0, 0.3,
                                                         4.0, q)),
        "roll_dynamics (one stage)": JIT(lambda q: roll(0.1, 0.2, 0.05, 0.3, 0.1, 4.0, 0.5, 1.0, 0.0,
                                                                   q)),
    }

    for name, fn in parts.items():
        @JIT
        def many(q, k, f=fn):
            s = 0.0
            for i in range(k):
                q[0] += 1e-18 * i   # keeps the call in the loop
                s += f(q)[0]
            return s

        q = p.copy()
        many(q, 10)
        k = 200_000
        dt = best_of(lambda: many(q, k))
        print(f"[part] {name}: {dt / k * 1e9:.1f} ns")


if __name__ == "__main__":
    main()
