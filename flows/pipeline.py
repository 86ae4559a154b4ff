"""The pi2vec pipeline: per-stage sub-flows composing cached tasks. No math here.

    domain      collect the dataset, make the zoo
    policies    register, measure ground truth (zoo), act on the dataset (every policy)
    features    encode each view with each encoder, sum views and reduce
    training    ψ per (policy, encoder, variant) and FQE per policy, fanned out
    catalog     Ψ, Actions and FQE into DuckDB
    evaluation  cross-validated metrics, ranking of unmeasured checkpoints with intervals, what to evaluate next
    report      report files and Prefect artifacts

Each stage's wall time is returned (``stage_seconds``) and kept in DuckDB ``runs``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import re
import secrets
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any
from uuid import UUID

from prefect import flow, get_run_logger
from prefect.client.schemas.objects import State
from prefect.futures import PrefectFuture
from prefect.states import Completed
from prefect.task_runners import ThreadPoolTaskRunner

from flows.config import PipelineConfig, encoder_label, load_config
from flows.policy_files import checkpoint_file, zoo_file
from pi2vec_core.stopping import request_stop, stop_on_interrupt
from storage.catalog import Catalog
from storage.files import ensure_store, sha256_json, store_lock
from tasks.common import MISS, in_store, stored_result
from tasks.data import build_zoo, collect_dataset, measure_return, open_imported, verify
from tasks.evaluate import evaluate, recommend
from tasks.features import STATE_VIEW, encode_view, prepare_features
from tasks.policy import act, aggregate, record_outcomes, register_policies, train_fqe, train_psi
from tasks.records import ActionsRef, DatasetRef, FeaturesRef, PolicyBranch, PolicyFile
from tasks.report import report
from tasks.training_processes import (one_blas_thread_while_training_in_threads, start_training_processes,
                                     use_training_processes)


@dataclass(frozen=True)
class Outcome:
    """One submitted task as it ended: its final Prefect state, and its result or the exception it
    failed with (read once). One bad policy's failed task is an Outcome, not a stopped run."""

    task: str
    state: State
    value: Any = None
    error: Exception | None = None

    @property
    def ok(self) -> bool:
        return self.error is None

    def unwrap(self) -> Any:
        """The result; the failure raised (a stage that cannot go on without it)."""
        if self.error is not None:
            raise self.error
        return self.value


@dataclass(frozen=True)
class StoredResult:
    """A cache hit read from the store without a task run (tasks.common.stored_result)."""

    task: str
    value: Any


@dataclass
class Ledger:
    """What each task did in this run: task name -> Counter of final state names (Completed, Cached, Failed).
    A cache hit read from the store without a task run counts as Cached."""

    states: dict[str, Counter] = field(default_factory=lambda: defaultdict(Counter))
    names: dict[UUID, str] = field(default_factory=dict)

    def submit(self, task, results_store: str, refresh: bool, /, **kwargs) -> PrefectFuture | StoredResult:
        """A cached task whose results live in ``results_store``: its stored result when it has one
        (the dashboard shows a count of them in the stage's log, not a task run each), else submitted."""
        if not refresh:
            value = stored_result(task, results_store, kwargs)
            if value is not MISS:
                return StoredResult(task.name, value)
        return self._named(in_store(task, results_store).with_options(refresh_cache=refresh).submit(**kwargs), task)

    def submit_uncached(self, task, /, **kwargs) -> PrefectFuture:
        """Submit a task that runs every time (catalog writes, verification, evaluation)."""
        return self._named(task.submit(**kwargs), task)

    def _named(self, future: PrefectFuture, task) -> PrefectFuture:
        self.names[future.task_run_id] = task.name
        return future

    def settle(self, futures: dict) -> dict[Any, Outcome]:
        """Wait for ``futures`` (key -> future); key -> its Outcome."""
        out, read_back = {}, Counter()
        for key, future in futures.items():
            if isinstance(future, StoredResult):
                self.states[future.task]["Cached"] += 1
                read_back[future.task] += 1
                out[key] = Outcome(future.task, Completed(name="Cached"), future.value)
                continue
            try:
                future.wait()
            except BaseException:  # SIGTERM (Prefect's TerminationSignal) or Ctrl-C while we wait: the
                request_stop()  # workers stop at their next step, else the flow's exit waits for them
                raise
            name = self.names.get(future.task_run_id, future.task_run_id.hex)
            self.states[name][future.state.name] += 1
            try:
                out[key] = Outcome(name, future.state, future.result())
            except Exception as error:  # one bad policy must not stop the others
                out[key] = Outcome(name, future.state, error=error)
        for name, count in sorted(read_back.items()):
            get_run_logger().info("%s: %d cached result(s) read from the store, no task run", name, count)
        return out

    def summary(self) -> dict[str, dict[str, int]]:
        return {name: dict(counter) for name, counter in sorted(self.states.items())}

    def merge(self, other: dict[str, dict[str, int]]) -> None:
        for name, counts in other.items():
            self.states[name].update(counts)


