"""The registration mechanism shared by path types, laws, actuators and plants."""

from __future__ import annotations

import pytest

from escooter_cli.registry import Registry


def test_entries_keep_order_parts_and_descriptions():
    reg = Registry("widget")
    reg.add("a", "the first", build=len)

    @reg.register("b", "the second", extra=3)
    class B:
        pass

    assert reg.names() == ["a", "b"]
    assert reg["a"].build("xyz") == 3 and reg["a"].description == "the first"
    assert reg["b"].obj is B and reg["b"].extra == 3
    assert "b" in reg and "c" not in reg and len(reg) == 2
    assert [e.name for e in reg] == ["a", "b"]


def test_unknown_and_repeated_names_are_refused_with_the_known_ones():
    reg = Registry("widget")
    reg.add("a", "x")
    with pytest.raises(KeyError, match="unknown widget 'z'; known: a"):
        reg["z"]
    with pytest.raises(ValueError, match="registered twice"):
        reg.add("a", "again")
    with pytest.raises(AttributeError, match="no 'missing'"):
        reg["a"].missing
