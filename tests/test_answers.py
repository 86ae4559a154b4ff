"""The product's answer rules: joined Ψ ⊕ Actions representations, answer pools, the answer row,
and the selection criterion."""

import dataclasses

import numpy as np
import pytest

from pi2vec_core.evaluation import RegressionConfig, cross_validate, cv_splits, inner_scores, select_representation
from flows.config import EvaluationConfig
from pi2vec_core.ranking import rank_with_intervals
from pi2vec_core.study import (ACTION_MSE_ORDER, ACTIONS, ANSWERS, BEST_PHI, JOINED, PAPER_ANSWER, PsiLabel,
                               StudyConfig, answer_pool, answer_row, candidate_regressions, join_blocks, preferred,
                               rank_new_policies, ranking_representation, run_study, with_joined)
from pi2vec_core.uncertainty import Evidence
from storage.reports import answer_line, predictor_phrase


def test_join_blocks_gives_each_block_unit_total_variance_whatever_its_width_and_scale():
    rng = np.random.default_rng(0)
    wide = rng.normal(3.0, 100.0, size=(20, 16))
    narrow = rng.normal(-1.0, 0.01, size=(20, 2))
    joined = join_blocks([wide, narrow])
    assert joined.shape == (20, 18)
    np.testing.assert_allclose(joined.mean(axis=0), 0.0, atol=1e-12)
    # per block: every column has variance 1/width, so the block's total variance is 1
    assert joined[:, :16].var(axis=0).sum() == pytest.approx(1.0)
    assert joined[:, 16:].var(axis=0).sum() == pytest.approx(1.0)


def test_join_blocks_leaves_a_constant_column_at_zero_instead_of_dividing_by_zero():
    block = np.column_stack([np.arange(4.0), np.full(4, 7.0)])
    joined = join_blocks([block])
    assert np.isfinite(joined).all()
    np.testing.assert_array_equal(joined[:, 1], 0.0)


def test_with_joined_scales_over_measured_and_new_rows_together_then_splits_them():
    rng = np.random.default_rng(1)
    psi, actions = rng.normal(size=(7, 3)), rng.normal(size=(7, 5))
    fitted = {"π2vec state": psi[:5], ACTIONS: actions[:5]}
    new = {"π2vec state": psi[5:], ACTIONS: actions[5:]}
    joined_fitted, joined_new = with_joined(fitted, new, ("π2vec state",), ACTIONS)
    expected = join_blocks([psi, actions])
    np.testing.assert_allclose(joined_fitted["π2vec state" + JOINED], expected[:5])
    np.testing.assert_allclose(joined_new["π2vec state" + JOINED], expected[5:])
    # the same rows in one matrix (how `pi2vec rank` reads them) give the same representation
    together, _ = with_joined({"π2vec state": psi, ACTIONS: actions}, {}, ("π2vec state",), ACTIONS)
    np.testing.assert_allclose(together["π2vec state" + JOINED], expected)


@pytest.mark.parametrize("answer, pool", [
    ("best-phi", ("π2vec a", "π2vec b")),
    ("best-phi-or-actions", ("π2vec a", "π2vec b", ACTIONS)),
    ("best-joined", ("π2vec a" + JOINED, "π2vec b" + JOINED)),
    ("best-of-all", ("π2vec a", "π2vec b", ACTIONS, "π2vec a" + JOINED, "π2vec b" + JOINED)),
    ("best-with-baselines", ("π2vec a" + JOINED, "π2vec b" + JOINED, ACTIONS, "FQE (fit)")),
    ("best-with-estimates", ("π2vec a" + JOINED, "π2vec b" + JOINED, "FQE (its order)")),
    ("best-of-all-with-estimates", ("π2vec a", "π2vec b", ACTIONS, "π2vec a" + JOINED, "π2vec b" + JOINED,
                                    "FQE (its order)")),
])
def test_answer_pool_lists_what_each_rule_chooses_among(answer, pool):
    rng = np.random.default_rng(2)
    fitted = {n: rng.normal(size=(6, 2)) for n in ("π2vec a", "π2vec b", ACTIONS, "FQE (fit)")}
    new = {n: rng.normal(size=(2, 2)) for n in fitted}
    out_fitted, out_new, candidates = answer_pool(fitted, new, ("π2vec a", "π2vec b"), answer)
    assert candidates == pool
    assert all(name in out_fitted and len(out_new[name]) == 2 for name in candidates)


