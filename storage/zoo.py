"""A zoo directory: TorchScript checkpoints with sidecar JSON, expert specs, and zoo.json.

    zoo/<task>/
      <name>.pt     TorchScript policy (BC, random)
      <name>.json   sidecar: task, how it was made, and for experts the spec string
      zoo.json      the members in order, written last (its presence marks a complete zoo)
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch

from pi2vec_domains.registry import ZooConfig, ZooMember
from storage.files import atomic_file, sha256_json, write_json

INDEX = "zoo.json"


@dataclass(frozen=True)
class StoredPolicy:
    """A zoo member on disk: ``reference`` is a .pt path or an ``expert:`` spec."""

    name: str
    reference: str
    metadata: dict


def zoo_directory(store: str | Path, config: ZooConfig) -> Path:
    """``<store>/zoo/<task>-<config hash>``: a different recipe never overwrites another zoo."""
    return Path(store) / "zoo" / f"{config.task}-{sha256_json(config.to_dict())[:12]}"


def write_zoo(directory: str | Path, members: list[ZooMember], config: dict) -> list[StoredPolicy]:
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    stored = []
    for member in members:
        metadata = dict(member.metadata)
        if member.module is not None:
            path = directory / f"{member.name}.pt"
            with atomic_file(path) as handle:
                torch.jit.save(member.module, handle)
            reference = str(path)
        else:
            metadata["spec"] = member.spec
            reference = member.spec
        write_json(directory / f"{member.name}.json", metadata)
        stored.append(StoredPolicy(member.name, reference, metadata))
    write_json(directory / INDEX, {
        "config": config,
        "members": [{"name": s.name, "reference": Path(s.reference).name if s.reference.endswith(".pt") else s.reference}
                    for s in stored],
    })
    return stored


def read_zoo(directory: str | Path) -> list[StoredPolicy]:
    directory = Path(directory)
    index = directory / INDEX
    if not index.is_file():
        raise FileNotFoundError(f"{directory} holds no {INDEX}: make the zoo first (pi2vec metaworld)")
    members = []
    for entry in json.loads(index.read_text())["members"]:
        reference = entry["reference"]
        if reference.endswith(".pt"):
            reference = str(directory / reference)
        sidecar = directory / f"{entry['name']}.json"
        metadata = json.loads(sidecar.read_text()) if sidecar.is_file() else {}
        members.append(StoredPolicy(entry["name"], reference, metadata))
    return members
