"""Evaluation task: cross-validate every representation, rank unmeasured checkpoints, write DuckDB."""

from __future__ import annotations

import dataclasses

import numpy as np
from prefect import task
from prefect.artifacts import create_markdown_artifact
from prefect.context import TaskRunContext

from pi2vec_core.action_error import demonstration_mark
from pi2vec_core.encoders import transition_features
from pi2vec_core.evaluation import METRICS, fit_reward_weights, offline_values
from pi2vec_core.ranking import SelectionConfig
from pi2vec_core.representation import transition_rows
from pi2vec_core.setting import SettingSnapshot, answer_setting, check_enough_measured, with_estimates
from pi2vec_core.study import (ACTION_MSE, ERROR_COLUMNS, ESTIMATE_ORDERS, PsiLabel, StudyConfig, answer_row,
                               averages_with_error, error_column, is_anchored, run_study)
from storage.arrays import read_matrix
from storage.catalog import Catalog
from storage.datasets import read_steps
from storage.files import resolve_in_store
from storage.study_rows import StoredStudyRows
from tasks.code_digest import code_digest
from tasks.common import artifact_key
from tasks.records import DatasetRef, FeaturesRef
from tasks.training_processes import map_in_workers
from tasks.ranking import (
    current_recommendation,
    load_state,
    ranking_entries,
    ranking_inputs,
    read_snapshot,
    recommendation_markdown,
)

STUDY_FIELDS = tuple(f.name for f in dataclasses.fields(StudyConfig))


@task(name="evaluate")
def evaluate(
    store: str, run_id: str, setting: str, dataset: DatasetRef, catalog_key: str, policies: list[dict],
    features: dict[str, FeaturesRef], evaluation: dict, gamma: float, selection: dict | None = None,
) -> dict:
    """Metrics of every representation on the measured policies; predicted returns of the others.

    ``policies``: dicts with policy_id, name and measured_return (None = unmeasured), in any order.
    ``features``: "<encoder>/<variant>" -> the reduced φ file that Ψ was trained on.
    ``catalog_key``: which D_can's Ψ and baseline rows to read.
    ``selection``: SelectionConfig fields (interval level, neighbours shown).
    """
    # Folds follow rows: any listing order gives one answer. Names first: a zoo rebuilt in a fresh store
    # has other bytes (TorchScript stamps a serialization id), hence other ids, but the same folds.
    policies = sorted(policies, key=lambda p: (p["name"], p["policy_id"]))
    config = StudyConfig(**{k: evaluation[k] for k in STUDY_FIELDS if k in evaluation})  # else the defaults
    selection_config = SelectionConfig(**(selection or {}))
    check_enough_measured(sum(p["measured_return"] is not None for p in policies), config.folds)  # before any read
    catalog = Catalog(store)
    configured = [PsiLabel.parse(key) for key in features]  # encoders no longer configured: out
    snapshot = read_snapshot(catalog, setting, catalog_key, policies, configured, config.answer, complete=True,
                             action_error=config.action_error)
    labels = [label for label in sorted(configured) if label.row in snapshot.psi_rows]
    if evaluation.get("offline", True) and labels:
        snapshot = with_estimates(snapshot, offline_estimates(store, dataset, features, labels, snapshot, gamma))
    # Rows whose inputs did not change (an unmeasured policy added) are read back, not cross-validated again.
    answer = answer_setting(snapshot, config, selection_config, StoredStudyRows(store, code_digest(run_study)),
                            map_folds=map_in_workers)  # the training workers are idle by now

    measured = [p for p in policies if p["measured_return"] is not None]
    unmeasured = [p for p in policies if p["measured_return"] is None]
    values = snapshot.values
    predictions, metrics, rows = [], [], []
    for name, result in answer.results.items():
        for metric in METRICS:
            s = result.summary[metric]
            metrics.append((name, setting, metric, s.mean, s.low, s.high, s.folds))
        for p, value in zip(measured, result.predictions[0]):
            predictions.append((p["policy_id"], name, float(value), True))
        rows.append({"representation": name, **{m: vars(result.summary[m]) for m in METRICS},
                     "oof": [float(v) for v in result.predictions[0]], "chosen": list(result.chosen),
                     "scale": "estimate" if name in snapshot.estimates else "return"})
    chosen = answer.chosen
    ranking = ranking_entries(chosen, list(answer.ranked), measured, unmeasured, values, selection_config.level)
    predictions += [(r["policy_id"], chosen, r["predicted_return"], False) for r in ranking]
    calibrated = None
    if answer.calibration is not None:
        checked = answer.calibration
        method = ("line" if chosen in ESTIMATE_ORDERS else "jackknife" if is_anchored(chosen)
                  else "GP")  # whose intervals the ranking shows
        gp_name = f"{method} on {chosen}"
        for metric in METRICS:
            s = checked.cv.summary[metric]
            metrics.append((gp_name, setting, metric, s.mean, s.low, s.high, s.folds))
        metrics.append((gp_name, setting, "coverage", checked.coverage, None, None, checked.cv.predictions.size))
        rows.append({"representation": gp_name, **{m: vars(checked.cv.summary[m]) for m in METRICS},
                     "oof": [float(v) for v in checked.cv.predictions[0]], "chosen": [], "scale": "return"})
        calibrated = {"representation": chosen, "method": method, "coverage": checked.coverage, "level": checked.level,
                      "predictions": int(checked.cv.predictions.size), "mean_width": checked.mean_width}
    catalog.write_results(run_id, predictions, metrics)
    catalog.write_intervals(run_id, ranking)
    catalog.set_ranking_inputs(run_id, ranking_inputs(catalog_key, [label.key for label in labels],
                                                      [p["policy_id"] for p in policies], config,
                                                      selection_config.to_dict()))
    demonstrations, marked_by = demonstration_mark(evaluation.get("demonstrations"), dataset.demonstrations)
    return {"setting": setting, "rows": rows, "values": values.tolist(), "names": [p["name"] for p in measured],
            "demonstrations": {"episodes": None if demonstrations is None else len(demonstrations),
                               "source": marked_by, "scored": ACTION_MSE in snapshot.estimates},
            "ranking": ranking, "ranked_with": chosen, "calibration": calibrated,
            "lossy_frames": dict(dataset.lossy_frames),
            "answer": {"rule": config.answer, "predictor": config.predictor,
                       "row": answer_row(config.answer, config.predictor), "pool": list(snapshot.candidates),
                       "averaged_with": averaged_with(snapshot, config), "error_rank_weight": config.error_rank_weight}}


