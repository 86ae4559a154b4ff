"""flows package: the pipeline DAG (the CLI is pi2vec_cli, on top)."""

import os

# This product runs on closed networks: Prefect's telemetry would only log failed sends.
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
