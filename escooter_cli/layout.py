"""Named rows of the engine's tables, each declared once.

A :class:`Layout` is the ordered list of names of a table's rows (or a parameter matrix's
columns). Everything that indexes the table derives from it: the position of a name for
numpy code (``PARAMS.index["mass"]``), a tuple of positions for compiled code
(``K[CONSTANTS.rows.kp, i]``, a compile-time constant), and a tuple of the table's rows as
separate arrays (``acc.theta_max[i]``), which is what the compiled step loop reads and
writes. There is no hand-kept list of index constants to go stale.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np


class Layout:
    """The ordered, unique names of a table's rows.

    Parameters
    ----------
    name : the layout's name, as its module spells it (``"SUMMARY"``); the tuple types it
        makes are found as ``module.name.rows_type`` and ``module.name.views_type``, so that
        numba's on-disk cache can refer to them
    names : the row names, in order
    module : the ``__name__`` of the module that holds the layout as ``name``

    Attributes
    ----------
    names : tuple of str
    index : dict, name -> position
    rows : named tuple of the positions (``rows.mass == index["mass"]``)
    """

    def __init__(self, name: str, names, module: str):
        names = tuple(names)
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise ValueError(f"layout {name}: names given twice: {', '.join(dup)}")
        self.name = name
        self.names = names
        self.index = {n: i for i, n in enumerate(names)}
        self.rows_type = self._tuple_type("rows_type", module)
        self.views_type = self._tuple_type("views_type", module)
        self.rows = self.rows_type(*range(len(names)))

    def _tuple_type(self, kind: str, module: str):
        cls = namedtuple(f"{self.name.title().replace('_', '')}{kind.split('_')[0].title()}", self.names,
                         module=module)
        cls.__qualname__ = f"{self.name}.{kind}"
        return cls

    def __len__(self) -> int:
        return len(self.names)

    def __iter__(self):
        return iter(self.names)

    def __contains__(self, name: object) -> bool:
        return name in self.index

    def table(self, n: int, fill: float = 0.0) -> np.ndarray:
        """A new (len(self), n) table, every entry ``fill``, its rows apart (:func:`staggered`)."""
        return staggered(np.full((len(self), n), fill, dtype=np.float64))

    def views(self, table: np.ndarray):
        """The rows of a (len(self), n) table (each row contiguous) as a named tuple of 1-d views."""
        if table.ndim != 2 or table.shape[0] != len(self) or table.strides[1] != table.itemsize:
            raise ValueError(f"layout {self.name}: expected a table of {len(self)} contiguous rows, "
                             f"got shape {table.shape}")
        return self.views_type(*table)

    def stack(self, columns: dict) -> np.ndarray:
        """A (len(self), n) table from a dict name -> row (arrays or scalars); every name is required."""
        missing = [n for n in self.names if n not in columns]
        extra = [n for n in columns if n not in self.index]
        if missing or extra:
            raise KeyError(f"layout {self.name}: missing {missing}, unknown {extra}")
        rows = np.broadcast_arrays(*(np.asarray(columns[n], dtype=np.float64) for n in self.names))
        return np.ascontiguousarray(np.stack(rows))



#: Entries between the rows of a staggered table (64 bytes, one cache line).
STAGGER = 8


def widened(table: np.ndarray) -> np.ndarray:
    """A C-contiguous copy of a 2-d float table with STAGGER more columns (zeros): its rows
    lie STAGGER entries further apart in memory than their length.

    The step loop reads and writes entry i of some hundred rows at once. With a row length
    of a multiple of 4 KiB (512 or 2048 runs, say) those entries all fall into the same
    sets of the processor's cache and evict each other: the loop ran at 0.6-0.7 of its
    speed at other lengths. Rows STAGGER entries apart fall into different sets. Loops
    over the runs take their count from elsewhere (the state's rows), not these columns.
    """
    table = np.asarray(table, dtype=np.float64)
    rows, n = table.shape
    out = np.zeros((rows, n + STAGGER))
    out[:, :n] = table
    return out


def staggered(table: np.ndarray) -> np.ndarray:
    """The first columns of :func:`widened`: the table itself, each row contiguous, the
    rows STAGGER entries apart."""
    return widened(table)[:, :table.shape[1]]
