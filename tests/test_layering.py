"""The layers of DESIGN.md, checked on the source: one import direction, left may not import right.

    pi2vec_core  <-  storage  <-  tasks  <-  flows  <-  deploy  <-  pi2vec_cli

pi2vec_core stays pure (no prefect, duckdb or pyarrow, even with them unavailable), and its method
modules import no domain: dims come from the data. Every ``import`` in a file counts, lazy ones too.
"""

import ast
import pkgutil
import subprocess
import sys
from pathlib import Path

import pi2vec_core

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = ("prefect", "duckdb", "pyarrow")
CORE = Path(pi2vec_core.__file__).parent
LAYERS = ("pi2vec_core", "storage", "tasks", "flows", "deploy", "pi2vec_cli")
METHOD_MODULES = ("successor", "aggregate", "baselines", "encoders", "evaluation", "features", "representation",
                  "uncertainty", "active_selection", "ranking", "study", "reporting", "seeding", "validation")


def imported_names(path: Path) -> list[str]:
    names = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.append(node.module)
    return names


def test_core_source_has_no_forbidden_imports():
    offenders = [f"{path.relative_to(ROOT)}: {name}" for path in CORE.rglob("*.py") for name in imported_names(path)
                 if name.split(".")[0] in FORBIDDEN]
    assert not offenders, offenders


def test_every_layer_imports_only_the_layers_below_it():
    offenders = []
    for depth, layer in enumerate(LAYERS):
        above = set(LAYERS[depth + 1:])
        for path in (ROOT / layer).rglob("*.py"):
            offenders += [f"{path.relative_to(ROOT)} imports {name}" for name in imported_names(path)
                          if name.split(".")[0] in above]
    storage_prefect = [f"{p.relative_to(ROOT)}" for p in (ROOT / "storage").rglob("*.py")
                       if any(n.split(".")[0] == "prefect" for n in imported_names(p))]
    assert not offenders, offenders
    assert not storage_prefect, storage_prefect


def test_method_modules_import_no_domain():
    offenders = [f"{module}: {name}" for module in METHOD_MODULES
                 for name in imported_names(CORE / f"{module}.py") if name.startswith("pi2vec_core.domains")]
    assert not offenders, offenders
    assert all((CORE / f"{m}.py").is_file() for m in METHOD_MODULES)  # the list names real modules


def test_every_core_module_imports_with_the_forbidden_packages_unavailable():
    # sys.modules[name] = None makes any import of it fail; third-party libraries that use
    # pyarrow optionally (pandas via scikit-learn) then do without, and our code must too.
    modules = [m.name for m in pkgutil.walk_packages([str(CORE)], prefix="pi2vec_core.")]
    code = (
        "import importlib, sys\n"
        f"for p in {FORBIDDEN!r}: sys.modules[p] = None\n"
        f"for m in {modules!r}: importlib.import_module(m)\n"
        "print('imported', len(sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-3000:]
    assert len(modules) >= 15 and "pi2vec_core.domains.metaworld.envs" in modules
