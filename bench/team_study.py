"""Camera settings with a team's data and a zoo of several families: ψ variants × answer rules (issue 22 item 5).

    .venv/bin/python bench/team_study.py [--split 2026-12-22|corner2|corner3] [--settings assembly-v3@corner ...] [--arms mlp lstd]
                                         [--answers best-joined best-with-estimates] [--store bench-store/team-study]
                                         [--episodes 30] [--horizon 500] [--table]

Per setting <task>@<camera>:
  1. logs   --episodes × --horizon steps of <task> seen from <camera> at 64 px: the scripted expert
            at 6 action-noise levels (0 … 2, the last near random), as many episodes each; the
            noise-free ones marked as demonstrations. Written in our Parquet layout and imported as
            `team-<task>-<camera>` (bench/team_logs.py; what `pi2vec import parquet` does).
  2. zoo    TeamZooConfig's 12 members (pi2vec_domains/metaworld/camera_zoo.py): two architectures,
            two demonstration sets that are not in the logs, fine-tunes across them, degraded copies
            of a good member, an untrained net.
  3. truth  3 seeded rollouts of 150 steps per member, rendering the camera, into the sidecars.
  4. arms   the pipeline per ψ arm (mlp: the `fast` preset capped at 2,500 steps, the camera
            study's; lstd: the `lstd` preset, whose FQE is LSTD-Q; lstd10 / lstd100: it with ridge
            10 / 100) × answer rule, in one store: the logs' φ, the policies' actions and action MSE
            are computed once.
Every part resumes from the store. Each arm's evaluation is kept as
<store>/team-study/<task>-<camera>-<arm>-<answer>.json; --table prints the tables of what has run:
per setting, then the means over the decide and the report settings of --split (docs/RESULTS.md:
"2026-12-22", the first split, written before any figure of this script; "corner2", the split of
the best-with-estimates rule, written before any figure of its settings; "corner3", both rules
held to the baselines' test), and the split's decision.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import json
import time
from pathlib import Path

import numpy as np
from study_common import measure_zoo, run_setting
from team_logs import write_team_logs

from deploy.server import prefect_api
from pi2vec_core.study import ACTION_MSE, ACTIONS, FQE
from pi2vec_domains.metaworld.camera_zoo import TeamZooConfig, make_team_zoo

RESOLUTION = 64
NOISE_LEVELS = (0.0, 0.1, 0.3, 0.6, 1.0, 2.0)
ARMS = {"mlp": {"preset": "fast", "max_steps": 2_500}, "lstd": {"preset": "lstd", "lstd_ridge": 1.0},
        "lstd10": {"preset": "lstd", "lstd_ridge": 10.0}, "lstd100": {"preset": "lstd", "lstd_ridge": 100.0}}
# Each split as written in docs/RESULTS.md before its figures: the settings that decide, those that only
# report, the answer rule that challenges best-joined there, and the ψ arm it is judged with (None: the
# split also decides the ψ, between the arms).
SPLITS = {
    "2026-12-22": {"decide": ("assembly-v3@corner", "assembly-v3@topview", "button-press-v3@corner",
                              "button-press-v3@topview"),
                   "report": ("bin-picking-v3@corner", "drawer-open-v3@corner", "door-open-v3@corner"),
                   "challenger": "best-with-baselines", "psi": None},
    "corner2": {"decide": ("assembly-v3@corner2", "button-press-v3@corner2"),
                "report": ("door-open-v3@corner2", "bin-picking-v3@corner2"),
                "challenger": "best-with-estimates", "psi": "mlp"},
    # both rules held to the baselines' test: the challenger wins on a higher criterion and no more failures
    "corner3": {"decide": ("assembly-v3@corner3", "button-press-v3@corner3"), "report": ("door-open-v3@corner3",),
                "challenger": "best-with-estimates", "psi": "mlp", "symmetric": True},
}
BASELINES = (ACTIONS, ACTION_MSE, FQE)
ANSWER_PREFIX = "π2vec answer"


def arm_config(dataset: str, checkpoints: list[str], arm: str, answer: str) -> dict:
    return {
        "dataset": {"imported": dataset},
        "zoo": {"enabled": False},
        "encoders": [{"name": "state"},
                     {"name": "random", "model": "resnet18", "image_size": RESOLUTION, "batch_size": 64}],
        "features": {"pca_components": 16, "variants": ["phi", "delta"]},
        "successor": dict(ARMS[arm]),
        "evaluation": {"folds": 3, "repeats": 10, "seed": 0, "canonical_seed": 0, "fqe": True, "offline": False,
                       "answer": answer},
        "checkpoints": checkpoints,
    }


@contextlib.contextmanager
def setting_lock(work: Path, setting: str):
    """One process at a time renders a setting's logs and builds its zoo (see --prepare-only)."""
    path = work / "locks" / setting
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        yield


