"""Successor features ψ_π(s, a) learned offline by (distributional) fitted Q evaluation.

ψ_π(s, a) = E[ c(s, a, s') + γ ψ_π(s', π(s')) ]  with c the transition features
(φ(s') or Δφ(s, s') = φ(s') − φ(s)); Scarpellini et al., "π2vec", ICLR 2024, §3.2.

Two heads share one trainer:

- ``categorical`` (the paper's): N × B logits, one histogram per feature over a fixed
  support; target = categorical (C51) projection of c + γ·z under the target network's
  histogram at (s', π(s')); loss = cross-entropy (Bellemare et al. 2017).
- ``mean``: vector-valued FQE, one output per feature; loss = squared TD error.

Every network carries a leading policy axis K, so one model can train K policies at once
(batched matmuls; the fast path on accelerators). K = 1 is the ordinary single-policy case.
The same machinery with c = r (N = 1) is scalar FQE, see ``baselines.fqe_values``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
from torch import nn

from pi2vec_core.linear_successor import LinearSuccessorModel, fit_linear_successor_features
from pi2vec_core.stopping import raise_if_stop_requested
from pi2vec_core.validation import check_finite, check_rank

HEADS = ("categorical", "mean")
METHODS = ("td", "lstd")


@dataclass(frozen=True)
class SFConfig:
    """Successor-feature network and trainer settings.

    Attributes:
      head: "categorical" (paper: N histograms of ``num_bins``) or "mean" (one value per feature).
      num_bins: B, atoms per feature histogram (paper: 51).
      hidden_sizes: MLP widths after the (state features ⊕ action) input.
      gamma: discount γ (paper: 0.99).
      learning_rate: Adam step size (paper: 3e-5).
      batch_size: transitions per step.
      max_steps: step budget (paper: 50,000 for Metaworld).
      target_update_period: steps between hard copies into the target network.
      early_stopping_patience: stop after this many evaluation windows whose mean TD loss
        improved by less than ``min_relative_improvement`` on the best so far; None = never.
      eval_every: steps per evaluation window of the TD loss.
      min_relative_improvement: what counts as an improvement for early stopping.
      support_margin: widen the data-derived categorical support by this fraction each side.
      seed: seeds initialisation and minibatch sampling.
      num_threads: torch intra-op threads while training (process-wide in torch).
      device: torch device string.
      method: "td" (a network trained by TD steps: the paper's) or "lstd" (the closed-form linear
        ψ of ``linear_successor``: mean head only; the network and step settings are unused).
      lstd_features: random Fourier features of (input ⊕ action) for "lstd".
      lstd_ridge: its ridge, relative to the mean diagonal of the features' Gram matrix.
    """

    head: Literal["categorical", "mean"] = "categorical"
    num_bins: int = 51
    hidden_sizes: tuple[int, ...] = (256, 256)
    gamma: float = 0.99
    learning_rate: float = 3e-5
    batch_size: int = 256
    max_steps: int = 50_000
    target_update_period: int = 100
    early_stopping_patience: int | None = None
    eval_every: int = 500
    min_relative_improvement: float = 0.01
    support_margin: float = 0.0
    seed: int = 0
    num_threads: int = 1
    device: str = "cpu"
    method: Literal["td", "lstd"] = "td"
    lstd_features: int = 512
    lstd_ridge: float = 100.0  # chosen among 1, 10, 100 on team data, then confirmed (docs/RESULTS.md)

    def __post_init__(self) -> None:
        if self.head not in HEADS:
            raise ValueError(f"SFConfig.head={self.head!r}: choose one of {HEADS}")
        if self.method not in METHODS:
            raise ValueError(f"SFConfig.method={self.method!r}: choose one of {METHODS}")
        if self.method == "lstd" and self.head != "mean":
            raise ValueError("SFConfig.method='lstd' estimates the mean of ψ: set head = 'mean'")
        if self.lstd_features < 1 or self.lstd_ridge <= 0:
            raise ValueError(f"SFConfig.lstd_features={self.lstd_features} must be >= 1 and "
                             f"lstd_ridge={self.lstd_ridge} > 0")
        if self.head == "categorical" and self.num_bins < 2:
            raise ValueError(f"SFConfig.num_bins={self.num_bins}: a histogram needs at least 2 bins")
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"SFConfig.gamma={self.gamma}: must be in [0, 1)")
        for name in ("learning_rate", "batch_size", "max_steps", "target_update_period", "eval_every", "num_threads"):
            if getattr(self, name) <= 0:
                raise ValueError(f"SFConfig.{name}={getattr(self, name)}: must be positive")
        if self.early_stopping_patience is not None and self.early_stopping_patience < 1:
            raise ValueError("SFConfig.early_stopping_patience: use None to disable, or a count >= 1")
        if any(h <= 0 for h in self.hidden_sizes):
            raise ValueError(f"SFConfig.hidden_sizes={self.hidden_sizes}: widths must be positive")

    @classmethod
    def paper(cls, **overrides) -> "SFConfig":
        """The paper's Metaworld settings: 51 bins, γ 0.99, Adam 3e-5, 50,000 steps."""
        return dataclasses.replace(cls(), **overrides)

    @classmethod
    def fast(cls, **overrides) -> "SFConfig":
        """CPU-friendly: mean head, larger step size, a 5,000-step budget with early stopping."""
        base = cls(head="mean", learning_rate=3e-4, max_steps=5_000, early_stopping_patience=3)
        return dataclasses.replace(base, **overrides)

    @classmethod
    def lstd(cls, **overrides) -> "SFConfig":
        """Closed-form linear ψ (LSTD over random features): deterministic, no training steps."""
        return dataclasses.replace(cls(head="mean", method="lstd"), **overrides)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> "SFConfig":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown successor-feature setting(s) {unknown}; known: {sorted(known)}")
        values = dict(values)
        if "hidden_sizes" in values:
            values["hidden_sizes"] = tuple(values["hidden_sizes"])
        return cls(**values)


