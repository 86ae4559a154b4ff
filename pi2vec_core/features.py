"""Feature reduction: one PCA fitted on the dataset's φ, shared by every policy.

ψ training cost grows with N (the 51-bin head: about 32 steps/s at N = 16, 1.2 at N = 512
on two CPU cores), so φ may be projected to fewer dimensions first. The projection is fitted
once per dataset and encoder, so Ψ stays comparable across policies.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from pi2vec_core.validation import check_finite, check_rank


@dataclass(frozen=True)
class PCAConfig:
    """Attributes:
      components: target dimension N' (None keeps φ as it is).
      max_rows: fit on at most this many rows, sampled with ``seed`` (the fit is O(T·N²)).
      seed: row-sampling seed.
    """

    components: int | None = None
    max_rows: int = 20_000
    seed: int = 0

    def __post_init__(self) -> None:
        if self.components is not None and self.components < 1:
            raise ValueError(f"PCAConfig.components={self.components}: use None (no reduction) or >= 1")


@dataclass(frozen=True)
class PCAProjection:
    """x ↦ (x − mean) · componentsᵀ.

    Attributes:
      mean: [N] feature mean.
      components: [N', N] orthonormal rows, sign-fixed (largest loading positive).
      explained_variance_ratio: [N'] share of variance of each component.
    """

    mean: np.ndarray
    components: np.ndarray
    explained_variance_ratio: np.ndarray

    def transform(self, features: np.ndarray) -> np.ndarray:
        check_rank("features", features, 2)
        if features.shape[1] != len(self.mean):
            raise ValueError(f"features have {features.shape[1]} dims, the PCA was fitted on {len(self.mean)}")
        return ((features - self.mean) @ self.components.T).astype(np.float32)

    @property
    def fingerprint(self) -> str:
        return hashlib.sha256(self.mean.tobytes() + self.components.tobytes()).hexdigest()[:16]


def fit_pca(features: np.ndarray, config: PCAConfig) -> PCAProjection:
    """Fit the projection on [T, N] dataset features (deterministic for a given seed)."""
    check_rank("features", features, 2)
    check_finite("features", features)
    rows, width = features.shape
    if rows < 2:
        raise ValueError(f"PCA needs at least 2 feature rows, got {rows}")
    components = width if config.components is None else config.components
    if components > min(rows, width):
        raise ValueError(
            f"PCAConfig.components={components} exceeds min(rows={rows}, features={width}): lower it"
        )
    sample = features
    if rows > config.max_rows:
        index = np.sort(np.random.default_rng(config.seed).choice(rows, config.max_rows, replace=False))
        sample = features[index]
    sample = sample.astype(np.float64)
    mean = sample.mean(axis=0)
    _, singular, vt = np.linalg.svd(sample - mean, full_matrices=False)
    vt = vt[:components]
    signs = np.sign(vt[np.arange(components), np.abs(vt).argmax(axis=1)])
    vt = vt * signs[:, None]
    variance = singular**2
    ratio = variance[:components] / max(variance.sum(), 1e-30)
    return PCAProjection(mean.astype(np.float32), vt.astype(np.float32), ratio.astype(np.float32))
