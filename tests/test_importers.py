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
import torch
from typer.testing import CliRunner

from conftest import flat, save_checkpoint
from dataset_files import encode_mp4, frame_pattern, lerobot_episode_arrays, write_lerobot_dataset, write_minari_dataset
from pi2vec_cli.app import app
from pi2vec_domains.imported import DatasetImportError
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
    np.testing.assert_array_equal(frames[:rows], first.observations["pixels"])  # exactly what minari decodes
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
    np.testing.assert_array_equal(steps["action"][20:40], actions)  # the last frame's action is kept: a final step
    np.testing.assert_array_equal(steps["reward"][20:40], rewards)  # and its next.reward
    last = np.flatnonzero(steps["is_last"])
    assert list(last) == [19, 39, 59] and steps["final_step"][last].all() and steps["final_step"].sum() == 3
    assert steps["is_terminal"][last].all() and steps["is_terminal"].sum() == 3  # next.done on the last frame
    frames = read_images(result["path"], "topview")
    expected = frame_pattern(1 * 100 + 5, 1, 32)
    assert np.abs(frames[25].astype(int) - expected).mean() < AV1_MEAN_ERROR
    again = import_dataset(tmp_path / "store", "lerobot", lerobot, "robot-again")
    assert again["cached"] and again["key"] == result["key"]


def test_writing_an_av1_fixture_leaves_pytest_scheduled_as_before(tmp_path):
    """SVT-AV1 run as root makes the encoding thread SCHED_FIFO 99, and every process started after it
    would inherit that (a busy `pi2vec run` at FIFO 99 starves both cores): the writer puts it back."""
    before = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    encode_mp4(tmp_path / "clip.mp4", [frame_pattern(step, 0, 32) for step in range(4)], 10, codec="libsvtav1")
    assert (tmp_path / "clip.mp4").stat().st_size > 0
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before


# Lossy codecs: libsvtav1 at lerobot's crf 30 on these 32x32 patterns gives a mean absolute error of
# 2.8-4.0 of 255 per camera (max about 43); frames one step apart differ by about 20 on average, so
# "mean error < 8 and closer to its own frame than to its neighbours" proves each frame is the right one.
AV1_MEAN_ERROR = 8.0


def assert_frames_match(imported: np.ndarray, written: np.ndarray, mean_error: float) -> None:
    errors = np.abs(imported.astype(int) - written.astype(int)).mean(axis=(1, 2, 3))
    assert errors.max() < mean_error, errors.max()
    for i in range(len(written)):  # aligned: no frame is closer to a neighbour than to its own
        for j in (i - 1, i + 1):
            if 0 <= j < len(written):
                assert errors[i] < np.abs(imported[i].astype(int) - written[j].astype(int)).mean()


def test_lerobot_recorded_the_default_way_keeps_frames_rewards_and_leaves_depth_out(tmp_path):
    """AV1 (libsvtav1, yuv420p, g=2), episodes appended into shared MP4s split by size (file-000,
    file-001...), data Parquet split by size, meta/episodes in two files, a HEVC gray12le depth feature."""
    path = write_lerobot_dataset(tmp_path / "logs", episodes=4, length=12, cameras=("corner", "topview"), size=32,
                                 depth=True, video_file_mb=0.006, data_file_mb=0.004, episodes_per_meta_file=2)
    videos = sorted(p.relative_to(path).as_posix() for p in (path / "videos").rglob("*.mp4"))
    assert "videos/observation.images.corner/chunk-000/file-001.mp4" in videos  # split by size
    assert len(list((path / "data").rglob("*.parquet"))) >= 2 and len(list((path / "meta").rglob("*.parquet"))) == 2
    result = runner.invoke(app, ["import", "lerobot", str(path), "--name", "robot", "--store", str(tmp_path / "store")])
    assert result.exit_code == 0, result.output
    output = flat(result.output)
    assert "feature observation.images.depth is a depth map (is_depth_map in meta/info.json): not imported" in output
    assert "camera corner: frames are lossy (av1 video, yuv420p)" in output
    dataset = imported_dataset_path(tmp_path / "store", "robot")
    manifest = verify_dataset(dataset)
    assert sorted(dataset_spec(manifest).cameras) == ["corner", "topview"]  # depth is no RGB camera
    assert manifest["frames"]["corner"] == {"encoding": "av1 video, yuv420p", "lossy": True}
    assert "observation.images.depth" in manifest["skipped_features"]
    status = flat(runner.invoke(app, ["status", "--store", str(tmp_path / "store")]).output)
    assert "left out: observation.images.depth" in status and "lossy frames: corner: av1" in status
    steps = read_steps(dataset)
    for camera_index, camera in enumerate(("corner", "topview")):
        written = np.stack([frame_pattern(e * 100 + t, camera_index, 32) for e in range(4) for t in range(12)])
        assert_frames_match(read_images(dataset, camera), written, AV1_MEAN_ERROR)
    for episode in range(4):
        states, actions, rewards = lerobot_episode_arrays(episode, 12, 4, 2)
        rows = slice(12 * episode, 12 * episode + 12)
        np.testing.assert_array_equal(steps["reward"][rows], rewards)  # exactly, the last frame's included
        np.testing.assert_array_equal(steps["action"][rows], actions)
        np.testing.assert_array_equal(steps["observation"][rows], states)


