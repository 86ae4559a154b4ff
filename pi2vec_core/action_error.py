"""The held-out action error a team already has: its checkpoints' validation loss on demonstrations,
plain and weighted where the demonstrator's actions change (docs/METHOD.md)."""

from __future__ import annotations

import numpy as np

from pi2vec_core.validation import check_finite, check_rank


def demonstration_mark(configured, imported) -> tuple[list[int] | None, str]:
    """(episodes, where the mark came from) for the action error: the config's list, else the
    import's mark, else every episode (None)."""
    if configured:
        return sorted({int(e) for e in configured}), "evaluation.demonstrations"
    if imported:
        return sorted({int(e) for e in imported}), "marked at import"
    return None, "none marked: every episode"


def demonstration_rows(episode_ids: np.ndarray, is_last: np.ndarray, final_step: np.ndarray | None,
                       demonstrations) -> np.ndarray:
    """[T] bool: the rows of the ``demonstrations`` episodes (None: every episode) whose logged
    action was taken (not an episode's last row, unless it records a final step).

    Raises ValueError naming the episodes the dataset does not have."""
    check_rank("episode_ids", episode_ids, 1)
    taken = ~np.asarray(is_last, bool)
    if final_step is not None:
        taken |= np.asarray(final_step, bool)
    if demonstrations is None:
        return taken
    wanted = np.unique(np.asarray(list(demonstrations), dtype=np.int64))
    present = np.unique(episode_ids)
    unknown = np.setdiff1d(wanted, present)
    if len(unknown):
        raise ValueError(f"demonstration episodes {unknown.tolist()} are not in the dataset (its episodes are "
                         f"{present.min()}..{present.max()}, {len(present)} in all)")
    return taken & np.isin(episode_ids, wanted)


def action_mse(policy_actions: np.ndarray, dataset_actions: np.ndarray, rows: np.ndarray) -> float:
    """Mean squared error of a policy's actions against the logged ones on ``rows`` (mean over rows and
    action dimensions): the held-out action error. Lower is better; no return is used.

    Args:
      policy_actions: [T, A] π(s_t) on every dataset row.
      dataset_actions: [T, A] the logged actions.
      rows: [T] bool, e.g. ``demonstration_rows``.
    """
    return float(np.mean(step_errors(policy_actions, dataset_actions, rows)))


def step_errors(policy_actions: np.ndarray, dataset_actions: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """[R] the squared action error of each of ``rows``' steps, averaged over action dimensions."""
    check_rank("policy_actions", policy_actions, 2)
    if policy_actions.shape != dataset_actions.shape:
        raise ValueError(f"policy_actions {policy_actions.shape} and dataset_actions {dataset_actions.shape} differ: "
                         "one action per dataset row")
    rows = np.asarray(rows, bool)
    if not rows.any():
        raise ValueError("no dataset row is a demonstration step: mark demonstrations with whole episodes")
    check_finite("policy_actions", policy_actions[rows])
    error = policy_actions[rows].astype(np.float64) - np.asarray(dataset_actions, dtype=np.float64)[rows]
    return np.mean(error**2, axis=1)


def demonstrator_change_weights(dataset_actions: np.ndarray, episode_ids: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """[R] the weight of each of ``rows``' steps: how fast the demonstrator's logged actions change
    there, the mean of ‖a_t − a_{t−1}‖ and ‖a_{t+1} − a_t‖ over the neighbours in the same episode
    (and in ``rows``), plus 1% of the mean change between neighbours so that no step weighs 0 (with no
    change at all every step weighs alike). Consecutive rows of an episode in ``rows`` are taken as
    consecutive steps: ``demonstration_rows`` leaves out only an episode's last row."""
    actions = np.asarray(dataset_actions, dtype=np.float64)[rows]
    episodes = np.asarray(episode_ids)[rows]
    if len(actions) == 0:
        return np.zeros(0)
    change = np.linalg.norm(np.diff(actions, axis=0), axis=1)
    same = episodes[1:] == episodes[:-1]  # a step and the next in one episode
    before = np.concatenate([[0.0], np.where(same, change, 0.0)])
    after = np.concatenate([np.where(same, change, 0.0), [0.0]])
    neighbours = np.concatenate([[0], same.astype(int)]) + np.concatenate([same.astype(int), [0]])
    weights = (before + after) / np.maximum(neighbours, 1)
    mean_change = change[same].mean() if same.any() else 0.0
    return weights + (0.01 * mean_change if mean_change > 0 else 1.0)


def weighted_action_mse(policy_actions: np.ndarray, dataset_actions: np.ndarray, rows: np.ndarray,
                        weights: np.ndarray) -> float:
    """``action_mse`` with each step weighted: with ``demonstrator_change_weights`` (computed once per
    dataset, for every policy), the error where the demonstrator acts (changes its action) counts more
    than where it holds still. Lower is better.

    Args: as ``action_mse``, and weights: [R] one per row of ``rows``."""
    errors = step_errors(policy_actions, dataset_actions, rows)
    return float(np.sum(weights * errors) / np.sum(weights))


def action_error_representation(mse: np.ndarray) -> np.ndarray:
    """[P, 1] log action error: the 1-d representation a regressor fits (errors span orders of
    magnitude across checkpoints; on the log scale a linear fit is not dominated by the worst)."""
    mse = np.asarray(mse, dtype=np.float64)
    return np.log(mse + 1e-12)[:, None]
