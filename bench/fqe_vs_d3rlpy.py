"""Our scalar FQE against d3rlpy's FQE: same dataset, inputs, network, batch, steps and optimiser.

    make bench-d3rlpy        # once: d3rlpy in its own venv (.venv-d3rlpy; it pins gymnasium 1.0)
    .venv/bin/python bench/fqe_vs_d3rlpy.py [--steps 2000] [--store DIR]

Data: the study's assembly-v3 setting (12 policies). Both train one Q per policy for the same
number of steps (no early stopping) on standardised observations, MLP [256, 256] on
(s ⊕ a), batch 256, Adam 3e-4, γ 0.99, target copy every 100 steps; each policy's value is the
mean of Q(s, π(s)) over D_can. Prints steps/s and the Spearman / regret@1 each reaches.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from study_common import REPO, training_data

from pi2vec_core.aggregate import sample_canonical_states
from pi2vec_core.encoders import StateStatistics
from pi2vec_core.evaluation import score_predictions
from pi2vec_core.representation import policy_fqe_value
from pi2vec_core.successor import SFConfig

D3RLPY_PYTHON = REPO / ".venv-d3rlpy" / "bin" / "python"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--store", type=Path, default=Path("bench-store/study"))
    args = parser.parse_args()
    if not D3RLPY_PYTHON.is_file():
        raise SystemExit(f"{D3RLPY_PYTHON} is missing: run `make bench-d3rlpy` first")
    data = training_data(args.store)
    steps, values = data["steps"], data["values"]
    statistics = StateStatistics.from_observations(steps["observation"])
    inputs = ((steps["observation"] - statistics.mean) / statistics.std).astype(np.float32)
    canonical = sample_canonical_states(steps["episode"], 0)
    config = SFConfig(head="mean", hidden_sizes=(256, 256), learning_rate=3e-4, batch_size=256, gamma=0.99,
                      max_steps=args.steps, eval_every=args.steps, target_update_period=100,
                      num_threads=args.threads)
    ours, started = [], time.perf_counter()
    for actions in data["policy_actions"]:
        ours.append(policy_fqe_value(inputs, steps["action"], steps["reward"], steps["is_last"], actions, config,
                                     canonical))
    ours_seconds = time.perf_counter() - started
    with tempfile.TemporaryDirectory(prefix="pi2vec-fqe-") as tmp:
        exported, out = Path(tmp) / "data.npz", Path(tmp) / "out.json"
        np.savez(exported, observations=inputs, actions=steps["action"], rewards=steps["reward"],
                 is_last=steps["is_last"], policy_actions=data["policy_actions"], canonical=canonical,
                 steps=args.steps, batch_size=config.batch_size, hidden=np.array(config.hidden_sizes),
                 learning_rate=config.learning_rate, gamma=config.gamma,
                 target_update_period=config.target_update_period, threads=args.threads)
        done = subprocess.run([str(D3RLPY_PYTHON), str(REPO / "bench" / "d3rlpy_fqe_worker.py"), str(exported),
                               str(out)], capture_output=True, text=True)  # d3rlpy logs every epoch
        if done.returncode != 0:
            raise SystemExit(f"d3rlpy worker failed:\n{done.stdout[-2000:]}\n{done.stderr[-3000:]}")
        theirs = json.loads(out.read_text())
    total = len(values) * args.steps
    print(f"\n{len(values)} policies × {args.steps} steps, {len(steps['episode'])} rows, {args.threads} threads\n")
    print("| FQE | steps/s | Spearman | regret@1 | NMAE |\n|---|---|---|---|---|")
    for name, estimate, seconds in (("pi2vec (ours)", ours, ours_seconds),
                                    (f"d3rlpy {theirs['version']}", theirs["values"], theirs["seconds"])):
        summary = score_predictions(np.asarray(estimate), values, 3, 10, 0).summary
        print(f"| {name} | {total / seconds:.0f} | {summary['spearman'].mean:.3f} | "
              f"{summary['regret_at_1'].mean:.3f} | {summary['nmae'].mean:.3f} |")
    print(f"\nours / d3rlpy steps/s: {theirs['seconds'] / ours_seconds:.2f}×")


if __name__ == "__main__":
    main()
