"""ψ training (and the GP answer's folds) in worker processes: the same result as in a thread, stopped within a
step, no orphan left."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from conftest import blas_threads
from pi2vec_core.stopping import StopRequested, request_stop, stop_on_interrupt
from pi2vec_core.study import StudyConfig, gp_answer_cross_validate
from pi2vec_core.successor import SFConfig, Transitions, train_successor_features
from pi2vec_core.uncertainty import Evidence
from tasks import training_processes
from tasks.training_processes import (
    configured_workers,
    map_in_workers,
    run_training,
    start_training_processes,
    training_process_ids,
    use_training_processes,
)


@pytest.fixture
def two_workers():
    use_training_processes(2)
    yield
    use_training_processes(0)


def small_problem(steps: int) -> tuple[Transitions, np.ndarray, SFConfig]:
    rng = np.random.default_rng(3)
    size, width = 200, 6
    transitions = Transitions(rng.normal(size=(size, width)).astype(np.float32),
                              rng.uniform(-1, 1, (size, 2)).astype(np.float32),
                              rng.normal(size=(size, width)).astype(np.float32),
                              rng.normal(size=(size, width)).astype(np.float32),
                              (rng.uniform(size=size) > 0.1).astype(np.float32))
    actions = rng.uniform(-1, 1, (1, size, 2)).astype(np.float32)
    config = SFConfig.fast(hidden_sizes=(32, 32), max_steps=steps, eval_every=50, early_stopping_patience=None)
    return transitions, actions, config


def wait_until(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def test_a_worker_process_trains_exactly_what_the_thread_trains(two_workers):
    transitions, actions, config = small_problem(steps=300)
    in_thread = train_successor_features(transitions, actions, config)
    in_worker = run_training(train_successor_features, transitions, actions, config)
    assert training_process_ids(), "the training ran in this process, not in a worker"
    assert in_worker.steps == in_thread.steps == 300
    assert in_worker.loss_history == in_thread.loss_history
    np.testing.assert_array_equal(in_worker.model.predict(transitions.inputs_t, actions),
                                  in_thread.model.predict(transitions.inputs_t, actions))


def test_without_workers_the_training_runs_in_the_calling_thread():
    use_training_processes(0)
    transitions, actions, config = small_problem(steps=50)
    assert run_training(train_successor_features, transitions, actions, config).steps == 50
    assert training_process_ids() == []


def test_the_gp_answers_folds_in_workers_give_the_same_row_as_in_this_thread(two_workers):
    rng = np.random.default_rng(5)
    actions, psi = rng.normal(size=(12, 4)), rng.normal(size=(12, 6))
    values = 3.0 * actions[:, 0] + psi[:, 1] + rng.normal(size=12)
    pool = {"π2vec a ⊕ Actions": np.hstack([psi, actions]), "π2vec a": psi}
    config = StudyConfig(folds=3, repeats=4, answer="best-joined", predictor="gp")
    evidence = Evidence(np.full(12, 2), values, 1.0)
    here = gp_answer_cross_validate(pool, evidence, config)
    there = gp_answer_cross_validate(pool, evidence, config, map_folds=map_in_workers)
    assert len(training_process_ids()) == 2, "the folds did not start the workers"
    assert there.chosen == here.chosen and len(there.chosen) == 12
    np.testing.assert_array_equal(there.predictions, here.predictions)
    assert {m: vars(s) for m, s in there.summary.items()} == {m: vars(s) for m, s in here.summary.items()}


def test_a_stop_request_ends_a_training_in_a_worker_and_kills_the_workers(two_workers):
    transitions, actions, config = small_problem(steps=10_000_000)
    start_training_processes()
    workers = wait_until(lambda: len(training_process_ids()) == 2 and training_process_ids(), 60, "two workers")
    outcome = {}

    def train():
        try:
            run_training(train_successor_features, transitions, actions, config)
        except StopRequested as error:
            outcome["stopped"] = error

    with stop_on_interrupt():
        thread = threading.Thread(target=train)
        thread.start()
        time.sleep(1.0)  # the training is under way in a worker
        request_stop()
        thread.join(timeout=10)
    assert not thread.is_alive() and "stopped" in outcome
    for pid in workers:
        wait_until(lambda pid=pid: not _alive(pid), 10, f"worker {pid} to die")


def test_a_worker_killed_mid_training_costs_a_retry_not_the_result(two_workers):
    transitions, actions, config = small_problem(steps=3000)
    reference = train_successor_features(transitions, actions, config)
    start_training_processes()
    wait_until(lambda: len(training_process_ids()) == 2, 60, "two workers")
    result = {}
    thread = threading.Thread(target=lambda: result.update(r=run_training(train_successor_features, transitions,
                                                                          actions, config)))
    thread.start()
    time.sleep(0.5)
    for pid in training_process_ids():
        os.kill(pid, signal.SIGKILL)  # as the OOM killer would
    thread.join(timeout=120)
    assert result["r"].loss_history == reference.loss_history


def kill_own_worker() -> None:
    os.kill(os.getpid(), signal.SIGKILL)


def test_a_training_that_kills_its_worker_twice_fails_alone(two_workers):
    transitions, actions, config = small_problem(steps=3000)
    reference = train_successor_features(transitions, actions, config)
    result = {}
    thread = threading.Thread(target=lambda: result.update(r=run_training(train_successor_features, transitions,
                                                                          actions, config)))
    thread.start()
    wait_until(training_process_ids, 60, "a worker")
    with pytest.raises(RuntimeError, match="died twice"):
        run_training(kill_own_worker)  # breaks the shared pool, then its own pool of one
    thread.join(timeout=120)
    assert result["r"].loss_history == reference.loss_history  # the innocent training, retried, is intact


CHILD = """
import sys, time
from tasks.training_processes import start_training_processes, training_process_ids, use_training_processes
use_training_processes(2)
start_training_processes()
while len(training_process_ids()) < 2:
    time.sleep(0.05)
