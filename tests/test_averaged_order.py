"""The answer's order averaged with the action error's (``StudyConfig.error_rank_weight``): the same
re-ordering in the study's answer row, in the ranking of new policies and in `next`."""

import dataclasses

import numpy as np
import pytest

from pi2vec_core.evaluation import collect_folds, cv_splits
from pi2vec_core.ranking import SelectionConfig
from pi2vec_core.setting import answer_setting, next_in_setting, rank_setting, snapshot_of
from pi2vec_core.study import (ACTION_MSE, BEST_PHI, DEFAULT_ANSWER, PAPER_ANSWER, WEIGHTED_ACTION_MSE, PsiLabel,
                               StudyConfig, answer_row, averaged_cross_validate, averaged_order, averages_with_error,
                               run_study)
from storage.reports import answer_line


def test_averaged_order_known_answer():
    # ranks under the prediction 1, 2, 3 and under the error 3, 1, 2: means 2, 1.5, 2.5
    values, order = averaged_order(np.array([10.0, 20.0, 30.0]), np.array([3.0, 1.0, 2.0]), weight=0.5)
    assert order.tolist() == [2, 0, 1]
    np.testing.assert_array_equal(values, [20.0, 10.0, 30.0])  # the predicted values, put in that order


def test_equal_means_go_by_the_prediction_then_by_the_tie_breaker():
    values, order = averaged_order(np.array([1.0, 2.0]), np.array([2.0, 1.0]), weight=0.5)  # means 1.5 and 1.5
    assert order.tolist() == [1, 0] and values.tolist() == [1.0, 2.0]
    # a flat prediction (an estimate's line with its slope clipped to 0) and a flat error: the tie-breaker
    values, order = averaged_order(np.full(3, 5.0), np.zeros(3), ties=np.array([0.0, 2.0, 1.0]))
    assert order.tolist() == [1, 2, 0] and values.tolist() == [5.0] * 3


def test_an_error_that_agrees_with_the_prediction_changes_nothing():
    predicted = np.array([3.0, -1.0, 7.0, 2.0])
    values, order = averaged_order(predicted, predicted * 100)
    np.testing.assert_array_equal(values, predicted)
    assert order.tolist() == [2, 0, 3, 1]


def test_the_cross_validated_row_is_re_ordered_within_each_held_out_fold():
    """Known answer: a prediction that ranks every fold backwards and an error that ranks it right.
    Their mean ranks tie within each fold, so the answer's (backward) order stays; a constant prediction
    keeps its values (the order is the error's, which a constant cannot show)."""
    values = np.arange(9.0)
    config = StudyConfig(folds=3, repeats=2, error_rank_weight=0.5)
    splits = cv_splits(9, 3, 2, 0)
    backward = collect_folds(values, splits, 3, lambda train, test: -values[test])
    same = averaged_cross_validate(backward, values, values, config)
    np.testing.assert_array_equal(same.predictions, backward.predictions)
    flat = collect_folds(values, splits, 3, lambda train, test: np.full(len(test), 4.0))
    ordered = averaged_cross_validate(flat, values, values, config)
    np.testing.assert_array_equal(ordered.predictions, flat.predictions)
    # a prediction that ranks half right: each fold's values are a permutation of its own predictions
    noisy = collect_folds(values, splits, 3, lambda train, test: values[test] + np.array([5.0, -5.0, 0.0]))
    error = -np.abs(values - 4.0)  # an error that disagrees
    mixed = averaged_cross_validate(noisy, error, values, config)
    for repeat in range(2):
        for _, test in splits[repeat * 3:(repeat + 1) * 3]:
            assert sorted(mixed.predictions[repeat, test]) == sorted(noisy.predictions[repeat, test])
            expected = averaged_order(noisy.predictions[repeat, test], error[test], weight=0.5)[0]
            np.testing.assert_array_equal(mixed.predictions[repeat, test], expected)


