"""Plain-text result tables in the paper's format (rows = representations)."""

from __future__ import annotations

from collections.abc import Mapping

from pi2vec_core.evaluation import METRICS, CVResult

HEADERS = {"nmae": "NMAE ↓", "spearman": "Spearman ρ ↑", "regret_at_1": "regret@1 ↓", "pearson": "Pearson r ↑",
           "mmrv": "MMRV ↓"}


def format_cell(result: CVResult, metric: str) -> str:
    summary = result.summary[metric]
    if summary.folds == 0:
        return "n/a"
    if summary.folds == 1:
        return f"{summary.mean:.3f}"
    return f"{summary.mean:.3f} ± {summary.half_width:.3f}"


def markdown_table(results: Mapping[str, CVResult]) -> str:
    """A Markdown table: one row per representation, mean ± 95% half-interval per metric."""
    lines = [
        "| representation | " + " | ".join(HEADERS[m] for m in METRICS) + " |",
        "|---|" + "---|" * len(METRICS),
    ]
    for name, result in results.items():
        lines.append(f"| {name} | " + " | ".join(format_cell(result, m) for m in METRICS) + " |")
    return "\n".join(lines)