from multiprocessing import forkserver, resource_tracker
helpers = [forkserver._forkserver._forkserver_pid, resource_tracker._resource_tracker._pid]
print(*training_process_ids(), *helpers, flush=True)
time.sleep(600)
"""


def test_nothing_outlives_a_process_killed_by_sigkill():
    child = subprocess.Popen([sys.executable, "-c", CHILD], stdout=subprocess.PIPE, text=True,
                             cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    try:
        started = [int(pid) for pid in child.stdout.readline().split()]  # 2 workers, the forkserver, the tracker
        assert len(started) == 4 and all(_alive(pid) for pid in started)
        child.kill()
        child.wait(timeout=10)
        for pid in started:
            wait_until(lambda pid=pid: not _alive(pid), 15, f"process {pid} of the killed process to end")
    finally:
        if child.poll() is None:
            child.kill()


def test_the_process_count_comes_from_the_environment_and_a_bad_value_is_named(monkeypatch):
    monkeypatch.setenv("PI2VEC_TRAINING_PROCESSES", "0")
    assert configured_workers() == 0
    monkeypatch.setenv("PI2VEC_TRAINING_PROCESSES", "3")
    assert configured_workers() == 3
    assert configured_workers("lstd") == 3  # the user's count wins for the closed form too
    monkeypatch.delenv("PI2VEC_TRAINING_PROCESSES")
    assert configured_workers() == (os.cpu_count() or 1)
    assert configured_workers("lstd") == 0  # the closed-form ψ trains in threads by default
    for bad in ("two", "-1"):
        monkeypatch.setenv("PI2VEC_TRAINING_PROCESSES", bad)
        with pytest.raises(ValueError, match="PI2VEC_TRAINING_PROCESSES"):
            configured_workers()
    assert training_processes._state["pool"] is None


def _alive(pid: int) -> bool:
    """True while ``pid`` runs (a zombie that only waits for its parent to reap it counts as dead)."""
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_a_training_stage_in_threads_runs_blas_at_one_thread_and_gives_it_back():
    from tasks.training_processes import one_blas_thread_while_training_in_threads

    before = blas_threads()
    use_training_processes(0)
    transitions, actions, config = small_problem(steps=20)
    run_training(train_successor_features, transitions, actions, config)  # torch has trained here first
    with one_blas_thread_while_training_in_threads():
        seen = []
        worker = threading.Thread(target=lambda: seen.append(blas_threads()))  # as the stage's task threads
        worker.start()
        worker.join(10)
        assert seen == [{1}]
    assert blas_threads() == before
    use_training_processes(2)  # workers (not started yet): their own limit, nothing changed here
    try:
        with one_blas_thread_while_training_in_threads():
            assert blas_threads() == before
    finally:
        use_training_processes(0)
