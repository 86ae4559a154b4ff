"""Categorical (C51) projection and support: hand-computed cases and invariants."""

import numpy as np
import pytest
import torch

from pi2vec_core.successor import categorical_projection, categorical_support, sf_targets


def test_projection_hand_computed_case():
    support = torch.tensor([[0.0, 1.0, 2.0]])
    atoms = torch.tensor([[[0.5, 2.7, -1.0]]])  # between atoms, above, below the grid
    probs = torch.tensor([[[0.2, 0.3, 0.5]]])
    projected = categorical_projection(atoms, probs, support)
    # 0.5 -> split 0.1/0.1 onto atoms 0 and 1; 2.7 -> clipped to atom 2; -1 -> clipped to atom 0
    torch.testing.assert_close(projected, torch.tensor([[[0.6, 0.1, 0.3]]]))


def test_projection_on_grid_atoms_is_identity():
    support = torch.linspace(-1, 1, 5)[None]
    probs = torch.softmax(torch.randn(4, 1, 5, generator=torch.Generator().manual_seed(0)), -1)
    projected = categorical_projection(support.expand(4, 1, 5), probs, support)
    torch.testing.assert_close(projected, probs)


def test_projection_conserves_mass_and_mean_inside_the_support():
    generator = torch.Generator().manual_seed(1)
    support = torch.stack([torch.linspace(-5, 5, 51), torch.linspace(0, 20, 51)])
    probs = torch.softmax(torch.randn(8, 2, 51, generator=generator), -1)
    atoms = support * 0.9 + torch.tensor([[0.3], [1.0]])  # c + γ z stays inside both grids
    projected = categorical_projection(atoms.expand(8, 2, 51), probs, support)
    torch.testing.assert_close(projected.sum(-1), torch.ones(8, 2))
    torch.testing.assert_close((projected * support).sum(-1), (probs * atoms).sum(-1), atol=1e-5, rtol=1e-5)
    assert (projected >= 0).all()


def test_projection_clips_targets_outside_the_support():
    support = torch.tensor([[0.0, 1.0, 2.0, 3.0]])
    probs = torch.full((1, 1, 4), 0.25)
    far_above = categorical_projection(torch.full((1, 1, 4), 100.0), probs, support)
    far_below = categorical_projection(torch.full((1, 1, 4), -100.0), probs, support)
    torch.testing.assert_close(far_above, torch.tensor([[[0.0, 0.0, 0.0, 1.0]]]))
    torch.testing.assert_close(far_below, torch.tensor([[[1.0, 0.0, 0.0, 0.0]]]))


def test_projection_rejects_bad_shapes_and_supports():
    with pytest.raises(ValueError, match="must match"):
        categorical_projection(torch.zeros(1, 1, 3), torch.zeros(1, 1, 4), torch.zeros(1, 3))
    with pytest.raises(ValueError, match="strictly increasing"):
        categorical_projection(torch.zeros(1, 1, 3), torch.ones(1, 1, 3) / 3, torch.zeros(1, 3))


def test_support_covers_every_discounted_sum():
    cumulants = np.array([[-1.0, 0.5], [2.0, 1.5]], np.float32)
    support = categorical_support(cumulants, gamma=0.9, num_bins=11)
    assert support.shape == (2, 11)
    np.testing.assert_allclose(support[:, 0], [-10.0, 0.5], rtol=1e-6)  # lo/(1-γ) when lo < 0, else lo
    np.testing.assert_allclose(support[:, -1], [20.0, 15.0], rtol=1e-6)
    assert (np.diff(support, axis=1) > 0).all()


def test_support_of_a_constant_feature_is_not_degenerate():
    support = categorical_support(np.zeros((5, 1), np.float32), gamma=0.99, num_bins=3)
    assert support[0, -1] > support[0, 0]


def test_support_rejects_empty_and_nan():
    with pytest.raises(ValueError, match="empty"):
        categorical_support(np.zeros((0, 2), np.float32), 0.9, 5)
    with pytest.raises(ValueError, match="NaN"):
        categorical_support(np.array([[np.nan]], np.float32), 0.9, 5)


def test_sf_targets_discount_per_transition():
    cumulant = torch.tensor([[[1.0, 2.0], [1.0, 2.0]]])
    psi_next = torch.tensor([[[10.0, 20.0], [10.0, 20.0]]])
    targets = sf_targets(cumulant, torch.tensor([0.5, 0.0]), psi_next)
    torch.testing.assert_close(targets, torch.tensor([[[6.0, 12.0], [1.0, 2.0]]]))
