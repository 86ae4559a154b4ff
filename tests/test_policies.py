"""Policy loading: TorchScript and expert specs, content identity, rejection of bad checkpoints."""

import numpy as np
import pytest
import torch
from torch import nn

from pi2vec_domains.metaworld.experts import ExpertSpec
from pi2vec_domains.policies import PolicyLoadError, probe_observations
from pi2vec_domains.registry import load_policies, load_policy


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


# --- camera-input policies: sidecar inputs, torch.export programs -----------------------------

from user_policies import CameraPolicy, save_camera_policy  # noqa: E402
from pi2vec_domains.policies import images_to_tensor, read_sidecar  # noqa: E402


def camera_batch(rows=5, size=32, state_dim=4, seed=0):
    rng = np.random.default_rng(seed)
    return {"observation.state": rng.normal(size=(rows, state_dim)).astype(np.float32),
            "observation.images.corner": rng.integers(0, 256, size=(rows, size, size, 3), dtype=np.uint8),
            "observation.images.topview": rng.integers(0, 256, size=(rows, size, size, 3), dtype=np.uint8)}


def test_a_pt2_camera_policy_gets_its_declared_inputs_resized(tmp_path):
    path = save_camera_policy(tmp_path / "cam.pt2", seed=3, camera="corner", size=24)
    batch = camera_batch()
    policy = load_policy(path, probe=batch, action_dim=2)
    assert policy.identity == __import__("hashlib").sha256(path.read_bytes()).hexdigest()
    assert policy.cameras == ("corner",) and policy.inputs["observation.images.corner"] == (3, 24, 24)
    module = CameraPolicy(3, 4, 2, "corner").eval()  # the same weights, called by hand
    frames = torch.from_numpy(batch["observation.images.corner"]).permute(0, 3, 1, 2).float() / 255
    resized = torch.nn.functional.interpolate(frames, size=(24, 24), mode="bilinear", antialias=True)
    expected = module({"observation.state": torch.from_numpy(batch["observation.state"]),
                       "observation.images.corner": resized}).detach().numpy()
    np.testing.assert_allclose(policy.act_on(batch), expected, atol=1e-5)


def test_image_range_scales_frames():
    frames = np.full((1, 2, 2, 3), 255, np.uint8)
    assert torch.allclose(images_to_tensor(frames, (3, 2, 2), (-1.0, 1.0)), torch.ones(1, 3, 2, 2))
    assert torch.allclose(images_to_tensor(frames * 0, (3, 2, 2), (-1.0, 1.0)), -torch.ones(1, 3, 2, 2))


def test_a_program_exported_for_a_fixed_batch_is_padded(tmp_path):
    fixed = load_policy(save_camera_policy(tmp_path / "fixed.pt2", seed=4, dynamic_batch=False), probe=camera_batch(2))
    dynamic = load_policy(save_camera_policy(tmp_path / "dynamic.pt2", seed=4), probe=camera_batch(2))
    batch = camera_batch(rows=5)  # exported with a batch of 2: run as 2 + 2 + (1 padded to 2)
    np.testing.assert_allclose(fixed.act_on(batch), dynamic.act_on(batch), atol=1e-6)


def test_a_missing_camera_or_a_wrong_state_size_names_the_input(tmp_path):
    path = save_camera_policy(tmp_path / "wrist.pt2", seed=0, camera="wrist")
    with pytest.raises(PolicyLoadError, match=r"wrist.pt2.*no input 'observation.images.wrist'"):
        load_policy(path, probe=camera_batch())
    path = save_camera_policy(tmp_path / "big-state.pt2", seed=0, state_dim=6)
    with pytest.raises(PolicyLoadError, match=r"input 'observation.state' has shape \[B, 4\], the policy declares \[B, 6\]"):
        load_policy(path, probe=camera_batch())


def test_a_camera_policy_cannot_act_on_states_alone(tmp_path):
    policy = load_policy(save_camera_policy(tmp_path / "cam.pt2", seed=0), probe=camera_batch())
    with pytest.raises(PolicyLoadError, match="cannot act on states alone"):
        policy.act(np.zeros((2, 4), np.float32))


@pytest.mark.parametrize("sidecar, message", [
    ({"measured_return": "abc"}, r"field 'measured_return' is 'abc', not a finite number"),
    ({"measured_return": float("nan")}, r"field 'measured_return' is nan"),
    ({"inputs": {"observation.images.corner": [24, 24]}}, r"must be \[3, H, W\]"),
    ({"inputs": {"observation.depth": [1]}}, r"unknown input 'observation.depth'"),
    ({"inputs": {"observation.state": [4]}, "image_range": [1, 0]}, r"'image_range' = \[1, 0\]"),
])
def test_bad_sidecars_name_the_file_and_the_field(tmp_path, good, sidecar, message):
    (tmp_path / "good.json").write_text(__import__("json").dumps(sidecar))
    with pytest.raises(ValueError, match=message) as error:
        read_sidecar(good)
    assert "good.json" in str(error.value)
    with pytest.raises(PolicyLoadError, match="good.json"):
        load_policy(good)


def test_a_truncated_pt2_is_rejected(tmp_path):
    path = save_camera_policy(tmp_path / "cam.pt2", seed=0)
    path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(PolicyLoadError, match="is not a readable torch.export program"):
        load_policy(path, probe=camera_batch())


def test_a_policy_file_record_is_worked_out_once_from_the_checkpoint_and_its_sidecar(tmp_path):
    """Identity, setting, inputs key, declared returns and the file's own fault, in one record."""
    from flows.policy_files import checkpoint_file
    from pi2vec_domains.registry import policy_identity

    camera = save_camera_policy(tmp_path / "cam.pt2", seed=0, sidecar={"measured_return": 7.0})
    identity = policy_identity(camera)
    record = checkpoint_file(str(camera), "robot", {identity: [1.0, 3.0]})
    assert (record.name, record.policy_id, record.setting, record.kind) == ("cam", identity, "robot@corner", "checkpoint")
    assert record.inputs_key and record.error is None and record.declared_returns == (1.0, 3.0)
    assert record.known_measurement(None)["mean_return"] == 2.0  # declared returns before the sidecar's mean
    assert record.known_measurement({"mean_return": 5.0}) == {"mean_return": 5.0}  # rollouts first
    assert checkpoint_file(str(camera), "robot", {}).known_measurement(None) == {"mean_return": 7.0}

    camera.with_suffix(".json").write_text("{not json")
    broken = checkpoint_file(str(camera), "robot", {})
    assert broken.readable and "is not valid JSON" in broken.error  # registered, fails alone
    missing = checkpoint_file(str(tmp_path / "absent.pt"), "robot", {})
    assert not missing.readable and "absent.pt" in missing.error