def prepare_setting(setting: str, work: Path, episodes: int, horizon: int) -> tuple[Path, list[str], dict]:
    """Logs rendered, zoo built and measured; returns the logs, the checkpoints and each part's seconds."""
    task, camera = setting.split("@")
    cost = {}
    logs = work / "logs" / f"{task}-{camera}-{episodes}x{horizon}"
    with setting_lock(work, setting):
        started = time.perf_counter()
        if not (logs / "steps.parquet").is_file():
            write_team_logs(logs, task, camera, RESOLUTION, episodes, horizon, NOISE_LEVELS, seed=5_000)
        cost["logs"] = time.perf_counter() - started
        started = time.perf_counter()
        paths = make_team_zoo(TeamZooConfig(task=task, camera=camera, resolution=RESOLUTION),
                              work / "zoo" / f"{task}-{camera}")
        cost["zoo"] = time.perf_counter() - started
        started = time.perf_counter()
        measure_zoo(paths, task, 3, 150)
        cost["truth"] = time.perf_counter() - started
        # each part's cost from the process that did it (a resumed part costs ~0 s)
        kept = work / "parts" / f"{setting}.json"
        kept.parent.mkdir(exist_ok=True)
        before = json.loads(kept.read_text()) if kept.exists() else {}
        kept.write_text(json.dumps({k: round(max(v, before.get(k, 0))) for k, v in cost.items()}))
    return logs, [str(p) for p in paths], cost


TAG = ""  # --tag: results of a later code version kept beside the first ones


def result_path(work: Path, setting: str, arm: str, answer: str) -> Path:
    return work / f"{setting.replace('@', '-')}-{arm}-{answer}{TAG}.json"


def study(args: argparse.Namespace, work: Path) -> None:
    from storage.importers import import_dataset

    (work / "locks").mkdir(parents=True, exist_ok=True)
    for setting in args.settings:
        pending = [(arm, answer) for arm in args.arms for answer in args.answers
                   if not result_path(work, setting, arm, answer).exists()]
        if not pending:
            continue
        logs, checkpoints, cost = prepare_setting(setting, work, args.episodes, args.horizon)
        if args.prepare_only:
            continue
        dataset = "team-" + setting.replace("@", "-")
        import_dataset(args.store, "parquet", str(logs), dataset, lambda rows, seconds: None)
        for arm, answer in pending:
            started = time.perf_counter()
            name = result_path(work, setting, arm, answer).stem
            evaluation = run_setting(name, arm_config(dataset, checkpoints, arm, answer), args.store, work)
            cost[f"{arm} {answer}{TAG}"] = time.perf_counter() - started
            print(f"[{setting}] {arm} {answer}: {time.perf_counter() - started:.0f} s", flush=True)
            del evaluation
        record_costs(work, setting, cost)


