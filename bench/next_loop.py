"""Simulated `pi2vec next` loops: how many evaluations until the best policy is measured.

    .venv/bin/python bench/next_loop.py [--seeds 20] [--starts 3 5] [--policies 20]
                                        [--answers best-with-baselines best-with-estimates]

A loop draws ``--policies`` policies of the AOPS cartpole set (data/aops_cartpole.npz: 76
checkpoints, the Actions representation, FQE), measures ``start`` of them (at random, never the
best), then repeats `pi2vec next --budget 1` -> `pi2vec measure` with the recommended policy's
true mean return until the best policy is measured, and counts those rounds. On the same draws:

- random order: a uniform random order of the unmeasured policies;
- ranking order: the order `pi2vec rank` gives after the start, never re-ranked;
- next (rule = ranking): the product's default, re-ranked after each measurement;
- next (rule = ucb): the acquisition rule alone (the earlier default);
- the ranking order and next (rule = ranking) again with each answer rule of --answers:
  "best-with-baselines", whose pool holds the fitted FQE estimate beside Actions (without Ψ, the
  default pool is Actions), and "best-with-estimates", whose pool holds FQE in its own order.

The product's own code makes the picks (tasks.ranking.current_ranking / current_recommendation on
a SettingState built from the arrays, as `pi2vec next` builds it from the catalog). A round that
re-measures an already measured policy counts and measures nothing new.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pi2vec_core.aggregate import actions_representation  # noqa: E402
from pi2vec_core.ranking import SelectionConfig  # noqa: E402
from pi2vec_core.setting import snapshot_of  # noqa: E402
from pi2vec_core.study import DEFAULT_ANSWER, StudyConfig  # noqa: E402
from tasks.ranking import SettingState, current_ranking, current_recommendation  # noqa: E402

BASE_METHODS = ("random order", "ranking order", "next (rule = ranking)", "next (rule = ucb)")


def methods_of(answers: list[str]) -> tuple[str, ...]:
    """The loops compared: the default answer's, then the ranking order and `next` of each other rule."""
    return BASE_METHODS + tuple(f"{kind}, {answer}" for answer in answers
                                for kind in ("ranking order", "next (rule = ranking)"))


def state_of(names, features, fqe, measured, values, rule, answer=DEFAULT_ANSWER) -> SettingState:
    counts = np.isin(np.arange(len(names)), measured).astype(int)
    snapshot = snapshot_of("sim", names, names, counts, np.where(counts > 0, values, 0.0), None, features, {}, answer,
                           fqe=fqe)
    return SettingState("sim", snapshot, StudyConfig(answer=answer), SelectionConfig(budget=1, rule=rule))


def rounds_to_best(method: str, names, features, fqe, values, start: list[int], rng, limit: int) -> int:
    best = int(np.argmax(values))
    measured = list(start)
    if method == "random order":
        order = [int(i) for i in rng.permutation(len(values)) if i not in measured]
        return order.index(best) + 1
    answer = method.rpartition(", ")[2] if ", " in method else DEFAULT_ANSWER
    if method.startswith("ranking order"):
        ranked = current_ranking(state_of(names, features, fqe, measured, values, "ranking", answer))
        return [r["policy_id"] for r in ranked].index(names[best]) + 1
    rule = "ranking" if method.startswith("next (rule = ranking)") else "ucb"
    for round_ in range(1, limit + 1):
        pick = current_recommendation(state_of(names, features, fqe, measured, values, rule, answer))[0]["policy_id"]
        index = names.index(pick)
        if index == best:
            return round_
        if index not in measured:
            measured.append(index)
    return limit + 1  # never reached the best within the limit: counted as one past it


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--starts", type=int, nargs="+", default=[3, 5])
    parser.add_argument("--policies", type=int, default=20)
    parser.add_argument("--answers", nargs="*", default=["best-with-baselines", "best-with-estimates"],
                        help="answer rules looped beside the default")
    args = parser.parse_args()
    methods = methods_of(args.answers)
    data = np.load(REPO / "data" / "aops_cartpole.npz")
    all_values = data["return_samples"].astype(float).mean(axis=1)
    all_features = actions_representation(data["actions"]).astype(float)
    started = time.perf_counter()
    print(f"AOPS cartpole: {args.policies} of 76 policies per draw, {args.seeds} draws per start; rounds until the "
          "best policy is measured (mean ± 1.96 s.e.; lower is better)\n")
    print("| measured at start | " + " | ".join(methods) + " |")
    print("|---|" + "---|" * len(methods))
    for start_size in args.starts:
        rounds = {m: [] for m in methods}
        for seed in range(args.seeds):
            rng = np.random.default_rng(seed)
            chosen = rng.choice(len(all_values), args.policies, replace=False)
            values, features, fqe = all_values[chosen], all_features[chosen], data["fqe"].astype(float)[chosen]
            names = [str(data["policy_names"][i]) for i in chosen]
            best = int(np.argmax(values))
            start = [int(i) for i in rng.permutation([i for i in range(len(values)) if i != best])[:start_size]]
            for method in methods:
                rounds[method].append(rounds_to_best(method, names, features, fqe, values, start,
                                                     np.random.default_rng(1000 + seed), args.policies))
        cells = []
        for method in methods:
            r = np.array(rounds[method], dtype=float)
            cells.append(f"{r.mean():.2f} ± {1.96 * r.std(ddof=1) / np.sqrt(len(r)):.2f}")
        print(f"| {start_size} | " + " | ".join(cells) + " |")
    print(f"\n({time.perf_counter() - started:.0f} s)")


if __name__ == "__main__":
    main()
