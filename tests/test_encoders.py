"""Each encoder builds and encodes on the CPU; clip/vit load checkpoints through the real path."""

import numpy as np
import pytest
import torch

from pi2vec_core.encoders import (
    Encoder,
    EncoderConfig,
    StateStatistics,
    build_encoder,
    encode_views,
    transition_features,
)

IMAGES = np.random.default_rng(0).integers(0, 256, size=(2, 64, 64, 3), dtype=np.uint8)


def test_state_encoder_standardises_with_dataset_statistics():
    observations = np.random.default_rng(0).normal(3.0, 2.0, size=(500, 39)).astype(np.float32)
    encoder = build_encoder(EncoderConfig("state"), StateStatistics.from_observations(observations))
    features = encoder.encode(observations)
    assert isinstance(encoder, Encoder) and not encoder.takes_images
    assert features.dtype == np.float32 and features.shape == (500, 39)
    np.testing.assert_allclose(features.mean(0), 0, atol=1e-4)
    np.testing.assert_allclose(features.std(0), 1, atol=1e-3)
    other = build_encoder(EncoderConfig("state"), StateStatistics.from_observations(observations + 1))
    assert other.fingerprint != encoder.fingerprint
    with pytest.raises(ValueError, match="fitted on 39"):
        encoder.encode(observations[:, :10])
    with pytest.raises(ValueError, match="needs StateStatistics"):
        build_encoder(EncoderConfig("state"))


def test_random_resnet_is_seeded_and_fingerprinted():
    first = build_encoder(EncoderConfig("random", seed=0))
    again = build_encoder(EncoderConfig("random", seed=0))
    other = build_encoder(EncoderConfig("random", seed=1))
    features = first.encode(IMAGES)
    assert features.shape == (2, 2048) and features.dtype == np.float32
    np.testing.assert_array_equal(features, again.encode(IMAGES))
    assert first.fingerprint == again.fingerprint != other.fingerprint
    assert first.fingerprint.startswith("random:resnet50:seed0:")


def test_a_random_encoder_sees_frames_at_their_own_size_unless_told_and_pretrained_ones_at_224():
    frames = np.random.default_rng(0).integers(0, 256, (2, 40, 40, 3), dtype=np.uint8)
    native = build_encoder(EncoderConfig("random", model="resnet18"))
    assert native.preprocess(frames).shape[-2:] == (40, 40)  # no upsampling of small frames for a random net
    assert build_encoder(EncoderConfig("random", model="resnet18", image_size=64)).preprocess(frames).shape[-2:] == (64, 64)
    assert EncoderConfig("clip").resolved_image_size == EncoderConfig("vit").resolved_image_size == 224
    with pytest.raises(ValueError, match="must be positive"):
        EncoderConfig("random", image_size=0)


@pytest.mark.parametrize(
    "name, width, kwargs",
    [("clip", 512, {}), ("vit", 192, {"model": "vit_tiny_patch16_224.augreg_in21k_ft_in1k"})],
)
def test_pretrained_encoders_load_a_checkpoint_file_through_the_real_path(tmp_path, name, width, kwargs):
    random_init = build_encoder(EncoderConfig(name, weights="none", seed=3, **kwargs))
    assert random_init.encode(IMAGES).shape == (2, width)
    # Save a full model state dict, as a user would with downloaded weights, and load it back.
    checkpoint = tmp_path / f"{name}.pt"
    module = random_init.network.visual if name == "clip" else random_init.network
    if name == "clip":
        import open_clip

        full = open_clip.create_model("ViT-B-32", pretrained=None)
        full.visual.load_state_dict(module.state_dict())
        torch.save(full.state_dict(), checkpoint)
    else:
        torch.save(module.state_dict(), checkpoint)
    loaded = build_encoder(EncoderConfig(name, weights=str(checkpoint), **kwargs))
    np.testing.assert_allclose(loaded.encode(IMAGES), random_init.encode(IMAGES), rtol=1e-4, atol=1e-5)
    assert loaded.fingerprint.split(":")[-1] == random_init.fingerprint.split(":")[-1]


