"""The checkpoint watcher: complete files only, once per content, across restarts."""

import os

import pytest

from deploy.watch import EVENT, CheckpointWatcher, checkpoint_event


def test_a_file_is_announced_once_after_it_stops_changing(tmp_path):
    watcher = CheckpointWatcher(tmp_path, tmp_path / "state.json")
    checkpoint = tmp_path / "a.pt"
    checkpoint.write_bytes(b"first half")
    assert watcher.scan() == []  # seen for the first time: maybe still being written
    with open(checkpoint, "ab") as handle:
        handle.write(b" and the rest")
    assert watcher.scan() == []  # changed since the last scan
    landed = watcher.scan()
    assert [item.path for item in landed] == [checkpoint]
    assert watcher.scan() == []  # never twice


def test_temporary_names_and_empty_files_are_ignored(tmp_path):
    watcher = CheckpointWatcher(tmp_path, tmp_path / "state.json")
    (tmp_path / ".hidden.pt").write_bytes(b"x")
    (tmp_path / "b.pt.part").write_bytes(b"x")
    (tmp_path / "empty.pt").write_bytes(b"")
    watcher.scan()
    assert watcher.scan() == []


def test_same_content_never_triggers_twice_even_renamed_or_after_restart(tmp_path):
    state = tmp_path / "state.json"
    watcher = CheckpointWatcher(tmp_path, state)
    (tmp_path / "c.pt").write_bytes(b"weights")
    watcher.scan()
    assert len(watcher.scan()) == 1
    os.rename(tmp_path / "c.pt", tmp_path / "c-copy.pt")
    restarted = CheckpointWatcher(tmp_path, state)
    restarted.scan()
    assert restarted.scan() == []
    (tmp_path / "c-copy.pt").write_bytes(b"new weights")  # new content at a known name
    restarted.scan()
    assert [item.path.name for item in restarted.scan()] == ["c-copy.pt"]


def test_event_carries_the_path_and_hash(tmp_path):
    watcher = CheckpointWatcher(tmp_path, tmp_path / "state.json")
    (tmp_path / "d.pt").write_bytes(b"w")
    watcher.scan()
    event, resource = checkpoint_event(watcher.scan()[0])
    assert event == EVENT and resource["pi2vec.checkpoint.path"] == str((tmp_path / "d.pt").resolve())
    assert resource["prefect.resource.id"].startswith("pi2vec.checkpoint.")


def test_missing_directory_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="watched directory .* does not exist"):
        CheckpointWatcher(tmp_path / "nope", tmp_path / "state.json")


def test_serve_with_a_missing_watched_directory_says_so_before_registering_anything(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from conftest import flat
    from pi2vec_cli.app import app

    monkeypatch.setenv("PREFECT_API_URL", "http://127.0.0.1:9/api")  # nothing listens: registering would exit 1
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(app, ["serve", "--store", "store", "--watch", "checkpoints"])
    assert result.exit_code == 2 and "watched directory checkpoints does not exist" in flat(result.output)
    both = CliRunner().invoke(app, ["serve", "--store", "store", "--watch", ".", "--process-per-run"])
    assert both.exit_code == 2 and "leave out --process-per-run" in flat(both.output)