def record_costs(work: Path, setting: str, cost: dict[str, float]) -> None:
    """Merge one setting's part costs into costs.json, re-read under a lock: a second process on the
    store (--prepare-only, another answer rule) keeps its entries. The run that did the work keeps
    its figure (a resumed part costs ~0 s)."""
    path = work / "costs.json"
    with (work / "locks").joinpath("costs").open("w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        costs = json.loads(path.read_text()) if path.exists() else {}
        before = costs.get(setting, {})
        costs[setting] = {**before, **{k: round(max(v, before.get(k, 0))) for k, v in cost.items()}}
        path.write_text(json.dumps(costs, indent=1))


def summary(evaluation: dict) -> dict[str, dict[str, tuple[float, float, float]]]:
    """representation -> metric -> (mean, low, high) over the CV repeats."""
    return {r["representation"]: {m: (v["mean"], v.get("low", np.nan), v.get("high", np.nan))
                                  for m, v in r.items() if isinstance(v, dict) and "mean" in v}
            for r in evaluation["rows"]}


def setting_table(work: Path, setting: str, arms, answers) -> dict[str, dict[str, tuple[float, float, float]]] | None:
    """One setting's rows of interest, named '<row> [arm]' (baselines that do not depend on ψ once)."""
    out = {}
    for arm in arms:
        for answer in answers:
            path = result_path(work, setting, arm, answer)
            if not path.exists():
                continue
            rows = summary(json.loads(path.read_text()))
            for name, metrics in rows.items():
                if name.startswith(ANSWER_PREFIX):
                    out[f"answer {answer} [{arm}]"] = metrics
                elif name in (ACTIONS, ACTION_MSE):
                    out[name] = metrics
                elif name == FQE:
                    out[f"{FQE} [{arm}]"] = metrics
                elif name.startswith("π2vec "):
                    out[f"{name} [{arm}]"] = metrics
    return out or None


def fmt(value: tuple[float, float, float]) -> str:
    mean, low, high = value
    return f"{mean:.3f}" if not np.isfinite(low) else f"{mean:.3f} ± {(high - low) / 2:.3f}"


def print_tables(args: argparse.Namespace, work: Path) -> None:
    split = SPLITS[args.split]
    tables = {s: setting_table(work, s, args.arms, args.answers) for s in args.settings}
    metrics = ("spearman", "regret_at_1", "nmae", "pearson", "mmrv")
    for setting, rows in tables.items():
        if rows is None:
            continue
        returns = ""
        for arm in args.arms:
            path = result_path(work, setting, arm, args.answers[0])
            if path.exists():
                values = np.array(json.loads(path.read_text())["values"])
                returns = f"{len(values)} policies, return {values.mean():.0f} ± {values.std():.0f}"
                break
        print(f"\n### {setting} ({returns})\n")
        print("| row | " + " | ".join(metrics) + " |\n|---|" + "---|" * len(metrics))
        for name, row in rows.items():
            print(f"| {name} | " + " | ".join(fmt(row[m]) if m in row else "n/a" for m in metrics) + " |")
    for group in ("decide", "report"):
        settings = split[group]
        present = [tables[s] for s in settings if tables.get(s)]
        if not present:
            continue
        names = list(dict.fromkeys(n for rows in present for n in rows))
        print(f"\n### mean over the {group} settings run ({len(present)} of {len(settings)})\n")
        print("| row | ρ | regret@1 | ρ − regret@1 | settings |\n|---|---|---|---|---|")
        for name in names:
            have = [rows[name] for rows in present if name in rows]
            rho = np.mean([r["spearman"][0] for r in have])
            regret = np.mean([r["regret_at_1"][0] for r in have])
            print(f"| {name} | {rho:.3f} | {regret:.3f} | {rho - regret:.3f} | {len(have)} |")
    print_decision(tables, split)


def below_baselines(rows: dict, answer_row: str, arm: str) -> list[str]:
    """Where ``answer_row`` is below the best baseline by more than its own interval (ρ or regret@1)."""
    answer = rows[answer_row]
    baselines = [rows[n] for n in (ACTIONS, ACTION_MSE, f"{FQE} [{arm}]") if n in rows]
    out = []
    if not baselines:
        return ["no baseline rows"]

    def half(value):  # a row without an interval is held to its mean
        return float(np.nan_to_num((value[2] - value[1]) / 2))

    rho, best_rho = answer["spearman"][0], max(b["spearman"][0] for b in baselines)
    if rho < best_rho - half(answer["spearman"]):
        out.append(f"ρ {rho:.3f} < {best_rho:.3f}")
    regret, best_regret = answer["regret_at_1"][0], min(b["regret_at_1"][0] for b in baselines)
    if regret > best_regret + half(answer["regret_at_1"]):
        out.append(f"regret@1 {regret:.3f} > {best_regret:.3f}")
    return out


def print_decision(tables: dict, split: dict) -> None:
    """The rule written in docs/RESULTS.md before the numbers, applied to the split's decide settings."""
    decide, challenger = split["decide"], split["challenger"]
    present = {s: tables[s] for s in decide if tables.get(s)}
    if len(present) < len(decide):
        print(f"\ndecision: {len(present)} of {len(decide)} decide settings have run; no decision yet")
        return

    def criterion(row: str) -> float | None:
        if not all(row in rows for rows in present.values()):
            return None
        return float(np.mean([rows[row]["spearman"][0] - rows[row]["regret_at_1"][0] for rows in present.values()]))

    default = "answer best-joined [{}]"
    arm = split["psi"]
    if arm is None:
        mlp, lstd = criterion(default.format("mlp")), criterion(default.format("lstd"))
        if mlp is None or lstd is None:
            print("\ndecision: both ψ arms with best-joined are needed")
            return
        arm = "lstd" if lstd >= mlp else "mlp"
        print(f"\ndecision, ψ: best-joined's mean ρ − regret@1 is {mlp:.3f} with mlp and {lstd:.3f} with lstd: {arm}")
    joined, challenging = criterion(default.format(arm)), criterion(f"answer {challenger} [{arm}]")
    if joined is None or challenging is None:
        print(f"\ndecision, answer: best-joined and {challenger} [{arm}] must both have run")
        return
    def failures_of(rule: str) -> dict[str, list[str]]:
        failures = {s: below_baselines(rows, f"answer {rule} [{arm}]", arm) for s, rows in present.items()}
        return {s: f for s, f in failures.items() if f}

    failures, joined_failures = failures_of(challenger), failures_of("best-joined")
    if split.get("symmetric"):
        chosen = challenger if challenging > joined and len(failures) <= len(joined_failures) else "best-joined"
    else:
        chosen = challenger if challenging > joined and not failures else "best-joined"
    print(f"decision, answer [{arm}]: best-joined {joined:.3f}, {challenger} {challenging:.3f}; "
          f"below a baseline beyond its interval: {challenger} on {failures or 'none'}, best-joined on "
          f"{joined_failures or 'none'} ({'symmetric' if split.get('symmetric') else 'challenger only'}): {chosen}")
    for setting, rows in present.items():
        print(f"  {setting}: the chosen answer below a baseline: "
              f"{below_baselines(rows, f'answer {chosen} [{arm}]', arm) or 'no'}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--split", default="2026-12-22", choices=list(SPLITS),
                        help="the decide / report split (docs/RESULTS.md) whose settings, tables and decision to use")
    parser.add_argument("--settings", nargs="+", help="default: the split's decide and report settings")
    parser.add_argument("--arms", nargs="+", default=list(ARMS), choices=list(ARMS))
    parser.add_argument("--answers", nargs="+", help="default: best-joined and the split's challenger")
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--horizon", type=int, default=500)
    parser.add_argument("--store", type=Path, default=Path("bench-store/team-study"))
    parser.add_argument("--table", action="store_true", help="print the tables of what has run, run nothing")
    parser.add_argument("--tag", default="", help="suffix of the result files (a rerun of the evaluation with "
                        "other code, kept beside the first results; --table reads the tagged ones)")
    parser.add_argument("--prepare-only", action="store_true",
                        help="render the logs, build and measure the zoos, touch no store (single-threaded: "
                             "a second process can prepare the next settings while a pipeline runs)")
    args = parser.parse_args()
    split = SPLITS[args.split]
    args.settings = args.settings or [*split["decide"], *split["report"]]
    args.answers = args.answers or ["best-joined", split["challenger"]]
    global TAG
    TAG = f"-{args.tag}" if args.tag else ""
    work = args.store / "team-study"
    work.mkdir(parents=True, exist_ok=True)
    if args.prepare_only:
        return study(args, work)
    if not args.table:
        with prefect_api():
            study(args, work)
    print_tables(args, work)


if __name__ == "__main__":
    main()
