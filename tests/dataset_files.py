"""Real dataset files written by the tests: a LeRobot v3 layout (Parquet + MP4 through PyAV) and a
Minari dataset (minari's own DataCollector around a gymnasium MuJoCo env that renders a camera)."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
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


# lerobot's default RGB encoder (lerobot.configs.video.VideoEncoderConfig / RGBEncoderConfig):
# libsvtav1, yuv420p, g=2, crf=30, preset 12, fast-decode=0; depth: HEVC gray12le, lossless.
LEROBOT_RGB_OPTIONS = {"g": "2", "crf": "30", "preset": "12", "svtav1-params": "fast-decode=0"}
LEROBOT_DEPTH_OPTIONS = {"g": "2", "x265-params": "lossless=1:log-level=error"}


@contextlib.contextmanager
def scheduling_kept():
    """Put this thread's CPU scheduling back afterwards. SVT-AV1, run as root, sets the thread that
    encodes to SCHED_FIFO 99; every process started from it later inherits that, and one busy
    FIFO `pi2vec run` then starves the machine (pytest's own time limits included)."""
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        yield
    finally:
        os.sched_setscheduler(0, policy, param)


def encode_mp4(path: Path, frames: list[np.ndarray], fps: int, indices: list[int] | None = None,
               codec: str = "libx264") -> None:
    """One MP4 with PyAV; ``indices``: each frame's time in frames (default 0, 1, 2...; a gap = a dropped
    frame). ``libsvtav1``: lerobot's default recording options; ``hevc``: a gray12le depth stream
    (frames uint16 [H, W] 12-bit codes); ``libx264``: crf 18."""
    import av

    av.logging.set_level(av.logging.ERROR)
    path.parent.mkdir(parents=True, exist_ok=True)
    options = {"libsvtav1": LEROBOT_RGB_OPTIONS, "hevc": LEROBOT_DEPTH_OPTIONS}.get(codec, {"crf": "18"})
    with scheduling_kept(), av.open(str(path), "w") as container:
        stream = container.add_stream(codec, rate=fps, options=dict(options))
        stream.height, stream.width = frames[0].shape[:2]
        stream.pix_fmt = "gray12le" if codec == "hevc" else "yuv420p"
        stream.codec_context.time_base = Fraction(1, fps)
        for i, frame in enumerate(frames):
            video_frame = av.VideoFrame.from_ndarray(frame, format="gray12le" if codec == "hevc" else "rgb24")
            video_frame.pts, video_frame.time_base = (indices[i] if indices else i), Fraction(1, fps)
            for packet in stream.encode(video_frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


def concatenate_mp4(first: Path, second: Path) -> None:
    """Append ``second`` to ``first`` without re-encoding: lerobot's concatenate_video_files (ffmpeg's
    concat demuxer, packets remuxed)."""
    import tempfile

    import av

    with tempfile.NamedTemporaryFile("w", suffix=".ffconcat", delete=False) as listing:
        listing.write(f"ffconcat version 1.0\nfile '{first.resolve()}'\nfile '{second.resolve()}'\n")
    joined = first.with_name(first.stem + ".joined.mp4")
    with av.open(listing.name, "r", format="concat", options={"safe": "0"}) as source, \
            av.open(str(joined), "w", options={"movflags": "faststart"}) as target:
        streams = {}
        for stream in source.streams.video:
            streams[stream.index] = target.add_stream_from_template(template=stream, opaque=True)
            streams[stream.index].time_base = stream.time_base
        for packet in source.demux():
            if packet.stream.index not in streams or packet.dts is None:
                continue
            packet.stream = streams[packet.stream.index]
            target.mux(packet)
    Path(listing.name).unlink()
    joined.replace(first)


def video_duration(path: Path) -> float:
    """lerobot's get_video_duration_in_s: the stream's duration (else the container's)."""
    import av

    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        if stream.duration is not None:
            return float(stream.duration * stream.time_base)
        return float(container.duration / av.time_base)


def lerobot_episode_arrays(episode: int, length: int, state_dim: int, action_dim: int, sparse: bool = False):
    """States, actions and ``next.reward`` of one episode (``sparse``: 1.0 on the last frame only, as a
    success reward is recorded)."""
    rng = np.random.default_rng(episode)
    states = np.cumsum(rng.normal(0, 0.1, (length, state_dim)), axis=0).astype(np.float32)
    actions = np.tanh(rng.normal(0, 0.5, (length, action_dim))).astype(np.float32)
    rewards = (-np.abs(states[:, 0])).astype(np.float32)
    if sparse:
        rewards = np.zeros(length, np.float32)
        rewards[-1] = 1.0
    return states, actions, rewards


def depth_codes(step: int, size: int) -> np.ndarray:
    """12-bit depth codes (lerobot quantizes depth to [0, 4095]) that change with the step."""
    y, x = np.mgrid[0:size, 0:size]
    return ((x * 97 + y * 31 + step * 13) % 4096).astype(np.uint16)


def write_lerobot_dataset(root: Path, episodes: int = 3, length: int = 20, cameras=("corner", "topview"),
                          size: int = 32, fps: int = 10, state_dim: int = 4, action_dim: int = 2,
                          reward: bool = True, drop_frame: int | None = None, codec: str = "libsvtav1",
                          depth: bool = False, video_file_mb: float = 200.0, data_file_mb: float = 100.0,
                          episodes_per_meta_file: int = 1000, sparse_reward: bool = False,
                          done_last: bool = True, action_scale: float = 1.0) -> Path:
    """A LeRobot v3 dataset written the way lerobot's recorder writes it (LeRobotDataset.save_episode):
    each episode's video encoded alone (libsvtav1, yuv420p, g=2, crf 30 by default) and then appended to
    the camera's current file-NNN.mp4 by remuxing, or started in the next file when the file would reach
    ``video_file_mb``; from/to_timestamp from the video durations; data Parquet files split at
    ``data_file_mb`` the same way; meta/episodes in files of ``episodes_per_meta_file`` episodes.
    ``depth``: an extra ``observation.images.depth`` feature, HEVC gray12le lossless, flagged
    ``is_depth_map``. ``drop_frame``: that frame of episode 0 is missing from the videos (a faulty
    recorder). ``next.done`` is True on each episode's last frame (``done_last``)."""
    video_keys = [f"observation.images.{c}" for c in cameras] + (["observation.images.depth"] if depth else [])
    (root / "meta").mkdir(parents=True)
    meta_rows, data_rows = [], []
    video_state = {k: {"file": None, "duration": 0.0} for k in video_keys}
    data_state = {"file": -1, "frames": 0}
    index = 0
    for episode in range(episodes):
        states, actions, rewards = lerobot_episode_arrays(episode, length, state_dim, action_dim, sparse_reward)
        actions = actions * action_scale
        meta = {"episode_index": episode, "tasks": ["move"], "length": length}
        for j, key in enumerate(video_keys):
            is_depth = key.endswith(".depth")
            frames = [depth_codes(episode * 100 + t, size) if is_depth else frame_pattern(episode * 100 + t, j, size)
                      for t in range(length)]
            kept = [t for t in range(length) if not (episode == 0 and t == drop_frame)]
            temp = root / "tmp" / f"{key}-{episode}.mp4"
            encode_mp4(temp, [frames[t] for t in kept], fps, kept, "hevc" if is_depth else codec)
            duration, state = video_duration(temp), video_state[key]
            current = (root / "videos" / key / "chunk-000" / f"file-{state['file']:03d}.mp4"
                       if state["file"] is not None else None)
            if current is None or (current.stat().st_size + temp.stat().st_size) / 2**20 >= video_file_mb:
                state["file"] = 0 if state["file"] is None else state["file"] + 1
                state["duration"] = 0.0
                target = root / "videos" / key / "chunk-000" / f"file-{state['file']:03d}.mp4"
                target.parent.mkdir(parents=True, exist_ok=True)
                temp.replace(target)
            else:
                concatenate_mp4(current, temp)
                temp.unlink()
            meta |= {f"videos/{key}/chunk_index": 0, f"videos/{key}/file_index": state["file"],
                     f"videos/{key}/from_timestamp": state["duration"],
                     f"videos/{key}/to_timestamp": state["duration"] + duration}
            state["duration"] += duration
        rows = [{"observation.state": states[t].tolist(), "action": actions[t].tolist(), "timestamp": t / fps,
                 "frame_index": t, "episode_index": episode, "index": index + t, "task_index": 0,
                 **({"next.reward": float(rewards[t])} if reward else {}),
                 "next.done": bool(done_last and t == length - 1)} for t in range(length)]
        file = root / "data" / "chunk-000" / f"file-{max(data_state['file'], 0):03d}.parquet"
        if data_state["file"] < 0 or file.stat().st_size / 2**20 >= data_file_mb:
            data_state["file"] += 1
            data_rows = []
        data_rows += rows
        file = root / "data" / "chunk-000" / f"file-{data_state['file']:03d}.parquet"
        file.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(data_rows, schema=_lerobot_data_schema(reward)), file)
        meta |= {"data/chunk_index": 0, "data/file_index": data_state["file"], "dataset_from_index": index,
                 "dataset_to_index": index + length, "stats/action/min": actions.min(axis=0).tolist(),
                 "meta/episodes/chunk_index": 0, "meta/episodes/file_index": episode // episodes_per_meta_file}
        meta_rows.append(meta)
        index += length
    shutil.rmtree(root / "tmp", ignore_errors=True)
    for file_index in sorted({m["meta/episodes/file_index"] for m in meta_rows}):
        path = root / "meta" / "episodes" / "chunk-000" / f"file-{file_index:03d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist([m for m in meta_rows if m["meta/episodes/file_index"] == file_index]), path)
    features = {"observation.state": {"dtype": "float32", "shape": [state_dim], "names": None},
                "action": {"dtype": "float32", "shape": [action_dim], "names": None},
                "timestamp": {"dtype": "float32", "shape": [1], "names": None},
                "frame_index": {"dtype": "int64", "shape": [1], "names": None},
                "episode_index": {"dtype": "int64", "shape": [1], "names": None},
                "index": {"dtype": "int64", "shape": [1], "names": None},
                "task_index": {"dtype": "int64", "shape": [1], "names": None},
                "next.done": {"dtype": "bool", "shape": [1], "names": None}}
    if reward:
        features["next.reward"] = {"dtype": "float32", "shape": [1], "names": None}
    for key in video_keys:
        is_depth = key.endswith(".depth")
        features[key] = {"dtype": "video", "shape": [size, size, 1 if is_depth else 3],
                         "names": ["height", "width", "channels"],
                         "info": {"video.height": size, "video.width": size,
                                  "video.codec": "hevc" if is_depth else ("av1" if codec == "libsvtav1" else codec),
                                  "video.pix_fmt": "gray12le" if is_depth else "yuv420p", "video.fps": fps,
                                  "video.channels": 1 if is_depth else 3, "is_depth_map": is_depth, "video.g": 2}}
    (root / "meta" / "info.json").write_text(json.dumps({
        "codebase_version": "v3.0", "fps": fps, "total_episodes": episodes, "total_frames": index,
        "chunks_size": 1000, "data_files_size_in_mb": data_file_mb, "video_files_size_in_mb": video_file_mb,
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4", "features": features}))
    return root


def _lerobot_data_schema(reward: bool) -> pa.Schema:
    return pa.schema([("observation.state", pa.list_(pa.float32())), ("action", pa.list_(pa.float32())),
                      ("timestamp", pa.float32()), ("frame_index", pa.int64()), ("episode_index", pa.int64()),
                      ("index", pa.int64()), ("task_index", pa.int64()),
                      *([("next.reward", pa.float32())] if reward else []), ("next.done", pa.bool_())])


def write_minari_dataset(datasets_root: Path, dataset_id: str = "pi2vec/pendulum/camera-v0", episodes: int = 4,
                         steps: int = 25, size: int = 32, seed: int = 0, written: dict | None = None) -> Path:
    """A Minari dataset of InvertedPendulum-v5 with a rendered camera in every observation
    ({"state": [4], "pixels": uint8 [size, size, 3]}), written by minari's DataCollector with its
    defaults (minari >= 0.5.3: image observations JPEG-encoded, ``jpeg_encoding`` in the metadata).
    ``written``: filled with what went in, per episode: the rendered "pixels" and the "rewards"."""
    import os

    import gymnasium as gym

    import pi2vec_domains.metaworld.envs  # noqa: F401  (GL backend and triton before any GL context)

    os.environ["MINARI_DATASETS_PATH"] = str(datasets_root)
    from gymnasium.wrappers import AddRenderObservation, TimeLimit
    from minari import DataCollector

    env = gym.make("InvertedPendulum-v5", render_mode="rgb_array", width=size, height=size)
    env = TimeLimit(AddRenderObservation(env, render_only=False), max_episode_steps=steps)
    collector = DataCollector(env)
    rng = np.random.default_rng(seed)
    record = written if written is not None else {}
    record.update(pixels=[], rewards=[])
    for episode in range(episodes):
        observation, _ = collector.reset(seed=seed + episode)
        pixels, rewards = [np.array(observation["pixels"])], []
        done = False
        while not done:
            observation, reward, terminated, truncated, _ = collector.step(
                rng.uniform(-1, 1, size=(1,)).astype(np.float32))
            pixels.append(np.array(observation["pixels"]))
            rewards.append(float(reward))
            done = terminated or truncated
        record["pixels"].append(np.stack(pixels))
        record["rewards"].append(np.asarray(rewards, np.float32))
    collector.create_dataset(dataset_id=dataset_id, algorithm_name="uniform random", author="pi2vec tests")
    collector.close()
    return datasets_root / dataset_id
