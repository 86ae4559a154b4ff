"""Each pipeline task on its own (``task.fn``: no Prefect engine), on tiny inputs."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from flows.config import load_config
from flows.policy_files import zoo_file
from pi2vec_domains.policies import PolicyLoadError
from pi2vec_domains.registry import policy_identity
from pi2vec_core.evaluation import METRICS
from pi2vec_core.study import PAPER_ANSWER, join_blocks
from storage.arrays import read_matrix
from storage.catalog import Catalog
from storage.datasets import read_steps
from storage.files import resolve_in_store
from tasks.data import build_zoo, collect_dataset, measure_return
from tasks.evaluate import evaluate, recommend
from tasks.features import encode_view, prepare_features
from tasks.ranking import load_state
from tasks.policy import act, aggregate, record_outcomes, register_policies, train_fqe, train_psi
from tasks.records import PolicyBranch, PolicyFile
from tasks.report import report

CONFIG = load_config(Path(__file__).parent / "configs" / "tiny.toml")
CANONICAL = CONFIG.evaluation.canonical


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return str(tmp_path_factory.mktemp("store"))


def located(store, record: dict, key: str = "path") -> dict:
    """A task's record with its store-relative path resolved (what the flow does)."""
    return {**record, key: str(resolve_in_store(store, record[key]))}


@pytest.fixture(scope="module")
def dataset(store):
    return collect_dataset.fn(store, CONFIG.dataset.to_dict()).located(store)


@pytest.fixture(scope="module")
def zoo(store):
    return [m if m["reference"].startswith("expert:") else located(store, m, "reference")
            for m in build_zoo.fn(store, CONFIG.zoo.to_dict())]


@pytest.fixture(scope="module")
def features(store, dataset):
    out = {}
    for encoder in CONFIG.encoders:
        view = "state" if encoder.name == "state" else "corner"
        encoded = encode_view.fn(store, dataset, encoder.to_dict(), view)
        out[encoder.name] = prepare_features.fn(store, dataset.key, encoder.to_dict(), [encoded], 4)
    return out


@pytest.fixture(scope="module")
def files(store, zoo):
    """Each member's record, as the flow builds it."""
    return {m["name"]: zoo_file(store, m, "drawer-open-v3") for m in zoo}


@pytest.fixture(scope="module")
def acted(store, dataset, files):
    return {name: act.fn(store, file, dataset) for name, file in files.items()}


def test_collect_dataset_returns_path_key_and_content_hash(store, dataset):
    assert Path(dataset.path).is_dir() and dataset.rows == 4 * 13
    again = collect_dataset.fn(store, CONFIG.dataset.to_dict())  # reuses the verified copy
    assert again.located(store) == dataset and not Path(again.path).is_absolute()  # a movable record


def test_build_zoo_writes_members_with_references(zoo):
    assert len(zoo) == CONFIG.zoo.size == 5
    assert sum(m["reference"].endswith(".pt") for m in zoo) == 3
    assert all(Path(m["reference"]).is_file() for m in zoo if m["reference"].endswith(".pt"))


def test_measure_return_of_the_expert_beats_the_random_policy(zoo):
    by_kind = {m["metadata"]["kind"] + str(m["metadata"].get("noise", "")): m for m in zoo}
    expert = measure_return.fn(by_kind["noisy_expert0.2"]["reference"], "x", "drawer-open-v3", 1, 0, 60)
    random = measure_return.fn(by_kind["random"]["reference"], "y", "drawer-open-v3", 1, 0, 60)
    assert expert["mean_return"] > random["mean_return"]


def test_encode_and_prepare_features_write_parquet(store, features, dataset):
    phi = read_matrix(resolve_in_store(store, features["random"].path), "phi")
    assert phi.shape == (dataset.rows, 4) and features["state"].dim == 4
    assert np.isfinite(phi).all()


def test_act_writes_actions_and_rejects_a_bad_checkpoint(store, dataset, acted, tmp_path):
    actions = read_matrix(resolve_in_store(store, next(iter(acted.values())).path), "action")
    assert actions.shape == (dataset.rows, 4) and np.abs(actions).max() <= 1
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"")
    with pytest.raises(PolicyLoadError, match="empty"):
        act.fn(store, PolicyFile("bad", str(bad), "checkpoint", False, "drawer-open-v3", policy_id="bad"), dataset)