def test_answer_pool_without_psi_falls_back_to_actions_and_rejects_unknown_rules():
    fitted = {ACTIONS: np.zeros((4, 2))}
    for answer in ANSWERS:
        assert answer_pool(fitted, {}, (), answer)[2] == (ACTIONS,)
    with pytest.raises(ValueError, match="answer='mean'"):
        answer_pool(fitted, {}, (), "mean")
    with pytest.raises(ValueError, match="answer='mean'"):
        StudyConfig(answer="mean")
    with pytest.raises(ValueError, match="evaluation.answer='mean'"):
        EvaluationConfig(answer="mean")


def test_selection_follows_the_criterion_of_the_inner_cross_validation():
    rng = np.random.default_rng(7)
    values = rng.normal(size=12)
    candidates = {f"r{k}": values[:, None] + rng.normal(scale=1.5, size=(12, 2)) for k in range(6)}
    inner = {n: cross_validate(r, values, 3, 2, 0).summary for n, r in candidates.items()}
    by_rho = max(inner, key=lambda n: inner[n]["spearman"].mean)
    by_regret = min(inner, key=lambda n: (inner[n]["regret_at_1"].mean, -inner[n]["spearman"].mean))
    assert by_rho != by_regret  # this draw tells the two criteria apart
    assert select_representation(candidates, values, 3, 0, repeats=2, criterion="spearman") == by_rho
    assert select_representation(candidates, values, 3, 0, repeats=2, criterion="regret_at_1") == by_regret
    with pytest.raises(ValueError, match="criterion=.mse."):
        select_representation(candidates, values, criterion="mse")
    broken = {**candidates, "r0": np.where(np.arange(24).reshape(12, 2) == 3, np.nan, candidates["r0"])}
    with pytest.raises(ValueError, match="representation 'r0'.*NaN"):
        select_representation(broken, values, 3, 0)


def test_a_preferred_candidate_is_kept_within_one_standard_error_of_the_best():
    rng = np.random.default_rng(5)
    values = rng.normal(size=12)
    candidates = {"fitted": values[:, None] + rng.normal(scale=0.6, size=(12, 1)),
                  "estimate": values[:, None] + rng.normal(scale=0.9, size=(12, 1)),
                  "noise": rng.normal(size=(12, 1))}
    splits = cv_splits(12, 3, 10, 0)
    scores = {n: inner_scores(r, values, splits, RegressionConfig()) for n, r in candidates.items()}
    assert select_representation(candidates, values, 3, 0, repeats=10) == "fitted"
    # the estimate is worse than the best, but within one standard error of it: kept
    assert scores["fitted"]["regret_at_1"] < scores["estimate"]["regret_at_1"] <= (
        scores["fitted"]["regret_at_1"] + scores["fitted"]["regret_at_1_se"])
    assert select_representation(candidates, values, 3, 0, repeats=10, prefer=("estimate",)) == "estimate"
    # a preferred candidate beyond one standard error is not
    assert scores["noise"]["regret_at_1"] > scores["fitted"]["regret_at_1"] + scores["fitted"]["regret_at_1_se"]
    assert select_representation(candidates, values, 3, 0, repeats=10, prefer=("noise",)) == "fitted"
    # the study's switch: the estimates' orders, only when asked
    pool = ("π2vec a", ACTION_MSE_ORDER, "FQE (its order)")
    assert preferred(pool, StudyConfig(prefer_estimates=True)) == (ACTION_MSE_ORDER, "FQE (its order)")
    assert preferred(pool, StudyConfig(prefer_estimates=False)) == ()
    assert not EvaluationConfig(prefer_estimates=False).study.prefer_estimates


def test_the_preference_margin_keeps_an_estimate_exactly_within_that_many_standard_errors():
    rng = np.random.default_rng(5)
    values = rng.normal(size=9)
    candidates = {f"r{k}": values[:, None] + rng.normal(scale=2.0, size=(9, 2)) for k in range(7)}
    candidates[ACTION_MSE_ORDER] = values[:, None] + rng.normal(scale=3.0, size=(9, 1))  # an estimate's order
    config = StudyConfig(folds=3, inner_repeats=10, predictor="ridge")
    regressions = candidate_regressions(tuple(candidates), config)
    scores = {n: inner_scores(r, values, cv_splits(9, 3, 10, 0), regressions[n], partition_size=3)
              for n, r in candidates.items()}
    best = max(scores, key=lambda n: (scores[n]["pooled"], -scores[n]["regret_at_1"]))
    gap = (scores[best]["pooled"] - scores[ACTION_MSE_ORDER]["pooled"]) / scores[best]["pooled_se"]
    assert best != ACTION_MSE_ORDER and gap > 1  # beyond Breiman's one standard error: the default does not keep it

    def pick(**margin):
        return ranking_representation(values, candidates, tuple(candidates), dataclasses.replace(config, **margin))

    assert pick() == pick(prefer_margin=1.0) == best
    assert pick(prefer_margin=gap * 1.001) == ACTION_MSE_ORDER and pick(prefer_margin=gap * 0.999) == best
    assert pick(prefer_margin=gap * 2, prefer_estimates=False) == best  # the margin only widens a preference
    assert EvaluationConfig(prefer_margin=2.0).study.prefer_margin == 2.0 and StudyConfig().prefer_margin == 1.0
    with pytest.raises(ValueError, match="evaluation.prefer_margin=-1: standard errors, must be >= 0"):
        EvaluationConfig(prefer_margin=-1)


