"""The DuckDB catalog ``<store>/pi2vec.duckdb``: policies, Ψ, runs, predictions, metrics.

Every write is one transaction with a delete-then-insert on the natural key, so a rerun
replaces rows instead of duplicating them and a killed write leaves the previous rows.
Query it without project code: ``duckdb pi2vec-store/pi2vec.duckdb "select * from metrics"``.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections.abc import Iterator, Sequence
from datetime import datetime, timezone
from pathlib import Path

import duckdb

SCHEMA = """
create table if not exists policies (
    policy_id varchar,               -- sha256 of the checkpoint bytes or of the expert spec
    name varchar, reference varchar, kind varchar,
    task varchar,                    -- the same bytes measured in two tasks are two rows
    added_at timestamp, measured_return double, return_stderr double, success_rate double,
    status varchar,                  -- ok | failed
    error varchar,
    primary key (policy_id, task)
);
create table if not exists checkpoints (   -- registered with `pi2vec add`
    path varchar primary key, added_at timestamp
);
create table if not exists psi (
    policy_id varchar, encoder varchar, variant varchar, dataset_key varchar,
    sf_key varchar, vector double[], created_at timestamp,
    primary key (policy_id, encoder, variant, dataset_key)
);
create table if not exists baselines (     -- actions (AOPS) and fqe value per policy
    policy_id varchar, baseline varchar, dataset_key varchar, vector double[], created_at timestamp,
    primary key (policy_id, baseline, dataset_key)
);
create table if not exists runs (
    run_id varchar primary key, started_at timestamp, finished_at timestamp, status varchar,
    config json, report_dir varchar
);
alter table runs add column if not exists task_states json;  -- task name -> {state: count}
alter table runs add column if not exists task varchar;       -- the setting the run evaluated
alter table runs add column if not exists stage_seconds json; -- stage -> wall seconds
alter table runs add column if not exists ranking_inputs json; -- what `pi2vec rank/next/measure` re-rank from
alter table policies add column if not exists episodes integer; -- episodes behind measured_return (null: a mean only)
alter table checkpoints add column if not exists error varchar;  -- this file's own fault (its sidecar), from the last run
create table if not exists episodes (     -- one row per measured episode return
    policy_id varchar, task varchar, source varchar,   -- rollout (the pipeline's ground truth) | measured | declared
    episode_return double, recorded_at timestamp
);
create table if not exists declared_returns (  -- `pi2vec add --returns returns.csv`: the user's measurements
    policy_id varchar primary key, reference varchar, returns double[], source varchar, recorded_at timestamp
);
create table if not exists intervals (    -- GP mean and interval of each unmeasured policy of a run
    run_id varchar, policy_id varchar, representation varchar, gp_mean double, gp_low double, gp_high double,
    level double, warning varchar, neighbours json, primary key (run_id, policy_id)
);
create table if not exists recommendations (  -- which policies to evaluate next, newest batch last
    created_at timestamp, run_id varchar, task varchar, position integer, policy_id varchar, name varchar,
    episodes integer, gp_mean double, gp_std double, score double, rule varchar
);
alter table recommendations add column if not exists episodes integer;  -- stores of the first version
create table if not exists predictions (
    run_id varchar, policy_id varchar, representation varchar, predicted_value double,
    measured boolean, primary key (run_id, policy_id, representation)
);
create table if not exists metrics (
    run_id varchar, representation varchar, setting varchar, metric varchar,
    mean double, ci_low double, ci_high double, folds integer,
    primary key (run_id, representation, setting, metric)
);
"""

# Stores written before policies were keyed by (policy_id, task) get the new key in place.
MIGRATE_POLICIES_KEY = """
create table policies_by_task as select * from policies;
drop table policies;
create table policies (
    policy_id varchar, name varchar, reference varchar, kind varchar, task varchar,
    added_at timestamp, measured_return double, return_stderr double, success_rate double,
    status varchar, error varchar, episodes integer, primary key (policy_id, task)
);
insert into policies select * from policies_by_task;
drop table policies_by_task;
"""


def _summarise_episodes(con, policy_id: str, task: str) -> None:
    """A policy with episodes on record: measured return = their mean, stderr and count from them."""
    n, mean, std = con.execute("select count(*), avg(episode_return), stddev_samp(episode_return) from episodes "
                               "where policy_id = ? and task = ?", [policy_id, task]).fetchone()
    if n:
        stderr = None if std is None else std / n**0.5
        con.execute("update policies set measured_return = ?, return_stderr = ?, episodes = ? "
                    "where policy_id = ? and task = ?", [mean, stderr, n, policy_id, task])


class MissingCatalogError(FileNotFoundError):
    """A read-only command was pointed at a store that holds no catalog."""


_LOCK = threading.Lock()  # one connection at a time in this process
LOCK_WAIT_SECONDS = 120.0


def connect(path: Path) -> duckdb.DuckDBPyConnection:
    """Open the catalog, waiting while another process holds DuckDB's file lock (runs are short writes)."""
    deadline = time.monotonic() + LOCK_WAIT_SECONDS
    delay = 0.05
    while True:
        try:
            # one DuckDB thread: the catalog's queries are tiny, and fewer threads leave less to race at close
            return duckdb.connect(str(path), config={"threads": 1})
        except duckdb.IOException as error:
            if "lock" not in str(error).lower() or time.monotonic() > deadline:
                raise
            time.sleep(delay)
            delay = min(delay * 2, 1.0)


def now() -> datetime:
    return datetime.now(timezone.utc).replace(tzinfo=None)


class Catalog:
    def __init__(self, store: str | Path):
        self.path = Path(store) / "pi2vec.duckdb"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self.transaction() as con:
            con.execute(SCHEMA)
            key = con.execute("select constraint_column_names from duckdb_constraints() "
                              "where table_name = 'policies' and constraint_type = 'PRIMARY KEY'").fetchone()
            if key and list(key[0]) == ["policy_id"]:
                con.execute(MIGRATE_POLICIES_KEY)

    @classmethod
    def open_existing(cls, store: str | Path) -> "Catalog":
        """The store's catalog; raises MissingCatalogError (and creates nothing) if there is none."""
        path = Path(store) / "pi2vec.duckdb"
        if not path.is_file():
            raise MissingCatalogError(
                f"{store} holds no pi2vec catalog ({path} does not exist): check --store / $PI2VEC_STORE, "
                "or run `pi2vec run` first")
        return cls(store)

    @contextlib.contextmanager
    def transaction(self) -> Iterator[duckdb.DuckDBPyConnection]:
        with _LOCK:
            con = connect(self.path)
            try:
                con.execute("begin transaction")
                yield con
                con.execute("commit")
            except BaseException:
                con.execute("rollback")
                raise
            finally:
                con.close()

    def query(self, sql: str, params: Sequence = ()) -> list[tuple]:
        with _LOCK:
            con = connect(self.path)
            try:
                return con.execute(sql, list(params)).fetchall()
            finally:
                con.close()

    # -- policies ---------------------------------------------------------------------------

    def upsert_policy(self, policy_id: str, name: str, reference: str, kind: str, task: str,
                      status: str = "ok", error: str | None = None) -> None:
        self.upsert_policies([(policy_id, name, reference, kind, task, status, error)])

    def upsert_policies(self, rows: Sequence[tuple]) -> None:
        """(policy_id, name, reference, kind, task, status, error) rows, in one transaction; a known
        (policy, task) keeps its added_at and measured return."""
        with self.transaction() as con:
            for policy_id, name, reference, kind, task, status, error in rows:
                key = [policy_id, task]
                kept = con.execute(
                    "select added_at, measured_return, return_stderr, success_rate, episodes from policies "
                    "where policy_id = ? and task = ?", key).fetchone() or (now(), None, None, None, None)
                con.execute("delete from policies where policy_id = ? and task = ?", key)
                con.execute("insert into policies (policy_id, name, reference, kind, task, added_at, measured_return, "
                            "return_stderr, success_rate, episodes, status, error) "
                            "values (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                            [policy_id, name, reference, kind, task, *kept, status, error])

    def set_measured_return(self, policy_id: str, task: str, mean: float, stderr: float | None,
                            success_rate: float | None) -> None:
        self.record_outcomes(task, [(policy_id, (mean, stderr, success_rate), None)])

    def mark_failed(self, policy_id: str, task: str, error: str) -> None:
        self.record_outcomes(task, [(policy_id, None, error)])

    def record_outcomes(self, task: str, outcomes: Sequence[tuple]) -> dict[str, float | None]:
        """(policy_id, (mean, stderr, success_rate) or None, error or None[, episode returns[, source]])
        per policy, in one transaction: an error marks the policy failed, else a measurement is
        stored. Episodes replace the policy's earlier episodes of the same source ("rollout", the
        default, or "declared": a returns CSV); a policy with episodes on record gets the mean of
        all of them (rollouts, declared and `pi2vec measure`d ones).

        Returns policy_id -> measured return now on record (None: unmeasured)."""
        out = {}
        with self.transaction() as con:
            for policy_id, measurement, error, *rest in outcomes:
                episodes, source = (rest + [None, "rollout"][len(rest):])[:2]
                key = [policy_id, task]
                if error is not None:
                    con.execute("update policies set status = 'failed', error = ? where policy_id = ? and task = ?",
                                [error, *key])
                elif measurement is not None:
                    con.execute("update policies set measured_return = ?, return_stderr = ?, success_rate = ? "
                                "where policy_id = ? and task = ?", [*measurement, *key])
                if episodes is not None:
                    con.execute("delete from episodes where policy_id = ? and task = ? and source = ?", [*key, source])
                    con.executemany("insert into episodes values (?, ?, ?, ?, ?)",
                                    [(*key, source, float(r), now()) for r in episodes])
                _summarise_episodes(con, *key)
                row = con.execute("select measured_return from policies where policy_id = ? and task = ?", key).fetchone()
                out[policy_id] = row[0] if row else None
        return out

    def record_episodes(self, policy_id: str, task: str, returns: Sequence[float]) -> tuple[float, int]:
        """Append measured episode returns of one policy; returns (its measured return now, episodes)."""
        with self.transaction() as con:
            known = con.execute("select count(*) from policies where policy_id = ? and task = ?", [policy_id, task]).fetchone()
            if not known[0]:
                raise KeyError(f"policy {policy_id[:12]} is not in the catalog for task {task!r}")
            con.executemany("insert into episodes values (?, ?, 'measured', ?, ?)",
                            [(policy_id, task, float(r), now()) for r in returns])
            _summarise_episodes(con, policy_id, task)
            return tuple(con.execute("select measured_return, episodes from policies where policy_id = ? and task = ?",
                                     [policy_id, task]).fetchone())

    def episode_returns(self, task: str, policy_ids: Sequence[str]) -> dict[str, list[float]]:
        """policy_id -> every episode return on record (rollouts and measured), oldest first."""
        if not policy_ids:
            return {}
        rows = self.query(f"select policy_id, episode_return from episodes where task = ? and policy_id in "
                          f"({','.join('?' * len(policy_ids))}) order by recorded_at", [task, *policy_ids])
        out: dict[str, list[float]] = {}
        for policy_id, value in rows:
            out.setdefault(policy_id, []).append(value)
        return out

    def policies(self, policy_ids: Sequence[str] | None = None) -> list[dict]:
        sql = "select * from policies"
        params: list = []
        if policy_ids is not None:
            if not policy_ids:
                return []
            sql += f" where policy_id in ({','.join('?' * len(policy_ids))})"
            params = list(policy_ids)
        with _LOCK:
            con = connect(self.path)
            try:
                cursor = con.execute(sql + " order by added_at, name", params)
                columns = [d[0] for d in cursor.description]
                return [dict(zip(columns, row)) for row in cursor.fetchall()]
            finally:
                con.close()

    def settings_of_policy(self, policy_id: str) -> set[str]:
        """The settings (tasks) in which the policy with these bytes has a row."""
        return {row[0] for row in self.query("select task from policies where policy_id = ?", [policy_id])}

    def settings_of_policy_name(self, name: str) -> set[str]:
        """The settings (tasks) in which a policy of this name has a row."""
        return {row[0] for row in self.query("select task from policies where name = ?", [name])}

    def policy_counts(self) -> tuple[int, int, int]:
        """(policies, failed, measured) over every setting; a failed policy counts as failed only, measured or not."""
        (policies, failed, measured), = self.query(
            "select count(*), count(*) filter (where status = 'failed'), "
            "count(measured_return) filter (where status is distinct from 'failed') from policies")
        return policies, failed, measured

    def failed_policies(self) -> list[tuple[str, str]]:
        """(name, error) of each failed policy row."""
        return self.query("select name, error from policies where status = 'failed'")

    def declare_returns(self, rows: Sequence[tuple[str, str, Sequence[float]]], source: str) -> None:
        """(policy_id, reference, episode returns) measured by the user (a returns CSV), in one
        transaction; a checkpoint declared again gets the new returns. Runs record them as its
        "declared" episodes, in whichever setting the checkpoint is ranked."""
        with self.transaction() as con:
            for policy_id, reference, returns in rows:
                con.execute("delete from declared_returns where policy_id = ?", [policy_id])
                con.execute("insert into declared_returns values (?, ?, ?, ?, ?)",
                            [policy_id, reference, [float(r) for r in returns], source, now()])

    def declared_returns(self) -> dict[str, list[float]]:
        """policy_id -> the episode returns declared for it."""
        return {row[0]: list(row[1]) for row in self.query("select policy_id, returns from declared_returns")}

    def register_checkpoint(self, path: str) -> None:
        with self.transaction() as con:
            con.execute("delete from checkpoints where path = ?", [path])
            con.execute("insert into checkpoints (path, added_at) values (?, ?)", [path, now()])

    def checkpoints(self) -> list[str]:
        return [row[0] for row in self.query("select path from checkpoints order by added_at, path")]

    def failed_checkpoint_files(self) -> list[tuple[str, str]]:
        """(path, error) of each registered checkpoint file that failed on its own in the last run, by path."""
        return self.query("select path, error from checkpoints where error is not null order by path")

    def record_checkpoint_errors(self, errors: dict[str, str | None]) -> None:
        """Registered path -> the fault of that file in the last run (None: it was fine). A copy of good
        bytes with a bad sidecar fails as a file; the policy (the bytes) stays ok."""
        with self.transaction() as con:
            con.executemany("update checkpoints set error = ? where path = ?",
                            [(error, path) for path, error in errors.items()])

    def forget_policy(self, policy_id: str, paths: Sequence[str]) -> dict[str, int]:
        """Delete a policy from the catalog in one transaction: its rows in every setting, its episodes and
        declared returns, its Ψ and baselines, and the registered ``paths``. Past runs' predictions,
        intervals and recommendations stay (they are the record of those runs).

        Returns table -> rows deleted."""
        deleted = {}
        with self.transaction() as con:
            for table in ("policies", "episodes", "declared_returns", "psi", "baselines"):
                (count,), = con.execute(f"select count(*) from {table} where policy_id = ?", [policy_id]).fetchall()
                con.execute(f"delete from {table} where policy_id = ?", [policy_id])
                deleted[table] = count
            deleted["checkpoints"] = 0
            for path in dict.fromkeys(paths):
                (count,), = con.execute("select count(*) from checkpoints where path = ?", [path]).fetchall()
                con.execute("delete from checkpoints where path = ?", [path])
                deleted["checkpoints"] += count
        return deleted

    # -- representations --------------------------------------------------------------------

    def upsert_psi(self, policy_id: str, encoder: str, variant: str, dataset_key: str, sf_key: str,
                   vector: Sequence[float]) -> None:
        self.upsert_representations(dataset_key, [(policy_id, encoder, variant, sf_key, vector)], [])

    def upsert_baseline(self, policy_id: str, baseline: str, dataset_key: str, vector: Sequence[float]) -> None:
        self.upsert_representations(dataset_key, [], [(policy_id, baseline, vector)])

    def upsert_representations(self, dataset_key: str, psi: Sequence[tuple], baselines: Sequence[tuple]) -> None:
        """Ψ rows (policy_id, encoder, variant, sf_key, vector) and baseline rows (policy_id, baseline,
        vector) of one D_can, replacing the rows with the same key, in one transaction."""
        with self.transaction() as con:
            for policy_id, encoder, variant, sf_key, vector in psi:
                con.execute(
                    "delete from psi where policy_id = ? and encoder = ? and variant = ? and dataset_key = ?",
                    [policy_id, encoder, variant, dataset_key])
                con.execute("insert into psi values (?, ?, ?, ?, ?, ?, ?)",
                            [policy_id, encoder, variant, dataset_key, sf_key, list(map(float, vector)), now()])
            for policy_id, baseline, vector in baselines:
                con.execute("delete from baselines where policy_id = ? and baseline = ? and dataset_key = ?",
                            [policy_id, baseline, dataset_key])
                con.execute("insert into baselines values (?, ?, ?, ?, ?)",
                            [policy_id, baseline, dataset_key, list(map(float, vector)), now()])

    def psi_row_count(self) -> int:
        """How many Ψ rows the catalog holds (every policy, encoder, variant and dataset)."""
        (count,), = self.query("select count(*) from psi")
        return count

    def psi_vectors(self, dataset_key: str, policy_ids: Sequence[str]) -> dict[tuple[str, str], dict[str, list[float]]]:
        """(encoder, variant) -> policy_id -> Ψ, for the given policies."""
        if not policy_ids:
            return {}
        rows = self.query(
            f"select encoder, variant, policy_id, vector from psi where dataset_key = ? "
            f"and policy_id in ({','.join('?' * len(policy_ids))})",
            [dataset_key, *policy_ids],
        )
        out: dict[tuple[str, str], dict[str, list[float]]] = {}
        for encoder, variant, policy_id, vector in rows:
            out.setdefault((encoder, variant), {})[policy_id] = vector
        return out

    def baseline_vectors(self, dataset_key: str, policy_ids: Sequence[str]) -> dict[str, dict[str, list[float]]]:
        if not policy_ids:
            return {}
        rows = self.query(
            f"select baseline, policy_id, vector from baselines where dataset_key = ? "
            f"and policy_id in ({','.join('?' * len(policy_ids))})",
            [dataset_key, *policy_ids],
        )
        out: dict[str, dict[str, list[float]]] = {}
        for baseline, policy_id, vector in rows:
            out.setdefault(baseline, {})[policy_id] = vector
        return out

    # -- runs, predictions, metrics ---------------------------------------------------------

    def mark_interrupted_runs(self) -> int:
        """Runs left 'running' by a killed process (call while holding the store lock)."""
        with self.transaction() as con:
            (count,), = con.execute("select count(*) from runs where status = 'running'").fetchall()
            con.execute("update runs set status = 'interrupted' where status = 'running'")
            return count

    def start_run(self, run_id: str, config: dict, task: str | None = None) -> None:
        with self.transaction() as con:
            con.execute("delete from runs where run_id = ?", [run_id])
            con.execute("insert into runs (run_id, started_at, status, config, task) values (?, ?, 'running', ?, ?)",
                        [run_id, now(), json.dumps(config, default=str), task])

    def set_run_setting(self, run_id: str, task: str) -> None:
        with self.transaction() as con:
            con.execute("update runs set task = ? where run_id = ?", [task, run_id])

    def finish_run(self, run_id: str, status: str, report_dir: str | None, task_states: dict | None = None,
                   stage_seconds: dict | None = None) -> None:
        with self.transaction() as con:
            con.execute("update runs set finished_at = ?, status = ?, report_dir = ?, task_states = ?, "
                        "stage_seconds = ? where run_id = ?",
                        [now(), status, report_dir, json.dumps(task_states or {}), json.dumps(stage_seconds or {}),
                         run_id])

    def write_results(self, run_id: str, predictions: list[tuple], metrics: list[tuple]) -> None:
        """predictions: (policy_id, representation, value, measured); metrics: (representation, setting,
        metric, mean, low, high, folds)."""
        with self.transaction() as con:
            con.execute("delete from predictions where run_id = ?", [run_id])
            con.execute("delete from metrics where run_id = ?", [run_id])
            if predictions:
                con.executemany("insert into predictions values (?, ?, ?, ?, ?)", [(run_id, *p) for p in predictions])
            if metrics:
                con.executemany("insert into metrics values (?, ?, ?, ?, ?, ?, ?, ?)", [(run_id, *m) for m in metrics])

    def set_ranking_inputs(self, run_id: str, inputs: dict) -> None:
        with self.transaction() as con:
            con.execute("update runs set ranking_inputs = ? where run_id = ?", [json.dumps(inputs), run_id])

    def write_intervals(self, run_id: str, entries: Sequence[dict]) -> None:
        """The GP mean, interval, warning and nearest measured policies of each ranked policy of a run."""
        with self.transaction() as con:
            con.execute("delete from intervals where run_id = ?", [run_id])
            if not entries:
                return
            con.executemany("insert into intervals values (?, ?, ?, ?, ?, ?, ?, ?, ?)", [
                (run_id, e["policy_id"], e["representation"], e["gp_mean"], e["gp_low"], e["gp_high"], e["level"],
                 e["warning"], json.dumps(e["neighbours"])) for e in entries])

    def write_recommendation(self, run_id: str, task: str, rows: Sequence[dict]) -> None:
        """A new batch of evaluations to run next (the newest batch is the current one)."""
        created = now()
        if not rows:
            return
        with self.transaction() as con:
            con.executemany("insert into recommendations (created_at, run_id, task, position, policy_id, name, episodes, "
                            "gp_mean, gp_std, score, rule) values (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)", [
                (created, run_id, task, r["position"], r["policy_id"], r["name"], r["episodes"], r["gp_mean"],
                 r["gp_std"], r["score"], r["rule"]) for r in rows])

    def latest_recommendation(self) -> list[tuple]:
        """(position, name, episodes, gp_mean, gp_std, score, rule, created_at) of the newest batch."""
        return self.query("select position, name, episodes, gp_mean, gp_std, score, rule, created_at from recommendations "
                          "where created_at = (select max(created_at) from recommendations) order by position")

    def latest_run(self, setting: str | None = None) -> str | None:
        """The newest completed run (of ``setting``, when given)."""
        where = "status = 'completed'" + (" and task = ?" if setting is not None else "")
        rows = self.query(f"select run_id from runs where {where} order by finished_at desc, run_id limit 1",
                          [setting] if setting is not None else [])
        return rows[0][0] if rows else None

    def completed_runs(self) -> tuple[int, datetime | None]:
        """(how many runs completed, when the last one finished)."""
        (runs, last), = self.query("select count(*), max(finished_at) from runs where status = 'completed'")
        return runs, last

    def report_dir(self, run_id: str) -> str | None:
        """Where the run's report was written; None for an unknown run or one without a report."""
        rows = self.query("select report_dir from runs where run_id = ?", [run_id])
        return rows[0][0] if rows else None

    def runs_on_dataset(self, dataset_key: str) -> list[dict]:
        """Completed runs whose ranking inputs are Ψ of dataset ``dataset_key`` (any D_can), oldest first."""
        rows = self.query("select run_id, task, finished_at from runs where status = 'completed' "
                          "and (ranking_inputs->>'$.catalog_key') like ? order by finished_at, run_id",
                          [f"{dataset_key}-%"])
        return [{"run_id": r, "setting": t, "finished_at": str(f)} for r, t, f in rows]

    def supersede_runs(self, run_ids: Sequence[str]) -> None:
        """Mark completed runs 'superseded' (their dataset name now holds other data): `rank`, `next`
        and `measure` no longer re-rank from them; `report --run` still shows them."""
        if run_ids:
            with self.transaction() as con:
                con.executemany("update runs set status = 'superseded' where run_id = ? and status = 'completed'",
                                [[r] for r in run_ids])

    def settings(self) -> list[str]:
        """Settings with a completed run, newest first."""
        return [row[0] for row in self.query("select task from runs where status = 'completed' and task is not null "
                                             "group by task order by max(finished_at) desc")]

    def ranking(self, run_id: str) -> list[tuple]:
        """(name, policy_id, representation, predicted) of unmeasured policies, best first."""
        return self.query(
            "select p.name, p.policy_id, r.representation, r.predicted_value from predictions r "
            "join runs using (run_id) join policies p on p.policy_id = r.policy_id "
            "and (runs.task is null or p.task = runs.task) "  # runs before runs.task: any task
            "where r.run_id = ? and not r.measured order by r.predicted_value desc",
            [run_id],
        )
