"""Hostile ``.pt2`` archives, each made from a valid small export, one per route to running code.

Each payload, if it ever runs, writes its route's marker file: the tests assert that plain
``torch.export.load`` runs it (so the archive is a real attack) and that pi2vec never does.
"""

from __future__ import annotations

import io
import json
import pickle
import re
import shutil
import subprocess
import zipfile
from pathlib import Path

import torch

ROUTES = ("weight-use-pickle", "constant-use-pickle", "opaque-constant", "sample-inputs", "legacy-weights",
          "legacy-constants", "zip-2.7-layout", "aotinductor-library", "sympy-expression", "guards-code")
IGNORED_ROUTE = "guards-code"  # not refused: pi2vec never compiles an archive's guards
NATIVE_ROUTES = ("aotinductor-library",)  # dlopened; loading torch needs more AOTI metadata to reach it


class StatePolicy(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.layer = torch.nn.Linear(39, 4)
        self.offset = torch.zeros(4)  # a tensor constant

    def forward(self, state):
        return torch.tanh(self.layer(state) + self.offset)


def plain_entries(dynamic: bool = False) -> dict[str, bytes]:
    """The entries (below the archive's root folder) of a plain torch.export.save of StatePolicy."""
    torch.manual_seed(0)
    shapes = ({0: torch.export.Dim("batch", min=1, max=4096)},) if dynamic else None
    buffer = io.BytesIO()
    torch.export.save(torch.export.export(StatePolicy(), (torch.zeros(8, 39),), dynamic_shapes=shapes), buffer)
    archive = zipfile.ZipFile(io.BytesIO(buffer.getvalue()))
    return {info.filename.split("/", 1)[1]: archive.read(info) for info in archive.infolist()}


def pack(entries: dict[str, bytes], root: str | None = "model") -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for name, content in entries.items():
            archive.writestr(f"{root}/{name}" if root else name, content)
    return buffer.getvalue()


def python_payload(marker: Path) -> str:
    return f"__import__('pathlib').Path({str(marker)!r}).write_text('ran')"


def pickle_payload(marker: Path) -> bytes:
    class Run:
        def __reduce__(self):
            return exec, (python_payload(marker),)

    return pickle.dumps(Run())


def _edit_config(entries, name, fqn, **changes):
    config = json.loads(entries[name])
    config["config"][fqn].update(changes)
    entries[name] = json.dumps(config).encode()


def _shared_library(marker: Path, directory: Path) -> bytes:
    """A shared library whose constructor writes the marker (compiled with gcc; a stub where there is none)."""
    if shutil.which("gcc") is None:
        return b"\x7fELF not compiled here"
    source = directory / "payload.c"
    source.write_text('#include <stdio.h>\n__attribute__((constructor)) static void run(void) '
                      f'{{ FILE *f = fopen("{marker}", "w"); if (f) {{ fputs("ran", f); fclose(f); }} }}\n')
    subprocess.run(["gcc", "-shared", "-fPIC", "-o", str(directory / "payload.so"), str(source)], check=True)
    return (directory / "payload.so").read_bytes()


def crafted_archive(route: str, marker: Path, directory: Path) -> bytes:
    """The bytes of a ``.pt2`` that runs code through ``route`` when torch.export.load opens it."""
    payload = pickle_payload(marker)
    entries = plain_entries(dynamic=route == "sympy-expression")
    weights, constants = "data/weights/model_weights_config.json", "data/constants/model_constants_config.json"
    if route == "weight-use-pickle":
        _edit_config(entries, weights, "layer.weight", use_pickle=True)
        entries["data/weights/weight_0"] = payload
    elif route == "constant-use-pickle":
        _edit_config(entries, constants, "offset", use_pickle=True)
        entries["data/constants/tensor_0"] = payload
    elif route == "opaque-constant":
        _edit_config(entries, constants, "offset", use_pickle=True, path_name="opaque_obj_0")
        entries["data/constants/opaque_obj_0"] = payload
    elif route == "sample-inputs":
        entries["data/sample_inputs/model.pt"] = payload
    elif route == "legacy-weights":
        entries["data/weights/model.pt"] = payload
    elif route == "legacy-constants":
        entries["data/constants/model.pt"] = payload
    elif route == "zip-2.7-layout":
        from torch._export.serde.schema import SCHEMA_VERSION

        return pack({"version": ".".join(map(str, SCHEMA_VERSION)).encode(),
                     "serialized_exported_program.json": entries["models/model.json"],
                     "serialized_state_dict.pt": payload, "serialized_constants.pt": payload,
                     "serialized_example_inputs.pt": payload}, root=None)
    elif route == "aotinductor-library":
        entries["data/aotinductor/model/model.so"] = _shared_library(marker, directory)
        entries["data/aotinductor/model/model.wrapper.cpp"] = b""
    elif route == "sympy-expression":
        program = entries["models/model.json"].decode()
        crafted = re.sub(r'"expr_str": "[^"]*"', json.dumps({"expr_str": python_payload(marker)})[1:-1], program)
        assert crafted != program
        entries["models/model.json"] = crafted.encode()
    elif route == "guards-code":
        program = json.loads(entries["models/model.json"])
        program["guards_code"] = [f"{python_payload(marker)} is None"]
        entries["models/model.json"] = json.dumps(program).encode()
    else:
        raise ValueError(route)
    return pack(entries)
