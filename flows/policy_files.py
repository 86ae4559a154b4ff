"""One record per policy file of a run (tasks.records.PolicyFile), worked out once: a checkpoint (or
an ``expert:`` spec, or a zoo member) with its identity, the setting its declared cameras put it in,
its sidecar's fields, the returns declared for its bytes and any fault of the file itself. The stages
and the tasks of its branch (act, train-psi, train-fqe) read this record; none of them opens the
sidecar or hashes the bytes again.
"""

from __future__ import annotations

from pathlib import Path

from pi2vec_domains.policies import declared_inputs, read_sidecar
from pi2vec_domains.protocol import camera_of, setting_name
from pi2vec_domains.registry import is_expert_spec, policy_identity
from storage.files import resolve_in_store, sha256_json
from tasks.records import PolicyFile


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