def disagreeing_team(seed: int = 3):
    """12 policies: a Ψ that ranks the returns with noise and a time-weighted action error that ranks
    them with other noise (so the averaged order differs from both), 8 measured."""
    rng = np.random.default_rng(seed)
    returns = rng.uniform(0.0, 100.0, size=12)
    psi = np.column_stack([returns + rng.normal(scale=30.0, size=12), rng.normal(size=12)])
    weighted = np.exp(-returns / 25.0 + rng.normal(scale=1.0, size=12))  # lower error, higher return
    plain = np.exp(rng.normal(size=12))
    actions = rng.normal(size=(12, 3))
    counts = np.array([1] * 8 + [0] * 4)
    ids = [f"p{i:02d}" for i in range(12)]
    snapshot = snapshot_of("task", ids, ids, counts, np.where(counts > 0, returns, 0.0), None, actions,
                           {PsiLabel("random", "phi"): psi}, DEFAULT_ANSWER, action_error=plain,
                           weighted_action_error=weighted)
    return snapshot, weighted


def test_the_answer_row_and_the_ranking_are_averaged_with_the_time_weighted_error():
    snapshot, weighted = disagreeing_team()
    study = StudyConfig(folds=3, repeats=3)
    assert study.error_rank_weight == pytest.approx(2 / 3)  # the default
    own = dataclasses.replace(study, error_rank_weight=0.0)
    averaged, plain = answer_setting(snapshot, study), answer_setting(snapshot, own)
    row = answer_row(DEFAULT_ANSWER, "gp")
    error = snapshot.estimates[WEIGHTED_ACTION_MSE][snapshot.measured]
    expected = averaged_cross_validate(plain.results[row], error, snapshot.values, study)
    np.testing.assert_array_equal(averaged.results[row].predictions, expected.predictions)
    assert averaged.results[row].chosen == plain.results[row].chosen
    for name in (ACTION_MSE, WEIGHTED_ACTION_MSE, BEST_PHI):  # no other row changes
        if name in plain.results:
            np.testing.assert_array_equal(averaged.results[name].predictions, plain.results[name].predictions)
    # the new policies: the answer's own predictions, re-ordered by the same rule among the four
    assert averaged.chosen == plain.chosen
    own_prediction = {r.index: r.predicted_return for r in plain.ranked}
    predicted = np.array([own_prediction[q] for q in range(4)])
    values, order = averaged_order(predicted, -np.log(weighted[8:] + 1e-12))
    assert [r.index for r in averaged.ranked] == order.tolist()
    assert [r.predicted_return for r in averaged.ranked] == pytest.approx(values[order].tolist())
    assert all(a.predicted_return >= b.predicted_return for a, b in zip(averaged.ranked, averaged.ranked[1:]))
    # each policy keeps its own interval
    own_interval = {r.index: (r.gp_mean, r.gp_low, r.gp_high) for r in plain.ranked}
    assert all((r.gp_mean, r.gp_low, r.gp_high) == own_interval[r.index] for r in averaged.ranked)
    assert {r.averaged_with for r in averaged.ranked} == {"time-weighted action MSE"}
    assert {r.averaged_with for r in plain.ranked} == {None}
    assert [r.index for r in averaged.ranked] != [r.index for r in plain.ranked]  # the data make them differ


def test_next_follows_the_averaged_ranking():
    snapshot, _ = disagreeing_team()
    study = StudyConfig(folds=3, repeats=3)
    selection = SelectionConfig(budget=4)
    _, ranked = rank_setting(snapshot, study, selection)
    _, picks = next_in_setting(snapshot, study, selection)
    assert [p.index for p in picks] == [8 + r.index for r in ranked]


