#!/usr/bin/env bash
# The default benchmark set, one after another (never in parallel: 2 cores). Prints each
# script's table; ~30 min on the 2-core CPU box. The study and ablations (results, not speed)
# are separate: bench/metaworld_study.py, then bench/ablations.py.
#   usage: bench/run_all.sh [STORE]   (STORE: the study's store, reused by the ψ and FQE scripts)
set -euo pipefail
cd "$(dirname "$0")/.."
store=${1:-bench-store/study}
py=.venv/bin/python
quiet() { grep --line-buffered -v -E "^[0-9:.]+ \| (INFO|WARNING)|UserWarning|warnings.warn|FutureWarning|^\s*$" || true; }
started=$(date +%s)
run() { echo; echo "## $*"; local t0; t0=$(date +%s); "$@" 2>&1 | quiet; echo "($(( $(date +%s) - t0 )) s)"; }
run $py bench/render_speed.py
run $py bench/phi_throughput.py
run $py bench/psi_batched.py --store "$store"
run $py bench/psi_presets.py --store "$store"
if [ -x .venv-d3rlpy/bin/python ]; then run $py bench/fqe_vs_d3rlpy.py --store "$store"
else echo "skipped bench/fqe_vs_d3rlpy.py: run 'make bench-d3rlpy' first"; fi
run $py bench/incremental.py
echo; echo "default benchmark set: $(( $(date +%s) - started )) s"
