"""Performance prediction and its evaluation: regression, metrics, cross-validation, BEST-φ.

Metrics are computed on each held-out fold and normalised by the return range of the whole
policy set (max V − min V), following the π2vec paper (§4, Appendix "Metrics"):

- NMAE      = mean_i |V_i − V̂_i| / range
- regret@1  = (max_i V_i − V_j*) / range, j* = argmax_i V̂_i (ties: mean V over the tied j*)
- Spearman ρ and Pearson r between V and V̂ on the fold (NaN for a fold of one; 0 when either is constant)
- MMRV      = mean_i max_j |V_i − V_j| · [V̂ orders i, j unlike V] / range: the mean maximum rank
  violation of SimplerEnv (Li et al. 2024), each violation weighted by the return gap it costs
  (NaN for a fold of one)
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy import stats
from sklearn.model_selection import KFold

from pi2vec_core.validation import check_finite, check_rank

METRICS = ("nmae", "spearman", "regret_at_1", "pearson", "mmrv")


@dataclass(frozen=True)
class RegressionConfig:
    """Linear regressor from a representation to returns.

    Attributes:
      alpha: L2 penalty (ridge); 0 gives ordinary least squares.
      standardize: scale each representation dimension to unit variance first.
      monotone: the slope may not be negative (one dimension only): the predictions keep the
        representation's order, as a fixed estimate (higher = better) calibrated to returns.
      anchored: the mean of two fits, this ridge on every column but the last and the monotone line
        on the last (a fixed estimate's column, higher = better): a representation's prediction
        averaged with the estimate's. Still one linear function of the columns.
    """

    alpha: float = 1.0
    standardize: bool = False
    monotone: bool = False
    anchored: bool = False

    def __post_init__(self) -> None:
        if self.alpha < 0:
            raise ValueError(f"RegressionConfig.alpha={self.alpha}: must be >= 0")


@dataclass(frozen=True)
class MetricSummary:
    """Mean of a per-fold metric with a 95% Student-t interval over the folds that define it."""

    mean: float
    low: float
    high: float
    folds: int

    @property
    def half_width(self) -> float:
        return (self.high - self.low) / 2


@dataclass(frozen=True)
class CVResult:
    """Cross-validated metrics of one representation.

    Attributes:
      per_fold: metric name -> [F] value on each held-out fold (F = folds × repeats).
      summary: metric name -> MetricSummary.
      predictions: [R, P] out-of-fold prediction of every policy, per repeat.
      chosen: for BEST-φ, the representation picked in each outer fold; else empty.
    """

    per_fold: Mapping[str, np.ndarray]
    summary: Mapping[str, MetricSummary]
    predictions: np.ndarray
    chosen: tuple[str, ...] = ()


# ----------------------------------------------------------------------------- metrics


def _value_range(values: np.ndarray) -> float:
    spread = float(values.max() - values.min())
    if spread <= 0:
        raise ValueError("every policy has the same value: there is nothing to rank or normalise by")
    return spread


def nmae(values: np.ndarray, predictions: np.ndarray, value_range: float) -> float:
    """Normalised mean absolute error: mean |V − V̂| / value_range."""
    _check_pair(values, predictions)
    return float(np.mean(np.abs(values - predictions)) / value_range)


def regret_at_1(values: np.ndarray, predictions: np.ndarray, value_range: float) -> float:
    """(best true value − true value of the predicted best) / value_range.

    When several policies share the top prediction, the expected regret of picking one of
    them at random is returned.
    """
    _check_pair(values, predictions)
    top = predictions == predictions.max()
    return float((values.max() - values[top].mean()) / value_range)


def spearman(values: np.ndarray, predictions: np.ndarray) -> float:
    """Spearman rank correlation (ties get average ranks).

    NaN with fewer than two policies (undefined); 0.0 when either side is constant (no
    ranking information).
    """
    _check_pair(values, predictions)
    return _spearman(values, predictions)


def _spearman(values: np.ndarray, predictions: np.ndarray) -> float:
    if len(values) < 2:
        return float("nan")
    if np.ptp(values) == 0 or np.ptp(predictions) == 0:
        return 0.0
    return _correlation(average_ranks(values), average_ranks(predictions))  # scipy's spearmanr


SMALL_RANKS = 32  # up to this many values, ranks by pairwise comparison (O(n²), no sort)


def average_ranks(x: np.ndarray) -> np.ndarray:
    """Ranks 1..n, ties sharing their mean rank (scipy's rankdata "average", without its per-call overhead,
    which dominated the studies' inner cross-validation)."""
    if len(x) <= SMALL_RANKS:  # a held-out fold
        return pairwise_ranks(x)
    order = np.argsort(x, kind="mergesort")
    position = np.empty(len(x), dtype=np.intp)
    position[order] = np.arange(len(x))
    ordered = x[order]
    starts = np.r_[True, ordered[1:] != ordered[:-1]]
    group = np.cumsum(starts)[position]
    bounds = np.r_[np.flatnonzero(starts), len(x)]
    return 0.5 * (bounds[group] + bounds[group - 1] + 1)


def pairwise_ranks(x: np.ndarray) -> np.ndarray:
    """``average_ranks`` along the last axis by counting the smaller and the equal values (O(n²) memory)."""
    below, equal = x[..., None, :] < x[..., :, None], x[..., None, :] == x[..., :, None]
    return 1.0 + below.sum(axis=-1) + 0.5 * (equal.sum(axis=-1) - 1)


def pearson(values: np.ndarray, predictions: np.ndarray) -> float:
    """Pearson correlation; NaN with fewer than two policies, 0.0 when either side is constant."""
    _check_pair(values, predictions)
    if len(values) < 2:
        return float("nan")
    if np.ptp(values) == 0 or np.ptp(predictions) == 0:
        return 0.0
    return _correlation(values, predictions)


def _correlation(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson's r of two non-constant vectors (np.corrcoef's value at a third of its cost)."""
    a, b = a - a.mean(), b - b.mean()
    return float(np.clip(a @ b / np.sqrt((a @ a) * (b @ b)), -1.0, 1.0))


def mmrv(values: np.ndarray, predictions: np.ndarray, value_range: float) -> float:
    """Mean maximum rank violation / value_range; NaN with fewer than two policies.

    A pair (i, j) is violated when the predictions order it unlike the values; its cost is
    |V_i − V_j|. A tie in the predictions of two policies of different value counts for the better one.
    """
    _check_pair(values, predictions)
    if len(values) < 2:
        return float("nan")
    value_order = values[:, None] > values[None, :]
    predicted_order = predictions[:, None] > predictions[None, :]
    violations = np.abs(values[:, None] - values[None, :]) * (value_order != predicted_order)
    return float(violations.max(axis=1).mean() / value_range)


def fold_metrics(values: np.ndarray, predictions: np.ndarray, value_range: float) -> dict[str, float]:
    """Every metric of METRICS on one held-out fold."""
    return {
        "nmae": nmae(values, predictions, value_range),
        "spearman": spearman(values, predictions),
        "regret_at_1": regret_at_1(values, predictions, value_range),
        "pearson": pearson(values, predictions),
        "mmrv": mmrv(values, predictions, value_range),
    }


def summarise(per_fold: np.ndarray) -> MetricSummary:
    """Mean and 95% t-interval of the finite entries of ``per_fold``."""
    finite = per_fold[np.isfinite(per_fold)]
    if len(finite) == 0:
        return MetricSummary(float("nan"), float("nan"), float("nan"), 0)
    mean = float(finite.mean())
    if len(finite) == 1:
        return MetricSummary(mean, float("nan"), float("nan"), 1)
    half = float(_t_quantile(len(finite) - 1) * finite.std(ddof=1) / np.sqrt(len(finite)))
    return MetricSummary(mean, mean - half, mean + half, len(finite))


@functools.lru_cache(maxsize=None)
def _t_quantile(dof: int) -> float:
    return float(stats.t.ppf(0.975, dof))


def _check_pair(values: np.ndarray, predictions: np.ndarray) -> None:
    check_rank("values", values, 1)
    check_rank("predictions", predictions, 1)
    if len(values) != len(predictions):
        raise ValueError(f"values ({len(values)}) and predictions ({len(predictions)}) must have equal length")
    if len(values) == 0:
        raise ValueError("values is empty: a metric needs at least one policy")
    check_finite("values", values)
    check_finite("predictions", predictions)


# ----------------------------------------------------------------------------- regression


# A fixed estimate calibrated to returns: least squares on its one column, the slope not negative.
MONOTONE_LINE = RegressionConfig(alpha=0.0, monotone=True)


@dataclass(frozen=True)
class LinearFit:
    """V ≈ ⟨x, coef⟩ + intercept on the raw x, fitted by ``fit_regressor``."""

    coef: np.ndarray
    intercept: float

    def predict(self, representations: np.ndarray) -> np.ndarray:
        return representations @ self.coef + self.intercept


def fit_regressor(representations: np.ndarray, values: np.ndarray, config: RegressionConfig = RegressionConfig()) -> LinearFit:
    """Ridge with an unpenalised intercept (ordinary least squares, minimum norm, at α = 0): the model of
    scikit-learn's Ridge / LinearRegression (tests/test_evaluation.py checks it against them), in closed
    form because the studies fit it tens of thousands of times on a few policies, where scikit-learn's
    per-call checks cost 30× the solve. The smaller of the primal and dual systems is solved."""
    x = np.asarray(representations, dtype=np.float64)
    y = np.asarray(values, dtype=np.float64)
    if config.anchored:
        if x.ndim != 2 or x.shape[1] < 2:
            raise ValueError(f"an anchored fit takes a representation and an estimate's column ([P, D + 1]), "
                             f"got shape {x.shape}")
        ridge = fit_regressor(x[:, :-1], y, dataclasses.replace(config, anchored=False))
        line = fit_regressor(x[:, -1:], y, MONOTONE_LINE)
        return LinearFit(np.concatenate([ridge.coef, line.coef]) / 2, (ridge.intercept + line.intercept) / 2)
    if config.monotone and (x.ndim != 2 or x.shape[1] != 1):
        raise ValueError(f"a monotone fit takes one column ([P, 1]), got shape {x.shape}: fit a fixed estimate's column")
    mean = x.mean(axis=0)
    scale = np.ones(x.shape[1])
    if config.standardize:  # as StandardScaler: a column constant up to rounding is left unscaled
        var, n, eps = x.var(axis=0), len(x), np.finfo(np.float64).eps
        scale = np.where(var <= n * eps * var + (n * mean * eps) ** 2, 1.0, np.sqrt(var))
    centred, target = (x - mean) / scale, y - y.mean()
    if config.alpha == 0:
        coef = np.linalg.lstsq(centred, target, rcond=None)[0]
    elif centred.shape[0] < centred.shape[1]:
        coef = centred.T @ np.linalg.solve(centred @ centred.T + config.alpha * np.eye(len(centred)), target)
    else:
        coef = np.linalg.solve(centred.T @ centred + config.alpha * np.eye(centred.shape[1]), centred.T @ target)
    if config.monotone:  # 1-d: the constrained least squares is the unconstrained slope clipped at 0
        coef = np.maximum(coef, 0.0)
    coef = coef / scale  # back to the raw x: the same predictions, one matrix product
    return LinearFit(coef, float(y.mean() - mean @ coef))


def predict_returns(
    train_representations: np.ndarray,
    train_values: np.ndarray,
    new_representations: np.ndarray,
    config: RegressionConfig = RegressionConfig(),
) -> np.ndarray:
    """Fit on policies with measured returns, predict the returns of new ones.

    Args:
      train_representations: [P, D] of measured policies.
      train_values: [P] their returns.
      new_representations: [Q, D] of unmeasured policies.

    Returns:
      [Q] predicted returns.
    """
    _check_training_set(train_representations, train_values, min_policies=2)
    check_rank("new_representations", new_representations, 2)
    check_finite("new_representations", new_representations)
    if new_representations.shape[1] != train_representations.shape[1]:
        raise ValueError(
            f"new_representations has width {new_representations.shape[1]}, "
            f"the training set {train_representations.shape[1]}: use the same representation for both"
        )
    if len(new_representations) == 0:
        return np.zeros(0)
    return fit_regressor(train_representations, train_values, config).predict(new_representations)


def _check_training_set(representations: np.ndarray, values: np.ndarray, min_policies: int) -> None:
    check_rank("representations", representations, 2)
    check_rank("values", values, 1)
    if len(representations) != len(values):
        raise ValueError(
            f"representations has {len(representations)} policies but values has {len(values)}: one value per policy"
        )
    if len(values) < min_policies:
        raise ValueError(f"{len(values)} policies given; at least {min_policies} are needed")
    check_finite("representations", representations)
    check_finite("values", values)


# ----------------------------------------------------------------------------- cross-validation


def cv_splits(num_policies: int, folds: int, repeats: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """(train, test) index pairs: ``repeats`` shuffled K-fold partitions, seeded ``seed + r``."""
    if folds < 2:
        raise ValueError(f"folds={folds}: cross-validation needs at least 2 folds")
    if repeats < 1:
        raise ValueError(f"repeats={repeats}: must be at least 1")
    if num_policies < folds:
        raise ValueError(
            f"{num_policies} policies cannot be split into {folds} folds: lower folds to at most {num_policies} or add policies"
        )
    return list(_kfold_splits(num_policies, folds, repeats, seed))


@functools.lru_cache(maxsize=256)
def _kfold_splits(num_policies: int, folds: int, repeats: int, seed: int) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    splits = []
    for repeat in range(repeats):
        splitter = KFold(n_splits=folds, shuffle=True, random_state=seed + repeat)
        for train, test in splitter.split(np.arange(num_policies)):
            train.setflags(write=False)  # shared between calls
            test.setflags(write=False)
            splits.append((train, test))
    return tuple(splits)


def collect_folds(values, splits, folds, predict_fold, chosen=()) -> CVResult:
    """Metrics of ``predict_fold(train, test) -> [len(test)]`` on each split, as a CVResult."""
    value_range = _value_range(values)
    repeats = len(splits) // folds
    predictions = np.full((repeats, len(values)), np.nan)
    per_fold = {name: [] for name in METRICS}
    for i, (train, test) in enumerate(splits):
        fold_prediction = predict_fold(train, test)
        predictions[i // folds, test] = fold_prediction
        for name, value in fold_metrics(values[test], fold_prediction, value_range).items():
            per_fold[name].append(value)
    arrays = {name: np.asarray(v, dtype=float) for name, v in per_fold.items()}
    return CVResult(arrays, {name: summarise(a) for name, a in arrays.items()}, predictions, tuple(chosen))


def cross_validate(
    representations: np.ndarray,
    values: np.ndarray,
    folds: int = 3,
    repeats: int = 1,
    seed: int = 0,
    regression: RegressionConfig = RegressionConfig(),
) -> CVResult:
    """K-fold cross-validated prediction of returns from a representation.

    Args:
      representations: [P, D] one vector per policy (Ψ, actions, ...).
      values: [P] measured returns.
      folds: K (paper: 3).
      repeats: independent shuffled partitions.
      seed: partition seed (the same seed gives the same folds for every representation).
      regression: the linear model.

    Returns:
      CVResult with every metric of METRICS per fold and their means with 95% intervals.
    """
    _check_training_set(representations, values, min_policies=2)
    splits = cv_splits(len(values), folds, repeats, seed)

    def predict_fold(train, test):
        return fit_regressor(representations[train], values[train], regression).predict(representations[test])

    return collect_folds(values, splits, folds, predict_fold)


def score_predictions(
    predictions: np.ndarray, values: np.ndarray, folds: int = 3, repeats: int = 1, seed: int = 0
) -> CVResult:
    """Fold metrics of fixed value estimates (an OPE method such as FQE: nothing is fitted).

    Uses the same folds as ``cross_validate`` with the same arguments, so the numbers are
    comparable.
    """
    _check_pair(values, predictions)
    splits = cv_splits(len(values), folds, repeats, seed)
    return collect_folds(values, splits, folds, lambda train, test: predictions[test])


SELECTION_CRITERIA = ("regret_at_1", "spearman", "nmae", "pooled")


def select_representation(
    representations: Mapping[str, np.ndarray],
    values: np.ndarray,
    folds: int = 3,
    seed: int = 0,
    regression: RegressionConfig = RegressionConfig(),
    repeats: int = 1,
    criterion: str = "regret_at_1",
    regressions: Mapping[str, RegressionConfig] | None = None,
    prefer: tuple[str, ...] = (),
    prefer_margin: float = 1.0,
) -> str:
    """The candidate with the best K-fold ``criterion`` on these policies, over ``repeats`` shuffles;
    ``regressions``: name -> the regressor of that candidate, where it is not ``regression``.

    ``prefer``: simpler candidates (Breiman's one-standard-error rule): when the best is not one of
    them, the best of those within ``prefer_margin`` standard errors (one by default) of the best's
    score is returned instead: its
    mean inner regret@1 and the standard error over its inner folds, or with "pooled" its pooled
    score and the standard error over the partitions ("pooled" needs ``repeats`` ≥ 2; with as many
    folds as policies every partition is the same, so there is no margin and only a tie is kept).

    criterion "regret_at_1": lowest regret@1 (ties: higher ρ, then name); "spearman": highest ρ
    (ties: lower regret@1, then name); "nmae": lowest NMAE (defined on folds of one policy too,
    so ``folds`` may be the number of policies: leave-one-out); "pooled": highest ρ − regret@1 of
    each partition's held-out predictions of all the policies together (``inner_scores``), whose
    standard error over the partitions is then the preference's margin. With too few policies or
    values all equal there is nothing to compare: the first name wins.
    """
    if not representations:
        raise ValueError("representations is empty: there is nothing to select from")
    if criterion not in SELECTION_CRITERIA:
        raise ValueError(f"criterion={criterion!r}: choose one of {SELECTION_CRITERIA}")
    if criterion == "pooled" and repeats < 2:
        raise ValueError(f"criterion='pooled' with repeats={repeats}: its margin is the spread over partitions, "
                         "use at least 2")
    names = sorted(representations)
    k = min(folds, len(values))
    if k < 2 or np.ptp(values) == 0:
        return names[0]
    splits = cv_splits(len(values), k, repeats, seed)
    keys, scores = {}, {}
    for name in names:
        try:  # as cross_validate would: NaN scores would make any name the minimum
            _check_training_set(representations[name], values, min_policies=2)
        except ValueError as error:
            raise ValueError(f"representation {name!r}: {error}") from None
        scores[name] = inner = inner_scores(representations[name], values, splits,
                                            (regressions or {}).get(name, regression),
                                            partition_size=k if criterion == "pooled" else None)
        regret, rho = inner["regret_at_1"], -np.nan_to_num(inner["spearman"])
        keys[name] = ((-inner["pooled"], regret, rho) if criterion == "pooled" else
                      {"regret_at_1": (regret, rho), "spearman": (rho, regret), "nmae": (inner["nmae"], regret)}[criterion])
    best_name = min(names, key=lambda name: keys[name])  # the first of equal keys: by name
    if best_name in prefer:
        return best_name
    # Lower is better on the criterion's own scale: regret@1, or minus the pooled score.
    score, margin = ("pooled", -1.0) if criterion == "pooled" else ("regret_at_1", 1.0)
    limit = margin * scores[best_name][score] + prefer_margin * np.nan_to_num(scores[best_name][f"{score}_se"])
    close = [name for name in names if name in prefer and margin * scores[name][score] <= limit]
    return min(close, key=lambda name: keys[name]) if close else best_name


def inner_scores(representations: np.ndarray, values: np.ndarray, splits, regression: RegressionConfig,
                 partition_size: int | None = None) -> dict[str, float]:
    """The selection's criteria, each a mean over the held-out folds of ``splits`` as ``cross_validate``'s
    summary has it (NaN folds left out), and regret@1's standard error over the folds
    ("regret_at_1_se"), without the other metrics and the intervals: every inner-CV
    choice runs this on each candidate for each outer fold, tens of thousands of fits a study. Splits
    of equal sizes are fitted and scored as one batch (``_batched_ridge``).

    ``partition_size``: when ``splits`` are whole partitions of that many folds each (``cv_splits``),
    also "pooled": the mean over partitions of ρ − regret@1 of the partition's held-out predictions of
    every policy together, and "pooled_se", its standard error over the partitions."""
    value_range = _value_range(values)
    pooled = None
    if partition_size is not None:
        if len(splits) % partition_size:
            raise ValueError(f"{len(splits)} splits are not whole partitions of {partition_size} folds")
        pooled = np.full((len(splits) // partition_size, len(values)), np.nan)
    groups: dict[tuple[int, int], list[int]] = {}
    for i, (train, test) in enumerate(splits):
        groups.setdefault((len(train), len(test)), []).append(i)
    scores = {name: np.empty(len(splits)) for name in ("nmae", "spearman", "regret_at_1")}
    for members in groups.values():
        train = np.stack([splits[i][0] for i in members])
        test = np.stack([splits[i][1] for i in members])
        predictions = _batched_ridge(representations[train], values[train], representations[test], regression)
        held_out = values[test]
        scores["nmae"][members] = np.abs(held_out - predictions).mean(axis=1) / value_range
        top = predictions == predictions.max(axis=1, keepdims=True)
        best_picked = (held_out * top).sum(axis=1) / top.sum(axis=1)
        scores["regret_at_1"][members] = (held_out.max(axis=1) - best_picked) / value_range
        scores["spearman"][members] = _batched_spearman(held_out, predictions)
        if pooled is not None:
            pooled[np.asarray(members)[:, None] // partition_size, test] = predictions
    means = {}
    for name, per_fold in scores.items():
        finite = per_fold[np.isfinite(per_fold)]
        means[name] = float(finite.mean()) if len(finite) else float("nan")
    regret = scores["regret_at_1"]
    means["regret_at_1_se"] = float(regret.std(ddof=1) / np.sqrt(len(regret))) if len(regret) > 1 else float("nan")
    if pooled is not None:
        if np.isnan(pooled).any():
            raise ValueError("the splits' held-out folds do not cover every policy once per partition")
        every = np.broadcast_to(values, pooled.shape)
        top = pooled == pooled.max(axis=1, keepdims=True)
        regret_pooled = (values.max() - (every * top).sum(axis=1) / top.sum(axis=1)) / value_range
        per_partition = _batched_spearman(every, pooled) - regret_pooled
        means["pooled"] = float(per_partition.mean())
        means["pooled_se"] = (float(per_partition.std(ddof=1) / np.sqrt(len(per_partition)))
                              if len(per_partition) > 1 else float("nan"))
    return means


def _batched_ridge(train_x: np.ndarray, train_y: np.ndarray, test_x: np.ndarray, config: RegressionConfig) -> np.ndarray:
    """``fit_regressor(train_x[s], train_y[s], config).predict(test_x[s])`` for every s of a batch [S, n, D]."""
    if config.anchored:
        ridge = _batched_ridge(train_x[..., :-1], train_y, test_x[..., :-1], dataclasses.replace(config, anchored=False))
        return (ridge + _batched_ridge(train_x[..., -1:], train_y, test_x[..., -1:], MONOTONE_LINE)) / 2
    mean = train_x.mean(axis=1, keepdims=True)
    scale = np.ones_like(mean)
    if config.standardize:
        var, n, eps = train_x.var(axis=1, keepdims=True), train_x.shape[1], np.finfo(np.float64).eps
        scale = np.where(var <= n * eps * var + (n * mean * eps) ** 2, 1.0, np.sqrt(var))
    centred = (train_x - mean) / scale
    target = train_y - train_y.mean(axis=1, keepdims=True)
    n, d = centred.shape[1:]
    if config.alpha == 0 and d == 1:  # least squares on one column (min norm: 0 on a constant one)
        xx, xy = (centred[..., 0] ** 2).sum(axis=1), (centred[..., 0] * target).sum(axis=1)
        coef = np.where(xx > 0, xy / np.where(xx > 0, xx, 1.0), 0.0)[:, None]
    elif config.alpha == 0:
        coef = np.stack([np.linalg.lstsq(c, y, rcond=None)[0] for c, y in zip(centred, target)])
    elif n < d:
        gram = centred @ centred.transpose(0, 2, 1) + config.alpha * np.eye(n)
        coef = (centred.transpose(0, 2, 1) @ np.linalg.solve(gram, target[..., None]))[..., 0]
    else:
        gram = centred.transpose(0, 2, 1) @ centred + config.alpha * np.eye(d)
        coef = np.linalg.solve(gram, (centred.transpose(0, 2, 1) @ target[..., None]))[..., 0]
    if config.monotone:
        coef = np.maximum(coef, 0.0)
    coef = coef / scale[:, 0, :]
    intercept = train_y.mean(axis=1) - (mean[:, 0, :] * coef).sum(axis=1)
    return (test_x @ coef[..., None])[..., 0] + intercept[:, None]


def _batched_spearman(values: np.ndarray, predictions: np.ndarray) -> np.ndarray:
    """``spearman`` of each row pair of [S, m]: NaN below 2 policies, 0.0 where a side is constant."""
    if values.shape[1] < 2:
        return np.full(len(values), np.nan)
    a, b = pairwise_ranks(values), pairwise_ranks(predictions)
    a, b = a - a.mean(axis=1, keepdims=True), b - b.mean(axis=1, keepdims=True)
    denominator = np.sqrt((a * a).sum(axis=1) * (b * b).sum(axis=1))
    constant = (np.ptp(values, axis=1) == 0) | (np.ptp(predictions, axis=1) == 0)
    rho = np.clip((a * b).sum(axis=1) / np.where(constant, 1.0, denominator), -1.0, 1.0)
    return np.where(constant, 0.0, rho)


def best_phi_cross_validate(
    representations: Mapping[str, np.ndarray],
    values: np.ndarray,
    folds: int = 3,
    repeats: int = 1,
    seed: int = 0,
    regression: RegressionConfig = RegressionConfig(),
    inner_folds: int = 3,
    inner_repeats: int = 1,
    criterion: str = "regret_at_1",
    regressions: Mapping[str, RegressionConfig] | None = None,
    prefer: tuple[str, ...] = (),
    prefer_margin: float = 1.0,
) -> CVResult:
    """BEST-φ: per outer fold, pick the representation with the best inner-CV ``criterion``.

    The choice uses only the outer training policies (inner K-fold on them; ties broken by
    higher Spearman, then by name), so the held-out fold never informs it.

    Args:
      representations: name -> [P, D_name], the candidates (e.g. one Ψ per encoder).
      values: [P] returns.
      inner_folds: folds of the inner cross-validation (capped by the training-set size).
      inner_repeats, criterion, regressions, prefer, prefer_margin: see ``select_representation``.

    Returns:
      CVResult; ``chosen`` lists the representation used in each outer fold.
    """
    if not representations:
        raise ValueError("representations is empty: BEST-φ needs at least one candidate")
    for name, rep in representations.items():
        try:
            _check_training_set(rep, values, min_policies=2)
        except ValueError as error:
            raise ValueError(f"representation {name!r}: {error}") from None
    splits = cv_splits(len(values), folds, repeats, seed)
    chosen: list[str] = []

    def predict_fold(train, test):
        name = select_representation(
            {n: r[train] for n, r in representations.items()}, values[train], inner_folds, seed, regression,
            inner_repeats, criterion, regressions, prefer, prefer_margin,
        )
        chosen.append(name)
        rep = representations[name]
        return fit_regressor(rep[train], values[train], (regressions or {}).get(name, regression)).predict(rep[test])

    result = collect_folds(values, splits, folds, predict_fold)
    return dataclasses.replace(result, chosen=tuple(chosen))


# ----------------------------------------------------------------------------- fully offline


def fit_reward_weights(cumulants: np.ndarray, rewards: np.ndarray, alpha: float = 1e-3) -> tuple[np.ndarray, float]:
    """Fit r ≈ ⟨c, w⟩ + b on the dataset (c: the transition features ψ was trained on).

    Args:
      cumulants: [T, N] transition features of the dataset.
      rewards: [T] rewards.
      alpha: ridge penalty.

    Returns:
      (w [N], b).
    """
    _check_training_set(cumulants, rewards, min_policies=1)
    fit = fit_regressor(cumulants, rewards, RegressionConfig(alpha=alpha))
    return fit.coef, fit.intercept


def offline_values(psi: np.ndarray, weights: np.ndarray, intercept: float, gamma: float) -> np.ndarray:
    """Fully-offline value estimate V̂ = ⟨Ψ, w⟩ + b/(1−γ), no measured return needed.

    Args:
      psi: [P, N] policy representations Ψ.
      weights: [N] from ``fit_reward_weights``.
      intercept: b from ``fit_reward_weights`` (a constant reward of b is worth b/(1−γ)).
      gamma: the discount ψ was trained with.

    Returns:
      [P] estimated discounted values.
    """
    check_rank("psi", psi, 2)
    check_rank("weights", weights, 1)
    if psi.shape[1] != len(weights):
        raise ValueError(f"psi has {psi.shape[1]} features but weights has {len(weights)}: fit both on the same φ")
    return psi @ weights + intercept / (1.0 - gamma)
