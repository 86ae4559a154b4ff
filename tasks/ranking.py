"""Re-ranking from the catalog alone: what `pi2vec rank`, `next` and `measure` and the scheduled
run's recommendation read. No ψ is trained: measured returns, Ψ rows and the run's settings
come from DuckDB. Plain functions (no Prefect import), so the commands answer quickly.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from pi2vec_core.ranking import RankedPolicy, SelectionConfig, next_evaluations, rank_with_intervals
from pi2vec_core.baselines import action_error_representation
from pi2vec_core.study import ACTION_MSE_FIT, ACTIONS, FQE_FIT, PsiLabel, StudyConfig, answer_pool, ranking_representation
from pi2vec_core.uncertainty import pooled_episode_variance
from storage.catalog import Catalog

FQE = "FQE (OPE)"


@dataclass(frozen=True)
class SettingState:
    """Everything a re-ranking needs for one run's setting, as the catalog holds it now.

    Attributes:
      run_id, task: the run it started from and its setting.
      policies: dicts with policy_id and name, one per policy of the run.
      counts: [P] episodes on record (1 for a bare measured mean, 0 unmeasured).
      means: [P] measured return (0 where unmeasured).
      episode_variance: pooled per-episode variance of the recorded episodes, or None.
      representations: name -> [P, D] (Actions and every Ψ of the run).
      candidates: the names the ranking chooses among.
      fqe: [P] FQE estimate, or None.
    """

    run_id: str
    task: str
    policies: list[dict]
    counts: np.ndarray
    means: np.ndarray
    episode_variance: float | None
    representations: dict[str, np.ndarray]
    candidates: tuple[str, ...]
    fqe: np.ndarray | None
    study: StudyConfig
    selection: SelectionConfig

    @property
    def measured(self) -> np.ndarray:
        return self.counts > 0

    def rows(self, mask: np.ndarray) -> dict[str, np.ndarray]:
        """Every representation restricted to the policies in ``mask``."""
        return {name: matrix[mask] for name, matrix in self.representations.items()}


def ranking_inputs(catalog_key: str, labels: list[str], policy_ids: list[str], study: StudyConfig,
                   selection: dict) -> dict:
    """What a run records so that its setting can be re-ranked later (runs.ranking_inputs)."""
    return {"catalog_key": catalog_key, "labels": labels, "policy_ids": policy_ids, "study": vars(study),
            "selection": selection}


def measurement_evidence(catalog: Catalog, task: str, policies: list[dict]) -> tuple[np.ndarray, np.ndarray, float | None]:
    """(counts, means, pooled episode variance) of ``policies`` (dicts with policy_id and measured_return)."""
    episodes = catalog.episode_returns(task, [p["policy_id"] for p in policies])
    counts = np.array([len(episodes.get(p["policy_id"], [])) or int(p["measured_return"] is not None) for p in policies])
    means = np.array([p["measured_return"] if p["measured_return"] is not None else 0.0 for p in policies], dtype=float)
    return counts, means, pooled_episode_variance([np.asarray(v) for v in episodes.values()])


def load_state(catalog: Catalog, run_id: str) -> SettingState:
    """The run's setting with the measurements on record now (raises ValueError if it cannot be re-ranked)."""
    rows = catalog.query("select task, ranking_inputs from runs where run_id = ?", [run_id])
    if not rows or rows[0][1] is None:
        raise ValueError(f"run {run_id} recorded no ranking inputs (a run of an older pi2vec): run `pi2vec run` again")
    task, inputs = rows[0][0], json.loads(rows[0][1])
    ids = inputs["policy_ids"]
    by_id = {p["policy_id"]: p for p in catalog.policies(ids) if p["task"] == task}
    policies = [by_id[i] for i in ids if i in by_id and by_id[i]["status"] == "ok"]
    ids = [p["policy_id"] for p in policies]
    psi = catalog.psi_vectors(inputs["catalog_key"], ids)
    baselines = catalog.baseline_vectors(inputs["catalog_key"], ids)
    representations = {}
    if all(i in baselines.get("actions", {}) for i in ids):
        representations[ACTIONS] = np.array([baselines["actions"][i] for i in ids], dtype=float)
    if ids and all(i in baselines.get("action_mse", {}) for i in ids):
        representations[ACTION_MSE_FIT] = action_error_representation(np.array([baselines["action_mse"][i][0]
                                                                                for i in ids]))
    if ids and all(i in baselines.get("fqe", {}) for i in ids):
        representations[FQE_FIT] = np.array([baselines["fqe"][i] for i in ids], dtype=float)
    labels = [PsiLabel.parse(key) for key in inputs["labels"]]
    for label in labels:
        vectors = psi.get((label.encoder, label.variant), {})
        if all(i in vectors for i in ids):
            representations[label.row] = np.array([vectors[i] for i in ids], dtype=float)
    study = StudyConfig(**inputs["study"])
    psi_names = tuple(label.row for label in labels if label.row in representations)
    representations, _, candidates = answer_pool(representations, {}, psi_names, study.answer)
    fqe = baselines.get("fqe", {})
    counts, means, variance = measurement_evidence(catalog, task, policies)
    return SettingState(run_id, task, [{"policy_id": p["policy_id"], "name": p["name"]} for p in policies], counts,
                        means, variance, representations, candidates,
                        np.array([fqe[i][0] for i in ids]) if ids and all(i in fqe for i in ids) else None,
                        study, SelectionConfig(**inputs["selection"]))


