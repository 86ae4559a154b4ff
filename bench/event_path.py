"""Landing to ranking: a checkpoint renamed into the watched folder, until its predicted rank is in DuckDB.

    .venv/bin/python bench/event_path.py [--config configs/quickstart.toml] [--landings 2]
                                         [--modes resident process-per-run resident-watch] [--from-store DIR]
                                         [--serve-log FILE]

Runs what production runs, each as its own process: a local Prefect server, `pi2vec serve`
(the event-triggered deployment) and `pi2vec watch` on a folder, over a store that already
ran the config; `serve` as the resident evaluator and with a process per run (Prefect's
runner), one after the other on the same store, so the two are measured side by side; `resident-watch`
is `serve --watch` on the folder, with no `watch` process: the evaluator creates each landing's run. Each landing is broken down by the timestamps the parts leave: the watcher's
"landed" line, the flow run's creation, start and end on the server, and the first moment
the new checkpoint's prediction can be read from DuckDB.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from deploy.server import api_url, free_port, start_server, stop, wait_for  # noqa: E402
from study_common import save_random_policy  # noqa: E402


class TimestampedLines:
    """Reads a process's stdout in a thread, keeping (time.time(), line)."""

    def __init__(self, process: subprocess.Popen):
        self.lines: list[tuple[float, str]] = []
        self._thread = threading.Thread(target=self._read, args=(process,), daemon=True)
        self._thread.start()

    def _read(self, process):
        for line in process.stdout:
            self.lines.append((time.time(), line.rstrip()))

    def first(self, text: str) -> float | None:
        return next((t for t, line in self.lines if text in line), None)


def triggered_runs(url: str) -> list:
    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import DeploymentFilter, DeploymentFilterName
    from prefect.settings import PREFECT_API_URL, temporary_settings

    # Prefect read its settings when study_common imported the pipeline: name the server here.
    with temporary_settings(updates={PREFECT_API_URL: url}), get_client(sync_client=True) as client:
        deployments = client.read_deployments(
            deployment_filter=DeploymentFilter(name=DeploymentFilterName(any_=["on-checkpoint"])))
        if not deployments:
            return []
        return client.read_flow_runs(deployment_filter=DeploymentFilter(id={"any_": [deployments[0].id]}))


def ranked_at(store: Path, name: str) -> float | None:
    """time.time() once DuckDB holds a prediction for the checkpoint named ``name``, else None."""
    import duckdb

    try:
        con = duckdb.connect(str(store / "pi2vec.duckdb"), read_only=True)
    except duckdb.Error:
        return None  # the pipeline holds the write lock right now
    try:
        rows = con.execute("select count(*) from predictions r join policies p using (policy_id) "
                           "where p.name = ? and not r.measured", [name]).fetchall()
    except duckdb.Error:
        return None
    finally:
        con.close()
    return time.time() if rows[0][0] else None


READY = ("Your deployments are being served", "resident evaluator serving")  # Prefect's runner / deploy.resident


