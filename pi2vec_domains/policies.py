"""Black-box policies from checkpoint files (torch.export ``.pt2`` or TorchScript), any domain's.

Two input forms:
- state-only shorthand: ``forward(state)`` takes float32 ``[B, D]`` and returns ``[B, A]``;
- declared inputs: a sidecar ``NAME.json`` beside ``NAME.pt2`` says which inputs ``forward``
  takes, with LeRobot's feature names, e.g. ``{"inputs": {"observation.state": [4],
  "observation.images.corner": [3, 64, 64]}, "image_range": [0.0, 1.0]}``; ``forward`` then
  takes a ``Dict[str, Tensor]`` with those keys (images float32 ``[B, 3, H, W]`` in image_range).
Every policy answers ``act_on(batch)``: ``batch`` maps input names to dataset arrays (state
float32 [B, D], frames uint8 [B, H, W, 3] at the dataset's size, resized here to the declared one).

A policy's identity is the sha256 of its bytes, never its file name (scripted experts, named by
spec strings, are Metaworld's: ``pi2vec_domains.registry`` dispatches). Loading validates a checkpoint on a probe batch (drawn from the dataset when the
caller has one), so a broken or mismatched file fails at load with a message naming it.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np
import torch
import torch.nn.functional as F

from pi2vec_domains.checkpoint_archive import (UnreadableArchiveError, UnsafeArchiveError, checked_export_archive,
                                            forbid_unrestricted_torch_unpickling)
from pi2vec_domains.protocol import IMAGE_PREFIX, STATE_INPUT, camera_of

forbid_unrestricted_torch_unpickling()  # a checkpoint, cache record or weights file never runs a pickle's code

ACTION_TOLERANCE = 1e-4
PROBE_BATCH = 8
METAWORLD_OBSERVATION_DIM, METAWORLD_ACTION_DIM = 39, 4  # the shorthand's sizes when no dataset is given


class PolicyLoadError(ValueError):
    """A checkpoint that cannot be used; the message names the file and what is wrong."""


@runtime_checkable
class Policy(Protocol):
    name: str
    identity: str
    inputs: dict[str, tuple[int, ...] | None]  # declared input name -> shape (None: any size)

    def act_on(self, batch: Mapping[str, np.ndarray]) -> np.ndarray:
        """Input name -> [B, ...] arrays -> [B, A] float32 actions."""
        ...


def probe_observations(observation_dim: int = METAWORLD_OBSERVATION_DIM) -> np.ndarray:
    """A fixed batch of plausible state vectors (Metaworld's 39-d by default)."""
    rng = np.random.default_rng(0)
    return rng.uniform(-0.5, 1.0, size=(PROBE_BATCH, observation_dim)).astype(np.float32)


def read_sidecar(checkpoint: str | Path) -> dict:
    """The JSON beside a checkpoint (``model.pt2`` -> ``model.json``), validated; {} when there is none.

    Raises ValueError naming the sidecar and the field: not JSON, not an object, a measured_return
    that is not a finite number, malformed inputs or image_range.
    """
    sidecar = Path(checkpoint).with_suffix(".json")
    if not sidecar.is_file():
        return {}
    try:
        values = json.loads(sidecar.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"sidecar {sidecar} is not valid JSON ({error}); fix or remove it") from None
    if not isinstance(values, dict):
        raise ValueError(f"sidecar {sidecar} must hold a JSON object")
    if "measured_return" in values:
        value = values["measured_return"]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"sidecar {sidecar}: field 'measured_return' is {value!r}, not a finite number; "
                             "write the mean return as a number, or remove the field if the policy is unmeasured")
    if "inputs" in values:
        declared_inputs(values, str(sidecar))
    return values


def declared_inputs(sidecar: dict, label: str) -> tuple[dict[str, tuple[int, ...]], tuple[float, float]] | None:
    """(input name -> shape, image_range) declared by a sidecar, or None for the state-only shorthand."""
    if "inputs" not in sidecar:
        return None
    inputs = sidecar["inputs"]
    if not isinstance(inputs, dict) or not inputs:
        raise ValueError(f"{label}: field 'inputs' must map input names to shapes, e.g. "
                         '{"observation.state": [4], "observation.images.corner": [3, 64, 64]}')
    shapes = {}
    for name, shape in inputs.items():
        if not (isinstance(shape, list) and shape and all(isinstance(s, int) and s > 0 for s in shape)):
            raise ValueError(f"{label}: inputs[{name!r}] = {shape!r} must be a list of positive sizes")
        if name == STATE_INPUT:
            if len(shape) != 1:
                raise ValueError(f"{label}: inputs[{name!r}] = {shape} must be [D]")
        elif name.startswith(IMAGE_PREFIX) and camera_of(name):
            if len(shape) != 3 or shape[0] != 3:
                raise ValueError(f"{label}: inputs[{name!r}] = {shape} must be [3, H, W] (RGB, channel-first)")
        else:
            raise ValueError(f"{label}: unknown input {name!r}; use {STATE_INPUT!r} or '{IMAGE_PREFIX}<camera>'")
        shapes[name] = tuple(shape)
    image_range = sidecar.get("image_range", [0.0, 1.0])
    if not (isinstance(image_range, list) and len(image_range) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in image_range)
            and image_range[0] < image_range[1]):
        raise ValueError(f"{label}: field 'image_range' = {image_range!r} must be [low, high] with low < high")
    return shapes, (float(image_range[0]), float(image_range[1]))


