"""Predicted returns with intervals: a Gaussian process over policy representations.

Model (per policy i with representation x_i, measured by n_i episodes of mean ȳ_i):

    ȳ_i = m_i + f(x_i) + ε_i,   f ~ GP(0, c · Matérn-5/2(‖x − x'‖ / ℓ)) [+ white noise τ²],
    ε_i ~ N(0, σ² / n_i)

x is standardised per dimension (on the measured policies) and scaled by 1/√D so one length
scale fits any width; m is a prior mean (0, or an affine map of an OPE estimate as in AOPS,
Konyushova et al. 2021); σ² is the pooled per-episode variance when episodes are known. c, ℓ
and τ² are fitted by maximum marginal likelihood (scikit-learn's GaussianProcessRegressor:
exact inference is cheap for the tens to hundreds of policies a team has, and scikit-learn is
already a dependency; GPyTorch would add torch-side code for no gain at this size).

The ``independent`` kernel shares nothing between policies (c on the diagonal only): the
"independent arms" baseline of AOPS, with the same priors and noise model.

Two checks keep the GP honest. Its mean is fit to rank only while the kernel's signal explains
most of the measured returns' variance (``GP_NOISE_LIMIT``): a fit that puts most of it in τ² and
the measurement noise is nearly flat, and a heavy-tailed return pushes it there. Its
leave-one-out residuals (closed form from the fitted kernel) let a caller compare it with another
predictor on the same policies (``study.gp_mean_ranks``). With
``GPConfig.calibrate`` the predictive variance is rescaled so that those residuals, standardised,
have unit variance, shrunk towards 1 by
``CALIBRATION_PSEUDO_POLICIES``: marginal likelihood alone left 90% intervals covering 100% of
held-out returns with one episode per policy and 83% with five.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from scipy import stats
from scipy.linalg import cho_solve
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import ConstantKernel, Kernel, Matern, WhiteKernel

from pi2vec_core.evaluation import MONOTONE_LINE, CVResult, RegressionConfig, collect_folds, cv_splits, fit_regressor
from pi2vec_core.validation import check_finite, check_rank

KERNELS = ("matern", "independent")


@dataclass(frozen=True)
class GPConfig:
    """Attributes:
      kernel: "matern" (policies with close representations have close returns) or
        "independent" (no sharing between policies).
      level: central probability of the reported intervals.
      restarts: extra random starts of the marginal-likelihood optimiser.
      seed: seed of those starts.
      calibrate: rescale the predictive variance by the measured policies' leave-one-out
        residuals (see the module's docstring).
    """

    kernel: str = "matern"
    level: float = 0.9
    restarts: int = 2
    seed: int = 0
    calibrate: bool = False

    def __post_init__(self) -> None:
        if self.kernel not in KERNELS:
            raise ValueError(f"GPConfig.kernel={self.kernel!r}: choose one of {KERNELS}")
        if not 0 < self.level < 1:
            raise ValueError(f"GPConfig.level={self.level}: must be in (0, 1), e.g. 0.9")
        if self.restarts < 0:
            raise ValueError(f"GPConfig.restarts={self.restarts}: must be >= 0")


@dataclass(frozen=True)
class Evidence:
    """What has been measured, per policy.

    Attributes:
      counts: [P] episodes measured (0 = unmeasured; a return known only as a mean counts 1).
      means: [P] mean measured return (ignored where counts is 0).
      episode_variance: pooled variance of one episode's return; None when unknown (the fitted
        white noise τ² then carries the measurement noise).
    """

    counts: np.ndarray
    means: np.ndarray
    episode_variance: float | None = None

    @property
    def measured(self) -> np.ndarray:
        return np.flatnonzero(self.counts > 0)


@dataclass(frozen=True)
class Posterior:
    """GP posterior over every policy's value (its expected episode return).

    Attributes:
      mean: [P] posterior mean.
      std: [P] posterior standard deviation of the value (not of one episode).
      white_variance: τ², the fitted noise that Ψ does not explain (return units²).
      kernel: the fitted kernel (reuse it to condition on more data without refitting).
      noise_fraction: share of the measured returns' modelled variance that is noise (τ² and the
        measurement noise) rather than the kernel's signal; above ``GP_NOISE_LIMIT`` the mean is
        not used to rank.
      variance_scale: factor the leave-one-out calibration applied to the predictive variance
        (1 when not calibrated).
      loo_residuals: [M] measured mean minus its leave-one-out prediction, per measured policy in
        ``Evidence.measured`` order (None when nothing was fitted).
    """

    mean: np.ndarray
    std: np.ndarray
    white_variance: float
    kernel: Kernel
    noise_fraction: float = 0.0
    variance_scale: float = 1.0
    loo_residuals: np.ndarray | None = None

    @property
    def signal_dominates(self) -> bool:
        """Whether the kernel's signal, not the noise, explains most of the measured returns."""
        return self.noise_fraction <= GP_NOISE_LIMIT

    def measurement_std(self, counts: np.ndarray, episode_variance: float | None) -> np.ndarray:
        """Predictive std of a measured mean return over ``counts`` episodes: value + noise."""
        noise = self.white_variance + (episode_variance or 0.0) / np.maximum(np.asarray(counts, dtype=float), 1.0)
        return np.sqrt(self.std**2 + noise)


