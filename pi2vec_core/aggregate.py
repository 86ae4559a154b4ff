"""Policy-level representations: Ψ over canonical states, and the Actions baseline."""

from __future__ import annotations

import numpy as np

from pi2vec_core.validation import check_finite, check_rank


def sample_canonical_states(episode_ids: np.ndarray, seed: int, first_state_only: bool = False) -> np.ndarray:
    """D_can: one state index per trajectory, sampled uniformly with ``seed``.

    The result depends only on the dataset and the seed, so every policy is aggregated over
    the same states (π2vec §3.3, following AOPS).

    Args:
      episode_ids: [T] trajectory id of each dataset row.
      seed: sampling seed.
      first_state_only: take each trajectory's first row instead (the paper's ablation).

    Returns:
      [E] row indices into the dataset, one per trajectory, in order of episode id.
    """
    check_rank("episode_ids", episode_ids, 1)
    if len(episode_ids) == 0:
        raise ValueError("episode_ids is empty: the dataset has no trajectories to sample D_can from")
    episodes, counts = np.unique(episode_ids, return_counts=True)
    order = np.argsort(episode_ids, kind="stable")
    offsets = np.cumsum(counts) - counts
    if first_state_only:
        return order[offsets]
    rng = np.random.default_rng(seed)
    picks = (rng.random(len(episodes)) * counts).astype(np.int64)
    return order[offsets + picks]


def aggregate_psi(psi_can: np.ndarray) -> np.ndarray:
    """Ψ_π = mean over D_can of ψ_π(s, π(s)).

    Args:
      psi_can: [C, N] (one policy) or [K, C, N] (K policies) successor features on D_can.

    Returns:
      [N] or [K, N].
    """
    if psi_can.ndim not in (2, 3):
        raise ValueError(f"psi_can must be [C, N] or [K, C, N], got shape {psi_can.shape}")
    if psi_can.shape[-2] == 0:
        raise ValueError("psi_can has no canonical states: D_can is empty")
    check_finite("psi_can", psi_can)
    return psi_can.mean(axis=-2)


def actions_representation(actions_can: np.ndarray) -> np.ndarray:
    """The AOPS "Actions" baseline: the policy's actions on D_can, concatenated.

    Args:
      actions_can: [C, A] (one policy) or [K, C, A].

    Returns:
      [C·A] or [K, C·A].
    """
    if actions_can.ndim not in (2, 3):
        raise ValueError(f"actions_can must be [C, A] or [K, C, A], got shape {actions_can.shape}")
    check_finite("actions_can", actions_can)
    return actions_can.reshape(*actions_can.shape[:-2], -1).astype(np.float32)