# ----------------------------------------------------------------------------- math


def categorical_support(
    cumulants: np.ndarray, gamma: float, num_bins: int, margin: float = 0.0
) -> np.ndarray:
    """Per-feature atoms spanning every discounted sum the features can produce.

    A discounted sum Σ_k γ^k c_k of values in [lo, hi] lies in
    [min(lo, lo/(1−γ)), max(hi, hi/(1−γ))] (the one-step term covers episodes that end).

    Args:
      cumulants: [T, N] transition features of the dataset.
      gamma: discount.
      num_bins: B.
      margin: extra fraction of the width added on each side.

    Returns:
      support: [N, B] float32, increasing along B.
    """
    check_rank("cumulants", cumulants, 2)
    check_finite("cumulants", cumulants)
    if len(cumulants) == 0:
        raise ValueError("cumulants is empty: the support is derived from data, pass at least one transition")
    lo = cumulants.min(axis=0).astype(np.float64)
    hi = cumulants.max(axis=0).astype(np.float64)
    horizon = 1.0 / (1.0 - gamma)
    v_min = np.minimum(lo, lo * horizon)
    v_max = np.maximum(hi, hi * horizon)
    width = v_max - v_min
    # A constant feature still needs a non-degenerate grid.
    width = np.where(width > 0, width, np.maximum(np.abs(v_max), 1.0) * 1e-3)
    v_min = v_min - margin * width
    v_max = v_min + width * (1.0 + 2 * margin)
    grid = np.linspace(0.0, 1.0, num_bins)
    return (v_min[:, None] + width[:, None] * (1.0 + 2 * margin) * grid[None, :]).astype(np.float32)


def sf_targets(cumulant_t: torch.Tensor, discount_t: torch.Tensor, psi_tp1: torch.Tensor) -> torch.Tensor:
    """Vector TD targets c_t + discount_t · ψ(s', π(s')).

    Args:
      cumulant_t: [..., M, N] transition features.
      discount_t: [M] γ times the continuation flag (0 where the episode terminated).
      psi_tp1: [..., M, N] successor features at the next state under the policy.

    Returns:
      [..., M, N] targets.
    """
    return cumulant_t + discount_t[:, None] * psi_tp1


