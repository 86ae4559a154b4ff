"""The paper's setting on CPU: camera-policy zoos per (task, camera), then every representation.

    .venv/bin/python bench/camera_study.py [--tasks T ...] [--cameras C ...] [--episodes 3] [--store DIR]
                                           [--psi-steps 2500] [--clip W] [--vit W]

Per setting (default: the paper's 4 Metaworld tasks × 3 views = 12):
  1. zoo      12 CNN policies that see that camera and the state (pi2vec_domains/metaworld/
              camera_zoo.py): one BC family varied in width, data and steps, plus 2 untrained;
  2. truth    --episodes seeded rollouts of --horizon steps per member, rendering its camera
              (MetaworldSimulator), written into each member's sidecar as measured_return;
  3. pipeline a dataset of scripted demonstrations rendered from that camera at 64 px, the zoo as
              user checkpoints (no built-in zoo), encoders state and random ResNet-18: Actions,
              π2vec per encoder, BEST-φ, FQE, fully offline, in the setting `<task>@<camera>`;
              ψ with the fast preset capped at --psi-steps, trained in threads (or --dask-workers processes; slower here).
Every part resumes from the store (members, sidecar returns and cached pipeline tasks), so an
interrupted study picks up where it stopped; the cost of each part is printed and kept in
<store>/camera-study/summary.json. Then the average over settings in the paper's ± form.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from study_common import TASKS, average_table, measure_zoo, returns_line, run_setting, setting_config, setting_rows

from deploy.server import prefect_api
from pi2vec_domains.metaworld.camera_zoo import CameraZooConfig, make_camera_zoo

CAMERAS = ("corner", "corner2", "topview")
RESOLUTION = 64


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=list(TASKS))
    parser.add_argument("--cameras", nargs="+", default=list(CAMERAS))
    parser.add_argument("--episodes", type=int, default=3, help="ground-truth rollouts per member")
    parser.add_argument("--horizon", type=int, default=150, help="steps per ground-truth rollout")
    parser.add_argument("--psi-steps", type=int, default=2_500,
                        help="ψ/FQE step cap (the fast preset's 5,000 is reached only by Δ variants and FQE)")
    parser.add_argument("--dask-workers", type=int, default=0,
                        help="ψ training processes (0: the pipeline's threads)")
    parser.add_argument("--clip", help="open_clip checkpoint (adds CLIP / ΔCLIP)")
    parser.add_argument("--vit", help="timm ViT checkpoint (adds ViT / ΔViT)")
    parser.add_argument("--store", type=Path, default=Path("bench-store/camera-study"))
    parser.add_argument("--table", action="store_true",
                        help="print the tables of the settings already run (their JSON files) and run nothing")
    args = parser.parse_args()
    work = args.store / "camera-study"
    work.mkdir(parents=True, exist_ok=True)
    if args.table:
        return print_tables(args, work)
    with prefect_api():  # one server for this process and its Dask workers (else each starts its own)
        study(args, work)


def print_tables(args: argparse.Namespace, work: Path) -> None:
    per_setting = []
    for name in (f"{t}@{c}" for t in args.tasks for c in args.cameras):
        path = work / f"{name.replace('@', '-')}.json"
        if path.exists():
            evaluation = json.loads(path.read_text())
            per_setting.append(setting_rows(f"{name}: {returns_line(evaluation)}", evaluation))
    print(f"\n### average over {len(per_setting)} camera settings\n")
    print(average_table(per_setting))


def study(args: argparse.Namespace, work: Path) -> None:
    # a setting's cost is kept from the run that built it (a resumed run costs seconds)
    built = {s["setting"]: s["seconds"] for s in json.loads((work / "summary.json").read_text())} \
        if (work / "summary.json").exists() else {}
    summary, per_setting = [], []
    for task in args.tasks:
        for camera in args.cameras:
            name = f"{task}@{camera}"
            cost = {}
            started = time.perf_counter()
            paths = make_camera_zoo(CameraZooConfig(task=task, camera=camera, resolution=RESOLUTION),
                                    args.store / "camera-zoo" / name)
            cost["zoo"] = time.perf_counter() - started
            started = time.perf_counter()
            measure_zoo(paths, task, args.episodes, args.horizon)
            cost["truth"] = time.perf_counter() - started
            weights = {k: v for k, v in (("clip", args.clip), ("vit", args.vit)) if v}
            config = setting_config(task, "default", cameras=(camera,), checkpoints=[str(p) for p in paths],
                                    dataset={"resolution": RESOLUTION}, weights=weights)
            config["zoo"] = {"enabled": False}
            config["successor"]["max_steps"] = args.psi_steps
            for encoder in config["encoders"]:
                if encoder["name"] == "random":
                    encoder["image_size"] = RESOLUTION
            started = time.perf_counter()
            evaluation = run_setting(name.replace("@", "-"), config, args.store, work, args.dask_workers or None)
            cost["pipeline"] = time.perf_counter() - started
            seconds = json.dumps({k: round(v) for k, v in cost.items()})
            rows = setting_rows(f"{name}: {returns_line(evaluation)}; seconds {seconds}", evaluation)
            per_setting.append(rows)
            kept = {part: max(cost[part], built.get(name, {}).get(part, 0.0)) for part in cost}
            summary.append({"setting": name, "seconds": kept, "this_run_seconds": cost, "rows": rows})
            (work / "summary.json").write_text(json.dumps(summary, indent=1))
    print(f"\n### average over {len(per_setting)} camera settings\n")
    print(average_table(per_setting))


if __name__ == "__main__":
    main()
