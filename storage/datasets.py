"""The offline dataset on disk: Parquet steps, PNG images per view, a manifest of sha256s.

    datasets/<key>/
      steps.parquet            one row per state (see pi2vec_core.collection)
      images/<camera>.parquet  episode, step, png — row-aligned with steps.parquet
      manifest.json            config, rows, and the sha256 and size of every file

The directory is written under a temporary name and renamed when complete, so an
interrupted collection leaves nothing that looks like a dataset. ``verify_dataset``
detects any later change or truncation of a file.
"""

from __future__ import annotations

import io
import json
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image

from pi2vec_core.collection import DatasetConfig, Episode, collect_demonstrations
from pi2vec_core.envs import ACTION_DIM, OBSERVATION_DIM
from storage.files import atomic_directory, sha256_file, write_json

MANIFEST = "manifest.json"
FORMAT_VERSION = 1


class DatasetIntegrityError(ValueError):
    """A dataset file is missing, truncated or changed since its manifest was written."""


STEPS_SCHEMA = pa.schema([
    ("task", pa.string()),
    ("episode", pa.int32()),
    ("episode_seed", pa.int64()),
    ("step", pa.int32()),
    ("observation", pa.list_(pa.float32(), OBSERVATION_DIM)),
    ("action", pa.list_(pa.float32(), ACTION_DIM)),
    ("reward", pa.float32()),
    ("success", pa.bool_()),
    ("is_first", pa.bool_()),
    ("is_last", pa.bool_()),
    ("is_terminal", pa.bool_()),
])
IMAGES_SCHEMA = pa.schema([("episode", pa.int32()), ("step", pa.int32()), ("png", pa.binary())])


def encode_png(image: np.ndarray) -> bytes:
    """Lossless, deterministic PNG bytes of a uint8 [H, W, 3] image."""
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG", compress_level=1)
    return buffer.getvalue()


