"""Tasks of one policy's branch: act on the dataset, train ψ and FQE, store Ψ and baselines."""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import numpy as np
import torch
from prefect import task
from prefect.cache_policies import NO_CACHE

from pi2vec_core.aggregate import sample_canonical_states
from pi2vec_core.action_error import action_mse, demonstration_rows, demonstrator_change_weights, weighted_action_mse
from pi2vec_core.encoders import StateStatistics
from pi2vec_domains.policies import PROBE_BATCH
from pi2vec_domains.registry import load_policy
from pi2vec_core.representation import policy_actions_representation, policy_fqe_value, policy_psi
from pi2vec_core.study import PsiLabel
from pi2vec_core.successor import SFConfig, model_checkpoint
from storage.arrays import read_matrix, write_matrix
from storage.catalog import Catalog
from storage.datasets import input_batches, read_steps
from storage.files import atomic_file, resolve_in_store, sha256_json, store_relative
from tasks.common import release_freed_memory
from tasks.progress import task_logger
from tasks.records import ActionsRef, DatasetRef, FeaturesRef, PolicyBranch, PolicyFile, TrainedPsi
from tasks.training_processes import run_training


ACT_BATCH = 64  # rows per forward pass: bounds frames and activations (same actions as 256 on the nets checked)
_TRAINING_SLOTS = threading.BoundedSemaphore(os.cpu_count() or 2)
_ACTING_SLOTS = threading.BoundedSemaphore(os.cpu_count() or 2)


def training_slot() -> threading.BoundedSemaphore:
    """At most one ψ/FQE training per core computes at a time in this process, however many threads
    the training stage runs ($PI2VEC_TRAINING_THREADS). A function, not a global of the tasks:
    Dask pickles a task's globals, and a semaphore does not pickle."""
    return _TRAINING_SLOTS


def acting_slot() -> threading.BoundedSemaphore:
    """At most one policy acts on the dataset per core at a time: the policies stage runs more threads
    than cores, and each acting policy holds its network, its activations and a batch of frames
    (14 camera policies side by side peaked at 3.5 GiB, bench/team_add.py)."""
    return _ACTING_SLOTS


@task(name="act", task_run_name="act-{policy.name}")
def act(store: str, policy: PolicyFile, dataset: DatasetRef) -> ActionsRef:
    """π(s) on every dataset state, fed exactly the inputs the policy declares (validated on a probe
    batch of the dataset first: a missing camera or a wrong shape fails here, alone).

    The policy's content key holds its ``inputs_key`` (a hash of the sidecar's declared inputs and
    image range), so that editing them recomputes the actions (the checkpoint's bytes did not change)."""
    dataset_path = dataset.directory(store)
    with acting_slot():  # the body runs only on a cache miss
        started = time.perf_counter()
        probe = next(input_batches(dataset_path, dataset.spec.inputs(), PROBE_BATCH, rows=PROBE_BATCH))
        loaded = load_policy(policy.reference, probe, dataset.spec.action_dim, dataset.spec.action_bounds)
        chunks = [loaded.act_on(batch) for batch in input_batches(dataset_path, loaded.inputs, ACT_BATCH)]
        del loaded
    release_freed_memory()
    actions = np.concatenate(chunks)
    task_logger().info("%s acted on %d dataset states in %.1f s", policy.name, len(actions),
                          time.perf_counter() - started)
    if not np.isfinite(actions).all():
        raise ValueError(f"policy {policy.reference!r} returned NaN/inf actions on dataset states: the checkpoint is broken")
    suffix = f"-{policy.inputs_key[:12]}" if policy.inputs_key else ""
    out = Path(store) / "actions" / policy.policy_id / f"{dataset.key}{suffix}.parquet"
    return ActionsRef(store_relative(store, out), write_matrix(out, actions, "action", {"policy": policy.policy_id}))


def _dataset_arrays(store: str, dataset: DatasetRef, canonical: dict):
    """The dataset's columns and D_can (``canonical``: seed, first_state_only)."""
    steps = read_steps(dataset.directory(store))
    rows = sample_canonical_states(steps["episode"], canonical["seed"], canonical["first_state_only"])
    return steps, rows


@task(name="train-psi", task_run_name="train-psi-{policy.name}-{variant}")
def train_psi(
    store: str, policy: PolicyFile, dataset: DatasetRef, features: FeaturesRef, actions: ActionsRef,
    variant: str, successor: dict, canonical: dict,
) -> TrainedPsi:
    """Train ψ_π for one (policy, encoder, variant) and return Ψ_π over D_can."""
    config = SFConfig.from_dict(successor)
    steps, canonical_rows = _dataset_arrays(store, dataset, canonical)
    with training_slot():  # the body runs only on a cache miss
        phi = read_matrix(resolve_in_store(store, features.path), "phi")
        result, psi = run_training(policy_psi, phi, steps["action"], steps["is_last"],
                                   read_matrix(resolve_in_store(store, actions.path), "action"), variant, config,
                                   canonical_rows, steps.get("is_terminal"), steps.get("final_step"))
    release_freed_memory()
    key = sha256_json([features.sha, actions.sha, variant, successor, canonical])[:16]
    out = Path(store) / "sf" / policy.policy_id / f"{key}.pt"
    with atomic_file(out) as handle:
        torch.save(model_checkpoint(result.model), handle)
    return TrainedPsi(tuple(float(v) for v in psi), key, store_relative(store, out), int(result.steps),
                      bool(result.stopped_early))


