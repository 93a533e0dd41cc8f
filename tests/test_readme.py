"""The README's and the docs' commands, as written: every shell block is valid bash, every
``hil``/``ecu`` command names ``.venv/bin/`` (a fresh clone has no activated environment),
parses with the real argument parsers, sets only configuration keys that exist, and names
repository files that exist; every TOML block is read by the parser of what it is (a
configuration, an import mapping, a CAN matrix mapping, a key file); every Python block
compiles; nothing points outside the repository.

The blocks marked ``<!-- quick -->`` run in process on every test run, and a ``text`` block
right after a shell block is what it must print (``…`` stands for what depends on the
machine). With ``ECU_DOB_README_RUN=1`` every block that needs no privileges, no SocketCAN
and no cluster runs, page by page in a fresh directory (minutes).
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

import pytest

from ecu.commandline import OneLineParser, make_parser

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").rglob("*.md"))]
TOOLS = {".venv/bin/hil": "hil", ".venv/bin/ecu": "ecu"}
REPO_PATHS = ("configs/", "tests/data/", "dbc/", "scripts/", "benchmarks/")
SHELL = {"sh", "bash", "shell", "console"}
QUICK = "<!-- quick -->"


def _rel(path: Path) -> str:
    return str(path.relative_to(ROOT))


class Block(NamedTuple):
    """A fenced block of a page: where, its language, its text, whether it is marked
    quick, and the ``text`` block that shows what it prints (for a shell block)."""

    page: Path
    line: int
    lang: str
    body: str
    quick: bool
    expected: str | None

    @property
    def where(self) -> str:
        return f"{_rel(self.page)}:{self.line}"


def blocks(page: Path) -> list[Block]:
    """Every fenced block of ``page``, in order."""
    lines = page.read_text(encoding="utf-8").splitlines()
    raw: list[tuple[int, str, str, bool, bool]] = []  # line, lang, body, quick, heading before
    i, heading, marked = 0, False, False
    while i < len(lines):
        line = lines[i]
        fence = re.match(r"^(\s*)```(\w*)", line)
        if fence:
            indent, lang = fence.group(1), fence.group(2)
            body, j = [], i + 1
            while j < len(lines) and not lines[j].startswith(indent + "```"):
                body.append(lines[j][len(indent) :])
                j += 1
            raw.append((i + 1, lang, "\n".join(body), marked, heading))
            heading, marked, i = False, False, j + 1
            continue
        if line.startswith("#"):
            heading = True
        if line.strip() == QUICK:
            marked = True
        i += 1
    out = []
    for n, (line_no, lang, body, quick, _) in enumerate(raw):
        expected = None
        if lang in SHELL and n + 1 < len(raw):
            nxt = raw[n + 1]
            if nxt[1] == "text" and not nxt[4]:
                expected = nxt[2]
        out.append(Block(page, line_no, lang, body, quick, expected))
    return out


ALL = [b for page in PAGES for b in blocks(page)]
SHELL_BLOCKS = [b for b in ALL if b.lang in SHELL]


class Heredoc(NamedTuple):
    target: str | None  # the file ``cat > FILE <<'EOF'`` writes, else None
    body: str


def split_shell(block: str) -> tuple[list[list[str]], list[Heredoc]]:
    """The simple commands of a shell block (argv each; redirections left out) and its
    here-documents."""
    commands: list[list[str]] = []
    heredocs: list[Heredoc] = []
    lines = block.splitlines()
    pending, i = "", 0
    while i < len(lines):
        line = lines[i]
        i += 1
        if line.rstrip().endswith("\\"):
            pending += line.rstrip()[:-1] + " "
            continue
        text, pending = pending + line, ""
        doc = re.search(r"<<-?\s*'?\"?(\w+)'?\"?", text)
        if doc:
            tag, body = doc.group(1), []
            while i < len(lines) and lines[i].strip() != tag:
                body.append(lines[i])
                i += 1
            i += 1
            target = re.search(r">\s*(\S+)\s*<<", text)
            heredocs.append(Heredoc(target.group(1) if target else None, "\n".join(body)))
            text = text[: doc.start()]
        lexer = shlex.shlex(text, posix=True, punctuation_chars=True)
        lexer.whitespace_split = True
        lexer.commenters = "#"
        words = list(lexer)
        argv: list[str] = []
        skip = False
        for w in [*words, ";"]:
            if skip:
                skip = False
            elif (w and set(w) <= set("><&") and ">" in w) or w in {"<", "<<"}:
                skip = True  # a redirection: its target is no argument
            elif w and set(w) <= set(";&|()"):
                if argv:
                    commands.append(argv)
                argv = []
            else:
                argv.append(w)
    return commands, heredocs


def _commands() -> list[tuple[str, list[str]]]:
    out = []
    for b in SHELL_BLOCKS:
        for argv in split_shell(b.body)[0]:
            out.append((b.where, argv))
    return out


COMMANDS = _commands()


def _parser(tool: str) -> OneLineParser:
    if tool == "hil":
        from hil.cli import build
    else:
        from ecu.cli import build
    return make_parser(tool, build)


def test_the_pages_have_commands():
    readme = [argv for where, argv in COMMANDS if where.startswith("README") and argv[0] in TOOLS]
    every = [argv for _, argv in COMMANDS if argv[0] in TOOLS]
    assert len(readme) >= 10 and len(every) >= 50, (len(readme), len(every))


@pytest.mark.parametrize(
    ("where", "argv"), [c for c in COMMANDS if c[1][0] in {*TOOLS, "hil", "ecu"}], ids=str
)
def test_command_parses(where: str, argv: list[str], capsys):
    where = f"{where}: {' '.join(argv)}"
    assert argv[0] in TOOLS, f"{where}: name .venv/bin/{argv[0]} (no environment is active)"
    tool = TOOLS[argv[0]]
    try:
        args = _parser(tool).parse_args(argv[1:])
    except SystemExit as exc:
        err = capsys.readouterr().err.strip()
        pytest.fail(f"{where}: {err or exc}")
    for word in argv[1:]:
        if word.startswith(REPO_PATHS) and not any(c in word for c in "*?"):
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


@pytest.mark.parametrize("page", PAGES, ids=_rel)
def test_shell_blocks_are_valid_bash(page: Path):
    for b in (b for b in SHELL_BLOCKS if b.page == page):
        r = subprocess.run(["bash", "-n", "-c", b.body], capture_output=True, text=True)
        assert r.returncode == 0, f"{b.where}: {r.stderr.strip()}"
        for argv in split_shell(b.body)[0]:
            assert argv[0] != "<unparsable>", f"{b.where}: {argv}"


def _toml_blocks() -> Iterator[tuple[str, str, str]]:
    """(where, what it is for, text) of every TOML block and TOML here-document."""
    for b in ALL:
        if b.lang == "toml":
            yield b.where, "", b.body
        elif b.lang in SHELL:
            for doc in split_shell(b.body)[1]:
                if doc.target and doc.target.endswith(".toml"):
                    yield b.where, doc.target, doc.body


@pytest.mark.parametrize(("where", "target", "text"), list(_toml_blocks()), ids=str)
def test_toml_blocks_are_read_by_their_parser(where: str, target: str, text: str):
    """A mapping is read as a mapping, a CAN matrix mapping as one, a key file as one, the
    rest as a configuration: every key exists and every value is valid."""
    from ecu.bus.matrix import MatrixMapping
    from ecu.errors import EcuDobError
    from hil.config import HilConfig
    from hil.recording import build_mapping

    tree = tomllib.loads(text)
    try:
        if "command" in tree:
            MatrixMapping.model_validate(tree)
        elif {"speed", "air", "torque"} <= set(tree):
            build_mapping(tree)
        elif "key" in tree or "messages" in tree:
            keys = [tree.get("key"), *tree.get("messages", {}).values()]
            assert all(re.fullmatch(r"[0-9a-f]{32}", k) for k in keys if k is not None)
        else:
            HilConfig.model_validate(tree)
    except (EcuDobError, ValueError) as exc:
        pytest.fail(f"{where} {target}: {exc}")


@pytest.mark.parametrize("block", [b for b in ALL if b.lang == "python"], ids=lambda b: b.where)
def test_python_blocks_compile(block: Block):
    compile(block.body, block.where, "exec")


def test_python_heredocs_compile():
    for b in SHELL_BLOCKS:
        if ".venv/bin/python -" in b.body:
            for doc in split_shell(b.body)[1]:
                compile(doc.body, b.where, "exec")


def test_nothing_points_outside_the_repository():
    for page in PAGES:
        text = page.read_text(encoding="utf-8")
        for bad in ("../shared", "/work/", "DESIGN.md", "DESIGN §"):
            assert bad not in text, f"{_rel(page)}: {bad!r}"


def test_every_make_target_named_exists():
    targets = set(re.findall(r"^([a-z][a-z-]*):", (ROOT / "Makefile").read_text(), re.M))
    used = {argv[1] for _, argv in COMMANDS if argv[0] == "make" and len(argv) > 1}
    named = set(re.findall(r"`make ([a-z-]+)`", "\n".join(p.read_text() for p in PAGES)))
    assert used and (used | named) <= targets, (used | named) - targets


def test_the_readme_is_short_and_begins_with_the_set_up():
    text = README.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 200
    first = blocks(README)[0]
    assert first.line <= 3, "the set-up commands come first"
    assert [a[:2] for a in split_shell(first.body)[0]] == [["make", "demo"], ["make", "test"]]


def test_the_readme_links_resolve():
    text = README.read_text(encoding="utf-8")
    for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text):
        if "://" not in target:
            assert (ROOT / target).exists(), target


# -- running them ------------------------------------------------------------------------


def _workdir(tmp: Path) -> Path:
    """A fresh directory with the repository's files (not the build), and ``out/`` as
    ``make demo`` leaves it."""
    repo = tmp / "main"
    repo.mkdir()
    for name in ("configs", "tests", "dbc", "scripts", "benchmarks", ".venv"):
        (repo / name).symlink_to(ROOT / name)
    (repo / "out").mkdir()
    return repo


def expect(block: Block, output: str) -> None:
    """Every line of the block's ``text`` block is a line of what it printed (``…``: any
    text)."""
    if block.expected is None:
        return
    got = [line.strip() for line in output.splitlines()]
    for want in block.expected.splitlines():
        if not want.strip():
            continue
        pattern = ".*?".join(re.escape(part) for part in want.strip().split("…"))
        assert any(re.fullmatch(pattern, g) for g in got), (
            f"{block.where}: expected a line\n  {want.strip()}\nin\n" + "\n".join(got[-20:])
        )


QUICK_BLOCKS = [b for b in SHELL_BLOCKS if b.quick]


@pytest.mark.parametrize(
    "page", sorted({b.page for b in QUICK_BLOCKS}), ids=_rel
)  # fmt: skip
def test_quick_blocks_run_and_print_what_the_page_says(
    page: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd
):
    """The quick blocks of a page, in order, in process (``main([...])``), in a fresh
    directory: each exits 0 and prints what its page says."""
    from ecu.cli import main as ecu_main
    from hil.cli import main as hil_main

    monkeypatch.chdir(_workdir(tmp_path))
    mains = {"hil": hil_main, "ecu": ecu_main}
    for b in (b for b in QUICK_BLOCKS if b.page == page):
        capfd.readouterr()
        for argv in split_shell(b.body)[0]:
            assert argv[0] in TOOLS, f"{b.where}: a quick block runs only hil and ecu"
            assert mains[TOOLS[argv[0]]](argv[1:]) == 0, f"{b.where}: {' '.join(argv)}"
        out = capfd.readouterr()
        expect(b, out.out + out.err)


SKIP_BLOCK = ("sudo", "vcan", "socketcan", "can0", "dask scheduler", "dask worker", "s3://",
              "make ", "/shared/", "/opt/", "bench/2024", "my-bench", "py-spy",
              "pyinstrument", "benchmarks/bench_")  # fmt: skip
"""What a block needs that a test run has not: privileges, SocketCAN, a cluster, files of
the user's, minutes of benchmarking."""


