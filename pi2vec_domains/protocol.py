"""Domains behind one narrow protocol: what the data looks like, how episodes are read, and an
optional simulator for ground-truth rollouts.

Designed against imported offline data (``domains.imported``: no simulator, returns come from
the user); Metaworld (``domains.metaworld``) is the other domain. The method modules (ψ, Ψ,
encoders, evaluation) import no domain: they get arrays whose sizes come from a ``DatasetSpec``.

Input names follow LeRobot's features: ``observation.state`` (a float vector) and
``observation.images.<camera>`` (frames, stored uint8 [H, W, 3]; policies get float [B, 3, H, W]).

Row layout of an episode (every domain): T + 1 rows for T transitions; row t holds s_t, a_t and
r_t = r(s_t, a_t); the last row (``is_last``) holds s_T only (its action and reward are unused).
``is_terminal`` on the last row says the episode ended in a terminal state (no bootstrapping from
s_T); ``is_last`` without it is a truncation (time limit, end of the log).

``final_step`` on a last row (LeRobot: a recorder logs a_T and r_T with the last frame but not the
state after it) says its action and reward are real: the episode's final step, whose next state
was not recorded. FQE counts its reward and never bootstraps past it; ψ has no s' for it and skips
it. There ``is_terminal`` says whether that final step ended the episode in a terminal state.

A domain may record more per row (Metaworld: the task, the episode's reset seed, success): its chunks
carry those in ``EpisodeChunk.columns`` and its ``row_columns`` says where they are stored.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

STATE_INPUT = "observation.state"
IMAGE_PREFIX = "observation.images."
# A dataset's per-row columns in stored order (steps.parquet), from EpisodeChunk's fields; a domain
# with columns of its own lists them among these in its ``row_columns``.
ROW_COLUMNS = ("episode", "step", "observation", "action", "reward", "is_first", "is_last", "is_terminal", "final_step")


def image_input(camera: str) -> str:
    return f"{IMAGE_PREFIX}{camera}"


def camera_of(input_name: str) -> str | None:
    """``observation.images.corner`` -> ``corner``; None for a non-image input."""
    return input_name[len(IMAGE_PREFIX):] if input_name.startswith(IMAGE_PREFIX) else None


def setting_name(base: str, cameras) -> str:
    """The setting a policy is ranked in: ``base`` for state-only policies, ``base@corner+topview``
    for policies that see those cameras (policies that see different cameras are never mixed)."""
    cameras = sorted(cameras)
    return f"{base}@{'+'.join(cameras)}" if cameras else base


@dataclass(frozen=True)
class DatasetSpec:
    """The shape of a dataset, as its manifest records it.

    Attributes:
      state_dim: size of ``observation.state``.
      action_dim: size of the action.
      cameras: camera -> (H, W) of its stored frames.
      action_bounds: (low, high) every action lies in, or None when the domain declares none.
      has_reward: False when the data has no reward column (FQE and the fully-offline baseline are off).
    """

    state_dim: int
    action_dim: int
    cameras: dict[str, tuple[int, int]] = field(default_factory=dict)
    action_bounds: tuple[float, float] | None = None
    has_reward: bool = True

    def __post_init__(self) -> None:
        if self.state_dim < 1 or self.action_dim < 1:
            raise ValueError(f"dataset spec: state_dim={self.state_dim} and action_dim={self.action_dim} must be >= 1")

    def inputs(self) -> dict[str, tuple[int, ...]]:
        """Input name -> shape as a policy receives it (images channel-first)."""
        out: dict[str, tuple[int, ...]] = {STATE_INPUT: (self.state_dim,)}
        for camera, (height, width) in self.cameras.items():
            out[image_input(camera)] = (3, height, width)
        return out

    def to_dict(self) -> dict:
        return {"state_dim": self.state_dim, "action_dim": self.action_dim,
                "cameras": {c: list(hw) for c, hw in self.cameras.items()},
                "action_bounds": None if self.action_bounds is None else list(self.action_bounds),
                "has_reward": self.has_reward}

    @classmethod
    def from_dict(cls, values: dict) -> "DatasetSpec":
        bounds = values.get("action_bounds")
        return cls(int(values["state_dim"]), int(values["action_dim"]),
                   {c: (int(h), int(w)) for c, (h, w) in values.get("cameras", {}).items()},
                   None if bounds is None else (float(bounds[0]), float(bounds[1])), bool(values.get("has_reward", True)))


@dataclass
class EpisodeChunk:
    """Consecutive rows of one episode, in the row layout above; a long episode comes in several chunks.

    Attributes:
      episode: episode index (chunks of one episode are consecutive and share it).
      states: [n, state_dim] float32.
      actions: [n, action_dim] float32.
      rewards: [n] float32 (zeros when the data has none).
      is_last: [n] bool, True only on an episode's final row.
      is_terminal: [n] bool, True only on a final row that is a terminal state.
      frames: camera -> uint8 [n, H, W, 3].
      final_step: [n] bool, True only on a last row whose action and reward are a recorded final step
        (None: no such row).
      columns: the domain's own per-row values, name -> [n] (stored where its ``row_columns`` says).
    """

    episode: int
    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    is_last: np.ndarray
    is_terminal: np.ndarray
    frames: dict[str, np.ndarray] = field(default_factory=dict)
    final_step: np.ndarray | None = None
    columns: dict[str, np.ndarray] = field(default_factory=dict)

    def final_steps(self) -> np.ndarray:
        return np.zeros(len(self), bool) if self.final_step is None else np.asarray(self.final_step, bool)

    def __len__(self) -> int:
        return len(self.states)


class Simulator(Protocol):
    """Ground truth by online rollouts (Metaworld has one; imported data does not)."""

    def measure(self, reference: str, episodes: int, seed: int, max_episode_steps: int) -> dict:
        """mean_return, stderr, success_rate and episode_returns of seeded episodes of a policy."""
        ...


class Domain(Protocol):
    """Where a dataset comes from: its spec, its episodes, and a simulator if there is one.

    ``row_columns``: the stored order of a row's columns (``ROW_COLUMNS``, less the ones the domain
    never has, plus its ``EpisodeChunk.columns``)."""

    name: str
    spec: DatasetSpec
    simulator: Simulator | None
    row_columns: tuple[str, ...]

    def episodes(self) -> Iterator[EpisodeChunk]:
        ...
