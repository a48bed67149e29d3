"""Gains that meet a chance constraint, with a certificate: the library behind ``escooter tune``.

The question. Which K_p and K_d of a controller minimise the torque its actuator must
deliver (the 95 % quantile of peak |tau| over the uncertain runs, or of RMS tau), while the
scooter stays within a roll limit X and does not fall, except with probability epsilon:

.. math:: P(\\max |\\theta| > X \\ \\text{or a fall}) \\le \\varepsilon ?

And what is the evidence?

The design. Every candidate gain pair is simulated on one design sample of n runs drawn
from the scenario's ``uncertainty`` section, the same runs for every pair (common random
numbers: the same sampled values and the same noise streams), so that differences between
pairs come from the gains alone. A run violates the requirement when its max |theta| in the
analysis window exceeds X, when it falls, or when it was not computed (a non-finite state:
no result, so never a pass). The window is fixed for every pair: the automatic settle
time moves with the gains (five time constants of the slowest pole), and a tuner free to
move it would start the window after whatever transient it wanted to hide.

The constraint is on the empirical (1 - f epsilon) quantile of the roll margin
max |theta| - X over the design runs, f = ``design_fraction`` (default 1/2: the (1 - epsilon/2)
quantile; a fall counts with at least the fall angle, a run not computed with +inf): the
(n - a)-th smallest of the n margins, a = floor(n f epsilon), must not be positive, i.e. at
most a design runs violate. The quantile moves continuously with the gains, where the count
of violations is piecewise constant and gives a search nothing to follow. Aiming at
f epsilon < epsilon leaves room for the verification below to succeed. The design sample's
quantile is an estimate, and the search, which stops where the constraint just holds,
favours designs on which that sample happens to be lucky: the chosen design's true
violation probability tends to exceed f epsilon (the README measures it on the paper's
case), which a smaller f or more design runs counter.

The search. A coarse grid, log-spaced over the gain bounds, maps the objective and the
constraint (the map of a K_p x K_d sweep); a pattern search in (ln K_p, ln K_d) refines the
best feasible grid point: it polls the eight neighbours at the current step (compass and
diagonal), moves to the best feasible one that improves the objective, and halves the step
when none does, until a poll at a step of at most ln(1 + tolerance) fails. The chosen gains
are then a local optimum on that mesh: no neighbour within the factor 1 + tolerance in
either gain (or both) is feasible and better. Without a feasible grid point the search
first minimises the constraint's quantile from the grid point of least quantile. Why not
a gradient method or a smooth model of the objective: both quantiles are piecewise smooth
with kinks wherever the order of the runs changes, falls make them jump, and a design the
integrator cannot be trusted with has no value at all; a pattern search needs only the
ranking of the designs, and each poll is one batch of eight designs for the executor, where
scipy's Nelder-Mead, Powell or DIRECT ask for one design at a time.

The bounds come from the user or from stability: K_p above the largest G - G^ of the
design runs (the upright of every design run is stable in the linearised loop) plus a
tenth of the nominal gravity torque, up to ten times the larger of that and the
scenario's K_p; K_d from a tenth to ten times the scenario's. A design the step check
refuses (RK4 unstable or inaccurate at the time step for some run) is infeasible, not an
error.

The model-based start. LQR on the linearised loop M theta'' = (G - G^) theta + u with
Bryson's weights, Q = diag(1 / X^2, 0) and R = 1 / W^2, W the (1 - f epsilon) quantile over
the design runs of the a priori supremum of the disturbance C~ (the scenario's gains'
evaluation gives it; it does not depend on the gains). It gives K_p = G~ + sqrt(G~^2 + (W/X)^2),
whose quasi-static lean under W is at most X, and K_d = sqrt(2 K_p M) (damping ratio at
least 1/sqrt 2). It ignores the start and the window and is a starting point and a
comparison design, solved with scipy's Riccati solver (:func:`lqr_gains`).

The certificate. The chosen gains run on a fresh sample of N runs drawn with another seed
(every sampled value and noise stream independent of the design sample) and with the plan
``random`` whatever the scenario's plan, since the binomial model behind the bound needs
independent runs. k violations give the one-sided Clopper-Pearson bound on the violation
probability and the verdict (:mod:`escooter_cli.certificate`); N is by default the least
that certifies a design at f epsilon with probability ``power``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import scipy.linalg

from . import certificate as cert
from . import engine, model, stepcheck
from .chunks import run_chunk
from .engine import P, S
from .errors import ScenarioError, SimulationError
from .executor import SerialExecutor
from .inputs import DEG
from .montecarlo import batch_plan, make_tasks
from .scenario import Scenario, key_field, scenario_from_dict, scenario_to_dict
from .simulation import STATUS_NOT_COMPUTED, loop_info, model_checks, prepare, run_status, tau_rms
from .sweep import _point_rows, _selected, set_key
from .uncertainty import make_design, with_runs_and_seed

#: the most runs a sample may hold (the scenario's limit on uncertainty.runs)
MAX_RUNS = 10_000_000

#: spawn key of the verification seed, beside those of :mod:`escooter_cli.uncertainty`
VERIFY_KEY = 6

#: objective name -> (summary statistic, words)
OBJECTIVES = {
    "q95-peak-torque": ("tau_peak_q95_Nm", "the 95 % quantile over the design runs of peak |tau|"),
    "rms-torque": ("tau_rms_q95_Nm", "the 95 % quantile over the design runs of RMS tau"),
}


# ----------------------------------------------------------------------------- the request


@dataclass(frozen=True)
class TuneRequest:
    """What ``escooter tune`` is asked.

    Parameters
    ----------
    roll_limit_deg : X [deg]: a run violates when its max |theta| in the window exceeds it
    epsilon : the allowed probability of a violation (or a fall), 0 < epsilon < 1
    confidence : 1 - beta of the certificate, 0 < confidence < 1
    objective : a key of :data:`OBJECTIVES`
    controllers : names of the controllers to tune (None: all)
    kp_range, kd_range : gain bounds [N m/rad], [N m s/rad] (None: from stability, see the module)
    grid : points per axis of the coarse grid
    tolerance : relative step at which the pattern search stops
    design_runs : runs of the design sample (None: ceil(10 / (f epsilon)), about ten runs beyond
        the (1 - f epsilon) quantile)
    verify_runs : runs of the verification sample (None: the least with ``power``)
    power : wanted probability of certifying a design whose violation probability is f epsilon
    settle_time : the analysis window's start [s] (None: the scenario's, or the automatic
        settle time of the scenario's gains)
    seed : design seed (None: uncertainty.seed); verify_seed: verification seed (None: derived)
    max_designs : most designs evaluated per controller
    design_fraction : f: the design sample may violate in a fraction f epsilon of its runs
        (the constraint is on the (1 - f epsilon) quantile), 0 < f < 1
    """

    roll_limit_deg: float
    epsilon: float
    confidence: float
    objective: str = "q95-peak-torque"
    controllers: tuple[str, ...] | None = None
    kp_range: tuple[float, float] | None = None
    kd_range: tuple[float, float] | None = None
    grid: int = 7
    tolerance: float = 0.01
    design_runs: int | None = None
    verify_runs: int | None = None
    power: float = 0.9
    settle_time: float | None = None
    seed: int | None = None
    verify_seed: int | None = None
    max_designs: int = 400
    design_fraction: float = 0.5

    @property
    def beta(self) -> float:
        return 1.0 - self.confidence

    @property
    def design_level(self) -> float:
        """f epsilon: the violation probability the design aims at."""
        return self.design_fraction * self.epsilon

    def level_text(self) -> str:
        """The constraint's quantile in words: ``(1 - epsilon/2) = 0.995``."""
        f = "epsilon/2" if self.design_fraction == 0.5 else f"{self.design_fraction:g} epsilon"
        return f"(1 - {f}) = {1.0 - self.design_level:.6g}"


