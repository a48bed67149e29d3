"""Non-dominated points: the trade-off between two quantities that are both to be small
(peak torque against roll, over a sweep). One helper for the Pareto figure and the report's
table of non-dominated grid points."""

from __future__ import annotations

import numpy as np


def pareto_front(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Indices of the non-dominated points when both ``x`` and ``y`` are to be small.

    A point is on the front when no other point has an ``x`` at most its own and a ``y``
    below its own, or a ``y`` at most its own and an ``x`` below its own; of points equal
    in both, the first is kept. A point with a NaN coordinate is never on the front.

    Parameters
    ----------
    x, y : ndarray
        The two quantities of each point (for example peak torque [N m] and roll [deg]).

    Returns
    -------
    ndarray of int
        Indices into ``x`` and ``y``, by increasing ``x`` (and so decreasing ``y``).
    """
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    order = np.lexsort((y, x))  # by x, then y; stable, so the first of equal points leads
    front, best = [], np.inf
    for i in order:
        if y[i] < best and not np.isnan(x[i]):
            front.append(i)
            best = y[i]
    return np.array(front, dtype=int)
