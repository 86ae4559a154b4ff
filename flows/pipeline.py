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

from prefect import flow, get_run_logger
from prefect.futures import PrefectFuture
from prefect.task_runners import ThreadPoolTaskRunner

from flows.config import PipelineConfig, encoder_label, load_config
from pi2vec_domains.protocol import camera_of, setting_name
from pi2vec_domains.policies import declared_inputs, read_sidecar
from pi2vec_domains.registry import is_expert_spec, policy_identity
from pi2vec_core.stopping import stop_on_interrupt
from storage.catalog import Catalog
from storage.files import ensure_store, resolve_in_store, sha256_json, store_lock
from tasks.common import in_store
from tasks.data import build_zoo, collect_dataset, measure_return, open_imported, verify
from tasks.evaluate import evaluate, recommend
from tasks.features import STATE_VIEW, encode_view, prepare_features
from tasks.policy import act, aggregate, record_outcomes, register_policies, train_fqe, train_psi
from tasks.report import report


@dataclass
class Ledger:
    """What each task did in this run: task name -> Counter of final state names (Completed, Cached, Failed)."""

    states: dict[str, Counter] = field(default_factory=lambda: defaultdict(Counter))

    def settle(self, futures: dict) -> dict:
        """Wait for ``futures`` (key -> future); return key -> result, or the exception of a failed one."""
        out = {}
        for key, future in futures.items():
            future.wait()
            state = future.state
            self.states[_task_name(future)][state.name] += 1
            try:
                out[key] = future.result()
            except Exception as error:  # one bad policy must not stop the others
                out[key] = error
        return out

    def summary(self) -> dict[str, dict[str, int]]:
        return {name: dict(counter) for name, counter in sorted(self.states.items())}

    def merge(self, other: dict[str, dict[str, int]]) -> None:
        for name, counts in other.items():
            self.states[name].update(counts)


def _task_name(future: PrefectFuture) -> str:
    return getattr(future, "_task_name", None) or future.task_run_id.hex


def submit(ledger: Ledger, task, results_store: str, refresh: bool, /, **kwargs) -> PrefectFuture:
    """Submit a cached task whose results live in ``results_store``."""
    future = in_store(task, results_store).with_options(refresh_cache=refresh).submit(**kwargs)
    future._task_name = task.name
    return future


def submit_uncached(task, /, **kwargs) -> PrefectFuture:
    """Submit a task that runs every time (catalog writes, verification, evaluation)."""
    future = task.submit(**kwargs)
    future._task_name = task.name
    return future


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
        futures = {"dataset": submit_uncached(open_imported, store=store, name=config.imported,
                                              cameras=list(config.dataset.cameras))}
    else:
        futures = {"dataset": submit(ledger, collect_dataset, store, refresh, store=store,
                                     dataset=config.dataset.to_dict())}
        if config.zoo is not None:
            futures["zoo"] = submit(ledger, build_zoo, store, refresh, store=store, zoo=config.zoo.to_dict())
    results = ledger.settle(futures)
    for key, value in results.items():
        if isinstance(value, Exception):
            raise value
    dataset = {**results["dataset"], "path": str(resolve_in_store(store, results["dataset"]["path"]))}
    if config.imported is None:
        checked = ledger.settle({"verify": submit_uncached(verify, dataset_path=dataset["path"])})["verify"]
        if isinstance(checked, Exception):
            raise checked
    members = [{**m, "reference": located_reference(store, m["reference"]), "kind": m["metadata"].get("kind", "zoo"),
                "measure": True, "setting": config.setting} for m in results.get("zoo", [])]
    for checkpoint in config.checkpoints:
        members.append(checkpoint_member(checkpoint, config.setting, declared))
    return dataset, members, ledger.summary()


def located_reference(store: str, reference: str) -> str:
    """A zoo member's reference as the zoo task records it (store-relative) made a path here; specs as they are."""
    return reference if is_expert_spec(reference) else str(resolve_in_store(store, reference))


