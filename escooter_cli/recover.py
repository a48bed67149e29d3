"""How hard can the scooter be pushed? The largest recoverable lean, by bisection on runs.

Each controller of a scenario starts an upright scooter in straight running (no steering,
so no centrifugal term; the speed does not matter then) from an initial roll angle theta_0
and roll rate theta_dot_0, under its actuator's torque and wheel-speed limits, lag,
sampling and delay, as the scenario gives them. A run **recovers** when it is computed
(finite states), never passes the fall angle (``analysis.fall_angle_deg``) and, from the
later of half the run and the loop's settle time (``analysis.settle_time``; automatic:
five time constants of the slowest linearised pole) to its end, stays within
``tolerance`` of upright: it has come back and settled. A run that falls, or still hangs
away from upright at the end (balanced against its torque limit, near the saturated
equilibrium G sin theta = tau_max, or with its wheel at its speed limit), does not. The
runs last the scenario's duration, at least three settle times (or ``duration``). A run
that lingers near the boundary for longer than its judging window allows is counted as
not recovered: the boundary found is never outside the true one by more than the
resolution.

The boundary of the recoverable set is found along rays from the upright at rest in the
(theta_0, theta_dot_0) plane, scaled so that the plant's own rate sqrt(G/M) makes the two
axes comparable: theta_0 = r cos(phi), theta_dot_0 = sqrt(G/M) r sin(phi), r in degrees.
Every ray is bisected at once: one batch of runs (one run per ray and controller) per
round through the batched engine, ``ceil(log2(r_max / resolution))`` rounds, each halving
every ray's bracket [r_ok, r_fail] (r_ok recovered, r_fail did not), until it is at most
``resolution`` wide. The rays phi = 0 and 180 deg are the leans from rest; 90 and 270 deg
a push from upright. The search is bounded by the fall angle in theta_0 and by
``max_rate`` in theta_dot_0; a ray that recovers at the bound says so (censored).

Bisection finds a boundary point of each ray; that it is the only one (the recoverable set
is star-shaped about the upright along the ray) is checked afterwards with runs at 1/4,
1/2 and 3/4 of r_ok, and a ray where one fails is reported.

Without torque limit, PD and FL-PD with a stable upright recover from every lean short of
the fall angle. With |tau| <= tau_max no controller can recover beyond the saturated
equilibrium: linearised, M theta'' = G theta + tau is recoverable iff |theta_dot + a theta|
< tau_max / sqrt(M G), a = sqrt(G/M) (the unstable mode theta_dot + a theta grows under any
|tau| <= tau_max beyond it), from rest iff |theta_0| < tau_max / G; for the nonlinear
pendulum from rest iff G sin theta_0 < tau_max, and moving outward iff M theta_dot_0^2 / 2 <
G (cos theta* - cos theta_0) + tau_max (theta* - theta_0), the energy the full push-back
torque can absorb before theta* (tests/test_recover.py checks the runs against these).
Sensor noise, if the scenario has any, is the nominal run's for every run; the
scenario's uncertainty section is not used (its nominal values are).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from . import engine
from .engine import P, S
from .errors import ScenarioError
from .executor import SerialExecutor
from .units import DEG
from .montecarlo import batch_plan, make_tasks
from .chunks import run_chunk
from .scenario import Scenario, scenario_from_dict, scenario_to_dict
from .params import build_params
from .simulation import STATUS_FELL, STATUS_NOT_COMPUTED, check_rows, loop_info, prepare, run_status

#: largest resolution / most rays accepted
MAX_DIRECTIONS = 720
#: the rays' interior points checked after the bisection (fractions of r_ok)
INTERIOR = (0.25, 0.5, 0.75)


@dataclass
class RecoverResult:
    """Result of :func:`recoverable_region`.

    Attributes
    ----------
    scenario : the scenario as run (straight running, the run's duration and settle window)
    boundary : recover.csv: one row per controller and ray
    summary : recover_summary.csv: one row per controller
    rate_scale : sqrt(G/M) [1/s]: theta_dot_0 [deg/s] = rate_scale r sin(phi)
    """

    scenario: Scenario
    boundary: pd.DataFrame
    summary: pd.DataFrame
    rate_scale: float
    resolution_deg: float
    rounds: int
    runs: int
    notes: list[str] = field(default_factory=list)
    wall_time_s: float = 0.0
    workers: int = 1


def straight_scenario(scenario: Scenario, duration: float | None = None,
                      controllers: list[str] | None = None) -> Scenario:
    """The scenario in straight running (zero steering, its own speed profile), without its
    uncertainty and sweep sections, with the given controllers (default: all), run for
    ``duration`` [s]. By default the scenario's duration, lengthened to three times the
    longest settle time of its loops (``analysis.settle_time``; automatic: five time
    constants of the slowest linearised pole) so that a slow loop has time to settle."""
    data = scenario_to_dict(scenario.resolved())
    data["inputs"] = {"steering": {"type": "constant", "angle_deg": 0.0}, "speed": data["inputs"]["speed"]}
    data.pop("uncertainty", None)
    data.pop("sweep", None)
    data["initial"] = {"roll_deg": 0.0, "roll_rate_deg_s": 0.0}
    if controllers:
        data["controllers"] = [c for c in data["controllers"] if c["name"] in controllers]
    if duration is not None:
        data["duration"] = float(duration)
        return scenario_from_dict(data)
    sc = scenario_from_dict(data)
    settle = max((loop_info(sc, c).settle_time for c in sc.controllers), default=0.0)
    if 3.0 * settle > sc.duration:
        data["duration"] = float(math.ceil(3.0 * settle / sc.time_step) * sc.time_step)
        sc = scenario_from_dict(data)
    return sc


def check_options(scenario: Scenario, controllers: list[str] | None, resolution_deg: float, directions: int,
                  tolerance_deg: float, max_rate_deg_s: float | None) -> None:
    """Raise ScenarioError (one line per problem, naming the option) for options out of range
    or unknown controllers, before anything runs."""
    problems = []
    names = [c.name for c in scenario.controllers]
    unknown = [n for n in controllers or [] if n not in names]
    if unknown:
        problems.append(("--controller", f"no controller named {', '.join(map(repr, unknown))} (have "
                                         f"{', '.join(names)})"))
    if not (math.isfinite(resolution_deg) and resolution_deg > 0):
        problems.append(("--resolution-deg", f"must be a finite number > 0 [deg], got {resolution_deg:g}"))
    if isinstance(directions, bool) or int(directions) != directions or directions < 4 or directions % 4 \
            or directions > MAX_DIRECTIONS:
        problems.append(("--directions", f"must be a multiple of 4 from 4 to {MAX_DIRECTIONS} (the leans from rest "
                                         f"and the pushes from upright are rays), got {directions}"))
    if not (math.isfinite(tolerance_deg) and tolerance_deg > 0):
        problems.append(("--tolerance-deg", f"must be a finite number > 0 [deg], got {tolerance_deg:g}"))
    if max_rate_deg_s is not None and not (math.isfinite(max_rate_deg_s) and max_rate_deg_s > 0):
        problems.append(("--max-rate-deg-s", f"must be a finite number > 0 [deg/s], got {max_rate_deg_s:g}"))
    if problems:
        raise ScenarioError(problems)


def recoverable_region(scenario: Scenario, controllers: list[str] | None = None, resolution_deg: float = 0.1,
                       directions: int = 48, duration: float | None = None, tolerance_deg: float = 0.5,
                       max_rate_deg_s: float | None = None, executor=None, chunk_size: int | None = None,
                       progress=None) -> RecoverResult:
    """The recoverable set of initial (theta_0, theta_dot_0) of each controller, by bisection.

    Parameters
    ----------
    controllers : names (default: all)
    resolution_deg : width of the final bracket along each ray [deg of the scaled radius;
        along phi = 0 and 180 deg exactly the lean theta_0]
    directions : number of rays, a multiple of 4 (phi = 0, 90, 180, 270 deg among them)
    duration : length of each run [s] (default: the scenario's)
    tolerance_deg : a recovered run stays within this of upright over the second half [deg]
    max_rate_deg_s : bound of the search in theta_dot_0 [deg/s] (default: 4 sqrt(G/M) x the
        fall angle)
    executor, chunk_size, progress : as for a sweep; progress(done_rounds, rounds)
    """
    t0 = time.perf_counter()
    base = scenario.resolved()
    check_options(base, controllers, resolution_deg, directions, tolerance_deg, max_rate_deg_s)
    names = [c.name for c in base.controllers]
    sc = straight_scenario(base, duration, controllers)
    prep = prepare(sc)
    executor = executor or SerialExecutor()
    fall = sc.analysis.fall_angle_deg
    sco = sc.scooter
    M = sco.roll_inertia + sco.mass * sco.com_height ** 2
    G = sco.mass * sc.gravity * sco.com_height
    rate = math.sqrt(G / M) if G > 0 and M > 0 else 1.0
    max_rate = max_rate_deg_s if max_rate_deg_s is not None else 4.0 * rate * fall
    phi = np.arange(directions) * (2.0 * math.pi / directions)
    c, s = np.cos(phi), np.sin(phi)
    c = np.where(np.abs(c) < 1e-12, 0.0, c)
    s = np.where(np.abs(s) < 1e-12, 0.0, s)
    with np.errstate(divide="ignore"):
        r_max = np.minimum(np.where(c != 0, fall / np.abs(c), np.inf),
                           np.where(s != 0, max_rate / (rate * np.abs(s)), np.inf))
    n_ctrl = len(sc.controllers)
    stable = np.array([info.stable for info in prep.loops])
    tol = tolerance_deg * DEG
    # judged from the later of half the run and the loop's own settle time
    settle = np.array([max(0.5 * sc.duration, info.settle_time) for info in prep.loops])
    runs = [0]

    def run(radii: np.ndarray) -> np.ndarray:
        """Outcome codes (n_ctrl, n) of runs at radius radii[j, i] on ray i % directions."""
        n = radii.shape[1]
        ray = np.arange(n) % directions
        params = np.stack([
            build_params(sc, ctrl, prep.planner.path_mode, n,
                         {"initial.roll_deg": radii[j] * c[ray], "initial.roll_rate_deg_s": rate * radii[j] * s[ray]})
            for j, ctrl in enumerate(sc.controllers)])
        params[:, :, P["settle_time"]] = settle[:, None]
        check_rows([ctrl.name for ctrl in sc.controllers], params, sc.time_step, "run",
                   lambda j, i: f"ray {phi[i % directions] / DEG:g} deg")
        plan = batch_plan(prep.grid, params, 0, prep.grid.n_steps, nominal=True)
        tasks = make_tasks(plan, params, np.zeros(0, np.int64), chunk_size, executor)
        results = sorted(executor.map(run_chunk, tasks), key=lambda r: r.start)
        summ = np.concatenate([r.summary for r in results], axis=0)  # (n, n_ctrl, N_SUMMARY)
        runs[0] += n * n_ctrl
        out = np.empty((n_ctrl, n), dtype=object)
        for j in range(n_ctrl):
            sj = summ[:, j]
            status = run_status(sj)
            settled = sj[:, S["theta_max"]] <= tol
            out[j] = np.where(status == STATUS_NOT_COMPUTED, NOT_COMPUTED,
                              np.where(status == STATUS_FELL, FELL, np.where(settled, RECOVERED, NOT_SETTLED)))
        return out

    rounds = max(1, math.ceil(math.log2(float(np.max(r_max[np.isfinite(r_max)])) / resolution_deg)))
    total = rounds + 2
    lo = np.zeros((n_ctrl, directions))
    hi = np.tile(r_max, (n_ctrl, 1))
    fail_kind = np.full((n_ctrl, directions), "", dtype=object)
    # the bound first: a ray that recovers there is not bisected (censored)
    first = run(hi)
    censored = first == RECOVERED
    fail_kind[~censored] = first[~censored]
    lo[censored] = hi[censored]
    if progress:
        progress(1, total)
    for k in range(rounds):
        mid = 0.5 * (lo + hi)
        out = run(mid)
        ok = out == RECOVERED
        lo = np.where(ok & ~censored, mid, lo)
        hi = np.where(~ok & ~censored, mid, hi)
        fail_kind = np.where(~ok & ~censored, out, fail_kind)
        if progress:
            progress(k + 2, total)
    # star-shapedness along each ray: the interior points recover too
    interior = run(np.concatenate([lo * f for f in INTERIOR], axis=1))
    bad_interior = np.full((n_ctrl, directions), "", dtype=object)
    for j in range(n_ctrl):
        for i in range(directions):
            for m, f in enumerate(INTERIOR):
                what = interior[j, m * directions + i]
                if lo[j, i] > 0 and what != RECOVERED:
                    bad_interior[j, i] = f"{f:g} of the recovered radius: {what}"
                    break
    if progress:
        progress(total, total)
    # an unstable upright has no recoverable set: the bisection found r -> 0 (said)
    boundary = _boundary_frame(sc, phi, rate, lo, hi, censored, fail_kind, bad_interior, stable, resolution_deg)
    summary = _summary_frame(sc, boundary, stable, resolution_deg, rate, G, M, fall, max_rate)
    notes = _notes(sc, summary, boundary, resolution_deg, tolerance_deg, settle, rate)
    return RecoverResult(sc, boundary, summary, rate, resolution_deg, rounds, runs[0], notes,
                         time.perf_counter() - t0, getattr(executor, "workers", 1))


#: outcome of a run
RECOVERED, FELL, NOT_SETTLED, NOT_COMPUTED = "recovered", "fell", "not settled", "not computed"


def _boundary_frame(sc, phi, rate, lo, hi, censored, fail_kind, bad_interior, stable, res) -> pd.DataFrame:
    rows = []
    for j, ctrl in enumerate(sc.controllers):
        for i, p in enumerate(phi):
            c, s = math.cos(p), math.sin(p)
            c = 0.0 if abs(c) < 1e-12 else c
            s = 0.0 if abs(s) < 1e-12 else s
            cen = bool(censored[j, i])
            note = ""
            if not stable[j]:
                note = "upright unstable in the linearised loop: no lean is recoverable"
            elif cen:
                note = "recovers at the bound of the search (the fall angle or the largest rate): censored"
            elif bad_interior[j, i]:
                note = f"not star-shaped along this ray: the run at {bad_interior[j, i]}"
            rows.append({
                "controller": ctrl.name, "direction_deg": round(p / DEG, 9),
                "radius_ok_deg": lo[j, i], "radius_fail_deg": np.nan if cen else hi[j, i],
                "theta0_ok_deg": lo[j, i] * c, "theta_dot0_ok_deg_s": rate * lo[j, i] * s,
                "theta0_fail_deg": np.nan if cen else hi[j, i] * c,
                "theta_dot0_fail_deg_s": np.nan if cen else rate * hi[j, i] * s,
                "censored": cen, "fail_outcome": "" if cen else str(fail_kind[j, i]),
                "interior_ok": not bool(bad_interior[j, i]), "resolution_deg": res, "note": note,
            })
    return pd.DataFrame(rows)


def _summary_frame(sc, boundary, stable, res, rate, G, M, fall, max_rate) -> pd.DataFrame:
    rows = []
    for j, ctrl in enumerate(sc.controllers):
        b = boundary[boundary["controller"] == ctrl.name].set_index("direction_deg")

        def along(deg):
            r = b.loc[deg]
            return float(r["radius_ok_deg"]), float(r["radius_fail_deg"]), bool(r["censored"])

        pos, neg = along(0.0), along(180.0)
        up, down = along(90.0), along(270.0)
        tmax = ctrl.actuator.peak_torque  # a motor: its peak, the most it gives at any speed
        row = {
            "controller": ctrl.name, "law": ctrl.law, "actuator": ctrl.actuator.type,
            "torque_max_Nm": tmax if tmax is not None else np.inf, "upright_stable": bool(stable[j]),
            "lean_ok_pos_deg": pos[0], "lean_fail_pos_deg": pos[1], "lean_censored_pos": pos[2],
            "lean_ok_neg_deg": neg[0], "lean_fail_neg_deg": neg[1], "lean_censored_neg": neg[2],
            "largest_recoverable_lean_deg": min(pos[0], neg[0]),
            "rate_ok_pos_deg_s": rate * up[0], "rate_fail_pos_deg_s": rate * up[1], "rate_censored_pos": up[2],
            "rate_ok_neg_deg_s": rate * down[0], "rate_fail_neg_deg_s": rate * down[1], "rate_censored_neg": down[2],
            "largest_recoverable_rate_deg_s": rate * min(up[0], down[0]),
            "resolution_deg": res, "rate_resolution_deg_s": rate * res, "rate_scale_1_s": rate,
            "fall_angle_deg": fall, "max_rate_deg_s": max_rate,
            # any controller with |tau| <= tau_max, linearised: from rest |theta_0| < tau_max / G
            "lean_limit_linear_deg": (tmax / G) / DEG if tmax is not None else np.inf,
            "lean_limit_nonlinear_deg": (math.asin(min(1.0, tmax / G)) / DEG) if tmax is not None else np.inf,
            "not_star_shaped_rays": int((~b["interior_ok"]).sum()),
        }
        rows.append(row)
    return pd.DataFrame(rows)


def _notes(sc, summary, boundary, res, tol, settle, rate) -> list[str]:
    notes = [
        f"straight running (no steering) from initial roll theta_0 and rate theta_dot_0; a run recovers when it never "
        f"passes the fall angle {sc.analysis.fall_angle_deg:g} deg and stays within {tol:g} deg of upright from "
        f"t = {', '.join(f'{t:.4g}' for t in dict.fromkeys(np.round(settle, 6)))} s (the later of half the run "
        f"and the loop's settle time) to the end ({sc.duration:g} s)",
        f"rays theta_0 = r cos phi, theta_dot_0 = {rate:.4g} 1/s x r sin phi (sqrt(G/M)); each bracket is at most "
        f"{res:g} deg wide in r ({res * rate:.3g} deg/s in rate along phi = 90 and 270 deg)",
    ]
    for _, r in summary.iterrows():
        if not r["upright_stable"]:
            notes.append(f"{r['controller']}: the upright is unstable in the linearised loop: no lean is recoverable")
        if r["not_star_shaped_rays"]:
            notes.append(f"{r['controller']}: on {r['not_star_shaped_rays']} ray(s) a run inside the recovered radius "
                         f"does not recover: the region is not star-shaped there and the bisection's boundary is one "
                         f"of several (recover.csv, note)")
    nc = boundary[boundary["fail_outcome"] == NOT_COMPUTED]
    if len(nc):
        notes.insert(0, f"NOT COMPUTED: {len(nc)} ray(s) ended in a run whose state became non-finite (a numerical "
                        f"failure, not a fall); their boundary is where the runs stopped being computed")
    return notes
