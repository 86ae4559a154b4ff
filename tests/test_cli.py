"""The pi2vec command line on real archives."""

import os
import subprocess
import sys

import numpy as np
from typer.testing import CliRunner

from conftest import flat
from pi2vec_cli.app import app

runner = CliRunner()


def test_evaluate_the_embedded_aops_data():
    result = runner.invoke(app, ["evaluate", "data/aops_cartpole.npz", "--values", "return_samples", "--ope", "fqe"])
    assert result.exit_code == 0, result.output
    rows = [line for line in result.output.splitlines() if line.startswith("| actions") or line.startswith("| fqe")]
    assert len(rows) == 2


def test_read_only_commands_on_a_store_without_a_catalog_say_so_and_create_nothing(tmp_path):
    store = tmp_path / "empty"
    status = runner.invoke(app, ["status", "--store", str(store)])
    assert status.exit_code == 0 and "no catalog yet" in status.output
    for command in ("rank", "report"):
        result = runner.invoke(app, [command, "--store", str(store)])
        assert result.exit_code == 1 and "holds no pi2vec catalog" in flat(result.output), command
        assert "run `pi2vec run` first" in flat(result.output)
    assert not store.exists()


def test_run_rejects_a_bad_config_before_doing_anything(tmp_path):
    config = tmp_path / "bad.toml"
    config.write_text("[evaluation]\nfolds = 1\n")
    result = runner.invoke(app, ["run", "--config", str(config), "--store", str(tmp_path / "store")])
    assert result.exit_code == 2 and "evaluation.folds=1" in flat(result.output)
    assert not (tmp_path / "store").exists()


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


def test_the_metaworld_command_defaults_to_the_domain_cameras():
    import inspect

    from pi2vec_cli import app as cli
    from pi2vec_domains.metaworld.envs import DEFAULT_CAMERAS

    option = inspect.signature(cli.metaworld).parameters["cameras"].default
    assert option.default == ",".join(DEFAULT_CAMERAS)


def _arrow_pool_after_the_command(chosen: str | None) -> str:
    """Arrow's default pool in a process that ran `pi2vec --help`, with ARROW_DEFAULT_MEMORY_POOL = chosen."""
    code = ("import sys\nsys.argv = ['pi2vec', '--help']\nfrom pi2vec_cli.app import main\n"
            "try:\n    main()\nexcept SystemExit:\n    pass\n"
            "import pyarrow\nprint(pyarrow.default_memory_pool().backend_name)\n")
    env = {k: v for k, v in os.environ.items() if k != "ARROW_DEFAULT_MEMORY_POOL"}
    if chosen is not None:
        env["ARROW_DEFAULT_MEMORY_POOL"] = chosen
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert result.returncode == 0, result.stderr[-2000:]
    return result.stdout.split()[-1]


def test_the_command_puts_arrows_buffers_on_the_c_heap_unless_the_user_chose_a_pool():
    assert _arrow_pool_after_the_command(None) == "system"
    assert _arrow_pool_after_the_command("mimalloc") == "mimalloc"
