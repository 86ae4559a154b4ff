"""A small zoo on one task: TorchScript files with sidecars, returns spread as the paper's."""

import json

import numpy as np
import pytest

from pi2vec_core.domains.metaworld.collection import rollout
from pi2vec_core.policies import load_policy
from pi2vec_core.domains.metaworld.zoo import BCRun, ZooConfig, make_zoo
from storage.zoo import read_zoo, write_zoo

SMALL = ZooConfig(
    task="drawer-open-v3",
    bc_runs=(BCRun(1, 0, (30, 300)), BCRun(4, 1, (100, 800)), BCRun(4, 2, (400, 1200)), BCRun(2, 3, (500,))),
    expert_noise=(0.1, 0.6, 1.5), random_policies=2, hidden=(64, 64), demo_horizon=150,
)


@pytest.fixture(scope="module")
def zoo(tmp_path_factory):
    directory = tmp_path_factory.mktemp("zoo")
    stored = write_zoo(directory, make_zoo(SMALL), SMALL.to_dict())
    return directory, stored


def test_zoo_has_twelve_members_saved_as_torchscript_or_specs_with_sidecars(zoo):
    directory, stored = zoo
    assert len(stored) == SMALL.size == 12
    kinds = [s.metadata["kind"] for s in stored]
    assert kinds.count("behaviour_cloning") == 7 and kinds.count("noisy_expert") == 3 and kinds.count("random") == 2
    for member in stored:
        sidecar = json.loads((directory / f"{member.name}.json").read_text())
        assert sidecar["task"] == "drawer-open-v3"
        if member.reference.endswith(".pt"):
            assert load_policy(member.reference).act(np.zeros((3, 39), np.float32)).shape == (3, 4)
        else:
            assert sidecar["spec"] == member.reference
    assert [s.reference for s in read_zoo(directory)] == [s.reference for s in stored]
    assert len({load_policy(s.reference).identity for s in stored}) == 12


def test_zoo_returns_spread_like_the_papers(zoo):
    _, stored = zoo
    returns = np.array([
        rollout(load_policy(s.reference), SMALL.task, episodes=2, seed=0, max_episode_steps=150).mean_return
        for s in stored
    ])
    assert returns.std() >= 0.3 * returns.mean(), returns
    assert len(np.unique(np.round(returns, 3))) >= 8  # the members behave differently


def test_read_zoo_of_an_empty_directory_says_what_to_do(tmp_path):
    with pytest.raises(FileNotFoundError, match="make the zoo first"):
        read_zoo(tmp_path)
