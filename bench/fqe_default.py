"""LSTD-Q as the FQE beside the MLP ψ, through today's default answer (issue 22 item 3).

    .venv/bin/python bench/fqe_default.py [--settings task ...]

Each corner3 setting ran an MLP arm (MLP ψ, MLP FQE) and an LSTD arm (LSTD ψ, LSTD-Q FQE) on the same
logs, zoo and φ (bench/team_study.py). One catalog holds one arm's Ψ and FQE at a time, so each arm's is
read from the store that kept it: the 12 settings of "The closed-form ψ under today's answer" from
``bench-store/team-study-corner3-mlp`` (MLP) and ``bench-store/team-study-corner3`` (LSTD); the three new
ones from ``bench-store/team-study-corner3`` (MLP, run last) and ``bench-store/team-study-corner3-lstd``
(its catalog copied after the LSTD arm). Read-only. For each setting, today's default answer on the MLP
arm as it is, and the challenger: the same with LSTD-Q's FQE in place of the MLP FQE (its order and its
fitted row). Prints both, the FQE rows and the baselines, then the decision written in docs/RESULTS.md
before the numbers ("LSTD-Q as the FQE beside the MLP ψ"): LSTD-Q becomes the default FQE if the
challenger's mean ρ − regret@1 over the DECIDE settings is at least the default's and it is below the best
of Actions, action MSE (plain, no fit) and the MLP FQE beyond its interval on no more of them.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from inner_repeats import cell, load_setting  # noqa: E402
from psi_default import TASKS as SEEN, DecisionTally, below_bar, default_answer, newest_run_is, setting_name  # noqa: E402

from pi2vec_core.study import (ACTION_MSE, ACTIONS, DEFAULT_ANSWER, FQE, FQE_FIT, WEIGHTED_ACTION_MSE,  # noqa: E402
                               answer_row)

LIVE, MLP_COPY, LSTD_COPY = (Path(f"bench-store/team-study-corner3{suffix}") for suffix in ("", "-mlp", "-lstd"))
DECIDE = ("window-close", "dial-turn", "button-press-topdown")
REPORT = SEEN["decide"] + SEEN["report"]


def stores(task: str) -> tuple[Path, Path]:
    """(the store holding the MLP arm's Ψ and FQE, the one holding the LSTD arm's) for ``task``."""
    return (LIVE, LSTD_COPY) if task in DECIDE else (MLP_COPY, LIVE)


def with_fqe_of(snapshot, other):
    """``snapshot`` with ``other``'s FQE (the same policies) as its estimate and its fitted row."""
    if snapshot.policy_ids != other.policy_ids:
        raise SystemExit(f"{snapshot.task}: the two arms' runs hold different policies")
    return dataclasses.replace(snapshot, representations={**snapshot.representations,
                                                           FQE_FIT: other.representations[FQE_FIT]},
                               estimates={**snapshot.estimates, FQE: other.estimates[FQE]})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--settings", nargs="+", help="tasks (default: the decide and report ones)")
    args = parser.parse_args()
    answer = answer_row(DEFAULT_ANSWER, "gp")
    tally = DecisionTally(("default", "LSTD-Q FQE"), answer)
    print("| setting | role | Actions (tuned) | action MSE (no fit) | time-weighted (no fit) | FQE (MLP) | FQE (LSTD-Q) | "
          "default | with LSTD-Q's FQE |\n|---|---|---|---|---|---|---|---|---|")
    for role, tasks in (("decide", DECIDE), ("report", REPORT)):
        for task in tasks:
            if args.settings and task not in args.settings:
                continue
            setting, (mlp_store, lstd_store) = setting_name(task), stores(task)
            newest_run_is(mlp_store, setting, "mlp")
            newest_run_is(lstd_store, setting, "lstd")
            snapshot, outer = load_setting(str(mlp_store), setting, DEFAULT_ANSWER)
            lstd, _ = load_setting(str(lstd_store), setting, DEFAULT_ANSWER)
            results = {"default": default_answer(mlp_store, snapshot, outer),
                       "LSTD-Q FQE": default_answer(mlp_store, with_fqe_of(snapshot, lstd), outer)}
            for variant, result in results.items():
                tally.add(role, task, variant, result, below_bar(results["default"], result, answer))
            default, challenger = results["default"], results["LSTD-Q FQE"]
            print(f"| {task}@corner3 | {role} | {cell(default[ACTIONS])} | {cell(default[ACTION_MSE])} | "
                  f"{cell(default[WEIGHTED_ACTION_MSE])} | {cell(default[FQE])} | {cell(challenger[FQE])} | {cell(default[answer])} | "
                  f"{cell(challenger[answer])} |", flush=True)
    tally.print_decision(len(DECIDE), name=lambda v: "the MLP FQE (default)" if v == "default" else v)


if __name__ == "__main__":
    main()
