"""From a dataset's arrays to one policy's representations: Ψ (π2vec), FQE value, Actions.

Rows follow the dataset layout of ``pi2vec_core.domains`` (T + 1 rows per episode, the last one
``is_last``): transitions are the rows that are not last, and s' is the next row. A transition
into a terminal row (``is_terminal``) does not bootstrap; one into a truncated last row does.
"""

from __future__ import annotations

import numpy as np

from pi2vec_core.aggregate import actions_representation, aggregate_psi
from pi2vec_core.baselines import fqe_values, train_fqe
from pi2vec_core.encoders import transition_features
from pi2vec_core.successor import SFConfig, TrainingResult, Transitions, train_successor_features
from pi2vec_core.validation import check_rank


def transition_rows(is_last: np.ndarray) -> np.ndarray:
    """Row indices t that start a transition (s_t, a_t, s_{t+1}); s_{t+1} is row t + 1."""
    check_rank("is_last", is_last, 1)
    rows = np.flatnonzero(~is_last.astype(bool))
    if len(rows) == 0:
        raise ValueError("the dataset has no transitions: every row is the last of its episode")
    if rows[-1] + 1 >= len(is_last):
        raise ValueError("the dataset's final row is not marked is_last: the file is truncated or malformed")
    return rows


def continues(is_terminal: np.ndarray | None, rows: np.ndarray) -> np.ndarray:
    """1 where the transition from row t bootstraps from row t + 1, 0 where t + 1 is terminal."""
    if is_terminal is None:
        return np.ones(len(rows), np.float32)
    return (~np.asarray(is_terminal, bool)[rows + 1]).astype(np.float32)


def policy_psi(
    phi: np.ndarray,
    dataset_actions: np.ndarray,
    is_last: np.ndarray,
    policy_actions: np.ndarray,
    variant: str,
    config: SFConfig,
    canonical_rows: np.ndarray,
    is_terminal: np.ndarray | None = None,
) -> tuple[TrainingResult, np.ndarray]:
    """Train ψ_π on the dataset and aggregate Ψ_π over D_can.

    Args:
      phi: [R, N] state features of every dataset row.
      dataset_actions: [R, A] the dataset's actions.
      is_last: [R] episode-end flags.
      policy_actions: [R, A] π(s) on every row.
      variant: "phi" (cumulant φ(s')) or "delta" (φ(s') − φ(s)).
      config: trainer settings.
      canonical_rows: D_can row indices.
      is_terminal: [R] terminal flags (None: every episode is truncated).

    Returns:
      (training result, Ψ [N]).
    """
    t = transition_rows(is_last)
    transitions = Transitions(
        inputs_t=phi[t], actions_t=dataset_actions[t],
        cumulants_t=transition_features(phi[t], phi[t + 1], variant),
        inputs_tp1=phi[t + 1], continues_t=continues(is_terminal, t),
    )
    result = train_successor_features(transitions, policy_actions[t + 1], config)
    psi_can = result.model.predict(phi[canonical_rows], policy_actions[canonical_rows])
    return result, aggregate_psi(psi_can)


def policy_fqe_value(
    inputs: np.ndarray,
    dataset_actions: np.ndarray,
    rewards: np.ndarray,
    is_last: np.ndarray,
    policy_actions: np.ndarray,
    config: SFConfig,
    canonical_rows: np.ndarray,
    is_terminal: np.ndarray | None = None,
) -> float:
    """Scalar FQE estimate of the policy's discounted value, averaged over D_can."""
    t = transition_rows(is_last)
    result = train_fqe(inputs[t], dataset_actions[t], rewards[t], inputs[t + 1], continues(is_terminal, t),
                       policy_actions[t + 1], config)
    return float(fqe_values(result, inputs[canonical_rows], policy_actions[canonical_rows]))


def policy_actions_representation(policy_actions: np.ndarray, canonical_rows: np.ndarray) -> np.ndarray:
    """The Actions baseline: π on D_can, concatenated."""
    return actions_representation(policy_actions[canonical_rows])