def test_train_psi_fqe_aggregate_evaluate_report(store, dataset, zoo, files, features, acted, tmp_path):
    successor = CONFIG.successor.to_dict()
    catalog = Catalog(store)
    policies, branches = [], []
    register_policies.fn(store, [
        {**m, "policy_id": policy_identity(m["reference"]), "kind": m["metadata"]["kind"], "task": "drawer-open-v3"}
        for m in zoo])
    for member, value in zip(zoo, [1.0, 5.0, 9.0, 3.0, 0.5]):
        file = files[member["name"]]
        pid = file.policy_id
        trained = {f"{name}/{variant}": train_psi.fn(store, file, dataset, features[name], acted[member["name"]],
                                                      variant, successor, CANONICAL)
                   for name in features for variant in ("phi", "delta")}
        assert len(trained["state/phi"].psi) == 4 and resolve_in_store(store, trained["state/phi"].sf_path).is_file()
        fqe = train_fqe.fn(store, file, dataset, acted[member["name"]], successor, CANONICAL)
        assert np.isfinite(fqe)
        branches.append(PolicyBranch(pid, acted[member["name"]], trained, fqe))
        policies.append({"policy_id": pid, "name": member["name"], "measured_return": value})
    assert aggregate.fn(store, dataset.key, dataset, CANONICAL, branches) == 5 * 4
    policies[-1]["measured_return"] = None  # one unmeasured policy gets ranked
    (count,), = catalog.query("select count(*) from psi")
    assert count == 5 * 4
    (baselines,), = catalog.query("select count(*) from baselines")
    assert baselines == 5 * 4  # actions, action MSE (plain and time-weighted) and FQE per policy
    steps = read_steps(dataset.directory(store))
    first = zoo[0]
    policy_actions = read_matrix(resolve_in_store(store, acted[first["name"]].path), "action")
    taken = ~steps["is_last"]
    for demonstrations, rows in ((None, taken), ([1], taken & (steps["episode"] == 1))):
        aggregate.fn(store, dataset.key, dataset, CANONICAL, branches, demonstrations)
        stored = catalog.baseline_vectors(dataset.key, [policies[0]["policy_id"]])["action_mse"]
        by_hand = np.mean((policy_actions[rows] - steps["action"][rows]) ** 2)
        assert stored[policies[0]["policy_id"]] == [pytest.approx(by_hand, rel=1e-5)]
    with pytest.raises(ValueError, match=r"evaluation.demonstrations .*\[99\] are not in the dataset"):
        aggregate.fn(store, dataset.key, dataset, CANONICAL, branches, [99])
    aggregate.fn(store, dataset.key, dataset, CANONICAL, branches)
    recorded = record_outcomes.fn(store, [
        {"policy_id": policies[0]["policy_id"], "task": "drawer-open-v3",
         "measurement": {"mean_return": 1.0, "stderr": 0.1}, "error": None},
        {"policy_id": policies[1]["policy_id"], "task": "drawer-open-v3", "measurement": None,
         "error": "broken: fix the checkpoint"}])
    assert recorded["drawer-open-v3"][policies[0]["policy_id"]] == 1.0
    assert catalog.query("select status, measured_return from policies where policy_id = ?",
                         [policies[0]["policy_id"]]) == [("ok", 1.0)]
    assert catalog.query("select status, error from policies where policy_id = ?",
                         [policies[1]["policy_id"]]) == [("failed", "broken: fix the checkpoint")]
    labels = {f"{n}/{v}": features[n] for n in features for v in ("phi", "delta")}
    catalog.start_run("run-1", {}, "drawer-open-v3")
    result = evaluate.fn(store, "run-1", "drawer-open-v3", dataset, dataset.key, policies, labels,
                         {"folds": 2, "repeats": 2, "seed": 0, "alpha": 1.0, "offline": True, **PAPER_ANSWER}, 0.99)
    names = [row["representation"] for row in result["rows"]]
    assert names[0] == "Actions" and "π2vec BEST-φ" in names and "FQE (OPE)" in names
    assert {"action MSE (no fit)", "action MSE (fit)", "time-weighted action MSE (no fit)"} <= set(names)
    assert [r["name"] for r in result["ranking"]] == [policies[-1]["name"]]
    ranked = result["ranking"][0]
    assert ranked["gp_low"] <= ranked["gp_mean"] <= ranked["gp_high"]
    assert [n["name"] for n in ranked["neighbours"]] and len(ranked["neighbours"]) == 3
    gp_row = f"GP on {result['ranked_with']}"
    assert gp_row in names
    (metrics,), = catalog.query("select count(*) from metrics where run_id = 'run-1'")
    assert metrics == len(METRICS) * len(names) + 1  # and the GP's coverage
    (mmrv_rows,), = catalog.query("select count(*) from metrics where run_id = 'run-1' and metric = 'mmrv'")
    assert mmrv_rows == len(names)
    (coverage,), = catalog.query("select mean from metrics where run_id = 'run-1' and metric = 'coverage'")
    assert coverage == result["calibration"]["coverage"] and 0 <= coverage <= 1
    assert catalog.query("select policy_id from intervals where run_id = 'run-1'") == [(ranked["policy_id"],)]
    recommended = recommend.fn(store, "run-1")
    assert sum(r["episodes"] for r in recommended) == 3  # [selection] budget; policies[1] failed: never recommended
    assert policies[1]["policy_id"] not in {r["policy_id"] for r in recommended}
    assert [row[1] for row in catalog.latest_recommendation()] == [r["name"] for r in recommended]
    directory = Path(report.fn(str(tmp_path / "reports"), "run-1", result))
    assert {"report.md", "report.html", "scatter.png", "metrics.png"} <= {p.name for p in directory.iterdir()}
    assert "π2vec BEST-φ" in (directory / "report.md").read_text()
    scales = {row["representation"]: row["scale"] for row in result["rows"]}
    assert scales["FQE (OPE)"] == scales["action MSE (no fit)"] == scales["time-weighted action MSE (no fit)"] == "estimate"
    assert scales["Actions"] == scales["π2vec BEST-φ"] == scales["action MSE (fit)"] == "return"
    assert "Action MSE: against the logged actions of every episode (none marked" in (directory / "report.md").read_text()
    assert "The time-weighted row weighs each step by how fast" in (directory / "report.md").read_text()
    assert "Pearson r ↑ | MMRV ↓" in (directory / "report.md").read_text()
    assert "plot each estimate on its own scale" in (directory / "report.md").read_text()
    json.dumps(result)  # task results stay small and serialisable

    # another answer rule: its row joins the table, and `pi2vec rank` (catalog only) rebuilds its pool
    catalog.start_run("run-2", {}, "drawer-open-v3")
    joined = evaluate.fn(store, "run-2", "drawer-open-v3", dataset, dataset.key, policies, labels,
                         {"folds": 2, "repeats": 2, "seed": 0, "alpha": 1.0, "offline": False,
                          "answer": "best-of-all", "predictor": "ridge"}, 0.99)
    names = [row["representation"] for row in joined["rows"]]
    assert "π2vec answer (best-of-all)" in names and "π2vec state ⊕ Actions" in names
    state = load_state(catalog, "run-2")
    assert state.study.answer == "best-of-all" and "π2vec Δrandom ⊕ Actions" in state.snapshot.candidates
    text = (Path(report.fn(str(tmp_path / "reports"), "run-2", joined)) / "report.md").read_text()
    assert f"Ranking (π2vec answer (best-of-all)): {joined['ranked_with']}, chosen by inner cross-validation" in text
    parts = [state.snapshot.representations["π2vec state"], state.snapshot.representations["Actions"]]
    np.testing.assert_allclose(state.snapshot.representations["π2vec state ⊕ Actions"], join_blocks(parts))

    # the rule that averages each candidate with action MSE: no table row per averaged candidate, and
    # `pi2vec rank` rebuilds the same pool from the catalog
    catalog.start_run("run-2b", {}, "drawer-open-v3")
    averaged = evaluate.fn(store, "run-2b", "drawer-open-v3", dataset, dataset.key, policies, labels,
                           {"folds": 2, "repeats": 2, "seed": 0, "alpha": 1.0, "offline": False,
                            "answer": "best-averaged-with-action-mse"}, 0.99)
    names = [row["representation"] for row in averaged["rows"]]
    assert "π2vec answer (best-averaged-with-action-mse, GP mean)" in names
    assert not any(name.endswith(" + action MSE") for name in names if not name.startswith(("GP on", "jackknife on")))
    state = load_state(catalog, "run-2b")
    assert "π2vec state ⊕ Actions + action MSE" in state.snapshot.candidates
    # the time-weighted error's order is the candidate (the default); with action_error = "plain" the plain one's
    assert "time-weighted action MSE (its order)" in state.snapshot.candidates
    catalog.start_run("run-2c", {}, "drawer-open-v3")
    plain = evaluate.fn(store, "run-2c", "drawer-open-v3", dataset, dataset.key, policies, labels,
                        {"folds": 2, "repeats": 2, "seed": 0, "alpha": 1.0, "offline": False,
                         "action_error": "plain"}, 0.99)
    plain_rows = [row["representation"] for row in plain["rows"]]
    assert "action MSE (no fit)" in plain_rows and "time-weighted action MSE (no fit)" not in plain_rows
    assert "action MSE (its order)" in load_state(catalog, "run-2c").snapshot.candidates
    assert averaged["ranked_with"] in state.snapshot.candidates
    # here an averaged candidate ranks: its intervals, and their held-out check, are the jackknife's
    assert averaged["ranked_with"].endswith(" + action MSE") and averaged["ranking"][0]["predictor"] == "anchored"
    assert f"jackknife on {averaged['ranked_with']}" in names and averaged["calibration"]["method"] == "jackknife"
    text = (Path(report.fn(str(tmp_path / "reports"), "run-2b", averaged)) / "report.md").read_text()
    assert "leave-one-out (jackknife)" in text and "jackknife " in text

    # the cross-validation folds follow the policies, not the order they were listed in
    catalog.start_run("run-3", {}, "drawer-open-v3")
    reordered = evaluate.fn(store, "run-3", "drawer-open-v3", dataset, dataset.key, policies[::-1], labels,
                            {"folds": 2, "repeats": 2, "seed": 0, "alpha": 1.0, "offline": True, **PAPER_ANSWER}, 0.99)
    assert reordered["rows"] == result["rows"] and reordered["ranked_with"] == result["ranked_with"]
    assert reordered["ranking"] == result["ranking"]

    # ... and not their ids: a zoo rebuilt in a fresh store has other bytes, hence other ids, whose
    # order here is the reverse of the first ids'; the same names and vectors give the same table
    by_old_id = sorted(range(len(policies)), key=lambda i: policies[i]["policy_id"])
    new_id = {policies[i]["policy_id"]: f"rebuilt-{len(policies) - rank:02d}" for rank, i in enumerate(by_old_id)}
    aggregate.fn(store, dataset.key, dataset, CANONICAL,
                 [dataclasses.replace(b, policy_id=new_id[b.policy_id]) for b in branches])
    catalog.start_run("run-4", {}, "drawer-open-v3")
    rebuilt = evaluate.fn(store, "run-4", "drawer-open-v3", dataset, dataset.key,
                          [{**p, "policy_id": new_id[p["policy_id"]]} for p in policies], labels,
                          {"folds": 2, "repeats": 2, "seed": 0, "alpha": 1.0, "offline": True, **PAPER_ANSWER}, 0.99)
    assert rebuilt["rows"] == result["rows"]
    assert [r["name"] for r in rebuilt["ranking"]] == [r["name"] for r in result["ranking"]]