def averaged_with(snapshot: SettingSnapshot, config: StudyConfig) -> str | None:
    """The action error the answer's order is averaged with (``StudyConfig.error_rank_weight``), or None."""
    column = error_column(snapshot.representations) if averages_with_error(config) else None
    return ERROR_COLUMNS.get(column)


def offline_estimates(store: str, dataset: DatasetRef, features: dict[str, FeaturesRef], labels: list[PsiLabel],
                      snapshot: SettingSnapshot, gamma: float) -> dict[str, np.ndarray]:
    """The fully offline ⟨Ψ, w⟩ of every policy per Ψ, with w fitted to the dataset's rewards."""
    steps = read_steps(dataset.directory(store))
    t = transition_rows(steps["is_last"])
    estimates = {}
    for label in labels:
        phi = read_matrix(resolve_in_store(store, features[label.key].path), "phi")
        cumulants = transition_features(phi[t], phi[t + 1], label.variant)
        weights, intercept = fit_reward_weights(cumulants, steps["reward"][t])
        estimates[label.offline_row] = offline_values(snapshot.representations[label.row], weights, intercept, gamma)
    return estimates


@task(name="recommend")
def recommend(store: str, run_id: str) -> list[dict]:
    """The next evaluations for the run's setting, into DuckDB ``recommendations`` and a Prefect artifact."""
    catalog = Catalog(store)
    state = load_state(catalog, run_id)
    rows = current_recommendation(state)
    catalog.write_recommendation(run_id, state.task, rows)
    if TaskRunContext.get() is not None:  # not when called as recommend.fn()
        create_markdown_artifact(recommendation_markdown(state.task, rows), key=artifact_key(state.task, "next"),
                                 description=f"what to evaluate next, after run {run_id}")
    return rows
