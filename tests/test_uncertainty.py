"""GP intervals over representations: closed forms, calibration on GP draws, the reader's checks."""

import numpy as np
import pytest
from scipy import stats
from sklearn.gaussian_process.kernels import ConstantKernel, Matern

from pi2vec_core.uncertainty import (
    Evidence,
    GPConfig,
    calibration,
    interval,
    nearest_policies,
    ope_prior_mean,
    pooled_episode_variance,
    posterior,
    range_warning,
)


def test_independent_kernel_is_the_conjugate_gaussian_shrinkage():
    # Prior value ~ N(m_i, c s²) per policy, measured mean ~ N(value, σ²/n_i): the posterior
    # mean is m + c s² / (c s² + σ²/n) (ȳ − m) and its variance c s² σ²/n / (c s² + σ²/n).
    means = np.array([10.0, 4.0, 7.0, 0.0])
    counts = np.array([1, 4, 2, 0])
    prior = np.array([6.0, 6.0, 5.0, 3.0])
    sigma2, c = 9.0, 0.5
    kernel = ConstantKernel(c, "fixed") * Matern(1e-3, "fixed", nu=2.5)
    post = posterior(np.zeros((4, 1)), Evidence(counts, means, sigma2), prior, GPConfig(kernel="independent"), kernel)
    s2 = np.var(means[:3] - prior[:3])
    prior_var = c * s2
    noise = sigma2 / counts[:3]
    expected_mean = prior[:3] + prior_var / (prior_var + noise) * (means[:3] - prior[:3])
    expected_var = prior_var * noise / (prior_var + noise)
    np.testing.assert_allclose(post.mean[:3], expected_mean, rtol=1e-6)
    np.testing.assert_allclose(post.std[:3] ** 2, expected_var, rtol=1e-5)
    # the unmeasured policy keeps its prior
    assert post.mean[3] == pytest.approx(3.0)
    assert post.std[3] ** 2 == pytest.approx(prior_var, rel=1e-6)


def test_more_episodes_shrink_the_interval_of_a_policy():
    features = np.random.default_rng(0).normal(size=(6, 3))
    means = np.array([1.0, 2.0, 3.0, 2.5, 1.5, 0.0])
    few = posterior(features, Evidence(np.array([1, 1, 1, 1, 1, 0]), means, 1.0))
    many = posterior(features, Evidence(np.array([1, 1, 50, 1, 1, 0]), means, 1.0), kernel=few.kernel)
    assert many.std[2] < few.std[2]


def test_pooled_episode_variance_known_answer():
    assert pooled_episode_variance([np.array([1.0, 3.0]), np.array([10.0, 10.0, 13.0])]) == pytest.approx(
        (2.0 + 6.0) / 3)
    assert pooled_episode_variance([np.array([1.0]), np.array([3.0])]) == pytest.approx(2.0)  # one each: all together
    assert pooled_episode_variance([np.array([5.0])]) is None


def test_ope_prior_recovers_an_affine_map_and_only_breaks_ties_before_three_measurements():
    ope = np.array([0.1, 0.5, 0.2, 0.9, 0.4])
    true = 3.0 * ope + 2.0
    evidence = Evidence(np.array([2, 2, 2, 0, 0]), np.where(np.arange(5) < 3, true, 0.0), 1.0)
    np.testing.assert_allclose(ope_prior_mean(ope, evidence), true, atol=1e-9)
    sparse = ope_prior_mean(ope, Evidence(np.array([1, 0, 0, 0, 0]), true * (np.arange(5) < 1), 1.0))
    assert np.ptp(sparse) < 1e-5 and np.argmax(sparse) == 3
    assert sparse.mean() == pytest.approx(true[0])


def test_intervals_are_calibrated_on_data_drawn_from_the_model():
    # 30 policy sets whose values are draws of a Matérn GP over 2-D features plus measurement
    # noise: the held-out 90% intervals must cover close to 90% of measured returns.
    rng = np.random.default_rng(1)
    kernel = ConstantKernel(1.0) * Matern(0.5, nu=2.5)
    covered, total = 0, 0
    for _ in range(30):
        features = rng.uniform(-1, 1, size=(24, 2))
        scaled = (features - features.mean(0)) / features.std(0) / np.sqrt(2)
        values = rng.multivariate_normal(np.zeros(24), kernel(scaled) + 1e-9 * np.eye(24))
        counts = rng.integers(1, 6, size=24)
        measured = values + rng.normal(size=24) * np.sqrt(0.05 / counts)
        result = calibration(features, Evidence(counts, measured, 0.05), folds=3, repeats=1, seed=0)
        covered += result.coverage * 24
        total += 24
    assert 0.8 <= covered / total <= 0.97


def test_calibration_fails_for_too_few_policies():
    with pytest.raises(ValueError, match="calibration needs at least 3"):
        calibration(np.zeros((2, 1)), Evidence(np.array([1, 1]), np.array([0.0, 1.0])), folds=2)


def test_interval_is_the_gaussian_quantile():
    low, high = interval(np.array([10.0]), np.array([2.0]), 0.9)
    assert high[0] - 10.0 == pytest.approx(2.0 * stats.norm.ppf(0.95))
    assert 10.0 - low[0] == pytest.approx(high[0] - 10.0)


def test_nearest_policies_in_standardised_space():
    reference = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 1.0]])
    # the second column has a tenth of the first's spread: standardised, a step of 1 in it is far
    order, distances = nearest_policies(np.array([[5.0, 0.0], [0.0, 0.9]]), reference, k=2)
    assert order[1].tolist() == [2, 0]
    assert order[0][0] in (0, 1) and distances[0][0] == pytest.approx(distances[0][1])
    assert np.all(np.diff(distances, axis=1) >= 0)


def test_range_warning_names_the_extrapolation():
    measured = np.array([0.0, 100.0, 40.0])
    assert range_warning(110.0, measured) is None
    message = range_warning(-694.0, measured)
    assert "below the lowest measured return" in message and "-694.0" in message
    assert "above the highest" in range_warning(200.0, measured)


def test_bad_inputs_name_what_is_wrong():
    with pytest.raises(ValueError, match="GPConfig.kernel"):
        GPConfig(kernel="rbf")
    with pytest.raises(ValueError, match="GPConfig.level"):
        GPConfig(level=90)
    with pytest.raises(ValueError, match="evidence has"):
        posterior(np.zeros((3, 2)), Evidence(np.array([1, 1]), np.array([1.0, 2.0])))
    with pytest.raises(ValueError, match="features holds 1 NaN"):
        posterior(np.array([[np.nan], [1.0]]), Evidence(np.array([1, 1]), np.array([1.0, 2.0])))
