"""Run reports under ``reports/<run>/``: Markdown, HTML, a scatter per setting, a bar chart."""

from __future__ import annotations

import html
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt  # noqa: E402

from pi2vec_core.evaluation import METRICS  # noqa: E402
from pi2vec_core.reporting import HEADERS as METRIC_HEADERS  # noqa: E402
from pi2vec_core.ranking import INTERVAL_SOURCES  # noqa: E402
from pi2vec_core.study import ESTIMATE_ORDERS, WEIGHTED_ACTION_MSE, is_anchored  # noqa: E402
from storage.files import atomic_file  # noqa: E402

HEADERS = tuple((metric, METRIC_HEADERS[metric]) for metric in METRICS)


def cell(summary: dict) -> str:
    if summary["folds"] == 0:
        return "n/a"
    if summary["folds"] == 1:
        return f"{summary['mean']:.3f}"
    return f"{summary['mean']:.3f} ± {(summary['high'] - summary['low']) / 2:.3f}"


def results_table(evaluation: dict) -> list[list[str]]:
    return [[row["representation"], *(cell(row[key]) if key in row else "n/a" for key, _ in HEADERS)]
            for row in evaluation["rows"]]


def interval_cell(entry: dict) -> str:
    if entry.get("gp_mean") is None:
        return ""
    source = INTERVAL_SOURCES.get(entry.get("predictor"), "")  # the column holds that interval then
    return f"{source + ' ' if source else ''}{entry['gp_mean']:.1f} [{entry['gp_low']:.1f}, {entry['gp_high']:.1f}]"


def neighbours_cell(entry: dict) -> str:
    return ", ".join(f"{n['name']} ({n['measured_return']:.1f})" for n in entry.get("neighbours") or [])


def frames_lines(evaluation: dict) -> list[str]:
    """A note when the dataset's frames are lossy (JPEG, a video codec): φ saw decoded frames, not the camera's."""
    lossy = evaluation.get("lossy_frames") or {}
    if not lossy:
        return []
    return ["", "Frames are lossy: " + "; ".join(f"{camera}: {how}" for camera, how in sorted(lossy.items()))
            + " (the image encoders saw the decoded frames)."]


def demonstrations_line(evaluation: dict) -> str | None:
    """On which episodes the action-MSE rows compared each policy's actions with the logged ones."""
    mark = evaluation.get("demonstrations")
    if not mark or not mark.get("scored"):
        return None
    weighted = (" The time-weighted row weighs each step by how fast the logged actions change there (the "
                "mean change to its neighbours in the episode)." if WEIGHTED_ACTION_MSE in evaluation_rows(evaluation) else "")
    if mark["episodes"] is None:
        return ("Action MSE: against the logged actions of every episode (none marked as demonstrations; mark them "
                "with `pi2vec import ... --demonstrations`, an `is_demonstration` column, or evaluation.demonstrations)."
                + weighted)
    return (f"Action MSE: against the logged actions of {mark['episodes']} demonstration episodes ({mark['source']})."
            + weighted)


def evaluation_rows(evaluation: dict) -> set[str]:
    return {row["representation"] for row in evaluation.get("rows", [])}


def answer_line(evaluation: dict) -> str | None:
    """How the ranking was made: the answer rule, the representation it chose, the predictor."""
    answer = evaluation.get("answer")
    if not answer:
        return None
    averaged = answer.get("averaged_with")
    return (f"Ranking ({answer['row']}): {evaluation['ranked_with']}, chosen by inner cross-validation among "
            f"{', '.join(answer['pool'])}; predicted by "
            f"{predictor_phrase(answer['predictor'], evaluation['ranking'], evaluation['ranked_with'])}."
            + (f" The order is a mean of each policy's rank under that prediction and under the {averaged} "
               f"({weight_phrase(answer.get('error_rank_weight', 0.5))}; lower error ranks higher); the predicted "
               "returns are its predicted values put in that order, the interval column each policy's own."
               if averaged else ""))


def weight_phrase(weight: float) -> str:
    """How the answer's rank and the error's are weighed (``StudyConfig.error_rank_weight``)."""
    return "half each" if weight == 0.5 else f"the error's rank weighing {weight:.2g}"


