"""Black-box policies: TorchScript checkpoints and scripted Metaworld experts.

A policy maps float32 observations ``[B, 39]`` to actions ``[B, 4]`` in [-1, 1]. Its
identity is the sha256 of its bytes (TorchScript) or of its spec string (expert), never its
file name. Loading validates a checkpoint on a probe batch, so a broken file fails at load
with a message naming it, not halfway through a run.

Expert spec strings: ``expert:<task>`` or ``expert:<task>?noise=<σ>&seed=<n>``. The noise is
Gaussian, clipped to [-1, 1], and a deterministic function of (seed, observation): the same
state always gets the same action, so acting on a dataset is reproducible and cacheable.
"""

from __future__ import annotations

import hashlib
import io
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable
from urllib.parse import parse_qsl

import numpy as np
import torch

from pi2vec_core.envs import ACTION_DIM, OBSERVATION_DIM, check_task, scripted_expert

EXPERT_PREFIX = "expert:"
ACTION_TOLERANCE = 1e-4
PROBE_BATCH = 8


class PolicyLoadError(ValueError):
    """A checkpoint that cannot be used; the message names the file and what is wrong."""


@runtime_checkable
class Policy(Protocol):
    name: str
    identity: str

    def act(self, observations: np.ndarray) -> np.ndarray:
        """[B, 39] float32 observations -> [B, 4] float32 actions in [-1, 1]."""
        ...


def probe_observations(observation_dim: int = OBSERVATION_DIM) -> np.ndarray:
    """A fixed batch of plausible observations used to validate checkpoints."""
    rng = np.random.default_rng(0)
    return rng.uniform(-0.5, 1.0, size=(PROBE_BATCH, observation_dim)).astype(np.float32)


class TorchScriptPolicy:
    """A policy saved with ``torch.jit.script(module).save(path)``."""

    def __init__(self, path: Path, module: torch.jit.ScriptModule, identity: str):
        self.path = path
        self.name = path.stem
        self.module = module.eval()
        self.identity = identity

    def act(self, observations: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            out = self.module(torch.tensor(np.asarray(observations), dtype=torch.float32))
        return out.numpy().astype(np.float32, copy=False)


def load_torchscript_policy(
    path: str | Path, observation_dim: int = OBSERVATION_DIM, action_dim: int = ACTION_DIM
) -> TorchScriptPolicy:
    """Load and validate a TorchScript checkpoint.

    Raises:
      FileNotFoundError: the file does not exist.
      PolicyLoadError: empty, not TorchScript, forward fails on ``[B, observation_dim]``,
        wrong output shape, NaN/inf or out-of-range actions.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"policy checkpoint {str(path)!r} does not exist: check the path")
    data = path.read_bytes()
    if not data:
        raise PolicyLoadError(f"policy checkpoint {str(path)!r} is empty (0 bytes): re-export it")
    try:
        module = torch.jit.load(io.BytesIO(data), map_location="cpu")
    except Exception as error:
        raise PolicyLoadError(
            f"policy checkpoint {str(path)!r} is not a readable TorchScript file ({type(error).__name__}): "
            "save it with torch.jit.script(model).save(path); a truncated copy fails the same way"
        ) from None
    policy = TorchScriptPolicy(path, module, hashlib.sha256(data).hexdigest())
    validate_policy(policy, str(path), observation_dim, action_dim)
    return policy


def validate_policy(policy: Policy, label: str, observation_dim: int = OBSERVATION_DIM, action_dim: int = ACTION_DIM) -> None:
    """Run a probe batch through ``policy``; raise PolicyLoadError naming ``label`` on a fault."""
    probe = probe_observations(observation_dim)
    try:
        actions = np.asarray(policy.act(probe))
    except Exception as error:
        raise PolicyLoadError(
            f"policy {label!r} failed on a [{PROBE_BATCH}, {observation_dim}] float32 batch "
            f"({type(error).__name__}: {str(error).splitlines()[0][:200] if str(error) else ''}); "
            f"it must take Metaworld's {observation_dim}-d observation (a checkpoint for another observation size?)"
        ) from None
    if actions.shape != (PROBE_BATCH, action_dim):
        raise PolicyLoadError(
            f"policy {label!r} returns shape {tuple(actions.shape)} for a batch of {PROBE_BATCH}; "
            f"expected [{PROBE_BATCH}, {action_dim}] actions"
        )
    if not np.isfinite(actions).all():
        raise PolicyLoadError(f"policy {label!r} returns NaN or infinite actions: the checkpoint is broken")
    peak = float(np.abs(actions).max())
    if peak > 1.0 + ACTION_TOLERANCE:
        raise PolicyLoadError(
            f"policy {label!r} returns actions up to {peak:.3g}, outside [-1, 1]: end the network with tanh or a clamp"
        )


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

    def __init__(self, spec: ExpertSpec):
        self.spec = spec
        self.name = spec.canonical()
        self.identity = policy_identity(spec.canonical())
        self._expert = scripted_expert(spec.task)

    def act(self, observations: np.ndarray) -> np.ndarray:
        observations = np.asarray(observations, dtype=np.float32)
        actions = np.stack([self._expert.get_action(row.astype(np.float64)) for row in observations])
        if self.spec.noise > 0:
            actions = actions + self.spec.noise * np.stack([self._noise(row) for row in observations])
        return np.clip(actions, -1.0, 1.0).astype(np.float32)

    def _noise(self, observation: np.ndarray) -> np.ndarray:
        digest = hashlib.blake2b(observation.tobytes(), digest_size=8, key=str(self.spec.seed).encode()).digest()
        return np.random.default_rng(int.from_bytes(digest, "little")).standard_normal(ACTION_DIM)


def policy_identity(reference: str | Path) -> str:
    """sha256 of a checkpoint's bytes, or of an expert spec's canonical form (no loading)."""
    if isinstance(reference, str) and reference.startswith(EXPERT_PREFIX):
        return hashlib.sha256(ExpertSpec.parse(reference).canonical().encode()).hexdigest()
    path = Path(reference)
    if not path.is_file():
        raise FileNotFoundError(f"policy checkpoint {str(path)!r} does not exist: check the path")
    return hashlib.sha256(path.read_bytes()).hexdigest()


def load_policy(reference: str | Path) -> Policy:
    """A policy from a TorchScript path or an ``expert:`` spec string (validated)."""
    if isinstance(reference, str) and reference.startswith(EXPERT_PREFIX):
        policy = ExpertPolicy(ExpertSpec.parse(reference))
        validate_policy(policy, reference)
        return policy
    return load_torchscript_policy(reference)


def load_policies(references) -> tuple[dict[str, Policy], dict[str, str]]:
    """Load many policies; a bad one is reported, the others still load.

    Returns:
      (loaded: reference -> Policy, errors: reference -> message).
    """
    loaded, errors = {}, {}
    for reference in references:
        try:
            loaded[str(reference)] = load_policy(reference)
        except (FileNotFoundError, ValueError) as error:
            errors[str(reference)] = str(error)
    return loaded, errors
