"""Known-answer tests: trained ψ (and scalar FQE) against the closed form on a finite MDP.

Tolerances, relative to the largest reachable magnitude max|φ|/(1−γ) (= 10 here):
max abs error ≤ 5%, mean abs error ≤ 2%. A wrong policy's closed form must miss them.
"""

import numpy as np
import pytest

from pi2vec_core.baselines import fqe_values, train_fqe
from pi2vec_core.successor import SFConfig, Transitions, load_model, model_checkpoint, train_successor_features

MAX_ERROR, MEAN_ERROR = 0.05, 0.02
CATEGORICAL = SFConfig(
    head="categorical", gamma=0.9, hidden_sizes=(64, 64), learning_rate=1e-3,
    batch_size=128, max_steps=3000, target_update_period=25,
)
MEAN = SFConfig(
    head="mean", gamma=0.9, hidden_sizes=(64,), learning_rate=3e-3,
    batch_size=512, max_steps=2000, target_update_period=20,
)


def transitions(mdp, cumulants):
    return Transitions(
        mdp.eye_s[mdp.s], mdp.eye_a[mdp.a], cumulants, mdp.eye_s[mdp.s_next], np.ones(len(mdp.s), np.float32)
    )


def assert_close(predicted, truth, scale):
    error = np.abs(predicted - truth)
    assert error.max() <= MAX_ERROR * scale, f"max error {error.max():.3f} > {MAX_ERROR * scale:.3f}"
    assert error.mean() <= MEAN_ERROR * scale, f"mean error {error.mean():.3f} > {MEAN_ERROR * scale:.3f}"


@pytest.fixture(scope="module")
def batched_categorical(mdp):
    return train_successor_features(transitions(mdp, mdp.phi[mdp.s_next]), mdp.next_actions(), CATEGORICAL)


def test_categorical_psi_matches_closed_form_for_k_policies(mdp, batched_categorical):
    predicted = batched_categorical.model.predict(mdp.eye_s, mdp.actions_on_states())
    assert predicted.shape == (3, mdp.S, 3)
    assert_close(predicted, mdp.true_psi(), mdp.scale)


def test_known_answer_test_rejects_another_policys_answer(mdp, batched_categorical):
    predicted = batched_categorical.model.predict(mdp.eye_s, mdp.actions_on_states())
    swapped = mdp.true_psi()[[1, 2, 0]]
    with pytest.raises(AssertionError):
        assert_close(predicted, swapped, mdp.scale)


def test_categorical_psi_single_policy_matches_closed_form(mdp):
    result = train_successor_features(transitions(mdp, mdp.phi[mdp.s_next]), mdp.next_actions()[0], CATEGORICAL)
    predicted = result.model.predict(mdp.eye_s, mdp.actions_on_states()[0])
    assert predicted.shape == (mdp.S, 3)
    assert_close(predicted, mdp.true_psi()[0], mdp.scale)


def test_mean_head_psi_matches_closed_form(mdp):
    result = train_successor_features(transitions(mdp, mdp.phi[mdp.s_next]), mdp.next_actions(), MEAN)
    assert_close(result.model.predict(mdp.eye_s, mdp.actions_on_states()), mdp.true_psi(), mdp.scale)


def test_scalar_fqe_matches_true_value_function(mdp):
    result = train_fqe(
        mdp.eye_s[mdp.s], mdp.eye_a[mdp.a], mdp.rewards[mdp.s_next], mdp.eye_s[mdp.s_next],
        np.ones(len(mdp.s), np.float32), mdp.next_actions(), MEAN,
    )
    q = result.model.predict(mdp.eye_s, mdp.actions_on_states())[..., 0]
    truth = mdp.true_values()
    assert_close(q, truth, float(mdp.rewards.max() / (1 - mdp.gamma)))
    np.testing.assert_allclose(fqe_values(result, mdp.eye_s, mdp.actions_on_states()), q.mean(-1), rtol=1e-6)


def test_terminal_transitions_do_not_bootstrap(mdp):
    # Every transition terminal: ψ(s, a) = E[φ(s') | s, a] exactly, whatever the policy.
    data = transitions(mdp, mdp.phi[mdp.s_next])
    terminal = Transitions(data.inputs_t, data.actions_t, data.cumulants_t, data.inputs_tp1, np.zeros(len(mdp.s), np.float32))
    result = train_successor_features(terminal, mdp.next_actions()[0], MEAN)
    predicted = result.model.predict(mdp.eye_s, mdp.actions_on_states()[0])
    expected = mdp.empirical[np.arange(mdp.S), mdp.policies[0]] @ mdp.phi
    np.testing.assert_allclose(predicted, expected, atol=0.1)  # 5% of φ's range [-1, 1]


