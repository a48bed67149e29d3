"""Distributions, sampling plans and seeds for Monte Carlo studies.

Every random number of a study descends from one ``numpy.random.SeedSequence(seed)``:

* the sampling design (all runs at once, so Latin hypercube and Sobol designs keep their
  structure whatever the chunking): child ``(0,)``, one grandchild per replicate;
* each run's sensor noise: ``SeedSequence(seed, spawn_key=(1, run, controller))``, which
  is exactly ``SeedSequence(seed).spawn(2)[1].spawn(runs)[run].spawn(n)[controller]``, so a
  worker can rebuild any run's stream without the others;
* the choice of the runs whose time series are kept: child ``(2,)``;
* the noise of the nominal run (and of a noisy scenario without uncertainty): ``(3, controller)``;
* a Saltelli design for Sobol indices: child ``(4,)`` (its bootstrap: ``(4, 1)``); its rows
  draw their noise from the streams of their base sample (see :func:`saltelli_design`);
* the subset simulations of rare events: ``(5, controller, event)``;
* the verification seed of ``escooter tune``: ``(6,)``, turned into a new integer seed
  (:func:`escooter_cli.tune.derived_verify_seed`), whose own design and noise streams are
  then independent of those of the design sample.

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

from . import units
from ._fields import field_unit
from .errors import ScenarioError
from .scenario import (FixedDist, LogNormalDist, NormalDist, Scenario, TruncatedNormalDist, UniformDist,
                       field_limits, key_field, plant_value)

DESIGN_KEY, RESERVOIR_KEY, SALTELLI_KEY, RARE_KEY = 0, 2, 4, 5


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
        """CSV column name carrying the unit (``scooter.mass_kg``; a key ending in its unit,
        ``initial.roll_deg``, as it is)."""
        return units.column(self.key, self.unit)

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
        unit = field_unit(field)
        dim = Dimension(key, name, rel, dist, unit)
        (fixed if isinstance(dist, FixedDist) else sampled).append(dim)
    phase = SHIMMY_PHASE_KEY
    dist = scenario.disturbances
    if (dist is not None and dist.shimmy_random_phase and phase not in unc.parameters
            and (dist.shimmy_amplitude_deg != 0 or "disturbances.shimmy_amplitude_deg" in unc.parameters)):
        # every run's own shimmy phase, a key of the design like any sampled one (so the same
        # for every controller of the run, on any number of workers and chunks)
        field, name, rel = key_field(phase)
        sampled.append(Dimension(phase, name, rel, UniformDist(distribution="uniform", low=0.0, high=360.0),
                                 field_unit(field)))
    return sampled, fixed


#: The key of the shimmy's phase, sampled for every run unless ``shimmy_random_phase`` is off.
SHIMMY_PHASE_KEY = "disturbances.shimmy_phase_deg"


def shimmy_notes(scenario: Scenario, dims: list[Dimension]) -> list[str]:
    """The design's note on a shimmy phase it samples without the uncertainty section asking."""
    if any(d.key == SHIMMY_PHASE_KEY for d in dims) and SHIMMY_PHASE_KEY not in scenario.uncertainty.parameters:
        return [f"{SHIMMY_PHASE_KEY}: every run draws its own shimmy phase, uniform on [0, 360) deg, as a key of the "
                f"design (disturbances.shimmy_random_phase)"]
    return []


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


@dataclass(frozen=True)
class Saltelli:
    """Where the rows of a Saltelli design come from (:func:`saltelli_design`).

    Rows are in blocks of ``base_runs``: A, B, then AB_1 ... AB_d (A with column i from B).
    """

    base_runs: int
    block: np.ndarray        # (runs,) 0: A, 1: B, 2 + i: AB_i
    base: np.ndarray         # (runs,) base sample k of the row

    def rows(self, block: int) -> np.ndarray:
        """Row indices of one block, ordered by base sample."""
        return np.arange(block * self.base_runs, (block + 1) * self.base_runs)


@dataclass
class Design:
    """The sampled values of every run (drawn once, for all runs)."""

    runs: int
    seed: int
    plan: str
    dims: list[Dimension]
    fixed: list[Dimension]
    u: np.ndarray | None     # (runs, d) points of the unit cube (None: not kept, make_design)
    values: np.ndarray       # (runs, d) sampled values (factors where relative); a RowFile, read by rows, in a streamed study
    replicate: np.ndarray    # (runs,) replicate index; a ReplicateIndex, read by rows, in a streamed study
    n_replicates: int
    warnings: list[str]
    noise_runs: np.ndarray | None = None   # (runs,) noise stream of each row; None: the row's own index
    saltelli: Saltelli | None = None       # the layout of a Saltelli design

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


