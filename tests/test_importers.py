"""`pi2vec import` on real files: a Minari dataset written by minari's DataCollector, a LeRobot v3
layout written with pyarrow + PyAV, the project's own Parquet layout; bad imports leave the store as it was."""

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from conftest import flat
from dataset_files import frame_pattern, lerobot_episode_arrays, write_lerobot_dataset, write_minari_dataset
from pi2vec_cli.app import app
from pi2vec_core.domains.imported import DatasetImportError
from storage import importers
from storage.datasets import dataset_spec, read_images, read_steps, verify_dataset
from storage.import_names import imported_dataset_path
from storage.importers import import_dataset

runner = CliRunner()


def store_files(store: Path) -> list[str]:
    return sorted(str(p.relative_to(store)) for p in store.rglob("*")) if store.exists() else []


@pytest.fixture(scope="module")
def minari_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("minari")
    previous = os.environ.get("MINARI_DATASETS_PATH")
    path = write_minari_dataset(root, episodes=4, steps=25, size=32)
    yield path
    if previous is None:
        os.environ.pop("MINARI_DATASETS_PATH", None)
    else:
        os.environ["MINARI_DATASETS_PATH"] = previous


def test_minari_import_keeps_states_frames_and_terminal_flags(minari_dataset, tmp_path):
    from minari import MinariDataset

    result = runner.invoke(app, ["import", "minari", str(minari_dataset), "--name", "pendulum",
                                 "--store", str(tmp_path / "store")])
    assert result.exit_code == 0, result.output
    assert "cameras: pixels 32x32" in flat(result.output) and "state 4-d, action 1-d" in flat(result.output)
    path = imported_dataset_path(tmp_path / "store", "pendulum")
    manifest = verify_dataset(path)
    spec = dataset_spec(manifest)
    assert spec.action_bounds == (-3.0, 3.0) and spec.has_reward
    steps, frames = read_steps(path), read_images(path, "pixels")
    source = list(MinariDataset(minari_dataset / "data").iterate_episodes())
    assert manifest["episodes"] == len(source) == 4
    assert len(steps["observation"]) == sum(len(e.rewards) + 1 for e in source)  # T + 1 rows per episode
    first = source[0]
    rows = len(first.rewards) + 1
    np.testing.assert_allclose(steps["observation"][:rows], first.observations["state"], rtol=1e-6)
    np.testing.assert_array_equal(frames[:rows], first.observations["pixels"])  # stored losslessly
    np.testing.assert_allclose(steps["reward"][: rows - 1], first.rewards, rtol=1e-6)
    last_rows = np.flatnonzero(steps["is_last"])
    assert list(steps["is_terminal"][last_rows]) == [bool(e.terminations[-1]) for e in source]
    assert not steps["is_terminal"][~steps["is_last"]].any()


def test_minari_import_by_dataset_id(minari_dataset, tmp_path):
    result = import_dataset(tmp_path / "store", "minari", "pi2vec/pendulum/camera-v0", "by-id")
    assert result["episodes"] == 4 and not result["cached"]


@pytest.fixture(scope="module")
def lerobot(tmp_path_factory):
    return write_lerobot_dataset(tmp_path_factory.mktemp("lerobot") / "logs", episodes=3, length=20,
                                 cameras=("corner", "topview"), size=32, fps=10)


def test_lerobot_import_matches_the_source_and_a_reimport_is_a_cache_hit(lerobot, tmp_path):
    result = import_dataset(tmp_path / "store", "lerobot", lerobot, "robot")
    assert (result["rows"], result["episodes"], result["cached"]) == (60, 3, False)
    steps = read_steps(result["path"])
    states, actions, rewards = lerobot_episode_arrays(1, 20, 4, 2)
    np.testing.assert_allclose(steps["observation"][20:40], states)
    np.testing.assert_allclose(steps["action"][20:39], actions[:19])  # the last row holds s_T only
    np.testing.assert_allclose(steps["reward"][20:39], rewards[:19])
    assert steps["is_last"].sum() == 3 and not steps["is_terminal"].any()
    frames = read_images(result["path"], "topview")
    expected = frame_pattern(1 * 100 + 5, 1, 32)
    assert np.abs(frames[25].astype(int) - expected).mean() < 6  # H.264 at crf 18: close, not exact
    again = import_dataset(tmp_path / "store", "lerobot", lerobot, "robot-again")
    assert again["cached"] and again["key"] == result["key"]


