"""escooter: parameter studies and uncertainty analysis for riderless e-scooter balance.

The library behind the ``escooter`` command::

    from escooter_cli import load_scenario, simulate
    result = simulate(load_scenario("studies/paper.yaml"))
    result.summary          # pandas DataFrame, one row per controller

Names are imported on first use, so that worker processes importing only the engine
do not load pandas, pydantic or matplotlib.
"""

from importlib import import_module
from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("escooter")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

_LAZY = {
    "EscooterError": "errors", "OutputError": "errors", "ScenarioError": "errors",
    "Scenario": "scenario", "dump_scenario": "scenario", "load_scenario": "scenario",
    "scenario_from_dict": "scenario",
    "SimulationResult": "simulation", "simulate": "simulation",
    "MonteCarloResult": "montecarlo", "run_montecarlo": "montecarlo",
}

__all__ = ["__version__", *_LAZY]


def __getattr__(name):
    if name in _LAZY:
        value = getattr(import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(__all__)
