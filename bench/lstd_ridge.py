"""A stronger ridge for the closed-form ψ, through today's default answer (issue 22 item 2).

    .venv/bin/python bench/lstd_ridge.py --stage 1
    .venv/bin/python bench/lstd_ridge.py --stage 2 --challenger lstd10

Each setting ran once per ψ arm on the same logs, zoo and φ (`bench/team_study.py --split corner3 --arms
<arm>`); after each arm the store's catalog was copied to ``<store>-<arm>`` (stage 2: ``<store>-stage2-<arm>``;
with links to the store's actions, datasets and imports), so every arm's newest run of a setting can be
read back. Nothing is
trained here: each arm's Ψ and FQE are evaluated with today's default answer on the runs' own outer folds
(as bench/psi_default.py does). The rule was written in docs/RESULTS.md before the numbers ("A stronger
ridge for the closed-form ψ"): stage 1 picks the LSTD arm with the best mean ρ − regret@1 over its five
settings and lets it go on if that is at least the MLP arm's minus 0.05; stage 2 adopts it if, over three
new settings, its mean is at least the MLP's and it is below the best of Actions, action MSE and the MLP
arm's FQE beyond its interval on no more of them.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from inner_repeats import cell  # noqa: E402
from psi_default import DecisionTally, arm_results, below_bar, setting_name, training_seconds  # noqa: E402

from pi2vec_core.study import ACTION_MSE, ACTIONS, DEFAULT_ANSWER, FQE, answer_row  # noqa: E402

STAGES = {1: ("plate-slide-back-side", "plate-slide-back", "handle-pull-side", "push-wall", "disassemble"),
          2: ("pick-place", "pick-out-of-hole", "stick-push")}
LSTD_ARMS = ("lstd", "lstd10", "lstd100")
GATE = 0.05  # stage 1: the challenger goes on within this of the MLP's mean (it is the best of three)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stage", type=int, choices=sorted(STAGES), required=True)
    parser.add_argument("--challenger", choices=LSTD_ARMS, help="stage 2: the arm stage 1 chose")
    parser.add_argument("--store", type=Path, default=Path("bench-store/team-study-corner3"))
    parser.add_argument("--settings", nargs="+", help="tasks (default: the stage's)")
    args = parser.parse_args()
    if args.stage == 2 and not args.challenger:
        parser.error("--stage 2 needs --challenger")
    arms = ("mlp", *(LSTD_ARMS if args.stage == 1 else (args.challenger,)))
    answer = answer_row(DEFAULT_ANSWER, "gp")
    tally = DecisionTally(arms[:2] if args.stage == 2 else arms, answer)
    criteria = {arm: [] for arm in arms}
    print("| setting | Actions (tuned) | action MSE (no fit) | FQE [mlp] | "
          + " | ".join(f"answer [{arm}]" for arm in arms) + " | training s " + " / ".join(arms) + " |")
    print("|---" * (5 + len(arms)) + "|")
    tasks = args.settings or STAGES[args.stage]
    for task in tasks:
        setting = setting_name(task)
        stores = {arm: Path(f"{args.store}-{'stage2-' if args.stage == 2 else ''}{arm}") for arm in arms}
        results = {arm: arm_results(stores[arm], setting, arm) for arm in arms}
        seconds = [training_seconds(stores[arm], setting, arm) for arm in arms]
        for arm in arms:
            summary = results[arm][answer].summary
            criteria[arm].append(summary["spearman"].mean - summary["regret_at_1"].mean)
            if arm in tally.variants:
                tally.add("decide", task, arm, results[arm], below_bar(results["mlp"], results[arm], answer))
        mlp = results["mlp"]
        print(f"| {task}@corner3 | {cell(mlp[ACTIONS])} | {cell(mlp[ACTION_MSE])} | {cell(mlp[FQE])} | "
              + " | ".join(cell(results[arm][answer]) for arm in arms)
              + " | " + " / ".join(f"{s:.0f}" for s in seconds) + " |", flush=True)
    means = {arm: float(np.mean(c)) for arm, c in criteria.items()}
    print("\nmean ρ − regret@1 of the answer: " + ", ".join(f"{arm} {m:.3f}" for arm, m in means.items()))
    print("below a baseline beyond its interval: "
          + ", ".join(f"{arm} {tally.failed[arm] or 'none'}" for arm in tally.variants))
    if len(tasks) < len(STAGES[args.stage]):
        print("decision: not every setting of the stage ran; no decision")
    elif args.stage == 1:
        challenger = max(LSTD_ARMS, key=means.get)
        go_on = means[challenger] >= means["mlp"] - GATE
        print(f"stage 1: the challenger is {challenger} ({means[challenger]:.3f} against the MLP's "
              f"{means['mlp']:.3f}); " + ("it goes on to stage 2" if go_on else "the MLP stays, no stage 2"))
    else:
        tally.print_decision(len(tasks))


if __name__ == "__main__":
    main()
