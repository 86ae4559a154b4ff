"""One setting's answer, made in one place: from a snapshot of what the store holds (Ψ, Actions,
baselines, returns, episode counts) to the study's metrics, the chosen representation, the
ranking with intervals, the intervals' check and the next evaluations.

Pure: the evaluate task and `pi2vec rank` / `next` / `measure` build the same ``SettingSnapshot``
(tasks/ranking.read_snapshot) and call these functions; nothing here reads or writes a file.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, MutableMapping, Sequence
from dataclasses import dataclass

import numpy as np

from pi2vec_core.action_error import action_error_representation
from pi2vec_core.evaluation import CVResult
from pi2vec_core.ranking import Recommendation, RankedPolicy, SelectionConfig, next_evaluations, rank_with_intervals
from pi2vec_core.study import (
    ACTION_MSE,
    ACTION_MSE_FIT,
    ACTIONS,
    ESTIMATE_ORDERS,
    FQE,
    FQE_FIT,
    FoldMap,
    PsiLabel,
    StudyConfig,
    WEIGHTED_ACTION_MSE,
    WEIGHTED_ACTION_MSE_COLUMN,
    answer_pool,
    candidate_regressions,
    is_anchored,
    ranking_representation,
    run_study,
)
from pi2vec_core.uncertainty import (CalibrationResult, Evidence, GPConfig, calibration, jackknife_calibration,
                                     line_calibration)

# 3 repeats from one optimiser start: ~9 GP fits, about a second (30 fits with restarts took 18 s)
CALIBRATION_REPEATS = 3


@dataclass(frozen=True)
class SettingSnapshot:
    """One setting as its store holds it now; every array follows ``policy_ids``.

    Attributes:
      task: the setting.
      policy_ids, names: the policies, one entry each.
      counts: [P] episodes on record (1 for a bare measured mean, 0 = unmeasured).
      means: [P] measured mean return (0 where unmeasured).
      episode_variance: pooled per-episode variance of the recorded episodes, or None.
      representations: name -> [P, D], what is regressed to returns: Actions, action MSE and FQE as
        1-d rows, each Ψ, and the joins the answer rule needs (``answer_pool``).
      psi_rows: the Ψ rows among them, in table order (BEST-φ chooses among them).
      candidates: the rows the answer and the ranking choose among.
      estimates: name -> [P] value estimates scored as they are, nothing fitted (FQE, −action MSE,
        the fully offline ⟨Ψ, w⟩).
    """

    task: str
    policy_ids: tuple[str, ...]
    names: tuple[str, ...]
    counts: np.ndarray
    means: np.ndarray
    episode_variance: float | None
    representations: Mapping[str, np.ndarray]
    psi_rows: tuple[str, ...]
    candidates: tuple[str, ...]
    estimates: Mapping[str, np.ndarray]

    @property
    def measured(self) -> np.ndarray:
        return np.asarray(self.counts) > 0

    @property
    def values(self) -> np.ndarray:
        """[M] the measured policies' returns."""
        return np.asarray(self.means, dtype=float)[self.measured]

    def rows(self, mask: np.ndarray) -> dict[str, np.ndarray]:
        """Every representation restricted to the policies in ``mask``."""
        return {name: matrix[mask] for name, matrix in self.representations.items()}

    def evidence(self) -> Evidence:
        """The measured policies' episode counts, returns and episode variance."""
        return Evidence(np.asarray(self.counts)[self.measured], self.values, self.episode_variance)


def snapshot_of(
    task: str,
    policy_ids: Sequence[str],
    names: Sequence[str],
    counts: np.ndarray,
    means: np.ndarray,
    episode_variance: float | None,
    actions: np.ndarray | None,
    psi: Mapping[PsiLabel, np.ndarray],
    answer: str,
    action_error: np.ndarray | None = None,
    fqe: np.ndarray | None = None,
    weighted_action_error: np.ndarray | None = None,
) -> SettingSnapshot:
    """A setting's snapshot from its arrays (every one in ``policy_ids`` order; None = not stored).

    Args:
      actions: [P, D] the Actions baseline; action_error: [P] action MSE on the demonstrations;
      fqe: [P] FQE estimates; psi: label -> [P, N] Ψ; weighted_action_error: [P] the time-weighted
        action MSE (``action_error.weighted_action_mse``), whose order the answer then ranks by.
      answer: the answer rule (``pi2vec_core.study.ANSWERS``): which joins the pool needs.
    """
    representations: dict[str, np.ndarray] = {}
    estimates: dict[str, np.ndarray] = {}
    if actions is not None:
        representations[ACTIONS] = np.asarray(actions, dtype=np.float64)
    if action_error is not None:
        representations[ACTION_MSE_FIT] = action_error_representation(action_error)
        estimates[ACTION_MSE] = -np.asarray(action_error, dtype=np.float64)  # lower error ranks higher
    if weighted_action_error is not None:
        representations[WEIGHTED_ACTION_MSE_COLUMN] = action_error_representation(weighted_action_error)
        estimates[WEIGHTED_ACTION_MSE] = -np.asarray(weighted_action_error, dtype=np.float64)
    labels = sorted(psi)
    for label in labels:
        representations[label.row] = np.asarray(psi[label], dtype=np.float64)
    if fqe is not None:
        representations[FQE_FIT] = np.asarray(fqe, dtype=np.float64)[:, None]
        estimates[FQE] = np.asarray(fqe, dtype=np.float64)
    psi_rows = tuple(label.row for label in labels)
    representations, _, candidates = answer_pool(representations, {}, psi_rows, answer)
    return SettingSnapshot(task, tuple(policy_ids), tuple(names), np.asarray(counts), np.asarray(means, dtype=float),
                           episode_variance, representations, psi_rows, candidates, estimates)


