"""Metaworld's scripted experts as policies, named by spec strings.

``expert:<task>`` or ``expert:<task>?noise=<σ>&seed=<n>``. The noise is Gaussian, clipped to
[-1, 1], and a deterministic function of (seed, observation): the same state always gets the
same action, so acting on a dataset is reproducible and cacheable.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import parse_qsl

import numpy as np

from pi2vec_domains.policies import Policy, default_probe, load_checkpoint, validate_policy
from pi2vec_domains.protocol import STATE_INPUT
from pi2vec_domains.metaworld import ACTION_DIM, OBSERVATION_DIM
from pi2vec_domains.metaworld.envs import check_task, scripted_expert

EXPERT_PREFIX = "expert:"


@dataclass(frozen=True)
class ExpertSpec:
    task: str
    noise: float = 0.0
    seed: int = 0

    @classmethod
    def parse(cls, spec: str) -> "ExpertSpec":
        if not spec.startswith(EXPERT_PREFIX):
            raise ValueError(f"expert spec {spec!r} must start with {EXPERT_PREFIX!r}, e.g. 'expert:assembly-v3?noise=0.3'")
        body = spec[len(EXPERT_PREFIX):]
        task, _, query = body.partition("?")
        options = dict(parse_qsl(query, strict_parsing=bool(query)))
        unknown = set(options) - {"noise", "seed"}
        if unknown:
            raise ValueError(f"expert spec {spec!r}: unknown option(s) {sorted(unknown)}; use noise and seed")
        try:
            parsed = cls(check_task(task), float(options.get("noise", 0.0)), int(options.get("seed", 0)))
        except ValueError as error:
            raise ValueError(f"expert spec {spec!r}: {error}") from None
        if parsed.noise < 0:
            raise ValueError(f"expert spec {spec!r}: noise must be >= 0")
        return parsed

    def canonical(self) -> str:
        return f"{EXPERT_PREFIX}{self.task}?noise={self.noise:g}&seed={self.seed}"


class ExpertPolicy:
    """Metaworld's scripted expert, optionally with state-seeded Gaussian action noise."""

    inputs = {STATE_INPUT: (OBSERVATION_DIM,)}
    takes_dict = False

    def __init__(self, spec: ExpertSpec):
        self.spec = spec
        self.name = spec.canonical()
        self.identity = hashlib.sha256(spec.canonical().encode()).hexdigest()
        self._expert = scripted_expert(spec.task)

    def act(self, observations: np.ndarray) -> np.ndarray:
        observations = np.asarray(observations, dtype=np.float32)
        actions = np.stack([self._expert.get_action(row.astype(np.float64)) for row in observations])
        if self.spec.noise > 0:
            actions = actions + self.spec.noise * np.stack([self._noise(row) for row in observations])
        return np.clip(actions, -1.0, 1.0).astype(np.float32)

    def act_on(self, batch) -> np.ndarray:
        return self.act(batch[STATE_INPUT])

    def _noise(self, observation: np.ndarray) -> np.ndarray:
        digest = hashlib.blake2b(observation.tobytes(), digest_size=8, key=str(self.spec.seed).encode()).digest()
        return np.random.default_rng(int.from_bytes(digest, "little")).standard_normal(ACTION_DIM)


def expert_identity(spec: str) -> str:
    """sha256 of an expert spec's canonical form (no loading)."""
    return hashlib.sha256(ExpertSpec.parse(spec).canonical().encode()).hexdigest()


def load_metaworld_policy(reference: str | Path, probe: Mapping[str, np.ndarray] | None = None,
                          action_dim: int | None = None,
                          action_bounds: tuple[float, float] | None = (-1.0, 1.0)) -> Policy:
    """A policy from an ``expert:`` spec string or a checkpoint path, validated on ``probe``."""
    if not (isinstance(reference, str) and reference.startswith(EXPERT_PREFIX)):
        return load_checkpoint(reference, probe, action_dim, action_bounds)
    policy = ExpertPolicy(ExpertSpec.parse(reference))
    validate_policy(policy, reference, probe if probe is not None else default_probe(policy.inputs),
                    action_dim, action_bounds)
    return policy
