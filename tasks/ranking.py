"""Re-ranking from the catalog alone: what `pi2vec rank`, `next` and `measure` and the scheduled
run's recommendation read. No ψ is trained: measured returns, Ψ rows and the run's settings
come from DuckDB. Plain functions (no Prefect import), so the commands answer quickly.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass

import numpy as np

from pi2vec_core.ranking import RankedPolicy, SelectionConfig
from pi2vec_core.setting import SettingSnapshot, next_in_setting, rank_setting, snapshot_of
from pi2vec_core.study import DEFAULT_ACTION_ERROR, PsiLabel, StudyConfig
from pi2vec_core.uncertainty import pooled_episode_variance
from storage.catalog import Catalog


@dataclass(frozen=True)
class SettingState:
    """A run's setting as the catalog holds it now, with the settings it was ranked under.

    ``snapshot``: the arrays the answer is made from (``pi2vec_core.setting``)."""

    run_id: str
    snapshot: SettingSnapshot
    study: StudyConfig
    selection: SelectionConfig

    @property
    def task(self) -> str:
        return self.snapshot.task

    @property
    def policies(self) -> list[dict]:
        """policy_id and name of every policy of the setting, in the snapshot's order."""
        return [{"policy_id": i, "name": n} for i, n in zip(self.snapshot.policy_ids, self.snapshot.names)]


def ranking_inputs(catalog_key: str, labels: list[str], policy_ids: list[str], study: StudyConfig,
                   selection: dict) -> dict:
    """What a run records so that its setting can be re-ranked later (runs.ranking_inputs)."""
    return {"catalog_key": catalog_key, "labels": labels, "policy_ids": policy_ids, "study": vars(study),
            "selection": selection}


def read_snapshot(catalog: Catalog, task: str, catalog_key: str, policies: list[dict], labels: list[PsiLabel],
                  answer: str, complete: bool, action_error: str = DEFAULT_ACTION_ERROR) -> SettingSnapshot:
    """The one reader of a setting's snapshot, for the evaluate task and for rank / next / measure.

    Args:
      policies: dicts with policy_id, name and measured_return (None = unmeasured), in snapshot order.
      catalog_key: which D_can's Ψ and baseline rows to read.
      labels: the Ψ wanted; one with no stored row is left out.
      answer: the answer rule whose joins the pool needs.
      complete: raise ValueError naming the policies when a Ψ, Actions or FQE row is stored for some
        policies but not others (the evaluate task); else leave that representation out (a re-ranking
        of an older run's setting). Action MSE, which older catalogs lack, is used only when every
        policy has it.
      action_error: "time-weighted": the weighted error too, where every policy has it (the answer
        then ranks by its order); "plain": the plain error only (``StudyConfig.action_error``).
    """
    ids = [p["policy_id"] for p in policies]
    psi = catalog.psi_vectors(catalog_key, ids)
    baselines = catalog.baseline_vectors(catalog_key, ids)

    def matrix(vectors: dict[str, list[float]] | None, required: bool) -> np.ndarray | None:
        vectors = vectors or {}
        missing = [p["name"] for p in policies if p["policy_id"] not in vectors]
        if required and 0 < len(missing) < len(policies):
            raise ValueError(f"no stored representation for {missing}: rerun with --refresh to rebuild the catalog")
        return None if missing or not ids else np.array([vectors[i] for i in ids], dtype=np.float64)

    stored = {}
    for label in sorted(labels):
        if (label.encoder, label.variant) in psi:
            vectors = matrix(psi[(label.encoder, label.variant)], complete)
            if vectors is not None:
                stored[label] = vectors
    actions = matrix(baselines.get("actions"), complete)
    if complete and actions is None and ids:
        raise ValueError(f"no stored representation for {[p['name'] for p in policies]}: rerun with --refresh to "
                         "rebuild the catalog")
    error = matrix(baselines.get("action_mse"), False)
    weighted = matrix(baselines.get("action_mse_weighted"), False) if action_error == "time-weighted" else None
    fqe = matrix(baselines.get("fqe"), complete)
    counts, means, variance = measurement_evidence(catalog, task, policies)
    return snapshot_of(task, ids, [p["name"] for p in policies], counts, means, variance, actions, stored, answer,
                       None if error is None else error[:, 0], None if fqe is None else fqe[:, 0],
                       None if weighted is None or error is None else weighted[:, 0])


