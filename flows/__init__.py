"""flows package: the pipeline DAG and the pi2vec CLI."""

import os

# This product runs on closed networks: Prefect's telemetry would only log failed sends.
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
