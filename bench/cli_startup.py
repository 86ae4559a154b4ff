"""CLI start-up: a read-only command (lazy imports) against importing the whole pipeline up front.

    .venv/bin/python bench/cli_startup.py [--repeats 5]

`pi2vec status` imports only typer and DuckDB; before the CLI's imports were made lazy, every
command first imported what `import flows.pipeline` imports (torch, Prefect, Metaworld,
scikit-learn, matplotlib). Both are timed as fresh processes, alternating; the ratio is the
start-up a read-only command saves.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def wall(*args: str) -> float:
    started = time.perf_counter()
    subprocess.run([sys.executable, *args], cwd=REPO, check=True, capture_output=True)
    return time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    lazy, eager = [], []
    with tempfile.TemporaryDirectory() as store:
        for _ in range(args.repeats):
            lazy.append(wall("-m", "pi2vec_cli", "status", "--store", store))
            eager.append(wall("-c", "import flows.pipeline, pi2vec_cli.app"))
    lazy_s, eager_s = statistics.median(lazy), statistics.median(eager)
    print(f"`pi2vec status` (lazy imports):        median {lazy_s:.2f} s over {args.repeats}")
    print(f"importing the pipeline up front:       median {eager_s:.2f} s over {args.repeats}")
    print(f"status / up-front imports: {lazy_s / eager_s:.3f}")


if __name__ == "__main__":
    main()
