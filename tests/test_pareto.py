"""The non-dominated points of a sweep (escooter_cli.pareto), against their definition."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from escooter_cli.pareto import pareto_front


def front_by_definition(x, y) -> list[int]:
    """Every pair compared: i is on the front unless some j is at least as small in both and
    smaller in one, or equal in both and earlier; NaN points take no part. By increasing x."""
    n = len(x)
    ok = [not (np.isnan(x[i]) or np.isnan(y[i])) for i in range(n)]
    front = []
    for i in range(n):
        if not ok[i]:
            continue
        dominated = any(ok[j] and j != i and x[j] <= x[i] and y[j] <= y[i]
                        and (x[j] < x[i] or y[j] < y[i] or j < i) for j in range(n))
        if not dominated:
            front.append(i)
    return sorted(front, key=lambda i: (x[i], y[i]))


values = st.one_of(st.integers(0, 6).map(float), st.floats(0, 10, allow_nan=False), st.just(float("nan")))


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(values, values), max_size=25))
def test_the_front_is_every_point_no_other_dominates(points):
    x = np.array([p[0] for p in points], dtype=float)
    y = np.array([p[1] for p in points], dtype=float)
    assert pareto_front(x, y).tolist() == front_by_definition(x, y)


def test_a_trade_off_by_hand():
    # torque, roll: (1, 9) (2, 5) (3, 5) (4, 1) (5, 0.5) (2, 7) (6, 0.5)
    x = np.array([1, 2, 3, 4, 5, 2, 6], dtype=float)
    y = np.array([9, 5, 5, 1, 0.5, 7, 0.5])
    assert pareto_front(x, y).tolist() == [0, 1, 3, 4]
    assert pareto_front(np.array([]), np.array([])).tolist() == []
