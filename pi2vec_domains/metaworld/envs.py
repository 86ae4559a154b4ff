"""Metaworld v3 tasks: reproducible from a seed, with fast multi-view offscreen rendering.

Facts this relies on (Metaworld 3.1.1, checked on our machines; see DESIGN.md):
- ``reset(seed=...)`` does not seed object positions: set ``seeded_rand_vec`` and call
  ``env.seed(s)`` before ``reset()``.
- Episodes are capped at 500 steps (a truncation, not a terminal state).
- The default scene (shadows, reflections, 4x multisampling) renders at about 8 frames/s on
  the CPU; with those off it is 7-10x faster. ``mujoco.Renderer`` makes its GL context current
  on every render, so several envs in one process do not get blank frames.
"""

from __future__ import annotations

import ctypes.util
import functools
import os
import sys
import threading
from dataclasses import dataclass

import numpy as np

from pi2vec_domains.metaworld import ACTION_DIM, OBSERVATION_DIM  # noqa: F401  (re-exported)

DEBIAN_GL_PACKAGES = {"egl": "libegl1 libegl-mesa0 libgl1-mesa-dri", "osmesa": "libosmesa6"}
DEFAULT_CAMERAS = ("corner", "corner2", "topview")  # left, right, top: the paper's three views
MAX_EPISODE_STEPS = 500


class RenderingUnavailable(RuntimeError):
    """Offscreen OpenGL is missing; the message names the Debian packages to install."""


def select_gl_backend() -> str | None:
    """Choose MuJoCo's offscreen backend before mujoco is imported: EGL, else OSMesa.

    A MUJOCO_GL already set by the user wins. Returns the backend, or None when neither
    library is present (physics still works; rendering raises ``RenderingUnavailable``).
    """
    chosen = os.environ.get("MUJOCO_GL")
    if chosen:
        return chosen
    if "mujoco" in sys.modules:  # too late: mujoco fixed its backend (GLFW) at import
        return None
    for backend, library in (("egl", "EGL"), ("osmesa", "OSMesa")):
        if ctypes.util.find_library(library):
            os.environ["MUJOCO_GL"] = backend
            if backend == "osmesa":
                os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
            return backend
    return None


GL_BACKEND = select_gl_backend()

# Mesa's llvmpipe and triton (imported lazily by torch._dynamo, e.g. via torchvision) each
# bring their own LLVM: importing triton after a GL context exists segfaults, before is fine.
try:
    import triton  # noqa: F401, E402
except ImportError:
    pass

import metaworld  # noqa: E402  (after the GL backend is chosen)
import mujoco  # noqa: E402
from metaworld.policies import ENV_POLICY_MAP  # noqa: E402


def task_names() -> tuple[str, ...]:
    """Every Metaworld v3 task name, e.g. 'assembly-v3'."""
    return tuple(sorted(metaworld.env_dict.ALL_V3_ENVIRONMENTS))


def check_task(task: str) -> str:
    if task not in metaworld.env_dict.ALL_V3_ENVIRONMENTS:
        close = [t for t in task_names() if task.split("-v")[0] in t][:5]
        raise ValueError(f"unknown Metaworld task {task!r}: use a v3 name such as {close or list(task_names()[:3])}")
    return task


@dataclass(frozen=True)
class EnvConfig:
    """One Metaworld task and how it is observed.

    Attributes:
      task: Metaworld v3 task name.
      cameras: camera names, in view order (names, not ids: ids shifted between versions).
      resolution: square image side in pixels (224: what CLIP expects).
      fast_render: shadows, reflections and multisampling off (about 10x faster on the CPU).
      max_episode_steps: truncation horizon (Metaworld's cap is 500).
    """

    task: str = "assembly-v3"
    cameras: tuple[str, ...] = DEFAULT_CAMERAS
    resolution: int = 224
    fast_render: bool = True
    max_episode_steps: int = MAX_EPISODE_STEPS

    def __post_init__(self) -> None:
        check_task(self.task)
        if not self.cameras:
            raise ValueError("EnvConfig.cameras is empty: name at least one camera, e.g. 'corner'")
        if self.resolution < 8:
            raise ValueError(f"EnvConfig.resolution={self.resolution}: must be at least 8 pixels")
        if not 1 <= self.max_episode_steps <= MAX_EPISODE_STEPS:
            raise ValueError(f"EnvConfig.max_episode_steps={self.max_episode_steps}: must be in 1..{MAX_EPISODE_STEPS}")


