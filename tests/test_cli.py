"""The pi2vec command line on real archives."""

import numpy as np
from typer.testing import CliRunner

from flows.cli import app

runner = CliRunner()


def flat(output: str) -> str:
    """The output without rich's box drawing and line wrapping."""
    return " ".join(output.replace("│", " ").split())


def test_run_evaluates_the_embedded_aops_data_and_says_what_it_ran():
    result = runner.invoke(app, ["run"])
    assert result.exit_code == 0, result.output
    assert "pipeline is not built yet" in result.output
    rows = [line for line in result.output.splitlines() if line.startswith("| actions") or line.startswith("| fqe")]
    assert len(rows) == 2


def test_evaluate_an_archive_of_representations(tmp_path):
    rng = np.random.default_rng(0)
    values = rng.normal(size=15)
    path = tmp_path / "reps.npz"
    np.savez(path, values=values, good=np.stack([values, values**2], 1), noise=rng.normal(size=(15, 2)), ope=values + 0.01)
    result = runner.invoke(app, ["evaluate", str(path), "--ope", "ope", "--repeats", "2"])
    assert result.exit_code == 0, result.output
    good_row = next(line for line in result.output.splitlines() if line.startswith("| good"))
    assert good_row.split("|")[3].strip().startswith(("0.9", "1.0"))  # Spearman of the informative representation
    assert "| ope (OPE, no fitting)" in result.output


def test_evaluate_bad_archive_names_the_problem(tmp_path):
    missing = runner.invoke(app, ["evaluate", str(tmp_path / "absent.npz")])
    assert missing.exit_code != 0 and "does not exist" in flat(missing.output)
    path = tmp_path / "few.npz"
    np.savez(path, values=np.arange(2.0), reps=np.zeros((2, 3)))
    few = runner.invoke(app, ["evaluate", str(path)])
    assert few.exit_code != 0 and "cannot be split into 3 folds" in flat(few.output)
