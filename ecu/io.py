"""Atomic file output: a report, plot or log is either complete or not there at all."""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ecu.errors import EcuDobError


class OutputError(EcuDobError, OSError):
    """An output file cannot be written (missing or read-only directory, a directory where a
    file is asked for, a full disk). An :class:`OSError` too."""


def same_file_key(path: str | Path) -> object:
    """What two names of one file share: the device and inode of an existing file (hard
    links too), else the absolute path with its symbolic links resolved."""
    try:
        st = os.stat(path)
    except OSError:
        return os.path.realpath(os.path.abspath(path))
    return (st.st_dev, st.st_ino)


def check_output(path: str | Path) -> Path:
    """The target, after checking that it can be written (one-line :class:`OutputError`):
    a file name, not a directory, in an existing directory this process may write."""
    if not str(path).strip():
        raise OutputError("an output path is empty")
    target = Path(path)
    parent = target.parent if str(target.parent) else Path(".")
    if target.is_dir():
        raise OutputError(f"cannot write {str(target)!r}: it is a directory (give a file name)")
    if target.exists() and not target.is_file():
        raise OutputError(f"cannot write {str(target)!r}: it exists and is not a regular file")
    if not parent.is_dir():
        raise OutputError(f"cannot write {str(target)!r}: directory {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"cannot write {str(target)!r}: directory {str(parent)!r} is read-only")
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
    """Write ``data`` as indented JSON, atomically (one :class:`Outputs`)."""
    out = Outputs()
    out.add_json(path, data)
    out.commit()


def write_with(path: str | Path, writer: Callable[[Path], None]) -> None:
    """Let ``writer`` fill a temporary file beside ``path``, then move it into place."""
    out = Outputs()
    out.add(path, writer)
    out.commit()


class Outputs:
    """The files a command writes, all or none.

    Each output is checked when added (its directory must exist and be writable, or be one
    this command creates: :meth:`directory`), written to a temporary file beside its target
    on :meth:`commit`, and only when every one has been written are they all moved into
    place. A failure at any point leaves nothing behind: no temporary file, no output, no
    directory this command created, and a file it would have replaced is restored.
    """

    def __init__(self) -> None:
        self._items: list[tuple[Path, Callable[[Path], None]]] = []
        self._figures: list[Any] = []
        self._dirs: list[Path] = []

    @staticmethod
    def check(path: str | Path) -> Path:
        """The target, after checking that it can be written (:func:`check_output`)."""
        return check_output(path)

    def directory(self, path: str | Path) -> Path:
        """A directory for outputs: an existing one, or one created on commit (and removed
        again if the commit fails)."""
        d = Path(path)
        if d.is_dir():
            if not os.access(d, os.W_OK | os.X_OK):
                raise OutputError(f"cannot write into {str(d)!r}: it is read-only")
            return d
        if d.exists():
            raise OutputError(f"cannot make directory {str(d)!r}: a file of that name exists")
        check_output(d)  # its parent exists and is writable
        if d not in self._dirs:
            self._dirs.append(d)
        return d

    def _check(self, path: str | Path) -> Path:
        target = Path(path)
        if target.parent not in self._dirs:
            return check_output(path)  # (the path as given: Path("") is ".")
        if not target.name.strip():
            raise OutputError("an output path is empty")
        return target  # in a directory this command makes

    def add(self, path: str | Path | None, writer: Callable[[Path], None]) -> None:
        """Write ``path`` with ``writer(tmp_path)`` on commit (None: nothing); a second
        output on the same file (or on a directory of this command) is refused."""
        if path is None:
            return
        target = self._check(path)
        key = same_file_key(target)
        taken = [t for t, _ in self._items] + self._dirs
        if any(same_file_key(t) == key for t in taken):
            raise OutputError(f"cannot write {str(target)!r} twice: two outputs name that file")
        self._items.append((target, writer))

    def add_json(self, path: str | Path | None, data: Any) -> None:
        """Write ``data`` as JSON on commit."""
        if path is not None:
            text = json.dumps(_jsonable(data), indent=2) + "\n"

            def write(p: Path) -> None:
                p.write_text(text, encoding="utf-8")

            self.add(path, write)

    def add_figure(self, path: str | Path | None, fig: Any) -> None:
        """Save a matplotlib figure on commit, in the format its suffix names (png, pdf,
        svg, …); the figure is closed either way."""
        import matplotlib.pyplot as plt

        if path is None:
            plt.close(fig)
            return
        target = self._check(path)
        fmt = target.suffix.lower().lstrip(".") or "png"
        supported = fig.canvas.get_supported_filetypes()
        if fmt not in supported:
            plt.close(fig)
            raise OutputError(
                f"cannot write {str(target)!r}: figures are {', '.join(sorted(supported))}"
            )
        self._figures.append(fig)

        def save(p: Path) -> None:
            fig.savefig(p, dpi=110, format=fmt)

        self.add(target, save)

    def commit(self) -> None:
        """Write everything; move it into place only if all succeeded.

        A failure (a full disk, a writer that fails) is a one-line :class:`OutputError`,
        and nothing of this command is left: every temporary file is removed, on every
        path, a signal's too.
        """
        made: list[Path] = []
        temps: list[tuple[Path, Path]] = []
        spares: list[Path] = []  # the names staged for the files being replaced
        placed: list[tuple[Path, Path | None]] = []  # target, the file it replaced (moved)
        at: Path | None = None  # the output being written
        try:
            for d in self._dirs:
                at = d
                if not d.is_dir():
                    d.mkdir()
                    made.append(d)
            for target, writer in self._items:
                at = target
                temps.append((stage(target), target))
                writer(temps[-1][0])
            for tmp_path, target in temps:
                at = target
                old = None
                if target.exists():
                    old = stage(target)
                    spares.append(old)
                    os.replace(target, old)
                placed.append((target, old))
                publish(tmp_path, target)
        except BaseException as exc:
            for target, old in reversed(placed):  # undo: restore what was there before
                with contextlib.suppress(OSError):
                    if old is not None:
                        os.replace(old, target)
                    else:
                        discard(target)
            for tmp_path in [t for t, _ in temps] + spares:
                with contextlib.suppress(OSError):
                    discard(tmp_path)
            for d in reversed(made):
                with contextlib.suppress(OSError):
                    d.rmdir()
            if isinstance(exc, OSError):
                what = exc.strerror or str(exc)
                name = f" {str(at)!r}" if at is not None else ""
                raise OutputError(
                    f"cannot write the outputs{name}: {what}; nothing written"
                ) from None
            raise
        finally:
            self.close_figures()
        for _, old in placed:
            if old is not None:
                discard(old)
        self._items.clear()
        self._dirs.clear()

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
