"""Compile the ECU's hot path with Cython (``make`` runs this; see :mod:`ecu.accel`).

    python scripts/build_accel.py [--force] [--quiet]

Each module of ``ecu.accel.COMPILED`` whose source changed since its last build (SHA-256)
is compiled into ``build/accel/<interpreter>/`` — never beside the sources — and the
manifest records the hash it was built from. Up to date: nothing is compiled (a second).
Without Cython or a C compiler it says so in one line and leaves the modules to Python
(status 0: the pure-Python fallback is a working ECU, only slower).
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import json
import os
import shutil
import sys
import sysconfig
import tempfile
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ecu import accel  # noqa: E402  (after the path set-up above)
from ecu.io import write_json, write_with  # noqa: E402

DIRECTIVES = {"annotation_typing": False}
"""Cython's compiler directives. The sources as Python means: annotations are not C types
(with them an ``x: float`` is a C double, and ``x = int(x)`` would stay a float)."""

_OPTIONS = {"language_level": 3, "compiler_directives": DIRECTIVES}
"""What ``cythonize`` is given besides the files (part of the build's settings)."""

CFLAGS = ["-ffp-contract=off"]
"""The C compiler's flags besides Python's own: no fused multiply-add contracted from
``a·b + c`` (GCC's default where the CPU has one, e.g. ARM64), which rounds once where
Python rounds twice — the native core computes Python's floats to the last bit."""


def _settings(cython: str) -> dict[str, object]:
    """What a build depends on besides the sources (a change rebuilds every module)."""
    return {
        "cython": cython,
        "options": _OPTIONS,
        "cflags": CFLAGS,
        "cc": os.environ.get("CC") or sysconfig.get_config_var("CC"),
    }


def _load_manifest(directory: Path, cython: str) -> dict[str, str]:
    """The source hashes of the last build with these settings ({} if none)."""
    data = accel.read_manifest(directory)
    if data.get("settings") != json.loads(json.dumps(_settings(cython))):
        return {}
    return accel.manifest_hashes(data)


def _write_manifest(directory: Path, sources: dict[str, str], cython: str) -> None:
    write_json(directory / accel.MANIFEST, {"settings": _settings(cython), "sources": sources})


@contextlib.contextmanager
def _output_to(path: Path) -> Iterator[None]:
    """Send this process's stdout and stderr (the C compiler's too) to ``path``."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    with open(path, "wb") as log:
        os.dup2(log.fileno(), 1)
        os.dup2(log.fileno(), 2)
        try:
            yield
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])


def _status(directory: Path, ok: bool, message: str, *, say: bool = True) -> None:
    """Record the outcome (``ecu.accel.build_status``) and say it in one line."""
    if say:
        print(f"build_accel: {message}")
    with contextlib.suppress(OSError):  # (ecu.io's OutputError is an OSError)
        write_json(directory / accel.STATUS, {"ok": ok, "message": message})


def _install(built: Path, target: Path) -> None:
    """Copy a built module into place atomically (``ecu.io.write_with``: a process that has
    the old one loaded keeps it, and a file cut short never appears under its name)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    write_with(target, lambda tmp: shutil.copyfile(built, tmp))


def build(force: bool = False, quiet: bool = False) -> int:
    """Compile what is out of date; the number of modules compiled (0 on any failure,
    which leaves the hot path to Python)."""
    directory = accel.build_dir()
    try:
        import Cython
    except ImportError as exc:
        print(f"build_accel: no Cython ({exc}); the hot path runs as Python")
        return 0
    try:
        directory.mkdir(parents=True, exist_ok=True)
        lock = open(directory / ".lock", "w")  # noqa: SIM115  (held for the whole build)
    except OSError as exc:
        print(f"build_accel: cannot write {directory} ({exc.strerror}); the hot path runs as "
              "Python")  # fmt: skip
        return 0
    with lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # one build at a time (two makes in one checkout)
        return _build_locked(directory, Cython.__version__, force, quiet)


def _build_locked(directory: Path, cython: str, force: bool, quiet: bool) -> int:
    have = {} if force else _load_manifest(directory, cython)
    retired = [m for m in have if m not in accel.COMPILED]  # no longer compiled
    for mod in retired:
        accel.extension_path(directory, mod).unlink(missing_ok=True)
        del have[mod]
    todo: dict[str, str] = {}
    for mod in accel.COMPILED:
        h = accel.module_hash(mod)
        if have.get(mod) != h or not accel.extension_path(directory, mod).is_file():
            todo[mod] = h
    if not todo:
        if retired:
            _write_manifest(directory, have, cython)
        if not quiet:
            print(f"build_accel: {len(accel.COMPILED)} compiled modules up to date ({directory})")
        return 0
    try:
        from Cython.Build import cythonize
        from setuptools import Distribution, Extension
    except ImportError as exc:
        _status(directory, False, f"no Cython build tools ({exc}); the hot path runs as Python")
        return 0
    log = directory / "build.log"  # the compiler's output (warnings): named when it fails
    with tempfile.TemporaryDirectory(prefix="ecu-accel-") as tmp:
        t = Path(tmp)
        exts = [
            Extension(mod, [str(accel.source_path(mod))], extra_compile_args=CFLAGS) for mod in todo
        ]
        try:
            with _output_to(log):
                compiled = cythonize(
                    exts,
                    build_dir=str(t / "c"),
                    quiet=True,
                    force=True,
                    **_OPTIONS,
                )
                dist = Distribution({"ext_modules": compiled, "script_name": "build_accel.py"})
                cmd = dist.get_command_obj("build_ext")
                cmd.build_lib = str(t / "lib")
                cmd.build_temp = str(t / "tmp")
                cmd.parallel = os.cpu_count() or 1
                dist.run_command("build_ext")
        except (Exception, SystemExit) as exc:  # a compiler error, no compiler, no Python.h …
            why = (str(exc).strip().splitlines() or [type(exc).__name__])[-1]
            _status(directory, False, f"compiling failed ({why}; see {log}); the hot path "
                    "runs as Python")  # fmt: skip
            return 0
        sources = {m: h for m, h in have.items() if m not in todo}
        try:
            for mod, h in todo.items():
                _install(accel.extension_path(t / "lib", mod), accel.extension_path(directory, mod))
                if accel.module_hash(mod) == h:  # not edited meanwhile
                    sources[mod] = h
            _write_manifest(directory, sources, cython)
        except OSError as exc:
            _status(directory, False, f"cannot install into {directory} ({exc}); the hot path "
                    "runs as Python")  # fmt: skip
            return 0
    _status(directory, True, f"compiled {len(todo)} modules into {directory}", say=not quiet)
    return len(todo)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--force", action="store_true", help="compile every module again")
    p.add_argument("--quiet", "-q", action="store_true", help="no line when up to date")
    args = p.parse_args(argv)
    build(force=args.force, quiet=args.quiet)
    return 0


if __name__ == "__main__":
    sys.exit(main())
