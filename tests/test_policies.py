"""Policy loading: TorchScript and expert specs, content identity, rejection of bad checkpoints."""

import numpy as np
import pytest
import torch
from torch import nn

from pi2vec_core.policies import ExpertSpec, PolicyLoadError, load_policies, load_policy, probe_observations


class Linear(nn.Module):
    def __init__(self, inputs=39, outputs=4, scale=0.1, fill=None):
        super().__init__()
        self.layer = nn.Linear(inputs, outputs)
        with torch.no_grad():
            self.layer.weight.mul_(scale)
            if fill is not None:
                self.layer.bias.fill_(fill)

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return self.layer(state)


def save(module, path):
    torch.jit.script(module).save(str(path))
    return path


@pytest.fixture()
def good(tmp_path):
    torch.manual_seed(0)
    return save(Linear(), tmp_path / "good.pt")


def test_torchscript_policy_acts_and_identity_is_the_content_hash(tmp_path, good):
    policy = load_policy(good)
    actions = policy.act(probe_observations())
    assert actions.shape == (8, 4) and actions.dtype == np.float32
    renamed = tmp_path / "other-name.pt"
    renamed.write_bytes(good.read_bytes())
    assert load_policy(renamed).identity == policy.identity  # the name is not the identity
    torch.manual_seed(1)
    assert load_policy(save(Linear(), tmp_path / "good.pt")).identity != policy.identity


BAD_CHECKPOINTS = {
    "not TorchScript": (lambda p: p.write_bytes(b"plain bytes, not a zip archive"), "is not a readable TorchScript file"),
    "empty": (lambda p: p.write_bytes(b""), r"is empty \(0 bytes\)"),
    "wrong output shape": (lambda p: save(Linear(outputs=7), p), r"returns shape \(8, 7\).*expected \[8, 4\]"),
    "NaN output": (lambda p: save(Linear(fill=float("nan")), p), "NaN or infinite actions"),
    "out of range": (lambda p: save(Linear(fill=5.0), p), r"outside \[-1, 1\]"),
    "other observation size": (lambda p: save(Linear(inputs=12), p), "another observation size"),
}


@pytest.mark.parametrize("fault", sorted(BAD_CHECKPOINTS))
def test_bad_checkpoints_are_rejected_with_a_message_naming_the_file(tmp_path, fault):
    make, message = BAD_CHECKPOINTS[fault]
    path = tmp_path / "bad.pt"
    make(path)
    with pytest.raises(PolicyLoadError, match=message) as error:
        load_policy(path)
    assert str(path) in str(error.value)


def test_truncated_checkpoint_is_rejected(tmp_path, good):
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(PolicyLoadError, match="truncated"):
        load_policy(truncated)


def test_one_bad_file_does_not_stop_the_others(tmp_path, good):
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    missing = tmp_path / "missing.pt"
    loaded, errors = load_policies([good, empty, missing, "expert:drawer-open-v3"])
    assert set(loaded) == {str(good), "expert:drawer-open-v3"}
    assert "empty (0 bytes)" in errors[str(empty)] and "does not exist" in errors[str(missing)]


def test_expert_spec_identity_and_deterministic_noise():
    noisy = load_policy("expert:drawer-open-v3?noise=0.5&seed=2")
    same = load_policy("expert:drawer-open-v3?seed=2&noise=0.50")
    clean = load_policy("expert:drawer-open-v3")
    states = probe_observations()
    assert noisy.identity == same.identity != clean.identity
    np.testing.assert_array_equal(noisy.act(states), same.act(states))  # the same state, the same action
    assert not np.allclose(noisy.act(states), clean.act(states))
    assert np.abs(noisy.act(states)).max() <= 1.0


@pytest.mark.parametrize(
    "spec, message",
    [("expert:nope-v3", "unknown Metaworld task"), ("expert:drawer-open-v3?speed=2", "unknown option"),
     ("expert:drawer-open-v3?noise=-1", "noise must be >= 0"), ("drawer-open-v3", "must start with")],
)
def test_bad_expert_specs(spec, message):
    with pytest.raises(ValueError, match=message):
        ExpertSpec.parse(spec)
