#!/usr/bin/env bash
# Times citymesh-simulate for the tiny and small presets; prints one JSON line per preset:
#   {"bench":"sim_tiny","seconds":S,"images":N}
# Usage: tests/sim/bench_sim.sh [BIN_DIR]   (default: $CITYMESH_BIN_DIR or build/bin)
#        SIM_BENCH_PRESETS="tiny" limits the presets.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
bin_dir="${1:-${CITYMESH_BIN_DIR:-$here/../../build/bin}}"
sim="$bin_dir/citymesh-simulate"
if [ ! -x "$sim" ]; then
  echo "bench_sim: $sim not found; build the citymesh-simulate target first" >&2
  exit 1
fi
work="$(mktemp -d "${TMPDIR:-/tmp}/citymesh-sim-bench-XXXXXX")"
trap 'rm -rf "$work"' EXIT
for preset in ${SIM_BENCH_PRESETS:-tiny small}; do
  start=$(date +%s.%N)
  summary="$("$sim" --preset "$preset" --seed 1 --quiet --out "$work/$preset")"
  end=$(date +%s.%N)
  images=$(printf '%s' "$summary" | sed -n 's/.*"images":\([0-9]*\).*/\1/p')
  awk -v p="$preset" -v s="$start" -v e="$end" -v n="${images:-0}" \
    'BEGIN { printf "{\"bench\":\"sim_%s\",\"seconds\":%.2f,\"images\":%d}\n", p, e - s, n }'
  rm -rf "${work:?}/$preset"
done
