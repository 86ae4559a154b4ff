"""Tasks of one policy's branch: act on the dataset, train ψ and FQE, store Ψ and baselines."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from prefect import task
from prefect.cache_policies import NO_CACHE

from pi2vec_core.aggregate import sample_canonical_states
from pi2vec_core.encoders import StateStatistics
from pi2vec_core.policies import load_policy
from pi2vec_core.representation import policy_actions_representation, policy_fqe_value, policy_psi
from pi2vec_core.successor import SFConfig, model_checkpoint
from storage.arrays import read_matrix, write_matrix
from storage.catalog import Catalog
from storage.datasets import read_manifest, read_steps
from storage.files import atomic_file, sha256_json


@task(name="act")
def act(store: str, reference: str, policy_id: str, dataset_path: str, dataset_sha: str) -> dict:
    """π(s) on every dataset state (validated checkpoint; a bad one fails here, alone)."""
    policy = load_policy(reference)
    observations = read_steps(dataset_path)["observation"]
    actions = np.concatenate([policy.act(observations[i : i + 1024]) for i in range(0, len(observations), 1024)])
    if not np.isfinite(actions).all():
        raise ValueError(f"policy {reference!r} returned NaN/inf actions on dataset states: the checkpoint is broken")
    out = Path(store) / "actions" / policy_id / f"{read_manifest(dataset_path)['key']}.parquet"
    return {"path": str(out), "sha": write_matrix(out, actions, "action", {"policy": policy_id})}


def _dataset_arrays(dataset_path: str, canonical: dict):
    """The dataset's columns and D_can (``canonical``: seed, first_state_only)."""
    steps = read_steps(dataset_path)
    rows = sample_canonical_states(steps["episode"], canonical["seed"], canonical["first_state_only"])
    return steps, rows


@task(name="train-psi")
def train_psi(
    store: str, policy_id: str, dataset_path: str, dataset_sha: str, features: dict, actions: dict,
    variant: str, successor: dict, canonical: dict,
) -> dict:
    """Train ψ_π for one (policy, encoder, variant) and return Ψ_π over D_can."""
    config = SFConfig.from_dict(successor)
    steps, canonical_rows = _dataset_arrays(dataset_path, canonical)
    phi = read_matrix(features["path"], "phi")
    result, psi = policy_psi(phi, steps["action"], steps["is_last"], read_matrix(actions["path"], "action"),
                             variant, config, canonical_rows)
    key = sha256_json([features["sha"], actions["sha"], variant, successor, canonical])[:16]
    out = Path(store) / "sf" / policy_id / f"{key}.pt"
    with atomic_file(out) as handle:
        torch.save(model_checkpoint(result.model), handle)
    return {"psi": [float(v) for v in psi], "sf_key": key, "sf_path": str(out), "steps": result.steps,
            "stopped_early": result.stopped_early}


@task(name="train-fqe")
def train_fqe(store: str, policy_id: str, dataset_path: str, dataset_sha: str, actions: dict,
              successor: dict, canonical: dict) -> dict:
    """Scalar FQE baseline: the policy's estimated discounted value over D_can."""
    config = SFConfig.from_dict({**successor, "head": "mean"})
    steps, canonical_rows = _dataset_arrays(dataset_path, canonical)
    observations = steps["observation"]
    statistics = StateStatistics.from_observations(observations)
    inputs = (observations - statistics.mean) / statistics.std
    value = policy_fqe_value(inputs, steps["action"], steps["reward"], steps["is_last"],
                             read_matrix(actions["path"], "action"), config, canonical_rows)
    return {"value": value}


@task(name="aggregate", cache_policy=NO_CACHE)
def aggregate(store: str, policy_id: str, dataset_key: str, dataset_path: str, actions: dict, canonical: dict,
              psi: dict[str, dict], fqe: dict | None) -> int:
    """Write the policy's Ψ (one per encoder/variant), Actions and FQE rows into DuckDB.

    Uncached, like register-policy: a config switched back to an earlier one must rewrite the
    rows that the run in between replaced (the catalog holds one Ψ per key, the current one).
    """
    catalog = Catalog(store)
    for label, trained in psi.items():
        encoder, variant = label.split("/")
        catalog.upsert_psi(policy_id, encoder, variant, dataset_key, trained["sf_key"], trained["psi"])
    _, canonical_rows = _dataset_arrays(dataset_path, canonical)
    vector = policy_actions_representation(read_matrix(actions["path"], "action"), canonical_rows)
    catalog.upsert_baseline(policy_id, "actions", dataset_key, vector.tolist())
    if fqe is not None:
        catalog.upsert_baseline(policy_id, "fqe", dataset_key, [fqe["value"]])
    return len(psi)


@task(name="register-policy", cache_policy=NO_CACHE)
def register_policy(store: str, policy: dict) -> None:
    """Record a policy in the catalog (uncached: the catalog is the source of truth)."""
    Catalog(store).upsert_policy(policy["policy_id"], policy["name"], policy["reference"], policy["kind"],
                                 policy["task"], "ok", None)


@task(name="record-outcome", cache_policy=NO_CACHE)
def record_outcome(store: str, policy_id: str, task: str, measurement: dict | None, error: str | None) -> None:
    """Store a measured return in ``task``, or mark the policy failed with the message the user sees."""
    catalog = Catalog(store)
    if error is not None:
        catalog.mark_failed(policy_id, task, error)
    elif measurement is not None:
        catalog.set_measured_return(policy_id, task, measurement["mean_return"], measurement.get("stderr"),
                                    measurement.get("success_rate"))
