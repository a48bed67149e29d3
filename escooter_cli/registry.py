"""One point of registration for each kind of interchangeable part.

Path types, speed and steering profiles, control laws, actuators and plant models are each
a :class:`Registry`: a map from the kind's name (the ``type:`` a scenario writes) to its
entry, which carries the implementation and a description in words. Adding a kind means
adding one entry where the kind is implemented; everything that lists, builds or describes
the kinds reads the registry instead of keeping a parallel list.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Iterator


@dataclass(frozen=True)
class Entry:
    """A registered kind: its name, a description in words, and its parts (``impl``)."""

    name: str
    description: str
    impl: dict[str, Any] = field(default_factory=dict)

    def __getattr__(self, item: str) -> Any:
        try:
            return self.impl[item]
        except KeyError:
            raise AttributeError(f"{self.name!r} has no {item!r}") from None


class Registry:
    """Named entries of one kind (``what``: "path type", "plant", ...), in registration order."""

    def __init__(self, what: str):
        self.what = what
        self._entries: dict[str, Entry] = {}

    def add(self, name: str, description: str, **impl: Any) -> Entry:
        """Register ``name``; a second registration of the same name is a programming error."""
        if name in self._entries:
            raise ValueError(f"{self.what} {name!r} is registered twice")
        entry = Entry(name, description, dict(impl))
        self._entries[name] = entry
        return entry

    def register(self, name: str, description: str, **impl: Any) -> Callable:
        """Decorator form: the decorated object becomes the entry's ``impl["obj"]``."""

        def deco(obj):
            self.add(name, description, obj=obj, **impl)
            return obj

        return deco

    def __getitem__(self, name: str) -> Entry:
        try:
            return self._entries[name]
        except KeyError:
            raise KeyError(f"unknown {self.what} {name!r}; known: {', '.join(self._entries) or 'none'}") from None

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __iter__(self) -> Iterator[Entry]:
        return iter(self._entries.values())

    def __len__(self) -> int:
        return len(self._entries)

    def names(self) -> list[str]:
        return list(self._entries)
