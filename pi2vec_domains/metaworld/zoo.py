"""A policy zoo for one task: policies of widely different quality that behave differently.

Like the paper's zoo (policies differing by training data, seed and steps): behaviour-cloned
MLPs trained on different numbers of expert demonstrations, with different seeds, with
intermediate checkpoints kept; scripted experts with action noise; randomly initialised MLPs.
BC and random members are TorchScript modules; experts are spec strings.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from pi2vec_domains.metaworld.collection import DatasetConfig, collect_demonstrations
from pi2vec_domains.metaworld.envs import ACTION_DIM, OBSERVATION_DIM, check_task
from pi2vec_domains.metaworld.experts import ExpertSpec
from pi2vec_core.seeding import seeded


class MLPPolicy(nn.Module):
    """obs [B, 39] -> tanh MLP -> actions [B, 4]; input standardisation baked in (self-contained)."""

    def __init__(self, hidden: tuple[int, ...], mean: np.ndarray, std: np.ndarray):
        super().__init__()
        sizes = (OBSERVATION_DIM, *hidden, ACTION_DIM)
        layers: list[nn.Module] = []
        for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
            layers.append(nn.Linear(a, b))
            if i < len(sizes) - 2:
                layers.append(nn.ReLU())
        self.net = nn.Sequential(*layers)
        self.register_buffer("mean", torch.as_tensor(mean, dtype=torch.float32))
        self.register_buffer("std", torch.as_tensor(std, dtype=torch.float32))

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net((state - self.mean) / self.std))


@dataclass(frozen=True)
class BCRun:
    """One behaviour-cloning run: ``episodes`` demonstrations, ``seed``, checkpoints at ``checkpoints`` steps."""

    episodes: int
    seed: int
    checkpoints: tuple[int, ...]


@dataclass(frozen=True)
class ZooConfig:
    """How the zoo of one task is made.

    Attributes:
      task: Metaworld v3 task.
      bc_runs: behaviour-cloning runs (one member per checkpoint).
      expert_noise: one noisy scripted expert per noise level.
      random_policies: untrained MLPs (seeds 0..n−1).
      hidden: MLP widths.
      learning_rate, batch_size: BC optimiser settings.
      demo_horizon: transitions per demonstration episode.
      demo_seed: seed of the (noise-free) demonstrations BC learns from.
    """

    task: str = "assembly-v3"
    bc_runs: tuple[BCRun, ...] = field(
        default=(
            BCRun(1, 0, (50, 400)),
            BCRun(3, 1, (150, 1500)),
            BCRun(10, 2, (300, 3000)),
            BCRun(10, 3, (1000,)),
        )
    )
    expert_noise: tuple[float, ...] = (0.1, 0.5, 1.5)
    random_policies: int = 2
    hidden: tuple[int, ...] = (256, 256)
    learning_rate: float = 1e-3
    batch_size: int = 256
    demo_horizon: int = 500
    demo_seed: int = 12_345

    def __post_init__(self) -> None:
        check_task(self.task)
        for run in self.bc_runs:
            if run.episodes < 1 or not run.checkpoints or min(run.checkpoints) < 1:
                raise ValueError(f"BCRun {run}: needs episodes >= 1 and positive checkpoint steps")
        if any(noise < 0 for noise in self.expert_noise):
            raise ValueError(f"ZooConfig.expert_noise={self.expert_noise}: noise levels must be >= 0")

    @property
    def size(self) -> int:
        return sum(len(r.checkpoints) for r in self.bc_runs) + len(self.expert_noise) + self.random_policies

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> "ZooConfig":
        runs = tuple(BCRun(r["episodes"], r["seed"], tuple(r["checkpoints"])) for r in values["bc_runs"])
        return cls(**{**values, "bc_runs": runs, "expert_noise": tuple(values["expert_noise"]),
                      "hidden": tuple(values["hidden"])})


@dataclass(frozen=True)
class ZooMember:
    """A zoo policy before it is written: a TorchScript module or an expert spec, and how it was made."""

    name: str
    module: torch.jit.ScriptModule | None
    spec: str | None
    metadata: dict


def train_behaviour_cloning(
    observations: np.ndarray, actions: np.ndarray, run: BCRun, config: ZooConfig
) -> list[tuple[int, torch.jit.ScriptModule]]:
    """MSE behaviour cloning; returns a scripted copy at each checkpoint step."""
    generator = torch.Generator().manual_seed(run.seed)
    std = observations.std(0)
    model = seeded(run.seed, lambda: MLPPolicy(config.hidden, observations.mean(0), np.where(std > 1e-6, std, 1.0)))
    optimiser = torch.optim.Adam(model.parameters(), lr=config.learning_rate)
    x = torch.as_tensor(observations, dtype=torch.float32)
    y = torch.as_tensor(np.clip(actions, -1, 1), dtype=torch.float32)
    saved, targets = [], sorted(set(run.checkpoints))
    for step in range(1, targets[-1] + 1):
        index = torch.randint(len(x), (config.batch_size,), generator=generator)
        loss = (model(x[index]) - y[index]).pow(2).mean()
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        if step in targets:
            frozen = MLPPolicy(config.hidden, model.mean.numpy(), model.std.numpy())
            frozen.load_state_dict(model.state_dict())
            saved.append((step, torch.jit.script(frozen.eval())))
    return saved


def make_zoo(config: ZooConfig) -> list[ZooMember]:
    """Build every member of the zoo (BC trains on noise-free scripted-expert demonstrations)."""
    members: list[ZooMember] = []
    most = max((r.episodes for r in config.bc_runs), default=0)
    demos = []
    if most:
        demo_config = DatasetConfig(
            tasks=(config.task,), episodes_per_task=most, horizon=config.demo_horizon,
            cameras=(), action_noise=0.0, seed=config.demo_seed,
        )
        demos = list(collect_demonstrations(demo_config))
    for run in config.bc_runs:
        used = demos[: run.episodes]
        observations = np.concatenate([e.states[:-1] for e in used])
        actions = np.concatenate([e.actions[:-1] for e in used])
        for step, module in train_behaviour_cloning(observations, actions, run, config):
            members.append(ZooMember(
                f"bc-ep{run.episodes}-seed{run.seed}-step{step}", module, None,
                {"task": config.task, "kind": "behaviour_cloning", "episodes": run.episodes, "seed": run.seed,
                 "steps": step, "hidden": list(config.hidden), "learning_rate": config.learning_rate},
            ))
    for noise in config.expert_noise:
        spec = ExpertSpec(config.task, noise, seed=0).canonical()
        members.append(ZooMember(f"expert-noise{noise:g}", None, spec, {"task": config.task, "kind": "noisy_expert", "noise": noise}))
    for seed in range(config.random_policies):
        net = seeded(10_000 + seed, lambda: MLPPolicy(config.hidden, np.zeros(OBSERVATION_DIM), np.ones(OBSERVATION_DIM)))
        module = torch.jit.script(net.eval())
        members.append(ZooMember(f"random-seed{seed}", module, None, {"task": config.task, "kind": "random", "seed": seed}))
    return members
