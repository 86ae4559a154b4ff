"""Tasks that make the domain: the offline dataset (collected or imported), the policy zoo, ground-truth returns.

A dataset is passed on as a ``tasks.records.DatasetRef``: path, key, sha (of its manifest's file list),
rows, cameras (the views the image encoders see) and spec (``pi2vec_domains.protocol.DatasetSpec``).
"""

from __future__ import annotations

from prefect import task
from prefect.cache_policies import NO_CACHE

from pi2vec_domains.registry import DatasetConfig, collected_domain, is_expert_spec, simulator_for
from pi2vec_domains.registry import ZooConfig, make_zoo
from storage.dataset_writer import write_collected_dataset
from storage.datasets import dataset_spec, read_manifest, verify_dataset
from storage.import_names import imported_dataset_path, read_import_entry
from storage.files import sha256_json, store_relative
from storage.zoo import read_zoo, write_zoo, zoo_directory
from tasks.progress import Progress
from tasks.records import DatasetRef


@task(name="collect-dataset")
def collect_dataset(store: str, dataset: dict) -> DatasetRef:
    """Collect D from the simulated domain (or reuse a verified copy); returns its path, key and manifest hash."""
    config = DatasetConfig.from_dict(dataset)
    total = len(config.tasks) * config.episodes_per_task
    progress = Progress("collect-dataset", total, "episodes collected")
    path = write_collected_dataset(store, config.key, config.to_dict(), collected_domain(config, progress.update))
    return dataset_ref(path, list(config.cameras), store)


def dataset_ref(path, cameras: list[str], store: str | None = None, demonstrations=None) -> DatasetRef:
    """The dataset as a record; ``path`` relative to ``store`` when given (storage.files.resolve_in_store)."""
    manifest = read_manifest(path)
    lossy = {c: f["encoding"] for c, f in (manifest.get("frames") or {}).items() if f.get("lossy") and c in cameras}
    return DatasetRef(store_relative(store, path) if store else str(path), manifest["key"],
                      sha256_json(manifest["files"]), int(manifest["rows"]), tuple(cameras), dataset_spec(manifest),
                      lossy, None if demonstrations is None else tuple(demonstrations))


@task(name="open-imported-dataset", cache_policy=NO_CACHE)
def open_imported(store: str, name: str, cameras: list[str]) -> DatasetRef:
    """The dataset imported as ``name``, verified against its manifest; ``cameras`` (empty: all) checked."""
    path = imported_dataset_path(store, name)
    spec = dataset_spec(verify_dataset(path))
    unknown = sorted(set(cameras) - set(spec.cameras))
    if unknown:
        raise ValueError(f"dataset.cameras lists {unknown}, which dataset {name!r} does not have "
                         f"(it has {sorted(spec.cameras)})")
    marked = (read_import_entry(store, name) or {}).get("demonstrations")  # evaluation only: not in the content key
    return dataset_ref(path, list(cameras) or sorted(spec.cameras), store, marked or None)


@task(name="verify-dataset", cache_policy=NO_CACHE)
def verify(dataset_path: str) -> str:
    """Re-hash every dataset file against its manifest (a cached run must not read changed data)."""
    verify_dataset(dataset_path)
    return dataset_path


@task(name="make-zoo")
def build_zoo(store: str, zoo: dict) -> list[dict]:
    """Train and save the zoo of one task; returns its members (name, reference, metadata)."""
    config = ZooConfig.from_dict(zoo)
    directory = zoo_directory(store, config)
    if not (directory / "zoo.json").is_file():
        write_zoo(directory, make_zoo(config), zoo)
    return [{"name": m.name, "metadata": m.metadata,
             "reference": m.reference if is_expert_spec(m.reference) else store_relative(store, m.reference)}
            for m in read_zoo(directory)]


@task(name="measure-return")
def measure_return(reference: str, policy_id: str, env_task: str, episodes: int, seed: int, max_episode_steps: int) -> dict:
    """Ground truth from the domain's simulator: mean return, standard error, success rate and each
    return of seeded online episodes."""
    return simulator_for(env_task).measure(reference, episodes, seed, max_episode_steps)
