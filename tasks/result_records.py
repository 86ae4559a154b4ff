"""Cache records that hold data, not code.

Prefect's default result serializer is cloudpickle, and a record names its own serializer (a
record could ask for pickle, or for a JSON decoder that imports any function by name), so a store
on a shared disk would be code that every cache hit runs. Here every task result is plain JSON,
and the store's result files are read through ``StoreResultFiles``, which hands Prefect only a
record whose serializer is exactly ``PlainJSON`` and whose result parses as JSON: anything else —
a crafted record, a truncated one, an old cloudpickle one — is a cache miss and the task reruns.
A pipeline record (tasks/records.py) is written as ``{"__record__": type name, "fields": ...}`` and read
back only as one of ``RECORD_TYPES``: a name that is not listed is a cache miss, not an import.
Records are written to a temporary name and renamed, so a kill leaves no half-written record.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal

import numpy as np
from prefect.filesystems import LocalFileSystem
from prefect.serializers import Serializer
from prefect.utilities.asyncutils import run_sync_in_worker_thread
from prefect._internal.compatibility.async_dispatch import async_dispatch

from storage.files import atomic_file
from tasks.records import RECORD_TYPES

SERIALIZER_TYPE = "pi2vec-json"
RECORD_TAG = "__record__"


class UntrustedRecordError(ValueError):
    """A file in the store's results that is not a plain-JSON record written by pi2vec."""


def _plain(value: Any) -> Any:
    """JSON for the few non-JSON types a task result may hold; anything else is a bug to surface."""
    if RECORD_TYPES.get(type(value).__name__) is type(value):
        return {RECORD_TAG: type(value).__name__, "fields": value.to_dict()}
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"a task result holds a {type(value).__name__}, which is not plain data; "
                    "return numbers, strings, lists, dicts and the records of tasks/records.py")


def _record(value: dict) -> Any:
    """A tagged JSON object back as its record type (only the listed types)."""
    if RECORD_TAG not in value:
        return value
    kind = RECORD_TYPES.get(value[RECORD_TAG])
    if kind is None or set(value) != {RECORD_TAG, "fields"} or not isinstance(value["fields"], dict):
        raise UntrustedRecordError(f"a result names record type {value[RECORD_TAG]!r}, which pi2vec does not write")
    return kind.from_dict(value["fields"])


class PlainJSON(Serializer):
    """Task results as JSON text: numbers, strings, lists, dicts (tuples come back as lists) and the
    pipeline's records."""

    type: Literal["pi2vec-json"] = SERIALIZER_TYPE

    def dumps(self, obj: Any) -> bytes:
        return json.dumps(obj, default=_plain, ensure_ascii=False).encode()

    def loads(self, blob: bytes) -> Any:
        return json.loads(blob, object_hook=_record)


def checked_record(content: bytes, label: str) -> bytes:
    """``content`` if it is a record of a PlainJSON result; raises UntrustedRecordError otherwise."""
    try:
        record = json.loads(content)
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise UntrustedRecordError(f"{label} is not JSON (truncated, or not written by pi2vec)") from None
    if not isinstance(record, dict) or set(record) != {"metadata", "result"}:
        raise UntrustedRecordError(f"{label} is not a result record")
    metadata, result = record["metadata"], record["result"]
    if not isinstance(metadata, dict) or metadata.get("serializer") != {"type": SERIALIZER_TYPE}:
        raise UntrustedRecordError(f"{label} names another serializer than {SERIALIZER_TYPE!r}")
    if not isinstance(result, str):
        raise UntrustedRecordError(f"{label} holds a result that is not JSON text")
    try:
        PlainJSON().loads(result.encode())
    except json.JSONDecodeError:
        raise UntrustedRecordError(f"{label} holds a result that is not JSON") from None
    except UntrustedRecordError as error:
        raise UntrustedRecordError(f"{label}: {error}") from None
    except (KeyError, TypeError, ValueError) as error:
        raise UntrustedRecordError(f"{label} holds a record that does not read back ({error})") from None
    return content


def _write_atomically(path: Path, content: bytes) -> str:
    if path.exists() and not path.is_file():
        raise ValueError(f"Path {path} already exists and is not a file.")
    with atomic_file(path) as out:
        out.write(content)
    return str(path)


class StoreResultFiles(LocalFileSystem):
    """The store's ``prefect-results/``: only plain-JSON records are read; writes are atomic."""

    _block_type_name = "pi2vec store results"

    def _read_checked(self, path: str) -> bytes:
        resolved = self._resolve_path(path)
        if not resolved.is_file():
            raise ValueError(f"Path {resolved} does not exist.")
        return checked_record(resolved.read_bytes(), f"cache record {resolved}")

    async def aread_path(self, path: str) -> bytes:
        return await run_sync_in_worker_thread(self._read_checked, path)

    @async_dispatch(aread_path)
    def read_path(self, path: str) -> bytes:
        return self._read_checked(path)

    async def awrite_path(self, path: str, content: bytes) -> str:
        return await run_sync_in_worker_thread(_write_atomically, self._resolve_path(path), content)

    @async_dispatch(awrite_path)
    def write_path(self, path: str, content: bytes) -> str:
        return _write_atomically(self._resolve_path(path), content)