def test_the_pooled_criterion_picks_the_best_pooled_score_and_keeps_an_estimate_within_its_standard_error():
    rng = np.random.default_rng(5)
    values = rng.normal(size=9)
    candidates = {f"r{k}": values[:, None] + rng.normal(scale=2.0, size=(9, 2)) for k in range(8)}
    splits = cv_splits(9, 3, 10, 0)
    scores = {n: inner_scores(r, values, splits, RegressionConfig(), partition_size=3) for n, r in candidates.items()}
    by_pooled = max(scores, key=lambda n: (scores[n]["pooled"], -scores[n]["regret_at_1"]))
    by_regret = min(scores, key=lambda n: (scores[n]["regret_at_1"], -scores[n]["spearman"], n))
    assert by_pooled != by_regret  # this draw tells the two criteria apart
    assert select_representation(candidates, values, 3, 0, repeats=10, criterion="pooled") == by_pooled
    config = StudyConfig(folds=3, inner_repeats=10, predictor="ridge", inner_criterion="pooled", prefer_estimates=False)
    assert ranking_representation(values, candidates, tuple(candidates), config) == by_pooled
    # the preference's margin is the pooled score's standard error over the partitions
    best = scores[by_pooled]
    within = [n for n in scores if n != by_pooled and scores[n]["pooled"] >= best["pooled"] - best["pooled_se"]]
    beyond = [n for n in scores if scores[n]["pooled"] < best["pooled"] - best["pooled_se"]]
    assert within and beyond
    assert select_representation(candidates, values, 3, 0, repeats=10, criterion="pooled", prefer=(within[0],)) == within[0]
    assert select_representation(candidates, values, 3, 0, repeats=10, criterion="pooled", prefer=(beyond[0],)) == by_pooled
    # one partition gives the pooled score no spread, so no margin: refused, naming the setting
    with pytest.raises(ValueError, match="criterion='pooled' with repeats=1"):
        select_representation(candidates, values, 3, 0, repeats=1, criterion="pooled")
    with pytest.raises(ValueError, match="inner_criterion='pooled' with inner_repeats=1"):
        StudyConfig(inner_repeats=1)
    with pytest.raises(ValueError, match="evaluation.inner_criterion='pooled' with evaluation.inner_repeats=1"):
        EvaluationConfig(inner_repeats=1)
    assert StudyConfig(inner_repeats=1, inner_criterion="regret_at_1").inner_repeats == 1
    assert StudyConfig().inner_criterion == "pooled"  # "Judge each candidate on all ..." in docs/RESULTS.md
    with pytest.raises(ValueError, match="inner_criterion='mse'"):
        StudyConfig(inner_criterion="mse")
    with pytest.raises(ValueError, match="evaluation.inner_criterion='mse'"):
        EvaluationConfig(inner_criterion="mse")
    assert EvaluationConfig(inner_criterion="pooled").study.inner_criterion == "pooled"
    assert StudyConfig().action_error == "time-weighted" and EvaluationConfig(action_error="plain").study.action_error == "plain"
    with pytest.raises(ValueError, match=r"evaluation.action_error='mse': choose one of \['time-weighted', 'plain'\]"):
        EvaluationConfig(action_error="mse")