def categorical_projection(target_atoms: torch.Tensor, probs: torch.Tensor, support: torch.Tensor) -> torch.Tensor:
    """Project a distribution on arbitrary atoms onto a fixed per-feature grid (C51).

    Mass at a target atom between two grid atoms is split between them in proportion to
    closeness; atoms outside the grid are clipped to its ends. Mass and (inside the grid)
    the mean are preserved exactly.

    Args:
      target_atoms: [..., N, B_src] locations, e.g. c + γ z.
      probs: [..., N, B_src] probabilities of those locations (sum 1 over B_src).
      support: [N, B] increasing, evenly spaced grid per feature.

    Returns:
      [..., N, B] probabilities on ``support``.
    """
    if target_atoms.shape != probs.shape:
        raise ValueError(f"target_atoms {tuple(target_atoms.shape)} and probs {tuple(probs.shape)} must match")
    if support.ndim != 2 or support.shape[0] != target_atoms.shape[-2]:
        raise ValueError(f"support must be [N, B] with N={target_atoms.shape[-2]}, got {tuple(support.shape)}")
    num_bins = support.shape[-1]
    v_min, v_max = support[:, :1], support[:, -1:]
    delta = (v_max - v_min) / (num_bins - 1)
    if bool((delta <= 0).any()):
        raise ValueError("support must be strictly increasing along its last axis")
    position = ((target_atoms - v_min) / delta).clamp(0.0, num_bins - 1)
    lower = position.floor()
    upper_weight = position - lower
    lower_index = lower.long()
    upper_index = (lower_index + 1).clamp(max=num_bins - 1)
    projected = torch.zeros(probs.shape[:-1] + (num_bins,), dtype=probs.dtype, device=probs.device)
    projected.scatter_add_(-1, lower_index, probs * (1.0 - upper_weight))
    projected.scatter_add_(-1, upper_index, probs * upper_weight)
    return projected


# ----------------------------------------------------------------------------- network


class BatchedMLP(nn.Module):
    """K independent MLPs evaluated with batched matmuls: x [K, M, in] -> [K, M, out]."""

    def __init__(self, num_policies: int, sizes: tuple[int, ...], generator: torch.Generator):
        super().__init__()
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
            bound = 1.0 / math.sqrt(fan_in)  # nn.Linear's default init
            w = (torch.rand(num_policies, fan_in, fan_out, generator=generator) * 2 - 1) * bound
            b = (torch.rand(num_policies, 1, fan_out, generator=generator) * 2 - 1) * bound
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(b))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = torch.baddbmm(b, x, w)
            if i < last:
                x = torch.relu(x)
        return x


