"""The ``pi2vec`` command line."""

from __future__ import annotations

import gc
import json
import os
import signal
import time
import warnings
from pathlib import Path

import typer

from pi2vec_cli.printing import (
    print_failures, print_import_result, print_imported_datasets, print_ranking, print_recommendation, print_removal,
    print_report, print_run_result, print_store_counts,
)
from pi2vec_core.stopping import TerminationRequested

CLI_LOADED = time.perf_counter()  # start of the phase breakdown that `--timings` prints

# Heavy imports (torch, Metaworld, Prefect) are made inside the commands that need them, so
# `pi2vec status` or `pi2vec rank` answer in a fraction of a second.

# Metaworld's experts warn on every clipped action; TorchScript is our documented checkpoint format.
warnings.filterwarnings("ignore", message=r"Constant\(s\) may be too high")
warnings.filterwarnings("ignore", message=r"`torch\.jit\.\w+` is deprecated", category=FutureWarning)

app = typer.Typer(help="pi2vec: rank robot policy checkpoints before they touch the robot.", no_args_is_help=True)

REPO_ROOT = Path(__file__).resolve().parents[1]
EMBEDDED_DATA = REPO_ROOT / "data" / "aops_cartpole.npz"


def evaluate_archive(
    path: Path, values_key: str, ope_keys: list[str], folds: int, repeats: int, seed: int, alpha: float
) -> str:
    """Cross-validate every representation array of an .npz archive; return the results table."""
    import numpy as np

    from pi2vec_core.evaluation import RegressionConfig, cross_validate, score_predictions
    from pi2vec_core.reporting import markdown_table

    if not path.is_file():
        raise typer.BadParameter(f"{path} does not exist: pass an .npz archive of per-policy arrays")
    with np.load(path, allow_pickle=False) as archive:
        arrays = {key: archive[key] for key in archive.files}
    if values_key not in arrays:
        raise typer.BadParameter(f"{path} has no array {values_key!r} (keys: {sorted(arrays)}); choose --values")
    values = arrays.pop(values_key).astype(np.float64)
    if values.ndim == 2:  # per-policy return samples: the value is their mean
        values = values.mean(axis=1)
    results = {}
    for key, array in arrays.items():
        if key in ope_keys or array.dtype.kind not in "fiu" or array.ndim < 2 or len(array) != len(values):
            continue
        flat = array.reshape(len(array), -1).astype(np.float64)
        results[key] = cross_validate(flat, values, folds, repeats, seed, RegressionConfig(alpha=alpha))
    for key in ope_keys:
        if key not in arrays:
            raise typer.BadParameter(f"{path} has no array {key!r} for --ope (keys: {sorted(arrays)})")
        results[f"{key} (OPE, no fitting)"] = score_predictions(arrays[key].astype(np.float64), values, folds, repeats, seed)
    if not results:
        raise typer.BadParameter(f"{path} holds no [P, ...] representation array beside {values_key!r}")
    return markdown_table(results)


@app.command()
def evaluate(
    archive: Path = typer.Argument(..., help="an .npz with one array per representation, first axis = policies"),
    values: str = typer.Option("values", "--values", help="key of the measured returns ([P] or [P, samples])"),
    ope: list[str] = typer.Option([], "--ope", help="key of an OPE estimate [P] to score as-is (repeatable)"),
    folds: int = typer.Option(3, min=2),
    repeats: int = typer.Option(20, min=1),
    seed: int = 0,
    alpha: float = typer.Option(1.0, min=0.0, help="ridge penalty of the linear regressor"),
):
    """Cross-validated NMAE / Spearman / regret@1 of representations stored in an .npz."""
    try:
        typer.echo(evaluate_archive(archive, values, ope, folds, repeats, seed, alpha))
    except ValueError as error:
        raise typer.BadParameter(str(error)) from None


def default_store() -> Path:
    return Path(os.environ.get("PI2VEC_STORE", "pi2vec-store"))


