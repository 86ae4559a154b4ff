"""Evaluation task: cross-validate every representation, rank unmeasured checkpoints, write DuckDB."""

from __future__ import annotations

import dataclasses

import numpy as np
from prefect import task
from prefect.artifacts import create_markdown_artifact
from prefect.context import TaskRunContext

from pi2vec_core.baselines import action_error_representation, demonstration_mark
from pi2vec_core.encoders import transition_features
from pi2vec_core.evaluation import METRICS, fit_reward_weights, offline_values
from pi2vec_core.representation import transition_rows
from pi2vec_core.ranking import SelectionConfig, rank_with_intervals
from pi2vec_core.study import (
    ACTION_MSE,
    ACTION_MSE_FIT,
    FQE_FIT,
    PsiLabel,
    StudyConfig,
    answer_pool,
    answer_row,
    ranking_representation,
    run_study,
)
from pi2vec_core.uncertainty import Evidence, GPConfig, calibration
from storage.arrays import read_matrix
from storage.catalog import Catalog
from storage.datasets import read_steps
from storage.files import resolve_in_store
from storage.study_rows import StoredStudyRows
from tasks.code_digest import code_digest
from tasks.common import artifact_key
from tasks.ranking import (
    ACTIONS,
    FQE,
    current_recommendation,
    load_state,
    measurement_evidence,
    ranking_entries,
    ranking_inputs,
    recommendation_markdown,
)

CALIBRATION_REPEATS = 3
STUDY_FIELDS = tuple(f.name for f in dataclasses.fields(StudyConfig))


