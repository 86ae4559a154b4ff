"""Metrics checkable by hand, cross-validation, BEST-φ, the fully-offline predictor."""

import numpy as np
import pytest

from pi2vec_core.evaluation import (
    RegressionConfig,
    average_ranks,
    best_phi_cross_validate,
    cross_validate,
    cv_splits,
    fit_regressor,
    inner_scores,
    fit_reward_weights,
    mmrv,
    nmae,
    offline_values,
    pearson,
    predict_returns,
    regret_at_1,
    score_predictions,
    spearman,
    summarise,
)


def test_nmae_by_hand():
    values = np.array([0.0, 5.0, 10.0])
    assert nmae(values, np.array([1.0, 5.0, 7.0]), value_range=10.0) == pytest.approx((1 + 0 + 3) / 3 / 10)


def test_regret_at_1_by_hand():
    values = np.array([1.0, 4.0, 10.0, 6.0])
    assert regret_at_1(values, np.array([0.0, 0.0, 9.0, 1.0]), 9.0) == 0.0  # picked the best
    assert regret_at_1(values, np.array([0.0, 5.0, 1.0, 2.0]), 9.0) == pytest.approx((10 - 4) / 9)


def test_regret_at_1_ties_average_over_the_tied_picks():
    values = np.array([1.0, 4.0, 10.0])
    # predictions tie between policies 0 and 2: expected pick value (1 + 10) / 2
    assert regret_at_1(values, np.array([3.0, 1.0, 3.0]), 9.0) == pytest.approx((10 - 5.5) / 9)
    # constant predictions: every policy equally likely
    assert regret_at_1(values, np.full(3, 2.0), 9.0) == pytest.approx((10 - 5.0) / 9)


def test_spearman_by_hand_with_ties_constants_and_single_fold():
    assert spearman(np.array([1.0, 2.0, 3.0]), np.array([10.0, 20.0, 30.0])) == pytest.approx(1.0)
    assert spearman(np.array([1.0, 2.0, 3.0]), np.array([3.0, 2.0, 1.0])) == pytest.approx(-1.0)
    # ranks of predictions with a tie: [1.5, 1.5, 3] against [1, 2, 3] -> ρ = 0.866
    assert spearman(np.array([1.0, 2.0, 3.0]), np.array([5.0, 5.0, 9.0])) == pytest.approx(np.sqrt(3) / 2)
    assert spearman(np.array([1.0, 2.0, 3.0]), np.full(3, 4.0)) == 0.0
    assert np.isnan(spearman(np.array([1.0]), np.array([2.0])))


def test_average_ranks_and_spearman_equal_scipys():
    from scipy import stats

    rng = np.random.default_rng(0)
    for size in (2, 3, 5, 31, 32, 33, 80):  # both sides of SMALL_RANKS
        x = rng.integers(0, 4, size=size).astype(float)  # many ties
        y = rng.normal(size=size)
        np.testing.assert_array_equal(average_ranks(x), stats.rankdata(x))
        if np.ptp(x) > 0:
            assert spearman(x, y) == pytest.approx(stats.spearmanr(x, y).statistic, abs=1e-12)


@pytest.mark.parametrize("width, regression", [
    (3, RegressionConfig()),                            # primal ridge
    (40, RegressionConfig(alpha=10.0)),                 # dual ridge: more dimensions than policies
    (3, RegressionConfig(standardize=True)),
    (1, RegressionConfig(alpha=0.0, monotone=True)),    # an estimate's order (MONOTONE_LINE)
    (2, RegressionConfig(alpha=0.0)),                   # least squares
])
def test_inner_scores_are_the_cross_validation_summary_means_of_the_selection_criteria(width, regression):
    rng = np.random.default_rng(5)
    values = np.r_[rng.normal(size=9), 0.0, 0.0]  # a tie: regret@1 averages over the tied top
    representation = rng.normal(size=(11, width))
    representation[-1] = representation[-2]
    if width == 1:
        representation[:, 0] *= -1  # a slope clipped at 0 on some folds
    for folds, repeats in ((3, 4), (11, 1)):  # leave-one-out: Spearman is NaN on every fold
        summary = cross_validate(representation, values, folds, repeats, 2, regression).summary
        scores = inner_scores(representation, values, cv_splits(11, folds, repeats, 2), regression)
        for name in ("nmae", "regret_at_1", "spearman"):
            assert scores[name] == pytest.approx(summary[name].mean, abs=1e-12, nan_ok=True), name


