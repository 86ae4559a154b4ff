"""The held-out action error (a team's validation loss): rows, mark and value by hand."""

import numpy as np
import pytest

from pi2vec_core.action_error import (action_error_representation, action_mse, demonstration_mark, demonstration_rows,
                                      demonstrator_change_weights, weighted_action_mse)

# two episodes of 2 transitions (3 rows each; the last row holds s_T only)
EPISODES = np.array([0, 0, 0, 1, 1, 1])
IS_LAST = np.array([False, False, True, False, False, True])
LOGGED = np.array([[0.0], [1.0], [9.0], [2.0], [3.0], [9.0]])


def test_rows_are_the_taken_steps_of_the_marked_episodes():
    assert demonstration_rows(EPISODES, IS_LAST, None, None).tolist() == [1, 1, 0, 1, 1, 0]
    assert demonstration_rows(EPISODES, IS_LAST, None, [1]).tolist() == [0, 0, 0, 1, 1, 0]
    final = np.array([False, False, True, False, False, False])  # a recorded final step counts
    assert demonstration_rows(EPISODES, IS_LAST, final, [0]).tolist() == [1, 1, 1, 0, 0, 0]


def test_unknown_demonstration_episodes_are_named():
    with pytest.raises(ValueError, match=r"\[7\] are not in the dataset"):
        demonstration_rows(EPISODES, IS_LAST, None, [1, 7])


def test_action_mse_by_hand_ignores_unmarked_and_last_rows():
    policy = np.array([[1.0], [1.0], [0.0], [0.0], [0.0], [0.0]])
    # episode 1 only: errors (0-2)² and (0-3)² -> 6.5; the last rows (logged 9) never count
    assert action_mse(policy, LOGGED, demonstration_rows(EPISODES, IS_LAST, None, [1])) == pytest.approx(6.5)
    # both episodes: (1, 0, 4, 9) -> 3.5
    assert action_mse(policy, LOGGED, demonstration_rows(EPISODES, IS_LAST, None, None)) == pytest.approx(3.5)
    with pytest.raises(ValueError, match="no dataset row"):
        action_mse(policy, LOGGED, np.zeros(6, bool))
    with pytest.raises(ValueError, match="one action per dataset row"):
        action_mse(policy[:3], LOGGED, np.ones(6, bool))


def test_the_config_mark_wins_over_the_import_mark_and_none_means_every_episode():
    assert demonstration_mark((3, 1, 1), [0]) == ([1, 3], "evaluation.demonstrations")
    assert demonstration_mark((), [2, 0]) == ([0, 2], "marked at import")
    assert demonstration_mark((), None) == (None, "none marked: every episode")


def test_log_error_representation_orders_like_the_error():
    rep = action_error_representation(np.array([0.01, 1.0, 100.0]))
    assert rep.shape == (3, 1)
    assert np.allclose(np.diff(rep[:, 0]), np.log(100.0))


def test_step_weights_are_the_demonstrators_mean_action_change_to_its_neighbours_by_hand():
    # one episode of 4 taken steps (logged 0, 1, 3, 3) and its last row; another of 2 (5, 5)
    episodes = np.array([0, 0, 0, 0, 0, 1, 1, 1])
    is_last = np.array([False] * 4 + [True, False, False, True])
    logged = np.array([[0.0], [1.0], [3.0], [3.0], [9.0], [5.0], [5.0], [9.0]])
    rows = demonstration_rows(episodes, is_last, None, None)
    # changes between neighbours in an episode: 1, 2, 0 (episode 0) and 0 (episode 1); their mean 0.75
    expected = np.array([1.0, 1.5, 1.0, 0.0, 0.0, 0.0]) + 0.01 * 0.75
    weights = demonstrator_change_weights(logged, episodes, rows)
    np.testing.assert_allclose(weights, expected)
    # the weighted error by hand: the squared error of each step, weighted
    policy = np.array([[1.0], [1.0], [1.0], [1.0], [0.0], [5.0], [7.0], [0.0]])
    squared = np.array([1.0, 0.0, 4.0, 4.0, 0.0, 4.0])
    assert weighted_action_mse(policy, logged, rows, weights) == pytest.approx(
        np.sum(expected * squared) / np.sum(expected))
    # a step where the demonstrator holds still counts less than one where it acts; the plain error
    # counts them alike
    assert weighted_action_mse(policy, logged, rows, weights) < action_mse(policy, logged, rows)
    # no change at all: every step weighs alike, and the weighted error is the plain one
    still = np.full_like(logged, 2.0)
    alike = demonstrator_change_weights(still, episodes, rows)
    assert weighted_action_mse(policy, still, rows, alike) == pytest.approx(action_mse(policy, still, rows))
    with pytest.raises(ValueError, match="no dataset row"):
        weighted_action_mse(policy, logged, np.zeros(8, bool), np.zeros(0))
