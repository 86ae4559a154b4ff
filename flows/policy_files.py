"""One record per policy file of a run, worked out once: a checkpoint (or an ``expert:`` spec, or a
zoo member) with its identity, the setting its declared cameras put it in, its sidecar's fields,
the returns declared for its bytes and any fault of the file itself. The stages read this record;
none of them opens the sidecar or hashes the bytes again.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pi2vec_domains.policies import declared_inputs, read_sidecar
from pi2vec_domains.protocol import camera_of, setting_name
from pi2vec_domains.registry import is_expert_spec, policy_identity
from storage.files import resolve_in_store, sha256_json


@dataclass(frozen=True)
class PolicyFile:
    """A policy file of the run.

    Attributes:
      name: what reports and the CLI call it (a checkpoint's file stem).
      reference: its path, or an ``expert:`` spec.
      kind: "checkpoint", or the zoo member's kind.
      measure: whether the run measures its returns by rollouts (the zoo's members).
      setting: the (dataset, cameras) setting it is ranked in.
      metadata: the sidecar's fields (or the zoo's record of the member).
      inputs_key: hash of the inputs and image range its sidecar declares ("" for none).
      policy_id: sha256 of its bytes (of the spec's canonical form); None when they cannot be read.
      declared_returns: the returns declared for its bytes (`pi2vec add --returns`), or ().
      error: why this file cannot be used (unreadable, or a bad sidecar): it fails alone.
      measured_return: the catalog's measured return, once the run recorded the outcomes.
    """

    name: str
    reference: str
    kind: str
    measure: bool
    setting: str
    metadata: Mapping[str, Any] = field(default_factory=dict)
    inputs_key: str = ""
    policy_id: str | None = None
    declared_returns: tuple[float, ...] = ()
    error: str | None = None
    measured_return: float | None = None

    @property
    def task(self) -> str:
        """The setting, as the catalog's ``task`` column names it."""
        return self.setting

    @property
    def readable(self) -> bool:
        """Its bytes were read (an identity), so it has a catalog row even if it fails."""
        return self.policy_id is not None

    def known_measurement(self, rolled_out: dict | None) -> dict | None:
        """Its measurement: its rollouts, else the returns declared in a CSV, else its sidecar's mean."""
        if rolled_out is not None:
            return rolled_out
        if self.declared_returns:
            returns = list(self.declared_returns)
            return {"mean_return": sum(returns) / len(returns), "episode_returns": returns, "source": "declared"}
        if "measured_return" in self.metadata:
            return {"mean_return": float(self.metadata["measured_return"])}
        return None

    def catalog_row(self) -> dict:
        """What register_policies records for it."""
        return {"policy_id": self.policy_id, "name": self.name, "reference": self.reference, "kind": self.kind,
                "task": self.task}

    def with_measured_return(self, value: float | None) -> "PolicyFile":
        return dataclasses.replace(self, measured_return=value)


def identified(reference: str) -> tuple[str | None, str | None]:
    """(policy_id, None), or (None, why its bytes cannot be read)."""
    try:
        return policy_identity(reference), None
    except (FileNotFoundError, ValueError) as error:
        return None, str(error)


def checkpoint_file(checkpoint: str, base_setting: str, declared: dict[str, list[float]]) -> PolicyFile:
    """A checkpoint named by the user (``declared``: policy_id -> returns from a returns CSV). A bad
    sidecar or unreadable bytes are kept as the file's error: it fails alone, later."""
    is_spec = is_expert_spec(checkpoint)
    metadata, cameras, inputs_key, sidecar_error = {}, (), "", None
    try:
        if not is_spec:
            metadata = read_sidecar(checkpoint)
            declared_shapes = declared_inputs(metadata, str(Path(checkpoint).with_suffix(".json")))
            if declared_shapes:
                cameras = tuple(sorted(c for c in map(camera_of, declared_shapes[0]) if c))
                inputs_key = sha256_json([metadata["inputs"], metadata.get("image_range")])
    except ValueError as error:
        metadata, sidecar_error = {}, str(error)
    policy_id, unreadable = identified(checkpoint)
    return PolicyFile(checkpoint if is_spec else Path(checkpoint).stem, checkpoint, "checkpoint", False,
                      setting_name(base_setting, cameras), metadata, inputs_key, policy_id,
                      tuple(declared.get(policy_id) or ()) if policy_id else (), unreadable or sidecar_error)


def zoo_file(store: str, member: dict, setting: str) -> PolicyFile:
    """A member of the built-in zoo, as the zoo task records it (its reference store-relative)."""
    reference = member["reference"] if is_expert_spec(member["reference"]) else str(
        resolve_in_store(store, member["reference"]))
    policy_id, unreadable = identified(reference)
    return PolicyFile(member["name"], reference, member["metadata"].get("kind", "zoo"), True, setting,
                      member["metadata"], policy_id=policy_id, error=unreadable)
