"""What every pipeline task shares: the content-addressed cache policy and persisted results.

A task's cache key = its inputs (content hashes, configs, paths) + its own source + the
source of the project code it runs (pi2vec_core, storage). Results are persisted under
``<store>/prefect-results``, so a cache hit survives across processes and runs.
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

from prefect import Task
from prefect.cache_policies import INPUTS, TASK_SOURCE, CacheKeyFnPolicy

import pi2vec_core
import storage

RESULTS_DIR = "prefect-results"


@functools.cache
def project_code_digest() -> str:
    """sha256 over the source of pi2vec_core and storage (a code change invalidates the cache)."""
    digest = hashlib.sha256()
    for package in (pi2vec_core, storage):
        root = Path(package.__file__).parent
        for path in sorted(root.rglob("*.py")):
            digest.update(str(path.relative_to(root)).encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


CONTENT_CACHE = INPUTS + TASK_SOURCE + CacheKeyFnPolicy(cache_key_fn=lambda context, parameters: project_code_digest())


def in_store(task: Task, store: str | Path) -> Task:
    """``task`` with results and cache records persisted under the store."""
    # The cache record lives beside the result (one file per cache key) in result_storage.
    return task.with_options(
        persist_result=True,
        result_storage=Path(store).resolve() / RESULTS_DIR,
        cache_policy=CONTENT_CACHE,
    )