def test_run_study_adds_the_answer_row_and_ranking_uses_the_joined_representation():
    # returns depend on the actions only: Actions and state ⊕ Actions rank, the Ψ alone does not
    rng = np.random.default_rng(3)
    actions = rng.normal(size=(15, 2))
    values = 10 * actions[:, 0]
    psi = {"π2vec state": rng.normal(size=(15, 3)), "π2vec random": rng.normal(size=(15, 3))}
    fitted = {ACTIONS: actions[:12], **{n: p[:12] for n, p in psi.items()}}
    new = {ACTIONS: actions[12:], **{n: p[12:] for n, p in psi.items()}}
    config = StudyConfig(folds=3, repeats=2, answer="best-joined", predictor="ridge")
    fitted, new, candidates = answer_pool(fitted, new, tuple(psi), config.answer)
    results = run_study(values[:12], fitted, tuple(psi), {}, config, candidates)
    assert answer_row("best-joined") in results and BEST_PHI in results
    assert results[answer_row("best-joined")].summary["spearman"].mean > 0.85
    assert results[BEST_PHI].summary["spearman"].mean < 0.6
    name, predicted = rank_new_policies(values[:12], fitted, new, candidates, config)
    assert name.endswith(JOINED)
    assert np.argmax(predicted) == np.argmax(values[12:])
    assert answer_row("best-phi") == BEST_PHI


def test_gp_predictor_fits_a_nonlinear_return_the_ridge_cannot_and_ranks_by_its_mean():
    # returns peak in the middle of a 1-d Ψ: a line through them is flat, the GP's mean is not
    x = np.linspace(-2, 2, 15)[:, None]
    values = 100 - 25 * x[:, 0] ** 2
    measured = np.r_[0:15:2, 1:15:4]  # 11 measured, 4 new
    new = np.setdiff1d(np.arange(15), measured)
    fitted, fresh = {"π2vec a": x[measured]}, {"π2vec a": x[new]}
    ridge = run_study(values[measured], fitted, (), {}, StudyConfig(folds=3, repeats=3, **PAPER_ANSWER), ("π2vec a",))
    gp_config = StudyConfig(folds=3, repeats=3, answer="best-phi", predictor="gp")
    gp = run_study(values[measured], fitted, (), {}, gp_config, ("π2vec a",))
    row = answer_row("best-phi", "gp")
    assert row == "π2vec answer (best-phi, GP mean)" and BEST_PHI not in gp
    assert gp[row].summary["nmae"].mean < 0.5 * ridge["π2vec a"].summary["nmae"].mean
    assert gp[row].chosen == ("π2vec a",) * 9
    counts = np.ones(len(measured), dtype=int)
    _, ranked = rank_with_intervals(values[measured], counts, None, fitted, fresh, ("π2vec a",), gp_config)
    assert [r.predicted_return for r in ranked] == [r.gp_mean for r in ranked]
    assert new[ranked[0].index] == 7  # x = 0, the best policy
    _, by_ridge = rank_with_intervals(values[measured], counts, None, fitted, fresh, ("π2vec a",),
                                      StudyConfig(folds=3, repeats=3, **PAPER_ANSWER))
    assert [r.predicted_return for r in by_ridge] != [r.gp_mean for r in by_ridge]
    with pytest.raises(ValueError, match="predictor='lasso'"):
        StudyConfig(predictor="lasso")
    with pytest.raises(ValueError, match="evaluation.predictor='lasso'"):
        EvaluationConfig(predictor="lasso")


def test_the_gp_answer_falls_back_to_the_ridge_where_its_noise_explains_most_of_the_returns():
    # one episode per policy with a known episode variance 9× the signal's: the GP is nearly flat
    rng = np.random.default_rng(0)
    x = rng.normal(size=(18, 3))
    values = x[:, 0] + 3.0 * rng.normal(size=18)
    measured, new = np.arange(14), np.arange(14, 18)
    fitted, fresh = {"π2vec a": x[measured]}, {"π2vec a": x[new]}
    counts = np.ones(14, dtype=int)
    gp_config = StudyConfig(folds=3, repeats=2, answer="best-phi", predictor="gp")
    _, ranked = rank_with_intervals(values[measured], counts, 9.0, fitted, fresh, ("π2vec a",), gp_config)
    _, by_ridge = rank_with_intervals(values[measured], counts, 9.0, fitted, fresh, ("π2vec a",),
                                      StudyConfig(folds=3, repeats=2, **PAPER_ANSWER))
    assert {r.predictor for r in ranked} == {"ridge"} and ranked[0].gp_noise_fraction > 0.5
    assert [(r.index, r.predicted_return) for r in ranked] == [(r.index, r.predicted_return) for r in by_ridge]
    assert [r.predicted_return for r in ranked] != [r.gp_mean for r in ranked]
    # the cross-validated answer row falls back fold by fold: here in every fold, so it is the ridge's row
    evidence = Evidence(counts, values[measured], 9.0)
    results = run_study(values[measured], fitted, (), {}, gp_config, ("π2vec a",), evidence)
    np.testing.assert_allclose(results[answer_row("best-phi", "gp")].predictions, results["π2vec a"].predictions)
    line = answer_line({"answer": {"row": answer_row("best-phi", "gp"), "predictor": "gp", "pool": ["π2vec a"]},
                        "ranked_with": "π2vec a", "ranking": [{"predictor": "ridge", "gp_noise_fraction": 0.8}]})
    assert "predicted by ridge regression: the GP mean was not used" in line and "(80% here)" in line


