import atexit
import contextlib
import faulthandler
import functools
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import threading
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch


class FiniteMDP:
    """A small stochastic MDP with one-hot states/actions and closed-form successor features.

    ψ_π = (I − γ P_π)⁻¹ φ̄ with P_π[s] = P(·|s, π(s)) and φ̄ = P_π φ, computed from the
    empirical transition counts of the sampled dataset (the fixed point FQE converges to).
    """

    def __init__(self, seed=0, states=6, actions=2, features=3, policies=3, repeats=200, gamma=0.9):
        rng = np.random.default_rng(seed)
        self.S, self.A, self.gamma = states, actions, gamma
        transition = rng.dirichlet(np.full(states, 0.5), size=(states, actions))
        self.phi = rng.uniform(-1, 1, size=(states, features)).astype(np.float32)
        self.rewards = rng.uniform(0, 1, size=states).astype(np.float32)  # r(s') for scalar FQE
        self.policies = rng.integers(0, actions, size=(policies, states))
        self.s = np.repeat(np.arange(states), actions * repeats)
        self.a = np.tile(np.repeat(np.arange(actions), repeats), states)
        self.s_next = np.array([rng.choice(states, p=transition[s, a]) for s, a in zip(self.s, self.a)])
        counts = np.zeros((states, actions, states))
        np.add.at(counts, (self.s, self.a, self.s_next), 1)
        self.empirical = counts / counts.sum(-1, keepdims=True)
        self.eye_s = np.eye(states, dtype=np.float32)
        self.eye_a = np.eye(actions, dtype=np.float32)

    def closed_form(self, policy, per_state):
        p_pi = self.empirical[np.arange(self.S), policy]
        return np.linalg.solve(np.eye(self.S) - self.gamma * p_pi, p_pi @ per_state)

    def true_psi(self):
        return np.stack([self.closed_form(p, self.phi) for p in self.policies])

    def true_values(self):
        return np.stack([self.closed_form(p, self.rewards) for p in self.policies])

    def next_actions(self):
        return np.stack([self.eye_a[p[self.s_next]] for p in self.policies])

    def actions_on_states(self):
        return np.stack([self.eye_a[p] for p in self.policies])

    @property
    def scale(self):
        """Largest |ψ| any feature can reach: max |φ| / (1 − γ)."""
        return float(np.abs(self.phi).max() / (1 - self.gamma))


@pytest.fixture(scope="session")
def mdp():
    return FiniteMDP()


class Policy(torch.nn.Module):
    """A tiny valid TorchScript checkpoint: obs [B, 39] -> tanh(linear) [B, 4]."""

    def __init__(self, seed: int):
        super().__init__()
        torch.manual_seed(seed)
        self.layer = torch.nn.Linear(39, 4)

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.layer(state))


def save_checkpoint(path: Path, seed: int) -> str:
    torch.jit.script(Policy(seed)).save(str(path))
    return str(path)


def blas_threads() -> set[int]:
    """The thread counts of the BLAS libraries loaded in this process."""
    import threadpoolctl

    return {pool["num_threads"] for pool in threadpoolctl.threadpool_info() if pool["user_api"] == "blas"}


def flat(output: str) -> str:
    """CLI output without rich's box drawing and line wrapping."""
    return " ".join(output.replace("│", " ").split())


