"""The report's scatter page: fixed margins (now) against constrained layout + a tight bounding box (before).

    .venv/bin/python bench/report_speed.py [--rows 20] [--rounds 3]

A synthetic evaluation of ``--rows`` representations over 12 policies; both versions draw the same
panels into a PNG, alternating in one process. Prints CPU seconds per page (median) and the ratio.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import matplotlib.pyplot as plt  # noqa: E402

from storage import reports  # noqa: E402


def constrained_scatter(evaluation: dict, path: Path) -> None:
    """The page as drawn before 2026-12-17: a constrained layout, saved with a tight bounding box."""
    rows = [r for r in evaluation["rows"] if r["oof"]]
    columns = min(4, len(rows))
    lines = (len(rows) + columns - 1) // columns
    figure, axes = plt.subplots(lines, columns, figsize=(3.4 * columns, 3.3 * lines), squeeze=False,
                                layout="constrained")
    values = evaluation["values"]
    for axis, row in zip(axes.flat, rows):
        axis.scatter(values, row["oof"], s=14)
        axis.plot([min(values), max(values)], [min(values), max(values)], color="grey", linewidth=0.8)
        axis.set_title(row["representation"], fontsize=9)
        axis.set_xlabel("true return", fontsize=8)
        axis.set_ylabel("predicted (held out)", fontsize=8)
        axis.tick_params(labelsize=7)
    for axis in list(axes.flat)[len(rows):]:
        axis.axis("off")
    figure.suptitle(f"{evaluation['setting']}: predicted vs true", fontsize=10)
    figure.savefig(path, format="png", dpi=90, bbox_inches="tight")
    plt.close(figure)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=20)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    values = list(4000 * rng.random(12))
    evaluation = {"setting": "assembly-v3", "values": values,
                  "rows": [{"representation": f"π2vec Δrandom:resnet18 ⊕ Actions {i}", "scale": "return",
                            "oof": list(np.array(values) + 500 * rng.normal(size=12))} for i in range(args.rows)]}
    timings = {"fixed margins (now)": [], "constrained layout + tight box (before)": []}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.rounds):
            for label, draw in zip(timings, (reports.scatter_figure, constrained_scatter)):
                started = time.process_time()
                draw(evaluation, Path(tmp) / "scatter.png")
                timings[label].append(time.process_time() - started)
    for label, seconds in timings.items():
        print(f"{label:<42} {np.median(seconds):5.2f} CPU-s per page (median of {args.rounds})")
    now, before = (np.median(v) for v in timings.values())
    print(f"ratio {before / now:.1f}× ({args.rows} panels)")


if __name__ == "__main__":
    main()
