#!/usr/bin/env bash
# make bench: every benchmark prints JSON lines and compares against a baseline measured in the
# same run (machines here are noisy: ratios, not absolute times). Usage: run.sh BUILD_DIR
set -euo pipefail
build="$(cd "${1:-build}" && pwd)"
here="$(cd "$(dirname "$0")" && pwd)"
top="$(cd "$here/../.." && pwd)"
export CITYMESH_BIN_DIR="$build/bin" CITYMESH_SOURCE_DIR="$top"

python3 "$here/bench_server.py"
if [ -x "$top/tests/sim/bench_sim.sh" ]; then
  bash "$top/tests/sim/bench_sim.sh" "$build"
fi
bash "$here/bench_sfm.sh" "$build"
bash "$here/bench_dense.sh" "$build"
bash "$here/bench_mesh_tiles.sh" "$build"
bash "$here/bench_texture.sh" "$build"
bash "$here/bench_preprocess.sh" "$build"
bash "$here/bench_fuzz.sh" "$build"
python3 "$here/bench_compare.py" --preset "${CITYMESH_COMPARE_PRESET:-small}"
python3 "$here/soak.py" --seconds "${CITYMESH_SOAK_SECONDS:-600}"