def live_processes():
    """(pid, environment entries, command line, parent pid) of every live process we may read."""
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            environ = (proc / "environ").read_bytes().split(b"\0")
            cmdline = (proc / "cmdline").read_bytes()
            parent = int((proc / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):  # gone meanwhile, or not ours to read
            continue
        yield int(proc.name), environ, cmdline, parent


@functools.cache
def migrated_prefect_database() -> Path:
    """A Prefect database already migrated (`prefect server database upgrade`), made once per session.
    A server started in a new, empty PREFECT_HOME spends about 13 s migrating its database; tests
    that start real servers in homes of their own copy this instead. The first run with an empty
    home (what a fresh clone's `make run` sees) is tested as it is, in tests/test_cache_keys.py."""
    home = Path(tempfile.mkdtemp(prefix="pi2vec-test-prefect-db-"))
    atexit.register(shutil.rmtree, home, True)
    env = {**os.environ, "PREFECT_HOME": str(home)}
    env.pop("PREFECT_API_URL", None)
    env.pop("PREFECT_SERVER_DATABASE_CONNECTION_URL", None)
    subprocess.run([sys.executable, "-m", "prefect", "server", "database", "upgrade", "-y"], env=env,
                   check=True, capture_output=True, timeout=300)
    return home / "prefect.db"


def with_migrated_database(prefect_home: Path) -> Path:
    """``prefect_home``, holding a copy of the migrated database unless it has one already."""
    prefect_home.mkdir(parents=True, exist_ok=True)
    if not (prefect_home / "prefect.db").exists():
        shutil.copyfile(migrated_prefect_database(), prefect_home / "prefect.db")
    return prefect_home


class SharedServer:
    """The session's one Prefect server: ``url`` for in-process flows, ``env`` for `pi2vec` processes
    pointed at it (PREFECT_API_URL set), ``home`` its PREFECT_HOME."""

    def __init__(self, url: str, home: Path):
        self.url, self.home = url, home

    def env(self) -> dict:
        return {**os.environ, "PREFECT_API_URL": self.url, "PREFECT_HOME": str(self.home),
                "PREFECT_SERVER_ANALYTICS_ENABLED": "false"}


_SHARED_HOMES: set[str] = set()  # PREFECT_HOMEs of session servers: exempt from the leftover-process check


@pytest.fixture(scope="session")
def prefect_server(tmp_path_factory):
    """One real Prefect server (`prefect server start` on a migrated database) for every test that runs
    flows against a server and is not about starting one: a team's `pi2vec server`. Started once
    instead of a harness per module and a temporary server per `pi2vec run` (about 15 s each)."""
    from prefect.events.worker import EventsWorker
    from prefect.logging.handlers import APILogWorker

    from deploy.server import api_url, free_port, start_server, stop

    home = with_migrated_database(tmp_path_factory.mktemp("shared-prefect-home"))
    _SHARED_HOMES.add(str(home))
    port = free_port()
    process = start_server(home, port=port, ui=False, die_with_parent=True)  # a killed pytest leaves no server
    try:
        yield SharedServer(api_url(port=port), home)
        # send queued logs and events while the server is up: at exit Prefect would wait for a gone server
        APILogWorker.drain_all(timeout=60)
        EventsWorker.drain_all(timeout=60)
    finally:
        stop(process)


TINY_CONFIG = Path(__file__).resolve().parent / "configs" / "tiny.toml"


def start_pipeline(store: Path, config: Path = TINY_CONFIG, log: Path | None = None, workdir: Path | None = None,
                   server: SharedServer | None = None) -> subprocess.Popen:
    """`pi2vec run` in its own process group; logs, reports and PREFECT_HOME go to ``workdir``.
    Without ``server`` the run starts a temporary Prefect server of its own."""
    workdir = workdir or store.parent
    home = workdir / f".prefect-{store.name}"
    env = {**os.environ, "PREFECT_HOME": str(home)}
    if server is None:
        with_migrated_database(home)  # a user's home after its first run
        env.pop("PREFECT_API_URL", None)
    else:
        env["PREFECT_API_URL"] = server.url
    out = open(log or workdir / f"{store.name}.log", "ab")
    process = subprocess.Popen(
        [sys.executable, "-m", "pi2vec_cli", "run", "--config", str(config), "--store", str(store),
         "--reports", str(workdir / f"reports-{store.name}")],
        cwd=TINY_CONFIG.parents[2], env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True,
        # as a terminal starts it: an earlier test can leave SIGINT ignored in pytest, and an ignored
        # signal is inherited across exec (pi2vec keeps an ignored SIGINT ignored, as it should)
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    process.prefect_home = env["PREFECT_HOME"]
    return process


def run_pipeline(store: Path, config: Path = TINY_CONFIG, workdir: Path | None = None, timeout: float = 600,
                 server: SharedServer | None = None) -> tuple[int, str]:
    """``start_pipeline``, waited for: (exit code, log)."""
    workdir = workdir or store.parent
    log = workdir / f"{store.name}-{time.monotonic_ns()}.log"
    process = start_pipeline(store, config, log=log, workdir=workdir, server=server)
    try:
        process.wait(timeout)
    except BaseException:  # hung, or the suite interrupted: the run must not go on eating the cores
        os.killpg(process.pid, signal.SIGKILL)
        process.wait(30)
        raise
    return process.returncode, log.read_text(errors="replace")


@pytest.fixture(scope="session")
def finished_run(tmp_path_factory, prefect_server) -> tuple[Path, int, str]:
    """One tiny `pi2vec run` in a fresh process against the session's server, into a store whose parent
    folders do not exist yet and whose path has a space: (store, exit code, log). Shared by the tests
    that only need a finished store (test_reliability, test_operations); they copy it before changing it."""
    workdir = tmp_path_factory.mktemp("finished-run")
    store = workdir / "new" / "nested store"
    code, log = run_pipeline(store, workdir=workdir, server=prefect_server)
    return store, code, log


def finished_store(finished_run) -> Path:
    store, code, log = finished_run
    assert code == 0, log[-3000:]
    return store


@pytest.fixture(scope="module")
def prefect_api(prefect_server):
    """In-process flows of a module run against the session's server."""
    from prefect.settings import PREFECT_API_URL, temporary_settings

    with temporary_settings(updates={PREFECT_API_URL: prefect_server.url}):
        yield prefect_server


def is_server_of(prefect_home: str | Path, environ: list[bytes], cmdline: bytes) -> bool:
    """Whether a process (its environment entries and command line) is a Prefect server of this home."""
    return f"PREFECT_HOME={prefect_home}".encode() in environ and b"server" in cmdline


def servers_of(prefect_home: str | Path) -> list[str]:
    """PIDs of live Prefect server processes started with this PREFECT_HOME."""
    return [str(pid) for pid, environ, cmdline, _ in live_processes() if is_server_of(prefect_home, environ, cmdline)]


def no_server_outlives(prefect_home: str | Path, timeout: float = 30.0) -> list[str]:
    """Wait until no server of ``prefect_home`` is alive (a dying one takes a moment); what is left."""
    import time

    deadline = time.monotonic() + timeout
    while (left := servers_of(prefect_home)) and time.monotonic() < deadline:
        time.sleep(0.5)
    return left


@pytest.fixture(autouse=True)
def signals_restored(request):
    """Every test leaves SIGINT / SIGTERM as it found them; one that does not is named in a warning.

    An ignored SIGINT survives exec, so a test that left it ignored once made a later test's
    `pi2vec run` child deaf to Ctrl-C."""
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    yield
    for sig, handler in before.items():
        if signal.getsignal(sig) is not handler:
            if handler is not None:  # None: set outside Python, cannot be put back from here
                signal.signal(sig, handler)
            warnings.warn(f"{request.node.nodeid} left {sig.name} changed; restored")


REAL_TIME_POLICIES = (os.SCHED_FIFO, os.SCHED_RR)


def real_time_threads() -> list[int]:
    """This process's threads that run under a real-time scheduling policy."""
    found = []
    for tid in map(int, os.listdir("/proc/self/task")):
        try:
            if os.sched_getscheduler(tid) in REAL_TIME_POLICIES:
                found.append(tid)
        except OSError:  # the thread ended meanwhile
            pass
    return found


@pytest.fixture(autouse=True)
def scheduling_restored(request):
    """No test leaves pytest under a real-time policy; one that does is named in a warning.

    A real-time policy is inherited by every process started later: a library that sets it (SVT-AV1
    does, run as root) once made every later `pi2vec run` SCHED_FIFO 99, and one busy run then
    starved both cores and every time limit of the suite."""
    yield
    changed = real_time_threads()
    for tid in changed:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
    if changed:
        warnings.warn(f"{request.node.nodeid} left {len(changed)} thread(s) of pytest real-time scheduled; restored")


EXIT_GRACE_SECONDS = 120
SESSION = str(os.getpid())  # set as PI2VEC_TEST_SESSION, inherited by every process the tests start


def pytest_configure(config):
    os.environ["PI2VEC_TEST_SESSION"] = SESSION
    # started in the background of a script (as CI may be), pytest inherits SIGINT ignored; make test's
    # time limit sends SIGINT so that pytest stops with the hung test's stack and the slowest tests
    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def started_by_this_session() -> set[int]:
    """Live processes whose environment carries this session's mark, less pytest itself, the Prefect
    servers pytest runs in-process for its own flows, the session's shared server and pytest's own
    training processes (tasks/training_processes.py: they live as long as the session)."""
    mark, me = f"PI2VEC_TEST_SESSION={SESSION}".encode(), os.getpid()
    processes = [(pid, environ, cmdline, parent) for pid, environ, cmdline, parent in live_processes()
                 if mark in environ]
    helpers = {pid for pid, _, cmdline, parent in processes if parent == me and b"multiprocessing." in cmdline}
    return {pid for pid, environ, cmdline, parent in processes
            if pid != me and not (parent == me and b"uvicorn" in cmdline)
            and pid not in helpers and parent not in helpers  # the forkserver, its workers, the resource tracker
            and not any(is_server_of(home, environ, cmdline) for home in _SHARED_HOMES)}


LEFTOVER_GRACE_SECONDS = 5.0


@pytest.fixture(autouse=True)
def no_process_outlives_its_test(request):
    """A process a test started and left running (a hung `pi2vec run`, an orphaned server) is killed
    here and named in a warning: left alone, one kept both cores busy for every later test."""
    before = started_by_this_session()
    yield
    left = started_by_this_session() - before
    deadline = time.monotonic() + LEFTOVER_GRACE_SECONDS
    while left and time.monotonic() < deadline:  # a run's forkserver ends a moment after the run does
        time.sleep(0.1)
        left &= started_by_this_session()
    named = {}
    for pid in left:
        try:
            named[pid] = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ")[:120].decode(errors="replace")
            os.kill(pid, signal.SIGKILL)
        except OSError:  # gone meanwhile
            continue
    if named:
        warnings.warn(f"{request.node.nodeid} left processes {named} running; killed")


def pytest_unconfigure(config):
    """If the interpreter then hangs on its way out (a thread that never ends, an atexit hook), print
    every thread's stack and leave with the session's status instead of hanging CI."""
    status = getattr(config, "_pi2vec_exit_status", 1)

    def leave():
        print(f"\npytest did not exit {EXIT_GRACE_SECONDS} s after the session; its threads:",
              file=sys.stderr, flush=True)
        faulthandler.dump_traceback(all_threads=True)
        os._exit(int(status))

    timer = threading.Timer(EXIT_GRACE_SECONDS, leave)
    timer.daemon = True
    timer.start()


def pytest_sessionfinish(session, exitstatus):
    session.config._pi2vec_exit_status = exitstatus
