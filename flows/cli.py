"""The ``pi2vec`` command line."""

from __future__ import annotations

import os
import time
import warnings
from pathlib import Path

import numpy as np
import typer

from pi2vec_core.collection import DatasetConfig, rollout
from pi2vec_core.envs import DEFAULT_CAMERAS
from pi2vec_core.evaluation import RegressionConfig, cross_validate, score_predictions
from pi2vec_core.policies import load_policy
from pi2vec_core.reporting import markdown_table
from pi2vec_core.zoo import ZooConfig, make_zoo
from storage.datasets import read_manifest, write_dataset
from storage.zoo import read_zoo, write_zoo, zoo_directory

# Metaworld's experts warn on every clipped action; TorchScript is our documented checkpoint format.
warnings.filterwarnings("ignore", message=r"Constant\(s\) may be too high")
warnings.filterwarnings("ignore", message=r"`torch\.jit\.\w+` is deprecated", category=FutureWarning)

app = typer.Typer(help="pi2vec: rank robot policy checkpoints before they touch the robot.", no_args_is_help=True)

REPO_ROOT = Path(__file__).resolve().parents[1]
EMBEDDED_DATA = REPO_ROOT / "data" / "aops_cartpole.npz"


def evaluate_archive(
    path: Path, values_key: str, ope_keys: list[str], folds: int, repeats: int, seed: int, alpha: float
) -> str:
    """Cross-validate every representation array of an .npz archive; return the results table."""
    if not path.is_file():
        raise typer.BadParameter(f"{path} does not exist: pass an .npz archive of per-policy arrays")
    with np.load(path, allow_pickle=False) as archive:
        arrays = {key: archive[key] for key in archive.files}
    if values_key not in arrays:
        raise typer.BadParameter(f"{path} has no array {values_key!r} (keys: {sorted(arrays)}); choose --values")
    values = arrays.pop(values_key).astype(np.float64)
    if values.ndim == 2:  # per-policy return samples: the value is their mean
        values = values.mean(axis=1)
    results = {}
    for key, array in arrays.items():
        if key in ope_keys or array.dtype.kind not in "fiu" or array.ndim < 2 or len(array) != len(values):
            continue
        flat = array.reshape(len(array), -1).astype(np.float64)
        results[key] = cross_validate(flat, values, folds, repeats, seed, RegressionConfig(alpha=alpha))
    for key in ope_keys:
        if key not in arrays:
            raise typer.BadParameter(f"{path} has no array {key!r} for --ope (keys: {sorted(arrays)})")
        results[f"{key} (OPE, no fitting)"] = score_predictions(arrays[key].astype(np.float64), values, folds, repeats, seed)
    if not results:
        raise typer.BadParameter(f"{path} holds no [P, ...] representation array beside {values_key!r}")
    return markdown_table(results)


@app.command()
def evaluate(
    archive: Path = typer.Argument(..., help="an .npz with one array per representation, first axis = policies"),
    values: str = typer.Option("values", "--values", help="key of the measured returns ([P] or [P, samples])"),
    ope: list[str] = typer.Option([], "--ope", help="key of an OPE estimate [P] to score as-is (repeatable)"),
    folds: int = typer.Option(3, min=2),
    repeats: int = typer.Option(20, min=1),
    seed: int = 0,
    alpha: float = typer.Option(1.0, min=0.0, help="ridge penalty of the linear regressor"),
):
    """Cross-validated NMAE / Spearman / regret@1 of representations stored in an .npz."""
    try:
        typer.echo(evaluate_archive(archive, values, ope, folds, repeats, seed, alpha))
    except ValueError as error:
        raise typer.BadParameter(str(error)) from None


def default_store() -> Path:
    return Path(os.environ.get("PI2VEC_STORE", "pi2vec-store"))


@app.command()
def metaworld(
    task: str = typer.Option("assembly-v3", help="Metaworld v3 task"),
    episodes: int = typer.Option(4, min=1, help="demonstrations in the offline dataset"),
    horizon: int = typer.Option(100, min=1, max=500, help="transitions per demonstration"),
    cameras: str = typer.Option(",".join(DEFAULT_CAMERAS), help="comma-separated camera names"),
    resolution: int = typer.Option(224, min=8),
    noise: float = typer.Option(0.1, min=0.0, help="action noise of the demonstrations"),
    rollout_episodes: int = typer.Option(5, min=1, help="ground-truth episodes per zoo policy"),
    seed: int = 0,
    store: Path = typer.Option(None, help="store directory (default $PI2VEC_STORE or ./pi2vec-store)"),
):
    """Make a small dataset and a 12-policy zoo for one task, and print the zoo's returns."""
    store = store or default_store()
    try:
        dataset_config = DatasetConfig((task,), episodes, horizon, tuple(c for c in cameras.split(",") if c), resolution, noise, seed)
        zoo_config = ZooConfig(task=task)
    except ValueError as error:
        raise typer.BadParameter(str(error)) from None
    started = time.perf_counter()
    path = write_dataset(store, dataset_config, progress=lambda done, total: typer.echo(f"  collected episode {done}/{total}"))
    manifest = read_manifest(path)
    typer.echo(f"dataset {path}: {manifest['episodes']} episodes, {manifest['rows']} states, views {list(dataset_config.cameras)}")
    zoo_dir = zoo_directory(store, zoo_config)
    if not (zoo_dir / "zoo.json").is_file():
        typer.echo(f"training the zoo ({zoo_config.size} policies) ...")
        write_zoo(zoo_dir, make_zoo(zoo_config), zoo_config.to_dict())
    typer.echo(f"zoo {zoo_dir}; ground truth over {rollout_episodes} episodes each:\n")
    typer.echo("| policy | kind | mean return | s.e. | success |\n|---|---|---|---|---|")
    returns = []
    for member in read_zoo(zoo_dir):
        result = rollout(load_policy(member.reference), task, rollout_episodes, seed)
        returns.append(result.mean_return)
        typer.echo(
            f"| {member.name} | {member.metadata.get('kind', '?')} | {result.mean_return:.1f} | "
            f"{result.stderr:.1f} | {result.success_rate:.2f} |"
        )
    spread = np.std(returns) / np.mean(returns)
    typer.echo(f"\nreturns: mean {np.mean(returns):.1f}, std {np.std(returns):.1f} ({spread:.0%} of the mean); "
               f"{time.perf_counter() - started:.0f} s")


@app.command()
def run():
    """The main job. Until the Metaworld pipeline lands, evaluates the embedded AOPS data."""
    typer.echo(
        "pi2vec run: the Prefect/Metaworld pipeline is not built yet (issues 3-4);\n"
        f"evaluating the embedded AOPS cartpole policy set ({EMBEDDED_DATA.relative_to(REPO_ROOT)}) "
        "with the core evaluation: 3-fold CV, 20 repeats, ridge regression.\n"
    )
    typer.echo(evaluate_archive(EMBEDDED_DATA, "return_samples", ["fqe"], folds=3, repeats=20, seed=0, alpha=1.0))


if __name__ == "__main__":
    app()
