"""D_can sampling, Ψ aggregation, the Actions baseline and the shared PCA projection."""

import numpy as np
import pytest

from pi2vec_core.aggregate import actions_representation, aggregate_psi, sample_canonical_states
from pi2vec_core.features import PCAConfig, fit_pca

EPISODES = np.repeat([7, 3, 5], [4, 2, 3])  # rows of three trajectories, ids not sorted


def test_canonical_states_one_per_trajectory_seeded():
    index = sample_canonical_states(EPISODES, seed=0)
    assert len(index) == 3
    assert list(EPISODES[index]) == [3, 5, 7]  # in order of episode id
    np.testing.assert_array_equal(index, sample_canonical_states(EPISODES, seed=0))
    picks = {tuple(sample_canonical_states(EPISODES, seed=s)) for s in range(30)}
    assert len(picks) > 5  # uniform within each trajectory, not always the same row


def test_canonical_states_first_state_ablation():
    assert list(sample_canonical_states(EPISODES, seed=0, first_state_only=True)) == [4, 6, 0]


def test_canonical_states_rejects_empty():
    with pytest.raises(ValueError, match="no trajectories"):
        sample_canonical_states(np.zeros(0, int), seed=0)


def test_aggregate_psi_is_the_mean_over_canonical_states():
    psi = np.arange(12, dtype=np.float32).reshape(2, 3, 2)
    np.testing.assert_allclose(aggregate_psi(psi), [[2, 3], [8, 9]])
    np.testing.assert_allclose(aggregate_psi(psi[0]), [2, 3])
    with pytest.raises(ValueError, match="D_can is empty"):
        aggregate_psi(np.zeros((2, 0, 3)))
    with pytest.raises(ValueError, match=r"\[C, N\] or \[K, C, N\]"):
        aggregate_psi(np.zeros(3))


def test_actions_representation_concatenates():
    actions = np.arange(8, dtype=np.float32).reshape(2, 2, 2)
    np.testing.assert_array_equal(actions_representation(actions), [[0, 1, 2, 3], [4, 5, 6, 7]])
    with pytest.raises(ValueError, match="NaN"):
        actions_representation(np.full((2, 2), np.nan))


def test_pca_recovers_a_low_rank_subspace_and_is_deterministic():
    rng = np.random.default_rng(0)
    basis = np.linalg.qr(rng.normal(size=(10, 2)))[0].T  # 2 orthonormal directions in R^10
    features = (rng.normal(size=(300, 2)) * [5.0, 2.0]) @ basis + 1.0
    projection = fit_pca(features.astype(np.float32), PCAConfig(components=2))
    assert projection.explained_variance_ratio.sum() == pytest.approx(1.0, abs=1e-5)
    reduced = projection.transform(features.astype(np.float32))
    assert reduced.shape == (300, 2)
    reconstructed = reduced @ projection.components + projection.mean
    np.testing.assert_allclose(reconstructed, features, atol=1e-3)
    assert fit_pca(features.astype(np.float32), PCAConfig(components=2)).fingerprint == projection.fingerprint


def test_pca_bad_inputs():
    with pytest.raises(ValueError, match="exceeds"):
        fit_pca(np.zeros((5, 3), np.float32), PCAConfig(components=4))
    with pytest.raises(ValueError, match="components"):
        PCAConfig(components=0)
    projection = fit_pca(np.random.default_rng(0).normal(size=(5, 3)).astype(np.float32), PCAConfig(components=2))
    with pytest.raises(ValueError, match="fitted on 3"):
        projection.transform(np.zeros((1, 4), np.float32))