@pytest.mark.parametrize("regression", [RegressionConfig(), RegressionConfig(alpha=0.0, monotone=True)])
@pytest.mark.parametrize("informative", [True, False])  # False: a constant column, every prediction tied
def test_pooled_inner_score_scores_each_partitions_held_out_predictions_of_every_policy_together(regression,
                                                                                                 informative):
    rng = np.random.default_rng(9)
    values = np.r_[rng.normal(size=9), 2.5, 2.5]  # a tie at the top; 11 policies: folds of 4, 4 and 3
    representation = (values[:, None] + rng.normal(scale=1.0, size=(11, 1)) if informative else np.ones((11, 1)))
    folds, repeats = 3, 4
    splits = cv_splits(11, folds, repeats, 1)
    scores = inner_scores(representation, values, splits, regression, partition_size=folds)
    per_partition = []
    for r in range(repeats):  # by hand: one fit per fold, its held-out predictions put back in place
        pooled = np.empty(11)
        for train, test in splits[r * folds:(r + 1) * folds]:
            pooled[test] = fit_regressor(representation[train], values[train], regression).predict(representation[test])
        picked = values[pooled == pooled.max()].mean()
        per_partition.append(spearman(values, pooled) - (values.max() - picked) / np.ptp(values))
    assert scores["pooled"] == pytest.approx(np.mean(per_partition), abs=1e-12)
    assert scores["pooled_se"] == pytest.approx(np.std(per_partition, ddof=1) / np.sqrt(repeats), abs=1e-12)
    assert "pooled" not in inner_scores(representation, values, splits, regression)  # only when asked
    with pytest.raises(ValueError, match="not whole partitions of 5 folds"):
        inner_scores(representation, values, splits, regression, partition_size=5)


def test_pearson_by_hand_with_constants_and_single_fold():
    values = np.array([1.0, 2.0, 3.0])
    assert pearson(values, 2 * values + 7) == pytest.approx(1.0)
    # V̂ = [1, 1, 4]: centred [-1, -1, 2] against [-1, 0, 1] -> 3 / (√6 · √2)
    assert pearson(values, np.array([1.0, 1.0, 4.0])) == pytest.approx(3 / np.sqrt(12))
    assert pearson(values, np.full(3, 4.0)) == 0.0
    assert np.isnan(pearson(np.array([1.0]), np.array([2.0])))


def test_mmrv_by_hand_weights_each_violation_by_its_return_gap():
    values = np.array([0.0, 1.0, 10.0])
    assert mmrv(values, values * 3, 10.0) == 0.0  # the same order: no violation
    # 1 and 2 swapped: each of them sees a violation of 9; policy 0 none -> (0 + 9 + 9) / 3 / 10
    assert mmrv(values, np.array([0.0, 5.0, 4.0]), 10.0) == pytest.approx(0.6)
    # 0 and 1 swapped: the cheap violation (gap 1) -> (1 + 1 + 0) / 3 / 10
    assert mmrv(values, np.array([5.0, 4.0, 9.0]), 10.0) == pytest.approx(2 / 30)
    # a tie between policies of different value is a violation, seen from the better one (SimplerEnv's form)
    assert mmrv(values, np.array([1.0, 1.0, 2.0]), 10.0) == pytest.approx(1 / 30)
    assert np.isnan(mmrv(np.array([1.0]), np.array([2.0]), 1.0))


