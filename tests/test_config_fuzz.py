"""Configuration fuzz: every key of the configuration × a set of hostile values.

Each value is either refused with one line (:class:`ConfigError`) or gives a configuration
on which the closed loop runs with finite figures and every command inside the actuator
limits, moving no faster than the rate limit. Numbers are strict: a bool, a string or a
float for an integer is refused, whatever the key.
"""

from __future__ import annotations

import copy
import importlib
import json
import math
import types
import typing
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pydantic import ValidationError

from ecu.cli import main as ecu_main
from ecu.config import Config, build_config, load_config
from ecu.errors import ConfigError
from ecu.section import Section
from ecu.tuning.box import UncertaintyBox
from hil.config import HilConfig
from hil.config import load_config as load_hil
from hil.scenarios import reference_profile
from hil.simulation import make_plant, run_loop

HOSTILE = (
    "true", "false", '"0.5"', '""', "0", "-1", "1e-300", "1e300", "-1e300",
    "inf", "-inf", "nan", "[]", "{}", "18446744073709551615", "[1e300, -1e300]",
)  # fmt: skip
"""Values as a user types them after ``--set key=`` (TOML)."""

STROKES = 260
# Keys the loop does not run with (the bus, the analysis and tune grids, the nonlinear
# plant's file): their values are validated only.
NOT_RUN = ("bus.", "analysis.", "tune.", "plant.params", "plant.kind", "plant.pacing")


def _leaves(tree: dict[str, Any], prefix: str = "") -> Iterator[tuple[str, Any]]:
    for k, v in tree.items():
        if isinstance(v, dict) and v:
            yield from _leaves(v, f"{prefix}{k}.")
        elif not isinstance(v, dict):
            yield f"{prefix}{k}", v


KEYS = sorted(_leaves(HilConfig().model_dump(mode="json")))


def _run(cfg: HilConfig) -> tuple[np.ndarray, np.ndarray]:
    """The closed loop for a few strokes past the settling: commands and torques."""
    plant = make_plant(cfg)
    commands: list[float] = []
    step = plant.step

    def recording_step(command: float) -> Any:
        commands.append(command)
        return step(command)

    plant.step = recording_step  # type: ignore[method-assign]
    reference = reference_profile(cfg.scenario, STROKES)
    trace = run_loop(cfg, reference, plant=plant)
    return np.asarray(commands), trace.torque


@pytest.mark.parametrize(("key", "default"), KEYS, ids=[k for k, _ in KEYS])
def test_every_key_refuses_or_runs_within_limits(key: str, default: Any) -> None:
    numeric = isinstance(default, int | float) and not isinstance(default, bool)
    for raw in HOSTILE:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                cfg = load_hil(None, [f"{key}={raw}"])
        except ConfigError as exc:
            text = str(exc)
            assert "\n" not in text and len(text) < 600, (key, raw, text)
            continue
        if numeric:
            assert raw not in ("true", "false", '"0.5"', '""', "[]", "{}"), (
                f"{key}={raw}: a {type(default).__name__} key took a non-number"
            )
            if isinstance(default, int):
                assert isinstance(_get(cfg, key), int) and not isinstance(_get(cfg, key), bool)
        if key.startswith(NOT_RUN) or cfg.plant.kind != "dem":
            continue
        plant_air, torque = _run(cfg)
        act = cfg.actuator
        # The plant starts in steady state at the air of the first reference (which may
        # lie outside the actuator's range); every later air is the ECU's command.
        start, commands = np.clip(plant_air[0], act.air_min_mg, act.air_max_mg), plant_air[1:]
        assert np.all(np.isfinite(plant_air)) and np.all(np.isfinite(torque)), (key, raw)
        assert commands.min() >= act.air_min_mg - 1e-9, (key, raw, commands.min())
        assert commands.max() <= act.air_max_mg + 1e-9, (key, raw, commands.max())
        steps = np.abs(np.diff(np.concatenate([[start], commands])))
        assert steps.max() <= act.rate_max_mg + 1e-9, (key, raw, steps.max())


def _get(cfg: Any, key: str) -> Any:
    for part in key.split("."):
        cfg = getattr(cfg, part)
    return cfg


@pytest.mark.parametrize(
    ("items", "names"),
    [
        (["ecu.request_min_nm=500"], "ecu.request_min_nm"),
        (["ecu.request_max_nm=-100", "ecu.request_min_nm=-50"], "ecu.request_min_nm"),
        (["plant.command_timeout_ms=true"], "plant.command_timeout_ms"),
        (['nominal.K="0.5"'], "nominal.K"),
        (['tune.order="2"'], "tune.order"),
        (["tune.order=2.0"], "tune.order"),
        (["nominal.Hu=1e-300"], "nominal.Hu"),
        (["nominal.eta=1e-300"], "nominal.eta"),
        (["nominal.X=1e-300"], "nominal.X"),
        (["nominal.afr=1e-300"], "nominal.afr"),
        (["observer.enabled=1"], "observer.enabled"),
        (["analysis.box.K=[0, true]"], "analysis.box.K"),
        (["faults.torque_drop=[[1, 2.5]]"], "faults.torque_drop"),
    ],
)
def test_contradictions_and_non_numbers_refused(items: list[str], names: str) -> None:
    with pytest.raises(ConfigError, match=names.replace(".", r"\.")):
        load_hil(None, items)


