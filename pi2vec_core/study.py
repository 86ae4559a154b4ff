"""One evaluation study: every representation of the measured policies, cross-validated alike.

Rows of the paper's table: Actions (AOPS), π2vec with each encoder and variant, BEST-φ (the
π2vec encoder chosen per outer fold on training policies only), and the no-fitting OPE
estimates (FQE, fully-offline ⟨Ψ, w⟩). All share the same folds.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from pi2vec_core.evaluation import (
    CVResult,
    RegressionConfig,
    best_phi_cross_validate,
    cross_validate,
    predict_returns,
    score_predictions,
    select_representation,
)

BEST_PHI = "π2vec BEST-φ"


@dataclass(frozen=True)
class StudyConfig:
    folds: int = 3
    repeats: int = 10
    seed: int = 0
    alpha: float = 1.0


def run_study(
    values: np.ndarray,
    fitted: Mapping[str, np.ndarray],
    best_phi_candidates: tuple[str, ...],
    unfitted: Mapping[str, np.ndarray],
    config: StudyConfig,
) -> dict[str, CVResult]:
    """Cross-validate every representation on the measured policies.

    Args:
      values: [P] measured returns.
      fitted: name -> [P, D] representations regressed to returns (Actions, each Ψ).
      best_phi_candidates: names in ``fitted`` that BEST-φ chooses among.
      unfitted: name -> [P] value estimates scored as they are (FQE, fully offline).
      config: folds, repeats, seed, ridge alpha.

    Returns:
      name -> CVResult, in table order.
    """
    regression = RegressionConfig(alpha=config.alpha)
    results = {
        name: cross_validate(rep, values, config.folds, config.repeats, config.seed, regression)
        for name, rep in fitted.items()
    }
    if len(best_phi_candidates) > 1:
        results[BEST_PHI] = best_phi_cross_validate(
            {n: fitted[n] for n in best_phi_candidates}, values, config.folds, config.repeats, config.seed, regression
        )
    for name, estimate in unfitted.items():
        results[name] = score_predictions(estimate, values, config.folds, config.repeats, config.seed)
    return results


def rank_new_policies(
    values: np.ndarray,
    fitted: Mapping[str, np.ndarray],
    new: Mapping[str, np.ndarray],
    candidates: tuple[str, ...],
    config: StudyConfig,
) -> tuple[str, np.ndarray]:
    """Predict returns of unmeasured policies with the candidate that ranks measured ones best.

    Args:
      values: [P] measured returns; fitted: name -> [P, D]; new: name -> [Q, D] of the new policies.
      candidates: representation names to choose among (e.g. every Ψ).

    Returns:
      (the representation used, [Q] predicted returns).
    """
    name = ranking_representation(values, fitted, candidates, config)
    return name, predict_returns(fitted[name], values, new[name], RegressionConfig(alpha=config.alpha))


def ranking_representation(values: np.ndarray, fitted: Mapping[str, np.ndarray], candidates: tuple[str, ...],
                           config: StudyConfig) -> str:
    """The candidate the ranking uses: the lowest inner-CV regret@1 on the measured policies."""
    return select_representation({n: fitted[n] for n in candidates}, values, config.folds, config.seed,
                                 RegressionConfig(alpha=config.alpha))