def new_run_id() -> str:
    return f"{datetime.now():%Y%m%d-%H%M%S}-{secrets.token_hex(2)}"


def training_stage_threads() -> int:
    """Threads of the training stage ($PI2VEC_TRAINING_THREADS, default: the cores). More threads look
    up cache hits side by side; the trainings stay bounded by the cores (tasks.policy.training_slot)."""
    return int(os.environ.get("PI2VEC_TRAINING_THREADS") or os.cpu_count() or 2)


def training_task_runner(dask_address: str | None = None, dask_workers: int | None = None):
    """Threads (default), an existing Dask cluster, or a LocalCluster."""
    if dask_address and dask_workers:
        raise ValueError("give either dask_address (an existing cluster) or dask_workers (a LocalCluster), not both")
    if dask_address or dask_workers:
        from prefect_dask import DaskTaskRunner

        if dask_address:
            return DaskTaskRunner(address=dask_address)
        return DaskTaskRunner(cluster_kwargs={"n_workers": dask_workers, "threads_per_worker": 1, "processes": True})
    return ThreadPoolTaskRunner(max_workers=training_stage_threads())


@flow(name="domain", validate_parameters=False)
def domain_stage(store: str, config: PipelineConfig, refresh: bool, declared: dict[str, list[float]]) -> tuple:
    """The dataset (collected, or imported) and the policies: the zoo's members and the checkpoints,
    each with the setting it is ranked in (``declared``: policy_id -> returns from a returns CSV)."""
    ledger = Ledger()
    if config.imported is not None:
        futures = {"dataset": ledger.submit_uncached(open_imported, store=store, name=config.imported,
                                              cameras=list(config.dataset.cameras))}
    else:
        futures = {"dataset": ledger.submit(collect_dataset, store, refresh, store=store,
                                     dataset=config.dataset.to_dict())}
        if config.zoo is not None:
            futures["zoo"] = ledger.submit(build_zoo, store, refresh, store=store, zoo=config.zoo.to_dict())
    results = {key: outcome.unwrap() for key, outcome in ledger.settle(futures).items()}
    dataset = results["dataset"].located(store)
    if config.imported is None:
        ledger.settle({"verify": ledger.submit_uncached(verify, dataset_path=dataset.path)})["verify"].unwrap()
    files = [zoo_file(store, member, config.setting) for member in results.get("zoo", [])]
    files += [checkpoint_file(checkpoint, config.setting, declared) for checkpoint in config.checkpoints]
    return dataset, files, ledger.summary()