def checkpoint_member(checkpoint: str, base_setting: str, declared: dict[str, list[float]]) -> dict:
    """A checkpoint as a policy of the run: its sidecar, the setting of the cameras it declares, its
    declared returns. A bad sidecar is kept as the policy's error (it fails alone, later)."""
    is_spec = is_expert_spec(checkpoint)
    metadata, cameras, inputs_key = {}, (), ""
    try:
        if not is_spec:
            metadata = read_sidecar(checkpoint)
            declared_shapes = declared_inputs(metadata, str(Path(checkpoint).with_suffix(".json")))
            if declared_shapes:
                cameras = tuple(sorted(c for c in map(camera_of, declared_shapes[0]) if c))
                inputs_key = sha256_json([metadata["inputs"], metadata.get("image_range")])
    except ValueError as error:
        metadata = {"sidecar_error": str(error)}
    with contextlib.suppress(FileNotFoundError, ValueError):
        returns = declared.get(policy_identity(checkpoint))
        if returns:
            metadata = {**metadata, "declared_returns": returns}
    return {"name": checkpoint if is_spec else Path(checkpoint).stem, "reference": checkpoint, "metadata": metadata,
            "kind": "checkpoint", "measure": False, "setting": setting_name(base_setting, cameras),
            "inputs_key": inputs_key}


def known_measurement(policy: dict, measured: dict | None) -> dict | None:
    """A policy's measurement: its rollouts, else the returns declared in a CSV, else its sidecar's mean."""
    if measured is not None:
        return measured
    returns = policy["metadata"].get("declared_returns")
    if returns:
        return {"mean_return": sum(returns) / len(returns), "episode_returns": returns, "source": "declared"}
    if "measured_return" in policy["metadata"]:
        return {"mean_return": float(policy["metadata"]["measured_return"])}
    return None


@flow(name="policies", validate_parameters=False)
def policies_stage(store: str, config: PipelineConfig, dataset: dict, members: list[dict], refresh: bool,
                   ) -> tuple:
    """Measure the zoo's returns, act on the dataset, register every policy; report failures per policy.

    A policy is its bytes in a setting. A file's own fault (its sidecar, the inputs it declares) fails
    that file alone, kept on its registered row: while another file with the same bytes works, the
    policy is ranked through that one and no failed row is written for the bytes."""
    ledger = Ledger()
    candidates, failures = [], {}
    for member in members:
        try:
            policy_id = policy_identity(member["reference"])
        except (FileNotFoundError, ValueError) as error:
            failures[member["name"]] = str(error)
            continue
        candidates.append({**member, "policy_id": policy_id, "task": member["setting"]})
    gt = config.ground_truth
    measures = {
        p["policy_id"]: submit(ledger, measure_return, store, refresh, reference=p["reference"], policy_id=p["policy_id"],
                               env_task=config.zoo.task, episodes=gt.episodes, seed=gt.seed,
                               max_episode_steps=gt.max_episode_steps)
        for p in candidates if p["measure"]
    }
    actions = {  # per file: two copies of the same bytes may declare different inputs
        p["reference"]: submit(ledger, act, store, refresh, store=store, reference=p["reference"], policy_id=p["policy_id"],
                               dataset_path=dataset["path"], dataset_sha=dataset["sha"], inputs_key=p.get("inputs_key", ""))
        for p in candidates if not p["metadata"].get("sidecar_error")
    }
    measured, acted = ledger.settle(measures), ledger.settle(actions)
    copies: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for policy in candidates:
        copies[(policy["policy_id"], policy["task"])].append(policy)
    errors = {p["reference"]: member_error(p, acted, measured) for p in candidates}
    ranked_as = {}  # policy_id -> a file of those bytes that works, in whichever setting
    for policy in candidates:
        if errors[policy["reference"]] is None:
            ranked_as.setdefault(policy["policy_id"], policy["name"])
    policies, ready, outcomes, file_errors = [], [], [], {}
    for (pid, setting), files in copies.items():
        good = [p for p in files if errors[p["reference"]] is None]
        for policy in files:
            error = errors[policy["reference"]]
            if policy["kind"] == "checkpoint":
                file_errors[policy["reference"]] = error
            if error is not None:
                alone = f" (this file only: {ranked_as[pid]}, the same bytes, is ranked)" if pid in ranked_as else ""
                failures[policy["name"]] = error + alone
        if not good and pid in ranked_as:
            continue  # only these files failed, not the policy: no failed row for its bytes
        chosen = good[0] if good else files[0]
        policies.append(chosen)
        measurement = known_measurement(chosen, None if isinstance(measured.get(pid), Exception) else measured.get(pid))
        outcomes.append({"policy_id": pid, "task": setting, "measurement": measurement,
                         "error": None if good else errors[chosen["reference"]]})
        if good:
            ready.append(chosen)
    registered = ledger.settle({"register": submit_uncached(register_policies, store=store, policies=policies)})
    if isinstance(registered["register"], Exception):
        raise registered["register"]
    recorded = ledger.settle({"record": submit_uncached(record_outcomes, store=store, outcomes=outcomes,
                                                        file_errors=file_errors)})["record"]
    if isinstance(recorded, Exception):
        raise recorded
    for policy in ready:  # the catalog's value: episodes recorded with `pi2vec measure` count too
        policy["measured_return"] = recorded[policy["task"]].get(policy["policy_id"])
    return ready, {p["policy_id"]: acted[p["reference"]] for p in ready}, failures, ledger.summary()


