"""The whole pipeline against a real Prefect server (the session's, conftest.prefect_server), at tiny scale.

Incremental by content: after a full run, a new checkpoint runs only its own act / train /
ψ/FQE tasks (plus the uncached aggregate, evaluate and report); new bytes rerun only that
checkpoint; a changed encoder config reruns only that encoder's branch, and switching back
restores the earlier Ψ. A broken checkpoint fails alone.
"""

import base64
import json
import re
from pathlib import Path

import pytest

from flows.pipeline import pipeline
from pi2vec_core.evaluation import METRICS
from pi2vec_core.study import ESTIMATE_ORDERS
from conftest import blas_threads, flat, save_checkpoint
from storage.catalog import Catalog
from tasks.result_records import checked_record
from tests.crafted_archives import pickle_payload

TINY = Path(__file__).parent / "configs" / "tiny.toml"
ZOO = 5


pytestmark = pytest.mark.usefixtures("prefect_api")  # the session's Prefect server (conftest)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return tmp_path_factory.mktemp("store with space")


def run(store, config=TINY, extra=()):
    return pipeline(config_path=str(config), store=str(store), reports_root=str(store / "reports"),
                    extra_checkpoints=list(extra))


def counts(result, task):
    states = result["task_states"].get(task, {})
    return states.get("Completed", 0), states.get("Cached", 0)


@pytest.fixture(scope="module")
def first(store):
    return run(store)


def test_full_run_fills_the_catalog_and_writes_the_report(store, first):
    assert first["failures"] == {}
    assert counts(first, "train-psi") == (ZOO * 4, 0)  # 2 encoders × 2 variants
    catalog = Catalog(store)
    (policies, measured), = catalog.query("select count(*), count(measured_return) from policies")
    assert (policies, measured) == (ZOO, ZOO)
    (rows, distinct), = catalog.query(
        "select count(*), count(distinct (policy_id, encoder, variant, dataset_key)) from psi")
    assert rows == distinct == ZOO * 4
    report_dir = Path(first["report_dir"])
    assert (report_dir / "report.html").is_file() and (report_dir / "scatter.png").is_file()
    (metric_rows,), = catalog.query("select count(*) from metrics where run_id = ?", [first["run_id"]])
    assert metric_rows == len(METRICS) * len(first["evaluation"]["rows"]) + 1  # and the GP intervals' coverage


def task_runs_named(prefix: str) -> int:
    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import TaskRunFilter, TaskRunFilterName

    with get_client(sync_client=True) as client:
        return len(client.read_task_runs(task_run_filter=TaskRunFilter(name=TaskRunFilterName(like_=prefix))))


def test_rerun_is_all_cache_hits_read_from_the_store_without_task_runs(store, first):
    before = {prefix: task_runs_named(prefix) for prefix in ("act-", "train-psi-", "train-fqe-")}
    again = run(store)
    for task, states in again["task_states"].items():
        if task not in ("verify-dataset", "register-policies", "record-outcomes", "aggregate", "evaluate", "recommend",
                        "report"):  # these run every time by design
            assert states.get("Completed", 0) == 0, (task, states)
    assert counts(again, "train-psi") == (0, ZOO * 4)
    # a cache hit is a file read in the flow, not a task run on the server (0.1-0.4 s of round trips each)
    assert {prefix: task_runs_named(prefix) for prefix in before} == before


