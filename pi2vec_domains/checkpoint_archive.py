"""Opening someone else's ``.pt2`` without running anything it carries.

``torch.export.load`` (torch 2.14) is not safe on an untrusted archive: entries flagged
``use_pickle``, opaque constants and legacy layouts go through unrestricted unpickling, the serde
retries a failed weights-only load of the sample inputs with ``weights_only=False``, the 2.7 zip
layout has its own pickled fallback, ``data/aotinductor/`` holds shared libraries that are
dlopened, symbolic shapes are parsed with ``sympy.sympify`` (an ``eval``), and ``guards_code`` is
compiled into a Python function by ``.module()`` (legitimate exports carry it: the caller asks
for ``.module(check_guards=False)``, which never compiles it).

So an archive is checked before torch sees it, entry by entry against what a plain
``torch.export.save`` of a tensors-only program writes, and what torch then reads is a fresh
archive holding exactly the entries that were checked (no zip-parser differences). Every torch
pickle in the process is forced to the weights-only unpickler as a second wall.
"""

from __future__ import annotations

import ast
import io
import json
import os
import re
import tokenize
import zipfile

import torch

MODEL = "model"
FIXED_ENTRIES = {"archive_format", "archive_version", "byteorder", ".data/version", ".data/serialization_id"}
WEIGHTS_CONFIG = f"data/weights/{MODEL}_weights_config.json"
CONSTANTS_CONFIG = f"data/constants/{MODEL}_constants_config.json"
PROGRAM = f"models/{MODEL}.json"
SAMPLE_INPUTS = f"data/sample_inputs/{MODEL}.pt"
PAYLOAD_NAME = re.compile(r"^(weight|tensor)_\d+$")

RE_EXPORT = ("re-export it with torch.export.save(torch.export.export(model, example_inputs), path) from a model "
             "whose weights, buffers and constants are plain tensors (no custom objects, no AOTInductor package)")

# Names a symbolic-shape expression may use: sympy's own constructors and torch's sympy functions.
SYMPY_NAMES = {
    "Symbol", "Integer", "Float", "Rational", "Add", "Mul", "Pow", "Mod", "Max", "Min", "Abs", "floor", "ceiling",
    "Eq", "Ne", "Lt", "Le", "Gt", "Ge", "Equality", "Unequality", "StrictLessThan", "StrictGreaterThan",
    "LessThan", "GreaterThan", "And", "Or", "Not", "Xor", "true", "false", "oo", "zoo", "nan", "Piecewise",
    "ExprCondPair", "True", "False", "None", "Identity", "FloorDiv", "ModularIndexing", "Where", "PythonMod",
    "CleanDiv", "CeilToInt", "FloorToInt", "CeilDiv", "LShift", "RShift", "PowByNatural", "FloatPow",
    "FloatTrueDiv", "IntTrueDiv", "IsNonOverlappingAndDenseIndicator", "TruncToFloat", "TruncToInt",
    "RoundToInt", "RoundDecimal", "ToFloat",
    # Symbol assumptions, written as keyword arguments by sympy's srepr.
    "integer", "positive", "negative", "nonnegative", "nonpositive", "real", "finite", "infinite", "zero",
    "nonzero", "rational", "commutative", "even", "odd", "extended_real", "extended_positive",
    "extended_negative", "extended_nonnegative", "extended_nonpositive", "extended_nonzero",
}
SYMBOL_NAME = re.compile(r"^[a-z]{1,8}[0-9]+$")  # s0, u3, zuf0 ...
EXPRESSION_OPERATORS = {"(", ")", ",", "+", "-", "*", "/", "**", "//", "%", "=", "<", ">", "<=", ">=", "==", "!="}


class UnsafeArchiveError(ValueError):
    """An archive holding something that would run code, or a layout we do not open."""


class UnreadableArchiveError(UnsafeArchiveError):
    """Not a zip archive at all, or one whose entries cannot be read (e.g. a truncated copy)."""


def forbid_unrestricted_torch_unpickling() -> None:
    """Make every ``torch.load`` of this process (and its children) use the weights-only unpickler."""
    os.environ["TORCH_FORCE_WEIGHTS_ONLY_LOAD"] = "1"
    os.environ.pop("TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD", None)


def _archive_entries(data: bytes) -> dict[str, bytes]:
    """Entry name (without the archive's root folder) -> bytes; refuses anything not laid out as one folder."""
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
        infos = archive.infolist()
    except (zipfile.BadZipFile, ValueError, OSError) as error:
        raise UnreadableArchiveError(f"not a zip archive ({error})") from None
    names = [info.filename for info in infos]
    if len(set(names)) != len(names):
        raise UnsafeArchiveError("the archive names an entry twice")
    roots = {name.split("/", 1)[0] for name in names}
    if len(roots) != 1 or any("/" not in name for name in names):
        raise UnsafeArchiveError("entries outside one root folder: the torch 2.7 zip layout or not a torch.export "
                                 "archive; " + RE_EXPORT)
    root = roots.pop()
    try:
        return {name[len(root) + 1:]: archive.read(name) for name in names if not name.endswith("/")}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as error:  # truncated, bad CRC
        raise UnreadableArchiveError(f"an entry cannot be read ({error})") from None


