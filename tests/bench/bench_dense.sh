#!/usr/bin/env bash
# Dense benchmark (issue 5): prints JSON lines.
#  1. Middlebury Aloe (real stereo pair with ground truth): our SGM against OpenCV's StereoSGBM
#     with its documented default penalties, in the same process (citymesh-bench-dense).
#  2. The simulator's tiny block through the whole pipeline (`citymesh run`), the fused cloud and
#     the mesh scored against the truth (citymesh-dense-score).
#  3. Ablations on the same depth maps, by re-running only fuse and mesh (stage-exec):
#     - fuse with every filter off: points farther than 0.25 m from the truth and ghost points of
#       moving objects (citymesh-dense-score), against the default (issue goals: the filters
#       reduce the former ≥ 5×, the latter to ≤ 1 %);
#     - aerial depth maps only: LiDAR-to-mesh distance in the alley and on the façade, against all
#       platforms (the paper's pattern: aerial-only is ≥ 3× worse in the alley). The SfM of this
#       ablation still used every image; only the dense points are aerial.
# Usage: bench_dense.sh BUILD_DIR [SEED]
set -euo pipefail
build="$(cd "${1:-build}" && pwd)"
seed="${2:-7}"
here="$(cd "$(dirname "$0")" && pwd)"
top="$(cd "$here/../.." && pwd)"
bin="$build/bin"
work="$(mktemp -d "${TMPDIR:-/tmp}/citymesh-bench-dense.XXXXXX")"
trap 'rm -rf "$work"' EXIT

seconds() { python3 -c 'import time; print(time.monotonic())'; }

# 1. Middlebury
aloe="$top/../shared/data/middlebury-aloe"
if [ -f "$aloe/aloeL.jpg" ]; then
  "$bin/citymesh-bench-dense" --data "$aloe"
else
  echo '{"bench":"dense/middlebury-aloe","skipped":"no ../shared/data/middlebury-aloe"}'
fi

# 2. tiny block, whole pipeline
block="$work/tiny$seed"
"$bin/citymesh-simulate" --preset tiny --seed "$seed" --out "$block" >/dev/null
start=$(seconds)
"$bin/citymesh" run "$block" --out "$work/run" --workers 2 >"$work/run.log" 2>&1 || {
  tail -30 "$work/run.log" >&2
  exit 1
}
end=$(seconds)
score() {  # score NAME CLOUD MESH
  "$bin/citymesh-dense-score" --block "$block" --origin "$work/run/sfm/origin.json" \
    --cloud "$2" --mesh "$3" >"$work/$1.json"
}
score default "$work/run/dense.ply" "$work/run/mesh.ply"
# The evaluate stage's distances (cmd.ply) against CloudCompare's on the same points and mesh.
python3 "$(dirname "$0")/cloudcompare_agreement.py" "$work/run"

# 3. ablations: a task directory for one stage over chosen depth maps, run by stage-exec.
stage_dir() {  # stage_dir STAGE DIR OPTIONS_JSON
  rm -rf "$2"
  mkdir -p "$2/inputs/artifacts" "$2/outputs"
  ln -s "$block" "$2/inputs/dataset"
  cat >"$2/task.json" <<EOT
{"id":"task_bench","job_id":"job_bench","stage":"$1","index":0,"count":1,"attempt":1,"lease_id":"l","lease_expires":"2099-01-01T00:00:00Z","heartbeat_interval_s":10,"options":$3,"inputs":[]}
EOT
}
run_stage() {  # run_stage STAGE DIR
  "$bin/citymesh-worker" stage-exec --stage "$1" --task-dir "$2" >"$2.log" 2>&1 || {
    tail -20 "$2.log" >&2
    exit 1
  }
}
fuse_and_mesh() {  # fuse_and_mesh NAME FUSE_OPTIONS DEPTH_FILTER(grep -E pattern on image paths)
  stage_dir fuse "$work/$1-fuse" "{\"fuse\": $2}"
  (cd "$work/run" && find depth -name '*.json' | grep -E "$3" | while read -r f; do
    base="${f%.json}"
    mkdir -p "$work/$1-fuse/inputs/artifacts/$(dirname "$f")"
    for ext in .json .depth.bin .sigma.bin .color.png; do
      [ -e "$base$ext" ] && ln -s "$work/run/$base$ext" "$work/$1-fuse/inputs/artifacts/$base$ext"
    done
  done)
  run_stage fuse "$work/$1-fuse"
  stage_dir mesh "$work/$1-mesh" '{}'
  ln -s "$work/$1-fuse/outputs/dense.ply" "$work/$1-mesh/inputs/artifacts/dense.ply"
  run_stage mesh "$work/$1-mesh"
  score "$1" "$work/$1-fuse/outputs/dense.ply" "$work/$1-mesh/outputs/mesh.ply"
}
no_filters='{"min_consistent_views": 0, "terrestrial_depth_conflict": false, "aerial_normal_test": false, "remove_redundant": false, "outlier_neighbors": 0}'
fuse_and_mesh unfiltered "$no_filters" '.'
fuse_and_mesh aerial_only '{}' '^depth/images/aerial/'

python3 - "$work" "$seed" "$start" "$end" <<'PY'
import json, sys
work, seed, start, end = sys.argv[1], sys.argv[2], float(sys.argv[3]), float(sys.argv[4])
load = lambda name: json.load(open(f"{work}/{name}.json"))
default, unfiltered, aerial = load("default"), load("unfiltered"), load("aerial_only")
fuse = json.load(open(f"{work}/run/fuse.json"))
cloud, mesh = default["cloud"], default["mesh"]
def mean(score, region):
    return score["mesh"]["lidar_to_mesh"][region]["mean_m"]
print(json.dumps({
    "bench": "dense/tiny", "seed": int(seed), "pipeline_seconds": round(end - start, 1),
    "cloud_median_over_gsd": {p: round(v["median_over_gsd"], 3)
                              for p, v in cloud["per_platform"].items()},
    "cloud_median_goal_over_gsd": 0.5,
    "lidar_within_5cm_of_cloud": {r: round(cloud["lidar_coverage"][r]["covered_fraction"], 4)
                                  for r in ("alley", "facade")},
    "lidar_within_5cm_goal": 0.9,
    "lidar_to_mesh_mean_m": {r: round(mean(default, r), 3) for r in ("alley", "facade")},
    "lidar_to_mesh_goal_m": 0.05,
    "mesh_area_ratio": round(mesh["area_ratio"], 3), "mesh_area_ratio_goal": 1.3,
    "fuse_removed": fuse["removed"],
    "filter_ablation": {
        "farther_than_0_25m_unfiltered": unfiltered["cloud"]["farther_than_0_25m"],
        "farther_than_0_25m_filtered": cloud["farther_than_0_25m"],
        "reduction": round(unfiltered["cloud"]["farther_than_0_25m"]
                           / max(1, cloud["farther_than_0_25m"]), 2),
        "goal_reduction": 5,
        "moving_object_ghosts_unfiltered": unfiltered["cloud"]["moving_object_ghosts"],
        "moving_object_ghosts_filtered": cloud["moving_object_ghosts"],
        "ghosts_goal": "filtered <= 1 % of unfiltered (no mask stage yet: filters only)"},
    "aerial_only_ablation": {
        "alley_mean_m_all_platforms": round(mean(default, "alley"), 3),
        "alley_mean_m_aerial_only": round(mean(aerial, "alley"), 3),
        "ratio": round(mean(aerial, "alley") / max(1e-9, mean(default, "alley")), 2),
        "goal_ratio": 3},
}))
PY
