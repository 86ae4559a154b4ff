"""Identity and bookkeeping (issue 23): a file's fault stays with that file, what is not a checkpoint
is never registered, `status` counts each policy once, `remove` forgets a policy, `measure` takes
negative returns, reports live in the store."""

import json
import os
import shutil
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from conftest import flat
from pi2vec_cli.app import app
from storage.catalog import Catalog
from user_policies import save_camera_policy, save_state_policy

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "tests" / "configs" / "tiny.toml"
runner = CliRunner()


def cli(*args):
    result = runner.invoke(app, [str(a) for a in args])
    return result, flat(result.output)


# -- without a pipeline run ----------------------------------------------------------------------


def test_a_file_that_is_not_a_checkpoint_is_refused_before_it_is_registered(tmp_path):
    good = save_state_policy(tmp_path / "good.pt", seed=0)
    torch.save({"weight": torch.zeros(2, 2)}, tmp_path / "weights.pt")  # a state_dict, not a program
    returns = tmp_path / "returns.csv"
    returns.write_text(f"checkpoint,return\ngood.pt,1.0\n{os.path.relpath('/etc/passwd', tmp_path)},10\n")
    store = tmp_path / "store"
    result, output = cli("add", "--returns", returns, "--config", TINY, "--store", store)
    assert result.exit_code == 2, output
    assert "line 3" in output and "/etc/passwd is not a checkpoint" in output and "torch.export.save" in output
    assert not (store / "pi2vec.duckdb").exists()  # the CSV is refused whole: nothing recorded

    result, output = cli("add", "/etc/passwd", tmp_path / "weights.pt", "--config", TINY, "--store", store)
    assert result.exit_code == 1, output
    assert "not added: /etc/passwd is not a checkpoint" in output
    assert "weights.pt is a torch archive but not TorchScript" in output
    catalog = Catalog(store)
    assert catalog.checkpoints() == [] and catalog.query("select count(*) from declared_returns") == [(0,)]
    assert good.is_file()


def seeded_catalog(store: Path, tmp_path: Path) -> tuple[Catalog, Path]:
    """A catalog with policy 'kept', policy 'gone' (two settings, a registered file and a registered copy,
    episodes, declared returns, Ψ and baselines) and two different policies both named 'twin'."""
    catalog = Catalog(store)
    gone = save_state_policy(tmp_path / "gone.pt", seed=1)
    copy = shutil.copy(gone, tmp_path / "gone-copy.pt")
    from pi2vec_domains.registry import policy_identity

    gone_id = policy_identity(gone)
    catalog.upsert_policies([
        ("k" * 64, "kept", "kept.pt", "checkpoint", "robot", "ok", None),
        (gone_id, "gone", str(gone), "checkpoint", "robot", "ok", None),
        (gone_id, "gone", str(gone), "checkpoint", "robot@corner", "ok", None),
        ("t1" * 32, "twin", "/a/twin.pt", "checkpoint", "robot", "ok", None),
        ("t2" * 32, "twin", "/b/twin.pt", "checkpoint", "robot", "ok", None),
    ])
    for path in (gone, copy):
        catalog.register_checkpoint(str(Path(path).resolve()))
    catalog.declare_returns([(gone_id, str(gone), [1.0, 2.0])], "returns.csv")
    catalog.record_outcomes("robot", [(gone_id, (1.5, None, None), None, [1.0, 2.0], "declared")])
    catalog.upsert_representations("d", [(gone_id, "state", "phi", "k", [0.1]), ("k" * 64, "state", "phi", "k", [0.2])],
                                   [(gone_id, "actions", [0.3])])
    return catalog, gone


def test_status_counts_each_policy_once(tmp_path):
    catalog = Catalog(tmp_path / "store")
    catalog.upsert_policies([(c * 64, name, name, "checkpoint", "robot", "ok", None)
                             for c, name in (("a", "measured"), ("b", "unmeasured"), ("c", "failed-measured"))])
    catalog.record_outcomes("robot", [("a" * 64, (1.0, None, None), None), ("c" * 64, (2.0, None, None), None)])
    catalog.mark_failed("c" * 64, "robot", "forward failed")
    result, output = cli("status", "--store", tmp_path / "store")
    assert result.exit_code == 0, output
    assert "policies: 3 (1 measured, 1 unmeasured, 1 failed)" in output
    assert "failed: failed-measured: forward failed" in output


