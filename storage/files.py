"""Content hashes and atomic writes: a killed run never leaves a file that looks complete."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

CHUNK = 1 << 20


def sha256_file(path: str | Path) -> str:
    """sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while chunk := handle.read(CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def sha256_json(value) -> str:
    """sha256 of the canonical JSON of ``value`` (sorted keys)."""
    return hashlib.sha256(json.dumps(value, sort_keys=True, default=str).encode()).hexdigest()


def _fsync_directory(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_file(path: str | Path, mode: str = "wb") -> Iterator:
    """Write to a temporary file beside ``path``; rename it into place only on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, temp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temp, path)
        _fsync_directory(path.parent)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temp)
        raise


@contextlib.contextmanager
def atomic_directory(path: str | Path) -> Iterator[Path]:
    """Fill a temporary directory beside ``path``; rename it to ``path`` only on success.

    If ``path`` appeared meanwhile (a concurrent writer finished first), ours is discarded.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        yield temp
        try:
            os.rename(temp, path)
        except OSError:
            if not path.exists():
                raise
            shutil.rmtree(temp)
        _fsync_directory(path.parent)
    except BaseException:
        shutil.rmtree(temp, ignore_errors=True)
        raise


def write_json(path: str | Path, value) -> None:
    with atomic_file(path, "w") as handle:
        json.dump(value, handle, indent=2, sort_keys=True, default=str)


class StoreError(ValueError):
    """The store directory cannot be used; the message says which and how to fix it."""


def ensure_store(store: str | Path) -> Path:
    """Create the store if missing and prove it writable with a probe file."""
    store = Path(store)
    try:
        store.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise StoreError(f"store {str(store)!r} cannot be created ({error.strerror}): pass --store DIR "
                         "(or set PI2VEC_STORE) to a writable directory") from None
    try:
        fd, probe = tempfile.mkstemp(prefix=".write-probe.", dir=store)
        os.close(fd)
        os.unlink(probe)
    except OSError as error:
        raise StoreError(f"store {str(store)!r} is not writable ({error.strerror}): fix its permissions or pass "
                         "--store DIR (or set PI2VEC_STORE) to a writable directory") from None
    return store


@contextlib.contextmanager
def store_lock(store: str | Path, on_wait=None) -> Iterator[None]:
    """Hold ``<store>/.pi2vec.lock`` exclusively for a run; a second run waits for the first.

    The kernel drops the lock when its process dies (kill -9 included), so it never goes stale.
    """
    import fcntl

    path = Path(store) / ".pi2vec.lock"
    with open(path, "a+") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip() or "unknown"
            if on_wait is not None:
                on_wait(holder)
            fcntl.flock(handle, fcntl.LOCK_EX)
        handle.seek(0)
        handle.truncate()
        handle.write(f"pid {os.getpid()}\n")
        handle.flush()
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def store_relative(store: str | Path, path: str | Path) -> str:
    """``path`` relative to the store when it lies inside it (what task results record: a moved or copied
    store keeps its cache), else ``path`` unchanged."""
    resolved, root = Path(path).resolve(), Path(store).resolve()
    return resolved.relative_to(root).as_posix() if resolved.is_relative_to(root) else str(path)


def resolve_in_store(store: str | Path, path: str | Path) -> Path:
    """A path recorded by ``store_relative``, resolved against the store it now lives in."""
    path = Path(path)
    return path if path.is_absolute() else Path(store) / path
