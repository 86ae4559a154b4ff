"""A team's first big add: 14 camera checkpoints on 17k logged rows, its phases and peak memory.

    .venv/bin/python bench/team_add.py [--work bench-store/team-add] [--episodes 34] [--horizon 500]
                                       [--policies 14] [--sample 0.5]

What a team does (issue 21 item 3), at the scale a team reported: logs of door-open seen from the
corner camera at 64 px (34 episodes of 500 steps: the scripted expert with graded action noise,
the noise-free ones marked as demonstrations), written in the project's Parquet layout and brought
in with `pi2vec import parquet`; then 14 camera-input CNN checkpoints (.pt2, several widths and
depths, untrained: this measures cost, not ranking quality) with a returns CSV for all of them,
and one cold `pi2vec add *.pt2 --returns returns.csv --timings` in a child process.

Printed: the add's phases (its `--timings`) with the memory sampled from /proc in each (every
--sample seconds), its wall time, and its peaks: its own process's RSS, and its whole tree's
(the ψ workers and their forkserver, the temporary Prefect server: that is the add) as summed
PSS, which counts pages the workers share with their forkserver once, and as summed RSS, which
counts them in every process. The logs and checkpoints are built once under --work and reused;
the store is new on every run. Exit status 1 when the tree's peak PSS is above 2 GB (the goal).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from team_logs import write_team_logs

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

TASK, CAMERA, RESOLUTION = "door-open-v3", "corner", 64
NOISE_LEVELS = (0.0, 0.1, 0.2, 0.4, 0.7, 1.0, 2.0)  # the first: demonstrations; the last: near random
GOAL_BYTES = 2e9


def write_checkpoints(directory: Path, count: int) -> list[Path]:
    """``count`` camera CNNs of several widths and depths, exported as .pt2 with their sidecars."""
    from pi2vec_core.seeding import seeded
    from pi2vec_domains.metaworld import OBSERVATION_DIM
    from pi2vec_domains.metaworld.camera_zoo import CameraPolicyNet, export_camera_policy

    shapes = [(channels, depth) for depth in (2, 3, 4) for channels in (8, 16, 32, 64)]
    paths = []
    for i in range(count):
        channels, depth = shapes[i % len(shapes)]
        path = directory / f"cnn{channels}x{depth}-seed{i}.pt2"
        if not path.is_file():
            net = seeded(i, lambda: CameraPolicyNet(CAMERA, channels, depth, np.zeros(OBSERVATION_DIM),
                                                    np.ones(OBSERVATION_DIM)))
            export_camera_policy(net.eval(), path, RESOLUTION, {"task": TASK, "camera": CAMERA, "seed": i})
        paths.append(path)
    return paths


def status_bytes(pid: int, field: str) -> int:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def pss_bytes(pid: int) -> int:
    """A process's proportional set size: pages shared with others (a forked worker's torch) count in shares."""
    try:
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            if line.startswith("Pss:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def process_tree(root: int) -> list[int]:
    """``root`` and every process below it (the training workers hang under their forkserver)."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    tree, todo = [], [root]
    while todo:
        pid = todo.pop()
        tree.append(pid)
        todo.extend(children.get(pid, []))
    return tree


def process_name(pid: int) -> str:
    """What a process of the add's tree is, from its command line (the add, a worker, the server...)."""
    try:
        words = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return "?"
    line = " ".join(words)
    for marker, name in (("forkserver", "training forkserver or worker"), ("resource_tracker", "resource tracker"),
                         ("prefect server", "temporary Prefect server"), ("uvicorn", "temporary Prefect server"),
                         (" add ", "the add")):
        if marker in line:
            return name
    return line[:60]


