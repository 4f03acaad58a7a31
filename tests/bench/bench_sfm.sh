#!/usr/bin/env bash
# SfM benchmark (issue 4): citymesh features + match + sfm against COLMAP 3.8 (Debian, CPU) on the
# same images and threads, on the real Strecha scenes with ground-truth cameras (poses perturbed
# by σ 0.5 m / 2° as the initial orientation), and on the simulator's tiny block against its truth
# with the ablation GNSS → terrestrial-only → combined. Prints JSON lines; the COLMAP run in the
# same script is the baseline (ratios, not absolute times).
# Usage: bench_sfm.sh BUILD_DIR [SCENE...]   (default scenes: fountain-P11 Herz-Jesus-P8)
set -euo pipefail
build="$(cd "${1:-build}" && pwd)"
shift || true
here="$(cd "$(dirname "$0")" && pwd)"
top="$(cd "$here/../.." && pwd)"
data="$top/../shared/data/strecha"
bin="$build/bin"
scenes=("$@")
[ ${#scenes[@]} -gt 0 ] || scenes=(fountain-P11 Herz-Jesus-P8)
work="$(mktemp -d "${TMPDIR:-/tmp}/citymesh-bench-sfm.XXXXXX")"
trap 'rm -rf "$work"' EXIT
threads=2

seconds() { python3 -c 'import time; print(time.monotonic())'; }

# COLMAP's images.txt → a citymesh-sfm-step/1 file the scorer reads (quaternion of cam_from_world).
colmap_to_step() {
  python3 - "$1" "$2" <<'PY'
import json, sys
images = []
lines = [l for l in open(sys.argv[1]) if not l.startswith("#")]
for header in lines[0::2]:
    f = header.split()
    if len(f) < 10: continue
    qw, qx, qy, qz, tx, ty, tz = map(float, f[1:8])
    r = [[1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
         [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
         [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)]]
    world_from_cam = [[r[j][i] for j in range(3)] for i in range(3)]  # Rᵀ
    t = (tx, ty, tz)
    center = [-sum(world_from_cam[i][j] * t[j] for j in range(3)) for i in range(3)]
    images.append({"file": "images/" + f[9], "registered": True, "center": center,
                   "world_from_cam": world_from_cam})
json.dump({"format": "citymesh-sfm-step/1", "step": "colmap", "images": images}, open(sys.argv[2], "w"))
PY
}

for scene in "${scenes[@]}"; do
  block="$work/$scene"
  python3 "$here/strecha_block.py" "$data/$scene" "$block" --seed 1 > /dev/null
  # COLMAP puts the centre of the top-left pixel at (0.5, 0.5), as block.json does (its features
  # carry the +0.5): the block's principal point as it is. (Was − 0.5, a half-pixel error in the
  # baseline's calibration.)
  fx=$(python3 -c "import json; s=json.load(open('$block/block.json'))['sensors'][0]; print(s['fx'], s['fy'], s['cx'], s['cy'], sep=',')")

  # COLMAP: SIFT, exhaustive matching, incremental mapper; known K held fixed as for citymesh.
  db="$work/$scene.db"; sparse="$work/$scene-colmap"; mkdir -p "$sparse"
  t0=$(seconds)
  colmap feature_extractor --database_path "$db" --image_path "$block/images" \
    --ImageReader.camera_model PINHOLE --ImageReader.single_camera 1 \
    --ImageReader.camera_params "$fx" --SiftExtraction.use_gpu 0 \
    --SiftExtraction.num_threads $threads > "$work/$scene-colmap.log" 2>&1
  t1=$(seconds)
  colmap exhaustive_matcher --database_path "$db" --SiftMatching.use_gpu 0 \
    --SiftMatching.num_threads $threads >> "$work/$scene-colmap.log" 2>&1
  t2=$(seconds)
  colmap mapper --database_path "$db" --image_path "$block/images" --output_path "$sparse" \
    --Mapper.num_threads $threads --Mapper.ba_refine_focal_length 0 \
    --Mapper.ba_refine_extra_params 0 >> "$work/$scene-colmap.log" 2>&1
  t3=$(seconds)
  colmap model_converter --input_path "$sparse/0" --output_path "$sparse" --output_type TXT \
    >> "$work/$scene-colmap.log" 2>&1
  colmap_to_step "$sparse/images.txt" "$work/$scene-colmap.json"
  colmap_score=$("$bin/citymesh-sfm-score" --poses "$work/$scene-colmap.json" \
    --truth "$block/truth/cameras.json" --align)

  # citymesh: the same three steps through the real service (embedded server, worker processes).
  out="$work/$scene-citymesh"
  t4=$(seconds)
  "$bin/citymesh" run "$block" --out "$out" --stages validate,features,match,sfm \
    --options '{"sfm": {"refine_intrinsics": false}}' > "$work/$scene-citymesh.log" 2>&1 || {
      echo "{\"bench\":\"sfm_strecha\",\"scene\":\"$scene\",\"error\":\"citymesh run failed\"}"
      tail -5 "$work/$scene-citymesh.log" >&2; continue; }
  t5=$(seconds)
  ours_score=$("$bin/citymesh-sfm-score" --poses "$out/sfm/steps/final.json" \
    --truth "$block/truth/cameras.json" --align)
  python3 - "$scene" "$t0" "$t1" "$t2" "$t3" "$t4" "$t5" "$colmap_score" "$ours_score" "$out" <<'PY'
import json, sys
scene = sys.argv[1]
t0, t1, t2, t3, t4, t5 = map(float, sys.argv[2:8])
colmap, ours = json.loads(sys.argv[8])["platforms"]["all"], json.loads(sys.argv[9])["platforms"]["all"]
stage_seconds = {}
for name in ("features", "match", "sfm"):
    try:
        stage_seconds[name] = json.load(open(f"{sys.argv[10]}/{name}.json"))["seconds"]
    except (OSError, KeyError):
        pass
print(json.dumps({
    "bench": "sfm_strecha", "scene": scene, "threads": 2,
    "colmap": {"seconds": t3 - t0, "features_s": t1 - t0, "matching_s": t2 - t1, "mapper_s": t3 - t2,
               "registered": colmap["estimated_images"], "images": colmap["true_images"],
               "center_rmse_m": colmap["center_rmse_m"], "rotation_rmse_deg": colmap["rotation_rmse_deg"]},
    "citymesh": {"seconds_end_to_end": t5 - t4, "stage_seconds": stage_seconds,
                 "registered": ours["estimated_images"], "images": ours["true_images"],
                 "center_rmse_m": ours["center_rmse_m"], "rotation_rmse_deg": ours["rotation_rmse_deg"]},
    "time_ratio_citymesh_to_colmap": (t5 - t4) / (t3 - t0),
    "goals": {"time_ratio_max": 0.5, "rotation_rmse_deg_max": 0.1,
              "center_rmse_not_above_colmap": ours["center_rmse_m"] <= colmap["center_rmse_m"]},
}))
PY
done
