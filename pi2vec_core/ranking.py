"""The answer a user reads: the ranking of unmeasured policies with intervals and reasons, and
which policies to evaluate next.

The order is the ridge regression's on the chosen representation (the one whose metrics the
study reports); beside each prediction sit the GP's mean and interval on the same
representation, a warning when the prediction extrapolates far beyond the measured returns,
and the nearest measured policies in that representation (a reason a person can check).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass

import numpy as np

from pi2vec_core.active_selection import RULES, acquisition, recommend_batch, ucb_beta
from pi2vec_core.study import (ERROR_COLUMNS, ESTIMATE_ORDERS, StudyConfig, averaged_order, averages_with_error,
                               candidate_regressions, error_column, gp_mean_ranks, is_anchored, rank_new_policies)
from pi2vec_core.uncertainty import (Evidence, GPConfig, interval, jackknife_intervals, line_intervals, nearest_policies,
                                     ope_prior_mean, posterior, range_warning)

PRIORS = ("none", "fqe")
# Whose interval a ranked policy's gp_low / gp_high hold, by its predictor (the GP's otherwise).
INTERVAL_SOURCES = {"estimate": "line", "anchored": "jackknife"}
# "ranking": the unmeasured policies in the order `pi2vec rank` gives them (re-ranked after every
# measurement), then the acquisition rule for any further episodes; "ucb" / "ei": the acquisition
# rule over every policy. "ranking" is the default because UCB alone, on flat and unidentified GP
# means, re-measured a measured policy and never reached the best of 15 (docs/RESULTS.md).
NEXT_RULES = ("ranking", *RULES)


@dataclass(frozen=True)
class SelectionConfig:
    """``[selection]``: intervals and the next evaluations.

    Attributes:
      budget: evaluations ``pi2vec next`` and the scheduled run recommend.
      rule: "ranking" (the ranking's order, then UCB), "ucb" or "ei" (NEXT_RULES).
      beta: UCB's width multiplier; unset = GP-UCB's schedule √(2 log(P t² π² / 6δ)), δ = 0.1,
        t = episodes recorded + 1 (a fixed 2 stopped exploring too early in the simulations).
      prior: GP prior mean: "none" or "fqe" (the FQE estimate, fitted to measured returns).
      level: central probability of the intervals.
      neighbours: nearest measured policies shown per prediction.
      calibrate: rescale the GP's variance by the measured policies' leave-one-out residuals
        (``GPConfig.calibrate``).
    """

    budget: int = 3
    rule: str = "ranking"
    beta: float | None = None
    prior: str = "none"
    level: float = 0.9
    neighbours: int = 3
    calibrate: bool = False

    def __post_init__(self) -> None:
        if self.budget < 1:
            raise ValueError(f"selection.budget={self.budget}: recommend at least 1 evaluation")
        if self.rule not in NEXT_RULES:
            raise ValueError(f"selection.rule={self.rule!r}: choose one of {list(NEXT_RULES)}")
        if self.prior not in PRIORS:
            raise ValueError(f"selection.prior={self.prior!r}: choose one of {list(PRIORS)}")
        if not 0 < self.level < 1:
            raise ValueError(f"selection.level={self.level}: must be in (0, 1), e.g. 0.9")
        if self.neighbours < 0:
            raise ValueError(f"selection.neighbours={self.neighbours}: must be >= 0")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class RankedPolicy:
    """One unmeasured policy. ``index`` is its row in the new policies; ``neighbours`` holds
    (row in the measured policies, distance) pairs, nearest first; ``predictor`` is what made
    ``predicted_return`` ("gp", "ridge", "estimate": a fixed estimate's order, calibrated, or "anchored":
    a candidate averaged with action MSE's order) and ``gp_noise_fraction`` the GP's share of noise (0
    with no GP). With "estimate", ``gp_mean`` / ``gp_low`` / ``gp_high`` are the monotone line's
    prediction and interval (``uncertainty.line_intervals``), with "anchored" the averaged fit's
    (``uncertainty.jackknife_intervals``): the GP's would be centred elsewhere. ``averaged_with``: the
    action error column whose order the ranking's was averaged with (``study.averaged_order``; then
    ``predicted_return`` is the prediction that rank takes, while ``gp_mean`` and the interval stay this
    policy's own), or None."""

    index: int
    predicted_return: float
    gp_mean: float
    gp_low: float
    gp_high: float
    warning: str | None
    neighbours: tuple[tuple[int, float], ...]
    predictor: str = "ridge"
    gp_noise_fraction: float = 0.0
    averaged_with: str | None = None


@dataclass(frozen=True)
class Recommendation:
    """A policy to evaluate next: its row among all policies, how many episodes of the batch
    it gets, and why (GP mean and std, acquisition score before the batch)."""

    index: int
    episodes: int
    gp_mean: float
    gp_std: float
    score: float


def rank_with_intervals(
    values: np.ndarray,
    counts: np.ndarray,
    episode_variance: float | None,
    fitted: Mapping[str, np.ndarray],
    new: Mapping[str, np.ndarray],
    candidates: tuple[str, ...],
    study: StudyConfig,
    selection: SelectionConfig = SelectionConfig(),
) -> tuple[str, list[RankedPolicy]]:
    """Rank the new policies, best first, each with a GP interval, a range check and neighbours.

    Args:
      values: [P] measured returns; counts: [P] episodes behind each (1 for a bare mean).
      episode_variance: pooled per-episode variance, or None when unknown.
      fitted / new: name -> [P, D] / [Q, D] representations of measured / new policies.
      candidates: names the representation is chosen among (see ``rank_new_policies``).

    Returns:
      (representation used, ranked policies), ordered by the ridge's prediction or, with
      ``study.predictor = "gp"``, by the GP's mean where it predicts the measured policies at
      least as well as the ridge (``study.gp_mean_ranks``; else by the ridge). A fixed estimate's
      order (``study.ESTIMATE_ORDERS``) ranks in that order, with the line's intervals (no GP).
      With ``study.error_rank_weight`` > 0 and an action error stored, that order is averaged with the
      error's (``study.averaged_order``), as the study's answer row is.
    """
    chosen, predicted = rank_new_policies(values, fitted, new, candidates, study)
    num_new = len(new[chosen])
    if chosen in ESTIMATE_ORDERS:  # no GP: the interval of the line that predicts, centred on its prediction
        predictor, noise_fraction = "estimate", 0.0
        means, low, high = line_intervals(fitted[chosen], values, new[chosen], selection.level)
    elif is_anchored(chosen):  # no GP: the averaged fit's own leave-one-out interval
        predictor, noise_fraction = "anchored", 0.0
        means, low, high = jackknife_intervals(fitted[chosen], values, new[chosen],
                                               candidate_regressions((chosen,), study)[chosen], selection.level)
    else:
        features = np.concatenate([fitted[chosen], new[chosen]])
        evidence = Evidence(np.concatenate([counts, np.zeros(num_new, dtype=int)]),
                            np.concatenate([values, np.zeros(num_new)]), episode_variance)
        post = posterior(features, evidence, None, GPConfig(level=selection.level, seed=study.seed,
                                                            calibrate=selection.calibrate))
        gp = study.predictor == "gp" and gp_mean_ranks(post, fitted[chosen], values, study.alpha)
        predictor, noise_fraction = ("gp" if gp else "ridge"), post.noise_fraction
        low, high = (bound[len(values):] for bound in interval(post.mean, post.std, selection.level))
        means = post.mean[len(values):]
        if gp:
            predicted = means
    nearest, distances = (nearest_policies(new[chosen], fitted[chosen], selection.neighbours) if selection.neighbours
                          else (np.zeros((num_new, 0), dtype=int), np.zeros((num_new, 0))))
    # an estimate's order breaks the ties of its line (a slope clipped to 0 predicts one return for all)
    ties = new[chosen][:, 0] if predictor == "estimate" else np.zeros(num_new)
    error = error_column(new) if averages_with_error(study) else None
    if error is None:
        best_first = np.lexsort((-ties, -predicted))
    else:  # lower error ranks higher
        predicted, best_first = averaged_order(predicted, -new[error][:, 0], ties, study.error_rank_weight)
    ranked = []
    for q in best_first:
        warning = range_warning(float(predicted[q]), values)
        ranked.append(RankedPolicy(int(q), float(predicted[q]), float(means[q]), float(low[q]), float(high[q]),
                                   warning, tuple((int(i), float(d)) for i, d in zip(nearest[q], distances[q])),
                                   predictor, noise_fraction, ERROR_COLUMNS.get(error)))
    return chosen, ranked


def next_evaluations(
    features: np.ndarray,
    counts: np.ndarray,
    means: np.ndarray,
    episode_variance: float | None,
    selection: SelectionConfig = SelectionConfig(),
    ope: np.ndarray | None = None,
    seed: int = 0,
    ranked: list[int] | None = None,
) -> list[Recommendation]:
    """The ``selection.budget`` evaluations to run next; one entry per policy, in the order they
    were picked.

    With ``selection.rule = "ranking"`` and ``ranked`` given, the unmeasured policies come first, in
    the ranking's order; any further episodes (and every pick without a ranking) go by UCB on the GP
    over ``features``, over every policy (measured ones may be worth another episode).

    Args:
      features: [P, D] the ranking's representation of every policy.
      counts, means: [P] episodes and mean return so far (counts 0 = unmeasured).
      ope: [P] OPE estimate, required when ``selection.prior`` is "fqe".
      ranked: indices of the unmeasured policies, best predicted first (``rank_with_intervals``).
    """
    if selection.prior == "fqe" and ope is None:
        raise ValueError("selection.prior = 'fqe' needs FQE estimates: set evaluation.fqe = true and rerun")
    evidence = Evidence(np.asarray(counts), np.asarray(means, dtype=float), episode_variance)
    prior = ope_prior_mean(ope, evidence) if selection.prior == "fqe" else None
    config = GPConfig(level=selection.level, seed=seed, calibrate=selection.calibrate)
    rule = "ucb" if selection.rule == "ranking" else selection.rule
    first = list(ranked or [])[:selection.budget] if selection.rule == "ranking" else []
    if first:
        post = posterior(features, evidence, prior, config)
        picks = first
        if selection.budget > len(first):  # more episodes than unmeasured policies: the rest by UCB
            hallucinated = Evidence(evidence.counts + np.bincount(first, minlength=len(features)),
                                    np.where(evidence.counts > 0, evidence.means, post.mean), episode_variance)
            picks += recommend_batch(features, hallucinated, selection.budget - len(first), prior, config, rule,
                                     selection.beta, post.kernel)[0]
    else:
        picks, post = recommend_batch(features, evidence, selection.budget, prior, config, rule, selection.beta)
    beta = selection.beta if selection.beta is not None else ucb_beta(len(features), int(np.sum(counts)) + 1)
    scores = acquisition(post, rule, beta)
    batch = dict.fromkeys(picks, 0)  # first-pick order; a policy picked twice gets two episodes
    for i in picks:
        batch[i] += 1
    return [Recommendation(i, n, float(post.mean[i]), float(post.std[i]), float(scores[i])) for i, n in batch.items()]