class MemorySampler(threading.Thread):
    """The add's memory over time: its own RSS, and its whole tree's (the add, the training workers and
    their forkserver, a temporary Prefect server) as the sum of RSS and of PSS."""

    def __init__(self, pid: int, every: float):
        super().__init__(daemon=True)
        self.pid, self.every, self.started = pid, every, time.perf_counter()
        self.samples: list[tuple[float, int, int, int]] = []  # (t, own RSS, tree RSS, tree PSS)
        self.largest_tree: dict[str, int] = {}  # process -> PSS at the tree's highest PSS sample
        self.done = threading.Event()

    def run(self) -> None:
        while not self.done.is_set():
            tree = process_tree(self.pid)
            pss = {f"{pid} {process_name(pid)}": pss_bytes(pid) for pid in tree}
            self.samples.append((time.perf_counter() - self.started, status_bytes(self.pid, "VmRSS"),
                                 sum(status_bytes(p, "VmRSS") for p in tree), sum(pss.values())))
            if sum(pss.values()) >= sum(self.largest_tree.values()):
                self.largest_tree = pss
            self.done.wait(self.every)

    def peak(self, column: int) -> tuple[float, int]:
        """(when, the highest sample) of column 1 (own RSS), 2 (tree RSS) or 3 (tree PSS)."""
        sample = max(self.samples, key=lambda s: s[column], default=(0.0, 0, 0, 0))
        return sample[0], sample[column]

    def peak_per_phase(self, phases: dict[str, float]) -> list[tuple[str, float, int, int]]:
        """(phase, seconds, own and tree PSS peaks sampled in it), the phases laid end to end from the
        start (their clock starts when the CLI is loaded, a fraction of a second after the process)."""
        out, start = [], 0.0
        for name, seconds in phases.items():
            if name == "total in this process":
                continue
            inside = [s for s in self.samples if start <= s[0] < start + seconds + self.every]
            out.append((name, seconds, max((s[1] for s in inside), default=0), max((s[3] for s in inside), default=0)))
            start += seconds
        return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", type=Path, default=REPO / "bench-store" / "team-add")
    parser.add_argument("--episodes", type=int, default=34)
    parser.add_argument("--horizon", type=int, default=500)
    parser.add_argument("--policies", type=int, default=14)
    parser.add_argument("--image-size", type=int, default=RESOLUTION,
                        help="the random encoder's input side (its default, 224, upsamples the 64 px frames 12x in pixels)")
    parser.add_argument("--sample", type=float, default=0.5, help="seconds between memory samples")
    parser.add_argument("--max-steps", type=int, help="the network ψ (preset fast) with this many ψ/FQE steps (default: the "
                                                      "product's closed-form ψ); a few make a quick "
                                                      "probe of the stages before training")
    args = parser.parse_args()
    logs, checkpoints = args.work / f"logs-{args.episodes}x{args.horizon}", args.work / "checkpoints"
    if not (logs / "images" / f"{CAMERA}.parquet").is_file():
        print(f"rendering {args.episodes} episodes x {args.horizon} steps to {logs} (not timed)")
        shutil.rmtree(logs, ignore_errors=True)
        write_team_logs(logs, TASK, CAMERA, RESOLUTION, args.episodes, args.horizon, NOISE_LEVELS)
    paths = write_checkpoints(checkpoints, args.policies)
    returns = args.work / "returns.csv"
    rng = np.random.default_rng(0)
    with returns.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["checkpoint", "return"])
        for path in paths:
            writer.writerow([str(path), f"{rng.uniform(0, 4000):.1f}"])
    config = args.work / "team.toml"
    config.write_text('[dataset]\nimported = "team"\n\n[[encoders]]\nname = "state"\n\n'
                      f'[[encoders]]\nname = "random"\nmodel = "resnet18"\nimage_size = {args.image_size}\n'
                      + (f"\n[successor]\npreset = \"fast\"\nmax_steps = {args.max_steps}\n" if args.max_steps else ""))
    store = args.work / "store"
    shutil.rmtree(store, ignore_errors=True)
    pi2vec = str(REPO / ".venv" / "bin" / "pi2vec")
    subprocess.run([pi2vec, "import", "parquet", str(logs), "--name", "team", "--store", str(store)], check=True)

    print(f"\n`pi2vec add` of {len(paths)} checkpoints (cold store, {logs.name})", flush=True)
    started = time.perf_counter()
    process = subprocess.Popen([pi2vec, "add", *map(str, paths), "--returns", str(returns), "--config", str(config),
                                "--store", str(store), "--timings"], cwd=REPO, stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True)
    sampler = MemorySampler(process.pid, args.sample)
    sampler.start()
    phases = {}
    for line in process.stdout:
        print(line, end="", flush=True)
        if line.startswith("phase seconds: "):
            phases = json.loads(line.removeprefix("phase seconds: "))
    _, wait_status, usage = os.wait4(process.pid, 0)
    status = os.waitstatus_to_exitcode(wait_status)
    largest = usage.ru_maxrss * 1024  # KiB on Linux: the largest single process of the add's tree
    wall = time.perf_counter() - started
    sampler.done.set()
    sampler.join()
    print(f"\nadd: exit {status}, {wall:.1f} s wall")
    print("phase                          seconds   own RSS   tree PSS (sampled peaks)")
    for name, seconds, own, tree in sampler.peak_per_phase(phases):
        print(f"  {name:28s} {seconds:8.1f}   {own / 2**30:5.2f} GiB   {tree / 2**30:5.2f} GiB")
    (own_at, own), (rss_at, tree_rss), (pss_at, tree_pss) = (sampler.peak(c) for c in (1, 2, 3))
    print(f"peak, the add's process alone: {own / 2**30:.2f} GiB sampled at {own_at:.0f} s "
          f"(wait4, the largest process of its tree: {largest / 2**30:.2f} GiB)")
    print(f"peak, the add's whole tree: PSS {tree_pss / 2**30:.2f} GiB ({tree_pss / 1e9:.2f} GB) at {pss_at:.0f} s; "
          f"RSS summed {tree_rss / 2**30:.2f} GiB at {rss_at:.0f} s (counts shared pages once per process)")
    for name, value in sorted(sampler.largest_tree.items(), key=lambda item: -item[1]):
        print(f"  at that moment: {value / 2**30:5.2f} GiB PSS  {name}")
    print("goal: the tree's PSS within 2 GB")
    sys.exit(0 if status == 0 and tree_pss <= GOAL_BYTES else 1)

if __name__ == "__main__":
    main()