class SuccessorFeatureModel(nn.Module):
    """ψ for K policies: (state inputs [M, D], actions [K, M, A]) -> expected ψ [K, M, N].

    Inputs are standardised with statistics of the training data, stored in the model.
    """

    def __init__(
        self,
        config: SFConfig,
        num_policies: int,
        input_dim: int,
        action_dim: int,
        num_features: int,
        input_mean: np.ndarray,
        input_std: np.ndarray,
        support: np.ndarray | None,
    ):
        super().__init__()
        self.config = config
        self.num_policies = num_policies
        self.num_features = num_features
        outputs_per_feature = config.num_bins if config.head == "categorical" else 1
        generator = torch.Generator().manual_seed(config.seed)
        sizes = (input_dim + action_dim, *config.hidden_sizes, num_features * outputs_per_feature)
        self.mlp = BatchedMLP(num_policies, sizes, generator)
        self.register_buffer("input_mean", torch.as_tensor(input_mean, dtype=torch.float32))
        self.register_buffer("input_std", torch.as_tensor(input_std, dtype=torch.float32))
        if support is None:
            support = np.zeros((num_features, 0), np.float32)
        self.register_buffer("support", torch.as_tensor(support, dtype=torch.float32))

    def joint_inputs(self, inputs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """The network's input [K, M, D + A]: standardised state inputs [M, D] ⊕ actions [K, M, A]."""
        states = ((inputs - self.input_mean) / self.input_std).expand(actions.shape[0], -1, -1)
        return torch.cat([states, actions], dim=-1)

    def raw(self, inputs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Logits [K, M, N, B] (categorical) or values [K, M, N] (mean)."""
        return self.raw_joint(self.joint_inputs(inputs, actions.expand(self.num_policies, -1, -1)))

    def raw_joint(self, joint: torch.Tensor) -> torch.Tensor:
        """``raw`` from ``joint_inputs`` (training builds them once for the whole dataset)."""
        out = self.mlp(joint)
        if self.config.head == "categorical":
            return out.view(*out.shape[:2], self.num_features, self.config.num_bins)
        return out

    def expected(self, inputs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """E[ψ] per feature: [K, M, N]."""
        out = self.raw(inputs, actions)
        if self.config.head == "categorical":
            return (torch.softmax(out, dim=-1) * self.support).sum(-1)
        return out

    @torch.inference_mode()
    def predict(self, inputs: np.ndarray, actions: np.ndarray, batch_size: int = 4096) -> np.ndarray:
        """Expected successor features, in batches.

        Args:
          inputs: [M, D] state inputs (the same encoding used in training).
          actions: [K, M, A] each policy's action at those states, or [M, A] when K = 1.

        Returns:
          [K, M, N] float32 (or [M, N] when ``actions`` was 2-D).
        """
        squeeze = actions.ndim == 2
        if squeeze:
            actions = actions[None]
        check_rank("inputs", inputs, 2)
        check_rank("actions", actions, 3)
        if actions.shape[0] != self.num_policies or actions.shape[1] != len(inputs):
            raise ValueError(
                f"actions must be [K={self.num_policies}, M={len(inputs)}, A], got {actions.shape}"
            )
        device = self.input_mean.device
        chunks = []
        for start in range(0, len(inputs), batch_size):
            x = torch.as_tensor(inputs[start : start + batch_size], dtype=torch.float32, device=device)
            a = torch.as_tensor(actions[:, start : start + batch_size], dtype=torch.float32, device=device)
            chunks.append(self.expected(x, a).cpu().numpy())
        out = np.concatenate(chunks, axis=1) if chunks else np.zeros((self.num_policies, 0, self.num_features), np.float32)
        return out[0] if squeeze else out


# ----------------------------------------------------------------------------- training


@dataclass(frozen=True)
class Transitions:
    """An offline dataset of transitions, as arrays.

    Attributes:
      inputs_t: [T, D] network input for s (φ(s), optionally ⊕ proprio).
      actions_t: [T, A] the dataset's action at s.
      cumulants_t: [T, N] transition features c(s, a, s') (φ(s') or Δφ; the reward for FQE).
      inputs_tp1: [T, D] network input for s'.
      continues_t: [T] 1.0 where s' is not terminal (truncated episodes continue), else 0.0.
    """

    inputs_t: np.ndarray
    actions_t: np.ndarray
    cumulants_t: np.ndarray
    inputs_tp1: np.ndarray
    continues_t: np.ndarray

    def __post_init__(self) -> None:
        for name in ("inputs_t", "actions_t", "cumulants_t", "inputs_tp1"):
            check_rank(name, getattr(self, name), 2)
            check_finite(name, getattr(self, name))
        check_rank("continues_t", self.continues_t, 1)
        size = len(self.inputs_t)
        if size == 0:
            raise ValueError("Transitions is empty: pass at least one transition")
        for name in ("actions_t", "cumulants_t", "inputs_tp1", "continues_t"):
            if len(getattr(self, name)) != size:
                raise ValueError(f"{name} has {len(getattr(self, name))} rows, inputs_t has {size}: all must match")
        if self.inputs_tp1.shape[1] != self.inputs_t.shape[1]:
            raise ValueError(f"inputs_tp1 width {self.inputs_tp1.shape[1]} != inputs_t width {self.inputs_t.shape[1]}")


@dataclass(frozen=True)
class TrainingResult:
    """A trained model and how training went.

    Attributes:
      model: the trained ψ (K policies).
      steps: optimisation steps taken.
      stopped_early: True when early stopping ended training before ``max_steps``.
      loss_history: mean TD loss of each evaluation window.
    """

    model: "SuccessorFeatureModel | LinearSuccessorModel"
    steps: int
    stopped_early: bool
    loss_history: tuple[float, ...]


def train_successor_features(
    transitions: Transitions, next_policy_actions: np.ndarray, config: SFConfig
) -> TrainingResult:
    """Fit ψ_π for K policies on one offline dataset by (distributional) FQE, or in closed form
    (``config.method = "lstd"``: ``linear_successor``).

    Loss (categorical): −Σ_n Σ_b Φ(c + γ z, p_target(s', π(s')))_{n,b} log p_θ(s, a)_{n,b};
    (mean): Σ_n (ψ_θ(s, a)_n − c_n − γ ψ_target(s', π(s'))_n)². Summed over policies.

    Args:
      transitions: the dataset D.
      next_policy_actions: [K, T, A] (or [T, A] for one policy) π_k(s') for every transition.
      config: network and trainer settings.

    Returns:
      TrainingResult whose model predicts [K, M, N].
    """
    if next_policy_actions.ndim == 2:
        next_policy_actions = next_policy_actions[None]
    check_rank("next_policy_actions", next_policy_actions, 3)
    check_finite("next_policy_actions", next_policy_actions)
    size, action_dim = transitions.actions_t.shape
    if next_policy_actions.shape[1:] != (size, action_dim):
        raise ValueError(
            f"next_policy_actions must be [K, T={size}, A={action_dim}], got {next_policy_actions.shape}"
        )
    num_policies = next_policy_actions.shape[0]
    num_features = transitions.cumulants_t.shape[1]
    if config.method == "lstd":
        model = fit_linear_successor_features(
            transitions.inputs_t, transitions.actions_t, transitions.cumulants_t, transitions.inputs_tp1,
            transitions.continues_t.astype(np.float64) * config.gamma, next_policy_actions, config.lstd_features,
            config.lstd_ridge, config.seed)
        return TrainingResult(model=model, steps=0, stopped_early=False, loss_history=())

    previous_threads = torch.get_num_threads()
    torch.set_num_threads(config.num_threads)
    try:
        return _train(transitions, next_policy_actions, config, num_policies, num_features)
    finally:
        torch.set_num_threads(previous_threads)


def _train(transitions, next_policy_actions, config, num_policies, num_features) -> TrainingResult:
    device = torch.device(config.device)
    all_inputs = np.concatenate([transitions.inputs_t, transitions.inputs_tp1])
    input_mean = all_inputs.mean(axis=0)
    input_std = all_inputs.std(axis=0) + 1e-6
    support = None
    if config.head == "categorical":
        support = categorical_support(transitions.cumulants_t, config.gamma, config.num_bins, config.support_margin)
    model = SuccessorFeatureModel(
        config, num_policies, transitions.inputs_t.shape[1], transitions.actions_t.shape[1],
        num_features, input_mean, input_std, support,
    ).to(device)
    target = SuccessorFeatureModel(
        config, num_policies, transitions.inputs_t.shape[1], transitions.actions_t.shape[1],
        num_features, input_mean, input_std, support,
    ).to(device)
    target.load_state_dict(model.state_dict())
    target.requires_grad_(False)
    optimiser = torch.optim.Adam(model.parameters(), lr=config.learning_rate, foreach=True)

    def tensor(array: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.ascontiguousarray(array), dtype=torch.float32, device=device)

    # The networks' inputs for every transition, built once: each step only gathers its minibatch.
    joint_t = model.joint_inputs(tensor(transitions.inputs_t), tensor(transitions.actions_t)[None])[0]
    joint_tp1 = model.joint_inputs(tensor(transitions.inputs_tp1), tensor(next_policy_actions))
    cumulants = tensor(transitions.cumulants_t)
    discounts = tensor(transitions.continues_t) * config.gamma
    generator = torch.Generator(device=device).manual_seed(config.seed + 1)
    size = len(joint_t)

    losses: list[float] = []
    window: list[torch.Tensor] = []
    best, stale, stopped_early, step = math.inf, 0, False, 0
    while step < config.max_steps:
        raise_if_stop_requested()  # Ctrl-C ends training within a step, not after the whole budget
        index = torch.randint(size, (config.batch_size,), generator=generator, device=device)
        discount = discounts[index]
        with torch.no_grad():
            next_out = target.raw_joint(joint_tp1[:, index])
        prediction = model.raw_joint(joint_t[index].expand(num_policies, -1, -1))
        if config.head == "categorical":
            atoms = cumulants[index][None, :, :, None] + discount[None, :, None, None] * target.support
            target_probs = categorical_projection(
                atoms.expand_as(next_out), torch.softmax(next_out, dim=-1), target.support
            )
            loss = -(target_probs * torch.log_softmax(prediction, dim=-1)).sum(-1).sum(-1).mean(-1).sum()
        else:
            td_target = sf_targets(cumulants[index], discount, next_out)
            loss = (prediction - td_target).pow(2).sum(-1).mean(-1).sum()
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        step += 1
        window.append(loss.detach())
        if step % config.target_update_period == 0:
            target.load_state_dict(model.state_dict())
        if step % config.eval_every == 0:
            mean_loss = float(torch.stack(window).mean()) / num_policies
            window.clear()
            losses.append(mean_loss)
            if not math.isfinite(mean_loss):
                raise FloatingPointError(
                    f"TD loss became {mean_loss} at step {step}: lower SFConfig.learning_rate or check the features' scale"
                )
            if config.early_stopping_patience is not None:
                if mean_loss < best * (1.0 - config.min_relative_improvement):
                    best, stale = mean_loss, 0
                else:
                    stale += 1
                    if stale >= config.early_stopping_patience:
                        stopped_early = True
                        break
    model.eval()
    return TrainingResult(model=model, steps=step, stopped_early=stopped_early, loss_history=tuple(losses))


def network_inputs(phi: np.ndarray, proprio: np.ndarray | None = None) -> np.ndarray:
    """State input of ψ: φ(s), optionally concatenated with the proprioceptive state.

    Args:
      phi: [T, N] state features.
      proprio: [T, P] or None.

    Returns:
      [T, N (+ P)] float32.
    """
    check_rank("phi", phi, 2)
    if proprio is None:
        return phi.astype(np.float32, copy=False)
    check_rank("proprio", proprio, 2)
    if len(proprio) != len(phi):
        raise ValueError(f"proprio has {len(proprio)} rows, phi has {len(phi)}: they must match")
    return np.concatenate([phi, proprio], axis=1).astype(np.float32)


def model_checkpoint(model: "SuccessorFeatureModel | LinearSuccessorModel") -> dict:
    """A plain dict (config, sizes, tensors) that ``torch.save`` can write and ``load_model`` rebuild."""
    if isinstance(model, LinearSuccessorModel):
        return {k: v if isinstance(v, str) else torch.as_tensor(v) for k, v in model.checkpoint().items()}
    first = model.mlp.weights[0]
    return {
        "config": model.config.to_dict(),
        "num_policies": model.num_policies,
        "input_dim": int(model.input_mean.shape[0]),
        "action_dim": int(first.shape[1] - model.input_mean.shape[0]),
        "num_features": model.num_features,
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
    }


def load_model(checkpoint: dict) -> SuccessorFeatureModel:
    """Rebuild a model saved with ``model_checkpoint``."""
    if checkpoint.get("kind") == "lstd":
        return LinearSuccessorModel.from_checkpoint({k: np.asarray(v) for k, v in checkpoint.items() if k != "kind"})
    missing = {"config", "num_policies", "input_dim", "action_dim", "num_features", "state_dict"} - set(checkpoint)
    if missing:
        raise ValueError(f"not a successor-feature checkpoint: missing {sorted(missing)}")
    state = checkpoint["state_dict"]
    model = SuccessorFeatureModel(
        SFConfig.from_dict(checkpoint["config"]), checkpoint["num_policies"], checkpoint["input_dim"],
        checkpoint["action_dim"], checkpoint["num_features"],
        state["input_mean"].numpy(), state["input_std"].numpy(), state["support"].numpy(),
    )
    model.load_state_dict(state)
    return model.eval()