@app.command()
def metaworld(
    task: str = typer.Option("assembly-v3", help="Metaworld v3 task"),
    episodes: int = typer.Option(4, min=1, help="demonstrations in the offline dataset"),
    horizon: int = typer.Option(100, min=1, max=500, help="transitions per demonstration"),
    # envs.DEFAULT_CAMERAS, spelled out so that `--help` imports no Metaworld
    cameras: str = typer.Option("corner,corner2,topview", help="comma-separated camera names"),
    resolution: int = typer.Option(224, min=8),
    noise: float = typer.Option(0.1, min=0.0, help="action noise of the demonstrations"),
    rollout_episodes: int = typer.Option(5, min=1, help="ground-truth episodes per zoo policy"),
    seed: int = 0,
    store: Path = typer.Option(None, help="store directory (default $PI2VEC_STORE or ./pi2vec-store)"),
):
    """Make a small dataset and a 12-policy zoo for one task, and print the zoo's returns."""
    import numpy as np

    from pi2vec_domains.registry import DatasetConfig, ZooConfig, collected_domain, load_policy, make_zoo, rollout
    from storage.dataset_writer import write_collected_dataset
    from storage.datasets import read_manifest
    from storage.zoo import read_zoo, write_zoo, zoo_directory

    store = store or default_store()
    try:
        dataset_config = DatasetConfig((task,), episodes, horizon, tuple(c for c in cameras.split(",") if c), resolution, noise, seed)
        zoo_config = ZooConfig(task=task)
    except ValueError as error:
        raise typer.BadParameter(str(error)) from None
    started = time.perf_counter()
    domain = collected_domain(dataset_config, lambda done, total: typer.echo(f"  collected episode {done}/{total}"))
    path = write_collected_dataset(store, dataset_config.key, dataset_config.to_dict(), domain)
    manifest = read_manifest(path)
    typer.echo(f"dataset {path}: {manifest['episodes']} episodes, {manifest['rows']} states, views {list(dataset_config.cameras)}")
    zoo_dir = zoo_directory(store, zoo_config)
    if not (zoo_dir / "zoo.json").is_file():
        typer.echo(f"training the zoo ({zoo_config.size} policies) ...")
        write_zoo(zoo_dir, make_zoo(zoo_config), zoo_config.to_dict())
    typer.echo(f"zoo {zoo_dir}; ground truth over {rollout_episodes} episodes each:\n")
    typer.echo("| policy | kind | mean return | s.e. | success |\n|---|---|---|---|---|")
    returns = []
    for member in read_zoo(zoo_dir):
        result = rollout(load_policy(member.reference), task, rollout_episodes, seed)
        returns.append(result.mean_return)
        typer.echo(
            f"| {member.name} | {member.metadata.get('kind', '?')} | {result.mean_return:.1f} | "
            f"{result.stderr:.1f} | {result.success_rate:.2f} |"
        )
    spread = np.std(returns) / np.mean(returns)
    typer.echo(f"\nreturns: mean {np.mean(returns):.1f}, std {np.std(returns):.1f} ({spread:.0%} of the mean); "
               f"{time.perf_counter() - started:.0f} s")


DEFAULT_CONFIG = REPO_ROOT / "configs" / "quickstart.toml"
ConfigOption = typer.Option(None, "--config", "-c", help="pipeline config (default: configs/quickstart.toml)")
StoreOption = typer.Option(None, "--store", help="store directory (default $PI2VEC_STORE or ./pi2vec-store)")
ReportsOption = typer.Option(None, "--reports", help="where <run>/ report folders are written (default: <store>/reports)")
TimingsOption = typer.Option(False, "--timings", help="print the wall seconds of each phase of this run")


def successor_method(path: Path) -> str:
    """The ψ method a config asks for, read from its TOML alone (before the imports that parsing it
    needs): its [successor] method, else its preset's. A file that does not read gives "lstd" (no
    workers): the run then reports what is wrong with it."""
    import tomllib

    from flows.presets import DEFAULT_SUCCESSOR_PRESET, PRESET_METHODS

    try:
        successor = tomllib.loads(Path(path).read_text()).get("successor", {})
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return "lstd"
    return successor.get("method") or PRESET_METHODS.get(successor.get("preset", DEFAULT_SUCCESSOR_PRESET), "lstd")


