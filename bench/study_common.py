"""Shared by the study and ablation scripts: configs per scale, running one setting, tables."""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
# The study calls the flow in-process: without PREFECT_API_URL, Prefect's own temporary server
# starts, and on a cold machine it needs longer than Prefect's 20 s default.
os.environ.setdefault("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", "300")

from flows.pipeline import pipeline  # noqa: E402
from pi2vec_core.evaluation import METRICS  # noqa: E402
from pi2vec_core.reporting import HEADERS  # noqa: E402
from pi2vec_core.study import JOINED  # noqa: E402

TASKS = ("assembly-v3", "button-press-v3", "bin-picking-v3", "drawer-open-v3")

# What these 2-core machines run in the default benchmark set, and the paper's own settings.
SCALES = {
    "default": {
        "dataset": {"episodes_per_task": 12, "horizon": 100, "resolution": 96, "action_noise": 0.3},
        "random_model": "resnet18", "image_size": 96, "pca_components": 16,
        # The `fast` preset (MLP 256-256, ≤ 5,000 steps, early stopping): bench/psi_presets.py
        # measured it at 4.4 s per policy, ρ 0.86, against ρ 0.65 for the quickstart's budget.
        "successor": {"preset": "fast"},
    },
    "paper": {  # days on 2 CPU cores (docs/RESULTS.md); hours on one GPU
        "dataset": {"episodes_per_task": 50, "horizon": 500, "resolution": 224, "action_noise": 0.3},
        "random_model": "resnet50", "image_size": 224, "pca_components": 0,  # 0: no PCA
        "successor": {"preset": "paper"},
    },
}


def toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    raise TypeError(f"no TOML form for {value!r}")


def toml_text(sections: dict) -> str:
    """TOML of {section: {key: value}} where a list of dicts becomes an array of tables."""
    lines = []
    for section, body in sections.items():
        tables = body if isinstance(body, list) else [body]
        for table in tables:
            lines.append(f"[[{section}]]" if isinstance(body, list) else f"[{section}]")
            lines += [f"{k} = {toml_value(v)}" for k, v in table.items() if v is not None]
            lines.append("")
    return "\n".join(lines)


def setting_config(task: str, scale: str, cameras=("corner", "corner2", "topview"), weights: dict | None = None,
                   dataset: dict | None = None, evaluation: dict | None = None,
                   checkpoints: list[str] | None = None) -> dict:
    """One task's pipeline config at ``scale``; ``weights``: encoder name -> checkpoint path (clip, vit)."""
    s = SCALES[scale]
    encoders = [{"name": "state"},
                {"name": "random", "model": s["random_model"], "image_size": s["image_size"], "batch_size": 64}]
    for name, path in (weights or {}).items():
        encoders.append({"name": name, "weights": str(path), "batch_size": 64})
    return {
        "dataset": {"tasks": [task], "cameras": list(cameras), "seed": 0, **s["dataset"], **(dataset or {})},
        "ground_truth": {"episodes": 5, "seed": 0, "max_episode_steps": 500},
        "encoders": encoders,
        "features": {"pca_components": s["pca_components"], "variants": ["phi", "delta"]},
        "successor": dict(s["successor"]),
        "evaluation": {"folds": 3, "repeats": 10, "seed": 0, "canonical_seed": 0, "fqe": True, "offline": True,
                       **(evaluation or {})},
        "checkpoints": list(checkpoints or []),
    }


def measure_zoo(paths: list[Path], task: str, episodes: int, horizon: int) -> None:
    """Ground truth into each member's sidecar (skipped for members already measured)."""
    from pi2vec_domains.metaworld.collection import MetaworldSimulator

    simulator = MetaworldSimulator(task)
    for path in paths:
        sidecar = path.with_suffix(".json")
        values = json.loads(sidecar.read_text())
        if "measured_return" in values:
            continue
        measured = simulator.measure(str(path), episodes, 0, horizon)
        values.update(measured_return=measured["mean_return"], episode_returns=measured["episode_returns"],
                      success_rate=measured["success_rate"], rollout={"episodes": episodes, "horizon": horizon})
        sidecar.write_text(json.dumps(values, indent=1, sort_keys=True))


def save_random_policy(path: Path, seed: int) -> str:
    """A TorchScript untrained MLP policy made like the zoo's random members (seed 10_000 + ``seed``)."""
    import torch

    from pi2vec_domains.metaworld.envs import OBSERVATION_DIM
    from pi2vec_core.seeding import seeded
    from pi2vec_domains.metaworld.zoo import MLPPolicy, ZooConfig

    net = seeded(10_000 + seed,
                 lambda: MLPPolicy(ZooConfig().hidden, np.zeros(OBSERVATION_DIM), np.ones(OBSERVATION_DIM)))
    torch.jit.save(torch.jit.script(net.eval()), str(path))
    return str(path)


