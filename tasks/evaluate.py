"""Evaluation task: cross-validate every representation, rank unmeasured checkpoints, write DuckDB."""

from __future__ import annotations

import numpy as np
from prefect import task

from pi2vec_core.encoders import transition_features
from pi2vec_core.evaluation import METRICS, fit_reward_weights, offline_values
from pi2vec_core.representation import transition_rows
from pi2vec_core.study import StudyConfig, rank_new_policies, run_study
from storage.arrays import read_matrix
from storage.catalog import Catalog
from storage.datasets import read_steps

ACTIONS = "Actions"
FQE = "FQE (OPE)"


def psi_name(label: str) -> str:
    encoder, variant = label.split("/")
    return f"π2vec {'Δ' if variant == 'delta' else ''}{encoder}"


@task(name="evaluate")
def evaluate(
    store: str, run_id: str, setting: str, dataset: dict, catalog_key: str, policies: list[dict],
    features: dict[str, dict], evaluation: dict, gamma: float,
) -> dict:
    """Metrics of every representation on the measured policies; predicted returns of the others.

    ``policies``: dicts with policy_id, name and measured_return (None = unmeasured).
    ``features``: "<encoder>/<variant>" -> the reduced φ file that Ψ was trained on.
    ``catalog_key``: which D_can's Ψ and baseline rows to read.
    """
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

    labels = sorted(k for k in psi if f"{k[0]}/{k[1]}" in features)  # rows of encoders no longer configured stay out
    fitted = {ACTIONS: matrix(baselines["actions"], measured)}
    new = {ACTIONS: matrix(baselines["actions"], unmeasured)} if unmeasured else {}
    for encoder, variant in labels:
        name = psi_name(f"{encoder}/{variant}")
        fitted[name] = matrix(psi[(encoder, variant)], measured)
        if unmeasured:
            new[name] = matrix(psi[(encoder, variant)], unmeasured)
    unfitted = {}
    if "fqe" in baselines:
        unfitted[FQE] = matrix(baselines["fqe"], measured)[:, 0]
    if evaluation.get("offline", True) and labels:
        steps = read_steps(dataset["path"])
        t = transition_rows(steps["is_last"])
        for encoder, variant in labels:
            phi = read_matrix(features[f"{encoder}/{variant}"]["path"], "phi")
            weights, intercept = fit_reward_weights(transition_features(phi[t], phi[t + 1], variant), steps["reward"][t])
            unfitted[f"offline {psi_name(f'{encoder}/{variant}')[6:]}"] = offline_values(
                fitted[psi_name(f"{encoder}/{variant}")], weights, intercept, gamma
            )
    config = StudyConfig(evaluation["folds"], evaluation["repeats"], evaluation["seed"], evaluation["alpha"])
    candidates = tuple(psi_name(f"{e}/{v}") for e, v in labels) or (ACTIONS,)
    results = run_study(values, fitted, candidates if len(candidates) > 1 else (), unfitted, config)

    predictions, metrics, rows = [], [], []
    for name, result in results.items():
        for metric in METRICS:
            s = result.summary[metric]
            metrics.append((name, setting, metric, s.mean, s.low, s.high, s.folds))
        for p, value in zip(measured, result.predictions[0]):
            predictions.append((p["policy_id"], name, float(value), True))
        rows.append({"representation": name, **{m: vars(result.summary[m]) for m in METRICS},
                     "oof": [float(v) for v in result.predictions[0]], "chosen": list(result.chosen)})
    ranking = []
    if unmeasured:
        chosen, predicted = rank_new_policies(values, fitted, new, candidates, config)
        for p, value in sorted(zip(unmeasured, predicted), key=lambda pair: -pair[1]):
            predictions.append((p["policy_id"], chosen, float(value), False))
            ranking.append({"name": p["name"], "policy_id": p["policy_id"], "predicted_return": float(value),
                            "representation": chosen})
    catalog.write_results(run_id, predictions, metrics)
    return {"setting": setting, "rows": rows, "values": values.tolist(), "names": [p["name"] for p in measured],
            "ranking": ranking}
