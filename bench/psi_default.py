"""The closed-form ψ against the MLP, through today's default answer (issue 22 item 2).

    .venv/bin/python bench/psi_default.py [--mlp-store bench-store/team-study-corner3-mlp]
                                          [--lstd-store bench-store/team-study-corner3] [--settings setting ...]

Each corner3 setting ran twice on the same logs, zoo and φ: the MLP arm (`bench/team_study.py --split
corner3 --arms mlp`), whose catalog was copied aside before the LSTD arm overwrote the store's Ψ and FQE
rows (``--mlp-store``: that copy, with links to the store's actions, datasets and imports), and the LSTD
arm (`--arms lstd`). Reads each arm's newest completed run of the setting (read-only: nothing is
trained), recomputes both action errors from the stored actions (as bench/weighted_action_mse.py does),
and evaluates today's default answer on each arm's Ψ and FQE with the runs' own outer folds. Prints per
setting both arms' answer, the baselines, and each arm's training-stage seconds, then the decision
written in docs/RESULTS.md before the numbers ("The closed-form ψ under today's answer"): `lstd` becomes
the default ψ if its mean ρ − regret@1 over the DECIDE settings is at least the MLP's and it is below the
best of Actions, action MSE (plain, no fit) and the MLP arm's FQE beyond its interval on no more settings.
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

from inner_repeats import cell, load_setting  # noqa: E402
from team_study import below_baselines  # noqa: E402
from weighted_action_mse import setting_errors, with_errors  # noqa: E402

from pi2vec_core.study import (ACTION_MSE, ACTIONS, DEFAULT_ANSWER, FQE, WEIGHTED_ACTION_MSE,  # noqa: E402
                               StudyConfig, answer_row, run_study)

TASKS = {"decide": ("assembly", "button-press", "window-open", "push", "faucet-open", "coffee-button", "sweep-into"),
         "report": ("door-open", "drawer-open", "bin-picking", "handle-press", "plate-slide")}
ARMS = ("mlp", "lstd")


def setting_name(task: str) -> str:
    return f"team-{task}-v3-corner3@corner3"


def training_seconds(store: Path, setting: str, arm: str) -> float:
    """The training stage of the run that trained the arm (its first run of the setting; later ones hit the cache)."""
    from storage.catalog import Catalog

    rows = Catalog.open_existing(store).query(
        "select stage_seconds, config->>'$.config_path' from runs where status = 'completed' and task = ?", [setting])
    return max(json.loads(seconds).get("training", 0.0) for seconds, path in rows if f"-{arm}-" in Path(path).name)


def arm_results(store: Path, setting: str, arm: str):
    """Today's default answer evaluated on the arm's newest run of ``setting``: row -> CVResult."""
    newest_run_is(store, setting, arm)
    return default_answer(store, *load_setting(str(store), setting, DEFAULT_ANSWER))


def newest_run_is(store: Path, setting: str, arm: str) -> None:
    """Exits unless the newest completed run of ``setting`` in ``store`` is ``arm``'s (bench/team_study.py's names)."""
    from storage.catalog import Catalog

    catalog = Catalog.open_existing(store)
    (config_path,), = catalog.query("select config->>'$.config_path' from runs where run_id = ?",
                                    [catalog.latest_run(setting)])
    if f"-{arm}-" not in Path(config_path).name:
        raise SystemExit(f"{store}: the newest run of {setting} is not the {arm} arm's ({config_path})")


def default_answer(store: Path, snapshot, outer: dict, **study):
    """Today's default answer (with ``study``'s StudyConfig fields changed) and every row on ``snapshot``,
    both action errors recomputed from the store's actions (the runs before the weighted error did not
    store it): row -> CVResult."""
    plain, weighted = setting_errors(store, snapshot)
    changed = with_errors(snapshot, plain, weighted, DEFAULT_ANSWER)
    unfitted = {name: estimate[changed.measured] for name, estimate in changed.estimates.items()}
    return run_study(changed.values, changed.rows(changed.measured), (), unfitted, StudyConfig(**outer, **study),
                     changed.candidates, changed.evidence())


def as_rows(results: dict, names) -> dict:
    return {name: {m: (s.mean, s.low, s.high) for m, s in results[name].summary.items()} for name in names}


def below_bar(bar: dict, result: dict, answer: str) -> list[str]:
    """Where ``result``'s answer is below the best of ``bar``'s Actions, action MSE and FQE (the MLP arm's
    rows) beyond the answer's own interval."""
    rows = as_rows(bar, (ACTIONS, ACTION_MSE, FQE))
    rows[f"{FQE} [mlp]"] = rows.pop(FQE)
    return below_baselines({**rows, answer: as_rows(result, (answer,))[answer]}, answer, "mlp")


