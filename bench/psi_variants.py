"""ψ variants: ranking quality per CPU-second, on a store a `pi2vec run` left.

    .venv/bin/python bench/psi_variants.py [--store pi2vec-store] [--setting assembly-v3]
                                           [--variants NAME ...]

Reads, from the store's catalog and files, the setting's measured policies, the dataset, each
policy's actions and every encoder's reduced φ (the files the run's train-psi tasks read). Then,
for each ψ variant, trains ψ for every (policy, encoder, cumulant variant) alone (K = 1, as the
pipeline does), aggregates Ψ over the run's D_can (canonical seed 0) and cross-validates each Ψ
as the pipeline's Ψ rows are (ridge α = 1, 3 folds × 10 repeats, seed 0). Printed per variant:
CPU seconds per trained ψ (process time: both cores count), and ρ / regret@1 / NMAE, mean over
the Ψ rows and for the best Ψ row. The same data for every variant, measured side by side.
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

from pi2vec_core.aggregate import sample_canonical_states  # noqa: E402
from pi2vec_core.evaluation import cross_validate  # noqa: E402
from pi2vec_core.representation import policy_psi  # noqa: E402
from pi2vec_core.successor import SFConfig  # noqa: E402

# The quickstart's [successor] until 2026-12-25 (bench/configs/quickstart-mlp.toml), one thread as in the
# pipeline: on a store that config made, its rows reproduce the run's Ψ rows.
MLP = dict(hidden_sizes=(128, 128), max_steps=1500, eval_every=250, early_stopping_patience=2)
VARIANTS = {
    "MLP, the quickstart's (≤ 1,500 steps)": [SFConfig.fast(**MLP)],
    "MLP, doubled budget (≤ 3,000 steps)": [SFConfig.fast(**{**MLP, "max_steps": 3000, "early_stopping_patience": 4})],
    "LSTD, 256 features": [SFConfig.lstd(lstd_features=256, lstd_ridge=1e-3)],
    "LSTD, 512 features": [SFConfig.lstd(lstd_ridge=1e-3)],
    "LSTD, 1,024 features": [SFConfig.lstd(lstd_features=1024, lstd_ridge=1e-3)],
    "LSTD, 512 features, ridge 1e-2": [SFConfig.lstd(lstd_ridge=1e-2)],
    "LSTD, 512 features, 5 seeds averaged": [SFConfig.lstd(seed=s, lstd_ridge=1e-3) for s in range(5)],
    # second round (docs/RESULTS.md): added after the first round's decide figures, before any report figure
    "LSTD, 512 features, ridge 1e-1": [SFConfig.lstd(lstd_ridge=1e-1)],
    "LSTD, 512 features, ridge 1 (the lstd preset until 2026-12-25)": [SFConfig.lstd(lstd_ridge=1.0)],
}


def store_data(store: Path, setting: str) -> dict:
    """Measured policies, dataset steps, actions and φ per encoder of the setting's latest run."""
    from storage.arrays import read_matrix
    from storage.catalog import Catalog
    from storage.datasets import read_steps

    catalog = Catalog.open_existing(store)
    run_id = catalog.latest_run(setting)
    (inputs,), = catalog.query("select ranking_inputs from runs where run_id = ?", [run_id])
    inputs = json.loads(inputs)
    dataset_key = inputs["catalog_key"].rsplit("-", 1)[0]
    by_id = {p["policy_id"]: p for p in catalog.policies(inputs["policy_ids"])}
    measured = [by_id[i] for i in inputs["policy_ids"]
                if i in by_id and by_id[i]["status"] == "ok" and by_id[i]["measured_return"] is not None]
    dataset = store / "datasets" / dataset_key
    phi = {}
    for directory in sorted((store / "features" / dataset_key).iterdir()):
        reduced = sorted(directory.glob("phi-*.parquet"))
        if reduced:
            phi[directory.name.split("-")[0]] = read_matrix(reduced[0], "phi")
    return {"steps": read_steps(dataset), "phi": phi, "values": np.array([p["measured_return"] for p in measured]),
            "actions": [read_matrix(store / "actions" / p["policy_id"] / f"{dataset_key}.parquet", "action")
                        for p in measured]}


def evaluate_variant(configs: list[SFConfig], data: dict, canonical: np.ndarray) -> tuple[float, dict]:
    """(CPU s per trained ψ, representation -> CV summary) for one variant (configs averaged: seeds)."""
    steps, rows, cpu, trained = data["steps"], {}, 0.0, 0
    for encoder, phi in data["phi"].items():
        for cumulant in ("phi", "delta"):
            psi = []
            for actions in data["actions"]:
                vectors = []
                for config in configs:
                    started = time.process_time()
                    vectors.append(policy_psi(phi, steps["action"], steps["is_last"], actions, cumulant, config,
                                              canonical, steps.get("is_terminal"), steps.get("final_step"))[1])
                    cpu += time.process_time() - started
                    trained += 1
                psi.append(np.mean(vectors, axis=0))
            result = cross_validate(np.array(psi, dtype=np.float64), data["values"], 3, 10, 0)
            rows[f"{'Δ' if cumulant == 'delta' else ''}{encoder}"] = {m: result.summary[m].mean for m in
                                                                      ("spearman", "regret_at_1", "nmae")}
    return cpu / trained * len(configs), rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--store", type=Path, default=REPO / "pi2vec-store")
    parser.add_argument("--setting", default="assembly-v3")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    args = parser.parse_args()
    data = store_data(args.store, args.setting)
    canonical = sample_canonical_states(data["steps"]["episode"], 0)
    print(f"{args.setting}: {len(data['values'])} measured policies, {len(data['steps']['episode'])} dataset rows, "
          f"encoders {sorted(data['phi'])}; Ψ rows {2 * len(data['phi'])} per variant\n")
    print("| ψ variant | CPU s per policy and Ψ row | mean ρ ↑ | mean regret@1 ↓ | mean NMAE ↓ | best row: ρ / regret@1 |")
    print("|---|---|---|---|---|---|")
    for name in args.variants:
        cpu, rows = evaluate_variant(VARIANTS[name], data, canonical)
        mean = {m: np.mean([r[m] for r in rows.values()]) for m in ("spearman", "regret_at_1", "nmae")}
        best_name = min(rows, key=lambda n: (rows[n]["regret_at_1"], -rows[n]["spearman"]))
        best = rows[best_name]
        print(f"| {name} | {cpu:.2f} | {mean['spearman']:.3f} | {mean['regret_at_1']:.3f} | {mean['nmae']:.3f} | "
              f"{best_name}: {best['spearman']:.3f} / {best['regret_at_1']:.3f} |", flush=True)


if __name__ == "__main__":
    main()
