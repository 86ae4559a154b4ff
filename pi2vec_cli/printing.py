"""What the ``pi2vec`` commands print: results, rankings, recommendations, the store's status.

Formatting only: the commands in ``pi2vec_cli.app`` fetch the values and pass them here.
"""

from __future__ import annotations

import datetime
from pathlib import Path

import typer


def print_run_result(result: dict, store: Path, elapsed: float) -> None:
    """A pipeline run's evaluation of each setting, its notes and failures, and its task counts."""
    for setting, evaluation in result["evaluations"].items():
        typer.echo(f"\nrun {result['run_ids'][setting]} on {setting}: {len(evaluation['values'])} measured policies, "
                   f"{elapsed:.0f} s\n")
        print_evaluation(evaluation)
        typer.echo(f"report: {result['report_dirs'][setting]}/report.md (and report.html)")
    for name, note in result["notes"].items():
        typer.secho(f"note: {name}: {note}", fg=typer.colors.YELLOW)
    for name, error in result["failures"].items():
        typer.secho(f"failed: {name}: {error}", fg=typer.colors.RED, err=True)
    ran = {name: counts.get("Completed", 0) for name, counts in result["task_states"].items()}
    cached = sum(counts.get("Cached", 0) for counts in result["task_states"].values())
    typer.echo(f"\ntasks run: {sum(ran.values())}, cache hits: {cached}")
    typer.echo(f"catalog: {store}/pi2vec.duckdb")


def print_evaluation(evaluation: dict) -> None:
    """One setting's metrics table, interval coverage, ranking and recommendation."""
    from storage.reports import HEADERS, answer_line, demonstrations_line, results_table

    typer.echo("| representation | " + " | ".join(h for _, h in HEADERS) + " |\n|---|" + "---|" * len(HEADERS))
    for row in results_table(evaluation):
        typer.echo("| " + " | ".join(row) + " |")
    for line in (demonstrations_line(evaluation), answer_line(evaluation)):
        if line:
            typer.echo("\n" + line)
    calibrated = evaluation.get("calibration")
    if calibrated:
        typer.echo(f"\n{calibrated.get('method', 'GP')} intervals on {calibrated['representation']}: "
                   f"{calibrated['level']:.0%} intervals cover "
                   f"{calibrated['coverage']:.0%} of {calibrated['predictions']} held-out returns")
    print_ranking(evaluation["ranking"])
    if evaluation.get("recommendation"):
        print_recommendation(evaluation["setting"], evaluation["recommendation"])


def print_ranking(ranking: list[dict]) -> None:
    if not ranking:
        return
    level = ranking[0].get("level", 0.9)
    from pi2vec_core.ranking import INTERVAL_SOURCES

    ordered_by = {"gp": "the GP mean", "estimate": "the estimate's own order",
                  "anchored": "its prediction averaged with the action error's order"}.get(ranking[0].get("predictor"),
                                                                                     "ridge regression")
    interval_of = {"estimate": "the line's", "anchored": "the leave-one-out (jackknife)"}.get(
        ranking[0].get("predictor"), "GP mean and")
    averaged = ranking[0].get("averaged_with")
    if averaged:
        ordered_by += f", its rank averaged with the {averaged}'s"
    typer.echo(f"\npredicted ranking of unmeasured checkpoints (best first, by {ordered_by}; {interval_of} {level:.0%} "
               "interval; nearest measured policies):")
    for i, entry in enumerate(ranking, 1):
        line = f"  {i:2d}. {entry['name']:<36} {entry['predicted_return']:9.1f}   [{entry['representation']}]"
        if entry.get("gp_mean") is not None:
            source = INTERVAL_SOURCES.get(entry.get("predictor"), "GP")
            line += f"   {source} {entry['gp_mean']:.1f} [{entry['gp_low']:.1f}, {entry['gp_high']:.1f}]"
        typer.echo(line)
        if entry.get("warning"):
            typer.secho(f"      ! {entry['warning']}", fg=typer.colors.YELLOW)
        if entry.get("neighbours"):
            typer.echo("      near: " + ", ".join(f"{n['name']} ({n['measured_return']:.1f})" for n in entry["neighbours"]))


def print_recommendation(task: str, rows: list[dict]) -> None:
    from tasks.ranking import recommendation_markdown

    typer.echo("\n" + recommendation_markdown(task, rows))


