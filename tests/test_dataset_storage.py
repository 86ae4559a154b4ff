"""The offline dataset on disk: Parquet round trip, manifest integrity, atomic writes."""

import json
import os

import numpy as np
import pyarrow.parquet as pq
import pytest

from pi2vec_domains.metaworld.collection import DatasetConfig, MetaworldDataset, collect_demonstrations
from storage.dataset_writer import collected_dataset_path, write_collected_dataset
from storage.datasets import MANIFEST, DatasetIntegrityError, read_images, read_manifest, read_steps, verify_dataset

TINY = DatasetConfig(tasks=("drawer-open-v3",), episodes_per_task=2, horizon=6, cameras=("corner", "topview"), resolution=32)


class GivenEpisodes(MetaworldDataset):
    """TINY's domain with episodes collected beforehand (or any stream of them)."""

    def __init__(self, episodes):
        super().__init__(TINY)
        self.given = episodes

    def episodes(self):
        return iter(self.given)


def write_dataset(root, config, episodes=None):
    domain = MetaworldDataset(config) if episodes is None else GivenEpisodes(episodes)
    return write_collected_dataset(root, config.key, config.to_dict(), domain)


@pytest.fixture(scope="module")
def episodes():
    return list(collect_demonstrations(TINY))


@pytest.fixture()
def dataset(tmp_path, episodes):
    return write_dataset(tmp_path, TINY, episodes)


def test_same_seed_gives_identical_states_and_png_bytes(tmp_path, dataset):
    again = write_dataset(tmp_path / "again", TINY)
    assert read_manifest(again)["files"] == read_manifest(dataset)["files"]  # every sha256 equal


def test_parquet_round_trip_preserves_every_column(dataset, episodes):
    steps = read_steps(dataset)
    rows = sum(len(e) for e in episodes)
    assert set(steps) == {"task", "episode", "episode_seed", "step", "observation", "action", "reward",
                          "success", "is_first", "is_last", "is_terminal"}
    np.testing.assert_array_equal(steps["observation"], np.concatenate([e.states for e in episodes]))
    np.testing.assert_array_equal(steps["action"], np.concatenate([e.actions for e in episodes]))
    np.testing.assert_array_equal(steps["reward"], np.concatenate([e.rewards for e in episodes]))
    np.testing.assert_array_equal(steps["success"], np.concatenate([e.columns["success"] for e in episodes]))
    np.testing.assert_array_equal(steps["episode"], np.repeat([0, 1], [len(e) for e in episodes]))
    assert steps["is_first"].sum() == steps["is_last"].sum() == 2 and not steps["is_terminal"].any()
    assert list(steps["step"][:7]) == list(range(7)) and len(steps["task"]) == rows
    for camera in TINY.cameras:
        images = read_images(dataset, camera)
        np.testing.assert_array_equal(images, np.concatenate([e.frames[camera] for e in episodes]))
    np.testing.assert_array_equal(read_images(dataset, "corner", rows=np.array([3]))[0], episodes[0].frames["corner"][3])
    with pytest.raises(FileNotFoundError, match="no camera 'corner2'"):
        read_images(dataset, "corner2")


def test_parquet_files_open_without_project_code(dataset):
    table = pq.read_table(dataset / "steps.parquet").to_pandas()
    assert len(table) == 14 and table["observation"].iloc[0].shape == (39,)
    manifest = json.loads((dataset / MANIFEST).read_text())
    assert manifest["config"]["tasks"] == ["drawer-open-v3"] and manifest["rows"] == 14


def test_manifest_detects_a_changed_file(dataset):
    target = dataset / "images" / "corner.parquet"
    data = bytearray(target.read_bytes())
    data[len(data) // 2] ^= 0xFF
    target.write_bytes(bytes(data))
    with pytest.raises(DatasetIntegrityError, match=r"corner\.parquet no longer matches its manifest"):
        verify_dataset(dataset)


def test_manifest_detects_a_truncated_or_missing_file(dataset):
    steps = dataset / "steps.parquet"
    steps.write_bytes(steps.read_bytes()[:-10])
    with pytest.raises(DatasetIntegrityError, match=r"steps\.parquet has \d+ bytes, its manifest says"):
        verify_dataset(dataset)
    steps.unlink()
    with pytest.raises(DatasetIntegrityError, match="is missing"):
        verify_dataset(dataset)


def test_reuse_verifies_the_existing_dataset(tmp_path, dataset):
    steps = dataset / "steps.parquet"
    steps.write_bytes(steps.read_bytes()[:-1])
    with pytest.raises(DatasetIntegrityError):
        write_dataset(tmp_path, TINY)


def test_interrupted_collection_leaves_nothing_that_looks_complete(tmp_path, episodes):
    def failing():
        yield episodes[0]
        raise KeyboardInterrupt("killed mid-collection")

    with pytest.raises(KeyboardInterrupt):
        write_dataset(tmp_path, TINY, failing())
    assert not collected_dataset_path(tmp_path, TINY.key).exists()
    assert os.listdir(tmp_path / "datasets") == []  # the temporary directory is gone too
    with pytest.raises(DatasetIntegrityError, match="not a complete dataset"):
        read_manifest(tmp_path / "datasets")


def test_dataset_config_rejects_impossible_values():
    with pytest.raises(ValueError, match="episodes_per_task=-1"):
        DatasetConfig(episodes_per_task=-1)
    with pytest.raises(ValueError, match="horizon=0"):
        DatasetConfig(horizon=0)
    with pytest.raises(ValueError, match="unknown Metaworld task"):
        DatasetConfig(tasks=("nope-v3",))
    assert DatasetConfig().key == DatasetConfig().key != DatasetConfig(seed=1).key


def test_a_policy_can_collect_the_dataset(tmp_path):
    """dataset.behaviour = a checkpoint: the dataset's actions are that policy's (no noise here)."""
    from conftest import save_checkpoint
    from pi2vec_domains.registry import load_policy

    reference = save_checkpoint(tmp_path / "behaviour.pt", seed=3)
    config = DatasetConfig(("drawer-open-v3",), 1, 6, (), 16, 0.0, 0, behaviour=reference)
    (episode,) = collect_demonstrations(config)
    expected = load_policy(reference).act(episode.states[:-1])
    np.testing.assert_allclose(episode.actions[:-1], np.clip(expected, -1, 1), atol=1e-6)
    assert config.key != DatasetConfig(("drawer-open-v3",), 1, 6, (), 16, 0.0, 0).key


def test_a_missing_behaviour_policy_is_named(tmp_path):
    config = DatasetConfig(("drawer-open-v3",), 1, 6, (), 16, 0.0, 0, behaviour=str(tmp_path / "gone.pt"))
    with pytest.raises(ValueError, match=r"dataset.behaviour=.*gone.pt.*does not exist"):
        list(collect_demonstrations(config))


def test_the_dataset_writer_runs_no_simulator():
    """Storage writes any domain's episodes; the simulated domain is reached only by who collects them."""
    from tasks.code_digest import module_closure

    closure = module_closure({"storage.dataset_writer"})
    assert not {m for m in closure if m.startswith("pi2vec_domains.metaworld") or m == "pi2vec_domains.registry"}