@flow(name="policies", validate_parameters=False)
def policies_stage(store: str, config: PipelineConfig, dataset: DatasetRef, files: list[PolicyFile], refresh: bool,
                   ) -> tuple:
    """Measure the zoo's returns, act on the dataset, register every policy; report failures per policy.

    A policy is its bytes in a setting. A file's own fault (its sidecar, the inputs it declares) fails
    that file alone, kept on its registered row: while another file with the same bytes works, the
    policy is ranked through that one and no failed row is written for the bytes."""
    ledger = Ledger()
    failures = {f.name: f.error for f in files if not f.readable}
    candidates = [f for f in files if f.readable]
    gt = config.ground_truth
    measures = {
        f.policy_id: ledger.submit(measure_return, store, refresh, reference=f.reference, policy_id=f.policy_id,
                                   env_task=config.zoo.task, episodes=gt.episodes, seed=gt.seed,
                                   max_episode_steps=gt.max_episode_steps)
        for f in candidates if f.measure
    }
    actions = {  # per file: two copies of the same bytes may declare different inputs
        f.reference: ledger.submit(act, store, refresh, store=store, policy=f, dataset=dataset)
        for f in candidates if f.error is None
    }
    measured, acted = ledger.settle(measures), ledger.settle(actions)
    copies: dict[tuple[str, str], list[PolicyFile]] = defaultdict(list)
    for file in candidates:
        copies[(file.policy_id, file.task)].append(file)
    errors = {f.reference: file_error(f, acted, measured) for f in candidates}
    ranked_as = {}  # policy_id -> a file of those bytes that works, in whichever setting
    for file in candidates:
        if errors[file.reference] is None:
            ranked_as.setdefault(file.policy_id, file.name)
    policies, ready, outcomes, file_errors = [], [], [], {}
    for (pid, setting), same_bytes in copies.items():
        good = [f for f in same_bytes if errors[f.reference] is None]
        for file in same_bytes:
            error = errors[file.reference]
            if file.kind == "checkpoint":
                file_errors[file.reference] = error
            if error is not None:
                alone = f" (this file only: {ranked_as[pid]}, the same bytes, is ranked)" if pid in ranked_as else ""
                failures[file.name] = error + alone
        if not good and pid in ranked_as:
            continue  # only these files failed, not the policy: no failed row for its bytes
        chosen = good[0] if good else same_bytes[0]
        policies.append(chosen.catalog_row())
        rolled_out = measured.get(pid)
        outcomes.append({"policy_id": pid, "task": setting,
                         "measurement": chosen.known_measurement(rolled_out.value if rolled_out is not None else None),
                         "error": None if good else errors[chosen.reference]})
        if good:
            ready.append(chosen)
    ledger.settle({"register": ledger.submit_uncached(register_policies, store=store, policies=policies)})[
        "register"].unwrap()
    recorded = ledger.settle({"record": ledger.submit_uncached(record_outcomes, store=store, outcomes=outcomes,
                                                               file_errors=file_errors)})["record"].unwrap()
    # the catalog's value: episodes recorded with `pi2vec measure` count too
    ready = [f.with_measured_return(recorded[f.task].get(f.policy_id)) for f in ready]
    return ready, {f.policy_id: acted[f.reference].value for f in ready}, failures, ledger.summary()


def file_error(file: PolicyFile, acted: dict[str, Outcome], measured: dict[str, Outcome]) -> str | None:
    """What failed for one file of a policy: the file itself, acting on the dataset, or its rollouts."""
    if file.error is not None:
        return file.error
    for outcome in (acted.get(file.reference), measured.get(file.policy_id)):
        if outcome is not None and not outcome.ok:
            return str(outcome.error)
    return None


def rankable_settings(policies: list[PolicyFile], folds: int) -> tuple[dict[str, list[PolicyFile]], dict[str, str]]:
    """Policies grouped by setting, keeping the settings with enough measured policies to cross-validate;
    and a message for each setting left out."""
    groups: dict[str, list[PolicyFile]] = defaultdict(list)
    for policy in policies:
        groups[policy.task].append(policy)
    kept, left_out = {}, {}
    for setting, group in groups.items():
        count = sum(p.measured_return is not None for p in group)
        if count < folds:
            left_out[f"setting {setting}"] = (
                f"{count} measured of {len(group)} policies, and evaluation.folds = {folds} needs at least {folds}: "
                "give measured returns (a sidecar's measured_return, or `pi2vec add --returns returns.csv`) "
                "or lower evaluation.folds")
        else:
            kept[setting] = group
    return kept, left_out


@flow(name="features", validate_parameters=False)
def features_stage(store: str, config: PipelineConfig, dataset: DatasetRef, refresh: bool) -> tuple:
    """label -> reduced φ file; one encode task per (encoder, view)."""
    ledger = Ledger()
    views = {}
    for encoder in config.encoders:
        label = encoder_label(encoder)
        for view in ((STATE_VIEW,) if encoder.name == "state" else dataset.cameras):
            views[(label, view)] = ledger.submit(encode_view, store, refresh, store=store, dataset=dataset,
                                                 encoder=encoder.to_dict(), view=view)
    encoded = ledger.settle(views)
    failures = {}
    for (label, view), outcome in encoded.items():
        if not outcome.ok:
            failures[f"encoder {label}"] = f"{view}: {outcome.error}"
    usable = [e for e in config.encoders if f"encoder {encoder_label(e)}" not in failures]
    prepared = {
        encoder_label(e): ledger.submit(prepare_features, store, refresh, store=store, dataset_key=dataset.key,
                                 encoder=e.to_dict(),
                                 views=[v.value for (label, _), v in encoded.items() if label == encoder_label(e)],
                                 pca_components=config.features.pca_components)
        for e in usable
    }
    ready = {}
    for label, outcome in ledger.settle(prepared).items():
        if outcome.ok:
            ready[label] = outcome.value
        else:
            failures[f"encoder {label}"] = str(outcome.error)
    if not ready:
        raise RuntimeError(f"every encoder failed: {failures}")
    return ready, failures, ledger.summary()


