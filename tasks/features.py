"""Tasks of the φ stage: encode each view of the dataset, then sum views and reduce (PCA)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from prefect import task

from pi2vec_core.encoders import EncoderConfig, StateStatistics, build_encoder
from pi2vec_core.features import PCAConfig, fit_pca
from pi2vec_core.stopping import raise_if_stop_requested
from storage.arrays import read_matrix, write_matrix
from storage.datasets import iter_image_batches, read_manifest, read_steps
from storage.files import resolve_in_store, sha256_json, store_relative
from tasks.common import release_freed_memory
from tasks.progress import Progress
from tasks.records import DatasetRef, FeaturesRef

STATE_VIEW = "state"


def features_directory(store: str, dataset_key: str, encoder: dict) -> Path:
    return Path(store) / "features" / dataset_key / f"{encoder['name']}-{sha256_json(encoder)[:12]}"


@task(name="encode-view")
def encode_view(store: str, dataset: DatasetRef, encoder: dict, view: str) -> FeaturesRef:
    """φ of every dataset row seen from ``view`` (or of the observation, for ``state``)."""
    config = EncoderConfig(**encoder)
    dataset_path = dataset.directory(store)
    manifest = read_manifest(dataset_path)
    out = features_directory(store, manifest["key"], encoder) / f"{view}.parquet"
    if config.name == "state":
        observations = read_steps(dataset_path)["observation"]
        phi = build_encoder(config, StateStatistics.from_observations(observations)).encode(observations)
        fingerprint = f"state:{observations.shape[1]}"
    else:
        model = build_encoder(config)
        progress = Progress(f"encode-{config.name}-{view}", manifest["rows"], "images encoded")
        chunks, done = [], 0
        for images in iter_image_batches(dataset_path, view, config.batch_size):
            raise_if_stop_requested()  # Ctrl-C: stop between batches, not after the whole view
            chunks.append(model.encode(images))
            done += len(images)
            progress.update(done)
        phi = np.concatenate(chunks)
        fingerprint = model.fingerprint
        del model, chunks
        release_freed_memory()
    sha = write_matrix(out, phi, "phi", {"encoder": fingerprint, "view": view, "dataset": manifest["key"]})
    return FeaturesRef(store_relative(store, out), sha, int(phi.shape[1]), fingerprint)


@task(name="prepare-features")
def prepare_features(store: str, dataset_key: str, encoder: dict, views: list[FeaturesRef],
                     pca_components: int | None) -> FeaturesRef:
    """Sum the views' φ (π2vec §3.1), then project with one PCA fitted on this dataset."""
    phi = sum(read_matrix(resolve_in_store(store, v.path), "phi") for v in views)
    projection = None
    if pca_components is not None and pca_components < phi.shape[1]:
        projection = fit_pca(phi, PCAConfig(components=min(pca_components, len(phi))))
        phi = projection.transform(phi)
    suffix = f"pca{projection.components.shape[0]}" if projection is not None else "full"
    out = features_directory(store, dataset_key, encoder) / f"phi-{suffix}.parquet"
    sha = write_matrix(out, phi, "phi", {"views": ",".join(v.sha[:12] for v in views)})
    return FeaturesRef(store_relative(store, out), sha, int(phi.shape[1]))