def checked_config(path: Path | None) -> Path:
    from flows.config import load_config

    path = path or DEFAULT_CONFIG
    try:
        load_config(path)
    except (ValueError, FileNotFoundError) as error:
        raise typer.BadParameter(str(error), param_hint="--config") from None
    return path


def checked_store(store: Path | None) -> Path:
    from storage.files import StoreError, ensure_store

    try:
        return ensure_store(store or default_store())
    except StoreError as error:
        raise typer.BadParameter(str(error), param_hint="--store") from None


def reports_root(store: Path, reports: Path | None) -> Path:
    """Where reports go: ``--reports``, else ``<store>/reports``; absolute, so the catalog's path holds from any directory."""
    return (reports or store / "reports").resolve()


def run_and_print(config: Path, store: Path, reports: Path | None, refresh: bool, extra: list[str],
                  dask_address: str | None, dask_workers: int | None, timings: bool = False) -> dict:
    started = time.perf_counter()
    from deploy.server import prefect_api

    phases, loaded = {}, {}

    def import_pipeline():  # while a temporary server boots, on the other core
        from flows.pipeline import pipeline

        loaded["pipeline"] = pipeline
        phases["imports"] = time.perf_counter() - CLI_LOADED

    try:
        with prefect_api(meanwhile=import_pipeline, on_start=lambda: typer.echo(
                "PREFECT_API_URL is not set: starting a temporary local Prefect server for this run "
                "(`pi2vec server` keeps one running, with the dashboard)")):
            phases["server (after the imports)"] = time.perf_counter() - CLI_LOADED - phases["imports"]
            flow_started = time.perf_counter()
            result = loaded["pipeline"](config_path=str(config), store=str(store), reports_root=str(reports_root(store, reports)),
                              refresh=refresh, extra_checkpoints=extra, dask_address=dask_address,
                              dask_workers=dask_workers)
            flow_seconds = time.perf_counter() - flow_started
    except (ValueError, FileNotFoundError, RuntimeError) as error:  # TemporaryServerError included
        typer.secho(f"pi2vec: {error}", fg=typer.colors.RED, err=True)
        raise typer.Exit(1) from None
    except KeyboardInterrupt as interrupt:
        terminated = isinstance(interrupt, TerminationRequested)
        typer.secho(f"pi2vec: {'stopped by SIGTERM' if terminated else 'interrupted'}; the run is marked interrupted "
                    "in the catalog, and every task that finished is cached (the next run resumes from there)",
                    fg=typer.colors.YELLOW, err=True)
        raise typer.Exit(128 + (signal.SIGTERM if terminated else signal.SIGINT)) from None
    phases.update(result["stage_seconds"])
    phases["flow run overhead"] = flow_seconds - sum(result["stage_seconds"].values())
    elapsed = time.perf_counter() - started
    print_run_result(result, store, elapsed)
    if timings:
        phases["total in this process"] = time.perf_counter() - CLI_LOADED
        typer.echo("phase seconds: " + json.dumps({k: round(v, 2) for k, v in phases.items()}))
    return result


@app.command()
def run(
    config: Path = ConfigOption, store: Path = StoreOption, reports: Path = ReportsOption,
    refresh: bool = typer.Option(False, help="ignore cached results and recompute every task"),
    dask_address: str = typer.Option(None, help="run ψ training on an existing Dask cluster (tcp://host:8786)"),
    dask_workers: int = typer.Option(None, min=1, help="run ψ training on a local Dask cluster of N processes"),
    timings: bool = TimingsOption,
):
    """Run the pipeline (only what changed since the last run is recomputed) and print the results."""
    run_and_print(checked_config(config), checked_store(store), reports, refresh, [], dask_address, dask_workers,
                  timings)


