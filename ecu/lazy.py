"""Names of a package loaded on first use (PEP 562), for a small public face that costs nothing.

``from ecu import TorqueController`` imports :mod:`ecu.control` then, not when any module of
``ecu`` is imported (a Dask worker or ``hil bench`` loads only what it runs). The package
lists its names twice on purpose: under ``TYPE_CHECKING`` for the type checker and the
reader, and in the ``where`` mapping for the interpreter; ``tests/test_public.py`` checks that
the two agree.

Examples
--------
>>> import ecu
>>> ecu.TorqueController.__module__
'ecu.control.controller'
>>> "TorqueController" in dir(ecu)
True
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping
from typing import Any


def lazy_exports(
    package: str, where: Mapping[str, str]
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``__getattr__`` and ``__dir__`` for ``package``: each name of ``where`` from its module.

    Parameters
    ----------
    package : str
        The package's ``__name__``.
    where : mapping of str to str
        Public name → the module that defines it.
    """

    def getattr_(name: str) -> Any:
        module = where.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        setattr(sys.modules[package], name, value)
        return value

    def dir_() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(where))

    return getattr_, dir_
