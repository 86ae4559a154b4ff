"""A team's logs, rendered: the scripted expert at graded action noise, in the project's Parquet layout.

Used by bench/team_add.py (cost) and bench/team_study.py (ranking quality): what `pi2vec import
parquet` reads from a team (docs/DATA.md).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def write_team_logs(directory: Path, task: str, camera: str, resolution: int, episodes: int, horizon: int,
                    noise_levels: tuple[float, ...], seed: int = 1_000) -> int:
    """Render a team's logs of ``task`` seen from ``camera`` into ``directory`` in the project's Parquet
    layout (steps.parquet, images/<camera>.parquet); returns the rows. The episodes are split evenly
    over ``noise_levels`` (the scripted expert's action noise, in order); those without noise are
    marked ``is_demonstration``. Level i uses seed ``seed`` + i. Written beside ``directory`` and
    renamed into place at the end, so an interrupted render leaves no logs that look complete."""
    import shutil

    from pi2vec_domains.metaworld.collection import DatasetConfig, collect_demonstrations

    final, directory = directory, directory.with_name(directory.name + ".partial")
    shutil.rmtree(directory, ignore_errors=True)
    directory.mkdir(parents=True)
    (directory / "images").mkdir(exist_ok=True)
    side = resolution * resolution * 3
    image_schema = pa.schema([("rgb", pa.binary(side))], metadata={"height": str(resolution), "width": str(resolution)})
    steps_writer = images_writer = None
    index, rows = 0, 0
    per_level = -(-episodes // len(noise_levels))
    try:
        for level, noise in enumerate(noise_levels):
            count = min(per_level, episodes - index)
            if count <= 0:
                break
            config = DatasetConfig(tasks=(task,), episodes_per_task=count, horizon=horizon, cameras=(camera,),
                                   resolution=resolution, action_noise=noise, seed=seed + level)
            for chunk in collect_demonstrations(config):
                n = len(chunk.states)
                steps = pa.table({
                    "episode": np.full(n, index, np.int64),
                    "observation": pa.FixedSizeListArray.from_arrays(pa.array(chunk.states.astype(np.float32).ravel()),
                                                                     chunk.states.shape[1]),
                    "action": pa.FixedSizeListArray.from_arrays(
                        pa.array(np.clip(chunk.actions, -1, 1).astype(np.float32).ravel()), chunk.actions.shape[1]),
                    "reward": chunk.rewards.astype(np.float32),
                    "is_last": chunk.is_last,
                    "is_demonstration": np.full(n, noise == 0.0),
                })
                frames = np.ascontiguousarray(chunk.frames[camera], np.uint8)
                images = pa.table({"rgb": pa.FixedSizeBinaryArray.from_buffers(
                    pa.binary(side), n, [None, pa.py_buffer(frames.tobytes())])}, schema=image_schema)
                steps_writer = steps_writer or pq.ParquetWriter(directory / "steps.parquet", steps.schema)
                images_writer = images_writer or pq.ParquetWriter(directory / "images" / f"{camera}.parquet",
                                                                  image_schema, compression="zstd")
                steps_writer.write_table(steps)
                images_writer.write_table(images)
                index, rows = index + 1, rows + n
                print(f"  episode {index}/{episodes} (noise {noise}): {rows} rows", flush=True)
    finally:
        for writer in (steps_writer, images_writer):
            if writer is not None:
                writer.close()
    shutil.rmtree(final, ignore_errors=True)
    directory.rename(final)
    return rows
