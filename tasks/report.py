"""Report task: files under reports/<run>/ and the same table as Prefect artifacts."""

from __future__ import annotations

import re

from prefect import task
from prefect.artifacts import create_markdown_artifact, create_table_artifact
from prefect.context import TaskRunContext

from storage.reports import HEADERS, markdown, results_table, write_report


@task(name="report")
def report(reports_root: str, run_id: str, evaluation: dict) -> str:
    directory = write_report(reports_root, run_id, evaluation)
    if TaskRunContext.get() is None:  # called as report.fn(): files only
        return str(directory)
    key = re.sub(r"[^a-z0-9-]+", "-", f"pi2vec-{evaluation['setting']}".lower())
    create_markdown_artifact(markdown(run_id, evaluation), key=f"{key}-report", description=f"pi2vec run {run_id}")
    create_table_artifact(
        [dict(zip(("representation", *(h for _, h in HEADERS)), row)) for row in results_table(evaluation)],
        key=f"{key}-metrics", description="cross-validated metrics",
    )
    if evaluation["ranking"]:
        create_table_artifact(evaluation["ranking"], key=f"{key}-ranking", description="predicted ranking")
    return str(directory)