def test_the_pipeline_and_the_method_share_one_set_of_evaluation_defaults():
    assert EvaluationConfig().study == StudyConfig()
    assert (StudyConfig().answer, StudyConfig().predictor) == ("best-of-all-with-estimates", "gp")  # docs/RESULTS.md
    assert StudyConfig().inner_repeats == 10  # "A steadier pick" in docs/RESULTS.md
    assert StudyConfig().prefer_estimates  # "Keep the team's own estimate ..." in docs/RESULTS.md
    with pytest.raises(ValueError, match="inner_repeats=0"):
        StudyConfig(inner_repeats=0)
    with pytest.raises(ValueError, match="evaluation.inner_repeats=0"):
        EvaluationConfig(inner_repeats=0)


def test_the_ranking_picks_by_the_inner_criterion_averaged_over_inner_repeats_partitions():
    rng = np.random.default_rng(0)
    values = rng.normal(size=9)
    candidates = {f"r{k}": values[:, None] + rng.normal(scale=2.0, size=(9, 2)) for k in range(8)}
    picks = set()
    for inner in (1, 10):
        summary = {n: cross_validate(r, values, 3, inner, 0).summary for n, r in candidates.items()}
        expected = min(summary, key=lambda n: (summary[n]["regret_at_1"].mean, -summary[n]["spearman"].mean, n))
        config = StudyConfig(folds=3, inner_repeats=inner, predictor="ridge", inner_criterion="regret_at_1")
        assert ranking_representation(values, candidates, tuple(candidates), config) == expected
        picks.add(expected)
    assert len(picks) == 2  # this draw: one partition and ten pick differently


def test_a_psi_label_is_a_record_with_its_table_rows():
    label = PsiLabel.parse("random/delta")
    assert (label.encoder, label.variant, label.key) == ("random", "delta", "random/delta")
    assert (label.row, label.offline_row) == ("π2vec Δrandom", "offline Δrandom")
    assert PsiLabel("clip", "phi").row == "π2vec clip"
    with pytest.raises(ValueError, match="'<encoder>/<variant>'"):
        PsiLabel.parse("random")


def test_a_baseline_row_gets_its_ridge_chosen_by_inner_cv():
    from pi2vec_core.study import ACTIONS, StudyConfig, run_study, tuned_variants

    rng = np.random.default_rng(3)
    actions = rng.normal(size=(18, 5)) * 1e-3  # tiny scale: a ridge with α = 1 shrinks it to the mean
    values = actions @ np.array([3.0, -2.0, 1.0, 0.0, 0.0]) * 1e3 + rng.normal(scale=0.05, size=18)
    config = StudyConfig(folds=3, repeats=3, predictor="ridge")
    plain = run_study(values, {"plain": actions}, (), {}, config)["plain"]
    tuned = run_study(values, {ACTIONS: actions}, (), {}, config)[ACTIONS]
    assert tuned.summary["nmae"].mean < 0.5 * plain.summary["nmae"].mean
    assert tuned.chosen and all(name in tuned_variants(actions) for name in tuned.chosen)
    assert set(tuned.chosen) != {"raw α=1"}


def test_the_gp_answer_row_still_predicts_from_a_single_training_policy():
    # 2 measured policies, 2 folds: each fold trains on one policy, where no ridge can be fitted
    values = np.array([1.0, 3.0])
    result = run_study(values, {"π2vec a": np.array([[0.0], [1.0]])}, (), {},
                       StudyConfig(folds=2, repeats=1, answer="best-phi", predictor="gp"), ("π2vec a",))
    assert np.isfinite(result[answer_row("best-phi", "gp")].predictions).all()