def test_a_sparse_success_reward_survives_the_import_and_reaches_fqe(tmp_path):
    """The success reward sits in the last frame's next.reward: it is kept, and FQE counts it without
    bootstrapping past the episode's end."""
    from pi2vec_core.representation import policy_fqe_value
    from pi2vec_core.successor import SFConfig

    path = write_lerobot_dataset(tmp_path / "logs", episodes=3, length=6, cameras=(), sparse_reward=True)
    steps = read_steps(import_dataset(tmp_path / "store", "lerobot", path, "sparse")["path"])
    assert steps["reward"].sum() == 3.0 and list(steps["reward"][steps["is_last"]]) == [1.0, 1.0, 1.0]
    config = SFConfig(head="mean", hidden_sizes=(32,), learning_rate=3e-3, batch_size=32, max_steps=400,
                      gamma=0.9, target_update_period=20, num_threads=1)
    first = np.flatnonzero(np.r_[True, steps["is_last"][:-1]])
    value = policy_fqe_value(steps["observation"], steps["action"], steps["reward"], steps["is_last"],
                             steps["action"], config, first, steps["is_terminal"], steps["final_step"])
    assert 0.3 < value < 1.0  # about 0.9**5 = 0.59 from each first state
    without = policy_fqe_value(steps["observation"], steps["action"], steps["reward"], steps["is_last"],
                               steps["action"], config, first, steps["is_terminal"])
    assert abs(without) < 0.05  # what the rows alone (no final step) give: the reward is never seen


def test_import_streams_in_chunks(lerobot, monkeypatch):
    monkeypatch.setattr(importers, "CHUNK_ROWS", 8)
    chunks = list(importers.read_lerobot(lerobot).episodes())
    assert max(len(c) for c in chunks) == 8 and sum(len(c) for c in chunks) == 60
    assert sum(bool(c.is_last[-1]) for c in chunks) == 3
    assert sum(int(c.final_steps().sum()) for c in chunks) == 3 and not any(c.final_steps()[:-1].any() for c in chunks)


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
    np.testing.assert_array_equal(read_steps(result["path"])["final_step"], read_steps(source)["final_step"])
    np.testing.assert_array_equal(read_images(result["path"], "corner"), read_images(source, "corner"))
    assert result["frames"]["corner"] == {"encoding": "raw uint8 RGB", "lossy": False}


