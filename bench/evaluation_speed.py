"""The evaluation's cross-validation (every row of a run's table), closed-form against scikit-learn / scipy.

    .venv/bin/python bench/evaluation_speed.py [--store pi2vec-store] [--rounds 3] [--criteria]

Runs ``run_study`` on the latest run of a store (its measured policies, every fitted row, the
answer's pool, the GP answer) with the closed-form ridge and ranks the core uses; with the inner
CV's criteria scored one fold at a time through ``cross_validate`` (as before the batched
``inner_scores``); and with the reference implementations they replaced (scikit-learn's Ridge /
LinearRegression, scipy's spearmanr, a t quantile per summary) patched in as well, alternating in
one process. Prints seconds per study for each, their ratios, and the largest difference between
the tables. ``--criteria`` instead times the study plus the ranking's pick with each inner
criterion (``StudyConfig.inner_criterion``), alternating, on the batched path.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
from scipy import stats

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pi2vec_core import evaluation  # noqa: E402
from pi2vec_core.evaluation import METRICS, MetricSummary  # noqa: E402
from pi2vec_core.study import INNER_CRITERIA, ranking_representation, run_study  # noqa: E402


def reference_regressor(representations, values, config=evaluation.RegressionConfig()):
    from sklearn.linear_model import LinearRegression, Ridge
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    model = Ridge(alpha=config.alpha) if config.alpha > 0 else LinearRegression()
    return (make_pipeline(StandardScaler(), model) if config.standardize else model).fit(representations, values)


def reference_spearman(values, predictions):
    if len(values) < 2:
        return float("nan")
    if np.ptp(values) == 0 or np.ptp(predictions) == 0:
        return 0.0
    return float(stats.spearmanr(values, predictions).statistic)


def reference_summarise(per_fold):
    finite = per_fold[np.isfinite(per_fold)]
    if len(finite) < 2:
        return MetricSummary(float(finite.mean()) if len(finite) else float("nan"), float("nan"), float("nan"), len(finite))
    mean = float(finite.mean())
    half = float(stats.t.ppf(0.975, len(finite) - 1) * finite.std(ddof=1) / np.sqrt(len(finite)))
    return MetricSummary(mean, mean - half, mean + half, len(finite))


def per_fold_inner_scores(representations, values, splits, regression):
    """The selection's criteria from a full cross-validation, one fold at a time (before the batch)."""
    repeats = sum(len(test) for _, test in splits) // len(values)  # each partition holds out every policy once
    result = evaluation.collect_folds(values, splits, len(splits) // repeats, lambda train, test: evaluation.fit_regressor(
        representations[train], values[train], regression).predict(representations[test]))
    return {name: result.summary[name].mean for name in ("nmae", "spearman", "regret_at_1")}


@contextlib.contextmanager
def patched(**replacements):
    saved = {name: getattr(evaluation, name) for name in replacements}
    for name, value in replacements.items():
        setattr(evaluation, name, value)
    try:
        yield
    finally:
        for name, value in saved.items():
            setattr(evaluation, name, value)


IMPLEMENTATIONS = {
    "closed form, batched inner scores (now)": {},
    "closed form, per-fold inner scores": {"inner_scores": per_fold_inner_scores},
    "scikit-learn / scipy, per-fold inner scores": {
        "inner_scores": per_fold_inner_scores, "fit_regressor": reference_regressor, "spearman": reference_spearman,
        "summarise": reference_summarise},
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--store", type=Path, default=Path("pi2vec-store"))
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--criteria", action="store_true", help="compare the inner criteria instead")
    args = parser.parse_args()
    from storage.catalog import Catalog
    from tasks.ranking import load_state

    catalog = Catalog.open_existing(args.store)
    state = load_state(catalog, catalog.latest_run())
    snapshot = state.snapshot
    measured = snapshot.measured
    values, fitted = snapshot.values, snapshot.rows(measured)
    unfitted = {name: estimate[measured] for name, estimate in snapshot.estimates.items()}

    def study(config=state.study):
        return run_study(values, fitted, snapshot.psi_rows, unfitted, config, snapshot.candidates,
                         snapshot.evidence())

    if args.criteria:
        compare_criteria(study, lambda config: ranking_representation(values, fitted, snapshot.candidates, config),
                         state.study, args.rounds)
        return

    timings = {label: [] for label in IMPLEMENTATIONS}
    tables = {}
    for _ in range(args.rounds):
        for label, replacements in IMPLEMENTATIONS.items():
            with patched(**replacements):
                started = time.process_time()
                tables[label] = study()
                timings[label].append(time.process_time() - started)
    now = next(iter(IMPLEMENTATIONS))
    print(f"{state.task}: {int(measured.sum())} measured policies, {len(tables[now])} rows, "
          f"{state.study.folds}-fold × {state.study.repeats}, inner CV over {state.study.inner_repeats} partitions")
    for label, seconds in timings.items():
        difference = max(abs(tables[now][row].summary[m].mean - tables[label][row].summary[m].mean)
                         for row in tables[now] for m in METRICS)
        print(f"  {label:<44} {np.median(seconds):6.2f} CPU-s per study (median of {args.rounds}), "
              f"{np.median(seconds) / np.median(timings[now]):5.1f}× now; largest difference of a table entry "
              f"{difference:.2e}")


def compare_criteria(study, pick, base, rounds: int) -> None:
    """CPU seconds of the study and of the ranking's pick with each inner criterion, alternating."""
    timings = {criterion: [] for criterion in INNER_CRITERIA}
    for _ in range(rounds):
        for criterion in INNER_CRITERIA:
            config = dataclasses.replace(base, inner_criterion=criterion)
            started = time.process_time()
            study(config)
            chosen = pick(config)
            timings[criterion].append(time.process_time() - started)
            print(f"  {criterion}: the ranking picks {chosen}")
    first = np.median(timings[INNER_CRITERIA[0]])
    for criterion, seconds in timings.items():
        print(f"  inner_criterion={criterion:<12} {np.median(seconds):6.2f} CPU-s per study and pick "
              f"(median of {rounds}), {np.median(seconds) / first:5.2f}× {INNER_CRITERIA[0]}")


if __name__ == "__main__":
    main()
