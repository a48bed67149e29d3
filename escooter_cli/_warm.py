"""Imported by the fork server of local worker processes: loads the engine's compiled
kernels once, so that every worker forks with them already in (shared) memory.

The fork server is started with SIGINT blocked (:class:`escooter_cli.executor.ProcessExecutor`),
so a Ctrl-C while this module is being imported is left to the main process, which stops
the study, instead of ending here in a traceback."""

import numpy as np

from . import chunks, engine


def _warm() -> None:
    grid = engine.InputGrid(0.001, 2, *(np.zeros(5) for _ in range(4)))
    row = np.zeros(engine.N_PARAMS)
    for name, value in (("mass", 1.0), ("com_height", 1.0), ("wheelbase", 1.0), ("est_wheelbase", 1.0),
                        ("est_mass", 1.0), ("est_com_height", 1.0), ("speed_scale", 1.0), ("kp", 1.0),
                        ("kd", 1.0), ("fall_angle", 1.0), ("gravity", 1.0), ("alpha", 1.0)):
        row[engine.P[name]] = value
    engine.run_batch(grid, row[None])


_warm()
__all__ = ["chunks"]
