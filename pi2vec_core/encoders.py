"""Policy-agnostic state features φ: frozen encoders behind one interface.

Every encoder maps a batch to ``float32 [B, N]`` and carries a ``fingerprint`` (name,
architecture and a hash of its weights or statistics) for cache keys. Image encoders take
``uint8 [B, H, W, 3]``; the ``state`` encoder takes observation vectors ``[B, D]``.

- ``state``: the observation standardised with dataset statistics.
- ``random``: torchvision ResNet-50, random initialisation from a fixed seed (the paper's Random).
- ``clip``: open_clip image tower; default ViT-B-32 with the ``openai`` tag, or a local checkpoint.
- ``vit``: timm ViT; default ImageNet-trained ViT-B/16, or a local checkpoint.

Missing weights raise ``FileNotFoundError`` naming the tag or path and how to provide it;
nothing falls back to random weights unless ``weights="none"`` asks for it explicitly.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from pi2vec_core.seeding import seeded
from pi2vec_core.validation import check_finite, check_rank

ENCODER_NAMES = ("state", "random", "clip", "vit")
VARIANTS = ("phi", "delta")
RANDOM_INIT = "none"  # explicit request for random weights (tests, ablations)

# Heavy optional imports happen on first use; two threads importing torchvision/open_clip
# at once deadlock or see half-initialised modules, so first imports are serialised.
_IMPORT_LOCK = threading.Lock()

DEFAULT_MODELS = {
    "random": "resnet50",
    "clip": "ViT-B-32",
    "vit": "vit_base_patch16_224.augreg2_in21k_ft_in1k",
}
DEFAULT_WEIGHTS = {"clip": "openai", "vit": "pretrained"}
PRETRAINED_IMAGE_SIZE = 224  # the input side of the default CLIP and ViT models
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclass(frozen=True)
class EncoderConfig:
    """Which encoder φ and how to run it.

    Attributes:
      name: one of ``ENCODER_NAMES``.
      model: architecture (open_clip model name, timm model name); None = the default.
      weights: clip: an open_clip pretrained tag or a checkpoint path (default "openai");
        vit: "pretrained" (timm's hub weights) or a checkpoint path; "none" = random init.
        Ignored by ``state`` and ``random``.
      seed: initialisation seed of ``random`` (and of any "none" weights).
      batch_size: images per forward pass.
      num_threads: torch intra-op threads while encoding.
      image_size: side the images are resized to before the network; None (the default): 224, the
        input of the pretrained CLIP / ViT models, and for ``random`` the frames' own size (a random
        network has no preferred size; upsampling 64 px frames to 224 would cost 12x for nothing).
      device: torch device string.
    """

    name: str
    model: str | None = None
    weights: str | None = None
    seed: int = 0
    batch_size: int = 32
    num_threads: int = 1
    image_size: int | None = None
    device: str = "cpu"

    def __post_init__(self) -> None:
        if self.name not in ENCODER_NAMES:
            raise ValueError(f"unknown encoder {self.name!r}: choose one of {ENCODER_NAMES}")
        if self.batch_size <= 0 or self.num_threads <= 0 or (self.image_size is not None and self.image_size <= 0):
            raise ValueError("EncoderConfig batch_size, num_threads and image_size must be positive")

    @property
    def resolved_model(self) -> str | None:
        return self.model or DEFAULT_MODELS.get(self.name)

    @property
    def resolved_weights(self) -> str | None:
        return self.weights or DEFAULT_WEIGHTS.get(self.name)

    @property
    def resolved_image_size(self) -> int | None:
        """The side images are resized to; None: as they come."""
        if self.image_size is not None:
            return self.image_size
        return None if self.name == "random" else PRETRAINED_IMAGE_SIZE

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@runtime_checkable
class Encoder(Protocol):
    """A frozen feature map φ."""

    config: EncoderConfig
    output_dim: int
    fingerprint: str
    takes_images: bool

    def encode(self, batch: np.ndarray) -> np.ndarray:
        """[B, H, W, 3] uint8 images (or [B, D] observations) -> [B, N] float32."""
        ...


def weights_digest(module: nn.Module) -> str:
    """sha256 over a module's parameter and buffer names and bytes (stable across processes)."""
    digest = hashlib.sha256()
    for key, value in sorted(module.state_dict().items()):
        digest.update(key.encode())
        digest.update(value.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()


# ----------------------------------------------------------------------------- state


@dataclass(frozen=True)
class StateStatistics:
    """Per-dimension mean and standard deviation of the dataset's observations."""

    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def from_observations(cls, observations: np.ndarray) -> "StateStatistics":
        check_rank("observations", observations, 2)
        check_finite("observations", observations)
        if len(observations) == 0:
            raise ValueError("observations is empty: statistics need at least one state")
        std = observations.std(axis=0)
        return cls(observations.mean(axis=0).astype(np.float32), np.where(std > 1e-6, std, 1.0).astype(np.float32))


class StateEncoder:
    """φ(s) = (s − mean) / std with the dataset's statistics."""

    takes_images = False

    def __init__(self, config: EncoderConfig, statistics: StateStatistics):
        self.config = config
        self.statistics = statistics
        self.output_dim = len(statistics.mean)
        digest = hashlib.sha256(statistics.mean.tobytes() + statistics.std.tobytes()).hexdigest()
        self.fingerprint = f"state:{self.output_dim}:{digest[:16]}"

    def encode(self, batch: np.ndarray) -> np.ndarray:
        check_rank("observations", batch, 2)
        if batch.shape[1] != self.output_dim:
            raise ValueError(
                f"observations have {batch.shape[1]} dimensions, the state encoder was fitted on {self.output_dim}"
            )
        check_finite("observations", batch)
        return ((batch - self.statistics.mean) / self.statistics.std).astype(np.float32)


# ----------------------------------------------------------------------------- images


class TorchImageEncoder:
    """Shared preprocessing and batched inference for image networks."""

    takes_images = True

    def __init__(self, config: EncoderConfig, network: nn.Module, mean, std, output_dim: int, label: str):
        self.config = config
        self.device = torch.device(config.device)
        self.network = network.eval().to(self.device).to(memory_format=torch.channels_last)
        self.network.requires_grad_(False)
        self.mean = torch.tensor(mean, dtype=torch.float32, device=self.device).view(1, 3, 1, 1)
        self.std = torch.tensor(std, dtype=torch.float32, device=self.device).view(1, 3, 1, 1)
        self.output_dim = output_dim
        self.fingerprint = f"{label}:{weights_digest(network)[:16]}"

    def _forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.network(images)

    def preprocess(self, batch: np.ndarray) -> torch.Tensor:
        x = torch.from_numpy(np.ascontiguousarray(batch)).to(self.device).permute(0, 3, 1, 2).float() / 255.0
        size = self.config.resolved_image_size
        if size is not None and x.shape[-2:] != (size, size):
            x = F.interpolate(x, size=(size, size), mode="bicubic", antialias=True, align_corners=False)
        return ((x - self.mean) / self.std).contiguous(memory_format=torch.channels_last)

    def encode(self, batch: np.ndarray) -> np.ndarray:
        if batch.ndim != 4 or batch.shape[-1] != 3:
            raise ValueError(f"images must be [B, H, W, 3], got shape {batch.shape}")
        if batch.dtype != np.uint8:
            raise ValueError(f"images must be uint8 RGB, got dtype {batch.dtype}: pass raw rendered frames")
        previous = torch.get_num_threads()
        torch.set_num_threads(self.config.num_threads)
        try:
            out = []
            with torch.inference_mode():
                for start in range(0, len(batch), self.config.batch_size):
                    images = self.preprocess(batch[start : start + self.config.batch_size])
                    out.append(self._forward(images).float().cpu().numpy())
        finally:
            torch.set_num_threads(previous)
        if not out:
            return np.zeros((0, self.output_dim), np.float32)
        return np.concatenate(out).astype(np.float32, copy=False)


class RandomResNetEncoder(TorchImageEncoder):
    """A randomly initialised torchvision ResNet (default ResNet-50), penultimate features."""

    def __init__(self, config: EncoderConfig):
        with _IMPORT_LOCK:
            import torchvision

        architecture = config.resolved_model
        if not hasattr(torchvision.models, architecture):
            raise ValueError(f"unknown torchvision model {architecture!r} for the random encoder: try 'resnet50'")
        network = seeded(config.seed, lambda: getattr(torchvision.models, architecture)(weights=None))
        output_dim = network.fc.in_features
        network.fc = nn.Identity()
        super().__init__(config, network, IMAGENET_MEAN, IMAGENET_STD, output_dim, f"random:{architecture}:seed{config.seed}")


class _ClipVisual(nn.Module):
    def __init__(self, clip_model: nn.Module):
        super().__init__()
        self.visual = clip_model.visual

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.visual(images)


class ClipEncoder(TorchImageEncoder):
    """open_clip image embeddings (unnormalised), from a pretrained tag or a local checkpoint."""

    def __init__(self, config: EncoderConfig):
        with _IMPORT_LOCK:
            import open_clip

        model_name, weights = config.resolved_model, config.resolved_weights
        if model_name not in open_clip.list_models():
            raise ValueError(f"unknown open_clip model {model_name!r}; see open_clip.list_models(), e.g. 'ViT-B-32'")
        if weights == RANDOM_INIT:
            model = seeded(config.seed, lambda: open_clip.create_model(model_name, pretrained=None))
        else:
            model = _load_pretrained(
                "clip", model_name, weights,
                known_tags=open_clip.list_pretrained_tags_by_model(model_name),
                load=lambda: open_clip.create_model(model_name, pretrained=weights, require_pretrained=True),
            )
        preprocess = open_clip.get_model_preprocess_cfg(model)
        visual = _ClipVisual(model)
        output_dim = int(getattr(model.visual, "output_dim", 0)) or _probe_width(visual, config.resolved_image_size)
        super().__init__(config, visual, preprocess["mean"], preprocess["std"], output_dim, f"clip:{model_name}:{_weights_label(weights)}")


class VitEncoder(TorchImageEncoder):
    """timm Vision Transformer pooled features (classifier removed)."""

    def __init__(self, config: EncoderConfig):
        with _IMPORT_LOCK:
            import timm

        model_name, weights = config.resolved_model, config.resolved_weights
        if not timm.is_model(model_name):
            raise ValueError(f"unknown timm model {model_name!r}; e.g. 'vit_base_patch16_224.augreg2_in21k_ft_in1k'")
        if weights == RANDOM_INIT:
            network = seeded(config.seed, lambda: timm.create_model(model_name, pretrained=False, num_classes=0))
        else:
            overlay = None if weights == "pretrained" else {"file": weights}
            network = _load_pretrained(
                "vit", model_name, weights, known_tags=["pretrained"],
                load=lambda: timm.create_model(model_name, pretrained=True, num_classes=0, pretrained_cfg_overlay=overlay),
            )
        cfg = network.pretrained_cfg
        super().__init__(
            config, network, cfg.get("mean", IMAGENET_MEAN), cfg.get("std", IMAGENET_STD),
            int(network.num_features), f"vit:{model_name}:{_weights_label(weights)}",
        )


def _weights_label(weights: str) -> str:
    return os.path.basename(weights) if os.sep in weights else weights


def _load_pretrained(kind: str, model_name: str, weights: str, known_tags, load):
    looks_like_path = os.sep in weights or weights.endswith((".pt", ".pth", ".bin", ".safetensors"))
    if looks_like_path:
        if not os.path.isfile(weights):
            raise FileNotFoundError(
                f"{kind} weights file {weights!r} does not exist: pass the path of a saved "
                f"{model_name} checkpoint (state dict), or a known tag such as {list(known_tags)[:3]}"
            )
    elif weights not in known_tags:
        raise ValueError(f"unknown {kind} weights tag {weights!r} for {model_name}: known tags are {list(known_tags)}")
    try:
        return load()
    except Exception as error:  # hub/cache failures come as several exception types
        if looks_like_path:
            raise ValueError(f"{kind} weights file {weights!r} could not be loaded into {model_name}: {error}") from error
        raise FileNotFoundError(
            f"{kind} weights {model_name}/{weights} are not in the local cache and could not be downloaded "
            f"({type(error).__name__}). Download them where a model hub is reachable and pass the file as "
            f"weights='/path/to/checkpoint', or set HF_HOME to a cache that holds them."
        ) from error


def _probe_width(network: nn.Module, image_size: int) -> int:
    with torch.inference_mode():
        return int(network(torch.zeros(1, 3, image_size, image_size)).shape[-1])


# ----------------------------------------------------------------------------- composition


def build_encoder(config: EncoderConfig, state_statistics: StateStatistics | None = None) -> Encoder:
    """Construct the encoder ``config.name``; the ``state`` encoder needs dataset statistics."""
    if config.name == "state":
        if state_statistics is None:
            raise ValueError("the state encoder needs StateStatistics.from_observations(dataset observations)")
        return StateEncoder(config, state_statistics)
    previous = torch.get_num_threads()
    torch.set_num_threads(config.num_threads)
    try:
        return {"random": RandomResNetEncoder, "clip": ClipEncoder, "vit": VitEncoder}[config.name](config)
    finally:
        torch.set_num_threads(previous)


def encode_views(encoder: Encoder, views: Sequence[np.ndarray]) -> np.ndarray:
    """φ of a multi-view state: each view encoded separately, then summed (π2vec §3.1).

    Args:
      encoder: an image encoder.
      views: V arrays of [B, H, W, 3] uint8, the same B states seen by each camera.

    Returns:
      [B, N] float32.
    """
    if len(views) == 0:
        raise ValueError("views is empty: pass at least one camera's images")
    sizes = {len(v) for v in views}
    if len(sizes) != 1:
        raise ValueError(f"every view must hold the same states; got batch sizes {sorted(sizes)}")
    total = encoder.encode(views[0])
    for view in views[1:]:
        total = total + encoder.encode(view)
    return total


def transition_features(phi_t: np.ndarray, phi_tp1: np.ndarray, variant: str = "phi") -> np.ndarray:
    """Cumulant c(s, s') of the successor features: φ(s') ("phi") or Δφ = φ(s') − φ(s) ("delta").

    Args:
      phi_t: [T, N] features of s.
      phi_tp1: [T, N] features of s'.
      variant: "phi" or "delta".

    Returns:
      [T, N] float32.
    """
    if variant not in VARIANTS:
        raise ValueError(f"unknown feature variant {variant!r}: choose one of {VARIANTS}")
    check_rank("phi_t", phi_t, 2)
    check_rank("phi_tp1", phi_tp1, 2)
    if phi_t.shape != phi_tp1.shape:
        raise ValueError(f"phi_t {phi_t.shape} and phi_tp1 {phi_tp1.shape} must have the same shape")
    out = phi_tp1 if variant == "phi" else phi_tp1 - phi_t
    return out.astype(np.float32, copy=False)