def parse_range(text: str | None, option: str) -> tuple[float, float] | None:
    """Gain bounds from ``LOW:HIGH`` (None stays None); ScenarioError naming the option."""
    if text is None:
        return None
    parts = str(text).split(":")
    try:
        lo, hi = (float(x) for x in parts) if len(parts) == 2 else (None, None)
    except ValueError:
        lo = hi = None
    if lo is None or not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
        raise ScenarioError([(option, f"{text!r}: give LOW:HIGH with 0 < LOW < HIGH (for example 100:2000)")])
    return lo, hi


def plan_text(req: TuneRequest) -> str:
    """What the tuning will run, said before it starts."""
    n_design = req.design_runs or default_design_runs(req.design_level)
    n_verify = req.verify_runs or cert.verification_runs(req.epsilon, req.beta, req.power, p=req.design_level)
    k = cert.allowed_violations(n_verify, req.epsilon, req.beta)
    pw = cert.certification_power(n_verify, req.epsilon, req.beta, p=req.design_level)
    return (f"tune: {n_design:,} design runs per design (a {req.grid} x {req.grid} grid, then a pattern search to a "
            f"factor 1 + {req.tolerance:g}); certificate: {n_verify:,} fresh runs per controller, certified with at "
            f"most {k} violation(s) (power {pw:.3f} at a violation probability of {req.design_level:g})")


def default_design_runs(level: float) -> int:
    """ceil(10 / level): about ten design runs lie beyond the (1 - level) quantile (level = f epsilon)."""
    return int(math.ceil(10.0 / level - 1e-9))


def derived_verify_seed(seed: int) -> int:
    """A verification seed from the design seed: SeedSequence(seed, spawn_key=(6,)) turned into
    a new integer, so its sampled values and noise streams are independent of the design's."""
    s = int(np.random.SeedSequence(int(seed), spawn_key=(VERIFY_KEY,)).generate_state(1, np.uint32)[0])
    return s if s != int(seed) else s + 1


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def check_request(scenario: Scenario, req: TuneRequest) -> None:
    """Refuse a request that cannot be answered, before anything runs.

    Raises
    ------
    ScenarioError
        One (option, message) per problem: epsilon, confidence or power outside (0, 1), a roll
        limit that is not positive or not below the fall angle, bounds that are not
        0 < low < high, counts below their least value, a window outside the run, an unknown
        objective or controller, a scenario without uncertainty, sampled gains, too few
        verification runs to certify anything.
    """
    problems: list[tuple[str, str]] = []

    def bad(option, msg):
        problems.append((option, msg))

    for opt, v in (("--epsilon", req.epsilon), ("--confidence", req.confidence), ("--power", req.power),
                   ("--design-fraction", req.design_fraction)):
        if not _finite(v) or not 0.0 < v < 1.0:
            bad(opt, f"{v!r}: must be a number strictly between 0 and 1")
    fall = scenario.analysis.fall_angle_deg
    if not _finite(req.roll_limit_deg) or req.roll_limit_deg <= 0:
        bad("--roll-limit-deg", f"{req.roll_limit_deg!r}: must be a positive angle in degrees")
    elif req.roll_limit_deg >= fall:
        bad("--roll-limit-deg", f"{req.roll_limit_deg:g} deg: must be below analysis.fall_angle_deg = {fall:g} deg "
                                f"(a fall passes the fall angle, so a limit beyond it limits nothing)")
    if req.objective not in OBJECTIVES:
        bad("--objective", f"{req.objective!r}: use one of {', '.join(OBJECTIVES)}")
    for opt, rng in (("--kp-range", req.kp_range), ("--kd-range", req.kd_range)):
        if rng is not None and not (len(rng) == 2 and all(_finite(x) for x in rng) and 0 < rng[0] < rng[1]):
            bad(opt, f"{rng!r}: give LOW:HIGH with 0 < LOW < HIGH")
    for opt, v, least in (("--grid", req.grid, 2), ("--design-runs", req.design_runs, 1),
                          ("--verify-runs", req.verify_runs, 1), ("--max-designs", req.max_designs, 1)):
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < least):
            bad(opt, f"{v!r}: must be a whole number of at least {least}")
    if isinstance(req.grid, int) and req.grid > 50:
        bad("--grid", f"{req.grid}: at most 50 points per axis (the grid is a coarse map; the search refines it)")
    if not _finite(req.tolerance) or not 0.0 < req.tolerance < 1.0:
        bad("--tolerance", f"{req.tolerance!r}: a relative step strictly between 0 and 1 (0.01: one per cent)")
    for opt, v in (("--seed", req.seed), ("--verify-seed", req.verify_seed)):
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 0):
            bad(opt, f"{v!r}: must be a whole number >= 0")
    if req.settle_time is not None and (not _finite(req.settle_time) or not 0 <= req.settle_time < scenario.duration):
        bad("--settle-time-s", f"{req.settle_time!r}: the window's start must be >= 0 and below the duration "
                               f"{scenario.duration:g} s")
    if scenario.uncertainty is None:
        bad("uncertainty", "tune needs an uncertainty section: the chance constraint is a probability over its "
                           "distributions (see `escooter schema`)")
    try:
        idx = _selected(scenario, list(req.controllers) if req.controllers else None)
    except ScenarioError as exc:
        problems += exc.problems
        idx = []
    if scenario.uncertainty is not None:
        names = [scenario.controllers[j].name for j in idx]
        for key in scenario.uncertainty.parameters:
            try:
                _, who, rel = key_field(key)
            except KeyError:
                continue
            if rel in ("kp", "kd") and (who == "*" or who in names):
                bad(f"uncertainty.parameters.{key}", "the gains of a tuned controller cannot be sampled: the tuner "
                                                     "sets them (remove the distribution or tune another controller)")
    if problems:
        raise ScenarioError(problems)
    n0 = cert.zero_failure_runs(req.epsilon, req.beta)
    if n0 > MAX_RUNS:
        raise ScenarioError([("--epsilon", f"{req.epsilon:g} with confidence {req.confidence:g} needs at least "
                                           f"{n0:,} verification runs, more than a sample may hold ({MAX_RUNS:,})")])
    if req.verify_runs is not None:
        if req.verify_runs < n0:
            raise ScenarioError([("--verify-runs", f"{req.verify_runs}: at least {n0:,} runs are needed to certify "
                                                   f"epsilon = {req.epsilon:g} with confidence {req.confidence:g} "
                                                   f"even with no violation (N >= ln(1 - confidence) / "
                                                   f"ln(1 - epsilon))")])
    for opt, n in (("--design-runs", req.design_runs or default_design_runs(req.design_level)),
                   ("--verify-runs", req.verify_runs or 0)):
        if n > MAX_RUNS:
            given = opt == "--design-runs" and req.design_runs is not None or opt == "--verify-runs"
            raise ScenarioError([(opt if given else "--epsilon",
                                  f"{n:,} {opt[2:].replace('-', ' ')}: more than a sample may hold ({MAX_RUNS:,})")])
    if req.verify_runs is None:
        try:
            cert.verification_runs(req.epsilon, req.beta, req.power, limit=MAX_RUNS, p=req.design_level)
        except ValueError:
            raise ScenarioError([("--power", f"{req.power:g}: no verification sample of at most {MAX_RUNS:,} runs "
                                             f"reaches it for epsilon = {req.epsilon:g}, confidence "
                                             f"{req.confidence:g}; lower --power or give --verify-runs")]) from None


