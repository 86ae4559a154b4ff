"""Writing a dataset in the layout of ``storage.datasets`` from any domain's spec and episode chunks.

Collection (a simulated domain's episodes, ``write_collected_dataset``) and import
(``storage.importers``) both write through ``write_dataset``: steps.parquet in the domain's
``row_columns`` order, images/<camera>.parquet row-aligned with it, then the manifest. Frames are
stored as PNG (collected datasets) or raw RGB (imported ones, ~10x faster to write). The directory
is written under a temporary name and renamed when complete, so an interrupted write leaves
nothing that looks like a dataset.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Callable
from pathlib import Path
from typing import ContextManager

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image

from pi2vec_domains.protocol import ROW_COLUMNS, DatasetSpec, Domain, EpisodeChunk
from storage.datasets import FORMAT_VERSION, MANIFEST, verify_dataset
from storage.files import atomic_directory, sha256_file, write_json

FRAME_ENCODINGS = ("png", "rgb")
ACTION_BOUNDS_MARGIN = 0.25  # bounds from the data: [min, max] widened by this fraction of max - min


def encode_png(image: np.ndarray) -> bytes:
    """Lossless, deterministic PNG bytes of a uint8 [H, W, 3] image."""
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG", compress_level=1)
    return buffer.getvalue()


def rgb_images_schema(height: int, width: int) -> pa.Schema:
    """Raw RGB frames, zstd-compressed by Parquet: ~10x faster to write than PNG and about as small."""
    return pa.schema([("episode", pa.int32()), ("step", pa.int32()), ("rgb", pa.binary(height * width * 3))],
                     metadata={"height": str(height), "width": str(width)})


PNG_IMAGES_SCHEMA = pa.schema([("episode", pa.int32()), ("step", pa.int32()), ("png", pa.binary())])


def action_bounds_from_data(low: float, high: float) -> tuple[float, float]:
    """[low, high] of the dataset's actions widened by ACTION_BOUNDS_MARGIN of the range (at least 1e-3)."""
    margin = max(ACTION_BOUNDS_MARGIN * (high - low), 1e-3)
    return (round(low - margin, 6), round(high + margin, 6))


def _arrow_type(values: np.ndarray) -> pa.DataType:
    return pa.string() if values.dtype.kind in "USO" else pa.from_numpy_dtype(values.dtype)


def _fixed_list(values: np.ndarray, size: int) -> pa.FixedSizeListArray:
    return pa.FixedSizeListArray.from_arrays(pa.array(np.asarray(values, np.float32).ravel()), size)


