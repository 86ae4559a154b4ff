"""How far a stored Ψ is from the successor-feature fixed point: its Δφ row against its φ row.

    .venv/bin/python bench/psi_delta_rows.py [--stores bench-store/team-study-corner3-mlp ...] [--tasks push-wall disassemble]

At the fixed point, with no terminal states, ψ_Δφ = (1 − γ) ψ_φ − φ(s), so over the canonical states the
Δφ and φ rows of Ψ differ by a policy-independent shift and scale: per feature, across policies, they
correlate at 1. Prints, per store, task and encoder, the median and the lowest correlation over the
features (read-only; the stores of bench/team_study.py's arms, copied aside after each arm).
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import duckdb
import numpy as np

ARM_STORES = [Path(f"bench-store/team-study-corner3-{arm}") for arm in ("mlp", "lstd", "lstd100")]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stores", nargs="+", type=Path, default=ARM_STORES)
    parser.add_argument("--tasks", nargs="+", default=["push-wall", "disassemble"])
    args = parser.parse_args()
    for store in args.stores:
        with duckdb.connect(str(store / "pi2vec.duckdb"), read_only=True) as con:
            rows = con.execute("select p.task, s.policy_id, s.encoder, s.variant, s.vector from psi s "
                               "join policies p using (policy_id)").fetchall()
        vectors = defaultdict(lambda: defaultdict(dict))
        for task, policy, encoder, variant, vector in rows:
            if any(f"team-{t}-v3" in task for t in args.tasks):
                vectors[(task, encoder)][variant][policy] = np.asarray(vector)
        for (task, encoder), by_variant in sorted(vectors.items()):
            policies = sorted(set(by_variant.get("phi", {})) & set(by_variant.get("delta", {})))
            if len(policies) < 3:
                continue
            phi = np.stack([by_variant["phi"][p] for p in policies])
            delta = np.stack([by_variant["delta"][p] for p in policies])
            kept = [j for j in range(phi.shape[1]) if phi[:, j].std() > 1e-9 and delta[:, j].std() > 1e-9]
            correlations = [np.corrcoef(phi[:, j], delta[:, j])[0, 1] for j in kept]
            print(f"{store.name}: {task.split('@')[0]} {encoder}, {len(policies)} policies: Δφ against φ per "
                  f"feature, median {np.median(correlations):.3f}, lowest {np.min(correlations):.3f}")


if __name__ == "__main__":
    main()
