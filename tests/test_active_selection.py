"""Acquisition rules, batches that spread out, and the simulated selection loop."""

import dataclasses

import numpy as np
import pytest
from scipy import stats
from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel

from pi2vec_core.active_selection import (
    SelectionMethod,
    acquisition,
    best_guess,
    recommend_batch,
    simple_regret,
    simulate_selection,
)
from pi2vec_core.uncertainty import Evidence, Posterior


def test_ucb_and_ei_known_answers():
    post = Posterior(np.array([1.0, 0.0, 1.0]), np.array([0.5, 1.0, 0.0]), 0.0, None)
    np.testing.assert_allclose(acquisition(post, "ucb", beta=2.0), [2.0, 2.0, 1.0])
    ei = acquisition(post, "ei")
    assert ei[0] == pytest.approx(0.5 * stats.norm.pdf(0.0))  # at the best mean: σ φ(0)
    assert ei[1] == pytest.approx(-1.0 * stats.norm.cdf(-1.0) + stats.norm.pdf(-1.0))
    assert ei[2] == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(ValueError, match="choose one of"):
        acquisition(post, "thompson")


def test_best_guess_prefers_a_measured_policy_on_ties():
    post = Posterior(np.array([5.0, 5.0, 1.0]), np.ones(3), 0.0, None)
    assert best_guess(post, np.array([0, 3, 1])) == 1


def test_a_batch_spreads_over_two_clusters_instead_of_repeating_one():
    # two tight clusters of unmeasured policies, far apart, both uncertain: a batch of two
    # must visit both (the hallucinated episode shrinks the std of the first cluster)
    features = np.array([[0.0], [0.01], [10.0], [10.01], [5.0]])
    evidence = Evidence(np.array([0, 0, 0, 0, 3]), np.array([0.0, 0.0, 0.0, 0.0, 1.0]), 1.0)
    kernel = ConstantKernel(1.0, "fixed") * Matern(0.3, "fixed", nu=2.5) + WhiteKernel(1e-4, "fixed")
    picks, _ = recommend_batch(features, evidence, budget=2, kernel=kernel)  # fixed: the batch logic alone
    clusters = {0 if p < 2 else 1 if p < 4 else 2 for p in picks}
    assert clusters == {0, 1}


def test_simple_regret_is_normalised():
    assert simple_regret(np.array([0.0, 5.0, 10.0]), 1) == pytest.approx(0.5)


def _toy_problem(seed=0, policies=30):
    rng = np.random.default_rng(seed)
    features = rng.uniform(-1, 1, size=(policies, 2))
    values = np.sin(2 * features[:, 0]) + features[:, 1]
    samples = [v + rng.normal(scale=0.3, size=200) for v in values]
    return features, samples, values


def test_a_kernel_that_knows_the_structure_finds_the_best_policy_sooner():
    features, samples, _ = _toy_problem()
    budget, seeds = 12, range(6)
    curves = {
        strategy: np.mean([simulate_selection(samples, SelectionMethod(strategy), budget, s, features)
                           for s in seeds], axis=0)
        for strategy in ("random", "independent", "gp")
    }
    # 30 policies and 12 evaluations: without a kernel at most 12 are ever seen
    assert curves["gp"][-1] < curves["random"][-1]
    assert curves["gp"][-1] < curves["independent"][-1]
    assert curves["gp"][-1] < 0.15


def test_an_informative_ope_prior_helps_the_first_pick():
    features, samples, values = _toy_problem(1)
    ope = values + np.random.default_rng(2).normal(scale=0.05, size=len(values))
    first = [simulate_selection(samples, SelectionMethod("independent", ope_prior=True), 1, s, features, ope)[0]
             for s in range(3)]
    blind = [simulate_selection(samples, SelectionMethod("independent"), 1, s, features)[0] for s in range(3)]
    assert np.mean(first) < 0.1 < np.mean(blind)


def test_simulation_bad_inputs():
    _, samples, _ = _toy_problem()
    with pytest.raises(ValueError, match="needs features"):
        simulate_selection(samples, SelectionMethod("gp"), 3, 0)
    with pytest.raises(ValueError, match="needs the OPE"):
        simulate_selection(samples, SelectionMethod("independent", ope_prior=True), 3, 0)
    with pytest.raises(ValueError, match="strategy="):
        SelectionMethod("bandit")
    with pytest.raises(ValueError, match="same value"):
        simulate_selection([np.ones(3), np.ones(3)], SelectionMethod("random"), 2, 0)


def test_next_evaluations_list_each_policy_once_with_its_episodes():
    from pi2vec_core.ranking import SelectionConfig, next_evaluations

    features, samples, values = _toy_problem(3, policies=8)
    counts = np.full(8, 5)
    means = np.array([s[:5].mean() for s in samples])
    picks = next_evaluations(features, counts, means, 0.09, SelectionConfig(budget=6))
    assert sum(p.episodes for p in picks) == 6
    assert len({p.index for p in picks}) == len(picks)
    with pytest.raises(ValueError, match="needs FQE estimates"):
        next_evaluations(features, counts, means, 0.09, SelectionConfig(prior="fqe"))
    with pytest.raises(ValueError, match="selection.budget"):
        SelectionConfig(budget=0)


def _flat_setting(rule: str, budget: int):
    """10 policies, 4 measured with returns the GP cannot tell apart: the case where UCB used to
    re-measure a measured policy first."""
    from pi2vec_core.ranking import SelectionConfig
    from pi2vec_core.setting import snapshot_of
    from pi2vec_core.study import StudyConfig
    from tasks.ranking import SettingState

    rng = np.random.default_rng(0)
    features = rng.normal(size=(10, 6))
    counts = np.array([1, 1, 1, 1, 0, 0, 0, 0, 0, 0])
    means = np.where(counts > 0, [2390.0, 2370.0, 2380.0, 2385.0, 0, 0, 0, 0, 0, 0], 0.0)
    ids = [f"p{i}" for i in range(10)]
    return SettingState("run", snapshot_of("task", ids, ids, counts, means, None, features, {}, "best-joined"),
                        StudyConfig(folds=2), SelectionConfig(budget=budget, rule=rule))


def test_next_follows_the_ranking_first_and_spends_extra_episodes_by_ucb():
    from tasks.ranking import current_ranking, current_recommendation

    state = _flat_setting("ranking", budget=3)
    ranked = [r["policy_id"] for r in current_ranking(state)]
    picks = current_recommendation(state)
    assert [p["policy_id"] for p in picks] == ranked[:3]  # `next` never contradicts `rank`
    assert all(p["measured_episodes"] == 0 and p["rule"] == "ranking" for p in picks)
    spill = current_recommendation(state, dataclasses.replace(state.selection, budget=8))
    assert [p["policy_id"] for p in spill][:6] == ranked  # every unmeasured policy first, in rank order
    assert sum(p["episodes"] for p in spill) == 8  # and the 2 episodes left go by UCB


def test_next_with_fewer_than_two_measured_falls_back_to_ucb():
    from tasks.ranking import current_recommendation

    state = _flat_setting("ranking", budget=2)
    one = dataclasses.replace(state, snapshot=dataclasses.replace(state.snapshot, counts=np.array([1] + [0] * 9)))
    # nothing can be ranked yet
    picks = current_recommendation(one)
    by_ucb = current_recommendation(one, dataclasses.replace(one.selection, rule="ucb"))
    assert [p["policy_id"] for p in picks] == [p["policy_id"] for p in by_ucb]
    assert sum(p["episodes"] for p in picks) == 2
