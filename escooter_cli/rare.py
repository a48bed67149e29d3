"""Rare-event probabilities by subset simulation (Au and Beck 2001).

A probability of 1e-6 takes some 10^8 plain Monte Carlo runs to estimate. Subset
simulation writes it as a product of larger conditional probabilities,

.. math:: P(Y > y^*) = P(Y > b_1) \\prod_{j=1}^{m-1} P(Y > b_{j+1} \\mid Y > b_j),

with intermediate thresholds b_1 < b_2 < ... chosen so that each factor is about p0
(0.1). The first level is plain Monte Carlo with N runs; b_1 is the level the top p0 N
of them exceed; these runs seed Markov chains that sample the inputs conditional on
Y > b_1, N runs in all, from which b_2 follows, and so on until a level reaches y*. For
1e-6 with p0 = 0.1 that is six levels and about 5.5 N runs.

Why subset simulation and not importance sampling around the design point. The metrics
here come from a simulation with falls (a run stops), maxima over time and saturating
actuators: they are not smooth in the inputs, a fall indicator has no gradient at all, and
the failure region can have several parts (a heavy scooter, or a high centre of mass, or a
large start angle). A design point needs a gradient-based search on that function and an
importance density that covers every part of the region; a missed part biases the estimate
without a sign in its variance. Subset simulation needs only the ranking of runs by the
metric, finds every part that the chains reach, and its error estimate comes from the
chains themselves.

The chains work in standard-normal space (each sampled input x_i = F_i^-1(Phi(z_i)),
:func:`escooter_cli.uncertainty.from_standard_normal`) with the adaptive conditional
sampling of Papaioannou, Betz, Zwirglmaier and Straub (2015): a candidate
z' = rho z + sqrt(1 - rho^2) xi, xi standard normal, leaves the standard-normal
distribution invariant, so it is accepted exactly when its run exceeds the level. The
spread sigma_i = min(1, lambda s_i) (s_i: the seeds' spread in z_i) is adapted after each
step of all chains towards an acceptance rate of 0.44, and lambda carries over from level
to level (a level's chains take only 1 / p0 - 1 steps); every step of all chains is one
batch for the engine.

The coefficient of variation: Au and Beck's, delta^2 = sum_j (1 - p_j) / (p_j N)
(1 + gamma_j), gamma_j from the correlation of the level indicator along the chains (0 for
the first level), as OpenTURNS's SubsetSampling reports it, is too small (see
:class:`SubsetSimulation`); the interval uses the larger of it and a jackknife over the
first-level runs every sample descends from: P exp(+-t sqrt(ln(1 + delta^2))).

A threshold that no run of the last level exceeds, within ``max_levels`` levels or because
the metric stops growing (a saturated torque), is a result: the event's probability is
below the last level's, P(Y > b_m), which is what these runs can resolve.

Sensor noise is not supported (the noise of a run would have to be part of the chains'
state); the scenario refuses it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy import stats

from . import bounds as bnd
from . import stats as st
from .chunks import run_chunk
from .engine import P, S
from .errors import ScenarioError, SimulationError
from .executor import SerialExecutor
from .scenario import RARE_METRICS, RareEvent, Scenario
from .params import build_params, final_values
from .simulation import bound_inputs, prepare
from .uncertainty import RARE_KEY, Design, check_sampled_ranges, dimensions, from_standard_normal
from .units import DEG

TARGET_ACCEPTANCE = 0.44
_SUP = {"post": "a_posteriori", "prior": "a_priori"}


# ----------------------------------------------------------------------------- the algorithm


@dataclass
class Level:
    """One level of a subset simulation.

    ``threshold`` is b_j, the value a share ``conditional_probability`` of the level's
    runs exceed (for the last level: the event's threshold); ``probability`` the
    cumulative P(Y > b_j); ``gamma`` the chain-correlation factor of Au and Beck and
    ``cov_au_beck`` their cumulative coefficient of variation; ``acceptance`` the chains'
    mean acceptance rate on the way to this level's samples (nan for the first level);
    ``ancestors`` the effective number of first-level runs the level's samples descend from.
    """

    level: int
    threshold: float
    conditional_probability: float
    probability: float
    gamma: float
    cov_au_beck: float
    acceptance: float
    runs: int
    ancestors: float
    final: bool = False


@dataclass
class SubsetResult:
    """The estimate of P(Y > threshold): ``probability`` (nan when not resolved) with its
    coefficient of variation and 95 % interval, the runs used and the levels."""

    threshold: float
    probability: float
    cov: float
    ci_low: float
    ci_high: float
    runs: int
    levels: list[Level]
    resolved: bool
    cov_au_beck: float = float("nan")
    cov_jackknife: float = float("nan")
    ancestors: float = float("nan")
    probability_below: float = float("nan")  # when not resolved: P(Y > b_last), an upper end
    note: str = ""


def _chain_gamma(indicator: np.ndarray, chain: np.ndarray, position: np.ndarray, p: float) -> float:
    """Au and Beck's (2001) gamma = 2 sum_k (1 - k / L) rho(k) of a level's samples, rho(k) the
    correlation of the indicator k steps apart along the same chain, L the chain length."""
    if p <= 0.0 or p >= 1.0:
        return 0.0
    order = np.lexsort((position, chain))
    ind, ch = indicator[order].astype(float), chain[order]
    n_chains = np.unique(ch).size
    length = ind.size / n_chains
    r0 = p * (1.0 - p)
    gamma = 0.0
    for k in range(1, int(math.ceil(length))):
        same = ch[k:] == ch[:-k]
        if not same.any():
            break
        r = (ind[k:] * ind[:-k])[same].mean() - p * p
        gamma += 2.0 * (1.0 - k / length) * r / r0
    return float(gamma)


def _effective_count(labels: np.ndarray, n: int) -> float:
    """Inverse Simpson index of the labels' shares: how many equally large groups they make."""
    w = np.bincount(labels, minlength=n) / labels.size
    return float(1.0 / (w * w).sum())


class SubsetSimulation:
    """Subset simulation of P(Y > threshold) as a state machine, so that many of them
    (events, controllers, seeds) can share the engine's batches.

    ``pending()`` gives the standard-normal points (k, d) to evaluate next, ``deliver(y)``
    takes their metric values (+inf counts above every level), until ``done``; then
    ``result()``.

    The error estimate. Au and Beck's coefficient of variation counts the correlation along
    each chain but not that between chains of common descent (several seeds of a level often
    come from one chain of the level before) nor that between levels, so it is too small:
    on P = 1e-6 with N = 3000 its 95 % intervals cover the truth in some 88 % of the
    repetitions. Every sample descends from one run of the first level, its ancestor, and
    these N runs are independent; the jackknife that deletes one ancestor's descendants
    from every level at once captures both correlations. The interval uses the larger of
    the two coefficients of variation, with the Student t quantile for G - 1 degrees of
    freedom, G the effective number of ancestors of the last level (some 15 to 25: the
    descent narrows level by level); the tests and the benchmark measure its coverage.

    Parameters
    ----------
    d : number of sampled inputs; threshold : y* in the metric's unit
    n : runs per level (N); p0 : conditional probability of a level
    max_levels : most levels; rng : the generator of every random number of the estimate
    """

    def __init__(self, d: int, threshold: float, n: int, p0: float, max_levels: int, rng: np.random.Generator):
        self.d, self.threshold, self.n, self.p0 = int(d), float(threshold), int(n), float(p0)
        self.max_levels = int(max_levels)
        self.n_seeds = int(round(self.n * self.p0))
        self.rng = rng
        self.levels: list[Level] = []
        self.runs = 0
        self.done = False
        self._result: SubsetResult | None = None
        self._pending = self.rng.standard_normal((self.n, self.d))
        self._stage = "first"
        self._z = self._y = None
        # the current level's samples: chain, position along it, and first-level ancestor
        self._chain = np.arange(self.n)
        self._position = np.zeros(self.n, dtype=np.int64)
        self._ancestor = np.arange(self.n)
        self._history: list[tuple[np.ndarray, np.ndarray]] = []   # per level: ancestors, above the next level
        self._prob = 1.0
        self._cov2 = 0.0
        self._acceptance = float("nan")
        self._lam = 0.6

    # -- the driver's interface
    def pending(self) -> np.ndarray:
        return self._pending

    def deliver(self, y: np.ndarray) -> None:
        y = np.asarray(y, float)
        if y.shape != (self._pending.shape[0],):
            raise ValueError(f"expected {self._pending.shape[0]} values, got {y.shape}")
        if np.isnan(y).any():
            raise SimulationError("a run's metric is not a number; refusing to rank it")
        self.runs += y.size
        if self._stage == "first":
            self._z, self._y = self._pending, y
            self._close_level()
        else:
            self._chain_step(y)

    def result(self) -> SubsetResult:
        if self._result is None:
            raise RuntimeError("the subset simulation has not finished")
        return self._result

    # -- the levels
    def _close_level(self) -> None:
        """The current N samples are complete: the next threshold, or the end."""
        y = self._y
        n = y.size
        top = np.sort(y)[::-1]
        # b between the n_seeds-th largest value and the next, so that n_seeds runs lie above it
        # (fewer when values tie there: the level's probability is then what lies strictly above)
        hi, lo = top[self.n_seeds - 1], top[self.n_seeds]
        b = hi if hi == lo else (lo if np.isinf(hi) else 0.5 * (hi + lo))
        level = len(self.levels)
        final = b >= self.threshold or level + 1 >= self.max_levels
        bound = self.threshold if final else b
        above = y > bound
        k = int(above.sum())
        p = k / n
        gamma = 0.0 if level == 0 else _chain_gamma(above, self._chain, self._position, p)
        if k > 0:
            self._cov2 += (1.0 - p) / (p * n) * (1.0 + gamma)
        prob_before = self._prob
        self._prob *= p
        self._history.append((self._ancestor.copy(), above))
        self.levels.append(Level(level, float(bound), p, self._prob, gamma, math.sqrt(self._cov2) if k else math.nan,
                                 self._acceptance, self.runs, _effective_count(self._ancestor, self.n), bool(final)))
        if final or k == 0:
            self._finish(k, prob_before, top)
            return
        self._start_chains(np.flatnonzero(above))

    def _jackknife_cov(self) -> float:
        """Coefficient of variation of the estimate from the delete-one-ancestor jackknife."""
        n = self.n
        est = np.ones(n)
        for anc, above in self._history:
            n_c = np.bincount(anc, minlength=n).astype(float)
            k_c = np.bincount(anc, weights=above.astype(float), minlength=n)
            tot_n, tot_k = n_c.sum(), k_c.sum()
            rest = tot_n - n_c
            est *= np.where(rest > 0, (tot_k - k_c) / np.where(rest > 0, rest, 1.0), tot_k / tot_n)
        var = (n - 1) / n * ((est - est.mean()) ** 2).sum()
        return math.sqrt(var) / self._prob

    def _finish(self, k: int, prob_before: float, top: np.ndarray) -> None:
        self.done = True
        self._pending = np.zeros((0, self.d))
        if k == 0:
            last = self.levels[-1]
            if len(self.levels) == 1:
                prob_before = float(st.wilson_interval(0, self.n)[1])  # 0 of N plain Monte Carlo runs
            if last.threshold < self.threshold:
                why = (f"the metric's largest value in the last level's {self.n} runs is {top[0]:.4g}: it stops "
                       f"growing below the threshold")
            else:
                why = f"none of the last level's {self.n} runs exceeds the threshold (the largest: {top[0]:.6g})"
            self._result = SubsetResult(
                self.threshold, float("nan"), float("nan"), 0.0, prob_before, self.runs, self.levels, False,
                probability_below=prob_before,
                note=f"below what {self.runs} runs resolve: {why}, so P < {prob_before:.3g} (the probability of the "
                     f"last level reached)")
            return
        p, cov_ab = self._prob, math.sqrt(self._cov2)
        if len(self.levels) == 1:
            lo, hi = st.wilson_interval(k, self.n)
            self._result = SubsetResult(self.threshold, p, cov_ab, float(lo), float(hi), self.runs, self.levels, True,
                                        cov_au_beck=cov_ab, ancestors=float(self.n),
                                        note="plain Monte Carlo (the first level reached the threshold); Wilson 95 % "
                                             "interval")
            return
        cov_jk = self._jackknife_cov()
        cov = max(cov_ab, cov_jk)
        g = self.levels[-1].ancestors
        q = float(stats.t.ppf(0.975, max(g - 1.0, 1.0)))
        s = math.sqrt(math.log1p(cov * cov))
        self._result = SubsetResult(
            self.threshold, p, cov, p * math.exp(-q * s), p * math.exp(q * s), self.runs, self.levels, True,
            cov_au_beck=cov_ab, cov_jackknife=cov_jk, ancestors=g,
            note=f"{len(self.levels)} levels; log-normal 95 % interval from the larger coefficient of variation "
                 f"(Au-Beck {cov_ab:.3g}, jackknife over ancestors {cov_jk:.3g}) with the t quantile for "
                 f"{g:.1f} effective ancestors")

    def _start_chains(self, seeds: np.ndarray) -> None:
        n_chains = seeds.size
        lengths = np.full(n_chains, self.n // n_chains)
        lengths[: self.n % n_chains] += 1
        self._lengths = lengths
        self._state_z = self._z[seeds].copy()
        self._state_y = self._y[seeds].copy()
        self._seed_ancestor = self._ancestor[seeds]
        self._level_b = self.levels[-1].threshold
        spread = self._state_z.std(axis=0, ddof=1) if n_chains > 1 else np.ones(self.d)
        self._spread = np.where(spread > 0, spread, 1.0)
        # the scale carries over from level to level: the chains of one level take only
        # 1 / p0 - 1 steps, too few for the adaptation to settle afresh each time
        self._step = 0
        self._accepted = [0, 0]
        # the new level's samples, starting with the seeds (state 0 of every chain)
        self._new_z = [self._state_z.copy()]
        self._new_y = [self._state_y.copy()]
        self._new_chain = [np.arange(n_chains)]
        self._new_pos = [np.zeros(n_chains, dtype=np.int64)]
        self._stage = "chains"
        self._propose()

    def _propose(self) -> None:
        self._step += 1
        self._active = np.flatnonzero(self._lengths > self._step)
        sigma = np.minimum(1.0, self._lam * self._spread)
        rho = np.sqrt(1.0 - sigma * sigma)
        xi = self.rng.standard_normal((self._active.size, self.d))
        self._pending = rho * self._state_z[self._active] + sigma * xi

    def _chain_step(self, y: np.ndarray) -> None:
        a = self._active
        ok = y > self._level_b
        self._state_z[a[ok]] = self._pending[ok]
        self._state_y[a[ok]] = y[ok]
        self._accepted[0] += int(ok.sum())
        self._accepted[1] += int(ok.size)
        rate = float(ok.mean()) if ok.size else 0.0
        self._lam = math.exp(math.log(self._lam) + (rate - TARGET_ACCEPTANCE) / math.sqrt(self._step))
        self._new_z.append(self._state_z[a].copy())
        self._new_y.append(self._state_y[a].copy())
        self._new_chain.append(a.copy())
        self._new_pos.append(np.full(a.size, self._step, dtype=np.int64))
        if (self._lengths > self._step + 1).any():
            self._propose()
            return
        self._z = np.concatenate(self._new_z)
        self._y = np.concatenate(self._new_y)
        self._chain = np.concatenate(self._new_chain)
        self._position = np.concatenate(self._new_pos)
        self._ancestor = self._seed_ancestor[self._chain]
        self._acceptance = self._accepted[0] / max(self._accepted[1], 1)
        self._close_level()


def subset_simulation(g, d: int, threshold: float, n: int = 2000, p0: float = 0.1, max_levels: int = 10,
                      rng: np.random.Generator | None = None) -> SubsetResult:
    """P(g(Z) > threshold) for Z standard normal in d dimensions, g vectorised ((k, d) -> (k,))."""
    sim = SubsetSimulation(d, threshold, n, p0, max_levels, rng if rng is not None else np.random.default_rng())
    while not sim.done:
        sim.deliver(g(sim.pending()))
    return sim.result()


# ----------------------------------------------------------------------------- the scooter's metrics


def metric_values(event: RareEvent, params: np.ndarray, summary: np.ndarray) -> np.ndarray:
    """The event's metric per run, in the unit of its threshold; +inf for a run that fell
    (above every threshold) and for a bound ratio whose bound is not available."""
    s, p = summary, params
    fallen = s[:, S["fallen"]] > 0
    m = event.metric
    if m == "fall":
        y = s[:, S["theta_max_all"]] / DEG
    elif m == "theta_max_deg":
        y = s[:, S["theta_max"]] / DEG
    elif m == "theta_dot_max_deg_s":
        y = s[:, S["theta_dot_max"]] / DEG
    elif m == "tau_peak_Nm":
        y = s[:, S["tau_peak"]]
    else:
        q, fam, sup = m[: -len("_ratio")].rsplit("_", 2)
        r = bnd.evaluate(bound_inputs(p, s))[(q, fam, _SUP[sup])]
        y = np.where(r["available"], r["ratio"], np.inf)
    y = np.where(fallen | ~np.isfinite(y), np.inf, y)
    return y


def event_threshold(event: RareEvent, scenario: Scenario) -> float:
    return scenario.analysis.fall_angle_deg if event.metric == "fall" else float(event.above)


def event_level_label(event: RareEvent) -> str:
    """What the levels of an event threshold: the fall's levels are on max |theta| over the run."""
    if event.metric == "fall":
        return "max |theta| over the run [deg]"
    unit, meaning = RARE_METRICS[event.metric]
    return f"{meaning} [{unit}]" if unit not in ("", "1") else f"{meaning} [-]"


class Evaluator:
    """Runs of one scenario at standard-normal points of its sampled inputs, through the
    executor, one controller per batch of rows."""

    def __init__(self, scenario: Scenario):
        self.prep = prepare(scenario)
        self.scenario = self.prep.scenario
        self.dims, self.fixed = dimensions(self.scenario)
        self.clipped = np.zeros(len(self.scenario.controllers), dtype=np.int64)
        # runs whose state went non-finite (numerical failures, not falls), per controller
        self.not_computed = np.zeros(len(self.scenario.controllers), dtype=np.int64)

    def params(self, j: int, z: np.ndarray) -> np.ndarray:
        """(k, N_PARAMS) rows of controller j at points z (k, d); sampled ranges checked."""
        sc = self.scenario
        ctrl = sc.controllers[j]
        values = np.column_stack([from_standard_normal(dim.dist, z[:, i]) for i, dim in enumerate(self.dims)]) \
            if self.dims else np.zeros((z.shape[0], 0))
        design = Design(z.shape[0], sc.uncertainty.seed, "subset_simulation", self.dims, self.fixed, z, values,
                        np.zeros(z.shape[0], dtype=np.int64), 1, [])
        vals, factors = design.per_controller(ctrl.name)
        rows = build_params(sc, ctrl, self.prep.planner.path_mode, z.shape[0], vals, factors, sc.uncertainty.estimates)
        check_sampled_ranges(sc, design, {ctrl.name: final_values(sc, rows)})
        # a loop too slow to settle within the run is judged on its last sample (as in sweeps), and counted
        late = rows[:, P["settle_time"]] >= sc.duration
        self.clipped[j] += int(late.sum())
        rows[:, P["settle_time"]] = np.minimum(rows[:, P["settle_time"]], sc.duration)
        return rows

    def run(self, batches: list[tuple[int, np.ndarray]], executor, chunk_size: int | None = None):
        """Metric inputs of several batches (controller j, points z (k, d)): a list of
        (params, summary) per batch. The batches of one controller run as one block."""
        from .montecarlo import batch_plan, make_tasks

        by_ctrl: dict[int, list[int]] = {}
        for b, (j, _) in enumerate(batches):
            by_ctrl.setdefault(j, []).append(b)
        tasks, blocks = [], {}
        for j, members in by_ctrl.items():
            z = np.concatenate([batches[b][1] for b in members])
            if z.shape[0] == 0:
                continue
            rows = self.params(j, z)[None]
            plan = batch_plan(self.prep.grid, rows, self.scenario.uncertainty.seed, self.prep.grid.n_steps,
                              noise_ids=np.array([j]))
            if plan.noisy.any():
                raise ScenarioError([("uncertainty.rare_events", "sensor noise is not supported")])
            tasks += make_tasks(plan, rows, np.zeros(0, np.int64), chunk_size, executor, tag=j)
            blocks[j] = rows[0]
        results = executor.map(run_chunk, tasks) if tasks else []
        summaries = {}
        for j, rows in blocks.items():
            res = sorted((r for r in results if r.tag == j), key=lambda r: r.start)
            summary = np.concatenate([r.summary[:, 0] for r in res], axis=0)
            if summary.shape[0] != rows.shape[0]:
                raise SimulationError(f"the executor returned {summary.shape[0]} of {rows.shape[0]} runs; refusing "
                                      f"to write a partial estimate")
            summaries[j] = summary
            self.not_computed[j] += int(np.count_nonzero(summary[:, S["nonfinite"]] > 0))
        out = []
        offset = {j: 0 for j in by_ctrl}
        for j, z in batches:
            k = z.shape[0]
            if k == 0:
                out.append((np.zeros((0, blocks[j].shape[1] if j in blocks else 0)), np.zeros((0, 0))))
                continue
            a = offset[j]
            out.append((blocks[j][a:a + k], summaries[j][a:a + k]))
            offset[j] = a + k
        return out


# ----------------------------------------------------------------------------- the study


@dataclass
class RareEventResult:
    """Result of :func:`run_rare_events`: one row per controller and event (``table``),
    one per level (``levels``), and the statements for the reader."""

    scenario: Scenario
    table: pd.DataFrame
    levels: pd.DataFrame
    results: dict[tuple[str, str], SubsetResult]
    notes: list[str] = field(default_factory=list)
    runs: int = 0
    wall_time_s: float = 0.0


def check_rare_events(scenario: Scenario) -> None:
    """Refuse events a controller cannot have (before any run)."""
    rare = scenario.uncertainty.rare_events
    names = rare.controllers or [c.name for c in scenario.controllers]
    problems = []
    for name in names:
        ctrl = scenario.controller(name)
        if ctrl.reference != "lean":
            continue
        for k, ev in enumerate(rare.events):
            if ev.metric.endswith("_ratio") and ("_tight_" in ev.metric or ev.metric.endswith("_prior_ratio")):
                problems.append((f"uncertainty.rare_events.events.{k}",
                                 f"{ev.metric}: controller {name} leans into turns (reference: lean), where the "
                                 f"a priori and tight bounds are not available; use a *_paper_post_ratio or "
                                 f"*_l1_post_ratio metric, or list the other controllers under controllers"))
    if problems:
        raise ScenarioError(problems)


def run_rare_events(scenario: Scenario, executor=None, chunk_size: int | None = None, progress=None,
                    seed: int | None = None) -> RareEventResult:
    """Subset simulation of every event of ``uncertainty.rare_events`` for each of its controllers.

    Parameters
    ----------
    executor : :mod:`escooter_cli.executor` executor (default: serial in this process)
    progress : callable(done_runs, None), called after each batch
    seed : overrides ``uncertainty.seed``
    """
    import time

    t0 = time.perf_counter()
    if scenario.uncertainty is None or scenario.uncertainty.rare_events is None:
        raise SimulationError("the scenario has no uncertainty.rare_events section")
    if seed is not None:
        scenario = scenario.model_copy(update={"uncertainty": scenario.uncertainty.model_copy(update={"seed": seed})})
    check_rare_events(scenario)
    ev = Evaluator(scenario)
    sc = ev.scenario
    rare = sc.uncertainty.rare_events
    names = rare.controllers or [c.name for c in sc.controllers]
    index = {c.name: j for j, c in enumerate(sc.controllers)}
    d = len(ev.dims)
    sims = {}
    for name in names:
        j = index[name]
        for k, event in enumerate(rare.events):
            rng = np.random.default_rng(np.random.SeedSequence(sc.uncertainty.seed, spawn_key=(RARE_KEY, j, k)))
            sims[(name, k)] = SubsetSimulation(d, event_threshold(event, sc), rare.runs_per_level,
                                               rare.conditional_probability, rare.max_levels, rng)
    executor = executor or SerialExecutor()
    done = 0
    while not all(s.done for s in sims.values()):
        live = [(key, s) for key, s in sims.items() if not s.done]
        out = ev.run([(index[key[0]], s.pending()) for key, s in live], executor, chunk_size)
        for (key, s), (rows, summary) in zip(live, out):
            s.deliver(metric_values(rare.events[key[1]], rows, summary))
            done += rows.shape[0]
        if progress:
            progress(done, None)
    res = {key: s.result() for key, s in sims.items()}
    table, levels = _tables(sc, rare, res)
    notes = [
        f"rare events: subset simulation (Au and Beck 2001) with {rare.runs_per_level} runs per level, conditional "
        f"probability {rare.conditional_probability:g}, at most {rare.max_levels} levels, adaptive conditional "
        f"sampling in standard-normal space of the {d} sampled inputs, seed {sc.uncertainty.seed}; a run that falls "
        f"exceeds every threshold",
    ]
    for j, n_late in enumerate(ev.clipped):
        if n_late:
            notes.append(f"{sc.controllers[j].name}: {int(n_late)} rare-event runs settle slower than the run lasts; "
                         f"their peaks are taken at the last sample")
    for j, n_bad in enumerate(ev.not_computed):
        if n_bad:
            notes.append(f"NOT COMPUTED: {sc.controllers[j].name}: {int(n_bad)} rare-event runs ended in a non-finite "
                         f"state (a numerical failure, not a fall); the estimate counts them as exceeding every "
                         f"threshold, so its probabilities are upper bounds")
    out = RareEventResult(sc, table, levels, res, notes, runs=done)
    out.wall_time_s = time.perf_counter() - t0
    return out


def _tables(sc: Scenario, rare, res: dict) -> tuple[pd.DataFrame, pd.DataFrame]:
    rows, lev = [], []
    for (name, k), r in res.items():
        event = rare.events[k]
        unit = "deg" if event.metric == "fall" else RARE_METRICS[event.metric][0]
        rows.append({
            "controller": name, "event": event.label, "metric": event.metric,
            "threshold": r.threshold, "threshold_unit": unit or "1",
            "probability": r.probability, "cov": r.cov, "ci_low": r.ci_low, "ci_high": r.ci_high,
            "cov_au_beck": r.cov_au_beck, "cov_jackknife": r.cov_jackknife, "effective_ancestors": r.ancestors,
            "resolved": r.resolved, "probability_below": r.probability_below, "runs": r.runs,
            "levels": len(r.levels), "runs_per_level": rare.runs_per_level,
            "intermediate_thresholds": "; ".join(f"{lv.threshold:.6g}" for lv in r.levels if not lv.final),
            "note": r.note,
        })
        for lv in r.levels:
            lev.append({"controller": name, "event": event.label, "level": lv.level,
                        "quantity": event_level_label(event), "threshold": lv.threshold, "final": lv.final,
                        "conditional_probability": lv.conditional_probability, "probability": lv.probability,
                        "gamma": lv.gamma, "cov_au_beck": lv.cov_au_beck, "acceptance": lv.acceptance,
                        "effective_ancestors": lv.ancestors, "runs_so_far": lv.runs})
    return pd.DataFrame(rows), pd.DataFrame(lev)
