"""Faults injected for real: killed runs, concurrent runs, corrupted data, bad inputs, odd stores.

Each test runs `pi2vec` in its own process and checks what the user sees and what the store holds
afterwards. A run that is killed or interrupted starts a temporary Prefect server, as a user's
`pi2vec run` does (in a PREFECT_HOME whose database exists, as after a user's first run), and the
test checks that the server dies with it; every other run points at the session's server, as a
team with `pi2vec server` running does (conftest.prefect_server).
"""

import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest
import torch

from conftest import finished_store, no_server_outlives, run_pipeline as run, start_pipeline as start
from storage.catalog import Catalog

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "tests" / "configs" / "tiny.toml"
ZOO = 5
BRANCHES = ZOO * 4  # 2 encoders × 2 variants


def kill_when(process: subprocess.Popen, condition, timeout: float = 300) -> None:
    """kill -9 the run's process group once ``condition()`` holds; its temporary server must die with it
    (the server runs in a session of its own, out of reach of the group kill)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise AssertionError("the run ended before the fault could be injected")
        if condition():
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(30)
            leftover = no_server_outlives(process.prefect_home)
            assert not leftover, f"the temporary server outlived the killed run: pids {leftover}"
            return
        time.sleep(0.2)
    os.killpg(process.pid, signal.SIGKILL)
    raise AssertionError("the condition for the kill never came")


def latest_states(store: Path) -> dict:
    rows = Catalog(store).query("select task_states from runs where status = 'completed' order by finished_at desc")
    return json.loads(rows[0][0])


def psi_rows(store: Path) -> tuple[int, int]:
    return Catalog(store).query(
        "select count(*), count(distinct (policy_id, encoder, variant, dataset_key)) from psi")[0]


def slow_config(tmp_path: Path, **replacements: str) -> Path:
    text = TINY.read_text()
    for old, new in replacements.items():
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / "config.toml"
    path.write_text(text)
    return path


def copy_of(finished_run, tmp_path: Path) -> Path:
    copy = tmp_path / "store"
    shutil.copytree(finished_store(finished_run), copy)
    return copy


def test_kill_during_training_loses_and_duplicates_nothing(tmp_path, prefect_server):
    config = slow_config(tmp_path, **{"max_steps = 40": "max_steps = 600", "hidden_sizes = [16]": "hidden_sizes = [64, 64]"})
    store = tmp_path / "store"
    process = start(store, config)
    kill_when(process, lambda: len(list((store / "sf").glob("*/*.pt"))) >= 3 if (store / "sf").is_dir() else False)
    finished_before = len(list((store / "sf").glob("*/*.pt")))
    code, log = run(store, config, server=prefect_server)  # the rerun: not about a temporary server
    assert code == 0, log[-3000:]
    states = latest_states(store)["train-psi"]
    assert states.get("Cached", 0) >= finished_before - 2 >= 1  # (a file or two may be mid-rename at the kill)
    assert states.get("Cached", 0) + states.get("Completed", 0) == BRANCHES
    assert psi_rows(store) == (BRANCHES, BRANCHES)
    statuses = dict(Catalog(store).query("select status, count(*) from runs group by status"))
    assert statuses == {"interrupted": 1, "completed": 1}


def test_kill_during_collection_leaves_no_dataset_that_looks_complete(tmp_path, prefect_server):
    config = slow_config(tmp_path, **{"episodes_per_task = 4": "episodes_per_task = 40"})
    store = tmp_path / "store"
    process = start(store, config)
    datasets = store / "datasets"
    kill_when(process, lambda: datasets.is_dir() and any(p.name.endswith(".tmp") for p in datasets.iterdir()))
    assert not any((p / "manifest.json").exists() for p in datasets.iterdir())  # nothing looks complete
    restored = slow_config(tmp_path, **{"episodes_per_task = 4": "episodes_per_task = 4"})
    code, log = run(store, restored, server=prefect_server)
    assert code == 0, log[-3000:]
    assert psi_rows(store) == (BRANCHES, BRANCHES)


def test_two_concurrent_runs_on_one_store(tmp_path, prefect_server):
    store = tmp_path / "shared store"
    first = start(store, log=tmp_path / "a.log", server=prefect_server)
    second = start(store, log=tmp_path / "b.log", server=prefect_server)
    assert first.wait(600) == 0, (tmp_path / "a.log").read_text()[-3000:]
    assert second.wait(600) == 0, (tmp_path / "b.log").read_text()[-3000:]
    assert psi_rows(store) == (BRANCHES, BRANCHES)
    rows = Catalog(store).query("select task_states from runs where status = 'completed'")
    trained = sum(json.loads(r[0])["train-psi"].get("Completed", 0) for r in rows)
    assert len(rows) == 2 and trained == BRANCHES  # every branch trained exactly once
    assert "waiting for another pi2vec run" in (tmp_path / "a.log").read_text() + (tmp_path / "b.log").read_text()


def test_same_config_gives_bit_identical_psi_in_fresh_processes(tmp_path, prefect_server, finished_run):
    first = finished_store(finished_run)
    code, log = run(tmp_path / "two", server=prefect_server)  # another process, store and path
    assert code == 0, log[-3000:]

    def vectors(store):  # keyed by name: torch.jit.save stamps each file with a fresh serialization id
        return {tuple(r[:3]): r[3] for r in Catalog(store).query(
            "select p.name, s.encoder, s.variant, s.vector from psi s join policies p using (policy_id) order by all")}

    one, two = vectors(first), vectors(tmp_path / "two")
    assert len(one) == BRANCHES and one == two


def test_bad_checkpoints_fail_alone_and_are_reported(tmp_path, prefect_server, finished_run):
    class Net(torch.nn.Module):
        def __init__(self, inputs=39, outputs=4, fill=None):
            super().__init__()
            self.layer = torch.nn.Linear(inputs, outputs)
            if fill is not None:
                torch.nn.init.constant_(self.layer.bias, fill)

        def forward(self, state: torch.Tensor) -> torch.Tensor:
            return self.layer(state) * 0.01 + self.layer.bias

    folder = tmp_path / "checkpoints"
    folder.mkdir()
    torch.jit.script(Net()).save(str(folder / "good.pt"))
    (folder / "not-torchscript.pt").write_bytes(b"pickle? no")
    (folder / "empty.pt").write_bytes(b"")
    (folder / "truncated.pt").write_bytes((folder / "good.pt").read_bytes()[:300])
    torch.jit.script(Net(outputs=6)).save(str(folder / "wrong-shape.pt"))
    torch.jit.script(Net(fill=float("nan"))).save(str(folder / "nan.pt"))
    torch.jit.script(Net(fill=float("inf"))).save(str(folder / "inf.pt"))
    torch.jit.script(Net(inputs=20)).save(str(folder / "other-observation.pt"))
    config = tmp_path / "config.toml"
    listed = ", ".join(f'"{p}"' for p in sorted(folder.iterdir()))
    config.write_text(f"checkpoints = [{listed}]\n" + TINY.read_text())  # top level: before any table
    store = copy_of(finished_run, tmp_path)  # the zoo's branches are cache hits; good.pt's trains beside the failures
    code, log = run(store, config, server=prefect_server)
    assert code == 0, log[-3000:]
    failed = dict(Catalog(store).query("select name, error from policies where status = 'failed'"))
    assert set(failed) == {"not-torchscript", "empty", "truncated", "wrong-shape", "nan", "inf", "other-observation"}
    assert "returns shape (8, 6)" in failed["wrong-shape"] and "NaN or infinite" in failed["inf"]
    assert "another observation size" in failed["other-observation"] and "empty (0 bytes)" in failed["empty"]
    report = next((tmp_path / "reports-store").glob("*/report.md")).read_text()
    assert all(name in report for name in failed)
    assert Catalog(store).query("select count(*) from predictions where not measured")[0][0] == 1  # good.pt ranked
    assert latest_states(store)["train-psi"] == {"Cached": BRANCHES, "Completed": 4}


def test_missing_encoder_weights_fail_that_encoder_only(tmp_path, prefect_server):
    config = tmp_path / "config.toml"
    config.write_text(TINY.read_text().replace(
        "[features]", f'[[encoders]]\nname = "clip"\nweights = "{tmp_path}/no/clip.pt"\n\n[features]'))
    store = tmp_path / "store"
    code, log = run(store, config, server=prefect_server)
    assert code == 0, log[-3000:]
    assert "no/clip.pt' does not exist" in " ".join(log.split())
    assert psi_rows(store) == (BRANCHES, BRANCHES)  # state and random went on
    report = next((tmp_path / "reports-store").glob("*/report.md")).read_text()
    assert "clip" in report and "does not exist" in report


def test_dataset_changed_on_disk_is_detected_and_costs_nothing_else(tmp_path, prefect_server, finished_run):
    store = copy_of(finished_run, tmp_path)
    before = psi_rows(store)
    assert before == (BRANCHES, BRANCHES)
    steps = next((store / "datasets").glob("*/steps.parquet"))
    data = bytearray(steps.read_bytes())
    data[len(data) // 2] ^= 0x01
    steps.write_bytes(bytes(data))
    code, log = run(store, server=prefect_server)
    assert code == 1
    assert "steps.parquet no longer matches its manifest" in log and "collect the dataset again" in log
    assert psi_rows(store) == before


def test_store_paths_read_only_missing_and_with_spaces(tmp_path, prefect_server, finished_run):
    store = finished_store(finished_run)  # its parents were missing and its name has a space
    assert psi_rows(store) == (BRANCHES, BRANCHES)
    readonly = tmp_path / "readonly"
    readonly.mkdir()
    mounted = subprocess.run(["mount", "--bind", "-o", "ro", str(readonly), str(readonly)], capture_output=True)
    target = readonly if mounted.returncode == 0 else Path("/proc/pi2vec-store")  # /proc: read-only for root too
    try:
        code, log = run(target, workdir=tmp_path, server=prefect_server)
    finally:
        if mounted.returncode == 0:
            subprocess.run(["umount", str(readonly)], check=True)
    message = " ".join(log.replace("│", " ").split())  # without rich's box and wrapping
    assert code == 2
    assert "is not writable" in message or "cannot be created" in message
    assert "pass --store DIR" in message


@pytest.mark.parametrize("stop", ["ctrl-c", "sigterm"])
def test_a_stop_during_training_ends_the_run_and_marks_it_interrupted(tmp_path, stop, request):
    """Ctrl-C (SIGINT to the terminal's process group; the run's own temporary server must stop too) and
    SIGTERM to the run's process, as a supervisor stops it (the run points at the session's server)."""
    long_training = {"max_steps = 40": "max_steps = 200000\nearly_stopping_patience = 100000",
                     "hidden_sizes = [16]": "hidden_sizes = [256, 256]"}  # minutes per branch, were it to finish
    config = slow_config(tmp_path, **long_training)
    store = tmp_path / "store"
    log = tmp_path / "run.log"
    server = request.getfixturevalue("prefect_server") if stop == "sigterm" else None
    process = start(store, config, log=log, server=server)
    deadline = time.monotonic() + 300
    while "for flow 'training'" not in log.read_text(errors="replace"):
        assert process.poll() is None and time.monotonic() < deadline, log.read_text()[-3000:]
        time.sleep(0.2)
    time.sleep(2)  # inside the ψ steps
    if stop == "ctrl-c":
        os.killpg(process.pid, signal.SIGINT)  # what a terminal's Ctrl-C sends: the whole process group
    else:
        os.kill(process.pid, signal.SIGTERM)
    try:
        process.wait(120)  # a hang guard, not a timing: the steps left would take minutes per branch
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
    output = log.read_text(errors="replace")
    expected = (130, "interrupted") if stop == "ctrl-c" else (143, "stopped by SIGTERM")
    assert process.returncode == expected[0] and f"{expected[1]}; the run is marked interrupted" in output, \
        output[-3000:]
    assert Catalog(store).query("select status from runs") == [("interrupted",)]
    if server is None:
        assert not no_server_outlives(process.prefect_home)  # stopped on the way out
