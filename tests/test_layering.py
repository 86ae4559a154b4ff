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


def test_every_core_module_imports_with_the_forbidden_packages_unavailable():
    # sys.modules[name] = None makes any import of it fail; third-party libraries that use
    # pyarrow optionally (pandas via scikit-learn) then do without, and our code must too.
    modules = [f"pi2vec_core.{m.name}" for m in pkgutil.iter_modules([str(CORE)])]
    code = (
        "import importlib, sys\n"
        f"for p in {FORBIDDEN!r}: sys.modules[p] = None\n"
        f"for m in {modules!r}: importlib.import_module(m)\n"
        "print('imported', len(sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-3000:]
    assert len(modules) >= 10
