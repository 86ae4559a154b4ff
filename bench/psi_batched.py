"""Batched vs sequential ψ training of 12 policies: one network with a policy axis K = 12 against
12 separate K = 1 trainings, the same steps, data and settings.

    .venv/bin/python bench/psi_batched.py [--steps 300] [--device cpu|cuda] [--store DIR]

Data: the study's assembly-v3 setting (PCA-16 random-ResNet φ). Alternates the two modes per
head (mean, categorical) so machine noise hits both alike; prints policy-steps/s and the ratio.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from study_common import training_data

from pi2vec_core.encoders import transition_features
from pi2vec_core.representation import transition_rows
from pi2vec_core.successor import SFConfig, Transitions, train_successor_features


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--store", type=Path, default=Path("bench-store/study"))
    args = parser.parse_args()
    data = training_data(args.store)
    steps, phi = data["steps"], data["phi_pca"]
    t = transition_rows(steps["is_last"])
    transitions = Transitions(inputs_t=phi[t], actions_t=steps["action"][t],
                              cumulants_t=transition_features(phi[t], phi[t + 1], "phi"), inputs_tp1=phi[t + 1],
                              continues_t=torch.ones(len(t)).numpy())
    next_actions = data["policy_actions"][:, t + 1]
    k = len(next_actions)
    device = torch.device(args.device)
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else f"CPU, {args.threads} threads"
    print(f"\n{k} policies, {args.steps} steps each, batch 256, hidden [256, 256], {len(t)} transitions; {name}\n")
    print("| head | sequential (policy-steps/s) | batched (policy-steps/s) | batched / sequential |\n|---|---|---|---|")
    for head in ("mean", "categorical"):
        config = SFConfig(head=head, max_steps=args.steps, eval_every=args.steps, num_threads=args.threads,
                          device=args.device)
        train_successor_features(transitions, next_actions[:1], SFConfig.from_dict({**config.to_dict(), "max_steps": 5}))
        sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
        timings = {"sequential": 0.0, "batched": 0.0}
        for _ in range(2):  # alternate rounds
            started = time.perf_counter()
            for policy in range(k):
                train_successor_features(transitions, next_actions[policy : policy + 1], config)
            sync()
            timings["sequential"] += time.perf_counter() - started
            started = time.perf_counter()
            train_successor_features(transitions, next_actions, config)
            sync()
            timings["batched"] += time.perf_counter() - started
        rates = {mode: 2 * k * args.steps / seconds for mode, seconds in timings.items()}
        print(f"| {head} | {rates['sequential']:.0f} | {rates['batched']:.0f} | "
              f"{rates['batched'] / rates['sequential']:.2f}× |", flush=True)


if __name__ == "__main__":
    main()
