"""The layers of DESIGN.md, checked on the folders: one import direction, left may not import right.

    pi2vec_core  <-  pi2vec_domains  <-  storage  <-  tasks  <-  flows  <-  deploy  <-  pi2vec_cli

The core imports nothing from the folders to its right (so no domain: dims come from the data) and
stays pure (no prefect, duckdb or pyarrow, even with them unavailable); storage imports no prefect;
above the domains, a domain is named only through ``pi2vec_domains.registry``. Every ``import`` in
a file counts, lazy ones too.
"""

import ast
import pkgutil
import re
import subprocess
import sys
from pathlib import Path

import pi2vec_core

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = ("prefect", "duckdb", "pyarrow")
CORE = Path(pi2vec_core.__file__).parent
LAYERS = ("pi2vec_core", "pi2vec_domains", "storage", "tasks", "flows", "deploy", "pi2vec_cli")
DOMAIN_PACKAGES = ("pi2vec_domains.metaworld", "pi2vec_domains.imported")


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


def test_the_layers_are_the_folders_and_nothing_else_holds_code():
    folders = {p.name for p in ROOT.iterdir() if p.is_dir() and (p / "__init__.py").is_file()}
    assert folders == set(LAYERS)


def test_above_the_domains_a_domain_is_named_only_through_the_registry():
    offenders = [f"{path.relative_to(ROOT)} imports {name}" for layer in LAYERS[2:]
                 for path in (ROOT / layer).rglob("*.py") for name in imported_names(path)
                 if name.startswith(DOMAIN_PACKAGES)]
    assert not offenders, offenders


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
    assert len(modules) >= 12 and "pi2vec_core.successor" in modules


SQL = re.compile(r"\bselect\b[\s\S]*\bfrom\b", re.IGNORECASE)


def test_the_command_line_asks_the_catalog_through_named_methods_not_sql():
    offenders = []
    for path in (ROOT / "pi2vec_cli").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) \
                    and node.func.attr in ("query", "execute", "transaction"):
                offenders.append(f"{path.relative_to(ROOT)}:{node.lineno} calls .{node.func.attr}(...)")
            elif isinstance(node, ast.Constant) and isinstance(node.value, str) and SQL.search(node.value):
                offenders.append(f"{path.relative_to(ROOT)}:{node.lineno} holds SQL {node.value[:40]!r}")
        offenders += [f"{path.relative_to(ROOT)} imports duckdb" for name in imported_names(path)
                      if name.split(".")[0] == "duckdb"]
    assert not offenders, offenders
