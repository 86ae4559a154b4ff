"""Keep the validation error's order unless another candidate beats it by two standard errors (issue 22 item 4).

    .venv/bin/python bench/prefer_margin.py [--settings task ...] [--margins 1 2]

Today's default answer with the preference's margin at 1 standard error (the default) and at 2 (the
challenger written in docs/RESULTS.md before any figure of its decide settings: "Keep the validation
error's order unless another candidate beats it by two standard errors"), on each setting's stored MLP
run (read-only: nothing is trained), the action errors recomputed from the stored actions. The decide
settings (handle-pull, door-close, coffee-push @corner3) need their MLP arm run first:
`bench/team_study.py --split corner3 --store bench-store/team-study-corner3 --arms mlp --answers
best-of-all-with-estimates --settings handle-pull-v3@corner3 door-close-v3@corner3 coffee-push-v3@corner3`.
The report settings are the 15 earlier corner3 settings (the MLP arm from the store that kept it, as in
bench/fqe_default.py) and the quickstart (`pi2vec-store`, after `make run`). The decision: the challenger
becomes the default if its mean ρ − regret@1 over the decide settings is higher and it is below the best of
Actions, action MSE (plain, no fit) and FQE beyond its interval on no more of them.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from fqe_default import DECIDE as FQE_DECIDE, REPORT as FQE_REPORT, stores  # noqa: E402
from inner_repeats import cell, failures, load_setting  # noqa: E402
from psi_default import DecisionTally, default_answer, newest_run_is, setting_name  # noqa: E402

from pi2vec_core.study import ACTION_MSE, ACTIONS, DEFAULT_ANSWER, FQE, WEIGHTED_ACTION_MSE, answer_row  # noqa: E402

LIVE = Path("bench-store/team-study-corner3")
DECIDE = ("handle-pull", "door-close", "coffee-push")
REPORT = (*FQE_REPORT, *FQE_DECIDE, "quickstart")


def mlp_run(task: str) -> tuple[Path, str]:
    """(store, setting) of the task's MLP run."""
    if task == "quickstart":
        return Path("pi2vec-store"), "assembly-v3"
    store = LIVE if task in DECIDE else stores(task)[0]
    newest_run_is(store, setting_name(task), "mlp")
    return store, setting_name(task)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--settings", nargs="+", help="tasks, or quickstart (default: the decide and report ones)")
    parser.add_argument("--margins", nargs=2, type=float, default=[1.0, 2.0], help="default, challenger")
    args = parser.parse_args()
    answer = answer_row(DEFAULT_ANSWER, "gp")
    margins = tuple(args.margins)
    tally = DecisionTally(margins, answer)
    print("| setting | role | Actions (tuned) | action MSE (no fit) | time-weighted (no fit) | FQE | "
          + " | ".join(f"margin {m:g}" for m in margins) + " |\n|---|---|---|---|---|---|---|---|")
    for role, tasks in (("decide", DECIDE), ("report", REPORT)):
        for task in tasks:
            if args.settings and task not in args.settings:
                continue
            store, setting = mlp_run(task)
            snapshot, outer = load_setting(str(store), setting, DEFAULT_ANSWER)
            results = {m: default_answer(store, snapshot, outer, prefer_margin=m) for m in margins}
            for margin, result in results.items():
                tally.add(role, task, margin, result, failures(result, answer))
            first = results[margins[0]]
            print(f"| {task} | {role} | {cell(first[ACTIONS])} | {cell(first[ACTION_MSE])} | "
                  f"{cell(first[WEIGHTED_ACTION_MSE])} | {cell(first[FQE])} | "
                  + " | ".join(cell(results[m][answer]) for m in margins) + " |", flush=True)
    tally.print_decision(len(DECIDE), name=lambda m: f"margin {m:g}", ties_to_challenger=False)


if __name__ == "__main__":
    main()
