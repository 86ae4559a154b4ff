"""Candidates for the product's default answer, measured on a study's Ψ (issue 12, item 3).

    .venv/bin/python bench/default_candidates.py [--store bench-store/study] [--repeats 10] [--seed 0]

Reads a study's catalog (read-only: the Ψ, Actions and measured returns that
bench/metaworld_study.py or bench/camera_study.py left there; nothing is trained) and
cross-validates, on the study's outer folds (3 folds × --repeats, --seed 0 = the study's), every
candidate rule for the default answer. A setting is one catalog task (`assembly-v3` in the state
study, `assembly-v3@corner` in the camera study).

To avoid tuning to the test, a rule is chosen on the settings of DECIDE (assembly, button-press)
and reported on the others; the tables say which rows are which. Rules marked "(not shippable)"
give predictions but no single representation the GP and `pi2vec next` could use.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import duckdb
import numpy as np
from scipy.optimize import nnls

from pi2vec_core.evaluation import (RegressionConfig, best_phi_cross_validate, collect_folds, cross_validate,
                                    cv_splits, fit_regressor)
from pi2vec_core.study import JOINED, PAPER_ANSWER, StudyConfig, gp_answer_cross_validate, join_blocks, with_joined
from pi2vec_core.uncertainty import Evidence

DECIDE = ("assembly-v3", "button-press-v3")
FOLDS = 3
ACTIONS = "Actions"


def load_setting(con, setting: str) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(returns [P], name -> [P, D]) of one setting's policies: every Ψ row and Actions."""
    policies = con.execute("select policy_id, measured_return from policies where task = ? and status = 'ok' "
                           "and measured_return is not null order by added_at, name", [setting]).fetchall()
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
        name = f"π2vec {'Δ' if variant == 'delta' else ''}{encoder.split(':')[0]}"
        representations[name] = np.array([rows[i] for i in ids], dtype=float)
    actions = dict(con.execute(f"select policy_id, vector from baselines where dataset_key = ? and baseline = "
                               f"'actions' and policy_id in ({marks})", [key, *ids]).fetchall())
    representations[ACTIONS] = np.array([actions[i] for i in ids], dtype=float)
    return np.array([v for _, v in policies], dtype=float), representations


def candidates(values: np.ndarray, reps: dict[str, np.ndarray], repeats: int, seed: int, gp: bool) -> dict:
    psis = tuple(sorted(n for n in reps if n != ACTIONS))
    joined, _ = with_joined(reps, {}, psis, ACTIONS)
    joins = {n + JOINED: joined[n + JOINED] for n in psis}
    splits = cv_splits(len(values), FOLDS, repeats, seed)
    ridge = RegressionConfig()

    def best(pool, **options):
        return best_phi_cross_validate(pool, values, FOLDS, repeats, seed, ridge, **options)

    def folds_of(predict):
        return collect_folds(values, splits, FOLDS, predict)

    def mean_of(names):
        return folds_of(lambda train, test: np.mean(
            [fit_regressor(reps[n][train], values[train], ridge).predict(reps[n][test]) for n in names], axis=0))

    def stacked(train, test):
        # non-negative weights on inner out-of-fold predictions of every representation
        names = sorted(reps)
        inner = np.stack([cross_validate(reps[n][train], values[train], FOLDS, 3, seed, ridge).predictions.mean(0)
                          for n in names], axis=1)
        offset = values[train].mean()
        weights, _ = nnls(inner - offset, values[train] - offset)
        weights = weights / weights.sum() if weights.sum() > 0 else np.full(len(names), 1 / len(names))
        return offset + sum(w * (fit_regressor(reps[n][train], values[train], ridge).predict(reps[n][test]) - offset)
                            for w, n in zip(weights, names))

    def every_block(train, test):
        matrix = join_blocks([reps[n] for n in sorted(reps)])
        return fit_regressor(matrix[train], values[train], ridge).predict(matrix[test])

    study = StudyConfig(FOLDS, repeats, seed, **PAPER_ANSWER)

    def gp_answer(pool):  # the product's code path for evaluation.predictor = "gp"
        return gp_answer_cross_validate({n: joined[n] for n in pool}, Evidence(np.ones(len(values), int), values), study)

    def with_alphas(pool):
        # ridge with α on X·s predicts as ridge with α/s² on X: α ∈ {0.1, 1, 10} as three candidates
        return {f"{n} α={a:g}": r / np.sqrt(a) for n, r in pool.items() for a in (0.1, 1.0, 10.0)}

    rules = {
        ACTIONS: cross_validate(reps[ACTIONS], values, FOLDS, repeats, seed, ridge),
        "BEST-φ (today's default)": best({n: reps[n] for n in psis}),
        "BEST-φ, inner CV × 3 shuffles": best({n: reps[n] for n in psis}, inner_repeats=3),
        "BEST-φ by inner ρ": best({n: reps[n] for n in psis}, criterion="spearman"),
        "BEST-φ or Actions": best(reps),
        "BEST of Ψ ⊕ Actions": best(joins),
        "BEST of Ψ, Actions, Ψ ⊕ Actions": best({**reps, **joins}),
        "BEST of Ψ, Actions, Ψ ⊕ Actions by inner LOO NMAE": best({**reps, **joins}, inner_folds=len(values),
                                                                 criterion="nmae"),
        "BEST of all, α ∈ {0.1, 1, 10} by inner CV": best(with_alphas({**reps, **joins})),
        "BEST-φ, α ∈ {0.1, 1, 10} by inner CV": best(with_alphas({n: reps[n] for n in psis})),
        "Ψ state ⊕ Actions": cross_validate(joins["π2vec state" + JOINED], values, FOLDS, repeats, seed, ridge),
        "every Ψ ⊕ Actions (one ridge)": folds_of(every_block),
        "mean of Ψ and Actions (not shippable)": mean_of(sorted(reps)),
        "stacked, NNLS on inner OOF (not shippable)": folds_of(stacked),
    }
    random = [n for n in psis if n.startswith("π2vec random")]
    if random:
        rules["Ψ random ⊕ Actions"] = cross_validate(joins[random[0] + JOINED], values, FOLDS, repeats, seed, ridge)
    if gp:  # the GP's posterior mean as the predictor (evaluation.predictor = "gp")
        rules["GP mean on Actions"] = gp_answer((ACTIONS,))
        rules["GP mean on Ψ state ⊕ Actions"] = gp_answer(("π2vec state" + JOINED,))
        rules["GP mean, best-phi (BEST-φ's pick)"] = gp_answer(psis)
        rules["GP mean, best-phi-or-actions"] = gp_answer(psis + (ACTIONS,))
        rules["GP mean, best-joined"] = gp_answer(tuple(joins))
        rules["GP mean, best-of-all"] = gp_answer(tuple(sorted(joined)))
    return rules