@app.command()
def add(
    checkpoints: list[Path] = typer.Argument(None, help="checkpoint files (.pt2 torch.export or TorchScript)"),
    returns: Path = typer.Option(None, "--returns", help="CSV of measured returns: checkpoint,return (one row per "
                                 "episode; its checkpoints are added too)"),
    config: Path = ConfigOption, store: Path = StoreOption, reports: Path = ReportsOption,
    timings: bool = TimingsOption,
):
    """Register checkpoints (and the returns measured for them), run only their branches, and re-rank."""
    checkpoints = list(checkpoints or [])
    if not checkpoints and returns is None:
        raise typer.BadParameter("give checkpoint files, or --returns returns.csv", param_hint="CHECKPOINTS")
    if checkpoints:  # their branches train: a network ψ's workers import (≈ 4 s) on the other core beside ours
        from tasks.training_processes import start_training_processes, use_training_processes

        use_training_processes(method=successor_method(config or DEFAULT_CONFIG))  # the closed form: none
        start_training_processes(wait=False)
    config_path, store = checked_config(config), checked_store(store)
    from storage.catalog import Catalog

    declared = {}
    if returns is not None:
        from storage.returns_csv import read_returns_csv

        try:
            declared = read_returns_csv(returns)  # checked whole before anything is recorded
        except (ValueError, FileNotFoundError) as error:
            raise typer.BadParameter(str(error), param_hint="--returns") from None
    from pi2vec_domains.checkpoint_files import checkpoint_file_problem

    catalog = Catalog(store)
    registered = []
    for checkpoint in [*checkpoints, *[c for c in declared if c not in {p.resolve() for p in checkpoints}]]:
        if not checkpoint.is_file():
            typer.secho(f"not added: {checkpoint} does not exist (check the path)", fg=typer.colors.RED, err=True)
            continue
        problem = checkpoint_file_problem(checkpoint)
        if problem:  # refused before registration: later adds never retry it
            typer.secho(f"not added: {problem}", fg=typer.colors.RED, err=True)
            continue
        catalog.register_checkpoint(str(checkpoint.resolve()))
        registered.append(str(checkpoint.resolve()))
    if declared:
        from pi2vec_domains.registry import policy_identity

        catalog.declare_returns([(policy_identity(c), str(c), values) for c, values in declared.items()], str(returns))
        typer.echo(f"recorded measured returns of {len(declared)} checkpoint(s) from {returns}")
    if not registered:
        raise typer.Exit(1)
    result = run_and_print(config_path, store, reports, False, [], None, None, timings)
    failed = [n for n in result["failures"] if any(Path(r).stem == n for r in registered)]
    if failed or len(registered) < len(checkpoints):
        raise typer.Exit(1)


@app.command(name="import")
def import_command(
    kind: str = typer.Argument(..., help="minari | lerobot | parquet (docs/DATA.md)"),
    source: str = typer.Argument(..., help="dataset directory (or a Minari dataset id)"),
    name: str = typer.Option(..., "--name", help="the name configs use: [dataset] imported = \"NAME\""),
    store: Path = StoreOption,
    replace: bool = typer.Option(False, "--replace", help="let NAME point at this data when it holds other data "
                                 "(the runs on the old data are retired; the next run ranks on the new)"),
    demonstrations: str = typer.Option(None, "--demonstrations", help="episodes whose logged actions are "
                                       "demonstrations, e.g. 0-5,9 (the action-MSE baseline compares each policy "
                                       "with them; default: an is_demonstration column, else every episode)"),
):
    """Validate and import an offline dataset into the store (streamed; the same bytes again: a cache hit)."""
    from storage.importers import import_dataset, parse_episode_list

    store = checked_store(store)
    last = [0.0]

    def progress(rows: int, seconds: float) -> None:
        if seconds - last[0] >= 2.0:  # a line every 2 s: rows so far and the rate
            last[0] = seconds
            typer.echo(f"  {rows} rows imported, {rows / max(seconds, 1e-9):.0f} rows/s", err=True)

    started = time.perf_counter()
    try:
        episodes = None if demonstrations is None else parse_episode_list(demonstrations)
        result = import_dataset(store, kind, source, name, progress, replace=replace, demonstrations=episodes)
    except (ValueError, FileNotFoundError) as error:
        typer.secho(f"pi2vec import: {error}", fg=typer.colors.RED, err=True)
        raise typer.Exit(2) from None
    print_import_result(kind, name, result, time.perf_counter() - started)


def existing_catalog_or_exit(store: Path | None):
    """The store's catalog, opened without creating anything; exit 1 if the store holds none."""
    from storage.catalog import Catalog, MissingCatalogError

    try:
        return Catalog.open_existing(store or default_store())
    except MissingCatalogError as error:
        typer.secho(str(error), fg=typer.colors.RED, err=True)
        raise typer.Exit(1) from None