def test_checkpoint_round_trip_predicts_identically(mdp, batched_categorical):
    model = batched_categorical.model
    restored = load_model(model_checkpoint(model))
    actions = mdp.actions_on_states()
    np.testing.assert_array_equal(restored.predict(mdp.eye_s, actions), model.predict(mdp.eye_s, actions))


def test_training_is_reproducible_with_a_seed(mdp):
    config = SFConfig(head="mean", gamma=0.9, hidden_sizes=(16,), max_steps=50, batch_size=32, learning_rate=1e-3)
    data = transitions(mdp, mdp.phi[mdp.s_next])
    first = train_successor_features(data, mdp.next_actions(), config).model.predict(mdp.eye_s, mdp.actions_on_states())
    second = train_successor_features(data, mdp.next_actions(), config).model.predict(mdp.eye_s, mdp.actions_on_states())
    np.testing.assert_array_equal(first, second)


def test_early_stopping_ends_before_the_budget_when_loss_plateaus(mdp):
    config = SFConfig(
        head="mean", gamma=0.0, hidden_sizes=(32,), learning_rate=3e-3, batch_size=256,
        max_steps=20_000, eval_every=100, early_stopping_patience=2, min_relative_improvement=0.05,
    )
    result = train_successor_features(transitions(mdp, mdp.phi[mdp.s_next]), mdp.next_actions()[0], config)
    assert result.stopped_early
    assert result.steps < config.max_steps
    assert len(result.loss_history) == result.steps // config.eval_every


def test_bad_inputs_name_what_to_fix(mdp):
    data = transitions(mdp, mdp.phi[mdp.s_next])
    with pytest.raises(ValueError, match="next_policy_actions must be"):
        train_successor_features(data, mdp.next_actions()[:, :10], MEAN)
    nan_cumulants = mdp.phi[mdp.s_next].copy()
    nan_cumulants[3, 1] = np.nan
    with pytest.raises(ValueError, match="cumulants_t holds 1 NaN"):
        transitions(mdp, nan_cumulants)
    with pytest.raises(ValueError, match="Transitions is empty"):
        Transitions(*(np.zeros((0, 2), np.float32) for _ in range(4)), np.zeros(0, np.float32))
    with pytest.raises(ValueError, match="actions_t has 5 rows"):
        Transitions(data.inputs_t, data.actions_t[:5], data.cumulants_t, data.inputs_tp1, data.continues_t)
    with pytest.raises(ValueError, match="head='histogram'"):
        SFConfig(head="histogram")
    with pytest.raises(ValueError, match="gamma"):
        SFConfig(gamma=1.0)
    with pytest.raises(ValueError, match=r"unknown successor-feature setting\(s\) \['lr'\]"):
        SFConfig.from_dict({"lr": 0.1})


def test_presets():
    paper = SFConfig.paper()
    assert (paper.head, paper.num_bins, paper.gamma, paper.learning_rate, paper.max_steps) == (
        "categorical", 51, 0.99, 3e-5, 50_000,
    )
    fast = SFConfig.fast()
    assert fast.head == "mean" and fast.early_stopping_patience is not None
    assert SFConfig.from_dict(fast.to_dict()) == fast


@pytest.mark.parametrize("terminal", [True, False])
def test_psi_stops_at_a_terminal_row_and_bootstraps_through_a_truncated_one(terminal):
    # Episodes s0 -> s1 -> s0 (last row). Terminal: ψ(s1) = φ(s0), ψ(s0) = φ(s1) + γ φ(s0).
    # Truncated, the cycle continues: ψ(s0) = (φ(s1) + γ φ(s0)) / (1 − γ²).
    from pi2vec_core.representation import policy_psi

    gamma, episodes = 0.9, 64
    phi = np.tile(np.eye(2, dtype=np.float32)[[0, 1, 0]], (episodes, 1))
    is_last = np.tile([False, False, True], episodes)
    actions = np.zeros((len(phi), 1), np.float32)
    config = SFConfig(head="categorical", gamma=gamma, hidden_sizes=(32,), learning_rate=1e-3, batch_size=64,
                      max_steps=3000, target_update_period=25)
    _, psi = policy_psi(phi, actions, is_last, actions, "phi", config, np.array([0]),
                        np.tile([False, False, terminal], episodes))
    direct = np.array([gamma, 1.0])  # φ(s1) + γ φ(s0)
    expected = direct if terminal else direct / (1 - gamma**2)
    assert_close(psi, expected, 1 / (1 - gamma))
    other = direct / (1 - gamma**2) if terminal else direct
    with pytest.raises(AssertionError):
        assert_close(psi, other, 1 / (1 - gamma))


