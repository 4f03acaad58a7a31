#!/usr/bin/env bash
# Pre-processing benchmark (issue 7 [F] Must show). Prints one JSON line.
#  1. The whole pipeline on a simulated block (`citymesh run`) with selection and moving-object
#     masks on (both opt-in), then again with {"select": {"enabled": false}} (the ablation).
#  2. Planes: select/selection.json against truth/planes.json (citymesh-preprocess-score planes).
#  3. Selection: images kept, pipeline seconds with and without, cloud-to-mesh mean distance
#     in the `facade` and `alley` regions of each run's report.json.
#  4. Colour: equalize.json's held-out CIE ΔE76 between aerial and terrestrial colours of
#     surface (tie) points, before and after the tables.
#  5. Moving objects: mask/*.png against truth/moving (citymesh-preprocess-score moving).
# Goals: planes ≥ 90 % found, normal error ≤ 5°; kept ≤ 60 %, time ≥ 30 % lower, facade/alley
# distance at most 10 % worse; ΔE76 −70 %; moving recall ≥ 0.8, precision ≥ 0.7.
# Usage: bench_preprocess.sh BUILD_DIR [BLOCK_DIR]  (default block: a fresh `--preset tiny --seed 7`)
set -euo pipefail
build="$(cd "${1:-build}" && pwd)"
bin="$build/bin"
work="$(mktemp -d "${TMPDIR:-/tmp}/citymesh-bench-preprocess.XXXXXX")"
trap 'rm -rf "$work"' EXIT
if [ -n "${2:-}" ]; then
  block="$(cd "$2" && pwd)"
else
  block="$work/tiny7"
  "$bin/citymesh-simulate" --preset tiny --seed 7 --out "$block" >/dev/null
fi

run() {  # run NAME OPTIONS_JSON → seconds on stdout
  local start end
  start=$(date +%s.%N)
  "$bin/citymesh" run "$block" --out "$work/$1" --workers 2 --options "$2" >"$work/$1.log" 2>&1 || {
    tail -30 "$work/$1.log" >&2
    exit 1
  }
  end=$(date +%s.%N)
  python3 -c "print(round($end - $start, 1))"
}
with_seconds=$(run with '{"select": {"enabled": true}, "mask": {"moving_objects": true}}')
without_seconds=$(run without '{"select": {"enabled": false}, "mask": {"moving_objects": true}}')

"$bin/citymesh-preprocess-score" planes --selection "$work/with/select/selection.json" \
  --block "$block" >"$work/planes.json"
"$bin/citymesh-preprocess-score" moving --masks "$work/with/mask" --block "$block" \
  >"$work/moving.json"

python3 - "$work" "$with_seconds" "$without_seconds" <<'PY'
import json, sys
work, with_s, without_s = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
load = lambda name: json.load(open(f"{work}/{name}.json"))
planes, moving = load("planes"), load("moving")
select, equalize, mask = load("with/select"), load("with/equalize"), load("with/mask")
def regions(run):
    report = load(f"{run}/report")
    return {r["name"]: r["cmd"]["mean_m"] for r in report["mesh"]["regions"]}
rw, ro = regions("with"), regions("without")
worse = {r: round(rw[r] / ro[r] - 1, 3) for r in ("facade", "alley") if r in rw and r in ro and ro[r] > 0}
kept = select["kept_fraction"]
print(json.dumps({
    "bench": "preprocess/tiny",
    "planes": {k: planes[k] for k in ("true_planes", "centre_in_view_planes", "observable_planes", "detected_facades", "found",
                                      "found_fraction", "normal_error_mean_deg", "normal_error_max_deg")},
    "planes_goal_met": planes["found_fraction"] >= 0.9 and planes["normal_error_max_deg"] <= 5,
    "selection": {"images_kept": select["images_kept"], "images_rejected": select["images_rejected"],
                  "images_uncovered": select["images_uncovered"], "kept_fraction": round(kept, 3),
                  "image_rejections": select["image_rejections"],
                  "pipeline_seconds_with": with_s, "pipeline_seconds_without": without_s,
                  "time_saved": round(1 - with_s / without_s, 3),
                  "cmd_mean_m_with": {r: rw.get(r) for r in ("facade", "alley")},
                  "cmd_mean_m_without": {r: ro.get(r) for r in ("facade", "alley")},
                  "cmd_relative_change": worse},
    "selection_goal_met": kept <= 0.6 and with_s <= 0.7 * without_s and all(v <= 0.1 for v in worse.values()),
    "colour": {k: equalize[k] for k in ("source", "scope", "surface_points", "evaluation_points",
                                        "delta_e76_before", "delta_e76_after", "delta_e76_reduction")},
    "colour_goal_met": equalize["delta_e76_reduction"] >= 0.7,
    "moving": moving, "mask_seconds": round(mask["seconds"], 1),
    "moving_goal_met": all(m["recall"] >= 0.8 and m["precision"] >= 0.7 for m in moving.values()),
}))
PY