# ----------------------------------------------------------------------------- LQR


def lqr_gains(total_inertia: float, g_tilde: float, roll_limit_rad: float, torque_scale: float) -> tuple[float, float]:
    """LQR gains of the linearised roll loop with Bryson's weights.

    The loop M theta'' = G~ theta + u (G~ = G - G^: the gravity torque the law leaves) with
    state (theta, theta'), Q = diag(1 / X^2, 0) and R = 1 / W^2, solved with
    :func:`scipy.linalg.solve_continuous_are`; u = -K_p theta - K_d theta'.

    Parameters
    ----------
    total_inertia : M [kg m^2]; g_tilde : G~ [N m/rad]
    roll_limit_rad : X [rad]; torque_scale : W [N m], the disturbance the loop must hold

    Returns
    -------
    (K_p [N m/rad], K_d [N m s/rad])
    """
    M = float(total_inertia)
    a = np.array([[0.0, 1.0], [g_tilde / M, 0.0]])
    b = np.array([[0.0], [1.0 / M]])
    q = np.diag([1.0 / roll_limit_rad**2, 0.0])
    r = np.array([[1.0 / torque_scale**2]])
    p = scipy.linalg.solve_continuous_are(a, b, q, r)
    k = np.linalg.solve(r, b.T @ p)[0]
    return float(k[0]), float(k[1])


# ----------------------------------------------------------------------------- evaluation


@dataclass
class Sample:
    """One sample of runs for every tuned controller: the base parameter rows and the seed
    of their noise streams."""

    rows: dict[int, np.ndarray]   # controller index -> (n, N_PARAMS)
    seed: int
    runs: int
    plan: str


def make_sample(sc: Scenario, ctrl_idx: list[int], runs: int, seed: int, path_mode: bool,
                plan: str | None = None) -> Sample:
    """Draw a sample of the scenario's uncertainty (``plan`` overrides its plan)."""
    if plan is not None and plan != sc.uncertainty.plan:
        sc = sc.model_copy(update={"uncertainty": sc.uncertainty.model_copy(update={"plan": plan})})
    design = make_design(sc, runs=runs, seed=seed)
    rows = {j: _point_rows(sc, [j], design, runs, path_mode)[0] for j in ctrl_idx}
    return Sample(rows, int(seed), int(runs), sc.uncertainty.plan)


def _design_rows(base: np.ndarray, kp: float, kd: float) -> np.ndarray:
    rows = base.copy()
    rows[:, P["kp"]] = kp
    rows[:, P["kd"]] = kd
    return rows


def screen(rows: np.ndarray, h: float) -> str:
    """The step check of a design's runs: ``ok``; ``unstable`` (RK4 unstable at h for some
    run), ``inaccurate`` (|lambda h| >= 1 for some run) or ``not computable`` (the model
    cannot be evaluated): a design that is not ``ok`` is infeasible and not run."""
    if any(bad.any() for _, bad, _ in model_checks(rows)):
        return "not computable"
    ck = stepcheck.check_step(rows, h)
    if not ck.stable.all():
        return "unstable"
    if not ck.accurate.all():
        return "inaccurate"
    return "ok"


def design_statistics(rows: np.ndarray, summary: np.ndarray, roll_limit_rad: float, level: float,
                      objective: str) -> dict:
    """The statistics of one design over its runs (rows, summary: (n, ...)).

    A run violates when it was not computed, fell, or its max |theta| in the window exceeds
    the limit; its margin is max |theta| - X [rad] (a fall: at least the fall angle; not
    computed: +inf). The constraint's quantile, the (1 - level) quantile, is the (n - a)-th
    smallest margin, a = floor(n level); the objective is over the computed runs.
    """
    n = rows.shape[0]
    status = run_status(summary)
    failed = status == STATUS_NOT_COMPUTED
    fallen = (summary[:, S["fallen"]] > 0) & ~failed
    theta = np.where(fallen, np.maximum(summary[:, S["theta_max"]], rows[:, P["fall_angle"]]),
                     summary[:, S["theta_max"]])
    margin = np.where(failed, np.inf, theta - roll_limit_rad)
    violated = failed | fallen | (theta > roll_limit_rad)
    a = design_allowance(n, level)
    q = float(np.sort(margin)[n - a - 1])
    peak, rms = summary[:, S["tau_peak"]], tau_rms(summary)
    ok = ~failed
    with np.errstate(all="ignore"):
        tq = float(np.quantile(peak[ok], 0.95)) if ok.any() else math.nan
        rq = float(np.quantile(rms[ok], 0.95)) if ok.any() else math.nan
        thq = float(np.quantile(theta[ok], 0.95)) if ok.any() else math.nan
    out = {"runs": n, "violations": int(violated.sum()), "falls": int(fallen.sum()),
           "not_computed": int(failed.sum()), "allowed_design_violations": a,
           "theta_max_quantile_rad": q + roll_limit_rad, "roll_margin_rad": q, "feasible": bool(q <= 0.0),
           "tau_peak_q95_Nm": tq, "tau_rms_q95_Nm": rq, "theta_max_q95_rad": thq,
           "w_prior_quantile_Nm": float(np.sort(np.where(failed, np.inf, summary[:, S["w_prior"]]))[n - a - 1])}
    obj = out[OBJECTIVES[objective][0]]
    out["objective"] = obj if math.isfinite(obj) else math.inf
    return out


