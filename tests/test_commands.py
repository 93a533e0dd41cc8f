"""One module per command (``ecu.commands``, ``hil.commands``): the command lines import the
module of the command that runs and nothing heavy it does not use."""

from __future__ import annotations

import importlib
import json
import subprocess
import sys
from pathlib import Path

import pytest

import ecu.cli
import hil.cli
from ecu.commandline import chosen_command, make_parser

ROOT = Path(__file__).resolve().parent.parent

_PROCESS = """
import json, sys
sys.argv = {argv!r}
from {cli}.cli import main
status = main()
print(json.dumps([status, sorted(m for m in sys.modules if '.commands.' in m),
                  [m for m in {heavy!r} if sys.modules.get(m) is not None]]))
"""

HEAVY = ("pandas", "pyarrow", "asammdf", "dask", "distributed", "matplotlib", "rich")


@pytest.mark.parametrize("cli", [ecu.cli, hil.cli])
def test_every_command_is_a_module_of_the_same_small_protocol(cli):
    for name, module in cli.COMMANDS.items():
        mod = importlib.import_module(module)
        assert isinstance(mod.HELP, str) and mod.HELP
        assert callable(mod.add_arguments) and callable(mod.run), name
    parser = make_parser(cli.__name__.split(".")[0], cli.build)  # all of them, as the docs do
    assert parser.format_help().count("\n") > 10


def test_the_command_is_the_first_word_that_is_not_an_option():
    commands = hil.cli.COMMANDS
    assert chosen_command(["-v", "-q", "bench", "--strokes", "3"], commands) == "bench"
    assert chosen_command(["--", "import", "x.csv"], commands) == "import"
    assert chosen_command(["--help"], commands) is None
    assert chosen_command(["bogus", "bench"], commands) is None  # argparse says what is wrong


def test_hil_bench_imports_its_own_module_and_nothing_heavy(tmp_path: Path):
    out = tmp_path / "bench.json"
    argv = ["hil", "bench", "--strokes", "300", "--json", str(out)]
    code = _PROCESS.format(argv=argv, cli="hil", heavy=HEAVY)
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)  # fmt: skip
    status, commands, heavy = json.loads(done.stdout.strip().splitlines()[-1])
    assert status == 0, done.stderr[-2000:]
    assert [m for m in commands if m.startswith("hil.")] == [
        "hil.commands.bench",
        "hil.commands.common",
    ]
    assert "ecu.commands.analyze" not in commands
    assert heavy == []  # python-can's MF4 support (asammdf, pandas) is not loaded either
    assert json.loads(out.read_text())["strokes"] == 300
