"""Incremental vs cold: one new checkpoint added to a 12-policy store, against a cold run of that store.

    .venv/bin/python bench/incremental.py [--config configs/quickstart.toml]

Prints each run's phases (`pi2vec ... --timings`: imports, server, the pipeline's stages, the
flow run's own overhead) and what is left of the wall time: interpreter start and exit.

Both are `pi2vec` CLI processes against one local Prefect server started here (as in
production, where the scheduled job talks to a running server), so neither pays a temporary
server's start. Cold: a fresh store whose config lists the new checkpoint (13 policies).
Incremental: `pi2vec add NEW.pt` on a store that already ran the 12 zoo policies. The floor
is about 1/12: the new policy's own branch (act, 4 ψ, FQE, aggregate) plus evaluation.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from deploy.server import api_url, free_port, start_server, stop  # noqa: E402
from study_common import save_random_policy  # noqa: E402


PHASES: dict[str, dict[str, float]] = {}


def timed(env: dict, label: str, *args: str) -> tuple[float, str]:
    """Wall seconds of one CLI run, and what it did (tasks run, cache hits, peak RSS); phases into PHASES."""
    rss_file = Path(env["PREFECT_HOME"]) / "rss"
    started = time.perf_counter()
    done = subprocess.run(["/usr/bin/time", "-f", "%M", "-o", str(rss_file), sys.executable, "-m", "pi2vec_cli", *args,
                           "--timings"], cwd=REPO, env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - started
    if done.returncode != 0:
        raise SystemExit(f"{label} failed ({done.returncode}):\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}")
    counts = re.search(r"tasks run: (\d+), cache hits: (\d+)", done.stdout)
    phases = json.loads(re.search(r"phase seconds: (\{.*\})", done.stdout).group(1))
    phases["interpreter start and exit"] = seconds - phases.pop("total in this process")
    PHASES[label] = phases
    peak = int(rss_file.read_text().split()[-1]) / 1024**2
    return seconds, f"{counts.group(1)} tasks run, {counts.group(2)} cache hits, peak RSS {peak:.2f} GB"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=REPO / "configs" / "quickstart.toml")
    parser.add_argument("--compare-training-threads", metavar="A,B", default=None,
                        help="instead of the cold run: `add` on two copies of the store with "
                             "PI2VEC_TRAINING_THREADS=A and =B, alternating, two new checkpoints each")
    args = parser.parse_args()
    if args.compare_training_threads:
        return compare_training_threads(args.config, [int(n) for n in args.compare_training_threads.split(",")])
    with tempfile.TemporaryDirectory(prefix="pi2vec-incremental-") as tmp:
        work = Path(tmp)
        checkpoint = save_random_policy(work / "new-checkpoint.pt", seed=4242)  # bytes no store has seen
        cold_config = work / "with-checkpoint.toml"
        cold_config.write_text(f"checkpoints = [{str(checkpoint)!r}]\n\n" + args.config.read_text())
        port = free_port()
        server = start_server(work / "prefect-home", port=port)
        env = {**os.environ, "PREFECT_API_URL": api_url(port=port), "PREFECT_HOME": str(work / "prefect-home")}
        try:
            base, base_tasks = timed(env, "base run", "run", "--config", str(args.config),
                                     "--store", str(work / "store"), "--reports", str(work / "reports"))
            incremental, inc_tasks = timed(env, "add", "add", str(checkpoint), "--config", str(args.config),
                                           "--store", str(work / "store"), "--reports", str(work / "reports"))
            cold, cold_tasks = timed(env, "cold run", "run", "--config", str(cold_config),
                                     "--store", str(work / "cold-store"), "--reports", str(work / "reports"))
        finally:
            stop(server)
    print(f"config: {args.config}")
    print(f"12-policy store, first run:      {base:7.1f} s  ({base_tasks})")
    print(f"add 1 checkpoint (incremental):  {incremental:7.1f} s  ({inc_tasks})")
    print(f"cold run of the 13-policy store: {cold:7.1f} s  ({cold_tasks})")
    print(f"incremental / cold: {incremental / cold:.3f}   (floor ≈ 1/12 = 0.083; goal ≤ 0.10)")
    print("\n| phase | " + " | ".join(PHASES) + " |\n|---|" + "---|" * len(PHASES))
    for phase in PHASES["add"]:
        print(f"| {phase} | " + " | ".join(f"{PHASES[run].get(phase, 0.0):.1f}" for run in PHASES) + " |")


def compare_training_threads(config: Path, widths: list[int]) -> None:
    """`add` wall time and training stage with each width: four adds on one store, in the order A B B A.

    (One store: a copied store would miss every cache entry, since task inputs hold its path.)
    """
    with tempfile.TemporaryDirectory(prefix="pi2vec-threads-") as tmp:
        work = Path(tmp)
        port = free_port()
        server = start_server(work / "prefect-home", port=port)
        env = {**os.environ, "PREFECT_API_URL": api_url(port=port), "PREFECT_HOME": str(work / "prefect-home")}
        common = ["--config", str(config), "--store", str(work / "store"), "--reports", str(work / "reports")]
        results = {width: [] for width in widths}
        try:
            timed(env, "base run", "run", *common)
            for i, width in enumerate([widths[0], widths[1], widths[1], widths[0]]):
                checkpoint = save_random_policy(work / f"new-{i}.pt", seed=5000 + i)
                seconds, _ = timed({**env, "PI2VEC_TRAINING_THREADS": str(width)}, f"add {i}", "add",
                                   str(checkpoint), *common)
                results[width].append((seconds, PHASES[f"add {i}"]["training"]))
        finally:
            stop(server)
    print(f"config: {config}; four adds of one new checkpoint each on one store, widths in the order A B B A")
    for width, runs in results.items():
        print(f"PI2VEC_TRAINING_THREADS={width}: add " + ", ".join(f"{s:.1f} s (training {t:.1f} s)" for s, t in runs))
    a, b = (sum(s for s, _ in results[w]) for w in widths)
    print(f"add wall, {widths[1]} / {widths[0]} threads: {b / a:.3f}")


if __name__ == "__main__":
    main()
