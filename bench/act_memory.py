"""Where the big add's process memory goes in its policies stage: the act pass over a team's logs.

    .venv/bin/python bench/act_memory.py [--work bench-store/team-add] [--slots 2 1] [--batch 64] [--in-workers]

Runs the policies stage's own code (load each checkpoint on a probe batch, act on every dataset
state in batches, trim the heap) for the 14 camera checkpoints of bench/team_add.py on its imported
logs, in this process, with as many policies acting at once as --slots (the add's acting slots:
one per core), after importing what `pi2vec add` imports. Printed per slot count, side by side in
one run: the RSS after the imports, after the first checkpoint's load, the peak, and the wall time.
With --tree, the add's ψ training workers are started first (as `pi2vec add` starts them) and the
peak printed is the whole process tree's PSS, as bench/team_add.py counts it; with --in-workers
as well, each checkpoint acts in one of those workers instead of this process (the design that
would keep the policies out of the add's process): each way in a fresh process of its own, one after
the other (what one leaves in its processes' heaps would count against the other).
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

from team_add import process_tree, pss_bytes, status_bytes  # noqa: E402

# what `pi2vec add` imports before its policies stage, heaviest first; each one's RSS is printed
ADD_IMPORTS = ("torch", "torchvision", "sklearn", "scipy.stats", "prefect", "duckdb", "flows.pipeline",
               "pi2vec_cli.app")


def rss_mib() -> int:
    return status_bytes(os.getpid(), "VmRSS") // 2**20


class PeakSampler:
    """The high-water mark of ``measure()`` (MiB) since the last reset, sampled every ``every`` seconds."""

    def __init__(self, measure=rss_mib, every: float = 0.05):
        self.measure, self.every, self.peak = measure, every, 0
        threading.Thread(target=self._sample, daemon=True).start()

    def _sample(self):
        while True:
            self.peak = max(self.peak, self.measure())
            time.sleep(self.every)

    def reset(self):
        self.peak = self.measure()


def act_on_logs(path: Path, dataset: Path, batch: int) -> int:
    """The act task's body: load the checkpoint on a probe batch, act on every state, trim the heap."""
    from pi2vec_domains.policies import PROBE_BATCH
    from pi2vec_domains.registry import load_policy
    from storage.datasets import dataset_spec, input_batches, read_manifest
    from tasks.common import release_freed_memory

    spec = dataset_spec(read_manifest(dataset))
    probe = next(input_batches(dataset, spec.inputs(), PROBE_BATCH, rows=PROBE_BATCH))
    loaded = load_policy(path, probe, spec.action_dim, spec.action_bounds)
    rows = sum(len(loaded.act_on(inputs)) for inputs in input_batches(dataset, loaded.inputs, batch))
    del loaded
    release_freed_memory()
    return rows


def act_all(dataset: Path, checkpoints: list[Path], slots: int, batch: int, in_workers: bool = False) -> None:
    from tasks.training_processes import run_training

    acting = threading.BoundedSemaphore(slots)

    def act(path: Path) -> None:
        with acting:
            if in_workers:
                run_training(act_on_logs, path, dataset, batch)
            else:
                act_on_logs(path, dataset, batch)

    with ThreadPoolExecutor(4) as pool:  # more threads than slots, as the policies stage runs
        list(pool.map(act, checkpoints))


def tree_pss_mib() -> int:
    return sum(pss_bytes(pid) for pid in process_tree(os.getpid())) // 2**20


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=Path("bench-store/team-add"))
    parser.add_argument("--slots", type=int, nargs="+", default=[2, 1])
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--tree", action="store_true", help="start the ψ workers, measure the tree's PSS")
    parser.add_argument("--in-workers", action="store_true", help="compare acting here and in the workers (--tree)")
    parser.add_argument("--act-in", choices=("process", "workers"), help=argparse.SUPPRESS)  # one side of --in-workers
    args = parser.parse_args()
    if args.in_workers:
        import subprocess

        for place in ("process", "workers"):
            subprocess.run([sys.executable, __file__, "--work", str(args.work), "--batch", str(args.batch),
                            "--act-in", place, "--slots", *map(str, args.slots)], check=True)
        return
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
    measure, what, places = rss_mib, "this process's RSS", (False,)
    if args.tree or args.act_in:
        from tasks.training_processes import start_training_processes, use_training_processes

        use_training_processes()  # the add's pool: one worker per core
        start_training_processes()
        measure, what = tree_pss_mib, "the tree's PSS (this process, the forkserver, the workers)"
        places = (args.act_in == "workers",)
        print(f"after the imports and the workers' start: the tree's PSS {measure()} MiB", flush=True)
    else:
        act_all(datasets[0], checkpoints[:1], 1, args.batch)
        print(f"after the imports: {imported} MiB; after one checkpoint loaded and acted: {rss_mib()} MiB", flush=True)
    sampler = PeakSampler(measure, 0.05 if measure is rss_mib else 0.3)
    for in_workers in places:
        for slots in args.slots:
            sampler.reset()
            started = time.perf_counter()
            act_all(datasets[0], checkpoints, slots, args.batch, in_workers)
            print(f"{len(checkpoints)} checkpoints acting {'in the workers' if in_workers else 'in this process'}, "
                  f"{slots} at once, batch {args.batch}: peak of {what} {sampler.peak} MiB, "
                  f"wall {time.perf_counter() - started:.1f} s, after {measure()} MiB", flush=True)


if __name__ == "__main__":
    main()
