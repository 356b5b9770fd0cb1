"""Field types and the strict base model every config section shares."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field


def _not_bool(value):
    # YAML reads yes/no/true/false as booleans, and pydantic would take True as 1: a number
    # key set to "yes" is a mistake, not 1.
    if isinstance(value, bool):
        raise ValueError(f"must be a number, got {value!r}")
    return value


_NoBool = BeforeValidator(_not_bool)
Positive = Annotated[float, _NoBool, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, _NoBool, Field(ge=0, allow_inf_nan=False)]
Finite = Annotated[float, _NoBool, Field(allow_inf_nan=False)]
Percent = Annotated[float, _NoBool, Field(ge=0, le=100, allow_inf_nan=False)]
Index = Annotated[int, _NoBool, Field(ge=0)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=False, frozen=False)