def test_remove_forgets_a_policy_and_says_what_went_with_it(tmp_path):
    store = tmp_path / "store"
    catalog, gone = seeded_catalog(store, tmp_path)
    result, output = cli("remove", gone, "--store", store)
    assert result.exit_code == 0, output
    assert "removed policy gone" in output and "settings: robot, robot@corner" in output
    assert ("deleted: 2 policy row(s), 2 episode return(s), 1 declared-returns row(s), 1 Ψ row(s), "
            "1 baseline row(s), 2 registered checkpoint(s)") in output
    assert "gone-copy.pt" in output and "kept: the checkpoint file" in output
    assert [r["name"] for r in catalog.policies()] == ["kept", "twin", "twin"]
    assert catalog.checkpoints() == []  # the copy too: a later add or run does not bring it back
    for table in ("episodes", "declared_returns", "baselines"):
        assert catalog.query(f"select count(*) from {table}") == [(0,)], table
    assert catalog.query("select count(*) from psi") == [(1,)]  # kept's Ψ stays
    assert gone.is_file()


def test_remove_refuses_an_ambiguous_or_unknown_name(tmp_path):
    store = tmp_path / "store"
    catalog, _ = seeded_catalog(store, tmp_path)
    result, output = cli("remove", "twin", "--store", store)
    assert result.exit_code == 2, output
    assert "'twin' names 2 policies" in output and "/a/twin.pt" in output and "/b/twin.pt" in output
    result, output = cli("remove", "nobody", "--store", store)
    assert result.exit_code == 1 and "no policy or registered checkpoint is 'nobody'" in output, output
    assert len(catalog.policies()) == 5  # nothing removed
    result, output = cli("remove", "kept", "--store", store)
    assert result.exit_code == 0 and "removed policy kept" in output, output


# -- a real run on imported data -----------------------------------------------------------------

CONFIG = """
[dataset]
imported = "robot"

[[encoders]]
name = "state"

[features]
pca_components = 4
variants = ["phi"]

[successor]
preset = "fast"
hidden_sizes = [16]
max_steps = 40
eval_every = 20

[evaluation]
folds = 2
repeats = 2
"""


@pytest.fixture(scope="module")
def workspace(tmp_path_factory, prefect_api):
    """A LeRobot dataset; camera-0 and camera-1 measured in their sidecars, camera-2 to rank; two byte
    copies of camera-0 whose sidecars are bad (a camera the data lacks; not JSON)."""
    from dataset_files import write_lerobot_dataset

    root = tmp_path_factory.mktemp("identity")
    write_lerobot_dataset(root / "logs", episodes=3, length=20, cameras=("corner",), size=32)
    (root / "pi2vec.toml").write_text(CONFIG)
    checkpoints = root / "checkpoints"
    checkpoints.mkdir()
    for i in range(3):
        save_camera_policy(checkpoints / f"camera-{i}.pt2", seed=i, size=24,
                           sidecar={"measured_return": 10.0 * i} if i < 2 else None)
    original = json.loads((checkpoints / "camera-0.json").read_text())
    shutil.copy(checkpoints / "camera-0.pt2", checkpoints / "camera-0-wrist.pt2")
    wrist = {"inputs": {"observation.state": [4], "observation.images.wrist": [3, 24, 24]}}
    (checkpoints / "camera-0-wrist.json").write_text(json.dumps({**original, **wrist}))
    shutil.copy(checkpoints / "camera-0.pt2", checkpoints / "camera-0-typo.pt2")
    (checkpoints / "camera-0-typo.json").write_text("{not json")
    result, output = cli("import", "lerobot", root / "logs", "--name", "robot", "--store", root / "store")
    assert result.exit_code == 0, output
    return root


