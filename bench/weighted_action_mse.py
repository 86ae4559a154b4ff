"""A validation error weighted where the demonstrator's actions change, against the plain one (issue 22 item 1).

    .venv/bin/python bench/weighted_action_mse.py [--settings store:setting ...]

For each setting's newest completed run (read-only: nothing is trained or acted again), reads every
policy's stored actions on the logs (``actions/<policy>/<dataset>*.parquet``) and the logs' own
actions, recomputes the plain action MSE on the demonstration rows (checked against the catalog's
value, so the rows are the run's), and the time-weighted one (``pi2vec_core.action_error.
weighted_action_mse``, as written in docs/RESULTS.md before any figure: "A validation error
weighted where the demonstrator's actions change"). Prints both errors' no-fit rows, the default
answer with each error in its pool, and the decision written there: over the DECIDE settings, the
challenger (the weighted error) replaces today's default if its mean ρ − regret@1 is higher and it
is below the best of Actions, action MSE (plain, no fit) and FQE beyond its own interval on no more
settings.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

from inner_repeats import CORNER3, cell, failures, load_setting  # noqa: E402

from pi2vec_core.action_error import (action_error_representation, action_mse, demonstration_rows,  # noqa: E402
                                      demonstrator_change_weights, weighted_action_mse)
from pi2vec_core.study import (ACTION_MSE, ACTION_MSE_FIT, ACTIONS, DEFAULT_ANSWER, FQE, FQE_FIT,  # noqa: E402
                               WEIGHTED_ACTION_MSE, WEIGHTED_ACTION_MSE_COLUMN, StudyConfig, answer_pool, answer_row,
                               run_study)
from storage.arrays import read_matrix  # noqa: E402
from storage.datasets import read_steps  # noqa: E402

DECIDE = ("pi2vec-store:assembly-v3", *(f"{CORNER3}:team-{task}-v3-corner3@corner3" for task in (
    "assembly", "button-press", "window-open", "push", "faucet-open", "coffee-button", "sweep-into")))
REPORT = tuple(f"{CORNER3}:team-{task}-v3-corner3@corner3"
               for task in ("door-open", "drawer-open", "bin-picking", "handle-press", "plate-slide"))


def demonstrations_of(store: Path, dataset_key: str):
    """The episodes marked at import for ``dataset_key`` (None: unmarked, every episode)."""
    for entry in sorted((store / "imports").glob("*.json")):
        record = json.loads(entry.read_text())
        if record.get("key") == dataset_key:
            return record.get("demonstrations")
    return None


def setting_errors(store: Path, snapshot) -> tuple[np.ndarray, np.ndarray]:
    """([P] plain, [P] weighted) action error of the snapshot's policies on the run's logs."""
    stored = -snapshot.estimates[ACTION_MSE]
    for dataset in sorted((store / "datasets").iterdir()):
        files = [sorted((store / "actions" / pid).glob(f"{dataset.name}*.parquet")) for pid in snapshot.policy_ids]
        if not all(len(f) == 1 for f in files):
            continue
        steps = read_steps(dataset)
        rows = demonstration_rows(steps["episode"], steps["is_last"], steps.get("final_step"),
                                  demonstrations_of(store, dataset.name))
        actions = [read_matrix(f[0], "action") for f in files]
        plain = np.array([action_mse(a, steps["action"], rows) for a in actions])
        if np.allclose(plain, stored, rtol=1e-5):
            weights = demonstrator_change_weights(steps["action"], steps["episode"], rows)
            weighted = np.array([weighted_action_mse(a, steps["action"], rows, weights) for a in actions])
            return plain, weighted
    raise SystemExit(f"{store}: no dataset whose stored actions give the run's action MSE {stored.tolist()}")


def with_errors(snapshot, plain: np.ndarray, weighted: np.ndarray | None, answer: str):
    """The snapshot with these action errors, as ``snapshot_of`` builds it: with ``weighted`` the answer
    ranks by the weighted error's order, without it by the plain error's (the default before)."""
    base = {n: r for n, r in snapshot.representations.items() if n in (ACTIONS, FQE_FIT, *snapshot.psi_rows)}
    base[ACTION_MSE_FIT] = action_error_representation(plain)
    estimates = {n: e for n, e in snapshot.estimates.items() if n != WEIGHTED_ACTION_MSE}
    estimates[ACTION_MSE] = -plain
    if weighted is not None:
        base[WEIGHTED_ACTION_MSE_COLUMN] = action_error_representation(weighted)
        estimates[WEIGHTED_ACTION_MSE] = -weighted
    representations, _, candidates = answer_pool(base, {}, snapshot.psi_rows, answer)
    return dataclasses.replace(snapshot, representations=representations, candidates=candidates, estimates=estimates)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--settings", nargs="+", help="store:setting (default: the decide and report settings)")
    args = parser.parse_args()
    specs = args.settings or [*DECIDE, *REPORT]
    variants = ("plain", "weighted")
    criteria = {v: [] for v in variants}
    failed = {v: {} for v in variants}
    reported = {v: {} for v in variants}
    row = answer_row(DEFAULT_ANSWER, "gp")
    print("| setting | role | Actions (tuned) | action MSE (no fit) | time-weighted (no fit) | FQE | default | "
          "default with the weighted error | CPU-s |\n|---|---|---|---|---|---|---|---|---|")
    for spec in specs:
        store, _, setting = spec.partition(":")
        role = "decide" if spec in DECIDE else "report"
        snapshot, outer = load_setting(store, setting, DEFAULT_ANSWER)
        started = time.process_time()
        plain, weighted = setting_errors(Path(store), snapshot)
        study = StudyConfig(**outer)  # today's defaults otherwise
        measured = snapshot.measured
        cells, results = {}, {}
        for variant, extra in zip(variants, (None, weighted)):
            changed = with_errors(snapshot, plain, extra, DEFAULT_ANSWER)
            unfitted = {name: estimate[measured] for name, estimate in changed.estimates.items()}
            results[variant] = out = run_study(changed.values, changed.rows(measured), (), unfitted, study,
                                               changed.candidates, changed.evidence())
            summary = out[row].summary
            if role == "decide":
                criteria[variant].append(summary["spearman"].mean - summary["regret_at_1"].mean)
                if below := failures(out, row):
                    failed[variant][setting] = below
            else:
                reported[variant][setting] = failures(out, row)
            cells[variant] = cell(out[row])
        first, second = results["plain"], results["weighted"]
        print(f"| {setting} | {role} | {cell(first[ACTIONS])} | {cell(first[ACTION_MSE])} | {cell(second[WEIGHTED_ACTION_MSE])} | "
              f"{cell(first[FQE]) if FQE in first else 'n/a'} | {cells['plain']} | {cells['weighted']} | "
              f"{time.process_time() - started:.1f} |", flush=True)
    print("\nreport settings (decide nothing): where below a baseline beyond its interval")
    for variant in variants:
        print(f"  {variant}: {({s: b for s, b in reported[variant].items() if b}) or 'none'}")
    if any(len(c) < len([s for s in specs if s in DECIDE]) for c in criteria.values()) or not criteria["plain"]:
        print("\ndecision: no decide setting ran")
        return
    means = {v: float(np.mean(c)) for v, c in criteria.items()}
    chosen = "weighted" if means["weighted"] > means["plain"] and len(failed["weighted"]) <= len(failed["plain"]) \
        else "plain"
    print("\ndecision: mean ρ − regret@1 over the decide settings and where below a baseline beyond its interval:")
    for variant in variants:
        print(f"  {variant}: {means[variant]:.3f}; {failed[variant] or 'none'}")
    print(f"  chosen: {chosen}" + ("" if len(criteria["plain"]) == len(DECIDE) else " (not every decide setting ran)"))


if __name__ == "__main__":
    main()
