"""The answer rule that averages each candidate with the team's validation error
("best-averaged-with-action-mse"): the anchored fit, its pool, its intervals and its ranking."""

import numpy as np
import pytest

from pi2vec_core.evaluation import (MONOTONE_LINE, RegressionConfig, cross_validate, cv_splits, fit_regressor,
                                    inner_scores)
from pi2vec_core.ranking import rank_with_intervals
from pi2vec_core.setting import answer_setting, next_in_setting, snapshot_of
from pi2vec_core.study import (ACTION_MSE, ACTION_MSE_FIT, ACTION_MSE_ORDER, ACTIONS, ANCHORED, FQE_ORDER, JOINED,
                               PsiLabel, StudyConfig, answer_pool, answer_row, preferred)
from pi2vec_core.uncertainty import jackknife_calibration, jackknife_intervals
from storage.reports import interval_cell, predictor_phrase

RULE = "best-averaged-with-action-mse"
ANCHORED_FIT = RegressionConfig(alpha=1.0, anchored=True)


def test_an_anchored_fit_predicts_the_mean_of_the_ridge_and_the_estimates_line():
    rng = np.random.default_rng(0)
    psi, estimate, values = rng.normal(size=(9, 3)), rng.normal(size=(9, 1)), rng.normal(size=9) * 10
    new_psi, new_estimate = rng.normal(size=(4, 3)), rng.normal(size=(4, 1))
    ridge = fit_regressor(psi, values, RegressionConfig(alpha=1.0)).predict(new_psi)
    line = fit_regressor(estimate, values, MONOTONE_LINE).predict(new_estimate)
    anchored = fit_regressor(np.hstack([psi, estimate]), values, ANCHORED_FIT)
    np.testing.assert_allclose(anchored.predict(np.hstack([new_psi, new_estimate])), (ridge + line) / 2)
    # an estimate that ranks backwards: its line is flat (the slope clipped at 0), the ridge's half remains
    backwards = fit_regressor(np.hstack([psi, -values[:, None]]), values, ANCHORED_FIT)
    assert backwards.coef[-1] == 0.0
    # the inner CV's batched fits are the same fits
    x = np.hstack([psi, estimate])
    splits = cv_splits(9, 3, 2, 0)
    scores = inner_scores(x, values, splits, ANCHORED_FIT)
    by_fold = cross_validate(x, values, 3, 2, 0, ANCHORED_FIT)
    assert scores["nmae"] == pytest.approx(by_fold.summary["nmae"].mean)
    assert scores["spearman"] == pytest.approx(np.nanmean(by_fold.per_fold["spearman"]))
    with pytest.raises(ValueError, match=r"anchored fit takes a representation and an estimate's column.*\(9, 1\)"):
        fit_regressor(estimate, values, ANCHORED_FIT)


def test_jackknife_intervals_are_the_leave_one_out_residuals_spread_by_students_t():
    from scipy import stats

    rng = np.random.default_rng(1)
    x, values = np.hstack([rng.normal(size=(7, 2)), rng.normal(size=(7, 1))]), rng.normal(size=7) * 5
    new = np.hstack([rng.normal(size=(3, 2)), rng.normal(size=(3, 1))])
    mean, low, high = jackknife_intervals(x, values, new, ANCHORED_FIT, level=0.8)
    residuals = [values[i] - fit_regressor(np.delete(x, i, 0), np.delete(values, i), ANCHORED_FIT).predict(x[i:i + 1])[0]
                 for i in range(7)]
    half = stats.t.ppf(0.9, 6) * np.sqrt(np.mean(np.square(residuals)))
    np.testing.assert_allclose(mean, fit_regressor(x, values, ANCHORED_FIT).predict(new))
    np.testing.assert_allclose(high - mean, half)
    np.testing.assert_allclose(mean - low, half)
    # returns that both halves predict exactly: no residual, no width
    exact = np.column_stack([values, values])
    _, low, high = jackknife_intervals(exact, values, exact[:2], RegressionConfig(alpha=0.0, anchored=True))
    np.testing.assert_allclose(high - low, 0.0, atol=1e-9)
    # two measured policies leave no residual to estimate the spread with
    _, low, high = jackknife_intervals(x[:2], values[:2], new, ANCHORED_FIT)
    assert np.isneginf(low).all() and np.isposinf(high).all()