@task(name="evaluate")
def evaluate(
    store: str, run_id: str, setting: str, dataset: dict, catalog_key: str, policies: list[dict],
    features: dict[str, dict], evaluation: dict, gamma: float, selection: dict | None = None,
) -> dict:
    """Metrics of every representation on the measured policies; predicted returns of the others.

    ``policies``: dicts with policy_id, name and measured_return (None = unmeasured), in any order.
    ``features``: "<encoder>/<variant>" -> the reduced φ file that Ψ was trained on.
    ``catalog_key``: which D_can's Ψ and baseline rows to read.
    ``selection``: SelectionConfig fields (interval level, neighbours shown).
    """
    policies = sorted(policies, key=lambda p: p["policy_id"])  # folds follow rows: any listing order, one answer
    catalog = Catalog(store)
    ids = [p["policy_id"] for p in policies]
    psi = catalog.psi_vectors(catalog_key, ids)
    baselines = catalog.baseline_vectors(catalog_key, ids)
    measured = [p for p in policies if p["measured_return"] is not None]
    unmeasured = [p for p in policies if p["measured_return"] is None]
    if len(measured) < evaluation["folds"]:
        raise ValueError(
            f"{len(measured)} measured policies cannot be split into {evaluation['folds']} folds: "
            "lower evaluation.folds or measure more policies"
        )
    values = np.array([p["measured_return"] for p in measured])

    def matrix(vectors: dict[str, list[float]], group: list[dict]) -> np.ndarray:
        missing = [p["name"] for p in group if p["policy_id"] not in vectors]
        if missing:
            raise ValueError(f"no stored representation for {missing}: rerun with --refresh to rebuild the catalog")
        return np.array([vectors[p["policy_id"]] for p in group], dtype=np.float64)

    labels = sorted(PsiLabel(*k) for k in psi if PsiLabel(*k).key in features)  # encoders no longer configured: out
    fitted = {ACTIONS: matrix(baselines["actions"], measured)}
    new = {ACTIONS: matrix(baselines["actions"], unmeasured)} if unmeasured else {}
    unfitted = {}
    errors = baselines.get("action_mse", {})
    if all(p["policy_id"] in errors for p in policies):  # a catalog written before the baseline existed has none
        measured_error = matrix(errors, measured)[:, 0]
        fitted[ACTION_MSE_FIT] = action_error_representation(measured_error)
        if unmeasured:
            new[ACTION_MSE_FIT] = action_error_representation(matrix(errors, unmeasured)[:, 0])
        unfitted[ACTION_MSE] = -measured_error
    for label in labels:
        fitted[label.row] = matrix(psi[(label.encoder, label.variant)], measured)
        if unmeasured:
            new[label.row] = matrix(psi[(label.encoder, label.variant)], unmeasured)
    if "fqe" in baselines:
        fitted[FQE_FIT] = matrix(baselines["fqe"], measured)
        unfitted[FQE] = fitted[FQE_FIT][:, 0]
        if unmeasured:
            new[FQE_FIT] = matrix(baselines["fqe"], unmeasured)
    if evaluation.get("offline", True) and labels:
        steps = read_steps(resolve_in_store(store, dataset["path"]))
        t = transition_rows(steps["is_last"])
        for label in labels:
            phi = read_matrix(resolve_in_store(store, features[label.key]["path"]), "phi")
            cumulants = transition_features(phi[t], phi[t + 1], label.variant)
            weights, intercept = fit_reward_weights(cumulants, steps["reward"][t])
            unfitted[label.offline_row] = offline_values(fitted[label.row], weights, intercept, gamma)
    config = StudyConfig(**{k: evaluation[k] for k in STUDY_FIELDS if k in evaluation})  # else the defaults
    psi_names = tuple(label.row for label in labels)
    fitted, new, candidates = answer_pool(fitted, new, psi_names, config.answer)
    counts, _, episode_variance = measurement_evidence(catalog, setting, measured)
    # Rows whose inputs did not change (an unmeasured policy added) are read back, not cross-validated again.
    stored_rows = StoredStudyRows(store, code_digest(run_study))
    results = run_study(values, fitted, psi_names if len(psi_names) > 1 else (), unfitted, config, candidates,
                        Evidence(counts, values, episode_variance), stored_rows)

    predictions, metrics, rows = [], [], []
    for name, result in results.items():
        for metric in METRICS:
            s = result.summary[metric]
            metrics.append((name, setting, metric, s.mean, s.low, s.high, s.folds))
        for p, value in zip(measured, result.predictions[0]):
            predictions.append((p["policy_id"], name, float(value), True))
        rows.append({"representation": name, **{m: vars(result.summary[m]) for m in METRICS},
                     "oof": [float(v) for v in result.predictions[0]], "chosen": list(result.chosen),
                     "scale": "estimate" if name in unfitted else "return"})
    selection_config = SelectionConfig(**(selection or {}))
    ranking = []
    if unmeasured:
        chosen, ranked = rank_with_intervals(values, counts, episode_variance, fitted, new, candidates, config,
                                             selection_config)
        ranking = ranking_entries(chosen, ranked, measured, unmeasured, values, selection_config.level)
        predictions += [(r["policy_id"], chosen, r["predicted_return"], False) for r in ranking]
    else:
        chosen = ranking_representation(values, fitted, candidates, config)
    calibrated = None
    if len(measured) >= max(config.folds, 3):  # intervals are checked on held-out folds of ≥ 1 policy
        # 3 repeats from one optimiser start: ~9 GP fits, about a second (30 fits with restarts took 18 s)
        checked = calibration(fitted[chosen], Evidence(counts, values, episode_variance), config.folds,
                              min(config.repeats, CALIBRATION_REPEATS), config.seed,
                              GPConfig(level=selection_config.level, restarts=0, seed=config.seed,
                                       calibrate=selection_config.calibrate))
        gp_name = f"GP on {chosen}"
        for metric in METRICS:
            s = checked.cv.summary[metric]
            metrics.append((gp_name, setting, metric, s.mean, s.low, s.high, s.folds))
        metrics.append((gp_name, setting, "coverage", checked.coverage, None, None, checked.cv.predictions.size))
        rows.append({"representation": gp_name, **{m: vars(checked.cv.summary[m]) for m in METRICS},
                     "oof": [float(v) for v in checked.cv.predictions[0]], "chosen": [], "scale": "return"})
        calibrated = {"representation": chosen, "coverage": checked.coverage, "level": checked.level,
                      "predictions": int(checked.cv.predictions.size), "mean_width": checked.mean_width}
    catalog.write_results(run_id, predictions, metrics)
    catalog.write_intervals(run_id, ranking)
    catalog.set_ranking_inputs(run_id, ranking_inputs(catalog_key, [label.key for label in labels],
                                                      [p["policy_id"] for p in policies], config,
                                                      selection_config.to_dict()))
    demonstrations, marked_by = demonstration_mark(evaluation.get("demonstrations"), dataset.get("demonstrations"))
    return {"setting": setting, "rows": rows, "values": values.tolist(), "names": [p["name"] for p in measured],
            "demonstrations": {"episodes": None if demonstrations is None else len(demonstrations),
                               "source": marked_by, "scored": ACTION_MSE in unfitted},
            "ranking": ranking, "ranked_with": chosen, "calibration": calibrated,
            "lossy_frames": dataset.get("lossy_frames") or {},
            "answer": {"rule": config.answer, "predictor": config.predictor,
                       "row": answer_row(config.answer, config.predictor), "pool": list(candidates)}}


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
