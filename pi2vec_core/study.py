"""One evaluation study: every representation of the measured policies, cross-validated alike.

Rows of the paper's table: Actions (AOPS), π2vec with each encoder and variant, BEST-φ (the
π2vec encoder chosen per outer fold on training policies only), and the no-fitting OPE
estimates (FQE, fully-offline ⟨Ψ, w⟩). All share the same folds.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
from collections.abc import Callable, Iterable, Mapping, MutableMapping
from dataclasses import dataclass

import numpy as np

from pi2vec_core.evaluation import (
    CVResult,
    RegressionConfig,
    average_ranks,
    best_phi_cross_validate,
    collect_folds,
    cross_validate,
    cv_splits,
    fit_regressor,
    predict_returns,
    score_predictions,
    select_representation,
)
from pi2vec_core.uncertainty import MIN_POLICIES_TO_FIT, MONOTONE_LINE, Evidence, GPConfig, Posterior, posterior

BEST_PHI = "π2vec BEST-φ"
ACTIONS = "Actions"
# A team's validation loss: each policy's action error on the demonstrations, scored as it is (lower
# error ranks higher, nothing fitted) and, as log error, a 1-d representation regressed like the others.
ACTION_MSE = "action MSE (no fit)"
ACTION_MSE_FIT = "action MSE (fit)"
# The same error with each step weighted by how fast the demonstrator's actions change there
# (action_error.weighted_action_mse): a no-fit row, and the order the answer ranks by in place of the plain
# error's where it exists (decided by the rule written first: docs/RESULTS.md, "A validation error
# weighted where the demonstrator's actions change"). Its log column feeds only that order: no row.
WEIGHTED_ACTION_MSE = "time-weighted action MSE (no fit)"
WEIGHTED_ACTION_MSE_COLUMN = "time-weighted action MSE (log)"
FQE = "FQE (OPE)"  # the FQE estimate scored as it is
FQE_FIT = "FQE (fit)"  # the FQE estimate as a 1-d representation, regressed to returns like the others
TUNED_BASELINES = (ACTIONS, ACTION_MSE_FIT, FQE_FIT)
JOINED = " ⊕ Actions"  # suffix of a Ψ joined with the Actions baseline into one representation
# A fixed estimate as an answer candidate that ranks in the estimate's own order: its 1-d column
# (higher = better) calibrated to returns by a line whose slope may not be negative, never by the GP
# (on action MSE's heavy tail the GP's mean ranked at ρ −0.054 where the order gave 0.813).
ACTION_MSE_ORDER = "action MSE (its order)"
WEIGHTED_ACTION_MSE_ORDER = "time-weighted action MSE (its order)"
FQE_ORDER = "FQE (its order)"
ESTIMATE_ORDERS = {ACTION_MSE_ORDER: (ACTION_MSE_FIT, -1.0), WEIGHTED_ACTION_MSE_ORDER: (WEIGHTED_ACTION_MSE_COLUMN, -1.0),
                   FQE_ORDER: (FQE_FIT, 1.0)}  # from: (column, sign)
# Where the weighted error exists, its order replaces the plain error's among the candidates.
REPLACED_ORDERS = {ACTION_MSE_ORDER: WEIGHTED_ACTION_MSE_ORDER}
# A candidate averaged with the team's validation error: its ridge's prediction and action MSE's line's,
# half each (RegressionConfig.anchored, on the candidate's columns with action MSE's order appended).
ANCHORED = " + action MSE"

# The product's answer: which representations the ranking chooses among by inner CV.
ANSWERS = {
    "best-phi": "the Ψ (one per encoder and variant)",
    "best-phi-or-actions": "every Ψ and Actions",
    "best-joined": "every Ψ ⊕ Actions",
    "best-of-all": "every Ψ, Actions and every Ψ ⊕ Actions",
    "best-with-baselines": "every Ψ ⊕ Actions, Actions, action MSE and FQE (fitted)",
    "best-with-estimates": "every Ψ ⊕ Actions, and action MSE and FQE each in its own order",
    "best-of-all-with-estimates": "every Ψ, Actions, every Ψ ⊕ Actions, and action MSE and FQE each in its own order",
    "best-averaged-with-action-mse": "every Ψ, Actions and Ψ ⊕ Actions each averaged with action MSE's order, and "
                                     "action MSE and FQE each in its own order",
}
# the rules that add ESTIMATE_ORDERS
WITH_ESTIMATES = ("best-with-estimates", "best-of-all-with-estimates", "best-averaged-with-action-mse")
# What predicts the returns from the chosen representation: the paper's ridge, or the posterior
# mean of the GP that already gives the intervals (nonlinear, on standardised features).
PREDICTORS = ("ridge", "gp")
# The one set of defaults (the pipeline's [evaluation] config takes these too): the product's answer,
# chosen on the quickstart and the team camera study's corner3 decide settings by the rule written
# before them (docs/RESULTS.md, "Plain Actions and plain Ψ in the answer's pool"). The paper's BEST-φ
# is PAPER_ANSWER.
DEFAULT_ANSWER, DEFAULT_PREDICTOR = "best-of-all-with-estimates", "gp"
# Partitions each inner-CV choice averages over: with 8 training policies one partition's regret@1 is
# a coin toss between candidates; 10 was decided by the rule written first ("A steadier pick").
DEFAULT_INNER_REPEATS = 10
# Keep the team's own estimate (an estimate's order) within one standard error of the best candidate:
# decided on window-open and push @corner3 by the rule written first ("Keep the team's own estimate").
DEFAULT_PREFER_ESTIMATES = True
# ... within how many standard errors (Breiman's rule: 1); 2 was rejected by the rule written first
# (docs/RESULTS.md, "Keep the validation error's order unless another candidate beats it by two ...").
DEFAULT_PREFER_MARGIN = 1.0
# How the answer's inner CV scores a candidate: mean regret@1 over its held-out folds of 2-3 policies, or
# ρ − regret@1 of each partition's held-out predictions of all the training policies at once ("pooled",
# decided on the five earlier decide settings by the rule written first: "Judge each candidate on all ...").
INNER_CRITERIA = ("regret_at_1", "pooled")
DEFAULT_INNER_CRITERION = "pooled"
# Which action error's order the answer ranks by where both are stored: the time-weighted one (decided by
# the rule written first, "A validation error weighted where the demonstrator's actions change") or the
# plain one (the choice before; the weighted row is then left out of the table).
ACTION_ERRORS = ("time-weighted", "plain")
DEFAULT_ACTION_ERROR = "time-weighted"
# Order the answer's predictions by a weighted mean of their rank and the action error's rank (the
# time-weighted error's where stored: ``error_order``), the answer's values kept; the weight is the error's
# share (0: the answer's own order). Half and half was chosen on six Metaworld tasks drawn at random, then
# 2/3 on six more, each by the rule written first (docs/RESULTS.md, "The answer's order averaged with the
# validation error's", "More weight on the validation error's rank").
DEFAULT_ERROR_RANK_WEIGHT = 2 / 3
PAPER_ANSWER = {"answer": "best-phi", "predictor": "ridge", "error_rank_weight": 0.0}
# Baseline rows whose ridge (α, scaling) is chosen by inner CV (``tuned_cross_validate``): a baseline
# that a plain ridge with another α beats is no baseline. The Ψ rows keep the paper's fixed α.
TUNED_ALPHAS = (0.1, 1.0, 10.0, 100.0)
# map(fn, splits) -> fn(split) for each, in order: the builtin, or one that spreads the folds over processes
FoldMap = Callable[[Callable, Iterable], Iterable]


@dataclass(frozen=True, order=True)
class PsiLabel:
    """One Ψ representation by what it is: its encoder and variant ("phi", or "delta" for Δφ).

    ``key`` ("random/delta") is how configs, features and the catalog name it; ``row`` ("π2vec
    Δrandom") and ``offline_row`` ("offline Δrandom") are its rows in the study table."""

    encoder: str
    variant: str

    @classmethod
    def parse(cls, key: str) -> "PsiLabel":
        encoder, separator, variant = key.partition("/")
        if not (encoder and separator and variant):
            raise ValueError(f"Ψ label {key!r} must be '<encoder>/<variant>', e.g. 'random/delta'")
        return cls(encoder, variant)

    @property
    def key(self) -> str:
        return f"{self.encoder}/{self.variant}"

    @property
    def short(self) -> str:
        return f"{'Δ' if self.variant == 'delta' else ''}{self.encoder}"

    @property
    def row(self) -> str:
        return f"π2vec {self.short}"

    @property
    def offline_row(self) -> str:
        return f"offline {self.short}"


@dataclass(frozen=True)
class StudyConfig:
    """Outer CV (folds, repeats, seed), the ridge's alpha, the answer rule (a key of ANSWERS) and
    its predictor (PREDICTORS); ``inner_repeats``: the shuffled partitions each inner-CV choice (the
    answer's representation, the tuned baselines' ridge) averages over; ``prefer_estimates``: the
    answer keeps an estimate's own order (ESTIMATE_ORDERS) within one standard error of the best
    candidate's inner score (``select_representation``'s ``prefer``), ``prefer_margin`` standard errors
    (one: Breiman's rule); ``inner_criterion``: how the
    answer's inner CV scores a candidate (INNER_CRITERIA; the tuned baselines keep NMAE);
    ``action_error``: which action error the answer ranks by (ACTION_ERRORS); ``error_rank_weight``: the
    answer's predictions put in the order of a mean of their rank and the action error's, the error's
    rank weighing this much (0: the answer's own order; ``averaged_order``), in its cross-validated row
    and in the ranking of new policies alike."""

    folds: int = 3
    repeats: int = 10
    seed: int = 0
    alpha: float = 1.0
    answer: str = DEFAULT_ANSWER
    predictor: str = DEFAULT_PREDICTOR
    inner_repeats: int = DEFAULT_INNER_REPEATS
    prefer_estimates: bool = DEFAULT_PREFER_ESTIMATES
    inner_criterion: str = DEFAULT_INNER_CRITERION
    action_error: str = DEFAULT_ACTION_ERROR
    prefer_margin: float = DEFAULT_PREFER_MARGIN
    error_rank_weight: float = DEFAULT_ERROR_RANK_WEIGHT

    def __post_init__(self) -> None:
        check_prefer_margin(self.prefer_margin)
        check_answer(self.answer, self.predictor)
        check_inner_cv(self.inner_repeats, self.inner_criterion)
        check_action_error(self.action_error)
        check_error_rank_weight(self.error_rank_weight)


def check_answer(answer: str, predictor: str, prefix: str = "") -> None:
    """Raise ValueError naming the (prefixed) key when the answer rule or predictor is unknown."""
    if answer not in ANSWERS:
        raise ValueError(f"{prefix}answer={answer!r}: choose one of {sorted(ANSWERS)}")
    if predictor not in PREDICTORS:
        raise ValueError(f"{prefix}predictor={predictor!r}: choose one of {list(PREDICTORS)}")


def check_prefer_margin(prefer_margin: float, prefix: str = "") -> None:
    """Raise ValueError naming the (prefixed) key when the preference's margin is negative."""
    if not prefer_margin >= 0:
        raise ValueError(f"{prefix}prefer_margin={prefer_margin}: standard errors, must be >= 0 (1: Breiman's rule)")


def check_action_error(action_error: str, prefix: str = "") -> None:
    """Raise ValueError naming the (prefixed) key when the action error is not one of ACTION_ERRORS."""
    if action_error not in ACTION_ERRORS:
        raise ValueError(f"{prefix}action_error={action_error!r}: choose one of {list(ACTION_ERRORS)}")


def check_error_rank_weight(weight: float, prefix: str = "") -> None:
    """Raise ValueError naming the (prefixed) key when the error's share of the averaged rank is not in [0, 1]."""
    if not 0.0 <= weight <= 1.0:
        raise ValueError(f"{prefix}error_rank_weight={weight}: the action error's share of each policy's rank, in "
                         "[0, 1] (0: the answer's own order, 0.5: half and half, 1: the error's order)")


def check_inner_cv(inner_repeats: int, inner_criterion: str, prefix: str = "") -> None:
    """Raise ValueError naming the (prefixed) key when the inner CV's partitions or criterion are impossible."""
    if inner_repeats < 1:
        raise ValueError(f"{prefix}inner_repeats={inner_repeats}: must be at least 1")
    if inner_criterion not in INNER_CRITERIA:
        raise ValueError(f"{prefix}inner_criterion={inner_criterion!r}: choose one of {list(INNER_CRITERIA)}")
    if inner_criterion == "pooled" and inner_repeats < 2:
        raise ValueError(f"{prefix}inner_criterion='pooled' with {prefix}inner_repeats={inner_repeats}: its margin is "
                         "the spread over partitions; use inner_repeats >= 2 or inner_criterion = 'regret_at_1'")


def answer_row(answer: str, predictor: str = "ridge") -> str:
    """The study-table row of the product's answer (BEST-φ's own row for the paper's rule)."""
    if (answer, predictor) == ("best-phi", "ridge"):
        return BEST_PHI
    return f"π2vec answer ({answer}{', GP mean' if predictor == 'gp' else ''})"


def answer_pool(fitted: Mapping[str, np.ndarray], new: Mapping[str, np.ndarray], psi_names: tuple[str, ...],
                answer: str) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], tuple[str, ...]]:
    """(fitted, new, candidates) for ``answer``: the joined representations it needs are added.

    Without any Ψ, or without Actions where the rule needs it, the pool falls back to what exists
    (Actions alone when there is no Ψ). The WITH_ESTIMATES rules add the ESTIMATE_ORDERS columns of
    the estimates present (from their fitted 1-d rows). "best-averaged-with-action-mse" is
    "best-of-all-with-estimates" with every candidate but the estimates' orders averaged with the action
    error's order (the time-weighted one's where it is there, ``with_anchored``); without action MSE it is
    "best-of-all-with-estimates"."""
    if answer not in ANSWERS:
        raise ValueError(f"answer={answer!r}: choose one of {sorted(ANSWERS)}")
    fitted, new = dict(fitted), dict(new)
    has_actions = ACTIONS in fitted
    fallback = (ACTIONS,) if has_actions else ()
    joins: tuple[str, ...] = ()
    if answer in ("best-joined", "best-of-all", "best-with-baselines", *WITH_ESTIMATES) and has_actions and psi_names:
        fitted, new = with_joined(fitted, new, psi_names, ACTIONS)
        joins = tuple(name + JOINED for name in psi_names)
    actions = (ACTIONS,) if has_actions and answer in ("best-phi-or-actions", "best-of-all", *WITH_ESTIMATES[1:]) else ()
    baselines = tuple(name for name in TUNED_BASELINES if name in fitted)
    orders: tuple[str, ...] = ()
    if answer in WITH_ESTIMATES:
        for name, (column, sign) in ESTIMATE_ORDERS.items():
            # a replacement must rank the new policies too, else the order it replaces stays
            if column in fitted and not (new and name in REPLACED_ORDERS.values() and column not in new):
                fitted[name] = sign * fitted[column]
                if column in new:
                    new[name] = sign * new[column]
                orders += (name,)
        orders = tuple(name for name in orders if REPLACED_ORDERS.get(name) not in orders)
    pool = {"best-phi": psi_names, "best-phi-or-actions": psi_names + actions, "best-joined": joins or psi_names,
            "best-of-all": psi_names + actions + joins, "best-with-baselines": (joins or psi_names) + baselines,
            "best-with-estimates": (joins or psi_names or fallback) + orders,
            "best-of-all-with-estimates": psi_names + actions + joins + orders,
            "best-averaged-with-action-mse": psi_names + actions + joins + orders}[answer]
    error_order = next((name for name in (WEIGHTED_ACTION_MSE_ORDER, ACTION_MSE_ORDER) if name in orders), None)
    if answer == "best-averaged-with-action-mse" and error_order and (error_order in new or not new):
        fitted, new = with_anchored(fitted, new, psi_names + actions + joins, error_order)
        pool = tuple(name + ANCHORED for name in psi_names + actions + joins) + orders
    return fitted, new, pool or (ACTIONS,)


