#!/usr/bin/env bash
# A first run's cost with two ψ presets: a cold `pi2vec run` of each config on its own fresh store, one
# after the other in this one invocation (the machine is shared: compare only figures of one run).
# Prints each run's table, stage seconds, wall time and peak RSS, then the ratio.
#   usage: bench/cold_run_presets.sh [CONFIG_A] [CONFIG_B]   (default: the quickstart with the MLP ψ it had
#   before 2026-12-25, then the quickstart as it ships, the closed-form ψ)
set -euo pipefail
cd "$(dirname "$0")/.."
first=${1:-bench/configs/quickstart-mlp.toml}
second=${2:-configs/quickstart.toml}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
measure() {  # label config
  /usr/bin/time -f "%e %M" -o "$work/$1.time" .venv/bin/pi2vec run --config "$2" --timings \
    --store "$work/$1-store" --reports "$work/$1-reports" > "$work/$1.log" 2>&1
  echo "== $1: $2"
  grep -E "^\| |tasks run|^phase seconds" "$work/$1.log" || true
  awk '{printf "cold run: %6.1f s wall, peak RSS %.2f GB\n", $1, $2/1048576}' "$work/$1.time"
}
measure a "$first"
measure b "$second"
paste "$work/a.time" "$work/b.time" | awk '{printf "b / a wall: %.3f\n", $3/$1}'
