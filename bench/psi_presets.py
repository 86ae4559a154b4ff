"""ψ training cost and what it buys: the paper preset against faster settings, on the same data.

    .venv/bin/python bench/psi_presets.py [--scale default|paper] [--store DIR]

Data: the study's assembly-v3 setting (12 policies, three views of random-ResNet φ, cumulant φ).
Each setting trains ψ for each policy alone (K = 1, as the pipeline does) on both cores, then
Ψ is cross-validated like the pipeline's (3 folds × 10 repeats, ridge). At the default scale
the paper preset (about 12 h per policy here) is only timed over a few steps and extrapolated
to its 50,000; `--scale paper` trains it to the end.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from study_common import training_data

from pi2vec_core.aggregate import sample_canonical_states
from pi2vec_core.evaluation import cross_validate
from pi2vec_core.representation import policy_psi
from pi2vec_core.successor import SFConfig

THREADS = 2
# name -> (SFConfig, φ: "full" | "pca", trained at default scale, steps timed when not trained)
SETTINGS = {
    "paper preset: 51 bins, lr 3e-5, 50k steps, full N": (SFConfig.paper(num_threads=THREADS), "full", False, 3),
    "paper trainer on PCA-16 φ (51 bins, 50k steps)": (SFConfig.paper(num_threads=THREADS), "pca", False, 40),
    "categorical 51 bins, PCA-16, lr 3e-4, ≤1k steps, early stop": (
        SFConfig.paper(learning_rate=3e-4, max_steps=1000, eval_every=250, early_stopping_patience=2,
                       num_threads=THREADS), "pca", True, 0),
    "mean head, full N, lr 3e-4, ≤1.5k steps, early stop": (
        SFConfig.fast(max_steps=1500, eval_every=250, early_stopping_patience=2, num_threads=THREADS), "full", True, 0),
    "fast preset: mean head, PCA-16, ≤5k steps, early stop": (SFConfig.fast(num_threads=THREADS), "pca", True, 0),
    "quickstart: mean head, PCA-16, [128, 128], ≤1.5k steps": (
        SFConfig.fast(hidden_sizes=(128, 128), max_steps=1500, eval_every=250, early_stopping_patience=2,
                      num_threads=THREADS), "pca", True, 0),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scale", choices=("default", "paper"), default="default")
    parser.add_argument("--store", type=Path, default=Path("bench-store/study"))
    args = parser.parse_args()
    data = training_data(args.store)
    steps, values = data["steps"], data["values"]
    canonical = sample_canonical_states(steps["episode"], 0)
    print(f"\n{len(values)} policies; φ full N = {data['phi_full'].shape[1]}, PCA N = {data['phi_pca'].shape[1]}; "
          f"{len(steps['episode'])} dataset rows; {THREADS} threads\n")
    print("| setting | s / policy | steps (mean) | NMAE | Spearman | regret@1 |\n|---|---|---|---|---|---|")
    for name, (config, features, trained, timed_steps) in SETTINGS.items():
        phi = data["phi_full"] if features == "full" else data["phi_pca"]
        if not trained and args.scale == "default":
            short = SFConfig.from_dict({**config.to_dict(), "max_steps": timed_steps, "eval_every": timed_steps})
            started = time.perf_counter()
            policy_psi(phi, steps["action"], steps["is_last"], data["policy_actions"][0], "phi", short, canonical)
            per_step = (time.perf_counter() - started) / timed_steps
            print(f"| {name} | {per_step * config.max_steps:.0f} (extrapolated from {timed_steps} steps) | "
                  f"{config.max_steps} | – | – | – |", flush=True)
            continue
        started, psis, taken = time.perf_counter(), [], []
        for actions in data["policy_actions"]:
            result, psi = policy_psi(phi, steps["action"], steps["is_last"], actions, "phi", config, canonical)
            psis.append(psi)
            taken.append(result.steps)
        seconds = (time.perf_counter() - started) / len(values)
        summary = cross_validate(np.stack(psis), values, 3, 10, 0).summary
        print(f"| {name} | {seconds:.1f} | {np.mean(taken):.0f} | {summary['nmae'].mean:.3f} | "
              f"{summary['spearman'].mean:.3f} | {summary['regret_at_1'].mean:.3f} |", flush=True)


if __name__ == "__main__":
    main()