def decode_png(data: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


def _fixed_list(array: np.ndarray) -> pa.FixedSizeListArray:
    return pa.FixedSizeListArray.from_arrays(pa.array(array.astype(np.float32).ravel()), array.shape[1])


def _steps_table(episode: Episode) -> pa.Table:
    rows = len(episode.observations)
    step = np.arange(rows, dtype=np.int32)
    return pa.Table.from_arrays([
        pa.array([episode.task] * rows, pa.string()),
        pa.array(np.full(rows, episode.episode, np.int32)),
        pa.array(np.full(rows, episode.seed, np.int64)),
        pa.array(step),
        _fixed_list(episode.observations),
        _fixed_list(episode.actions),
        pa.array(episode.rewards.astype(np.float32)),
        pa.array(episode.successes.astype(bool)),
        pa.array(step == 0),
        pa.array(step == rows - 1),
        pa.array(np.zeros(rows, bool)),  # Metaworld truncates; it never terminates
    ], schema=STEPS_SCHEMA)


def dataset_path(root: str | Path, config: DatasetConfig) -> Path:
    return Path(root) / "datasets" / config.key


def write_dataset(
    root: str | Path,
    config: DatasetConfig,
    episodes: Iterable[Episode] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Path:
    """Collect (or take ``episodes``) and write the dataset under ``root``; return its directory.

    An existing complete dataset with the same key is verified and reused.
    """
    final = dataset_path(root, config)
    if (final / MANIFEST).exists():
        verify_dataset(final)
        return final
    if episodes is None:
        episodes = collect_demonstrations(config, progress)
    with atomic_directory(final) as temp:
        (temp / "images").mkdir()
        steps_writer = pq.ParquetWriter(temp / "steps.parquet", STEPS_SCHEMA)
        image_writers = {c: pq.ParquetWriter(temp / "images" / f"{c}.parquet", IMAGES_SCHEMA) for c in config.cameras}
        rows = 0
        episode_count = 0
        try:
            for episode in episodes:
                steps_writer.write_table(_steps_table(episode))
                for camera, writer in image_writers.items():
                    frames = episode.views[camera]
                    writer.write_table(pa.Table.from_arrays([
                        pa.array(np.full(len(frames), episode.episode, np.int32)),
                        pa.array(np.arange(len(frames), dtype=np.int32)),
                        pa.array([encode_png(f) for f in frames], pa.binary()),
                    ], schema=IMAGES_SCHEMA))
                rows += len(episode.observations)
                episode_count += 1
        finally:
            steps_writer.close()
            for writer in image_writers.values():
                writer.close()
        files = sorted(p for p in temp.rglob("*.parquet"))
        write_json(temp / MANIFEST, {
            "format_version": FORMAT_VERSION,
            "key": config.key,
            "config": config.to_dict(),
            "rows": rows,
            "episodes": episode_count,
            "files": {
                str(p.relative_to(temp)): {"sha256": sha256_file(p), "bytes": p.stat().st_size} for p in files
            },
        })
    return final


def read_manifest(path: str | Path) -> dict:
    path = Path(path)
    manifest = path / MANIFEST
    if not manifest.is_file():
        raise DatasetIntegrityError(
            f"{path} has no {MANIFEST}: it is not a complete dataset (an interrupted collection?); collect it again"
        )
    return json.loads(manifest.read_text())


def verify_dataset(path: str | Path) -> dict:
    """Check every file against the manifest; return the manifest or raise DatasetIntegrityError."""
    path = Path(path)
    manifest = read_manifest(path)
    for name, expected in manifest["files"].items():
        file = path / name
        if not file.is_file():
            raise DatasetIntegrityError(f"dataset file {file} is missing; collect the dataset again")
        size = file.stat().st_size
        if size != expected["bytes"]:
            raise DatasetIntegrityError(
                f"dataset file {file} has {size} bytes, its manifest says {expected['bytes']} (truncated or changed); "
                "collect the dataset again"
            )
        if sha256_file(file) != expected["sha256"]:
            raise DatasetIntegrityError(
                f"dataset file {file} no longer matches its manifest sha256 (changed on disk); collect the dataset again"
            )
    return manifest


def read_steps(path: str | Path) -> dict[str, np.ndarray]:
    """steps.parquet as numpy arrays (observation [N, 39], action [N, 4], the rest [N])."""
    table = pq.read_table(Path(path) / "steps.parquet")
    out = {}
    for name in table.column_names:
        column = table.column(name).combine_chunks()
        if pa.types.is_fixed_size_list(column.type):
            out[name] = column.flatten().to_numpy().reshape(len(column), column.type.list_size)
        else:
            out[name] = column.to_numpy(zero_copy_only=False)
    return out


def read_images(path: str | Path, camera: str, rows: np.ndarray | None = None) -> np.ndarray:
    """Decoded images of one view, uint8 [N, H, W, 3] (``rows`` selects row indices)."""
    file = Path(path) / "images" / f"{camera}.parquet"
    if not file.is_file():
        raise FileNotFoundError(f"{file} does not exist: the dataset has no camera {camera!r}")
    column = pq.read_table(file, columns=["png"]).column("png")
    if rows is not None:
        column = column.take(pa.array(np.asarray(rows, dtype=np.int64)))
    return np.stack([decode_png(v.as_py()) for v in column])


def iter_image_batches(path: str | Path, camera: str, batch_size: int):
    """Yield decoded uint8 [b, H, W, 3] batches of one view, in row order."""
    file = Path(path) / "images" / f"{camera}.parquet"
    if not file.is_file():
        raise FileNotFoundError(f"{file} does not exist: the dataset has no camera {camera!r}")
    column = pq.read_table(file, columns=["png"]).column("png").combine_chunks()
    for start in range(0, len(column), batch_size):
        yield np.stack([decode_png(v.as_py()) for v in column.slice(start, batch_size)])