def test_demonstrations_are_marked_by_a_column_or_the_cli_without_reimporting(lerobot, tmp_path):
    source = Path(import_dataset(tmp_path / "first", "lerobot", lerobot, "robot")["path"])
    layout = tmp_path / "team-layout"
    shutil.copytree(source, layout)
    (layout / "manifest.json").unlink()
    table = pq.read_table(layout / "steps.parquet")
    episode = table.column("episode").to_numpy()
    pq.write_table(table.append_column("is_demonstration", pa.array(episode != 1)), layout / "steps.parquet")
    store = tmp_path / "store"
    marked = import_dataset(store, "parquet", layout, "team")
    assert marked["demonstrations"] == [0, 2]
    key = marked["key"]
    result = runner.invoke(app, ["import", "parquet", str(layout), "--name", "team", "--store", str(store),
                                 "--demonstrations", "1-2"])
    assert result.exit_code == 0, result.output
    assert "demonstrations (the action-MSE baseline's reference): 2 episodes" in flat(result.output)
    again = import_dataset(store, "parquet", layout, "team")  # same data, no flag: the name keeps its mark
    assert again["cached"] and again["key"] == key and again["demonstrations"] == [1, 2]
    status = runner.invoke(app, ["status", "--store", str(store)])
    assert "demonstrations (action MSE): 2 episodes marked" in flat(status.output), status.output
    refused = runner.invoke(app, ["import", "parquet", str(layout), "--name", "team", "--store", str(store),
                                  "--demonstrations", "0,7"])
    assert refused.exit_code == 2 and "has no episode(s) [7]" in flat(refused.output)
    bad = runner.invoke(app, ["import", "parquet", str(layout), "--name", "team", "--store", str(store),
                              "--demonstrations", "0-x"])
    assert bad.exit_code == 2 and "'0-x' is not an episode id or a range" in flat(bad.output)
    assert import_dataset(store, "parquet", layout, "team")["demonstrations"] == [1, 2]  # refusals changed nothing
    mixed = np.where(np.arange(len(episode)) == 3, False, episode != 1)
    pq.write_table(table.append_column("is_demonstration", pa.array(mixed)), layout / "steps.parquet")
    with pytest.raises(DatasetImportError, match=r"is_demonstration differs within episode\(s\) \[0\]"):
        import_dataset(tmp_path / "other", "parquet", layout, "team")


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

    save_checkpoint(tmp_path / "a.pt", seed=0)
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


def test_minari_with_its_defaults_imports_jpeg_frames_and_says_they_are_lossy(tmp_path):
    """minari >= 0.5.3 JPEG-encodes image observations by default: the import holds exactly what minari
    decodes, close to what was rendered, every reward exact, and the manifest and report say "lossy"."""
    from minari import MinariDataset

    from storage.reports import frames_lines
    from tasks.data import dataset_ref

    written: dict = {}
    previous = os.environ.get("MINARI_DATASETS_PATH")
    try:
        source = write_minari_dataset(tmp_path / "minari", dataset_id="pi2vec/pendulum/jpeg-v0", episodes=2,
                                      steps=10, size=32, written=written)
    finally:
        os.environ.pop("MINARI_DATASETS_PATH", None) if previous is None else os.environ.update(
            MINARI_DATASETS_PATH=previous)
    assert json.loads((source / "data" / "metadata.json").read_text())["jpeg_encoding"] is True
    result = runner.invoke(app, ["import", "minari", str(source), "--name", "pendulum",
                                 "--store", str(tmp_path / "store")])
    assert result.exit_code == 0, result.output
    assert "camera pixels: frames are lossy (JPEG (minari jpeg_encoding))" in flat(result.output)
    status = runner.invoke(app, ["status", "--store", str(tmp_path / "store")])
    assert "imported dataset 'pendulum'" in status.output and "lossy frames: pixels: JPEG" in flat(status.output)
    assert "demonstrations (action MSE): none marked, every episode counts" in flat(status.output)
    path = imported_dataset_path(tmp_path / "store", "pendulum")
    manifest = verify_dataset(path)
    assert manifest["frames"] == {"pixels": {"encoding": "JPEG (minari jpeg_encoding)", "lossy": True}}
    frames, steps = read_images(path, "pixels"), read_steps(path)
    decoded = np.concatenate([e.observations["pixels"] for e in MinariDataset(source / "data").iterate_episodes()])
    np.testing.assert_array_equal(frames, decoded)  # what minari itself returns
    rendered = np.concatenate(written["pixels"])
    # JPEG at minari's quality: mean error about 1.4/255 (design notes), single pixels up to ~68
    assert np.abs(frames.astype(int) - rendered.astype(int)).mean() < 4.0
    rows = np.flatnonzero(~steps["is_last"])
    np.testing.assert_array_equal(steps["reward"][rows], np.concatenate(written["rewards"]))
    ref = dataset_ref(path, ["pixels"])
    assert ref.lossy_frames == {"pixels": "JPEG (minari jpeg_encoding)"}
    evaluation = {"lossy_frames": dict(ref.lossy_frames)}  # what the evaluate task passes to the report
    assert "Frames are lossy: pixels: JPEG (minari jpeg_encoding)" in "\n".join(frames_lines(evaluation))


