"""The records that cross from one task to the next: frozen, typed, each with the content key the cache hashes.

A record says where its data is (``path``, store-relative once a task wrote it) and what it is
(``content_key``). The cache policy (tasks.common.CONTENT_CACHE) hashes a record input by its content
key, never by its location, so a moved or copied store keeps every cache entry. A task result persists
as plain JSON (tasks.result_records): a record is written with its type's name and read back only as
one of the types in ``RECORD_TYPES`` — data, never code.

    DatasetRef    the dataset D: its manifest's key and file hash, rows, cameras, spec
    PolicyFile    one policy file of a run, worked out once from the checkpoint and its sidecar
    ActionsRef    π(s) on every dataset state (act)
    FeaturesRef   φ of one view (encode-view) or the summed, reduced φ (prepare-features)
    TrainedPsi    Ψ_π over D_can and the saved ψ model (train-psi)
    PolicyBranch  one policy's actions, Ψ per label and FQE value, as the catalog stage stores them
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pi2vec_domains.protocol import DatasetSpec
from storage.files import resolve_in_store


def _fields(record) -> dict[str, Any]:
    return {f.name: getattr(record, f.name) for f in dataclasses.fields(record)}


@dataclass(frozen=True)
class DatasetRef:
    """The offline dataset D.

    Attributes:
      path: its directory (store-relative in a task's result; absolute once the flow located it).
      key: the manifest's key; sha: the hash of the manifest's file list (what the data is).
      rows: its rows; cameras: the views the image encoders see; spec: its shape.
      lossy_frames: camera -> encoding, for cameras whose frames are lossy (the report says so).
      demonstrations: the episodes marked as demonstrations at import, or None.
    """

    path: str
    key: str
    sha: str
    rows: int
    cameras: tuple[str, ...]
    spec: DatasetSpec
    lossy_frames: Mapping[str, str] = field(default_factory=dict)
    demonstrations: tuple[int, ...] | None = None

    def content_key(self) -> dict:
        return {"key": self.key, "sha": self.sha}

    def directory(self, store: str | Path) -> Path:
        return resolve_in_store(store, self.path)

    def located(self, store: str | Path) -> "DatasetRef":
        """The record with its path absolute (resolved in ``store``)."""
        return dataclasses.replace(self, path=str(self.directory(store)))

    def to_dict(self) -> dict:
        return {**_fields(self), "cameras": list(self.cameras), "spec": self.spec.to_dict(),
                "lossy_frames": dict(self.lossy_frames),
                "demonstrations": None if self.demonstrations is None else list(self.demonstrations)}

    @classmethod
    def from_dict(cls, values: Mapping) -> "DatasetRef":
        marked = values.get("demonstrations")
        return cls(str(values["path"]), str(values["key"]), str(values["sha"]), int(values["rows"]),
                   tuple(values["cameras"]), DatasetSpec.from_dict(values["spec"]),
                   dict(values.get("lossy_frames") or {}), None if marked is None else tuple(int(e) for e in marked))


@dataclass(frozen=True)
class _MatrixFile:
    """A Parquet matrix file the store holds (storage.arrays): where it is and its hash (what it is)."""

    path: str
    sha: str

    def content_key(self) -> dict:
        return {"sha": self.sha}

    def to_dict(self) -> dict:
        return _fields(self)

    @classmethod
    def from_dict(cls, values: Mapping):
        return cls(**values)  # a missing or unknown field raises: the record is refused


@dataclass(frozen=True)
class ActionsRef(_MatrixFile):
    """π(s) on every dataset state."""


@dataclass(frozen=True)
class FeaturesRef(_MatrixFile):
    """φ over the dataset's rows, ``dim`` wide; ``fingerprint``: the encoder's (one view's φ only)."""

    dim: int = 0
    fingerprint: str = ""


@dataclass(frozen=True)
class TrainedPsi:
    """Ψ_π over D_can for one (policy, encoder, variant), and the ψ model saved under ``sf_path``."""

    psi: tuple[float, ...]
    sf_key: str
    sf_path: str
    steps: int
    stopped_early: bool

    def content_key(self) -> dict:
        return {"sf_key": self.sf_key, "psi": list(self.psi)}

    def to_dict(self) -> dict:
        return {**_fields(self), "psi": list(self.psi)}

    @classmethod
    def from_dict(cls, values: Mapping) -> "TrainedPsi":
        return cls(tuple(float(v) for v in values["psi"]), str(values["sf_key"]), str(values["sf_path"]),
                   int(values["steps"]), bool(values["stopped_early"]))


@dataclass(frozen=True)
class PolicyFile:
    """A policy file of the run (built by flows.policy_files; no stage opens the sidecar or hashes
    the bytes again).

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

    def content_key(self) -> dict:
        """What the policy computes on the dataset: its bytes and the inputs its sidecar declares
        (not where the file is, nor the setting it is ranked in)."""
        return {"policy_id": self.policy_id, "inputs_key": self.inputs_key}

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

    def to_dict(self) -> dict:
        return {**_fields(self), "metadata": dict(self.metadata), "declared_returns": list(self.declared_returns)}

    @classmethod
    def from_dict(cls, values: Mapping) -> "PolicyFile":
        return cls(**{**values, "metadata": dict(values.get("metadata") or {}),
                      "declared_returns": tuple(values.get("declared_returns") or ())})


@dataclass(frozen=True)
class PolicyBranch:
    """One policy's branch after training: its actions, Ψ per "<encoder>/<variant>" label, its FQE
    value (None when FQE is off or failed) and the first error of its branch."""

    policy_id: str
    actions: ActionsRef
    psi: Mapping[str, TrainedPsi]
    fqe: float | None = None
    error: str | None = None


# What a persisted task result may hold besides plain JSON: these types, by name, and nothing else.
RECORD_TYPES = {cls.__name__: cls for cls in (DatasetRef, ActionsRef, FeaturesRef, TrainedPsi, PolicyFile)}


def content_of(value: Any) -> Any:
    """``value`` with every record in it replaced by its content key (what a cache key hashes)."""
    if hasattr(value, "content_key") and dataclasses.is_dataclass(value):
        return {"record": type(value).__name__, **value.content_key()}
    if isinstance(value, Mapping):
        return {k: content_of(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [content_of(v) for v in value]
    return value