#: rows of a random plan's points drawn at a time by a design that does not keep them
DRAW_ROWS = 65_536


class RowFile:
    """A (rows, d) float64 array kept in a file and read back a block at a time: the
    sampled values of a streamed study, which the main process then does not hold, and one
    controller's ranks (a row per ranked column, :func:`escooter_cli.store.streamed_sensitivity`).

    ``rows[a:b]`` reads those rows back (an ndarray, bit for bit what was written),
    :meth:`columns` a block of columns of every row, transposed; :meth:`close` removes the
    file.

    Parameters
    ----------
    path : the file [path] (created, or truncated)
    rows, d : its shape
    what : what it holds, for the message of a file cut short
    """

    def __init__(self, path, rows: int, d: int, what: str = "the sampled values"):
        from pathlib import Path

        self.path = Path(path)
        self.shape = (int(rows), int(d))
        self.what = what
        self._fh = open(self.path, "w+b")

    def __len__(self) -> int:
        return self.shape[0]

    def write(self, at: int, block: np.ndarray) -> None:
        """Rows at:at + len(block)."""
        block = np.ascontiguousarray(block, dtype=np.float64)
        self._fh.seek(at * self.shape[1] * 8)
        self._fh.write(block.data)

    def __getitem__(self, key) -> np.ndarray:
        if not isinstance(key, slice):
            raise TypeError("a RowFile is read by slices of rows")
        if self._fh is None:
            raise ValueError("the sampled values of a finished streamed study are in its runs dataset, not here")
        start, stop, step = key.indices(self.shape[0])
        if step != 1:
            raise TypeError("a RowFile is read by contiguous rows")
        out = np.empty((max(stop - start, 0), self.shape[1]))
        if out.size:
            self._fh.flush()
            self._fh.seek(start * self.shape[1] * 8)
            self._read_into(out)
        return out

    def columns(self, a: int, b: int) -> np.ndarray:
        """Columns a:b of every row, transposed: (b - a, rows), C order, one read per row
        (for a file of a few long rows, such as one ranked column per row, read back a
        block of runs at a time)."""
        out = np.empty((max(b - a, 0), self.shape[0]))
        if out.size:
            one = np.empty(out.shape[0])
            self._fh.flush()
            for r in range(self.shape[0]):
                self._fh.seek((r * self.shape[1] + a) * 8)
                self._read_into(one)
                out[:, r] = one
        return out

    def _read_into(self, out: np.ndarray) -> None:
        if self._fh.readinto(memoryview(out).cast("B")) != out.nbytes:
            raise OSError(f"{self.path}: {self.what} were cut short")

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None
            try:
                self.path.unlink()
            except OSError:
                pass


class ReplicateIndex:
    """The replicate index of every run (runs in replicate order, ``sizes`` each), computed
    for the rows asked for (``index[a:b]``, as ``np.repeat(np.arange(R), sizes)[a:b]``)
    instead of held for the whole study."""

    def __init__(self, sizes: np.ndarray):
        self.ends = np.cumsum(np.asarray(sizes, dtype=np.int64))

    def __len__(self) -> int:
        return int(self.ends[-1]) if self.ends.size else 0

    def __getitem__(self, key) -> np.ndarray:
        if not isinstance(key, slice):
            raise TypeError("a ReplicateIndex is read by slices of rows")
        return np.searchsorted(self.ends, np.arange(*key.indices(len(self))), side="right")