@pytest.mark.skipif(
    not os.environ.get("ECU_DOB_README_RUN"),
    reason="runs every command block of README and docs (minutes): ECU_DOB_README_RUN=1",
)
@pytest.mark.parametrize(
    "page", sorted({b.page for b in ALL if b.lang in SHELL | {"python"}}), ids=_rel
)
def test_blocks_run_as_written(page: Path, tmp_path: Path):
    """Every shell and Python block of a page that needs no privileges, no SocketCAN and no
    cluster runs, in order, in a fresh directory (``bash -e``; ``.venv/bin/python``), and
    prints what the page says."""
    repo = _workdir(tmp_path)
    failures = []
    for b in (b for b in ALL if b.page == page and b.lang in SHELL | {"python"}):
        if any(s in b.body for s in SKIP_BLOCK):
            continue
        argv = ["bash", "-e", "-c", b.body]
        if b.lang == "python":
            argv = [str(ROOT / ".venv/bin/python"), "-c", b.body]
        r = subprocess.run(argv, cwd=repo, capture_output=True, text=True, timeout=900)
        if r.returncode != 0:
            tail = (r.stderr or r.stdout).strip().splitlines()[-1:] or [""]
            failures.append(f"{b.where}: status {r.returncode}: {tail[0]}")
            continue
        try:
            expect(b, r.stdout + r.stderr)
        except AssertionError as exc:
            failures.append(str(exc))
    assert not failures, "\n".join(failures)
