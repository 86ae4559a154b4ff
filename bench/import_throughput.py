"""Import throughput and peak memory of `pi2vec import lerobot` on a generated LeRobot v3 dataset.

    .venv/bin/python bench/import_throughput.py --frames 100000 --cameras 3 --size 96

Writes a LeRobot v3 layout (episodes of --length frames, --per-file episodes per data/video file,
H.264 MP4s through PyAV; not timed), then in one run, side by side on the same files:
  decode only  PyAV decoding every frame of every video (the floor any importer pays)
  import       `pi2vec import lerobot` in a child process: decode, validate, PNG-encode, Parquet,
               hash; its progress lines are shown, and its peak RSS is read from wait4()
and prints frames/s of each, their ratio, and the import's peak RSS against the 2 GB goal; then
  frame storage  the first --compare decoded frames written as PNG (compress_level 1, what
                 collected datasets use) vs raw RGB in Parquet with zstd (what imports use):
                 write seconds, read seconds and bytes, side by side.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

REPO = Path(__file__).resolve().parents[1]


def frame(step: int, camera: int, size: int) -> np.ndarray:
    y, x = np.mgrid[0:size, 0:size]
    value = (np.sin((x + 3 * step + 7 * camera) / 5.0) + np.cos((y - 2 * step) / 7.0) + 2) * 60
    return np.clip(np.stack([value, np.roll(value, 5, axis=0), np.full_like(value, 40.0 * camera)], -1), 0, 255
                   ).astype(np.uint8)


def write_dataset(root: Path, frames: int, cameras: int, size: int, length: int, per_file: int, fps: int = 30) -> None:
    """A LeRobot v3 dataset written file by file (memory: one file's numeric columns, one frame)."""
    import av

    episodes = frames // length
    keys = [f"observation.images.cam{c}" for c in range(cameras)]
    meta = {k: [] for k in ("episode_index", "length", "data/chunk_index", "data/file_index",
                            "dataset_from_index", "dataset_to_index")}
    for key in keys:
        for field in ("chunk_index", "file_index", "from_timestamp", "to_timestamp"):
            meta[f"videos/{key}/{field}"] = []
    rng = np.random.default_rng(0)
    index = 0
    for file_index, first in enumerate(range(0, episodes, per_file)):
        group = range(first, min(first + per_file, episodes))
        (root / "data" / "chunk-000").mkdir(parents=True, exist_ok=True)
        rows = len(group) * length
        states = rng.normal(size=(rows, 8)).astype(np.float32)
        actions = np.tanh(rng.normal(size=(rows, 6))).astype(np.float32)
        pq.write_table(pa.table({
            "observation.state": pa.FixedSizeListArray.from_arrays(pa.array(states.ravel()), 8),
            "action": pa.FixedSizeListArray.from_arrays(pa.array(actions.ravel()), 6),
            "episode_index": pa.array(np.repeat(list(group), length)),
            "frame_index": pa.array(np.tile(np.arange(length), len(group))),
            "index": pa.array(np.arange(index, index + rows)),
            "next.reward": pa.array(rng.normal(size=rows).astype(np.float32)),
        }), root / "data" / "chunk-000" / f"file-{file_index:03d}.parquet")
        for c, key in enumerate(keys):
            video = root / "videos" / key / "chunk-000" / f"file-{file_index:03d}.mp4"
            video.parent.mkdir(parents=True, exist_ok=True)
            with av.open(str(video), "w") as container:
                stream = container.add_stream("libx264", rate=fps)
                stream.height = stream.width = size
                stream.pix_fmt = "yuv420p"
                for t in range(rows):
                    for packet in stream.encode(av.VideoFrame.from_ndarray(frame(t, c, size), format="rgb24")):
                        container.mux(packet)
                for packet in stream.encode():
                    container.mux(packet)
        for j, episode in enumerate(group):
            for k, v in (("episode_index", episode), ("length", length), ("data/chunk_index", 0),
                         ("data/file_index", file_index), ("dataset_from_index", index + j * length),
                         ("dataset_to_index", index + (j + 1) * length)):
                meta[k].append(v)
            for key in keys:
                meta[f"videos/{key}/chunk_index"].append(0)
                meta[f"videos/{key}/file_index"].append(file_index)
                meta[f"videos/{key}/from_timestamp"].append(j * length / fps)
                meta[f"videos/{key}/to_timestamp"].append((j + 1) * length / fps)
        index += rows
        print(f"  wrote file {file_index}: {index}/{episodes * length} frames", flush=True)
    (root / "meta" / "episodes" / "chunk-000").mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(meta), root / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    features = {"observation.state": {"dtype": "float32", "shape": [8]}, "action": {"dtype": "float32", "shape": [6]},
                "next.reward": {"dtype": "float32", "shape": [1]}}
    for key in keys:
        features[key] = {"dtype": "video", "shape": [size, size, 3], "names": ["height", "width", "channels"]}
    (root / "meta" / "info.json").write_text(json.dumps({"codebase_version": "v3.0", "fps": fps, "features": features,
                                                        "total_frames": index, "total_episodes": episodes}))


def decode_only(root: Path) -> int:
    import av

    count = 0
    for video in sorted(root.glob("videos/*/chunk-*/file-*.mp4")):
        with av.open(str(video)) as container:
            for decoded in container.decode(video=0):
                decoded.to_ndarray(format="rgb24")
                count += 1
    return count


def frame_storage(root: Path, count: int) -> dict[str, tuple[float, float, int]]:
    """name -> (write s, read s, bytes) of ``count`` decoded frames stored as PNG and as RGB + zstd."""
    import io

    import av
    from PIL import Image

    video = sorted(root.glob("videos/*/chunk-*/file-*.mp4"))[0]
    with av.open(str(video)) as container:
        frames = [f.to_ndarray(format="rgb24") for _, f in zip(range(count), container.decode(video=0))]
    height, width = frames[0].shape[:2]
    out = {}
    started = time.perf_counter()
    pngs = []
    for f in frames:
        buffer = io.BytesIO()
        Image.fromarray(f).save(buffer, format="PNG", compress_level=1)
        pngs.append(buffer.getvalue())
    buffer = io.BytesIO()
    pq.write_table(pa.table({"png": pa.array(pngs, pa.binary())}), buffer)
    write = time.perf_counter() - started
    started = time.perf_counter()
    [np.asarray(Image.open(io.BytesIO(v.as_py())).convert("RGB")) for v in pq.read_table(io.BytesIO(buffer.getvalue())).column(0)]
    out["PNG (level 1)"] = (write, time.perf_counter() - started, len(buffer.getvalue()))
    started = time.perf_counter()
    rgb = pa.FixedSizeBinaryArray.from_buffers(pa.binary(height * width * 3), len(frames),
                                               [None, pa.py_buffer(np.stack(frames).tobytes())])
    buffer = io.BytesIO()
    pq.write_table(pa.table({"rgb": rgb}), buffer, compression="zstd", compression_level=1)
    write = time.perf_counter() - started
    started = time.perf_counter()
    column = pq.read_table(io.BytesIO(buffer.getvalue())).column(0).combine_chunks()
    np.frombuffer(column.buffers()[1], np.uint8).reshape(len(frames), height, width, 3)
    out["RGB + zstd 1"] = (write, time.perf_counter() - started, len(buffer.getvalue()))
    return out


def import_in_child(root: Path, store: Path) -> tuple[float, int]:
    """(seconds, peak RSS in bytes) of `pi2vec import lerobot` in a child process."""
    started = time.perf_counter()
    process = subprocess.Popen([str(REPO / ".venv" / "bin" / "pi2vec"), "import", "lerobot", str(root),
                                "--name", "bench", "--store", str(store)], cwd=REPO)
    _, status, usage = os.wait4(process.pid, 0)
    if status != 0:
        raise SystemExit(f"import failed with status {status}")
    return time.perf_counter() - started, usage.ru_maxrss * 1024  # Linux reports KiB


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=100_000)
    parser.add_argument("--cameras", type=int, default=3)
    parser.add_argument("--size", type=int, default=96)
    parser.add_argument("--length", type=int, default=500, help="frames per episode")
    parser.add_argument("--per-file", type=int, default=40, help="episodes per data/video file")
    parser.add_argument("--compare", type=int, default=3000, help="frames in the PNG vs RGB+zstd comparison")
    parser.add_argument("--work", type=Path, default=None, help="where to write (default: a temporary folder)")
    args = parser.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="pi2vec-import-bench-"))
    root = work / "lerobot"
    if not (root / "meta" / "info.json").is_file():
        print(f"writing {args.frames} frames x {args.cameras} cameras at {args.size} px to {root} (not timed)")
        write_dataset(root, args.frames, args.cameras, args.size, args.length, args.per_file)
    rows = json.loads((root / "meta" / "info.json").read_text())["total_frames"]
    started = time.perf_counter()
    decoded = decode_only(root)
    decode_seconds = time.perf_counter() - started
    import_seconds, peak = import_in_child(root, work / "store")
    frames = rows * args.cameras
    print(f"\n{rows} rows x {args.cameras} cameras = {frames} frames at {args.size} px "
          f"({sum(f.stat().st_size for f in root.rglob('*') if f.is_file()) / 1e6:.0f} MB on disk)")
    print(f"decode only : {decoded / decode_seconds:8.0f} frames/s ({decode_seconds:.1f} s)")
    print(f"import      : {frames / import_seconds:8.0f} frames/s ({import_seconds:.1f} s, {rows / import_seconds:.0f} rows/s)")
    print(f"import / decode-only time: {import_seconds / decode_seconds:.2f}x")
    print(f"import peak RSS: {peak / 2**30:.2f} GiB (goal: within 2 GB)")
    storage = frame_storage(root, args.compare)
    print(f"\nframe storage, {args.compare} frames at {args.size} px: write s / read s / KB per frame")
    for name, (write, read, size) in storage.items():
        print(f"  {name:14s} {write:6.2f} / {read:6.2f} / {size / args.compare / 1e3:5.1f}")
    (png_w, png_r, png_b), (raw_w, raw_r, raw_b) = storage.values()
    print(f"  PNG / RGB+zstd: write {png_w / raw_w:.1f}x, read {png_r / raw_r:.1f}x, bytes {png_b / raw_b:.2f}x")
    sys.exit(0 if peak <= 2e9 else 1)


if __name__ == "__main__":
    main()
