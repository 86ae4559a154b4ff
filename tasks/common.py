"""What every pipeline task shares: the content-addressed cache policy and persisted results.

A task's cache key = its inputs (content hashes and configs; not locations) + the code it runs: its own
definition, the helpers it calls and the project modules in its import closure
(tasks/code_digest.py). Results are persisted under ``<store>/prefect-results`` as plain JSON
(tasks/result_records.py: a store holds data, not code), so a cache hit survives across
processes and runs.
"""

from __future__ import annotations

import ctypes
import hashlib
import re
from pathlib import Path
from types import SimpleNamespace

from dataclasses import dataclass, field

from prefect import Task
from prefect.cache_policies import CacheKeyFnPolicy, CachePolicy, Inputs
from prefect.results import ResultRecord
from prefect.settings import PREFECT_API_URL
from prefect.utilities.callables import get_call_parameters

from tasks.code_digest import code_digest
from tasks.records import content_of
from tasks.result_records import PlainJSON, StoreResultFiles

RESULTS_DIR = "prefect-results"


def release_freed_memory() -> None:
    """Give the C heap's free pages back to the system (glibc's malloc_trim) after a task's heavy part.
    Each worker thread has its own malloc arena, which otherwise keeps the high-water mark of every
    policy, ψ or encoder it ran: 14 camera policies acted side by side peaked at 2.6 GiB without it."""
    try:
        ctypes.CDLL(None).malloc_trim(0)
    except (OSError, AttributeError):  # not glibc: nothing to trim
        pass


def task_code_key(context, parameters) -> str:
    """The digest of the code the running task depends on (not of the whole project)."""
    return code_digest(context.task.fn)


@dataclass
class ContentInputs(CachePolicy):
    """Prefect's Inputs policy, with each record input (tasks/records.py) hashed by its content key.
    Not a subclass of Inputs: a compound policy replaces its Inputs members with a plain one."""

    exclude: list[str] = field(default_factory=list)

    def compute_key(self, task_ctx, inputs, flow_parameters, **kwargs):
        return Inputs(exclude=self.exclude).compute_key(
            task_ctx, {k: content_of(v) for k, v in (inputs or {}).items()}, flow_parameters, **kwargs)


# Where things are is not what they are: records are hashed by their content keys, these inputs name
# locations (the store, a checkpoint file) whose content another input already hashes (policy_id), and
# results record store-relative paths, so a moved or copied store keeps every cache entry.
LOCATION_INPUTS = ["store", "reference"]
CONTENT_CACHE = ContentInputs(exclude=LOCATION_INPUTS) + CacheKeyFnPolicy(cache_key_fn=task_code_key)


_SAVED_RESULT_FILES: dict[tuple[str, str], StoreResultFiles] = {}


def store_result_files(store: str | Path) -> StoreResultFiles:
    """The store's result-files block, saved once per (store, Prefect server): Prefect takes only saved blocks."""
    basepath = str(Path(store).resolve() / RESULTS_DIR)
    key = (basepath, PREFECT_API_URL.value() or "")
    if key not in _SAVED_RESULT_FILES:
        block = StoreResultFiles(basepath=basepath)
        block.save(f"pi2vec-results-{hashlib.sha256(basepath.encode()).hexdigest()[:16]}", overwrite=True)
        _SAVED_RESULT_FILES[key] = block
    return _SAVED_RESULT_FILES[key]


def in_store(task: Task, store: str | Path) -> Task:
    """``task`` with results and cache records persisted under the store."""
    # The cache record lives beside the result (one file per cache key) in result_storage.
    return task.with_options(
        persist_result=True,
        result_storage=store_result_files(store),
        result_serializer=PlainJSON(),
        cache_policy=CONTENT_CACHE,
    )


MISS = object()


def stored_result(task: Task, store: str | Path, parameters: dict):
    """What a cache hit of ``task`` on ``parameters`` returns, read straight from the store's records;
    MISS where Prefect would run the task (no record, an unreadable or untrusted one, an expiry).

    The key is Prefect's own: the same cache policy, on the parameters as Prefect binds them. A task
    run costs 0.1-0.4 s of server round trips even when it is a cache hit; a lookup costs a file read,
    so an add that changes one branch does not pay for the others'."""
    stored = in_store(task, store)
    try:
        bound = get_call_parameters(task.fn, (), parameters)
        key = stored.cache_policy.compute_key(task_ctx=SimpleNamespace(task=stored), inputs=bound, flow_parameters={})
        if key is None:
            return MISS
        record = ResultRecord.deserialize(stored.result_storage.read_path(key))  # as Prefect's exists() reads it
        if record.metadata.expiration is not None:
            return MISS
        return record.result
    except Exception:  # Prefect treats any failed read as a miss, and so do we: the task run decides
        return MISS


def artifact_key(setting: str, suffix: str) -> str:
    """A Prefect artifact key (lowercase letters, digits, dashes) for one setting's artifact."""
    return re.sub(r"[^a-z0-9-]+", "-", f"pi2vec-{setting}".lower()) + f"-{suffix}"
