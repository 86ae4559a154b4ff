"""The DuckDB catalog: policies keyed by (policy, task), old stores migrated, read-only opening."""

import duckdb
import numpy as np
import pytest

from storage.catalog import Catalog, MissingCatalogError

OLD_POLICIES = """
create table policies (
    policy_id varchar primary key, name varchar, reference varchar, kind varchar, task varchar,
    added_at timestamp, measured_return double, return_stderr double, success_rate double,
    status varchar, error varchar
);
insert into policies values ('abc', 'random-0', 'zoo/random-0.pt', 'random', 'assembly-v3', now(), 12.5,
                             1.0, 0.0, 'ok', null);
"""


def test_the_same_bytes_in_two_tasks_keep_two_measured_returns(tmp_path):
    catalog = Catalog(tmp_path)
    for task, value in (("assembly-v3", 10.0), ("drawer-open-v3", 300.0)):
        catalog.upsert_policy("same-bytes", "random-0", "zoo/random-0.pt", "random", task)
        catalog.set_measured_return("same-bytes", task, value, 1.0, 0.0)
    rows = catalog.query("select task, measured_return from policies where policy_id = 'same-bytes' order by task")
    assert rows == [("assembly-v3", 10.0), ("drawer-open-v3", 300.0)]
    catalog.mark_failed("same-bytes", "assembly-v3", "broken in assembly")
    statuses = dict(catalog.query("select task, status from policies where policy_id = 'same-bytes'"))
    assert statuses == {"assembly-v3": "failed", "drawer-open-v3": "ok"}
    # Re-registering keeps the measured return of that task only.
    catalog.upsert_policy("same-bytes", "random-0", "zoo/random-0.pt", "random", "drawer-open-v3")
    assert catalog.query("select measured_return from policies where task = 'drawer-open-v3'") == [(300.0,)]


def test_ranking_joins_the_policies_of_the_run_task(tmp_path):
    catalog = Catalog(tmp_path)
    for task in ("assembly-v3", "drawer-open-v3"):
        catalog.upsert_policy("p", f"name-in-{task}", "p.pt", "checkpoint", task)
    catalog.start_run("run-1", {}, "drawer-open-v3")
    catalog.write_results("run-1", [("p", "π2vec random", 5.0, False)], [])
    assert catalog.ranking("run-1") == [("name-in-drawer-open-v3", "p", "π2vec random", 5.0)]


def test_a_store_keyed_by_policy_alone_is_migrated_without_loss(tmp_path):
    con = duckdb.connect(str(tmp_path / "pi2vec.duckdb"))
    con.execute(OLD_POLICIES)
    con.close()
    catalog = Catalog(tmp_path)
    assert catalog.query("select policy_id, task, measured_return from policies") == [("abc", "assembly-v3", 12.5)]
    catalog.upsert_policy("abc", "random-0", "zoo/random-0.pt", "random", "drawer-open-v3")
    assert catalog.query("select count(*) from policies where policy_id = 'abc'") == [(2,)]


def test_opening_a_store_without_a_catalog_read_only_creates_nothing(tmp_path):
    with pytest.raises(MissingCatalogError, match="holds no pi2vec catalog"):
        Catalog.open_existing(tmp_path / "nowhere")
    assert not (tmp_path / "nowhere").exists()


def test_episodes_make_the_measured_return_and_a_rollout_rerun_replaces_only_rollouts(tmp_path):
    catalog = Catalog(tmp_path)
    catalog.upsert_policy("p", "bc-1", "p.pt", "bc", "assembly-v3")
    recorded = catalog.record_outcomes("assembly-v3", [("p", (2.0, 1.0, 0.0), None, [1.0, 3.0])])
    assert recorded == {"p": 2.0}
    assert catalog.record_episodes("p", "assembly-v3", [8.0]) == (4.0, 3)  # (1 + 3 + 8) / 3
    again = catalog.record_outcomes("assembly-v3", [("p", (5.0, 0.0, 0.0), None, [5.0, 5.0])])
    assert again == {"p": 6.0}  # rollouts replaced (5, 5), the measured episode kept (8)
    (stderr, episodes), = catalog.query("select return_stderr, episodes from policies where policy_id = 'p'")
    assert episodes == 3 and stderr == pytest.approx(np.std([5.0, 5.0, 8.0], ddof=1) / np.sqrt(3))
    assert sorted(catalog.episode_returns("assembly-v3", ["p"])["p"]) == [5.0, 5.0, 8.0]
    # registering the policy again keeps its measurement
    catalog.upsert_policy("p", "bc-1", "p.pt", "bc", "assembly-v3")
    assert catalog.query("select measured_return, episodes from policies") == [(6.0, 3)]


def test_a_sidecar_mean_counts_until_episodes_are_recorded(tmp_path):
    catalog = Catalog(tmp_path)
    catalog.upsert_policy("c", "robot-ckpt", "c.pt", "checkpoint", "assembly-v3")
    assert catalog.record_outcomes("assembly-v3", [("c", (321.5, None, None), None)]) == {"c": 321.5}
    catalog.record_episodes("c", "assembly-v3", [100.0, 200.0])
    assert catalog.record_outcomes("assembly-v3", [("c", (321.5, None, None), None)]) == {"c": 150.0}


def test_recording_episodes_of_an_unknown_policy_fails_and_writes_nothing(tmp_path):
    catalog = Catalog(tmp_path)
    with pytest.raises(KeyError, match="not in the catalog"):
        catalog.record_episodes("nope", "assembly-v3", [1.0])
    assert catalog.query("select count(*) from episodes") == [(0,)]