class ConstantPolicy(torch.nn.Module):
    def __init__(self, value: float, action_dim: int):
        super().__init__()
        self.value, self.action_dim = value, action_dim

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return torch.full((state.shape[0], self.action_dim), self.value)


@pytest.mark.parametrize("kind", ["lerobot", "parquet"])
def test_actions_far_outside_the_data_fail_the_policy_for_every_format(tmp_path, lerobot, kind):
    """Formats without an action space get bounds from the data (+25% of its range): a policy that always
    outputs 5.0 on data in [-1, 1] fails in `act`, the task that reads the bounds from the manifest."""
    from pi2vec_domains.policies import PolicyLoadError
    from tasks.data import dataset_ref
    from tasks.policy import act
    from tasks.records import PolicyFile

    source = lerobot if kind == "lerobot" else _own_layout(tmp_path, lerobot)
    result = import_dataset(tmp_path / "store", kind, source, "robot")
    low, high = result["spec"]["action_bounds"]
    assert -1.6 < low < -1.0 and 1.0 < high < 1.6, (low, high)
    bad, fine = tmp_path / "five.pt", tmp_path / "half.pt"
    torch.jit.script(ConstantPolicy(5.0, 2)).save(str(bad))
    torch.jit.script(ConstantPolicy(0.5, 2)).save(str(fine))
    dataset = dataset_ref(result["path"], sorted(result["spec"]["cameras"]))

    def policy(path: Path, policy_id: str) -> PolicyFile:
        return PolicyFile(path.stem, str(path), "checkpoint", False, "robot", policy_id=policy_id)

    with pytest.raises(PolicyLoadError, match=r"returns actions in \[5, 5\], outside"):
        act.fn(str(tmp_path / "store"), policy(bad, "p-bad"), dataset)
    assert (tmp_path / "store" / act.fn(str(tmp_path / "store"), policy(fine, "p-fine"), dataset).path).is_file()


def _completed_run(store: Path, run_id: str, dataset_key: str, setting: str = "robot") -> None:
    from storage.catalog import Catalog

    catalog = Catalog(store)
    catalog.start_run(run_id, {}, setting)
    catalog.set_ranking_inputs(run_id, {"catalog_key": f"{dataset_key}-u0", "labels": [], "policy_ids": []})
    catalog.finish_run(run_id, "completed", str(store / "reports" / run_id))


def test_other_data_under_a_taken_name_is_refused_unless_replace_and_old_runs_stop_serving(tmp_path, lerobot):
    from storage.catalog import Catalog

    store = tmp_path / "store"
    first = import_dataset(store, "lerobot", lerobot, "robot")
    _completed_run(store, "run-old", first["key"])
    other = write_lerobot_dataset(tmp_path / "other", episodes=2, length=10, cameras=("corner",), size=16)
    before = store_files(store)
    refused = runner.invoke(app, ["import", "lerobot", str(other), "--name", "robot", "--store", str(store)])
    assert refused.exit_code == 2
    assert "dataset name 'robot' already holds other data" in flat(refused.output) and "--replace" in refused.output
    assert store_files(store) == before  # nothing imported, the name still points at the old data
    assert import_dataset(store, "lerobot", lerobot, "robot")["cached"]  # the same bytes again: fine
    replaced = runner.invoke(app, ["import", "lerobot", str(other), "--name", "robot", "--replace",
                                   "--store", str(store)])
    assert replaced.exit_code == 0, replaced.output
    text = flat(replaced.output)
    assert f"replaced: 'robot' pointed at {first['key']}" in text and "run-old (robot)" in text
    assert "the next `pi2vec run` or `add` ranks on the new data" in text
    assert imported_dataset_path(store, "robot").name != first["key"]
    catalog = Catalog(store)
    assert catalog.latest_run("robot") is None  # `rank`, `next`, `measure` no longer serve the old Ψ
    assert catalog.query("select status from runs where run_id = 'run-old'") == [("superseded",)]
    ranked = runner.invoke(app, ["rank", "--store", str(store), "--setting", "robot"])
    assert ranked.exit_code == 1 and "no completed run of setting 'robot'" in flat(ranked.output)


KILLED_IMPORT = """
import os, signal, sys
sys.path.insert(0, {tests!r})
from storage.importers import import_dataset
import_dataset({store!r}, "lerobot", {source!r}, "robot",
               progress=lambda rows, seconds: os.kill(os.getpid(), signal.SIGKILL))
"""


