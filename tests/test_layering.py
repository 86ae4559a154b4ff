"""pi2vec_core stays pure: importing every module loads no prefect, duckdb or pyarrow."""

import ast
import pkgutil
import subprocess
import sys
from pathlib import Path

import pi2vec_core

FORBIDDEN = ("prefect", "duckdb", "pyarrow")
CORE = Path(pi2vec_core.__file__).parent


def test_core_source_has_no_forbidden_imports():
    offenders = []
    for path in CORE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            offenders += [f"{path.name}: {n}" for n in names if n.split(".")[0] in FORBIDDEN]
    assert not offenders, offenders


def test_importing_every_core_module_loads_no_forbidden_package():
    modules = [f"pi2vec_core.{m.name}" for m in pkgutil.iter_modules([str(CORE)])]
    code = (
        "import importlib, sys\n"
        f"for m in {modules!r}: importlib.import_module(m)\n"
        f"print(sorted(p for p in {FORBIDDEN!r} if p in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout
    assert len(modules) >= 6
