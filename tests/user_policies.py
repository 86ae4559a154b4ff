"""Checkpoints a team would bring: state-only TorchScript and camera-input torch.export programs
with sidecars declaring their inputs (LeRobot feature names)."""

from __future__ import annotations

import json
from pathlib import Path

import torch
from torch import nn


class StatePolicy(nn.Module):
    """forward(state [B, D]) -> tanh(linear) [B, A]: the state-only shorthand."""

    def __init__(self, seed: int, state_dim: int, action_dim: int, gain: float = 1.0):
        super().__init__()
        torch.manual_seed(seed)
        self.layer = nn.Linear(state_dim, action_dim)
        with torch.no_grad():
            self.layer.weight.mul_(gain)

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.layer(state))


class CameraPolicy(nn.Module):
    """forward({"observation.state", "observation.images.<camera>"}) -> [B, A]: a small CNN + the state."""

    def __init__(self, seed: int, state_dim: int, action_dim: int, camera: str, channels: int = 4):
        super().__init__()
        torch.manual_seed(seed)
        self.image_key = f"observation.images.{camera}"
        self.conv = nn.Conv2d(3, channels, 3, stride=2)
        self.head = nn.Linear(channels + state_dim, action_dim)

    def forward(self, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
        features = torch.relu(self.conv(inputs[self.image_key])).mean(dim=(2, 3))
        return torch.tanh(self.head(torch.cat([features, inputs["observation.state"]], dim=1)))


def save_state_policy(path: Path, seed: int, state_dim: int = 4, action_dim: int = 2, gain: float = 1.0,
                      sidecar: dict | None = None) -> Path:
    torch.jit.script(StatePolicy(seed, state_dim, action_dim, gain)).save(str(path))
    if sidecar is not None:
        path.with_suffix(".json").write_text(json.dumps(sidecar))
    return path


def save_camera_policy(path: Path, seed: int, camera: str = "corner", size: int = 24, state_dim: int = 4,
                       action_dim: int = 2, sidecar: dict | None = None, dynamic_batch: bool = True) -> Path:
    """A .pt2 (torch.export) camera policy and its sidecar declaring [3, size, size] frames of ``camera``."""
    module = CameraPolicy(seed, state_dim, action_dim, camera).eval()
    key = f"observation.images.{camera}"
    example = {"observation.state": torch.zeros(2, state_dim), key: torch.zeros(2, 3, size, size)}
    batch = torch.export.Dim("batch", min=1)
    shapes = ({"observation.state": {0: batch}, key: {0: batch}},) if dynamic_batch else None
    torch.export.save(torch.export.export(module, (example,), dynamic_shapes=shapes), str(path))
    declared = {"inputs": {"observation.state": [state_dim], key: [3, size, size]}, "image_range": [0.0, 1.0]}
    path.with_suffix(".json").write_text(json.dumps({**declared, **(sidecar or {})}))
    return path
