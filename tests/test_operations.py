"""Operations with the real parts: a Prefect server on loopback (the session's), served deployments, the
checkpoint watcher, a schedule, and a Dask LocalCluster. Each test stops what it started.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from prefect import flow
from prefect.client.orchestration import get_client
from prefect.client.schemas.filters import DeploymentFilter, DeploymentFilterName

from deploy.resident import create_landed_runs, run_due, watcher_for
from deploy.server import free_port, stop, wait_for
from flows.pipeline import pipeline
from conftest import finished_store, save_checkpoint
from storage.catalog import Catalog

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "tests" / "configs" / "tiny.toml"


@pytest.fixture(scope="module")
def server(prefect_api):
    """The session's server (conftest): its URL, and the environment of processes that use it."""
    return prefect_api.url, prefect_api.env()


def cli(env, *args, timeout=600):
    return subprocess.run([sys.executable, "-m", "pi2vec_cli", *args], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=timeout)


def flow_runs(deployment_name: str) -> list:
    with get_client(sync_client=True) as client:
        deployments = client.read_deployments(deployment_filter=DeploymentFilter(name=DeploymentFilterName(any_=[deployment_name])))
        if not deployments:
            return []
        return client.read_flow_runs(deployment_filter=DeploymentFilter(id={"any_": [deployments[0].id]}))


@flow(name="pi2vec-test-resident")
def resident_probe(marker: str, fail: bool = False) -> int:
    """Writes the pid of the process it runs in; raises when asked to."""
    Path(marker).write_text(str(os.getpid()))
    if fail:
        raise RuntimeError("asked to fail")
    return os.getpid()


def test_the_resident_evaluator_runs_due_flow_runs_in_its_own_process_and_survives_a_failure(server, tmp_path):
    deployment = resident_probe.to_deployment(name="probe", parameters={"marker": str(tmp_path / "none")})
    deployment_id = deployment.apply()
    flows = {deployment_id: resident_probe}
    with get_client(sync_client=True) as client:
        assert run_due(client, flows) == 0  # nothing scheduled yet
        good = client.create_flow_run_from_deployment(deployment_id, parameters={"marker": str(tmp_path / "good")})
        bad = client.create_flow_run_from_deployment(deployment_id,
                                                     parameters={"marker": str(tmp_path / "bad"), "fail": True})
        assert run_due(client, flows) == 2
        assert run_due(client, flows) == 0  # each run is claimed once
        assert client.read_flow_run(good.id).state.is_completed()
        assert client.read_flow_run(bad.id).state.is_failed()
    assert (tmp_path / "good").read_text() == (tmp_path / "bad").read_text() == str(os.getpid())


@flow(name="pi2vec-test-landed")
def landed_probe(checkpoint: str, marker: str) -> str:
    """Writes the checkpoint it was given and the pid of the process it runs in."""
    Path(marker).write_text(f"{checkpoint} {os.getpid()}")
    return checkpoint


def test_a_watching_evaluator_runs_each_landed_checkpoint_once_without_an_event(server, tmp_path):
    deployment_id = landed_probe.to_deployment(name="landed-probe",
                                               parameters={"checkpoint": "", "marker": str(tmp_path / "ran")}).apply()
    watched = tmp_path / "landing"
    watched.mkdir()
    watcher = watcher_for(watched, str(tmp_path / "store"))
    flows = {deployment_id: landed_probe}
    with get_client(sync_client=True) as client:
        assert create_landed_runs(client, watcher, deployment_id) == 0
        save_checkpoint(watched / "new.pt.part", seed=5)
        assert create_landed_runs(client, watcher, deployment_id) == 0  # a temporary name is not a landing
        os.rename(watched / "new.pt.part", watched / "new.pt")
        assert create_landed_runs(client, watcher, deployment_id) == 0  # seen once: maybe still being written
        assert create_landed_runs(client, watcher, deployment_id) == 1  # unchanged across two scans: landed
        assert run_due(client, flows) == 1
        assert create_landed_runs(client, watcher, deployment_id) == 0  # announced once
        shutil.copy(watched / "new.pt", watched / "same-bytes.pt")
        create_landed_runs(client, watcher, deployment_id)
        assert create_landed_runs(client, watcher, deployment_id) == 0  # the same content under another name
        runs = client.read_flow_runs(deployment_filter=DeploymentFilter(id={"any_": [deployment_id]}))
    assert [r.name for r in runs] == ["landed-new"] and runs[0].state.is_completed()
    assert (tmp_path / "ran").read_text() == f"{(watched / 'new.pt').resolve()} {os.getpid()}"


