// citymesh-simulate: synthetic aerial + MMS + backpack survey blocks with ground truth.
//   citymesh-simulate --preset tiny|small|city --seed N --out DIR [--contact-sheet] [...]
//   citymesh-simulate render --mesh FILE --cameras cameras.json --out DIR
#include <tbb/global_control.h>

#include <CLI/CLI.hpp>
#include <cstdio>
#include <exception>
#include <memory>

#include "tests/sim/render_mesh.h"
#include "tests/sim/simulate.h"

int main(int argc, char** argv) {
  using namespace citymesh::sim;
  CLI::App app{
      "citymesh-simulate: synthetic survey blocks (aerial oblique, MMS, backpack) with "
      "ground truth, deterministic for a seed"};
  app.set_version_flag("--version", "citymesh-simulate 0.1");
  SimulateOptions so;
  app.add_option("--preset", so.preset, "tiny | small | city")
      ->check(CLI::IsMember({"tiny", "small", "city"}));
  app.add_option("--seed", so.seed, "random seed; the same seed gives byte-identical output");
  app.add_option("--out", so.out_dir, "output block folder");
  int threads = 0;
  app.add_option("--threads", threads,
                 "worker threads (0 = all cores); output does not depend on it")
      ->check(CLI::Range(0, 1024));
  app.add_option("--scene", so.scene_file,
                 "external scene mesh (.ply, .obj with textures, .gltf, .glb) instead of the city")
      ->check(CLI::ExistingFile);
  app.add_option("--paths", so.paths_file,
                 "with --scene: JSON {\"mms\": [[x,y],...], \"backpack\": [[x,y],...]}; "
                 "without it the paths follow free corridors found by ray casting")
      ->check(CLI::ExistingFile);
  app.add_flag("--contact-sheet", so.contact_sheet, "also write contact_sheet.png");
  app.add_option("--spp", so.samples_per_pixel, "samples per pixel (square numbers: 4, 9, ...)")
      ->check(CLI::Range(1, 64));
  app.add_option("--aerial-resolution", so.aerial_resolution_scale,
                 "aerial image size and focal length times this (same footprint, finer GSD)");
  app.add_option("--jpeg-quality", so.jpeg_quality, "JPEG quality")->check(CLI::Range(50, 100));
  app.add_option("--io-error", so.io_error_scale,
                 "scale of the calibration error of the block's IO (0 = true IO)")
      ->check(CLI::NonNegativeNumber);
  app.add_option("--aerial-sigma-m", so.gnss.aerial_sigma_m, "aerial GNSS horizontal sigma");
  app.add_option("--aerial-sigma-deg", so.gnss.aerial_sigma_deg, "aerial IMU attitude sigma");
  app.add_option("--mms-sigma-min-m", so.gnss.mms_sigma_min_m, "MMS sigma in open streets");
  app.add_option("--mms-sigma-max-m", so.gnss.mms_sigma_max_m, "MMS sigma in deep canyons");
  app.add_option("--mms-heading-sigma-deg", so.gnss.mms_heading_sigma_deg, "MMS heading sigma");
  app.add_option("--backpack-sigma-min-m", so.gnss.backpack_sigma_min_m, "backpack sigma, open");
  app.add_option("--backpack-sigma-max-m", so.gnss.backpack_sigma_max_m, "backpack sigma, alley");
  app.add_option("--backpack-drift", so.gnss.backpack_drift_m_per_sqrt_m,
                 "backpack random-walk drift, m per sqrt(m)");
  app.add_flag("--quiet", so.quiet, "no progress on stderr");
  app.add_flag("--dry-run", so.dry_run, "plan the survey and print the image counts only");

  RenderMeshOptions ro;
  CLI::App* render = app.add_subcommand("render", "render a mesh from given cameras");
  render->add_option("--mesh", ro.mesh_file, "mesh (.ply, .obj, .gltf or .glb)")
      ->required()
      ->check(CLI::ExistingFile);
  render->add_option("--cameras", ro.cameras_file, "cameras.json or block.json")
      ->required()
      ->check(CLI::ExistingFile);
  render->add_option("--out", ro.out_dir, "output folder")->required();
  render->add_option("--spp", ro.samples_per_pixel, "samples per pixel")->check(CLI::Range(1, 64));
  bool relight_textures = false;
  render->add_flag("--relight-textures", relight_textures,
                   "light textured faces as albedo maps (default: show them as captured, unlit)");

  CLI11_PARSE(app, argc, argv);
  // Benchmarks compare against a one-thread run; TBB honours this for every loop of the process.
  std::unique_ptr<tbb::global_control> limit;
  if (threads > 0)
    limit = std::make_unique<tbb::global_control>(tbb::global_control::max_allowed_parallelism,
                                                  static_cast<size_t>(threads));
  try {
    if (render->parsed()) {
      ro.textures_are_captured = !relight_textures;
      const int n = RenderMesh(ro);
      std::printf("rendered %d images into %s\n", n, ro.out_dir.c_str());
      return 0;
    }
    if (so.out_dir.empty() && !so.dry_run) {
      std::fprintf(stderr, "citymesh-simulate: --out DIR is required (see --help)\n");
      return 2;
    }
    const SimulateSummary s = Simulate(so);
    std::printf(
        "{\"preset\":\"%s\",\"seed\":%llu,\"images\":%d,\"aerial\":%d,\"mms\":%d,"
        "\"backpack\":%d,\"gcps\":%d,\"gcps_observed\":%d,\"gcp_observations\":%d,"
        "\"lidar_points\":%zu,"
        "\"seconds\":%.2f}\n",
        so.preset.c_str(), static_cast<unsigned long long>(so.seed), s.images, s.aerial, s.mms,
        s.backpack, s.gcps, s.gcps_observed, s.gcp_observations, s.lidar_points, s.seconds);
    return 0;
  } catch (const std::invalid_argument& e) {
    std::fprintf(stderr, "citymesh-simulate: %s\n", e.what());
    return 2;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "citymesh-simulate: error: %s\n", e.what());
    return 1;
  }
}