@dataclass(frozen=True)
class SettingAnswer:
    """What a run answers for its setting.

    Attributes:
      results: row name -> cross-validated metrics on the measured policies, in table order.
      chosen: the representation the ranking uses.
      ranked: the unmeasured policies, best first (``RankedPolicy.index`` counts unmeasured ones).
      calibration: the GP intervals checked on held-out folds of ``chosen``, or None (too few measured).
    """

    results: dict[str, CVResult]
    chosen: str
    ranked: tuple[RankedPolicy, ...]
    calibration: CalibrationResult | None


def answer_setting(snapshot: SettingSnapshot, study: StudyConfig, selection: SelectionConfig = SelectionConfig(),
                   memo: MutableMapping[str, CVResult] | None = None, map_folds: FoldMap = map) -> SettingAnswer:
    """Cross-validate every row, rank the unmeasured policies and check the intervals.

    ``memo``: rows of earlier studies by their inputs (``run_study``), so an unmeasured policy's
    arrival does not cross-validate the unchanged rows again. ``map_folds``: how the GP answer's
    folds run (``run_study``). Raises ValueError when the measured policies cannot be split into
    ``study.folds`` folds."""
    measured = snapshot.measured
    check_enough_measured(int(measured.sum()), study.folds)
    evidence = snapshot.evidence()
    fitted = snapshot.rows(measured)
    unfitted = {name: estimate[measured] for name, estimate in snapshot.estimates.items()}
    best_phi = snapshot.psi_rows if len(snapshot.psi_rows) > 1 else ()
    results = run_study(snapshot.values, fitted, best_phi, unfitted, study, snapshot.candidates, evidence, memo,
                        map_folds)
    chosen, ranked = rank_setting(snapshot, study, selection)
    checked = None
    if measured.sum() >= max(study.folds, 3):  # intervals are checked on held-out folds of ≥ 1 policy
        repeats = min(study.repeats, CALIBRATION_REPEATS)
        checked = (line_calibration(fitted[chosen], evidence, study.folds, repeats, study.seed, selection.level)
                   if chosen in ESTIMATE_ORDERS else  # the intervals the ranking shows: the line's
                   jackknife_calibration(fitted[chosen], evidence, candidate_regressions((chosen,), study)[chosen],
                                         study.folds, repeats, study.seed, selection.level)
                   if is_anchored(chosen) else
                   calibration(fitted[chosen], evidence, study.folds, repeats, study.seed,
                               GPConfig(level=selection.level, restarts=0, seed=study.seed,
                                        calibrate=selection.calibrate)))
    return SettingAnswer(results, chosen, tuple(ranked), checked)


def check_enough_measured(measured: int, folds: int) -> None:
    """Raise ValueError saying what to do when ``measured`` policies cannot be split into ``folds``."""
    if measured < folds:
        raise ValueError(f"{measured} measured policies cannot be split into {folds} folds: "
                         "lower evaluation.folds or measure more policies")


def rank_setting(snapshot: SettingSnapshot, study: StudyConfig,
                 selection: SelectionConfig = SelectionConfig()) -> tuple[str, tuple[RankedPolicy, ...]]:
    """(representation used, the unmeasured policies best first) from the measurements on record; raises
    ValueError with fewer than 2 measured policies."""
    measured = snapshot.measured
    if measured.sum() < 2:
        raise ValueError(f"{int(measured.sum())} measured policies in {snapshot.task}: measure at least 2 to rank")
    if measured.all():
        return ranking_representation(snapshot.values, snapshot.rows(measured), snapshot.candidates, study), ()
    chosen, ranked = rank_with_intervals(snapshot.values, np.asarray(snapshot.counts)[measured],
                                         snapshot.episode_variance, snapshot.rows(measured), snapshot.rows(~measured),
                                         snapshot.candidates, study, selection)
    return chosen, tuple(ranked)


def next_in_setting(snapshot: SettingSnapshot, study: StudyConfig,
                    selection: SelectionConfig = SelectionConfig()) -> tuple[str, list[Recommendation]]:
    """(representation, the next evaluations) on the ranking's representation; with the "ranking"
    rule the unmeasured policies come first in the order ``rank_setting`` gives them."""
    measured = snapshot.measured
    enough = measured.sum() >= 2  # else nothing is ranked yet: UCB alone
    name = (ranking_representation(snapshot.values, snapshot.rows(measured), snapshot.candidates, study)
            if enough else snapshot.candidates[0])
    order = None
    if selection.rule == "ranking" and enough:
        unmeasured = np.flatnonzero(~measured)
        order = [int(unmeasured[r.index]) for r in rank_setting(snapshot, study, selection)[1]]
    picks = next_evaluations(snapshot.representations[name], snapshot.counts, snapshot.means,
                             snapshot.episode_variance, selection, snapshot.estimates.get(FQE), study.seed, order)
    return name, picks


def with_estimates(snapshot: SettingSnapshot, estimates: Mapping[str, np.ndarray]) -> SettingSnapshot:
    """The snapshot with more no-fit rows (e.g. the fully offline ⟨Ψ, w⟩, computed from the dataset)."""
    return dataclasses.replace(snapshot, estimates={**snapshot.estimates, **estimates})