def print_import_result(kind: str, name: str, result: dict, seconds: float) -> None:
    """What an import wrote: the dataset's shape, how to use it, and what it left out or replaced."""
    spec = result["spec"]
    cameras = ", ".join(f"{c} {h}x{w}" for c, (h, w) in spec["cameras"].items()) or "none"
    typer.echo(f"{'already imported' if result['cached'] else 'imported'} {kind} dataset as {name!r}: "
               f"{result['episodes']} episodes, {result['rows']} rows, state {spec['state_dim']}-d, "
               f"action {spec['action_dim']}-d, cameras: {cameras}, reward: {'yes' if spec['has_reward'] else 'no'} "
               f"({seconds:.1f} s)\n  {result['path']}\n"
               f"use it with:  [dataset]\n              imported = \"{name}\"")
    bounds = spec.get("action_bounds")
    if bounds:
        typer.echo(f"  action bounds checked on every policy: [{bounds[0]:g}, {bounds[1]:g}] "
                   f"(from {result.get('action_bounds_from') or 'the source'})")
    marked = result.get("demonstrations")
    typer.echo("  demonstrations (the action-MSE baseline's reference): "
               + (f"{len(marked)} episodes" if marked else "none marked, so every episode (--demonstrations 0-5,9)"))
    for camera, frames in sorted((result.get("frames") or {}).items()):
        if frames.get("lossy"):
            typer.secho(f"  note: camera {camera}: frames are lossy ({frames['encoding']}): they differ from what "
                        "the camera saw", fg=typer.colors.YELLOW)
    for feature, reason in sorted((result.get("skipped_features") or {}).items()):
        typer.secho(f"  note: feature {feature} is {reason}", fg=typer.colors.YELLOW)
    for temp in result.get("removed_temp") or []:
        typer.echo(f"  removed {temp} (left by an import that was killed)")
    replaced = result.get("replaced")
    if replaced:
        runs = replaced.get("runs") or []
        used = ", ".join(f"{r['run_id']} ({r['setting']})" for r in runs) or "no completed run"
        typer.secho(f"replaced: {name!r} pointed at {replaced.get('key')} ({replaced.get('kind')} "
                    f"{replaced.get('source')}); runs on the old data: {used}. Those runs are marked superseded: "
                    "`pi2vec rank`, `next` and `measure` no longer use their Ψ; the next `pi2vec run` or `add` "
                    "ranks on the new data.", fg=typer.colors.YELLOW)


def print_report(report_dir: str) -> None:
    """A run's Markdown report and the folder of its files."""
    path = Path(report_dir) / "report.md"
    typer.echo(path.read_text() if path.is_file() else f"{path} is missing")
    typer.echo(f"files: {report_dir}")


def print_store_counts(store: Path, policy_counts: tuple[int, int, int], psi_rows: int,
                       completed_runs: tuple[int, datetime.datetime | None], registered_checkpoints: int) -> None:
    """The first lines of `pi2vec status`: policies (measured, unmeasured, failed), Ψ rows, runs, checkpoints."""
    policies, failed, measured = policy_counts
    runs, last = completed_runs
    typer.echo(f"store {store}\n  policies: {policies} ({measured} measured, {policies - measured - failed} unmeasured, "
               f"{failed} failed)\n  Ψ rows: {psi_rows}\n  completed runs: {runs} (last {last})\n"
               f"  registered checkpoints: {registered_checkpoints}")


def print_imported_datasets(entries: list[dict]) -> None:
    """Each imported dataset: its size, cameras, demonstrations mark, lossy frames and the features left out."""
    for entry in entries:
        typer.echo(f"  imported dataset {entry['name']!r}: {entry['kind']}, {entry['episodes']} episodes, "
                   f"{entry['rows']} rows, cameras {sorted(entry['spec']['cameras']) or 'none'} ({entry['source']})")
        marked = entry.get("demonstrations")
        typer.echo(f"    demonstrations (action MSE): {len(marked)} episodes marked" if marked else
                   "    demonstrations (action MSE): none marked, every episode counts")
        lossy = {camera: f["encoding"] for camera, f in entry.get("frames", {}).items() if f.get("lossy")}
        if lossy:
            typer.echo("    lossy frames: " + "; ".join(f"{camera}: {how}" for camera, how in sorted(lossy.items())))
        for feature, reason in sorted(entry.get("skipped_features", {}).items()):
            typer.echo(f"    left out: {feature}: {reason}")


def print_failures(failed_policies: list[tuple[str, str]], failed_files: list[tuple[str, str]]) -> None:
    """Failed policies, then failed checkpoint files whose error no failed policy already shows."""
    shown = set()
    for name, error in failed_policies:
        typer.echo(f"  failed: {name}: {error}")
        shown.add(error)
    for path, error in failed_files:
        if error not in shown:  # a file's own fault (its sidecar) while its bytes rank as another file
            typer.echo(f"  failed file: {path}: {error}")


def print_removal(store: Path, policy_id: str, rows: list[dict], deleted: dict[str, int], paths: list[str]) -> None:
    """What `pi2vec remove` deleted and kept, and what would register the policy again."""
    settings = ", ".join(sorted(r["task"] for r in rows))
    typer.echo(f"removed policy {rows[0]['name']} ({policy_id[:12]}) from {store}, settings: {settings}\n"
               f"  deleted: {deleted['policies']} policy row(s), {deleted['episodes']} episode return(s), "
               f"{deleted['declared_returns']} declared-returns row(s), {deleted['psi']} Ψ row(s), "
               f"{deleted['baselines']} baseline row(s), {deleted['checkpoints']} registered checkpoint(s)"
               + "".join(f"\n    {p}" for p in paths) +
               "\n  kept: the checkpoint file, its cached actions and ψ (adding it again reuses them), "
               "past runs' predictions, recommendations and reports")
    if any(r["kind"] != "checkpoint" for r in rows):
        typer.secho("note: it is a member of the built-in zoo: the next run with that zoo registers it again "
                    "(turn the zoo off with [zoo] enabled = false)", fg=typer.colors.YELLOW)
    else:
        typer.echo("  a config that lists it under checkpoints = [...] registers it again: take it out there too")