def measurement_evidence(catalog: Catalog, task: str, policies: list[dict]) -> tuple[np.ndarray, np.ndarray, float | None]:
    """(counts, means, pooled episode variance) of ``policies`` (dicts with policy_id and measured_return)."""
    episodes = catalog.episode_returns(task, [p["policy_id"] for p in policies])
    counts = np.array([len(episodes.get(p["policy_id"], [])) or int(p["measured_return"] is not None) for p in policies])
    means = np.array([p["measured_return"] if p["measured_return"] is not None else 0.0 for p in policies], dtype=float)
    return counts, means, pooled_episode_variance([np.asarray(v) for v in episodes.values()])


# What a run recorded before a study field existed did: re-ranking it keeps that run's choices.
STUDY_FIELDS_BEFORE = {"inner_repeats": 1, "prefer_estimates": False, "inner_criterion": "regret_at_1",
                       "action_error": "plain", "prefer_margin": 1.0, "error_rank_weight": 0.0}


def recorded_study(fields: dict) -> StudyConfig:
    """The StudyConfig a run recorded (``runs.ranking_inputs``), with older runs' missing fields as they were then;
    raises ValueError naming the fields this pi2vec does not know (a run of another version)."""
    unknown = sorted(set(fields) - {f.name for f in dataclasses.fields(StudyConfig)})
    if unknown:
        raise ValueError(f"the run recorded study settings this pi2vec does not know ({', '.join(unknown)}): it was "
                         "made by another pi2vec version; re-rank it with that version, or run `pi2vec run` again")
    return StudyConfig(**{**STUDY_FIELDS_BEFORE, **fields})


def load_state(catalog: Catalog, run_id: str, answer: str | None = None) -> SettingState:
    """The run's setting with the measurements on record now (raises ValueError if it cannot be re-ranked);
    ``answer``: another answer rule's pool and config instead of the run's (bench/inner_repeats.py)."""
    rows = catalog.query("select task, ranking_inputs from runs where run_id = ?", [run_id])
    if not rows or rows[0][1] is None:
        raise ValueError(f"run {run_id} recorded no ranking inputs (a run of an older pi2vec): run `pi2vec run` again")
    task, inputs = rows[0][0], json.loads(rows[0][1])
    ids = inputs["policy_ids"]
    by_id = {p["policy_id"]: p for p in catalog.policies(ids) if p["task"] == task}
    policies = [by_id[i] for i in ids if i in by_id and by_id[i]["status"] == "ok"]
    study = recorded_study({**inputs["study"], **({"answer": answer} if answer else {})})
    snapshot = read_snapshot(catalog, task, inputs["catalog_key"], policies,
                             [PsiLabel.parse(key) for key in inputs["labels"]], study.answer, complete=False,
                             action_error=study.action_error)
    return SettingState(run_id, snapshot, study, SelectionConfig(**inputs["selection"]))


def ranking_entries(chosen: str, ranked: list[RankedPolicy], measured: list[dict], new: list[dict],
                    values: np.ndarray, level: float) -> list[dict]:
    """Ranked policies as the rows the CLI, the report and DuckDB show."""
    return [{"name": new[r.index]["name"], "policy_id": new[r.index]["policy_id"], "predicted_return": r.predicted_return,
             "representation": chosen, "gp_mean": r.gp_mean, "gp_low": r.gp_low, "gp_high": r.gp_high, "level": level,
             "warning": r.warning, "predictor": r.predictor, "gp_noise_fraction": r.gp_noise_fraction,
             "averaged_with": r.averaged_with,
             "neighbours": [{"name": measured[i]["name"], "measured_return": float(values[i]), "distance": d}
                            for i, d in r.neighbours]}
            for r in ranked]


def current_ranking(state: SettingState) -> list[dict]:
    """The unmeasured policies of the setting, best first, from the measurements on record now."""
    snapshot = state.snapshot
    if snapshot.measured.all():
        return []
    chosen, ranked = rank_setting(snapshot, state.study, state.selection)
    policies = np.array(state.policies, dtype=object)
    return ranking_entries(chosen, list(ranked), list(policies[snapshot.measured]), list(policies[~snapshot.measured]),
                           snapshot.values, state.selection.level)


def current_recommendation(state: SettingState, selection: SelectionConfig | None = None) -> list[dict]:
    """The next evaluations (policy name, GP mean and std, score), on the ranking's representation; with
    the "ranking" rule, the unmeasured policies in the order ``current_ranking`` gives them first."""
    selection = selection or state.selection
    name, picks = next_in_setting(state.snapshot, state.study, selection)
    policies, counts = state.policies, state.snapshot.counts
    return [{"position": k, "policy_id": policies[r.index]["policy_id"], "name": policies[r.index]["name"],
             "episodes": r.episodes, "measured_episodes": int(counts[r.index]), "gp_mean": r.gp_mean, "gp_std": r.gp_std,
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