@flow(name="training", validate_parameters=False)
def training_stage(store: str, config: PipelineConfig, dataset: DatasetRef, policies: list[PolicyFile],
                   actions: dict[str, ActionsRef], features: dict[str, FeaturesRef], refresh: bool) -> tuple:
    """ψ for every (policy, encoder, variant) and FQE per policy, bounded by the task runner's workers."""
    ledger = Ledger()
    successor, canonical = config.successor.to_dict(), config.evaluation.canonical
    psi_futures, fqe_futures = {}, {}
    for policy in policies:
        pid = policy.policy_id
        for label, phi in features.items():
            for variant in config.features.variants:
                psi_futures[(pid, f"{label}/{variant}")] = ledger.submit(
                    train_psi, store, refresh, store=store, policy=policy, dataset=dataset, features=phi,
                    actions=actions[pid], variant=variant, successor=successor, canonical=canonical)
        if config.evaluation.fqe:
            fqe_futures[pid] = ledger.submit(train_fqe, store, refresh, store=store, policy=policy, dataset=dataset,
                                             actions=actions[pid], successor=successor, canonical=canonical)
    trained, fqe = ledger.settle(psi_futures), ledger.settle(fqe_futures)
    out = {}
    for policy in policies:
        pid = policy.policy_id
        mine = [o for (p, _), o in trained.items() if p == pid] + ([fqe[pid]] if pid in fqe else [])
        errors = [o.error for o in mine if not o.ok]
        out[pid] = PolicyBranch(pid, actions[pid], {label: o.value for (p, label), o in trained.items() if p == pid and o.ok},
                                fqe[pid].value if pid in fqe and fqe[pid].ok else None, str(errors[0]) if errors else None)
    return out, ledger.summary()


@flow(name="catalog", validate_parameters=False)
def catalog_stage(store: str, config: PipelineConfig, dataset: DatasetRef, policies: list[PolicyFile],
                  trained: dict[str, PolicyBranch]) -> dict:
    """Ψ, Actions and FQE rows of this run's D_can into DuckDB (every run: the catalog is the truth)."""
    ledger = Ledger()
    future = ledger.submit_uncached(aggregate, store=store, dataset_key=config.evaluation.catalog_key(dataset.key),
                                    dataset=dataset, canonical=config.evaluation.canonical,
                                    branches=[trained[p.policy_id] for p in policies],
                                    demonstrations=config.evaluation.demonstration_episodes(dataset.demonstrations)[0])
    ledger.settle({"aggregate": future})["aggregate"].unwrap()
    return ledger.summary()


@flow(name="evaluation", validate_parameters=False)
def evaluation_stage(store: str, runs: dict[str, str], config: PipelineConfig, dataset: DatasetRef,
                     groups: dict[str, list[PolicyFile]], features: dict[str, FeaturesRef]) -> tuple:
    """Per setting (``runs``: setting -> its run id; ``groups``: setting -> its policies): metrics, the
    ranking with intervals, what to evaluate next. Returns setting -> the Outcome of its evaluation
    (its result with the recommendation), or of the recommendation where only that failed."""
    ledger = Ledger()
    labels = {f"{label}/{variant}": phi for label, phi in features.items() for variant in config.features.variants}
    futures = {
        setting: ledger.submit_uncached(
            evaluate, store=store, run_id=runs[setting], setting=setting, dataset=dataset,
            catalog_key=config.evaluation.catalog_key(dataset.key),
            policies=[{"policy_id": p.policy_id, "name": p.name, "measured_return": p.measured_return}
                      for p in group],
            features=labels, evaluation=vars(config.evaluation), gamma=config.successor.gamma,
            selection=config.selection.to_dict())
        for setting, group in groups.items()}
    results = ledger.settle(futures)
    recommended = ledger.settle({s: ledger.submit_uncached(recommend, store=store, run_id=runs[s])
                                 for s, outcome in results.items() if outcome.ok})
    out = {}
    for setting, outcome in results.items():
        recommendation = recommended.get(setting)
        if outcome.ok and not recommendation.ok:
            outcome = recommendation
        elif outcome.ok:
            outcome = dataclasses.replace(outcome, value={**outcome.value, "recommendation": recommendation.value})
        out[setting] = outcome
    return out, ledger.summary()