@task(name="train-fqe", task_run_name="train-fqe-{policy.name}")
def train_fqe(store: str, policy: PolicyFile, dataset: DatasetRef, actions: ActionsRef,
              successor: dict, canonical: dict) -> float:
    """Scalar FQE baseline: the policy's estimated discounted value over D_can."""
    config = SFConfig.from_dict({**successor, "head": "mean"})
    steps, canonical_rows = _dataset_arrays(store, dataset, canonical)
    observations = steps["observation"]
    statistics = StateStatistics.from_observations(observations)
    inputs = (observations - statistics.mean) / statistics.std
    with training_slot():
        value = run_training(policy_fqe_value, inputs, steps["action"], steps["reward"], steps["is_last"],
                             read_matrix(resolve_in_store(store, actions.path), "action"), config, canonical_rows,
                             steps.get("is_terminal"), steps.get("final_step"))
    release_freed_memory()
    return float(value)


@task(name="aggregate", cache_policy=NO_CACHE)
def aggregate(store: str, dataset_key: str, dataset: DatasetRef, canonical: dict, branches: list[PolicyBranch],
              demonstrations: list[int] | None = None) -> int:
    """Write every policy's Ψ (one per encoder/variant), Actions, action-MSE (plain and time-weighted) and
    FQE rows into DuckDB, in one transaction.

    ``branches``: per policy, its actions, trained Ψ (label -> train-psi result) and FQE value (or
    None). ``demonstrations``: the episodes the action error is measured on (None:
    every episode). Uncached, like register-policies: a config switched back to an earlier one must
    rewrite the rows that the run in between replaced (the catalog holds one Ψ per key, the current one).
    """
    steps, canonical_rows = _dataset_arrays(store, dataset, canonical)
    try:
        demo_rows = demonstration_rows(steps["episode"], steps["is_last"], steps.get("final_step"), demonstrations)
    except ValueError as error:
        raise ValueError(f"evaluation.demonstrations (or the dataset's mark): {error}: list episodes the dataset "
                         "has") from None
    weights = demonstrator_change_weights(steps["action"], steps["episode"], demo_rows)
    psi, baselines = [], []
    for branch in branches:
        pid = branch.policy_id
        for label, trained in branch.psi.items():
            psi_label = PsiLabel.parse(label)
            psi.append((pid, psi_label.encoder, psi_label.variant, trained.sf_key, list(trained.psi)))
        policy_actions = read_matrix(resolve_in_store(store, branch.actions.path), "action")
        vector = policy_actions_representation(policy_actions, canonical_rows)
        baselines.append((pid, "actions", vector.tolist()))
        baselines.append((pid, "action_mse", [action_mse(policy_actions, steps["action"], demo_rows)]))
        baselines.append((pid, "action_mse_weighted",
                          [weighted_action_mse(policy_actions, steps["action"], demo_rows, weights)]))
        if branch.fqe is not None:
            baselines.append((pid, "fqe", [branch.fqe]))
    Catalog(store).upsert_representations(dataset_key, psi, baselines)
    return len(psi)


@task(name="register-policies", cache_policy=NO_CACHE)
def register_policies(store: str, policies: list[dict]) -> None:
    """Record the run's policies, each in its setting (``task``), in the catalog (uncached: the catalog
    is the source of truth)."""
    Catalog(store).upsert_policies([(p["policy_id"], p["name"], p["reference"], p["kind"], p["task"], "ok", None)
                                    for p in policies])


@task(name="record-outcomes", cache_policy=NO_CACHE)
def record_outcomes(store: str, outcomes: list[dict], file_errors: dict[str, str | None] | None = None,
                    ) -> dict[str, dict[str, float | None]]:
    """Per policy: store its measured return, or mark it failed with the message the user sees.

    ``outcomes``: dicts with policy_id, task (its setting), measurement (mean_return, stderr,
    success_rate and, from a rollout or a returns CSV, episode_returns and source; or None) and
    error (None when it did not fail). ``file_errors``: checkpoint path -> that file's fault or
    None, kept on its registered row.

    Returns setting -> policy_id -> the measured return on record (rollouts, declared, sidecar or
    `pi2vec measure`).
    """
    by_setting: dict[str, list[tuple]] = {}
    for outcome in outcomes:
        m = outcome["measurement"]
        by_setting.setdefault(outcome["task"], []).append((
            outcome["policy_id"], None if m is None else (m["mean_return"], m.get("stderr"), m.get("success_rate")),
            outcome["error"], None if m is None else m.get("episode_returns"),
            "rollout" if m is None else m.get("source", "rollout")))
    catalog = Catalog(store)
    if file_errors:
        catalog.record_checkpoint_errors(file_errors)
    return {setting: catalog.record_outcomes(setting, rows) for setting, rows in by_setting.items()}