def predictor_phrase(configured: str, ranking: list[dict], ranked_with: str = "") -> str:
    """What predicted the ranking: the configured predictor, the ridge the GP fell back to, or the order
    of the fixed estimate ``ranked_with`` (with nothing left to rank too)."""
    used = ranking[0].get("predictor", configured) if ranking else configured
    if ranked_with in ESTIMATE_ORDERS:
        used = "estimate"
    elif is_anchored(ranked_with):
        used = "anchored"
    if used == "gp":
        return "the GP's posterior mean"
    if used == "estimate":
        return ("the estimate's own order (a line with a non-negative slope puts it in returns; the intervals are "
                "that line's)")
    if used == "anchored":
        return ("the mean of its ridge's prediction and the action error's order (a line with a non-negative slope "
                "puts it in returns); the intervals are the averaged fit's leave-one-out (jackknife) ones")
    if configured == "gp":
        return ("ridge regression: the GP mean was not used, as on the measured policies it predicted no better "
                "than the ridge left-one-out, or its noise term explains most of their variance "
                f"({ranking[0]['gp_noise_fraction']:.0%} here)")
    return "ridge regression"


def markdown(run_id: str, evaluation: dict) -> str:
    lines = [f"# pi2vec run {run_id}", "", f"Setting: **{evaluation['setting']}**, "
             f"{len(evaluation['values'])} measured policies; mean ± 95% interval over cross-validation folds.", "",
             "| representation | " + " | ".join(h for _, h in HEADERS) + " |", "|---|" + "---|" * len(HEADERS)]
    lines += ["| " + " | ".join(row) + " |" for row in results_table(evaluation)]
    lines += frames_lines(evaluation)
    calibrated = evaluation.get("calibration")
    if calibrated:
        lines += ["", f"{calibrated.get('method', 'GP')} intervals on {calibrated['representation']}: "
                      f"{calibrated['level']:.0%} intervals cover "
                      f"{calibrated['coverage']:.0%} of {calibrated['predictions']} held-out measured returns "
                      f"(mean width {calibrated['mean_width']:.1f})."]
    for line in (demonstrations_line(evaluation), answer_line(evaluation)):
        if line:
            lines += ["", line]
    lines += ["", "![predicted vs true](scatter.png)", "", OWN_SCALE_NOTE, "", "![metrics](metrics.png)", "", "## Predicted ranking of unmeasured checkpoints", ""]
    if evaluation["ranking"]:
        lines += ["| rank | checkpoint | predicted return | GP mean [interval] | nearest measured | note | representation |",
                  "|---|---|---|---|---|---|---|"]
        lines += [f"| {i} | {r['name']} | {r['predicted_return']:.1f} | {interval_cell(r)} | {neighbours_cell(r)} | "
                  f"{r.get('warning') or ''} | {r['representation']} |" for i, r in enumerate(evaluation["ranking"], 1)]
    else:
        lines.append("No unmeasured checkpoints: add some with `pi2vec add CHECKPOINT`.")
    if evaluation.get("recommendation"):
        lines += ["", "## Evaluate next", "", "| # | policy | episodes to run | episodes so far | GP mean | GP std |",
                  "|---|---|---|---|---|---|"]
        lines += [f"| {r['position']} | {r['name']} | {r['episodes']} | {r['measured_episodes']} | {r['gp_mean']:.1f} | "
                  f"{r['gp_std']:.1f} |" for r in evaluation["recommendation"]]
    failures = evaluation.get("failures") or {}
    if failures:
        lines += ["", "## Failed", "", "| policy or encoder | error |", "|---|---|"]
        lines += [f"| {name} | {error.replace('|', '/')} |" for name, error in sorted(failures.items())]
    return "\n".join(lines) + "\n"


def html_page(run_id: str, evaluation: dict) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in ("representation", *(h for _, h in HEADERS)))
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>" for row in results_table(evaluation))
    ranking = "".join(
        f"<tr><td>{i}</td><td>{html.escape(r['name'])}</td><td>{r['predicted_return']:.1f}</td>"
        f"<td>{html.escape(interval_cell(r))}</td><td>{html.escape(neighbours_cell(r))}</td>"
        f"<td>{html.escape(r.get('warning') or '')}</td>"
        f"<td>{html.escape(r['representation'])}</td></tr>" for i, r in enumerate(evaluation["ranking"], 1)
    ) or "<tr><td colspan=7>no unmeasured checkpoints</td></tr>"
    failures = evaluation.get("failures") or {}
    failed = ("<h2>Failed</h2><table><tr><th>policy or encoder</th><th>error</th></tr>" + "".join(
        f"<tr><td>{html.escape(n)}</td><td>{html.escape(e)}</td></tr>" for n, e in sorted(failures.items()))
        + "</table>") if failures else ""
    return (
        f"<!doctype html><html><head><meta charset='utf-8'><title>pi2vec run {html.escape(run_id)}</title>"
        "<style>body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}"
        "td,th{border:1px solid #ccc;padding:4px 8px}</style></head><body>"
        f"<h1>pi2vec run {html.escape(run_id)}</h1><p>Setting: {html.escape(evaluation['setting'])}</p>"
        f"<table><tr>{head}</tr>{body}</table><img src='scatter.png'><p>{OWN_SCALE_NOTE}</p><img src='metrics.png'>"
        f"<h2>Predicted ranking of unmeasured checkpoints</h2><table><tr><th>rank</th><th>checkpoint</th>"
        f"<th>predicted return</th><th>GP mean [interval]</th><th>nearest measured</th><th>note</th>"
        f"<th>representation</th></tr>{ranking}</table>{failed}</body></html>"
    )


