"""A small zoo on one task: TorchScript files with sidecars, returns spread as the paper's."""

import json

import numpy as np
import pytest

from pi2vec_domains.metaworld.collection import rollout
from pi2vec_domains.registry import load_policy
from pi2vec_domains.metaworld.camera_zoo import TeamMember, TeamZooConfig
from pi2vec_domains.metaworld.zoo import BCRun, ZooConfig, make_zoo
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


def test_a_camera_zoo_is_one_family_of_pt2_checkpoints_the_pipeline_and_simulator_accept(tmp_path):
    import json

    from pi2vec_domains.metaworld.camera_zoo import CameraBCRun, CameraZooConfig, make_camera_zoo
    from pi2vec_domains.metaworld.collection import MetaworldSimulator

    config = CameraZooConfig(task="button-press-v3", camera="topview", resolution=16, demos=2, demo_horizon=20,
                             runs=(CameraBCRun(4, 2, 2, 0, (5, 60)),), untrained=1)
    paths = make_camera_zoo(config, tmp_path / "zoo")
    assert [p.name for p in paths] == ["cnn4x2-ep2-seed0-step5.pt2", "cnn4x2-ep2-seed0-step60.pt2",
                                       "untrained-seed0.pt2"] and config.size == 3
    sidecar = json.loads(paths[1].with_suffix(".json").read_text())
    assert sidecar["inputs"] == {"observation.state": [39], "observation.images.topview": [3, 16, 16]}
    assert sidecar["kind"] == "behaviour_cloning" and sidecar["steps"] == 60
    identities = {load_policy(str(p), probe=None).identity for p in paths}
    assert len(identities) == 3
    mtimes = [p.stat().st_mtime_ns for p in paths]
    assert make_camera_zoo(config, tmp_path / "zoo") == paths  # resumed: nothing retrained or rewritten
    assert [p.stat().st_mtime_ns for p in paths] == mtimes
    measured = MetaworldSimulator("button-press-v3").measure(str(paths[1]), episodes=1, seed=0, max_episode_steps=10)
    assert np.isfinite(measured["mean_return"])


def test_a_team_zoo_holds_several_families_built_from_parents_and_resumes(tmp_path):
    import json

    import torch

    from pi2vec_domains.metaworld.camera_zoo import make_team_zoo

    members = (TeamMember("pool", channels=4, depth=2, episodes=2, steps=20),
               TeamMember("spatial-noisy", architecture="spatial", channels=4, depth=2, data="noisy", episodes=2,
                          steps=20, seed=1),
               TeamMember("pool-tuned", channels=4, depth=2, data="noisy", episodes=2, steps=10, seed=2, parent="pool"),
               TeamMember("pool-degraded", channels=4, depth=2, parent="pool", weight_noise=0.5, seed=3),
               TeamMember("untrained", architecture="spatial", channels=4, depth=2, data="none"))
    config = TeamZooConfig(task="button-press-v3", camera="topview", resolution=16, demos=2, demo_horizon=20,
                           members=members)
    paths = make_team_zoo(config, tmp_path / "zoo")
    kinds = [json.loads(p.with_suffix(".json").read_text())["kind"] for p in paths]
    assert kinds == ["behaviour_cloning", "behaviour_cloning", "fine_tune", "degraded", "untrained"]
    policies = [load_policy(str(p), probe=None) for p in paths]
    assert len({p.identity for p in policies}) == 5
    inputs = {"observation.state": torch.rand(8, 39), "observation.images.topview": torch.rand(8, 3, 16, 16)}
    programs = [torch.export.load(str(p)).module() for p in paths]
    outputs = [program(inputs) for program in programs]
    # the fine-tune and the degraded copy start from "pool" and move away from it
    assert not torch.allclose(outputs[0], outputs[2]) and not torch.allclose(outputs[0], outputs[3])
    mtimes = [p.stat().st_mtime_ns for p in paths]
    assert make_team_zoo(config, tmp_path / "zoo") == paths
    assert [p.stat().st_mtime_ns for p in paths] == mtimes
    paths[2].with_suffix(".json").unlink()  # a fine-tune without its sidecar (killed mid-export) is rebuilt,
    paths[2].unlink()  # from its parent, to the same program
    make_team_zoo(config, tmp_path / "zoo")
    assert torch.equal(torch.export.load(str(paths[2])).module()(inputs), outputs[2])
    assert [p.stat().st_mtime_ns for i, p in enumerate(paths) if i != 2] == mtimes[:2] + mtimes[3:]


@pytest.mark.parametrize("member, message", [
    (TeamMember("a", parent="missing", steps=5), "must be an earlier member"),
    (TeamMember("a", data="none", steps=5), "untrained member"),
    (TeamMember("a", steps=0), "needs steps > 0"),
    (TeamMember("a", architecture="vit", steps=5), "architecture must be one of"),
])
def test_a_team_zoo_member_that_cannot_be_built_is_named(member, message):
    with pytest.raises(ValueError, match=message) as error:
        TeamZooConfig(members=(member,))
    assert "'a'" in str(error.value)


def test_a_team_zoo_copy_that_changes_its_parents_shape_is_named():
    with pytest.raises(ValueError, match=r"'copy'.*keeps its parent's architecture, channels and depth \(pool, 8, 2\)"):
        TeamZooConfig(members=(TeamMember("parent", channels=8, depth=2, steps=5),
                               TeamMember("copy", parent="parent", weight_noise=0.1)))