class MultiViewRenderer:
    """Renders named cameras of one MuJoCo model offscreen."""

    def __init__(self, model, data, cameras: tuple[str, ...], resolution: int, fast: bool = True):
        if GL_BACKEND is None:
            raise RenderingUnavailable(
                "no offscreen OpenGL backend: install the Debian packages "
                f"{DEBIAN_GL_PACKAGES['egl']} (EGL) or {DEBIAN_GL_PACKAGES['osmesa']} (OSMesa), and set MUJOCO_GL=egl if mujoco is "
                "imported before pi2vec_domains.metaworld.envs"
            )
        known = [model.camera(i).name for i in range(model.ncam)]
        unknown = [c for c in cameras if c not in known]
        if unknown:
            raise ValueError(f"unknown camera(s) {unknown}: this model has {known}")
        if fast:
            model.vis.quality.offsamples = 0  # must be set before the GL context is made
        try:
            self._renderer = mujoco.Renderer(model, resolution, resolution)
        except Exception as error:
            packages = DEBIAN_GL_PACKAGES.get(GL_BACKEND, " / ".join(DEBIAN_GL_PACKAGES.values()))
            raise RenderingUnavailable(
                f"MuJoCo could not open an offscreen {GL_BACKEND} context ({error}); install {packages}"
            ) from error
        if fast:
            self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        self._data = data
        self.cameras = cameras

    def render(self) -> list[np.ndarray]:
        """One uint8 [H, W, 3] image per camera, in ``cameras`` order."""
        frames = []
        for camera in self.cameras:
            self._renderer.update_scene(self._data, camera=camera)  # keeps the scene flags
            frames.append(self._renderer.render().copy())
        return frames

    def close(self) -> None:
        self._renderer.close()


_BENCHMARK_LOCK = threading.Lock()


@functools.cache
def _single_task_benchmark(task: str):
    # MT1 draws its goals from numpy's global RNG: not thread-safe, so build each once, locked.
    with _BENCHMARK_LOCK:
        return metaworld.MT1(task, seed=0)


class MetaworldEnv:
    """A seeded single-task Metaworld environment (observation 39-d, action 4-d in [-1, 1])."""

    def __init__(self, config: EnvConfig, render: bool = False):
        self.config = config
        benchmark = _single_task_benchmark(config.task)
        self._env = benchmark.train_classes[config.task]()
        self._env.set_task(benchmark.train_tasks[0])
        # Object and goal positions drawn from the env's own seeded generator (see module doc).
        self._env._freeze_rand_vec = False
        self._env.seeded_rand_vec = True
        self._env.max_path_length = config.max_episode_steps
        self.renderer = (
            MultiViewRenderer(self._env.model, self._env.data, config.cameras, config.resolution, config.fast_render)
            if render
            else None
        )

    def reset(self, seed: int) -> np.ndarray:
        """Start an episode whose object and goal positions depend only on ``seed``."""
        self._env.seed(int(seed))
        observation, _ = self._env.reset()
        return observation.astype(np.float32)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool]:
        """Apply ``action`` (clipped to [-1, 1]); returns (observation, reward, success, truncated)."""
        action = np.clip(np.asarray(action, dtype=np.float64).reshape(ACTION_DIM), -1.0, 1.0)
        observation, reward, _, truncated, info = self._env.step(action)
        return observation.astype(np.float32), float(reward), bool(info["success"]), bool(truncated)

    def render(self) -> list[np.ndarray]:
        if self.renderer is None:
            raise RuntimeError("this env was made with render=False: pass render=True to get images")
        return self.renderer.render()

    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
        self._env.close()


def scripted_expert(task: str):
    """Metaworld's deterministic scripted expert for ``task`` (``get_action(obs) -> [4]``)."""
    return ENV_POLICY_MAP[check_task(task)]()


def is_blank(image: np.ndarray) -> bool:
    """True for a frame with no content (a lost GL context renders one flat colour)."""
    return float(image.std()) < 1.0
