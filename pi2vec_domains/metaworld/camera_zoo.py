"""Camera-policy zoos like the paper's: policies of one family that see one camera (plus the state).

Per (task, camera): small CNNs behaviour-cloned on rendered scripted-expert demonstrations, varied
in width, data size, seed and training steps, with intermediate checkpoints kept (one family,
varied quality), plus untrained members (off-family). Each member is a torch.export program
(``.pt2``) whose sidecar declares ``observation.state`` [39] and ``observation.images.<camera>``
[3, R, R] in [0, 1], so the pipeline and ``MetaworldSimulator`` (which renders that camera at every
step) treat it like any user's camera checkpoint.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from pi2vec_domains.protocol import STATE_INPUT, EpisodeChunk, image_input
from pi2vec_domains.metaworld import ACTION_DIM, OBSERVATION_DIM
from pi2vec_domains.metaworld.collection import DatasetConfig, collect_demonstrations
from pi2vec_domains.metaworld.envs import check_task
from pi2vec_core.seeding import seeded


class CameraPolicyNet(nn.Module):
    """conv(stride 2) x depth on the frame, global average pool, ⊕ the standardised state, MLP, tanh."""

    def __init__(self, camera: str, channels: int, depth: int, state_mean: np.ndarray, state_std: np.ndarray):
        super().__init__()
        self.image_key = image_input(camera)
        layers: list[nn.Module] = []
        for i in range(depth):
            layers += [nn.Conv2d(3 if i == 0 else channels, channels, 3, stride=2, padding=1), nn.ReLU()]
        self.conv = nn.Sequential(*layers)
        self.head = nn.Sequential(nn.Linear(channels + OBSERVATION_DIM, 64), nn.ReLU(), nn.Linear(64, ACTION_DIM))
        self.register_buffer("state_mean", torch.as_tensor(state_mean, dtype=torch.float32))
        self.register_buffer("state_std", torch.as_tensor(state_std, dtype=torch.float32))

    def forward(self, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
        image = self.conv(inputs[self.image_key]).mean(dim=(2, 3))
        state = (inputs[STATE_INPUT] - self.state_mean) / self.state_std
        return torch.tanh(self.head(torch.cat([image, state], dim=1)))


@dataclass(frozen=True)
class CameraBCRun:
    """One behaviour-cloning run: a CNN of ``channels`` x ``depth`` on ``episodes`` demonstrations,
    seed ``seed``, a member saved at each of ``checkpoints`` (optimiser steps)."""

    channels: int
    depth: int
    episodes: int
    seed: int
    checkpoints: tuple[int, ...]


@dataclass(frozen=True)
class CameraZooConfig:
    """Attributes: task, camera, frame side, demonstrations (count, horizon, action noise, seed), the
    BC runs, untrained members, and the optimiser's batch size and learning rate."""

    task: str = "assembly-v3"
    camera: str = "corner"
    resolution: int = 64
    demos: int = 10
    demo_horizon: int = 150
    demo_noise: float = 0.1
    demo_seed: int = 54_321
    runs: tuple[CameraBCRun, ...] = field(default=(
        CameraBCRun(8, 2, 2, 0, (30, 300)),
        CameraBCRun(16, 3, 5, 1, (100, 600)),
        CameraBCRun(16, 3, 10, 2, (200, 1200)),
        CameraBCRun(32, 3, 10, 3, (400, 1200)),
        CameraBCRun(8, 3, 10, 4, (150, 900)),
    ))
    untrained: int = 2
    batch_size: int = 64
    learning_rate: float = 1e-3

    def __post_init__(self) -> None:
        check_task(self.task)
        if self.resolution < 16:
            raise ValueError(f"CameraZooConfig.resolution={self.resolution}: at least 16 pixels")
        if any(r.episodes > self.demos or not r.checkpoints for r in self.runs):
            raise ValueError(f"CameraZooConfig.runs: each run needs checkpoints and at most demos={self.demos} episodes")

    @property
    def size(self) -> int:
        return sum(len(r.checkpoints) for r in self.runs) + self.untrained

    def demonstrations(self) -> DatasetConfig:
        return DatasetConfig(tasks=(self.task,), episodes_per_task=self.demos, horizon=self.demo_horizon,
                             cameras=(self.camera,), resolution=self.resolution, action_noise=self.demo_noise,
                             seed=self.demo_seed)


