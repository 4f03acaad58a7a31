#!/usr/bin/env bash
# make bench: every fuzz target of tests/fuzz/ under libFuzzer + ASan + UBSan (clang-14 from
# Debian), FUZZ_SECONDS each (default 300), one after another (the machines have 2 cores).
# Builds the clang tree in FUZZ_BUILD_DIR (default BUILD_DIR-fuzz, e.g. build-fuzz) first.
# Prints one JSON line per target:
#   {"bench": "fuzz", "target", "seconds", "execs", "execs_per_second", "crashes", "corpus_size"}
# The seeds (tests/fuzz/corpus/NAME) are copied into FUZZ_BUILD_DIR/corpus/NAME, where the
# corpus grows between runs; findings land in FUZZ_BUILD_DIR/artifacts/NAME/. Any crash, leak,
# timeout or out-of-memory artifact fails the bench (exit 1) after every target has run.
# Usage: bench_fuzz.sh BUILD_DIR [TARGET...]   env: FUZZ_SECONDS, FUZZ_BUILD_DIR, FUZZ_JOBS
set -euo pipefail
build="${1:-build}"
shift || true
here="$(cd "$(dirname "$0")" && pwd)"
top="$(cd "$here/../.." && pwd)"
seconds="${FUZZ_SECONDS:-300}"
fuzz_build="${FUZZ_BUILD_DIR:-${build%/}-fuzz}"
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(block http archive ply colmap)

export CCACHE_BASEDIR="$top" CCACHE_NOHASHDIR=1
if [ ! -f "$fuzz_build/build.ninja" ]; then
  cmake -S "$top" -B "$fuzz_build" -G Ninja -DCITYMESH_FUZZ=ON -DCITYMESH_WERROR=OFF \
    -DCMAKE_C_COMPILER=clang-14 -DCMAKE_CXX_COMPILER=clang++-14 >/dev/null
fi
exes=()
for t in "${targets[@]}"; do exes+=("fuzz_$t"); done
cmake --build "$fuzz_build" -j "${FUZZ_JOBS:-2}" --target "${exes[@]}" >/dev/null

# The readers write their inputs to files: a RAM disk when there is one keeps that off the disk.
if [ -z "${TMPDIR:-}" ] && [ -d /dev/shm ] && [ -w /dev/shm ]; then export TMPDIR=/dev/shm; fi
# Fatal on the first report; leaks count (detect_leaks is on by default with ASan on x86-64).
export ASAN_OPTIONS="${ASAN_OPTIONS:-abort_on_error=1:detect_leaks=1}"
export UBSAN_OPTIONS="${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1}"

failed=0
for t in "${targets[@]}"; do
  corpus="$fuzz_build/corpus/$t"
  artifacts="$fuzz_build/artifacts/$t"
  mkdir -p "$corpus" "$artifacts"
  cp -n "$top/tests/fuzz/corpus/$t/"* "$corpus/" 2>/dev/null || true
  dict=()
  [ -f "$top/tests/fuzz/dict/$t.dict" ] && dict=("-dict=$top/tests/fuzz/dict/$t.dict")
  log="$fuzz_build/fuzz_$t.log"
  before=$(find "$artifacts" -type f | wc -l)
  start=$(date +%s)
  # -rss_limit_mb: a reader that allocates what a header claims is a finding (oom-* artifact);
  # -timeout: a hang on one input is a finding (timeout-* artifact).
  set +e
  "$fuzz_build/bin/fuzz_$t" "$corpus" "${dict[@]}" -max_total_time="$seconds" -timeout=25 \
    -rss_limit_mb=2048 -max_len=65536 -print_final_stats=1 -artifact_prefix="$artifacts/" \
    >"$log" 2>&1
  rc=$?
  set -e
  elapsed=$(( $(date +%s) - start ))
  execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
  crashes=$(( $(find "$artifacts" -type f | wc -l) - before ))
  [ "$rc" -ne 0 ] && [ "$crashes" -eq 0 ] && crashes=1  # died without writing an artifact
  size=$(find "$corpus" -type f | wc -l)
  printf '{"bench": "fuzz", "target": "%s", "seconds": %d, "execs": %d, "execs_per_second": %d, "crashes": %d, "corpus_size": %d}\n' \
    "$t" "$elapsed" "${execs:-0}" "$(( ${execs:-0} / (elapsed > 0 ? elapsed : 1) ))" "$crashes" "$size"
  if [ "$crashes" -ne 0 ]; then
    failed=1
    echo "bench_fuzz: $t found $crashes problem(s); see $log and $artifacts/" >&2
    grep -m 5 -E "ERROR: |runtime error|fuzz check failed" "$log" >&2 || true
  fi
done
exit "$failed"