def _save(figure, path: Path, tight: bool = True) -> None:
    with atomic_file(path) as handle:
        figure.savefig(handle, format="png", dpi=90, bbox_inches="tight" if tight else None)
    plt.close(figure)


OWN_SCALE_NOTE = ("FQE and fully-offline panels plot each estimate on its own scale (a discounted value, not a "
                  "return, so it cannot sit on the diagonal): read their ranking, not their level.")


def scatter_figure(evaluation: dict, path: Path) -> None:
    """Held-out prediction against the measured return, one panel per representation. OPE estimates
    (FQE, fully offline) keep their own y scale, marked as such: on the returns' scale they sit flat."""
    rows = [r for r in evaluation["rows"] if r["oof"]]
    columns = min(4, len(rows))
    lines = (len(rows) + columns - 1) // columns
    # Fixed margins in inches, not a layout engine: constrained layout measured every label's extent
    # and took most of the page's time (3.5 vs 1.5 CPU-s for 20 panels: bench/report_speed.py).
    width, height = 3.4 * columns, 3.3 * lines + 0.4
    figure, axes = plt.subplots(lines, columns, figsize=(width, height), squeeze=False)
    figure.subplots_adjust(left=0.75 / width, right=1 - 0.15 / width, bottom=0.5 / height, top=1 - 0.75 / height,
                           wspace=0.4, hspace=0.45)
    values = evaluation["values"]
    low, high = min(values), max(values)
    for axis, row in zip(axes.flat, rows):
        axis.scatter(values, row["oof"], s=14)
        own_scale = row.get("scale") == "estimate"
        if not own_scale:
            axis.plot([low, high], [low, high], color="grey", linewidth=0.8)
        axis.set_title(row["representation"] + (" (own scale)" if own_scale else ""), fontsize=9)
        axis.set_xlabel("true return", fontsize=8)
        axis.set_ylabel("estimate (own scale)" if own_scale else "predicted (held out)", fontsize=8)
        axis.tick_params(labelsize=7)
    for axis in list(axes.flat)[len(rows):]:
        axis.axis("off")
    figure.suptitle(f"{evaluation['setting']}: predicted vs true", fontsize=10)
    _save(figure, path, tight=False)


def metrics_figure(evaluation: dict, path: Path) -> None:
    rows = evaluation["rows"]
    figure, axes = plt.subplots(1, len(HEADERS), figsize=(4 * len(HEADERS), 0.35 * len(rows) + 1.5))
    names = [r["representation"] for r in rows]
    for axis, (key, title) in zip(axes, HEADERS):
        means = [r[key]["mean"] if key in r else float("nan") for r in rows]  # a run before a metric existed
        errors = [0 if key not in r or r[key]["folds"] < 2 else (r[key]["high"] - r[key]["low"]) / 2 for r in rows]
        axis.barh(names, means, xerr=errors, color="#4c72b0")
        axis.set_title(title, fontsize=10)
        axis.invert_yaxis()
        if key != "nmae":
            axis.set_yticklabels([])
    _save(figure, path)


def write_report(reports_root: str | Path, run_id: str, evaluation: dict) -> Path:
    directory = Path(reports_root) / run_id
    directory.mkdir(parents=True, exist_ok=True)
    scatter_figure(evaluation, directory / "scatter.png")
    metrics_figure(evaluation, directory / "metrics.png")
    with atomic_file(directory / "report.md", "w") as handle:
        handle.write(markdown(run_id, evaluation))
    with atomic_file(directory / "report.html", "w") as handle:
        handle.write(html_page(run_id, evaluation))
    return directory