def test_a_setting_snapshot_gives_one_answer_its_ranking_and_next_agree():
    """Returns linear in Actions: the answer ranks the unmeasured policies in their true order, `next`
    (rule "ranking") recommends them in that order, and the no-fit rows are scored on their own scale."""
    from pi2vec_core.ranking import SelectionConfig
    from pi2vec_core.setting import answer_setting, next_in_setting, rank_setting, snapshot_of

    rng = np.random.default_rng(4)
    actions = rng.normal(size=(12, 3))
    returns = actions @ np.array([3.0, -1.0, 0.5]) + 10.0
    counts = np.array([1] * 9 + [0] * 3)
    ids = [f"p{i:02d}" for i in range(12)]
    psi = {PsiLabel("random", "phi"): np.column_stack([returns, rng.normal(size=12)])}
    snapshot = snapshot_of("task", ids, ids, counts, np.where(counts > 0, returns, 0.0), None, actions, psi,
                           "best-with-baselines", action_error=np.exp(-returns / 10), fqe=returns + 1.0)
    study, selection = StudyConfig(folds=3, repeats=2, predictor="ridge"), SelectionConfig(budget=3)
    answer = answer_setting(snapshot, study, selection)
    truth = [int(i) for i in 9 + np.argsort(-returns[9:])]
    assert [9 + r.index for r in answer.ranked] == truth
    assert (answer.chosen, answer.ranked) == rank_setting(snapshot, study, selection)
    _, picks = next_in_setting(snapshot, study, selection)
    assert [p.index for p in picks] == truth  # `next` follows the ranking
    assert set(snapshot.estimates) == {"action MSE (no fit)", "FQE (OPE)"}
    assert answer.results["FQE (OPE)"].summary["spearman"].mean == pytest.approx(1.0)
    assert answer.results["action MSE (no fit)"].summary["spearman"].mean == pytest.approx(1.0)
    assert answer.calibration is not None and answer.calibration.cv.predictions.shape == (2, 9)
    with pytest.raises(ValueError, match="2 measured policies cannot be split into 3 folds"):
        answer_setting(snapshot_of("task", ids, ids, np.array([1, 1] + [0] * 10), returns, None, actions, psi,
                                   "best-joined"), study, selection)


def heavy_tailed_team(seed: int = 11):
    """12 policies whose return falls with their log action error, 3 of them broken (errors 10⁴× the
    rest, as untrained nets), and a Ψ that carries only noise: action MSE's order is the signal."""
    rng = np.random.default_rng(seed)
    log_error = np.concatenate([rng.uniform(-3.0, 0.0, size=9), rng.uniform(8.0, 10.0, size=3)])
    returns = np.where(log_error > 5, rng.uniform(0.0, 5.0, size=12), 500.0 - 100.0 * log_error)
    perm = rng.permutation(12)
    return np.exp(log_error[perm]), returns[perm], rng.normal(size=(12, 4)), rng.normal(size=(12, 3))


