"""Shared pieces of the scenario models: the strict base model and element ids."""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field

Id = Annotated[str, Field(min_length=1, description="an .inp node or link id")]


def _to_str_id(value: Any) -> Any:
    # YAML reads `node: 5` as an int; ids are strings in EPANET.
    if isinstance(value, bool):
        return value
    if isinstance(value, (int, float)):
        return str(int(value)) if float(value).is_integer() else str(value)
    return value


class Strict(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", populate_by_name=True)
