"""Camera-policy zoos like the paper's: policies of one family that see one camera (plus the state).

Per (task, camera): small CNNs behaviour-cloned on rendered scripted-expert demonstrations, varied
in width, data size, seed and training steps, with intermediate checkpoints kept (one family,
varied quality), plus untrained members (off-family). Each member is a torch.export program
(``.pt2``) whose sidecar declares ``observation.state`` [39] and ``observation.images.<camera>``
[3, R, R] in [0, 1], so the pipeline and ``MetaworldSimulator`` (which renders that camera at every
step) treat it like any user's camera checkpoint.
"""

from __future__ import annotations

import copy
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


def _bc_arrays(episodes: list[EpisodeChunk], camera: str, count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frames, states and actions (clipped to [-1, 1]) of the first ``count`` episodes, without each
    episode's last step."""
    used = episodes[:count]
    return (np.concatenate([e.frames[camera][:-1] for e in used]), np.concatenate([e.states[:-1] for e in used]),
            np.clip(np.concatenate([e.actions[:-1] for e in used]), -1, 1))


def _state_normalisation(states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    std = states.std(0)
    return states.mean(0), np.where(std > 1e-6, std, 1.0)


def _bc_steps(model: CameraPolicyNet, arrays: tuple[np.ndarray, np.ndarray, np.ndarray], steps: int, seed: int,
              config, after_step=lambda step: None) -> None:
    """``steps`` Adam steps of MSE behaviour cloning on (frame, state) -> action, batches drawn with
    ``seed``; ``config`` gives batch_size and learning_rate; ``after_step(step)`` after each."""
    frames, states, actions = arrays
    images, x, y = _frames_tensor(frames), torch.as_tensor(states), torch.as_tensor(actions, dtype=torch.float32)
    optimiser = torch.optim.Adam(model.parameters(), lr=config.learning_rate)
    generator = torch.Generator().manual_seed(seed)
    for step in range(1, steps + 1):
        index = torch.randint(len(x), (config.batch_size,), generator=generator)
        loss = (model({model.image_key: images[index], STATE_INPUT: x[index]}) - y[index]).pow(2).mean()
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        after_step(step)


def train_camera_bc(episodes: list[EpisodeChunk], run: CameraBCRun, config: CameraZooConfig) -> list[tuple[int, nn.Module]]:
    """MSE behaviour cloning on (frame, state) -> action; a frozen copy at each checkpoint step."""
    arrays = _bc_arrays(episodes, config.camera, run.episodes)
    mean, std = _state_normalisation(arrays[1])
    model = seeded(run.seed, lambda: CameraPolicyNet(config.camera, run.channels, run.depth, mean, std))
    saved, targets = [], sorted(set(run.checkpoints))

    def keep(step: int) -> None:
        if step in targets:
            frozen = CameraPolicyNet(config.camera, run.channels, run.depth, mean, std)
            frozen.load_state_dict(model.state_dict())
            saved.append((step, frozen.eval()))

    _bc_steps(model, arrays, targets[-1], run.seed, config, keep)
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


# --- Zoos like a team's: several families, not all cloned on the data the dataset holds ----------


class SpatialCameraPolicyNet(CameraPolicyNet):
    """A second architecture: the conv features pooled to a 4x4 grid and flattened (they keep where
    things are, which global average pooling throws away), then the same state head."""

    def __init__(self, camera: str, channels: int, depth: int, state_mean: np.ndarray, state_std: np.ndarray):
        super().__init__(camera, channels, depth, state_mean, state_std)
        self.grid = nn.AdaptiveAvgPool2d(4)
        self.head = nn.Sequential(nn.Linear(16 * channels + OBSERVATION_DIM, 64), nn.ReLU(), nn.Linear(64, ACTION_DIM))

    def forward(self, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
        image = self.grid(self.conv(inputs[self.image_key])).flatten(1)
        state = (inputs[STATE_INPUT] - self.state_mean) / self.state_std
        return torch.tanh(self.head(torch.cat([image, state], dim=1)))


ARCHITECTURES = {"pool": CameraPolicyNet, "spatial": SpatialCameraPolicyNet}


@dataclass(frozen=True)
class TeamMember:
    """One checkpoint of a team-like zoo.

    A trained member: ``architecture`` (a key of ARCHITECTURES) of ``channels`` x ``depth``,
    behaviour-cloned for ``steps`` on the first ``episodes`` of ``data`` ("clean" or "noisy"
    demonstrations), seed ``seed``. With ``parent`` (another member's name) it starts from that
    member instead: fine-tuned for ``steps`` on ``data``, or, with ``weight_noise`` > 0 and
    ``steps`` = 0, a degraded copy whose every weight tensor gets Gaussian noise of that many of its
    own standard deviations. ``data = "none"``: untrained."""

    name: str
    architecture: str = "pool"
    channels: int = 16
    depth: int = 3
    data: str = "clean"
    episodes: int = 10
    seed: int = 0
    steps: int = 0
    parent: str | None = None
    weight_noise: float = 0.0


TEAM_MEMBERS = (
    # family 1: the global-pool CNN cloned on clean demonstrations, early and late
    TeamMember("pool16x3-clean-early", steps=100, seed=1),
    TeamMember("pool16x3-clean-late", steps=1200, seed=1),
    TeamMember("pool8x2-clean3", channels=8, depth=2, episodes=3, steps=300, seed=0),
    # family 2: another architecture on other data (noisier demonstrations), and on few clean ones
    TeamMember("spatial16x3-noisy-early", architecture="spatial", data="noisy", steps=200, seed=2),
    TeamMember("spatial16x3-noisy-late", architecture="spatial", data="noisy", steps=1000, seed=2),
    TeamMember("spatial32x2-clean5", architecture="spatial", channels=32, depth=2, episodes=5, steps=600, seed=3),
    # fine-tunes: a member of one family trained on the other family's data
    TeamMember("pool16x3-late-tuned-noisy", data="noisy", steps=300, seed=4, parent="pool16x3-clean-late"),
    TeamMember("spatial16x3-late-tuned-clean", architecture="spatial", steps=300, seed=5,
               parent="spatial16x3-noisy-late"),
    # degraded versions of a good policy
    TeamMember("pool16x3-late-degraded0.1", parent="pool16x3-clean-late", weight_noise=0.1, seed=6),
    TeamMember("pool16x3-late-degraded0.3", parent="pool16x3-clean-late", weight_noise=0.3, seed=7),
    TeamMember("pool16x3-late-degraded1", parent="pool16x3-clean-late", weight_noise=1.0, seed=8),
    # off-family
    TeamMember("untrained-pool16x3", data="none", seed=9),
)


@dataclass(frozen=True)
class TeamZooConfig:
    """A zoo of several families for one (task, camera): two architectures, two demonstration sets
    (clean: ``demo_noise``; noisy: ``noisy_demo_noise``; both with their own seeds, so no member is
    cloned on the logs a study ranks it with), fine-tunes across them, degraded copies of a good
    member and an untrained net."""

    task: str = "assembly-v3"
    camera: str = "corner"
    resolution: int = 64
    demos: int = 10
    demo_horizon: int = 150
    demo_noise: float = 0.1
    noisy_demo_noise: float = 0.5
    demo_seed: int = 77_001
    members: tuple[TeamMember, ...] = TEAM_MEMBERS
    batch_size: int = 64
    learning_rate: float = 1e-3

    def __post_init__(self) -> None:
        check_task(self.task)
        names = [m.name for m in self.members]
        for i, m in enumerate(self.members):
            where = f"TeamZooConfig.members[{i}] ({m.name!r})"
            if m.architecture not in ARCHITECTURES:
                raise ValueError(f"{where}: architecture must be one of {sorted(ARCHITECTURES)}")
            if m.data not in ("clean", "noisy", "none") or (m.steps and m.episodes > self.demos):
                raise ValueError(f"{where}: data must be clean/noisy/none with at most demos={self.demos} episodes")
            if m.parent is not None and m.parent not in names[:i]:
                raise ValueError(f"{where}: parent {m.parent!r} must be an earlier member")
            parent = next((p for p in self.members if p.name == m.parent), None)
            if parent is not None and (m.architecture, m.channels, m.depth) != (
                    parent.architecture, parent.channels, parent.depth):
                raise ValueError(f"{where}: a fine-tune or degraded copy keeps its parent's architecture, channels "
                                 f"and depth ({parent.architecture}, {parent.channels}, {parent.depth})")
            if m.data == "none" and (m.steps or m.parent or m.weight_noise):
                raise ValueError(f"{where}: an untrained member (data 'none') has no steps, parent or noise")
            if m.data != "none" and m.parent is None and (m.steps <= 0 or m.weight_noise):
                raise ValueError(f"{where}: a member trained from scratch needs steps > 0 and no weight_noise")
            if m.parent is not None and m.steps <= 0 and m.weight_noise <= 0:
                raise ValueError(f"{where}: a member with a parent is fine-tuned (steps > 0) or degraded (weight_noise > 0)")
        if len(set(names)) != len(names):
            raise ValueError("TeamZooConfig.members: names must be unique")

    def demonstrations(self, data: str) -> DatasetConfig:
        noisy = data == "noisy"
        return DatasetConfig(tasks=(self.task,), episodes_per_task=self.demos, horizon=self.demo_horizon,
                             cameras=(self.camera,), resolution=self.resolution,
                             action_noise=self.noisy_demo_noise if noisy else self.demo_noise,
                             seed=self.demo_seed + (1 if noisy else 0))


def build_team_member(member: TeamMember, config: TeamZooConfig, demonstrations: dict[str, list[EpisodeChunk]],
                      built: dict[str, CameraPolicyNet]) -> CameraPolicyNet:
    """The member's network (``built``: the members made so far, for parents)."""
    if member.parent is not None:
        model = copy.deepcopy(built[member.parent])
    elif member.data == "none":
        return seeded(20_000 + member.seed, lambda: ARCHITECTURES[member.architecture](
            config.camera, member.channels, member.depth, np.zeros(OBSERVATION_DIM), np.ones(OBSERVATION_DIM))).eval()
    else:
        mean, std = _state_normalisation(_bc_arrays(demonstrations[member.data], config.camera, member.episodes)[1])
        model = seeded(member.seed, lambda: ARCHITECTURES[member.architecture](
            config.camera, member.channels, member.depth, mean, std))
    if member.weight_noise > 0:
        generator = torch.Generator().manual_seed(30_000 + member.seed)
        with torch.no_grad():
            for name, tensor in model.named_parameters():
                scale = tensor.std() if tensor.numel() > 1 else tensor.abs()
                tensor.add_(member.weight_noise * scale * torch.randn(tensor.shape, generator=generator))
    if member.steps:
        model.train()
        _bc_steps(model, _bc_arrays(demonstrations[member.data], config.camera, member.episodes), member.steps,
                  member.seed, config)
    return model.eval()


def make_team_zoo(config: TeamZooConfig, directory: Path) -> list[Path]:
    """Render both demonstration sets (if any member is missing), build every member in order, export
    each; returns the .pt2 paths. A resumed build keeps the members already exported; a member whose
    parent must be rebuilt is rebuilt with it (the members are deterministic)."""
    directory = Path(directory)
    paths = [directory / f"{m.name}.pt2" for m in config.members]
    done = [p.is_file() and p.with_suffix(".json").is_file() for p in paths]  # the sidecar is written last
    if all(done):
        return paths
    needed = {m.data for m in config.members if m.steps} - {"none"}
    demonstrations = {data: list(collect_demonstrations(config.demonstrations(data))) for data in sorted(needed)}
    built: dict[str, CameraPolicyNet] = {}
    for member, path, is_done in zip(config.members, paths, done):
        built[member.name] = build_team_member(member, config, demonstrations, built)
        if not is_done:
            export_camera_policy(built[member.name], path, config.resolution, {
                "task": config.task, "camera": config.camera, "kind": _team_kind(member), "architecture":
                member.architecture, "data": member.data, "steps": member.steps, "parent": member.parent,
                "weight_noise": member.weight_noise, "seed": member.seed})
    return paths


def _team_kind(member: TeamMember) -> str:
    if member.data == "none":
        return "untrained"
    if member.weight_noise > 0:
        return "degraded"
    return "fine_tune" if member.parent else "behaviour_cloning"
