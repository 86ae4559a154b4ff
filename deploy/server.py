"""A local Prefect server on loopback: the dashboard (`pi2vec server`), and the temporary
server a run starts for itself when no PREFECT_API_URL is configured (`prefect_api`)."""

from __future__ import annotations

import contextlib
import os
import socket
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_HOME = REPO_ROOT / ".prefect"
HOST, PORT = "127.0.0.1", 4200
# A new SQLite database on a cold, busy 2-core machine took more than Prefect's own 20 s limit
# for its temporary server; a server that crashes is noticed at once, whatever this says.
TEMPORARY_SERVER_TIMEOUT = float(os.environ.get("PI2VEC_SERVER_STARTUP_TIMEOUT", "300"))


class ServerStartError(RuntimeError):
    """A Prefect server we started exited or did not answer in time."""


class TemporaryServerError(RuntimeError):
    """The temporary Prefect server of a run did not come up."""


def free_port(host: str = HOST) -> int:
    """A port on ``host`` that nothing listens on right now (for throwaway servers)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def wait_for(predicate, timeout: float, what: str, interval: float = 0.5):
    """Call ``predicate`` every ``interval`` s until it returns something truthy; return that.
    Raises TimeoutError naming ``what`` after ``timeout`` s (for scripts and tests that watch a server)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what}")


def api_url(host: str = HOST, port: int = PORT) -> str:
    return f"http://{host}:{port}/api"


def is_healthy(url: str) -> bool:
    try:
        with urllib.request.urlopen(f"{url}/health", timeout=2) as response:
            return response.status == 200
    except (urllib.error.URLError, OSError):
        return False


def _die_with_parent() -> None:
    """In the child, before exec: SIGTERM it when the process that started it dies (Linux), even by kill -9,
    so a killed run leaves no temporary server behind. Elsewhere a no-op (stop() still runs on a clean exit)."""
    if sys.platform.startswith("linux"):
        import ctypes

        PR_SET_PDEATHSIG = 1
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def start_server(home: Path = DEFAULT_HOME, host: str = HOST, port: int = PORT, log: Path | None = None,
                 timeout: float = 120.0, ui: bool = True, die_with_parent: bool = False) -> subprocess.Popen:
    """Start ``prefect server start`` in the background and wait until /api/health answers
    (``die_with_parent``: a temporary server, stopped by the kernel if this process dies).

    Raises ServerStartError (with the server's log tail) if it exits or does not come up in time.
    """
    log = log or home / "server.log"
    process = launch_server(home, host, port, log, ui, die_with_parent)
    wait_until_healthy(process, api_url(host, port), log, timeout)
    return process


def launch_server(home: Path = DEFAULT_HOME, host: str = HOST, port: int = PORT, log: Path | None = None,
                  ui: bool = True, die_with_parent: bool = False) -> subprocess.Popen:
    """``start_server`` without the wait: the server boots while the caller does something else."""
    url = api_url(host, port)
    if is_healthy(url):
        raise ServerStartError(f"a server already answers at {url}: use it (export PREFECT_API_URL={url}) or pick --port")
    home.mkdir(parents=True, exist_ok=True)
    log = log or home / "server.log"
    env = {**os.environ, "PREFECT_HOME": str(home), "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
           "PREFECT_SERVER_API_HOST": host, "PREFECT_SERVER_API_PORT": str(port)}
    env.pop("PREFECT_API_URL", None)
    handle = open(log, "ab")
    return subprocess.Popen(
        [sys.executable, "-m", "prefect", "server", "start", "--host", host, "--port", str(port),
         *([] if ui else ["--no-ui"])],
        stdout=handle, stderr=subprocess.STDOUT, env=env, start_new_session=True,
        preexec_fn=_die_with_parent if die_with_parent else None,
    )


