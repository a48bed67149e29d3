"""An uncertainty study as ``escooter simulate`` runs it: the Monte Carlo runs (a Saltelli
design with ``sobol_indices``), then the rare-event estimates of ``rare_events``."""

from __future__ import annotations

from .montecarlo import MonteCarloResult, run_montecarlo
from .rare import RareEventResult, run_rare_events
from .scenario import Scenario
from .uncertainty import check_runs_option, dimensions


def design_runs(scenario: Scenario, runs: int | None = None) -> int:
    """Runs of the Monte Carlo part: base_runs x (d + 2) with sobol_indices, else runs."""
    unc = scenario.uncertainty
    if unc.sobol_indices is not None:
        return unc.sobol_indices.base_runs * (len(dimensions(scenario)[0]) + 2)
    return int(runs if runs is not None else unc.runs)


def run_study(scenario: Scenario, runs: int | None = None, seed: int | None = None, executor=None,
              chunk_size: int | None = None, progress=None, store=None,
              after_runs=None) -> tuple[MonteCarloResult, RareEventResult | None]:
    """The Monte Carlo study and, with ``uncertainty.rare_events``, the rare-event estimates
    (their notes join the study's). ``progress(done, total)``; while the rare-event runs,
    whose number is not known in advance, go on, total is the runs done so far. ``store``:
    stream the per-run rows to a Parquet dataset in that directory; ``after_runs``: called
    once the Monte Carlo runs are done (both: see :func:`escooter_cli.montecarlo.run_montecarlo`)."""
    check_runs_option(scenario, runs)
    mc = run_montecarlo(scenario, runs=runs, seed=seed, executor=executor, chunk_size=chunk_size, progress=progress,
                        store=store, after_runs=after_runs)
    rare = None
    if mc.scenario.uncertainty.rare_events is not None:
        first = mc.design.runs

        def rare_progress(done, _total):
            if progress:
                progress(first + done, first + done)

        rare = run_rare_events(mc.scenario, executor=executor, chunk_size=chunk_size, progress=rare_progress)
        mc.notes.extend(rare.notes)
    return mc, rare
