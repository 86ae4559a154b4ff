"""Progress of long loops, in the terminal (task logger) and as a Prefect progress artifact."""

from __future__ import annotations

import logging
import re

from prefect import get_run_logger
from prefect.artifacts import create_progress_artifact, update_progress_artifact
from prefect.context import TaskRunContext


def task_logger() -> logging.Logger | logging.LoggerAdapter:
    """The task run's logger (terminal and dashboard); a module logger when called through task.fn()."""
    return get_run_logger() if TaskRunContext.get() is not None else logging.getLogger("pi2vec.tasks")


class Progress:
    """Call ``update(done, total)``; reports at most every 10% to keep the server quiet."""

    def __init__(self, label: str, total: int, unit: str):
        self.unit, self.total, self._reported = unit, max(total, 1), -1
        self._artifact = None
        if TaskRunContext.get() is not None:  # also usable through task.fn() in tests
            key = re.sub(r"[^a-z0-9-]+", "-", label.lower()).strip("-")[:60]
            self._artifact = create_progress_artifact(0.0, key=key, description=f"{label}: {unit}")

    def update(self, done: int, total: int | None = None) -> None:
        total = total or self.total
        percent = int(100 * done / max(total, 1))
        if percent // 10 == self._reported // 10 and done != total:
            return
        self._reported = percent
        if self._artifact is not None:
            update_progress_artifact(self._artifact, float(percent))
            get_run_logger().info("%d/%d %s", done, total, self.unit)
