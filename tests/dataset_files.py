"""Real dataset files written by the tests: a LeRobot v3 layout (Parquet + MP4 through PyAV) and a
Minari dataset (minari's own DataCollector around a gymnasium MuJoCo env that renders a camera)."""

from __future__ import annotations

import json
from fractions import Fraction
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq


def frame_pattern(step: int, camera: int, size: int) -> np.ndarray:
    """A frame that changes smoothly with the step (video codecs keep it recognisable)."""
    y, x = np.mgrid[0:size, 0:size]
    value = (np.sin((x + 3 * step + 7 * camera) / 5.0) + np.cos((y - 2 * step) / 7.0) + 2) * 60
    frame = np.stack([value, np.roll(value, 5, axis=0), np.full_like(value, 40 * camera)], axis=-1)
    return np.clip(frame, 0, 255).astype(np.uint8)


def encode_mp4(path: Path, frames: list[np.ndarray], fps: int, indices: list[int] | None = None) -> None:
    """H.264 in MP4; ``indices``: each frame's time in frames (default 0, 1, 2...; a gap = a dropped frame)."""
    import av

    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=fps)
        stream.height, stream.width = frames[0].shape[:2]
        stream.pix_fmt = "yuv420p"
        stream.options = {"crf": "18"}
        stream.codec_context.time_base = Fraction(1, fps)
        for i, frame in enumerate(frames):
            video_frame = av.VideoFrame.from_ndarray(frame, format="rgb24")
            video_frame.pts, video_frame.time_base = (indices[i] if indices else i), Fraction(1, fps)
            for packet in stream.encode(video_frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


def lerobot_episode_arrays(episode: int, length: int, state_dim: int, action_dim: int):
    rng = np.random.default_rng(episode)
    states = np.cumsum(rng.normal(0, 0.1, (length, state_dim)), axis=0).astype(np.float32)
    actions = np.tanh(rng.normal(0, 0.5, (length, action_dim))).astype(np.float32)
    rewards = (-np.abs(states[:, 0])).astype(np.float32)
    return states, actions, rewards


def write_lerobot_dataset(root: Path, episodes: int = 3, length: int = 20, cameras=("corner", "topview"),
                          size: int = 32, fps: int = 10, state_dim: int = 4, action_dim: int = 2,
                          reward: bool = True, drop_frame: int | None = None) -> Path:
    """A LeRobot v3 dataset: every episode in one data file and one MP4 per camera
    (``drop_frame``: that frame of episode 0 is missing from the videos, as a faulty recorder does)."""
    columns = {k: [] for k in ("observation.state", "action", "timestamp", "frame_index", "episode_index", "index",
                               "task_index", "next.reward", "next.done")}
    meta = {k: [] for k in ("episode_index", "length", "data/chunk_index", "data/file_index", "dataset_from_index",
                            "dataset_to_index")}
    videos = {c: [] for c in cameras}
    for c in cameras:
        for k in ("chunk_index", "file_index", "from_timestamp", "to_timestamp"):
            meta[f"videos/observation.images.{c}/{k}"] = []
    index = 0
    for episode in range(episodes):
        states, actions, rewards = lerobot_episode_arrays(episode, length, state_dim, action_dim)
        for t in range(length):
            columns["observation.state"].append(states[t].tolist())
            columns["action"].append(actions[t].tolist())
            columns["timestamp"].append(t / fps)
            columns["frame_index"].append(t)
            columns["episode_index"].append(episode)
            columns["index"].append(index + t)
            columns["task_index"].append(0)
            columns["next.reward"].append(float(rewards[t]))
            columns["next.done"].append(t == length - 1)
        start = len(videos[cameras[0]]) / fps if cameras else 0.0
        for j, c in enumerate(cameras):
            videos[c].extend(frame_pattern(episode * 100 + t, j, size) for t in range(length))
            meta[f"videos/observation.images.{c}/chunk_index"].append(0)
            meta[f"videos/observation.images.{c}/file_index"].append(0)
            meta[f"videos/observation.images.{c}/from_timestamp"].append(start)
            meta[f"videos/observation.images.{c}/to_timestamp"].append(start + length / fps)
        for k, v in (("episode_index", episode), ("length", length), ("data/chunk_index", 0), ("data/file_index", 0),
                     ("dataset_from_index", index), ("dataset_to_index", index + length)):
            meta[k].append(v)
        index += length
    if not reward:
        del columns["next.reward"]
    (root / "data" / "chunk-000").mkdir(parents=True)
    table = pa.table({k: pa.array(v, pa.list_(pa.float32())) if k in ("observation.state", "action") else pa.array(v)
                      for k, v in columns.items()})
    pq.write_table(table, root / "data" / "chunk-000" / "file-000.parquet")
    (root / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
    pq.write_table(pa.table(meta), root / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    for c in cameras:
        kept = [i for i in range(len(videos[c])) if i != drop_frame]
        encode_mp4(root / "videos" / f"observation.images.{c}" / "chunk-000" / "file-000.mp4",
                   [videos[c][i] for i in kept], fps, kept)
    features = {"observation.state": {"dtype": "float32", "shape": [state_dim], "names": None},
                "action": {"dtype": "float32", "shape": [action_dim], "names": None},
                "timestamp": {"dtype": "float32", "shape": [1]}, "episode_index": {"dtype": "int64", "shape": [1]},
                "next.done": {"dtype": "bool", "shape": [1]}}
    if reward:
        features["next.reward"] = {"dtype": "float32", "shape": [1]}
    for c in cameras:
        features[f"observation.images.{c}"] = {"dtype": "video", "shape": [size, size, 3],
                                               "names": ["height", "width", "channels"]}
    (root / "meta" / "info.json").write_text(json.dumps({
        "codebase_version": "v3.0", "fps": fps, "total_episodes": episodes, "total_frames": index,
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4", "features": features}))
    return root


def write_minari_dataset(datasets_root: Path, dataset_id: str = "pi2vec/pendulum/camera-v0", episodes: int = 4,
                         steps: int = 25, size: int = 32, seed: int = 0) -> Path:
    """A Minari dataset of InvertedPendulum-v5 with a rendered camera in every observation
    ({"state": [4], "pixels": uint8 [size, size, 3]}), written by minari's DataCollector."""
    import os

    import gymnasium as gym

    import pi2vec_core.domains.metaworld.envs  # noqa: F401  (GL backend and triton before any GL context)

    os.environ["MINARI_DATASETS_PATH"] = str(datasets_root)
    from gymnasium.wrappers import AddRenderObservation, TimeLimit
    from minari import DataCollector

    env = gym.make("InvertedPendulum-v5", render_mode="rgb_array", width=size, height=size)
    env = TimeLimit(AddRenderObservation(env, render_only=False), max_episode_steps=steps)
    collector = DataCollector(env, jpeg_encoding=False)
    rng = np.random.default_rng(seed)
    for episode in range(episodes):
        collector.reset(seed=seed + episode)
        done = False
        while not done:
            _, _, terminated, truncated, _ = collector.step(rng.uniform(-1, 1, size=(1,)).astype(np.float32))
            done = terminated or truncated
    collector.create_dataset(dataset_id=dataset_id, algorithm_name="uniform random", author="pi2vec tests")
    collector.close()
    return datasets_root / dataset_id