LSTD = SFConfig.lstd(gamma=0.9, lstd_features=64, lstd_ridge=1e-6)
LSTD_ERROR = 1e-3  # of the scale: the closed form, up to the ridge and float rounding


def test_lstd_psi_is_the_closed_form_for_k_policies(mdp):
    result = train_successor_features(transitions(mdp, mdp.phi[mdp.s_next]), mdp.next_actions(), LSTD)
    predicted = result.model.predict(mdp.eye_s, mdp.actions_on_states())
    assert predicted.shape == (3, mdp.S, 3) and result.steps == 0
    assert np.abs(predicted - mdp.true_psi()).max() <= LSTD_ERROR * mdp.scale
    with pytest.raises(AssertionError):  # another policy's answer is far off
        assert_close(predicted, mdp.true_psi()[[1, 2, 0]], mdp.scale)


def test_lstd_fqe_is_the_true_value_function_and_terminal_steps_do_not_bootstrap(mdp):
    result = train_fqe(mdp.eye_s[mdp.s], mdp.eye_a[mdp.a], mdp.rewards[mdp.s_next], mdp.eye_s[mdp.s_next],
                       np.ones(len(mdp.s), np.float32), mdp.next_actions(), LSTD)
    q = result.model.predict(mdp.eye_s, mdp.actions_on_states())[..., 0]
    assert np.abs(q - mdp.true_values()).max() <= LSTD_ERROR * float(mdp.rewards.max() / (1 - mdp.gamma))
    data = transitions(mdp, mdp.phi[mdp.s_next])
    terminal = Transitions(data.inputs_t, data.actions_t, data.cumulants_t, data.inputs_tp1, np.zeros(len(mdp.s), np.float32))
    predicted = train_successor_features(terminal, mdp.next_actions()[0], LSTD).model.predict(
        mdp.eye_s, mdp.actions_on_states()[0])
    expected = mdp.empirical[np.arange(mdp.S), mdp.policies[0]] @ mdp.phi
    np.testing.assert_allclose(predicted, expected, atol=1e-4)


def test_lstd_checkpoint_round_trips_through_a_weights_only_load(mdp, tmp_path):
    import torch

    model = train_successor_features(transitions(mdp, mdp.phi[mdp.s_next]), mdp.next_actions(), LSTD).model
    torch.save(model_checkpoint(model), tmp_path / "psi.pt")
    restored = load_model(torch.load(tmp_path / "psi.pt", weights_only=True))
    actions = mdp.actions_on_states()
    np.testing.assert_allclose(restored.predict(mdp.eye_s, actions), model.predict(mdp.eye_s, actions), rtol=1e-6)


def test_lstd_settings_are_checked():
    with pytest.raises(ValueError, match="method='lstd' estimates the mean"):
        SFConfig(method="lstd")
    with pytest.raises(ValueError, match="method='mc'"):
        SFConfig(method="mc")
    with pytest.raises(ValueError, match="lstd_ridge=0"):
        SFConfig.lstd(lstd_ridge=0)


def test_lstd_sums_its_systems_over_row_chunks_as_one_dense_product():
    from pi2vec_core.linear_successor import CHUNK_ROWS, FeatureMap, lstd_systems

    rng = np.random.default_rng(0)
    rows = 2 * CHUNK_ROWS + 17  # two whole chunks and a partial one
    inputs_t, inputs_tp1 = rng.normal(size=(rows, 3)), rng.normal(size=(rows, 3))
    actions_t, next_actions = rng.normal(size=(rows, 2)), rng.normal(size=(2, rows, 2))
    cumulants, discounts = rng.normal(size=(rows, 4)), rng.choice([0.0, 0.9], rows)
    features = FeatureMap.fitted([(inputs_t, actions_t), *[(inputs_tp1, a) for a in next_actions]], 8, seed=1)
    z = np.concatenate([np.concatenate([inputs_t, inputs_tp1, inputs_tp1]),
                        np.concatenate([actions_t, *next_actions])], axis=1)
    np.testing.assert_allclose(features.mean, z.mean(axis=0), atol=1e-12)
    np.testing.assert_allclose(features.std, z.std(axis=0) + 1e-6, atol=1e-12)
    gram, cross, targets = lstd_systems(features, inputs_t, actions_t, cumulants, inputs_tp1, discounts, next_actions)
    x = features(inputs_t, actions_t)
    np.testing.assert_allclose(gram, x.T @ x, rtol=1e-10)
    np.testing.assert_allclose(targets, x.T @ cumulants, rtol=1e-10, atol=1e-9)
    for k in range(2):
        np.testing.assert_allclose(cross[k], x.T @ (discounts[:, None] * features(inputs_tp1, next_actions[k])),
                                   rtol=1e-10, atol=1e-9)
