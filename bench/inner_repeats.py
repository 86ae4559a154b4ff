"""Answer rules and the inner CV's partitions, side by side on stored runs (evaluation only).

    .venv/bin/python bench/inner_repeats.py [--variants best-with-estimates:1 best-with-estimates:10]
                                            [--split inner|prefer|pooled|anchored|fresh] [--settings pi2vec-store:assembly-v3 ...]

Reads each setting's newest completed run from its store (read-only: the Ψ, Actions, action MSE, FQE
and measured returns the run left; nothing is trained) and runs the study once per variant
``answer:inner_repeats`` (the GP predictor), on the run's own outer folds. Prints per setting the
answer row and the baselines (Actions tuned, action MSE and FQE as they are), the representation
the ranking picks with every policy measured, and the decision written in docs/RESULTS.md before
the figures: over the DECIDE settings, each variant's mean ρ − regret@1 and the settings where it
is below the best baseline by more than its own interval; a later variant replaces the first if
its criterion is higher (not lower, for the default variants: "A steadier pick") and it fails on
no more settings ("Plain Actions and plain Ψ in the answer's pool": --variants
best-with-estimates:10 best-of-all-with-estimates:10; "Keep the team's own estimate unless another
candidate clearly beats it": --split prefer --variants best-of-all-with-estimates:10
best-of-all-with-estimates:10:prefer; "Judge each candidate on all its training policies at once":
--split pooled --variants best-of-all-with-estimates:10:prefer best-of-all-with-estimates:10:prefer:pooled;
"An answer that adds to the validation error": --split anchored --variants
best-of-all-with-estimates:10:prefer:pooled best-averaged-with-action-mse:10:prefer:pooled).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pi2vec_core.study import (ACTION_MSE, ACTIONS, FQE, StudyConfig, answer_row,  # noqa: E402
                               ranking_representation, run_study)

DEFAULT_VARIANTS = ("best-with-estimates:1", "best-with-estimates:10")
CORNER3 = "bench-store/team-study-corner3"
DECIDE = ("pi2vec-store:assembly-v3", f"{CORNER3}:team-assembly-v3-corner3@corner3",
          f"{CORNER3}:team-button-press-v3-corner3@corner3")
REPORT = (f"{CORNER3}:team-door-open-v3-corner3@corner3", f"{CORNER3}:team-drawer-open-v3-corner3@corner3",
          f"{CORNER3}:team-bin-picking-v3-corner3@corner3")
# "Keep the team's own estimate unless another candidate clearly beats it" (--split prefer): decided on
# two settings no earlier decision saw, reported on all six above.
SPLITS = {"inner": (DECIDE, REPORT),
          "prefer": ((f"{CORNER3}:team-window-open-v3-corner3@corner3", f"{CORNER3}:team-push-v3-corner3@corner3"),
                     DECIDE + REPORT),
          # "Judge each candidate on all its training policies at once": the five settings that decided before
          "pooled": ((*DECIDE, f"{CORNER3}:team-window-open-v3-corner3@corner3", f"{CORNER3}:team-push-v3-corner3@corner3"),
                     REPORT),
          # "An answer that adds to the validation error": three new settings decide, the five untouched report
          "anchored": (tuple(f"{CORNER3}:team-{task}-v3-corner3@corner3" for task in ("faucet-open", "coffee-button", "sweep-into")),
                       tuple(f"{CORNER3}:team-{task}-v3-corner3@corner3"
                             for task in ("door-open", "drawer-open", "bin-picking", "handle-press", "plate-slide"))),
          # "The defaults on two settings no decision saw": report only
          "fresh": ((), (f"{CORNER3}:team-handle-press-v3-corner3@corner3", f"{CORNER3}:team-plate-slide-v3-corner3@corner3"))}


def load_setting(store: str, setting: str, answer: str):
    """The snapshot of the setting's newest completed run with its pool built for ``answer``, and its outer CV."""
    from storage.catalog import Catalog
    from tasks.ranking import load_state

    catalog = Catalog.open_existing(Path(store))
    run_id = catalog.latest_run(setting)
    if run_id is None:
        return None
    state = load_state(catalog, run_id, answer)
    study = state.study
    return state.snapshot, {"folds": study.folds, "repeats": study.repeats, "seed": study.seed, "alpha": study.alpha}


def study_rows(snapshot, study: StudyConfig) -> tuple[dict, str, float]:
    """(row -> CVResult, the ranking's pick with every policy measured, CPU seconds)."""
    measured = snapshot.measured
    fitted = snapshot.rows(measured)
    unfitted = {name: estimate[measured] for name, estimate in snapshot.estimates.items()}
    started = time.process_time()
    results = run_study(snapshot.values, fitted, (), unfitted, study, snapshot.candidates, snapshot.evidence())
    chosen = ranking_representation(snapshot.values, fitted, snapshot.candidates, study)
    return results, chosen, time.process_time() - started


def mean_half(result, metric: str) -> tuple[float, float]:
    summary = result.summary[metric]
    return summary.mean, float(np.nan_to_num((summary.high - summary.low) / 2))


