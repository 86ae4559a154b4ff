"""The ``pi2vec`` command line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import typer

from pi2vec_core.evaluation import RegressionConfig, cross_validate, score_predictions
from pi2vec_core.reporting import markdown_table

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
