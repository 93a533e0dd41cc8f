"""Every number of the configuration has a unit: in its key's name (``air_max_mg``) or in
its field's metadata (``json_schema_extra={"unit": …}``), read by ``ecu.section.unit_of``."""

from __future__ import annotations

import typing

from pydantic import BaseModel

from ecu.model import DemParameters
from ecu.section import unit_of
from hil.config import HilConfig

OWN_MODULES = ("ecu.config.sections", "hil.config", "ecu.model.dem")
"""The modules of the configuration's sections and of the DEM parameters."""


def _declared_by(model: type[BaseModel], name: str) -> type:
    return next(c for c in model.__mro__ if name in vars(c).get("__annotations__", {}))


def _numeric(annotation: typing.Any) -> bool:
    """A number, a list or pair of numbers, or an optional one (not ``str | int``)."""
    if annotation in (int, float):
        return True
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin is typing.Annotated:
        return _numeric(args[0])
    given = [a for a in args if a is not type(None)]
    return origin is not dict and bool(given) and all(_numeric(a) for a in given)


def _leaves(
    model: type[BaseModel], prefix: str = ""
) -> typing.Iterator[tuple[str, type[BaseModel], str]]:
    for name, info in model.model_fields.items():
        ann = info.annotation
        sub = [
            a
            for a in (typing.get_args(ann) or (ann,))
            if isinstance(a, type) and issubclass(a, BaseModel)
        ]
        if sub:
            yield from _leaves(sub[0], f"{prefix}{name}.")
        elif _numeric(ann):
            yield f"{prefix}{name}", model, name


def test_every_number_of_the_configuration_has_a_unit():
    missing = [
        dotted
        for dotted, model, name in _leaves(HilConfig)
        if _declared_by(model, name).__module__ in OWN_MODULES and not unit_of(model, name)
    ]
    assert missing == []
    checked = [d for d, m, n in _leaves(HilConfig) if _declared_by(m, n).__module__ in OWN_MODULES]
    assert len(checked) > 60


def test_the_unit_comes_from_the_metadata_else_from_the_name():
    from ecu.config import EcuConfig, ObserverConfig, RangeBox
    from hil.config import PlantConfig, ScenarioConfig

    assert unit_of(ObserverConfig, "transport_delay") == "strokes"
    assert unit_of(EcuConfig, "pair_timeout_ms") == "ms"
    assert unit_of(EcuConfig, "request_max_nm") == "N·m"
    assert unit_of(RangeBox, "K") == "–"
    assert unit_of(PlantConfig, "rpm") == "rev/min"
    assert unit_of(ScenarioConfig, "omega") == "rad/stroke"
    assert unit_of(ObserverConfig, "enabled") == ""  # a flag has none
    assert (
        "unit" in HilConfig.model_json_schema()["$defs"]["ScenarioConfig"]["properties"]["torque"]
    )
    assert unit_of(DemParameters, "K") == "–"
    assert unit_of(DemParameters, "d") == "strokes"