def member_error(member: dict, acted: dict, measured: dict) -> str | None:
    """What failed for one file of a policy: its sidecar, acting on the dataset, or its rollouts."""
    if member["metadata"].get("sidecar_error"):
        return member["metadata"]["sidecar_error"]
    for result in (acted.get(member["reference"]), measured.get(member["policy_id"])):
        if isinstance(result, Exception):
            return str(result)
    return None


def rankable_settings(policies: list[dict], folds: int) -> tuple[dict[str, list[dict]], dict[str, str]]:
    """Policies grouped by setting, keeping the settings with enough measured policies to cross-validate;
    and a message for each setting left out."""
    groups: dict[str, list[dict]] = defaultdict(list)
    for policy in policies:
        groups[policy["task"]].append(policy)
    kept, left_out = {}, {}
    for setting, group in groups.items():
        count = sum(p["measured_return"] is not None for p in group)
        if count < folds:
            left_out[f"setting {setting}"] = (
                f"{count} measured of {len(group)} policies, and evaluation.folds = {folds} needs at least {folds}: "
                "give measured returns (a sidecar's measured_return, or `pi2vec add --returns returns.csv`) "
                "or lower evaluation.folds")
        else:
            kept[setting] = group
    return kept, left_out


@flow(name="features", validate_parameters=False)
def features_stage(store: str, config: PipelineConfig, dataset: dict, refresh: bool) -> tuple:
    """label -> reduced φ file; one encode task per (encoder, view)."""
    ledger = Ledger()
    views = {}
    for encoder in config.encoders:
        label = encoder_label(encoder)
        for view in ((STATE_VIEW,) if encoder.name == "state" else dataset["cameras"]):
            views[(label, view)] = submit(ledger, encode_view, store, refresh, store=store, dataset_path=dataset["path"],
                                          dataset_sha=dataset["sha"], encoder=encoder.to_dict(), view=view)
    encoded = ledger.settle(views)
    failures = {}
    for (label, view), value in encoded.items():
        if isinstance(value, Exception):
            failures[f"encoder {label}"] = f"{view}: {value}"
    usable = [e for e in config.encoders if f"encoder {encoder_label(e)}" not in failures]
    prepared = {
        encoder_label(e): submit(ledger, prepare_features, store, refresh, store=store, dataset_key=dataset["key"],
                                 encoder=e.to_dict(),
                                 views=[v for (label, _), v in encoded.items() if label == encoder_label(e)],
                                 pca_components=config.features.pca_components)
        for e in usable
    }
    ready = {}
    for label, value in ledger.settle(prepared).items():
        if isinstance(value, Exception):
            failures[f"encoder {label}"] = str(value)
        else:
            ready[label] = value
    if not ready:
        raise RuntimeError(f"every encoder failed: {failures}")
    return ready, failures, ledger.summary()


