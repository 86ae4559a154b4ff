"""The offline dataset on disk, for reading: Parquet steps, PNG images per view, a manifest of sha256s.

    datasets/<key>/
      steps.parquet            one row per state (see pi2vec_core.collection)
      images/<camera>.parquet  episode, step, png — row-aligned with steps.parquet
      manifest.json            config, rows, and the sha256 and size of every file

``verify_dataset`` detects any change or truncation of a file since its manifest was written.
Reading imports no domain code, so the tasks that only read a dataset (φ, ψ, evaluation) keep
their cache keys when the Metaworld code changes; writing a collected dataset is in
``storage.collected_datasets``.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image

from storage.files import sha256_file

MANIFEST = "manifest.json"
FORMAT_VERSION = 1


class DatasetIntegrityError(ValueError):
    """A dataset file is missing, truncated or changed since its manifest was written."""


def decode_png(data: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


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