def test_evaluate_with_too_few_measured_policies_says_what_to_do(store, dataset):
    with pytest.raises(ValueError, match="cannot be split into 2 folds"):
        evaluate.fn(store, "run-x", "s", dataset, dataset.key, [{"policy_id": "a", "name": "a", "measured_return": 1.0}], {},
                    {"folds": 2, "repeats": 1, "seed": 0, "alpha": 1.0}, 0.99)


def test_a_run_recorded_before_the_inner_cv_fields_is_re_ranked_as_it_was():
    from pi2vec_core.study import StudyConfig
    from tasks.ranking import recorded_study

    before = {"folds": 3, "repeats": 10, "seed": 0, "alpha": 1.0, "answer": "best-joined", "predictor": "gp"}
    old = recorded_study(before)  # ranking_inputs of a run from before 2026-12-23's fields
    assert (old.inner_repeats, old.prefer_estimates, old.answer) == (1, False, "best-joined")
    assert old.inner_criterion == "regret_at_1"  # and before 2026-12-24's
    assert old.action_error == "plain"  # it ranked by the plain error's order
    assert old.prefer_margin == 1.0  # and kept an estimate within one standard error
    assert old.error_rank_weight == 0.0  # and ranked in the answer's own order
    assert recorded_study(dataclasses.asdict(StudyConfig())) == StudyConfig()  # a run of today keeps today's
    with pytest.raises(ValueError, match=r"does not know \(rank_temperature\): it was made by another pi2vec"):
        recorded_study({**before, "rank_temperature": 2.0})  # a run of a newer pi2vec