@flow(name="training", validate_parameters=False)
def training_stage(store: str, config: PipelineConfig, dataset: dict, policies: list[dict], actions: dict[str, dict],
                   features: dict[str, dict], refresh: bool) -> tuple:
    """ψ for every (policy, encoder, variant) and FQE per policy, bounded by the task runner's workers."""
    ledger = Ledger()
    successor, canonical = config.successor.to_dict(), config.evaluation.canonical
    psi_futures, fqe_futures = {}, {}
    for policy in policies:
        pid = policy["policy_id"]
        for label, phi in features.items():
            for variant in config.features.variants:
                psi_futures[(pid, f"{label}/{variant}")] = submit(
                    ledger, train_psi, store, refresh, store=store, policy_id=pid, dataset_path=dataset["path"],
                    dataset_sha=dataset["sha"], features=phi, actions=actions[pid], variant=variant,
                    successor=successor, canonical=canonical)
        if config.evaluation.fqe:
            fqe_futures[pid] = submit(ledger, train_fqe, store, refresh, store=store, policy_id=pid,
                                      dataset_path=dataset["path"], dataset_sha=dataset["sha"], actions=actions[pid],
                                      successor=successor, canonical=canonical)
    trained, fqe = ledger.settle(psi_futures), ledger.settle(fqe_futures)
    out = {}
    for policy in policies:
        pid = policy["policy_id"]
        errors = [v for (p, _), v in trained.items() if p == pid and isinstance(v, Exception)]
        if isinstance(fqe.get(pid), Exception):
            errors.append(fqe[pid])
        out[pid] = {"psi": {label: v for (p, label), v in trained.items() if p == pid and not isinstance(v, Exception)},
                    "fqe": fqe.get(pid) if not isinstance(fqe.get(pid), Exception) else None,
                    "error": str(errors[0]) if errors else None}
    return out, ledger.summary()


@flow(name="catalog", validate_parameters=False)
def catalog_stage(store: str, config: PipelineConfig, dataset: dict, policies: list[dict], actions: dict[str, dict],
                  trained: dict[str, dict]) -> dict:
    """Ψ, Actions and FQE rows of this run's D_can into DuckDB (every run: the catalog is the truth)."""
    ledger = Ledger()
    branches = [{"policy_id": p["policy_id"], "actions": actions[p["policy_id"]], "psi": trained[p["policy_id"]]["psi"],
                 "fqe": trained[p["policy_id"]]["fqe"]} for p in policies]
    future = submit_uncached(aggregate, store=store, dataset_key=config.evaluation.catalog_key(dataset["key"]),
                             dataset_path=dataset["path"], canonical=config.evaluation.canonical, branches=branches,
                             demonstrations=config.evaluation.demonstration_episodes(dataset)[0])
    written = ledger.settle({"aggregate": future})["aggregate"]
    if isinstance(written, Exception):
        raise written
    return ledger.summary()


