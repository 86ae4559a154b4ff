"""Per-task cache keys follow the code each task runs (tasks/code_digest.py), and a first run on a
cold machine does not time out.

The edit tests work on a copy of the project, run as CLI processes from that copy, and read
each run's task states from the copy's DuckDB catalog (``runs.task_states``). The first run starts
its own temporary Prefect server in an empty home; the edit runs after it use the session's server.
"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from conftest import no_server_outlives
from pi2vec_domains.protocol import DatasetSpec
from storage.catalog import Catalog
from tasks.code_digest import code_modules
from tasks.common import CONTENT_CACHE, ContentInputs
from tasks.data import build_zoo, collect_dataset, measure_return
from tasks.features import encode_view, prepare_features
from tasks.policy import act, train_fqe, train_psi
from tasks.records import DatasetRef, FeaturesRef, PolicyFile

ROOT = Path(__file__).resolve().parents[1]
METAWORLD_DOMAIN = {"pi2vec_domains.metaworld.envs", "pi2vec_domains.metaworld.collection", "pi2vec_domains.metaworld.zoo"}
UPSTREAM_OF_PSI = ("collect-dataset", "make-zoo", "measure-return", "act", "encode-view", "prepare-features")
ZOO = 5  # tests/configs/tiny.toml
TASKS = "act train_psi train_fqe collect_dataset build_zoo measure_return encode_view prepare_features".split()


def test_psi_training_does_not_depend_on_the_metaworld_domain():
    for task in (train_psi, train_fqe, encode_view, prepare_features):
        assert not METAWORLD_DOMAIN & set(code_modules(task)), task.name
    assert "pi2vec_core.successor" in code_modules(train_psi)
    assert "pi2vec_domains.metaworld.envs" in code_modules(collect_dataset)


def test_the_action_error_is_not_part_of_a_trainings_key():
    # the aggregate task computes it beside the trainings' results; editing it retrains nothing
    for task in (train_psi, train_fqe, act):
        assert "pi2vec_core.action_error" not in code_modules(task), task.name
    assert "pi2vec_core.baselines" in code_modules(train_fqe)  # FQE's own trainer is


def test_where_a_training_runs_is_not_part_of_its_key():
    assert "tasks.training_processes" not in code_modules(train_psi)  # imported by tasks.policy, excluded
    assert "pi2vec_core.successor" in code_modules(train_fqe)


def test_upstream_tasks_do_not_depend_on_the_psi_trainer():
    for task in (act, collect_dataset, build_zoo, measure_return, encode_view, prepare_features):
        assert "pi2vec_core.successor" not in code_modules(task), task.name


def test_a_record_input_is_hashed_by_its_content_not_by_where_it_is():
    assert any(isinstance(p, ContentInputs) for p in CONTENT_CACHE.policies)  # what in_store gives every task

    def key(context, inputs, parameters):
        return CONTENT_CACHE.compute_key(SimpleNamespace(task=act), inputs, parameters)

    dataset = DatasetRef("datasets/d", "d", "a" * 64, 10, ("corner",), DatasetSpec(3, 2))
    policy = PolicyFile("p", "/models/p.pt", "checkpoint", False, "door", policy_id="pid", inputs_key="ik")
    measured = PolicyFile("p", "/models/p.pt", "checkpoint", False, "door", policy_id="pid", inputs_key="ik",
                          measured_return=3.0)  # measuring a policy retrains nothing
    views = [FeaturesRef("features/d/corner.parquet", "b" * 64, 4)]
    inputs = {"store": "/stores/one", "dataset": dataset, "policy": policy, "views": views}
    moved = {"store": "/elsewhere", "dataset": DatasetRef("/elsewhere/datasets/d", *list(vars(dataset).values())[1:]),
             "policy": PolicyFile("p", "/copied/p.pt", "checkpoint", False, "door@corner", policy_id="pid",
                                  inputs_key="ik"),
             "views": [FeaturesRef("/elsewhere/features/d/corner.parquet", "b" * 64, 4)]}
    assert key(None, inputs, {}) == key(None, moved, {}) == key(None, {**inputs, "policy": measured}, {})
    for changed in ({"dataset": DatasetRef("datasets/d", "d", "c" * 64, 10, ("corner",), DatasetSpec(3, 2))},
                    {"policy": PolicyFile("p", "/models/p.pt", "checkpoint", False, "door", policy_id="pid",
                                          inputs_key="other")},
                    {"views": [FeaturesRef("features/d/corner.parquet", "d" * 64, 4)]}):
        assert key(None, {**inputs, **changed}, {}) != key(None, inputs, {}), changed


@pytest.fixture(scope="module")
def project(tmp_path_factory) -> Path:
    """A copy of the project's code and configs (edited by the tests below, never the real tree)."""
    copy = tmp_path_factory.mktemp("project")
    for package in ("pi2vec_core", "pi2vec_domains", "storage", "tasks", "flows", "deploy", "configs"):
        shutil.copytree(ROOT / package, copy / package, ignore=shutil.ignore_patterns("__pycache__"))
    (copy / "tests" / "configs").mkdir(parents=True)
    shutil.copy(ROOT / "tests" / "configs" / "tiny.toml", copy / "tests" / "configs")
    return copy


