"""Simulated active policy selection: simple regret against robot evaluations, and interval calibration.

    .venv/bin/python bench/active_selection.py [--sets aops metaworld] [--seeds 50] [--budget 50]
                                               [--store bench-store/study] [--episodes 10] [--out DIR]
                                               [--beta B]   (a fixed UCB width instead of GP-UCB's schedule)

Each "robot evaluation" draws one episode return of the chosen policy (with replacement from
its recorded episodes); after each, the model is refitted and its pick is the highest
posterior mean (random order: the best sample mean). Simple regret = (best value − value of
the pick) / value range, averaged over seeds. Methods: uniform random order, independent arms
(UCB without a kernel), GP-UCB with the Actions kernel (AOPS) and with each Ψ kernel, each
model-based one with and without the FQE prior mean.

Data: the AOPS cartpole arrays (data/aops_cartpole.npz: 76 policies, 5,000 returns each, FQE;
actions only, so no Ψ rows) and the Metaworld zoos of a store made by bench/metaworld_study.py
(Ψ, Actions and FQE from its catalog; episode returns from fresh seeded rollouts of each zoo
policy, cached in <store>/active-selection/). Also reports the held-out coverage of the GP's
90% intervals on every data set and representation.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pi2vec_core.active_selection import SelectionMethod, simulate_selection  # noqa: E402
from pi2vec_core.aggregate import actions_representation  # noqa: E402
from pi2vec_core.uncertainty import Evidence, GPConfig, calibration, pooled_episode_variance  # noqa: E402

BUDGETS = (1, 5, 10, 25, 50)
TASKS = ("assembly-v3", "button-press-v3", "bin-picking-v3", "drawer-open-v3")


def aops_setting(path: Path) -> dict:
    data = np.load(path)
    return {"name": "AOPS cartpole_swingup", "samples": list(data["return_samples"].astype(float)),
            "kernels": {"Actions": actions_representation(data["actions"]).astype(float)},
            "ope": data["fqe"].astype(float)}


def zoo_setting(store: Path, task: str, episodes: int) -> dict | None:
    """A Metaworld zoo of the study's store: Ψ per encoder, Actions, FQE, and episode returns."""
    from storage.catalog import Catalog
    from pi2vec_core.study import PsiLabel

    catalog = Catalog.open_existing(store)
    zoo = catalog.query("select policy_id, name, reference from policies where task = ? and kind != 'checkpoint' "
                        "and status = 'ok' and measured_return is not null order by name", [task])
    if len(zoo) < 3:
        return None
    ids = [row[0] for row in zoo]
    (key,), = catalog.query(f"select dataset_key from psi where policy_id in ({','.join('?' * len(ids))}) "
                            "group by dataset_key order by count(*) desc, dataset_key limit 1", ids)
    psi, baselines = catalog.psi_vectors(key, ids), catalog.baseline_vectors(key, ids)
    kernels = {"Actions": np.array([baselines["actions"][i] for i in ids])}
    for (encoder, variant), vectors in sorted(psi.items()):
        if all(i in vectors for i in ids):
            kernels[PsiLabel(encoder, variant).row] = np.array([vectors[i] for i in ids])
    return {"name": task, "samples": episode_returns(store, task, zoo, episodes), "kernels": kernels,
            "ope": np.array([baselines["fqe"][i][0] for i in ids]) if "fqe" in baselines else None,
            "names": [row[1] for row in zoo]}


def episode_returns(store: Path, task: str, zoo: list[tuple], episodes: int) -> list[np.ndarray]:
    """Seeded rollouts (seeds apart from the ground truth's) of every zoo policy, cached per task."""
    from pi2vec_domains.metaworld.collection import rollout
    from pi2vec_domains.registry import load_policy

    cache = store / "active-selection" / f"{task}-{episodes}-episodes.json"
    known = json.loads(cache.read_text()) if cache.is_file() else {}
    for k, (policy_id, name, reference) in enumerate(zoo):
        if policy_id not in known:
            started = time.perf_counter()
            known[policy_id] = list(rollout(load_policy(reference), task, episodes, seed=1000).returns)
            print(f"  {task}: rolled out {name} ({k + 1}/{len(zoo)}, {time.perf_counter() - started:.0f} s)", flush=True)
            cache.parent.mkdir(parents=True, exist_ok=True)
            cache.write_text(json.dumps(known))
    return [np.array(known[policy_id]) for policy_id, _, _ in zoo]