@flow(name="report", validate_parameters=False)
def report_stage(reports_root: str, runs: dict[str, str], evaluations: dict[str, dict], failures: dict[str, str]) -> tuple:
    """One report per evaluated setting (reports/<run id>/); setting -> the Outcome (its directory)."""
    ledger = Ledger()
    futures = {setting: ledger.submit_uncached(report, reports_root=reports_root, run_id=runs[setting],
                                        evaluation={**evaluation, "failures": failures})
               for setting, evaluation in evaluations.items()}
    return ledger.settle(futures), ledger.summary()


def setting_run_ids(run_id: str, settings: list[str], primary: str) -> dict[str, str]:
    """The run id of each setting: ``run_id`` for the primary one, ``<run_id>~<cameras>`` for the others."""
    return {s: run_id if s == primary else f"{run_id}~{re.sub(r'[^A-Za-z0-9+_.-]+', '-', s.partition('@')[2] or s)}"
            for s in settings}


class StageClock:
    """Wall seconds of each stage of one run (the fixed cost of a run, broken down)."""

    def __init__(self):
        self.seconds: dict[str, float] = {}

    @contextlib.contextmanager
    def __call__(self, stage: str):
        started = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[stage] = self.seconds.get(stage, 0.0) + time.perf_counter() - started


@flow(name="pi2vec-pipeline", task_runner=ThreadPoolTaskRunner(max_workers=os.cpu_count() or 2))
def pipeline(config_path: str, store: str = "pi2vec-store", reports_root: str | None = None,
             run_id: str | None = None, refresh: bool = False, extra_checkpoints: list[str] | None = None,
             dask_address: str | None = None, dask_workers: int | None = None) -> dict:
    """Run everything for one config; only what changed since the last run is recomputed.

    Reports go to ``reports_root`` (default ``<store>/reports``), recorded absolute in the catalog."""
    config = load_config(config_path)
    store = str(ensure_store(Path(store).resolve()))
    reports_root = str(Path(reports_root).resolve()) if reports_root else str(Path(store) / "reports")
    logger = get_run_logger()
    with stop_on_interrupt(), store_lock(store, on_wait=lambda holder: logger.warning(
            "waiting for another pi2vec run on %s (%s) to finish", store, holder)):
        return _run_locked(config, config_path, store, reports_root, run_id, refresh, extra_checkpoints,
                           dask_address, dask_workers)


