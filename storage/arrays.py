"""Per-row matrices (features φ, a policy's actions) as Parquet files, written atomically."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from storage.files import atomic_file, sha256_file


def write_matrix(path: str | Path, matrix: np.ndarray, column: str, metadata: dict[str, str] | None = None) -> str:
    """Write [N, D] float32 as columns ``row`` and ``column`` (a fixed-size list); return the file's sha256."""
    matrix = np.ascontiguousarray(matrix, dtype=np.float32)
    if matrix.ndim != 2:
        raise ValueError(f"{column} must be [N, D], got shape {matrix.shape}")
    values = pa.FixedSizeListArray.from_arrays(pa.array(matrix.ravel()), matrix.shape[1])
    table = pa.table({"row": pa.array(np.arange(len(matrix), dtype=np.int64)), column: values})
    if metadata:
        table = table.replace_schema_metadata({k: str(v) for k, v in metadata.items()})
    with atomic_file(path) as handle:
        pq.write_table(table, handle)
    return sha256_file(path)


def read_matrix(path: str | Path, column: str) -> np.ndarray:
    """[N, D] float32 from a file written by ``write_matrix``."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist: rerun the step that writes it")
    values = pq.read_table(path, columns=[column]).column(column).combine_chunks()
    return values.flatten().to_numpy().reshape(len(values), values.type.list_size).astype(np.float32)
