"""escooter: parameter studies and uncertainty analysis for riderless e-scooter balance.

The library behind the ``escooter`` command::

    from escooter_cli import load_scenario, simulate
    result = simulate(load_scenario("studies/paper.yaml"))
    result.summary          # pandas DataFrame, one row per controller
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("escooter")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

from .errors import EscooterError, OutputError, ScenarioError  # noqa: E402
from .scenario import Scenario, dump_scenario, load_scenario, scenario_from_dict  # noqa: E402
from .simulation import SimulationResult, simulate  # noqa: E402

__all__ = [
    "__version__", "EscooterError", "OutputError", "ScenarioError", "Scenario", "SimulationResult",
    "dump_scenario", "load_scenario", "scenario_from_dict", "simulate",
]
