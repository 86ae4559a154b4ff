"""GP intervals over representations: closed forms, calibration on GP draws, the reader's checks."""

import numpy as np
import pytest
from scipy import stats
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel

from pi2vec_core.uncertainty import (
    CALIBRATION_BOUNDS,
    CALIBRATION_PSEUDO_POLICIES,
    Evidence,
    GPConfig,
    calibration,
    leave_one_out,
    interval,
    nearest_policies,
    ope_prior_mean,
    pooled_episode_variance,
    posterior,
    range_warning,
    standardise,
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


def test_ope_prior_is_shrunk_towards_a_perfect_ranking_until_measurements_say_otherwise():
    ope = np.linspace(0.0, 1.0, 40)
    z = (ope - ope.mean()) / ope.std()
    # nothing measured: only the OPE's order
    blind = ope_prior_mean(ope, Evidence(np.zeros(40, dtype=int), np.zeros(40), None))
    assert np.ptp(blind) < 1e-5 and np.argmax(blind) == 39
    # one policy measured: the map passes through it with the slope of one episode's std
    one = ope_prior_mean(ope, Evidence((np.arange(40) == 5).astype(int), np.where(np.arange(40) == 5, 7.0, 0.0), 4.0))
    assert one[5] == pytest.approx(7.0)
    np.testing.assert_allclose(np.diff(one), 2.0 * np.diff(z))
    # many measured, returns affine in the OPE with a negative slope: the data win
    true = -3.0 * z + 2.0
    many = ope_prior_mean(ope, Evidence(np.full(40, 2), true, 1.0))
    slope = np.polyfit(z, many, 1)[0]
    assert -3.0 < slope < -2.4
    assert many.mean() == pytest.approx(2.0)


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


def test_leave_one_out_residuals_equal_refitting_without_each_policy():
    # fixed hyperparameters: the closed form must equal n refits, each predicting its held-out policy
    rng = np.random.default_rng(3)
    x, y = rng.normal(size=(9, 2)), rng.normal(size=9)
    noise = rng.uniform(0.05, 0.5, size=9)
    kernel = ConstantKernel(1.3, "fixed") * Matern(0.8, "fixed", nu=2.5) + WhiteKernel(0.2, "fixed")
    model = GaussianProcessRegressor(kernel, alpha=noise, optimizer=None).fit(x, y)
    residuals, z = leave_one_out(model)
    for i in range(9):
        keep = np.arange(9) != i
        refit = GaussianProcessRegressor(kernel, alpha=noise[keep], optimizer=None).fit(x[keep], y[keep])
        mean, std = refit.predict(x[i:i + 1], return_std=True)  # std includes the white noise
        assert residuals[i] == pytest.approx(y[i] - mean[0], rel=1e-6)
        assert z[i] == pytest.approx((y[i] - mean[0]) / np.sqrt(std[0] ** 2 + noise[i]), rel=1e-6)


def test_noise_fraction_is_the_noise_share_of_a_fixed_kernels_variance():
    rng = np.random.default_rng(0)
    features, means = rng.normal(size=(8, 2)), rng.normal(size=8)
    kernel = ConstantKernel(2.0, "fixed") * Matern(1.0, "fixed", nu=2.5) + WhiteKernel(6.0, "fixed")
    post = posterior(features, Evidence(np.ones(8, int), means), kernel=kernel)
    assert post.noise_fraction == pytest.approx(6.0 / 8.0)
    assert not post.signal_dominates
    # known measurement noise counts as noise, in the units the returns are scaled to (their std)
    counts = np.array([1, 2, 4, 1, 1, 2, 1, 4])
    quiet = ConstantKernel(2.0, "fixed") * Matern(1.0, "fixed", nu=2.5) + WhiteKernel(1e-6, "fixed")
    post = posterior(features, Evidence(counts, means, 0.5), kernel=quiet)
    measurement = np.mean(0.5 / counts) / means.std() ** 2
    assert post.noise_fraction == pytest.approx((1e-6 + measurement) / (2.0 + 1e-6 + measurement), rel=1e-6)
    assert post.signal_dominates


def test_calibration_rescales_the_variance_by_the_shrunk_leave_one_out_residuals():
    rng = np.random.default_rng(1)
    features, means = rng.normal(size=(10, 2)), rng.normal(size=10)
    # a kernel far too sure of itself: residuals of several stds, so the factor hits its bound
    sure = ConstantKernel(0.05, "fixed") * Matern(1e-3, "fixed", nu=2.5) + WhiteKernel(1e-3, "fixed")
    plain = posterior(features, Evidence(np.ones(10, int), means), kernel=sure)
    calibrated = posterior(features, Evidence(np.ones(10, int), means), config=GPConfig(calibrate=True), kernel=sure)
    assert plain.variance_scale == 1.0 and calibrated.variance_scale == CALIBRATION_BOUNDS[1]
    np.testing.assert_allclose(calibrated.std, 2.0 * plain.std)
    np.testing.assert_allclose(calibrated.mean, plain.mean)  # only the intervals move
    # a kernel of about the right size: the factor is (Σz² + ν) / (n + ν) from the closed form
    fair = ConstantKernel(1.0, "fixed") * Matern(1.0, "fixed", nu=2.5) + WhiteKernel(0.1, "fixed")
    post = posterior(features, Evidence(np.ones(10, int), means), config=GPConfig(calibrate=True), kernel=fair)
    scaled = (means - means.mean()) / means.std()
    model = GaussianProcessRegressor(fair, alpha=1e-8, optimizer=None).fit(standardise(features, features), scaled)
    z = leave_one_out(model)[1]
    expected = (np.sum(z**2) + CALIBRATION_PSEUDO_POLICIES) / (10 + CALIBRATION_PSEUDO_POLICIES)
    assert CALIBRATION_BOUNDS[0] < expected < CALIBRATION_BOUNDS[1]
    assert post.variance_scale == pytest.approx(expected, rel=1e-6)


def test_line_intervals_cover_at_their_level_on_a_noisy_line_and_widen_away_from_the_data():
    """Known answer: returns = 2x + 1 + N(0, 1) on 8 policies; over 2,000 draws the 90% prediction
    intervals of a new policy cover its return 90% of the time, wider far from the measured x."""
    from pi2vec_core.uncertainty import line_intervals

    rng = np.random.default_rng(0)
    inside, widths = [], []
    x = np.linspace(0.0, 1.0, 8)[:, None]
    new = np.array([[0.5], [3.0]])
    for _ in range(2_000):
        values = 2 * x[:, 0] + 1 + rng.normal(size=8)
        truth = 2 * new[:, 0] + 1 + rng.normal(size=2)
        _, low, high = line_intervals(x, values, new, 0.9)
        inside.append((low <= truth) & (truth <= high))
        widths.append(high - low)
    coverage = np.mean(inside, axis=0)
    assert np.all(np.abs(coverage - 0.9) < 0.025), coverage
    assert np.mean(widths, axis=0)[1] > 1.5 * np.mean(widths, axis=0)[0]


def test_line_intervals_of_a_clipped_slope_are_the_mean_with_t_on_n_minus_1_and_unbounded_below_two():
    from pi2vec_core.uncertainty import line_intervals

    values = np.array([4.0, 3.0, 2.0, 1.0])  # falls with the estimate: the slope is clipped to 0
    mean, low, high = line_intervals(np.arange(4.0)[:, None], values, np.array([[10.0]]), 0.9)
    half = stats.t.ppf(0.95, 3) * values.std(ddof=1) * np.sqrt(1 + 1 / 4)
    np.testing.assert_allclose([mean[0], low[0], high[0]], [2.5, 2.5 - half, 2.5 + half])
    _, low, high = line_intervals(np.array([[1.0]]), np.array([3.0]), np.array([[2.0]]), 0.9)
    assert low[0] == -np.inf and high[0] == np.inf
