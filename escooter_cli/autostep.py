"""Accuracy-controlled steps: ``time_step: auto``.

The engine integrates with the classical fourth-order Runge-Kutta method at one fixed step.
With ``time_step: auto`` the step of a study is chosen once, before any chunking (so the
results do not depend on chunk sizes or workers), as the largest step h that

* divides the duration, the output interval, the reservoir interval, every controller's
  control period and sensing delay, and lands on every breakpoint of the inputs (the
  corners of triangle, step, ramp and trapezoid profiles, the knots of tables, the ends
  of a lane change and of a track's pieces, where a derivative of the inputs jumps and
  RK4 would lose its order): h = L / k for a whole k, L the largest common step of these
  times (:func:`time_lattice`);
* passes the step check of :mod:`escooter_cli.stepcheck` (every mode inside RK4's
  stability region, |lambda h| below its accuracy limit), the same check as for a given
  step;
* keeps max |theta| [rad], max |theta_dot| [rad/s] and every bound of the nominal run of
  every controller within ``analysis.step_tolerance_rad`` (default 1e-6) of a converged
  reference, with the same falls.

The reference is RK4 on the same lattice at a step h_r small enough that halving it moves
none of these quantities by more than a tenth of the tolerance; the values at h_r / 2 are
the reference. For an order p >= 1 the error of the finer solution is at most the
difference (|e(h/2)| = |d| / (2^p - 1)), so the reference is within a tenth of the
tolerance of the converged values, and a candidate within nine tenths of the reference is
within the tolerance. Sampled maxima converge with order 2 only (a peak between two step
points), which is why the difference and not an order-4 extrapolation is used.

One step serves every controller of a study (they share the input grid); the step chosen
for each controller alone is reported beside it. Continuous-time control with sensor
noise draws a sample every step, so its noise depends on the step: ``time_step: auto`` is
refused for it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from .errors import ScenarioError
from .scenario import MAX_STEPS, Scenario

#: share of the tolerance left to the reference's own error
REFERENCE_SHARE = 0.1
#: times are placed on the lattice when they are fractions with denominators up to this [1/s]
MAX_DENOMINATOR = 10**6
#: the reference's first step is at most this [s] (it is halved until it has converged)
REFERENCE_START = 1e-3
#: halvings of the reference's step before the choice gives up (1/16 of the first step)
MAX_HALVINGS = 4


@dataclass(frozen=True)
class StepChoice:
    """The outcome of :func:`choose_step`.

    Attributes
    ----------
    time_step : the chosen step [s]
    lattice : L, the largest step dividing every time of the study [s]
    reference_step : the step of the converged reference [s]
    per_controller : the largest tested step each controller passes alone [s]
    deviation : per controller, the largest |value - reference| at the chosen step [rad, rad/s]
    tolerance : the tolerance [rad, rad/s]
    off_lattice : input breakpoints no step of the lattice lands on (times [s])
    """

    time_step: float
    lattice: float
    reference_step: float
    per_controller: dict
    deviation: dict
    tolerance: float
    off_lattice: tuple = ()

    def note(self) -> str:
        own = ", ".join(f"{k} {v * 1e3:.4g} ms" for k, v in self.per_controller.items())
        worst = max(self.deviation.values()) if self.deviation else 0.0
        text = (f"time_step auto: {self.time_step * 1e3:.4g} ms (each controller alone: {own}); max |theta|, "
                f"max |theta_dot| and the bounds within {worst:.2g} of a reference at {self.reference_step * 1e3:.4g} "
                f"ms (tolerance {self.tolerance:g})")
        if self.off_lattice:
            text += (f"; {len(self.off_lattice)} input breakpoint(s) fall between steps (first at "
                     f"{self.off_lattice[0]:.6g} s)")
        return text


def _fraction(t: float) -> Fraction | None:
    """t as a fraction with a denominator up to MAX_DENOMINATOR, when it is one (to round-off)."""
    f = Fraction(t).limit_denominator(MAX_DENOMINATOR)
    # a real number is within about 1 / (q MAX_DENOMINATOR) of some p / q: ask for round-off only
    return f if abs(float(f) - t) <= 4e-16 * max(1.0, abs(t)) else None


def _common_step(values: list[Fraction]) -> Fraction:
    """The largest L with every value a whole multiple of L."""
    den = math.lcm(*(v.denominator for v in values))
    return Fraction(math.gcd(*(v.numerator * (den // v.denominator) for v in values)), den)


def time_lattice(scenario: Scenario, planner) -> tuple[Fraction, tuple[float, ...]]:
    """L [s], the largest step dividing the study's times, and the input breakpoints that no
    step divides (their times [s]; they are not fractions with small denominators).

    Raises :class:`ScenarioError` for a study time (duration, intervals, control periods,
    delays) that is not such a fraction.
    """
    times = [("duration", scenario.duration), ("analysis.output_interval", scenario.analysis.output_interval)]
    if scenario.uncertainty is not None:
        times.append(("uncertainty.reservoir_interval", scenario.uncertainty.reservoir_interval))
    for c in scenario.controllers:
        if c.delay > 0:
            times.append((f"controllers.{c.name}.delay", c.delay))
    required = []
    for key, t in times:
        f = _fraction(float(t))
        if f is None:
            raise ScenarioError([(key, f"time_step: auto needs {t} s to be a fraction of a second with a denominator "
                                       f"up to {MAX_DENOMINATOR:,}; give a time_step")])
        required.append(f)
    for c in scenario.controllers:
        if c.control_rate_hz is not None:
            f = _fraction(float(c.control_rate_hz))
            if f is None or f == 0:
                raise ScenarioError([(f"controllers.{c.name}.control_rate_hz",
                                      f"time_step: auto needs the update period 1 / {c.control_rate_hz} Hz as a "
                                      f"fraction of a second; give a time_step")])
            required.append(1 / f)
    marks, off = [], []
    for t in planner.breakpoints(scenario.duration):
        f = _fraction(t)
        (marks if f is not None else off).append(f if f is not None else t)
    return _common_step(required + marks), tuple(off)


def _shimmy_refusal(scenario: Scenario) -> None:
    dist = scenario.disturbances
    unc = scenario.uncertainty
    sampled = unc is not None and "disturbances.shimmy_amplitude_deg" in unc.parameters
    if dist is not None and (dist.shimmy_amplitude_deg != 0 or sampled):
        raise ScenarioError([("time_step", "auto: the bounds of a shimmying run take C's supremum at the step "
                                           "points, which meet the shimmy's oscillation at other phases at every "
                                           "step, so they converge too slowly for the step search; give a time_step "
                                           "(at least 40 steps per period of the shimmy)")])


def _noise_refusal(scenario: Scenario) -> None:
    unc = scenario.uncertainty
    sampled = set(unc.parameters) if unc is not None else set()
    for c in scenario.controllers:
        noisy = c.measurement.has_noise() or any(
            "noise_std" in k and (k.startswith(f"controllers.{c.name}.") or k.startswith("controllers.*."))
            for k in sampled)
        if noisy and c.control_rate_hz is None:
            raise ScenarioError([("time_step", f"auto: controller {c.name} has sensor noise under continuous-time "
                                               f"control, which draws a sample every step, so its noise would "
                                               f"change with the step; set control_rate_hz or give a time_step")])


def _quantities(scenario: Scenario, h: float, lattice: float):
    """(values (n_ctrl, k), fallen (n_ctrl,), names (k,)) of the nominal runs at step h, or
    None when the step check refuses h or finds it inaccurate."""
    from .simulation import simulate

    sc = scenario.model_copy(update={"time_step": h})
    sc._step_lattice = lattice
    try:
        res = simulate(sc)
    except ScenarioError:
        return None  # a step beyond RK4's stability region (refused by the step check)
    if not res.prepared.step.trusted.all():
        return None
    summ = res.summary
    vals = [summ["theta_max_rad"].to_numpy(float), summ["theta_dot_max_rad_s"].to_numpy(float)]
    names = ["max |theta|", "max |theta_dot|"]
    b = res.bounds
    for key, g in b.groupby(["quantity", "family", "supremum"], sort=True):  # rows: the controllers in order
        vals.append(g["bound"].to_numpy(float))
        names.append("the {} {} bound of {}".format(key[1], key[2].replace("_", " "), key[0]))
    fallen = summ["fallen"].to_numpy(bool) if "fallen" in summ else np.zeros(len(summ), bool)
    return np.column_stack(vals), fallen, names


def _deviation(a, b) -> np.ndarray:
    """Per controller, the largest |a - b| over the quantities; inf where one is nan and
    the other not (a bound available at one step only)."""
    both = np.isnan(a) & np.isnan(b)
    d = np.where(both, 0.0, np.abs(a - b))
    return np.nanmax(np.where(np.isnan(d), np.inf, d), axis=1)


def _no_reference(coarse, fine, h: float, tol: float, off) -> str:
    """Why no converged reference was found, in one line."""
    text = f"auto: no converged reference down to a step of {h:.3g} s"
    if coarse is not None and fine is not None:
        d = np.abs(coarse[0] - fine[0])
        d = np.where(np.isnan(coarse[0]) & np.isnan(fine[0]), 0.0, np.where(np.isnan(d), np.inf, d))
        j, k = np.unravel_index(int(np.argmax(d)), d.shape)
        text += f": {fine[2][k]} still moved by {d[j, k]:.3g} when the step was halved (tolerance {tol:g})"
    if off:
        text += (f"; {len(off)} input breakpoint(s) fall between the steps of every grid (first at t = {off[0]:.6g} s), "
                 f"where RK4 and the sampled peaks lose their order")
    return text + "; raise analysis.step_tolerance_rad or give a time_step"


def _divisors(limit: int):
    """k = 1, 2, 3, ... up to limit, thinning out geometrically (steps L / k)."""
    ks = sorted({max(1, int(round(1.25**n))) for n in range(0, 200)} | {1, 2, 3, 4})
    return [k for k in ks if k <= limit]


def choose_step(scenario: Scenario) -> StepChoice:
    """The step of ``time_step: auto`` for a scenario (see the module docstring)."""
    from .inputs import Planner

    _noise_refusal(scenario)
    _shimmy_refusal(scenario)
    tol = float(scenario.analysis.step_tolerance_rad)
    L, off = time_lattice(scenario, Planner(scenario.inputs))
    duration = Fraction(scenario.duration).limit_denominator(MAX_DENOMINATOR)
    k_min = max(1, math.ceil(duration / L / MAX_STEPS))  # at most MAX_STEPS steps

    def step(k: int) -> float:
        return float(L / k)

    # the converged reference: halve until halving moves nothing by more than tol / 10
    k_ref = max(k_min, math.ceil(L / Fraction(REFERENCE_START)))
    coarse = _quantities(scenario, step(k_ref), float(L))
    for halving in range(MAX_HALVINGS + 1):
        fine = None
        if duration / (L / (2 * k_ref)) <= MAX_STEPS:
            fine = _quantities(scenario, step(2 * k_ref), float(L))
        if coarse is not None and fine is not None and np.array_equal(coarse[1], fine[1]) and \
                np.all(_deviation(coarse[0], fine[0]) <= REFERENCE_SHARE * tol):
            break
        if fine is None or halving == MAX_HALVINGS:
            raise ScenarioError([("time_step", _no_reference(coarse, fine, step(2 * k_ref), tol, off))])
        k_ref, coarse = 2 * k_ref, fine
    ref, ref_fallen = fine[0], fine[1]
    names = [c.name for c in scenario.controllers]
    own: dict = {}
    for k in _divisors(k_ref) + [k_ref]:
        if k < k_min:
            continue
        got = coarse if k == k_ref else _quantities(scenario, step(k), float(L))
        if got is None:
            continue
        dev = np.where(got[1] == ref_fallen, _deviation(got[0], ref), np.inf)
        ok = dev <= (1.0 - REFERENCE_SHARE) * tol
        for name, good in zip(names, ok):
            if good and name not in own:
                own[name] = step(k)
        if ok.all():
            return StepChoice(step(k), float(L), step(2 * k_ref), own, dict(zip(names, dev.tolist())), tol, off)
    raise AssertionError("the reference's own coarse step passes by construction")  # pragma: no cover


def resolve(scenario: Scenario) -> tuple[Scenario, StepChoice | None]:
    """The scenario with ``time_step: auto`` replaced by the chosen step, and the choice
    (None when the scenario gives its step)."""
    if scenario.time_step != "auto":
        return scenario, None
    choice = choose_step(scenario)
    out = scenario.model_copy(update={"time_step": choice.time_step})
    out._step_choice = choice  # kept by model_copy: the outputs' notes state the choice
    out._step_lattice = choice.lattice  # the settle time on the lattice, as in the choice
    return out, choice
