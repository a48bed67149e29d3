"""What the input kinds share: degrees, the quintic smooth step, table checks.

The modules of the kinds (:mod:`.paths`, :mod:`.speeds`, :mod:`.steering`) hold each
kind's validation model, its numerics and its words together. The scenario models import
them, so they import only numpy at import time; scipy is imported where it is used.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from ..units import DEG  # noqa: F401 - the kinds convert their degrees with it

#: formats a number for people (the report passes its ``fnum``); see the ``describe`` methods
Num = Callable[[float], str]


def smoothstep(tau):
    """Quintic smoothstep S, its derivative S' and its integral int_0^tau S, clamped to [0, 1].

    S(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 has S' = S'' = 0 at both ends (minimum jerk).
    For tau > 1 the integral continues as tau - 1/2.
    """
    tau = np.asarray(tau, dtype=float)
    c = np.clip(tau, 0.0, 1.0)
    s = c**3 * (10.0 - 15.0 * c + 6.0 * c * c)
    ds = 30.0 * c * c * (1.0 - c) ** 2
    integral = np.where(tau > 1.0, tau - 0.5, c**4 * (2.5 - 3.0 * c + c * c))
    return s, ds, integral


def check_table(times: list[float], values: list[float], tname: str, vname: str) -> None:
    """Refuse a table a cubic spline cannot go through (a model validator's ValueError)."""
    if len(times) != len(values):
        raise ValueError(f"{tname} has {len(times)} entries but {vname} has {len(values)}")
    if len(times) < 4:
        raise ValueError(f"a table needs at least 4 rows for a cubic spline, got {len(times)}")
    for i in range(1, len(times)):
        if not times[i] > times[i - 1]:
            raise ValueError(
                f"{tname} must increase strictly: row {i + 1} has {times[i]} after {times[i - 1]}"
            )
