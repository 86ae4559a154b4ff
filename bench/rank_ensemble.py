"""The answer's order averaged with the time-weighted validation error's (issue 22 item 4).

    .venv/bin/python bench/rank_ensemble.py [--settings task ...]

Today's default answer as it is, and the challenger written in docs/RESULTS.md before any figure of its
decide settings ("The answer's order averaged with the validation error's"): in each outer test fold,
each held-out policy's score is the mean of its rank under the answer's prediction and its rank under
the time-weighted action error (lower error, higher rank), ties broken by the answer; the challenger's
predictions are the answer's own predicted values put in that order (so NMAE stays in return units).
Read-only: each setting's stored MLP run, the action errors recomputed from the stored actions, as in
bench/prefer_margin.py. Since the challenger became the default (``StudyConfig.error_rank_weight``), the
"averaged" column is the product's own row and "default" the answer before it (``error_rank_weight =
0``); ``--check`` also recomputes the challenger as it was written here first and says whether the two
agree. The decide settings need their MLP arm first (`bench/team_study.py --split
corner3 --store bench-store/team-study-corner3 --arms mlp --answers best-of-all-with-estimates --settings
<task>-v3@corner3 ...`); the report settings are the 18 earlier corner3 settings and the quickstart
(`pi2vec-store`, after `make run`). The decision: the challenger becomes the default if its mean ρ −
regret@1 over the decide settings is higher and it is below the best of Actions, action MSE (plain, no
fit) and FQE beyond its interval on no more of them.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from inner_repeats import cell, failures, load_setting  # noqa: E402
from prefer_margin import DECIDE as MARGIN_DECIDE, LIVE, REPORT as MARGIN_REPORT, mlp_run  # noqa: E402
from psi_default import DecisionTally, default_answer, newest_run_is, setting_name  # noqa: E402

from pi2vec_core.evaluation import average_ranks, collect_folds, cv_splits  # noqa: E402
from pi2vec_core.study import ACTION_MSE, ACTIONS, DEFAULT_ANSWER, FQE, WEIGHTED_ACTION_MSE, answer_row  # noqa: E402

# Drawn at random from the 32 Metaworld v3 tasks the project had not used (numpy default_rng(20261224)
# permutation); a task whose zoo has no spread of returns is replaced by the next one drawn.
DECIDE = ("lever-pull", "reach-wall", "hand-insert", "pick-place-wall", "soccer", "peg-unplug-side")
REPORT = (*MARGIN_DECIDE, *MARGIN_REPORT)


def run_of(task: str) -> tuple[Path, str]:
    """(store, setting) of the task's MLP run."""
    if task in DECIDE:
        newest_run_is(LIVE, setting_name(task), "mlp")
        return LIVE, setting_name(task)
    return mlp_run(task)


def averaged_as_written(answer, error_order: np.ndarray, values: np.ndarray, outer: dict):
    """``answer``'s out-of-fold predictions re-ordered, fold by fold, by the mean of their rank and the
    rank of ``error_order`` (higher = better) among the fold's policies: a CVResult on the same folds."""
    folds = outer["folds"]
    splits = cv_splits(len(values), folds, outer["repeats"], outer["seed"])
    index = {test.tobytes(): i for i, (_, test) in enumerate(splits)}

    def predict_fold(train, test):
        predicted = answer.predictions[index[test.tobytes()] // folds, test]
        score = (average_ranks(predicted) + average_ranks(error_order[test])) / 2
        order = np.lexsort((predicted, score))  # by the mean rank, ties by the answer
        reordered = np.empty(len(test))
        reordered[order] = np.sort(predicted)
        return reordered

    return collect_folds(values, splits, folds, predict_fold)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--settings", nargs="+", help="tasks, or quickstart (default: the decide and report ones)")
    parser.add_argument("--check", action="store_true",
                        help="also recompute the challenger as pre-registered and compare it with the product's row")
    args = parser.parse_args()
    answer = answer_row(DEFAULT_ANSWER, "gp")
    tally = DecisionTally(("default", "averaged"), answer)
    print("| setting | role | Actions (tuned) | action MSE (no fit) | time-weighted (no fit) | FQE | default | "
          "averaged with the time-weighted error |\n|---|---|---|---|---|---|---|---|")
    means = {name: [] for name in ("Actions", "action MSE", "time-weighted", "FQE", "default", "averaged")}
    for role, tasks in (("decide", DECIDE), ("report", REPORT)):
        for task in tasks:
            if args.settings and task not in args.settings:
                continue
            store, setting = run_of(task)
            snapshot, outer = load_setting(str(store), setting, DEFAULT_ANSWER)
            result = default_answer(store, snapshot, outer, error_rank_weight=0.0)
            averaged = default_answer(store, snapshot, outer)  # the product's default since 2026-12-24
            if args.check:
                weighted = result[WEIGHTED_ACTION_MSE].predictions[0]  # a fixed estimate: the same in every repeat
                written = averaged_as_written(result[answer], weighted, snapshot.values, outer)
                same = np.array_equal(written.predictions, averaged[answer].predictions)
                print(f"check {task}: the product's averaged row {'equals' if same else 'DIFFERS FROM'} the challenger "
                      "as written", flush=True)
            for variant, rows in (("default", result), ("averaged", averaged)):
                tally.add(role, task, variant, rows, failures(rows, answer))
            row = (result[ACTIONS], result[ACTION_MSE], result[WEIGHTED_ACTION_MSE], result[FQE], result[answer],
                   averaged[answer])
            if role == "report":
                for name, cv in zip(means, row):
                    means[name].append((cv.summary["spearman"].mean, cv.summary["regret_at_1"].mean))
            print(f"| {task} | {role} | " + " | ".join(cell(cv) for cv in row) + " |", flush=True)
    if means["default"]:
        print(f"\nreport mean ({len(means['default'])} settings), ρ / regret@1: " + "; ".join(
            f"{name} {np.mean([m[0] for m in pairs]):.3f} / {np.mean([m[1] for m in pairs]):.3f}"
            for name, pairs in means.items()))
    tally.print_decision(len(DECIDE), ties_to_challenger=False)


if __name__ == "__main__":
    main()