def _run_locked(config, config_path, store, reports_root, run_id, refresh, extra_checkpoints, dask_address,
                dask_workers) -> dict:
    catalog = Catalog(store)
    catalog.mark_interrupted_runs()  # we hold the lock: any 'running' run was killed
    # Dask's workers are processes already
    use_training_processes(0 if dask_address or dask_workers else None, config.successor.method)
    if extra_checkpoints:  # an add trains the new branches: the workers boot while the first stages run
        start_training_processes(wait=False)
    registered = catalog.checkpoints()
    checkpoints = tuple(dict.fromkeys([*config.checkpoints, *registered, *(extra_checkpoints or [])]))
    config = PipelineConfig(**{**vars(config), "checkpoints": checkpoints})
    run_id = run_id or new_run_id()
    run_config = {"config_path": config_path, "config_sha": sha256_json(config.to_dict())}
    catalog.start_run(run_id, run_config, config.setting)
    ledger, clock = Ledger(), StageClock()
    runs, directories, notes = {config.setting: run_id}, {}, {}
    try:
        with clock("domain"):
            dataset, members, states = domain_stage(store, config, refresh, catalog.declared_returns())
        ledger.merge(states)
        config, notes = effective_config(config, dataset)
        with clock("policies"):
            policies, actions, failures, states = policies_stage(store, config, dataset, members, refresh)
        ledger.merge(states)
        groups, left_out = rankable_settings(policies, config.evaluation.folds)
        failures.update(left_out)
        if not groups:
            raise ValueError("no setting can be ranked: " + "; ".join(f"{k}: {v}" for k, v in left_out.items()))
        policies = [p for group in groups.values() for p in group]
        primary = config.setting if config.setting in groups else max(groups, key=lambda s: (len(groups[s]), s))
        runs = setting_run_ids(run_id, sorted(groups), primary)
        catalog.set_run_setting(run_id, primary)
        for setting, sub_run in runs.items():
            if sub_run != run_id:
                catalog.start_run(sub_run, {**run_config, "part_of": run_id}, setting)
        with clock("features"):
            features, encoder_failures, states = features_stage(store, config, dataset, refresh)
        failures.update(encoder_failures)
        ledger.merge(states)
        runner = training_task_runner(dask_address, dask_workers)
        with clock("training"), one_blas_thread_while_training_in_threads():
            trained, states = training_stage.with_options(task_runner=runner)(
                store, config, dataset, policies, actions, features, refresh)
        ledger.merge(states)
        for setting, group in groups.items():
            for policy in list(group):
                error = trained[policy.policy_id].error
                if error is not None:
                    failures[policy.name] = error
                    catalog.mark_failed(policy.policy_id, setting, error)
                    group.remove(policy)
        policies = [p for group in groups.values() for p in group]
        with clock("catalog"):
            ledger.merge(catalog_stage(store, config, dataset, policies, trained))
        with clock("evaluation"):
            results, states = evaluation_stage(store, runs, config, dataset, groups, features)
        ledger.merge(states)
        order = sorted(results, key=lambda s: (s != primary, s))  # the primary setting first
        evaluations = {s: results[s].value for s in order if results[s].ok}
        for setting, outcome in results.items():
            if not outcome.ok:
                failures[f"setting {setting}"] = str(outcome.error)
        if not evaluations:
            next(iter(results.values())).unwrap()
        with clock("report"):
            written, states = report_stage(reports_root, runs, evaluations, failures)
        ledger.merge(states)
        for setting, outcome in written.items():
            if outcome.ok:
                directories[setting] = outcome.value
            else:
                failures[f"report of setting {setting}"] = str(outcome.error)
        if not directories:
            next(iter(written.values())).unwrap()
    except KeyboardInterrupt:  # Ctrl-C: not the run's fault; what finished is cached
        for sub_run in runs.values():
            catalog.finish_run(sub_run, "interrupted", None, ledger.summary(), clock.seconds)
        raise
    except BaseException:
        for sub_run in runs.values():
            catalog.finish_run(sub_run, "failed", None, ledger.summary(), clock.seconds)
        raise
    primary = next(s for s, r in runs.items() if r == run_id)
    for setting in sorted(runs, key=lambda s: s == primary):  # the primary last: `rank` defaults to it
        catalog.finish_run(runs[setting], "completed" if setting in directories else "failed",
                           str(directories[setting]) if setting in directories else None, ledger.summary(),
                           clock.seconds)
    main = primary if primary in directories else next(iter(directories))
    evaluations = {s: e for s, e in evaluations.items() if s in directories}
    return {"run_id": runs[main], "report_dir": str(directories[main]), "evaluation": evaluations[main],
            "evaluations": evaluations, "run_ids": runs, "report_dirs": {s: str(d) for s, d in directories.items()},
            "failures": failures, "notes": notes, "task_states": ledger.summary(), "dataset": dataset.to_dict(), "stage_seconds": clock.seconds}


def effective_config(config: PipelineConfig, dataset: DatasetRef) -> tuple[PipelineConfig, dict[str, str]]:
    """The config as this dataset allows it: no reward column turns FQE and the fully-offline estimate
    off (with a note); an image encoder on a dataset without cameras is an error."""
    notes = {}
    if not dataset.cameras:
        needing = [encoder_label(e) for e in config.encoders if e.name != "state"]
        if needing:
            raise ValueError(f"encoder(s) {needing} need images, and the dataset at {dataset.path} has no cameras: "
                             "list only name = \"state\" in [[encoders]], or import a dataset with cameras")
    if not dataset.spec.has_reward and (config.evaluation.fqe or config.evaluation.offline):
        notes["FQE and fully offline"] = (f"off: the dataset at {dataset.path} has no reward column "
                                          "(set evaluation.fqe = false and evaluation.offline = false to silence this)")
        config = dataclasses.replace(config, evaluation=dataclasses.replace(config.evaluation, fqe=False, offline=False))
    return config, notes