def _payload_config(entries: dict[str, bytes], config_name: str) -> dict:
    try:
        config = json.loads(entries[config_name])["config"]
    except KeyError:
        raise UnsafeArchiveError(f"{config_name} is missing (a legacy layout?); {RE_EXPORT}") from None
    except (json.JSONDecodeError, TypeError, UnicodeDecodeError):
        raise UnsafeArchiveError(f"{config_name} is not valid JSON") from None
    if not isinstance(config, dict):
        raise UnsafeArchiveError(f"{config_name} is not a payload config")
    for fqn, meta in config.items():
        path_name = meta.get("path_name") if isinstance(meta, dict) else None
        if not isinstance(path_name, str):
            raise UnsafeArchiveError(f"{config_name}: entry {fqn!r} has no path_name")
        if meta.get("use_pickle"):
            raise UnsafeArchiveError(f"{config_name}: {fqn!r} is stored as a pickle (use_pickle); {RE_EXPORT}")
        if not PAYLOAD_NAME.match(path_name):
            raise UnsafeArchiveError(f"{config_name}: {fqn!r} is a {path_name.rsplit('_', 1)[0]!r} object, not a "
                                     f"tensor; {RE_EXPORT}")
    return config


def check_expression(expression: str) -> None:
    """Refuse a symbolic-shape expression that is anything but sympy arithmetic on symbols and numbers."""
    try:
        tokens = list(tokenize.generate_tokens(io.StringIO(expression).readline))
    except (tokenize.TokenError, SyntaxError, IndentationError):
        raise UnsafeArchiveError(f"symbolic shape {expression[:80]!r} is not an expression; {RE_EXPORT}") from None
    for token in tokens:
        kind, text = token.type, token.string
        if kind in (tokenize.NEWLINE, tokenize.NL, tokenize.ENDMARKER, tokenize.NUMBER):
            continue
        if kind == tokenize.NAME and (text in SYMPY_NAMES or SYMBOL_NAME.match(text)):
            continue
        if kind == tokenize.OP and text in EXPRESSION_OPERATORS:
            continue
        if kind == tokenize.STRING:
            value = ast.literal_eval(text)
            if isinstance(value, str) and SYMBOL_NAME.match(value):
                continue
        raise UnsafeArchiveError(f"symbolic shape {expression[:80]!r} holds {text!r}, which is not sympy arithmetic "
                                 f"(torch parses it with an eval); {RE_EXPORT}")


def _check_program(program: bytes) -> None:
    try:
        document = json.loads(program)
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise UnsafeArchiveError(f"{PROGRAM} is not valid JSON") from None
    pending = [document]
    while pending:
        value = pending.pop()
        if isinstance(value, dict):
            for key, item in value.items():
                if key == "expr_str" and isinstance(item, str):
                    check_expression(item)
                else:
                    pending.append(item)
        elif isinstance(value, list):
            pending.extend(value)


def _check_sample_inputs(sample: bytes) -> None:
    try:
        torch.load(io.BytesIO(sample), weights_only=True, map_location="cpu")
    except Exception as error:  # noqa: BLE001 - any failure of the safe unpickler means: refuse
        raise UnsafeArchiveError(f"{SAMPLE_INPUTS} is not plain tensors ({type(error).__name__}); {RE_EXPORT}") from None


def checked_export_archive(data: bytes) -> io.BytesIO:
    """A fresh ``.pt2`` holding exactly the checked entries of ``data``; raises UnsafeArchiveError otherwise."""
    entries = _archive_entries(data)
    if "archive_format" not in entries or PROGRAM not in entries:
        raise UnsafeArchiveError(f"no archive_format or {PROGRAM}: not a torch.export archive; {RE_EXPORT}")
    payloads = set()
    for config_name in (WEIGHTS_CONFIG, CONSTANTS_CONFIG):
        directory = config_name.rsplit("/", 1)[0]
        payloads |= {f"{directory}/{meta['path_name']}" for meta in _payload_config(entries, config_name).values()}
    allowed = FIXED_ENTRIES | {WEIGHTS_CONFIG, CONSTANTS_CONFIG, PROGRAM, SAMPLE_INPUTS} | payloads
    for name in sorted(entries):
        if name in allowed or name.startswith("extra/"):  # extra files are read as text only
            continue
        if name.startswith("data/aotinductor/"):
            raise UnsafeArchiveError(f"it holds an AOTInductor package ({name}): compiled code that loading would "
                                     f"dlopen; {RE_EXPORT}")
        raise UnsafeArchiveError(f"unexpected entry {name!r} (a legacy layout or an added payload); {RE_EXPORT}")
    _check_program(entries[PROGRAM])
    if SAMPLE_INPUTS in entries:
        _check_sample_inputs(entries[SAMPLE_INPUTS])
    fresh = io.BytesIO()
    with zipfile.ZipFile(fresh, "w", zipfile.ZIP_STORED) as archive:
        for name, content in entries.items():
            archive.writestr(f"{MODEL}/{name}", content)
    fresh.seek(0)
    return fresh
