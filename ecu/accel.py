"""The compiled hot path: the same sources compiled by Cython, and a small native core.

The ECU's work per stroke is interpreter overhead spread over some thirty small functions
(decode, supervise, assemble, the ladder, pack), not arithmetic: compiling those modules as
they are — no Cython types, no second source — takes about a quarter of it off
(``benchmarks/bench_ecu.py``). Where the work is arithmetic on numbers — the controller's
step, the codec's generated decoders and packers — compiling the Python gains nothing
(CPython 3.11's specialising interpreter runs float arithmetic on objects faster than the
generic attribute access of compiled code), so those have a **native core** written for C
(:data:`NATIVE`: ``ecu/control/native.pyx``, ``ecu/bus/native.pyx``; typed Cython, C
doubles and 64-bit words), with their Python as the reference it is tested against value
for value and the fallback where it is not built. ``scripts/build_accel.py`` (run by
``make``) compiles the modules of :data:`COMPILED` into ``build/accel/<interpreter>/``,
never beside the sources, with a manifest of each source's SHA-256.

:func:`install` (called when :mod:`ecu` is imported) puts a finder in front of the import
system that loads a compiled module only if the manifest's hash is the one of the source
on disk now: an edited source is imported as Python until the next build (an edited
``.pyx`` is not imported at all: its Python reference runs), so an edit can never be
shadowed by an old binary — and only if the compiled file is whole (:func:`binary_intact`:
the size and SHA-256 the manifest recorded of it, or its ELF tables inside the file), as
``dlopen`` of a file cut short can die of SIGBUS, which nothing catches.
``ECU_DOB_PURE=1`` (or no build, another interpreter, no C compiler at build time) imports
everything as Python: the fallback, which the tests run too (``tests/test_accel.py``,
``tests/test_native.py``).
"""

from __future__ import annotations

import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import json
import os
import struct
import sys
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType
from typing import Any, Final

COMPILED: Final[tuple[str, ...]] = (
    "ecu.bus.codec",
    "ecu.supervision.pipeline",
    "ecu.supervision.supervisor",
    "ecu.supervision.assembler",
    "ecu.supervision.ladder",
    "ecu.node.app",
    "ecu.node.step",
    "ecu.node.runner",
    "ecu.node.latency",
    "ecu.control.native",
    "ecu.bus.native",
)
"""The modules on the way from a received frame to the command handed to ``send``."""

NATIVE: Final[dict[str, tuple[str, ...]]] = {
    "ecu.control.native": (
        "ecu.control.controller",
        "ecu.control.observer",
        "ecu.control.limits",
        "ecu.lti.filter",
    ),
    "ecu.bus.native": ("ecu.bus.codec", "ecu.bus.message", "ecu.frozen"),
}
"""The modules of :data:`COMPILED` written in Cython (``.pyx``, C types) rather than as
Python, with the Python modules each computes as (its reference): where one is not built
or not current — its ``.pyx`` *or a reference* edited since the build — it is not there at
all, and its Python reference runs instead (:func:`ecu.control.stroke_controller`, the
codec's generated decoders and packers)."""

PURE_ENV: Final[str] = "ECU_DOB_PURE"
"""Set (to anything but "" or "0"): import every module as Python."""

DIR_ENV: Final[str] = "ECU_DOB_ACCEL_DIR"
"""Where the compiled modules are (default: ``build/accel`` beside the ``ecu`` package)."""

MANIFEST: Final[str] = "manifest.json"
STATUS: Final[str] = "status.json"
"""The last build's outcome: ``{"ok": bool, "message": str}`` (a failed compiler says why)."""

_ROOT = Path(__file__).resolve().parent.parent  # the directory holding the ecu package


def source_path(module: str) -> Path:
    """The source file of ``module`` (a name of :data:`COMPILED` or a reference of
    :data:`NATIVE`)."""
    return _ROOT.joinpath(*module.split(".")).with_suffix(".pyx" if module in NATIVE else ".py")


def source_hash(path: Path) -> str:
    """SHA-256 of a source file, hex."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def module_hash(module: str) -> str:
    """What a build of ``module`` is current with: its source's SHA-256 — and for a native
    module, that of its source and of each reference's (:data:`NATIVE`) together."""
    if module not in NATIVE:
        return source_hash(source_path(module))
    h = hashlib.sha256()
    for m in (module, *NATIVE[module]):
        h.update(source_path(m).read_bytes())
    return h.hexdigest()


