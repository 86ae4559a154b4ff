"""Report task: files under reports/<run>/ and the same table as Prefect artifacts."""

from __future__ import annotations

from prefect import task
from prefect.artifacts import create_markdown_artifact, create_table_artifact
from prefect.context import TaskRunContext

from storage.reports import HEADERS, markdown, results_table, write_report
from tasks.common import artifact_key


@task(name="report")
def report(reports_root: str, run_id: str, evaluation: dict) -> str:
    directory = write_report(reports_root, run_id, evaluation)
    if TaskRunContext.get() is None:  # called as report.fn(): files only
        return str(directory)
    setting = evaluation["setting"]
    create_markdown_artifact(markdown(run_id, evaluation), key=artifact_key(setting, "report"),
                             description=f"pi2vec run {run_id}")
    create_table_artifact(
        [dict(zip(("representation", *(h for _, h in HEADERS)), row)) for row in results_table(evaluation)],
        key=artifact_key(setting, "metrics"), description="cross-validated metrics",
    )
    if evaluation["ranking"]:
        columns = ("name", "predicted_return", "gp_mean", "gp_low", "gp_high", "warning", "representation")
        create_table_artifact([{c: r.get(c) for c in columns} for r in evaluation["ranking"]],
                              key=artifact_key(setting, "ranking"), description="predicted ranking")
    return str(directory)