def design_allowance(n: int, level: float) -> int:
    """a = floor(n level): the design runs that may violate (the (1 - level) quantile of n
    margins is the (n - a)-th smallest); a hair of slack against binary rounding of n level."""
    return int(math.floor(n * level + 1e-9))


class Evaluator:
    """Evaluates designs (controller, K_p, K_d) on one sample, batched through an executor.

    Every design of a controller runs the sample's rows with its gains, each run with the
    noise stream of its run index, so two designs differ in their gains alone."""

    def __init__(self, sc: Scenario, prep, sample: Sample, req: TuneRequest, executor, chunk_size=None,
                 progress=None):
        self.sc, self.prep, self.sample, self.req = sc, prep, sample, req
        self.executor = executor or SerialExecutor()
        self.chunk_size = chunk_size
        self.progress = progress
        self.roll_limit_rad = float(np.deg2rad(req.roll_limit_deg))
        self.runs_done = 0

    def evaluate(self, designs: list[tuple[int, float, float]]) -> list[dict]:
        """Statistics of each design (see :func:`design_statistics`), with ``step_check``."""
        h = self.sc.time_step
        n = self.sample.runs
        out: list[dict | None] = [None] * len(designs)
        runnable: dict[int, list[int]] = {}
        for i, (j, kp, kd) in enumerate(designs):
            rows = _design_rows(self.sample.rows[j], kp, kd)
            check = screen(rows, h)
            if check != "ok":
                out[i] = {"runs": 0, "step_check": check, "violations": math.nan, "falls": math.nan,
                          "not_computed": 0,
                          "allowed_design_violations": design_allowance(n, self.req.design_level),
                          "theta_max_quantile_rad": math.inf, "roll_margin_rad": math.inf, "feasible": False,
                          "objective": math.inf, "tau_peak_q95_Nm": math.nan, "tau_rms_q95_Nm": math.nan,
                          "theta_max_q95_rad": math.nan, "w_prior_quantile_Nm": math.nan}
            else:
                runnable.setdefault(j, []).append(i)
        tasks, layout = [], {}
        for j, members in runnable.items():
            params = np.concatenate([_design_rows(self.sample.rows[j], designs[i][1], designs[i][2])
                                     for i in members])[None]
            plan = batch_plan(self.prep.grid, params, self.sample.seed, self.prep.grid.n_steps,
                              noise_ids=np.array([j]))
            tasks += make_tasks(plan, params, np.zeros(0, np.int64), self.chunk_size, self.executor, tag=j,
                                run_ids=np.tile(np.arange(n), len(members)))
            layout[j] = (members, params[0])
        total = sum(t.params.shape[1] for t in tasks)
        done = [0]

        def on_done(_, res):
            done[0] += res.summary.shape[0]
            if self.progress:
                self.progress(self.runs_done + done[0], None)

        results = self.executor.map(run_chunk, tasks, on_done) if tasks else []
        by_tag: dict[int, list] = {}
        for r in results:
            by_tag.setdefault(r.tag, []).append(r)
        for j, (members, params) in layout.items():
            res = sorted(by_tag.get(j, []), key=lambda r: r.start)
            summary = np.concatenate([r.summary[:, 0] for r in res]) if res else np.zeros((0, engine.N_SUMMARY))
            if summary.shape[0] != params.shape[0]:
                raise SimulationError(f"the executor returned {summary.shape[0]} of {params.shape[0]} runs; refusing "
                                      f"to go on with a partial evaluation")
            for k, i in enumerate(members):
                sl = slice(k * n, (k + 1) * n)
                st = design_statistics(params[sl], summary[sl], self.roll_limit_rad, self.req.design_level,
                                       self.req.objective)
                st["step_check"] = "ok"
                out[i] = st
        self.runs_done += total
        return out  # type: ignore[return-value]


# ----------------------------------------------------------------------------- the search


#: objectives within this relative difference tie; the margin decides between them
TIE = 1e-9


def _better(a: dict, b: dict) -> bool:
    """Is design a strictly better than design b? Any feasible design beats any infeasible
    one; feasible ones compare by their objective, and on a tie (a relative 1e-9) by the
    constraint's margin (a flat objective, such as the initial kick K_p theta_0 that no K_d
    changes, then leaves the search room to move away from the constraint and on);
    infeasible ones compare by the margin, then the objective."""

    def num(x):
        return x if math.isfinite(x) else math.inf

    fa, fb = num(a["objective"]), num(b["objective"])
    qa, qb = a["roll_margin_rad"], b["roll_margin_rad"]
    qa, qb = (math.inf if math.isnan(qa) else qa), (math.inf if math.isnan(qb) else qb)
    if a["feasible"] != b["feasible"]:
        return bool(a["feasible"])
    first, second = ((fa, fb), (qa, qb)) if a["feasible"] else ((qa, qb), (fa, fb))
    if math.isfinite(first[0]) and math.isfinite(first[1]) and \
            abs(first[0] - first[1]) <= TIE * max(abs(first[0]), abs(first[1])):
        return second[0] < second[1]
    return first[0] < first[1]


