"""Distributions, sampling plans and seeds for Monte Carlo studies.

Every random number of a study descends from one ``numpy.random.SeedSequence(seed)``:

* the sampling design (all runs at once, so Latin hypercube and Sobol designs keep their
  structure whatever the chunking): child ``(0,)``, one grandchild per replicate;
* each run's sensor noise: ``SeedSequence(seed, spawn_key=(1, run, controller))``, which
  is exactly ``SeedSequence(seed).spawn(2)[1].spawn(runs)[run].spawn(n)[controller]``, so a
  worker can rebuild any run's stream without the others;
* the choice of the runs whose time series are kept: child ``(2,)``;
* the noise of the nominal run (and of a noisy scenario without uncertainty): ``(3, controller)``.

The same scenario and seed therefore give the same numbers on any number of workers and
for any chunk size.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from pydantic import ValidationError
from scipy import stats
from scipy.stats import qmc

from .errors import ScenarioError
from .scenario import (FixedDist, LogNormalDist, NormalDist, Scenario, TruncatedNormalDist, UniformDist,
                       field_limits, key_field)

DESIGN_KEY, RESERVOIR_KEY = 0, 2


@dataclass(frozen=True)
class Dimension:
    """One uncertain scenario key."""

    key: str                 # as written in the scenario
    controller: str | None   # None: scenario level; '*': every controller; else a name
    rel_key: str             # key relative to a controller (kp, estimates.mass) or the key itself
    dist: object             # the validated distribution
    unit: str

    @property
    def column(self) -> str:
        """CSV column name carrying the unit (keys ending in _deg already do)."""
        suffix = {"kg": "kg", "m": "m", "kg m^2": "kgm2", "m/s": "m_s", "N m/rad": "Nm_rad",
                  "N m s/rad": "Nms_rad", "1": "", "deg": "", "deg/s": "", "Hz": "Hz"}.get(self.unit, "")
        return f"{self.key}_{suffix}" if suffix else self.key

    def applies_to(self, name: str) -> bool:
        return self.controller in ("*", name)


def dimensions(scenario: Scenario) -> tuple[list[Dimension], list[Dimension]]:
    """(sampled, fixed) dimensions of a scenario's uncertainty section."""
    unc = scenario.uncertainty
    sampled, fixed = [], []
    if unc is None:
        return sampled, fixed
    for key, dist in unc.parameters.items():
        field, name, rel = key_field(key)
        unit = (field.json_schema_extra or {}).get("unit", "") if isinstance(field.json_schema_extra, dict) else ""
        dim = Dimension(key, name, rel, dist, unit)
        (fixed if isinstance(dist, FixedDist) else sampled).append(dim)
    return sampled, fixed


def inverse_cdf(dist, u: np.ndarray) -> np.ndarray:
    """Map points of (0, 1) to the distribution (inverse transform sampling)."""
    u = np.clip(u, 1e-15, 1.0 - 1e-15)
    if isinstance(dist, UniformDist):
        return dist.low + u * (dist.high - dist.low)
    if isinstance(dist, NormalDist):
        return dist.mean + dist.std * stats.norm.ppf(u)
    if isinstance(dist, TruncatedNormalDist):
        a, b = (dist.low - dist.mean) / dist.std, (dist.high - dist.mean) / dist.std
        return stats.truncnorm.ppf(u, a, b, loc=dist.mean, scale=dist.std)
    if isinstance(dist, LogNormalDist):
        return dist.median * np.exp(dist.sigma * stats.norm.ppf(u))
    if isinstance(dist, FixedDist):
        return np.full_like(u, dist.value)
    raise TypeError(dist)


def replicate_sizes(runs: int, replicates: int) -> np.ndarray:
    base, extra = divmod(runs, replicates)
    return np.array([base + (1 if r < extra else 0) for r in range(replicates)])


@dataclass
class Design:
    """The sampled values of every run (drawn once, for all runs)."""

    runs: int
    seed: int
    plan: str
    dims: list[Dimension]
    fixed: list[Dimension]
    u: np.ndarray            # (runs, d) points of the unit cube
    values: np.ndarray       # (runs, d) sampled values (factors where relative)
    replicate: np.ndarray    # (runs,) replicate index
    n_replicates: int
    warnings: list[str]

    def per_controller(self, name: str):
        """values and factors dicts for :func:`escooter_cli.simulation.build_params`."""
        values, factors = {}, {}
        for d in self.fixed:
            if d.controller is None or d.applies_to(name):
                (factors if d.dist.relative else values)[d.rel_key] = np.asarray(d.dist.value, float)
        for j, d in enumerate(self.dims):
            if d.controller is None or d.applies_to(name):
                (factors if d.dist.relative else values)[d.rel_key] = self.values[:, j]
        return values, factors