def land(args, common, env, url, store, landing, mode: str, seed: int) -> list[dict]:
    """Start `pi2vec serve` (in ``mode``) and, unless the mode is resident-watch, `pi2vec watch`; land
    ``args.landings`` checkpoints one after another and return each landing's phases (resident-watch: the
    "event" is the evaluator's "landed" line, before it creates the run); the processes are stopped after."""
    flag = {"process-per-run": ["--process-per-run"], "resident-watch": ["--watch", str(landing)]}.get(mode, [])
    serving = subprocess.Popen([sys.executable, "-m", "pi2vec_cli", "serve", *common, *flag], cwd=REPO, env=env,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    serve_log = TimestampedLines(serving)
    processes, watch_log = [serving], serve_log  # resident-watch: the evaluator logs each landing itself
    if mode != "resident-watch":
        interval = [] if args.watch_interval is None else ["--interval", str(args.watch_interval)]
        watching = subprocess.Popen([sys.executable, "-m", "pi2vec_cli", "watch", str(landing), "--store", str(store),
                                     *interval], cwd=REPO, env=env, stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, text=True, start_new_session=True)
        processes.append(watching)
        watch_log = TimestampedLines(watching)
    rows = []
    try:
        wait_for(lambda: watch_log.first("watching"), 120, "the watcher", interval=0.2)
        wait_for(lambda: any(serve_log.first(line) for line in READY), 180, "the served deployments")
        for i in range(args.landings):
            time.sleep(args.settle)  # a quiet server, as when a checkpoint lands minutes after the last run
            name = f"landed-{mode}-{i}"
            partial = save_random_policy(landing / f"{name}.pt.part", seed=seed + i)
            known = {r.id for r in triggered_runs(url)}
            landed = time.time()
            os.rename(partial, landing / f"{name}.pt")
            ranked = wait_for(lambda: ranked_at(store, name), 600, f"the ranking of {name}", interval=0.2)
            run = wait_for(lambda: [r for r in triggered_runs(url) if r.id not in known and r.end_time], 120,
                           "the flow run's end")[0]
            emitted = watch_log.first(f"{name}.pt")
            created, started, ended = (t.timestamp() for t in (run.created, run.start_time, run.end_time))
            rows.append({"landing → event emitted (watch scans)": emitted - landed,
                         "event → flow run created (trigger)": created - emitted,
                         "created → started (poll; a new process per run)": started - created,
                         "started → ranking in DuckDB": ranked - started,
                         "landing → ranking": ranked - landed,
                         "flow run (start → end)": ended - started})
            print(f"{name}: landing to ranking {ranked - landed:.1f} s", flush=True)
    finally:
        for process in processes:
            stop(process)
        if args.serve_log is not None:
            with args.serve_log.open("a") as out:
                out.writelines(f"{line}\n" for _, line in serve_log.lines)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=REPO / "configs" / "quickstart.toml")
    parser.add_argument("--landings", type=int, default=2, help="checkpoints landed one after another, per mode")
    parser.add_argument("--modes", nargs="+", default=["resident", "process-per-run"],
                        choices=["resident", "process-per-run", "resident-watch"],
                        help="`pi2vec serve` modes, run one after the other (resident-watch: `serve --watch`, "
                             "no watcher process and no event trigger)")
    parser.add_argument("--watch-interval", type=float, default=None, help="`pi2vec watch --interval` (default: its own)")
    parser.add_argument("--settle", type=float, default=0.0,
                        help="seconds to wait before each landing (after the evaluator is up, after the last run): "
                             "the server's event backlog of the run before drains (default 0: back to back)")
    parser.add_argument("--serve-log", type=Path, default=None, help="append `pi2vec serve`'s output to this file")
    parser.add_argument("--from-store", type=Path, default=None,
                        help="a copy of this store (one that ran --config) instead of a cold run first; "
                             "the base run then only reads its cache")
    args = parser.parse_args()
    columns = {}
    with tempfile.TemporaryDirectory(prefix="pi2vec-event-") as tmp:
        work = Path(tmp)
        store, landing, home = work / "store", work / "landing", work / "prefect-home"
        landing.mkdir()
        port = free_port()
        server = start_server(home, port=port)
        url = api_url(port=port)
        env = {**os.environ, "PREFECT_API_URL": url, "PREFECT_HOME": str(home)}
        common = ["--config", str(args.config), "--store", str(store), "--reports", str(work / "reports")]
        try:
            if args.from_store is not None:
                shutil.copytree(args.from_store, store, ignore=shutil.ignore_patterns("reports"))
            base = subprocess.run([sys.executable, "-m", "pi2vec_cli", "run", *common], cwd=REPO, env=env,
                                  capture_output=True, text=True)
            if base.returncode != 0:
                raise SystemExit(f"base run failed:\n{base.stdout[-2000:]}\n{base.stderr[-2000:]}")
            for k, mode in enumerate(args.modes):
                for i, row in enumerate(land(args, common, env, url, store, landing, mode, 9000 + 100 * k), 1):
                    columns[f"{mode}, landing {i}"] = row
        finally:
            stop(server)
    print(f"\nconfig: {args.config}; {args.landings} landing(s) per mode, one after another, "
          f"{args.settle:g} s apart after each run's end\n")
    print("| phase | " + " | ".join(columns) + " |\n|---|" + "---|" * len(columns))
    for phase in next(iter(columns.values())):
        print(f"| {phase} | " + " | ".join(f"{row[phase]:.1f}" for row in columns.values()) + " |")


if __name__ == "__main__":
    main()
