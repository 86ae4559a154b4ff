"""More weight on the validation error's rank: today's default against ``error_rank_weight = 2/3`` (issue 22).

    .venv/bin/python bench/error_weight.py [--settings task ...] [--weights 0.5 0.6667]

The decision written in docs/RESULTS.md before any figure of its decide settings ("More weight on the
validation error's rank"): today's default answer, each policy's rank under the answer's prediction
averaged half and half with its rank under the time-weighted action error (``error_rank_weight = 0.5``),
against the same with 2/3 of the error's rank. Printed beside them, deciding nothing: the weights 0 (the
answer's own order, the default before 2026-12-24 afternoon) and 1 (the error's order, the answer breaking
its ties). Read-only, as bench/rank_ensemble.py: each setting's stored MLP run, the action errors
recomputed from the stored actions. The decide settings need their MLP arm first (`bench/team_study.py
--split corner3 --store bench-store/team-study-corner3 --arms mlp --answers best-of-all-with-estimates
--settings <task>-v3@corner3 ...`); the report settings are the quickstart (`pi2vec-store`, after `make
run`) and every earlier corner3 setting whose store is on this machine (the others are listed as absent),
with the five unseen tasks drawn after the decision (``UNSEEN``, "The 2/3 default on five tasks no decision
saw"), whose MLP arm is built the same way. For the report settings built by bench/team_study.py it also
prints the held-out coverage of the 90% intervals in their stored runs (what the ranking shows).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from inner_repeats import cell, failures, load_setting  # noqa: E402
from prefer_margin import LIVE, mlp_run  # noqa: E402
from psi_default import DecisionTally, default_answer, newest_run_is, setting_name  # noqa: E402
from rank_ensemble import DECIDE as ENSEMBLE_DECIDE, REPORT as ENSEMBLE_REPORT  # noqa: E402

from pi2vec_core.study import ACTION_MSE, ACTIONS, DEFAULT_ANSWER, FQE, WEIGHTED_ACTION_MSE, answer_row  # noqa: E402

# Drawn at random from the 26 Metaworld v3 tasks the project had not used (numpy default_rng(202612241300)
# permutation of their sorted names); a task whose zoo has no spread of returns is replaced by the next drawn.
DECIDE = ("drawer-close", "reach", "sweep", "door-lock", "door-unlock", "hammer")
# Report only, after 2/3 became the default: drawn from the 20 tasks still unused (default_rng(202612241430)).
UNSEEN = ("plate-slide-back-side", "plate-slide-back", "handle-pull-side", "push-wall", "disassemble")
REPORT = ("quickstart", *ENSEMBLE_DECIDE, *(task for task in ENSEMBLE_REPORT if task != "quickstart"), *UNSEEN)
BASELINES = {"Actions": ACTIONS, "action MSE": ACTION_MSE, "time-weighted": WEIGHTED_ACTION_MSE, "FQE": FQE}
SHOWN = (0.0, 1.0)  # printed beside the two that decide


def run_of(task: str) -> tuple[Path, str] | None:
    """(store, setting) of the task's MLP run, or None when its store is not on this machine."""
    if task in DECIDE or task in ENSEMBLE_DECIDE or task in UNSEEN:
        store, setting = LIVE, setting_name(task)
        if not (store / "pi2vec.duckdb").is_file():
            return None
        try:
            newest_run_is(store, setting, "mlp")
        except ValueError:  # the store is here, this setting's run is not
            return None
        return store, setting
    try:
        store, setting = mlp_run(task)
    except (FileNotFoundError, IndexError, ValueError, SystemExit):
        return None
    return (store, setting) if (store / "pi2vec.duckdb").is_file() else None


def stored_coverage(task: str) -> tuple[float, int] | None:
    """(coverage, held-out returns) of the 90% intervals in the task's team-study run, when it is here."""
    path = LIVE / "team-study" / f"{task}-v3-corner3-mlp-{DEFAULT_ANSWER}.json"
    calibration = json.loads(path.read_text()).get("calibration") if path.is_file() else None
    return None if calibration is None else (calibration["coverage"], calibration["predictions"])


def weight_name(weight: float) -> str:
    return f"weight {weight:.3g}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--settings", nargs="+", help="tasks, or quickstart (default: the decide and report ones)")
    parser.add_argument("--weights", nargs=2, type=float, default=[0.5, 2 / 3], help="default, challenger")
    args = parser.parse_args()
    answer = answer_row(DEFAULT_ANSWER, "gp")
    weights = (*args.weights, *SHOWN)
    tally = DecisionTally(tuple(args.weights), answer)
    print("| setting | role | Actions (tuned) | action MSE (no fit) | time-weighted (no fit) | FQE | "
          + " | ".join(weight_name(w) for w in weights) + " |\n|---|---|---|---|---|---|" + "---|" * len(weights))
    coverage = {}
    absent, report_means = [], {name: [] for name in (*BASELINES, *map(weight_name, weights))}
    for role, tasks in (("decide", DECIDE), ("report", REPORT)):
        for task in tasks:
            if args.settings and task not in args.settings:
                continue
            run = run_of(task)
            if run is None:
                absent.append(task)
                continue
            store, setting = run
            snapshot, outer = load_setting(str(store), setting, DEFAULT_ANSWER)
            results = {w: default_answer(store, snapshot, outer, error_rank_weight=w) for w in weights}
            for weight in args.weights:
                tally.add(role, task, weight, results[weight], failures(results[weight], answer))
            base = results[weights[0]]
            row = (base[ACTIONS], base[ACTION_MSE], base[WEIGHTED_ACTION_MSE], base[FQE],
                   *(results[w][answer] for w in weights))
            print(f"| {task} | {role} | " + " | ".join(cell(cv) for cv in row) + " |", flush=True)
            if role == "report":
                if (checked := stored_coverage(task)) is not None:
                    coverage[task] = checked
                shown = {**{name: base[row] for name, row in BASELINES.items()},
                         **{weight_name(w): results[w][answer] for w in weights}}
                for name, result in shown.items():
                    report_means[name].append((result.summary["spearman"].mean, result.summary["regret_at_1"].mean))
    if absent:
        print(f"\nabsent (no store on this machine): {', '.join(absent)}")
    if report_means["Actions"]:
        print(f"\nreport mean ({len(report_means['Actions'])} settings), ρ / regret@1: " + "; ".join(
            f"{name} {np.mean([m[0] for m in pairs]):.3f} / {np.mean([m[1] for m in pairs]):.3f}"
            for name, pairs in report_means.items()))
    if coverage:
        inside = sum(share * count for share, count in coverage.values())
        total = sum(count for _, count in coverage.values())
        print("\n90% intervals of the stored runs, held-out coverage (report settings): " + "; ".join(
            f"{task} {share:.2f} of {count}" for task, (share, count) in coverage.items())
            + f"; pooled {inside / total:.3f} of {total}")
    tally.print_decision(len(DECIDE), name=weight_name, ties_to_challenger=False)


if __name__ == "__main__":
    main()
