"""Subset simulation against a probability known in closed form.

    python benchmarks/bench_rare.py [--seeds 50] [--runs-per-level 3000] [--probability 1e-6] [--workers 2]

The case: PD (K_p = 300 N m/rad, K_d = 80 N m s/rad) on a circle of R = 10 m at a constant
4 m/s from an upright start, settle time fixed at 6 s of 8 s, and the true mass
m ~ N(14 kg, 1.5 kg). In the steady turn K_p theta = C cos theta + G sin theta with
C = m h psi_dot (v + h psi_dot sin theta), psi_dot = v / R, G = m g h; solved for the mass,

    m*(x) = K_p x / (h (psi_dot (v + h psi_dot sin x) cos x + g sin x)),

so the steady lean rises with the mass and P(max |theta| > x) = P(m > m*(x)) =
1 - Phi((m*(x) - 14) / 1.5). The threshold x is the one of the requested probability.
Each seed runs one subset simulation of the event with the tool's estimator (all seeds
share the engine's batches); the script prints the median estimate over the truth, how
many 95 % intervals cover the truth, the runs per estimate and the coefficients of
variation. Acceptance (README): at most 2 x 10^4 runs per estimate, the median within a
factor 1.3 of the truth, the intervals covering it in at least 85 % of 50 seeds.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy import stats

MU, SIGMA = 14.0, 1.5                 # kg
KP, KD, H, V, R, G = 300.0, 80.0, 0.34, 4.0, 10.0, 9.81


def mass_for_lean(x):
    """m*(x) [kg]: the mass whose steady lean on the circle is x [rad] (closed form)."""
    wz = V / R
    return KP * x / (H * (wz * (V + H * wz * np.sin(x)) * np.cos(x) + G * np.sin(x)))


def lean_for_probability(p: float) -> float:
    """The threshold x [rad] with P(m > m*(x)) = p (bisection on the monotone m*)."""
    target = MU + SIGMA * stats.norm.isf(p)
    lo, hi = 1e-4, 0.5
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if mass_for_lean(mid) < target else (lo, mid)
    return 0.5 * (lo + hi)


def scenario_dict(threshold_deg: float, runs_per_level: int) -> dict:
    return {
        "title": "PD on a steady circle, mass ~ N(14, 1.5) kg",
        "duration": 8.0, "time_step": 0.01,
        "initial": {"roll_deg": 0.0},
        "inputs": {"path": {"type": "circle", "radius": R}, "speed": {"type": "constant", "speed": V}},
        "analysis": {"settle_time": 6.0},
        "controllers": [{"name": "PD", "law": "pd", "kp": KP, "kd": KD}],
        "uncertainty": {
            "runs": 100, "seed": 0,
            "parameters": {"scooter.mass": {"distribution": "normal", "mean": MU, "std": SIGMA}},
            "rare_events": {"runs_per_level": runs_per_level,
                            "events": [{"metric": "theta_max_deg", "above": float(threshold_deg)}]},
        },
    }


def run(seeds: int = 50, runs_per_level: int = 3000, probability: float = 1e-6, executor=None):
    """Estimates of the case for seeds 0 .. seeds - 1; returns (truth, threshold [deg], results)."""
    from escooter_cli.executor import SerialExecutor
    from escooter_cli.rare import Evaluator, SubsetSimulation, metric_values
    from escooter_cli.scenario import scenario_from_dict

    x = lean_for_probability(probability)
    truth = float(stats.norm.sf((mass_for_lean(x) - MU) / SIGMA))
    sc = scenario_from_dict(scenario_dict(np.degrees(x), runs_per_level))
    ev = Evaluator(sc)
    event = sc.uncertainty.rare_events.events[0]
    sims = [SubsetSimulation(1, np.degrees(x), runs_per_level, 0.1, 10,
                             np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(5, 0, 0))))
            for seed in range(seeds)]
    executor = executor or SerialExecutor()
    while not all(s.done for s in sims):
        live = [s for s in sims if not s.done]
        for s, (rows, summary) in zip(live, ev.run([(0, s.pending()) for s in live], executor)):
            s.deliver(metric_values(event, rows, summary))
    return truth, float(np.degrees(x)), [s.result() for s in sims]


def summarise(truth: float, results) -> dict:
    est = np.array([r.probability for r in results])
    cover = np.array([r.ci_low <= truth <= r.ci_high for r in results])
    # the same log-normal interval from Au and Beck's coefficient of variation alone (z quantile)
    s_ab = np.sqrt(np.log1p(np.array([r.cov_au_beck for r in results]) ** 2))
    cover_ab = (est * np.exp(-1.96 * s_ab) <= truth) & (truth <= est * np.exp(1.96 * s_ab))
    return {"median_ratio": float(np.median(est) / truth), "mean_ratio": float(est.mean() / truth),
            "covered": int(cover.sum()), "covered_au_beck": int(cover_ab.sum()), "seeds": len(results), "max_runs": int(max(r.runs for r in results)),
            "empirical_cov": float(est.std(ddof=1) / est.mean()),
            "mean_cov": float(np.mean([r.cov for r in results])),
            "mean_cov_au_beck": float(np.mean([r.cov_au_beck for r in results])),
            "levels": sorted({len(r.levels) for r in results})}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--runs-per-level", type=int, default=3000)
    ap.add_argument("--probability", type=float, default=1e-6)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    from escooter_cli.executor import make_executor

    ex = make_executor(args.workers)
    t0 = time.perf_counter()
    try:
        truth, x_deg, results = run(args.seeds, args.runs_per_level, args.probability, ex)
    finally:
        ex.close()
    wall = time.perf_counter() - t0
    s = summarise(truth, results)
    print(f"case: PD, steady circle R = {R:g} m at {V:g} m/s, settle 6 s of 8 s, mass ~ N({MU:g}, {SIGMA:g}) kg")
    print(f"event: max |theta| > {x_deg:.6g} deg, i.e. m > m* = {mass_for_lean(np.radians(x_deg)):.6g} kg; "
          f"closed-form P = {truth:.4g}")
    print(f"subset simulation: {args.runs_per_level} runs per level, p0 = 0.1, {s['seeds']} seeds, "
          f"{wall:.1f} s on {args.workers} worker(s)")
    print(f"  runs per estimate: at most {s['max_runs']:,} (levels: {', '.join(map(str, s['levels']))})")
    print(f"  median estimate / truth: {s['median_ratio']:.3f} (mean {s['mean_ratio']:.3f})")
    print(f"  95 % intervals covering the truth: {s['covered']} of {s['seeds']} "
          f"({100 * s['covered'] / s['seeds']:.0f} %); from Au and Beck's CoV alone: {s['covered_au_beck']}")
    print(f"  coefficient of variation: empirical over the seeds {s['empirical_cov']:.3f}; estimated, mean "
          f"{s['mean_cov']:.3f} (Au-Beck alone {s['mean_cov_au_beck']:.3f})")
    ok = s["max_runs"] <= 20_000 and 1 / 1.3 <= s["median_ratio"] <= 1.3 and s["covered"] >= 0.85 * s["seeds"]
    print(f"criteria of the acceptance at 1e-6 (<= 2e4 runs, median within x1.3, coverage >= 85 %"
          f"{', 50 seeds' if s['seeds'] != 50 else ''}):", "met" if ok else "NOT met")


if __name__ == "__main__":
    main()
