"""The resident evaluator: one warm process runs the deployments' flow runs in-process.

`pi2vec serve` registers the two deployments of deploy/serve.py with the server, as Prefect's
`serve` does. Prefect's runner then starts a new interpreter for every flow run, which imports
torch, Prefect and Metaworld again (8-10 s of the 33-35 s from a checkpoint landing to its rank,
docs/BENCHMARKS.md). Here the process that registered them claims each due run (Scheduled →
Pending, as the runner does) and executes it with Prefect's own flow engine in this process:
the dashboard shows the same flow runs, states and logs, the cache is the same, and the imports
are paid once. One run at a time: they share the store.

With a watched directory (`pi2vec serve --watch DIR`), the same process also scans it and, for each
checkpoint that lands, creates the "checkpoint landed" deployment's flow run itself and runs it at
once: no event travels through the server's trigger, whose backlog after a run cost 0-6 s of the
landing-to-rank path (docs/BENCHMARKS.md).
"""

from __future__ import annotations

import datetime
import time
from collections.abc import Callable
from pathlib import Path

from prefect import get_client
from prefect.exceptions import Abort
from prefect.flow_engine import run_flow
from prefect.logging import get_logger
from prefect.states import Pending
from prefect.utilities.engine import propose_state_sync

from deploy.serve import POLL_SECONDS, build_deployments, on_checkpoint
from deploy.watch import CheckpointWatcher
from flows.config import load_config
from flows.pipeline import pipeline
from tasks.training_processes import start_training_processes, use_training_processes

logger = get_logger("pi2vec.resident")


def register(config_path: str, store: str, reports_root: str | None, interval: float | None = None,
             cron: str | None = None) -> dict:
    """Apply both deployments (schedule and trigger included, unpaused as Prefect's runner leaves them);
    deployment id -> the flow it runs."""
    rerank, landed = build_deployments(config_path, store, reports_root, interval, cron)
    return {deployment.model_copy(update={"paused": False}).apply(): fn
            for deployment, fn in ((rerank, pipeline), (landed, on_checkpoint))}


def claim(client, flow_run) -> bool:
    """Move a scheduled run to Pending, as Prefect's runner does; False if another process took it."""
    try:
        return propose_state_sync(client, Pending(), flow_run_id=flow_run.id).is_pending()
    except Abort:
        return False


def run_due(client, flows: dict) -> int:
    """Claim and run, in this process and in start-time order, every run of ``flows``' deployments
    that is due now; returns how many ran. A failed run is logged and leaves the evaluator up."""
    due = client.get_scheduled_flow_runs_for_deployments(
        deployment_ids=list(flows), scheduled_before=datetime.datetime.now(datetime.timezone.utc))
    ran = 0
    for flow_run in sorted(due, key=lambda r: r.next_scheduled_start_time or r.expected_start_time):
        if not claim(client, flow_run):
            continue
        logger.info("running flow run %s (%s) in the resident process", flow_run.name, flow_run.id)
        state = run_flow(flows[flow_run.deployment_id], flow_run=client.read_flow_run(flow_run.id),
                         return_type="state")
        logger.info("flow run %s finished: %s", flow_run.name, state.name)
        ran += 1
    return ran


def create_landed_runs(client, watcher: CheckpointWatcher, deployment_id) -> int:
    """A flow run of ``deployment_id`` (the "checkpoint landed" one) for each checkpoint the watcher
    finds landed since its last scan, due now; returns how many were created."""
    landed = watcher.scan(persist=False)
    created = 0
    try:
        for item in landed:
            logger.info("landed: %s (%s)", item.path, item.sha256[:12])
            # the key makes a retried or repeated request return the same run, not a second one
            flow_run = client.create_flow_run_from_deployment(
                deployment_id, parameters={"checkpoint": str(item.path.resolve())}, name=f"landed-{item.path.stem}",
                tags=["pi2vec.checkpoint.landed"], idempotency_key=f"pi2vec.checkpoint.landed.{item.sha256}")
            logger.info("flow run %s created for %s", flow_run.name, item.path.name)
            created += 1
    except Exception as error:  # the server is away: offer the rest again on the next scan, keep serving
        logger.warning("could not create the flow run of %s (%s): trying again on the next scan",
                       landed[created].path, error)
        watcher.forget(landed[created:])
    if created:
        watcher.save()
    return created


def watcher_for(directory: str | Path | None, store: str) -> CheckpointWatcher | None:
    """The watcher of ``directory`` (None: no directory), with `pi2vec watch`'s state file in the store."""
    return None if directory is None else CheckpointWatcher(directory, Path(store) / "watch-state.json")


def serve_resident(config_path: str, store: str, reports_root: str | None, interval: float | None = None,
                   cron: str | None = None, poll_seconds: float = POLL_SECONDS,
                   keep_going: Callable[[], bool] = lambda: True, watch: str | Path | None = None) -> None:
    """Register the deployments, then run what they schedule or trigger (and, with ``watch``, what lands
    in that directory) until ``keep_going()`` is false (or the process is stopped)."""
    watcher = watcher_for(watch, store)  # a missing directory fails before anything is registered
    flows = register(config_path, store, reports_root, interval, cron)
    landed_deployment = next(i for i, fn in flows.items() if fn is on_checkpoint)
    use_training_processes(method=load_config(config_path).successor.method)
    start_training_processes()  # warm before the first landing: its ψ would wait for the workers' imports
    logger.info("resident evaluator serving %d deployments; polling every %.1f s%s", len(flows), poll_seconds,
                f"; watching {watch}" if watcher else "")
    with get_client(sync_client=True) as client:
        while keep_going():
            if watcher is not None:
                create_landed_runs(client, watcher, landed_deployment)
            if not run_due(client, flows):
                time.sleep(poll_seconds)
