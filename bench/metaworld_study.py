"""The paper's Metaworld study: four tasks, three views, 12 policies each, every representation.

    .venv/bin/python bench/metaworld_study.py [--scale default|paper] [--clip W] [--vit W] [--store DIR]

One pipeline run per task (the three views summed into φ, our product's default), in one
store, so a rerun is all cache hits and the ablations reuse the datasets, zoos and ψ. Prints
each task's table, then the average over tasks in the form of the paper's Table 2, with the
paper's BEST-φ (best encoder per setting by regret@1, chosen on the test folds) beside ours
(chosen by inner cross-validation on training policies only).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from study_common import SCALES, TASKS, average_table, returns_line, run_setting, setting_config, setting_rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scale", choices=sorted(SCALES), default="default")
    parser.add_argument("--tasks", nargs="+", default=list(TASKS))
    parser.add_argument("--clip", help="open_clip checkpoint (adds CLIP / ΔCLIP)")
    parser.add_argument("--vit", help="timm ViT checkpoint (adds ViT / ΔViT)")
    parser.add_argument("--store", type=Path, default=Path("bench-store/study"))
    args = parser.parse_args()
    weights = {k: v for k, v in (("clip", args.clip), ("vit", args.vit)) if v}
    work = args.store / f"study-{args.scale}"
    work.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    per_task = []
    for task in args.tasks:
        evaluation = run_setting(task, setting_config(task, args.scale, weights=weights), args.store, work)
        per_task.append(setting_rows(f"{task}: {returns_line(evaluation)}", evaluation))
    print(f"\n### average over {len(per_task)} settings ({args.scale} scale, {time.perf_counter() - started:.0f} s)\n")
    print(average_table(per_task))
    (work / "summary.json").write_text(json.dumps(per_task, indent=1))


if __name__ == "__main__":
    main()