class ServerAwayOnce:
    """A client whose first flow-run creation fails, as when the server is restarting."""

    def __init__(self, client):
        self.client, self.failed = client, False

    def create_flow_run_from_deployment(self, *args, **kwargs):
        if not self.failed:
            self.failed = True
            raise ConnectionError("the server is away")
        return self.client.create_flow_run_from_deployment(*args, **kwargs)


def test_a_landing_whose_run_could_not_be_created_is_offered_again_and_not_lost_by_a_restart(server, tmp_path):
    deployment_id = landed_probe.to_deployment(name="landed-retry",
                                               parameters={"checkpoint": "", "marker": str(tmp_path / "ran")}).apply()
    watched, store = tmp_path / "landing", str(tmp_path / "store")
    watched.mkdir()
    save_checkpoint(watched / "first.pt", seed=6)
    watcher = watcher_for(watched, store)
    with get_client(sync_client=True) as client:
        away = ServerAwayOnce(client)
        watcher.scan(persist=False)
        assert create_landed_runs(away, watcher, deployment_id) == 0 and away.failed  # not created, kept serving
        assert not (tmp_path / "store" / "watch-state.json").exists()  # so a restart would offer it again
        assert watcher_for(watched, store).scan() == [] and len(watcher_for(watched, store).announced) == 0
        assert create_landed_runs(away, watcher, deployment_id) == 1  # offered again on the next scan
        # Offered twice (a retried POST; a restart after creating, before saving): still one run.
        restarted = watcher_for(watched, store)
        restarted.announced.clear()
        restarted.scan(persist=False)
        assert create_landed_runs(client, restarted, deployment_id) == 1
        runs = client.read_flow_runs(deployment_filter=DeploymentFilter(id={"any_": [deployment_id]}))
    assert len(runs) == 1
    assert json.loads((tmp_path / "store" / "watch-state.json").read_text())["announced"] == sorted(restarted.announced)


def test_server_serve_watch_trigger_and_schedule(server, tmp_path, finished_run):
    url, env = server
    store, watched = tmp_path / "store", tmp_path / "landing"
    watched.mkdir()
    shutil.copytree(finished_store(finished_run), store)  # a store that has run TINY (a moved store: all hits)

    serving = subprocess.Popen(
        [sys.executable, "-m", "pi2vec_cli", "serve", "--config", str(TINY), "--store", str(store),
         "--reports", str(tmp_path / "reports"), "--interval", "20"],
        cwd=ROOT, env=env, stdout=open(tmp_path / "serve.log", "wb"), stderr=subprocess.STDOUT, start_new_session=True,
    )
    try:
        wait_for(lambda: flow_runs("on-checkpoint") is not None and flow_runs("rerank"), 120, "the deployments")
        # A checkpoint written under a temporary name, then renamed: announced once, when complete.
        temporary = watched / "landed.pt.part"
        save_checkpoint(temporary, seed=3)
        os.rename(temporary, watched / "landed.pt")
        started = time.monotonic()
        watch = cli(env, "watch", str(watched), "--store", str(store), "--interval", "0.5", "--max-events", "1",
                    "--duration", "60")
        assert watch.returncode == 0 and "emitted 1 event" in watch.stdout, watch.stdout + watch.stderr[-2000:]

        def triggered_and_done():
            runs = flow_runs("on-checkpoint")
            if any(r.state and r.state.is_failed() for r in runs):
                raise AssertionError(f"triggered run failed; serve log:\n{(tmp_path / 'serve.log').read_text()[-4000:]}")
            return [r for r in runs if r.state and r.state.is_completed()]

        done = wait_for(triggered_and_done, 300, "the triggered flow run")
        latency = time.monotonic() - started
        assert len(done) == 1
        catalog = Catalog(store)
        (policy_id,), = catalog.query("select policy_id from policies where name = 'landed'")
        (psi_rows,), = catalog.query("select count(*) from psi where policy_id = ?", [policy_id])
        assert psi_rows == 4
        ranked = catalog.query("select run_id, predicted_value from predictions where policy_id = ? and not measured",
                               [policy_id])
        assert ranked, "the new checkpoint has no predicted rank"
        states = json.loads(catalog.query("select task_states from runs where run_id = ?", [ranked[-1][0]])[0][0])
        assert states["act"] == {"Completed": 1, "Cached": 5} and states["train-psi"] == {"Completed": 4, "Cached": 20}
        assert all(counts.get("Completed", 0) == 0 for task, counts in states.items()
                   if task in ("collect-dataset", "make-zoo", "measure-return", "encode-view", "prepare-features"))
        assert "in the resident process" in (tmp_path / "serve.log").read_text()  # no new interpreter per run
        print(f"trigger-to-ranking: {latency:.1f} s")

        # The 20-second schedule fires re-ranks on its own.
        wait_for(lambda: [r for r in flow_runs("rerank") if r.state and r.state.is_completed()], 180,
                 "a scheduled run")

        # SIGTERM to the evaluator alone (`kill`, systemd): it exits, idle or mid-run (then the run is
        # marked crashed, not left running), and Prefect's default handler is not swallowed by a run.
        os.kill(serving.pid, signal.SIGTERM)
        returncode = serving.wait(60)
        assert returncode in (-signal.SIGTERM, 130), (returncode, (tmp_path / "serve.log").read_text()[-3000:])
        left = [r.name for name in ("rerank", "on-checkpoint") for r in flow_runs(name) if r.state and r.state.is_running()]
        assert not left, f"flow runs left running after SIGTERM: {left}"
    finally:
        stop(serving)