def failures(results: dict, answer: str) -> list[str]:
    """Where the answer is below the best baseline by more than its own interval: bench/team_study.py's test."""
    from team_study import below_baselines

    rows = {name: {m: (s.mean, s.low, s.high) for m, s in results[name].summary.items()}
            for name in (ACTIONS, ACTION_MSE, FQE, answer) if name in results}
    rows = {f"{FQE} [ψ]" if name == FQE else name: row for name, row in rows.items()}
    return below_baselines(rows, answer, "ψ")


def print_picks(result) -> None:
    """How often each representation was picked over the outer folds, and its held-out ρ / regret@1 there."""
    for name in dict.fromkeys(result.chosen):
        folds = [i for i, chosen in enumerate(result.chosen) if chosen == name]
        print(f"    picked {name}: {len(folds)} of {len(result.chosen)} folds, ρ "
              f"{np.nanmean(result.per_fold['spearman'][folds]):.3f} / regret@1 "
              f"{np.mean(result.per_fold['regret_at_1'][folds]):.3f}")


def cell(result) -> str:
    (rho, rho_half), (regret, regret_half) = mean_half(result, "spearman"), mean_half(result, "regret_at_1")
    return f"{rho:.3f} ± {rho_half:.3f} / {regret:.3f} ± {regret_half:.3f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variants", nargs="+", default=list(DEFAULT_VARIANTS),
                        help="answer:inner_repeats[:prefer[:criterion]] (prefer: prefer_estimates; criterion: "
                             "inner_criterion, default regret_at_1)")
    parser.add_argument("--split", choices=list(SPLITS), default="inner", help="which settings decide")
    parser.add_argument("--picks", action="store_true", help="print the answer's pick in the outer folds")
    parser.add_argument("--settings", nargs="+", help="store:setting (default: the split's decide and report ones)")
    args = parser.parse_args()
    decide, report = SPLITS[args.split]
    args.settings = args.settings or [*decide, *report]
    variants = [(answer, int(inner), prefer == "prefer", criterion or "regret_at_1")
                for answer, inner, prefer, criterion in (f"{v}:::".split(":")[:4] for v in args.variants)]
    criteria: dict[int, list[float]] = {i: [] for i in range(len(variants))}
    failed: dict[int, dict[str, list[str]]] = {i: {} for i in range(len(variants))}
    reported: dict[int, dict[str, list[str]]] = {i: {} for i in range(len(variants))}
    print("| setting | role | answer | inner | Actions (tuned) | action MSE (no fit) | FQE | answer row | ranking picks "
          "| CPU-s |\n|---|---|---|---|---|---|---|---|---|---|")
    for spec in args.settings:
        store, _, setting = spec.partition(":")
        role = "decide" if spec in decide else "report"
        for i, (answer, inner, prefer, criterion) in enumerate(variants):
            loaded = load_setting(store, setting, answer)
            if loaded is None:
                print(f"| {setting} | (no completed run in {store}) |")
                break
            snapshot, outer = loaded
            study = StudyConfig(**outer, answer=answer, inner_repeats=inner, prefer_estimates=prefer,
                                inner_criterion=criterion)
            results, chosen, seconds = study_rows(snapshot, study)
            row = answer_row(answer, "gp")
            baselines = [cell(results[n]) if n in results else "n/a" for n in (ACTIONS, ACTION_MSE, FQE)]
            label = answer + (" (prefer estimates)" if prefer else "") + (f" ({criterion})" if criterion != "regret_at_1" else "")
            print(f"| {setting} | {role} | {label} | {inner} | {' | '.join(baselines)} | {cell(results[row])} | "
                  f"{chosen} | {seconds:.1f} |", flush=True)
            if args.picks:
                print_picks(results[row])
            if role == "decide":
                summary = results[row].summary
                criteria[i].append(summary["spearman"].mean - summary["regret_at_1"].mean)
                if below := failures(results, row):
                    failed[i][setting] = below
            else:
                reported[i][setting] = failures(results, row)
    print("\nreport settings (decide nothing): where below a baseline beyond its interval")
    for i, name in enumerate(args.variants):
        print(f"  {name}: {({s: b for s, b in reported[i].items() if b}) or 'none'}")
    if not decide:
        print("\nreport only: this split decides nothing")
        return
    if any(len(c) < len(decide) for c in criteria.values()):
        print("\ndecision: not every decide setting has run")
        return
    means = {i: float(np.mean(c)) for i, c in criteria.items()}
    lenient = tuple(args.variants) == DEFAULT_VARIANTS  # "A steadier pick": not lower
    chosen = 0
    for i in range(1, len(variants)):
        better = means[i] >= means[chosen] if lenient else means[i] > means[chosen]
        if better and len(failed[i]) <= len(failed[chosen]):
            chosen = i
    print("\ndecision: mean ρ − regret@1 over the decide settings and where below a baseline beyond its interval:")
    for i, name in enumerate(args.variants):
        print(f"  {name}: {means[i]:.3f}; {failed[i] or 'none'}")
    print(f"  chosen: {args.variants[chosen]}")


if __name__ == "__main__":
    main()
