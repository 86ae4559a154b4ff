"""From a dataset's arrays to one policy's representations: Ψ (π2vec), FQE value, Actions.

Rows follow the dataset layout of ``pi2vec_domains.protocol`` (T + 1 rows per episode, the last one
``is_last``): transitions are the rows that are not last, and s' is the next row. A transition
into a terminal row (``is_terminal``) does not bootstrap; one into a truncated last row does.
A last row flagged ``final_step`` holds a recorded final step (a_T, r_T, no s'): the transition
into it bootstraps (s_T took an action, so it is not terminal); FQE adds the final step itself
with its reward and no bootstrap; ψ skips it (its cumulant needs s').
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


def continues(is_terminal: np.ndarray | None, rows: np.ndarray, final_step: np.ndarray | None = None) -> np.ndarray:
    """1 where the transition from row t bootstraps from row t + 1, 0 where t + 1 is terminal
    (a final-step row is never terminal itself: its ``is_terminal`` is about the final step)."""
    if is_terminal is None:
        return np.ones(len(rows), np.float32)
    terminal = np.asarray(is_terminal, bool)[rows + 1]
    if final_step is not None:
        terminal &= ~np.asarray(final_step, bool)[rows + 1]
    return (~terminal).astype(np.float32)


def final_step_rows(is_last: np.ndarray, final_step: np.ndarray | None) -> np.ndarray:
    """Last rows whose action and reward are a recorded final step (no next state)."""
    if final_step is None:
        return np.zeros(0, np.int64)
    return np.flatnonzero(np.asarray(final_step, bool) & np.asarray(is_last, bool))


def policy_psi(
    phi: np.ndarray,
    dataset_actions: np.ndarray,
    is_last: np.ndarray,
    policy_actions: np.ndarray,
    variant: str,
    config: SFConfig,
    canonical_rows: np.ndarray,
    is_terminal: np.ndarray | None = None,
    final_step: np.ndarray | None = None,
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
      final_step: [R] recorded final steps (None: none); ψ skips them, their cumulant needs s'.

    Returns:
      (training result, Ψ [N]).
    """
    t = transition_rows(is_last)
    transitions = Transitions(
        inputs_t=phi[t], actions_t=dataset_actions[t],
        cumulants_t=transition_features(phi[t], phi[t + 1], variant),
        inputs_tp1=phi[t + 1], continues_t=continues(is_terminal, t, final_step),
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
    final_step: np.ndarray | None = None,
) -> float:
    """Scalar FQE estimate of the policy's discounted value, averaged over D_can.

    A recorded final step (``final_step``) is one more transition, Q(s_T, a_T) = r_T: its reward
    counts and nothing is bootstrapped past it (its s' slot holds s_T, multiplied by a zero discount)."""
    t = transition_rows(is_last)
    f = final_step_rows(is_last, final_step)
    rows, next_rows = np.concatenate([t, f]), np.concatenate([t + 1, f])
    discounts = np.concatenate([continues(is_terminal, t, final_step), np.zeros(len(f), np.float32)])
    result = train_fqe(inputs[rows], dataset_actions[rows], rewards[rows], inputs[next_rows], discounts,
                       policy_actions[next_rows], config)
    return float(fqe_values(result, inputs[canonical_rows], policy_actions[canonical_rows]))


def policy_actions_representation(policy_actions: np.ndarray, canonical_rows: np.ndarray) -> np.ndarray:
    """The Actions baseline: π on D_can, concatenated."""
    return actions_representation(policy_actions[canonical_rows])
