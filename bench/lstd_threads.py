"""Two closed-form ψ fits side by side in threads, with OpenBLAS's default pool and with one BLAS thread.

    .venv/bin/python bench/lstd_threads.py [--rows 17034] [--fits 3]

Why the training stage limits BLAS to one thread when the closed-form ψ trains in the run's threads
(tasks.training_processes.one_blas_thread_while_training_in_threads): two fits that each use a BLAS pool
per core oversubscribe the cores. Synthetic inputs at a team add's size (16 φ dimensions, 4-d actions,
512 random features, ridge 100); prints one fit alone and 2 × ``--fits`` fits in two threads, each way.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path

import numpy as np
import threadpoolctl

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pi2vec_core.linear_successor import fit_linear_successor_features  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=17_034)
    parser.add_argument("--fits", type=int, default=3, help="fits per thread")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    rows = args.rows
    inputs = (rng.normal(size=(rows, 16)).astype(np.float32), rng.normal(size=(rows, 4)).astype(np.float32),
              rng.normal(size=(rows, 16)).astype(np.float32), rng.normal(size=(rows, 16)).astype(np.float32),
              np.full(rows, 0.99), rng.normal(size=(1, rows, 4)).astype(np.float32), 512, 100.0, 0)

    def one() -> float:
        started = time.perf_counter()
        fit_linear_successor_features(*inputs)
        return time.perf_counter() - started

    def two_threads() -> float:
        threads = [threading.Thread(target=lambda: [one() for _ in range(args.fits)]) for _ in range(2)]
        started = time.perf_counter()
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        return time.perf_counter() - started

    print(f"one fit, BLAS default: {one():.2f} s; {2 * args.fits} fits in two threads: {two_threads():.2f} s")
    with threadpoolctl.threadpool_limits(1, user_api="blas"):
        print(f"one fit, one BLAS thread: {one():.2f} s; {2 * args.fits} fits in two threads: {two_threads():.2f} s")


if __name__ == "__main__":
    main()