def digests(*projects: Path) -> list[dict[str, str]]:
    """Each project's task digests, each from a fresh interpreter; the interpreters run side by side."""
    def code(project):
        return ("import json, tasks, tasks.data as d, tasks.features as f, tasks.policy as p\n"
                f"assert tasks.__file__.startswith({str(project)!r}), tasks.__file__\n"
                "from tasks.code_digest import code_digest\n"
                f"names = {TASKS!r}\n"
                "mods = [p, d, f]\n"
                "print(json.dumps({n: code_digest(next(getattr(m, n) for m in mods if hasattr(m, n))) for n in names}))\n")
    running = [subprocess.Popen([sys.executable, "-c", code(project)], cwd=project, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(project)})
               for project in projects]
    try:
        outputs = [process.communicate(timeout=300) for process in running]
    finally:  # a hung or failed one: none of the others goes on
        for process in running:
            if process.poll() is None:
                process.kill()
                process.wait(30)
    for process, (_, stderr) in zip(running, outputs):
        assert process.returncode == 0, stderr[-3000:]
    return [json.loads(stdout.strip().splitlines()[-1]) for stdout, _ in outputs]


def edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text, f"{path} no longer contains {old!r}: update this test"
    path.write_text(text.replace(old, new, 1))


def test_a_comment_changes_no_key_and_code_changes_only_their_dependants(tmp_path, project):
    # four copies, each one edit further than the one before: comments, then the domain, then the trainer
    copies = [tmp_path / name for name in ("before", "comments", "domain", "trainer")]
    shutil.copytree(project, copies[0])
    for previous, copy in zip(copies, copies[1:]):
        shutil.copytree(previous, copy)
        envs, successor = copy / "pi2vec_domains" / "metaworld" / "envs.py", copy / "pi2vec_core" / "successor.py"
        if copy.name == "comments":
            edit(envs, "from __future__ import annotations\n", "from __future__ import annotations\n# a comment\n")
            edit(successor, "from __future__ import annotations\n",
                 "from __future__ import annotations\n\n\n# reformatted\n")
        elif copy.name == "domain":
            envs.write_text(envs.read_text() + "\n\ndef _added_to_the_domain():\n    return 1\n")
        else:
            successor.write_text(successor.read_text() + "\n\ndef _added_to_the_trainer():\n    return 1\n")
    before, commented, after_envs, after_successor = digests(*copies)
    assert commented == before
    changed = {name for name in TASKS if after_envs[name] != before[name]}
    assert changed == {"act", "collect_dataset", "build_zoo", "measure_return"}
    assert {name for name in TASKS if after_successor[name] != after_envs[name]} == {"train_psi", "train_fqe"}


# -- whole runs, as CLI processes from the copy -------------------------------------------------


def cli_run(project: Path, store: Path, env: dict) -> dict[str, dict[str, int]]:
    """Run `pi2vec run` on the tiny config from ``project``; return the run's task states."""
    done = subprocess.run(
        [sys.executable, "-m", "pi2vec_cli", "run", "--config", "tests/configs/tiny.toml", "--store", str(store),
         "--reports", str(store / "reports")],
        cwd=project, env={**env, "PYTHONPATH": str(project)}, capture_output=True, text=True, timeout=1200)
    assert done.returncode == 0, f"{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    assert "tasks run:" in done.stdout
    # Prefect runs a task uncached, and only logs it, when its key cannot be computed.
    assert "Error encountered when computing cache key" not in done.stdout + done.stderr
    (states,), = Catalog(store).query("select task_states from runs where status = 'completed' "
                                      "order by finished_at desc limit 1")
    return {task: counts for task, counts in json.loads(states).items()}


def completed(states: dict, task: str) -> int:
    return states.get(task, {}).get("Completed", 0)


def busy_cpus() -> list[subprocess.Popen]:
    """One spinning process per core (killed by the caller)."""
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(os.cpu_count() or 2)]