def test_a_crafted_or_truncated_cache_record_is_a_miss_and_never_runs(store, first, tmp_path):
    """A store holds data, not code: a record naming pickle is ignored (the task reruns), as is a truncated one."""
    records = {path: json.loads(path.read_bytes()) for path in (store / "prefect-results").iterdir()}
    results = {path: json.loads(record["result"]) for path, record in records.items()}
    act_records = sorted(path for path, result in results.items()
                         if isinstance(result, dict) and result.get("__record__") == "ActionsRef")
    crafted, truncated = act_records[:2]
    marker = tmp_path / "payload-ran"
    record = records[crafted]
    record["metadata"]["serializer"] = {"type": "pickle", "picklelib": "cloudpickle", "picklelib_version": None}
    record["result"] = base64.b64encode(pickle_payload(marker)).decode()
    crafted.write_text(json.dumps(record))
    truncated.write_bytes(truncated.read_bytes()[:50])
    again = run(store)
    assert not marker.exists()
    assert counts(again, "act")[0] == 2 and counts(again, "train-psi")[0] == 0  # same actions: ψ stays cached
    for path in (crafted, truncated):
        checked_record(path.read_bytes(), str(path))  # rewritten as plain JSON


def test_new_checkpoint_runs_only_its_branch_and_is_ranked(store, first, tmp_path_factory):
    checkpoint = save_checkpoint(tmp_path_factory.mktemp("ckpt") / "candidate.pt", seed=1)
    added = run(store, extra=[checkpoint])
    assert counts(added, "act") == (1, ZOO)
    assert counts(added, "train-psi") == (4, ZOO * 4)
    assert counts(added, "train-fqe") == (1, ZOO)
    assert counts(added, "aggregate") == (1, 0)  # catalog writes are never cached: one transaction a run
    for task in ("collect-dataset", "make-zoo", "measure-return", "encode-view", "prepare-features"):
        assert counts(added, task)[0] == 0, task
    assert [r["name"] for r in added["evaluation"]["ranking"]] == ["candidate"]
    # the order is averaged with the stored action error's, and the ranking says with which
    averaged = added["evaluation"]["answer"]["averaged_with"]
    assert averaged in ("time-weighted action MSE", "action MSE")
    assert added["evaluation"]["ranking"][0]["averaged_with"] == averaged
    assert Catalog(store).ranking(added["run_id"])[0][0] == "candidate"

    save_checkpoint(Path(checkpoint), seed=2)  # new bytes, same path
    changed = run(store, extra=[checkpoint])
    assert counts(changed, "act") == (1, ZOO)
    assert counts(changed, "train-psi") == (4, ZOO * 4)


def test_changed_encoder_config_reruns_only_that_encoder(store, first, tmp_path):
    config = tmp_path / "tiny-24px.toml"
    config.write_text(TINY.read_text().replace("image_size = 32", "image_size = 24"))
    result = run(store, config=config)
    assert counts(result, "encode-view") == (1, 1)  # random re-encoded, state cached
    assert counts(result, "prepare-features") == (1, 1)
    assert counts(result, "train-psi") == (ZOO * 2, ZOO * 2)
    assert counts(result, "act")[0] == 0 and counts(result, "train-fqe")[0] == 0

    back = run(store)  # the catalog must hold the original encoder's Ψ again, not the 24 px one
    assert counts(back, "train-psi") == (0, ZOO * 4)
    assert rows_by_name(back) == rows_by_name(first)


def test_the_closed_form_psi_trains_in_the_runs_threads_and_gives_blas_back(store, first, tmp_path):
    from tasks.training_processes import training_process_ids, use_training_processes

    config = tmp_path / "tiny-lstd.toml"
    tiny = TINY.read_text()
    assert 'preset = "fast"\nhidden_sizes = [16]\nmax_steps = 40\neval_every = 20\n' in tiny
    config.write_text(tiny.replace('preset = "fast"\nhidden_sizes = [16]\nmax_steps = 40\neval_every = 20\n',
                                   'preset = "lstd"\nlstd_features = 32\n'))
    before = blas_threads()
    try:
        result = run(store, config=config)
        assert training_process_ids() == []  # no worker pool: the trainings ran in the run's threads
        assert blas_threads() == before
        assert counts(result, "train-psi") == (ZOO * 4, 0) and counts(result, "train-fqe") == (ZOO, 0)
        assert counts(result, "act")[0] == 0  # the policies' actions do not depend on ψ: cached
        assert any(name.startswith("π2vec") for name in rows_by_name(result))
    finally:
        use_training_processes(0)
        assert run(store)["task_states"].get("train-psi", {}).get("Completed", 0) == 0  # the catalog as before