def _frames_tensor(frames: np.ndarray) -> torch.Tensor:
    return torch.as_tensor(frames).permute(0, 3, 1, 2).float() / 255.0


def train_camera_bc(episodes: list[EpisodeChunk], run: CameraBCRun, config: CameraZooConfig) -> list[tuple[int, nn.Module]]:
    """MSE behaviour cloning on (frame, state) -> action; a frozen copy at each checkpoint step."""
    used = episodes[: run.episodes]
    frames = np.concatenate([e.frames[config.camera][:-1] for e in used])
    states = np.concatenate([e.states[:-1] for e in used])
    actions = np.clip(np.concatenate([e.actions[:-1] for e in used]), -1, 1)
    std = states.std(0)
    mean, std = states.mean(0), np.where(std > 1e-6, std, 1.0)
    model = seeded(run.seed, lambda: CameraPolicyNet(config.camera, run.channels, run.depth, mean, std))
    optimiser = torch.optim.Adam(model.parameters(), lr=config.learning_rate)
    generator = torch.Generator().manual_seed(run.seed)
    images, x, y = _frames_tensor(frames), torch.as_tensor(states), torch.as_tensor(actions, dtype=torch.float32)
    saved, targets = [], sorted(set(run.checkpoints))
    for step in range(1, targets[-1] + 1):
        index = torch.randint(len(x), (config.batch_size,), generator=generator)
        prediction = model({model.image_key: images[index], STATE_INPUT: x[index]})
        loss = (prediction - y[index]).pow(2).mean()
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        if step in targets:
            frozen = CameraPolicyNet(config.camera, run.channels, run.depth, mean, std)
            frozen.load_state_dict(model.state_dict())
            saved.append((step, frozen.eval()))
    return saved


def export_camera_policy(module: CameraPolicyNet, path: Path, resolution: int, metadata: dict) -> Path:
    """``path`` (.pt2, dynamic batch) and its sidecar declaring the inputs (+ ``metadata``)."""
    key = module.image_key
    example = {STATE_INPUT: torch.zeros(2, OBSERVATION_DIM), key: torch.zeros(2, 3, resolution, resolution)}
    batch = torch.export.Dim("batch", min=1)
    program = torch.export.export(module, (example,), dynamic_shapes=({STATE_INPUT: {0: batch}, key: {0: batch}},))
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.export.save(program, str(path))
    sidecar = {"inputs": {STATE_INPUT: [OBSERVATION_DIM], key: [3, resolution, resolution]},
               "image_range": [0.0, 1.0], **metadata}
    path.with_suffix(".json").write_text(json.dumps(sidecar, indent=1, sort_keys=True))
    return path


def make_camera_zoo(config: CameraZooConfig, directory: Path) -> list[Path]:
    """Render the demonstrations, train every run, export each member; returns the .pt2 paths.
    Members already exported (a resumed build) are kept as they are."""
    directory = Path(directory)
    base = {"task": config.task, "camera": config.camera}
    paths = []
    pending = [r for r in config.runs
               if not all((directory / f"{_run_name(r)}-step{s}.pt2").is_file() for s in r.checkpoints)]
    episodes = list(collect_demonstrations(config.demonstrations())) if pending else []
    for run in config.runs:
        if run in pending:
            for step, module in train_camera_bc(episodes, run, config):
                export_camera_policy(module, directory / f"{_run_name(run)}-step{step}.pt2", config.resolution,
                                     {**base, "kind": "behaviour_cloning", "channels": run.channels,
                                      "depth": run.depth, "episodes": run.episodes, "seed": run.seed, "steps": step})
        paths += [directory / f"{_run_name(run)}-step{s}.pt2" for s in sorted(set(run.checkpoints))]
    for seed in range(config.untrained):
        path = directory / f"untrained-seed{seed}.pt2"
        if not path.is_file():
            net = seeded(20_000 + seed, lambda: CameraPolicyNet(config.camera, 16, 3, np.zeros(OBSERVATION_DIM),
                                                                np.ones(OBSERVATION_DIM)))
            export_camera_policy(net.eval(), path, config.resolution, {**base, "kind": "untrained", "seed": seed})
        paths.append(path)
    return paths


def _run_name(run: CameraBCRun) -> str:
    return f"cnn{run.channels}x{run.depth}-ep{run.episodes}-seed{run.seed}"
