"""The public face: ``from ecu import …`` and ``from hil import …``.

Each package names its public objects twice (under ``TYPE_CHECKING`` for the type checker,
in ``_WHERE`` for the interpreter, :mod:`ecu.lazy`); the two must agree, every name must
resolve to the object of its module, and importing the package must not load them.
"""

from __future__ import annotations

import ast
import importlib
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _type_checking_imports(package: str) -> dict[str, str]:
    tree = ast.parse((ROOT / package / "__init__.py").read_text())
    names: dict[str, str] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and getattr(node.test, "id", None) == "TYPE_CHECKING":
            for imp in node.body:
                assert isinstance(imp, ast.ImportFrom) and imp.module
                for alias in imp.names:
                    names[alias.asname or alias.name] = imp.module
    return names


@pytest.mark.parametrize("package", ["ecu", "hil"])
def test_public_names_agree_and_resolve(package: str) -> None:
    mod = importlib.import_module(package)
    assert _type_checking_imports(package) == mod._WHERE
    assert sorted(mod.__all__) == sorted(mod._WHERE)
    for name, where in mod._WHERE.items():
        assert getattr(mod, name) is getattr(importlib.import_module(where), name)
        assert name in dir(mod)
    with pytest.raises(AttributeError, match="no attribute 'nothing_here'"):
        mod.nothing_here  # noqa: B018


def test_importing_a_package_loads_none_of_its_public_modules() -> None:
    code = (
        "import sys, ecu, hil, ecu.errors\n"
        "heavy = [m for m in ('ecu.control', 'ecu.analysis.study', 'ecu.identification.fit', "
        "'hil.simulation', 'hil.bench', 'hil.replay', 'hil.fleet', 'scipy.optimize') "
        "if m in sys.modules]\n"
        "print(heavy)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_the_readme_example_uses_only_the_public_names() -> None:
    blocks = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S)
    assert blocks
    for block in blocks:
        for node in ast.walk(ast.parse(block)):
            if isinstance(node, ast.ImportFrom):
                assert node.module in ("ecu", "hil"), node.module
            assert not isinstance(node, ast.Import) or all(
                a.name.split(".")[0] not in ("ecu", "hil") for a in node.names
            )


def test_no_example_imports_from_a_command_line_module() -> None:
    cli = re.compile(r"^\s*(from|import) (ecu|hil)\.(cli|commands|commandline)\b", re.M)
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
    for page in pages:
        for block in re.findall(r"```python\n(.*?)```", page.read_text(), re.S):
            assert not cli.search(block), page