class GainSearch:
    """Coarse grid, then a pattern search in (ln K_p, ln K_d), for one controller.

    A state machine, so that the searches of several controllers share the executor's
    batches: :meth:`pending` gives the designs to evaluate next, :meth:`deliver` takes their
    statistics, until ``done``.

    The poll directions. The first poll uses the compass and diagonal directions of the grid
    (its neighbours are grid points already evaluated); every later poll eight unit
    directions 45 degrees apart, turned by the golden angle from poll to poll (as mesh
    adaptive direct search does), scaled by the step of each axis. A fixed set of directions
    stalls on a constraint boundary whose slope none of them follows (the feasible moves
    along it are not among them); turned sets cover every direction over the polls. The
    last poll, at a step of at most ln(1 + tolerance), uses sixteen directions 22.5 degrees
    apart: the search stops when none of them gives a feasible, better design.
    """

    SQUARE = np.array([(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)], float)
    GOLDEN = math.pi * (3.0 - math.sqrt(5.0))

    def __init__(self, j: int, kp_bounds: tuple[float, float], kd_bounds: tuple[float, float], grid: int,
                 tolerance: float, max_designs: int):
        self.j = j
        self.lo = np.log([kp_bounds[0], kd_bounds[0]])
        self.hi = np.log([kp_bounds[1], kd_bounds[1]])
        self._ends = (np.array([kp_bounds[0], kd_bounds[0]], float), np.array([kp_bounds[1], kd_bounds[1]], float))
        self.grid = int(grid)
        self.step = (self.hi - self.lo) / (self.grid - 1)
        self.min_step = math.log1p(tolerance)
        self.max_designs = int(max_designs)
        self.evals: list[dict] = []
        self._index: dict[tuple, int] = {}
        self.path: list[int] = []
        self.incumbent: int | None = None
        self.iteration = 0
        self.polls = 0
        self.done = False
        self.stopped_at_limit = False
        self._pending: list[tuple[float, float, str]] = []
        self._poll: list[np.ndarray] = []
        self._stage = "grid"
        axes = [self._gains(np.linspace(self.lo[0], self.hi[0], self.grid), 0),
                self._gains(np.linspace(self.lo[1], self.hi[1], self.grid), 1)]
        self.kp_axis, self.kd_axis = axes
        for kd in axes[1]:
            for kp in axes[0]:
                self._pending.append((float(kp), float(kd), "grid"))

    def _gains(self, x, axis=None):
        """exp(x), with the bounds themselves where x is at a bound (not exp(ln 800) = 799.99...)."""
        x = np.asarray(x, float)
        lo, hi = (self.lo, self.hi) if axis is None else (self.lo[axis], self.hi[axis])
        elo, ehi = self._ends if axis is None else (self._ends[0][axis], self._ends[1][axis])
        return np.where(x <= lo, elo, np.where(x >= hi, ehi, np.exp(x)))

    @staticmethod
    def _key(kp: float, kd: float) -> tuple:
        return (round(math.log(kp), 10), round(math.log(kd), 10))

    def in_bounds(self, kp: float, kd: float) -> bool:
        x = np.log([kp, kd])
        return bool(np.all(x >= self.lo - 1e-12) and np.all(x <= self.hi + 1e-12))

    def add(self, kp: float, kd: float, phase: str, stats: dict) -> int:
        """Record an evaluated design (the scenario's gains, the LQR design); its index."""
        key = self._key(kp, kd)
        if key in self._index:
            return self._index[key]
        e = {"kp": float(kp), "kd": float(kd), "phase": phase, "iteration": self.iteration,
             "in_bounds": self.in_bounds(kp, kd), **stats}
        self.evals.append(e)
        self._index[key] = len(self.evals) - 1
        return len(self.evals) - 1

    def pending(self) -> list[tuple[float, float]]:
        return [(kp, kd) for kp, kd, _ in self._pending]

    def deliver(self, stats: list[dict]) -> None:
        for (kp, kd, phase), st in zip(self._pending, stats):
            self.add(kp, kd, phase, st)
        self._pending = []
        if self._stage == "grid":
            cand = [i for i, e in enumerate(self.evals) if e["in_bounds"] and e["step_check"] == "ok"]
            if not cand:
                self.done = True
                return
            best = cand[0]
            for i in cand[1:]:
                if _better(self.evals[i], self.evals[best]):
                    best = i
            self.incumbent = best
            self.path.append(self.incumbent)
            self._stage = "poll"
        else:
            self._conclude()
        self._next_poll()

    def _next_poll(self) -> None:
        while not self.done:
            x = np.log([self.evals[self.incumbent]["kp"], self.evals[self.incumbent]["kd"]])
            pts = []
            for d in self._directions():
                p = np.clip(x + d * self.step, self.lo, self.hi)
                if not np.allclose(p, x, rtol=0, atol=1e-12):
                    pts.append(p)
            self._poll = pts
            new = []
            for p in pts:
                kp, kd = (float(v) for v in self._gains(p))
                if self._key(kp, kd) not in self._index and (kp, kd) not in [(a, b) for a, b, _ in new]:
                    new.append((kp, kd, "refine"))
            if new and len(self.evals) + len(new) > self.max_designs:
                self.done = self.stopped_at_limit = True
                return
            self.polls += 1
            if new:
                self.iteration += 1
                self._pending = new
                return
            self._conclude()

    def _final(self) -> bool:
        return bool(np.all(self.step <= self.min_step + 1e-15))

    def _directions(self) -> np.ndarray:
        if self.polls == 0:
            return self.SQUARE
        n = 16 if self._final() else 8
        turn = (self.polls * self.GOLDEN) % (2.0 * math.pi / n)
        a = turn + 2.0 * math.pi * np.arange(n) / n
        return np.column_stack([np.cos(a), np.sin(a)])

    def _conclude(self) -> None:
        """After a poll: move to the best improving neighbour, or halve the step (stop below
        the tolerance)."""
        inc = self.evals[self.incumbent]
        idx = [self._index[self._key(*(float(v) for v in self._gains(p)))] for p in self._poll]
        best = None
        for i in idx:
            if best is None or _better(self.evals[i], self.evals[best]):
                best = i
        if best is not None and _better(self.evals[best], inc):
            self.incumbent = best
            self.path.append(best)
            return
        if self._final():
            self.done = True
            return
        self.step = self.step / 2.0

    def chosen(self) -> dict | None:
        """The incumbent when it is feasible, else None."""
        if self.incumbent is None or not self.evals[self.incumbent]["feasible"]:
            return None
        return self.evals[self.incumbent]


# ----------------------------------------------------------------------------- the result


@dataclass
class TuneResult:
    """Result of :func:`tune`.

    Attributes
    ----------
    scenario : the resolved scenario as given
    chosen : the scenario with the tuned gains, the fixed window and the verification sample
        as its uncertainty (runs, seed, plan random): simulating it reruns the certificate's runs
    table : one row per evaluated design and controller (tune.csv)
    certificates : one row per tuned controller (certificate.csv)
    settle_time, settle_origin : the fixed window's start [s] and where it comes from
    """

    scenario: Scenario
    chosen: Scenario
    request: TuneRequest
    table: pd.DataFrame
    certificates: pd.DataFrame
    settle_time: float
    settle_origin: str
    design_runs: int
    design_seed: int
    design_plan: str
    verify_runs: int
    verify_seed: int
    bounds: dict[str, dict[str, list[float]]]
    grids: dict[str, dict[str, list[float]]]
    notes: list[str] = field(default_factory=list)
    wall_time_s: float = 0.0
    workers: int = 1
    runs_simulated: int = 0


