"""Candidates for the product's default answer, measured on the state-policy study's Ψ (issue 12, item 3).

    .venv/bin/python bench/default_candidates.py [--store bench-store/study] [--repeats 10]

Reads the study's catalog (read-only: the Ψ, Actions and measured returns that
bench/metaworld_study.py left there; nothing is trained) and cross-validates, on the study's
outer folds (3 folds × --repeats, --seed 0 = the study's), every candidate rule for the default:

  Actions                    the baseline to beat
  BEST-φ                     today's default: the Ψ with the best inner-CV regret@1 per outer fold
  BEST-φ or Actions          the same inner CV, Actions among the candidates (a measured fallback)
  mean of Ψ                  the average of the ridge predictions of every Ψ (no selection)
  mean of Ψ and Actions      the same, Actions included
  Ψ state ⊕ Actions          one ridge on both, each block standardised and scaled by 1/√dim
  BEST-φ, standardised       BEST-φ on Ψ standardised per dimension

To avoid tuning to the test, a rule is chosen on DECIDE (assembly, button-press) and the others
are reported after; the table says which rows are which.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import duckdb
import numpy as np

from pi2vec_core.evaluation import (RegressionConfig, best_phi_cross_validate, collect_folds, cross_validate,
                                    cv_splits, fit_regressor)

DECIDE = ("assembly-v3", "button-press-v3")
REPORT = ("bin-picking-v3", "drawer-open-v3")
FOLDS = 3


def load_setting(con, task: str) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(returns [P], name -> [P, D]) of one task's policies: every Ψ row and Actions."""
    policies = con.execute("select policy_id, measured_return from policies where task = ? and status = 'ok' "
                           "and measured_return is not null order by added_at, name", [task]).fetchall()
    ids = [p for p, _ in policies]
    marks = ",".join("?" * len(ids))
    keys = con.execute(f"select dataset_key, count(distinct policy_id) from psi where policy_id in ({marks}) "
                       "group by dataset_key order by 2 desc", ids).fetchall()
    key = keys[0][0]
    representations = {}
    for encoder, variant in con.execute("select distinct encoder, variant from psi where dataset_key = ? "
                                        "order by 1, 2", [key]).fetchall():
        rows = dict(con.execute(f"select policy_id, vector from psi where dataset_key = ? and encoder = ? and "
                                f"variant = ? and policy_id in ({marks})", [key, encoder, variant, *ids]).fetchall())
        name = f"π2vec {'Δ' if variant == 'delta' else ''}{encoder}"
        representations[name] = np.array([rows[i] for i in ids], dtype=float)
    actions = dict(con.execute(f"select policy_id, vector from baselines where dataset_key = ? and baseline = "
                               f"'actions' and policy_id in ({marks})", [key, *ids]).fetchall())
    representations["Actions"] = np.array([actions[i] for i in ids], dtype=float)
    return np.array([v for _, v in policies], dtype=float), representations


def blocks(parts: list[np.ndarray], train: np.ndarray) -> np.ndarray:
    """Concatenate blocks, each standardised on ``train`` and scaled by 1/√dim (equal weight per block)."""
    out = []
    for part in parts:
        mean, std = part[train].mean(0), part[train].std(0) + 1e-8
        out.append((part - mean) / std / np.sqrt(part.shape[1]))
    return np.concatenate(out, axis=1)


def candidates(values: np.ndarray, reps: dict[str, np.ndarray], repeats: int, seed: int) -> dict:
    psis = {n: r for n, r in reps.items() if n != "Actions"}
    splits = cv_splits(len(values), FOLDS, repeats, seed)
    ridge = RegressionConfig()

    def mean_of(names):
        def predict(train, test):
            return np.mean([fit_regressor(reps[n][train], values[train], ridge).predict(reps[n][test])
                            for n in names], axis=0)
        return collect_folds(values, splits, FOLDS, predict)

    def concatenated(train, test):
        joined = blocks([reps["π2vec state"], reps["Actions"]], train)
        return fit_regressor(joined[train], values[train], ridge).predict(joined[test])

    return {
        "Actions": cross_validate(reps["Actions"], values, FOLDS, repeats, seed, ridge),
        "BEST-φ (today's default)": best_phi_cross_validate(psis, values, FOLDS, repeats, seed, ridge),
        "BEST-φ or Actions": best_phi_cross_validate(reps, values, FOLDS, repeats, seed, ridge),
        "mean of Ψ": mean_of(sorted(psis)),
        "mean of Ψ and Actions": mean_of(sorted(reps)),
        "Ψ state ⊕ Actions": collect_folds(values, splits, FOLDS, concatenated),
        "BEST-φ, standardised": best_phi_cross_validate(psis, values, FOLDS, repeats, seed,
                                                        RegressionConfig(standardize=True)),
    }


def cell(summary) -> str:
    return f"{summary.mean:.3f} ± {(summary.high - summary.low) / 2:.3f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--store", type=Path, default=Path("bench-store/study"))
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0, help="fold seed (0: the study's folds)")
    args = parser.parse_args()
    con = duckdb.connect(str(args.store / "pi2vec.duckdb"), read_only=True)
    per_task = {}
    for task in (*DECIDE, *REPORT):
        values, reps = load_setting(con, task)
        per_task[task] = candidates(values, reps, args.repeats, args.seed)
        print(f"\n### {task} ({len(values)} policies; {'decide' if task in DECIDE else 'report'})\n")
        print("| rule | Spearman ρ | regret@1 |\n|---|---|---|")
        for name, result in per_task[task].items():
            print(f"| {name} | {cell(result.summary['spearman'])} | {cell(result.summary['regret_at_1'])} |")
    names = list(next(iter(per_task.values())))
    for label, tasks in (("decided on: assembly, button-press", DECIDE), ("reported: bin-picking, drawer-open", REPORT),
                         ("all four", (*DECIDE, *REPORT))):
        print(f"\n### mean over tasks, {label}\n")
        print("| rule | Spearman ρ | regret@1 |\n|---|---|---|")
        for name in names:
            rho = np.mean([per_task[t][name].summary["spearman"].mean for t in tasks])
            regret = np.mean([per_task[t][name].summary["regret_at_1"].mean for t in tasks])
            print(f"| {name} | {rho:.3f} | {regret:.3f} |")


if __name__ == "__main__":
    main()