def dask_cluster(env: dict, workers: int, log_directory: Path):
    """A Dask scheduler and ``workers`` workers as separate processes (`dask scheduler`, `dask worker`), as a
    team runs them; yields the scheduler's address and stops every process after."""
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    dask = str(Path(sys.executable).with_name("dask"))
    processes = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                                  cwd=ROOT, env=env, stdout=open(log_directory / "scheduler.log", "w"),
                                  stderr=subprocess.STDOUT)]
    processes += [subprocess.Popen([dask, "worker", address, "--nthreads", "1", "--no-dashboard", "--name", f"w{i}"],
                                   cwd=ROOT, env=env, stdout=open(log_directory / f"worker{i}.log", "w"),
                                   stderr=subprocess.STDOUT) for i in range(workers)]
    return address, processes


def test_a_dask_cluster_of_separate_processes_gives_the_same_psi_and_metrics_as_a_local_run(server, tmp_path,
                                                                                          finished_run):
    from distributed import Client

    url, env = server
    local = tmp_path / "local"  # the same config run by `pi2vec run` on this machine's cores (a copy: read-only use)
    shutil.copytree(finished_store(finished_run), local)
    address, processes = dask_cluster(env, 2, tmp_path)
    try:
        with Client(address, timeout=120) as client:
            client.wait_for_workers(2, timeout=120)
            assert len(client.scheduler_info()["workers"]) == 2
        dask = pipeline(config_path=str(TINY), store=str(tmp_path / "dask"), reports_root=str(tmp_path / "r2"),
                        dask_address=address)
    finally:
        for process in processes[::-1]:
            process.terminate()
        for process in processes:
            process.wait(timeout=60)
    assert dask["task_states"]["train-psi"] == {"Completed": 20}
    logs = [(tmp_path / f"worker{i}.log").read_text() for i in range(2)]
    assert all("Starting Worker" in log for log in logs)
    assert all("Task run 'train-psi" in log for log in logs)  # both workers trained ψ

    def vectors(store):  # keyed by name: torch.jit.save stamps each file with a fresh serialization id
        rows = Catalog(store).query(
            "select p.name, s.encoder, s.variant, s.vector from psi s join policies p using (policy_id) order by all")
        return {(p, e, v): np.array(vec) for p, e, v, vec in rows}

    def metrics(store):
        catalog = Catalog(store)
        return catalog.query("select representation, metric, mean, ci_low, ci_high, folds from metrics "
                             "where run_id = ? order by all", [catalog.latest_run()])

    a, b = vectors(local), vectors(tmp_path / "dask")
    assert a.keys() == b.keys() and len(a) == 20
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    assert metrics(local) == metrics(tmp_path / "dask") and len(metrics(local)) > 20