def run_setting(name: str, config: dict, store: Path, work: Path, dask_workers: int | None = None) -> dict:
    """Run the pipeline on one config; return its evaluation plus timing and task counts.

    ``dask_workers``: train ψ in a LocalCluster of that many processes (no GIL shared between
    trainings; the results and cache keys are the same as with threads)."""
    path = work / f"{name}.toml"
    checkpoints = config.pop("checkpoints", [])
    text = (f"checkpoints = {toml_value(checkpoints)}\n\n" if checkpoints else "") + toml_text(config)
    path.write_text(text)
    started = time.perf_counter()
    result = pipeline(config_path=str(path), store=str(store), reports_root=str(work / "reports"),
                      dask_workers=dask_workers)
    seconds = time.perf_counter() - started
    ran = sum(c.get("Completed", 0) for c in result["task_states"].values())
    print(f"[{name}] {seconds:.0f} s, {ran} tasks run, failures: {result['failures'] or 'none'}", flush=True)
    out = {"name": name, "seconds": seconds, "tasks_run": ran, "dataset_key": result["dataset"]["key"],
           "dataset_path": result["dataset"]["path"],
           **result["evaluation"]}
    (work / f"{name}.json").write_text(json.dumps(out, indent=1))
    return out


def row_means(evaluation: dict) -> dict[str, dict[str, float]]:
    """representation -> metric -> mean over the CV repeats."""
    return {r["representation"]: {m: r[m]["mean"] for m in METRICS if m in r} for r in evaluation["rows"]}


def setting_rows(heading: str, evaluation: dict) -> dict[str, dict[str, float]]:
    """Print one setting's table under ``heading``; return its row means plus the paper's BEST-φ row."""
    rows = row_means(evaluation)
    print(f"\n### {heading}\n")
    print("| representation | NMAE | Spearman | regret@1 |\n|---|---|---|---|")
    for name, metrics in rows.items():
        print(f"| {name} | " + " | ".join(f"{metrics[m]:.3f}" for m in metrics) + " |")
    rows["π2vec BEST-φ (paper's: best per setting on test folds)"] = oracle_best_phi(rows)
    return rows


def oracle_best_phi(rows: dict[str, dict[str, float]]) -> dict[str, float]:
    """The paper's BEST-φ: the π2vec encoder with the lowest regret@1 in this setting (chosen on test folds)."""
    candidates = {k: v for k, v in rows.items()
                  if k.startswith("π2vec ") and "BEST" not in k and not k.startswith("π2vec answer") and JOINED not in k}
    return min(candidates.values(), key=lambda v: v["regret_at_1"])


def average_table(per_setting: list[dict[str, dict[str, float]]]) -> str:
    """Markdown: mean ± 1.96 s.e. over settings of each representation's metrics (paper's Table 2 form)."""
    names = list(dict.fromkeys(n for rows in per_setting for n in rows))
    lines = ["| representation | " + " | ".join(HEADERS[m] for m in METRICS) + " | settings |",
             "|---|" + "---|" * (len(METRICS) + 1)]
    for name in names:
        present = [rows[name] for rows in per_setting if name in rows]
        cells = []
        for metric in METRICS:
            values = np.array([r[metric] for r in present if metric in r])  # settings run before a metric existed
            if len(values) == 0:
                cells.append("n/a")
                continue
            half = 1.96 * values.std(ddof=1) / np.sqrt(len(values)) if len(values) > 1 else 0.0
            cells.append(f"{values.mean():.3f} ± {half:.3f}")
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {len(present)} |")
    return "\n".join(lines)


def returns_line(evaluation: dict) -> str:
    values = np.array(evaluation["values"])
    return f"{len(values)} policies, return {values.mean():.0f} ± {values.std():.0f} ({values.std() / values.mean():.0%})"


def training_data(store: Path, task: str = "assembly-v3", encoder_name: str = "random") -> dict:
    """The study's data for one task (computed, or cached): φ per view, PCA φ, dataset, π(s), returns."""
    from pi2vec_core.encoders import EncoderConfig
    from pi2vec_domains.registry import policy_identity
    from pi2vec_domains.metaworld.zoo import ZooConfig
    from storage.arrays import read_matrix
    from storage.datasets import read_steps
    from storage.zoo import read_zoo, zoo_directory
    from tasks.features import features_directory

    config = setting_config(task, "default")
    work = store / "study-default"
    work.mkdir(parents=True, exist_ok=True)
    evaluation = run_setting(task, config, store, work)
    key = evaluation["dataset_key"]
    encoder = next(e for e in config["encoders"] if e["name"] == encoder_name)
    directory = features_directory(str(store), key, EncoderConfig(**encoder).to_dict())
    views = [read_matrix(directory / f"{v}.parquet", "phi") for v in config["dataset"]["cameras"]]
    # Ids from the zoo's files: the catalog's policies table is keyed by id alone across tasks.
    references = {m.name: m.reference for m in read_zoo(zoo_directory(store, ZooConfig(task=task)))}
    ids = [policy_identity(references[name]) for name in evaluation["names"]]
    return {
        "steps": read_steps(evaluation["dataset_path"]),
        "phi_full": sum(views),
        "phi_pca": read_matrix(next(directory.glob("phi-pca*.parquet")), "phi"),
        "policy_actions": np.stack([read_matrix(store / "actions" / p / f"{key}.parquet", "action") for p in ids]),
        "values": np.array(evaluation["values"]),
        "names": evaluation["names"],
    }