def latin_hypercube_blocks(rng: np.random.Generator, n: int, d: int, rows: int, near):
    """``scipy.stats.qmc.LatinHypercube(d, rng=...).random(n)`` (scrambled, no
    optimisation), given that engine's own generator ``rng`` (its ``rng`` attribute, which
    it spawns from the one it is given): the same numbers from the same draws, yielded ``rows`` rows at
    a time, holding one dimension's permutation, not the n x d points and their
    permutations: its uniform jitter (n x d, drawn row after row from the stream, as scipy
    draws it at once) and each dimension's shuffled strata go to two scratch files beside
    ``near`` [path], removed when the last block is out (or the generator is closed).

    scipy computes (perm - u) / n with perm the shuffled 1..n of each dimension, shuffled
    after every jitter is drawn; so do these, a block of rows at a time."""
    from pathlib import Path

    near = Path(near)
    jitter = RowFile(near.with_name(near.name + ".jitter"), n, d, what="the Latin hypercube's jitter")
    strata = None
    try:
        for a in range(0, n, rows):
            jitter.write(a, rng.uniform(size=(min(rows, n - a), d)))
        strata = RowFile(near.with_name(near.name + ".strata"), d, n, what="the Latin hypercube's strata")
        for i in range(d):
            perm = np.arange(1, n + 1)
            rng.shuffle(perm)
            strata.write(i, perm[None, :].astype(np.float64))
            del perm
        for a in range(0, n, rows):
            b = min(n, a + rows)
            yield (strata.columns(a, b) - jitter[a:b]) / n
    finally:
        jitter.close()
        if strata is not None:
            strata.close()


def make_design(scenario: Scenario, runs: int | None = None, seed: int | None = None,
                keep_points: bool = True, values_file=None) -> Design:
    """Sample every uncertain quantity for every run.

    Latin hypercube and Sobol designs are drawn as ``replicates`` independent randomised
    designs of about runs / replicates points each, so that Monte Carlo standard errors can
    be estimated from the spread of the replicate means.

    ``keep_points=False``: the unit-cube points are mapped to values a block at a time and
    not kept (``u`` is None): a replicate of a Latin hypercube or Sobol design (whose
    points are drawn together), :data:`DRAW_ROWS` rows of a random plan (one stream, drawn
    in order, so the same numbers), so that a streamed study of many runs holds the values
    alone, not the points as well (the values are the same). ``values_file`` [path], with
    ``keep_points=False``: the values go to that file instead (``values`` is then a
    :class:`RowFile`, ``replicate`` a :class:`ReplicateIndex`, both read by rows), so that
    the design's memory is one block's, not the study's.
    """
    unc = scenario.uncertainty
    runs = int(runs if runs is not None else unc.runs)
    seed = int(seed if seed is not None else unc.seed)
    dims, fixed = dimensions(scenario)
    d = len(dims)
    root = np.random.SeedSequence(seed, spawn_key=(DESIGN_KEY,))
    notes: list[str] = shimmy_notes(scenario, dims)
    R = min(unc.replicates, runs) if unc.plan != "random" else 1
    sizes = replicate_sizes(runs, R)
    blocks = []
    if keep_points:
        values = None
    elif values_file is not None:
        values = RowFile(values_file, runs, d)
    else:
        values = np.empty((runs, d))
    at = 0
    try:
        for r, (ss, n_r) in enumerate(zip(root.spawn(R), sizes)):
            rng = np.random.default_rng(ss)
            # a random plan's rows come from one stream in order, a Sobol replicate's from
            # one sequence: drawn a block at a time they are the same numbers as drawn at
            # once; a Latin hypercube replicate's, drawn into files, come back a block at a time
            blocked_lhs = (not keep_points and values_file is not None and unc.plan == "latin_hypercube" and d > 0
                           and n_r > DRAW_ROWS)
            step = DRAW_ROWS if blocked_lhs or (not keep_points and unc.plan in ("random", "sobol")) else n_r
            lhs = latin_hypercube_blocks(qmc.LatinHypercube(d=d, rng=rng).rng, int(n_r), d, DRAW_ROWS,
                                         values_file) if blocked_lhs else None
            sobol = qmc.Sobol(d=d, scramble=True, rng=rng) if unc.plan == "sobol" and d > 0 else None
            for a in range(0, max(int(n_r), 1), max(int(step), 1)):
                n_b = int(min(step, n_r - a))
                if d == 0:
                    block = np.zeros((n_b, 0))
                elif unc.plan == "random":
                    block = rng.random((n_b, d))
                elif lhs is not None:
                    block = next(lhs)
                elif unc.plan == "latin_hypercube":
                    block = qmc.LatinHypercube(d=d, rng=rng).random(n_b)
                else:
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore", UserWarning)  # we issue our own, clearer warning
                        block = sobol.random(n_b)
                if keep_points:
                    blocks.append(block)
                else:  # the values of this block's rows; its points are dropped
                    vals = np.empty_like(block)
                    for j, dim in enumerate(dims):
                        vals[:, j] = inverse_cdf(dim.dist, block[:, j])
                    if isinstance(values, RowFile):
                        values.write(at, vals)
                    else:
                        values[at:at + n_b] = vals
                    del vals
                at += n_b
                del block
    except BaseException:
        if isinstance(values, RowFile):
            values.close()
        raise
    if unc.plan == "sobol" and any(n & (n - 1) for n in sizes):
        notes.append(
            f"sobol: the {R} replicates have {', '.join(sorted({str(int(s)) for s in sizes}))} runs each, not a "
            f"power of two, so the Sobol points lose their balance; use runs = {R} x 2^k "
            f"(for example {R * 2 ** int(np.ceil(np.log2(max(1, runs / R))))})"
        )
    u = None
    if keep_points:
        u = np.concatenate(blocks, axis=0) if blocks else np.zeros((0, d))
        values = np.empty_like(u)
        for j, dim in enumerate(dims):
            values[:, j] = inverse_cdf(dim.dist, u[:, j])
    replicate = ReplicateIndex(sizes) if isinstance(values, RowFile) else np.repeat(np.arange(R), sizes)
    return Design(runs, seed, unc.plan, dims, fixed, u, values, replicate, R, notes)


