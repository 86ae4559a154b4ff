"""Held-out coverage of the GP's intervals, with and without the leave-one-out variance calibration,
and the GP mean's fallback to the ridge.

    .venv/bin/python bench/interval_calibration.py [--stores pi2vec-store bench-store/qs-button-press]
                                                   [--draws 10] [--repeats 5] [--level 0.9]

Data:
  - AOPS cartpole_swingup (data/aops_cartpole.npz, 76 policies, Actions): each draw measures every
    policy by 1 episode (the noise unknown, as with a returns.csv of means) or by 5 (the pooled
    episode variance known), episodes drawn from its 5,000 recorded returns;
  - each store's latest run (a `pi2vec run` store): its measured policies, their recorded
    episodes, and the representation the ranking chose.
Per data set: coverage of the 90% intervals on 3-fold held-out policies (``calibration``), the
mean interval width over the value range, the held-out Spearman ρ of the GP mean, and how many
draws' GPs on all measured policies would not rank (``gp_mean_ranks``: the ridge ranks instead).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pi2vec_core.aggregate import actions_representation  # noqa: E402
from pi2vec_core.study import gp_mean_ranks, ranking_representation  # noqa: E402
from pi2vec_core.uncertainty import Evidence, GPConfig, calibration, pooled_episode_variance, posterior  # noqa: E402


def aops_sets(draws: int) -> list[tuple[str, np.ndarray, list[Evidence]]]:
    data = np.load(REPO / "data" / "aops_cartpole.npz")
    features = actions_representation(data["actions"]).astype(float)
    samples = data["return_samples"].astype(float)
    sets = []
    for episodes in (1, 5):
        evidences = []
        for draw in range(draws):
            rng = np.random.default_rng(draw)
            picked = [rng.choice(row, episodes, replace=False) for row in samples]
            variance = pooled_episode_variance(picked) if episodes > 1 else None
            evidences.append(Evidence(np.full(len(samples), episodes), np.array([p.mean() for p in picked]), variance))
        sets.append((f"AOPS cartpole, {episodes} episode{'s' * (episodes > 1)} per policy", features, evidences))
    return sets


def store_set(store: Path) -> tuple[str, np.ndarray, list[Evidence]]:
    from storage.catalog import Catalog
    from tasks.ranking import load_state

    catalog = Catalog.open_existing(store)
    state = load_state(catalog, catalog.latest_run())
    snapshot = state.snapshot
    measured = snapshot.measured
    name = ranking_representation(snapshot.values, snapshot.rows(measured), snapshot.candidates, state.study)
    evidence = snapshot.evidence()
    label = f"{store.name} ({state.task}, {int(measured.sum())} policies, {int(np.median(evidence.counts))} episodes each), {name}"
    return label, snapshot.representations[name][measured], [evidence]


def summarise(features: np.ndarray, evidences: list[Evidence], calibrate: bool, repeats: int, level: float) -> dict:
    coverage, width, rho, flat = [], [], [], []
    for k, evidence in enumerate(evidences):
        result = calibration(features, evidence, 3, repeats, k, GPConfig(level=level, restarts=0, seed=k,
                                                                          calibrate=calibrate))
        spread = np.ptp(evidence.means)
        coverage.append(result.coverage)
        width.append(result.mean_width / spread)
        rho.append(result.cv.summary["spearman"].mean)
        measured = evidence.measured
        post = posterior(features, evidence, None, GPConfig(restarts=0, calibrate=calibrate))
        flat.append(not gp_mean_ranks(post, features[measured], evidence.means[measured], 1.0))
    return {"coverage": np.mean(coverage), "width": np.mean(width), "rho": np.mean(rho), "flat": np.mean(flat)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stores", nargs="*", type=Path, default=[Path("pi2vec-store"), Path("bench-store/qs-button-press")])
    parser.add_argument("--draws", type=int, default=10, help="AOPS: independent draws of the measured episodes")
    parser.add_argument("--repeats", type=int, default=5, help="repeats of the 3-fold split per draw")
    parser.add_argument("--level", type=float, default=0.9)
    args = parser.parse_args()
    sets = aops_sets(args.draws) + [store_set(s) for s in args.stores if (s / "pi2vec.duckdb").exists()]
    print(f"| data | {args.level:.0%} coverage, fitted | calibrated | width / range, fitted | calibrated | "
          "held-out ρ of the GP mean | the ridge ranks instead (all measured) |")
    print("|---|---|---|---|---|---|---|")
    for name, features, evidences in sets:
        plain = summarise(features, evidences, False, args.repeats, args.level)
        tuned = summarise(features, evidences, True, args.repeats, args.level)
        print(f"| {name} | {plain['coverage']:.3f} | {tuned['coverage']:.3f} | {plain['width']:.2f} | "
              f"{tuned['width']:.2f} | {plain['rho']:.3f} | {plain['flat']:.0%} |", flush=True)


if __name__ == "__main__":
    main()
