"""Rendering and physics speed of our Metaworld env, measured side by side in one run.

    .venv/bin/python bench/render_speed.py [--resolution 224] [--frames 60] [--task assembly-v3]

Prints frames/s of the fast renderer (shadows, reflections, multisampling off) and of
MuJoCo's default scene at the same resolution and views, their ratio, and physics steps/s
without rendering. Rounds alternate between the two so that machine noise hits both alike.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from pi2vec_domains.metaworld.envs import DEFAULT_CAMERAS, GL_BACKEND, EnvConfig, MetaworldEnv, is_blank


def frames_per_second(env: MetaworldEnv, frames: int) -> float:
    views = len(env.config.cameras)
    started = time.perf_counter()
    for _ in range(max(1, frames // views)):
        rendered = env.render()
    elapsed = time.perf_counter() - started
    if any(is_blank(f) for f in rendered):
        raise SystemExit("blank frame rendered: the benchmark would be meaningless")
    return max(1, frames // views) * views / elapsed


def physics_steps_per_second(task: str, steps: int) -> float:
    env = MetaworldEnv(EnvConfig(task), render=False)
    env.reset(0)
    rng = np.random.default_rng(0)
    started = time.perf_counter()
    for i in range(steps):
        _, _, _, truncated = env.step(rng.uniform(-1, 1, 4))
        if truncated:
            env.reset(i)
    elapsed = time.perf_counter() - started
    env.close()
    return steps / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--task", default="assembly-v3")
    parser.add_argument("--resolution", type=int, default=224)
    parser.add_argument("--frames", type=int, default=60, help="frames per round and renderer")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()

    envs = {
        fast: MetaworldEnv(EnvConfig(args.task, DEFAULT_CAMERAS, args.resolution, fast_render=fast), render=True)
        for fast in (True, False)
    }
    for env in envs.values():
        env.reset(0)
        env.render()  # warm-up: context and texture upload
    rates = {True: [], False: []}
    for _ in range(args.rounds):
        for fast, env in envs.items():
            rates[fast].append(frames_per_second(env, args.frames))
    for env in envs.values():
        env.close()
    fast, default = np.median(rates[True]), np.median(rates[False])
    physics = physics_steps_per_second(args.task, 2000)
    print(f"backend {GL_BACKEND}, task {args.task}, views {list(DEFAULT_CAMERAS)}, {args.resolution} px, median of {args.rounds} rounds")
    print(f"fast renderer     {fast:7.1f} frames/s")
    print(f"default scene     {default:7.1f} frames/s")
    print(f"speed-up          {fast / default:7.2f}x")
    print(f"physics (no render) {physics:7.0f} steps/s")


if __name__ == "__main__":
    main()
