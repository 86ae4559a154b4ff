"""A local Prefect server on loopback with a project-local PREFECT_HOME (the dashboard)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_HOME = REPO_ROOT / ".prefect"
HOST, PORT = "127.0.0.1", 4200


def free_port(host: str = HOST) -> int:
    """A port on ``host`` that nothing listens on right now (for throwaway servers)."""
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def api_url(host: str = HOST, port: int = PORT) -> str:
    return f"http://{host}:{port}/api"


def is_healthy(url: str) -> bool:
    try:
        with urllib.request.urlopen(f"{url}/health", timeout=2) as response:
            return response.status == 200
    except (urllib.error.URLError, OSError):
        return False


def start_server(home: Path = DEFAULT_HOME, host: str = HOST, port: int = PORT, log: Path | None = None,
                 timeout: float = 120.0) -> subprocess.Popen:
    """Start ``prefect server start`` in the background and wait until /api/health answers.

    Raises RuntimeError (with the server's log tail) if it exits or does not come up in time.
    """
    url = api_url(host, port)
    if is_healthy(url):
        raise RuntimeError(f"a server already answers at {url}: use it (export PREFECT_API_URL={url}) or pick --port")
    home.mkdir(parents=True, exist_ok=True)
    log = log or home / "server.log"
    env = {**os.environ, "PREFECT_HOME": str(home), "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
           "PREFECT_SERVER_API_HOST": host, "PREFECT_SERVER_API_PORT": str(port)}
    env.pop("PREFECT_API_URL", None)
    handle = open(log, "ab")
    process = subprocess.Popen(
        [sys.executable, "-m", "prefect", "server", "start", "--host", host, "--port", str(port)],
        stdout=handle, stderr=subprocess.STDOUT, env=env, start_new_session=True,
    )
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"prefect server exited with code {process.returncode}; log {log}:\n{tail(log)}")
        if is_healthy(url):
            return process
        time.sleep(0.5)
    stop(process)
    raise RuntimeError(f"prefect server did not answer at {url} within {timeout:.0f} s; log {log}:\n{tail(log)}")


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