def test_every_metric_has_a_row_cell_in_the_cross_validation():
    values = np.arange(9, dtype=float)
    result = cross_validate(values[:, None], values, folds=3)
    assert set(result.summary) == {"nmae", "spearman", "regret_at_1", "pearson", "mmrv"}
    assert result.summary["pearson"].mean == pytest.approx(1.0) and result.summary["mmrv"].mean == 0.0


def test_summary_interval_and_nan_folds():
    summary = summarise(np.array([0.2, 0.4, np.nan, 0.6]))
    assert summary.folds == 3 and summary.mean == pytest.approx(0.4)
    # t(0.975, 2) = 4.303, sd 0.2, n 3
    assert summary.half_width == pytest.approx(4.3027 * 0.2 / np.sqrt(3), rel=1e-3)


def test_cross_validate_recovers_a_linear_relationship():
    rng = np.random.default_rng(0)
    reps = rng.normal(size=(30, 4))
    values = reps @ np.array([1.0, -2.0, 0.5, 0.0]) + 3.0
    result = cross_validate(reps, values, folds=3, repeats=2, seed=0, regression=RegressionConfig(alpha=0.0))
    assert result.per_fold["nmae"].shape == (6,)
    assert result.summary["nmae"].mean < 1e-6
    assert result.summary["spearman"].mean == pytest.approx(1.0)
    assert result.summary["regret_at_1"].mean == pytest.approx(0.0)
    assert result.predictions.shape == (2, 30) and np.isfinite(result.predictions).all()


def test_cross_validate_uninformative_representation_scores_poorly():
    rng = np.random.default_rng(1)
    values = rng.normal(size=30)
    noise = rng.normal(size=(30, 3))
    result = cross_validate(noise, values, folds=3, repeats=5, seed=0)
    assert abs(result.summary["spearman"].mean) < 0.4
    assert result.summary["nmae"].mean > 0.1


def test_cv_folds_are_a_partition_and_seeded():
    splits = cv_splits(10, folds=3, repeats=2, seed=4)
    assert len(splits) == 6
    for repeat in range(2):
        tests = np.concatenate([test for _, test in splits[repeat * 3 : repeat * 3 + 3]])
        assert sorted(tests) == list(range(10))
    again = cv_splits(10, folds=3, repeats=2, seed=4)
    assert all((a[1] == b[1]).all() for a, b in zip(splits, again))


def test_fold_of_one_policy_gives_nan_spearman_but_defined_regret():
    values = np.array([0.0, 1.0, 2.0, 3.0])
    result = score_predictions(values * 2, values, folds=4)
    assert np.isnan(result.per_fold["spearman"]).all()
    assert result.summary["spearman"].folds == 0
    assert (result.per_fold["regret_at_1"] == 0).all()


def test_score_predictions_uses_the_same_folds_as_cross_validate():
    rng = np.random.default_rng(2)
    reps, values = rng.normal(size=(12, 2)), rng.normal(size=12)
    fitted = cross_validate(reps, values, folds=3, repeats=3, seed=7)
    rescored = score_predictions(fitted.predictions[0], values, folds=3, repeats=1, seed=7)
    np.testing.assert_allclose(rescored.per_fold["nmae"], fitted.per_fold["nmae"][:3])


def test_best_phi_picks_the_informative_representation_from_training_folds():
    rng = np.random.default_rng(3)
    values = rng.normal(size=24)
    candidates = {
        "informative": np.stack([values, rng.normal(size=24)], axis=1),
        "noise": rng.normal(size=(24, 2)),
    }
    result = best_phi_cross_validate(candidates, values, folds=3, repeats=2, seed=0)
    assert result.chosen == ("informative",) * 6
    direct = cross_validate(candidates["informative"], values, folds=3, repeats=2, seed=0)
    np.testing.assert_allclose(result.per_fold["nmae"], direct.per_fold["nmae"])


