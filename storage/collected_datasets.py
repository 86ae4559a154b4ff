"""Writing a collected dataset (the Metaworld domain's episodes) in the layout of ``storage.datasets``.

The directory is written under a temporary name and renamed when complete, so an
interrupted collection leaves nothing that looks like a dataset.
"""

from __future__ import annotations

import io
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image

from pi2vec_domains.registry import DatasetConfig, Episode, collect_demonstrations
from pi2vec_domains.registry import ACTION_DIM, OBSERVATION_DIM
from pi2vec_domains.protocol import DatasetSpec
from storage.datasets import FORMAT_VERSION, MANIFEST, verify_dataset
from storage.files import atomic_directory, sha256_file, write_json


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
            "spec": DatasetSpec(OBSERVATION_DIM, ACTION_DIM, {c: (config.resolution, config.resolution)
                                                             for c in config.cameras}, (-1.0, 1.0)).to_dict(),
            "files": {
                str(p.relative_to(temp)): {"sha256": sha256_file(p), "bytes": p.stat().st_size} for p in files
            },
        })
    return final
