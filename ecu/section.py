"""The one base of every configuration model: strict types, finite numbers, no unknown key.

A TOML file, a ``--set`` or a JSON input is untrusted: ``true`` is not a number, ``"0.5"``
is not a gain, ``6.0`` is not a cylinder count, ``inf`` is not a timeout. Every section of
the ECU's configuration, the world's, the import mapping, the CAN matrix mapping and the
nonlinear plant's parameters derives from :class:`Section`, so the rule is said once.

Examples
--------
>>> from ecu.section import Section
>>> class Gain(Section):
...     k: float = 1.0
>>> Gain.model_validate({"k": 2}).k
2.0
>>> Gain.model_validate({"k": "0.5"})
Traceback (most recent call last):
...
pydantic_core._pydantic_core.ValidationError: 1 validation error for Gain
k
  Input should be a valid number [type=float_type, input_value='0.5', input_type=str]
...
"""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import BaseModel, BeforeValidator, ConfigDict


class Section(BaseModel):
    """A frozen configuration section: strict types (no bool or string for a number, no
    float for an integer; an integer is taken for a float), finite numbers, unknown keys
    refused."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, strict=True)


def _list_as_tuple(v: Any) -> Any:
    # TOML and JSON have arrays, not tuples: a list of the right length is the pair.
    return tuple(v) if isinstance(v, list) else v


Interval = Annotated[tuple[float, float], BeforeValidator(_list_as_tuple)]
"""A ``(low, high)`` pair of numbers, read from a TOML or JSON array."""

StrokeWindow = Annotated[tuple[int, int], BeforeValidator(_list_as_tuple)]
"""A ``[first, last)`` pair of stroke numbers, read from a TOML or JSON array."""