def binary_record(path: Path) -> dict[str, Any]:
    """What a build records of a compiled file in its manifest (``binaries``): its size
    and SHA-256."""
    data = path.read_bytes()
    return {"bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}


def _elf_extent(head: bytes) -> int | None:
    """Bytes an ELF file needs to hold its program and section header tables, from its
    header (None: not an ELF header, the loader is left to say what it is)."""
    if len(head) < 64 or head[:4] != b"\x7fELF" or head[4] not in (1, 2) or head[5] not in (1, 2):
        return None
    order = "<" if head[5] == 1 else ">"
    if head[4] == 2:  # 64-bit: e_phoff, e_shoff; e_phentsize, e_phnum, e_shentsize, e_shnum
        phoff, shoff = struct.unpack_from(order + "QQ", head, 0x20)
        phent, phnum, shent, shnum = struct.unpack_from(order + "HHHH", head, 0x36)
    else:
        phoff, shoff = struct.unpack_from(order + "II", head, 0x1C)
        phent, phnum, shent, shnum = struct.unpack_from(order + "HHHH", head, 0x2A)
    return int(max(phoff + phent * phnum, shoff + shent * shnum))


def binary_intact(so: Path, record: object = None) -> bool:
    """The compiled file is whole: its size and SHA-256 are the ones the build recorded
    (:func:`binary_record`), or, without a record, its ELF header's tables lie inside it
    (a file cut short behind an intact header fails this)."""
    try:
        if isinstance(record, dict) and "bytes" in record:
            if so.stat().st_size != record["bytes"]:
                return False
            return bool(binary_record(so) == record) if "sha256" in record else True
        with so.open("rb") as f:
            extent = _elf_extent(f.read(64))
        return extent is None or extent <= so.stat().st_size
    except (OSError, TypeError, ValueError):
        return False


def build_dir(base: Path | None = None) -> Path:
    """The compiled modules of this interpreter (``<base>/<cache tag>``)."""
    if base is None:
        env = os.environ.get(DIR_ENV)
        base = Path(env) if env else _ROOT / "build" / "accel"
    return base / str(sys.implementation.cache_tag)


def extension_path(directory: Path, module: str) -> Path:
    """Where the compiled ``module`` lies in ``directory``."""
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    return directory.joinpath(*module.split(".")).with_name(module.rsplit(".", 1)[1] + suffix)


class _CompiledLoader(importlib.abc.Loader):
    """Loads the compiled module, or — where it does not load (a truncated file, a build
    for another C library) — the source, so a bad binary costs speed, never a command."""

    def __init__(self, finder: _CompiledFinder, fullname: str, so: Path, path: Any) -> None:
        self.finder = finder
        self.fullname = fullname
        self.path = path
        self._ext = importlib.machinery.ExtensionFileLoader(fullname, str(so))
        self._source: importlib.machinery.ModuleSpec | None = None

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType | None:
        try:
            module = self._ext.create_module(spec)
        except (ImportError, OSError) as exc:
            self.finder.failed[self.fullname] = f"{type(exc).__name__}: {exc}"
            source = importlib.machinery.PathFinder.find_spec(self.fullname, self.path)
            if source is None or source.loader is None:  # a native module: no Python source
                raise ImportError(f"{self.fullname} does not load: {exc}") from exc
            self._source = source
            return importlib.util.module_from_spec(source)
        self.finder.loaded.append(self.fullname)
        return module

    def exec_module(self, module: ModuleType) -> None:
        if self._source is not None:
            assert self._source.loader is not None
            self._source.loader.exec_module(module)
        else:
            self._ext.exec_module(module)


class _CompiledFinder(importlib.abc.MetaPathFinder):
    """Finds the compiled form of a module of :data:`COMPILED` whose source is unchanged."""

    def __init__(
        self, directory: Path, hashes: dict[str, str], binaries: dict[str, Any] | None = None
    ) -> None:
        self.directory = directory
        self.hashes = hashes
        self.binaries = binaries or {}
        self.loaded: list[str] = []
        self.stale: list[str] = []
        self.failed: dict[str, str] = {}  # built and current, but would not load: why

    def find_spec(
        self,
        fullname: str,
        path: Sequence[str] | None = None,
        target: ModuleType | None = None,
    ) -> importlib.machinery.ModuleSpec | None:
        want = self.hashes.get(fullname)
        if want is None:
            return None
        so = extension_path(self.directory, fullname)
        try:
            fresh = module_hash(fullname) == want and so.is_file()
        except OSError:
            fresh = False
        if not fresh:
            self.stale.append(fullname)
            return None  # the source, as Python
        if not binary_intact(so, self.binaries.get(fullname)):
            self.failed[fullname] = f"{so.name} is cut short or changed since the build"
            return None  # the source (a native module: its Python reference)
        loader = _CompiledLoader(self, fullname, so, path)
        return importlib.util.spec_from_file_location(fullname, so, loader=loader)


_finder: _CompiledFinder | None = None


def _read_json(path: Path) -> dict[str, Any]:
    """A JSON object from ``path``; ``{}`` if there is none or it is not one."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def read_manifest(directory: Path) -> dict[str, Any]:
    """The build's manifest in ``directory`` (``settings``, ``sources``); ``{}`` if none."""
    return _read_json(directory / MANIFEST)


def manifest_hashes(manifest: dict[str, Any]) -> dict[str, str]:
    """The source hash of each module a manifest lists (``{}`` for a broken one)."""
    sources = manifest.get("sources")
    if not isinstance(sources, dict):
        return {}
    return {str(m): str(h) for m, h in sources.items()}


def install() -> None:
    """Load the compiled modules where their build matches the sources (idempotent)."""
    global _finder
    if _finder is not None or os.environ.get(PURE_ENV, "") not in ("", "0"):
        return
    directory = build_dir()
    manifest = read_manifest(directory)
    hashes = {m: h for m, h in manifest_hashes(manifest).items() if m in COMPILED}
    if not hashes:
        return  # not built (or a broken build): pure Python
    binaries = manifest.get("binaries")
    _finder = _CompiledFinder(directory, hashes, binaries if isinstance(binaries, dict) else {})
    sys.meta_path.insert(0, _finder)


def compiled() -> list[str]:
    """The modules of :data:`COMPILED` that are loaded and compiled, sorted."""
    if _finder is None:
        return []
    return sorted(m for m in set(_finder.loaded) if m in sys.modules)


def stale() -> list[str]:
    """Modules imported as Python because their source changed since the build, sorted."""
    return sorted(set(_finder.stale)) if _finder is not None else []


def failed() -> dict[str, str]:
    """Modules built and current that would not load (imported as Python), with the reason."""
    return dict(_finder.failed) if _finder is not None else {}


def build_status(base: Path | None = None) -> dict[str, Any]:
    """What the last build said (``ok``, ``message``), ``{}`` if none ran."""
    return _read_json(build_dir(base) / STATUS)