@flow(name="evaluation", validate_parameters=False)
def evaluation_stage(store: str, runs: dict[str, str], config: PipelineConfig, dataset: dict,
                     groups: dict[str, list[dict]], features: dict[str, dict]) -> tuple:
    """Per setting (``runs``: setting -> its run id; ``groups``: setting -> its policies): metrics, the
    ranking with intervals, what to evaluate next. Returns setting -> result, or the setting's exception."""
    ledger = Ledger()
    labels = {f"{label}/{variant}": phi for label, phi in features.items() for variant in config.features.variants}
    futures = {
        setting: submit_uncached(
            evaluate, store=store, run_id=runs[setting], setting=setting, dataset=dataset,
            catalog_key=config.evaluation.catalog_key(dataset["key"]),
            policies=[{"policy_id": p["policy_id"], "name": p["name"], "measured_return": p["measured_return"]}
                      for p in group],
            features=labels, evaluation=vars(config.evaluation), gamma=config.successor.gamma,
            selection=config.selection.to_dict())
        for setting, group in groups.items()}
    results = ledger.settle(futures)
    evaluated = {s: r for s, r in results.items() if not isinstance(r, Exception)}
    recommended = ledger.settle({s: submit_uncached(recommend, store=store, run_id=runs[s]) for s in evaluated})
    out = {}
    for setting, result in results.items():
        recommendation = recommended.get(setting)
        if isinstance(result, Exception) or isinstance(recommendation, Exception):
            out[setting] = result if isinstance(result, Exception) else recommendation
        else:
            out[setting] = {**result, "recommendation": recommendation}
    return out, ledger.summary()


@flow(name="report", validate_parameters=False)
def report_stage(reports_root: str, runs: dict[str, str], evaluations: dict[str, dict], failures: dict[str, str]) -> tuple:
    """One report per evaluated setting (reports/<run id>/); setting -> directory, or its exception."""
    ledger = Ledger()
    futures = {setting: submit_uncached(report, reports_root=reports_root, run_id=runs[setting],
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
        with clock("training"):
            trained, states = training_stage.with_options(task_runner=runner)(
                store, config, dataset, policies, actions, features, refresh)
        ledger.merge(states)
        for setting, group in groups.items():
            for policy in list(group):
                error = trained[policy["policy_id"]]["error"]
                if error is not None:
                    failures[policy["name"]] = error
                    catalog.mark_failed(policy["policy_id"], setting, error)
                    group.remove(policy)
        policies = [p for group in groups.values() for p in group]
        with clock("catalog"):
            ledger.merge(catalog_stage(store, config, dataset, policies, actions, trained))
        with clock("evaluation"):
            results, states = evaluation_stage(store, runs, config, dataset, groups, features)
        ledger.merge(states)
        order = sorted(results, key=lambda s: (s != primary, s))  # the primary setting first
        evaluations = {s: results[s] for s in order if not isinstance(results[s], Exception)}
        for setting, result in results.items():
            if isinstance(result, Exception):
                failures[f"setting {setting}"] = str(result)
        if not evaluations:
            raise next(iter(results.values()))
        with clock("report"):
            written, states = report_stage(reports_root, runs, evaluations, failures)
        ledger.merge(states)
        for setting, directory in written.items():
            if isinstance(directory, Exception):
                failures[f"report of setting {setting}"] = str(directory)
            else:
                directories[setting] = directory
        if not directories:
            raise next(iter(written.values()))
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
            "failures": failures, "notes": notes, "task_states": ledger.summary(), "dataset": dataset, "stage_seconds": clock.seconds}


def effective_config(config: PipelineConfig, dataset: dict) -> tuple[PipelineConfig, dict[str, str]]:
    """The config as this dataset allows it: no reward column turns FQE and the fully-offline estimate
    off (with a note); an image encoder on a dataset without cameras is an error."""
    notes = {}
    if not dataset["cameras"]:
        needing = [encoder_label(e) for e in config.encoders if e.name != "state"]
        if needing:
            raise ValueError(f"encoder(s) {needing} need images, and the dataset at {dataset['path']} has no cameras: "
                             "list only name = \"state\" in [[encoders]], or import a dataset with cameras")
    if not dataset["spec"]["has_reward"] and (config.evaluation.fqe or config.evaluation.offline):
        notes["FQE and fully offline"] = (f"off: the dataset at {dataset['path']} has no reward column "
                                          "(set evaluation.fqe = false and evaluation.offline = false to silence this)")
        config = dataclasses.replace(config, evaluation=dataclasses.replace(config.evaluation, fqe=False, offline=False))
    return config, notes
