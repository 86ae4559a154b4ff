"""ψ and FQE trainings in worker processes, so that two trainings use two cores.

Trainings in threads share one GIL: six 1,000-step trainings at the quickstart's sizes, two at a
time, took 7.44 s in threads and 4.99 s in two processes (bench/psi_processes.py, docs/BENCHMARKS.md). The pool starts
once per process, from a forkserver (forking the multi-threaded flow process is unsafe) that has
imported the training code, and stays warm: the resident evaluator starts it before the first
landing. A worker runs the very function the thread would, with one torch thread, so Ψ is the
same bit for bit. Workers ignore Ctrl-C (the parent stops them) and exit when this process does
(even by kill -9). A worker that dies (an OOM kill) breaks the whole pool: each training on it is
retried once, alone in a pool of one, so a second death fails only the training that caused it.
Between trainings the same workers take other short, independent jobs (``map_in_workers``: the GP
answer's cross-validation folds).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import multiprocessing
import os
import select
import signal
import threading
import time
from concurrent.futures.process import BrokenProcessPool

import threadpoolctl

from pi2vec_core.stopping import StopRequested, raise_if_stop_requested

# pi2vec_core.study: the GP answer's folds (map_in_workers); torch.optim imports _dynamo on first use (≈ 2 s);
# forkserver_ready goes last: it freezes what the others made.
PRELOAD = ["pi2vec_core.representation", "pi2vec_core.study", "torch._dynamo", "tasks.forkserver_ready"]
_LOCK = threading.Lock()
_state = {"workers": 0, "pool": None}


def configured_workers(method: str = "td") -> int:
    """$PI2VEC_TRAINING_PROCESSES (0 trains in the calling thread); by default one per core for a network ψ
    (``method`` "td": its steps hold the GIL) and none for the closed-form one ("lstd": BLAS, which two
    threads run on two cores, and no forkserver and workers holding memory: bench/team_add.py)."""
    value = os.environ.get("PI2VEC_TRAINING_PROCESSES")
    try:
        default = (os.cpu_count() or 1) if method == "td" else 0
        count = int(value) if value not in (None, "") else default
    except ValueError:
        raise ValueError(f"PI2VEC_TRAINING_PROCESSES={value!r}: give a number of processes (0: train in "
                         "threads)") from None
    if count < 0:
        raise ValueError(f"PI2VEC_TRAINING_PROCESSES={value!r}: give 0 or more processes")
    return count


def use_training_processes(workers: int | None = None, method: str = "td") -> None:
    """Train in ``workers`` processes from now on (None: ``configured_workers(method)``; 0: in threads).
    Called by the flow that runs the trainings in threads; elsewhere (a Dask worker, a task called
    directly) trainings run in the calling thread."""
    workers = configured_workers(method) if workers is None else workers
    with _LOCK:
        if workers == _state["workers"]:
            return
        old, _state["pool"] = _state["pool"], None
        _state["workers"] = workers
    _discard(old)


def start_training_processes(wait: bool = True) -> None:
    """Start the workers and return once they are ready, so that the first training finds them so
    (``wait=False``: in the background; starting takes a few seconds, most of it the forkserver's imports)."""
    if not wait:
        threading.Thread(target=start_training_processes, name="start-training-processes", daemon=True).start()
        return
    pool = _pool()
    try:
        # Jobs that outlast a worker's start: a job that had already ended would let the next reuse its worker.
        warming = [pool.submit(time.sleep, 0.2) for _ in range(_state["workers"] if pool is not None else 0)]
        concurrent.futures.wait(warming)  # until every worker has forked from the forkserver and run one
    except (RuntimeError, BrokenProcessPool):  # discarded meanwhile (a stop, another count): nothing to warm
        pass


def run_training(fn, *args, **kwargs):
    """``fn(*args, **kwargs)`` in a worker process (in this thread when none are in use). Ctrl-C or
    SIGTERM in this process ends it within a fraction of a second: the workers are killed."""
    raise_if_stop_requested()
    pool = _pool()
    if pool is None:
        return fn(*args, **kwargs)
    try:
        return _result(pool, fn, args, kwargs)
    except _LostPool:
        raise_if_stop_requested()  # the pool was killed because the run is stopping
        _discard(pool)
    # A worker died (an OOM kill, or the pool was replaced): every training on that pool lost its
    # result. Retry alone, in a pool of one, so that a second death is this training's own.
    alone = _new_pool(1)
    try:
        return _result(alone, fn, args, kwargs)
    except _LostPool:
        raise_if_stop_requested()
        raise RuntimeError("a training's worker process died twice (killed for memory?): lower the dataset's "
                           "size or set PI2VEC_TRAINING_PROCESSES=0 to train in threads") from None
    finally:
        _discard(alone)


@contextlib.contextmanager
def one_blas_thread_while_training_in_threads():
    """BLAS at one thread while trainings run in this process's threads (no workers), as in a worker: two
    trainings with an OpenBLAS pool per core each oversubscribe the cores (six LSTD fits on 17k rows in two
    threads: 4.78 s, with one BLAS thread 2.93 s: bench/lstd_threads.py). Enter it in the thread that runs the training stage:
    OpenBLAS ignored a limit set from another thread once torch had trained in this process."""
    if _state["workers"]:
        yield
        return
    limits = threadpoolctl.threadpool_limits(1, user_api="blas")
    try:
        yield
    finally:
        limits.restore_original_limits()


def map_in_workers(fn, items) -> list:
    """``[fn(item) for item in items]``, the items spread over the workers: short independent jobs
    (the GP answer's folds, while the workers have no training). In this thread when no workers are
    in use, and again here if the pool dies under them (they are cheap)."""
    items = list(items)
    raise_if_stop_requested()
    pool = _pool()
    if pool is None or len(items) < 2:
        return [fn(item) for item in items]
    try:
        futures = [_submit(pool, fn, item) for item in items]
        return [_wait(pool, future) for future in futures]
    except _LostPool:
        raise_if_stop_requested()
        _discard(pool)
        return [fn(item) for item in items]


def training_process_ids() -> list[int]:
    """The live workers' process ids (none before the first training or ``start_training_processes``)."""
    processes = list((getattr(_state["pool"], "_processes", None) or {}).items())
    return sorted(pid for pid, process in processes if process.is_alive())


class _LostPool(Exception):
    """The pool died or was shut down under a training: its result is lost, not failed."""


def _result(pool, fn, args, kwargs):
    return _wait(pool, _submit(pool, fn, *args, **kwargs))  # a ψ model's tensors come back through /dev/shm (< 1 MB)


def _submit(pool, fn, *args, **kwargs):
    try:
        return pool.submit(fn, *args, **kwargs)
    except (RuntimeError, BrokenProcessPool):  # shut down by another thread meanwhile
        raise _LostPool from None


def _wait(pool, future):
    try:
        while True:
            try:
                return future.result(timeout=0.2)
            except concurrent.futures.TimeoutError:
                raise_if_stop_requested()
    except StopRequested:
        _discard(pool)
        raise
    except (BrokenProcessPool, concurrent.futures.CancelledError):
        raise _LostPool from None


def _new_pool(workers: int) -> concurrent.futures.ProcessPoolExecutor:
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(PRELOAD)
    return concurrent.futures.ProcessPoolExecutor(workers, mp_context=context, initializer=_worker_started,
                                                  initargs=(os.getpid(),))


def _pool() -> concurrent.futures.ProcessPoolExecutor | None:
    with _LOCK:
        if _state["workers"] and _state["pool"] is None:
            _state["pool"] = _new_pool(_state["workers"])
        return _state["pool"]


def _discard(pool) -> None:
    """Forget ``pool`` and kill its workers: shutdown() alone would wait for a running training."""
    if pool is None:
        return
    with _LOCK:
        if _state["pool"] is pool:
            _state["pool"] = None
    processes = getattr(pool, "_processes", None) or {}  # the dict itself: shutdown() waits for a starting worker
    pool.shutdown(wait=False, cancel_futures=True)
    for process in list(processes.values()):
        process.kill()


def _worker_started(parent: int) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a terminal's Ctrl-C reaches the whole group: the parent decides
    # One BLAS thread per worker, as torch has: with an OpenBLAS pool per core in each worker the GP
    # folds ran slower in two workers than in one thread (bench/gp_folds.py for the figure with one).
    threadpoolctl.threadpool_limits(1)
    threading.Thread(target=_exit_with, args=(parent,), name="exit-with-parent", daemon=True).start()


def _exit_with(parent: int) -> None:
    """End this worker, even mid-training, once ``parent`` (the process it trains for) is gone. Not
    PR_SET_PDEATHSIG: a worker's own parent is the forkserver, which stays up while its workers do."""
    try:
        select.select([os.pidfd_open(parent)], [], [])  # readable when ``parent`` exits
    except (AttributeError, OSError):  # no pidfd (not Linux ≥ 5.3): ask every half second
        while _process_exists(parent):
            time.sleep(0.5)
    os._exit(1)


def _process_exists(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, someone else's
        pass
    return True