def analysis_window(sc: Scenario, ctrl_idx: list[int], settle_time: float | None) -> tuple[float, str]:
    """The fixed start of the analysis window [s] and a sentence saying where it comes from."""
    if settle_time is not None:
        return float(settle_time), f"--settle-time-s {settle_time:g}"
    if sc.analysis.settle_time != "auto":
        return float(sc.analysis.settle_time), "the scenario's analysis.settle_time"
    # the largest over all the scenario's controllers: the window does not depend on which are tuned
    times = [(loop_info(sc, c).settle_time, c) for c in sc.controllers]
    t, c = max(times, key=lambda x: x[0])
    return float(t), (f"the automatic settle time of the scenario's own gains on the nominal scooter (controller "
                      f"{c.name}, K_p = {c.kp:g} N m/rad, K_d = {c.kd:g} N m s/rad: five time constants of its slowest "
                      f"pole; the largest of the scenario's controllers')")


def gain_bounds(sc: Scenario, j: int, rows: np.ndarray, req: TuneRequest) -> tuple[tuple, tuple, str]:
    """(K_p bounds, K_d bounds, a sentence on their origin) of controller j over the design rows."""
    ctrl = sc.controllers[j]
    M, G, g_hat = engine.loop_constants(rows)
    g_tilde_max = float(np.max(G - g_hat))
    g_nom = model.gravity_torque(sc.scooter.mass, sc.scooter.com_height, sc.gravity)
    words = []
    if req.kp_range is not None:
        kp = tuple(map(float, req.kp_range))
        words.append("K_p from --kp-range")
        if kp[0] <= g_tilde_max:
            words[-1] += (f" (its low end is not above the largest G - G^ of the design runs, {g_tilde_max:.4g} "
                          f"N m/rad: some runs have an unstable upright there)")
    else:
        lo = max(g_tilde_max, 0.0) + 0.1 * g_nom
        kp = (lo, 10.0 * max(lo, ctrl.kp))
        words.append(f"K_p from the largest G - G^ of the design runs ({g_tilde_max:.4g} N m/rad) plus a tenth of "
                     f"the nominal G ({g_nom:.4g} N m) to ten times the larger of that and the scenario's K_p")
    if req.kd_range is not None:
        kd = tuple(map(float, req.kd_range))
        words.append("K_d from --kd-range")
    else:
        kd = (ctrl.kd / 10.0, ctrl.kd * 10.0)
        words.append("K_d from a tenth to ten times the scenario's")
    return kp, kd, "; ".join(words)


def _with_gains(data: dict, name: str, kp: float, kd: float) -> None:
    set_key(data, f"controllers.{name}.kp", float(kp))
    set_key(data, f"controllers.{name}.kd", float(kd))


@dataclass
class TunePlan:
    """A checked request with everything drawn before the first run: the scenario with the
    fixed window, its prepared inputs, the design sample and the verification sample."""

    scenario: Scenario          # the resolved scenario as given
    fixed: Scenario             # with the fixed window and the design seed
    request: TuneRequest
    prepared: object
    controllers: list[int]
    settle_time: float
    settle_origin: str
    design: Sample
    verify: Sample


def plan_tuning(scenario: Scenario, req: TuneRequest) -> TunePlan:
    """Check the request (:func:`check_request`), fix the window and draw both samples, so that
    whatever the scenario cannot give (inputs it cannot drive, a sampled value outside its
    range in either sample, a window outside the run) is refused before anything runs."""
    check_request(scenario, req)
    base = scenario.resolved()
    ctrl_idx = _selected(base, list(req.controllers) if req.controllers else None)
    settle, origin = analysis_window(base, ctrl_idx, req.settle_time)
    data = scenario_to_dict(base)
    data["analysis"]["settle_time"] = settle
    sc = scenario_from_dict(data)
    seed = int(req.seed if req.seed is not None else sc.uncertainty.seed)
    sc = with_runs_and_seed(sc, None, seed)
    prep = prepare(sc)       # the inputs, the nominal model and step checks, the window within the run
    path_mode = prep.planner.path_mode
    n_design = int(req.design_runs or default_design_runs(req.design_level))
    n_verify = int(req.verify_runs or cert.verification_runs(req.epsilon, req.beta, req.power, p=req.design_level))
    v_seed = int(req.verify_seed if req.verify_seed is not None else derived_verify_seed(seed))
    design = make_sample(sc, ctrl_idx, n_design, seed, path_mode)
    verify = make_sample(sc, ctrl_idx, n_verify, v_seed, path_mode, plan="random")
    return TunePlan(base, sc, req, prep, ctrl_idx, settle, origin, design, verify)