def latest_run_or_exit(catalog, setting: str | None = None) -> str:
    run_id = catalog.latest_run(setting)
    if run_id is None:
        if setting is not None:
            known = ", ".join(catalog.settings()) or "none"
            typer.secho(f"no completed run of setting {setting!r} in this store (settings: {known})",
                        fg=typer.colors.RED, err=True)
        else:
            typer.secho("no completed run in this store yet: run `pi2vec run` first", fg=typer.colors.RED, err=True)
        raise typer.Exit(1)
    return run_id


def current_state_or_exit(store: Path | None, setting: str | None = None):
    """The setting's latest run (default: the latest run) with the measurements on record now; exit 1 if none."""
    from tasks.ranking import load_state

    catalog = existing_catalog_or_exit(store)
    try:
        return catalog, load_state(catalog, latest_run_or_exit(catalog, setting))
    except ValueError as error:
        typer.secho(f"pi2vec: {error}", fg=typer.colors.RED, err=True)
        raise typer.Exit(1) from None


SettingOption = typer.Option(None, "--setting", help="which setting (default: the latest run's); camera-input "
                             "policies are ranked in <dataset>@<cameras>")


@app.command()
def rank(store: Path = StoreOption, setting: str = SettingOption):
    """Predicted returns of the unmeasured checkpoints, best first, with GP intervals and nearest measured policies.

    Uses the measurements on record now (`pi2vec measure` included) and the latest run's Ψ.
    """
    from tasks.ranking import current_ranking

    _, state = current_state_or_exit(store, setting)
    try:
        ranking = current_ranking(state)
    except ValueError as error:
        typer.secho(f"pi2vec: {error}", fg=typer.colors.RED, err=True)
        raise typer.Exit(1) from None
    if not ranking:
        typer.echo(f"{state.task}: no unmeasured checkpoints; add some with `pi2vec add CHECKPOINT`")
        return
    print_ranking(ranking)


BudgetOption = typer.Option(None, "--budget", "-k", min=1, help="evaluations to recommend (default: [selection] budget)")
RuleOption = typer.Option(None, "--rule", help="ranking (the ranking's order, then UCB), ucb or ei "
                          "(default: [selection] rule)")
PriorOption = typer.Option(None, "--prior", help="GP prior mean: none or fqe (default: [selection] prior)")


def recommend_and_record(catalog, state, budget: int | None, rule: str | None, prior: str | None) -> list[dict]:
    """The next evaluations for ``state``, written as the newest DuckDB recommendation."""
    import dataclasses

    from tasks.ranking import current_recommendation

    overrides = {k: v for k, v in (("budget", budget), ("rule", rule), ("prior", prior)) if v is not None}
    try:
        selection = dataclasses.replace(state.selection, **overrides)
        rows = current_recommendation(state, selection)
    except ValueError as error:
        raise typer.BadParameter(str(error)) from None
    catalog.write_recommendation(state.run_id, state.task, rows)
    return rows


@app.command(name="next")
def next_evaluations(store: Path = StoreOption, budget: int = BudgetOption, rule: str = RuleOption,
                     prior: str = PriorOption, setting: str = SettingOption):
    """Which checkpoints to evaluate on the robot next (GP over Ψ; recorded in DuckDB recommendations)."""
    catalog, state = current_state_or_exit(store, setting)
    print_recommendation(state.task, recommend_and_record(catalog, state, budget, rule, prior))


