"""d3rlpy's FQE on an exported dataset (runs in .venv-d3rlpy; see bench/fqe_vs_d3rlpy.py).

    .venv-d3rlpy/bin/python bench/d3rlpy_fqe_worker.py DATA.npz OUT.json

DATA holds standardised observations [R, D], actions [R, A], rewards [R], is_last [R],
policy_actions [K, R, A], canonical [C] and the settings. d3rlpy asks the evaluated policy for
π(s') on minibatch observations; our policies are black boxes whose actions on every dataset
row are precomputed, so the stand-in policy looks each observation up by a random projection.
"""

from __future__ import annotations

import json
import sys
import time

import d3rlpy
import numpy as np
import torch


class PrecomputedPolicyImpl:
    """What FQE needs from the evaluated algorithm: predict_best_action(observations)."""

    def __init__(self, observations: np.ndarray, actions: np.ndarray, device: str):
        generator = np.random.default_rng(0)
        self.projection = torch.as_tensor(generator.standard_normal(observations.shape[1]), dtype=torch.float64)
        keys = torch.as_tensor(observations, dtype=torch.float64) @ self.projection
        self.keys, order = torch.sort(keys)
        self.actions = torch.as_tensor(actions, dtype=torch.float32, device=device)[order]

    def predict_best_action(self, x: torch.Tensor) -> torch.Tensor:
        keys = x.double().cpu() @ self.projection
        index = torch.searchsorted(self.keys, keys).clamp(1, len(self.keys) - 1)
        nearer_left = (keys - self.keys[index - 1]).abs() < (self.keys[index] - keys).abs()
        return self.actions[torch.where(nearer_left, index - 1, index)]


class PrecomputedPolicy:
    def __init__(self, impl: PrecomputedPolicyImpl):
        self.impl = impl


def main(data_path: str, out_path: str) -> None:
    data = np.load(data_path)
    steps, batch, hidden = int(data["steps"]), int(data["batch_size"]), [int(h) for h in data["hidden"]]
    torch.set_num_threads(int(data["threads"]))
    observations = data["observations"].astype(np.float32)
    rows = len(observations)
    dataset = d3rlpy.dataset.MDPDataset(
        observations=observations, actions=data["actions"].astype(np.float32),
        rewards=data["rewards"].astype(np.float32), terminals=np.zeros(rows, np.float32),
        timeouts=data["is_last"].astype(np.float32),
    )
    canonical = data["canonical"]
    values, seconds = [], 0.0
    for policy_actions in data["policy_actions"]:
        d3rlpy.seed(0)
        config = d3rlpy.ope.FQEConfig(
            learning_rate=float(data["learning_rate"]), batch_size=batch, gamma=float(data["gamma"]),
            target_update_interval=int(data["target_update_period"]),
            encoder_factory=d3rlpy.models.VectorEncoderFactory(hidden_units=hidden),
        )
        impl = PrecomputedPolicyImpl(observations, policy_actions, "cpu")
        looked_up = impl.predict_best_action(torch.as_tensor(observations))
        assert torch.equal(looked_up, torch.as_tensor(policy_actions, dtype=torch.float32)), "lookup is not exact"
        fqe = d3rlpy.ope.FQE(algo=PrecomputedPolicy(impl), config=config, device="cpu:0")
        started = time.perf_counter()
        fqe.fit(dataset, n_steps=steps, n_steps_per_epoch=steps, show_progress=False, save_interval=10**9,
                logger_adapter=d3rlpy.logging.NoopAdapterFactory())
        seconds += time.perf_counter() - started
        q = fqe.predict_value(observations[canonical], policy_actions[canonical].astype(np.float32))
        values.append(float(np.mean(q)))
    with open(out_path, "w") as handle:
        json.dump({"values": values, "seconds": seconds, "version": d3rlpy.__version__}, handle)


if __name__ == "__main__":
    main(*sys.argv[1:3])
