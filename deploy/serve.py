"""Serve the pipeline as deployments: a scheduled re-rank and a "checkpoint landed" trigger.

    pi2vec serve --config configs/quickstart.toml --interval 3600

- ``pi2vec-pipeline/rerank``: the whole pipeline on a schedule (interval or cron); only what
  changed since the last run is recomputed, so a quiet store costs seconds.
- ``pi2vec-checkpoint-landed/on-checkpoint``: started by a ``pi2vec.checkpoint.landed`` event
  (emitted by ``pi2vec watch``) with the checkpoint path templated into its parameters; it
  registers the checkpoint and runs the pipeline, which trains only the new branch.
"""

from __future__ import annotations

from pathlib import Path

from prefect import flow, serve
from prefect.events.schemas.deployment_triggers import DeploymentEventTrigger

from deploy.watch import EVENT
from flows.pipeline import pipeline
from pi2vec_domains.checkpoint_files import checkpoint_file_problem
from storage.catalog import Catalog


@flow(name="pi2vec-checkpoint-landed")
def on_checkpoint(checkpoint: str, config_path: str, store: str, reports_root: str | None = None) -> dict:
    """Register ``checkpoint`` in the store and re-rank (only its branch trains)."""
    path = Path(checkpoint)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {checkpoint} from the event does not exist (moved or deleted?)")
    problem = checkpoint_file_problem(path)
    if problem:  # never registered, so never retried
        raise ValueError(f"not registered: {problem}")
    Catalog(store).register_checkpoint(str(path.resolve()))
    result = pipeline(config_path=config_path, store=store, reports_root=reports_root)
    return {"run_id": result["run_id"], "ranking": result["evaluation"]["ranking"],
            "failures": result["failures"], "task_states": result["task_states"]}


def build_deployments(config_path: str, store: str, reports_root: str | None = None, interval: float | None = None,
                      cron: str | None = None):
    """The two deployments; reports go to ``reports_root`` (default ``<store>/reports``), made absolute."""
    if interval is not None and cron is not None:
        raise ValueError("give either an interval or a cron schedule, not both")
    store = str(Path(store).resolve())
    parameters = {"config_path": str(Path(config_path).resolve()), "store": store,
                  "reports_root": str(Path(reports_root).resolve() if reports_root else Path(store) / "reports")}
    rerank = pipeline.to_deployment(
        name="rerank", parameters=parameters, interval=interval, cron=cron,
        description="Re-rank the store on a schedule (incremental: only changed branches run).",
    )
    landed = on_checkpoint.to_deployment(
        name="on-checkpoint", parameters=parameters,
        triggers=[DeploymentEventTrigger(
            name="checkpoint-landed", expect={EVENT}, match={"prefect.resource.id": "pi2vec.checkpoint.*"},
            parameters={"checkpoint": "{{ event.resource['pi2vec.checkpoint.path'] }}", **parameters},
        )],
        description="Register a checkpoint announced by `pi2vec watch`, run its branch, re-rank.",
    )
    return rerank, landed


POLL_SECONDS = 0.25  # how often the runner asks the server for triggered runs (Prefect's default: 10 s)


def serve_pipeline(config_path: str, store: str, reports_root: str | None, interval: float | None = None,
                   cron: str | None = None, poll_seconds: float = POLL_SECONDS) -> None:
    """Block serving both deployments; one flow run at a time (they share the store)."""
    serve(*build_deployments(config_path, store, reports_root, interval, cron), limit=1, query_seconds=poll_seconds)


if __name__ == "__main__":  # entry point of deploy/prefect.yaml's process worker and of `python -m deploy.serve`
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="configs/quickstart.toml")
    parser.add_argument("--store", default="pi2vec-store")
    parser.add_argument("--reports", default=None, help="default: <store>/reports")
    parser.add_argument("--interval", type=float, default=None)
    parser.add_argument("--cron", default=None)
    arguments = parser.parse_args()
    serve_pipeline(arguments.config, arguments.store, arguments.reports, arguments.interval, arguments.cron)