def saltelli_layout(u_a: np.ndarray, u_b: np.ndarray) -> tuple[np.ndarray, Saltelli, np.ndarray]:
    """Rows of a Saltelli design from two base samples u_a, u_b (N, d) of the unit cube.

    Returns the (N (d + 2), d) points (blocks A, B, AB_1 ... AB_d; AB_i is A with column i
    from B), their layout, and each row's noise stream: A_k and every AB_i,k use stream k,
    B_k uses stream N + k. The total index of input i compares A with AB_i, which must
    differ in input i alone, noise included; the first-order estimator correlates B with
    AB_i, which must share input i alone: were B's noise that of A, it would estimate
    S_i plus the interaction of input i with the noise.
    """
    n, d = u_a.shape
    blocks = [u_a, u_b]
    for i in range(d):
        ab = u_a.copy()
        ab[:, i] = u_b[:, i]
        blocks.append(ab)
    u = np.concatenate(blocks, axis=0)
    block = np.repeat(np.arange(d + 2), n)
    base = np.tile(np.arange(n), d + 2)
    noise_runs = np.where(block == 1, n + base, base)
    return u, Saltelli(n, block, base), noise_runs


def saltelli_design(scenario: Scenario, seed: int | None = None) -> Design:
    """The Saltelli design of ``uncertainty.sobol_indices``: N (d + 2) runs for d sampled keys.

    A and B are the two halves of one scrambled Sobol sequence in 2 d dimensions (Saltelli
    et al. 2010, sec. 5: uncorrelated, and better spread than two independent draws), N a
    power of two so that the points keep their balance.
    """
    unc = scenario.uncertainty
    seed = int(seed if seed is not None else unc.seed)
    dims, fixed = dimensions(scenario)
    d, n = len(dims), int(unc.sobol_indices.base_runs)
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(SALTELLI_KEY,)))
    ab = qmc.Sobol(d=2 * d, scramble=True, rng=rng).random(n)
    u, layout, noise_runs = saltelli_layout(ab[:, :d], ab[:, d:])
    values = np.empty_like(u)
    for j, dim in enumerate(dims):
        values[:, j] = inverse_cdf(dim.dist, u[:, j])
    runs = u.shape[0]
    return Design(runs, seed, "saltelli", dims, fixed, u, values, np.zeros(runs, dtype=np.int64), 1,
                  shimmy_notes(scenario, dims), noise_runs=noise_runs, saltelli=layout)


def study_design(scenario: Scenario, keep_points: bool = True, values_file=None) -> Design:
    """The design of a Monte Carlo study: a Saltelli design with ``sobol_indices``, else
    :func:`make_design` (``keep_points``, ``values_file``: as there; a Saltelli design
    keeps its points)."""
    if scenario.uncertainty.sobol_indices is not None:
        return saltelli_design(scenario)
    return make_design(scenario, keep_points=keep_points, values_file=values_file)


