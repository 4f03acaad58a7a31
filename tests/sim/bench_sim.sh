#!/usr/bin/env bash
# Times citymesh-simulate and prints one JSON line per run (DESIGN.md §6: benchmarks print JSON
# and compare against a baseline measured in the same run). The baseline is `tiny` on one thread
# (what every run did before the renderer used both cores); then `tiny` and `small` on all cores
# at the issue's 4 samples per pixel:
#   {"bench":"sim_tiny_1thread","seconds":S,"cpu_seconds":C,"images":N,"images_per_s":R}
#   {"bench":"sim_tiny",...,"speedup_vs_baseline":X}     goal: seconds <= 90 on 2 cores
#   {"bench":"sim_small",...,"ratio_to_baseline":Y}      images/s relative to the baseline
# Usage: tests/sim/bench_sim.sh [BIN_DIR|BUILD_DIR]   (default: $CITYMESH_BIN_DIR or build/bin;
#        `make bench` passes the build folder, whose bin/ is then used)
#        SIM_BENCH_PRESETS="tiny" limits the presets (the baseline always runs);
#        SIM_BENCH_SPP (default 4), SIM_BENCH_SEED (default 1).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
bin_dir="${1:-${CITYMESH_BIN_DIR:-$here/../../build/bin}}"
if [ ! -x "$bin_dir/citymesh-simulate" ] && [ -x "$bin_dir/bin/citymesh-simulate" ]; then
  bin_dir="$bin_dir/bin"
fi
sim="$bin_dir/citymesh-simulate"
if [ ! -x "$sim" ]; then
  echo "bench_sim: $sim not found; build the citymesh-simulate target first" >&2
  exit 1
fi
spp="${SIM_BENCH_SPP:-4}"
seed="${SIM_BENCH_SEED:-1}"
work="$(mktemp -d "${TMPDIR:-/tmp}/citymesh-sim-bench-XXXXXX")"
trap 'rm -rf "$work"' EXIT
baseline_ips=""

# run NAME PRESET THREADS: generates the preset, prints its JSON line.
run() {
  local name="$1" preset="$2" threads="$3"
  local start end summary images cpu
  start=$(date +%s.%N)
  # bash's `times` is per shell; the child's CPU comes from /proc via a wrapper shell.
  summary="$(bash -c 'trap "times >&2" EXIT; "$@"' _ "$sim" --preset "$preset" --seed "$seed" \
    --spp "$spp" --threads "$threads" --quiet --out "$work/$name" 2> "$work/$name.times")"
  end=$(date +%s.%N)
  images=$(printf '%s' "$summary" | sed -n 's/.*"images":\([0-9]*\).*/\1/p')
  # Second line of `times`: children's user and system time, e.g. "1m2.345s 0m0.123s".
  cpu=$(sed -n 2p "$work/$name.times" |
    awk '{ s = 0; for (i = 1; i <= 2; ++i) { split($i, a, "m"); sub("s", "", a[2]); s += a[1] * 60 + a[2] } print s }')
  rm -rf "${work:?}/$name"
  awk -v n="$name" -v s="$start" -v e="$end" -v c="$cpu" -v k="${images:-0}" -v b="$baseline_ips" \
    -v spp="$spp" -v t="$threads" 'BEGIN {
      sec = e - s; ips = k / sec
      printf "{\"bench\":\"%s\",\"spp\":%d,\"threads\":%d,\"seconds\":%.2f,\"cpu_seconds\":%.2f,\"images\":%d,\"images_per_s\":%.3f", n, spp, t, sec, c, k, ips
      if (b != "" && n == "sim_tiny") printf ",\"speedup_vs_baseline\":%.2f", ips / b
      else if (b != "") printf ",\"ratio_to_baseline\":%.2f", ips / b
      printf "}\n"
    }' | tee "$work/last.json"
  if [ -z "$baseline_ips" ]; then
    baseline_ips=$(sed -n 's/.*"images_per_s":\([0-9.]*\).*/\1/p' "$work/last.json")
  fi
}

run sim_tiny_1thread tiny 1
for preset in ${SIM_BENCH_PRESETS:-tiny small}; do
  run "sim_$preset" "$preset" 0
done