def rows_by_name(result):
    return {r["representation"]: (r["spearman"], r["oof"]) for r in result["evaluation"]["rows"]}


def test_first_state_canonical_states_get_their_own_rows(store, first, tmp_path):
    config = tmp_path / "tiny-first.toml"
    config.write_text(TINY.read_text().replace("[evaluation]\n", '[evaluation]\ncanonical_states = "first"\n'))
    result = run(store, config=config)
    assert counts(result, "train-psi") == (ZOO * 4, 0) and counts(result, "act")[0] == 0
    (keys,), = Catalog(store).query("select count(distinct dataset_key) from psi")
    assert keys == 2
    assert rows_by_name(run(store)) == rows_by_name(first)


def test_a_broken_checkpoint_fails_alone(store, first, tmp_path):
    broken = tmp_path / "broken.pt"
    broken.write_bytes(b"not torchscript")
    result = run(store, extra=[str(broken)])
    assert "not a readable TorchScript file" in result["failures"]["broken"]
    assert counts(result, "act")[1] == ZOO  # every other policy still cached and evaluated
    status, error = Catalog(store).query("select status, error from policies where name = 'broken'")[0]
    assert status == "failed" and "broken.pt" in error


def test_cli_add_rank_status_report(store, first, tmp_path):
    from typer.testing import CliRunner

    from pi2vec_cli.app import app

    runner = CliRunner()
    checkpoint = save_checkpoint(tmp_path / "cli-candidate.pt", seed=7)
    missing = tmp_path / "absent.pt"
    added = runner.invoke(app, ["add", checkpoint, str(missing), "--config", str(TINY), "--store", str(store),
                                "--reports", str(store / "reports")])
    assert added.exit_code == 1  # one named checkpoint was missing: reported, the other still added
    assert "absent.pt does not exist" in added.output and "cli-candidate" in added.output
    ranked = runner.invoke(app, ["rank", "--store", str(store)])
    assert ranked.exit_code == 0 and "cli-candidate" in ranked.output
    status = runner.invoke(app, ["status", "--store", str(store)])
    assert status.exit_code == 0 and "registered checkpoints: 1" in status.output
    shown = runner.invoke(app, ["report", "--store", str(store)])
    assert shown.exit_code == 0 and "| π2vec BEST-φ |" in shown.output


def test_sidecar_measured_return_makes_a_checkpoint_measured(store, first, tmp_path):
    checkpoint = save_checkpoint(tmp_path / "measured-on-robot.pt", seed=11)
    (tmp_path / "measured-on-robot.json").write_text('{"measured_return": 321.5, "task": "drawer-open-v3"}')
    result = run(store, extra=[checkpoint])
    assert "measured-on-robot" not in [r["name"] for r in result["evaluation"]["ranking"]]
    assert "measured-on-robot" in result["evaluation"]["names"]
    (value,), = Catalog(store).query("select measured_return from policies where name = 'measured-on-robot'")
    assert value == 321.5


def test_a_run_records_what_to_evaluate_next_in_duckdb_and_as_an_artifact(store, first):
    from prefect.artifacts import Artifact

    recommendation = first["evaluation"]["recommendation"]
    assert sum(r["episodes"] for r in recommendation) == 3  # [selection] budget, a policy once per batch
    names = {p[0] for p in Catalog(store).query("select name from policies")}
    assert {r["name"] for r in recommendation} <= names
    (rows,), = Catalog(store).query("select count(*) from recommendations where run_id = ?", [first["run_id"]])
    assert rows == len(recommendation) == len({r["name"] for r in recommendation})
    catalog = Catalog(store)
    latest = catalog.query("select name from recommendations where run_id = ? order by position",
                           [catalog.latest_run()])
    artifact = Artifact.get("pi2vec-drawer-open-v3-next")  # the latest run's, like the DuckDB rows
    assert artifact is not None and all(f"| {name} |" in artifact.data for name, in latest)
    assert first["evaluation"]["calibration"]["predictions"] == ZOO * 2  # every policy held out once per repeat
    # one reader, one answer: `pi2vec rank` re-ranks the run's setting from DuckDB exactly as the run did
    from tasks.ranking import current_ranking, load_state

    assert current_ranking(load_state(catalog, first["run_id"])) == first["evaluation"]["ranking"]


