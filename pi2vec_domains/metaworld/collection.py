"""Offline data and ground truth in Metaworld: demonstrations (the protocol's episodes), rollouts.

Episode layout (the protocol's rows): an episode of T transitions has T + 1 rows. Row t holds the
state s_t, the action a_t taken there, the reward r_t of the transition s_t -> s_{t+1}, and
(``columns["success"]``) whether s_t is a success state. The last row (``is_last``) holds s_T with
a zero action and reward; in Metaworld it is a truncation (``is_terminal`` False), so ψ bootstraps
from it. Each episode is one ``EpisodeChunk``, also carrying its task and reset seed per row.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from pi2vec_domains.metaworld.envs import (ACTION_DIM, DEFAULT_CAMERAS, MAX_EPISODE_STEPS, OBSERVATION_DIM, EnvConfig,
                                           MetaworldEnv, check_task, scripted_expert)
from pi2vec_domains.protocol import STATE_INPUT, DatasetSpec, EpisodeChunk, camera_of, image_input
from pi2vec_domains.metaworld.experts import load_metaworld_policy as load_policy

# steps.parquet of a collected dataset: the protocol's columns (no final_step) with task, episode_seed, success
ROW_COLUMNS = ("task", "episode", "episode_seed", "step", "observation", "action", "reward", "success",
               "is_first", "is_last", "is_terminal")


@dataclass(frozen=True)
class DatasetConfig:
    """The offline dataset D: demonstrations (or one policy's trajectories) with action noise.

    Attributes:
      tasks: Metaworld v3 task names.
      episodes_per_task: demonstrations per task.
      horizon: transitions per episode (at most 500).
      cameras: views rendered at every state (empty: no images).
      resolution: image side in pixels.
      action_noise: std of the Gaussian added to the expert's action (coverage beyond the expert).
      seed: base seed of episode seeds and noise.
      behaviour: who acts: "expert" (the scripted expert: demonstrations) or a policy reference
        (TorchScript path or expert spec) whose trajectories make the dataset (the paper's
        "trajectories" dataset). A path is keyed by its name: give a new name to new weights.
    """

    tasks: tuple[str, ...] = ("assembly-v3",)
    episodes_per_task: int = 10
    horizon: int = MAX_EPISODE_STEPS
    cameras: tuple[str, ...] = DEFAULT_CAMERAS
    resolution: int = 224
    action_noise: float = 0.1
    seed: int = 0
    behaviour: str = "expert"

    def __post_init__(self) -> None:
        if not self.tasks:
            raise ValueError("DatasetConfig.tasks is empty: name at least one Metaworld task")
        for task in self.tasks:
            check_task(task)
        if self.episodes_per_task < 1:
            raise ValueError(f"DatasetConfig.episodes_per_task={self.episodes_per_task}: must be at least 1")
        if not 1 <= self.horizon <= MAX_EPISODE_STEPS:
            raise ValueError(f"DatasetConfig.horizon={self.horizon}: must be in 1..{MAX_EPISODE_STEPS}")
        if self.action_noise < 0:
            raise ValueError(f"DatasetConfig.action_noise={self.action_noise}: must be >= 0")
        if self.resolution < 8:
            raise ValueError(f"DatasetConfig.resolution={self.resolution}: must be at least 8 pixels")
        if not self.behaviour:
            raise ValueError('DatasetConfig.behaviour is empty: use "expert" or a policy checkpoint path')

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> "DatasetConfig":
        return cls(**{**values, "tasks": tuple(values["tasks"]), "cameras": tuple(values["cameras"])})

    @property
    def key(self) -> str:
        """Content key: sha256 of the canonical JSON of the config."""
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()[:16]


def episode_seed(base_seed: int, task_index: int, episode: int) -> int:
    """Reset seed of an episode: distinct per (seed, task, episode), stable across runs."""
    return int(np.random.SeedSequence([base_seed, task_index, episode]).generate_state(1)[0])


def run_episode(
    env: MetaworldEnv,
    act: Callable[[np.ndarray], np.ndarray],
    seed: int,
    horizon: int,
    render: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[list[np.ndarray]]]:
    """Roll ``act`` (one observation [39] -> action [4]) for ``horizon`` steps from ``reset(seed)``."""
    observation = env.reset(seed)
    observations, actions, rewards, successes, frames = [observation], [], [], [False], []
    if render:
        frames.append(env.render())
    for _ in range(horizon):
        action = np.clip(np.asarray(act(observation), dtype=np.float32).reshape(ACTION_DIM), -1.0, 1.0)
        observation, reward, success, truncated = env.step(action)
        actions.append(action)
        rewards.append(reward)
        observations.append(observation)
        successes.append(success)
        if render:
            frames.append(env.render())
        if truncated:
            break
    actions.append(np.zeros(ACTION_DIM, np.float32))
    rewards.append(0.0)
    return (
        np.stack(observations).astype(np.float32),
        np.stack(actions).astype(np.float32),
        np.asarray(rewards, np.float32),
        np.asarray(successes, bool),
        frames,
    )


def behaviour_policy(config: DatasetConfig, task: str) -> Callable[[np.ndarray], np.ndarray]:
    """One observation [39] -> action [4] of whoever collects the dataset (before noise)."""
    if config.behaviour == "expert":
        expert = scripted_expert(task)
        return lambda observation: expert.get_action(observation.astype(np.float64))
    try:
        policy = load_policy(config.behaviour)
    except (FileNotFoundError, ValueError) as error:
        raise ValueError(f"dataset.behaviour={config.behaviour!r}: {error}") from None
    return lambda observation: policy.act(observation[None])[0]


def collect_demonstrations(config: DatasetConfig,
                           progress: Callable[[int, int], None] | None = None) -> Iterator[EpisodeChunk]:
    """Yield the dataset's episodes, one chunk each, task by task: the behaviour policy plus seeded noise."""
    total = len(config.tasks) * config.episodes_per_task
    done = 0
    render = bool(config.cameras)
    for task_index, task in enumerate(config.tasks):
        behaviour = behaviour_policy(config, task)
        env = MetaworldEnv(
            EnvConfig(task, config.cameras or DEFAULT_CAMERAS, config.resolution, max_episode_steps=config.horizon),
            render=render,
        )
        try:
            for index in range(config.episodes_per_task):
                seed = episode_seed(config.seed, task_index, index)
                rng = np.random.default_rng(seed)

                def act(observation, rng=rng):
                    return behaviour(observation) + config.action_noise * rng.standard_normal(ACTION_DIM)

                obs, actions, rewards, successes, frames = run_episode(env, act, seed, config.horizon, render)
                views = {}
                if render:
                    views = {camera: np.stack([f[i] for f in frames]) for i, camera in enumerate(config.cameras)}
                rows = len(obs)
                is_last = np.arange(rows) == rows - 1
                yield EpisodeChunk(done, obs, actions, rewards, is_last, np.zeros(rows, bool), views,
                                   columns={"task": np.full(rows, task), "episode_seed": np.full(rows, seed, np.int64),
                                            "success": successes})
                done += 1
                if progress is not None:
                    progress(done, total)
        finally:
            env.close()


@dataclass
class MetaworldDataset:
    """The Metaworld domain behind the protocol for one ``DatasetConfig``: its spec and collected episodes."""

    config: DatasetConfig
    progress: Callable[[int, int], None] | None = None
    name = "metaworld"
    row_columns = ROW_COLUMNS

    @property
    def spec(self) -> DatasetSpec:
        side = self.config.resolution
        return DatasetSpec(OBSERVATION_DIM, ACTION_DIM, {c: (side, side) for c in self.config.cameras}, (-1.0, 1.0))

    @property
    def simulator(self) -> "MetaworldSimulator | None":
        """Ground truth of a one-task dataset's task (several tasks: ``MetaworldSimulator(task)`` each)."""
        return MetaworldSimulator(self.config.tasks[0]) if len(self.config.tasks) == 1 else None

    def episodes(self) -> Iterator[EpisodeChunk]:
        return collect_demonstrations(self.config, self.progress)


@dataclass(frozen=True)
class RolloutResult:
    """Ground truth of one policy on one task.

    Attributes:
      mean_return: mean undiscounted episode return.
      stderr: standard error of that mean (0 for one episode).
      success_rate: fraction of episodes that reached success at any step.
      returns: [K] each episode's return.
    """

    mean_return: float
    stderr: float
    success_rate: float
    returns: tuple[float, ...]


def camera_inputs(policy) -> tuple[tuple[str, ...], int]:
    """(cameras, render side) a policy's declared inputs need: none for a state-only policy."""
    shapes = {camera_of(name): shape for name, shape in getattr(policy, "inputs", {}).items() if camera_of(name)}
    return tuple(sorted(shapes)), max((max(shape[1:]) for shape in shapes.values()), default=0)


def rollout(policy, task: str, episodes: int, seed: int, max_episode_steps: int = MAX_EPISODE_STEPS) -> RolloutResult:
    """Run ``policy`` for ``episodes`` seeded episodes. A state-only policy acts on the 39-d observation
    with no rendering; a camera-input one (``act_on``) also gets each declared camera rendered at every
    step (at its declared side; it resizes to its exact size)."""
    if episodes < 1:
        raise ValueError(f"episodes={episodes}: a rollout needs at least one episode")
    cameras, side = camera_inputs(policy)
    config = EnvConfig(task, cameras=cameras, resolution=side, max_episode_steps=max_episode_steps) if cameras \
        else EnvConfig(task, max_episode_steps=max_episode_steps)
    env = MetaworldEnv(config, render=bool(cameras))
    if cameras:
        def act(observation):
            views = dict(zip(cameras, env.render()))
            return policy.act_on({STATE_INPUT: observation[None],
                                  **{image_input(c): views[c][None] for c in cameras}})[0]
    else:
        def act(observation):
            return policy.act(observation[None])[0]
    returns, successes = [], []
    try:
        for index in range(episodes):
            _, _, rewards, success, _ = run_episode(env, act, episode_seed(seed, 10_000, index), max_episode_steps,
                                                    False)
            returns.append(float(rewards.sum()))
            successes.append(bool(success.any()))
    finally:
        env.close()
    values = np.asarray(returns)
    stderr = float(values.std(ddof=1) / np.sqrt(len(values))) if len(values) > 1 else 0.0
    return RolloutResult(float(values.mean()), stderr, float(np.mean(successes)), tuple(returns))


class MetaworldSimulator:
    """The Metaworld domain's ``Simulator``: ground truth by seeded rollouts (rendering the cameras a
    camera-input policy declares)."""

    def __init__(self, task: str):
        self.task = check_task(task)

    def measure(self, reference: str, episodes: int, seed: int, max_episode_steps: int) -> dict:
        result = rollout(load_policy(reference), self.task, episodes, seed, max_episode_steps)
        return {"mean_return": result.mean_return, "stderr": result.stderr, "success_rate": result.success_rate,
                "episode_returns": list(result.returns)}