def pooled_episode_variance(episode_returns: list[np.ndarray]) -> float | None:
    """Within-policy variance of one episode's return, pooled over policies with ≥ 2 episodes.

    Falls back to the variance of all episodes together (an overestimate) when no policy has
    two, and None with fewer than two episodes in all.
    """
    groups = [np.asarray(r, dtype=float) for r in episode_returns if len(r) > 0]
    dof = sum(len(g) - 1 for g in groups)
    if dof > 0:
        return float(sum(((g - g.mean()) ** 2).sum() for g in groups) / dof)
    everything = np.concatenate(groups) if groups else np.zeros(0)
    return float(everything.var(ddof=1)) if len(everything) > 1 else None


def standardise(features: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Features scaled by the mean and std of ``reference`` rows, then by 1/√D."""
    mean, std = reference.mean(axis=0), reference.std(axis=0)
    std = np.where(std > 1e-12 * (1 + np.abs(mean)), std, 1.0)
    return (features - mean) / std / np.sqrt(features.shape[1])


MIN_POLICIES_TO_FIT = 3  # below this the marginal likelihood cannot tell signal from noise
# "Most of the variance": above this share of noise the GP mean is nearly flat and ranks by noise.
GP_NOISE_LIMIT = 0.5
# Weight of the prior belief "the fitted variance is right" against n leave-one-out residuals.
CALIBRATION_PSEUDO_POLICIES = 4.0
CALIBRATION_BOUNDS = (0.25, 4.0)  # the variance is never rescaled beyond these

# Returns are scaled by the measured spread, so a prior variance c near 1 is natural; its lower
# bound keeps a fit on a few near-equal returns from declaring every policy known (c → 0 stops
# all exploration).
SIGNAL_BOUNDS = (5e-2, 2e1)


def _kernel(config: GPConfig) -> Kernel:
    if config.kernel == "independent":
        # on one-hot codes a tiny fixed length scale makes every off-diagonal entry 0
        return ConstantKernel(1.0, SIGNAL_BOUNDS) * Matern(1e-3, "fixed", nu=2.5)
    return ConstantKernel(1.0, SIGNAL_BOUNDS) * Matern(1.0, (1e-2, 1e2), nu=2.5) + WhiteKernel(0.1, (1e-6, 1e1))


def _white_level(kernel: Kernel) -> float:
    params = kernel.get_params()
    return float(params.get("k2__noise_level", 0.0)) if isinstance(params.get("k2"), WhiteKernel) else 0.0


def posterior(
    features: np.ndarray,
    evidence: Evidence,
    prior_mean: np.ndarray | None = None,
    config: GPConfig = GPConfig(),
    kernel: Kernel | None = None,
) -> Posterior:
    """Fit the GP on the measured policies and return the posterior of all of them.

    Args:
      features: [P, D] representation of every policy (Ψ, actions, ...); ignored by the
        independent kernel.
      evidence: counts and means per policy.
      prior_mean: [P] prior mean of each value (default: the mean measured return).
      config: kernel and interval settings.
      kernel: a fitted kernel from an earlier ``posterior``: used as is, nothing refitted. With
        fewer than ``MIN_POLICIES_TO_FIT`` measured policies the default kernel is used unfitted.

    Returns:
      Posterior of every policy, in return units.
    """
    check_rank("features", features, 2)
    check_finite("features", features)
    counts = np.asarray(evidence.counts)
    num = len(features)
    if counts.shape != (num,) or np.shape(evidence.means) != (num,):
        raise ValueError(f"evidence has {counts.shape} counts and {np.shape(evidence.means)} means for {num} policies")
    measured = evidence.measured
    means = np.asarray(evidence.means, dtype=float)
    check_finite("measured means", means[measured])
    prior = np.zeros(num) if prior_mean is None else np.asarray(prior_mean, dtype=float)
    check_finite("prior_mean", prior)
    x = np.eye(num) if config.kernel == "independent" else standardise(features, features[measured] if len(measured) > 1 else features)
    if len(measured) == 0:
        base = _kernel(config) if kernel is None else kernel
        scale = np.sqrt(evidence.episode_variance) if evidence.episode_variance else 1.0
        signal = np.sqrt(max(float(base.diag(x[:1])[0]) - _white_level(base), 0.0))
        return Posterior(prior.copy(), np.full(num, signal * scale), _white_level(base) * scale**2, base)

    residual = means[measured] - prior[measured]
    offset = residual.mean() if prior_mean is None else 0.0
    scale = residual.std() if len(measured) > 1 else 0.0
    if len(measured) < MIN_POLICIES_TO_FIT:
        # The spread between policies is not identified yet: take the returns' own magnitude
        # (or one episode's noise, if larger) so unmeasured policies stay worth exploring.
        scale = max(scale, np.sqrt(evidence.episode_variance or 0.0), float(np.sqrt(np.mean(means[measured] ** 2))))
    if not scale > 0:
        scale = 1.0
    noise = np.zeros(len(measured)) if evidence.episode_variance is None else evidence.episode_variance / counts[measured]
    fit = kernel is None and len(measured) >= MIN_POLICIES_TO_FIT
    model = GaussianProcessRegressor(
        _kernel(config) if kernel is None else kernel,
        alpha=noise / scale**2 + 1e-8,
        optimizer="fmin_l_bfgs_b" if fit else None,
        n_restarts_optimizer=config.restarts,
        random_state=config.seed,
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        model.fit(x[measured], (residual - offset) / scale)
    z_mean, z_std = model.predict(x, return_std=True)
    white = _white_level(model.kernel_)
    latent = np.sqrt(np.maximum(z_std**2 - white, 0.0))
    signal = max(float(model.kernel_.diag(x[:1])[0]) - white, 0.0)
    noise_variance = white + float(np.mean(noise)) / scale**2  # τ² and the measurement noise, scaled
    noise_share = noise_variance / max(signal + noise_variance, 1e-12)
    residuals, z = leave_one_out(model)
    factor = 1.0
    if config.calibrate and len(measured) >= MIN_POLICIES_TO_FIT:
        factor = (float(np.sum(z**2)) + CALIBRATION_PSEUDO_POLICIES) / (len(z) + CALIBRATION_PSEUDO_POLICIES)
        factor = float(np.clip(factor, *CALIBRATION_BOUNDS))
    return Posterior(prior + offset + scale * z_mean, scale * latent * np.sqrt(factor), white * scale**2 * factor,
                     model.kernel_, float(noise_share), factor, scale * residuals)


def leave_one_out(model: GaussianProcessRegressor) -> tuple[np.ndarray, np.ndarray]:
    """The training points' leave-one-out residuals y_i − μ₋ᵢ = [K⁻¹y]_i / [K⁻¹]_ii and their
    standardised form z_i = [K⁻¹y]_i / √[K⁻¹]_ii (Rasmussen & Williams §5.4.2; K with the noise), in
    the units the model was fitted in, with its hyperparameters held fixed."""
    inverse = cho_solve((model.L_, True), np.eye(len(model.L_)))
    weights, diagonal = model.alpha_.ravel(), np.diag(inverse)
    return weights / diagonal, weights / np.sqrt(diagonal)


def interval(mean: np.ndarray, std: np.ndarray, level: float = 0.9) -> tuple[np.ndarray, np.ndarray]:
    """Central ``level`` Gaussian interval (low, high) of each prediction."""
    half = stats.norm.ppf(0.5 + level / 2) * np.asarray(std)
    return mean - half, mean + half


def ope_prior_mean(ope: np.ndarray, evidence: Evidence, pseudo_policies: float = 3.0) -> np.ndarray:
    """AOPS's prior: the OPE estimate mapped to return units, m = b + a · z(OPE).

    The slope is fitted by least squares on the measured policies, shrunk towards a0 = the
    measured returns' spread (the OPE ranks perfectly) by ``pseudo_policies`` policies' worth of
    weight, so one or two measurements cannot flip or blow up the map. With nothing measured
    the prior only breaks ties in favour of what the OPE ranks higher.
    """
    ope = np.asarray(ope, dtype=float)
    check_finite("ope", ope)
    measured = evidence.measured
    z = (ope - ope.mean()) / (ope.std() or 1.0)
    if len(measured) == 0:
        return 1e-6 * z
    weights = np.asarray(evidence.counts, dtype=float)[measured]
    y = np.asarray(evidence.means, dtype=float)[measured]
    y_bar, z_bar = np.average(y, weights=weights), np.average(z[measured], weights=weights)
    spread = y.std() if len(measured) > 1 and y.std() > 0 else np.sqrt(evidence.episode_variance or 1.0)
    zc, yc = z[measured] - z_bar, y - y_bar
    slope = ((weights * zc * yc).sum() / weights.mean() + pseudo_policies * spread) / (
        (weights * zc**2).sum() / weights.mean() + pseudo_policies)
    return y_bar + slope * (z - z_bar)


# ----------------------------------------------------------------------------- checks a reader can make


def nearest_policies(features: np.ndarray, reference: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices [Q, k] and distances [Q, k] of the ``k`` nearest ``reference`` rows to each
    ``features`` row, in the GP's standardised space (standardised on ``reference``)."""
    check_rank("features", features, 2)
    check_rank("reference", reference, 2)
    k = min(k, len(reference))
    scaled_ref = standardise(reference, reference)
    scaled = standardise(features, reference)
    distances = np.sqrt(((scaled[:, None, :] - scaled_ref[None, :, :]) ** 2).sum(axis=-1))
    order = np.argsort(distances, axis=1, kind="stable")[:, :k]
    return order, np.take_along_axis(distances, order, axis=1)


def range_warning(predicted: float, measured: np.ndarray, tolerance: float = 0.25) -> str | None:
    """A sentence when ``predicted`` lies outside the measured returns' range by more than
    ``tolerance`` of that range (an extrapolation the reader should not trust), else None."""
    low, high = float(np.min(measured)), float(np.max(measured))
    margin = tolerance * (high - low)
    if low - margin <= predicted <= high + margin:
        return None
    side = "below the lowest" if predicted < low else "above the highest"
    return f"extrapolated: {predicted:.1f} is {side} measured return ({low:.1f} .. {high:.1f})"


@dataclass(frozen=True)
class CalibrationResult:
    """Held-out check of the GP: its intervals and its predictions.

    Attributes:
      coverage: fraction of held-out measured returns inside their ``level`` interval.
      level: the nominal level.
      cv: NMAE / Spearman / regret@1 of the out-of-fold posterior means, on the same folds as
        ``evaluation.cross_validate`` with the same folds, repeats and seed.
      stds: [R, P] out-of-fold predictive std of a measured return (value + measurement noise); for
        the line's intervals (``line_calibration``), the interval's half-width over the normal quantile.
      mean_width: mean interval width over held-out predictions.
    """

    coverage: float
    level: float
    cv: CVResult
    stds: np.ndarray
    mean_width: float


def calibration(
    features: np.ndarray,
    evidence: Evidence,
    folds: int = 3,
    repeats: int = 1,
    seed: int = 0,
    config: GPConfig = GPConfig(),
) -> CalibrationResult:
    """K-fold check of the intervals: fit on the training folds, test whether each held-out
    policy's measured return falls in its interval (value uncertainty + its measurement noise).
    Only measured policies take part."""

    def gp_fold(x, counts, means, train, test):
        held_out = counts.copy()
        held_out[test] = 0
        post = posterior(x, Evidence(held_out, means, evidence.episode_variance), None, config)
        return post.mean[test], post.measurement_std(counts, evidence.episode_variance)[test]

    return held_out_check(features, evidence, folds, repeats, seed, config.level, gp_fold)


def held_out_check(features: np.ndarray, evidence: Evidence, folds: int, repeats: int, seed: int, level: float,
                   predict_fold) -> CalibrationResult:
    """The K-fold interval check that the GP's and the line's intervals share: ``predict_fold(x, counts,
    means, train, test) -> (mean, std)`` of the held-out policies, the interval being mean ± z·std."""
    measured = evidence.measured
    if len(measured) < max(folds, 3):
        raise ValueError(f"{len(measured)} measured policies: calibration needs at least {max(folds, 3)}")
    x = features[measured]
    counts, means = evidence.counts[measured], np.asarray(evidence.means, dtype=float)[measured]
    splits = cv_splits(len(measured), folds, repeats, seed)
    stds = np.full((repeats, len(measured)), np.nan)
    for_split = iter(range(len(splits)))

    def one_fold(train, test):
        mean, std = predict_fold(x, counts, means, train, test)
        stds[next(for_split) // folds, test] = std
        return mean

    cv = collect_folds(means, splits, folds, one_fold)
    low, high = interval(cv.predictions, stds, level)
    inside = (means >= low) & (means <= high)
    return CalibrationResult(float(inside.mean()), level, cv, stds, float(np.mean(high - low)))



def line_intervals(column: np.ndarray, values: np.ndarray, new_column: np.ndarray,
                   level: float = 0.9) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(prediction, low, high) of the monotone line (a fixed estimate's column calibrated to returns)
    for ``new_column``: the least-squares prediction interval of a line fitted to ``values``, with
    Student's t on its residuals' degrees of freedom (n − 2, or n − 1 where the slope is clipped to 0
    and the line is the mean). Unbounded with too few policies to estimate a residual.

    Args:
      column: [n, 1] the measured policies' estimate; values: [n] their returns; new_column: [q, 1].
    """
    fit = fit_regressor(column, values, MONOTONE_LINE)
    mean = fit.predict(new_column)
    x, x_new = np.asarray(column, dtype=float)[:, 0], np.asarray(new_column, dtype=float)[:, 0]
    sloped = fit.coef[0] > 0
    dof = len(values) - (2 if sloped else 1)
    if dof < 1:
        return mean, np.full_like(mean, -np.inf), np.full_like(mean, np.inf)
    residual = np.sqrt(np.sum((values - fit.predict(column)) ** 2) / dof)
    spread = np.sum((x - x.mean()) ** 2)
    leverage = 1 / len(values) + ((x_new - x.mean()) ** 2 / spread if sloped and spread > 0 else 0.0)
    half = stats.t.ppf(0.5 + level / 2, dof) * residual * np.sqrt(1 + leverage)
    return mean, mean - half, mean + half


def line_calibration(column: np.ndarray, evidence: Evidence, folds: int = 3, repeats: int = 1, seed: int = 0,
                     level: float = 0.9) -> CalibrationResult:
    """``calibration`` for the monotone line's intervals (``line_intervals``) instead of the GP's, on the
    same folds; ``stds`` holds each held-out interval's half-width over the normal quantile."""
    z = stats.norm.ppf(0.5 + level / 2)

    def line_fold(x, counts, means, train, test):
        mean, low, high = line_intervals(x[train], means[train], x[test], level)
        return mean, (high - low) / (2 * z)

    return held_out_check(column, evidence, folds, repeats, seed, level, line_fold)


def jackknife_intervals(features: np.ndarray, values: np.ndarray, new_features: np.ndarray, regression: RegressionConfig,
                        level: float = 0.9) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(prediction, low, high) of a linear fit with no closed-form interval (an anchored candidate's
    averaged fit): the prediction ± Student's t (n − 1) times the root mean square of the fit's
    leave-one-out residuals on the measured policies. Unbounded below 3 measured policies.

    Args:
      features: [n, D] the measured policies' columns; values: [n] their returns; new_features: [q, D].
    """
    mean = fit_regressor(features, values, regression).predict(new_features)
    n = len(values)
    if n < 3:
        return mean, np.full_like(mean, -np.inf), np.full_like(mean, np.inf)
    keep = ~np.eye(n, dtype=bool)
    residuals = np.array([values[i] - fit_regressor(features[keep[i]], values[keep[i]], regression).predict(
        features[i:i + 1])[0] for i in range(n)])
    half = stats.t.ppf(0.5 + level / 2, n - 1) * np.sqrt(np.mean(residuals**2))
    return mean, mean - half, mean + half


def jackknife_calibration(features: np.ndarray, evidence: Evidence, regression: RegressionConfig, folds: int = 3,
                          repeats: int = 1, seed: int = 0, level: float = 0.9) -> CalibrationResult:
    """``calibration`` for ``jackknife_intervals`` instead of the GP's, on the same folds."""
    z = stats.norm.ppf(0.5 + level / 2)

    def jackknife_fold(x, counts, means, train, test):
        mean, low, high = jackknife_intervals(x[train], means[train], x[test], regression, level)
        return mean, (high - low) / (2 * z)

    return held_out_check(features, evidence, folds, repeats, seed, level, jackknife_fold)