def candidate_regressions(names, config: StudyConfig) -> dict[str, RegressionConfig]:
    """Each candidate's regressor: the ridge of the study, MONOTONE_LINE for an estimate's order, or the
    ridge averaged with action MSE's line for an anchored candidate (``ANCHORED``)."""
    return {name: MONOTONE_LINE if name in ESTIMATE_ORDERS else
            RegressionConfig(alpha=config.alpha, anchored=is_anchored(name)) for name in names}


def is_anchored(name: str) -> bool:
    """Whether the candidate is another averaged with action MSE's order (``with_anchored``)."""
    return name.endswith(ANCHORED)


def is_linear_only(name: str) -> bool:
    """Whether the candidate predicts by its own linear fit, never by the GP: an estimate's order or an
    anchored candidate (the GP's mean would lose the estimate's calibrated half)."""
    return name in ESTIMATE_ORDERS or is_anchored(name)


def run_study(
    values: np.ndarray,
    fitted: Mapping[str, np.ndarray],
    best_phi_candidates: tuple[str, ...],
    unfitted: Mapping[str, np.ndarray],
    config: StudyConfig,
    answer_candidates: tuple[str, ...] = (),
    evidence: Evidence | None = None,
    memo: MutableMapping[str, CVResult] | None = None,
    map_folds: FoldMap = map,
) -> dict[str, CVResult]:
    """Cross-validate every representation on the measured policies.

    Args:
      values: [P] measured returns.
      fitted: name -> [P, D] representations regressed to returns (Actions, each Ψ).
      best_phi_candidates: names in ``fitted`` that BEST-φ chooses among.
      answer_candidates: names the product's answer chooses among (``answer_pool``); its row is
        added unless the answer is BEST-φ with the ridge.
      evidence: episode counts and variance behind ``values`` (for the GP predictor; default one
        measurement each, noise fitted).
      unfitted: name -> [P] value estimates scored as they are (FQE, fully offline).
      config: folds, repeats, seed, ridge alpha.
      memo: row key -> CVResult of an earlier study (``study_row_key``): a fitted row whose inputs
        are unchanged is taken from it, and every row computed here is added to it. Adding an
        unmeasured policy leaves Actions, each Ψ, the baselines and BEST-φ unchanged; the ⊕ rows
        and the answer (standardised over every policy) are recomputed.
      map_folds: how the GP answer's folds run (``gp_answer_cross_validate``); default in this thread.

    Returns:
      name -> CVResult, in table order.
    """
    regression = RegressionConfig(alpha=config.alpha)
    evidence = evidence or Evidence(np.ones(len(values), int), values)

    def row(kind: str, matrices: dict[str, np.ndarray], compute) -> CVResult:
        key = study_row_key(kind, matrices, values, evidence, config) if memo is not None else None
        if key is not None:
            try:
                return memo[key]
            except KeyError:
                pass
        result = compute()
        if key is not None:
            memo[key] = result
        return result

    results = {
        name: (row("tuned", {name: rep}, lambda rep=rep: tuned_cross_validate(rep, values, config))
               if name in TUNED_BASELINES else
               row("ridge", {name: rep}, lambda rep=rep: cross_validate(rep, values, config.folds, config.repeats,
                                                                        config.seed, regression)))
        for name, rep in fitted.items()  # estimates' rows are the no-fit ones; an order's own column has none
        if not is_linear_only(name) and name != WEIGHTED_ACTION_MSE_COLUMN
    }
    if len(best_phi_candidates) > 1:
        candidates = {n: fitted[n] for n in best_phi_candidates}
        results[BEST_PHI] = row("best-phi", candidates, lambda: best_phi_cross_validate(  # picks as the ranking does
            candidates, values, config.folds, config.repeats, config.seed, regression, inner_repeats=config.inner_repeats,
            criterion=config.inner_criterion))
    answer = answer_row(config.answer, config.predictor)
    if answer != BEST_PHI and answer_candidates:
        pool = {n: fitted[n] for n in answer_candidates}
        if config.predictor == "gp":
            results[answer] = row("gp-answer", pool, lambda: gp_answer_cross_validate(pool, evidence, config, map_folds))
        elif len(pool) > 1:
            results[answer] = row("best-phi", pool, lambda: best_phi_cross_validate(
                pool, values, config.folds, config.repeats, config.seed, regression,
                inner_repeats=config.inner_repeats, criterion=config.inner_criterion,
                regressions=candidate_regressions(pool, config), prefer=preferred(pool, config),
                prefer_margin=config.prefer_margin))
    error = error_order(unfitted)
    if answer in results and averages_with_error(config) and error is not None:
        results[answer] = averaged_cross_validate(results[answer], error, values, config)
    for name, estimate in unfitted.items():
        results[name] = score_predictions(estimate, values, config.folds, config.repeats, config.seed)
    return results


