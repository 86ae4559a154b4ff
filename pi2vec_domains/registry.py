"""The one file above which no domain is named: which domain answers a policy reference or a task.

Offline data (Minari, LeRobot, our Parquet layout) is the imported domain, validated chunk by
chunk (``imported``). A policy reference is a checkpoint path (``pi2vec_domains.policies``: any domain's policy) or an
``expert:`` spec (Metaworld's scripted experts). Ground truth by rollouts, the collected dataset's
and the built-in zoo's configs come from the simulated domain, Metaworld. Layers above the domains
(storage, tasks, flows, deploy, the CLI) import a domain only through this module.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

from pi2vec_domains.imported import ChunkValidator, DatasetImportError, ImportedDomain
from pi2vec_domains.metaworld.collection import DatasetConfig, MetaworldDataset, MetaworldSimulator, rollout
from pi2vec_domains.metaworld.experts import EXPERT_PREFIX, expert_identity, load_metaworld_policy
from pi2vec_domains.metaworld.zoo import BCRun, ZooConfig, ZooMember, make_zoo
from pi2vec_domains.policies import Policy, checkpoint_identity
from pi2vec_domains.protocol import Domain, Simulator

__all__ = ["BCRun", "ChunkValidator", "DatasetImportError", "ImportedDomain", "DatasetConfig", "EXPERT_PREFIX",
           "ZooConfig", "ZooMember", "collected_domain", "is_expert_spec", "load_policies", "load_policy",
           "make_zoo", "policy_identity", "rollout", "simulator_for"]


def is_expert_spec(reference: str | Path) -> bool:
    return isinstance(reference, str) and reference.startswith(EXPERT_PREFIX)


def policy_identity(reference: str | Path) -> str:
    """sha256 of a checkpoint's bytes, or of an expert spec's canonical form (no loading)."""
    return expert_identity(reference) if is_expert_spec(reference) else checkpoint_identity(reference)


def load_policy(reference: str | Path, probe: Mapping[str, np.ndarray] | None = None, action_dim: int | None = None,
                action_bounds: tuple[float, float] | None = (-1.0, 1.0)) -> Policy:
    """A policy from a checkpoint path or an ``expert:`` spec string, validated on ``probe``."""
    return load_metaworld_policy(reference, probe, action_dim, action_bounds)


def load_policies(references) -> tuple[dict[str, Policy], dict[str, str]]:
    """Load many policies; a bad one is reported, the others still load.

    Returns:
      (loaded: reference -> Policy, errors: reference -> message).
    """
    loaded, errors = {}, {}
    for reference in references:
        try:
            loaded[str(reference)] = load_policy(reference)
        except (FileNotFoundError, ValueError) as error:
            errors[str(reference)] = str(error)
    return loaded, errors


def collected_domain(config: DatasetConfig, progress: Callable[[int, int], None] | None = None) -> Domain:
    """The simulated domain that collects ``config``'s dataset: its spec and episodes (collected as they are
    read; ``progress(done, total)`` after each episode)."""
    return MetaworldDataset(config, progress)


def simulator_for(task: str) -> Simulator:
    """The simulator that measures ground-truth returns for ``task`` (Metaworld's task names)."""
    return MetaworldSimulator(task)
