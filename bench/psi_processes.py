"""ψ trainings side by side in threads against the same trainings in worker processes
(tasks/training_processes.py), as the training stage runs them: one per core at a time.

    .venv/bin/python bench/psi_processes.py [--trainings 6] [--steps 1000] [--rounds 2]

Data: synthetic, at the quickstart's sizes (960 transitions, 16-d φ, 4-d actions, hidden
[128, 128], the `fast` mean head, no early stopping so that every training takes its steps).
The two modes alternate per round so that machine noise hits both alike; the pool's start is not
timed (the resident evaluator starts it before the first landing). Every training's Ψ must be
the same bit for bit in both modes, or the script fails.
"""

from __future__ import annotations

import argparse
import os
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from pi2vec_core.successor import SFConfig, Transitions, train_successor_features
from tasks.training_processes import run_training, start_training_processes, training_process_ids, use_training_processes


def problem(seed: int) -> tuple[Transitions, np.ndarray]:
    rng = np.random.default_rng(seed)
    size, width, action = 960, 16, 4
    transitions = Transitions(rng.normal(size=(size, width)).astype(np.float32),
                              rng.uniform(-1, 1, (size, action)).astype(np.float32),
                              rng.normal(size=(size, width)).astype(np.float32),
                              rng.normal(size=(size, width)).astype(np.float32), np.ones(size, np.float32))
    return transitions, rng.uniform(-1, 1, (1, size, action)).astype(np.float32)


def train_all(problems, config, cores: int) -> tuple[float, list[np.ndarray]]:
    def one(data):
        transitions, actions = data
        result = run_training(train_successor_features, transitions, actions, config)
        return result.model.predict(transitions.inputs_t[:64], actions[:, :64])

    started = time.perf_counter()
    with ThreadPoolExecutor(cores) as threads:
        outputs = list(threads.map(one, problems))
    return time.perf_counter() - started, outputs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trainings", type=int, default=6)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    cores = os.cpu_count() or 1
    config = SFConfig.fast(hidden_sizes=(128, 128), max_steps=args.steps, early_stopping_patience=None)
    problems = [problem(seed) for seed in range(args.trainings)]
    seconds = {"threads": 0.0, "processes": 0.0}
    reference = None
    for _ in range(args.rounds):
        for mode, workers in (("threads", 0), ("processes", cores)):
            if workers:
                use_training_processes(workers)
                start_training_processes()
                while len(training_process_ids()) < workers:
                    time.sleep(0.05)
                train_all(problems[:cores], SFConfig.from_dict({**config.to_dict(), "max_steps": 5}), cores)  # warm
            else:
                use_training_processes(0)
            elapsed, outputs = train_all(problems, config, cores)
            seconds[mode] += elapsed
            reference = reference or outputs
            if not all(np.array_equal(a, b) for a, b in zip(reference, outputs)):
                raise SystemExit(f"{mode}: Ψ differs from the other mode's")
    use_training_processes(0)
    print(f"\n{args.trainings} trainings × {args.steps} steps, {cores} at a time, {args.rounds} rounds alternated\n")
    print("| mode | seconds per round | processes / threads |\n|---|---|---|")
    print(f"| threads | {seconds['threads'] / args.rounds:.2f} | |")
    print(f"| worker processes | {seconds['processes'] / args.rounds:.2f} | "
          f"{seconds['processes'] / seconds['threads']:.2f} |")
    print("\nΨ identical in both modes: yes")


if __name__ == "__main__":
    main()
