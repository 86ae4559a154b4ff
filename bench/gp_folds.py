"""The GP answer's cross-validation folds in this thread against the training workers, side by side.

    .venv/bin/python bench/gp_folds.py [--rounds 3] [--policies 12]

The folds of `gp_answer_cross_validate` (3 folds x 10 repeats, the study's defaults) on a pool of
four joined representations of the quickstart's shape (16 Ψ dimensions + 40 action dimensions),
once with the builtin map and once with `training_processes.map_in_workers` on warm workers,
alternated. Fails unless both give the same row bit for bit.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pi2vec_core.study import StudyConfig, gp_answer_cross_validate  # noqa: E402
from pi2vec_core.uncertainty import Evidence  # noqa: E402
from tasks.training_processes import map_in_workers, start_training_processes, use_training_processes  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--policies", type=int, default=12)
    args = parser.parse_args()
    use_training_processes()
    start_training_processes()
    rng = np.random.default_rng(5)
    actions = rng.normal(size=(args.policies, 40))
    pool = {f"π2vec {i} ⊕ Actions": np.hstack([rng.normal(size=(args.policies, 16)), actions]) for i in range(4)}
    evidence = Evidence(np.full(args.policies, 5), 3.0 * actions[:, 0] + rng.normal(size=args.policies), 1.0)
    config = StudyConfig()
    seconds = {"this thread": [], "workers": []}
    for _ in range(args.rounds):
        started = time.perf_counter()
        here = gp_answer_cross_validate(pool, evidence, config)
        seconds["this thread"].append(time.perf_counter() - started)
        started = time.perf_counter()
        there = gp_answer_cross_validate(pool, evidence, config, map_folds=map_in_workers)
        seconds["workers"].append(time.perf_counter() - started)
        if there.chosen != here.chosen or not np.array_equal(there.predictions, here.predictions):
            raise SystemExit("the workers' row differs from this thread's")
    for mode, values in seconds.items():
        print(f"{mode:12s} " + ", ".join(f"{s:.2f}" for s in values) + f" s   median {np.median(values):.2f} s")
    print(f"workers / this thread: {np.median(seconds['workers']) / np.median(seconds['this thread']):.2f} "
          f"({config.folds} folds x {config.repeats} repeats, {args.policies} policies; the same row bit for bit)")


if __name__ == "__main__":
    main()