class DecisionTally:
    """The pre-registered rule's bookkeeping, per variant: ρ − regret@1 of the answer on each decide setting
    and where it is below the bar there; on the report settings, only where it is below."""

    def __init__(self, variants, answer: str):
        self.variants, self.answer = tuple(variants), answer
        self.criteria = {v: [] for v in self.variants}
        self.failed = {v: {} for v in self.variants}
        self.reported = {v: {} for v in self.variants}

    def add(self, role: str, task: str, variant, result: dict, below: list[str]) -> None:
        if role == "decide":
            summary = result[self.answer].summary
            self.criteria[variant].append(summary["spearman"].mean - summary["regret_at_1"].mean)
            if below:
                self.failed[variant][task] = below
        else:
            self.reported[variant][task] = below

    def print_decision(self, decide_settings: int, name=str, ties_to_challenger: bool = True) -> None:
        """The report settings' failures, then the rule over the decide settings: the second variant replaces
        the first if its mean is higher (or equal, with ``ties_to_challenger``) and it fails on no more."""
        print("\nreport settings (decide nothing): where the answer is below a baseline beyond its interval")
        for variant in self.variants:
            print(f"  {name(variant)}: {({s: b for s, b in self.reported[variant].items() if b}) or 'none'}")
        if len(self.criteria[self.variants[0]]) < decide_settings:
            print("\ndecision: not every decide setting ran; no decision")
            return
        means = {v: float(np.mean(c)) for v, c in self.criteria.items()}
        default, challenger = self.variants
        higher = means[challenger] >= means[default] if ties_to_challenger else means[challenger] > means[default]
        chosen = challenger if higher and len(self.failed[challenger]) <= len(self.failed[default]) else default
        print("\ndecision: mean ρ − regret@1 over the decide settings, and where below a baseline beyond its interval:")
        for variant in self.variants:
            print(f"  {name(variant)}: {means[variant]:.3f}; {self.failed[variant] or 'none'}")
        print(f"  chosen: {name(chosen)}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mlp-store", type=Path, default=Path("bench-store/team-study-corner3-mlp"))
    parser.add_argument("--lstd-store", type=Path, default=Path("bench-store/team-study-corner3"))
    parser.add_argument("--settings", nargs="+", help="tasks (default: the decide and report ones)")
    args = parser.parse_args()
    stores = {"mlp": args.mlp_store, "lstd": args.lstd_store}
    answer = answer_row(DEFAULT_ANSWER, "gp")
    tally = DecisionTally(ARMS, answer)
    seconds = {arm: [] for arm in ARMS}
    print("| setting | role | Actions (tuned) | action MSE (no fit) | time-weighted (no fit) | FQE [mlp] | FQE [lstd] | "
          "answer [mlp] | answer [lstd] | training s mlp / lstd |\n|---|---|---|---|---|---|---|---|---|---|")
    for role, tasks in TASKS.items():
        for task in tasks:
            if args.settings and task not in args.settings:
                continue
            setting = setting_name(task)
            results = {arm: arm_results(stores[arm], setting, arm) for arm in ARMS}
            for arm in ARMS:
                seconds[arm].append(training_seconds(stores[arm], setting, arm))
                tally.add(role, task, arm, results[arm], below_bar(results["mlp"], results[arm], answer))
            mlp, lstd = results["mlp"], results["lstd"]
            print(f"| {task}@corner3 | {role} | {cell(mlp[ACTIONS])} | {cell(mlp[ACTION_MSE])} | "
                  f"{cell(mlp[WEIGHTED_ACTION_MSE])} | {cell(mlp[FQE])} | {cell(lstd[FQE])} | {cell(mlp[answer])} | "
                  f"{cell(lstd[answer])} | {seconds['mlp'][-1]:.0f} / {seconds['lstd'][-1]:.0f} |", flush=True)
    for arm in ARMS:
        print(f"training stage, mean over the settings: {arm} {np.mean(seconds[arm]):.1f} s")
    tally.print_decision(len(TASKS["decide"]))


if __name__ == "__main__":
    main()
