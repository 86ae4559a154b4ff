"""What a `pi2vec add` / `run` pays to import the pipeline, this tree against another commit's.

    .venv/bin/python bench/import_cost.py [--against REV] [--repeats 7]

Times `import flows.pipeline` (what the add path imports before it does anything) in fresh
processes, alternating between this working tree and a temporary `git worktree` of REV (default
HEAD~1), with the same interpreter and packages; prints each side's median wall seconds and
whether Metaworld / MuJoCo were loaded by the import.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PROBE = ("import sys, flows.pipeline; "
         "print(','.join(m for m in ('metaworld', 'mujoco', 'gymnasium') if m in sys.modules) or 'none')")


def timed_import(tree: Path) -> tuple[float, str]:
    started = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", PROBE], cwd=tree, capture_output=True, text=True, check=True,
                          env={**os.environ, "PYTHONPATH": str(tree)})
    return time.perf_counter() - started, done.stdout.strip().splitlines()[-1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--against", default="HEAD~1")
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        other = Path(tmp) / "other"
        subprocess.run(["git", "worktree", "add", "-q", "--detach", str(other), args.against], cwd=REPO, check=True)
        try:
            trees = {"this tree": REPO, args.against: other}
            seconds: dict[str, list[float]] = {name: [] for name in trees}
            loaded = {}
            for _ in range(args.repeats):
                for name, tree in trees.items():
                    wall, modules = timed_import(tree)
                    seconds[name].append(wall)
                    loaded[name] = modules
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(other)], cwd=REPO, check=True)
    for name in trees:
        print(f"{name:<12} {statistics.median(seconds[name]):5.2f} s median of {args.repeats} "
              f"(loaded: {loaded[name]})")
    print(f"ratio {statistics.median(seconds['this tree']) / statistics.median(seconds[args.against]):.3f}")


if __name__ == "__main__":
    main()
