"""The product's main use, end to end on real files and a real Prefect server: a team imports its
robot logs (LeRobot v3 layout), brings its own checkpoints (state-only TorchScript and camera-input
torch.export programs) with no built-in zoo, declares the measured returns in a CSV and sidecars,
and gets metrics and a ranking of the unmeasured checkpoints, per camera setting."""


import json

import pytest
from typer.testing import CliRunner

from conftest import flat
from dataset_files import write_lerobot_dataset
from pi2vec_cli.app import app
from storage.catalog import Catalog
from user_policies import save_camera_policy, save_state_policy

runner = CliRunner()

CONFIG = """
[dataset]
imported = "robot"

[[encoders]]
name = "state"

[[encoders]]
name = "random"
model = "resnet18"
image_size = 32
batch_size = 32

[features]
pca_components = 4
variants = ["phi", "delta"]

[successor]
preset = "fast"
hidden_sizes = [16]
max_steps = 40
eval_every = 20

[evaluation]
folds = 2
repeats = 2
"""


pytestmark = pytest.mark.usefixtures("prefect_api")  # the session's Prefect server (conftest)


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    root = tmp_path_factory.mktemp("team")
    write_lerobot_dataset(root / "logs", episodes=3, length=20, cameras=("corner", "topview"), size=32)
    (root / "pi2vec.toml").write_text(CONFIG)
    checkpoints = root / "checkpoints"
    checkpoints.mkdir()
    for i in range(4):
        save_state_policy(checkpoints / f"state-{i}.pt", seed=i, gain=0.5 + i)
    for i in range(4):  # sidecar returns for three; the fourth is the one to rank
        sidecar = {"measured_return": 10.0 * i} if i < 3 else None
        save_camera_policy(checkpoints / f"camera-{i}.pt2", seed=10 + i, camera="corner", size=24, sidecar=sidecar)
    (root / "returns.csv").write_text("checkpoint,return,notes\n"
                                      "checkpoints/state-0.pt,-5.0,robot A\n"
                                      "checkpoints/state-0.pt,-7.0,robot A\n"
                                      "checkpoints/state-1.pt,2.5,\n"
                                      "checkpoints/state-2.pt,8.0,\n")
    return root


def cli(*args):
    result = runner.invoke(app, [str(a) for a in args])
    return result, flat(result.output)


@pytest.fixture(scope="module")
def imported(workspace):
    return cli("import", "lerobot", workspace / "logs", "--name", "robot", "--store", workspace / "store",
               "--demonstrations", "0-1")


def test_import_reports_what_it_read(imported):
    result, output = imported
    assert result.exit_code == 0, output
    assert "imported lerobot dataset as 'robot': 3 episodes, 60 rows, state 4-d, action 2-d" in output
    assert "cameras: corner 32x32, topview 32x32, reward: yes" in output


@pytest.fixture(scope="module")
def added(workspace, imported):
    cameras = [workspace / "checkpoints" / f"camera-{i}.pt2" for i in range(4)]
    return cli("add", *cameras, workspace / "checkpoints" / "state-3.pt", "--returns", workspace / "returns.csv",
               "--config", workspace / "pi2vec.toml", "--store", workspace / "store",
               "--reports", workspace / "reports")


def test_user_checkpoints_only_get_metrics_and_a_ranking_per_camera_setting(workspace, added):
    result, output = added
    assert result.exit_code == 0, output
    assert "recorded measured returns of 3 checkpoint(s)" in output
    # state-only policies and corner-camera policies are ranked apart, never in one regression
    assert "on robot: 4 measured policies" not in output
    assert "on robot: 3 measured policies" in output and "on robot@corner: 3 measured policies" in output
    assert "| π2vec state |" in output and "| Actions |" in output
    # the team's validation loss: on the 2 episodes marked at import, scored as it is and fitted
    assert "| action MSE (no fit) |" in output and "| action MSE (fit) |" in output
    assert "Action MSE: against the logged actions of 2 demonstration episodes (marked at import)" in output
    ranking = output.split("on robot@corner")[1]
    assert "1. camera-3" in ranking and "camera-0" in ranking.split("predicted ranking")[1].split("near:")[1]
    assert "1. state-3" in output.split("on robot@corner")[0]
    catalog = Catalog(workspace / "store")
    settings = dict(catalog.query("select name, task from policies"))
    assert settings["state-0"] == "robot" and settings["camera-0"] == "robot@corner"
    measured = dict(catalog.query("select name, measured_return from policies where measured_return is not null"))
    assert measured == {"state-0": -6.0, "state-1": 2.5, "state-2": 8.0, "camera-0": 0.0, "camera-1": 10.0,
                        "camera-2": 20.0}
    (episodes,), = catalog.query("select count(*) from episodes where source = 'declared'")
    assert episodes == 4  # the CSV's rows, one per episode
    reports = sorted(p.name for p in (workspace / "reports").iterdir())
    assert len(reports) == 2 and any(name.endswith("~corner") for name in reports)


def test_rank_next_and_measure_work_per_setting(workspace, added):
    store = workspace / "store"
    result, output = cli("rank", "--store", store, "--setting", "robot@corner")
    assert result.exit_code == 0 and "camera-3" in output and "state-3" not in output, output
    result, output = cli("rank", "--store", store, "--setting", "robot@wrist")
    assert result.exit_code == 1 and "no completed run of setting 'robot@wrist'" in output
    result, output = cli("measure", workspace / "checkpoints" / "state-3.pt", "1.0", "3.0", "--store", store)
    assert result.exit_code == 0 and "measured return now 2.0 over 2" in output, output


