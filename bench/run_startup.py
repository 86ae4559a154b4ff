"""A run's start-up with a temporary Prefect server: the pipeline's imports while the server boots,
against the server first and the imports after it (how `pi2vec run` started before); and against
a server that is already running (`pi2vec server`, or the one tests/test_reliability.py shares).

    .venv/bin/python bench/run_startup.py [--repeats 4] [--new-home]

Each variant is a fresh process that starts the server (no UI, in a PREFECT_HOME whose database
exists, as on a user's second run; with --new-home, an empty one per process, as on a first run),
imports `flows.pipeline` and waits until the server answers; the variants alternate. The ratios
are what `pi2vec run` / `add` / `import` save before their flow starts. With --new-home, one more
variant: the overlapped start in a new home that holds a copy of an already migrated database
(what tests/conftest.py's `with_migrated_database` gives the real-process tests).
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
STEPS = {
    "server, then imports": "p = start_server(home, port=port, ui=False, timeout=300); import flows.pipeline",
    "imports while it boots": "p = launch_server(home, port=port, ui=False); import flows.pipeline\n"
                              "wait_until_healthy(p, api_url(port=port), home / 'server.log', 300)",
    "a running server": "p = None; import flows.pipeline\nassert is_healthy(running)",
}
COPIED = "overlapped, database copied"


def wall(home: Path, steps: str, running: str) -> float:
    code = ("from pathlib import Path\n"
            "from deploy.server import api_url, free_port, is_healthy, launch_server, start_server, stop\n"
            "from deploy.server import wait_until_healthy\n"
            f"home, port, running = Path({str(home)!r}), free_port(), {running!r}\n{steps}\n"
            "if p is not None: stop(p)\n")
    started = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], cwd=REPO, check=True, capture_output=True)
    return time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=4)
    parser.add_argument("--new-home", action="store_true", help="an empty PREFECT_HOME for every process")
    args = parser.parse_args()
    seconds = {name: [] for name in STEPS}
    with tempfile.TemporaryDirectory() as shared, tempfile.TemporaryDirectory() as home:
        sys.path.insert(0, str(REPO))
        from deploy.server import api_url, free_port, start_server, stop

        port = free_port()
        server = start_server(Path(home), port=port, ui=False, timeout=300, die_with_parent=True)
        try:
            wall(Path(shared), STEPS["server, then imports"], "")  # creates the database; not timed
            variants = dict(STEPS)
            if args.new_home:
                variants[COPIED] = STEPS["imports while it boots"]
                seconds[COPIED] = []
            for _ in range(args.repeats):
                for name, steps in variants.items():
                    with tempfile.TemporaryDirectory() as new:
                        if name == COPIED:
                            shutil.copyfile(Path(shared) / "prefect.db", Path(new) / "prefect.db")
                        seconds[name].append(wall(Path(new if args.new_home else shared), steps, api_url(port=port)))
        finally:
            stop(server)
    medians = {name: statistics.median(values) for name, values in seconds.items()}
    for name, values in seconds.items():
        print(f"{name:24s} median {medians[name]:.1f} s over {args.repeats} ({', '.join(f'{v:.1f}' for v in values)})")
    print(f"overlapped / serial: {medians['imports while it boots'] / medians['server, then imports']:.3f}")
    print(f"a running server / overlapped: {medians['a running server'] / medians['imports while it boots']:.3f}")
    if COPIED in medians:
        print(f"migrated database copied / empty new home: {medians[COPIED] / medians['imports while it boots']:.3f}")


if __name__ == "__main__":
    main()