@app.command(context_settings={"ignore_unknown_options": True})  # `measure CKPT -5`: -5 is a return
def measure(
    checkpoint: str = typer.Argument(..., help="checkpoint path, or a policy name of the latest run"),
    returns: list[float] = typer.Argument(..., help="episode returns measured on the robot (negative ones too)"),
    store: Path = StoreOption, budget: int = BudgetOption, rule: str = RuleOption, prior: str = PriorOption,
    setting: str = SettingOption,
):
    """Record episode returns of one checkpoint, then re-rank and recommend (no ψ is retrained)."""
    import math

    catalog, state = current_state_or_exit(store, setting)
    bad = [r for r in returns if not math.isfinite(r)]
    if bad:
        raise typer.BadParameter(f"returns must be finite numbers, got {bad}", param_hint="RETURNS")
    if setting is None:  # the checkpoint's own setting, when it is not the latest run's
        state = setting_of_checkpoint(catalog, checkpoint, state)
    policy_id = resolve_policy(checkpoint, state)
    mean, episodes = catalog.record_episodes(policy_id, state.task, returns)
    typer.echo(f"{checkpoint}: recorded {len(returns)} episode(s); measured return now {mean:.1f} over {episodes}")
    _, state = current_state_or_exit(store, state.task)
    from tasks.ranking import current_ranking

    try:
        print_ranking(current_ranking(state))
    except ValueError as error:  # fewer than two measured policies: nothing to regress on yet
        typer.echo(f"not ranked yet: {error}")
    print_recommendation(state.task, recommend_and_record(catalog, state, budget, rule, prior))


def setting_of_checkpoint(catalog, checkpoint: str, state):
    """The latest run's state of the setting that holds ``checkpoint`` (by path or name); ``state`` if none does."""
    from tasks.ranking import load_state

    path = Path(checkpoint)
    if path.is_file():
        from pi2vec_domains.registry import policy_identity

        settings = catalog.settings_of_policy(policy_identity(str(path)))
    else:
        settings = catalog.settings_of_policy_name(checkpoint)
    if len(settings) > 1:
        raise typer.BadParameter(f"{checkpoint} is a policy of several settings ({', '.join(sorted(settings))}): "
                                 "pass --setting", param_hint="CHECKPOINT")
    if state.task in settings or not settings:
        return state
    for setting in catalog.settings():
        if setting in settings:
            return load_state(catalog, catalog.latest_run(setting))
    return state


def resolve_policy(checkpoint: str, state) -> str:
    """The policy id of a checkpoint path (by content) or of a policy name in the latest run."""
    by_name = {p["name"]: p["policy_id"] for p in state.policies}
    path = Path(checkpoint)
    if path.is_file():
        from pi2vec_domains.registry import policy_identity

        policy_id = policy_identity(str(path))
        if policy_id in by_name.values():
            return policy_id
        raise typer.BadParameter(f"{checkpoint} is not a policy of the latest run in {state.task}: "
                                 "register it with `pi2vec add` first", param_hint="CHECKPOINT")
    if checkpoint in by_name:
        return by_name[checkpoint]
    raise typer.BadParameter(f"{checkpoint!r} is neither a checkpoint file nor a policy of the latest run "
                             f"(known: {', '.join(sorted(by_name)[:8])}...)", param_hint="CHECKPOINT")


@app.command()
def report(store: Path = StoreOption, run_id: str = typer.Option(None, "--run", help="a run id (default: latest)")):
    """Print a run's Markdown report and where its files are."""
    catalog = existing_catalog_or_exit(store)
    run_id = run_id or latest_run_or_exit(catalog)
    report_dir = catalog.report_dir(run_id)
    if not report_dir:
        typer.secho(f"run {run_id!r} has no report (unknown or failed run)", fg=typer.colors.RED, err=True)
        raise typer.Exit(1)
    print_report(report_dir)


@app.command()
def status(store: Path = StoreOption):
    """What the store holds: policies, Ψ rows, runs."""
    from storage.import_names import imported_datasets

    store = store or default_store()
    if not (store / "pi2vec.duckdb").is_file():
        typer.echo(f"{store}: no catalog yet (no run); run `pi2vec run` or `pi2vec add`")
        print_imported_datasets(imported_datasets(store))
        return
    catalog = existing_catalog_or_exit(store)
    print_store_counts(store, catalog.policy_counts(), catalog.psi_row_count(), catalog.completed_runs(),
                       len(catalog.checkpoints()))
    print_imported_datasets(imported_datasets(store))
    for setting in catalog.settings():
        typer.echo(f"  setting {setting}: latest run {catalog.latest_run(setting)}")
    print_failures(catalog.failed_policies(), catalog.failed_checkpoint_files())


