#!/usr/bin/env bash
# Quickstart cost: a cold `pi2vec run` on a fresh store, then a warm rerun (everything cached).
# Prints wall time and peak RSS of each and their ratio.   usage: bench/quickstart.sh [CONFIG]
set -euo pipefail
cd "$(dirname "$0")/.."
config=${1:-configs/quickstart.toml}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
measure() {  # label
  /usr/bin/time -f "%e %M" -o "$work/time" .venv/bin/pi2vec run --config "$config" \
    --store "$work/store" --reports "$work/reports" > "$work/$1.log" 2>&1
  read -r wall rss < "$work/time"
  echo "$1 $wall $rss"
}
cold=$(measure cold); warm=$(measure warm)
grep -E "^\| |tasks run" "$work/cold.log" || true
echo "$cold" | awk '{printf "cold run: %6.1f s wall, peak RSS %.2f GB\n", $2, $3/1048576}'
echo "$warm" | awk '{printf "warm run: %6.1f s wall, peak RSS %.2f GB\n", $2, $3/1048576}'
grep "tasks run" "$work/warm.log"
paste <(echo "$cold") <(echo "$warm") | awk '{printf "warm / cold: %.3f\n", $5/$2}'