def test_with_only_the_plain_error_the_order_is_averaged_with_it():
    snapshot, _ = disagreeing_team()
    study = StudyConfig(folds=3, repeats=3, action_error="plain")
    plain_only = snapshot_of("task", snapshot.policy_ids, snapshot.names, snapshot.counts, snapshot.means, None,
                             snapshot.representations["Actions"], {PsiLabel("random", "phi"): snapshot.representations[
                                 "π2vec random"]}, DEFAULT_ANSWER, action_error=-snapshot.estimates[ACTION_MSE])
    ranked = answer_setting(plain_only, study).ranked
    assert {r.averaged_with for r in ranked} == {"action MSE"}
    # and without any action error there is nothing to average with: the answer's own order
    bare = snapshot_of("task", snapshot.policy_ids, snapshot.names, snapshot.counts, snapshot.means, None,
                       snapshot.representations["Actions"],
                       {PsiLabel("random", "phi"): snapshot.representations["π2vec random"]}, DEFAULT_ANSWER)
    ranked = answer_setting(bare, study).ranked
    assert {r.averaged_with for r in ranked} == {None}
    assert all(a.predicted_return >= b.predicted_return for a, b in zip(ranked, ranked[1:]))


def test_the_papers_best_phi_is_never_averaged():
    snapshot, _ = disagreeing_team()
    measured = snapshot.measured
    fitted = snapshot.rows(measured)
    unfitted = {n: e[measured] for n, e in snapshot.estimates.items()}
    paper = StudyConfig(folds=3, repeats=3, **PAPER_ANSWER)
    asked = dataclasses.replace(paper, error_rank_weight=0.5)
    rows = [run_study(snapshot.values, fitted, ("π2vec random", "Actions"), unfitted, config, ("π2vec random",))
            for config in (paper, asked)]
    np.testing.assert_array_equal(rows[0][BEST_PHI].predictions, rows[1][BEST_PHI].predictions)


def test_an_answer_averaged_with_the_error_already_is_not_averaged_again():
    anchored = StudyConfig(answer="best-averaged-with-action-mse", error_rank_weight=0.5)
    assert not averages_with_error(anchored)
    assert averages_with_error(dataclasses.replace(anchored, answer=DEFAULT_ANSWER))


def test_the_report_says_the_order_is_averaged():
    line = answer_line({"answer": {"row": "π2vec answer", "predictor": "gp", "pool": ["a", "b"],
                                   "averaged_with": "time-weighted action MSE"},
                        "ranking": [{"predictor": "gp"}], "ranked_with": "a"})
    assert "a mean of each policy's rank under that prediction and under the time-weighted action MSE (half each" in line
    heavier = answer_line({"answer": {"row": "π2vec answer", "predictor": "gp", "pool": ["a"], "error_rank_weight": 0.75,
                                      "averaged_with": "action MSE"}, "ranking": [], "ranked_with": "a"})
    assert "under the action MSE (the error's rank weighing 0.75;" in heavier
    old = answer_line({"answer": {"row": "π2vec answer", "predictor": "gp", "pool": ["a"]}, "ranking": [],
                       "ranked_with": "a"})
    assert "mean of each policy's rank" not in old


def test_the_weight_is_the_errors_share_of_the_rank():
    predicted, error = np.array([10.0, 20.0, 30.0]), np.array([3.0, 1.0, 2.0])
    # weight 1: the error's order (ranks 3, 1, 2), at the predicted values
    values, order = averaged_order(predicted, error, weight=1.0)
    assert order.tolist() == [0, 2, 1] and values.tolist() == [30.0, 10.0, 20.0]
    # weight 0: the prediction's own order and values
    values, order = averaged_order(predicted, error, weight=0.0)
    assert order.tolist() == [2, 1, 0] and values.tolist() == predicted.tolist()
    # weight 2/3: scores 2.33, 1.33, 2.33 (1/3 · ranks 1, 2, 3 + 2/3 · ranks 3, 1, 2): the tie goes to the prediction
    values, order = averaged_order(predicted, error, weight=2 / 3)
    assert order.tolist() == [2, 0, 1] and values.tolist() == [20.0, 10.0, 30.0]


def test_a_weight_outside_zero_to_one_is_refused_naming_the_key():
    from flows.config import EvaluationConfig

    with pytest.raises(ValueError, match=r"evaluation.error_rank_weight=1.5: the action error's share"):
        EvaluationConfig(error_rank_weight=1.5)
    with pytest.raises(ValueError, match=r"error_rank_weight=-0.1"):
        StudyConfig(error_rank_weight=-0.1)
    assert EvaluationConfig(error_rank_weight=1.0).study.error_rank_weight == 1.0