def make_design(scenario: Scenario, runs: int | None = None, seed: int | None = None) -> Design:
    """Sample every uncertain quantity for every run.

    Latin hypercube and Sobol designs are drawn as ``replicates`` independent randomised
    designs of about runs / replicates points each, so that Monte Carlo standard errors can
    be estimated from the spread of the replicate means.
    """
    unc = scenario.uncertainty
    runs = int(runs if runs is not None else unc.runs)
    seed = int(seed if seed is not None else unc.seed)
    dims, fixed = dimensions(scenario)
    d = len(dims)
    root = np.random.SeedSequence(seed, spawn_key=(DESIGN_KEY,))
    notes: list[str] = []
    R = min(unc.replicates, runs) if unc.plan != "random" else 1
    sizes = replicate_sizes(runs, R)
    blocks = []
    for r, (ss, n_r) in enumerate(zip(root.spawn(R), sizes)):
        rng = np.random.default_rng(ss)
        if d == 0:
            blocks.append(np.zeros((n_r, 0)))
        elif unc.plan == "random":
            blocks.append(rng.random((n_r, d)))
        elif unc.plan == "latin_hypercube":
            blocks.append(qmc.LatinHypercube(d=d, rng=rng).random(n_r))
        else:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # we issue our own, clearer warning
                blocks.append(qmc.Sobol(d=d, scramble=True, rng=rng).random(n_r))
    if unc.plan == "sobol" and any(n & (n - 1) for n in sizes):
        notes.append(
            f"sobol: the {R} replicates have {', '.join(sorted({str(int(s)) for s in sizes}))} runs each, not a "
            f"power of two, so the Sobol points lose their balance; use runs = {R} x 2^k "
            f"(for example {R * 2 ** int(np.ceil(np.log2(max(1, runs / R))))})"
        )
    u = np.concatenate(blocks, axis=0) if blocks else np.zeros((0, d))
    values = np.empty_like(u)
    for j, dim in enumerate(dims):
        values[:, j] = inverse_cdf(dim.dist, u[:, j])
    replicate = np.repeat(np.arange(R), sizes)
    return Design(runs, seed, unc.plan, dims, fixed, u, values, replicate, R, notes)


def with_runs_and_seed(scenario: Scenario, runs: int | None, seed: int | None) -> Scenario:
    """The scenario with ``uncertainty.runs`` / ``uncertainty.seed`` replaced (the --runs and
    --seed options), validated by the scenario's own rules; ScenarioError names the option."""
    unc = scenario.uncertainty
    if unc is None or (runs is None and seed is None):
        return scenario
    upd = {k: v for k, v in (("runs", runs), ("seed", seed)) if v is not None}
    problems = []
    for key, value in upd.items():
        try:
            type(unc).__pydantic_validator__.validate_assignment(unc.model_copy(), key, value)
        except ValidationError as exc:
            problems.append((f"--{key}", f"{exc.errors()[0]['msg']}, got {value}"))
    if problems:
        raise ScenarioError(problems)
    return scenario.model_copy(update={"uncertainty": unc.model_copy(update=upd)})


def reservoir_runs(seed: int, runs: int, size: int) -> np.ndarray:
    """Indices of the runs whose time series are kept (sorted, chunk-independent)."""
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(RESERVOIR_KEY,)))
    k = min(int(size), runs)
    return np.sort(rng.choice(runs, size=k, replace=False)) if k else np.zeros(0, dtype=np.int64)


def check_sampled_ranges(scenario: Scenario, design: Design, final: dict[str, dict[str, np.ndarray]]) -> None:
    """Reject sampled values outside a key's allowed range (a mass <= 0, say).

    ``final`` maps controller name -> {relative key: final per-run values in scenario units}.
    """
    problems = []
    for dim in design.dims + design.fixed:
        field, _, rel = key_field(dim.key)
        limits = field_limits(field)
        for name, vals in final.items():
            if rel not in vals:
                continue
            x = np.asarray(vals[rel])
            bad = np.zeros(x.shape, bool)
            for op, lim in limits:
                bad |= {"gt": x <= lim, "ge": x < lim, "lt": x >= lim, "le": x > lim}[op]
            if bad.any():
                allowed = ", ".join(f"{ {'gt': '>', 'ge': '>=', 'lt': '<', 'le': '<='}[o]} {v:g}" for o, v in limits)
                problems.append((
                    f"uncertainty.parameters.{dim.key}",
                    f"{int(bad.sum())} of {x.size} sampled values fall outside the allowed range ({allowed}); "
                    f"sampled min {x.min():.4g}, max {x.max():.4g}; use a bounded distribution "
                    f"(uniform, truncated_normal, lognormal)",
                ))
                break
    if problems:
        raise ScenarioError(problems)
