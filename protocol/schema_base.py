"""Building blocks of the scenario schema, shared by :mod:`platoon.protocol.scenario` and
:mod:`platoon.protocol.faults`: strict field types, the frozen base model, and the error that
names the field at fault.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Annotated, Any

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, Strict, ValidationInfo

__all__ = [
    "CONTEXT_TOML",
    "FieldError",
    "FiniteFloat",
    "NonNegativeFloat",
    "PositiveFloat",
    "Row4",
    "SchemaModel",
    "Vec2",
    "reject_python_names",
]

# ---------------------------------------------------------------------------------------
# Field types
# ---------------------------------------------------------------------------------------

#: A finite float. TOML integers are accepted; booleans, strings, nan and inf are not.
FiniteFloat = Annotated[float, Strict(), Field(allow_inf_nan=False)]
PositiveFloat = Annotated[FiniteFloat, Field(gt=0)]
NonNegativeFloat = Annotated[FiniteFloat, Field(ge=0)]


def _check_pair(value: Any) -> Any:
    """Give a clear message for an array that is not exactly ``[x, y]``."""
    if isinstance(value, list | tuple) and len(value) != 2:
        raise ValueError(f"must be [x, y] (exactly 2 numbers), got {len(value)} items")
    return value


#: A point or vector of the plane, ``[x, y]`` in TOML.
Vec2 = Annotated[tuple[FiniteFloat, FiniteFloat], BeforeValidator(_check_pair)]
Row4 = tuple[FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat]

# Validation-context flag that parse_scenario sets: the input is a TOML file, so the
# Python names of aliased fields (``from_``, ``robots``, ``schema_version``) are unknown keys.
CONTEXT_TOML = "toml"


class FieldError(ValueError):
    """A validation error that knows which field, relative to its model, is wrong.

    Parameters
    ----------
    path : str
        Dotted path of the field, relative to the model whose validator raises, e.g.
        ``"high"`` or ``"robot[1] (f1).follows"``.
    message : str
        What is wrong, without the path.
    """

    def __init__(self, path: str, message: str) -> None:
        super().__init__(f"{path}: {message}")
        self.path = path
        self.message = message


class SchemaModel(BaseModel):
    """Base of every schema model: frozen, unknown keys rejected."""

    model_config = ConfigDict(
        frozen=True,
        extra="forbid",
        validate_by_alias=True,
        validate_by_name=True,
    )


def reject_python_names(data: Any, info: ValidationInfo, names: Mapping[str, str]) -> Any:
    """In a TOML file, reject the Python attribute names of aliased fields.

    ``validate_by_name`` lets Python code write ``ExponentialOffset(from_=...)``; a file
    must still use the TOML key (``from``), so ``from_`` there is an unknown key.
    """
    if isinstance(data, Mapping) and info.context and info.context.get(CONTEXT_TOML):
        for python_name, toml_key in names.items():
            if python_name in data:
                raise FieldError(python_name, f"unknown key (the TOML key is '{toml_key}')")
    return data