def test_best_with_estimates_ranks_by_action_mse_order_where_it_wins_and_never_by_the_gp():
    """Known answer: with returns monotone in −action error and an uninformative Ψ, the answer picks
    action MSE in its own order, ranks the unmeasured policies exactly in that order (the GP, fitted to
    the heavy tail, gives only the intervals), and its CV ranking equals the no-fit row's."""
    from pi2vec_core.setting import answer_setting, snapshot_of
    from pi2vec_core.study import ACTION_MSE, ACTION_MSE_ORDER

    error, returns, psi, actions = heavy_tailed_team()
    counts = np.array([1] * 8 + [0] * 4)
    ids = [f"p{i:02d}" for i in range(12)]
    snapshot = snapshot_of("task", ids, ids, counts, np.where(counts > 0, returns, 0.0), None, actions,
                           {PsiLabel("random", "phi"): psi}, "best-with-estimates", action_error=error)
    assert snapshot.candidates == ("π2vec random" + JOINED, ACTION_MSE_ORDER)
    study = StudyConfig(folds=3, repeats=3, answer="best-with-estimates")  # the GP predictor, the default
    answer = answer_setting(snapshot, study)
    assert answer.chosen == ACTION_MSE_ORDER
    assert [r.predictor for r in answer.ranked] == ["estimate"] * 4
    assert "the estimate's own order" in predictor_phrase("gp", [{"predictor": "estimate"}])
    # its intervals are the line's, centred on the prediction, and checked on held-out folds as the GP's are
    assert all(r.gp_low < r.predicted_return == r.gp_mean < r.gp_high for r in answer.ranked)
    assert answer.calibration is not None and answer.calibration.cv.predictions.shape == (3, 8)
    assert 0.5 <= answer.calibration.coverage <= 1.0
    from pi2vec_core.uncertainty import line_calibration
    expected = line_calibration(snapshot.rows(snapshot.measured)[ACTION_MSE_ORDER], snapshot.evidence(), 3, 3, 0)
    np.testing.assert_allclose(answer.calibration.stds, expected.stds)
    assert [8 + r.index for r in answer.ranked] == [int(i) for i in 8 + np.argsort(error[8:])]
    assert ACTION_MSE_ORDER not in answer.results  # the order's table row is the no-fit one
    row = answer.results[answer_row("best-with-estimates", "gp")]
    assert set(row.chosen) == {ACTION_MSE_ORDER}
    no_fit = answer.results[ACTION_MSE]
    np.testing.assert_allclose(row.per_fold["spearman"], no_fit.per_fold["spearman"])
    np.testing.assert_allclose(row.per_fold["regret_at_1"], no_fit.per_fold["regret_at_1"])
    ridge = answer_setting(snapshot, StudyConfig(folds=3, repeats=3, answer="best-with-estimates", predictor="ridge"))
    ridge_row = ridge.results[answer_row("best-with-estimates", "ridge")]
    assert set(ridge_row.chosen) == {ACTION_MSE_ORDER}
    np.testing.assert_allclose(ridge_row.per_fold["spearman"], no_fit.per_fold["spearman"])
    # best-joined on the same data has only the noise Ψ ⊕ Actions to rank with: it does worse
    joined = answer_setting(snapshot_of("task", ids, ids, counts, np.where(counts > 0, returns, 0.0), None, actions,
                                        {PsiLabel("random", "phi"): psi}, "best-joined", action_error=error),
                            StudyConfig(folds=3, repeats=3, answer="best-joined"))
    assert joined.results[answer_row("best-joined", "gp")].summary["spearman"].mean < no_fit.summary["spearman"].mean


def test_an_estimate_whose_order_loses_is_not_chosen_and_a_monotone_line_never_inverts_it():
    from pi2vec_core.evaluation import RegressionConfig, fit_regressor
    from pi2vec_core.study import FQE_ORDER

    rng = np.random.default_rng(5)
    returns = rng.normal(size=10) * 50 + 200
    actions = np.column_stack([returns, rng.normal(size=10)])
    psi = {"π2vec a": np.column_stack([returns + rng.normal(scale=1.0, size=10), rng.normal(size=10)])}
    fitted = {**psi, ACTIONS: actions, "FQE (fit)": -returns[:, None]}  # an FQE that ranks backwards
    fitted, _, pool = answer_pool(fitted, {}, ("π2vec a",), "best-with-estimates")
    np.testing.assert_array_equal(fitted[FQE_ORDER], -returns[:, None])
    name, predicted = rank_new_policies(returns[:7], {n: r[:7] for n, r in fitted.items()},
                                        {n: r[7:] for n, r in fitted.items()}, pool, StudyConfig())
    assert name == "π2vec a" + JOINED
    assert np.argsort(-predicted).tolist() == np.argsort(-returns[7:]).tolist()
    # the estimate's line: its slope is clipped at 0 (a constant, the mean), not turned into a reversed ranking
    line = fit_regressor(fitted[FQE_ORDER], returns, RegressionConfig(alpha=0.0, monotone=True))
    assert line.coef.tolist() == [0.0] and line.intercept == pytest.approx(returns.mean())
    forward = fit_regressor(returns[:, None] * 2 + 1, returns, RegressionConfig(alpha=0.0, monotone=True))
    assert forward.coef[0] == pytest.approx(0.5) and forward.intercept == pytest.approx(-0.5)
    with pytest.raises(ValueError, match=r"monotone fit takes one column \(\[P, 1\]\), got shape \(10, 2\)"):
        fit_regressor(actions, returns, RegressionConfig(monotone=True))