@pytest.mark.parametrize("name", ["clip", "vit"])
def test_missing_weights_file_names_the_path_and_the_fix(tmp_path, name):
    missing = tmp_path / "absent" / "weights.pt"
    with pytest.raises(FileNotFoundError, match=r"weights file .*absent/weights\.pt.* does not exist"):
        build_encoder(EncoderConfig(name, weights=str(missing)))


def test_unknown_tag_and_unknown_encoder_are_rejected():
    with pytest.raises(ValueError, match="unknown clip weights tag 'no-such-tag'.*openai"):
        build_encoder(EncoderConfig("clip", weights="no-such-tag"))
    with pytest.raises(ValueError, match="unknown encoder 'dino'"):
        EncoderConfig("dino")


def test_corrupt_weights_file_is_an_error_not_random_weights(tmp_path):
    corrupt = tmp_path / "broken.pt"
    corrupt.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="broken.pt' could not be loaded"):
        build_encoder(EncoderConfig("vit", model="vit_tiny_patch16_224.augreg_in21k_ft_in1k", weights=str(corrupt)))


def test_views_are_summed_and_delta_is_a_difference():
    observations = np.random.default_rng(1).normal(size=(10, 4)).astype(np.float32)
    encoder = build_encoder(EncoderConfig("state"), StateStatistics.from_observations(observations))
    summed = encode_views(encoder, [observations, observations * 2])
    np.testing.assert_allclose(summed, encoder.encode(observations) + encoder.encode(observations * 2), rtol=1e-6)
    with pytest.raises(ValueError, match="same states"):
        encode_views(encoder, [observations, observations[:3]])
    with pytest.raises(ValueError, match="views is empty"):
        encode_views(encoder, [])
    phi_t, phi_tp1 = observations[:-1], observations[1:]
    np.testing.assert_array_equal(transition_features(phi_t, phi_tp1, "delta"), phi_tp1 - phi_t)
    np.testing.assert_array_equal(transition_features(phi_t, phi_tp1, "phi"), phi_tp1)
    with pytest.raises(ValueError, match="unknown feature variant"):
        transition_features(phi_t, phi_tp1, "sum")


def test_image_encoder_rejects_wrong_shapes_and_dtypes():
    encoder = build_encoder(EncoderConfig("random", model="resnet18"))
    with pytest.raises(ValueError, match=r"\[B, H, W, 3\]"):
        encoder.encode(np.zeros((2, 3, 64, 64), np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        encoder.encode(IMAGES.astype(np.float32))
    assert encoder.encode(IMAGES[:0]).shape == (0, 512)


def test_random_encoders_built_concurrently_get_their_seeds_weights():
    from concurrent.futures import ThreadPoolExecutor

    config = EncoderConfig("random", model="resnet18", seed=5)
    alone = build_encoder(config).fingerprint
    with ThreadPoolExecutor(4) as pool:
        fingerprints = list(pool.map(lambda _: build_encoder(config).fingerprint, range(4)))
    assert fingerprints == [alone] * 4


def test_first_imports_from_several_threads_do_not_deadlock():
    import subprocess
    import sys

    code = (
        "from concurrent.futures import ThreadPoolExecutor\n"
        "from pi2vec_core.encoders import EncoderConfig, build_encoder\n"
        "configs = [EncoderConfig('random', model='resnet18'), EncoderConfig('clip', weights='none'),\n"
        "           EncoderConfig('vit', model='vit_tiny_patch16_224.augreg_in21k_ft_in1k', weights='none')]\n"
        "with ThreadPoolExecutor(3) as pool:\n"
        "    print(sorted(e.output_dim for e in pool.map(build_encoder, configs)))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "[192, 512, 512]"
