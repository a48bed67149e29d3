"""Layouts: the named rows of the engine's tables, declared once."""

from __future__ import annotations

import numpy as np
import pytest

from escooter_cli.layout import STAGGER, Layout, staggered, widened


def test_layout_rows_views_and_tables():
    lay = Layout("LAY", ("a", "b", "c"), __name__)
    assert lay.rows == (0, 1, 2) and lay.rows.b == 1 == lay.index["b"]
    table = lay.table(4)
    views = lay.views(table)
    views.c[2] = 5.0  # a view writes through to its table
    assert table[2, 2] == 5.0 and views.a.shape == (4,)
    assert np.array_equal(lay.stack({"a": 1.0, "b": np.arange(3.0), "c": 2.0}), [[1, 1, 1], [0, 1, 2], [2, 2, 2]])
    with pytest.raises(KeyError, match="missing"):
        lay.stack({"a": 1.0})
    with pytest.raises(ValueError, match="given twice: a"):
        Layout("BAD", ("a", "b", "a"), __name__)
    with pytest.raises(ValueError, match="table of 3 contiguous rows"):
        lay.views(np.zeros((2, 4)))


def test_staggered_tables_hold_the_table_with_rows_apart():
    """Rows of a staggered table are contiguous and STAGGER entries further apart than their
    length (so that entry i of many rows does not fall into one cache set)."""
    t = np.arange(12.0).reshape(3, 4)
    s = staggered(t)
    assert np.array_equal(s, t) and s.strides == ((4 + STAGGER) * 8, 8)
    w = widened(t)
    assert w.flags.c_contiguous and w.shape == (3, 4 + STAGGER)
    assert np.array_equal(w[:, :4], t) and not w[:, 4:].any()
