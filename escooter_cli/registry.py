"""One point of registration for each kind of interchangeable part.

Path types, speed and steering profiles, control laws, actuators and plant models are each
a :class:`Registry`: a map from the kind's name (the ``type:`` a scenario writes) to its
entry, which carries the implementation and a description in words. Adding a kind means
adding one entry where the kind is implemented; everything that lists, builds or describes
the kinds reads the registry instead of keeping a parallel list.

A family whose kinds each have a validation model of their own (paths, speed and steering
profiles) registers the model as the entry's ``model`` part; :meth:`Registry.union` then
gives the scenario's discriminated union of them, and :meth:`Registry.literal` the
``Literal`` of the names for a family that shares one model (laws, actuators).
"""

from __future__ import annotations

import typing
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator, Literal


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

    def register(self, name: str, description: str, *, part: str = "obj", **impl: Any) -> Callable:
        """Decorator form: the decorated object becomes the entry's ``impl[part]`` (``obj``
        unless said otherwise, e.g. ``part="model"`` for a validation model)."""

        def deco(obj):
            self.add(name, description, **{part: obj}, **impl)
            return obj

        return deco

    def __getitem__(self, name: str) -> Entry:
        try:
            return self._entries[name]
        except KeyError:
            raise KeyError(f"unknown {self.what} {name!r}; known: {', '.join(self._entries) or 'none'}") from None

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and name in self._entries

    def __iter__(self) -> Iterator[Entry]:
        return iter(self._entries.values())

    def __len__(self) -> int:
        return len(self._entries)

    def names(self) -> list[str]:
        return list(self._entries)

    def literal(self) -> Any:
        """``Literal[name, ...]`` of the registered names, in registration order (for a field
        such as ``law`` or ``actuator.type`` whose kinds share one model)."""
        if not self._entries:
            raise ValueError(f"no {self.what} is registered")
        return Literal[tuple(self._entries)]

    def union(self, tag: str = "type", part: str = "model") -> Any:
        """The pydantic discriminated union of the entries' models (``impl[part]``), in
        registration order, discriminated by the field ``tag``.

        Each model's ``tag`` field must be ``Literal[name]`` of its own entry, so that the
        name a scenario writes and the model that validates it cannot drift apart.
        """
        from pydantic import Field  # only families of validation models need pydantic

        models = []
        for entry in self:
            model = entry.impl.get(part)
            if model is None:
                raise TypeError(f"{self.what} {entry.name!r} has no {part!r} to put into a union")
            f = getattr(model, "model_fields", {}).get(tag)
            if f is None or typing.get_origin(f.annotation) is not Literal \
                    or typing.get_args(f.annotation) != (entry.name,):
                raise TypeError(f"{self.what} {entry.name!r}: {getattr(model, '__name__', model)}.{tag} must be "
                                f"Literal[{entry.name!r}]")
            models.append(model)
        if not models:
            raise ValueError(f"no {self.what} is registered")
        if len(models) == 1:  # a union of one is its member (pydantic discriminates unions only)
            return models[0]
        return typing.Annotated[typing.Union[tuple(models)], Field(discriminator=tag)]