def check_runs_option(scenario: Scenario, runs: int | None) -> None:
    """Refuse --runs for a scenario whose runs follow from its Saltelli design."""
    unc = scenario.uncertainty
    if runs is None or unc is None or unc.sobol_indices is None:
        return
    d = len(dimensions(scenario)[0])
    n = unc.sobol_indices.base_runs
    raise ScenarioError([("--runs", f"cannot be combined with uncertainty.sobol_indices, whose design runs "
                                    f"base_runs x (d + 2) = {n} x {d + 2} = {n * (d + 2)} runs; change base_runs "
                                    f"instead")])


def from_standard_normal(dist, z: np.ndarray) -> np.ndarray:
    """Map standard-normal points to the distribution (the isoprobabilistic transform of
    subset simulation); exact for normal and lognormal, through Phi(z) for the others."""
    z = np.asarray(z, float)
    if isinstance(dist, NormalDist):
        return dist.mean + dist.std * z
    if isinstance(dist, LogNormalDist):
        return dist.median * np.exp(dist.sigma * z)
    return inverse_cdf(dist, stats.norm.cdf(z))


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


def plant_values(scenario: Scenario, design: Design) -> dict[str, np.ndarray]:
    """Per-run values [the key's unit] of the uncertain ``plant.*`` keys (sampled or fixed;
    a relative distribution's factor times the scenario's value)."""
    out = {}
    for dim in design.fixed + design.dims:
        if not dim.key.startswith("plant."):
            continue
        if isinstance(dim.dist, FixedDist):
            x = np.full(design.runs, float(dim.dist.value))
        else:
            x = design.values[:, design.dims.index(dim)].copy()
        if dim.dist.relative:
            x = x * plant_value(scenario.plant, dim.key)
        out[dim.key] = x
    return out


def sampled_plants(scenario: Scenario, design: Design) -> list:
    """The plant model of every run: the scenario's plant with the run's ``plant.*`` values,
    each validated as a scenario's plant is (inertia tensors, the front contact's existence).

    Raises ScenarioError naming the keys and the first run whose plant is not physical.
    """
    from .plants.params import PlantNotPhysical, with_values

    values = plant_values(scenario, design)
    try:
        return with_values(scenario.plant, values, design.runs)
    except PlantNotPhysical as bad:
        err = bad.error.errors()[0]
        where = ".".join(str(x) for x in err["loc"])
        sampled = ", ".join(f"{k} = {x:.6g}" for k, x in bad.values.items())
        msg = err["msg"].removeprefix("Value error, ")
        raise ScenarioError([(f"uncertainty.parameters ({', '.join(values)})",
                              f"run {bad.run} samples a plant that is not physical ({sampled}): "
                              f"plant{'.' + where if where else ''}: {msg}; narrow the distributions")]) from None


def check_sampled_ranges(scenario: Scenario, design: Design, final: dict[str, dict[str, np.ndarray]]) -> None:
    """Reject sampled values outside a key's allowed range (a mass <= 0, say), and sampled
    plants that are not physical (:func:`sampled_plants`).

    ``final`` maps controller name -> {relative key: final per-run values in scenario units};
    the ``plant.*`` keys are checked on their sampled values (the plant is shared by the
    controllers).
    """
    plant = plant_values(scenario, design)
    if plant:
        final = {name: {**vals, **plant} for name, vals in final.items()} or {"": plant}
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
    if plant:
        plants = sampled_plants(scenario, design)
        if scenario.plant.type == "karnopp":
            _check_karnopp_triangle(scenario, plants, final)


def _check_karnopp_triangle(scenario: Scenario, plants: list, final: dict) -> None:
    """Each run's I_yy and I_zz with its roll inertia I_theta must satisfy the triangle inequality."""
    from .plants.params import check_principal_moments

    roll = next((v["scooter.roll_inertia"] for v in final.values() if "scooter.roll_inertia" in v), None)
    for i, pl in enumerate(plants):
        r = float(roll[i]) if roll is not None else scenario.scooter.roll_inertia
        try:
            check_principal_moments((r, pl.pitch_inertia, pl.yaw_inertia), "the roll, pitch and yaw inertias")
        except ValueError as exc:
            raise ScenarioError([("uncertainty.parameters (plant.pitch_inertia, plant.yaw_inertia)",
                                  f"run {i} samples I_theta = {r:.6g}, I_yy = {pl.pitch_inertia:.6g}, "
                                  f"I_zz = {pl.yaw_inertia:.6g} kg m^2: {exc}; narrow the distributions")]) from None
