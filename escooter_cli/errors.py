"""Exceptions the command line turns into one-line messages and exit code 2."""

from __future__ import annotations


class EscooterError(Exception):
    """Base class for errors a user can fix (bad input, refused output directory)."""


class ScenarioError(EscooterError):
    """A scenario that cannot be used, with one ``(field path, message)`` per problem.

    Parameters
    ----------
    problems : list of (str, str)
        Field path in dotted form (``controllers.PD.kd``) and what is wrong with it.
    source : str, optional
        File the scenario came from, used as a prefix in messages.
    """

    def __init__(self, problems: list[tuple[str, str]], source: str | None = None):
        self.problems = list(problems)
        self.source = source
        super().__init__(self.message())

    def lines(self) -> list[str]:
        prefix = f"{self.source}: " if self.source else ""
        return [f"{prefix}{path}: {msg}" if path else f"{prefix}{msg}" for path, msg in self.problems]

    def message(self) -> str:
        return "\n".join(self.lines())


class OutputError(EscooterError):
    """An output directory that may not be written (not ours, or exists without --force)."""


class SimulationError(EscooterError):
    """A run that cannot be carried out as configured."""