def methods(setting: dict, beta: float | None = None) -> dict[str, tuple[SelectionMethod, str | None]]:
    """label -> (method, kernel representation name); ``beta`` None = GP-UCB's schedule."""
    out = {"random order": (SelectionMethod("random"), None),
           "independent arms": (SelectionMethod("independent", beta=beta), None)}
    with_prior = setting["ope"] is not None
    if with_prior:
        out["independent arms + FQE prior"] = (SelectionMethod("independent", ope_prior=True, beta=beta), None)
    for kernel in setting["kernels"]:
        out[f"GP, {kernel} kernel"] = (SelectionMethod("gp", beta=beta), kernel)
        if with_prior:
            out[f"GP, {kernel} kernel + FQE prior"] = (SelectionMethod("gp", ope_prior=True, beta=beta), kernel)
    return out


def run_setting(setting: dict, seeds: int, budget: int, beta: float | None = None) -> dict[str, np.ndarray]:
    curves = {}
    for label, (method, kernel) in methods(setting, beta).items():
        started = time.perf_counter()
        features = setting["kernels"][kernel] if kernel else None
        curves[label] = np.array([simulate_selection(setting["samples"], method, budget, seed, features,
                                                     setting["ope"]) for seed in range(seeds)])
        print(f"  {setting['name']}: {label}: regret@{budget} {curves[label][:, -1].mean():.3f} "
              f"({time.perf_counter() - started:.0f} s)", flush=True)
    return curves


def evaluations_to_best(curve: np.ndarray) -> float:
    """Mean over seeds of the first evaluation after which the pick is the best policy (budget + 1 if never)."""
    hits = curve <= 1e-12
    first = np.where(hits.any(axis=1), hits.argmax(axis=1) + 1, curve.shape[1] + 1)
    return float(first.mean())


def regret_table(name: str, curves: dict[str, np.ndarray], budget: int) -> str:
    budgets = [b for b in BUDGETS if b <= budget]
    lines = [f"**{name}** (simple regret, mean ± 1.96 s.e. over {len(next(iter(curves.values())))} seeds)", "",
             "| method | " + " | ".join(f"after {b}" for b in budgets) + " | evaluations to the best |",
             "|---|" + "---|" * (len(budgets) + 1)]
    for label, curve in curves.items():
        cells = []
        for b in budgets:
            values = curve[:, b - 1]
            cells.append(f"{values.mean():.3f} ± {1.96 * values.std(ddof=1) / np.sqrt(len(values)):.3f}")
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {evaluations_to_best(curve):.1f} |")
    return "\n".join(lines)


def calibration_table(settings: list[dict], repeats: int) -> str:
    """Coverage of 90% intervals on held-out policies (3-fold CV), measured = mean of all episodes."""
    lines = ["| data | representation | policies | 90% coverage | mean width / value range |", "|---|---|---|---|---|"]
    for setting in settings:
        samples = setting["samples"]
        means = np.array([s.mean() for s in samples])
        evidence = Evidence(np.array([len(s) for s in samples]), means, pooled_episode_variance(samples))
        for kernel, features in setting["kernels"].items():
            checked = calibration(features, evidence, 3, repeats, 0, GPConfig())
            lines.append(f"| {setting['name']} | {kernel} | {len(samples)} | {checked.coverage:.2f} | "
                         f"{checked.mean_width / np.ptp(means):.2f} |")
    return "\n".join(lines)


