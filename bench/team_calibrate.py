"""The held-out coverage of the 90% intervals on the team settings, as run and with `[selection] calibrate`.

    .venv/bin/python bench/team_calibrate.py [--arm lstd100] [--report-only]

For each of the eight settings of the ψ decision of 2026-12-25 (docs/RESULTS.md), copies the arm's
bench/team_study.py config with a `[selection] calibrate = true` section added and runs it on the same
store (`pi2vec run`; trainings are cache hits or cheap, the evaluation reruns), then prints, per
setting, the coverage each run's own held-out check recorded in the catalog (`metrics`, metric
"coverage") for the arm's run and for the calibrated one, and the pooled shares. ``--report-only``
reads what has run.
"""

from __future__ import annotations

import argparse
import subprocess
from pathlib import Path

import duckdb

REPO = Path(__file__).resolve().parents[1]
STORE = Path("bench-store/team-study-corner3")
TASKS = ("plate-slide-back-side", "plate-slide-back", "handle-pull-side", "push-wall", "disassemble",
         "pick-place", "pick-out-of-hole", "stick-push")
ANSWER = "best-of-all-with-estimates"


def calibrated_config(task: str, arm: str) -> Path:
    source = STORE / "team-study" / f"{task}-v3-corner3-{arm}-{ANSWER}.toml"
    target = STORE / "team-study" / "calibrated" / f"{task}-v3-corner3-{arm}cal.toml"
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(source.read_text() + "\n[selection]\ncalibrate = true\n")
    return target


def coverage(con, task: str, config_name: str) -> tuple[float, int, str] | None:
    rows = con.execute("select m.mean, m.folds, m.representation from metrics m join runs r using (run_id) "
                       "where m.metric = 'coverage' and r.status = 'completed' and r.task = ? "
                       "and (r.config->>'$.config_path') like ? order by r.started_at desc limit 1",
                       [f"team-{task}-v3-corner3@corner3", f"%{config_name}"]).fetchall()
    return rows[0] if rows else None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--arm", default="lstd100")
    parser.add_argument("--report-only", action="store_true")
    args = parser.parse_args()
    if not args.report_only:
        for task in TASKS:
            config = calibrated_config(task, args.arm)
            subprocess.run([str(REPO / ".venv" / "bin" / "pi2vec"), "run", "--config", str(config), "--store",
                            str(STORE), "--reports", str(STORE / "team-study" / "calibrated" / "reports")],
                           check=True, stdout=subprocess.DEVNULL)
    pooled = {"as run": [0.0, 0], "calibrated": [0.0, 0]}
    with duckdb.connect(str(STORE / "pi2vec.duckdb"), read_only=True) as con:
        for task in TASKS:
            cells = {"as run": coverage(con, task, f"-{args.arm}-{ANSWER}.toml"),
                     "calibrated": coverage(con, task, f"-{args.arm}cal.toml")}
            for name, cell in cells.items():
                if cell is not None:
                    pooled[name][0] += cell[0] * cell[1]
                    pooled[name][1] += cell[1]
            print(f"{task}: " + "; ".join(f"{name} {c[0]:.3f} of {c[1]} ({c[2]})" if c else f"{name} not run"
                                          for name, c in cells.items()))
    print("pooled: " + "; ".join(f"{name} {inside / count:.3f} of {count}" for name, (inside, count) in pooled.items()
                                 if count))


if __name__ == "__main__":
    main()
