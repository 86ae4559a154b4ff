"""Which policy to evaluate next: acquisition rules on the GP posterior, and the simulated loop.

Active offline policy selection (AOPS; Konyushova et al., NeurIPS 2021): a budget of online
evaluations, one episode each, is spent on the policies whose evaluation is expected to help
most; after each, the GP is refitted and the current pick is the highest posterior mean. The
π2vec paper names a Ψ kernel for it as future work; ``kernel="matern"`` on Ψ is that kernel.

Rules (higher score = evaluate sooner):
- ``ucb``: μ + β σ (upper confidence bound; AOPS's choice), by default with GP-UCB's growing
  β_t = √(2 log(P t² π² / 6δ)) (Srinivas et al. 2010).
- ``ei``: expected improvement of the value over the best posterior mean so far.
A batch of K is chosen greedily, each pick conditioning the GP on a hallucinated episode equal
to its posterior mean (GP-BUCB, Desautels et al. 2014): the mean stays, the std near the picked
policy shrinks, so the batch spreads out.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy import stats

from pi2vec_core.uncertainty import (
    MIN_POLICIES_TO_FIT,
    Evidence,
    GPConfig,
    Posterior,
    ope_prior_mean,
    pooled_episode_variance,
    posterior,
)

RULES = ("ucb", "ei")
STRATEGIES = ("random", "independent", "gp")


def ucb_beta(policies: int, step: int, delta: float = 0.1) -> float:
    """GP-UCB's width for a finite set (Srinivas et al. 2010, Theorem 1): √(2 log(P t² π² / 6δ))."""
    return float(np.sqrt(2.0 * np.log(policies * step**2 * np.pi**2 / (6.0 * delta))))


def acquisition(post: Posterior, rule: str = "ucb", beta: float = 2.0) -> np.ndarray:
    """[P] score of evaluating each policy next."""
    if rule == "ucb":
        return post.mean + beta * post.std
    if rule == "ei":
        best = post.mean.max()
        std = np.maximum(post.std, 1e-12)
        z = (post.mean - best) / std
        return (post.mean - best) * stats.norm.cdf(z) + std * stats.norm.pdf(z)
    raise ValueError(f"rule={rule!r}: choose one of {RULES}")


def recommend_batch(
    features: np.ndarray,
    evidence: Evidence,
    budget: int,
    prior_mean: np.ndarray | None = None,
    config: GPConfig = GPConfig(),
    rule: str = "ucb",
    beta: float | None = None,
    kernel=None,
) -> tuple[list[int], Posterior]:
    """The next ``budget`` evaluations (policy indices; one may repeat) and the current posterior.

    Args:
      features: [P, D] representations; evidence: counts and means so far.
      prior_mean: [P] prior of each value (e.g. ``ope_prior_mean``), or None.
      kernel: fixed hyperparameters (default: fitted on ``evidence``).
      beta: UCB width; None = ``ucb_beta`` at t = episodes recorded + 1.
    """
    if budget < 1:
        raise ValueError(f"budget={budget}: recommend at least one evaluation")
    current = posterior(features, evidence, prior_mean, config, kernel)
    if beta is None:
        beta = ucb_beta(len(features), int(np.sum(evidence.counts)) + 1)
    picks, post = [], current
    counts, means = evidence.counts.astype(float).copy(), np.asarray(evidence.means, dtype=float).copy()
    for _ in range(budget):
        choice = int(np.argmax(acquisition(post, rule, beta)))
        picks.append(choice)
        means[choice] = post.mean[choice] if counts[choice] == 0 else means[choice]
        counts[choice] += 1  # a hallucinated episode at the posterior mean
        post = posterior(features, Evidence(counts, means, evidence.episode_variance), prior_mean, config, current.kernel)
    return picks, current


# ----------------------------------------------------------------------------- simulation


@dataclass(frozen=True)
class SelectionMethod:
    """Attributes:
      strategy: "random" (uniform order, pick = best sample mean), "independent" (no kernel)
        or "gp" (kernel over ``features``).
      ope_prior: use the OPE estimate as the prior mean (AOPS).
      rule, beta: acquisition rule for the model-based strategies; beta None = GP-UCB's
        schedule ``ucb_beta`` (a fixed 2 locked onto a good-looking policy in the Metaworld
        zoos: decided on assembly and button-press, docs/RESULTS.md).
      refit_every: refit kernel hyperparameters on every step up to 10, then every N steps.
    """

    strategy: str = "gp"
    ope_prior: bool = False
    rule: str = "ucb"
    beta: float | None = None
    refit_every: int = 5

    def __post_init__(self) -> None:
        if self.strategy not in STRATEGIES:
            raise ValueError(f"strategy={self.strategy!r}: choose one of {STRATEGIES}")