class DatasetWriter:
    """Writes chunks to steps.parquet and images/<camera>.parquet, row-aligned.

    A domain's own columns (``EpisodeChunk.columns``) take their types from the first chunk, so the
    steps file opens there."""

    def __init__(self, directory: Path, spec: DatasetSpec, frames: str, row_columns: tuple[str, ...] = ROW_COLUMNS):
        if frames not in FRAME_ENCODINGS:
            raise ValueError(f"frames={frames!r}: choose one of {FRAME_ENCODINGS}")
        (directory / "images").mkdir()
        self.directory, self.spec, self.frames, self.row_columns = directory, spec, frames, row_columns
        self.domain_columns = [c for c in row_columns if c not in ROW_COLUMNS]
        self.steps: pq.ParquetWriter | None = None
        if frames == "png":
            self.images = {c: pq.ParquetWriter(directory / "images" / f"{c}.parquet", PNG_IMAGES_SCHEMA)
                           for c in spec.cameras}
        else:
            self.images = {c: pq.ParquetWriter(directory / "images" / f"{c}.parquet", rgb_images_schema(*hw),
                                               compression="zstd", compression_level=1)
                           for c, hw in spec.cameras.items()}
        self.step_in_episode: dict[int, int] = {}
        self.rows = self.episodes = 0
        self.action_low, self.action_high = np.inf, -np.inf  # over the rows whose action was taken

    def _steps_schema(self, chunk: EpisodeChunk) -> pa.Schema:
        types = {"episode": pa.int32(), "step": pa.int32(), "observation": pa.list_(pa.float32(), self.spec.state_dim),
                 "action": pa.list_(pa.float32(), self.spec.action_dim), "reward": pa.float32(),
                 **{c: pa.bool_() for c in ("is_first", "is_last", "is_terminal", "final_step")},
                 **{c: _arrow_type(np.asarray(chunk.columns[c])) for c in self.domain_columns}}
        return pa.schema([(c, types[c]) for c in self.row_columns])

    def write(self, chunk: EpisodeChunk) -> None:
        n = len(chunk)
        missing = [c for c in self.domain_columns if c not in chunk.columns]
        if missing:
            raise ValueError(f"episode {chunk.episode}: the chunk has no column(s) {missing} of its domain's rows")
        if "final_step" not in self.row_columns and chunk.final_steps().any():
            raise ValueError(f"episode {chunk.episode}: a final step, but the domain's rows have no final_step column")
        if self.steps is None:
            self.steps = pq.ParquetWriter(self.directory / "steps.parquet", self._steps_schema(chunk))
        schema = self.steps.schema
        first = self.step_in_episode.get(chunk.episode, 0)
        step = np.arange(first, first + n, dtype=np.int32)
        self.step_in_episode[chunk.episode] = first + n
        episode = pa.array(np.full(n, chunk.episode, np.int32))
        is_last = np.asarray(chunk.is_last, bool)
        values = {"episode": episode, "step": pa.array(step),
                  "observation": _fixed_list(chunk.states, self.spec.state_dim),
                  "action": _fixed_list(chunk.actions, self.spec.action_dim),
                  "reward": pa.array(np.asarray(chunk.rewards, np.float32)), "is_first": pa.array(step == 0),
                  "is_last": pa.array(is_last), "is_terminal": pa.array(np.asarray(chunk.is_terminal, bool)),
                  "final_step": pa.array(chunk.final_steps()),
                  **{c: pa.array(np.asarray(chunk.columns[c]), schema.field(c).type) for c in self.domain_columns}}
        self.steps.write_table(pa.Table.from_arrays([values[c] for c in self.row_columns], schema=schema))
        taken = np.asarray(chunk.actions)[~is_last | chunk.final_steps()]
        if len(taken):
            self.action_low = min(self.action_low, float(taken.min()))
            self.action_high = max(self.action_high, float(taken.max()))
        for camera, writer in self.images.items():
            frames = np.ascontiguousarray(chunk.frames[camera], np.uint8)
            if self.frames == "png":
                column = pa.array([encode_png(f) for f in frames], pa.binary())
            else:
                column = pa.FixedSizeBinaryArray.from_buffers(writer.schema.field("rgb").type, n,
                                                              [None, pa.py_buffer(frames.tobytes())])
            writer.write_table(pa.Table.from_arrays([episode, pa.array(step), column], schema=writer.schema))
        self.rows += n
        self.episodes += int(is_last.sum())

    def close(self) -> None:
        for writer in [self.steps, *self.images.values()]:
            if writer is not None:
                writer.close()


def write_dataset(directory: str | Path, key: str, domain: Domain, frames: str, manifest: dict | None = None,
                  progress: Callable[[int], None] | None = None,
                  hold: Callable[[Path], ContextManager] | None = None) -> Path:
    """Write ``domain``'s episodes as the dataset ``directory`` (atomically) and return it.

    The manifest records ``key``, rows, episodes, the spec (action bounds from the data when the domain
    declares none, with ``action_bounds_from``), the sha256 and size of every file, and ``manifest``'s
    entries. ``progress(rows)`` after each chunk; ``hold(temp)`` is held while the temporary
    directory is filled (the importer's owner lock).
    """
    directory = Path(directory)
    with atomic_directory(directory) as temp, (hold(temp) if hold else contextlib.nullcontext()):
        writer = DatasetWriter(temp, domain.spec, frames, domain.row_columns)
        try:
            for chunk in domain.episodes():
                writer.write(chunk)
                if progress is not None:
                    progress(writer.rows)
        finally:
            writer.close()
        if writer.steps is None:
            raise ValueError(f"{domain.name}: no episodes to write")
        spec, bounds = domain.spec.to_dict(), {}
        if domain.spec.action_bounds is None:
            spec["action_bounds"] = list(action_bounds_from_data(writer.action_low, writer.action_high))
            bounds["action_bounds_from"] = (
                f"the data: actions lie in [{writer.action_low:.4g}, {writer.action_high:.4g}], "
                f"widened by {ACTION_BOUNDS_MARGIN:.0%} of that range")
        files = sorted(temp.rglob("*.parquet"))
        write_json(temp / MANIFEST, {
            **(manifest or {}), **bounds, "format_version": FORMAT_VERSION, "key": key, "rows": writer.rows,
            "episodes": writer.episodes, "spec": spec,
            "files": {str(p.relative_to(temp)): {"sha256": sha256_file(p), "bytes": p.stat().st_size} for p in files},
        })
    return directory


def collected_dataset_path(store: str | Path, key: str) -> Path:
    return Path(store) / "datasets" / key


def write_collected_dataset(store: str | Path, key: str, config: dict, domain: Domain) -> Path:
    """The dataset of a simulated domain's episodes under ``store``, keyed by its config (PNG frames; the
    manifest records ``config``). An existing complete copy is verified and reused: no episode is collected."""
    path = collected_dataset_path(store, key)
    if (path / MANIFEST).exists():
        verify_dataset(path)
        return path
    return write_dataset(path, key, domain, "png", {"config": config})