def images_to_tensor(frames: np.ndarray, shape: tuple[int, ...], image_range: tuple[float, float]) -> torch.Tensor:
    """uint8 [B, H, W, 3] -> float32 [B, 3, h, w] in image_range, resized (bilinear, antialiased) to ``shape``."""
    images = torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2).float() / 255.0
    if tuple(images.shape[2:]) != tuple(shape[1:]):
        images = F.interpolate(images, size=tuple(shape[1:]), mode="bilinear", antialias=True, align_corners=False)
    low, high = image_range
    return images * (high - low) + low


class CheckpointPolicy:
    """A checkpoint file: a torch.export program (``.pt2``) or TorchScript, state-only or with declared inputs."""

    def __init__(self, path: Path, forward, identity: str, declared=None, static_batch: int | None = None):
        self.path, self.name, self.identity = path, path.stem, identity
        self._forward, self._static_batch = forward, static_batch
        self.takes_dict = declared is not None
        self.inputs, self.image_range = (declared if declared else ({STATE_INPUT: None}, (0.0, 1.0)))

    @property
    def cameras(self) -> tuple[str, ...]:
        return tuple(sorted(c for c in map(camera_of, self.inputs) if c))

    def act(self, observations: np.ndarray) -> np.ndarray:
        """The state-only shorthand: [B, D] states -> [B, A] actions."""
        if self.takes_dict and set(self.inputs) != {STATE_INPUT}:
            raise PolicyLoadError(f"policy {self.name!r} declares inputs {sorted(self.inputs)}: it cannot act on "
                                  "states alone (a simulator that renders its cameras is needed)")
        return self.act_on({STATE_INPUT: observations})

    def act_on(self, batch: Mapping[str, np.ndarray]) -> np.ndarray:
        missing = sorted(set(self.inputs) - set(batch))
        if missing:
            raise KeyError(f"the batch has no input {missing[0]!r} (it has {sorted(batch)})")
        tensors = {}
        for name, shape in self.inputs.items():
            value = np.asarray(batch[name])
            if camera_of(name):
                tensors[name] = images_to_tensor(value, shape, self.image_range)
            else:
                if shape is not None and value.shape[1:] != shape:
                    raise ValueError(f"input {name!r} has shape [B, {', '.join(map(str, value.shape[1:]))}], "
                                     f"the policy declares [B, {', '.join(map(str, shape))}]")
                tensors[name] = torch.tensor(value, dtype=torch.float32)
        return self._call(tensors)

    def _call(self, tensors: dict[str, torch.Tensor]) -> np.ndarray:
        size = len(next(iter(tensors.values())))
        step = self._static_batch or size
        outputs = []
        with torch.inference_mode():
            for start in range(0, size, step):
                part = {k: v[start:start + step] for k, v in tensors.items()}
                pad = step - len(next(iter(part.values())))
                if pad:  # a program exported for a fixed batch: pad, then drop the padding
                    part = {k: torch.cat([v, v[-1:].expand(pad, *v.shape[1:])]) for k, v in part.items()}
                out = self._forward(part) if self.takes_dict else self._forward(part[STATE_INPUT])
                outputs.append(out[: step - pad] if pad else out)
        return torch.cat(outputs).numpy().astype(np.float32, copy=False)


_EXPORT_LOAD_LOCK = threading.Lock()  # torch.export.load is not thread-safe (threads of one run load at once)


def _static_batch_of(program) -> int | None:
    """The fixed batch size a torch.export program was exported with, or None if its batch is dynamic."""
    user_inputs = set(program.graph_signature.user_inputs)
    sizes = [node.meta["val"].shape[0] for node in program.graph.nodes
             if node.op == "placeholder" and node.name in user_inputs and "val" in node.meta
             and len(node.meta["val"].shape) > 0]
    if sizes and all(type(s) is int for s in sizes) and len(set(sizes)) == 1:  # a SymInt: dynamic
        return sizes[0]
    return None


def _dict_input_order(program) -> list[str] | None:
    """The keys of a program whose one argument is a dict, in the order it was exported with."""
    arguments = program.call_spec.in_spec.child(0)  # (args, kwargs) -> args
    if arguments.num_children == 1 and arguments.child(0).type is dict:
        return list(arguments.child(0).context)
    return None