def test_a_rerun_reuses_everything_and_a_reimport_is_a_cache_hit(workspace, added):
    result, output = cli("import", "lerobot", workspace / "logs", "--name", "robot", "--store", workspace / "store")
    assert result.exit_code == 0 and "already imported lerobot dataset as 'robot'" in output
    result, output = cli("run", "--config", workspace / "pi2vec.toml", "--store", workspace / "store",
                         "--reports", workspace / "reports")
    assert result.exit_code == 0, output
    assert "tasks run: " in output
    ran = int(output.split("tasks run: ")[1].split(",")[0])
    # only the uncached catalog/evaluation tasks run again (2 settings: evaluate, recommend, report each)
    assert ran <= 4 + 3 * 2, output


def test_editing_a_sidecars_inputs_recomputes_that_policys_actions(workspace, added):
    sidecar = workspace / "checkpoints" / "camera-3.json"
    values = json.loads(sidecar.read_text())
    actions = workspace / "store" / "actions"
    before = {p.name for p in actions.rglob("*.parquet")}
    sidecar.write_text(json.dumps({**values, "image_range": [-1.0, 1.0]}))  # same bytes, other inputs
    result, output = cli("run", "--config", workspace / "pi2vec.toml", "--store", workspace / "store",
                         "--reports", workspace / "reports")
    assert result.exit_code == 0, output
    assert len({p.name for p in actions.rglob("*.parquet")} - before) == 1  # camera-3's actions, recomputed


def test_a_bad_sidecar_or_a_missing_camera_fails_that_checkpoint_alone(workspace, added):
    checkpoints = workspace / "checkpoints"
    bad_return = save_camera_policy(checkpoints / "camera-typo.pt2", seed=30, sidecar={"measured_return": "abc"})
    wrist = save_camera_policy(checkpoints / "camera-wrist.pt2", seed=31, camera="wrist")
    result, output = cli("add", bad_return, wrist, "--config", workspace / "pi2vec.toml", "--store", workspace / "store",
                         "--reports", workspace / "reports")
    assert result.exit_code == 1, output
    assert "failed: camera-typo: sidecar" in output and "field 'measured_return' is 'abc', not a finite number" in output
    assert "failed: camera-wrist:" in output and "no input 'observation.images.wrist'" in output
    assert "on robot@corner: 3 measured policies" in output  # the others are still ranked
    failed = dict(Catalog(workspace / "store").query("select name, status from policies where name like 'camera-%'"))
    assert failed["camera-typo"] == failed["camera-wrist"] == "failed" and failed["camera-3"] == "ok"


def test_a_bad_returns_csv_records_nothing(workspace, added):
    bad = workspace / "bad-returns.csv"
    bad.write_text("checkpoint,return\ncheckpoints/state-3.pt,12.0\ncheckpoints/state-2.pt,n/a\n")
    before = Catalog(workspace / "store").query("select * from declared_returns order by policy_id")
    result, output = cli("add", "--returns", bad, "--config", workspace / "pi2vec.toml", "--store",
                         workspace / "store")
    assert result.exit_code == 2 and "line 3: field 'return' is 'n/a', not a finite number" in output, output
    assert Catalog(workspace / "store").query("select * from declared_returns order by policy_id") == before


def test_a_minari_dataset_and_checkpoints_listed_in_the_config(tmp_path):
    from dataset_files import write_minari_dataset

    source = write_minari_dataset(tmp_path / "minari", episodes=4, steps=25, size=32)
    store = tmp_path / "store"
    result, output = cli("import", "minari", source, "--name", "pendulum", "--store", store)
    assert result.exit_code == 0 and "cameras: pixels 32x32" in output, output
    checkpoints = []
    for i in range(5):  # three measured in their sidecars, two to rank
        sidecar = {"measured_return": float(5 * i)} if i < 3 else None
        checkpoints.append(str(save_state_policy(tmp_path / f"pendulum-{i}.pt", seed=i, action_dim=1, gain=1 + i,
                                                 sidecar=sidecar)))
    config = tmp_path / "pendulum.toml"
    listed = "checkpoints = [" + ", ".join(f'"{c}"' for c in checkpoints) + "]\n"  # top-level: before any table
    config.write_text(listed + CONFIG.replace('imported = "robot"', 'imported = "pendulum"'))
    result, output = cli("run", "--config", config, "--store", store, "--reports", tmp_path / "reports")
    assert result.exit_code == 0, output
    assert "on pendulum: 3 measured policies" in output and "| FQE (OPE) |" in output
    ranked = output.split("predicted ranking")[1]
    assert "pendulum-3" in ranked and "pendulum-4" in ranked and "pendulum-0 (0.0)" in ranked


def test_settings_with_too_few_measured_policies_are_left_out_alone():
    from flows.pipeline import rankable_settings
    from tasks.records import PolicyFile

    policies = [PolicyFile(f"p{i}", f"p{i}.pt", "checkpoint", False, setting, measured_return=value)
                for i, (setting, value) in enumerate([("robot", 1.0), ("robot", 2.0), ("robot", None),
                                                      ("robot@wrist", 3.0), ("robot@wrist", None)])]
    kept, left_out = rankable_settings(policies, folds=2)
    assert list(kept) == ["robot"] and len(kept["robot"]) == 3
    assert "1 measured of 2 policies, and evaluation.folds = 2 needs at least 2" in left_out["setting robot@wrist"]