def test_the_ecu_configuration_is_as_strict() -> None:
    with pytest.raises(ConfigError, match=r"ecu\.request_min_nm"):
        load_config(None, ["ecu.request_min_nm=400"])
    with pytest.raises(ConfigError, match=r"nominal\.cylinders"):
        build_config({"nominal": {"cylinders": "6"}}, Config)
    assert load_config(None, ["nominal.eta=1"]).nominal.eta == 1.0  # an integer is a number


def test_arrays_still_read_as_pairs() -> None:
    cfg = load_hil(None, ["analysis.box.K=[0.1, 0.9]", "faults.torque_drop=[[10, 20]]"])
    assert cfg.analysis.box.K == (0.1, 0.9)
    assert cfg.faults.torque_drop == [(10, 20)]
    assert math.isclose(cfg.faults.torque_drop[0][1], 20)


# -- tune.identified: an ecu identify JSON is untrusted input too ------------------------

IDENTIFIED = {
    "parameters": {"X": 0.07, "F": 0.7, "K": 0.8, "eta": 0.35},
    "confidence_95": {k: {"half_width": 0.01, "jacobian": 0.01} for k in ("X", "F", "K", "eta")},
    "d": 2,
    "cylinders": 4,
    "given": {"Hu": 44.0, "afr": 14.7},
    "fit_percent": 91.0,
}


def _with(path: str, value: Any) -> dict[str, Any]:
    data = copy.deepcopy(IDENTIFIED)
    *head, last = path.split(".")
    node = data
    for p in head:
        node = node[p]
    node[last] = value
    return data


def test_an_identified_box_is_built() -> None:
    box = UncertaintyBox.from_identify_json(IDENTIFIED, 2.0)
    assert box.ranges["K"] == (pytest.approx(0.78), pytest.approx(0.82))
    unbounded = UncertaintyBox.from_identify_json(_with("confidence_95.X.half_width", None))
    assert unbounded.ranges["X"][1] == 100.0  # null: not identifiable, the whole range


@pytest.mark.parametrize(
    ("path", "value", "names"),
    [
        ("confidence_95.K.half_width", -0.05, "confidence_95.K.half_width"),  # inverted box
        ("confidence_95.eta.half_width", "0.01", "confidence_95.eta.half_width"),
        ("parameters.K", "0.8", "parameters.K"),
        ("parameters.eta", True, "parameters.eta"),
        ("d", 2.5, "d"),
        ("cylinders", "4", "cylinders"),
        ("confidence_95", {"K": {"half_width": 0.01}}, "confidence_95.F"),
        ("parameters.X", 1e-300, "X"),
        ("given.Hu", 1e-300, "Hu"),
    ],
)
def test_an_identification_that_cannot_make_a_box_is_refused(
    path: str, value: Any, names: str
) -> None:
    with pytest.raises(ValueError, match=names.replace(".", r"\.")) as info:
        UncertaintyBox.from_identify_json(_with(path, value), source="id.json")
    assert "\n" not in str(info.value)


# -- every configuration model of the project is strict ----------------------------------


def _all_sections() -> list[type[Section]]:
    importlib.import_module("hil.config")
    importlib.import_module("hil.recording.mapping")
    importlib.import_module("ecu.bus.matrix")
    importlib.import_module("hil.plants.mvem.params")
    found: list[type[Section]] = []
    todo = [Section]
    while todo:
        cls = todo.pop()
        for sub in cls.__subclasses__():
            found.append(sub)
            todo.append(sub)
    return found


def _numeric(annotation: Any) -> bool:
    return annotation in (int, float) or (
        typing.get_origin(annotation) in (typing.Union, types.UnionType)
        and any(a in (int, float) for a in typing.get_args(annotation))
        and str not in typing.get_args(annotation)  # a bus channel is a name or a number
    )


@pytest.mark.parametrize("model", _all_sections(), ids=lambda m: m.__name__)
def test_every_model_refuses_a_bool_or_a_string_for_a_number(model: type[Section]) -> None:
    numbers = [n for n, f in model.model_fields.items() if _numeric(f.annotation)]
    for name in numbers:
        for value in (True, "1", "0.5"):
            try:
                model.model_validate({name: value})
            except ValidationError as exc:
                if any(e["loc"][:1] == (name,) for e in exc.errors()):
                    continue
            pytest.fail(f"{model.__name__}.{name} took {value!r} for a number")


def test_an_echoed_value_is_cut_short() -> None:
    with pytest.raises(ConfigError) as info:
        load_hil(None, [f'nominal.K="{"9" * 100_000}"'])
    assert len(str(info.value)) < 200


def test_tune_q_refuses_an_inverted_identified_box(tmp_path: Path, capfd) -> None:
    ident = tmp_path / "id.json"
    ident.write_text(json.dumps(_with("confidence_95.K.half_width", -0.05)))
    out = tmp_path / "tune.json"
    given = ["--set", "tune.box=identified", "--set", f"tune.identified={ident}"]
    assert ecu_main(["tune-q", *given, "--json", str(out)]) == 2
    err = capfd.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "confidence_95.K.half_width" in err[0], err
    assert not out.exists()
