"""A reference solution: one run integrated by ``scipy.integrate.solve_ivp``.

It evaluates the planner's input functions at whatever times the adaptive solver asks
for and calls the engine's compiled right-hand side (:func:`escooter_cli.engine.reference_rhs`,
the kernel's own functions), so it checks the fixed-step integration and the input grid,
not a second copy of the model. Used by the tests and the benchmark.
"""

from __future__ import annotations

from scipy.integrate import solve_ivp

from . import engine
from .errors import SimulationError


def closed_loop_rhs(planner, row):
    """f(t, [theta, theta_dot]) for one parameter row, inputs evaluated at t."""
    accel = engine.reference_rhs(row)

    def rhs(t, y):
        sig = planner.signals(t)
        acc = accel((sig.v, sig.v_dot, sig.x, sig.y), y[0], y[1])[0]
        return (y[1], acc)

    return rhs


def solve_reference(planner, row, duration: float, t_eval=None, rtol=1e-10, atol=1e-12, method="RK45"):
    """Integrate one run with solve_ivp; returns the solver's result object.

    Raises
    ------
    SimulationError
        When the solver fails ("solve_ivp failed: " + its message).
    """
    y0 = [float(row[engine.P["theta0"]]), float(row[engine.P["theta_dot0"]])]
    sol = solve_ivp(closed_loop_rhs(planner, row), (0.0, duration), y0, method=method, rtol=rtol, atol=atol,
                    t_eval=t_eval, dense_output=t_eval is None)
    if not sol.success:
        raise SimulationError("solve_ivp failed: " + sol.message)
    return sol