@pytest.fixture(scope="module")
def added(workspace):
    elsewhere = workspace / "elsewhere"
    elsewhere.mkdir()
    cwd = os.getcwd()
    os.chdir(elsewhere)  # reports must not land in the directory the command ran in
    try:
        checkpoints = workspace / "checkpoints"
        return cli("add", *(checkpoints / f"camera-{i}.pt2" for i in range(3)), checkpoints / "camera-0-wrist.pt2",
                   checkpoints / "camera-0-typo.pt2", "--config", workspace / "pi2vec.toml",
                   "--store", workspace / "store")
    finally:
        os.chdir(cwd)


def test_a_copy_with_a_bad_sidecar_fails_alone_and_the_original_still_ranks(workspace, added):
    result, output = added
    assert result.exit_code == 1, output  # two of the added files failed
    assert "on robot@corner: 2 measured policies" in output  # camera-0 still counts: the setting survives
    assert "1. camera-2" in output
    assert "failed: camera-0-wrist:" in output and "no input 'observation.images.wrist'" in output
    assert "failed: camera-0-typo: sidecar" in output and "not valid JSON" in output
    assert "(this file only: camera-0, the same bytes, is ranked)" in output
    catalog = Catalog(workspace / "store")
    rows = catalog.query("select name, task, status from policies order by name")
    assert rows == [("camera-0", "robot@corner", "ok"), ("camera-1", "robot@corner", "ok"),
                    ("camera-2", "robot@corner", "ok")]  # the bytes are one policy, not failed
    errors = dict(catalog.query("select path, error from checkpoints"))
    assert errors[str(workspace / "checkpoints" / "camera-0.pt2")] is None
    assert "not valid JSON" in errors[str(workspace / "checkpoints" / "camera-0-typo.pt2")]
    result, output = cli("status", "--store", workspace / "store")
    assert "policies: 3 (2 measured, 1 unmeasured, 0 failed)" in output, output
    assert "failed file: " in output and "camera-0-typo.pt2: sidecar" in output


def test_reports_live_in_the_store_and_report_finds_them_from_anywhere(workspace, added, monkeypatch):
    store = workspace / "store"
    assert not (workspace / "elsewhere" / "reports").exists()
    (report_dir,), = Catalog(store).query("select report_dir from runs where status = 'completed' and task = 'robot@corner'")
    assert Path(report_dir).is_absolute() and Path(report_dir).parent == (store / "reports").resolve()
    monkeypatch.chdir(workspace)
    result, output = cli("report", "--store", "store")
    assert result.exit_code == 0 and "is missing" not in output and "| π2vec state |" in output, output


def test_measure_takes_negative_returns(workspace, added):
    store = workspace / "store"
    result, output = cli("measure", "camera-2", "-5", "-7", "--store", store)
    assert result.exit_code == 0, output
    assert "camera-2: recorded 2 episode(s); measured return now -6.0 over 2" in output
    result, output = cli("measure", "camera-2", "1", "2", "3", "--store", store)
    assert result.exit_code == 0 and "measured return now -1.2 over 5" in output, output


def test_a_removed_policy_is_not_brought_back_by_the_next_run(workspace, added):
    store = workspace / "store"
    result, output = cli("remove", "camera-2", "--store", store)
    assert result.exit_code == 0 and "removed policy camera-2" in output, output
    result, output = cli("run", "--config", workspace / "pi2vec.toml", "--store", store)
    assert "camera-2" not in output, output
    assert [r[0] for r in Catalog(store).query("select name from policies order by name")] == ["camera-0", "camera-1"]


def test_serve_writes_reports_into_the_store_and_refuses_what_is_not_a_checkpoint(tmp_path, monkeypatch):
    from deploy.serve import build_deployments, on_checkpoint

    monkeypatch.chdir(tmp_path)  # wherever `serve` was started
    rerank, landed = build_deployments(str(TINY), "store")
    assert rerank.parameters["reports_root"] == str(tmp_path / "store" / "reports")
    assert landed.parameters["reports_root"] == str(tmp_path / "store" / "reports")
    with pytest.raises(ValueError, match="not registered: /etc/passwd is not a checkpoint"):
        on_checkpoint.fn("/etc/passwd", str(TINY), str(tmp_path / "store"))
    assert not (tmp_path / "store" / "pi2vec.duckdb").exists()
