"""The code a task runs, as a digest for its cache key (DVC-style: a stage is keyed on what it reads).

A task's code = the definitions of its own module that it references (itself, helpers,
constants), followed transitively, plus every project module those reference by import, and
that module's own project imports in turn (any ``import`` anywhere in the file counts, lazy
ones included: conservative). Sources are compared as their syntax trees, so editing a comment
or reformatting reruns nothing, while a docstring or any code change does.
Third-party packages are not covered (pin them; ``--refresh`` recomputes everything).
"""

from __future__ import annotations

import ast
import functools
import hashlib
import importlib.util
import inspect
import threading
from collections.abc import Callable
from pathlib import Path

PROJECT_PACKAGES = ("pi2vec_core", "pi2vec_domains", "storage", "tasks")
# Where a task's code runs, not what it computes: editing it must not recompute every ψ. The training
# pool runs the task's own function unchanged (tests/test_training_processes.py: the same Ψ bit for bit).
EXECUTION_ONLY = frozenset({"tasks.training_processes"})
# CPython 3.11's ast.parse is not thread-safe ("SystemError: AST constructor recursion depth
# mismatch" when two task threads compute their keys at once, and Prefect then silently runs the
# task without caching it): one digest at a time per process.
_DIGEST_LOCK = threading.RLock()


@functools.cache
def project_module_file(name: str) -> Path | None:
    """The source file of project module ``name`` (None for a non-project, execution-only or unknown module)."""
    if name.split(".")[0] not in PROJECT_PACKAGES or name in EXECUTION_ONLY:
        return None
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.origin or not spec.origin.endswith(".py"):
        return None
    return Path(spec.origin)


@functools.cache
def _parsed(path: Path) -> ast.Module:
    return ast.parse(path.read_text(), filename=str(path))


def _package_of(module: str, path: Path) -> str:
    return module if path.name == "__init__.py" else module.rpartition(".")[0]


def _imported_names(module: str, tree: ast.AST) -> dict[str, str]:
    """Local name -> the project module it comes from, for every import statement in ``tree``."""
    path = project_module_file(module)
    package = _package_of(module, path) if path else ""
    names: dict[str, str] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if project_module_file(alias.name):
                    names[alias.asname or alias.name.split(".")[0]] = alias.name
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = importlib.util.resolve_name("." * node.level + base, package)
            for alias in node.names:
                submodule = f"{base}.{alias.name}"
                source = submodule if project_module_file(submodule) else base
                if project_module_file(source):
                    names[alias.asname or alias.name] = source
    return names


@functools.cache
def module_imports(module: str) -> frozenset[str]:
    """Project modules that ``module`` imports anywhere in its file, with their parent packages."""
    path = project_module_file(module)
    if path is None:
        return frozenset()
    out = set(_imported_names(module, _parsed(path)).values()) | _parents(module)  # a.b runs a/__init__.py
    out.discard(module)
    return frozenset(out)


def module_closure(modules: set[str]) -> set[str]:
    """``modules`` and every project module they import, transitively."""
    seen: set[str] = set()
    pending = [m for m in modules if project_module_file(m)]
    while pending:
        module = pending.pop()
        if module not in seen:
            seen.add(module)
            pending.extend(module_imports(module) - seen)
    return seen


def _top_level_definitions(tree: ast.Module) -> dict[str, ast.stmt]:
    """Name -> the top-level def, class or assignment that binds it."""
    out: dict[str, ast.stmt] = {}
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            out[node.name] = node
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for target in targets:
                for name in ast.walk(target):
                    if isinstance(name, ast.Name):
                        out[name.id] = node
    return out


def _referenced_names(node: ast.AST) -> set[str]:
    return {n.id for n in ast.walk(node) if isinstance(n, ast.Name)}


@functools.cache
def _function_closure(module: str, qualname: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
    path = project_module_file(module)
    if path is None:
        raise ValueError(f"{module}.{qualname} is not project code under {PROJECT_PACKAGES}")
    tree = _parsed(path)
    definitions, imported = _top_level_definitions(tree), _imported_names(module, tree)
    root = definitions.get(qualname.split(".")[0])
    if root is None:
        raise ValueError(f"{qualname} is not a top-level definition of {path}")
    local, modules, pending = {}, set(), [root]
    while pending:
        node = pending.pop()
        key = ast.dump(node)
        if key in local:
            continue
        local[key] = node
        for name in _referenced_names(node):
            if name in imported:
                modules.add(imported[name])
            elif name in definitions and ast.dump(definitions[name]) not in local:
                pending.append(definitions[name])
    # Imports made inside the function bodies count as well (lazy imports).
    for node in local.values():
        modules.update(_imported_names(module, node).values())
    return tuple(sorted(local)), tuple(sorted(module_closure(modules | _parents(module))))


def _parents(module: str) -> set[str]:
    parts = module.split(".")
    return {".".join(parts[:i]) for i in range(1, len(parts))}


def code_modules(fn: Callable) -> list[str]:
    """The project modules whose source ``fn``'s result may depend on (its closure)."""
    fn = inspect.unwrap(getattr(fn, "fn", fn))
    with _DIGEST_LOCK:
        return list(_function_closure(fn.__module__, fn.__qualname__)[1])


@functools.cache
def _module_digest(module: str) -> str:
    return hashlib.sha256(ast.dump(_parsed(project_module_file(module))).encode()).hexdigest()


def code_digest(fn: Callable) -> str:
    """sha256 over ``fn``'s own definitions and the syntax trees of every module in its closure."""
    fn = inspect.unwrap(getattr(fn, "fn", fn))
    with _DIGEST_LOCK:
        return _closure_digest(fn.__module__, fn.__qualname__)


@functools.cache
def _closure_digest(module: str, qualname: str) -> str:
    definitions, modules = _function_closure(module, qualname)
    digest = hashlib.sha256()
    for text in definitions:
        digest.update(text.encode())
    for name in modules:
        digest.update(f"\0{name}\0{_module_digest(name)}".encode())
    return digest.hexdigest()