def test_an_estimate_order_keeps_its_order_with_a_flat_line_few_policies_and_no_psi():
    from pi2vec_core.setting import answer_setting, snapshot_of
    from pi2vec_core.study import ACTION_MSE_FIT, ACTION_MSE_ORDER

    # returns that rise with the error on the measured ones: the line's slope is clipped to 0, one return
    # for all, and the new policies still come in the estimate's order (lowest error first), not by index
    fitted = {ACTION_MSE_ORDER: -np.log([1.0, 2.0, 3.0, 4.0])[:, None]}
    new = {ACTION_MSE_ORDER: -np.log([5.0, 0.5, 2.5])[:, None]}
    chosen, ranked = rank_with_intervals(np.array([1.0, 2.0, 3.0, 4.0]), np.ones(4, int), None, fitted, new,
                                         (ACTION_MSE_ORDER,), StudyConfig(answer="best-with-estimates"))
    assert chosen == ACTION_MSE_ORDER and [r.index for r in ranked] == [1, 2, 0]
    assert len({r.predicted_return for r in ranked}) == 1
    # without a Ψ the pool keeps Actions beside the estimate, as best-joined falls back to it
    pool = answer_pool({ACTIONS: np.zeros((4, 2)), ACTION_MSE_FIT: np.zeros((4, 1))}, {}, (), "best-with-estimates")[2]
    assert pool == (ACTIONS, ACTION_MSE_ORDER)
    # 2 measured policies in 2 folds: each outer fold trains on one, which the estimate's line predicts
    error, returns, psi, actions = heavy_tailed_team()
    counts = np.array([1, 1] + [0] * 10)
    ids = [f"p{i:02d}" for i in range(12)]
    snapshot = snapshot_of("task", ids, ids, counts, np.where(counts > 0, returns, 0.0), None, actions,
                           {PsiLabel("random", "phi"): psi}, "best-with-estimates", action_error=error)
    answer = answer_setting(snapshot, StudyConfig(folds=2, repeats=1, answer="best-with-estimates"))
    assert len(answer.ranked) == 10
    assert np.isfinite(answer.results[answer_row("best-with-estimates", "gp")].predictions).all()


def test_where_the_time_weighted_error_exists_the_answer_ranks_by_its_order_and_both_errors_get_rows():
    from pi2vec_core.setting import answer_setting, snapshot_of
    from pi2vec_core.study import (ACTION_MSE, ACTION_MSE_FIT, ANCHORED, WEIGHTED_ACTION_MSE, WEIGHTED_ACTION_MSE_COLUMN,
                                   WEIGHTED_ACTION_MSE_ORDER)

    error, returns, psi, actions = heavy_tailed_team()
    weighted = error * np.exp(np.random.default_rng(0).normal(scale=0.1, size=12))
    counts = np.array([1] * 8 + [0] * 4)
    ids = [f"p{i:02d}" for i in range(12)]
    snapshot = snapshot_of("task", ids, ids, counts, np.where(counts > 0, returns, 0.0), None, actions,
                           {PsiLabel("random", "phi"): psi}, "best-with-estimates", action_error=error,
                           weighted_action_error=weighted)
    assert snapshot.candidates == ("π2vec random" + JOINED, WEIGHTED_ACTION_MSE_ORDER)  # in place of the plain order
    np.testing.assert_allclose(snapshot.representations[WEIGHTED_ACTION_MSE_ORDER], -np.log(weighted)[:, None])
    np.testing.assert_array_equal(snapshot.estimates[WEIGHTED_ACTION_MSE], -weighted)
    answer = answer_setting(snapshot, StudyConfig(folds=3, repeats=3, answer="best-with-estimates"))
    assert answer.chosen == WEIGHTED_ACTION_MSE_ORDER and [r.predictor for r in answer.ranked] == ["estimate"] * 4
    assert {ACTION_MSE, WEIGHTED_ACTION_MSE, ACTION_MSE_FIT} <= set(answer.results)
    assert WEIGHTED_ACTION_MSE_COLUMN not in answer.results and WEIGHTED_ACTION_MSE_ORDER not in answer.results
    # the rule that averages with the action error averages with the weighted one
    averaged = snapshot_of("task", ids, ids, counts, np.where(counts > 0, returns, 0.0), None, actions,
                           {PsiLabel("random", "phi"): psi}, "best-averaged-with-action-mse", action_error=error,
                           weighted_action_error=weighted)
    np.testing.assert_allclose(averaged.representations["π2vec random" + ANCHORED][:, -1], -np.log(weighted))
    # new policies without the weighted error (through the API): the plain order ranks them, not a KeyError
    fitted = {ACTIONS: actions[:8], ACTION_MSE_FIT: np.log(error[:8])[:, None],
              WEIGHTED_ACTION_MSE_COLUMN: np.log(weighted[:8])[:, None]}
    _, new_rows, pool = answer_pool(fitted, {ACTIONS: actions[8:], ACTION_MSE_FIT: np.log(error[8:])[:, None]}, (),
                                    "best-with-estimates")
    assert pool == (ACTIONS, ACTION_MSE_ORDER) and ACTION_MSE_ORDER in new_rows