def tune(scenario: Scenario, req: TuneRequest, executor=None, chunk_size: int | None = None,
         progress=None, plan: TunePlan | None = None) -> TuneResult:
    """Tune the gains of the selected controllers of a scenario under a chance constraint,
    and certify them on an independent sample (see the module).

    Parameters
    ----------
    scenario : a scenario with an ``uncertainty`` section
    req : the request (:class:`TuneRequest`); checked first (:func:`plan_tuning`)
    executor : :mod:`escooter_cli.executor` executor (default: serial)
    progress : callable(runs_done, None), called as chunks complete
    plan : the result of :func:`plan_tuning` for this scenario and request, when already made

    Returns
    -------
    TuneResult
    """
    t0 = time.perf_counter()
    plan = plan or plan_tuning(scenario, req)
    base, sc, prep, ctrl_idx = plan.scenario, plan.fixed, plan.prepared, plan.controllers
    settle, origin = plan.settle_time, plan.settle_origin
    sample, vsample = plan.design, plan.verify
    seed, n_design, n_verify, v_seed = sample.seed, sample.runs, vsample.runs, vsample.seed
    executor = executor or SerialExecutor()
    ev = Evaluator(sc, prep, sample, req, executor, chunk_size, progress)
    names = {j: sc.controllers[j].name for j in ctrl_idx}
    notes: list[str] = [f"the analysis window starts at {settle:.4g} s for every design: {origin}"]

    # the scenario's own gains: a comparison design, and the disturbance scale of the LQR weights
    own = ev.evaluate([(j, sc.controllers[j].kp, sc.controllers[j].kd) for j in ctrl_idx])
    searches: dict[int, GainSearch] = {}
    bounds, grids = {}, {}
    lqr_designs = []
    for j, st in zip(ctrl_idx, own):
        c = sc.controllers[j]
        kpb, kdb, why = gain_bounds(sc, j, sample.rows[j], req)
        bounds[c.name] = {"kp_Nm_rad": list(kpb), "kd_Nms_rad": list(kdb), "origin": why}
        s = GainSearch(j, kpb, kdb, req.grid, req.tolerance, req.max_designs)
        grids[c.name] = {"kp_Nm_rad": [float(x) for x in s.kp_axis], "kd_Nms_rad": [float(x) for x in s.kd_axis]}
        s.add(c.kp, c.kd, "scenario", st)
        searches[j] = s
        info = loop_info(sc, c)
        w = st["w_prior_quantile_Nm"]
        g_tilde = info.g_true - info.g_hat
        if math.isfinite(w) and w > 0:
            kp_l, kd_l = lqr_gains(info.total_inertia, g_tilde, ev.roll_limit_rad, w)
            lqr_designs.append((j, kp_l, kd_l))
            notes.append(f"{c.name}: LQR (Q = diag(1/X^2, 0), R = 1/W^2, X = {req.roll_limit_deg:g} deg, W = "
                         f"{w:.4g} N m the {req.level_text()} quantile of the a priori supremum of C~ over the design "
                         f"runs; M = {info.total_inertia:.4g} kg m^2, G - G^ = {g_tilde:.4g} N m/rad): K_p = "
                         f"{kp_l:.4g} N m/rad, K_d = {kd_l:.4g} N m s/rad")
        else:
            notes.append(f"{c.name}: no LQR design (the disturbance scale W could not be measured: the scenario's "
                         f"gains are refused by the step check or their runs are not computed)")
        notes.append(f"{c.name}: gain bounds K_p {kpb[0]:.4g} to {kpb[1]:.4g} N m/rad, K_d {kdb[0]:.4g} to "
                     f"{kdb[1]:.4g} N m s/rad ({why})")
    if lqr_designs:
        for (j, kp_l, kd_l), st in zip(lqr_designs, ev.evaluate(lqr_designs)):
            searches[j].add(kp_l, kd_l, "lqr", st)

    # the grid, then the pattern searches, all controllers' designs in shared batches
    while not all(s.done for s in searches.values()):
        batch, owners = [], []
        for j, s in searches.items():
            if s.done:
                continue
            pts = s.pending()
            batch += [(j, kp, kd) for kp, kd in pts]
            owners.append((j, len(pts)))
        stats = ev.evaluate(batch)
        at = 0
        for j, n in owners:
            searches[j].deliver(stats[at:at + n])
            at += n

    # the certificate: the chosen gains on a fresh, independent sample (plan random)
    chosen_data = scenario_to_dict(sc)
    to_verify = []
    for j, s in searches.items():
        best = s.chosen()
        if best is not None:
            _with_gains(chosen_data, names[j], best["kp"], best["kd"])
            to_verify.append((j, best["kp"], best["kd"]))
    vev = Evaluator(sc, prep, vsample, req, executor, chunk_size,
                    (lambda n, t: progress(ev.runs_done + n, None)) if progress else None)
    vstats = dict(zip([j for j, _, _ in to_verify], vev.evaluate(to_verify))) if to_verify else {}
    unc = chosen_data["uncertainty"]
    unc.pop("sobol_indices", None)
    unc.update({"runs": n_verify, "seed": v_seed, "plan": "random"})
    chosen = scenario_from_dict(chosen_data)

    rows, certs = [], []
    k_allowed = cert.allowed_violations(n_verify, req.epsilon, req.beta)
    power = cert.certification_power(n_verify, req.epsilon, req.beta, p=req.design_level)
    for j, s in searches.items():
        name = names[j]
        for i, e in enumerate(s.evals):
            r = {"controller": name, "design": i, **{k: v for k, v in e.items() if k not in ("kp", "kd")}}
            r["kp_Nm_rad"], r["kd_Nms_rad"] = e["kp"], e["kd"]
            r["on_path"] = i in s.path
            r["path_step"] = s.path.index(i) if i in s.path else -1
            r["chosen"] = s.chosen() is not None and i == s.incumbent
            rows.append(r)
        certs.append(_certificate_row(name, s, vstats.get(j), req, n_design, n_verify, v_seed, k_allowed, power))
        best = s.chosen()
        if best is not None:
            for gain, unit, opt, v, lo, hi in (("K_p", "N m/rad", "--kp-range", best["kp"], *bounds[name]["kp_Nm_rad"]),
                                               ("K_d", "N m s/rad", "--kd-range", best["kd"], *bounds[name]["kd_Nms_rad"])):
                for end, b in (("lower", lo), ("upper", hi)):
                    if abs(math.log(v / b)) < 1e-9:
                        notes.append(f"{name}: the chosen {gain} sits at its {end} bound {b:.4g} {unit}: the bound "
                                     f"binds; widen {opt} to search beyond it")
        if s.stopped_at_limit:
            notes.append(f"{name}: the search stopped at --max-designs {req.max_designs} before its step reached "
                         f"the tolerance")
    table = _table(rows, sc, ctrl_idx)
    certificates = pd.DataFrame(certs)
    a = design_allowance(n_design, req.design_level)
    notes.insert(1, f"design sample: {n_design:,} runs ({sample.plan}, seed {seed}), the same for every design "
                    f"(common random numbers); the constraint is on the {req.level_text()} quantile of max |theta| - X, "
                    f"the {n_design - a:,}-th smallest of the {n_design:,} margins: at most {a} design run(s) may "
                    f"violate" + (" (with so few runs the quantile is the largest margin)" if a == 0 else ""))
    notes.insert(2, f"search: a {req.grid} x {req.grid} log-spaced grid, then a pattern search in (ln K_p, ln K_d) "
                    f"polling eight neighbours and halving its step down to a factor 1 + {req.tolerance:g}")
    notes.append(f"verification: {n_verify:,} fresh runs (plan random, seed {v_seed}, independent of the design "
                 f"sample); at most {k_allowed} violation(s) certify P(violation) <= {req.epsilon:g} with confidence "
                 f"{req.confidence:g}; the chance of certifying a design whose true violation probability is "
                 f"{req.design_level:g} (the design's aim) is {power:.3f}")
    failed = table[table["not_computed"] > 0]
    if len(failed):
        notes.insert(0, f"NOT COMPUTED: {int(failed['not_computed'].sum())} design runs at {len(failed)} design(s) "
                        f"produced non-finite states (numerical failures, not falls); they count as violations")
    return TuneResult(base, chosen, req, table, certificates, settle, origin, n_design, seed, sample.plan, n_verify,
                      v_seed, bounds, grids, notes, time.perf_counter() - t0, getattr(executor, "workers", 1),
                      ev.runs_done + vev.runs_done)