def policies_named(catalog, target: str) -> tuple[dict[str, list[dict]], list[str]]:
    """The policies ``target`` names (policy_id -> its rows, one per setting) and the registered checkpoint
    paths it names. An existing file is named by its bytes (and its path); anything else by policy name or
    by a registered path whose file is gone."""
    from pi2vec_domains.registry import policy_identity

    path = Path(target)
    resolved = str(path.resolve())
    registered = catalog.checkpoints()
    if path.is_file():
        identity = policy_identity(path)
        rows = [r for r in catalog.policies() if r["policy_id"] == identity or r["reference"] in (target, resolved)]
    else:
        rows = [r for r in catalog.policies() if r["name"] == target or r["reference"] in (target, resolved)]
    by_id: dict[str, list[dict]] = {}
    for row in rows:
        by_id.setdefault(row["policy_id"], []).append(row)
    return by_id, [p for p in registered if p == resolved]


def registered_copies(catalog, policy_id: str) -> list[str]:
    """Registered checkpoint paths whose bytes are the policy (copies included: each would register it again)."""
    from pi2vec_domains.registry import policy_identity

    out = []
    for path in catalog.checkpoints():
        if Path(path).is_file() and policy_identity(path) == policy_id:
            out.append(path)
    return out


@app.command()
def remove(
    target: str = typer.Argument(..., metavar="CHECKPOINT|NAME", help="checkpoint path, or a policy name"),
    store: Path = StoreOption,
):
    """Forget a policy: its catalog rows in every setting, its episodes and declared returns, its Ψ and
    baseline rows, and its registered checkpoint files, so later runs and adds leave it out.

    Kept: the checkpoint file itself, the cached actions and ψ (adding it again reuses them), and the
    record of past runs (their predictions, recommendations and reports)."""
    from storage.files import store_lock

    store = store or default_store()
    catalog = existing_catalog_or_exit(store)
    with store_lock(store, on_wait=lambda holder: typer.echo(
            f"waiting for the pi2vec run on {store} ({holder}) to finish", err=True)):
        by_id, paths = policies_named(catalog, target)
        if len(by_id) > 1:
            typer.secho(f"{target!r} names {len(by_id)} policies; remove one by its checkpoint path:",
                        fg=typer.colors.RED, err=True)
            for rows in by_id.values():
                typer.echo(f"  {rows[0]['name']} ({rows[0]['policy_id'][:12]}): {rows[0]['reference']} "
                           f"[{', '.join(sorted(r['task'] for r in rows))}]", err=True)
            raise typer.Exit(2)
        if not by_id and not paths:
            names = sorted({r["name"] for r in catalog.policies()})
            typer.secho(f"no policy or registered checkpoint is {target!r} in {store} (policies: "
                        f"{', '.join(names[:12]) or 'none'}{' ...' if len(names) > 12 else ''})",
                        fg=typer.colors.RED, err=True)
            raise typer.Exit(1)
        if not by_id:  # registered, never recorded as a policy (a run never reached it)
            catalog.forget_policy("", paths)
            typer.echo(f"unregistered {paths[0]} (no policy rows)")
            return
        (policy_id, rows), = by_id.items()
        registered = set(catalog.checkpoints())
        paths = list(dict.fromkeys([*paths, *(r["reference"] for r in rows if r["reference"] in registered),
                                    *registered_copies(catalog, policy_id)]))
        deleted = catalog.forget_policy(policy_id, paths)
    print_removal(store, policy_id, rows, deleted, paths)


@app.command()
def server(
    port: int = typer.Option(4200, help="port on 127.0.0.1"),
    home: Path = typer.Option(None, help="PREFECT_HOME for the server (default: ./.prefect in the repository)"),
):
    """Start the Prefect dashboard on 127.0.0.1 and wait until it is healthy (Ctrl-C stops it)."""
    from deploy.server import DEFAULT_HOME, api_url, start_server, stop

    try:
        process = start_server(home or DEFAULT_HOME, port=port)
    except RuntimeError as error:
        typer.secho(str(error), fg=typer.colors.RED, err=True)
        raise typer.Exit(1) from None
    url = api_url(port=port)
    typer.echo(f"Prefect server up (pid {process.pid}).\n  UI:  http://127.0.0.1:{port}\n"
               f"  point runs at it:  export PREFECT_API_URL={url}")
    try:
        process.wait()
    except KeyboardInterrupt:
        stop(process)


