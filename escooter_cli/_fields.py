"""The base of every validated model: strict, frozen, unknown keys refused, units recorded.

Shared by the scenario models (:mod:`escooter_cli.scenario`), the models of the input kinds
(:mod:`escooter_cli.inputs`) and the plant parameter models (:mod:`escooter_cli.plants.params`).
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field

#: most rows a table (CSV file or inline list) may have; a resolved scenario holds them inline
MAX_TABLE_ROWS = 200_000


class StrictModel(BaseModel):
    """Base: unknown keys rejected, strict types, finite numbers, immutable."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)


def F(default: Any, unit: str, description: str, **constraints: Any) -> Any:
    """A field with its unit recorded for the scenario reference."""
    return Field(default, description=description, json_schema_extra={"unit": unit}, **constraints)


def field_unit(field: Any) -> str:
    """The unit a field records (:func:`F`), or "" for a field that records none."""
    extra = field.json_schema_extra if isinstance(field.json_schema_extra, dict) else {}
    return str(extra.get("unit") or "")