def cell(summary) -> str:
    return f"{summary.mean:.3f} ± {summary.half_width:.3f}"


def mean_table(per_setting: dict, settings: list[str]) -> list[str]:
    lines = ["| rule | Spearman ρ | regret@1 |", "|---|---|---|"]
    for name in next(iter(per_setting.values())):
        rho = np.mean([per_setting[s][name].summary["spearman"].mean for s in settings])
        regret = np.mean([per_setting[s][name].summary["regret_at_1"].mean for s in settings])
        lines.append(f"| {name} | {rho:.3f} | {regret:.3f} |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--store", type=Path, default=Path("bench-store/study"))
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0, help="fold seed (0: the study's folds)")
    parser.add_argument("--quiet", action="store_true", help="print only the means over settings")
    parser.add_argument("--settings", nargs="+", help="only these settings (default: every one in the store)")
    parser.add_argument("--no-gp", action="store_true", help="leave out the GP-mean rules (the slow part)")
    args = parser.parse_args()
    con = duckdb.connect(str(args.store / "pi2vec.duckdb"), read_only=True)
    settings = [s for (s,) in con.execute("select distinct task from policies where measured_return is not null "
                                          "order by 1").fetchall() if not args.settings or s in args.settings]
    per_setting = {}
    for setting in settings:
        values, reps = load_setting(con, setting)
        per_setting[setting] = candidates(values, reps, args.repeats, args.seed, not args.no_gp)
        if not args.quiet:
            role = "decide" if setting.split("@")[0] in DECIDE else "report"
            print(f"\n### {setting} ({len(values)} policies; {role})\n")
            print("| rule | Spearman ρ | regret@1 |\n|---|---|---|")
            for name, result in per_setting[setting].items():
                print(f"| {name} | {cell(result.summary['spearman'])} | {cell(result.summary['regret_at_1'])} |")
    decide = [s for s in settings if s.split("@")[0] in DECIDE]
    report = [s for s in settings if s not in decide]
    for label, group in (("decide", decide), ("report", report), ("all", settings)):
        if group:
            print(f"\n### mean over the {len(group)} {label} settings: {', '.join(group)}\n")
            print("\n".join(mean_table(per_setting, group)))


if __name__ == "__main__":
    main()
