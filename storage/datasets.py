"""The offline dataset on disk, for reading: Parquet steps, frames per view, a manifest of sha256s.

    datasets/<key>/
      steps.parquet            one row per state (the row layout of pi2vec_domains.protocol)
      images/<camera>.parquet  episode, step, png or rgb — row-aligned with steps.parquet
      manifest.json            key, spec, rows, and the sha256 and size of every file

``verify_dataset`` detects any change or truncation of a file since its manifest was written.
Reading imports no domain code, so the tasks that only read a dataset (φ, ψ, evaluation) keep
their cache keys when the Metaworld code changes; every dataset is written by ``storage.dataset_writer``.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image

from pi2vec_domains.protocol import STATE_INPUT, DatasetSpec, camera_of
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
    """steps.parquet as numpy arrays (observation [N, D], action [N, A], the rest [N])."""
    table = pq.read_table(Path(path) / "steps.parquet")
    out = {}
    for name in table.column_names:
        column = table.column(name).combine_chunks()
        if pa.types.is_fixed_size_list(column.type):
            out[name] = column.flatten().to_numpy().reshape(len(column), column.type.list_size)
        else:
            out[name] = column.to_numpy(zero_copy_only=False)
    return out


def _image_file(path: str | Path, camera: str) -> Path:
    file = Path(path) / "images" / f"{camera}.parquet"
    if not file.is_file():
        raise FileNotFoundError(f"{file} does not exist: the dataset has no camera {camera!r}")
    return file


def frame_column(schema: pa.Schema) -> tuple[str, tuple[int, int] | None]:
    """Which column holds the frames: ("rgb", (H, W)) for raw uint8 frames (fixed-size binary of
    H*W*3 bytes, zstd-compressed by Parquet; H and W in the schema metadata), or ("png", None)."""
    if "rgb" in schema.names:
        metadata = schema.metadata or {}
        try:
            shape = (int(metadata[b"height"]), int(metadata[b"width"]))
        except (KeyError, ValueError):
            raise DatasetIntegrityError("an images file with an 'rgb' column needs 'height' and 'width' in its "
                                        "Parquet schema metadata (docs/DATA.md)") from None
        kind = schema.field("rgb").type
        if not pa.types.is_fixed_size_binary(kind) or kind.byte_width != shape[0] * shape[1] * 3:
            raise DatasetIntegrityError(f"column 'rgb' is {kind}; with height {shape[0]} and width {shape[1]} it must "
                                        f"be fixed_size_binary[{shape[0] * shape[1] * 3}] (uint8 RGB, row-major)")
        return "rgb", shape
    if "png" in schema.names:
        return "png", None
    raise DatasetIntegrityError(f"an images file needs a 'png' or an 'rgb' column, it has {schema.names}")


def decode_frames(column: pa.Array, kind: str, shape: tuple[int, int] | None) -> np.ndarray:
    """uint8 [n, H, W, 3] from a chunk of the frame column."""
    if kind == "rgb":
        column = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
        data = np.frombuffer(column.buffers()[1], np.uint8)
        size = shape[0] * shape[1] * 3
        start = column.offset * size
        return data[start:start + len(column) * size].reshape(len(column), shape[0], shape[1], 3).copy()
    try:
        frames = [decode_png(v) for v in column.to_pylist()]
    except OSError as error:  # PIL's UnidentifiedImageError included
        raise DatasetIntegrityError(f"a frame is not a readable PNG ({error})") from None
    if len({f.shape for f in frames}) > 1:
        raise DatasetIntegrityError(f"frames of different sizes in one camera: {sorted({f.shape for f in frames})}")
    return np.stack(frames)


def read_images(path: str | Path, camera: str, rows: np.ndarray | None = None) -> np.ndarray:
    """Decoded images of one view, uint8 [N, H, W, 3] (``rows`` selects row indices)."""
    file = _image_file(path, camera)
    kind, shape = frame_column(pq.read_schema(file))
    column = pq.read_table(file, columns=[kind]).column(kind).combine_chunks()
    if rows is not None:
        column = column.take(pa.array(np.asarray(rows, dtype=np.int64)))
    return decode_frames(column, kind, shape)


def iter_image_batches(path: str | Path, camera: str, batch_size: int):
    """Yield decoded uint8 [b, H, W, 3] batches of one view, in row order (streamed: memory is one batch)."""
    file = _image_file(path, camera)
    parquet = pq.ParquetFile(file)
    kind, shape = frame_column(parquet.schema_arrow)
    pending: list[np.ndarray] = []
    count = 0
    for record_batch in parquet.iter_batches(batch_size=batch_size, columns=[kind]):
        pending.append(decode_frames(record_batch.column(0), kind, shape))
        count += len(pending[-1])
        while count >= batch_size:
            frames = np.concatenate(pending)
            yield frames[:batch_size]
            pending, count = [frames[batch_size:]], count - batch_size
    if count:
        yield np.concatenate(pending)


def dataset_spec(manifest: dict) -> DatasetSpec:
    """The dataset's sizes: the manifest's spec, or (collected before specs were recorded) Metaworld's."""
    if "spec" in manifest:
        return DatasetSpec.from_dict(manifest["spec"])
    config = manifest["config"]
    side = int(config["resolution"])
    return DatasetSpec(39, 4, {c: (side, side) for c in config["cameras"]}, (-1.0, 1.0), True)


def input_batches(path: str | Path, names, batch_size: int, rows: int | None = None):
    """Yield {input name: array} over consecutive rows (the first ``rows`` only, if given): the state
    float32 [b, D] and frames uint8 [b, H, W, 3] of each ``observation.images.<camera>`` in ``names``."""
    states = read_steps(path)["observation"]
    total = len(states) if rows is None else min(rows, len(states))
    cameras = {name: camera_of(name) for name in names if camera_of(name)}
    frames = {name: iter_image_batches(path, camera, batch_size) for name, camera in cameras.items()}
    for start in range(0, total, batch_size):
        batch = {STATE_INPUT: states[start:min(start + batch_size, total)]}
        for name, batches in frames.items():
            batch[name] = next(batches)[: len(batch[STATE_INPUT])]
        yield batch