@pytest.mark.parametrize("shape", [(12, 3), (8, 40)])  # the primal and the dual system
@pytest.mark.parametrize("alpha", [0.0, 1e-3, 1.0, 100.0])
@pytest.mark.parametrize("standardize", [False, True])
def test_fit_regressor_is_scikit_learns_ridge_and_least_squares(shape, alpha, standardize):
    from sklearn.linear_model import LinearRegression, Ridge
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    rng = np.random.default_rng(int(alpha * 10) + shape[1])
    x = rng.normal(3.0, 5.0, size=shape)
    x[:, 1] = 7.0  # a constant column: StandardScaler leaves it unscaled
    y = x[:, 0] * 2.0 - x[:, 2] + rng.normal(size=shape[0])
    new = rng.normal(3.0, 5.0, size=(5, shape[1]))
    reference = Ridge(alpha=alpha) if alpha > 0 else LinearRegression()
    reference = make_pipeline(StandardScaler(), reference) if standardize else reference
    expected = reference.fit(x, y).predict(new)
    got = fit_regressor(x, y, RegressionConfig(alpha=alpha, standardize=standardize)).predict(new)
    np.testing.assert_allclose(got, expected, rtol=1e-7, atol=1e-7 * np.abs(expected).max())


def test_predict_returns_ranks_new_policies():
    reps = np.arange(10, dtype=float)[:, None]
    predicted = predict_returns(reps, 2 * reps[:, 0] + 1, np.array([[20.0], [-1.0]]), RegressionConfig(alpha=0.0))
    np.testing.assert_allclose(predicted, [41.0, -1.0])


def test_fully_offline_predictor_known_answer():
    # rewards exactly linear in the cumulants: w and b are recovered, V̂ = <Ψ, w> + b/(1-γ)
    rng = np.random.default_rng(4)
    cumulants = rng.normal(size=(200, 3))
    rewards = cumulants @ np.array([0.5, -1.0, 2.0]) + 0.1
    weights, intercept = fit_reward_weights(cumulants, rewards, alpha=1e-9)
    np.testing.assert_allclose(weights, [0.5, -1.0, 2.0], atol=1e-6)
    assert intercept == pytest.approx(0.1, abs=1e-6)
    psi = np.array([[10.0, 0.0, 0.0], [0.0, 0.0, 5.0]])
    np.testing.assert_allclose(offline_values(psi, weights, intercept, gamma=0.9), [5.0 + 1.0, 10.0 + 1.0], atol=1e-5)


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: cross_validate(np.zeros((2, 3)), np.array([0.0, 1.0]), folds=3), "2 policies cannot be split into 3 folds"),
        (lambda: cross_validate(np.zeros((4, 3)), np.zeros(5)), "one value per policy"),
        (lambda: cross_validate(np.zeros(4), np.zeros(4)), "representations must be a 2-D array"),
        (lambda: cross_validate(np.full((4, 1), np.nan), np.arange(4.0)), "representations holds 4 NaN"),
        (lambda: cross_validate(np.zeros((4, 1)), np.ones(4), folds=2), "same value"),
        (lambda: cross_validate(np.zeros((0, 1)), np.zeros(0)), "0 policies given"),
        (lambda: cross_validate(np.zeros((4, 1)), np.arange(4.0), folds=1), "at least 2 folds"),
        (lambda: best_phi_cross_validate({}, np.arange(4.0)), "BEST-φ needs at least one candidate"),
        (lambda: best_phi_cross_validate({"x": np.zeros((3, 1))}, np.arange(4.0)), "representation 'x'"),
        (lambda: predict_returns(np.zeros((4, 2)), np.arange(4.0), np.zeros((1, 3))), "same representation"),
        (lambda: RegressionConfig(alpha=-1), "alpha"),
        (lambda: offline_values(np.zeros((2, 3)), np.zeros(2), 0.0, 0.9), "fit both on the same"),
    ],
)
def test_bad_inputs_raise_value_errors_that_say_what_to_fix(call, message):
    with pytest.raises(ValueError, match=message):
        call()
