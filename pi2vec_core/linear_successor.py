"""Closed-form linear successor features: LSTD on fixed features of (state, action).

ψ_π(s, a) = Mᵀ x(s, a), with x fixed features of the standardised state input and action
(a constant, the inputs themselves and random Fourier features of them) and M the solution of
the one linear system of the successor-feature fixed point on the dataset (LSTD; Bradtke &
Barto 1996, Lehnert & Littman 2020 for successor features):

    Σ_t x_t (x_t − γ d_t x'_t)ᵀ M + λ I M = Σ_t x_t c_tᵀ,   x'_t = x(s_{t+1}, π(s_{t+1})),

with d_t = 0 where s_{t+1} is terminal and λ = ``lstd_ridge`` × the mean diagonal of Σ x xᵀ.
Deterministic, no steps or learning rate to tune, milliseconds per policy. With features that
can tell every (s, a) of a finite MDP apart it is the empirical MDP's closed form.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pi2vec_core.validation import check_rank

CHUNK_ROWS = 4096  # rows per block of features: memory holds a block and the F × F systems, not [T, F]


@dataclass(frozen=True)
class FeatureMap:
    """x(s, a) = [1, z, √(2/D) cos(z W + b)] with z the standardised (input ⊕ action).

    Attributes:
      mean, std: [Z] standardisation of (input ⊕ action), from the dataset.
      weights: [Z, D] random frequencies, N(0, 1/Z) (a bandwidth of √Z for unit-variance inputs).
      offsets: [D] random phases in [0, 2π).
    """

    mean: np.ndarray
    std: np.ndarray
    weights: np.ndarray
    offsets: np.ndarray

    @classmethod
    def fitted(cls, blocks: list[tuple[np.ndarray, np.ndarray]], width: int, seed: int) -> "FeatureMap":
        """Standardisation over the rows of every (inputs, actions) block (the dataset's (s, a) and each
        policy's (s', π(s'))), in row chunks; frequencies from ``seed``."""
        count, total = 0, 0.0
        for z in _standardisation_rows(blocks):
            count, total = count + len(z), total + z.sum(axis=0)
        mean = total / count
        squares = sum(((z - mean) ** 2).sum(axis=0) for z in _standardisation_rows(blocks))
        rng = np.random.default_rng(seed)
        weights = rng.standard_normal((len(mean), width)) / np.sqrt(len(mean))
        return cls(mean, np.sqrt(squares / count) + 1e-6, weights, rng.uniform(0, 2 * np.pi, width))

    @property
    def width(self) -> int:
        return 1 + len(self.mean) + len(self.offsets)

    def __call__(self, inputs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        z = (np.concatenate([inputs, actions], axis=1).astype(np.float64) - self.mean) / self.std
        waves = np.sqrt(2.0 / len(self.offsets)) * np.cos(z @ self.weights + self.offsets)
        return np.concatenate([np.ones((len(z), 1)), z, waves], axis=1)


def _standardisation_rows(blocks):
    for inputs, actions in blocks:
        for start in range(0, len(inputs), CHUNK_ROWS):
            rows = slice(start, start + CHUNK_ROWS)
            yield np.concatenate([inputs[rows], actions[rows]], axis=1).astype(np.float64)


def lstd_systems(features: FeatureMap, inputs_t: np.ndarray, actions_t: np.ndarray, cumulants: np.ndarray,
                 inputs_tp1: np.ndarray, discounts: np.ndarray, next_policy_actions: np.ndarray):
    """XᵀX [F, F], Xᵀ diag(discounts) X'_k [K, F, F] and XᵀC [F, N], summed over row chunks, so that memory
    holds one chunk's features and the F × F systems, never the [T, F] feature matrices.

    Args:
      inputs_t, actions_t: [T, ·] the dataset's (s_t, a_t); inputs_tp1: [T, ·] s_{t+1};
      cumulants: [T, N]; discounts: [T] γ, or 0 where s_{t+1} is terminal;
      next_policy_actions: [K, T, A] π_k(s_{t+1}).
    """
    check_rank("cumulants", cumulants, 2)
    gram = np.zeros((features.width, features.width))
    cross = np.zeros((len(next_policy_actions), features.width, features.width))
    targets = np.zeros((features.width, cumulants.shape[1]))
    for start in range(0, len(inputs_t), CHUNK_ROWS):
        rows = slice(start, start + CHUNK_ROWS)
        x = features(inputs_t[rows], actions_t[rows])
        gram += x.T @ x
        targets += x.T @ cumulants[rows].astype(np.float64)
        for k, next_actions in enumerate(next_policy_actions):
            cross[k] += x.T @ (discounts[rows, None] * features(inputs_tp1[rows], next_actions[rows]))
    return gram, cross, targets


def lstd_weights(gram: np.ndarray, cross: np.ndarray, targets: np.ndarray, ridge: float) -> np.ndarray:
    """M [F, N] solving (XᵀX − Xᵀ diag(discounts) X' + λI) M = XᵀC, λ = ridge · mean diag(XᵀX)."""
    penalty = ridge * max(float(np.mean(np.diag(gram))), 1e-12)
    try:
        return np.linalg.solve(gram - cross + penalty * np.eye(len(gram)), targets)
    except np.linalg.LinAlgError:
        raise ValueError(f"the LSTD system is singular with lstd_ridge={ridge}: raise SFConfig.lstd_ridge") from None


@dataclass(frozen=True)
class LinearSuccessorModel:
    """ψ for K policies: one weight matrix each over one shared feature map.

    Attributes:
      features: the map x(s, a).
      weights: [K, F, N].
    """

    features: FeatureMap
    weights: np.ndarray

    @property
    def num_policies(self) -> int:
        return len(self.weights)

    def predict(self, inputs: np.ndarray, actions: np.ndarray, batch_size: int = 4096) -> np.ndarray:
        """ψ at (inputs [M, D], actions [M, A] or [K, M, A]): [M, N] or [K, M, N] (as the MLP model's)."""
        squeeze = actions.ndim == 2
        per_policy = actions[None] if squeeze else actions
        if len(per_policy) != self.num_policies:
            raise ValueError(f"actions hold {len(per_policy)} policies, the model {self.num_policies}")
        out = np.zeros((len(per_policy), len(inputs), self.weights.shape[2]), np.float32)
        for k, (policy_actions, weights) in enumerate(zip(per_policy, self.weights)):
            for i in range(0, len(inputs), batch_size):  # bounds the [batch, F] feature block in memory
                out[k, i:i + batch_size] = self.features(inputs[i:i + batch_size], policy_actions[i:i + batch_size]) @ weights
        return out[0] if squeeze else out

    def checkpoint(self) -> dict:
        """Plain arrays (saved with torch.save as tensors by the caller, read back weights-only)."""
        return {"kind": "lstd", "mean": self.features.mean, "std": self.features.std,
                "frequencies": self.features.weights, "offsets": self.features.offsets, "weights": self.weights}

    @classmethod
    def from_checkpoint(cls, values: dict) -> "LinearSuccessorModel":
        array = {k: np.asarray(values[k], dtype=np.float64) for k in ("mean", "std", "frequencies", "offsets", "weights")}
        return cls(FeatureMap(array["mean"], array["std"], array["frequencies"], array["offsets"]), array["weights"])


def fit_linear_successor_features(inputs_t: np.ndarray, actions_t: np.ndarray, cumulants: np.ndarray,
                                  inputs_tp1: np.ndarray, discounts: np.ndarray, next_policy_actions: np.ndarray,
                                  width: int, ridge: float, seed: int) -> LinearSuccessorModel:
    """LSTD ψ for K policies (``next_policy_actions`` [K, T, A]); one feature map, fitted on the
    dataset's (s, a) and (s', π_k(s')) rows, so every policy is featurised alike."""
    check_rank("inputs_t", inputs_t, 2)
    features = FeatureMap.fitted([(inputs_t, actions_t), *[(inputs_tp1, a) for a in next_policy_actions]], width, seed)
    gram, cross, targets = lstd_systems(features, inputs_t, actions_t, cumulants, inputs_tp1, discounts,
                                        next_policy_actions)
    return LinearSuccessorModel(features, np.stack([lstd_weights(gram, c, targets, ridge) for c in cross]))
