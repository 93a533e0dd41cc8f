"""Configuration files for any pydantic model: layered TOML, ``--set dotted.key=value``
overrides, a one-line error naming the key, and TOML written back.

The ECU's and the world's configuration (:func:`ecu.config.load_config`), the import
mapping and the keep-alive file are read through these. Layers, later wins: a command's
preset, the TOML file, then each ``--set``; the tree is validated once.
"""

from __future__ import annotations

import copy
import math
import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from ecu.errors import ConfigError

M = TypeVar("M", bound=BaseModel)


def parse_override(item: str) -> tuple[list[str], Any]:
    """Split ``dotted.key=value``; the value is read as a TOML value, else as a string."""
    key, sep, raw = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"--set expects dotted.key=value, got {item!r}")
    parts = key.split(".")
    if any(not p for p in parts):
        raise ConfigError(f"--set: malformed key {key!r}")
    raw = raw.strip()
    try:
        value: Any = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return parts, value


def deep_merge(base: dict[str, Any], top: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``top`` on it, section by section (both left as they are)."""
    out = copy.deepcopy(base)
    for k, v in top.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def set_dotted(tree: dict[str, Any], parts: list[str], value: Any, *, prefix: str = "") -> None:
    """Set ``tree[parts[0]][parts[1]]… = value``, making sections on the way; ``prefix``
    (e.g. ``"mapping."``) is put before the key in the error."""
    node = tree
    for i, p in enumerate(parts[:-1]):
        nxt = node.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise ConfigError(
                f"--set: {prefix}{'.'.join(parts[: i + 1])} is a value, not a section"
            )
        node = nxt
    node[parts[-1]] = value


def format_error(exc: ValidationError, *, what: str = "configuration", prefix: str = "") -> str:
    """One line naming the first invalid key of a pydantic error (``prefix`` before it)."""
    err = exc.errors()[0]
    loc = prefix + ".".join(str(p) for p in err["loc"])
    msg = str(err["msg"]).removeprefix("Value error, ")
    if err["type"] == "extra_forbidden":
        return f"unknown {what} key {loc!r}"
    if err["type"] == "missing":
        return f"missing {what} key {loc!r}"
    more = f" (and {len(exc.errors()) - 1} more)" if len(exc.errors()) > 1 else ""
    given = err.get("input")
    text = "" if isinstance(given, dict) or given is None else repr(given)
    shown = f" (got {text if len(text) <= 80 else text[:77] + '…'})" if text else ""
    where = f"{loc}: " if loc else ""
    return f"invalid {what}: {where}{msg}{shown}{more}"


def validated(tree: Mapping[str, Any], model: type[M]) -> M:
    """``tree`` validated as ``model``; a failure is a ConfigError naming the key."""
    try:
        return model.model_validate(tree)
    except ValidationError as exc:
        raise ConfigError(format_error(exc)) from None


def read_layers(
    path: str | Path | None = None,
    overrides: Iterable[str] = (),
    preset: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The tree of ``preset``, the TOML file ``path`` on it, then each ``dotted.key=value``
    of ``overrides`` in order (not validated yet).

    Raises
    ------
    ConfigError
        The file cannot be read, is not UTF-8 or not TOML; an override is malformed.
    """
    tree: dict[str, Any] = deep_merge({}, preset or {})
    if path is not None:
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as exc:
            raise ConfigError(
                f"cannot read configuration file {str(p)!r}: {exc.strerror}"
            ) from None
        except UnicodeDecodeError as exc:
            raise ConfigError(
                f"configuration file {str(p)!r} is not UTF-8 text (byte {exc.start})"
            ) from None
        try:
            tree = deep_merge(tree, tomllib.loads(text))
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"configuration file {str(p)!r} is not valid TOML: {exc}") from None
    for item in overrides:
        parts, value = parse_override(item)
        set_dotted(tree, parts, value)
    return tree


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf") if v == v else "nan"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ConfigError(f"cannot write {type(v).__name__} to TOML")


def dump_toml(cfg: BaseModel, *, defaults: BaseModel | None = None) -> str:
    """The configuration as TOML that :func:`ecu.config.load_config` reads back to an equal
    configuration.

    With ``defaults`` (a configuration of the same class built without any setting) every
    key gets a comment with its default, so ``--print-config`` shows what was changed.
    """
    lines: list[str] = []
    base = defaults.model_dump(mode="json") if defaults is not None else None

    def table(prefix: str, d: Mapping[str, Any], ref: Mapping[str, Any] | None) -> None:
        # TOML has no null: a None is written as an absent key (its default).
        if prefix:
            lines.append(f"[{prefix}]")
        for k, v in d.items():
            if isinstance(v, Mapping):
                continue
            if v is None:
                if ref is not None:
                    lines.append(f"# {k} = (not set)")
                continue
            text = f"{k} = {_toml_value(v)}"
            if ref is not None and k in ref:
                d0 = ref[k]
                note = (
                    "default"
                    if d0 == v
                    else f"default {_toml_value(d0) if d0 is not None else 'not set'}"
                )
                text = f"{text}  # {note}"
            lines.append(text)
        lines.append("")
        for k, v in d.items():
            if isinstance(v, Mapping):
                sub = ref.get(k) if ref is not None and isinstance(ref.get(k), Mapping) else None
                table(f"{prefix}.{k}" if prefix else k, v, sub if ref is not None else None)

    table("", cfg.model_dump(mode="json"), base)
    return "\n".join(lines).lstrip("\n")