def test_a_killed_import_leaves_a_temp_dir_that_the_next_import_removes(tmp_path, lerobot):
    import subprocess
    import sys

    from storage.importers import OWNER_LOCK, _owned, remove_stale_import_dirs

    store = tmp_path / "store"
    script = KILLED_IMPORT.format(tests=str(Path(__file__).parent), store=str(store), source=str(lerobot))
    killed = subprocess.run([sys.executable, "-c", script], cwd=Path(__file__).parents[1], capture_output=True)
    assert killed.returncode == -9, killed.stderr.decode()[-2000:]
    left = list((store / "datasets").glob(".imported-*.tmp"))
    assert len(left) == 1 and (left[0] / OWNER_LOCK).is_file()  # kill -9: nothing cleaned up
    live = store / "datasets" / ".imported-0123456789abcdef.live.tmp"  # a concurrent import, still running
    live.mkdir()
    legacy = store / "datasets" / ".imported-fedcba9876543210.old.tmp"  # an older pi2vec's, no owner lock
    legacy.mkdir()
    with _owned(live):
        assert remove_stale_import_dirs(store) == [left[0]]  # the live one and the fresh legacy one stay
        assert live.is_dir() and legacy.is_dir()
        os.utime(legacy, (0, 0))  # untouched for longer than STALE_UNLOCKED_SECONDS
        result = runner.invoke(app, ["import", "lerobot", str(lerobot), "--name", "robot", "--store", str(store)])
        assert result.exit_code == 0, result.output
        assert f"removed {legacy} (left by an import that was killed)" in flat(result.output)
        assert live.is_dir()
    assert sorted(p.name for p in (store / "datasets").iterdir()) == [live.name, imported_dataset_path(store, "robot").name]
    assert not (imported_dataset_path(store, "robot") / OWNER_LOCK).exists()


def _steps_with(layout: Path, column: str, values) -> None:
    table = pq.read_table(layout / "steps.parquet")
    index = table.schema.get_field_index(column)
    pq.write_table(table.set_column(index, column, pa.array(values)), layout / "steps.parquet")


@pytest.mark.parametrize("fault, message", [
    ("string episode", r"steps.parquet: column 'episode' is string; it must be an integer"),
    ("string reward", r"steps.parquet: column 'reward' is string; it must be a number"),
    ("empty steps", r"steps.parquet is not a readable Parquet file .*empty \(0 bytes\)"),
    ("truncated steps", r"steps.parquet is not a readable Parquet file"),
    ("lerobot string reward", r"data/chunk-000/file-000.parquet: column 'next.reward' is string; expected a number"),
    ("lerobot truncated data", r"data/chunk-000/file-000.parquet is not a readable Parquet file"),
    ("lerobot string episode", r"data/chunk-000/file-000.parquet: column 'episode_index' is string; expected an int"),
])
def test_every_import_error_names_the_file_and_the_column(tmp_path, lerobot, fault, message):
    import re

    if fault.startswith("lerobot"):
        kind, source = "lerobot", tmp_path / "logs"
        shutil.copytree(lerobot, source)
        file = source / "data" / "chunk-000" / "file-000.parquet"
        if fault == "lerobot truncated data":
            file.write_bytes(file.read_bytes()[:-200])
        else:
            table = pq.read_table(file)
            column = "next.reward" if "reward" in fault else "episode_index"
            values = [str(v) for v in table.column(column).to_pylist()]
            pq.write_table(table.set_column(table.schema.get_field_index(column), column, pa.array(values)), file)
    else:
        kind, source = "parquet", _own_layout(tmp_path, lerobot)
        steps = source / "steps.parquet"
        if fault == "string episode":
            _steps_with(source, "episode", [f"ep{v}" for v in pq.read_table(steps).column("episode").to_pylist()])
        elif fault == "string reward":
            _steps_with(source, "reward", [str(v) for v in pq.read_table(steps).column("reward").to_pylist()])
        elif fault == "empty steps":
            steps.write_bytes(b"")
        else:
            steps.write_bytes(steps.read_bytes()[: steps.stat().st_size // 2])
    result = runner.invoke(app, ["import", kind, str(source), "--name", "bad", "--store", str(tmp_path / "store")])
    assert result.exit_code == 2 and re.search(message, flat(result.output)), flat(result.output)
    assert "Traceback" not in result.output