def plot(all_curves: dict[str, dict[str, np.ndarray]], path: Path) -> None:
    """Mean simple regret per method; one colour per kernel, dashed = with the FQE prior."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(all_curves)
    kernels = list(dict.fromkeys(label.replace(" + FQE prior", "") for c in all_curves.values() for label in c))
    colours = dict(zip(kernels, plt.get_cmap("tab10").colors))
    figure, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.4), squeeze=False)
    for axis, name in zip(axes[0], names):
        for label, curve in all_curves[name].items():
            mean = curve.mean(axis=0) if curve.ndim == 2 else curve
            axis.plot(np.arange(1, len(mean) + 1), mean, "--" if "FQE" in label else "-", linewidth=1.2,
                      color=colours[label.replace(" + FQE prior", "")], label=label)
        axis.set_title(name, fontsize=9, pad=6)
        axis.set_xlabel("robot evaluations (episodes)", fontsize=8)
        axis.set_ylabel("simple regret", fontsize=8)
        axis.set_xscale("log")
        axis.tick_params(labelsize=7)
    handles = {}
    for axis in axes[0]:
        for handle, label in zip(*axis.get_legend_handles_labels()):
            handles.setdefault(label, handle)
    figure.tight_layout()
    figure.legend(handles.values(), handles.keys(), loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=4,
                  fontsize=7, frameon=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=90, bbox_inches="tight")
    plt.close(figure)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=50)
    parser.add_argument("--budget", type=int, default=50)
    parser.add_argument("--sets", nargs="+", choices=("aops", "metaworld"), default=["aops", "metaworld"])
    parser.add_argument("--aops", type=Path, default=REPO / "data" / "aops_cartpole.npz")
    parser.add_argument("--store", type=Path, default=Path("bench-store/study"),
                        help="a store made by bench/metaworld_study.py (skipped if absent)")
    parser.add_argument("--tasks", nargs="+", default=list(TASKS))
    parser.add_argument("--episodes", type=int, default=10, help="fresh rollouts per zoo policy")
    parser.add_argument("--out", type=Path, default=Path("docs/active-selection"), help="where the plot and JSON go")
    parser.add_argument("--beta", type=float, default=None, help="fixed UCB width (default: GP-UCB's schedule)")
    parser.add_argument("--replot", action="store_true", help="only redraw the plot from the saved mean curves")
    args = parser.parse_args()
    stem = "-".join(args.sets) + ("" if args.beta is None else f"-beta{args.beta:g}")
    if args.replot:
        saved = json.loads((args.out / f"curves-{stem}.json").read_text())
        plot({n: {label: np.array(c) for label, c in curves.items()} for n, curves in saved.items()},
             args.out / f"regret-{stem}.png")
        return

    started = time.perf_counter()
    settings = [aops_setting(args.aops)] if "aops" in args.sets else []
    if "metaworld" not in args.sets:
        pass
    elif (args.store / "pi2vec.duckdb").is_file():
        for task in args.tasks:
            zoo = zoo_setting(args.store, task, args.episodes)
            if zoo is not None:
                settings.append(zoo)
    else:
        print(f"{args.store} holds no catalog: Metaworld zoos skipped (run bench/metaworld_study.py first)")
    all_curves = {s["name"]: run_setting(s, args.seeds, args.budget, args.beta) for s in settings}
    for setting in settings:
        print("\n" + regret_table(setting["name"], all_curves[setting["name"]], args.budget))
    print("\nGP interval calibration (3-fold CV × 5 repeats, Matérn-5/2 on standardised representations):\n")
    print(calibration_table(settings, repeats=5))
    plot(all_curves, args.out / f"regret-{stem}.png")
    (args.out / f"curves-{stem}.json").write_text(json.dumps(
        {name: {label: c.mean(axis=0).round(4).tolist() for label, c in curves.items()}
         for name, curves in all_curves.items()}, indent=1))
    print(f"\nplot: {args.out / f'regret-{stem}.png'}; {time.perf_counter() - started:.0f} s in all")


if __name__ == "__main__":
    main()