def averages_with_error(config: StudyConfig) -> bool:
    """Whether the answer's order is averaged with the action error's: asked for, and the answer is not
    the paper's BEST-φ (that row stays the paper's) nor "best-averaged-with-action-mse" (its candidates are
    averaged with that error already; a second time would count the error twice)."""
    return (config.error_rank_weight > 0 and config.answer != "best-averaged-with-action-mse"
            and answer_row(config.answer, config.predictor) != BEST_PHI)


# the log action error columns the answer's order may be averaged with, preferred first, and what a reader calls them
ERROR_COLUMNS = {WEIGHTED_ACTION_MSE_COLUMN: "time-weighted action MSE", ACTION_MSE_FIT: "action MSE"}


def error_column(representations: Mapping[str, np.ndarray]) -> str | None:
    """The log action error column (lower = better) that ``error_order``'s estimate comes from, among
    ``representations``: the time-weighted one's where it is there, else the plain one's, else None."""
    return next((n for n in ERROR_COLUMNS if n in representations), None)


def error_order(estimates: Mapping[str, np.ndarray]) -> np.ndarray | None:
    """The action error the answer's order is averaged with (higher = better): the time-weighted one
    where it is among ``estimates``, else the plain one, else None."""
    name = next((n for n in (WEIGHTED_ACTION_MSE, ACTION_MSE) if n in estimates), None)
    return None if name is None else np.asarray(estimates[name], dtype=np.float64)


