"""The paper's ablations on assembly: random-policy distances, first-state D_can, demos vs trajectories.

    .venv/bin/python bench/ablations.py [--scale default|paper] [--store DIR]

Uses the study's store (bench/metaworld_study.py): the demonstrations run is then cached and
only the new branches train.

1. Random policies (paper Table 8): 6 random MLPs (the zoo's 2 plus 4 more, added as
   checkpoints) against the 10 trained zoo members; average and max pairwise distance among
   the random ones, divided by the average pairwise distance among the trained ones.
2. Canonical states = each trajectory's first state (paper Table 9).
3. Dataset = trajectories of one zoo policy instead of the scripted-expert demonstrations
   (paper Table 6, "trajectories"): the BC policy with the median return.
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import numpy as np

from study_common import SCALES, row_means, run_setting, save_random_policy, setting_config

from storage.catalog import Catalog
from pi2vec_core.study import PsiLabel

TASK = "assembly-v3"
EXTRA_RANDOM = range(2, 6)  # the zoo's random members are seeds 0 and 1


def write_random_policies(directory: Path) -> list[str]:
    """TorchScript random MLPs made exactly like the zoo's (kept: new bytes would be new policies)."""
    directory.mkdir(parents=True, exist_ok=True)
    paths = [directory / f"random-seed{seed}.pt" for seed in EXTRA_RANDOM]
    return [str(p) if p.is_file() else save_random_policy(p, seed) for p, seed in zip(paths, EXTRA_RANDOM)]


def pairwise(vectors: np.ndarray) -> np.ndarray:
    return np.array([np.linalg.norm(a - b) for a, b in itertools.combinations(vectors, 2)])


def distance_table(store: Path, catalog_key: str) -> str:
    catalog = Catalog(store)
    policies = catalog.query("select policy_id, name, kind from policies where status = 'ok'")
    # A store holds several tasks: keep the policies represented on this task's dataset.
    actions = catalog.baseline_vectors(catalog_key, [p for p, _, _ in policies])["actions"]
    policies = [row for row in policies if row[0] in actions]
    random_ids = [p for p, name, _ in policies if name.startswith("random-seed")]
    trained_ids = [p for p, _, kind in policies if kind in ("behaviour_cloning", "noisy_expert")]
    ids = random_ids + trained_ids
    representations = {"Actions": actions}
    for (encoder, variant), vectors in sorted(catalog.psi_vectors(catalog_key, ids).items()):
        representations[PsiLabel(encoder, variant).row] = vectors
    lines = [f"{len(random_ids)} random vs {len(trained_ids)} trained policies\n",
             "| representation | average distance | max distance |", "|---|---|---|"]
    for name, vectors in representations.items():
        trained = pairwise(np.array([vectors[p] for p in trained_ids]))
        random = pairwise(np.array([vectors[p] for p in random_ids]))
        lines.append(f"| {name} | {random.mean() / trained.mean():.2f} | {random.max() / trained.mean():.2f} |")
    return "\n".join(lines)


def print_table(title: str, evaluation: dict) -> None:
    print(f"\n### {title}\n\n| representation | NMAE | Spearman | regret@1 |\n|---|---|---|---|")
    for name, metrics in row_means(evaluation).items():
        print(f"| {name} | " + " | ".join(f"{metrics[m]:.3f}" for m in metrics) + " |")


def median_bc_policy(evaluation: dict, store: Path) -> str:
    """Reference of the behaviour-cloned zoo member whose measured return is the median of the BC ones."""
    rows = Catalog(store).query(
        "select reference, measured_return from policies where kind = 'behaviour_cloning' and measured_return is not null"
        " order by measured_return")
    return rows[len(rows) // 2][0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scale", choices=sorted(SCALES), default="default")
    parser.add_argument("--store", type=Path, default=Path("bench-store/study"))
    args = parser.parse_args()
    work = args.store / f"ablations-{args.scale}"
    work.mkdir(parents=True, exist_ok=True)

    extra = write_random_policies(work / "random-policies")
    demos = run_setting("demonstrations", setting_config(TASK, args.scale, checkpoints=extra), args.store, work)
    print_table("demonstrations (D_can uniform)", demos)
    print("\n### random policies' distances, normalised by the trained policies' average distance\n")
    print(distance_table(args.store, f"{demos['dataset_key']}-u0"))

    first = run_setting("first-state", setting_config(TASK, args.scale, evaluation={"canonical_states": "first"}),
                        args.store, work)
    print_table("D_can = first state of each demonstration", first)

    behaviour = median_bc_policy(demos, args.store)
    trajectories = run_setting("trajectories", setting_config(TASK, args.scale, dataset={"behaviour": behaviour}),
                               args.store, work)
    print_table(f"dataset = trajectories of {Path(behaviour).stem} (+ action noise)", trajectories)


if __name__ == "__main__":
    main()
