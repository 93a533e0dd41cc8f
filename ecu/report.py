"""Typed results: dataclasses that cross layers and become JSON in one place.

Every command's result is a dataclass deriving from :class:`Report`. ``to_json()`` gives the
JSON object with the keys in field order (nested reports become objects; NaN and ±inf are
turned into ``null`` by the writer, :func:`ecu.io.write_json`). A field declared with
:func:`optional` is left out of the JSON while it is ``None``, so a key that a run cannot
compute is absent rather than ``null`` (docs/reference/contracts.md). ``from_json`` reads a
report back, e.g. the ECU's report of a node process gathered by the bench.
"""

from __future__ import annotations

import dataclasses
import enum
import types
import typing
from collections.abc import Mapping
from typing import Any, Self

_OMIT = "omit_if_none"


def optional(default: Any = None) -> Any:
    """A report field that is left out of the JSON while it is ``None``."""
    return dataclasses.field(default=default, metadata={_OMIT: True})


def _plain(x: Any) -> Any:
    if isinstance(x, Report):
        return x.to_json()
    if isinstance(x, enum.Enum):
        return x.name
    if isinstance(x, Mapping):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    if hasattr(x, "tolist"):  # numpy arrays and scalars
        return x.tolist()
    return x


class Report:
    """Mixin for report dataclasses: ``to_json()`` and ``from_json()``.

    Examples
    --------
    >>> from dataclasses import dataclass
    >>> from ecu.report import Report, optional
    >>> @dataclass
    ... class Lap(Report):
    ...     strokes: int
    ...     rms_error_nm: float
    ...     note: str | None = optional()  # no key while it is None
    >>> Lap(600, 4.86).to_json()
    {'strokes': 600, 'rms_error_nm': 4.86}
    >>> Lap.from_json({"strokes": 600, "rms_error_nm": 4.86, "note": "dyno", "other": 1})
    Lap(strokes=600, rms_error_nm=4.86, note='dyno')
    """

    def to_json(self) -> dict[str, Any]:
        """The report as plain JSON types, keys in field order."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            v = getattr(self, f.name)
            if v is None and f.metadata.get(_OMIT):
                continue
            out[f.name] = _plain(v)
        return out

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Self:
        """Rebuild a report from its JSON (unknown keys are ignored, nested reports rebuilt)."""
        hints = typing.get_type_hints(cls)
        kwargs: dict[str, Any] = {}
        for f in dataclasses.fields(cls):  # type: ignore[arg-type]
            if f.name not in data:
                continue
            v = data[f.name]
            sub = _report_type(hints.get(f.name))
            kwargs[f.name] = sub.from_json(v) if sub is not None and isinstance(v, Mapping) else v
        return cls(**kwargs)


def _report_type(hint: Any) -> type[Report] | None:
    """The Report class inside ``X`` or ``X | None``, if any."""
    candidates = typing.get_args(hint) if isinstance(hint, types.UnionType) else (hint,)
    for c in candidates:
        if isinstance(c, type) and issubclass(c, Report):
            return c
    return None
