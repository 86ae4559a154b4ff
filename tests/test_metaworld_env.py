"""Metaworld environments: seeding, rendering, scripted expert, ground-truth rollouts."""

import numpy as np
import pytest

from pi2vec_domains.metaworld.collection import rollout
from pi2vec_domains.metaworld.envs import DEFAULT_CAMERAS, EnvConfig, MetaworldEnv, is_blank
from pi2vec_domains.registry import load_policy


def first_states(seed, steps=5, render=False, config=EnvConfig(resolution=64)):
    env = MetaworldEnv(config, render=render)
    try:
        observations, frames = [env.reset(seed)], [env.render()] if render else []
        for _ in range(steps):
            observations.append(env.step(np.array([0.3, -0.2, 0.1, 0.5]))[0])
            if render:
                frames.append(env.render())
        return np.stack(observations), frames
    finally:
        env.close()


def test_same_seed_same_states_and_object_positions_differ_across_seeds():
    a, _ = first_states(3)
    b, _ = first_states(3)
    c, _ = first_states(4)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a[0], c[0])  # goal/object positions come from the seed


def test_each_default_view_renders_a_non_blank_image_and_renders_are_reproducible():
    _, frames = first_states(1, steps=2, render=True)
    _, again = first_states(1, steps=2, render=True)
    assert len(frames[0]) == len(DEFAULT_CAMERAS) == 3
    for view in frames[-1]:
        assert view.shape == (64, 64, 3) and view.dtype == np.uint8
        assert not is_blank(view)
    assert not np.array_equal(frames[-1][0], frames[-1][2])  # different cameras see different things
    for f, g in zip(frames, again):
        for x, y in zip(f, g):
            np.testing.assert_array_equal(x, y)


def test_two_renderers_in_one_process_both_give_real_frames():
    first = MetaworldEnv(EnvConfig(resolution=32, cameras=("corner",)), render=True)
    second = MetaworldEnv(EnvConfig("button-press-v3", resolution=32, cameras=("topview",)), render=True)
    first.reset(0), second.reset(0)
    first.close()  # releasing an older context must not blank the newer one
    assert not is_blank(second.render()[0])
    second.close()


def test_bad_env_config_names_the_fix():
    with pytest.raises(ValueError, match="unknown Metaworld task 'assembly'"):
        EnvConfig("assembly")
    with pytest.raises(ValueError, match=r"unknown camera\(s\) \['left'\]"):
        MetaworldEnv(EnvConfig(cameras=("left",), resolution=32), render=True)
    with pytest.raises(ValueError, match="max_episode_steps"):
        EnvConfig(max_episode_steps=501)


def test_scripted_expert_rollout_succeeds_and_reports_ground_truth():
    result = rollout(load_policy("expert:button-press-v3"), "button-press-v3", episodes=2, seed=0, max_episode_steps=200)
    assert result.success_rate == 1.0
    assert len(result.returns) == 2 and result.mean_return == pytest.approx(np.mean(result.returns))
    assert result.stderr == pytest.approx(np.std(result.returns, ddof=1) / np.sqrt(2))
    again = rollout(load_policy("expert:button-press-v3"), "button-press-v3", episodes=2, seed=0, max_episode_steps=200)
    assert again == result
    with pytest.raises(ValueError, match="at least one episode"):
        rollout(load_policy("expert:button-press-v3"), "button-press-v3", episodes=0, seed=0)


class CameraSpy:
    """A camera-input policy that records what each step shows it and moves the gripper steadily."""

    inputs = {"observation.state": (39,), "observation.images.corner": (3, 24, 24)}

    def __init__(self):
        self.batches = []

    def act_on(self, batch):
        self.batches.append({k: v.copy() for k, v in batch.items()})
        return np.tile(np.array([[0.5, 0.5, -0.5, 0.0]], np.float32), (len(batch["observation.state"]), 1))


def test_a_camera_policy_is_rolled_out_on_the_frames_it_declares():
    spy = CameraSpy()
    result = rollout(spy, "button-press-v3", episodes=1, seed=0, max_episode_steps=12)
    assert len(spy.batches) == 12 and np.isfinite(result.mean_return)
    first, last = spy.batches[0], spy.batches[-1]
    assert set(first) == {"observation.state", "observation.images.corner"}
    assert first["observation.images.corner"].shape == (1, 24, 24, 3)
    assert first["observation.images.corner"].dtype == np.uint8
    assert not np.array_equal(first["observation.images.corner"], last["observation.images.corner"])  # it moved


def test_a_pt2_camera_checkpoint_is_measured_by_the_simulator(tmp_path):
    from pi2vec_domains.metaworld.collection import MetaworldSimulator
    from user_policies import save_camera_policy

    path = save_camera_policy(tmp_path / "cam.pt2", seed=0, camera="corner", size=24, state_dim=39, action_dim=4)
    simulator = MetaworldSimulator("button-press-v3")
    first = simulator.measure(str(path), episodes=2, seed=0, max_episode_steps=10)
    again = simulator.measure(str(path), episodes=2, seed=0, max_episode_steps=10)
    assert len(first["episode_returns"]) == 2 and first == again  # seeded: reproducible