def ranking_entries(chosen: str, ranked: list[RankedPolicy], measured: list[dict], new: list[dict],
                    values: np.ndarray, level: float) -> list[dict]:
    """Ranked policies as the rows the CLI, the report and DuckDB show."""
    return [{"name": new[r.index]["name"], "policy_id": new[r.index]["policy_id"], "predicted_return": r.predicted_return,
             "representation": chosen, "gp_mean": r.gp_mean, "gp_low": r.gp_low, "gp_high": r.gp_high, "level": level,
             "warning": r.warning, "predictor": r.predictor, "gp_noise_fraction": r.gp_noise_fraction,
             "neighbours": [{"name": measured[i]["name"], "measured_return": float(values[i]), "distance": d}
                            for i, d in r.neighbours]}
            for r in ranked]


def current_ranking(state: SettingState) -> list[dict]:
    """The unmeasured policies of the setting, best first, from the measurements on record now."""
    measured, new = state.measured, ~state.measured
    if new.sum() == 0:
        return []
    if measured.sum() < 2:
        raise ValueError(f"{int(measured.sum())} measured policies in {state.task}: measure at least 2 to rank")
    values = state.means[measured]
    chosen, ranked = rank_with_intervals(values, state.counts[measured], state.episode_variance,
                                         state.rows(measured), state.rows(new), state.candidates, state.study,
                                         state.selection)
    policies = np.array(state.policies, dtype=object)
    return ranking_entries(chosen, ranked, list(policies[measured]), list(policies[new]), values, state.selection.level)


def current_recommendation(state: SettingState, selection: SelectionConfig | None = None) -> list[dict]:
    """The next evaluations (policy name, GP mean and std, score), on the ranking's representation; with
    the "ranking" rule, the unmeasured policies in the order ``current_ranking`` gives them first."""
    selection = selection or state.selection
    measured = state.measured
    name = (ranking_representation(state.means[measured], state.rows(measured), state.candidates, state.study)
            if measured.sum() >= 2 else state.candidates[0])
    ranked = None
    if selection.rule == "ranking" and measured.sum() >= 2:  # else nothing is ranked yet: UCB alone
        row = {p["policy_id"]: i for i, p in enumerate(state.policies)}
        ranked = [row[entry["policy_id"]] for entry in current_ranking(state)]
    picks = next_evaluations(state.representations[name], state.counts, state.means, state.episode_variance,
                             selection, state.fqe, state.study.seed, ranked)
    return [{"position": k, "policy_id": state.policies[r.index]["policy_id"], "name": state.policies[r.index]["name"],
             "episodes": r.episodes, "measured_episodes": int(state.counts[r.index]), "gp_mean": r.gp_mean, "gp_std": r.gp_std,
             "score": r.score, "rule": selection.rule, "representation": name}
            for k, r in enumerate(picks, 1)]


def recommendation_markdown(task: str, rows: list[dict]) -> str:
    """The recommendation as a short Markdown table (artifact and CLI)."""
    lines = [f"# Evaluate next in {task}", "",
             "| # | policy | episodes to run | episodes so far | GP mean | GP std | score |", "|---|---|---|---|---|---|---|"]
    lines += [f"| {r['position']} | {r['name']} | {r['episodes']} | {r['measured_episodes']} | {r['gp_mean']:.1f} | "
              f"{r['gp_std']:.1f} | {r['score']:.1f} |" for r in rows]
    if rows:
        lines += ["", f"Rule: {rows[0]['rule']} on {rows[0]['representation']}; record results with "
                      "`pi2vec measure CHECKPOINT RETURN ...`."]
    return "\n".join(lines) + "\n"