def _open_checkpoint(path: Path, data: bytes):
    """(callable, static batch) of a ``.pt2`` program or a TorchScript file."""
    if path.suffix == ".pt2":
        unreadable = (f"policy checkpoint {str(path)!r} is not a readable torch.export program ({{}}): save it with "
                      "torch.export.save(torch.export.export(model, example_inputs), path); "
                      "a truncated copy fails the same way")
        try:
            archive = checked_export_archive(data)
        except UnreadableArchiveError as error:
            raise PolicyLoadError(unreadable.format(error)) from None
        except UnsafeArchiveError as error:
            raise PolicyLoadError(f"policy checkpoint {str(path)!r} was not opened: {error}") from None
        try:
            with _EXPORT_LOAD_LOCK:
                program = torch.export.load(archive)
                module = program.module(check_guards=False)  # guards would be Python compiled from the archive
        except Exception as error:
            raise PolicyLoadError(unreadable.format(type(error).__name__)) from None
        order = _dict_input_order(program)
        if order is not None:  # the pre-hook of check_guards=False matches dict inputs by position
            return (lambda inputs: module({name: inputs[name] for name in order})), _static_batch_of(program)
        return module, _static_batch_of(program)
    try:
        return torch.jit.load(io.BytesIO(data), map_location="cpu").eval(), None
    except Exception as error:
        raise PolicyLoadError(
            f"policy checkpoint {str(path)!r} is not a readable TorchScript file ({type(error).__name__}): "
            "save it with torch.jit.script(model).save(path), or export it to .pt2 with torch.export; "
            "a truncated copy fails the same way") from None


def load_checkpoint(path: str | Path, probe: Mapping[str, np.ndarray] | None = None, action_dim: int | None = None,
                    action_bounds: tuple[float, float] | None = (-1.0, 1.0)) -> CheckpointPolicy:
    """Load and validate a checkpoint (and its sidecar) on ``probe`` (default: a batch made from its
    declared inputs, or Metaworld-sized states for the shorthand).

    Raises:
      FileNotFoundError: the file does not exist.
      PolicyLoadError: empty, unreadable, a bad sidecar, forward fails on the probe, wrong output
        shape, NaN/inf or out-of-bounds actions.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"policy checkpoint {str(path)!r} does not exist: check the path")
    data = path.read_bytes()
    if not data:
        raise PolicyLoadError(f"policy checkpoint {str(path)!r} is empty (0 bytes): re-export it")
    try:
        declared = declared_inputs(read_sidecar(path), str(path.with_suffix(".json")))
    except ValueError as error:
        raise PolicyLoadError(str(error)) from None
    forward, static_batch = _open_checkpoint(path, data)
    policy = CheckpointPolicy(path, forward, hashlib.sha256(data).hexdigest(), declared, static_batch)
    if probe is None and not policy.takes_dict:  # no dataset at hand: the shorthand means Metaworld's sizes
        action_dim = action_dim or METAWORLD_ACTION_DIM
    validate_policy(policy, str(path), probe if probe is not None else default_probe(policy.inputs), action_dim,
                    action_bounds)
    return policy


def default_probe(inputs: Mapping[str, tuple[int, ...] | None]) -> dict[str, np.ndarray]:
    """A probe batch for ``inputs`` when no dataset is at hand: plausible states, random frames."""
    rng = np.random.default_rng(0)
    probe = {}
    for name, shape in inputs.items():
        if camera_of(name):
            probe[name] = rng.integers(0, 256, size=(PROBE_BATCH, shape[1], shape[2], 3), dtype=np.uint8)
        else:
            probe[name] = probe_observations(shape[0] if shape else METAWORLD_OBSERVATION_DIM)
    return probe


def validate_policy(policy: Policy, label: str, probe: Mapping[str, np.ndarray], action_dim: int | None = None,
                    action_bounds: tuple[float, float] | None = (-1.0, 1.0)) -> None:
    """Run ``probe`` through ``policy``; raise PolicyLoadError naming ``label`` on a fault."""
    batch = len(next(iter(probe.values())))
    try:
        actions = np.asarray(policy.act_on(probe))
    except Exception as error:
        message = str(error).splitlines()[0][:300] if str(error) else ""
        shapes = ", ".join(f"{k} {list(v.shape[1:])}" for k, v in probe.items())
        raise PolicyLoadError(
            f"policy {label!r} failed on a probe batch of {batch} ({shapes}): {type(error).__name__}: {message}; "
            "declare the inputs it takes in its sidecar JSON (a checkpoint for another observation size?)"
        ) from None
    if actions.ndim != 2 or len(actions) != batch or (action_dim is not None and actions.shape[1] != action_dim):
        expected = f"[{batch}, {action_dim}]" if action_dim is not None else f"[{batch}, A]"
        raise PolicyLoadError(f"policy {label!r} returns shape {tuple(actions.shape)} for a batch of {batch}; "
                              f"expected {expected} actions")
    if not np.isfinite(actions).all():
        raise PolicyLoadError(f"policy {label!r} returns NaN or infinite actions: the checkpoint is broken")
    if action_bounds is not None:
        low, high = action_bounds
        if actions.min() < low - ACTION_TOLERANCE or actions.max() > high + ACTION_TOLERANCE:
            raise PolicyLoadError(
                f"policy {label!r} returns actions in [{actions.min():.3g}, {actions.max():.3g}], outside "
                f"[{low:g}, {high:g}]: end the network with tanh or a clamp")


def checkpoint_identity(path: str | Path) -> str:
    """sha256 of a checkpoint's bytes (no loading)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"policy checkpoint {str(path)!r} does not exist: check the path")
    return hashlib.sha256(path.read_bytes()).hexdigest()