@pytest.fixture(scope="module")
def cold_env(tmp_path_factory) -> dict:
    """No PREFECT_API_URL and a new, empty PREFECT_HOME: what a fresh clone's `make run` sees."""
    env = {k: v for k, v in os.environ.items() if k != "PREFECT_API_URL"}
    env["PREFECT_HOME"] = str(tmp_path_factory.mktemp("cold-prefect-home"))
    env["PREFECT_SERVER_ANALYTICS_ENABLED"] = "false"
    return env


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("edited-store")


@pytest.fixture(scope="module")
def first_run(project, store, cold_env) -> dict:
    """The first run ever on a cold Prefect home, with every core kept busy by other processes."""
    spinners = busy_cpus()
    try:
        return cli_run(project, store, cold_env)
    finally:
        for spinner in spinners:
            spinner.kill()
            spinner.wait()


def test_first_run_with_a_cold_prefect_home_on_busy_cpus_succeeds(first_run, cold_env):
    assert completed(first_run, "train-psi") == ZOO * 4
    assert (Path(cold_env["PREFECT_HOME"]) / "pi2vec-temporary-server.log").is_file()
    leftover = no_server_outlives(cold_env["PREFECT_HOME"])
    assert not leftover, f"the temporary server outlived the run: pids {leftover}"


def test_editing_metaworld_domain_code_reruns_no_train_psi(project, store, first_run, prefect_server):
    envs = project / "pi2vec_domains" / "metaworld" / "envs.py"
    envs.write_text(envs.read_text() + "\n# a comment\n\ndef _added_to_the_domain():\n    return 2\n")
    states = cli_run(project, store, prefect_server.env())
    assert completed(states, "collect-dataset") == 1  # the domain's code is in its key ...
    assert completed(states, "train-psi") == 0  # ... and not in ψ's
    assert states["train-psi"].get("Cached", 0) == ZOO * 4


def test_editing_the_psi_trainer_reruns_every_train_psi_and_nothing_upstream(project, store, first_run,
                                                                              prefect_server):
    successor = project / "pi2vec_core" / "successor.py"
    successor.write_text(successor.read_text() + "\n\ndef _added_to_the_trainer():\n    return 3\n")
    states = cli_run(project, store, prefect_server.env())
    assert completed(states, "train-psi") == ZOO * 4
    for task in UPSTREAM_OF_PSI:
        assert completed(states, task) == 0, (task, states[task])


def test_a_moved_store_is_all_cache_hits(project, store, first_run, prefect_server, tmp_path):
    """Cache keys hold no location and results record store-relative paths: move the store, rerun, nothing runs."""
    moved = tmp_path / "moved store"
    shutil.move(store, moved)
    try:
        states = cli_run(project, moved, prefect_server.env())
    finally:
        shutil.move(moved, store)
    for task in UPSTREAM_OF_PSI + ("train-psi", "train-fqe"):
        assert completed(states, task) == 0 and states[task].get("Cached", 0) > 0, (task, states.get(task))


def test_a_temporary_server_that_cannot_start_in_time_is_a_clear_error(project, tmp_path, cold_env):
    env = {**cold_env, "PI2VEC_SERVER_STARTUP_TIMEOUT": "0.01", "PYTHONPATH": str(project),
           "PREFECT_HOME": str(tmp_path / "home")}
    done = subprocess.run([sys.executable, "-m", "pi2vec_cli", "run", "--config", "tests/configs/tiny.toml",
                           "--store", str(tmp_path / "store")], cwd=project, env=env, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 1
    assert "could not start a temporary Prefect server" in done.stderr
    assert "PI2VEC_SERVER_STARTUP_TIMEOUT" in done.stderr and "pi2vec server" in done.stderr


def test_an_error_while_the_temporary_server_boots_is_raised_as_it_is_and_stops_the_server(tmp_path, cold_env):
    """The run's imports happen while its server boots: if they fail, that error reaches the user (not a
    server error) and the server is stopped."""
    home = tmp_path / "home"
    # on stdin, not in argv: the probe's own command line must not look like a server's (conftest.servers_of)
    code = ("import os, sys\n"
            "from deploy.server import prefect_api\n"
            "sys.path.insert(0, 'tests')\n"
            "from conftest import no_server_outlives\n"
            "def imports(): raise ImportError('no module named missing_dependency')\n"
            "try:\n"
            "    with prefect_api(meanwhile=imports): pass\n"
            "except Exception as error:\n"
            "    print(type(error).__name__, error)\n"
            "print('servers left while the run lives:', no_server_outlives(os.environ['PREFECT_HOME']))\n")
    done = subprocess.run([sys.executable, "-"], input=code, cwd=ROOT, env={**cold_env, "PREFECT_HOME": str(home)},
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "ImportError no module named missing_dependency" in done.stdout  # not a server error
    assert "servers left while the run lives: []" in done.stdout
    assert (home / "pi2vec-temporary-server.log").is_file()  # it had been launched
