"""Atomic file output: a report, plot or log is either complete or not there at all."""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from ecu.errors import EcuDobError


class OutputError(EcuDobError):
    """An output file cannot be written (missing directory, permissions)."""


def check_output(path: str | Path) -> Path:
    """The target, after checking that its directory exists (one-line :class:`OutputError`)."""
    target = Path(path)
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir():
        raise OutputError(f"cannot write {str(target)!r}: directory {str(parent)!r} does not exist")
    return target


def stage(target: Path) -> Path:
    """A new, empty temporary file beside ``target`` that keeps its suffix (writers pick the
    format by suffix), to be moved into place by :func:`publish` or removed."""
    parent = target.parent if str(target.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{target.stem}.", suffix=target.suffix, dir=parent)
    os.close(fd)
    return Path(tmp)


def publish(tmp: Path, target: Path) -> None:
    """Move a staged file into place, with the permissions a plain ``open()`` would give
    (``mkstemp`` makes it private)."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    os.replace(tmp, target)


def discard(tmp: Path) -> None:
    """Remove a staged file (it may already be gone)."""
    with contextlib.suppress(FileNotFoundError):
        tmp.unlink()


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; move it into place only on success."""
    target = check_output(path)
    tmp_path = stage(target)
    try:
        yield tmp_path
        publish(tmp_path, target)
    except BaseException:
        discard(tmp_path)
        raise


def _jsonable(x: Any) -> Any:
    """Plain JSON types; NaN and inf become null (JSON has neither)."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if hasattr(x, "tolist"):
        return _jsonable(x.tolist())
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if hasattr(x, "item"):
        return _jsonable(x.item())
    return x


def write_json(path: str | Path, data: Any) -> None:
    """Write ``data`` as indented JSON, atomically."""
    text = json.dumps(_jsonable(data), indent=2, sort_keys=False) + "\n"
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_with(path: str | Path, writer: Callable[[Path], None]) -> None:
    """Let ``writer`` fill a temporary file beside ``path``, then move it into place."""
    with atomic_path(path) as tmp:
        writer(tmp)


class Outputs:
    """The files a command writes, all or none.

    Each output is checked when added (its directory must exist), written to a temporary
    file beside its target on :meth:`commit`, and only when every one has been written are
    they all moved into place. A failure leaves none of them behind.
    """

    def __init__(self) -> None:
        self._items: list[tuple[Path, Callable[[Path], None]]] = []
        self._figures: list[Any] = []

    @staticmethod
    def check(path: str | Path) -> Path:
        """The target, after checking that its directory exists."""
        return check_output(path)

    def add(self, path: str | Path | None, writer: Callable[[Path], None]) -> None:
        """Write ``path`` with ``writer(tmp_path)`` on commit (None: nothing)."""
        if path is not None:
            self._items.append((self.check(path), writer))

    def add_json(self, path: str | Path | None, data: Any) -> None:
        """Write ``data`` as JSON on commit."""
        if path is not None:
            text = json.dumps(_jsonable(data), indent=2) + "\n"

            def write(p: Path) -> None:
                p.write_text(text, encoding="utf-8")

            self.add(path, write)

    def add_figure(self, path: str | Path | None, fig: Any) -> None:
        """Save a matplotlib figure as PNG on commit; the figure is closed either way."""
        import matplotlib.pyplot as plt

        if path is None:
            plt.close(fig)
            return
        self.check(path)
        self._figures.append(fig)

        def save(p: Path) -> None:
            fig.savefig(p, dpi=110, format="png")

        self.add(path, save)

    def commit(self) -> None:
        """Write everything; move it into place only if all succeeded."""
        temps: list[tuple[Path, Path]] = []
        try:
            for target, writer in self._items:
                temps.append((stage(target), target))
                writer(temps[-1][0])
            for tmp_path, target in temps:
                publish(tmp_path, target)
        finally:
            for tmp_path, _ in temps:
                discard(tmp_path)
            self.close_figures()
        self._items.clear()

    def close_figures(self) -> None:
        """Release the queued figures (also when a command fails before commit)."""
        if self._figures:
            import matplotlib.pyplot as plt

            for fig in self._figures:
                plt.close(fig)
            self._figures.clear()


def readable_log_suffixes() -> tuple[str, ...]:
    """CAN log formats python-can reads (its reader registry, e.g. ``.mf4`` with asammdf)."""
    from can.io.player import MESSAGE_READERS

    return tuple(sorted(MESSAGE_READERS))


def writable_log_suffixes() -> tuple[str, ...]:
    """CAN log formats python-can writes (its writer registry; ``.txt`` is print-only)."""
    from can.io.logger import MESSAGE_WRITERS

    return tuple(sorted(s for s in MESSAGE_WRITERS if s != ".txt"))