def wait_until_healthy(process: subprocess.Popen, url: str, log: Path, timeout: float) -> None:
    """Wait until the launched server answers at ``url``; stopped and ServerStartError (with its log
    tail) if it exits or does not answer within ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise ServerStartError(f"prefect server exited with code {process.returncode}; log {log}:\n{tail(log)}")
        if is_healthy(url):
            return
        time.sleep(0.5)
    stop(process)
    raise ServerStartError(f"prefect server did not answer at {url} within {timeout:.0f} s; log {log}:\n{tail(log)}")


@contextlib.contextmanager
def _one_start_at_a_time(home: Path, timeout: float):
    """Hold a file lock in ``home`` while a server starts: two servers that create (migrate) a new
    database at once crash ("No such constraint"), as two concurrent first runs would."""
    import fcntl

    home.mkdir(parents=True, exist_ok=True)
    with open(home / ".pi2vec-server-start.lock", "w") as handle:
        deadline = time.monotonic() + timeout
        while True:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    raise ServerStartError(f"another process has been starting a Prefect server in {home} "
                                           f"for over {timeout:.0f} s") from None
                time.sleep(0.2)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


@contextlib.contextmanager
def prefect_api(timeout: float | None = None, on_start=None, meanwhile=None):
    """Yield the Prefect API URL that flow runs of this process report to.

    A configured PREFECT_API_URL (environment or Prefect profile) is used as it is. Otherwise a
    local server (no UI) is started on a free port in this PREFECT_HOME, waited for up to
    ``timeout`` s (default $PI2VEC_SERVER_STARTUP_TIMEOUT or 300), and stopped on exit, after
    Prefect's log and event queues are sent. Raises TemporaryServerError if it cannot start.
    ``meanwhile()`` is called before the wait (the caller's imports: they use the other core
    while the server boots), and before the yield when a server is configured.
    """
    from prefect.events.worker import EventsWorker
    from prefect.logging.handlers import APILogWorker
    from prefect.settings import PREFECT_API_URL, PREFECT_HOME, temporary_settings

    meanwhile = meanwhile or (lambda: None)
    configured = PREFECT_API_URL.value()
    if configured:
        meanwhile()
        yield configured
        return
    if on_start is not None:
        on_start()
    home, timeout = Path(PREFECT_HOME.value()), timeout or TEMPORARY_SERVER_TIMEOUT
    log = home / "pi2vec-temporary-server.log"
    try:
        with _one_start_at_a_time(home, timeout):
            port = free_port()
            process = launch_server(home, port=port, log=log, ui=False, die_with_parent=True)
            try:
                meanwhile()
            except BaseException:
                stop(process)
                raise
            wait_until_healthy(process, api_url(port=port), log, timeout)
    except ServerStartError as error:
        raise TemporaryServerError(
            f"could not start a temporary Prefect server for this run: {error}\n"
            "Start one with `pi2vec server` and export the PREFECT_API_URL it prints, or allow a slower start "
            "with PI2VEC_SERVER_STARTUP_TIMEOUT=<seconds>.") from None
    url = api_url(port=port)
    previous = os.environ.get("PREFECT_API_URL")
    os.environ["PREFECT_API_URL"] = url  # child processes (Dask workers) report to it too
    try:
        with temporary_settings(updates={PREFECT_API_URL: url}):
            try:
                yield url
            finally:  # else the interpreter waits at exit for a server that is gone
                APILogWorker.drain_all(timeout=60)
                EventsWorker.drain_all(timeout=60)
    finally:
        if previous is None:
            os.environ.pop("PREFECT_API_URL", None)
        else:
            os.environ["PREFECT_API_URL"] = previous
        stop(process)


def stop(process: subprocess.Popen, timeout: float = 20.0) -> None:
    """Stop a process we started (SIGTERM, then SIGKILL), by its PID's process group."""
    if process.poll() is not None:
        return
    try:
        os.killpg(process.pid, 15)
        process.wait(timeout)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, 9)
        process.wait(timeout)
    except ProcessLookupError:
        pass


def tail(path: Path, lines: int = 20) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return ""