def test_the_rule_averages_every_candidate_but_the_estimates_orders_with_action_mse():
    rng = np.random.default_rng(2)
    fitted = {n: rng.normal(size=(6, 2)) for n in ("π2vec a", ACTIONS)}
    fitted.update({ACTION_MSE_FIT: rng.normal(size=(6, 1)), "FQE (fit)": rng.normal(size=(6, 1))})
    new = {n: rng.normal(size=(2, r.shape[1])) for n, r in fitted.items()}
    out_fitted, out_new, pool = answer_pool(fitted, new, ("π2vec a",), RULE)
    inner = ("π2vec a", ACTIONS, "π2vec a" + JOINED)
    assert pool == tuple(n + ANCHORED for n in inner) + (ACTION_MSE_ORDER, FQE_ORDER)
    for name in inner:
        np.testing.assert_array_equal(out_fitted[name + ANCHORED],
                                      np.hstack([out_fitted[name], -fitted[ACTION_MSE_FIT]]))
        np.testing.assert_array_equal(out_new[name + ANCHORED], np.hstack([out_new[name], -new[ACTION_MSE_FIT]]))
    assert preferred(pool, StudyConfig(answer=RULE)) == pool  # all hold the team's estimate
    assert preferred(pool, StudyConfig(answer=RULE, prefer_estimates=False)) == ()
    # without action MSE (an older catalog) the rule is best-of-all-with-estimates
    del fitted[ACTION_MSE_FIT], new[ACTION_MSE_FIT]
    assert answer_pool(fitted, new, ("π2vec a",), RULE)[2] == answer_pool(fitted, new, ("π2vec a",),
                                                                           "best-of-all-with-estimates")[2]


def split_signal_team(seed: int = 3, policies: int = 30):
    """Policies whose return is the sum of a part Ψ carries and a part the action error carries:
    each alone ranks them partly, their average ranks them all."""
    rng = np.random.default_rng(seed)
    seen_by_psi, seen_by_error = rng.normal(size=policies), rng.normal(size=policies)
    returns = 100.0 * (seen_by_psi + seen_by_error) + 500.0
    psi = np.column_stack([seen_by_psi, 0.01 * rng.normal(size=policies)])
    return returns, psi, np.exp(-seen_by_error), rng.normal(size=(policies, 3))


def test_where_psi_and_action_mse_each_see_half_the_return_the_rule_ranks_by_their_average():
    returns, psi, error, actions = split_signal_team()
    counts = np.array([1] * 24 + [0] * 6)
    ids = [f"p{i:02d}" for i in range(30)]
    snapshot = snapshot_of("task", ids, ids, counts, np.where(counts > 0, returns, 0.0), None, actions,
                           {PsiLabel("state", "phi"): psi}, RULE, action_error=error)
    study = StudyConfig(folds=3, repeats=3, answer=RULE, error_rank_weight=0.0)  # the anchored fit's own order
    answer = answer_setting(snapshot, study)
    assert answer.chosen == "π2vec state" + ANCHORED
    assert [r.predictor for r in answer.ranked] == ["anchored"] * 6
    assert [24 + r.index for r in answer.ranked] == list(24 + np.argsort(-returns[24:]))
    assert all(r.gp_low < r.predicted_return == r.gp_mean < r.gp_high for r in answer.ranked)
    expected = jackknife_calibration(snapshot.rows(snapshot.measured)[answer.chosen], snapshot.evidence(),
                                     ANCHORED_FIT, 3, 3, 0)
    np.testing.assert_allclose(answer.calibration.stds, expected.stds)
    # the answer row ranks better than either half alone; averaged candidates get no table row of their own
    row = answer.results[answer_row(RULE, "gp")]
    assert row.summary["spearman"].mean > max(answer.results[n].summary["spearman"].mean
                                              for n in ("π2vec state", ACTION_MSE))
    assert not any(name.endswith(ANCHORED) for name in answer.results)
    assert set(row.chosen) <= set(snapshot.candidates)
    # `next` follows the ranking; the report and the CLI name whose interval it shows
    _, picks = next_in_setting(snapshot, study)
    assert [p.index for p in picks][:1] == [24 + answer.ranked[0].index]
    entry = {"predictor": "anchored", "gp_mean": 1.0, "gp_low": 0.0, "gp_high": 2.0}
    assert interval_cell(entry) == "jackknife 1.0 [0.0, 2.0]"
    assert "the mean of its ridge's prediction and the action error's order" in predictor_phrase("gp", [entry])
    # with every policy measured there is no ranking entry: the chosen candidate's name says what predicts
    assert "(jackknife)" in predictor_phrase("gp", [], "π2vec state" + ANCHORED)
    assert "(jackknife)" in predictor_phrase("gp", [entry])


def test_an_anchored_ranking_with_two_measured_policies_has_unbounded_intervals():
    fitted = {"π2vec a" + ANCHORED: np.array([[0.0, 1.0], [1.0, 2.0]])}
    new = {"π2vec a" + ANCHORED: np.array([[2.0, 3.0], [-1.0, 0.0]])}
    chosen, ranked = rank_with_intervals(np.array([1.0, 2.0]), np.ones(2, int), None, fitted, new, tuple(fitted),
                                         StudyConfig(answer=RULE))
    assert [r.index for r in ranked] == [0, 1]
    assert all(np.isinf(r.gp_low) and np.isinf(r.gp_high) for r in ranked)
