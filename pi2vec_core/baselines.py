"""The off-policy baseline that π2vec is compared with: scalar FQE.

The Actions baseline (AOPS) is ``aggregate.actions_representation``; the held-out action error a team
already has is ``action_error`` (apart from this module, so that editing it re-keys no ψ or FQE
training: tasks/code_digest.py keys a task on every project module its code imports).
"""

from __future__ import annotations

import numpy as np

from pi2vec_core.successor import SFConfig, TrainingResult, Transitions, train_successor_features
from pi2vec_core.validation import check_rank


def train_fqe(
    inputs_t: np.ndarray,
    actions_t: np.ndarray,
    rewards_t: np.ndarray,
    inputs_tp1: np.ndarray,
    continues_t: np.ndarray,
    next_policy_actions: np.ndarray,
    config: SFConfig,
) -> TrainingResult:
    """Fitted Q evaluation (Le et al. 2019): ψ machinery with the reward as the one cumulant.

    Q(s, a) = r + γ Q(s', π(s')); the model's single output feature is Q.

    Args:
      inputs_t, inputs_tp1: [T, D] state inputs of s and s'.
      actions_t: [T, A] dataset actions.
      rewards_t: [T] rewards.
      continues_t: [T] 0 where s' is terminal.
      next_policy_actions: [K, T, A] or [T, A].
      config: trainer settings (``mean`` head is ordinary FQE; ``categorical`` is distributional).
    """
    check_rank("rewards_t", rewards_t, 1)
    transitions = Transitions(inputs_t, actions_t, rewards_t[:, None].astype(np.float32), inputs_tp1, continues_t)
    return train_successor_features(transitions, next_policy_actions, config)


def fqe_values(result: TrainingResult, inputs: np.ndarray, policy_actions: np.ndarray) -> np.ndarray:
    """Estimated value of each policy: mean of Q(s, π(s)) over the given states (e.g. D_can).

    Args:
      result: from ``train_fqe``.
      inputs: [C, D] state inputs.
      policy_actions: [K, C, A] each policy's actions there (or [C, A] for one policy).

    Returns:
      [K] (or a scalar array for one policy).
    """
    q = result.model.predict(inputs, policy_actions)
    return q[..., 0].mean(axis=-1)
