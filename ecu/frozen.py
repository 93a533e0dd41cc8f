"""Building the frozen dataclasses of the hot path without their generated ``__init__``.

A frozen dataclass' ``__init__`` sets each field through ``object.__setattr__`` (about
0.1 µs a field); the slot descriptors' setters do the same in a fraction of it. Two tools,
one idea: :func:`fast_frozen_init` replaces a class's ``__init__`` (same signature and
defaults; for classes built by keyword or with defaults), :func:`frozen_builder` returns a
positional builder that is faster still (for the objects built once per stroke). This
module has no dependencies (``ecu.control`` is imported without the bus).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, TypeVar, cast

_T = TypeVar("_T")

__all__ = ["fast_frozen_init", "frozen_builder", "slot_twin"]


def fast_frozen_init(cls: type[_T]) -> type[_T]:
    """Give a frozen, slotted dataclass an ``__init__`` that sets its fields through the slot
    descriptors: the same signature, defaults and instance as the generated one, in about
    half the time (the generated ``__init__`` of a frozen dataclass calls
    ``object.__setattr__`` per field). For the classes the receive path builds per frame.
    """
    params: list[str] = []
    env: dict[str, Any] = {}
    body: list[str] = []
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        if not f.init or f.kw_only or f.default_factory is not dataclasses.MISSING:
            raise TypeError(f"{cls.__name__}.{f.name}: not a plain positional field")
        if f.default is dataclasses.MISSING:
            params.append(f.name)
        else:
            env[f"_D_{f.name}"] = f.default
            params.append(f"{f.name}=_D_{f.name}")
        env[f"_S_{f.name}"] = cls.__dict__[f.name].__set__
        body.append(f"    _S_{f.name}(self, {f.name})")
    if "__post_init__" in cls.__dict__ or not body:
        raise TypeError(f"{cls.__name__}: no __post_init__ and at least one field expected")
    exec(f"def __init__(self, {', '.join(params)}):\n" + "\n".join(body), env)
    init = env["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__doc__ = cls.__init__.__doc__
    init.__annotations__ = dict(cls.__init__.__annotations__)
    init.__module__ = cls.__module__
    setattr(cls, "__init__", init)  # noqa: B010  (mypy: assigning a method)
    return cls


def slot_twin(cls: type) -> type | None:
    """A plain class with the slots of the frozen, slotted class ``cls``: an instance of it,
    its fields stored (``o.name = value``, a specialised ``STORE_ATTR`` each), becomes the
    instance of ``cls`` with ``o.__class__ = cls`` (CPython checks that the layouts agree).
    ``None`` where they do not (slots inherited from a base) or ``cls`` has no slots of its
    own. The fastest way to build a frozen object; :func:`frozen_builder` and the codec's
    generated decoders use it."""
    slots = cls.__dict__.get("__slots__")
    if slots is None:
        return None
    twin = type(f"_{cls.__name__}Twin", (), {"__slots__": tuple(slots)})
    probe: Any = object.__new__(twin)
    try:
        probe.__class__ = cls
    except TypeError:  # the layouts differ
        return None
    return twin


def frozen_builder(cls: type[_T]) -> Callable[..., _T]:
    """A function ``build(*values)`` that makes the instance of the frozen, slotted
    dataclass ``cls`` with every field given positionally, in field order.

    The instance is the one ``cls(*values)`` makes (same type, fields, equality and hash),
    without the type call and the generated ``__init__``: the fields are stored into a
    plain object with the same slots, which is then given the class ``cls`` (CPython checks
    that the layouts agree); where they do not (slots inherited from a base) the slot
    setters are used. For the objects the hot path builds per stroke.

    A dataclass without ``__slots__`` of its own (one compiled by mypyc, which builds its
    native instances fast itself) is returned as it is: ``cls(*values)`` builds it.

    Raises
    ------
    TypeError
        If ``cls`` is not a dataclass, has a ``__post_init__``, a field that is not a plain
        positional ``__init__`` parameter, or no field.
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls.__name__}: a dataclass expected")
    if "__slots__" not in cls.__dict__:
        # Not a slotted class of the interpreter: compiled (mypyc builds its native classes
        # fast itself) or with an instance dict (nothing to gain); the class builds it.
        return cls
    if "__post_init__" in cls.__dict__:
        raise TypeError(f"{cls.__name__}: has a __post_init__")
    names: list[str] = []
    for f in dataclasses.fields(cls):
        if not f.init or f.kw_only:
            raise TypeError(f"{cls.__name__}.{f.name}: not a plain positional field")
        names.append(f.name)
    if not names:
        raise TypeError(f"{cls.__name__}: at least one field expected")
    # Fastest: the fields stored into a plain twin with the same slots, then the instance
    # given its class.
    twin = slot_twin(cls)
    build: Callable[..., _T]
    if twin is not None:
        env: dict[str, Any] = {"_new": object.__new__, "_C": cls, "_W": twin}
        params = f"{', '.join(names)}, *, _new=_new, _C=_C, _W=_W"
        body = "".join(f"    o.{n} = {n}\n" for n in names)
        src = f"def build({params}):\n    o = _new(_W)\n{body}    o.__class__ = _C\n    return o\n"
        exec(src, env)  # our own source, from the field names
        build = cast("Callable[..., _T]", env["build"])
    else:
        # The slot descriptors' setters, bound as defaults.
        env = {"_new": object.__new__, "_C": cls}
        binds = ["_new=_new", "_C=_C"]
        for n in names:
            env[f"_S_{n}"] = getattr(cls, n).__set__  # the slot, wherever in the MRO
            binds.append(f"_S_{n}=_S_{n}")
        body = "".join(f"    _S_{n}(o, {n})\n" for n in names)
        src = f"def build({', '.join(names)}, *, {', '.join(binds)}):\n    o = _new(_C)\n"
        exec(src + body + "    return o\n", env)  # our own source, from the field names
        build = cast("Callable[..., _T]", env["build"])
    build.__qualname__ = f"{cls.__qualname__}.build"
    return build
