"""Where the big add's process memory goes in its policies stage: the act pass over a team's logs.

    .venv/bin/python bench/act_memory.py [--work bench-store/team-add] [--slots 2 1] [--batch 64]

Runs the policies stage's own code (load each checkpoint on a probe batch, act on every dataset
state in batches, trim the heap) for the 14 camera checkpoints of bench/team_add.py on its imported
logs, in this process, with as many policies acting at once as --slots (the add's acting slots:
one per core), after importing what `pi2vec add` imports. Printed per slot count, side by side in
one run: the RSS after the imports, after the first checkpoint's load, the peak, and the wall time.
Needs bench/team_add.py's --work (its logs, checkpoints and store) built once.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from team_add import status_bytes  # noqa: E402

# what `pi2vec add` imports before its policies stage, heaviest first; each one's RSS is printed
ADD_IMPORTS = ("torch", "torchvision", "sklearn", "scipy.stats", "prefect", "duckdb", "flows.pipeline",
               "pi2vec_cli.app")


def rss_mib() -> int:
    return status_bytes(os.getpid(), "VmRSS") // 2**20


class PeakSampler:
    """The process's RSS high-water mark since the last reset, sampled every 50 ms."""

    def __init__(self):
        self.peak = 0
        threading.Thread(target=self._sample, daemon=True).start()

    def _sample(self):
        while True:
            self.peak = max(self.peak, rss_mib())
            time.sleep(0.05)

    def reset(self):
        self.peak = rss_mib()


def act_all(dataset: Path, checkpoints: list[Path], slots: int, batch: int) -> None:
    from pi2vec_domains.policies import PROBE_BATCH
    from pi2vec_domains.registry import load_policy
    from storage.datasets import dataset_spec, input_batches, read_manifest
    from tasks.common import release_freed_memory

    spec = dataset_spec(read_manifest(dataset))
    acting = threading.BoundedSemaphore(slots)

    def act(path: Path) -> None:
        with acting:
            probe = next(input_batches(dataset, spec.inputs(), PROBE_BATCH, rows=PROBE_BATCH))
            loaded = load_policy(path, probe, spec.action_dim, spec.action_bounds)
            for inputs in input_batches(dataset, loaded.inputs, batch):
                loaded.act_on(inputs)
            del loaded
        release_freed_memory()

    with ThreadPoolExecutor(4) as pool:  # more threads than slots, as the policies stage runs
        list(pool.map(act, checkpoints))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=Path("bench-store/team-add"))
    parser.add_argument("--slots", type=int, nargs="+", default=[2, 1])
    parser.add_argument("--batch", type=int, default=64)
    args = parser.parse_args()
    sampler = PeakSampler()
    grown = []
    for module in ADD_IMPORTS:
        before = rss_mib()
        importlib.import_module(module)
        grown.append(f"{module} {rss_mib() - before}")
    imported = rss_mib()
    print("RSS each import adds (MiB, in this order): " + ", ".join(grown), flush=True)
    datasets = sorted((args.work / "store" / "datasets").glob("imported-*"))
    checkpoints = sorted((args.work / "checkpoints").glob("*.pt2"))
    if not datasets or not checkpoints:
        raise SystemExit(f"{args.work} has no imported logs or checkpoints: run bench/team_add.py first")
    act_all(datasets[0], checkpoints[:1], 1, args.batch)
    print(f"after the imports: {imported} MiB; after one checkpoint loaded and acted: {rss_mib()} MiB", flush=True)
    for slots in args.slots:
        sampler.reset()
        started = time.perf_counter()
        act_all(datasets[0], checkpoints, slots, args.batch)
        print(f"{len(checkpoints)} checkpoints, {slots} acting at once, batch {args.batch}: peak {sampler.peak} MiB, "
              f"wall {time.perf_counter() - started:.1f} s, after {rss_mib()} MiB", flush=True)


if __name__ == "__main__":
    main()