def averaged_order(predicted: np.ndarray, error: np.ndarray, ties: np.ndarray | None = None,
                   weight: float = DEFAULT_ERROR_RANK_WEIGHT) -> tuple[np.ndarray, np.ndarray]:
    """(values, order) of policies ranked by the mean of their rank under ``predicted`` and under
    ``error`` (both higher = better), the error's rank weighing ``weight``: ``order`` lists them best
    first (equal means go by the prediction, then by ``ties``), ``values[i]`` is the prediction
    ``predicted`` would have to give policy i to rank it there (the predicted values, sorted into that
    order: the answer's own scale)."""
    predicted = np.asarray(predicted, dtype=np.float64)
    mean = (1 - weight) * average_ranks(predicted) + weight * average_ranks(np.asarray(error, dtype=np.float64))
    score = np.round(mean, 9)  # ranks are halves: a tie stays a tie whatever the weight's rounding
    keys = (predicted, score) if ties is None else (ties, predicted, score)
    worst_first = np.lexsort(keys)
    values = np.empty(len(predicted))
    values[worst_first] = np.sort(predicted)
    return values, worst_first[::-1]


def averaged_cross_validate(result: CVResult, error: np.ndarray, values: np.ndarray, config: StudyConfig) -> CVResult:
    """``result``'s out-of-fold predictions re-ordered within each held-out fold by ``averaged_order``
    with ``error`` ([P], higher = better): the same folds, the same chosen representations."""
    splits = cv_splits(len(values), config.folds, config.repeats, config.seed)
    fold_of = {test.tobytes(): i for i, (_, test) in enumerate(splits)}

    def predict_fold(train, test):
        predicted = result.predictions[fold_of[test.tobytes()] // config.folds, test]
        return averaged_order(predicted, error[test], weight=config.error_rank_weight)[0]

    return collect_folds(values, splits, config.folds, predict_fold, result.chosen)


def study_row_key(kind: str, matrices: Mapping[str, np.ndarray], values: np.ndarray, evidence: Evidence,
                  config: StudyConfig) -> str:
    """What a cross-validated row depends on, hashed: its kind, its representations (names and exact
    values), the measured returns, counts and episode variance, and the study's settings."""
    digest = hashlib.sha256(f"{kind}\0{sorted(dataclasses.asdict(config).items())}\0{evidence.episode_variance!r}".encode())
    for array in (np.asarray(evidence.means, dtype=np.float64), np.asarray(evidence.counts, dtype=np.int64),
                  np.asarray(values, dtype=np.float64)):
        digest.update(np.ascontiguousarray(array).tobytes())
    for name in sorted(matrices):
        matrix = np.ascontiguousarray(matrices[name], dtype=np.float64)
        digest.update(f"\0{name}\0{matrix.shape}".encode())
        digest.update(matrix.tobytes())
    return digest.hexdigest()


def tuned_variants(representation: np.ndarray) -> dict[str, np.ndarray]:
    """The ridge settings a baseline's inner CV chooses among, as rescaled copies of its representation:
    a ridge with α = 1 on X/√a is the ridge with α = a on X; "std" standardises each dimension first
    (over the rows given: no returns are used)."""
    std = representation.std(axis=0)
    standardised = (representation - representation.mean(axis=0)) / np.where(std > 0, std, 1.0)
    return {f"{scale} α={alpha:g}": matrix / np.sqrt(alpha)
            for scale, matrix in (("raw", representation), ("std", standardised)) for alpha in TUNED_ALPHAS}


def tuned_cross_validate(representation: np.ndarray, values: np.ndarray, config: StudyConfig) -> CVResult:
    """A baseline fitted with the care the answer gets: per outer fold, its ridge's α and scaling are
    chosen by inner CV on the training policies (``tuned_variants``, by NMAE), then fitted there."""
    return best_phi_cross_validate(tuned_variants(representation), values, config.folds, config.repeats, config.seed,
                                   RegressionConfig(alpha=1.0), inner_repeats=config.inner_repeats, criterion="nmae")


def gp_answer_cross_validate(pool: Mapping[str, np.ndarray], evidence: Evidence, config: StudyConfig,
                             map_folds: FoldMap = map) -> CVResult:
    """The answer with the GP predictor, on the study's folds (``gp_answer_fold``); ``map_folds(fn, splits)``
    runs the folds, e.g. in worker processes (they are independent: the same result in any order)."""
    values = np.asarray(evidence.means, dtype=float)
    splits = cv_splits(len(values), config.folds, config.repeats, config.seed)
    outcomes = list(map_folds(functools.partial(gp_answer_fold, pool, evidence, config), splits))
    predictions = iter([prediction for _, prediction in outcomes])
    result = collect_folds(values, splits, config.folds, lambda train, test: next(predictions))
    return dataclasses.replace(result, chosen=tuple(name for name, _ in outcomes))


def gp_answer_fold(pool: Mapping[str, np.ndarray], evidence: Evidence, config: StudyConfig,
                   split: tuple[np.ndarray, np.ndarray]) -> tuple[str, np.ndarray]:
    """(representation, held-out prediction) of one fold: the representation is chosen as the ranking
    chooses it (``ranking_representation`` on the training policies), then the GP fitted on them
    predicts the held-out ones (one optimiser start: as the calibration check), or the ridge does
    where the GP's noise explains most of the returns (as ``rank_with_intervals``); an estimate's
    order (ESTIMATE_ORDERS) is predicted by its monotone line and an anchored candidate by its averaged
    fit, never by the GP."""
    train, test = split
    values = np.asarray(evidence.means, dtype=float)
    name = ranking_representation(values[train], {n: r[train] for n, r in pool.items()}, tuple(pool), config)
    if is_linear_only(name):  # from one training policy too: then its return
        regression = candidate_regressions((name,), config)[name]
        return name, fit_regressor(pool[name][train], values[train], regression).predict(pool[name][test])
    counts = np.array(evidence.counts)
    counts[test] = 0
    fitted = posterior(pool[name], Evidence(counts, values, evidence.episode_variance), None,
                       GPConfig(restarts=0, seed=config.seed))
    measured = np.flatnonzero(counts > 0)  # the posterior's leave-one-out order
    # a ridge needs 2 training policies: below that the GP's mean is the only prediction there is
    if len(measured) >= 2 and not gp_mean_ranks(fitted, pool[name][measured], values[measured], config.alpha):
        return name, predict_returns(pool[name][train], values[train], pool[name][test],
                                     RegressionConfig(alpha=config.alpha))
    return name, fitted.mean[test]


def gp_mean_ranks(post: Posterior, features: np.ndarray, values: np.ndarray, alpha: float) -> bool:
    """Whether the GP's mean, not the ridge, predicts the returns: only while its signal explains most
    of the measured returns (``Posterior.signal_dominates``) and its leave-one-out squared error on the
    measured policies is not above the ridge's (the ridge refitted without each policy in turn).

    A flat GP (a short length scale fitted to returns that carry no signal, or a noise term fitted to
    a heavy tail) reverts to the mean away from the measured policies and would rank by noise.

    Args:
      post: the GP posterior fitted on the measured policies (``features``, ``values``, in order).
      features: [M, D] the measured policies' representation; values: [M] their measured returns.
    """
    if not post.signal_dominates or post.loo_residuals is None or len(values) < MIN_POLICIES_TO_FIT:
        return False  # fewer than 3 measured: the GP is not fitted, its mean not identified
    regression = RegressionConfig(alpha=alpha)
    ridge = np.array([values[i] - predict_returns(np.delete(features, i, 0), np.delete(values, i), features[i:i + 1],
                                                  regression)[0] for i in range(len(values))])
    return float(np.mean(post.loo_residuals**2)) <= float(np.mean(ridge**2))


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
    return name, predict_returns(fitted[name], values, new[name], candidate_regressions((name,), config)[name])


def ranking_representation(values: np.ndarray, fitted: Mapping[str, np.ndarray], candidates: tuple[str, ...],
                           config: StudyConfig) -> str:
    """The candidate the ranking uses: the best inner-CV ``config.inner_criterion`` on the measured policies,
    over ``config.inner_repeats`` partitions (each candidate with its own regressor, ``candidate_regressions``)."""
    return select_representation({n: fitted[n] for n in candidates}, values, config.folds, config.seed,
                                 RegressionConfig(alpha=config.alpha), config.inner_repeats, config.inner_criterion,
                                 regressions=candidate_regressions(candidates, config),
                                 prefer=preferred(candidates, config), prefer_margin=config.prefer_margin)


def preferred(candidates, config: StudyConfig) -> tuple[str, ...]:
    """The candidates the pick keeps within one standard error, with prefer_estimates: those that rank by
    an estimate, its order alone or averaged with it (``is_linear_only``)."""
    return tuple(name for name in candidates if is_linear_only(name)) if config.prefer_estimates else ()


def join_blocks(blocks: list[np.ndarray]) -> np.ndarray:
    """One representation from several: each block standardised per dimension over the rows given and
    scaled by 1/√width, so every block weighs the same in a ridge fit whatever its width or scale.

    Uses no returns, so scaling over measured and unmeasured policies together leaks no labels.
    """
    parts = []
    for block in blocks:
        std = block.std(axis=0)
        parts.append((block - block.mean(axis=0)) / np.where(std > 0, std, 1.0) / np.sqrt(block.shape[1]))
    return np.concatenate(parts, axis=1)


def with_anchored(fitted: Mapping[str, np.ndarray], new: Mapping[str, np.ndarray], names: tuple[str, ...],
                  error_order: str = ACTION_MSE_ORDER) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """(fitted, new) plus ``<name> + action MSE`` for each of ``names``: its columns with the action
    error's order (``error_order``) appended as the last (the column ``RegressionConfig.anchored`` fits
    its line on)."""
    fitted_out, new_out = dict(fitted), dict(new)
    for name in names:
        fitted_out[name + ANCHORED] = np.concatenate([fitted[name], fitted[error_order]], axis=1)
        if new:
            new_out[name + ANCHORED] = np.concatenate([new[name], new[error_order]], axis=1)
    return fitted_out, new_out


def with_joined(fitted: Mapping[str, np.ndarray], new: Mapping[str, np.ndarray], psi_names: tuple[str, ...],
                actions: str) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """(fitted, new) plus ``<Ψ> ⊕ Actions`` for every Ψ in ``psi_names``.

    ``fitted``: measured policies' rows; ``new``: unmeasured ones' (may be empty). Blocks are
    scaled over both together (``join_blocks``), then split again."""
    fitted_out, new_out = dict(fitted), dict(new)
    measured = len(fitted[actions])
    for name in psi_names:
        stacked = [np.concatenate([fitted[n], new[n]]) if new else fitted[n] for n in (name, actions)]
        joined = join_blocks(stacked)
        fitted_out[name + JOINED] = joined[:measured]
        if new:
            new_out[name + JOINED] = joined[measured:]
    return fitted_out, new_out
