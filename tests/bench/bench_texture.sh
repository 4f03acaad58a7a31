#!/usr/bin/env bash
# Texture benchmark (issue [E] Must show: texture fidelity). Prints one JSON line.
#  1. A copy of the simulator's tiny block without a few terrestrial images (MMS and backpack
#     side cameras, which look at façades), and without their GCP observations.
#  2. The whole pipeline on it (`citymesh run`): texture stage figures and stage seconds.
#  3. model.obj (export's copy of the textured mesh) and the untextured mesh.ply (the
#     simulator renders it with its grey plaster) rendered by `citymesh-simulate render` from
#     the TRUE poses of the withheld images (truth/cameras.json, shifted into the job's local
#     frame by sfm/origin.json). The textures show as captured (unlit, as the glb's
#     KHR_materials_unlit material shows them in a portal): they are photographs and hold their
#     light already. A re-lit render (--relight-textures) is scored for reference.
#  4. citymesh-texture-score: luminance SSIM after per-image mean/σ normalisation, on pixels
#     where the reconstruction lies within max(5 %, 0.2 m) of the true surface (texture fidelity
#     where there is geometry; the mesh's holes and errors are scored by the dense benchmark),
#     compared at 1/4 resolution (see texture_score.cc) and, for reference, at full resolution.
#     Images with less than 2 % such pixels are listed but not in the median.
# Goal: median ≥ 0.6, and clearly above the grey mesh.
# Usage: bench_texture.sh BUILD_DIR [BLOCK_DIR]   (default block: a fresh `--preset tiny --seed 7`)
set -euo pipefail
build="$(cd "${1:-build}" && pwd)"
bin="$build/bin"
work="$(mktemp -d "${TMPDIR:-/tmp}/citymesh-bench-texture.XXXXXX")"
# KEEP_WORK=1 keeps the run and the renders for a look afterwards (the path goes to stderr).
if [ -n "${KEEP_WORK:-}" ]; then echo "work dir: $work" >&2; else trap 'rm -rf "$work"' EXIT; fi
if [ -n "${2:-}" ]; then
  source_block="$(cd "$2" && pwd)"
else
  source_block="$work/tiny7"
  "$bin/citymesh-simulate" --preset tiny --seed 7 --out "$source_block" >/dev/null
fi

