#!/usr/bin/env bash
# Mesh tiles benchmark (issue 5 item 4, issue 11 item 1): does the mesh stage's peak memory stay
# bounded as the block grows? Squares of the simulator's `small` truth mesh, 1×, 2× and 4× the
# area, are sampled into clouds (mesh_probe: 400 points per m², 1 cm noise) and meshed twice in
# the same run: as one tile (max_tile_points above the cloud's size, the stage without tiles) and
# tile by tile (max_tile_points = TILE_POINTS). Prints one JSON line per run and a summary line:
# peak resident memory and time per point for both, the tiled/whole ratios, and the growth of
# the tiled peak per doubling of the area (bounded tiles: ≈ 1).
# Usage: bench_mesh_tiles.sh BUILD_DIR [SEED]   (env TILE_POINTS, default 400000; SIDE_M, 40;
#        BLOCK, an existing simulated small block instead of simulating one)
set -euo pipefail
build="$(cd "${1:-build}" && pwd)"
seed="${2:-7}"
bin="$build/bin"
tile_points="${TILE_POINTS:-400000}"
side="${SIDE_M:-40}"
work="$(mktemp -d "${TMPDIR:-/tmp}/citymesh-bench-mesh-tiles.XXXXXX")"
trap 'rm -rf "$work"' EXIT

block="${BLOCK:-}"
if [ -z "$block" ]; then
  block="$work/small$seed"
  "$bin/citymesh-simulate" --preset small --seed "$seed" --out "$block" >/dev/null
fi

python3 - "$bin" "$block" "$work" "$tile_points" "$side" <<'EOF'
import json, math, subprocess, sys
bin_dir, block, work, tile_points, side = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]), float(sys.argv[5])

def probe(name, box, extra):
    out = subprocess.run([f"{bin_dir}/mesh_probe", "--truth", f"{block}/truth/mesh.ply",
                          "--out", f"{work}/{name}", "--box", *map(str, box), "--per-m2", "400",
                          "--no-lod", *extra],
                         check=True, capture_output=True, text=True).stdout
    return json.loads(out)

# The block's centre in the local frame: the truth mesh's origin comment puts (0, 0) there.
runs = []
for scale in (1, 2, 4):
    half = side * math.sqrt(scale) / 2
    box = (-half, -half, -50, half, half, 200)
    row = {"bench": "mesh/tiles", "scale": scale, "area_m2": (2 * half) ** 2}
    for mode, extra in (("whole", ["--max-tile-points", "1000000000"]),
                        ("tiled", ["--max-tile-points", str(tile_points)])):
        r = probe(f"{mode}{scale}", box, extra)
        s = r["summary"]
        row[mode] = {"points": s["input_points"], "tiles": len(s["tiles"]),
                     "poisson_depth": s["poisson_depth"], "faces": s["faces"],
                     "peak_rss_mb": round(r["peak_rss_mb"], 1), "seconds": round(r["seconds"], 2),
                     "us_per_point": round(1e6 * r["seconds"] / s["input_points"], 2),
                     "mesh_to_truth_mean_m": r["mesh_to_truth"]["mean_m"],
                     "truth_to_mesh_mean_m": r["truth_to_mesh"]["mean_m"],
                     "truth_to_mesh_p95_m": r["truth_to_mesh"]["p95_m"],
                     "area_ratio": r["area_ratio"]}
    row["peak_rss_ratio_tiled_to_whole"] = round(row["tiled"]["peak_rss_mb"] / row["whole"]["peak_rss_mb"], 3)
    row["time_ratio_tiled_to_whole"] = round(row["tiled"]["seconds"] / row["whole"]["seconds"], 3)
    print(json.dumps(row), flush=True)
    runs.append(row)

def growth(mode):  # peak memory growth per doubling of the area, geometric mean
    return round((runs[-1][mode]["peak_rss_mb"] / runs[0][mode]["peak_rss_mb"]) ** 0.5, 3)
print(json.dumps({"bench": "mesh/tiles/summary", "max_tile_points": tile_points,
                  "peak_rss_growth_per_doubling": {"whole": growth("whole"), "tiled": growth("tiled")},
                  "tiled_peak_rss_ratio_at_4x": runs[-1]["peak_rss_ratio_tiled_to_whole"]}))
EOF