def simple_regret(values: np.ndarray, pick: int) -> float:
    """(best value − value of the picked policy) / value range."""
    return float((values.max() - values[pick]) / np.ptp(values))


def simulate_selection(
    return_samples: Sequence[np.ndarray],
    method: SelectionMethod,
    budget: int,
    seed: int,
    features: np.ndarray | None = None,
    ope: np.ndarray | None = None,
    config: GPConfig = GPConfig(restarts=0),
) -> np.ndarray:
    """One run of the loop: each step evaluates one policy by drawing one of its episode returns.

    Args:
      return_samples: per policy, its episode returns (a policy's value is their mean).
      method: how the next policy is chosen.
      budget: evaluations.
      features: [P, D] kernel representation (for ``strategy="gp"``).
      ope: [P] OPE estimates (for ``ope_prior``).

    Returns:
      [budget] simple regret of the current pick after each evaluation.
    """
    rng = np.random.default_rng(seed)
    num = len(return_samples)
    values = np.array([np.mean(r) for r in return_samples])
    if np.ptp(values) == 0:
        raise ValueError("every policy has the same value: simple regret is undefined")
    if method.strategy == "gp" and features is None:
        raise ValueError("strategy 'gp' needs features (the kernel's representation)")
    if method.ope_prior and ope is None:
        raise ValueError("ope_prior needs the OPE estimates (ope=...)")
    gp_config = replace(config, kernel="independent" if method.strategy == "independent" else config.kernel,
                        seed=seed)
    x = features if features is not None else np.zeros((num, 1))
    observed: list[list[float]] = [[] for _ in range(num)]
    kernel = None
    regrets = np.zeros(budget)
    for step in range(budget):
        counts = np.array([len(o) for o in observed])
        means = np.array([np.mean(o) if o else 0.0 for o in observed])
        if method.strategy == "random":
            choice = int(rng.integers(num))
        else:
            evidence = Evidence(counts, means, pooled_episode_variance(observed))
            prior = ope_prior_mean(ope, evidence) if method.ope_prior else None
            refit = kernel is None or step < 10 or step % method.refit_every == 0
            post = posterior(x, evidence, prior, gp_config, None if refit else kernel)
            kernel = post.kernel if len(evidence.measured) >= MIN_POLICIES_TO_FIT else None
            beta = method.beta if method.beta is not None else ucb_beta(num, step + 1)
            choice = int(np.argmax(acquisition(post, method.rule, beta) + 1e-9 * rng.random(num)))
        samples = return_samples[choice]
        observed[choice].append(float(samples[rng.integers(len(samples))]))
        counts[choice] += 1
        means[choice] = np.mean(observed[choice])
        regrets[step] = simple_regret(values, _current_pick(method, x, observed, ope, gp_config, kernel, rng))
    return regrets


def _current_pick(method, x, observed, ope, config, kernel, rng) -> int:
    counts = np.array([len(o) for o in observed])
    means = np.array([np.mean(o) if o else -np.inf for o in observed])
    if method.strategy == "random":
        return int(np.argmax(means + 1e-9 * rng.random(len(means))))
    evidence = Evidence(counts, np.where(counts > 0, means, 0.0), pooled_episode_variance(observed))
    prior = ope_prior_mean(ope, evidence) if method.ope_prior else None
    post = posterior(x, evidence, prior, config, kernel)
    return best_guess(post, counts, rng)


def best_guess(post: Posterior, counts: np.ndarray, rng: np.random.Generator | None = None) -> int:
    """The highest posterior mean; ties go to a measured policy, then to a random one."""
    scale = 1e-9 * (1.0 + np.abs(post.mean).max())
    jitter = rng.random(len(counts)) if rng is not None else np.zeros(len(counts))
    return int(np.argmax(post.mean + scale * (counts > 0) + 1e-3 * scale * jitter))
