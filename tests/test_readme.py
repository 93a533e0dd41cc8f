"""The README's commands, as written: every shell block's ``hil``/``ecu`` command names
``.venv/bin/`` (a fresh clone has no activated environment), parses with the real
argument parsers, sets only configuration keys that exist, and names repository files that
exist. (Running them all is the demo's and the other tests' job; this catches a README
that drifted from the code.)"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
from pathlib import Path

import pytest

from ecu.commandline import OneLineParser, make_parser

ROOT = Path(__file__).resolve().parents[1]
TOOLS = {".venv/bin/hil": "hil", ".venv/bin/ecu": "ecu"}
REPO_PATHS = ("configs/", "tests/data/", "dbc/", "scripts/", "../shared/")


def _sh_commands() -> list[tuple[int, list[str]]]:
    """(README line, argv) of every simple command in the ``sh`` blocks."""
    out: list[tuple[int, list[str]]] = []
    lines = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    block = False
    pending, start = "", 0
    for no, line in enumerate(lines, 1):
        if line.startswith("```"):
            block = line.strip() in {"```sh", "```bash", "```shell", "```console"}
            continue
        if not block:
            continue
        if not pending:
            start = no
        if line.rstrip().endswith("\\"):
            pending += line.rstrip()[:-1] + " "
            continue
        text, pending = pending + line, ""
        try:
            words = shlex.split(text, comments=True)
        except ValueError as exc:
            out.append((start, ["<unparsable>", str(exc), text]))
            continue
        argv: list[str] = []
        for w in [*words, "&&"]:
            if w in {"&&", "||", ";", "|"} or w.startswith((">", "<")):
                if argv:
                    out.append((start, argv))
                argv = []
            else:
                argv.append(w)
    return out


COMMANDS = _sh_commands()


def _parser(tool: str) -> OneLineParser:
    if tool == "hil":
        from hil.cli import build
    else:
        from ecu.cli import build
    return make_parser(tool, build)


def test_the_readme_has_commands():
    tools = [argv[0] for _, argv in COMMANDS if argv[0] in TOOLS]
    assert len(tools) >= 30


@pytest.mark.parametrize(
    ("line", "argv"), [c for c in COMMANDS if c[1][0] in {*TOOLS, "hil", "ecu"}], ids=str
)
def test_readme_command_parses(line: int, argv: list[str], capsys):
    where = f"README.md:{line}: {' '.join(argv)}"
    assert argv[0] in TOOLS, f"{where}: name .venv/bin/{argv[0]} (no environment is active)"
    tool = TOOLS[argv[0]]
    try:
        args = _parser(tool).parse_args(argv[1:])
    except SystemExit as exc:
        err = capsys.readouterr().err.strip()
        pytest.fail(f"{where}: {err or exc}")
    for word in argv[1:]:
        if word.startswith(REPO_PATHS) and not any(c in word for c in "*?"):
            if word.startswith("../shared/") and not (ROOT.parent / "shared").is_dir():
                continue  # a clone outside the workspace: the shared data is not beside it
            assert (ROOT / word).exists(), f"{where}: {word} does not exist"
    overrides = getattr(args, "overrides", None)
    if overrides and args.command not in {"import", "fleet", "monitor"}:
        from ecu.errors import EcuDobError
        from hil.config import load_config

        config = getattr(args, "config", None)
        path = ROOT / config if config and (ROOT / config).exists() else None
        try:
            load_config(path, overrides)
        except EcuDobError as exc:
            pytest.fail(f"{where}: {exc}")


def test_every_make_target_in_the_readme_exists():
    targets = set(re.findall(r"^([a-z][a-z-]*):", (ROOT / "Makefile").read_text(), re.M))
    used = {argv[1] for _, argv in COMMANDS if argv[0] == "make" and len(argv) > 1}
    assert used and used <= targets, used - targets


# -- running them (ECU_DOB_README_RUN=1: several minutes) ------------------------------------

SKIP_BLOCK = ("sudo", "vcan", "socketcan", "can0", "dask scheduler", "dask worker", "s3://",
              "LOG.csv", "make ", "/shared/fleet", "/opt/", "bench/2024")  # fmt: skip


def _sh_blocks() -> list[tuple[int, str]]:
    out: list[tuple[int, str]] = []
    lines = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    start, body = 0, None
    for no, line in enumerate(lines, 1):
        if line.startswith("```"):
            if body is None and line.strip() in {"```sh", "```bash"}:
                start, body = no, []
            elif body is not None:
                out.append((start, "\n".join(body)))
                body = None
            continue
        if body is not None:
            body.append(line)
    return out


@pytest.mark.skipif(
    not os.environ.get("ECU_DOB_README_RUN"),
    reason="runs every README command block (minutes): ECU_DOB_README_RUN=1",
)
def test_readme_blocks_run_as_written(tmp_path: Path):
    """Every block that needs no privileges, no SocketCAN and no cluster runs, in order, with
    ``bash -e`` in a fresh directory holding the repository's files (not the build)."""
    repo = tmp_path / "main"
    repo.mkdir()
    for name in ("configs", "tests", "dbc", "scripts", ".venv"):
        (repo / name).symlink_to(ROOT / name)
    (tmp_path / "shared").symlink_to(ROOT.parent / "shared")
    (repo / "out").mkdir()  # what make demo leaves (the README says so)
    failures = []
    for line, block in _sh_blocks():
        if any(s in block for s in SKIP_BLOCK):
            continue
        r = subprocess.run(
            ["bash", "-e", "-c", block], cwd=repo, capture_output=True, text=True, timeout=900
        )
        if r.returncode != 0:
            tail = (r.stderr or r.stdout).strip().splitlines()[-1:] or [""]
            failures.append(f"README.md:{line}: status {r.returncode}: {tail[0]}")
    assert not failures, "\n".join(failures)