def test_cli_measure_records_episodes_reranks_without_training_and_the_next_run_uses_them(store, first, tmp_path):
    from typer.testing import CliRunner

    from pi2vec_cli.app import app

    runner = CliRunner()
    checkpoint = save_checkpoint(tmp_path / "on-the-robot.pt", seed=21)
    added = run(store, extra=[checkpoint])
    assert "on-the-robot" in [r["name"] for r in added["evaluation"]["ranking"]]
    ranked = runner.invoke(app, ["rank", "--store", str(store)])
    assert ranked.exit_code == 0, ranked.output
    interval = "line " if added["evaluation"]["ranked_with"] in ESTIMATE_ORDERS else "GP "  # whose interval it shows
    assert "on-the-robot" in ranked.output and interval in ranked.output and "near: " in ranked.output

    catalog = Catalog(store)
    (psi_before,), = catalog.query("select count(*) from psi")
    (runs_before,), = catalog.query("select count(*) from runs")
    suggested = runner.invoke(app, ["next", "--store", str(store), "--budget", "2", "--rule", "ei"])
    assert suggested.exit_code == 0, suggested.output
    batch = catalog.latest_recommendation()
    assert {row[6] for row in batch} == {"ei"} and sum(row[2] for row in batch) == 2

    measured = runner.invoke(app, ["measure", "on-the-robot", "10", "14", "--store", str(store)])
    assert measured.exit_code == 0, measured.output
    assert "measured return now 12.0 over 2" in measured.output
    assert "Evaluate next" in measured.output
    again = runner.invoke(app, ["measure", checkpoint, "18", "--store", str(store)])  # by path, by content
    assert again.exit_code == 0 and "measured return now 14.0 over 3" in again.output
    assert catalog.query("select count(*) from psi") == [(psi_before,)]  # nothing trained
    assert catalog.query("select count(*) from runs") == [(runs_before,)]
    rerank = runner.invoke(app, ["rank", "--store", str(store)])
    assert not re.search(r"\d\. on-the-robot", rerank.output)  # measured now: a neighbour, no longer ranked

    rerun = run(store, extra=[checkpoint])  # the pipeline counts it as measured now
    assert "on-the-robot" in rerun["evaluation"]["names"]
    assert rerun["evaluation"]["values"][rerun["evaluation"]["names"].index("on-the-robot")] == 14.0
    assert counts(rerun, "train-psi")[0] == 0


def test_cli_measure_rejects_unknown_checkpoints_and_bad_returns(store, first):
    from typer.testing import CliRunner

    from pi2vec_cli.app import app

    runner = CliRunner()
    (episodes_before,), = Catalog(store).query("select count(*) from episodes")
    unknown = runner.invoke(app, ["measure", "no-such-policy", "1.0", "--store", str(store)])
    assert unknown.exit_code == 2 and "neither a checkpoint file nor a policy" in flat(unknown.output)
    name = first["evaluation"]["names"][0]
    bad = runner.invoke(app, ["measure", name, "nan", "--store", str(store)])
    assert bad.exit_code == 2 and "must be finite" in flat(bad.output)
    assert Catalog(store).query("select count(*) from episodes") == [(episodes_before,)]
    (batches,), = Catalog(store).query("select count(distinct created_at) from recommendations")
    rule = runner.invoke(app, ["next", "--rule", "thompson", "--store", str(store)])
    assert rule.exit_code == 2 and "selection.rule='thompson'" in flat(rule.output)
    assert Catalog(store).query("select count(distinct created_at) from recommendations") == [(batches,)]
