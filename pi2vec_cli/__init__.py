"""The `pi2vec` command line: the composition root, on top of every layer (DESIGN.md)."""

import os

# This product runs on closed networks: Prefect's telemetry would only log failed sends.
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