@app.command()
def serve(
    config: Path = ConfigOption, store: Path = StoreOption, reports: Path = ReportsOption,
    interval: float = typer.Option(None, min=1, help="re-rank every N seconds"),
    cron: str = typer.Option(None, help="re-rank on a cron schedule, e.g. '0 * * * *'"),
    poll: float = typer.Option(0.25, min=0.1, help="seconds between the runner's checks for triggered runs"),
    process_per_run: bool = typer.Option(False, "--process-per-run",
                                         help="run each flow run in a new process (Prefect's runner) instead of "
                                              "this warm one"),
    watch_directory: Path = typer.Option(None, "--watch",
                                         help="also watch this directory for new checkpoints and run each one's "
                                              "flow run at once (no `pi2vec watch` and no event trigger needed)"),
):
    """Serve the deployments: scheduled re-rank + run on each "checkpoint landed" event (needs a server).

    Flow runs execute in this process, whose imports are done once (the resident evaluator)."""
    from deploy.resident import serve_resident
    from deploy.serve import serve_pipeline

    if not os.environ.get("PREFECT_API_URL"):
        typer.secho("PREFECT_API_URL is not set: start `pi2vec server` and export the URL it prints",
                    fg=typer.colors.RED, err=True)
        raise typer.Exit(2)
    if watch_directory is not None and not watch_directory.is_dir():
        raise typer.BadParameter(f"watched directory {watch_directory} does not exist: create it or pass another",
                                 param_hint="--watch")
    try:
        store = store or default_store()
        arguments = (str(checked_config(config)), str(store), str(reports_root(store, reports)), interval, cron, poll)
        if process_per_run:
            if watch_directory is not None:
                raise ValueError("--watch runs landed checkpoints in this process: leave out --process-per-run, "
                                 "or run `pi2vec watch` beside it")
            serve_pipeline(*arguments)
        else:
            serve_resident(*arguments, watch=watch_directory)
    except ValueError as error:
        raise typer.BadParameter(str(error)) from None


@app.command()
def watch(
    directory: Path = typer.Argument(..., help="directory where new checkpoints (*.pt, *.pt2) land"),
    store: Path = StoreOption,
    interval: float = typer.Option(0.25, min=0.1, help="seconds between scans (a file counts once two scans agree)"),
    duration: float = typer.Option(None, help="stop after N seconds (default: run until Ctrl-C)"),
    max_events: int = typer.Option(None, min=1, help="stop after emitting N events"),
):
    """Emit a "checkpoint landed" event once per new, completely written checkpoint content."""
    from prefect.events import emit_event

    from deploy.watch import CheckpointWatcher, checkpoint_event

    store = store or default_store()
    try:
        watcher = CheckpointWatcher(directory, store / "watch-state.json")
    except FileNotFoundError as error:
        raise typer.BadParameter(str(error)) from None

    def emit(landed):
        event, resource = checkpoint_event(landed)
        emit_event(event=event, resource=resource)
        typer.echo(f"landed: {landed.path} ({landed.sha256[:12]}) -> {event}")

    typer.echo(f"watching {directory} every {interval:g} s")
    count = 0
    try:
        count = watcher.run(emit, interval, duration, max_events)
    except KeyboardInterrupt:
        pass
    finally:
        from prefect.events.worker import EventsWorker

        EventsWorker.drain_all()  # send queued events before the process exits
    typer.echo(f"emitted {count} event(s)")


def main() -> None:
    """The `pi2vec` command. At exit the interpreter's last collection walks every object a run made
    (torch, Prefect, the catalog's rows): ≈ 1 s; frozen, the process ends without it."""
    # Arrow's buffers on the C heap, unless the user chose a pool: its default (mimalloc) kept the pages a
    # team's 14-policy add had freed to its end (0.4 GiB of its peak, bench/team_add.py); glibc gives them
    # back at each task's malloc_trim. Set before pyarrow is imported; the workers inherit it.
    os.environ.setdefault("ARROW_DEFAULT_MEMORY_POOL", "system")
    try:
        app()
    finally:
        gc.freeze()


if __name__ == "__main__":
    main()