def test_import_streams_in_chunks(lerobot, monkeypatch):
    monkeypatch.setattr(importers, "CHUNK_ROWS", 8)
    chunks = list(importers.read_lerobot(lerobot).episodes())
    assert max(len(c) for c in chunks) == 8 and sum(len(c) for c in chunks) == 60
    assert sum(bool(c.is_last[-1]) for c in chunks) == 3


def test_own_parquet_layout_round_trip_without_rewards(lerobot, tmp_path):
    source = Path(import_dataset(tmp_path / "first", "lerobot", lerobot, "robot")["path"])
    layout = tmp_path / "team-layout"
    shutil.copytree(source, layout)
    table = pq.read_table(layout / "steps.parquet").drop_columns(["reward"])
    pq.write_table(table, layout / "steps.parquet", row_group_size=7)  # row groups cut across episodes
    (layout / "manifest.json").unlink()
    result = import_dataset(tmp_path / "second", "parquet", layout, "team")
    assert result["rows"] == 60 and result["episodes"] == 3 and not result["spec"]["has_reward"]
    np.testing.assert_array_equal(read_steps(result["path"])["observation"], read_steps(source)["observation"])
    np.testing.assert_array_equal(read_images(result["path"], "corner"), read_images(source, "corner"))


def _bad_lerobot(root: Path, fault: str) -> Path:
    path = write_lerobot_dataset(root / "logs", episodes=2, length=12, cameras=("corner",), size=16)
    video = path / "videos" / "observation.images.corner" / "chunk-000" / "file-000.mp4"
    if fault == "missing camera":
        video.unlink()
    elif fault == "truncated video":
        data = video.read_bytes()
        video.write_bytes(data[: len(data) // 3])
    elif fault == "NaN":
        file = path / "data" / "chunk-000" / "file-000.parquet"
        table = pq.read_table(file)
        states = table.column("observation.state").to_pylist()
        states[15][2] = float("nan")
        table = table.set_column(table.schema.get_field_index("observation.state"), "observation.state",
                                 pa.array(states, pa.list_(pa.float32())))
        pq.write_table(table, file)
    elif fault == "episode boundaries":
        file = path / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
        table = pq.read_table(file)
        table = table.set_column(table.schema.get_field_index("length"), "length", pa.array([12, 11]))
        pq.write_table(table, file)
    return path


@pytest.mark.parametrize("fault, message", [
    ("missing camera", r"episode 0: video .*file-000.mp4 of camera 'observation.images.corner' is missing"),
    ("truncated video", r"camera 'corner' has \d+ frames for 12 rows|cannot be decoded"),
    ("NaN", r"episode 1: states holds NaN or inf"),
    ("episode boundaries", r"episode 1: .* holds 12 frames, meta/episodes says 11"),
])
def test_a_bad_import_names_the_fault_and_leaves_the_store_unchanged(tmp_path, fault, message):
    store = tmp_path / "store"
    good = write_lerobot_dataset(tmp_path / "good", episodes=2, length=12, cameras=("corner",), size=16)
    import_dataset(store, "lerobot", good, "good")
    before = store_files(store)
    bad = _bad_lerobot(tmp_path, fault)
    result = runner.invoke(app, ["import", "lerobot", str(bad), "--name", "bad", "--store", str(store)])
    assert result.exit_code == 2
    import re

    assert re.search(message, flat(result.output)), flat(result.output)
    assert store_files(store) == before  # no half-written dataset, no name entry
    with pytest.raises(FileNotFoundError, match="no dataset imported as 'bad'"):
        imported_dataset_path(store, "bad")


def test_bad_sources_and_names(tmp_path, lerobot):
    with pytest.raises(DatasetImportError, match="unknown importer 'hdf5'"):
        import_dataset(tmp_path, "hdf5", lerobot, "x")
    with pytest.raises(DatasetImportError, match="dataset name 'a b'"):
        import_dataset(tmp_path, "lerobot", lerobot, "a b")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        import_dataset(tmp_path, "lerobot", tmp_path / "nowhere", "x")
    info = json.loads((lerobot / "meta" / "info.json").read_text())
    old = tmp_path / "old"
    (old / "meta").mkdir(parents=True)
    (old / "meta" / "info.json").write_text(json.dumps({**info, "codebase_version": "v2.1"}))
    with pytest.raises(DatasetImportError, match="only the v3 layout"):
        import_dataset(tmp_path, "lerobot", old, "x")
    with pytest.raises(DatasetImportError, match="has no steps.parquet"):
        import_dataset(tmp_path, "parquet", old, "x")


def test_a_dropped_video_frame_is_caught_where_it_happens(tmp_path):
    path = write_lerobot_dataset(tmp_path / "logs", episodes=3, length=10, cameras=("corner",), size=16, drop_frame=4)
    with pytest.raises(DatasetImportError, match=r"episode 0: camera 'observation.images.corner' frame 4 is at "
                                                 r"0.500 s, expected 0.400 s"):
        import_dataset(tmp_path / "store", "lerobot", path, "x")


def _own_layout(tmp_path, lerobot) -> Path:
    source = Path(import_dataset(tmp_path / "first", "lerobot", lerobot, "robot")["path"])
    layout = tmp_path / "layout"
    shutil.copytree(source, layout)
    (layout / "manifest.json").unlink()
    return layout


def test_own_layout_rejects_reused_episode_ids_and_a_bad_rgb_column(tmp_path, lerobot):
    layout = _own_layout(tmp_path, lerobot)
    table = pq.read_table(layout / "steps.parquet")
    episodes = table.column("episode").to_numpy().copy()
    episodes[episodes == 2] = 0  # a counter that reset
    pq.write_table(table.set_column(0, "episode", pa.array(episodes)), layout / "steps.parquet")
    with pytest.raises(DatasetImportError, match="episode 0: appears again after its last row"):
        import_dataset(tmp_path / "store", "parquet", layout, "x")
    layout = _own_layout(tmp_path / "again", lerobot)
    frames = pq.read_table(layout / "images" / "corner.parquet")
    schema = frames.schema.with_metadata({"height": "32", "width": "16"})  # says 32x16, holds 32x32
    pq.write_table(pa.Table.from_arrays(frames.columns, schema=schema), layout / "images" / "corner.parquet")
    with pytest.raises(DatasetImportError, match=r"must be fixed_size_binary\[1536\]"):
        import_dataset(tmp_path / "store", "parquet", layout, "x")


def test_a_damaged_copy_in_the_store_is_imported_again(tmp_path, lerobot):
    first = import_dataset(tmp_path / "store", "lerobot", lerobot, "robot")
    steps = Path(first["path"]) / "steps.parquet"
    steps.write_bytes(steps.read_bytes()[:-10])
    again = import_dataset(tmp_path / "store", "lerobot", lerobot, "robot")
    assert not again["cached"] and verify_dataset(again["path"])["rows"] == 60


def test_returns_csv_is_checked_whole(tmp_path):
    from storage.returns_csv import ReturnsFileError, read_returns_csv

    (tmp_path / "a.pt").write_bytes(b"x")
    good = tmp_path / "good.csv"
    good.write_text("\ufeffcheckpoint,return\na.pt,1.5\na.pt,2.5\n", encoding="utf-8")  # a spreadsheet's BOM
    assert read_returns_csv(good) == {(tmp_path / "a.pt").resolve(): [1.5, 2.5]}
    for text, message in (("path,value\na.pt,1\n", r"no column\(s\) \['checkpoint', 'return'\]"),
                          ("checkpoint,return\n", "holds no rows"),
                          ("checkpoint,return\na.pt,inf\n", "line 2: field 'return' is 'inf'"),
                          ("checkpoint,return\n,3\n", "line 2: field 'checkpoint' is empty"),
                          ("checkpoint,return\nb.pt,3\n", r"line 2: checkpoint 'b.pt' does not exist")):
        bad = tmp_path / "bad.csv"
        bad.write_text(text)
        with pytest.raises(ReturnsFileError, match=message):
            read_returns_csv(bad)