# 1. the reduced block: block.json rewritten, everything else linked.
block="$work/block"
mkdir -p "$block"
for entry in "$source_block"/*; do
  [ "$(basename "$entry")" = block.json ] || ln -s "$entry" "$block/$(basename "$entry")"
done
python3 - "$source_block" "$block" "$work/withheld.json" <<'PY'
import json, re, sys
src, dst, withheld_out = sys.argv[1:]
block = json.load(open(f"{src}/block.json"))
# Side cameras (left/right) of every other MMS station and of two backpack stations.
pattern = re.compile(r"images/(mms/000[246]_(left|right)|backpack/000[37]_(left|right))\.jpg$")
withheld = [im["file"] for im in block["images"] if pattern.search(im["file"])]
if len(withheld) < 6:
    sys.exit(f"only {len(withheld)} images match the withheld pattern")
block["images"] = [im for im in block["images"] if im["file"] not in withheld]
for gcp in block.get("gcps", []):
    gcp["observations"] = [o for o in gcp.get("observations", []) if o["image"] not in withheld]
json.dump(block, open(f"{dst}/block.json", "w"), indent=1)
json.dump(withheld, open(withheld_out, "w"))
PY

# 2. the pipeline
start=$(date +%s.%N)
"$bin/citymesh" run "$block" --out "$work/run" --workers 2 >"$work/run.log" 2>&1 || {
  tail -30 "$work/run.log" >&2
  exit 1
}
end=$(date +%s.%N)

# 3. cameras of the withheld images, true poses, local frame
python3 - "$source_block" "$work/run/sfm/origin.json" "$work/withheld.json" "$work/cams.json" <<'PY'
import json, sys
src, origin_file, withheld_file, out = sys.argv[1:]
truth = json.load(open(f"{src}/truth/cameras.json"))
origin = json.load(open(origin_file))["origin"]
withheld = set(json.load(open(withheld_file)))
images = [im for im in truth["images"] if im["file"] in withheld]
for im in images:
    im["center"] = [im["center"][k] - origin[k] for k in range(3)]
json.dump({"sensors": truth["sensors"], "images": images}, open(out, "w"))
PY
"$bin/citymesh-simulate" render --mesh "$work/run/model.obj" --cameras "$work/cams.json" \
  --out "$work/render_textured" >/dev/null
"$bin/citymesh-simulate" render --mesh "$work/run/mesh.ply" --cameras "$work/cams.json" \
  --out "$work/render_grey" >/dev/null
# For reference: the textures re-lit as albedo maps by the simulator's sun and sky (double
# lighting; a portal shows the glb unlit, KHR_materials_unlit).
"$bin/citymesh-simulate" render --relight-textures --mesh "$work/run/model.obj" \
  --cameras "$work/cams.json" --out "$work/render_relit" >/dev/null

# 4. scores
for kind in textured grey; do
  for reduce in 4 1; do
    "$bin/citymesh-texture-score" --block "$source_block" --cameras "$work/cams.json" \
      --rendered "$work/render_$kind" --coverage-mesh "$work/run/mesh.ply" \
      --truth-mesh "$source_block/truth/mesh.ply" --origin "$work/run/sfm/origin.json" \
      --reduce "$reduce" --min-covered 0.02 >"$work/score_${kind}_$reduce.json"
  done
done
"$bin/citymesh-texture-score" --block "$source_block" --cameras "$work/cams.json" \
  --rendered "$work/render_relit" --coverage-mesh "$work/run/mesh.ply" \
  --truth-mesh "$source_block/truth/mesh.ply" --origin "$work/run/sfm/origin.json" \
  --reduce 4 --min-covered 0.02 >"$work/score_relit_4.json"

python3 - "$work" "$start" "$end" <<'PY'
import json, sys
work, start, end = sys.argv[1], float(sys.argv[2]), float(sys.argv[3])
load = lambda name: json.load(open(f"{work}/{name}.json"))
texture, export = load("run/texture"), load("run/export")
t4, g4, t1, g1 = (load(f"score_{k}_{r}") for k, r in
                  (("textured", 4), ("grey", 4), ("textured", 1), ("grey", 1)))
full = texture["meshes"][0]
print(json.dumps({
    "bench": "texture/tiny",
    "pipeline_seconds": round(end - start, 1),
    "withheld_images": t4["images"], "scored_images": t4["scored_images"],
    "ssim_median_textured": round(t4["ssim_median"], 3),
    "ssim_median_grey": round(g4["ssim_median"], 3),
    "ssim_median_textured_relit": round(load("score_relit_4")["ssim_median"], 3),
    "ssim_goal_median": 0.6, "ssim_goal_met": t4["ssim_median"] >= 0.6,
    "textured_minus_grey": round(t4["ssim_median"] - g4["ssim_median"], 3),
    "ssim_full_resolution": {"textured": round(t1["ssim_median"], 3),
                             "grey": round(g1["ssim_median"], 3)},
    "per_image": [{"image": a["image"], "covered": round(a["covered"], 3),
                   "textured": round(a["ssim"], 3), "grey": round(b["ssim"], 3)}
                  for a, b in zip(t4["per_image"], g4["per_image"])],
    "texture": {"faces": full["faces"], "faces_textured": full["faces_textured"],
                "views_used": full["views_used"], "charts": full["charts"],
                "atlases": full["atlases"], "atlas_size_px": full["atlas_size_px"],
                "rejected_candidates": full["rejected_candidates"],
                "potts_energy": [full["potts"]["energy_initial"], full["potts"]["energy_final"]],
                "seam_rms": [full["seam_levelling"]["rms_before"],
                             full["seam_levelling"]["rms_after"]],
                "blend_rms": [full["seam_blending"]["rms_before"],
                              full["seam_blending"]["rms_after"]],
                "blend_texels": full["seam_blending"]["texels"],
                "stage_seconds": round(texture["seconds"], 1)},
    "export": {"textured": export["textured"],
               "draco_ratio_without_textures": round(export["glb"]["compression_ratio"], 4),
               "draco_ratio_goal": 0.2,
               "draco_ratio_with_textures": round(export["glb"]["compression_ratio_with_textures"], 4),
               "glb_bytes": export["glb"]["bytes"],
               "glb_texture_bytes": export["glb"]["texture_bytes"]},
}))
PY