def _table(rows: list[dict], sc: Scenario, ctrl_idx: list[int]) -> pd.DataFrame:
    t = pd.DataFrame(rows)
    info = {sc.controllers[j].name: loop_info(sc, sc.controllers[j]) for j in ctrl_idx}
    M = t["controller"].map(lambda n: info[n].total_inertia)
    gt = t["controller"].map(lambda n: info[n].g_true - info[n].g_hat)
    t["k_eff_Nm_rad"] = t["kp_Nm_rad"] - gt
    with np.errstate(all="ignore"):
        t["damping_ratio"] = model.damping_ratio(M.to_numpy(float), t["kd_Nms_rad"].to_numpy(float),
                                                 t["k_eff_Nm_rad"].to_numpy(float))
    first = ["controller", "design", "phase", "iteration", "kp_Nm_rad", "kd_Nms_rad", "in_bounds", "k_eff_Nm_rad",
             "damping_ratio", "step_check", "runs", "violations", "falls", "not_computed",
             "allowed_design_violations", "theta_max_quantile_rad", "roll_margin_rad", "feasible", "objective",
             "tau_peak_q95_Nm", "tau_rms_q95_Nm", "theta_max_q95_rad", "w_prior_quantile_Nm", "on_path",
             "path_step", "chosen"]
    t = t[first]
    return t.rename(columns={"objective": "objective_Nm"})


def _certificate_row(name: str, s: GainSearch, vst: dict | None, req: TuneRequest, n_design: int, n_verify: int,
                     v_seed: int, k_allowed: int, power: float) -> dict:
    base = {"controller": name, "roll_limit_deg": req.roll_limit_deg, "epsilon": req.epsilon,
            "confidence": req.confidence, "objective": req.objective, "design_runs": n_design,
            "verify_runs": n_verify, "verify_seed": v_seed, "allowed_violations": k_allowed, "power": power,
            "zero_failure_runs": cert.zero_failure_runs(req.epsilon, req.beta)}
    best = s.chosen()
    if best is None or vst is None:
        inc = s.evals[s.incumbent] if s.incumbent is not None else None
        if inc is None:
            why = "no design within the bounds can be run (the step check refuses every grid point)"
        elif math.isfinite(inc["theta_max_quantile_rad"]):
            why = (f"no design meets it; the roll limit binds at {req.roll_limit_deg:g} deg: the least "
                   f"{req.level_text()} quantile of max |theta| found is {inc['theta_max_quantile_rad'] / DEG:.4g} deg (K_p = "
                   f"{inc['kp']:.4g} N m/rad, K_d = {inc['kd']:.4g} N m s/rad, {inc['violations']} of "
                   f"{inc['runs']} design runs violate, {inc['falls']} of them falls)")
        else:
            why = ("no design meets it: every design within the bounds has more runs not computed than the quantile "
                   "allows")
        return {**base, "found": False, "certified": False, "kp_Nm_rad": np.nan, "kd_Nms_rad": np.nan,
                "objective_Nm": np.nan, "design_violations": np.nan, "violations": np.nan, "falls": np.nan,
                "not_computed": np.nan, "verify_theta_max_quantile_rad": np.nan, "upper_bound": np.nan,
                "verdict": f"not certified: {why}", "reason": why}
    ok, upper, words = cert.verdict(vst["violations"], n_verify, req.epsilon, req.confidence)
    return {**base, "found": True, "certified": ok, "kp_Nm_rad": best["kp"], "kd_Nms_rad": best["kd"],
            "objective_Nm": best["objective"], "design_violations": best["violations"],
            "violations": vst["violations"], "falls": vst["falls"], "not_computed": vst["not_computed"],
            "verify_theta_max_quantile_rad": vst["theta_max_quantile_rad"],
            "upper_bound": upper, "verdict": words,
            "reason": "least objective among the designs meeting the constraint on the design sample (pattern "
                      "search to the tolerance)"}


def chosen_yaml(result: TuneResult, dump) -> str:
    """chosen.yaml: a header saying what changed, then the scenario (``dump``: scenario -> YAML)."""
    lines = ["# Scenario with the gains chosen by `escooter tune`, ready to simulate.",
             f"# The analysis window starts at {result.settle_time:.10g} s, as for every design of the tuning "
             f"({result.settle_origin}).",
             f"# The uncertainty section is the certificate's verification sample ({result.verify_runs} runs, "
             f"plan random, seed {result.verify_seed}):",
             "# `escooter simulate` of this file reruns the certificate's runs (runs.csv: theta_max_rad and fallen).",
             "# sobol_indices, if the scenario had them, are removed (their design would replace these runs)."]
    for _, r in result.certificates.iterrows():
        if r["found"]:
            lines.append(f"# {r['controller']}: K_p = {r['kp_Nm_rad']:.10g} N m/rad, K_d = {r['kd_Nms_rad']:.10g} "
                         f"N m s/rad; {r['verdict']}")
        else:
            lines.append(f"# {r['controller']}: the scenario's gains are kept; {r['verdict']}")
    return "\n".join(lines) + "\n" + dump(result.chosen)


def manifest_entries(result: TuneResult) -> dict:
    """The tuning's entries of manifest.json, the certificate among them."""
    req = result.request

    def num(x):
        return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else x

    certificate = {}
    for _, r in result.certificates.iterrows():
        certificate[str(r["controller"])] = {
            "found": bool(r["found"]), "certified": bool(r["certified"]), "kp_Nm_rad": num(float(r["kp_Nm_rad"])),
            "kd_Nms_rad": num(float(r["kd_Nms_rad"])),
            "violations": None if pd.isna(r["violations"]) else int(r["violations"]),
            "runs": int(r["verify_runs"]), "allowed_violations": int(r["allowed_violations"]),
            "upper_bound": num(float(r["upper_bound"])), "power": float(r["power"]), "verdict": str(r["verdict"])}
    return {"roll_limit_deg": req.roll_limit_deg, "epsilon": req.epsilon, "confidence": req.confidence,
            "objective": req.objective, "settle_time_s": result.settle_time, "settle_time_origin": result.settle_origin,
            "runs": result.design_runs, "seed": result.design_seed, "plan": result.design_plan,
            "verify_runs": result.verify_runs, "verify_seed": result.verify_seed, "grid": req.grid,
            "tolerance": req.tolerance, "power_target": req.power, "design_fraction": req.design_fraction, "bounds": result.bounds, "grids": result.grids,
            "runs_simulated": result.runs_simulated,
            "designs": {str(n): int(c) for n, c in result.table.groupby("controller", sort=False).size().items()},
            "certificate": certificate}
